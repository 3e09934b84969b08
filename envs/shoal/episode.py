"""Record an episode of a world: the series the figures and reports are drawn from."""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from shoal._core import World
from shoal.kinematics import inertial_velocity

Array = NDArray[np.float64]


@dataclass
class Recording:
    """Series of env 0, sampled at reset and after every control step (K + 1 samples)."""

    time: Array  # (K+1,)
    position: Array  # (K+1, V, 3)
    attitude: Array  # (K+1, V, 3)
    velocity: Array  # (K+1, V, 3) inertial
    reference: Array  # (K+1, V, 6) η_d (followers: their slots)
    reference_rate: Array  # (K+1, V, 6) η̇_d
    sigma: Array  # (K+1, V, 6) sliding variable at the command that led to the sample
    u1: Array  # (K+1, V, 6)
    u2: Array  # (K+1, V, 6)
    command: Array  # (K+1, V, action_dim)
    status: int

    @property
    def position_error(self) -> Array:
        """Slot / path position error (K+1, V, 3)."""
        return self.position - self.reference[..., :3]

    @property
    def velocity_error(self) -> Array:
        """Inertial velocity error against the slot / path velocity (K+1, V, 3)."""
        return self.velocity - self.reference_rate[..., :3]


def record(world: World, steps: int, actions: Array | None = None, desc: str = "") -> Recording:
    """Step env 0 of `world` (already reset) `steps` times and record it.

    ``actions`` (num_envs, vehicles, action_dim) is sent every step (it matters only for
    external vehicles); zeros by default. Stops early if the env is flagged.
    """
    if actions is None:
        actions = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    n, a = world.num_vehicles, world.action_dim
    out = {
        "time": np.zeros(steps + 1),
        "position": np.zeros((steps + 1, n, 3)),
        "attitude": np.zeros((steps + 1, n, 3)),
        "velocity": np.zeros((steps + 1, n, 3)),
        "reference": np.zeros((steps + 1, n, 6)),
        "reference_rate": np.zeros((steps + 1, n, 6)),
        "sigma": np.zeros((steps + 1, n, 6)),
        "u1": np.zeros((steps + 1, n, 6)),
        "u2": np.zeros((steps + 1, n, 6)),
        "command": np.zeros((steps + 1, n, a)),
    }

    def sample(k: int, state: dict[str, NDArray[np.float64]]) -> None:
        out["time"][k] = state["time"][0]
        out["position"][k] = state["position"][0]
        out["attitude"][k] = state["attitude"][0]
        out["velocity"][k] = inertial_velocity(state["attitude"][0], state["body_velocity"][0])
        refs = world.references()
        out["reference"][k] = refs["eta"][0]
        out["reference_rate"][k] = refs["eta_dot"][0]
        info = world.control_info()
        for key in ("sigma", "u1", "u2", "command"):
            out[key][k] = info[key][0]

    sample(0, world.state())
    last = steps
    status = 0
    bar = tqdm(range(steps), desc=desc, unit="step", leave=False, disable=not sys.stderr.isatty())
    for k in bar:
        state = world.step(actions)
        sample(k + 1, state)
        if state["status"][0] != 0:
            status = int(state["status"][0])
            last = k + 1
            break
    return Recording(**{key: v[: last + 1] for key, v in out.items()}, status=status)
