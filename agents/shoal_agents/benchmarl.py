"""Shoal-Bench as a BenchMARL task family: ``ShoalTask`` (one member per frozen task of
``shoal.tasks``) and ``ShoalTaskClass`` (how BenchMARL builds and reads it).

>>> from benchmarl.algorithms import MappoConfig
>>> from benchmarl.experiment import Experiment, ExperimentConfig
>>> from benchmarl.models.mlp import MlpConfig
>>> from shoal_agents.benchmarl import ShoalTask, SlotRmseCallback
>>> experiment = Experiment(task=ShoalTask.PAPER_V1.get_task(),
...     algorithm_config=MappoConfig.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
...     seed=0, config=ExperimentConfig.get_from_yaml(), callbacks=[SlotRmseCallback()])
>>> experiment.run()  # doctest: +SKIP

Each task's environment is ``ShoalEnv``: its training scenario with the task's settings as one
batched TorchRL env (a ``shoal.formation.FormationTask`` of ``num_envs`` envs, stepped in one
Rust call), which BenchMARL's collector steps whole (its vectorised-env path), with the global
state (``FormationTask.global_state``, the PettingZoo env's ``state()``) for centralised
critics. TorchRL resets the envs that ended (a ``"_reset"`` mask, no autoreset); env e of seed
s flies the PettingZoo env's episode of seed s + e. Every learned follower is in one group,
``followers`` (they share a policy under BenchMARL's ``share_policy_params``). Actions are
continuous only (``Box(-1, 1)`` per follower); there is no action mask and no rendering
(evaluation episodes are flown without frames). The unbatched route, the task's PettingZoo
parallel env (``pettingzoo.make("parallel", task.gym_id)``) through TorchRL's
``PettingZooWrapper``, is ``make_pettingzoo_env`` (for comparisons: an order of magnitude
fewer env steps/s, ``benchmarks/bench_benchmarl.py`` measures both).

The suite's metric, the slot RMSE (``shoal.tasks.METRICS``: sqrt(mean d²) over the window after
convergence, pooled over the followers), is logged from the infos every follower carries
(``slot_distance``, ``time``): ``ShoalTaskClass.log_info`` on each collected batch
(``collection/shoal/slot_rmse``, the batch's samples in the window) and ``SlotRmseCallback`` on
each evaluation (``eval/shoal/slot_rmse``, the evaluation episodes' samples in the window). Both
are measured on training-scenario episodes; the suite's own number is flown on the task's test
seeds: ``policy_of(experiment)`` is the trained group policy as a ``bench`` policy (observations
→ deterministic actions), ``benchmarks/bench_benchmarl.py`` scores it.

The task config (``ShoalTask.X.get_task(config)``) takes one key, ``max_steps``: an episode's
length in control steps for training (``None``, the default: the scenario's duration, what the
suite flies). BenchMARL's hydra runner (``benchmarl/run.py task=…``) is not wired up (its task
configs are YAML files inside BenchMARL's package); use the Python API above.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import torch
from benchmarl.environments.common import Task, TaskClass
from benchmarl.experiment.callback import Callback
from shoal.formation import STEP_FLAGS as _STEP_FLAGS
from shoal.formation import STEP_TERMS as _STEP_TERMS
from shoal.gym_env import _check_action
from shoal.seeding import next_world_seed
from shoal.tasks import TASKS
from shoal.tasks import get as get_task
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["CONFIG_KEYS", "GROUP", "ShoalEnv", "ShoalTask", "ShoalTaskClass",
           "SlotRmseCallback", "make_env", "make_pettingzoo_env", "policy_of", "slot_rmse",
           "task_name"]  # fmt: skip

#: The one agent group: every learned follower.
GROUP = "followers"
#: The keys of a task's config.
CONFIG_KEYS = ("max_steps",)


def task_name(member: str) -> str:
    """The Shoal-Bench name of a BenchMARL task name: ``PAPER_NOISY_V2`` → ``paper-noisy-v2``
    (either case)."""
    name = member.lower().replace("_", "-")
    get_task(name)  # ValueError listing the tasks
    return name


def _check_seeds(task: Any, seed: int | None, num_envs: int) -> None:
    if seed is None:
        return
    seeds = task.train_seeds
    if not (seed in seeds and seed + num_envs - 1 in seeds):
        raise ValueError(f"task {task.name}: seed {seed} is not a training seed for {num_envs} "
                         f"env(s) (env e flies seed + e; train on {seeds.start}…"
                         f"{seeds.stop - 1} only)")  # fmt: skip


class ShoalEnv(EnvBase):
    """Task ``name`` (a ``shoal.tasks`` name) as one batched TorchRL env: ``num_envs`` envs of
    its training scenario with the task's settings, stepped in one ``FormationTask`` (one Rust
    call per step), batch size ``(num_envs,)``.

    Keys (``L`` learned followers, every one in ``GROUP``): ``(GROUP, "observation")`` (N, L, D),
    ``(GROUP, "action")`` (N, L, A) in [−1, 1], ``(GROUP, "reward")`` (N, L, 1), ``(GROUP,
    "info")`` (N, L) (the PettingZoo env's info keys: ``slot_distance``, ``time``,
    ``expert_action``, the reward terms, the episode-end flags), ``"state"`` (N, S) (the global
    state, ``FormationTask.global_state``), and ``done`` / ``terminated`` / ``truncated`` at the
    root (N, 1) and in the group (N, L, 1) (the followers end together).

    No autoreset: an env that ended is reset by TorchRL (``reset`` with a ``"_reset"`` mask, as
    its collectors and ``rollout`` do), only the masked envs. Seeds follow the Shoal vector
    env's rule: ``set_seed(s)`` gives env e the generator ``numpy.random.default_rng(s + e)``,
    from which each of its resets draws the episode's world seed, so env e's first episode is
    the PettingZoo env's ``reset(seed=s + e)``; ``s … s + num_envs − 1`` must be training seeds.
    Without a seed the generators are fresh (OS entropy)."""

    def __init__(self, name: str, num_envs: int = 1, seed: int | None = None,
                 device: Any = "cpu", max_steps: int | None = None) -> None:  # fmt: skip
        from shoal.formation import FormationTask

        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"num_envs must be an int ≥ 1, got {num_envs!r}")
        self.task = get_task(name)
        _check_seeds(self.task, seed, num_envs)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        kwargs = dict(self.task.kwargs)
        if max_steps is not None:
            kwargs["max_episode_steps"] = int(max_steps)
        self.formation = FormationTask(scenario=self.task.scenario, num_envs=num_envs,
                                       learned="all", **kwargs)  # fmt: skip
        f = self.formation
        self.num_envs = num_envs
        self.max_steps = f.max_episode_steps
        self.group_map = {GROUP: list(f.learned)}
        self._rngs = [np.random.default_rng() for _ in range(num_envs)]
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    def _make_specs(self) -> None:
        f, n = self.formation, self.num_envs
        agents, a = f.num_learned, f.action_dim
        group = (n, agents)

        def box(low: Any, high: Any, shape: tuple[int, ...]) -> Bounded:
            lo = torch.as_tensor(np.asarray(low, dtype=np.float32)).expand(shape).clone()
            hi = torch.as_tensor(np.asarray(high, dtype=np.float32)).expand(shape).clone()
            return Bounded(low=lo, high=hi, shape=shape, dtype=torch.float32, device=self.device)

        def number(dtype: torch.dtype = torch.float32, *tail: int) -> Unbounded:
            return Unbounded(shape=(*group, *tail), dtype=dtype, device=self.device)

        info = {"expert_action": number(torch.float32, a), "slot_distance": number(),
                "time": number(), **{k: number() for k in _STEP_TERMS},
                **{k: Categorical(2, group, dtype=torch.bool, device=self.device)
                   for k in _STEP_FLAGS}}  # fmt: skip
        self.observation_spec = Composite(
            {GROUP: Composite({"observation": box(f.obs_low, f.obs_high, (*group, f.obs_dim)),
                               "info": Composite(info, shape=group, device=self.device)},
                              shape=group, device=self.device),
             "state": box(f.state_low, f.state_high, (n, len(f.state_low)))},
            shape=(n,), device=self.device,
        )  # fmt: skip
        self.action_spec = Composite(
            {GROUP: Composite({"action": box(-1.0, 1.0, (*group, a))}, shape=group,
                              device=self.device)},
            shape=(n,), device=self.device,
        )  # fmt: skip
        self.reward_spec = Composite(
            {GROUP: Composite({"reward": number(torch.float32, 1)}, shape=group,
                              device=self.device)},
            shape=(n,), device=self.device,
        )  # fmt: skip

        def flag(shape: tuple[int, ...]) -> Categorical:
            return Categorical(2, (*shape, 1), dtype=torch.bool, device=self.device)

        ends = ("done", "terminated", "truncated")
        self.done_spec = Composite(
            {**{k: flag((n,)) for k in ends},
             GROUP: Composite({k: flag(group) for k in ends}, shape=group, device=self.device)},
            shape=(n,), device=self.device,
        )  # fmt: skip

    def _set_seed(self, seed: int | None) -> None:
        _check_seeds(self.task, seed, self.num_envs)
        if seed is None:
            self._rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        else:
            self._rngs = [np.random.default_rng(seed + e) for e in range(self.num_envs)]

    def _tensor(self, x: Any, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x)).to(device=self.device, dtype=dtype)

    def _output(self, out: dict[str, Any] | None) -> TensorDict:
        """The TensorDict of the task now: after a step (``out``: its outcome) or a reset."""
        f, n = self.formation, self.num_envs
        group = (n, f.num_learned)
        t = self._tensor
        time = t(f.time())[:, None].expand(group)
        info: dict[str, torch.Tensor] = {"expert_action": t(f.expert_actions()),
                                         "slot_distance": t(f.slot_distance()),
                                         "time": time}  # fmt: skip
        if out is None:
            zero = torch.zeros(group, device=self.device)
            info.update(dict.fromkeys(_STEP_TERMS, zero))
            no = torch.zeros(group, dtype=torch.bool, device=self.device)
            info.update(dict.fromkeys(_STEP_FLAGS, no))
            terminated = truncated = torch.zeros((n, 1), dtype=torch.bool, device=self.device)
        else:
            info.update({k: t(out[k]) for k in _STEP_TERMS})
            info.update({k: t(out[k], torch.bool)[:, None].expand(group) for k in _STEP_FLAGS})
            terminated = t(out["terminated"], torch.bool)[:, None]
            truncated = t(out["truncated"], torch.bool)[:, None]
        done = terminated | truncated
        per_agent = (*group, 1)
        g = {"observation": t(f.observations()), "info": _td(info, group, self.device),
             "done": done[:, None].expand(per_agent),
             "terminated": terminated[:, None].expand(per_agent),
             "truncated": truncated[:, None].expand(per_agent)}  # fmt: skip
        if out is not None:
            g["reward"] = t(out["reward"])[..., None]
        root = {GROUP: _td(g, group, self.device), "state": t(f.global_state()),
                "done": done, "terminated": terminated, "truncated": truncated}  # fmt: skip
        return _td(root, (n,), self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None
        if tensordict is not None:
            for key in ("_reset", (GROUP, "_reset")):
                value = tensordict.get(key, None)
                if value is not None:
                    value = value.reshape(self.num_envs, -1).any(-1)
                    mask = value if mask is None else mask | value
        envs = (list(range(self.num_envs)) if mask is None
                else mask.nonzero().reshape(-1).tolist())  # fmt: skip
        if envs:
            seeds = [next_world_seed(self._rngs[e]) for e in envs]
            self.formation.reset(seeds, None if len(envs) == self.num_envs else envs)
        return self._output(None)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        f = self.formation
        action = tensordict.get((GROUP, "action")).detach().to("cpu", torch.float32).numpy()
        f.step(_check_action(action, (self.num_envs, f.num_learned, f.action_dim)))
        return self._output(f.outcome())


def _td(source: dict[str, Any], batch_size: tuple[int, ...], device: Any) -> TensorDict:
    """A TensorDict of tensors built here with the right shapes, device and dtypes: without
    TensorDict's per-key validation (a third of a step's cost in TorchRL otherwise)."""
    return TensorDict._new_unsafe(source, batch_size=torch.Size(batch_size), device=device)


def make_env(name: str, seed: int | None = None, device: Any = "cpu",
             max_steps: int | None = None, num_envs: int = 1) -> ShoalEnv:  # fmt: skip
    """The batched TorchRL env of task ``name`` (``ShoalEnv``: ``num_envs`` envs, env e on
    training seed ``seed + e``)."""
    return ShoalEnv(name, num_envs=num_envs, seed=seed, device=device, max_steps=max_steps)


def make_pettingzoo_env(name: str, seed: int | None = None, device: Any = "cpu",
                        max_steps: int | None = None) -> EnvBase:  # fmt: skip
    """The unbatched route: task ``name``'s PettingZoo parallel env through TorchRL's
    ``PettingZooWrapper``, every follower in ``GROUP``, the global state returned (the same
    keys as ``ShoalEnv`` without its batch dimension; several ms a step in the wrapper against a
    fraction of a ms in the env: for comparisons and checks). ``seed`` must be one of the
    task's training seeds."""
    import pettingzoo
    import shoal  # noqa: F401  (registers the bench ids with PettingZoo)
    from torchrl.envs import PettingZooWrapper

    task = get_task(name)
    _check_seeds(task, seed, 1)
    kwargs = {} if max_steps is None else {"max_cycles": int(max_steps)}
    env = pettingzoo.make("parallel", task.gym_id, **kwargs)
    return PettingZooWrapper(env=env, return_state=True, use_mask=False,
                             group_map={GROUP: list(env.possible_agents)},
                             categorical_actions=False, seed=seed, device=device)  # fmt: skip


