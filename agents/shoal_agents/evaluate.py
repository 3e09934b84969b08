"""Score a follower policy on held-out seeds with the core's formation metrics.

Each episode is a full run of the scenario from world seed ``seed + i`` with every follower
flown by the policy — exactly what ``shoal run`` does for an analytic controller on the same
seed, so both report the same numbers (tested).
"""

from __future__ import annotations

import math
import sys
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from shoal import World
from shoal.formation import FormationTask
from tqdm import tqdm

from shoal_agents.policies import Policy

T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
       9: 2.262, 10: 2.228, 15: 2.131, 20: 2.086, 30: 2.042}  # fmt: skip


def t95(dof: int) -> float:
    """Two-sided 95 % Student-t quantile (1.96 beyond 30 degrees of freedom)."""
    if dof <= 0:
        return math.nan
    keys = [k for k in T95 if k >= dof]
    return T95[min(keys)] if keys else 1.96


@dataclass
class EvaluationResult:
    policy: str
    scenario: str
    seeds: list[int]
    formation_score: float
    formation_score_ci95: float
    chattering_index: float
    control_effort: float
    collisions: int
    episodes: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def run_episode(policy: Policy, scenario: str, seed: int, steps: int | None = None) -> dict:
    """One full episode; returns the core's metrics dict."""
    if policy.is_analytic:
        world = World(scenario, 1)
        for name in world.vehicle_names[1:]:
            world.set_controller(name, policy.controller)
        world.reset(seed=seed)
        n = round(world.duration / world.control_dt) if steps is None else steps
        zeros = np.zeros((1, world.num_vehicles, world.action_dim))
        for _ in range(n):
            if world.step(zeros)["status"][0] != 0:
                break
        return world.metrics(0)
    task = FormationTask(scenario=scenario, num_envs=1, learned="all")
    task.reset([seed])
    n = task.max_episode_steps if steps is None else steps
    for _ in range(n):
        obs = task.observations()[0]
        action = policy.act(obs)  # type: ignore[misc]
        task.step(np.asarray(action, dtype=np.float64)[None])
        out = task.outcome(np.asarray(action, dtype=np.float64)[None])
        if out["terminated"][0]:
            break
    return task.world.metrics(0)


def evaluate(
    policy: Policy, *, scenario: str = "paper", episodes: int = 5, seed: int = 0,
    steps: int | None = None,
) -> EvaluationResult:  # fmt: skip
    """Evaluate `policy` on seeds seed, seed + 1, …; mean and 95 % CI over episodes."""
    if episodes < 1:
        raise ValueError(f"episodes must be ≥ 1, got {episodes}")
    rows = []
    seeds = [seed + i for i in range(episodes)]
    for s in tqdm(seeds, desc=f"evaluate {policy.name}", disable=not sys.stderr.isatty()):
        m = run_episode(policy, scenario, s, steps)
        followers = m["followers"]
        rows.append({
            "seed": s,
            "formation_score": float(np.mean([f["formation_score"] for f in followers.values()])),
            "chattering_index": float(np.mean([f["chattering_index"] for f in followers.values()])),
            "control_effort": float(np.mean([f["control_effort"] for f in followers.values()])),
            "collision_steps": int(m["collision_steps"]),
            "followers": followers,
        })  # fmt: skip
    scores = np.array([r["formation_score"] for r in rows])
    ci = (
        t95(len(scores) - 1) * scores.std(ddof=1) / math.sqrt(len(scores))
        if len(scores) > 1
        else math.nan
    )
    return EvaluationResult(
        policy=policy.name,
        scenario=scenario,
        seeds=seeds,
        formation_score=float(scores.mean()),
        formation_score_ci95=float(ci),
        chattering_index=float(np.mean([r["chattering_index"] for r in rows])),
        control_effort=float(np.mean([r["control_effort"] for r in rows])),
        collisions=int(sum(r["collision_steps"] > 0 for r in rows)),
        episodes=rows,
    )
