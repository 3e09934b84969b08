"""Behaviour cloning: an MLP policy (torch) fitted to an expert dataset, optionally refined with
DAgger — the learner flies, the adaptive SMC's ``expert_action`` (available for every state the
learner visits) labels what it sees, and the aggregate is refitted.

The dataset is either view that ``shoal-agents dataset`` writes: the multi-agent format (every
follower of every episode, numpy only) or the Minari view (follower_0). A saved policy is a
``torch.save`` of tensors, numbers, strings, lists and dicts only — loaded back with
``torch.load(weights_only=True)``, which unpickles nothing else — and records its task (the
scenario, absolute actions).
"""

from __future__ import annotations

import logging
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal_agents.dataset import load, load_minari
from shoal_agents.policies import ActFn, Policy

log = logging.getLogger(__name__)

FORMAT = "shoal-agents.bc/1"
VIEWS = ("auto", "multiagent", "minari")


def _mlp(obs_dim: int, act_dim: int, hidden: list[int]) -> Any:
    import torch

    layers: list[Any] = []
    last = obs_dim
    for h in hidden:
        layers += [torch.nn.Linear(last, h), torch.nn.Tanh()]
        last = h
    layers += [torch.nn.Linear(last, act_dim), torch.nn.Tanh()]
    return torch.nn.Sequential(*layers)


