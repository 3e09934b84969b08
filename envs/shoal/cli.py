"""The ``shoal`` command line.

``shoal run [SCENARIO] --out DIR`` runs a scenario end to end. For a scenario with a formation
(the paper's by default) it flies the followers with the adaptive super-twisting SMC, the
adaptive SMC inside the MPC shell, and the traditional SMC — same seed, same flow, same
disturbance — prints a Table-2-style comparison beside the paper's numbers and writes
``results.json`` and the figures. A scenario without a formation is flown open loop at the
LAUV trim command.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from shoal import ScenarioError, World, __version__, figures
from shoal.episode import Recording, record

TRIM_SURGE_FORCE = 8.34  # N: the LAUV's 1.43 m/s trim (da Silva et al., 2007)
RUNS = ("adaptive_smc", "adaptive_smc_mpc", "traditional_smc")
RESULTS_SCHEMA = "shoal.results/1"

# The paper's Table 2 (spiral, 3-D, left follower): max after convergence at t = 11 s, RMSE
# from t = 0; m and m/s.
PAPER_TABLE2 = {
    "x": {"velocity_max": 0.10, "velocity_rmse": 0.18, "position_max": 0.05, "position_rmse": 0.20},
    "y": {"velocity_max": 0.15, "velocity_rmse": 0.13, "position_max": 0.08, "position_rmse": 0.05},
    "z": {"velocity_max": 0.11, "velocity_rmse": 0.11, "position_max": 0.06, "position_rmse": 0.10},
}
AXES = ("x", "y", "z")


def open_loop_command(world: World) -> np.ndarray:
    """The constant command that gives TRIM_SURGE_FORCE of surge force, per vehicle."""
    cmd = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    if world.actuation_mode == "wrench":
        cmd[..., 0] = TRIM_SURGE_FORCE
    else:
        act = tomllib.loads(world.scenario_toml)["actuation"]
        gain = act["k1"] * act["l1"] + act["k2"] * act["l2"]
        cmd[..., 0] = cmd[..., 1] = TRIM_SURGE_FORCE / gain
    return cmd


def follower_report(summary: dict[str, Any]) -> dict[str, Any]:
    """One follower's metrics (from the core's summary) in the results.json layout."""
    out: dict[str, Any] = {}
    for kind in ("position", "velocity"):
        out[f"{kind}_error"] = {
            axis: {
                "min": summary[f"{kind}_min"][i],
                "max": summary[f"{kind}_max"][i],
                "rmse": summary[f"{kind}_rmse"][i],
            }
            for i, axis in enumerate(AXES)
        }
    out["formation_score"] = summary["formation_score"]
    out["mean_slot_distance_after_convergence_m"] = summary["mean_distance_after"]
    out["convergence_time_s"] = summary["convergence_time"]
    out["control_effort"] = summary["control_effort"]
    out["chattering_index"] = summary["chattering_index"]
    out["peak_command"] = summary["peak_command"]
    return out


def run_report(metrics: dict[str, Any]) -> dict[str, Any]:
    """A run's entry of results.json, aggregated over followers (see docs/results.md)."""
    followers = {name: follower_report(s) for name, s in metrics["followers"].items()}
    values = list(followers.values())
    conv = [f["convergence_time_s"] for f in values]
    return {
        "formation_score": float(np.mean([f["formation_score"] for f in values])),
        "chattering_index": float(np.mean([f["chattering_index"] for f in values])),
        "control_effort": float(np.mean([f["control_effort"] for f in values])),
        "convergence_time_s": None if any(c is None for c in conv) else max(conv),
        "peak_command": max(f["peak_command"] for f in values),
        "min_separation_m": metrics["min_separation"],
        "collision_steps": metrics["collision_steps"],
        "mpc": {
            "solves": metrics["mpc_solves"],
            "fallbacks": metrics["mpc_fallbacks"],
            "median_solve_us": metrics["mpc_median_solve_us"],
        },
        "followers": followers,
    }


def fly(scenario: str, kind: str, seed: int, steps: int | None) -> tuple[World, Recording]:
    """Fly every follower with `kind` (the leader keeps its own controller)."""
    world = World(scenario, 1)
    for name in world.vehicle_names[1:]:
        world.set_controller(name, kind)
    world.reset(seed=seed)
    n = round(world.duration / world.control_dt) if steps is None else steps
    return world, record(world, n, desc=kind)


def run_formation(scenario: str, out: Path, seed: int, steps: int | None) -> dict[str, Any]:
    result: dict[str, Any] = {
        "schema": RESULTS_SCHEMA,
        "shoal_version": __version__,
        "scenario": scenario,
        "seed": seed,
        "paper_table2_left_follower": PAPER_TABLE2,
    }
    recordings: dict[str, Recording] = {}
    world = None
    for kind in RUNS:
        t0 = time.perf_counter()
        world, rec = fly(scenario, kind, seed, steps)
        entry = run_report(world.metrics(0))
        entry["wall_time_s"] = time.perf_counter() - t0
        entry["status"] = rec.status
        result[kind] = entry
        recordings[kind] = rec
    assert world is not None
    result["duration_s"] = float(recordings[RUNS[0]].time[-1])
    result["control_dt"] = world.control_dt
    result["actuation"] = world.actuation_mode
    result["convergence_time_for_table"] = tomllib.loads(world.scenario_toml)["metrics"][
        "convergence_time"
    ]
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    figures.flow_2d(world, out / "flow_2d.png")
    figures.flow_3d(world, out / "flow_3d.png")
    figures.formation_3d(world, recordings["adaptive_smc"], out / "formation_3d.png")
    figures.control_inputs(recordings["adaptive_smc"], out / "control_inputs.png")
    figures.phase_portraits(recordings["adaptive_smc"], out / "phase_portraits.png")
    figures.tracking_errors(
        recordings["adaptive_smc"], recordings["traditional_smc"], out / "tracking_errors.png"
    )
    figures.mpc_comparison(
        recordings["adaptive_smc"], recordings["adaptive_smc_mpc"], out / "mpc_vs_smc.png"
    )
    return result


