"""The Minari view of a dataset: follower_0 of each multi-agent episode, written as the episodes
of ``shoal/Formation-v1`` or of the bench task's Gymnasium id (``adaptive_smc`` only), its id
(``minari_id``: one per scenario or task) and ``load_minari``.

The view's recorded environment spec is the environment the episodes were flown in: its
``max_episode_steps`` is the scenario's duration in control steps (1800 for ``ocean``, 600 for
``current_step``), its kwargs the scenario and the recipe's (or the task's) environment
settings, so ``minari.load_dataset(id).recover_environment()`` reset with an episode's seed and
stepped with its actions flies that episode again: the same observations, rewards and end
(tested). Replays are exact for datasets recorded without exploration noise; with noise the
other followers flew noisy actions too, which the recovered environment (the adaptive SMC
flying them) does not."""

from __future__ import annotations

import contextlib
import os
import re
import warnings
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
    steps = shoal.Scenario(scenario).control_steps  # FormationTask.scenario_steps
    env_id, kwargs = _env(scenario, recipe)
    with _minari_root(tmp / "minari"), warnings.catch_warnings():
        # Gymnasium calls a task id of an older version (bench-ocean-v2) "out of date".
        warnings.filterwarnings("ignore", "The environment .* is out of date", DeprecationWarning)
        env = gymnasium.make(env_id, max_episode_steps=steps, **kwargs)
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
                description=f"adaptive_smc flying follower_0 of {_what(scenario, recipe)} "
                f"({env_id}); episode i is multi-agent episode i's follower_0",
            )
        finally:
            env.close()


def _env(scenario: str, recipe: Any) -> tuple[str, dict[str, Any]]:
    """The Gymnasium id and ``make`` arguments of the view's environment: a task's own id (its
    registered kwargs: scenario and environment settings) with the recipe's controller state,
    else ``shoal/Formation-v1`` with the scenario and the recipe's observation."""
    task = getattr(recipe, "task", None)
    if task is not None:
        from shoal.tasks import get

        return get(task).gym_id, {"controller_state": bool(recipe.controller_state)}
    obs_kwargs = recipe.task_kwargs() if recipe is not None else {}
    return "shoal/Formation-v1", {"scenario": str(scenario), **obs_kwargs}


def _what(scenario: str, recipe: Any) -> str:
    task = getattr(recipe, "task", None)
    return f"task {task} (scenario {scenario!r})" if task else f"scenario {scenario!r}"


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
    recipe = {k: kwargs[k] for k in ("observation_version", "controller_state") if k in kwargs}
    task = _task_of(spec.id if spec is not None else None)
    if task is not None:
        recipe["task"] = task
    meta = {
        "format": "minari",
        "controller": ds.storage.metadata.get("algorithm_name"),
        "scenario": kwargs.get("scenario", "paper"),
        "recipe": recipe,
        "dataset_id": ds.id,
        "seeds": [int(e["seed"]) for e in episodes],
        "agents": ["follower_0"],
        "path": str(data),
    }
    return meta, episodes


def _task_of(env_id: str | None) -> str | None:
    """The bench task whose Gymnasium id ``env_id`` is, None for any other."""
    from shoal.tasks import TASKS

    return next((t.name for t in TASKS.values() if t.gym_id == env_id), None)


def minari_id(
    controller: str, minari_dataset: bool, scenario: str = "paper", recipe: Any = None
) -> str | None:
    """The Minari view's id, None when there is none: the view is the adaptive SMC's (the
    expert of DAgger and of every env's info); other controllers get the multi-agent format
    only. One id per scenario or task, in the namespace ``shoal`` (a dataset's folder stays
    ``minari/shoal/<name>-v1/``), ending in the controller:

    - a bench task (``--task``): ``shoal/bench-<task>-adaptive-smc-v1``
      (``shoal/bench-ocean-v2-adaptive-smc-v1``);
    - a preset scenario: ``shoal/<preset>-adaptive-smc-v1`` (``shoal/ocean-adaptive-smc-v1``,
      ``shoal/paper-adaptive-smc-v1``);
    - a scenario file: ``shoal/file-<its name without .toml>-adaptive-smc-v1`` (characters
      other than ASCII letters, digits, ``-`` and ``_`` as ``-``)."""
    if not (minari_dataset and controller == "adaptive_smc"):
        return None
    import shoal

    name = controller.replace("_", "-")
    task = getattr(recipe, "task", None)
    scenario = str(scenario)
    if task is not None:
        where = f"bench-{task}"
    elif scenario in shoal.scenario_presets():
        where = scenario
    else:
        stem = re.sub(r"[^-\w]+", "-", Path(scenario).stem, flags=re.ASCII).strip("-")
        where = f"file-{stem or 'scenario'}"
    return f"shoal/{where}-{name}-v1"
