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

Each task's environment is its PettingZoo parallel env (``pettingzoo.make("parallel",
task.gym_id)``: the training scenario, the task's settings) through TorchRL's
``PettingZooWrapper``, with the global state (``state()``) for centralised critics. Every
learned follower is in one group, ``followers`` (they share a policy under BenchMARL's
``share_policy_params``). Actions are continuous only (``Box(-1, 1)`` per follower); there is no
action mask and no rendering (evaluation episodes are flown without frames).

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

import torch
from benchmarl.environments.common import Task, TaskClass
from benchmarl.experiment.callback import Callback
from shoal.tasks import TASKS
from shoal.tasks import get as get_task
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Composite
from torchrl.envs import EnvBase, PettingZooWrapper
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["CONFIG_KEYS", "GROUP", "ShoalTask", "ShoalTaskClass", "SlotRmseCallback",
           "make_env", "policy_of", "slot_rmse", "task_name"]  # fmt: skip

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


def make_env(name: str, seed: int | None = None, device: Any = "cpu",
             max_steps: int | None = None) -> EnvBase:  # fmt: skip
    """The TorchRL env of task ``name`` (a ``shoal.tasks`` name): its PettingZoo parallel env
    through ``PettingZooWrapper``, every follower in ``GROUP``, the global state returned.
    ``seed`` must be one of the task's training seeds (the test seeds are the suite's)."""
    import pettingzoo
    import shoal  # noqa: F401  (registers the bench ids with PettingZoo)

    task = get_task(name)
    if seed is not None and seed not in task.train_seeds:
        raise ValueError(f"task {name}: seed {seed} is not a training seed (train on "
                         f"{task.train_seeds.start}…{task.train_seeds.stop - 1} only)")  # fmt: skip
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
        """An env maker (picklable: BenchMARL's parallel collection ships it): one unbatched
        env, which BenchMARL batches in a ``SerialEnv``/``ParallelEnv`` of ``num_envs``."""
        if not continuous_actions:
            raise ValueError("Shoal's followers take continuous actions only")
        return functools.partial(make_env, self.task.name, seed, device,
                                 self.config["max_steps"])  # fmt: skip

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(env.max_cycles if hasattr(env, "max_cycles") else env.base_env.max_cycles)

    def has_render(self, env: EnvBase) -> bool:
        return False

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return dict(env.group_map)

    def _only(self, env: EnvBase, key: str) -> Composite:
        spec = env.observation_spec.clone()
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
        return Composite({"state": env.observation_spec["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec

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
    episodes' samples in the task's window, pooled. The last value is ``self.last``."""

    def __init__(self) -> None:
        super().__init__()
        self.last: float | None = None

    def on_evaluation_end(self, rollouts: list[TensorDictBase]) -> None:
        task = self.experiment.task
        if not isinstance(task, ShoalTaskClass) or not rollouts:
            return
        value = slot_rmse(rollouts, task.task.window_start())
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
