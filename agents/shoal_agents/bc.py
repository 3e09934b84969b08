"""Behaviour cloning: an MLP policy (torch) fitted to an expert dataset, optionally refined with
DAgger — the learner flies, the adaptive SMC's ``expert_action`` (available for every state the
learner visits) labels what it sees, and the aggregate is refitted."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal_agents.dataset import load


def _mlp(obs_dim: int, act_dim: int, hidden: list[int]):
    import torch

    layers: list[Any] = []
    last = obs_dim
    for h in hidden:
        layers += [torch.nn.Linear(last, h), torch.nn.Tanh()]
        last = h
    layers += [torch.nn.Linear(last, act_dim), torch.nn.Tanh()]
    return torch.nn.Sequential(*layers)


def _rollout_labels(act, scenario: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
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
        if task.outcome(a)["terminated"][0]:
            break
    return np.concatenate(xs), np.concatenate(ys)


def train_bc(
    dataset: Path, out: Path, *, epochs: int = 30, hidden: tuple[int, ...] = (256, 256),
    lr: float = 1e-3, batch_size: int = 1024, seed: int = 0, dagger: int = 0,
    dagger_episodes: int = 4, dagger_epochs: int = 15,
) -> dict[str, Any]:  # fmt: skip
    """Fit (observation → expert action) over every follower of every episode, then run
    `dagger` DAgger rounds of `dagger_episodes` learner episodes each; save `out`."""
    import torch

    meta, episodes = load(dataset)
    if dagger and meta["controller"] != "adaptive_smc":
        raise ValueError("DAgger labels states with the adaptive SMC: use an adaptive_smc dataset")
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
    for round_ in range(dagger):
        for k in range(dagger_episodes):
            # Learner episodes on seeds of their own, away from the dataset's and evaluation's.
            nx, ny = _rollout_labels(act, meta["scenario"], 1_000_000 + 1000 * round_ + k)
            x, y = np.concatenate([x, nx]), np.concatenate([y, ny])
        fit(x, y, dagger_epochs)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "state_dict": net.state_dict(),
        "obs_dim": x.shape[1],
        "act_dim": y.shape[1],
        "hidden": list(hidden),
        "obs_mean": mean,
        "obs_std": std,
        "dataset": meta["controller"],
        "losses": losses,
        "dagger": dagger,
    }
    torch.save(blob, out)
    return {"samples": len(x), "losses": losses, "bc_epochs": bc_epochs, "out": str(out)}


def bc_act(path: Path):
    """The act function of a saved BC policy: observations (n, D) → actions (n, A)."""
    import torch

    blob = torch.load(path, weights_only=False)
    net = _mlp(blob["obs_dim"], blob["act_dim"], blob["hidden"])
    net.load_state_dict(blob["state_dict"])
    net.eval()
    mean, std = blob["obs_mean"], blob["obs_std"]

    def act(obs: NDArray[np.float32]) -> NDArray[np.float32]:
        with torch.no_grad():
            z = torch.tensor((obs - mean) / std, dtype=torch.float32)
            return net(z).numpy().astype(np.float32)

    return act
