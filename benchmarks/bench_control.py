"""Control quality against the paper and the issue's targets, measured (not a timed test).

    python benchmarks/bench_control.py [--quick]

Runs, on seed 0:
1. the paper scenario (wrench mode) with the adaptive SMC, the MPC shell and the traditional
   SMC on the followers: the left follower's Table-2 statistics, chattering and effort;
2. the three-thruster scenario: the followers' mean slot distance after convergence;
3. the abrupt current change (``current_step``): peak command and chattering in the 20 s after
   the change, SMC alone vs the MPC shell, with tracking error and MPC solve times;
4. robustness: the paper scenario with the nominal model ±30 % off the plant.
Prints a table, checks the targets, saves ``benchmarks/results/control.json`` and a figure.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tomllib
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import shoal
from shoal.cli import PAPER_TABLE2
from shoal.episode import Recording, record

RESULTS = Path(__file__).resolve().parent / "results"
AXES = ("x", "y", "z")


def fly(scenario: str, kind: str, *, text: str | None = None, steps: int | None = None):
    world = shoal.World.from_toml(text) if text is not None else shoal.World(scenario)
    for name in world.vehicle_names[1:]:
        world.set_controller(name, kind)
    world.reset(seed=0)
    n = round(world.duration / world.control_dt) if steps is None else steps
    rec = record(world, n)
    return world, rec, world.metrics(0)


def window_stats(rec: Recording, t0: float, t1: float, vehicle: int) -> dict[str, float]:
    """Peak |command|, chattering (total variation per second) and position RMSE in [t0, t1)."""
    sel = (rec.time >= t0) & (rec.time < t1)
    cmd = rec.command[sel, vehicle]
    tv = np.abs(np.diff(cmd, axis=0)).sum() / max(t1 - t0, 1e-9)
    err = np.linalg.norm(rec.position_error[sel, vehicle], axis=1)
    return {
        "peak_command": float(np.abs(cmd).max()),
        "chattering_index": float(tv),
        "slot_rmse_m": float(np.sqrt(np.mean(err**2))),
        "slot_max_m": float(err.max()),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (checks still print)")
    args = parser.parse_args()
    steps = 400 if args.quick else None
    out: dict[str, Any] = {"machine": platform.platform(), "python": sys.version.split()[0]}
    checks: list[tuple[str, bool, str]] = []

    # 1. The paper scenario, three controllers.
    paper: dict[str, Any] = {}
    for kind in ("adaptive_smc", "adaptive_smc_mpc", "traditional_smc"):
        _, _, m = fly("paper", kind, steps=steps)
        paper[kind] = m
    left = {k: m["followers"]["follower_0"] for k, m in paper.items()}
    out["paper"] = paper
    a, t = left["adaptive_smc"], left["traditional_smc"]
    print("paper scenario, left follower (after t = 11 s / RMSE from t = 0; paper in brackets)")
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
                f"max |e_{axis}| after 11 s ≤ 0.10 m",
                a["position_max"][i] <= 0.10,
                f"{a['position_max'][i]:.3f} m",
            )
        )
        ratio = a["position_rmse"][i] / ref["position_rmse"]
        checks.append((f"RMSE e_{axis} within 2× of Table 2", ratio <= 2.0, f"{ratio:.2f}×"))
        checks.append(
            (
                f"adaptive beats traditional on RMSE e_{axis}",
                a["position_rmse"][i] < t["position_rmse"][i],
                f"{a['position_rmse'][i]:.3f} vs {t['position_rmse'][i]:.3f}",
            )
        )
    ratio = t["chattering_index"] / max(a["chattering_index"], 1e-9)
    checks.append(("chattering ≥ 5× lower than traditional", ratio >= 5.0, f"{ratio:.1f}×"))

    # 2. Three-thruster mode.
    _, _, m = fly("paper_thrusters", "adaptive_smc", steps=steps)
    out["paper_thrusters"] = m
    for name, f in m["followers"].items():
        d = f["mean_distance_after"]
        checks.append(
            (f"thrusters: {name} mean slot error after convergence ≤ 0.5 m", d <= 0.5, f"{d:.3f} m")
        )

    # 3. Abrupt change of current: SMC vs MPC shell in the 20 s after the change.
    change = tomllib.loads(shoal.preset_toml("current_step"))["flow"]["change_time"]
    step_runs: dict[str, Any] = {}
    recs: dict[str, Recording] = {}
    for kind in ("adaptive_smc", "adaptive_smc_mpc"):
        _, rec, m = fly("current_step", kind)
        recs[kind] = rec
        step_runs[kind] = {
            "after_change": [window_stats(rec, change, change + 20.0, v) for v in (1, 2)],
            "mpc_median_solve_us": m["mpc_median_solve_us"],
            "mpc_fallbacks": m["mpc_fallbacks"],
        }
    out["current_step"] = step_runs
    s, p = step_runs["adaptive_smc"]["after_change"], step_runs["adaptive_smc_mpc"]["after_change"]
    for f in range(2):
        checks.append(
            (
                f"step: MPC lowers follower_{f} peak command",
                p[f]["peak_command"] < s[f]["peak_command"],
                f"{p[f]['peak_command']:.1f} vs {s[f]['peak_command']:.1f} N",
            )
        )
        checks.append(
            (
                f"step: MPC lowers follower_{f} chattering",
                p[f]["chattering_index"] < s[f]["chattering_index"],
                f"{p[f]['chattering_index']:.1f} vs {s[f]['chattering_index']:.1f} N/s",
            )
        )
        similar = p[f]["slot_rmse_m"] <= 1.5 * s[f]["slot_rmse_m"] + 0.02
        checks.append(
            (
                f"step: similar tracking error follower_{f}",
                similar,
                f"{p[f]['slot_rmse_m']:.3f} vs {s[f]['slot_rmse_m']:.3f} m",
            )
        )
    med = step_runs["adaptive_smc_mpc"]["mpc_median_solve_us"]
    checks.append(("MPC median solve ≤ 100 µs (aim)", med <= 100.0, f"{med:.0f} µs"))

    # 4. Robustness to ±30 % model error.
    robust = {}
    for err in (-0.3, 0.3):
        text = f'base = "paper"\n[controller]\nmodel_error = {err!r}\n'
        _, _, m = fly("paper", "adaptive_smc", text=text, steps=steps)
        f = m["followers"]["follower_0"]
        robust[str(err)] = f
        checks.append(
            (
                f"model error {err:+.0%}: converges (max |e| after 11 s ≤ 0.25 m)",
                max(f["position_max"]) <= 0.25,
                f"{max(f['position_max']):.3f} m",
            )
        )
    out["robustness"] = robust

    # Figure: the commands around the change.
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for kind, rec in recs.items():
        for i, ax in enumerate(axes):
            ax.plot(rec.time[1:], rec.command[1:, 1, i], label=kind, linewidth=0.8)
    for i, ax in enumerate(axes):
        ax.axvline(change, color="k", linestyle=":", linewidth=0.8)
        ax.set_ylabel(f"τ_{'XYZ'[i]} (N)")
        ax.grid(alpha=0.3)
    axes[0].legend()
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("follower_0 commands through an abrupt current change (dotted)")
    RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(RESULTS / "control_current_step.png", dpi=110)
    plt.close(fig)

    print("\ntargets:")
    for name, ok, value in checks:
        print(f"  [{'met' if ok else 'NOT met'}] {name}: {value}")
    out["checks"] = [{"target": n, "met": ok, "value": v} for n, ok, v in checks]
    (RESULTS / "control.json").write_text(json.dumps(out, indent=2) + "\n")
    print(f"saved {RESULTS / 'control.json'} and control_current_step.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