def slot_rmse(batches: TensorDictBase | list[TensorDictBase], window_start: float,
              group: str = GROUP) -> float | None:  # fmt: skip
    """The slot RMSE (m) of the samples in ``batches`` (a collected batch, or evaluation
    rollouts: their ``next`` infos) at or after ``window_start`` (s), pooled over the episodes
    and the group's followers; None if no sample reached the window."""
    parts = [batches] if isinstance(batches, TensorDictBase) else list(batches)
    infos = [b.get(("next", group, "info")) for b in parts]
    d = torch.cat([i.get("slot_distance").reshape(-1) for i in infos]).to(torch.float64)
    t = torch.cat([i.get("time").reshape(-1) for i in infos]).to(torch.float64)
    mask = t >= window_start - 1e-9
    if not bool(mask.any()):
        return None
    return math.sqrt(float((d[mask] ** 2).mean()))


class ShoalTaskClass(TaskClass):
    """How BenchMARL builds a Shoal-Bench task (module docstring)."""

    def __init__(self, name: str, config: dict[str, Any] | None) -> None:
        config = dict(config or {})
        unknown = sorted(set(config) - set(CONFIG_KEYS))
        if unknown:
            raise ValueError(f"task {name}: unknown config keys {unknown} (accepted: "
                             f"{', '.join(CONFIG_KEYS)})")  # fmt: skip
        super().__init__(name, {"max_steps": None, **config})
        self.task = get_task(task_name(name))

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Any:  # fmt: skip
        """An env maker (picklable): one batched ``ShoalEnv`` of ``num_envs`` envs (BenchMARL's
        vectorised path: its collector steps it whole; env e on training seed ``seed + e``)."""
        if not continuous_actions:
            raise ValueError("Shoal's followers take continuous actions only")
        return functools.partial(make_env, self.task.name, seed, device,
                                 self.config["max_steps"], num_envs)  # fmt: skip

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        for attr in ("max_steps", "max_cycles"):  # ShoalEnv's, the PettingZoo env's
            if hasattr(env, attr):
                return int(getattr(env, attr))
        return self.max_steps(env.base_env)

    def has_render(self, env: EnvBase) -> bool:
        return False

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return dict(env.group_map)

    def _only(self, env: EnvBase, key: str) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            for k in list(spec[group].keys()):
                if k != key:
                    del spec[group][k]
        if "state" in list(spec.keys()):
            del spec["state"]
        return spec

    def observation_spec(self, env: EnvBase) -> Composite:
        return self._only(env, "observation")

    def info_spec(self, env: EnvBase) -> Composite | None:
        return self._only(env, "info")

    def state_spec(self, env: EnvBase) -> Composite | None:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return "shoal"

    def log_info(self, batch: TensorDictBase) -> dict[str, float]:  # type: ignore[override]
        """The suite's metric on a collected batch: ``collection/shoal/slot_rmse`` (m), its
        samples in the task's window (none logged while no episode has reached it)."""
        value = slot_rmse(batch, self.task.window_start())
        return {} if value is None else {"collection/shoal/slot_rmse": value}


