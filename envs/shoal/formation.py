"""The batched formation task every environment adapter shares.

`FormationTask` wraps one :class:`shoal.World` of ``num_envs`` envs and turns it into a
multi-agent learning problem for the *learned* followers: normalised actions in, body-frame
observations, rewards, terminations and infos out — all as arrays of shape
``(num_envs, num_learned, …)``. The Gymnasium env, the native vector env, the PettingZoo env and
the SB3 VecEnv are thin layers over it, so they cannot drift apart.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal._core import (
    ANALYTIC_KINDS,
    OBSERVATION_VERSIONS,
    REWARD_WEIGHTS,
    Scenario,
    World,
    observation_bounds,
    observation_layout,
)

F32 = np.float32
#: The analytic controllers a vehicle can be flown by (the core's ``ANALYTIC_KINDS``).
ANALYTIC = ANALYTIC_KINDS


@dataclass(frozen=True)
class TaskArgument:
    """Where one of ``FormationTask``'s arguments goes besides the task itself."""

    #: The Gymnasium and PettingZoo envs take it (``gym_env.TASK_ARGS``).
    env: bool
    #: A trained policy saves it: the task it was trained on (``policies.TASK_KEYS``).
    saved: bool = False
    #: Evaluation reuses it from the policy: what an observation or an action means; the
    #: randomisation, the episode length and the reward are the evaluation's own conditions
    #: (``policies.EVAL_TASK_KEYS``).
    meaning: bool = False


#: ``FormationTask``'s arguments but ``num_envs``, in the order a policy saves them: the one
#: table the envs' accepted keywords and a policy's saved and reused settings derive from
#: (tests/test_envs.py checks it against the signature).
TASK_ARGUMENTS: dict[str, TaskArgument] = {
    "scenario": TaskArgument(env=True, saved=True),
    "action_mode": TaskArgument(env=True, saved=True, meaning=True),
    "residual_scale": TaskArgument(env=True, saved=True, meaning=True),
    "observation_noise": TaskArgument(env=True, saved=True, meaning=True),
    "leader_delay": TaskArgument(env=True, saved=True, meaning=True),
    "max_episode_steps": TaskArgument(env=True, saved=True),
    "start_offset": TaskArgument(env=True, saved=True),
    "path_shift": TaskArgument(env=True, saved=True),
    "flow_speed": TaskArgument(env=True, saved=True),
    "disturbance_scale": TaskArgument(env=True, saved=True),
    "model_error": TaskArgument(env=True, saved=True),
    "observation_version": TaskArgument(env=True, saved=True, meaning=True),
    "controller_state": TaskArgument(env=True, saved=True, meaning=True),
    "reward_weights": TaskArgument(env=True, saved=True),
    "learned": TaskArgument(env=True),
    "others": TaskArgument(env=True),
    "reward_length": TaskArgument(env=True),
    "threads": TaskArgument(env=True),
    "expert": TaskArgument(env=False),
}


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (see the env docs); the defaults are the core's."""

    formation: float = REWARD_WEIGHTS["formation"]
    effort: float = REWARD_WEIGHTS["effort"]
    smoothness: float = REWARD_WEIGHTS["smoothness"]
    collision: float = REWARD_WEIGHTS["collision"]


def learned_names(learned: Sequence[str] | str) -> list[str] | str:
    """``learned`` as the adapters take it: ``"all"``, one follower's name, or a sequence of
    names → ``"all"`` or a list of names (a single name is not split into its letters)."""
    if isinstance(learned, str):
        return "all" if learned == "all" else [learned]
    try:
        return list(learned)
    except TypeError:
        raise TypeError(
            f"learned must be 'all', a follower's name or a list of names, got {learned!r}"
        ) from None


