"""Behaviour cloning: an MLP policy (torch, ``shoal_agents.mlp``) fitted to an expert dataset,
optionally refined with DAgger — the learner flies, the adaptive SMC's ``expert_action``
(defined in every state the learner visits) labels what it sees, and the aggregate is refitted.

What makes the expert imitable (docs/agents.md, "Behaviour cloning", measured there): the
labels are the expert's *clean* actions in states its noisy flights visited (the dataset's
``Recipe.noise``, DART), the observation holds the follower's own controller state when the
expert's command depends on it (``controller_state``: the adaptive SMC's ∫ε and f̃), and the
standardisation floors every standard deviation (a feature constant in the data does not blow
up off it).

The dataset is either view that ``shoal-agents dataset`` writes: the multi-agent format (every
follower of every episode, numpy only) or the Minari view (follower_0). A saved policy is a
``torch.save`` of tensors, numbers, strings, lists and dicts only — loaded back with
``torch.load(weights_only=True)``, which unpickles nothing else — and records its task (the
scenario, absolute actions, the observation's version and controller state).
"""

from __future__ import annotations

import logging
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal_agents.dataset import load, load_minari
from shoal_agents.files import atomic_write
from shoal_agents.mlp import (
    STD_FLOOR,
    MemoryAct,
    act_function,
    follower_module,
    mlp,
    stack_frames,
    stacked_module,
    standardisation,
)
from shoal_agents.policies import LEGACY_OBSERVATION_VERSION, ActFn, Policy

log = logging.getLogger(__name__)

FORMAT = "shoal-agents.bc/2"
#: Policies saved before the observation had versions (format 1) read as version 1.
LEGACY_FORMATS = ("shoal-agents.bc/1",)
VIEWS = ("auto", "multiagent", "minari")
#: DAgger's learner episodes: environment seeds from here on, in the training range (0–999 999)
#: and away from the datasets' usual seeds and the validation seeds.
DAGGER_SEEDS = 500_000


def dataset_task(meta: dict[str, Any]) -> dict[str, Any]:
    """The observation arguments a dataset was recorded with (its recipe); a dataset that
    records none was written before recipes, with the observation of version 1."""
    recipe = meta.get("recipe") or {}
    return {
        "observation_version": int(recipe.get("observation_version",
                                              LEGACY_OBSERVATION_VERSION)),
        "controller_state": bool(recipe.get("controller_state", False)),
    }  # fmt: skip


def _rollout_labels(
    act: ActFn, scenario: str, seed: int, task_kwargs: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray]:
    """Fly every follower with ``act`` for one episode (environment seed ``seed``); return
    (observations (T, L, D), the expert's actions in them (T, L, A))."""
    from shoal.formation import FormationTask
    from shoal.tasks import world_seed

    task = FormationTask(scenario=scenario, num_envs=1, learned="all", **task_kwargs)
    task.reset([world_seed(seed)])
    if hasattr(act, "reset"):
        act.reset()
    xs, ys = [], []
    for _ in range(task.max_episode_steps):
        obs = task.observations()[0]
        xs.append(obs)
        ys.append(task.expert_actions()[0])
        a = np.asarray(act(obs), dtype=np.float64)[None]
        task.step(a)
        if task.outcome()["terminated"][0]:
            break
    return np.stack(xs), np.stack(ys)