class ShoalTask(Task):
    """Shoal-Bench's frozen tasks (``shoal.tasks.TASKS``, in the suite's order)."""

    PAPER_V1 = None
    PAPER_NOISY_V1 = None
    CURRENT_STEP_V1 = None
    TORPEDO_V1 = None
    OCEAN_V1 = None
    OCEAN_GRIDDED_V1 = None
    SWARM_V1 = None
    PAPER_NOISY_V2 = None
    OCEAN_V2 = None
    OCEAN_GRIDDED_V2 = None
    SWARM_V2 = None
    OCEAN_V3 = None

    @staticmethod
    def associated_class() -> type[ShoalTaskClass]:
        return ShoalTaskClass

    def get_task(self, config: dict[str, Any] | None = None) -> TaskClass:
        """The task with ``config`` (default: ``{"max_steps": None}``; no YAML file is read)."""
        return ShoalTaskClass(name=self.name, config=config)

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """The task, its config read from the YAML file ``path`` (default: no file, the
        defaults)."""
        if path is None:
            return self.get_task()
        from benchmarl.utils import _read_yaml_config

        return self.get_task(dict(_read_yaml_config(path)))


def _check_members() -> None:
    names = [task_name(m.name) for m in ShoalTask]
    if names != list(TASKS):  # a task added to shoal.tasks needs its member here
        raise RuntimeError(f"ShoalTask lists {names}, shoal.tasks {list(TASKS)}")


