"""stable-baselines3 bridge: a natively batched ``VecEnv`` over envs × learned followers.

Import it explicitly (``from shoal.sb3 import FormationVecEnv``); it needs the optional
dependency stable-baselines3. Every learned follower of every world env is one SB3 sub-env
(parameter sharing). Episodes end together per world env; on an episode end the returned
observation is the reset one and ``infos[i]["terminal_observation"]`` the last one, with
``infos[i]["TimeLimit.truncated"]`` set for time limits (DummyVecEnv's contract). Seeds given to
``seed()`` / ``PPO(seed=…)`` are honoured: sub-env i's seed seeds its world env.

``render_mode="rgb_array"`` makes ``get_images()`` (and so ``render()`` and SB3's
``VecVideoRecorder``) return each sub-env's frame: the top view of its world env.
``get_attr`` and ``env_method`` answer per sub-env, as for a ``DummyVecEnv`` of
``FormationEnv``: ``get_attr("spec")`` is the EnvSpec of the single-agent env of that sub-env's
follower, ``env_method("reset")`` resets the sub-envs' world envs and returns their
``(obs, info)``.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv

from shoal.formation import FormationTask, check_seed, learned_names
from shoal.gym_env import TASK_ARGS, _check_action, _task_kwargs
from shoal.render import Renderer
from shoal.seeding import next_world_seed

__all__ = ["FormationVecEnv"]


class FormationVecEnv(VecEnv):
    """``num_envs`` world envs × their learned followers as one SB3 VecEnv.

    Keyword arguments are FormationEnv's (``learned`` defaults to ``"all"`` here), and
    ``render_mode`` (None or ``"rgb_array"``).
    """

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, **kwargs: Any) -> None:
        task_kwargs = _task_kwargs(
            kwargs, TASK_ARGS, "FormationVecEnv.__init__()", ("num_envs", "render_mode")
        )
        task_kwargs["learned"] = learned_names(task_kwargs.get("learned", "all"))
        if render_mode not in (None, "rgb_array"):
            raise ValueError("render_mode must be None or 'rgb_array'")
        self.task = FormationTask(num_envs=num_envs, **task_kwargs)
        self._kwargs = {k: v for k, v in kwargs.items() if k not in ("learned", "threads")}
        self.num_worlds = num_envs
        self.per_world = self.task.num_learned
        obs = spaces.Box(self.task.obs_low, self.task.obs_high, dtype=np.float32)
        act = spaces.Box(-1.0, 1.0, (self.task.action_dim,), dtype=np.float32)
        self.render_mode = render_mode
        super().__init__(num_envs * self.per_world, obs, act)
        fps = round(1 / self.task.world.control_dt)
        self.metadata = {**self.metadata, "render_fps": fps}
        #: What ``get_attr("metadata")`` gives per sub-env (FormationEnv's metadata).
        self.env_metadata = {"render_modes": ["human", "rgb_array"], "render_fps": fps}
        self._actions: NDArray[np.float64] | None = None
        self._rngs = [np.random.default_rng() for _ in range(num_envs)]
        self._renderers: list[Renderer | None] = [None] * num_envs

    def _flat(self, x: NDArray[Any]) -> NDArray[Any]:
        return x.reshape(self.num_envs, *x.shape[2:])

    def _reset_worlds(self, worlds: Sequence[int]) -> None:
        self.task.reset([next_world_seed(self._rngs[w]) for w in worlds],
                        envs=[int(w) for w in worlds])  # fmt: skip
        for w in worlds:
            renderer = self._renderers[w]
            if renderer is not None:
                renderer.reset()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """SB3's: sub-env i gets ``seed + i`` at the next reset; a seed is an int ≥ 0."""
        if seed is not None:
            check_seed(seed)
        return super().seed(seed)

    def reset(self) -> NDArray[np.float32]:
        seeds = (
            [s if s is None else check_seed(s, f"seed[{i}]") for i, s in enumerate(self._seeds)]
            if self._seeds
            else []
        )
        for w in range(self.num_worlds):
            seed = seeds[w * self.per_world] if seeds else None
            self._rngs[w] = np.random.default_rng(seed)
        self._reset_seeds()
        self._reset_options()
        self._reset_worlds(range(self.num_worlds))
        infos = self.task.infos(None)
        self.reset_infos = [info for row in infos for info in row]
        return self._flat(self.task.observations())

    def step_async(self, actions: NDArray[np.float32]) -> None:
        a = _check_action(actions, (self.num_envs, self.task.action_dim))
        self._actions = a.reshape(self.num_worlds, self.per_world, -1)

    def step_wait(self) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_],
                                 list[dict[str, Any]]]:  # fmt: skip
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        a, self._actions = self._actions, None
        self.task.step(a)
        out = self.task.outcome()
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
            self._reset_worlds(done_worlds.tolist())
            obs = self.task.observations()
            fresh = self.task.infos(None)
            for w in done_worlds:
                for li in range(self.per_world):
                    rows[w][li]["expert_action"] = fresh[w][li]["expert_action"]
                self.reset_infos[w * self.per_world : (w + 1) * self.per_world] = fresh[w]
        dones = np.repeat(out["terminated"] | out["truncated"], self.per_world)
        rewards = self._flat(out["reward"]).astype(np.float32)
        infos = [info for row in rows for info in row]
        return self._flat(obs), rewards, dones, infos

    def close(self) -> None:
        return None

    # -- rendering ------------------------------------------------------------------------------

    def _world_frame(self, w: int) -> NDArray[np.uint8]:
        if not self.task.state:
            raise RuntimeError("rendering needs a reset() first")
        renderer = self._renderers[w]
        if renderer is None:  # one per world env: each keeps its own vehicles' trails
            renderer = Renderer(self.task.world, list(self.task.learned_idx))
            self._renderers[w] = renderer
        return renderer.frame(self.task.state, w)

    def get_images(self) -> Sequence[NDArray[np.uint8] | None]:
        """One (480, 480, 3) uint8 frame per sub-env (the sub-envs of one world env share
        it); None per sub-env without ``render_mode="rgb_array"``."""
        if self.render_mode != "rgb_array":
            warnings.warn(
                f"The render mode is {self.render_mode}, but get_images() needs 'rgb_array'.",
                stacklevel=2,
            )
            return [None] * self.num_envs
        frames = [self._world_frame(w) for w in range(self.num_worlds)]
        return [frames[i // self.per_world] for i in range(self.num_envs)]

    # -- the attribute plumbing VecEnv requires ----------------------------------------------

    def _indices(self, indices: int | Iterable[int] | None) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int | np.integer):
            return [int(indices)]
        return [int(i) for i in indices]

    def sub_env_spec(self, index: int) -> EnvSpec:
        """The EnvSpec of sub-env ``index`` as a single-agent env: ``shoal/Formation-v1`` with
        this VecEnv's arguments, its follower learned and its episode length.
        ``gymnasium.make(spec)`` builds that env (with the other followers flown by the
        analytic controller)."""
        follower = self.task.learned[index % self.per_world]
        kwargs = {k: v for k, v in self._kwargs.items() if k != "max_episode_steps"}
        return EnvSpec(
            id="shoal/Formation-v1",
            entry_point="shoal.gym_env:FormationEnv",
            vector_entry_point="shoal.gym_env:FormationVectorEnv",
            max_episode_steps=self.task.max_episode_steps,
            kwargs={**kwargs, "learned": [follower]},
        )

    def get_attr(self, attr_name: str, indices: int | Iterable[int] | None = None) -> list[Any]:
        """Per sub-env: ``render_mode``, ``spec``, ``metadata``, ``observation_space``,
        ``action_space``, ``np_random`` (its world env's generator); any other name is an
        attribute of the shared task (`FormationTask`), or AttributeError."""
        idx = self._indices(indices)
        if attr_name == "render_mode":
            return [self.render_mode for _ in idx]
        if attr_name == "spec":
            return [self.sub_env_spec(i) for i in idx]
        if attr_name == "metadata":
            return [dict(self.env_metadata) for _ in idx]
        if attr_name in ("observation_space", "action_space"):
            return [getattr(self, attr_name) for _ in idx]
        if attr_name == "np_random":
            return [self._rngs[i // self.per_world] for i in idx]
        value = getattr(self.task, attr_name)
        return [value for _ in idx]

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
        """Per sub-env, as ``DummyVecEnv`` calls its envs' methods: ``reset(seed=None,
        options=None)`` resets the sub-envs' world envs (each once; every learned follower
        of a world env starts anew with it) and returns ``(obs, info)`` per index; ``render()``
        the frame per index. Any other name is a method of the shared task."""
        idx = self._indices(indices)
        if method_name == "reset":
            return self._reset_sub_envs(idx, *method_args, **method_kwargs)
        if method_name == "render":
            if self.render_mode != "rgb_array":
                return [None for _ in idx]
            frames = {w: self._world_frame(w) for w in {i // self.per_world for i in idx}}
            return [frames[i // self.per_world] for i in idx]
        method = getattr(self.task, method_name)
        return [method(*method_args, **method_kwargs) for _ in idx]

    def _reset_sub_envs(
        self, idx: Sequence[int], seed: int | None = None, options: dict[str, Any] | None = None
    ) -> list[tuple[NDArray[np.float32], dict[str, Any]]]:
        del options  # FormationEnv takes no reset options
        worlds = list(dict.fromkeys(i // self.per_world for i in idx))
        if seed is not None:
            check_seed(seed)
            for w in worlds:
                self._rngs[w] = np.random.default_rng(seed)
        self._reset_worlds(worlds)
        obs = self.task.observations()
        infos = self.task.infos(None)
        for w in worlds:
            self.reset_infos[w * self.per_world : (w + 1) * self.per_world] = infos[w]
        return [
            (obs[i // self.per_world, i % self.per_world],
             infos[i // self.per_world][i % self.per_world])
            for i in idx
        ]  # fmt: skip

    def env_is_wrapped(
        self, wrapper_class: type, indices: int | Iterable[int] | None = None
    ) -> list[bool]:
        return [False for _ in self._indices(indices)]
