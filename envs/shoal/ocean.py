"""The formation table of the ocean tier (`shoal run ocean`, benchmarks/bench_ocean.py).

Per controller, over a batch of seeded envs: whether every follower converged (the core's
convergence time: from then on within `[metrics] convergence_threshold`, 1 m in `ocean`); the
max slot distance after 30 s (each env's worst follower) as the mean, the 95th percentile and the
worst seed; the steady-state slot distance (RMS over the same window); chattering; propulsive
energy; acoustic packets received. Distances are to the true slots (``World.references()``),
whatever the followers believe. The window is fixed, not "after the convergence time": after
the time from which the distance stays under a threshold, the max is under that threshold by
construction."""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from shoal._core import World

#: The window starts no earlier than this (s): the ocean tier's followers start 1–2 m and up to
#: 30° off their slots.
STEADY_FROM = 30.0


def _drop_section(text: str, name: str) -> str:
    """The TOML text without the table ``[name]`` (a resolved scenario's layout: a header line,
    then its keys up to the next header)."""
    return re.sub(r"(?m)^\[" + re.escape(name) + r"\]\n(?:(?!\[).*\n?)*", "", text)


#: A perfect acoustic link: the leader's true state every control step, lost never, heard at
#: the next step (0.1 s old).
PERFECT_LINK = (
    "[acoustic]\nperiod = 0.1\nprocessing_delay = 0.0\nsound_speed = 10000.0\nloss = 0.0\n"
    "max_range = 100000.0\n"
)


def oracle_toml(scenario_toml: str, link: bool = True, navigation: bool = True) -> str:
    """The same scenario with exact information: the leader's true state over a perfect link
    (the same course-framed anchor, so the rows compare) and navigation on the true state (no
    ``[navigation]``); ``link`` / ``navigation`` False keep that part as it is. A scenario that
    hears its leader exactly already (no ``[acoustic]``: ``paper_lauv``) keeps its anchor."""
    text = scenario_toml
    if navigation:
        text = _drop_section(text, "navigation")
    if link and re.search(r"(?m)^\[acoustic\]$", text):  # a scenario without a link keeps none
        text = _drop_section(text, "acoustic") + "\n" + PERFECT_LINK
    return text


def fly_table(world: World, seeds: list[int], steps: int | None = None) -> dict[str, Any]:
    """Fly ``world`` (its controllers as set) over ``seeds`` (one env each) and summarise."""
    world.reset(seed=seeds)
    n = round(world.duration / world.control_dt) if steps is None else steps
    zero = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    dist = np.zeros((n, world.num_envs, world.num_vehicles - 1))
    energy = np.zeros(world.num_envs)
    for k in range(n):
        state = world.step(zero)
        ref = world.references()["eta"][:, 1:, :3]
        dist[k] = np.linalg.norm(state["position"][:, 1:] - ref, axis=-1)
        # Propulsive work: thrust times surge speed, the followers summed.
        power = np.abs(state["thrust"][:, 1:, 0] * state["body_velocity"][:, 1:, 0])
        energy += power.sum(axis=1) * world.control_dt
    t = (np.arange(n) + 1) * world.control_dt
    info = world.control_info()
    per_env = []
    for e in range(world.num_envs):
        m = world.metrics(e)
        names = world.vehicle_names[1:]
        conv = [m["followers"][f]["convergence_time"] for f in names]
        converged = all(c is not None and np.isfinite(c) for c in conv)
        window = t >= STEADY_FROM
        d = dist[window, e] if window.any() else dist[-1:, e]
        per_env.append(
            {
                "seed": seeds[e],
                "converged": converged,
                "status": int(state["status"][e]),
                "max_after": float(d.max()),
                "steady_rms": float(np.sqrt((d**2).mean())),
                "chattering": float(
                    np.mean([m["followers"][f]["chattering_index"] for f in names])
                ),
                "energy_j": float(energy[e]),
                "packets_sent": int(info["packets_sent"][e, 1:].sum()),
                "packets_received": int(info["packets_received"][e, 1:].sum()),
            }
        )
    mx = np.array([p["max_after"] for p in per_env])
    return {
        "seeds": seeds,
        "all_converged": all(p["converged"] for p in per_env),
        "max_after_mean": float(mx.mean()),
        "max_after_p95": float(np.percentile(mx, 95)),
        "max_after_worst": float(mx.max()),
        "worst_seed": int(seeds[int(mx.argmax())]),
        "steady_rms_mean": float(np.mean([p["steady_rms"] for p in per_env])),
        "chattering_mean": float(np.mean([p["chattering"] for p in per_env])),
        "energy_j_mean": float(np.mean([p["energy_j"] for p in per_env])),
        "packets_received_fraction": float(
            sum(p["packets_received"] for p in per_env)
            / max(1, sum(p["packets_sent"] for p in per_env))
        ),
        "envs": per_env,
    }


def ocean_table(
    scenario_toml: str, kinds: list[str], seeds: list[int], steps: int | None = None
) -> dict[str, Any]:
    """Every controller kind in ``kinds`` flying the followers of the scenario, and the
    adaptive SMC again with exact information: the leader over a perfect link, exact navigation."""
    rows: dict[str, Any] = {}
    for label, text, kind in [(k, scenario_toml, k) for k in kinds] + [
        (
            "adaptive_smc (perfect link, exact navigation)",
            oracle_toml(scenario_toml),
            "adaptive_smc",
        )
    ]:
        world = World.from_toml(text, len(seeds))
        for name in world.vehicle_names[1:]:
            world.set_controller(name, kind)
        rows[label] = fly_table(world, seeds, steps)
    return rows


def format_table(rows: dict[str, Any]) -> str:
    """The table as text."""
    head = (
        f"{'run':<44}{'conv.':>6}{'max mean':>10}{'p95':>8}{'worst':>8}{'steady':>8}"
        f"{'chat N/s':>10}{'energy J':>10}{'packets':>9}"
    )
    lines = [head, "-" * len(head)]
    for name, r in rows.items():
        lines.append(
            f"{name:<44}{'all' if r['all_converged'] else 'NO':>6}{r['max_after_mean']:>10.3f}"
            f"{r['max_after_p95']:>8.3f}{r['max_after_worst']:>8.3f}{r['steady_rms_mean']:>8.3f}"
            f"{r['chattering_mean']:>10.1f}{r['energy_j_mean']:>10.0f}"
            f"{100 * r['packets_received_fraction']:>8.0f}%"
        )
    return "\n".join(lines)
