"""The Minari view of a dataset: follower_0 of each multi-agent episode, written as the episodes
of ``shoal/Formation-v1`` (``adaptive_smc`` only), and ``load_minari``."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from shoal_agents.dataset.store import is_partial
from shoal_agents.version import versions


@contextlib.contextmanager
def _minari_root(path: Path) -> Iterator[None]:
    """Minari reads its datasets' root from ``MINARI_DATASETS_PATH``: set it for the block."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def write_minari(
    tmp: Path, scenario: str, views: list[dict[str, Any]], dataset_id: str, recipe: Any = None
) -> None:
    """The single-follower view: each multi-agent episode's follower_0 (``views``), written
    as the episodes of ``shoal/Formation-v1`` (follower_0 learned, the other followers flown by
    the adaptive SMC in the core, as in the multi-agent episode; the recipe's observation; the
    scenario's episode length) with their seeds. ``actions`` are what follower_0 flew; the
    step infos carry ``expert_action``, the label of each observation (the same as the action
    without exploration noise), as the environment's infos do."""
    import gymnasium
    import minari
    import shoal
    from minari.data_collector.episode_buffer import EpisodeBuffer

    buffers = [
        EpisodeBuffer(
            id=i,
            seed=int(v["seed"]),
            observations=v["observations"],
            actions=v["actions"],
            rewards=v["rewards"].tolist(),
            terminations=v["terminations"].tolist(),
            truncations=v["truncations"].tolist(),
            infos={"expert_action": np.concatenate(
                [v["expert_actions"], v["final_expert_action"][None]])},
        )
        for i, v in enumerate(views)
    ]  # fmt: skip
    world = shoal.World(scenario, 1)
    steps = round(world.duration / world.control_dt)
    obs_kwargs = recipe.task_kwargs() if recipe is not None else {}
    with _minari_root(tmp / "minari"):
        env = gymnasium.make("shoal/Formation-v1", scenario=scenario, max_episode_steps=steps,
                             **obs_kwargs)  # fmt: skip
        try:
            minari.create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=buffers,
                env=env.spec,
                eval_env=env.spec,
                algorithm_name="adaptive_smc",
                author="Shoal",
                author_email="n/a (generated locally by shoal-agents)",
                code_permalink=f"shoal-agents {versions().get('shoal-agents', '?')}: "
                "shoal_agents/dataset/",
                description=f"adaptive_smc flying follower_0 of scenario {scenario!r} "
                "(shoal/Formation-v1); episode i is multi-agent episode i's follower_0",
            )
        finally:
            env.close()


def follower_0(ep: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Follower_0's part of a multi-agent episode: the single-follower view."""
    view = {k: ep[k][:, 0] for k in ("observations", "actions", "rewards")}
    view["expert_actions"] = ep.get("expert_actions", ep["actions"])[:, 0]
    final = ep.get("final_expert_action")
    view["final_expert_action"] = view["expert_actions"][-1] if final is None else final[0]
    return {**view, **{k: ep[k] for k in ("terminations", "truncations", "seed")}}


def load_minari(path: Path) -> tuple[dict[str, Any], list[dict[str, np.ndarray]]]:
    """The Minari view of a dataset as ``load`` returns the multi-agent format: (metadata,
    episodes with ``observations`` (T+1, 1, D), ``actions`` (T, 1, A), ``rewards`` (T, 1),
    ``terminations``, ``truncations`` (T,) and ``seed``).

    ``path`` is a dataset folder written by ``generate``, its ``minari/`` folder, or a Minari
    dataset's own folder (the one holding ``data/``). Raises ``ValueError`` naming the path."""
    path = Path(path)
    candidates = [path, path / "data", *sorted(path.glob("minari/*/*/data")),
                  *sorted(path.glob("*/*/data"))]  # fmt: skip
    data = next((c for c in candidates if (c / "metadata.json").is_file()
                 and (c / "main_data.hdf5").is_file()), None)  # fmt: skip
    if data is None:
        raise ValueError(f"{path} holds no Minari dataset (written by shoal-agents dataset "
                         "--controller adaptive_smc)")  # fmt: skip
    for p in (path, data):
        if is_partial(p.resolve()) or any(is_partial(q) for q in p.resolve().parents):
            raise ValueError(f"{p} is inside the partial folder of an interrupted or running "
                             "dataset write, not a dataset")  # fmt: skip
    # Nothing read through a symbolic link, nothing outside the folder asked for.
    inside = path.resolve()
    for p in (data, *data.parents):
        if p == path or p in path.parents:
            break
        if p.is_symlink():
            raise ValueError(f"{p} is a symbolic link: not read as a Minari dataset")
    for f in (data / "metadata.json", data / "main_data.hdf5"):
        if f.is_symlink() or not f.resolve().is_relative_to(inside):
            raise ValueError(f"{f} is a symbolic link or outside {path}: not read")
    try:
        import minari

        ds = minari.MinariDataset(data)
        spec = ds.env_spec
        seeds = [m.get("seed") for m in ds.storage.get_episode_metadata(ds.episode_indices)]
        episodes = []
        for ep, seed in zip(ds.iterate_episodes(), seeds, strict=True):
            labels = (ep.infos or {}).get("expert_action")
            actions = np.asarray(ep.actions, np.float32)[:, None]
            episodes.append({
                "observations": np.asarray(ep.observations, np.float32)[:, None],
                "actions": actions,
                "expert_actions": (actions if labels is None else
                                   np.asarray(labels, np.float32)[:-1, None]),
                "rewards": np.asarray(ep.rewards)[:, None],
                "terminations": np.asarray(ep.terminations),
                "truncations": np.asarray(ep.truncations),
                "seed": np.array(-1 if seed is None else seed),
            })  # fmt: skip
    except ImportError as err:
        raise ValueError(f"reading {data} needs minari ({err})") from None
    except (OSError, KeyError, ValueError) as err:
        raise ValueError(f"{data} is not a readable Minari dataset: {err}") from None
    kwargs = spec.kwargs if spec is not None else {}
    meta = {
        "format": "minari",
        "controller": ds.storage.metadata.get("algorithm_name"),
        "scenario": kwargs.get("scenario", "paper"),
        "recipe": {
            k: kwargs[k] for k in ("observation_version", "controller_state") if k in kwargs
        },
        "dataset_id": ds.id,
        "seeds": [int(e["seed"]) for e in episodes],
        "agents": ["follower_0"],
        "path": str(data),
    }
    return meta, episodes


def minari_id(controller: str, minari_dataset: bool) -> str | None:
    """The Minari view's id, None when there is none: the view is the adaptive SMC's (the
    expert of DAgger and of every env's info); other controllers get the multi-agent format
    only."""
    if minari_dataset and controller == "adaptive_smc":
        return f"shoal/formation-{controller.replace('_', '-')}-v1"
    return None