def _rollout_labels(act: ActFn, scenario: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Fly every follower with `act` for one episode; return (observations, expert actions)."""
    from shoal.formation import FormationTask

    task = FormationTask(scenario=scenario, num_envs=1, learned="all")
    task.reset([seed])
    xs, ys = [], []
    for _ in range(task.max_episode_steps):
        obs = task.observations()[0]
        xs.append(obs)
        ys.append(task.expert_actions()[0])
        a = np.asarray(act(obs), dtype=np.float64)[None]
        task.step(a)
        if task.outcome()["terminated"][0]:
            break
    return np.concatenate(xs), np.concatenate(ys)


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
        for key, ndim in (("observations", 3), ("actions", 3)):
            a = ep.get(key)
            if not (isinstance(a, np.ndarray) and a.dtype.kind in "fiu" and a.ndim == ndim):
                raise ValueError(f"dataset {dataset}: {which} has no {ndim}-d numeric {key}")
            if not np.isfinite(a).all():
                raise ValueError(f"dataset {dataset}: {which} has non-finite {key} (NaN or "
                                 "inf): nothing trained")  # fmt: skip
        if len(ep["observations"]) != len(ep["actions"]) + 1:
            raise ValueError(f"dataset {dataset}: {which} has {len(ep['observations'])} "
                             f"observations for {len(ep['actions'])} actions (expected one "
                             "more)")  # fmt: skip


def train_bc(
    dataset: Path, out: Path, *, epochs: int = 30, hidden: tuple[int, ...] = (256, 256),
    lr: float = 1e-3, batch_size: int = 1024, seed: int = 0, dagger: int = 0,
    dagger_episodes: int = 4, dagger_epochs: int = 15, view: str = "auto",
) -> dict[str, Any]:  # fmt: skip
    """Fit (observation → expert action) over every follower of every episode of ``dataset``
    (``view``: see ``load_dataset``), then run ``dagger`` DAgger rounds of
    ``dagger_episodes`` learner episodes each; save ``out``. Raises ``ValueError`` for bad
    arguments or an unreadable dataset."""
    for name, value, low in (("epochs", epochs, 1), ("batch_size", batch_size, 1),
                             ("dagger", dagger, 0), ("dagger_episodes", dagger_episodes, 1),
                             ("dagger_epochs", dagger_epochs, 1)):  # fmt: skip
        if not (isinstance(value, int) and value >= low):
            raise ValueError(f"{name} must be an int ≥ {low}, got {value!r}")
    meta, episodes = load_dataset(dataset, view)
    if not episodes:
        raise ValueError(f"dataset {dataset} has no episodes")
    if dagger and meta.get("controller") != "adaptive_smc":
        raise ValueError("DAgger labels states with the adaptive SMC: use an adaptive_smc dataset")
    _check_finite(dataset, meta, episodes)
    import torch

    x = np.concatenate([ep["observations"][:-1].reshape(-1, ep["observations"].shape[-1])
                        for ep in episodes])  # fmt: skip
    y = np.concatenate([ep["actions"].reshape(-1, ep["actions"].shape[-1]) for ep in episodes])
    mean, std = x.mean(0), x.std(0) + 1e-6
    torch.manual_seed(seed)
    net = _mlp(x.shape[1], y.shape[1], list(hidden))
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    losses: list[float] = []

    def fit(x: np.ndarray, y: np.ndarray, n_epochs: int) -> None:
        xt = torch.tensor((x - mean) / std, dtype=torch.float32)
        yt = torch.tensor(y, dtype=torch.float32)
        for _ in range(n_epochs):
            perm = torch.randperm(len(xt), generator=gen)
            total = 0.0
            for i in range(0, len(xt), batch_size):
                idx = perm[i : i + batch_size]
                loss = torch.nn.functional.mse_loss(net(xt[idx]), yt[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.detach().item() * len(idx)
            losses.append(total / len(xt))

    def act(obs: NDArray[np.float32]) -> NDArray[np.float32]:
        with torch.no_grad():
            return net(torch.tensor((obs - mean) / std, dtype=torch.float32)).numpy()

    fit(x, y, epochs)
    bc_epochs = len(losses)
    log.info("behaviour cloning: %d samples, loss %.4g → %.4g", len(x), losses[0], losses[-1])
    for round_ in range(dagger):
        for k in range(dagger_episodes):
            # Learner episodes on seeds of their own, away from the dataset's and evaluation's.
            nx, ny = _rollout_labels(act, meta["scenario"], 1_000_000 + 1000 * round_ + k)
            x, y = np.concatenate([x, nx]), np.concatenate([y, ny])
        fit(x, y, dagger_epochs)
        log.info("DAgger round %d: %d samples, loss %.4g", round_ + 1, len(x), losses[-1])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "format": FORMAT,
        "state_dict": net.state_dict(),
        "obs_dim": int(x.shape[1]),
        "act_dim": int(y.shape[1]),
        "hidden": [int(h) for h in hidden],
        "obs_mean": torch.tensor(mean, dtype=torch.float64),
        "obs_std": torch.tensor(std, dtype=torch.float64),
        "dataset": str(meta.get("controller")),
        "view": str(meta.get("format")),
        "task": {"scenario": str(meta["scenario"]), "action_mode": "absolute"},
        "losses": [float(v) for v in losses],
        "dagger": int(dagger),
    }
    torch.save(blob, out)
    return {"samples": len(x), "losses": losses, "bc_epochs": bc_epochs, "out": str(out)}


def load_bc(path: Path) -> Policy:
    """A saved BC policy, loaded with ``torch.load(weights_only=True)``; ``ValueError`` (one
    line) if the file is not one."""
    import torch

    path = Path(path)
    try:
        blob = torch.load(path, weights_only=True, map_location="cpu")
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"{path} is not a behaviour-cloned policy saved by shoal-agents bc "
                         f"(torch.load with weights_only=True: {first})") from None  # fmt: skip
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path} is not a behaviour-cloned policy saved by shoal-agents bc "
                         f"(no {FORMAT!r} record)")  # fmt: skip
    net = _mlp(blob["obs_dim"], blob["act_dim"], blob["hidden"])
    net.load_state_dict(blob["state_dict"])
    net.eval()
    mean = blob["obs_mean"].numpy()
    std = blob["obs_std"].numpy()

    def act(obs: NDArray[np.float32]) -> NDArray[np.float32]:
        with torch.no_grad():
            z = torch.tensor((obs - mean) / std, dtype=torch.float32)
            return net(z).numpy().astype(np.float32)

    class Normalised(torch.nn.Module):
        """``act`` as one module: the observation standardised, then the network."""

        def __init__(self) -> None:
            super().__init__()
            self.net = net
            self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
            self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))

        def forward(self, obs: Any) -> Any:
            return self.net((obs - self.mean) / self.std)

    return Policy(f"bc:{path.name}", act=act, task=dict(blob.get("task", {})),
                  task_source="model", obs_dim=int(blob["obs_dim"]),
                  action_dim=int(blob["act_dim"]), module=Normalised().eval())  # fmt: skip
