"""Gymnasium environments: one learned follower (`FormationEnv`) and its native Rust-batched
vector version (`FormationVectorEnv`, what ``gymnasium.make_vec`` returns)."""

from __future__ import annotations

import sys
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils import EzPickle
from gymnasium.vector import AutoresetMode, VectorEnv
from numpy.typing import NDArray

from shoal.formation import (
    STEP_FLAGS,
    STEP_TERMS,
    TASK_ARGUMENTS,
    FormationTask,
    RewardWeights,
    check_seed,
    learned_names,
)
from shoal.render import Renderer, TaskRendering, episode_state, require_reset
from shoal.seeding import next_world_seed

_FLOATS = (np.dtype(np.float32), np.dtype(np.float64))


def _check_action(action: Any, shape: tuple[int, ...]) -> NDArray[np.float64] | NDArray[np.float32]:
    """The action as a float array of `shape`, checked finite: a float32 or float64 array of
    that shape as it is (the core reads both), anything else converted to float64."""
    if (
        type(action) is np.ndarray
        and action.dtype in _FLOATS
        and action.shape == shape
        and np.isfinite(action).all()
    ):
        return action
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise TypeError(f"action must be a float array of shape {shape}: {e}") from None
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {a.shape}")
    finite = np.isfinite(a)
    if not finite.all():
        index = tuple(int(i) for i in np.argwhere(~finite)[0])
        where = ", ".join(map(str, index))
        raise ValueError(f"action[{where}] is not finite ({a[index]})")
    return a


def _check_actions(actions: list[Any], action_dim: int) -> NDArray[np.float64]:
    """Several agents' actions as one (n, action_dim) float64 array: one conversion and one
    finiteness check on the common path; the per-agent check names what is wrong otherwise."""
    try:
        a = np.array(actions, dtype=np.float64)
        if a.shape == (len(actions), action_dim) and np.isfinite(a).all():
            return a
    except (TypeError, ValueError):
        pass
    return np.stack([_check_action(x, (action_dim,)) for x in actions])


def _task_kwargs(
    kwargs: dict[str, Any], allowed: set[str], owner: str, own: tuple[str, ...] = ("render_mode",)
) -> dict[str, Any]:
    """The task's keyword arguments; an unknown one is a TypeError in Python's own words
    (``owner`` is e.g. ``"FormationEnv.__init__()"``, ``own`` its own arguments besides the
    task's), which callers such as TorchRL's ``GymEnv`` recognise to drop an optional argument
    (``frameskip``) and handle it themselves."""
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        more = f" (and {unknown[1:]})" if len(unknown) > 1 else ""
        raise TypeError(
            f"{owner} got an unexpected keyword argument {unknown[0]!r}{more}; "
            f"accepted: {sorted(allowed | set(own))}"
        )
    out = dict(kwargs)
    if isinstance(out.get("reward_weights"), dict):
        out["reward_weights"] = RewardWeights(**out["reward_weights"])
    return out


_GYM_MAKE_CODE = gym.envs.registration.make.__code__


def _check_make_steps(steps: Any) -> None:
    """``gymnasium.make``'s ``max_episode_steps``: None (the spec's), -1 (no TimeLimit, as
    Gymnasium documents) or an int ≥ 1."""
    if steps is None or (isinstance(steps, int) and not isinstance(steps, bool)
                         and (steps >= 1 or steps == -1)):  # fmt: skip
        return
    raise ValueError(
        "gymnasium.make(..., max_episode_steps=…) must be an int ≥ 1 (or -1 for no time "
        f"limit, None for the registered spec's), got {steps!r}"
    )


#: FormationTask's keywords the envs take (``formation.TASK_ARGUMENTS``).
TASK_ARGS = {name for name, arg in TASK_ARGUMENTS.items() if arg.env}


