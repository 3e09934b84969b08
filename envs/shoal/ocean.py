"""The formation table of the ocean tier (`shoal run ocean`, benchmarks/bench_ocean.py).

Per controller, over a batch of seeded envs: whether every follower converged (the core's
convergence time: from then on within `[metrics] convergence_threshold`, 1 m in `ocean`); the
max slot distance after 30 s per follower as the mean and the 95th percentile over seeds ×
followers (each seed's worst follower's p95 beside it) and the worst seed; the steady-state slot
distance's mean and RMS over the same window; chattering per unit (thrust N/s, fins rad/s), the
law's σ sign changes and the fins' direction reversals; propulsive energy; acoustic packets
received. Distances are to the true slots (``World.references()``),
whatever the followers believe. The window is fixed, not "after the convergence time": after
the time from which the distance stays under a threshold, the max is under that threshold by
construction."""

from __future__ import annotations

from typing import Any

import numpy as np

from shoal._core import Scenario, World

#: The window starts no earlier than this (s): the ocean tier's followers start 1–2 m and up to
#: 30° off their slots.
STEADY_FROM = 30.0


#: A perfect acoustic link: the leader's true state every control step, lost never, heard at
#: the next step (0.1 s old).
PERFECT_LINK = {
    "period": 0.1,
    "processing_delay": 0.0,
    "sound_speed": 10000.0,
    "loss": 0.0,
    "max_range": 100000.0,
}


def oracle(scenario: Scenario, link: bool = True, navigation: bool = True) -> Scenario:
    """The same scenario with exact information: the leader's true state over a perfect link
    (the same course-framed anchor, so the rows compare) and navigation on the true state (no
    ``[navigation]``); ``link`` / ``navigation`` False keep that part as it is. A scenario that
    hears its leader exactly already (no ``[acoustic]``: ``paper_lauv``) keeps its anchor."""
    drop = ["navigation"] if navigation else []
    overrides = {}
    if link and "acoustic" in scenario.sections:  # a scenario without a link keeps none
        drop.append("acoustic")
        overrides["acoustic"] = PERFECT_LINK
    return scenario.derive(overrides, drop=drop)


def sign_changes(x: np.ndarray) -> np.ndarray:
    """Per column: the fraction of consecutive samples (axis 0) whose sign differs (a zero
    sample is no change)."""
    if len(x) < 2:
        return np.zeros(x.shape[1:])
    return ((np.sign(x[1:]) != np.sign(x[:-1])) & (x[1:] != 0) & (x[:-1] != 0)).mean(axis=0)


