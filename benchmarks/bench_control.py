"""Control quality against the paper and the fidelity targets, measured (not a timed test).

    python benchmarks/bench_control.py [--seeds 20] [--quick]

1. The paper scenario (eq. 24 thrusters, force allocation), seed 0, left follower: the Table-2
   statistics of the adaptive SMC against the paper's (max after t = 11 s ≤ the paper's,
   RMSE from t = 0 ≤ 1.5× the paper's), adaptive vs traditional SMC (RMSE and ≥ 5× less
   chattering), and every figure's mean ± 95 % CI over the seeds; the same in still water.
2. The ablation presets on seed 0: `paper_wrench` (fully actuated) and `paper_torpedo` (course,
   speed and depth guidance; stretch target: max slot distance after convergence ≤ 0.25 m).
3. The abrupt current change (`current_step`) over the seeds: the followers' peak slot
   distance and their chattering in the 20 s after the change, adaptive SMC vs the MPC shell
   with its flow forecast (target: ≥ 1.5× lower on both, means with CIs), also with the
   forecast off and with a forecast error, and the MPC's solve times (median, p99).
4. Robustness to ±30 % model error, sensor noise, and the leader-anchored formation with a
   communication delay.
Prints the numbers and the targets, saves `control.json` and `control_current_step.png`: into
`benchmarks/results/` with `--write-results` (the committed protocol: 20 seeds, not `--quick`;
then README's and docs/'s results blocks follow), else into `--results DIR` or
`out/bench_control/` (`destination.py`).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from typing import Any

import matplotlib

matplotlib.use("Agg")
import destination
import matplotlib.pyplot as plt
import numpy as np
import shoal
from shoal.cli import CONDITIONS, PAPER_TABLE2, RUNS, condition_scenario, seed_statistics
from shoal.stats import summary

#: The committed run's budget (``destination.Protocol``).
PROTOCOL = {"seeds": 20, "quick": False}
AXES = ("x", "y", "z")
LEFT = "follower_0"


def batch(
    scenario: shoal.Scenario, kind: str, seeds: list[int], steps: int | None = None
) -> dict[str, Any]:
    """Fly the followers with `kind` in a batch of one env per seed; per-step series of every
    env (slot distances, commands, MPC solve times)."""
    world = shoal.World(scenario, len(seeds))
    for name in world.vehicle_names[1:]:
        world.set_controller(name, kind)
    world.reset(seed=seeds)
    n = round(world.duration / world.control_dt) if steps is None else steps
    zeros = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    dist, cmds, micros, times = [], [], [], []
    t0 = time.perf_counter()
    for _ in range(n):
        state = world.step(zeros)
        refs = world.references()["eta"][..., :3]
        dist.append(np.linalg.norm(state["position"] - refs, axis=-1))
        info = world.control_info()
        cmds.append(info["command"])
        if kind == "adaptive_smc_mpc":
            micros.append(info["mpc_micros"][:, 1:].ravel())
        times.append(state["time"][0])
    wall = time.perf_counter() - t0
    return {
        "world": world,
        "time": np.array(times),
        "distance": np.array(dist),  # (K, E, V)
        "command": np.array(cmds),  # (K, E, V, A)
        "mpc_micros": np.concatenate(micros) if micros else np.zeros(0),
        "wall_s": wall,
    }


def window(run: dict[str, Any], t0: float, t1: float) -> dict[str, np.ndarray]:
    """Per env: the followers' peak slot distance and mean chattering (total variation of the
    commands per second) in [t0, t1)."""
    sel = (run["time"] >= t0) & (run["time"] < t1)
    d = run["distance"][sel][:, :, 1:]
    c = run["command"][sel][:, :, 1:]
    tv = np.abs(np.diff(c, axis=0)).sum(axis=(0, 3)) / (t1 - t0)  # (E, F)
    return {"peak_distance": d.max(axis=(0, 2)), "chattering": tv.mean(axis=1)}


def left_table(world: shoal.World, env: int = 0) -> dict[str, Any]:
    return world.metrics(env)["followers"][LEFT]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--quick", action="store_true", help="short runs, 4 seeds")
    destination.add_arguments(parser, what="control.json and control_current_step.png")
    args = parser.parse_args(argv)
    results = destination.destination(args, "bench_control", protocol=PROTOCOL,
                                      given=args.results)  # fmt: skip
    seeds = list(range(4 if args.quick else args.seeds))
    steps = 300 if args.quick else None
    out: dict[str, Any] = {
        "machine": platform.platform(),
        "python": sys.version.split()[0],
        "seeds": seeds,
    }
    checks: list[tuple[str, bool, str]] = []

    # 1. The paper scenario.
    paper: dict[str, Any] = {}
    for kind in RUNS:
        for condition in CONDITIONS:
            run = batch(condition_scenario("paper", condition), kind, seeds, steps)
            w = run["world"]
            paper.setdefault(kind, {})[condition] = {
                "seed_0": left_table(w),
                "seeds": seed_statistics(w),
                "mpc_micros": summary(run["mpc_micros"]) if run["mpc_micros"].size else None,
            }
            if kind == "adaptive_smc_mpc" and condition == "water":
                paper_micros = run["mpc_micros"]
    out["paper"] = paper
    a = paper["adaptive_smc"]["water"]["seed_0"]
    t = paper["traditional_smc"]["water"]["seed_0"]
    print("paper scenario (eq. 24 thrusters), left follower, seed 0 (paper in brackets)")
    print(f"{'axis':<6}{'pos max':>16}{'pos RMSE':>16}{'trad. RMSE':>12}")
    for i, axis in enumerate(AXES):
        ref = PAPER_TABLE2[axis]
        print(
            f"{axis:<6}{a['position_max'][i]:9.3f} ({ref['position_max']:.2f})"
            f"{a['position_rmse'][i]:9.3f} ({ref['position_rmse']:.2f})"
            f"{t['position_rmse'][i]:12.3f}"
        )
        checks.append(
            (
                f"paper: max |e_{axis}| after 11 s ≤ the paper's {ref['position_max']}",
                a["position_max"][i] <= ref["position_max"],
                f"{a['position_max'][i]:.3f} m",
            )
        )
        ratio = a["position_rmse"][i] / ref["position_rmse"]
        checks.append((f"paper: RMSE e_{axis} ≤ 1.5× the paper's", ratio <= 1.5, f"{ratio:.2f}×"))
        checks.append(
            (
                f"paper: adaptive beats traditional on RMSE e_{axis}",
                a["position_rmse"][i] < t["position_rmse"][i],
                f"{a['position_rmse'][i]:.3f} vs {t['position_rmse'][i]:.3f} m",
            )
        )
    ratio = t["chattering_index"] / max(a["chattering_index"], 1e-9)
    checks.append(("paper: chattering ≥ 5× lower than traditional", ratio >= 5.0, f"{ratio:.1f}×"))
    st = paper["adaptive_smc"]["water"]["seeds"]["left_follower"]["position_error"]
    print(
        f"over {len(seeds)} seeds, position max: "
        + ", ".join(
            f"{ax} {st[ax]['max']['mean']:.3f} ± {st[ax]['max']['ci95']:.3f}" for ax in AXES
        )
    )

    # 2. Ablation presets, seed 0.
    for preset in ("paper_wrench", "paper_torpedo"):
        run = batch(shoal.Scenario(preset), "adaptive_smc", [0], steps)
        conv = run["world"].scenario.metrics["convergence_time"]
        after = run["time"] >= conv
        peak = float(run["distance"][after][:, 0, 1:].max())
        out[preset] = {"seed_0": left_table(run["world"]), "max_slot_distance_after_m": peak}
        if preset == "paper_torpedo":
            checks.append(
                (
                    "stretch: torpedo max slot distance after convergence ≤ 0.25 m",
                    peak <= 0.25,
                    f"{peak:.3f} m",
                )
            )
        print(f"{preset}: max slot distance after {conv:g} s: {peak:.3f} m")

    # 3. The abrupt current change over the seeds.
    step = shoal.Scenario("current_step")
    change = step.section("flow")["change_time"]

    def mpc(**settings: Any) -> shoal.Scenario:
        return step.derive({"controller": {"mpc": settings}})

    variants = {
        "adaptive_smc": ("adaptive_smc", step),
        "adaptive_smc_mpc": ("adaptive_smc_mpc", step),
        "mpc_nowcast": ("adaptive_smc_mpc", mpc(forecast="now")),
        "mpc_no_flow_knowledge": ("adaptive_smc_mpc", mpc(forecast="none")),
        "mpc_smc_residual": ("adaptive_smc_mpc", mpc(observer_gain=0.0)),
        "mpc_forecast_error": (
            "adaptive_smc_mpc",
            mpc(forecast_gain_error=0.2, forecast_time_error=0.3),
        ),
    }
    step_runs: dict[str, Any] = {}
    series: dict[str, dict[str, Any]] = {}
    step_micros = np.zeros(0)
    for name, (kind, variant) in variants.items():
        run = batch(variant, kind, seeds)
        wdw = window(run, change, change + 20.0)
        series[name] = run
        step_runs[name] = {k: summary(v) for k, v in wdw.items()}
        step_runs[name]["per_seed"] = {k: v.tolist() for k, v in wdw.items()}
        if name == "adaptive_smc_mpc":
            step_micros = run["mpc_micros"]
    out["current_step"] = {k: v for k, v in step_runs.items()}
    smc = step_runs["adaptive_smc"]
    print(f"\ncurrent_step, 20 s after the change at {change:g} s, mean ± 95 % CI over seeds:")
    for name, r in step_runs.items():
        pk, ch = r["peak_distance"], r["chattering"]
        print(
            f"  {name:<22} peak slot distance {pk['mean']:.4f} ± {pk['ci95']:.4f} m, "
            f"chattering {ch['mean']:.1f} ± {ch['ci95']:.1f} N/s"
        )
    for key, label in (("peak_distance", "peak slot distance"), ("chattering", "chattering")):
        s_ = np.array(smc["per_seed"][key])
        m_ = np.array(step_runs["adaptive_smc_mpc"]["per_seed"][key])
        per_seed = summary(s_ / m_)
        out["current_step"][f"ratio_{key}"] = per_seed
        checks.append(
            (
                f"current_step: MPC ≥ 1.5× lower {label} than the SMC (ratio per seed)",
                per_seed["mean"] - per_seed["ci95"] >= 1.5,
                f"{per_seed['mean']:.2f} ± {per_seed['ci95']:.2f}×",
            )
        )
    # MPC solve times over every solve of the paper and current_step runs.
    for label, micros in (("paper", paper_micros), ("current_step", step_micros)):
        med, p99 = float(np.median(micros)), float(np.quantile(micros, 0.99))
        out[f"mpc_solve_us_{label}"] = {
            "median": med,
            "p99": p99,
            "max": float(micros.max()),
            "solves": int(micros.size),
        }
        checks.append((f"MPC median solve ≤ 25 µs ({label})", med <= 25.0, f"{med:.1f} µs"))
        checks.append((f"MPC p99 solve ≤ 200 µs ({label})", p99 <= 200.0, f"{p99:.1f} µs"))

    # 4. Robustness, sensors, leader-anchored formation (seed 0 and seed statistics).
    paper_sc = shoal.Scenario("paper")
    noise = {"position_noise": 0.02, "velocity_noise": 0.01, "attitude_noise": 0.002,
             "angular_rate_noise": 0.002}  # fmt: skip
    delayed = {"anchor": "leader_state", "comm_delay": 0.5, "comm_position_noise": 0.05,
               "comm_velocity_noise": 0.02}  # fmt: skip
    extra = {
        "model_error_-30%": paper_sc.derive({"controller": {"model_error": -0.3}}),
        "model_error_+30%": paper_sc.derive({"controller": {"model_error": 0.3}}),
        "sensor_noise": paper_sc.derive({"sensors": noise}),
        "leader_state_anchor": paper_sc.derive({"formation": {"anchor": "leader_state"}}),
        "leader_state_delay_0.5s": paper_sc.derive({"formation": delayed}),
    }
    out["variants"] = {}
    for name, variant in extra.items():
        run = batch(variant, "adaptive_smc", seeds, steps)
        st = seed_statistics(run["world"])
        out["variants"][name] = st
        pm = st["left_follower"]["position_error"]
        print(
            f"{name:<24} left follower position max: "
            + ", ".join(
                f"{ax} {pm[ax]['max']['mean']:.3f} ± {pm[ax]['max']['ci95']:.3f}" for ax in AXES
            )
            + f"; score {st['formation_score']['mean']:.3f}"
        )
        if name.startswith("model_error"):
            worst = max(pm[ax]["max"]["mean"] for ax in AXES)
            checks.append((f"{name}: converges (max |e| after 11 s ≤ 0.25 m)", worst <= 0.25,
                           f"{worst:.3f} m"))  # fmt: skip

    # Figure: follower_0's slot distance and commands around the change, seed 0.
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for name, run in series.items():
        sel = (run["time"] > change - 3) & (run["time"] < change + 12)
        axes[0].plot(run["time"][sel], run["distance"][sel, 0, 1], label=name, linewidth=0.9)
        for i in range(3):
            axes[i + 1].plot(run["time"][sel], run["command"][sel, 0, 1, i], linewidth=0.8)
    axes[0].set_ylabel("slot distance (m)")
    for i in range(3):
        axes[i + 1].set_ylabel(f"u_Th{i + 1} (N)")
    for ax in axes:
        ax.axvline(change, color="k", linestyle=":", linewidth=0.8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("follower_0 through an abrupt current change (dotted), seed 0")
    results.mkdir(parents=True, exist_ok=True)
    fig.savefig(results / "control_current_step.png", dpi=110)
    plt.close(fig)

    print("\ntargets:")
    for name, ok, value in checks:
        print(f"  [{'met' if ok else 'NOT met'}] {name}: {value}")
    out["checks"] = [{"target": n, "met": ok, "value": v} for n, ok, v in checks]
    (results / "control.json").write_text(json.dumps(out, indent=2) + "\n")
    print(f"saved {results / 'control.json'} and control_current_step.png")
    if destination.writes_committed(results):
        import docs_tables  # README's and docs/'s results blocks follow the file just written

        docs_tables.update()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
