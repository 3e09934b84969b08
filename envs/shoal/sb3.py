"""stable-baselines3 bridge: a natively batched ``VecEnv`` over envs × learned followers.

Import it explicitly (``from shoal.sb3 import FormationVecEnv``); it needs the optional
dependency stable-baselines3. Every learned follower of every world env is one SB3 sub-env
(parameter sharing). Episodes end together per world env; on an episode end the returned
observation is the reset one and ``infos[i]["terminal_observation"]`` the last one, with
``infos[i]["TimeLimit.truncated"]`` set for time limits (DummyVecEnv's contract). Seeds given to
``seed()`` / ``PPO(seed=…)`` are honoured: sub-env i's seed seeds its world env.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv

from shoal.formation import FormationTask
from shoal.gym_env import TASK_ARGS, _check_action, _task_kwargs

__all__ = ["FormationVecEnv"]


class FormationVecEnv(VecEnv):
    """``num_envs`` world envs × their learned followers as one SB3 VecEnv.

    Keyword arguments are FormationEnv's (``learned`` defaults to ``"all"`` here).
    """

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        task_kwargs = _task_kwargs(kwargs, TASK_ARGS)
        task_kwargs.setdefault("learned", "all")
        self.task = FormationTask(num_envs=num_envs, **task_kwargs)
        self.num_worlds = num_envs
        self.per_world = self.task.num_learned
        obs = spaces.Box(self.task.obs_low, self.task.obs_high, dtype=np.float32)
        act = spaces.Box(-1.0, 1.0, (self.task.action_dim,), dtype=np.float32)
        self.render_mode = None
        super().__init__(num_envs * self.per_world, obs, act)
        self._actions: NDArray[np.float64] | None = None
        self._rngs = [np.random.default_rng() for _ in range(num_envs)]

    def _flat(self, x: NDArray[Any]) -> NDArray[Any]:
        return x.reshape(self.num_envs, *x.shape[2:])

    def reset(self) -> NDArray[np.float32]:
        seeds = [s if s is None else int(s) for s in self._seeds] if self._seeds else []
        for w in range(self.num_worlds):
            seed = seeds[w * self.per_world] if seeds else None
            self._rngs[w] = np.random.default_rng(seed)
        self._seeds = []
        self.task.reset([int(r.integers(0, 2**63 - 1)) for r in self._rngs])
        infos = self.task.infos(None)
        self.reset_infos = [info for row in infos for info in row]
        return self._flat(self.task.observations())

    def step_async(self, actions: NDArray[np.float32]) -> None:
        a = _check_action(actions, (self.num_envs, self.task.action_dim))
        self._actions = a.reshape(self.num_worlds, self.per_world, -1)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        a, self._actions = self._actions, None
        self.task.step(a)
        out = self.task.outcome(a)
        obs = self.task.observations()
        rows = self.task.infos(out)
        done_worlds = np.flatnonzero(out["terminated"] | out["truncated"])
        for w in done_worlds:
            for li in range(self.per_world):
                rows[w][li]["terminal_observation"] = obs[w, li].copy()
                rows[w][li]["TimeLimit.truncated"] = bool(
                    out["truncated"][w] and not out["terminated"][w]
                )
        if done_worlds.size:
            self.task.reset([int(self._rngs[w].integers(0, 2**63 - 1)) for w in done_worlds],
                            envs=list(done_worlds))  # fmt: skip
            obs = self.task.observations()
            fresh = self.task.infos(None)
            for w in done_worlds:
                for li in range(self.per_world):
                    rows[w][li]["expert_action"] = fresh[w][li]["expert_action"]
        dones = np.repeat(out["terminated"] | out["truncated"], self.per_world)
        rewards = self._flat(out["reward"]).astype(np.float32)
        infos = [info for row in rows for info in row]
        return self._flat(obs), rewards, dones, infos

    def close(self) -> None:
        return None

    # -- the attribute plumbing VecEnv requires ----------------------------------------------

    def _indices(self, indices: int | Iterable[int] | None) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: int | Iterable[int] | None = None) -> list[Any]:
        if attr_name == "render_mode":
            return [self.render_mode for _ in self._indices(indices)]
        value = getattr(self.task, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(
        self, attr_name: str, value: Any, indices: int | Iterable[int] | None = None
    ) -> None:
        setattr(self.task, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: int | Iterable[int] | None = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        method = getattr(self.task, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type, indices: int | Iterable[int] | None = None
    ) -> list[bool]:
        return [False for _ in self._indices(indices)]
