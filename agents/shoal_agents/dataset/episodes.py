"""One expert episode: every follower flown by an analytic controller, on the world seed an
environment reset with the same seed flies (``episode_seed``), recorded as the ``Recipe``
says."""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from shoal.formation import OBSERVATION_VERSIONS, FormationTask
from shoal.seeding import world_seed

#: The exploration noise's stream of an episode: ``default_rng([seed, NOISE_STREAM])``.
NOISE_STREAM = 0xDA27


@dataclass(frozen=True)
class Recipe:
    """How a dataset's episodes are flown and what their observations hold.

    ``noise`` (DART, Laskey et al. 2017): the standard deviation of Gaussian noise added to
    the expert's normalised action while recording — the followers fly clip(expert + noise),
    and the label each state gets is the expert's clean action in that state, so the data
    covers the states a learner's own small errors lead to, each labelled with how the expert
    recovers. Only the adaptive SMC records with noise (its command is defined in any state:
    ``expert_action``). ``observation_version`` and ``controller_state``: the observation's
    layout (``FormationTask``'s arguments of the same names). ``task``: a Shoal-Bench task
    (``shoal.tasks.TASKS``) whose environment the episodes fly — its training scenario and
    every keyword argument of its environment (observation version, reward weights, …), so the
    recorded rewards are the task's and the Minari view's spec is the task's Gymnasium id."""

    noise: float = 0.0
    observation_version: int = 2
    controller_state: bool = False
    task: str | None = None

    def check(self, controller: str, scenario: str | None = None) -> None:
        """``ValueError`` naming what is wrong (with ``scenario``: also a scenario that is not
        the recipe's task's training scenario)."""
        n = self.noise
        if isinstance(n, bool) or not isinstance(n, int | float) or not (0.0 <= n <= 1.0):
            raise ValueError(f"noise must be a number in [0, 1] (a standard deviation of the "
                             f"normalised action), got {n!r}")  # fmt: skip
        if n > 0 and controller != "adaptive_smc":
            raise ValueError(
                "exploration noise needs --controller adaptive_smc: the label of a noisy "
                "state is the adaptive SMC's command there (the core computes it for any "
                f"state); {controller} is flown by itself"
            )
        v = self.observation_version
        if isinstance(v, bool) or v not in OBSERVATION_VERSIONS:
            raise ValueError(f"observation_version must be one of {OBSERVATION_VERSIONS}, "
                             f"got {v!r}")  # fmt: skip
        if not isinstance(self.controller_state, bool):
            raise ValueError(f"controller_state must be a bool, got {self.controller_state!r}")
        if self.task is None:
            return
        from shoal.tasks import get

        task = get(self.task)  # ValueError listing the tasks
        if task.kwargs.get("action_mode", "absolute") != "absolute":
            raise ValueError(f"task {task.name} flies residual actions: datasets record "
                             "absolute ones")  # fmt: skip
        theirs = task.kwargs.get("observation_version", 2)
        if v != theirs:
            raise ValueError(f"task {task.name} observes version {theirs}, the recipe asks for "
                             f"observation_version {v}")  # fmt: skip
        if scenario is not None and str(scenario) != task.scenario:
            raise ValueError(f"task {task.name} trains on scenario {task.scenario!r}, not "
                             f"{str(scenario)!r}")  # fmt: skip

    def task_kwargs(self) -> dict[str, Any]:
        """The ``FormationTask`` arguments: the task's environment settings, if any, and the
        observation's."""
        kwargs: dict[str, Any] = {}
        if self.task is not None:
            from shoal.tasks import get

            kwargs.update(copy.deepcopy(get(self.task).kwargs))
        kwargs["observation_version"] = int(self.observation_version)
        kwargs["controller_state"] = bool(self.controller_state)
        return kwargs

    def to_dict(self) -> dict[str, Any]:
        """The recipe as recorded in ``metadata.json`` (``task`` only when there is one: the
        recipes of scenario datasets are as before)."""
        d = asdict(self)
        if self.task is None:
            del d["task"]
        return d


def _task(scenario: str, controller: str, recipe: Recipe) -> FormationTask:
    task = FormationTask(scenario=scenario, num_envs=1, learned="all", **recipe.task_kwargs())
    if recipe.noise == 0.0:
        for name in task.learned:
            task.world.set_controller(name, controller)
    return task


#: The world seed of the episode an environment reset with ``seed`` flies:
#: :func:`shoal.seeding.world_seed` itself (the environments' rule, tested against them).
episode_seed = world_seed


def episode(
    scenario: str, controller: str, seed: int, recipe: Recipe | None = None
) -> dict[str, np.ndarray]:
    """One expert episode of every follower, environment seed ``seed`` (module level so
    processes can run it). ``actions`` are what the followers flew (normalised),
    ``expert_actions`` the controller's clean action in each recorded state (what behaviour
    cloning fits: the same as ``actions`` without noise), ``commands`` the applied commands in
    physical units."""
    recipe = recipe or Recipe()
    task = _task(scenario, controller, recipe)
    world = world_seed(seed)
    task.reset([world])
    rng = np.random.default_rng([seed, NOISE_STREAM])
    obs, acts, labels, cmds, rews, terms, truncs = [task.observations()[0]], [], [], [], [], [], []
    zeros = np.zeros((1, task.num_learned, task.action_dim))
    for _ in range(task.max_episode_steps):
        if recipe.noise > 0:
            label = task.expert_actions()[0]
            flown = np.clip(label + recipe.noise * rng.standard_normal(label.shape), -1.0, 1.0)
            task.step(flown[None])
            command = flown * task.limit
            action = flown
        else:
            task.step(zeros)
            command = task.world.control_info()["command"][0, task.learned_idx]
            action = np.clip(command / task.limit, -1.0, 1.0)
            label = action
        out = task.outcome()
        obs.append(task.observations()[0])
        acts.append(action)
        labels.append(label)
        cmds.append(command)
        rews.append(out["reward"][0])
        terms.append(bool(out["terminated"][0]))
        truncs.append(bool(out["truncated"][0]))
        if terms[-1] or truncs[-1]:
            break
    # The expert's action in the last state too (the Minari view's infos hold one per
    # observation).
    final = task.expert_actions()[0]
    return {
        "observations": np.array(obs, np.float32),
        "actions": np.array(acts, np.float32),
        "expert_actions": np.array(labels, np.float32),
        "final_expert_action": np.asarray(final, np.float32),
        "commands": np.array(cmds),
        "rewards": np.array(rews),
        "terminations": np.array(terms),
        "truncations": np.array(truncs),
        "seed": np.array(seed),
        "world_seed": np.array(world),
    }
