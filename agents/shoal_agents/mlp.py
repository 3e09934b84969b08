"""The MLP follower every torch trainer of shoal-agents shares (behaviour cloning and the
native PPO/MAPPO): the observation standardised by statistics of the data it learned from, an
MLP, the action clipped to [−1, 1] — one torch module, so what is evaluated is what exports to
ONNX.

The standardisation cannot blow up a feature that is constant in the data (a depth entry of
a scenario that never changes depth, a slot of the controller state a mode does not use): each
standard deviation is floored (``STD_FLOOR`` in the observation's own units, the same for every
entry) and the standardised values are clipped to ±``CLIP`` (as SB3's ``VecNormalize`` clips).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: The smallest standard deviation an observation value is divided by (its own units).
STD_FLOOR = 0.05
#: Standardised observations are clipped to ±CLIP.
CLIP = 10.0


class RunningStats:
    """Running mean and variance of batches of vectors (Chan et al.'s parallel update), in
    float64: the observation statistics of an on-policy learner."""

    def __init__(self, dim: int) -> None:
        self.mean = np.zeros(dim)
        self.var = np.ones(dim)
        self.count = 0.0
        #: Statistics given once (a behaviour-cloned policy's), which updates leave alone.
        self.frozen = False
        self.given_std = np.ones(dim)

    @classmethod
    def fixed(cls, mean: NDArray[Any], std: NDArray[Any]) -> RunningStats:
        """Frozen statistics: this mean and standard deviation, whatever ``update`` sees."""
        s = cls(len(mean))
        s.mean = np.asarray(mean, dtype=np.float64)
        s.given_std = np.asarray(std, dtype=np.float64)
        s.var = s.given_std**2
        s.count = 1.0
        s.frozen = True
        return s

    def update(self, x: NDArray[Any]) -> None:
        if self.frozen:
            return
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.mean.size)
        n = len(x)
        if n == 0:
            return
        m, v = x.mean(0), x.var(0)
        total = self.count + n
        delta = m - self.mean
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + v * n + delta**2 * self.count * n / total) / total
        self.count = total

    def std(self, floor: float = STD_FLOOR) -> NDArray[np.float64]:
        """The standard deviations, floored (frozen statistics: as they were given)."""
        if self.frozen:
            return self.given_std
        return np.maximum(np.sqrt(self.var), floor)


def standardisation(
    x: NDArray[Any], floor: float = STD_FLOOR
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(mean, floored std) of the rows of ``x``."""
    x = np.asarray(x, dtype=np.float64)
    return x.mean(0), np.maximum(x.std(0), floor)


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int], out_tanh: bool = False) -> Any:
    """tanh MLP ``in_dim`` → ``hidden`` → ``out_dim`` (a tanh output with ``out_tanh``)."""
    import torch

    layers: list[Any] = []
    last = in_dim
    for h in hidden:
        layers += [torch.nn.Linear(last, h), torch.nn.Tanh()]
        last = h
    layers.append(torch.nn.Linear(last, out_dim))
    if out_tanh:
        layers.append(torch.nn.Tanh())
    return torch.nn.Sequential(*layers)


def follower_module(net: Any, mean: NDArray[Any], std: NDArray[Any]) -> Any:
    """``net`` behind the standardisation (clipped to ±CLIP) and in front of the clip of the
    action to [−1, 1]: observation (n, obs_dim) float32 → action (n, A) float32."""
    import torch

    class Follower(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net
            self.register_buffer("mean", torch.as_tensor(np.asarray(mean), dtype=torch.float32))
            self.register_buffer("std", torch.as_tensor(np.asarray(std), dtype=torch.float32))

        def forward(self, obs: Any) -> Any:
            z = torch.clamp((obs - self.mean) / self.std, -CLIP, CLIP)
            return torch.clamp(self.net(z), -1.0, 1.0)

    return Follower().eval()


def stacked_module(net: Any, mean: NDArray[Any], std: NDArray[Any], frames: int) -> Any:
    """A policy with memory: ``net`` acts on the last ``frames`` observations (oldest first),
    standardised as ``follower_module`` does (``mean``/``std`` of the stacked vector). Its
    forward is (observation (n, D), memory (n, (frames − 1) D)) → (action (n, A), the next
    memory); the memory starts at zeros (the frames before the episode's first)."""
    import torch

    class Stacked(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net
            self.register_buffer("mean", torch.as_tensor(np.asarray(mean), dtype=torch.float32))
            self.register_buffer("std", torch.as_tensor(np.asarray(std), dtype=torch.float32))

        def forward(self, obs: Any, memory: Any) -> tuple[Any, Any]:
            stack = torch.cat([memory, obs], dim=-1)
            z = torch.clamp((stack - self.mean) / self.std, -CLIP, CLIP)
            action = torch.clamp(self.net(z), -1.0, 1.0)
            return action, stack[..., obs.shape[-1] :]

    return Stacked().eval()


def stack_frames(obs: NDArray[Any], frames: int) -> NDArray[Any]:
    """Observations (T, ..., D) of one episode → (T, ..., frames · D): each row the last
    ``frames`` observations, oldest first, zeros before the first (what ``stacked_module``'s
    memory holds)."""
    if frames == 1:
        return obs
    pad = np.zeros((frames - 1, *obs.shape[1:]), obs.dtype)
    full = np.concatenate([pad, obs])
    return np.concatenate([full[k : k + len(obs)] for k in range(frames)], axis=-1)


class MemoryAct:
    """A stacked (memory) module as a stateful act function: each call advances the memory of
    the rows it is given; ``reset`` starts a new episode (zeros)."""

    def __init__(self, module: Any, obs_dim: int, frames: int) -> None:
        self.module = module
        self.width = (frames - 1) * obs_dim
        self.memory: NDArray[np.float32] | None = None

    def reset(self, _seed: int | None = None) -> None:
        self.memory = None

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        import torch

        x = np.asarray(obs, dtype=np.float32).reshape(-1, obs.shape[-1])
        if self.memory is None or len(self.memory) != len(x):
            self.memory = np.zeros((len(x), self.width), np.float32)
        with torch.no_grad():
            a, m = self.module(torch.as_tensor(x), torch.as_tensor(self.memory))
        self.memory = m.numpy().astype(np.float32)
        return a.numpy().astype(np.float32)


def act_function(module: Any) -> Any:
    """``module`` as an act function: float32 observations (n, obs_dim) → actions (n, A)."""
    import torch

    def act(obs: NDArray[np.float32]) -> NDArray[np.float32]:
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
            return module(x).numpy().astype(np.float32)

    return act