def load_dataset(path: Path, view: str = "auto") -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(metadata, episodes) of either view of a dataset. ``auto``: the multi-agent format if
    ``path`` holds one, else the Minari view."""
    if view not in VIEWS:
        raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
    path = Path(path)
    if not path.exists():
        raise ValueError(f"dataset {path} does not exist")
    if view == "minari":
        return load_minari(path)
    if view == "auto" and not (path / "multiagent").is_dir() and path.name != "multiagent":
        try:
            return load_minari(path)
        except ValueError:
            pass  # not a Minari dataset either: load()'s error says what is missing
    return load(path)


def _check_finite(dataset: Path, meta: dict[str, Any], episodes: list[dict[str, Any]]) -> None:
    """A ``ValueError`` naming the first episode whose observations or actions are missing, not
    numbers, or not finite (a NaN trains a NaN policy)."""
    seeds: list[Any] = meta["seeds"] if isinstance(meta.get("seeds"), list) else []
    for i, ep in enumerate(episodes):
        which = f"episode {i}" + (f" (seed {seeds[i]})" if i < len(seeds) else "")
        for key, ndim in (("observations", 3), ("actions", 3), ("expert_actions", 3)):
            a = ep.get(key)
            if a is None and key == "expert_actions":
                continue  # a dataset written before labels were recorded: its actions are
            if not (isinstance(a, np.ndarray) and a.dtype.kind in "fiu" and a.ndim == ndim):
                raise ValueError(f"dataset {dataset}: {which} has no {ndim}-d numeric {key}")
            if not np.isfinite(a).all():
                raise ValueError(f"dataset {dataset}: {which} has non-finite {key} (NaN or "
                                 "inf): nothing trained")  # fmt: skip
        labels = ep.get("expert_actions", ep["actions"])
        if len(ep["observations"]) != len(ep["actions"]) + 1 or len(labels) != len(ep["actions"]):
            raise ValueError(f"dataset {dataset}: {which} has {len(ep['observations'])} "
                             f"observations for {len(ep['actions'])} actions and "
                             f"{len(labels)} labels (expected one observation more)")  # fmt: skip


def train_bc(
    dataset: Path, out: Path, *, epochs: int = 30, hidden: tuple[int, ...] = (256, 256),
    lr: float = 1e-3, batch_size: int = 1024, seed: int = 0, dagger: int = 0,
    dagger_episodes: int = 4, dagger_epochs: int = 15, view: str = "auto",
    std_floor: float = STD_FLOOR, frames: int = 1,
) -> dict[str, Any]:  # fmt: skip
    """Fit (observation → the expert's clean action) over every follower of every episode of
    ``dataset`` (``view``: see ``load_dataset``), then run ``dagger`` DAgger rounds of
    ``dagger_episodes`` learner episodes each (the learner flies every follower on training
    seeds, the adaptive SMC labels each state, the aggregate is refitted for
    ``dagger_epochs``); save ``out``. Raises ``ValueError`` for bad arguments or an unreadable
    dataset. ``frames`` > 1: a policy with memory, acting on its last ``frames`` observations
    (``shoal_agents.mlp.stacked_module``)."""
    for name, value, low in (("epochs", epochs, 1), ("batch_size", batch_size, 1),
                             ("frames", frames, 1),
                             ("dagger", dagger, 0), ("dagger_episodes", dagger_episodes, 1),
                             ("dagger_epochs", dagger_epochs, 1)):  # fmt: skip
        if not (isinstance(value, int) and value >= low):
            raise ValueError(f"{name} must be an int ≥ {low}, got {value!r}")
    if not (isinstance(std_floor, int | float) and std_floor > 0):
        raise ValueError(f"std_floor must be a number > 0, got {std_floor!r}")
    meta, episodes = load_dataset(dataset, view)
    if not episodes:
        raise ValueError(f"dataset {dataset} has no episodes")
    if dagger and meta.get("controller") != "adaptive_smc":
        raise ValueError("DAgger labels states with the adaptive SMC: use an adaptive_smc dataset")
    _check_finite(dataset, meta, episodes)
    import torch

    obs_task = dataset_task(meta)
    obs_dim = int(episodes[0]["observations"].shape[-1])
    x = np.concatenate([stack_frames(ep["observations"][:-1], frames).reshape(-1, frames * obs_dim)
                        for ep in episodes])  # fmt: skip
    y = np.concatenate([ep.get("expert_actions", ep["actions"]).reshape(-1, ep["actions"].shape[-1])
                        for ep in episodes])  # fmt: skip
    mean, std = standardisation(x, std_floor)
    torch.manual_seed(seed)
    net = mlp(x.shape[1], y.shape[1], list(hidden), out_tanh=True)
    gen = torch.Generator().manual_seed(seed)
    losses: list[float] = []

    def fit(x: np.ndarray, y: np.ndarray, n_epochs: int) -> None:
        # Adam with a cosine-annealed learning rate, restarted for each fit (DAgger refits
        # the aggregate from the current weights).
        opt = torch.optim.Adam(net.parameters(), lr=lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, n_epochs)
        module = follower_module(net, mean, std)  # a stacked policy's net on stacked rows
        xt = torch.tensor(x, dtype=torch.float32)
        yt = torch.tensor(y, dtype=torch.float32)
        for _ in range(n_epochs):
            perm = torch.randperm(len(xt), generator=gen)
            total = 0.0
            for i in range(0, len(xt), batch_size):
                idx = perm[i : i + batch_size]
                loss = torch.nn.functional.mse_loss(module(xt[idx]), yt[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.detach().item() * len(idx)
            sched.step()
            losses.append(total / len(xt))

    act: Any = (act_function(follower_module(net, mean, std)) if frames == 1 else
                MemoryAct(stacked_module(net, mean, std, frames), obs_dim, frames))  # fmt: skip
    fit(x, y, epochs)
    bc_epochs = len(losses)
    log.info("behaviour cloning: %d samples, loss %.4g → %.4g", len(x), losses[0], losses[-1])
    for round_ in range(dagger):
        for k in range(dagger_episodes):
            s = DAGGER_SEEDS + 1000 * round_ + k
            nx, ny = _rollout_labels(act, meta["scenario"], s, obs_task)
            nx = stack_frames(nx, frames).reshape(-1, frames * obs_dim)
            x, y = np.concatenate([x, nx]), np.concatenate([y, ny.reshape(-1, y.shape[1])])
        fit(x, y, dagger_epochs)
        log.info("DAgger round %d: %d samples, loss %.4g", round_ + 1, len(x), losses[-1])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "format": FORMAT,
        "state_dict": net.state_dict(),
        "obs_dim": obs_dim,
        "frames": int(frames),
        "act_dim": int(y.shape[1]),
        "hidden": [int(h) for h in hidden],
        "obs_mean": torch.tensor(mean, dtype=torch.float64),
        "obs_std": torch.tensor(std, dtype=torch.float64),
        "dataset": str(meta.get("controller")),
        "view": str(meta.get("format")),
        "recipe": {k: v for k, v in (meta.get("recipe") or {}).items()},
        "task": {"scenario": str(meta["scenario"]), "action_mode": "absolute", **obs_task},
        "losses": [float(v) for v in losses],
        "dagger": int(dagger),
        "samples": len(x),
    }
    atomic_write(out, lambda f: torch.save(blob, f))
    return {"samples": len(x), "losses": losses, "bc_epochs": bc_epochs, "out": str(out)}


def read_torch(path: Path) -> dict[str, Any]:
    """A ``.pt`` of shoal-agents (bc's, the native PPO's), read with
    ``torch.load(weights_only=True)``, which unpickles nothing but tensors and plain data;
    ``ValueError`` (one line) if it is not such a file."""
    import torch

    path = Path(path)
    try:
        blob = torch.load(path, weights_only=True, map_location="cpu")
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"{path} is not a policy saved by shoal-agents bc or train "
                         f"(torch.load with weights_only=True: {first})") from None  # fmt: skip
    if not isinstance(blob, dict):
        raise ValueError(f"{path} is not a policy saved by shoal-agents bc or train")
    return blob


def network(blob: dict[str, Any]) -> Any:
    """The MLP of a behaviour-cloned policy's record, its weights loaded."""
    frames = int(blob.get("frames", 1))
    net = mlp(frames * int(blob["obs_dim"]), blob["act_dim"], blob["hidden"], out_tanh=True)
    net.load_state_dict(blob["state_dict"])
    return net.eval()


def load_bc(path: Path, blob: dict[str, Any] | None = None) -> Policy:
    """A behaviour-cloned policy (``blob``: its record, already read by ``read_torch``);
    ``ValueError`` (one line) if the file is not one."""
    path = Path(path)
    blob = read_torch(path) if blob is None else blob
    fmt = blob.get("format")
    if fmt != FORMAT and fmt not in LEGACY_FORMATS:
        raise ValueError(f"{path} is not a policy saved by shoal-agents bc or train "
                         f"(no {FORMAT!r} record)")  # fmt: skip
    frames = int(blob.get("frames", 1))
    obs_dim = int(blob["obs_dim"])
    net = network(blob)
    task = dict(blob.get("task", {}))
    mean, std = blob["obs_mean"].numpy(), blob["obs_std"].numpy()
    if fmt in LEGACY_FORMATS:
        task.setdefault("observation_version", LEGACY_OBSERVATION_VERSION)
        module = _legacy_module(net, mean, std)
    elif frames > 1:
        module = stacked_module(net, mean, std, frames)
        act = MemoryAct(module, obs_dim, frames)
        return Policy(f"bc:{path.name}", act=act, task=task, task_source="model",
                      obs_dim=obs_dim, action_dim=int(blob["act_dim"]), module=module,
                      reset=act.reset, memory_dim=(frames - 1) * obs_dim)  # fmt: skip
    else:
        module = follower_module(net, mean, std)
    return Policy(f"bc:{path.name}", act=act_function(module), task=task, task_source="model",
                  obs_dim=obs_dim, action_dim=int(blob["act_dim"]), module=module)  # fmt: skip


def _legacy_module(net: Any, mean: NDArray[Any], std: NDArray[Any]) -> Any:
    """A format-1 policy as it was evaluated: standardised without a floor or a clip."""
    import torch

    class Legacy(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net
            self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
            self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))

        def forward(self, obs: Any) -> Any:
            return self.net((obs - self.mean) / self.std)

    return Legacy().eval()