_check_members()


class SlotRmseCallback(Callback):
    """Logs ``eval/shoal/slot_rmse`` (m) after each BenchMARL evaluation: the evaluation
    episodes' samples in the task's window, pooled. The last value is ``self.last``; every
    evaluation's (env steps trained, value or None: no sample in the window) is in
    ``self.history``."""

    def __init__(self) -> None:
        super().__init__()
        self.last: float | None = None
        self.history: list[tuple[int, float | None]] = []

    def on_evaluation_end(self, rollouts: list[TensorDictBase]) -> None:
        task = self.experiment.task
        if not isinstance(task, ShoalTaskClass) or not rollouts:
            return
        value = slot_rmse(rollouts, task.task.window_start())
        self.history.append((int(self.experiment.total_frames), value))
        if value is None:
            return
        self.last = value
        self.experiment.logger.log({"eval/shoal/slot_rmse": value},
                                   step=self.experiment.n_iters_performed)  # fmt: skip


def policy_of(experiment: Any, group: str = GROUP) -> Any:
    """The experiment's trained policy of ``group`` as a Shoal policy callable: observations
    (n, D) float32, ``n`` a multiple of the group's size (episode-major, as ``shoal_agents.bench``
    and ``FormationTask.observations().reshape(-1, D)`` give them) → deterministic actions
    (n, A) in [−1, 1] (the distribution's mode)."""
    actor = experiment.group_policies[group]
    agents = len(experiment.group_map[group])

    def act(obs: Any) -> Any:
        x = torch.as_tensor(obs, dtype=torch.float32)
        if x.ndim != 2 or x.shape[0] % agents:
            raise ValueError(f"expected observations (k·{agents}, D), got {tuple(x.shape)}")
        x = x.reshape(-1, agents, x.shape[1])
        td = TensorDict({group: TensorDict({"observation": x}, batch_size=x.shape[:2])},
                        batch_size=x.shape[:1])  # fmt: skip
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = actor(td).get((group, "action"))
        return out.reshape(len(obs), -1).clamp(-1.0, 1.0).numpy()

    return act