def print_formation(result: dict[str, Any], out: Path) -> None:
    left = "follower_0"
    print(
        f"scenario {result['scenario']!r} ({result['actuation']} mode), seed {result['seed']}, "
        f"{result['duration_s']:.1f} s at control_dt {result['control_dt']} s"
    )
    t_conv = result["convergence_time_for_table"]
    print(
        f"\nLeft follower ({left}): max after t = {t_conv:g} s, RMSE from t = 0 (paper in brackets)"
    )
    head = f"{'axis':<5}{'run':<18}{'vel max':>14}{'vel RMSE':>14}{'pos max':>14}{'pos RMSE':>14}"
    print(head)
    print("-" * len(head))
    for axis in AXES:
        paper = result["paper_table2_left_follower"][axis]
        for kind in RUNS:
            f = result[kind]["followers"].get(left)
            if f is None:
                continue
            v, p = f["velocity_error"][axis], f["position_error"][axis]

            def cell(x: float | None, ref: float) -> str:
                return f"{x:6.3f} ({ref:.2f})" if x is not None else f"{'n/a':>6} ({ref:.2f})"

            print(
                f"{axis:<5}{kind:<18}{cell(v['max'], paper['velocity_max']):>14}"
                f"{cell(v['rmse'], paper['velocity_rmse']):>14}"
                f"{cell(p['max'], paper['position_max']):>14}"
                f"{cell(p['rmse'], paper['position_rmse']):>14}"
            )
    print(f"\n{'run':<18}{'score':>8}{'chatter N/s':>13}{'effort N²s':>13}{'conv s':>8}"
          f"{'peak':>7}{'MPC med µs':>12}{'fallbacks':>10}")  # fmt: skip
    for kind in RUNS:
        r = result[kind]
        conv = "never" if r["convergence_time_s"] is None else f"{r['convergence_time_s']:.1f}"
        med = r["mpc"]["median_solve_us"]
        print(
            f"{kind:<18}{r['formation_score']:8.3f}{r['chattering_index']:13.1f}"
            f"{r['control_effort']:13.0f}{conv:>8}{r['peak_command']:7.1f}"
            f"{'-' if med is None else f'{med:.0f}':>12}{r['mpc']['fallbacks']:>10}"
        )
    print(f"\nwrote {out / 'results.json'} and figures in {out}/")


def run_open_loop(scenario: str, out: Path, seed: int, steps: int | None) -> dict[str, Any]:
    world = World(scenario, 1)
    world.reset(seed=seed)
    n = round(world.duration / world.control_dt) if steps is None else steps
    cmd = open_loop_command(world)
    rec = record(world, n, cmd, desc="open loop")
    vehicles = {}
    for i, name in enumerate(world.vehicle_names):
        p = rec.position[:, i]
        vehicles[name] = {
            "start": p[0].tolist(),
            "end": p[-1].tolist(),
            "path_length_m": float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()),
            "mean_speed_mps": float(np.linalg.norm(rec.velocity[1:, i], axis=1).mean()),
        }
    result = {
        "schema": RESULTS_SCHEMA,
        "shoal_version": __version__,
        "scenario": scenario,
        "mode": "open_loop",
        "seed": seed,
        "duration_s": float(rec.time[-1]),
        "status": rec.status,
        "vehicles": vehicles,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    figures.flow_2d(world, out / "flow_2d.png")
    figures.trajectories(world, rec.position, out / "open_loop_trajectories.png",
                         f"{scenario}: open loop at {TRIM_SURGE_FORCE} N surge")  # fmt: skip
    print(f"scenario {scenario!r}, open loop, {result['duration_s']:.1f} s")
    for name, v in vehicles.items():
        length, speed = v["path_length_m"], v["mean_speed_mps"]
        print(f"  {name:<12} path {length:7.1f} m, mean speed {speed:.3f} m/s")
    print(f"wrote {out / 'results.json'} and figures in {out}/")
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="shoal", description=(__doc__ or "").splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run", help="run a scenario end to end and write results + figures")
    p_run.add_argument("scenario", nargs="?", default="paper", help="preset name or TOML path")
    p_run.add_argument("--out", type=Path, default=Path("out/paper"), help="output folder")
    p_run.add_argument("--seed", type=int, default=0)
    p_run.add_argument("--steps", type=int, default=None, help="control steps (default: duration)")
    args = parser.parse_args(argv)
    try:
        probe = World(args.scenario, 1)
        has_formation = "formation" in tomllib.loads(probe.scenario_toml)
        if has_formation:
            result = run_formation(args.scenario, args.out, args.seed, args.steps)
            print_formation(result, args.out)
        else:
            run_open_loop(args.scenario, args.out, args.seed, args.steps)
    except ScenarioError as e:
        print(f"shoal: {e}", file=sys.stderr)
        return 2
    return 0