def fly_table(world: World, seeds: list[int], steps: int | None = None) -> dict[str, Any]:
    """Fly ``world`` (its controllers as set) over ``seeds`` (one env each) and summarise.

    Distances d are per follower, in the window t ≥ 30 s. The headline ``max_after_p95`` is the
    95th percentile over seeds × followers of each follower's max d; ``max_after_p95_worst`` the
    same over each seed's worst follower. ``steady_mean`` is the mean of d, ``steady_rms`` its
    root mean square (both over the window, per seed, then averaged over the seeds). Chattering
    is reported per unit: the propeller's thrust variation (N/s) and the fins' deflection rate
    (rad/s, mean over the four); ``sigma_flips`` the fraction of control steps in the window
    where the law's σ changes sign (per active slot, the worst), ``fin_reversals`` where a fin's
    motion reverses direction (the worst fin)."""
    world.reset(seed=seeds)
    n = round(world.duration / world.control_dt) if steps is None else steps
    nf = world.num_vehicles - 1
    zero = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    dist = np.zeros((n, world.num_envs, nf))
    thrust = np.zeros((n, world.num_envs, nf))
    fins = None
    sigma = np.zeros((n, world.num_envs, nf, 6))
    energy = np.zeros(world.num_envs)
    for k in range(n):
        state = world.step(zero)
        ref = world.references()["eta"][:, 1:, :3]
        dist[k] = np.linalg.norm(state["position"][:, 1:] - ref, axis=-1)
        thrust[k] = state["thrust"][:, 1:, 0]
        if "fins" in state:
            if fins is None:
                fins = np.zeros((n, world.num_envs, nf, state["fins"].shape[-1]))
            fins[k] = state["fins"][:, 1:]
        sigma[k] = world.control_info()["sigma"][:, 1:]
        # Propulsive work: thrust times surge speed, the followers summed.
        power = np.abs(state["thrust"][:, 1:, 0] * state["body_velocity"][:, 1:, 0])
        energy += power.sum(axis=1) * world.control_dt
    t = (np.arange(n) + 1) * world.control_dt
    window = t >= STEADY_FROM
    if not window.any():
        window = t >= t[-1]
    info = world.control_info()
    dt = world.control_dt
    per_env = []
    for e in range(world.num_envs):
        m = world.metrics(e)
        names = world.vehicle_names[1:]
        conv = [m["followers"][f]["convergence_time"] for f in names]
        converged = all(c is not None and np.isfinite(c) for c in conv)
        d = dist[window, e]
        sig = sigma[window, e].reshape(int(window.sum()), nf * 6)
        active = np.abs(sig).sum(axis=0) > 0
        row = {
            "seed": seeds[e],
            "converged": converged,
            "status": int(state["status"][e]),
            "max_after_per_follower": d.max(axis=0).tolist(),
            "max_after": float(d.max()),
            "steady_mean": float(d.mean()),
            "steady_rms": float(np.sqrt((d**2).mean())),
            "thrust_chattering_n_per_s": float(
                np.abs(np.diff(thrust[window, e], axis=0)).sum(0).mean() / (window.sum() * dt)
            ),
            "sigma_flips": float(sign_changes(sig[:, active]).max()) if active.any() else 0.0,
            "energy_j": float(energy[e]),
            "packets_sent": int(info["packets_sent"][e, 1:].sum()),
            "packets_received": int(info["packets_received"][e, 1:].sum()),
        }
        if fins is not None:
            moves = np.diff(fins[window, e], axis=0)
            motion = moves.reshape(moves.shape[0], nf * moves.shape[-1])
            row["fin_rate_rad_per_s"] = float(np.abs(motion).mean() / dt) if len(motion) else 0.0
            row["fin_reversals"] = float(sign_changes(motion).max())
        per_env.append(row)
    per_follower = np.array([p["max_after_per_follower"] for p in per_env]).ravel()
    mx = np.array([p["max_after"] for p in per_env])

    def mean(key: str) -> float:
        return float(np.mean([p[key] for p in per_env])) if key in per_env[0] else float("nan")

    return {
        "seeds": seeds,
        "all_converged": all(p["converged"] for p in per_env),
        "max_after_mean": float(per_follower.mean()),
        "max_after_p95": float(np.percentile(per_follower, 95)),
        "max_after_p95_worst": float(np.percentile(mx, 95)),
        "max_after_worst": float(mx.max()),
        "worst_seed": int(seeds[int(mx.argmax())]),
        "steady_mean": mean("steady_mean"),
        "steady_rms": mean("steady_rms"),
        "thrust_chattering_n_per_s": mean("thrust_chattering_n_per_s"),
        "fin_rate_rad_per_s": mean("fin_rate_rad_per_s"),
        "sigma_flips": float(max(p["sigma_flips"] for p in per_env)),
        "sigma_flips_mean": mean("sigma_flips"),
        "fin_reversals": float(max(p.get("fin_reversals", 0.0) for p in per_env)),
        "fin_reversals_mean": mean("fin_reversals"),
        "energy_j_mean": mean("energy_j"),
        "packets_received_fraction": float(
            sum(p["packets_received"] for p in per_env)
            / max(1, sum(p["packets_sent"] for p in per_env))
        ),
        "envs": per_env,
    }


def ocean_table(
    scenario: Scenario, kinds: list[str], seeds: list[int], steps: int | None = None
) -> dict[str, Any]:
    """Every controller kind in ``kinds`` flying the followers of the scenario, and the
    adaptive SMC again with exact information: the leader over a perfect link, exact navigation."""
    rows: dict[str, Any] = {}
    for label, variant, kind in [(k, scenario, k) for k in kinds] + [
        ("adaptive_smc (perfect link, exact navigation)", oracle(scenario), "adaptive_smc")
    ]:
        world = World(variant, len(seeds))
        for name in world.vehicle_names[1:]:
            world.set_controller(name, kind)
        rows[label] = fly_table(world, seeds, steps)
    return rows


def format_table(rows: dict[str, Any]) -> str:
    """The table as text (``fly_table``'s names: p95 over seeds × followers, the p95 of each
    seed's worst follower beside it; the steady-state mean and RMS; chattering per unit)."""
    head = (
        f"{'run':<44}{'conv.':>6}{'max mean':>9}{'p95':>7}{'p95 w':>7}{'worst':>7}"
        f"{'mean':>7}{'RMS':>7}{'X N/s':>7}{'δ r/s':>7}{'σ flip':>7}{'δ rev':>7}"
        f"{'energy J':>9}{'packets':>8}"
    )
    lines = [head, "-" * len(head)]
    for name, r in rows.items():
        lines.append(
            f"{name:<44}{'all' if r['all_converged'] else 'NO':>6}{r['max_after_mean']:>9.3f}"
            f"{r['max_after_p95']:>7.3f}{r['max_after_p95_worst']:>7.3f}"
            f"{r['max_after_worst']:>7.3f}{r['steady_mean']:>7.3f}{r['steady_rms']:>7.3f}"
            f"{r['thrust_chattering_n_per_s']:>7.1f}{r['fin_rate_rad_per_s']:>7.2f}"
            f"{100 * r['sigma_flips']:>6.0f}%{100 * r['fin_reversals']:>6.0f}%"
            f"{r['energy_j_mean']:>9.0f}{100 * r['packets_received_fraction']:>7.0f}%"
        )
    return "\n".join(lines)
