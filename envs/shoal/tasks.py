"""Shoal-Bench: frozen tasks, from the paper's idealisation to the ocean (docs/bench.md).

A task is a scenario preset (the water, the vehicles, what a follower knows), the environment's
settings (``Task.kwargs``: the observation's version, the reward), the split of environment
seeds into training and test seeds (disjoint), the scenario its test episodes fly
(``ocean-gridded-v1`` tests on a held-out current field) and the definition of its metrics (the
window after convergence they are measured in). A task never changes under its name: the
scenario each split resolves to is pinned by its SHA-256 (``Task.scenario_sha256``, checked by
the tests and by ``Task.check_frozen``); a change makes a new version.

The v1 tasks keep the observation they were frozen with (``observation_version = 1``): where
the followers hear the leader over a link it reads the leader's velocity and the nearest
vehicle from the other vehicles' own navigation (what no follower could know). Their v2
successors (``paper-noisy-v2``, ``ocean-v2``, ``ocean-gridded-v2``, ``swarm-v2``) fly the same
scenarios with the observation of version 2 — everything a follower sees is what it could know
— and a reward whose optimum is the metric's to first order (no effort or smoothness terms;
docs/bench.md). The exact-information tasks (the leader's path known) have the same
observation under either version, bit for bit, and stay v1. ``ocean-v3`` is the ocean tier's
second round (the preset ``ocean_v3``: the current estimated, not known; a slower, lossier modem;
docs/ocean.md) with the v2 environment.

Seeds are environment seeds, as ``reset(seed=…)`` takes them: test episode i is what
``gymnasium.make(task.gym_id).reset(seed=task.test_seeds[i])`` flies (its follower_0; every
follower in ``pettingzoo.make("parallel", task.gym_id)``), on the world seed the environments
derive from it (``world_seed``). Train on ``train_seeds`` only.

>>> import shoal.tasks
>>> [t.name for t in shoal.tasks.TASKS.values()][:2]
['paper-v1', 'paper-noisy-v1']
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

from shoal._core import Scenario
from shoal.seeding import world_seed

__all__ = ["TASKS", "Task", "TaskChangedError", "get", "names", "world_seed"]

#: Every task's metrics, measured on the true slot distance d of every follower (the core's
#: samples: at reset and after every control step) from ``window_start`` on.
METRICS = {
    "slot_rmse": "sqrt(mean d²) over the window, pooled over the followers (m)",
    "p95_distance": "95th percentile of d over the window's samples and followers (m)",
    "max_distance": "the largest d in the window, any follower (m)",
    "energy": "propulsive work per follower: ∑ |τ · ν| Δt over the episode (J)",
    "chattering": "the chattering index, mean over the followers: the command's total "
    "variation per second, summed over its components in their own units (thrusters or "
    "wrench: N/s and N·m/s; the LAUV's propeller N/s plus its four fins rad/s: an index, not a "
    "physical quantity; docs/ocean.md reports the two apart)",
    "collisions": "control steps with two vehicles closer than the collision distance",
    "packets": "acoustic packets received per follower (0 without a link)",
}
#: Lower is better for every metric.
LOWER_IS_BETTER = tuple(METRICS)


class TaskChangedError(ValueError):
    """A frozen task's scenario no longer resolves to the text it was frozen with (a
    ``ValueError``: the CLIs report it in one line, exit 2)."""


@dataclass(frozen=True)
class Task:
    """One frozen task (module docstring). ``scenario`` and ``test_scenario`` are presets."""

    name: str
    description: str
    scenario: str
    test_scenario: str
    train_seeds: range
    test_seeds: range
    #: SHA-256 of the resolved scenario TOML of (training, test), shipped paths made relative.
    scenario_sha256: tuple[str, str]
    #: Keyword arguments of the task's environments (``FormationTask``'s): part of the task.
    kwargs: dict[str, Any] = field(default_factory=dict)
    #: What a policy for the task must take and give, and where its metrics start: the
    #: followers (PettingZoo agents), one follower's observation and action sizes, and the
    #: window's start (s). Facts of the frozen scenarios and settings, written here so that
    #: listing the tasks builds no world (tests/test_tasks.py checks them against the envs).
    followers: int = 0
    observation_size: int = 0
    action_size: int = 0
    window_from: float = 0.0

    @property
    def gym_id(self) -> str:
        """The Gymnasium id (one learned follower, follower_0) and PettingZoo id (every
        follower) of the task's training scenario."""
        return f"shoal/bench-{self.name}"

    @property
    def version(self) -> int:
        return int(self.name.rsplit("-v", 1)[1])

    def window_start(self) -> float:
        """Where the metrics' window starts (s): the test scenario's ``[metrics]
        convergence_time``, the time from which Table 2 and the ocean tier measure (frozen
        with the scenario: ``window_from``)."""
        return self.window_from

    def resolved_sha256(self) -> tuple[str, str]:
        """The digests ``scenario_sha256`` pins, computed now."""
        return scenario_digest(self.scenario), scenario_digest(self.test_scenario)

    def check_frozen(self) -> None:
        """``TaskChangedError`` if the task's scenarios changed since it was frozen."""
        now = self.resolved_sha256()
        if now != self.scenario_sha256:
            raise TaskChangedError(
                f"task {self.name}'s scenarios ({self.scenario}, {self.test_scenario}) resolve to "
                f"sha256 {now}, not the frozen {self.scenario_sha256}: a task never changes "
                "under its name (restore the preset, or register a new version)"
            )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description (what ``shoal-agents bench --list --json`` prints)."""
        return {
            "name": self.name,
            "version": self.version,
            "description": self.description,
            "gym_id": self.gym_id,
            "scenario": self.scenario,
            "test_scenario": self.test_scenario,
            "train_seeds": [self.train_seeds.start, self.train_seeds.stop],
            "test_seeds": [self.test_seeds.start, self.test_seeds.stop],
            "scenario_sha256": list(self.scenario_sha256),
            "kwargs": dict(self.kwargs),
            "followers": self.followers,
            "observation_size": self.observation_size,
            "action_size": self.action_size,
            "window_start": self.window_start(),
            "metrics": METRICS,
            "lower_is_better": list(LOWER_IS_BETTER),
        }


def scenario_digest(preset: str) -> str:
    """SHA-256 of a preset's resolved TOML (every key, defaults filled in), with the paths of
    Shoal's shipped data files written relative to its data folder (so the digest does not
    depend on where Shoal is installed)."""
    from shoal.currents import data_dir

    text = Scenario(preset).to_toml()
    text = text.replace(str(data_dir()) + "/", "shoal/data/")
    return hashlib.sha256(text.encode()).hexdigest()


TRAIN = range(0, 1_000_000)
TEST = range(1_000_000, 1_000_100)
#: The v1 tasks' environment: the observation they were frozen with.
V1 = {"observation_version": 1}
#: The v2 tasks' environment: the honest observation (docs/envs.md) and a reward whose optimum
#: is the slot RMSE's to first order: the formation term alone (ℓ = 1 m, the scenario's score
#: length: at ℓ = 0.25 m PPO from scratch never found the slot, docs/bench.md), the collision
#: penalty kept.
V2 = {
    "observation_version": 2,
    "reward_weights": {"formation": 1.0, "effort": 0.0, "smoothness": 0.0, "collision": 10.0},
    "reward_length": 1.0,
}
_PAPER = "59b9202e6e62fe7c6612a27d907e5a3c842a2ecc41f04bdeb141cb1b2e6c9a87"
_NOISY = "7fb3c44795b00b6c99eb9ab23d09299ffe63c007051395ede8c74f55da00e34c"
_STEP = "106f7b8cc981d7d7341b82e9a9a160b1c70f7e3197c63ffda861f27511db654b"
_LAUV = "0021c0948f47d8b0fd2cba6f51640e56daee8a68aa71188a186e3651d4ef6cae"
_OCEAN = "6ee896210bdb8552b91fadaa0e47004a9df7d1d866cbfee3c59eec624b41f292"
_GRIDDED = (
    "a9766eb50e0a9ec0ec8736961764e60f25ff5c567d8af2105b89fb6d64f5e53c",
    "7124a1f81be43cb0357e4498a2046e42f89ec79626261355a551cceb6e21bc97",
)
_SWARM = "9b3352cc76e57ef7f6e9b49390f982f06b658f045c3bae24a2a4610c25ec841d"
_OCEAN_V3 = "d49af4f3651a1462be5a4ed1494395b938292ce69b0578f88f179bdedf33b68a"
_HONEST = (
    " Every observation value is what the follower could know (the leader as it reckons "
    "it from its packets, its teammates at their slots on that belief)"
)

TASKS: dict[str, Task] = {
    t.name: t
    for t in (
        Task(
            "paper-v1",
            "The paper's scenario as Table 2 reproduces it: eq. 24 thrusters, the layered jet, "
            "the ±20 N disturbance, the leader's desired path known exactly",
            "paper", "paper", TRAIN, TEST, (_PAPER, _PAPER), V1,
            2, 27, 3, 11.0,
        ),
        Task(
            "paper-noisy-v1",
            "The paper's water with realistic information: the leader heard over the acoustic "
            "link, DVL/USBL navigation, noisy attitude sensors",
            "paper_noisy", "paper_noisy", TRAIN, TEST, (_NOISY, _NOISY), V1,
            2, 28, 3, 11.0,
        ),
        Task(
            "current-step-v1",
            "A straight run through a uniform current that switches abruptly at t = 30 s",
            "current_step", "current_step", TRAIN, TEST, (_STEP, _STEP), V1,
            2, 27, 3, 11.0,
        ),
        Task(
            "torpedo-v1",
            "The real LAUV (one propeller, four tail fins) in the paper's water, exact "
            "information",
            "paper_lauv", "paper_lauv", TRAIN, TEST, (_LAUV, _LAUV), V1,
            2, 29, 5, 30.0,
        ),
        Task(
            "ocean-v1",
            "The ocean tier: the real LAUV, the acoustic link, DVL/USBL navigation, a harder "
            "sea, two helix turns through both layer boundaries",
            "ocean", "ocean", TRAIN, TEST, (_OCEAN, _OCEAN), V1,
            2, 30, 5, 30.0,
        ),
        Task(
            "ocean-gridded-v1",
            "The ocean tier in gridded eddy fields: three for training, test episodes on a "
            "held-out field",
            "ocean_gridded", "ocean_gridded_test", TRAIN, TEST, _GRIDDED, V1,
            2, 30, 5, 30.0,
        ),
        Task(
            "swarm-v1",
            "Eight followers in ocean conditions; a follower's observation does not depend on "
            "the team size",
            "swarm", "swarm", TRAIN, TEST, (_SWARM, _SWARM), V1,
            8, 30, 5, 30.0,
        ),
        Task(
            "paper-noisy-v2",
            "paper-noisy-v1's scenario with the observation of version 2." + _HONEST,
            "paper_noisy", "paper_noisy", TRAIN, TEST, (_NOISY, _NOISY), V2,
            2, 28, 3, 11.0,
        ),
        Task(
            "ocean-v2",
            "ocean-v1's scenario with the observation of version 2." + _HONEST,
            "ocean", "ocean", TRAIN, TEST, (_OCEAN, _OCEAN), V2,
            2, 30, 5, 30.0,
        ),
        Task(
            "ocean-gridded-v2",
            "ocean-gridded-v1's scenarios (test episodes on the held-out field) with the "
            "observation of version 2." + _HONEST,
            "ocean_gridded", "ocean_gridded_test", TRAIN, TEST, _GRIDDED, V2,
            2, 30, 5, 30.0,
        ),
        Task(
            "swarm-v2",
            "swarm-v1's scenario with the observation of version 2." + _HONEST,
            "swarm", "swarm", TRAIN, TEST, (_SWARM, _SWARM), V2,
            8, 30, 5, 30.0,
        ),
        Task(
            "ocean-v3",
            "The ocean tier, round 2 (preset ocean_v3): the current estimated from the DVL's "
            "two tracks, a packet every 2 s with 20 % lost, a 1° relative bearing, the fins' "
            "0.2 s lag; the observation of version 2." + _HONEST,
            "ocean_v3", "ocean_v3", TRAIN, TEST, (_OCEAN_V3, _OCEAN_V3), V2,
            2, 30, 5, 30.0,
        ),
    )
}  # fmt: skip


def names() -> list[str]:
    """The tasks' names, in the suite's order (from the paper to the ocean)."""
    return list(TASKS)


def get(name: str) -> Task:
    """A task by name; ``ValueError`` listing the tasks for an unknown one."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}: one of {', '.join(TASKS)}") from None
