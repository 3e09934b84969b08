"""Follower policies: the analytic controllers (flown inside the Rust step), trivial baselines,
and learned policies (SB3 ``model.zip``, RLlib checkpoint folders, behaviour-cloned ``.pt``)
acting on the environments' observations. This module holds what they are (``Policy``, the
act-function type, the names of the analytic controllers and of the baselines, the keys of a
saved task); ``shoal_agents.loading.load_policy`` makes one from its name or path.

A learned policy carries the task it was trained on (``Policy.task``: the scenario, the action
mode and the other keyword arguments of ``FormationTask`` that change what an observation or an
action means), read from the saved model itself, so that it is evaluated on the task it learned.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from shoal.formation import ANALYTIC, TASK_ARGUMENTS

__all__ = ["ANALYTIC", "BASELINES", "EVAL_TASK_KEYS", "MODEL_FORMAT", "MODEL_KEY", "TASK_KEYS",
           "ActFn", "Policy", "PolicyError"]  # fmt: skip

BASELINES = ("zero", "random")
# The FormationTask arguments saved with a learned policy (what it was trained on) ...
TASK_KEYS = tuple(name for name, arg in TASK_ARGUMENTS.items() if arg.saved)
# ... and those that evaluation reuses: what an observation or an action means. The
# randomisation, the episode length and the reward are the evaluation's own conditions.
EVAL_TASK_KEYS = tuple(name for name, arg in TASK_ARGUMENTS.items() if arg.meaning)
#: The observation version of a saved policy that records none (trained before versions).
LEGACY_OBSERVATION_VERSION = 1
# The key under which `train` stores the task in SB3's model data (model.zip's "data" file).
MODEL_KEY = "shoal_agents"
MODEL_FORMAT = "shoal-agents.model/1"

ActFn = Callable[[NDArray[np.float32]], NDArray[np.float32]]


class PolicyError(ValueError):
    """A policy that failed while it flew: it raised, ran past its time budget, or returned
    actions of the wrong shape or not finite. The message names the policy (a ``ValueError``:
    the CLIs report it in one line, exit status 2)."""


@dataclass
class Policy:
    """A follower policy. ``controller`` names an analytic controller flown by the core;
    otherwise ``act`` maps observations (n, obs_dim) to normalised actions (n, A).

    ``task`` holds the ``FormationTask`` arguments a learned policy was trained with
    (``scenario``, ``action_mode`` …; empty for the analytic controllers and baselines) and
    ``task_source`` where they were read from."""

    name: str
    controller: str | None = None
    act: ActFn | None = None
    task: dict[str, Any] = field(default_factory=dict)
    obs_dim: int | None = None
    action_dim: int | None = None
    task_source: str = "none"
    #: Called with each episode's world seed before it starts (a stateful policy's re-seed).
    reset: Callable[[int], None] | None = None
    #: For a policy that acts in any action size (the baselines): its act function in a task
    #: of that size (an observation's length does not tell it: extras such as the packet's
    #: age follow the action part).
    act_for: Callable[[int], ActFn] | None = None
    #: A torch module computing ``act`` (obs (n, obs_dim) float32 → actions (n, A)), for export;
    #: with memory, (obs, memory (n, memory_dim)) → (actions, the next memory).
    module: Any = None
    #: The size of a policy's memory per follower (0: stateless). A policy with memory keeps it
    #: between calls of ``act`` (one row per follower, in the order it is given them) and
    #: starts each episode from zeros at ``reset``.
    memory_dim: int = 0
    #: Called with the ``FormationTask`` the policy is about to fly and the scenario's name
    #: (``make_task``): a ``ValueError`` naming what of the policy's own record (an ONNX
    #: contract's action limits, control period, observation) the task contradicts.
    check_env: Callable[[Any, str], None] | None = None

    def act_in(self, action_dim: int) -> ActFn:
        """The act function in a task of ``action_dim`` actions."""
        if self.act_for is not None:
            return self.act_for(action_dim)
        assert self.act is not None, "an analytic controller has no act function"
        return self.act

    @property
    def is_analytic(self) -> bool:
        return self.controller is not None

    @property
    def scenario(self) -> str | None:
        """The scenario the policy was trained on, if it records one."""
        scenario = self.task.get("scenario")
        return None if scenario is None else str(scenario)

    def task_kwargs(self) -> dict[str, Any]:
        """The ``FormationTask`` arguments evaluation must use for this policy. A learned
        policy that records no observation version learned version 1 (it was saved before
        there were versions)."""
        kwargs = {k: self.task[k] for k in EVAL_TASK_KEYS if self.task.get(k) is not None}
        if self.act is not None and self.act_for is None and self.task_source != "none":
            kwargs.setdefault("observation_version", LEGACY_OBSERVATION_VERSION)
        return kwargs

    def check_task(self, obs_dim: int, action_dim: int, scenario: str) -> None:
        """A ``ValueError`` if the policy cannot act in a task of these dimensions."""
        trained = f" (trained on {self.scenario!r})" if self.scenario else ""
        hint = (" (shoal-agents bench --list shows each task's sizes; train --task NAME "
                "trains a policy for one)")  # fmt: skip
        if self.action_dim is not None and self.action_dim != action_dim:
            raise ValueError(f"{self.name} acts in {self.action_dim} dimensions{trained}; "
                             f"scenario {scenario!r} takes {action_dim}{hint}")  # fmt: skip
        if self.obs_dim is not None and self.obs_dim != obs_dim:
            raise ValueError(f"{self.name} reads {self.obs_dim} observation values{trained}; "
                             f"scenario {scenario!r} gives {obs_dim}{hint}")  # fmt: skip