def check_seed(seed: Any, name: str = "seed") -> int:
    """A seed as an int ≥ 0 (NumPy's and the core's range); ``name`` says which one
    (``seed[2]`` for the third of a list)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise TypeError(f"{name} must be an int ≥ 0, got {type(seed).__name__} {seed!r}")
    if seed < 0:
        raise ValueError(f"{name} must be an int ≥ 0, got {seed}")
    return int(seed)


#: The core's largest episode length: "no limit of its own" (a wrapper truncates instead).
UNLIMITED_STEPS = 2**53
#: The info keys that come from a step (zero / False in a reset's info).
STEP_TERMS = ("reward_formation", "reward_effort", "reward_smoothness", "reward_collision")
STEP_FLAGS = ("collision", "out_of_workspace", "diverged")


class FormationTask:
    """Learned followers of a formation scenario, batched over ``num_envs`` envs.

    Arguments are documented in the environment classes (``FormationEnv``); every one is a
    keyword argument and unknown ones are an error there.
    """

    def __init__(
        self,
        *,
        scenario: str | os.PathLike[str] | Scenario = "paper",
        num_envs: int = 1,
        learned: Sequence[str] | str = ("follower_0",),
        others: str = "adaptive_smc",
        action_mode: str = "absolute",
        residual_scale: float = 0.5,
        max_episode_steps: int | None = None,
        observation_noise: float = 0.0,
        leader_delay: int = 0,
        start_offset: float = 0.0,
        path_shift: float = 0.0,
        flow_speed: tuple[float, float] | None = None,
        disturbance_scale: tuple[float, float] | None = None,
        model_error: tuple[float, float] | None = None,
        reward_weights: RewardWeights | dict[str, float] | None = None,
        observation_version: int = 2,
        controller_state: bool = False,
        reward_length: float | None = None,
        expert: bool = True,
        threads: int | None = None,
    ) -> None:
        if action_mode not in ("absolute", "residual"):
            raise ValueError(f"action_mode must be 'absolute' or 'residual', got {action_mode!r}")
        if others not in ANALYTIC:
            raise ValueError(f"others must be one of {ANALYTIC}, got {others!r}")
        for name, value in (
            ("residual_scale", residual_scale),
            ("observation_noise", observation_noise),
            ("start_offset", start_offset),
            ("path_shift", path_shift),
        ):
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number ≥ 0, got {value!r}")
        if not (isinstance(leader_delay, int) and leader_delay >= 0):
            raise ValueError(f"leader_delay must be an int ≥ 0, got {leader_delay!r}")
        if isinstance(observation_version, bool) or observation_version not in OBSERVATION_VERSIONS:
            raise ValueError(f"observation_version must be one of {OBSERVATION_VERSIONS}, got "
                             f"{observation_version!r}")  # fmt: skip
        if not isinstance(controller_state, bool):
            raise TypeError(f"controller_state must be a bool, got {controller_state!r}")
        if reward_length is not None and not (
            isinstance(reward_length, int | float) and not isinstance(reward_length, bool)
            and math.isfinite(reward_length) and reward_length > 0
        ):  # fmt: skip
            raise ValueError(f"reward_length must be a finite number > 0 (m), got "
                             f"{reward_length!r}")  # fmt: skip
        if not isinstance(expert, bool):
            raise TypeError(f"expert must be a bool, got {expert!r}")
        randomize = {
            "start_offset": float(start_offset),
            "path_shift": float(path_shift),
            "flow_speed": flow_speed,
            "disturbance": disturbance_scale,
            "model_error": model_error,
        }
        drawn: dict[str, float | list[float]] = {}
        for key, value in randomize.items():
            if value is None or value == 0.0:
                continue
            if isinstance(value, tuple | list):
                if len(value) != 2 or not all(isinstance(x, int | float) for x in value):
                    raise ValueError(f"{key} must be a (low, high) pair, got {value!r}")
                value = [float(x) for x in value]
            drawn[key] = value
        chosen = Scenario(scenario)
        # Per-episode randomisation is data: the chosen scenario with a [randomize] section.
        self.world = World(chosen.derive({"randomize": drawn}) if drawn else chosen, num_envs,
                           threads=threads)  # fmt: skip
        names = self.world.vehicle_names
        followers = names[1:]
        if not followers:
            raise ValueError(f"scenario {scenario!r} has no followers to learn")
        names_or_all = learned_names(learned)
        learned = list(followers) if names_or_all == "all" else list(names_or_all)
        if not learned or not all(isinstance(n, str) for n in learned):
            raise ValueError("learned must be 'all', a follower's name or a list of names")
        for name in learned:
            if name not in followers:
                raise ValueError(f"learned follower {name!r} is not one of {followers}")
        if len(set(learned)) != len(learned):
            raise ValueError(f"learned followers repeat: {learned}")
        for name in followers:
            self.world.set_controller(name, "external" if name in learned else others)
        self.learned = learned
        self.learned_idx = np.array([names.index(n) for n in learned])
        self.num_envs = num_envs
        self.num_learned = len(learned)
        self.action_mode = action_mode
        self.residual_scale = float(residual_scale)
        self.limit = self.world.action_limit
        self.action_dim = self.world.action_dim
        #: The scenario's duration in control steps: the default episode length.
        self.scenario_steps = round(self.world.duration / self.world.control_dt)
        self.max_episode_steps = (
            self.scenario_steps if max_episode_steps is None else max_episode_steps
        )
        if not (isinstance(self.max_episode_steps, int) and self.max_episode_steps >= 1):
            raise ValueError(f"max_episode_steps must be an int ≥ 1, got {max_episode_steps!r}")
        self.observation_noise = float(observation_noise)
        self.leader_delay = leader_delay
        if isinstance(reward_weights, dict):
            reward_weights = RewardWeights(**reward_weights)
        if reward_weights is not None and not isinstance(reward_weights, RewardWeights):
            raise TypeError(
                "reward_weights must be a shoal.formation.RewardWeights or a dict of its "
                f"fields, got {type(reward_weights).__name__}"
            )
        self.weights = reward_weights or RewardWeights()
        metrics = self.world.scenario.metrics
        self.score_length = metrics["score_length"]
        self.collision_distance = metrics["collision_distance"]
        extras = self.world.observation_extras  # the acoustic packet's age, when heard
        self.observation_version = int(observation_version)
        self.controller_state = controller_state
        self.obs_low, self.obs_high = observation_bounds(self.action_dim, extras,
                                                         controller_state)  # fmt: skip
        self.obs_dim = len(self.obs_low)
        w = self.weights
        self._task_config: dict[str, Any] = {
            "residual_scale": self.residual_scale if action_mode == "residual" else None,
            "observation_noise": self.observation_noise,
            "leader_delay": leader_delay,
            "weights": (w.formation, w.effort, w.smoothness, w.collision),
            "expert": expert,
            "observation_version": self.observation_version,
            "controller_state": controller_state,
            "reward_length": None if reward_length is None else float(reward_length),
        }
        # The task runs in the core: one call per step gives every output below.
        self.world.configure_task(
            self.learned_idx.tolist(), max_episode_steps=self.max_episode_steps,
            **self._task_config,
        )  # fmt: skip
        lo, hi = (np.asarray(b, dtype=np.float64) for b in self.world.workspace)
        self._centre = (lo + hi) / 2
        half = (hi - lo) / 2
        per_vehicle = np.concatenate([half, np.full(3, 10.0), np.ones(6)])
        v = self.world.num_vehicles
        self.state_high = np.concatenate(
            [np.tile(self.obs_high, self.num_learned), np.tile(per_vehicle, v), [1.0]]
        ).astype(F32)
        self.state_low = np.concatenate(
            [np.tile(self.obs_low, self.num_learned), np.tile(-per_vehicle, v), [0.0]]
        ).astype(F32)
        self._out: dict[str, Any] = {}
        self._state: dict[str, NDArray[Any]] | None = {}

    def observation_layout(self) -> list[dict[str, Any]]:
        """Every observation value in order (index, name, meaning, unit, frame, low, high):
        the core's layout for this task (docs/envs.md's table is generated from it)."""
        return observation_layout(self.action_dim, self.world.observation_extras,
                                  self.observation_version, self.controller_state)  # fmt: skip

    def set_max_episode_steps(self, steps: int | None) -> None:
        """Change the episode length (``None``: no limit of the core's own, for when a
        wrapper truncates). It applies from the next :meth:`reset`, which is required."""
        n = UNLIMITED_STEPS if steps is None else steps
        if not (isinstance(n, int) and 1 <= n <= UNLIMITED_STEPS):
            raise ValueError(f"max_episode_steps must be an int ≥ 1, got {steps!r}")
        self.world.configure_task(
            self.learned_idx.tolist(), max_episode_steps=n, **self._task_config
        )
        self.max_episode_steps = n
        self._out = {}
        self._state = {}

    # -- reset / step -----------------------------------------------------------------------

    def reset(self, seeds: Sequence[int], envs: Sequence[int] | None = None) -> None:
        """Reset all envs (``envs=None``) or the given ones, env e with ``seeds[i]``."""
        seeds = list(seeds)
        for i, s in enumerate(seeds):
            if not (type(s) is int and s >= 0):
                check_seed(s, f"seeds[{i}]")
        self._out = self.world.task_reset(seeds, None if envs is None else list(envs), state=False)
        self._state = None

    def step(self, action: NDArray[np.float64], vector_info: bool = False) -> None:
        """One step; ``vector_info``: the core also builds the Gymnasium vector env's info
        of the step (``_out["vector_info"]``)."""
        if not (isinstance(action, np.ndarray) and action.dtype in (np.float32, np.float64)):
            action = np.asarray(action, dtype=np.float64)
        self._out = self.world.task_step(action, state=False, vector_info=vector_info)
        self._state = None

    @property
    def state(self) -> dict[str, NDArray[Any]]:
        """The world's state dict now (``World.state()``; empty before reset), fetched when
        first read after a step: the adapters' steps do not build what only rendering, traces
        and the global state read."""
        if self._state is None:
            self._state = self.world.state()
        return self._state

    # -- outputs ------------------------------------------------------------------------------

    def observations(self) -> NDArray[np.float32]:
        """(num_envs, num_learned, obs_dim) float32, clipped into the observation space."""
        return self._out["obs"].copy()

    def slot_distance(self) -> NDArray[np.float64]:
        """Distance of each learned follower to its slot (num_envs, num_learned)."""
        return self._out["slot_distance"]

    def time(self) -> NDArray[np.float64]:
        """Simulated time since each env's reset (num_envs,), s."""
        return self._out["time"]

    def outcome(self) -> dict[str, NDArray[Any]]:
        """Rewards, terminations, truncations and info arrays of the last step (the core
        computed everything in that step)."""
        out = self._out
        keys = ("reward", "terminated", "truncated", "reward_formation", "reward_effort",
                "reward_smoothness", "reward_collision", "slot_distance", "collision",
                "out_of_workspace", "diverged")  # fmt: skip
        return {k: out[k] for k in keys}

    def expert_actions(self) -> NDArray[np.float32]:
        """What the adaptive SMC would command now, normalised to the action space
        (num_envs, num_learned, A); in residual mode the expert's residual is zero."""
        return self._out["expert"].copy()

    def infos(self, out: dict[str, NDArray[Any]] | None) -> list[list[dict[str, Any]]]:
        """Fresh info dicts, ``[env][learned follower]``: the expert action, the slot distance,
        the time, the reward components and the episode-end flags. Every info has the same
        keys with the same types and shapes at every call: the expert action a float32 array
        (a row of one fresh array), the numbers NumPy float64 scalars, the flags 0-d bool
        arrays (views of one fresh array per flag, shared by an env's agents), so that
        Gymnasium's vector envs batch them as bool arrays and TorchRL reads them as tensors.
        After a reset (``out`` None) the reward terms are 0 and the flags False."""
        expert = self._out["expert"].copy()  # one fresh array; each info holds a row of it
        dist = self.slot_distance()
        time = self._out["time"]
        if out is None:
            terms = dict.fromkeys(STEP_TERMS, np.zeros((self.num_envs, self.num_learned)))
            flags = {k: np.zeros(self.num_envs, dtype=bool) for k in STEP_FLAGS}
        else:
            terms = {k: out[k] for k in STEP_TERMS}
            flags = {k: out[k].copy() for k in STEP_FLAGS}  # fresh: infos hold 0-d views
        result = []
        for e in range(self.num_envs):
            env_flags = {k: v[e, ...] for k, v in flags.items()}
            row = []
            for li in range(self.num_learned):
                info: dict[str, Any] = {
                    "expert_action": expert[e, li],
                    "slot_distance": dist[e, li],
                    "time": time[e],
                }
                for key, value in terms.items():
                    info[key] = value[e, li]
                info.update(env_flags)
                row.append(info)
            result.append(row)
        return result

    def global_state(self) -> NDArray[np.float32]:
        """(num_envs, S) float32, clipped into [state_low, state_high]: every learned
        follower's observation; then per vehicle (leader first) its position − the workspace
        centre (m), inertial velocity (m/s) and sin, cos of roll, pitch, yaw; then the
        elapsed fraction of the episode, time / (max_episode_steps · control_dt)."""
        from shoal.kinematics import inertial_velocity

        if not self._out:
            raise RuntimeError("the global state is defined after reset(): call reset() first")
        s = self.state
        att = s["attitude"]
        per_vehicle = np.concatenate(
            [s["position"] - self._centre, inertial_velocity(att, s["body_velocity"]),
             np.sin(att), np.cos(att)], axis=-1,
        )  # fmt: skip
        horizon = self.max_episode_steps * self.world.control_dt
        out = np.concatenate(
            [self._out["obs"].reshape(self.num_envs, -1),
             per_vehicle.reshape(self.num_envs, -1),
             (s["time"] / horizon)[:, None]], axis=-1,
        )  # fmt: skip
        return np.clip(out, self.state_low, self.state_high).astype(F32)