class FormationEnv(TaskRendering, gym.Env[NDArray[np.float32], NDArray[np.float32]], EzPickle):
    """One learned follower of an AUV formation, the others flown by the adaptive SMC.

    ## Description
    The paper's leader–follower formation (three LAUVs, a helix through the layered meandering
    jet with a bounded disturbance, by default). The agent flies follower ``follower_0`` (the
    left one); the leader and the other followers are flown by Shoal's adaptive
    super-twisting SMC inside the Rust step. See docs/envs.md.

    ## Action Space
    ``Box(-1, 1, (A,), float32)``: in the three-thruster mode (the default ``paper`` scenario)
    A = 3, the thrusts divided by the thrust limit (50 N); in wrench mode (``paper_wrench``)
    A = 6, the body wrench [X Y Z K M N] divided by the wrench limits (60, 60, 60 N; 5, 20,
    20 N·m). Values outside [−1, 1] are clipped. With
    ``action_mode="residual"`` the action is added to the adaptive SMC's command
    (× ``residual_scale`` × limit) and the sum clipped to the limits.

    ## Observation Space
    ``Box(float32, (D,))``, in the follower's body frame, clipped to its bounds. Every value
    (index, name, meaning, unit, frame, bounds) is the core's layout,
    ``shoal._core.observation_layout(A, extras, version, controller_state)`` — this env's:
    ``env.unwrapped.task.observation_layout()``; docs/envs.md's tables are rendered from it.
    In order: the slot position and velocity errors, the attitude (sin, cos of roll, pitch and
    heading error), the body velocity, the leader's velocity as the follower knows it, the
    previous action (A values), the range and bearing of the nearest other vehicle
    (``shoal._core.OBS_BASE`` + A values so far); with an acoustic link the age of the last
    packet (``extras`` = ``World.observation_extras`` = 1); with ``controller_state`` the
    follower's own adaptive SMC memory (``OBS_CONTROLLER_STATE`` values).

    Version 2 (``observation_version``, the default) reads the leader and the teammates from
    what the follower heard; version 1, frozen for the v1 tasks, from their own navigation.

    ## Rewards
    r = w_f·exp(−(d/ℓ)²) − w_e·mean(a²) − w_s·mean((a − a_prev)²) − w_c·[collision], d the slot
    distance, ℓ = 1 m (the formation-keeping score's), weights (1, 0.01, 0.01, 10) by default.
    The components are in ``info`` (``reward_formation`` …).

    ## Starting State
    The scenario's start poses. Randomisation, drawn per episode from the env's seed (the
    episode's world seed, ``shoal.seeding.next_world_seed`` of the env's generator):
    ``start_offset`` (m, ± per axis, every follower's start), ``path_shift`` (m, ± horizontal
    shift of the leader's path, the slots and the starts), ``flow_speed`` (a (low, high) range
    of a multiplier of the current), ``disturbance_scale`` (range of a multiplier of the
    disturbance), ``model_error`` (range of the analytic controllers' model error).

    ## Episode End
    Terminated on a collision (two vehicles closer than 1 m), a vehicle leaving the workspace,
    or numerical divergence (``info["diverged"]``); truncated after ``max_episode_steps``
    (default: the scenario's duration, 1200 steps of 0.1 s). Made by ``gymnasium.make``, the
    ``TimeLimit`` wrapper truncates instead, at ``make``'s ``max_episode_steps`` or the
    registered spec's (see `spec`).

    ## Arguments
    | argument | default | meaning |
    |---|---|---|
    | scenario | "paper" | preset name or TOML path |
    | learned | "follower_0" | the follower the agent flies (a name or a one-name list) |
    | others | "adaptive_smc" | controller of the other followers |
    | action_mode | "absolute" | or "residual" |
    | residual_scale | 0.5 | residual action scale |
    | max_episode_steps | scenario duration | truncation |
    | observation_noise | 0.0 | std of Gaussian noise on the slot errors (m, m/s) |
    | leader_delay | 0 | steps of delay of the leader's velocity message |
    | start_offset | 0.0 | per-episode start-position offset, ± m per axis |
    | path_shift | 0.0 | per-episode horizontal shift of the path, ± m |
    | flow_speed | None | per-episode current multiplier range, e.g. (0.5, 1.5) |
    | disturbance_scale | None | per-episode disturbance multiplier range |
    | model_error | None | per-episode model-error range of the analytic controllers |
    | reward_weights | RewardWeights() | formation, effort, smoothness, collision |
    | reward_length | None | ℓ of the formation term (m; None: the scenario's score length) |
    | observation_version | 2 | 2: what the follower knows; 1: the v1 tasks' layout |
    | controller_state | False | append the follower's own adaptive SMC memory |
    | render_mode | None | "rgb_array" or "human" |

    ## Version History
    * v0: first version.
    * v1: ``paper`` flies the three-thruster model (A = 3); the followers start on their
      slots.
    * ``FormationOcean-v2``, the bench's v2 tasks: the observation of version 2 (where the
      followers hear the leader, v1 leaked its present state).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        EzPickle.__init__(self, render_mode=render_mode, **kwargs)
        task_kwargs = _task_kwargs(kwargs, TASK_ARGS, "FormationEnv.__init__()")
        learned = learned_names(task_kwargs.get("learned", ("follower_0",)))
        if learned == "all" or len(learned) != 1:
            raise ValueError("FormationEnv flies exactly one learned follower; use formation_v1")
        task_kwargs["learned"] = learned
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.task = FormationTask(num_envs=1, **task_kwargs)
        self._explicit_steps = kwargs.get("max_episode_steps") is not None
        self._spec: EnvSpec | None = None
        self._wrapper_truncates = False  # gymnasium.make's TimeLimit owns the episode length
        self._length_changed = False
        self.metadata = {**self.metadata, "render_fps": round(1 / self.task.world.control_dt)}
        self.observation_space = spaces.Box(self.task.obs_low, self.task.obs_high,
                                            dtype=np.float32)  # fmt: skip
        self.action_space = spaces.Box(-1.0, 1.0, (self.task.action_dim,), dtype=np.float32)

    @property
    def spec(self) -> EnvSpec | None:  # type: ignore[override]
        """The EnvSpec ``gymnasium.make`` gave this env (None when constructed directly).

        Giving the env a spec hands its episode length to the ``TimeLimit`` wrapper
        ``gymnasium.make`` puts around it (``make``'s ``max_episode_steps``, or the registered
        spec's), unless the env was constructed with ``max_episode_steps`` itself: from the
        next reset on, the env does not truncate by itself."""
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        # gymnasium.make assigns the spec after building the env and before wrapping it in
        # TimeLimit(env, max_episode_steps), which only asserts (gone under python -O) that
        # make's max_episode_steps is an int > 0: check it here, in Shoal's words.
        caller = sys._getframe(1)
        if caller.f_code is _GYM_MAKE_CODE:
            _check_make_steps(caller.f_locals.get("max_episode_steps"))
        self._spec = value
        if value is not None and not self._explicit_steps and not self._wrapper_truncates:
            self._wrapper_truncates = True
            self._length_changed = True

    @property
    def max_episode_steps(self) -> int | None:
        """The env's own episode length, or None when gymnasium.make's TimeLimit truncates."""
        return None if self._wrapper_truncates else self.task.max_episode_steps

    def __getstate__(self) -> dict[str, Any]:
        return episode_state(self)

    def __setstate__(self, state: dict[str, Any]) -> None:
        if "task" not in state:  # EzPickle's (constructor arguments only): rebuild
            state = dict(state)
            spec = state.pop("spec", None)
            EzPickle.__setstate__(self, state)
            self.spec = spec
        else:
            self.__dict__.update(state)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        if self._length_changed:
            self.task.set_max_episode_steps(None)  # the TimeLimit wrapper truncates
            self._length_changed = False
        self.task.reset([next_world_seed(self.np_random)])
        if self._renderer is not None:
            self._renderer.reset()
        if self.render_mode == "human":
            self.render()
        return self.task.observations()[0, 0], self.task.infos(None)[0][0]

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        a = _check_action(action, self.action_space.shape)
        self.task.step(a[None, None])
        out = self.task.outcome()
        obs = self.task.observations()[0, 0]
        info = self.task.infos(out)[0][0]
        if self.render_mode == "human":
            self.render()
        return (obs, float(out["reward"][0, 0]), bool(out["terminated"][0]),
                bool(out["truncated"][0]), info)  # fmt: skip


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    for m in AutoresetMode:
        if isinstance(mode, str) and mode.lower() in (m.value.lower(), m.name.lower()):
            return m
    raise ValueError(
        f"autoreset_mode must be one of {[m.value for m in AutoresetMode]} (AutoresetMode), "
        f"got {mode!r}"
    )


#: The vector info's keys in order: the present values, then the step's (`_vector_info`).
_VECTOR_KEYS = ("expert_action", "slot_distance", "time", *STEP_TERMS, *STEP_FLAGS)


class FormationVectorEnv(VectorEnv):
    """``num_envs`` copies of `FormationEnv` stepped in one Rust call.

    ``autoreset_mode`` is Gymnasium's: ``NEXT_STEP`` (the default: an env that ended is reset
    by the next ``step``, which returns reward 0, no flags and the new episode's first
    observation), ``SAME_STEP`` (reset within the step that ended it: the returned
    observation is the new episode's, ``info["final_obs"]`` / ``info["final_info"]`` hold the
    last ones) or ``DISABLED`` (stepping an env that ended is an error; reset it with
    ``reset(options={"reset_mask": mask})``). In every mode ``reset_mask`` resets just the
    masked envs.

    Infos are Gymnasium vector infos: every key with its ``_key`` mask, the same keys at every
    call. The reward terms and flags are masked out (False, value 0) where the env did not step
    in this call (a reset, an autoreset step); entries whose mask is False are 0.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"],
                "render_fps": 10}  # fmt: skip

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **kwargs: Any,
    ) -> None:
        task_kwargs = _task_kwargs(
            kwargs, TASK_ARGS, "FormationVectorEnv.__init__()",
            ("num_envs", "render_mode", "autoreset_mode"),
        )  # fmt: skip
        learned = learned_names(task_kwargs.get("learned", ("follower_0",)))
        if learned == "all" or len(learned) != 1:
            raise ValueError("FormationVectorEnv flies one learned follower per env")
        task_kwargs["learned"] = learned
        if render_mode not in (None, "rgb_array"):
            raise ValueError("render_mode must be None or 'rgb_array'")
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.render_mode = render_mode
        self.task = FormationTask(num_envs=num_envs, **task_kwargs)
        self.num_envs = num_envs
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode,
                         "render_fps": round(1 / self.task.world.control_dt)}  # fmt: skip
        self.single_observation_space = spaces.Box(self.task.obs_low, self.task.obs_high,
                                                   dtype=np.float32)  # fmt: skip
        self.single_action_space = spaces.Box(-1.0, 1.0, (self.task.action_dim,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                              num_envs)  # fmt: skip
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._rngs = [np.random.default_rng() for _ in range(num_envs)]
        self._renderers: list[Renderer | None] = [None] * num_envs

    @property
    def max_episode_steps(self) -> int:
        return self.task.max_episode_steps

    def __getstate__(self) -> dict[str, Any]:
        return episode_state(self)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    def _next_seed(self, e: int) -> int:
        return next_world_seed(self._rngs[e])

    def _reset_envs(self, envs: NDArray[np.intp]) -> None:
        self.task.reset([self._next_seed(e) for e in envs], envs=[int(e) for e in envs])
        self._autoreset[envs] = False
        for e in envs:
            renderer = self._renderers[e]
            if renderer is not None:
                renderer.reset()

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            check_seed(seed)
            seeds = [int(seed) + e for e in range(n)]
        else:
            try:
                seeds = list(seed)
            except TypeError:
                raise TypeError(
                    f"seed must be None, an int or a list of {n} ints, got {type(seed).__name__}"
                ) from None
            if len(seeds) != n:
                raise ValueError(f"seed: expected {n} seeds, got {len(seeds)}")
            seeds = [
                None if s is None else check_seed(s, f"seed[{e}]") for e, s in enumerate(seeds)
            ]
        mask = np.ones(n, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not isinstance(mask, np.ndarray):
                raise TypeError(f"options['reset_mask'] must be a numpy array, got {type(mask)}")
            if mask.shape != (n,) or mask.dtype != np.bool_:
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({n},), got "
                    f"{mask.dtype} {mask.shape}"
                )
            if not mask.any():
                raise ValueError("options['reset_mask'] must select at least one env")
        # Env e behaves as FormationEnv reset with seeds[e]: same np_random, same episode seed;
        # without a seed it continues its generator, as FormationEnv.reset() does.
        envs = np.flatnonzero(mask)
        for e in envs:
            if seeds[e] is not None:
                self._rngs[e] = np.random.default_rng(seeds[e])
        self._reset_envs(envs)
        info = self._vector_info(None, stepped=np.zeros(n, dtype=bool), current=mask.copy())
        return self.task.observations()[:, 0], info

    def step(
        self, actions: NDArray[np.float32]
    ) -> tuple[
        NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_],
        dict[str, Any],
    ]:  # fmt: skip
        a = _check_action(actions, (self.num_envs, self.task.action_dim))
        mode = self.autoreset_mode
        pending = self._autoreset.copy()
        if mode == AutoresetMode.DISABLED and pending.any():
            raise RuntimeError(
                f"envs {np.flatnonzero(pending).tolist()} have ended (autoreset_mode DISABLED): "
                "reset them with reset(options={'reset_mask': mask}) before stepping"
            )
        self.task.step(a[:, None], vector_info=True)
        out = self.task.outcome()
        reward = out["reward"][:, 0].copy()
        terminated = out["terminated"].copy()
        truncated = out["truncated"].copy()
        # Every env took the step: the core built the info (the same arrays, in one pass).
        stepped_info = self.task._out["vector_info"]
        if mode == AutoresetMode.NEXT_STEP and not pending.any():
            self._autoreset = terminated | truncated
            info = stepped_info
        elif mode == AutoresetMode.NEXT_STEP:
            stepped = ~pending
            if pending.any():
                # The envs that ended last step start their next episode: the step they were
                # given is discarded (reward 0, no flags, no reward terms in the info).
                self._reset_envs(np.flatnonzero(pending))
                reward[pending] = 0.0
                terminated[pending] = False
                truncated[pending] = False
            self._autoreset = terminated | truncated
            everyone = np.ones(self.num_envs, dtype=bool)
            info = self._vector_info(out, stepped=stepped, current=everyone)
        elif mode == AutoresetMode.SAME_STEP:
            done = terminated | truncated
            info = stepped_info
            if done.any():
                last = self.task.observations()[:, 0]
                final_obs = np.full(self.num_envs, None, dtype=object)
                for e in np.flatnonzero(done):
                    final_obs[e] = last[e]
                final_info: dict[str, Any] = {}
                for key, value in info.items():
                    if not key.startswith("_"):
                        kept = np.zeros_like(value)
                        kept[done] = value[done]
                        final_info[key], final_info["_" + key] = kept, done.copy()
                self._reset_envs(np.flatnonzero(done))
                everyone = np.ones(self.num_envs, dtype=bool)
                info = self._vector_info(out, stepped=~done, current=everyone)
                info.update(final_obs=final_obs, _final_obs=done.copy(), final_info=final_info,
                            _final_info=done.copy())  # fmt: skip
        else:
            self._autoreset = terminated | truncated
            info = stepped_info
        obs = self.task.observations()[:, 0]
        return obs, reward, terminated, truncated, info

    def _vector_info(
        self,
        out: dict[str, NDArray[Any]] | None,
        stepped: NDArray[np.bool_],
        current: NDArray[np.bool_],
    ) -> dict[str, Any]:
        """The vector info: ``current`` masks the envs' present values (expert action, slot
        distance, time), ``stepped`` the values of the step just taken (reward terms, flags);
        masked-out entries are 0. Every array is fresh (the masks rows of one fresh block)."""
        n = self.num_envs
        task = self.task
        info: dict[str, Any] = {
            "expert_action": task._out["expert"][:, 0].copy(),
            "slot_distance": task._out["slot_distance"][:, 0].copy(),
            "time": task._out["time"].copy(),
        }
        every_current = bool(current.all())
        if not every_current:
            for value in info.values():
                value[~current] = 0
        every = out is not None and bool(stepped.all())
        for key in STEP_TERMS:
            if out is None:
                info[key] = np.zeros(n)
            else:
                value = out[key][:, 0]
                info[key] = value.copy() if every else np.where(stepped, value, 0.0)
        for key in STEP_FLAGS:
            if out is None:
                info[key] = np.zeros(n, dtype=bool)
            else:
                info[key] = out[key].copy() if every else out[key] & stepped
        # One block of masks: the present values' rows, then the step's.
        masks = np.empty((len(_VECTOR_KEYS), n), dtype=bool)
        masks[:3] = True if every_current else current
        masks[3:] = True if every else stepped
        for key, row in zip(_VECTOR_KEYS, masks, strict=True):
            info["_" + key] = row
        return info

    def render(self) -> tuple[NDArray[np.uint8], ...] | None:
        if self.render_mode is None:
            return None
        require_reset(self.task, type(self).__name__)
        frames = []
        for e in range(self.num_envs):
            renderer = self._renderers[e]
            if renderer is None:  # one per env: each keeps its own vehicles' trails
                renderer = Renderer(self.task.world, list(self.task.learned_idx))
                self._renderers[e] = renderer
            frames.append(renderer.frame(self.task.state, e))
        return tuple(frames)
