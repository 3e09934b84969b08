"""The ``shoal`` command line.

``shoal run [SCENARIO] --out DIR`` runs a scenario end to end. For a scenario with a formation
(the paper's by default) it flies the followers with the adaptive super-twisting SMC, the
adaptive SMC inside the MPC shell, and the traditional SMC — same seeds, same flow, same
disturbance — over 20 seeds (one batch), and again in still water (no flow, no disturbance:
what the water costs). It prints a Table-2-style comparison beside the paper's numbers, with
the mean and 95 % CI over the seeds, and writes ``results.json`` and the figures. A scenario
without a formation is flown open loop at the LAUV trim command.

``--rerun FILE.rrd`` also writes the recorded episode (seed ``--seed``, the adaptive SMC in the
water; the open-loop run without a formation) for the Rerun 3-D viewer (:mod:`shoal.viewer`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from shoal import ANALYTIC_KINDS, Scenario, ScenarioError, World, __version__

if TYPE_CHECKING:  # the commands import what they use: `shoal --help` loads no NumPy
    import numpy as np

    from shoal.episode import Recording

TRIM_SURGE_FORCE = 8.34  # N: the LAUV's 1.43 m/s trim (da Silva et al., 2007)
#: The paper's three controllers (its Table 2 and figures): the analytic kinds but the PID.
RUNS = tuple(k for k in ANALYTIC_KINDS if k != "pid")
RESULTS_SCHEMA = "shoal.results/2"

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
    import numpy as np

    cmd = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    if world.actuation_mode in ("wrench", "propeller_fins"):
        cmd[..., 0] = TRIM_SURGE_FORCE
    else:
        act = world.scenario.section("actuation")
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
    import numpy as np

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
            "constrained": metrics["mpc_constrained"],
            "median_solve_us": metrics["mpc_median_solve_us"],
        },
        "followers": followers,
    }


#: The run conditions: the scenario as it is, and the same without flow and disturbance
#: (what the water costs).
CONDITIONS = ("water", "still_water")
LEFT = "follower_0"


def condition_scenario(scenario: str, condition: str) -> Scenario:
    """The scenario of a condition: the scenario itself, or it in still water (no flow, no
    disturbance)."""
    chosen = Scenario(scenario)
    if condition == "still_water":
        return chosen.derive({"flow": {"kind": "none"}, "disturbance": {"bound": [0.0] * 3}})
    return chosen


def fly(
    scenario: str, kind: str, seeds: list[int], steps: int | None, condition: str = "water"
) -> tuple[World, Recording]:
    """Fly every follower with `kind` (the leader keeps its own controller) in one batch of
    ``len(seeds)`` envs; env 0 (``seeds[0]``) is recorded for the figures."""
    from shoal.episode import record

    world = World(condition_scenario(scenario, condition), len(seeds))
    for name in world.vehicle_names[1:]:
        world.set_controller(name, kind)
    world.reset(seed=seeds)
    n = round(world.duration / world.control_dt) if steps is None else steps
    return world, record(world, n, desc=f"{kind} ({condition})")


def seed_statistics(world: World) -> dict[str, Any]:
    """Mean and 95 % CI over the batch's envs (seeds) of every Table-2 figure of the left
    follower and of the runs' aggregates."""
    from shoal.stats import summary as stat_summary

    reports = [run_report(world.metrics(e)) for e in range(world.num_envs)]
    left = [r["followers"][LEFT] for r in reports]
    out: dict[str, Any] = {"n": world.num_envs, "left_follower": {}}
    for kind in ("position_error", "velocity_error"):
        out["left_follower"][kind] = {
            axis: {
                stat: stat_summary([f[kind][axis][stat] for f in left]) for stat in ("max", "rmse")
            }
            for axis in AXES
        }
    for key in ("formation_score", "chattering_index", "control_effort", "peak_command"):
        out[key] = stat_summary([r[key] for r in reports])
    return out


def run_formation(
    scenario: str,
    out: Path,
    seed: int,
    steps: int | None,
    num_seeds: int = 20,
    rerun: Path | None = None,
) -> dict[str, Any]:
    import numpy as np

    from shoal import figures

    seeds = list(range(seed, seed + num_seeds))
    result: dict[str, Any] = {
        "schema": RESULTS_SCHEMA,
        "shoal_version": __version__,
        "scenario": scenario,
        "seed": seed,
        "seeds": seeds,
        "conditions": {
            "water": "the scenario as given",
            "still_water": "the same with [flow] none and the disturbance bound 0",
        },
        "paper_table2_left_follower": PAPER_TABLE2,
        "runs": {},
    }
    recordings: dict[tuple[str, str], Recording] = {}
    world = None
    for kind in RUNS:
        result["runs"][kind] = {}
        for condition in CONDITIONS:
            t0 = time.perf_counter()
            world, rec = fly(scenario, kind, seeds, steps, condition)
            entry = run_report(world.metrics(0))
            entry["wall_time_s"] = time.perf_counter() - t0
            entry["status"] = rec.status
            entry["seed_statistics"] = seed_statistics(world)
            result["runs"][kind][condition] = entry
            recordings[(kind, condition)] = rec
    assert world is not None
    result["duration_s"] = float(recordings[(RUNS[0], "water")].time[-1])
    result["control_dt"] = world.control_dt
    result["actuation"] = world.actuation_mode
    result["allocation"] = world.scenario.section("actuation").get("allocation")
    result["convergence_time_for_table"] = world.scenario.metrics["convergence_time"]
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    water = World(condition_scenario(scenario, "water"), 1)
    water.reset(seed=seed)
    smc = recordings[("adaptive_smc", "water")]
    if water.scenario.flow_kind == "gridded":
        figures.flow_2d(water, out / "flow_2d.png", title="Gridded current (one depth per third)")
        figures.flow_field(water, out / "flow_field.png")
    else:
        figures.flow_2d(water, out / "flow_2d.png")
    figures.flow_3d(water, out / "flow_3d.png")
    figures.formation_3d(water, smc, out / "formation_3d.png")
    figures.control_inputs(
        smc, out / "control_inputs.png", limit=float(np.max(water.action_limit[:3]))
    )
    figures.phase_portraits(smc, out / "phase_portraits.png")
    figures.tracking_errors(
        smc,
        recordings[("traditional_smc", "water")],
        out / "tracking_errors.png",
        after=water.scenario.metrics["convergence_time"],
    )
    figures.mpc_comparison(
        smc, recordings[("adaptive_smc_mpc", "water")], out / "mpc_vs_smc.png", water.actuation_mode
    )
    figures.ablation(recordings, result, out / "ablation.png")
    if rerun is not None:
        from shoal import viewer  # imports rerun: only when asked for

        viewer.write_rrd(rerun, water, smc)
    return result


def _pm(s: dict[str, float], digits: int = 3) -> str:
    return f"{s['mean']:.{digits}f} ± {s['ci95']:.{digits}f}"


#: The controllers of the ocean tier's table (each flies every follower): every analytic one.
OCEAN_RUNS = ANALYTIC_KINDS
OCEAN_SCHEMA = "shoal.ocean/1"


def is_ocean(scenario: Scenario) -> bool:
    """A scenario of the ocean tier: an acoustic link, navigation or the propeller and fins."""
    sections = scenario.sections
    return ("acoustic" in sections or "navigation" in sections
            or scenario.actuation_mode == "propeller_fins")  # fmt: skip


def run_ocean(
    scenario: str, out: Path, seed: int, steps: int | None, num_seeds: int = 20
) -> dict[str, Any]:
    """The ocean tier's table (shoal.ocean): every run over the seeds, and the adaptive SMC
    with exact information; seed 0's formation figure."""
    from shoal import figures, ocean
    from shoal.episode import record

    seeds = list(range(seed, seed + num_seeds))
    t0 = time.perf_counter()
    rows = ocean.ocean_table(Scenario(scenario), list(OCEAN_RUNS), seeds, steps)
    result: dict[str, Any] = {
        "schema": OCEAN_SCHEMA,
        "shoal_version": __version__,
        "scenario": scenario,
        "seeds": seeds,
        "steady_from_s": ocean.STEADY_FROM,
        "rows": rows,
        "wall_time_s": time.perf_counter() - t0,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    recordings = {}
    for kind in ("adaptive_smc", "traditional_smc"):
        world = World(scenario, 1)
        for name in world.vehicle_names[1:]:
            world.set_controller(name, kind)
        world.reset(seed=seed)
        n = round(world.duration / world.control_dt) if steps is None else steps
        recordings[kind] = (world, record(world, n, desc=f"{kind} (ocean)"))
    world, rec = recordings["adaptive_smc"]
    figures.formation_3d(world, rec, out / "formation_3d.png")
    figures.tracking_errors(
        rec,
        recordings["traditional_smc"][1],
        out / "tracking_errors.png",
        after=ocean.STEADY_FROM,
    )
    return result


def print_ocean(result: dict[str, Any], out: Path) -> None:
    from shoal import ocean

    seeds = result["seeds"]
    print(
        f"scenario {result['scenario']!r}, {len(seeds)} seeds {seeds[0]}–{seeds[-1]}: the max "
        f"and the RMS (steady) slot distance (m) after {result['steady_from_s']:g} s, each "
        "seed's worst follower, to the true slots"
    )
    print(ocean.format_table(result["rows"]))
    print(f"\nwrote {out / 'results.json'} and figures in {out}/")


def print_formation(result: dict[str, Any], out: Path) -> None:
    n = len(result["seeds"])
    mode = result["actuation"] + (f", {result['allocation']}" if result.get("allocation") else "")
    print(
        f"scenario {result['scenario']!r} ({mode}), seed {result['seed']} and {n} seeds "
        f"{result['seeds'][0]}–{result['seeds'][-1]}, {result['duration_s']:.1f} s at "
        f"control_dt {result['control_dt']} s"
    )
    t_conv = result["convergence_time_for_table"]
    print(
        f"\nTable 2, left follower ({LEFT}): max |e| after t = {t_conv:g} s and RMSE from "
        f"t = 0.\nColumns: seed {result['seed']}; mean ± 95 % CI over the {n} seeds; the same "
        "runs in still water (no flow, no disturbance); the paper."
    )
    blocks = (
        ("position_error", "max", "position max (m)", "position_max"),
        ("position_error", "rmse", "position RMSE (m)", "position_rmse"),
        ("velocity_error", "max", "velocity max (m/s)", "velocity_max"),
        ("velocity_error", "rmse", "velocity RMSE (m/s)", "velocity_rmse"),
    )
    head = f"{'axis':<5}{'run':<18}{'seed':>8}{f'{n} seeds':>18}{'still water':>18}{'paper':>8}"
    for kind, stat, title, paper_key in blocks:
        print(f"\n{title}")
        print(head)
        print("-" * len(head))
        for axis in AXES:
            for run in RUNS:
                entry = result["runs"][run]
                water, still = entry["water"], entry["still_water"]
                one = water["followers"][LEFT][kind][axis][stat]
                many = water["seed_statistics"]["left_follower"][kind][axis][stat]
                calm = still["seed_statistics"]["left_follower"][kind][axis][stat]
                paper = result["paper_table2_left_follower"][axis][paper_key]
                seed_cell = f"{one:8.3f}" if one is not None else f"{'n/a':>8}"
                print(f"{axis:<5}{run:<18}{seed_cell}{_pm(many):>18}{_pm(calm):>18}{paper:8.2f}")
    print(
        f"\n{'run':<18}{'score':>16}{'chattering N/s':>18}{'still-water chat.':>19}"
        f"{'peak':>7}{'MPC med µs':>12}{'constr.':>9}{'fallb.':>8}"
    )
    for run in RUNS:
        water, still = result["runs"][run]["water"], result["runs"][run]["still_water"]
        st, cst = water["seed_statistics"], still["seed_statistics"]
        med = water["mpc"]["median_solve_us"]
        print(
            f"{run:<18}{_pm(st['formation_score']):>16}{_pm(st['chattering_index'], 1):>18}"
            f"{_pm(cst['chattering_index'], 1):>19}{water['peak_command']:7.1f}"
            f"{'-' if med is None else f'{med:.0f}':>12}{water['mpc']['constrained']:>9}"
            f"{water['mpc']['fallbacks']:>8}"
        )
    print(f"\nwrote {out / 'results.json'} and figures in {out}/")


def run_open_loop(
    scenario: str, out: Path, seed: int, steps: int | None, rerun: Path | None = None
) -> dict[str, Any]:
    import numpy as np

    from shoal import figures
    from shoal.episode import record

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
    if rerun is not None:
        from shoal import viewer  # imports rerun: only when asked for

        viewer.write_rrd(rerun, world, rec, formation=False)
    print(f"scenario {scenario!r}, open loop, {result['duration_s']:.1f} s")
    for name, v in vehicles.items():
        length, speed = v["path_length_m"], v["mean_speed_mps"]
        print(f"  {name:<12} path {length:7.1f} m, mean speed {speed:.3f} m/s")
    print(f"wrote {out / 'results.json'} and figures in {out}/")
    return result


class _Parser(argparse.ArgumentParser):
    """argparse with a bad argument as one line on stderr and exit status 2 (no usage
    block: ``shoal run --help`` has it)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _int_at_least(low: int) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an int, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be ≥ {low}, got {value}")
        return value

    parse.__name__ = f"int ≥ {low}"
    return parse


def _check_paths(args: argparse.Namespace) -> str | None:
    """What is wrong with the output paths, before any work is done (None: nothing)."""
    out: Path = args.out
    if out.exists() and not out.is_dir():
        return f"--out {out}: exists and is not a folder"
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            return f"--out {out}: {parent} is not a folder"
    if args.rerun is not None:
        rerun: Path = args.rerun
        if rerun.is_dir():
            return f"--rerun {rerun}: is a folder (give a file, e.g. episode.rrd)"
        for parent in rerun.parents:
            if parent.exists() and not parent.is_dir():
                return f"--rerun {rerun}: {parent} is not a folder"
    return None


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="shoal", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--version", action="version", version=f"shoal {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p_run = sub.add_parser("run", help="run a scenario end to end and write results + figures")
    p_run.add_argument("scenario", nargs="?", default="paper", help="preset name or TOML path")
    p_run.add_argument("--out", type=Path, default=Path("out/paper"), help="output folder")
    p_run.add_argument("--seed", type=_int_at_least(0), default=0, help="first seed (≥ 0)")
    p_run.add_argument(
        "--steps", type=_int_at_least(1), default=None, help="control steps (default: duration)"
    )
    p_run.add_argument(
        "--seeds", type=_int_at_least(1), default=20,
        help="seeds for the statistics (seed, seed + 1, …)",
    )  # fmt: skip
    p_run.add_argument(
        "--rerun",
        type=Path,
        default=None,
        metavar="FILE.rrd",
        help="also write the seed's episode for the Rerun 3-D viewer (needs rerun-sdk)",
    )
    args = parser.parse_args(argv)
    problem = _check_paths(args)
    if problem is None and args.seed + args.seeds > 2**64:
        problem = f"--seed {args.seed} --seeds {args.seeds}: seeds must be < 2**64"
    if problem is not None:
        p_run.error(problem)
    if args.rerun is not None:
        import importlib.util

        if importlib.util.find_spec("rerun") is None:
            print("shoal: --rerun needs the Rerun SDK: pip install rerun-sdk", file=sys.stderr)
            return 2
    try:
        probe = Scenario(args.scenario)
        flow = probe.section("flow")
        if (
            args.steps is not None
            and probe.flow_kind == "gridded"
            and flow.get("beyond", "error") == "error"
            and args.steps * probe.control_dt > probe.duration + 1e-9
        ):
            raise ScenarioError(
                f"--steps {args.steps} flies to {args.steps * probe.control_dt:g} s, past the last "
                f"record of the current loaded for this scenario (its duration, "
                f'{probe.duration:g} s): lengthen [time] duration, or set [flow] beyond = "hold" '
                "to hold the last record"
            )
        has_formation = "formation" in probe.sections
        if has_formation and is_ocean(probe):
            result = run_ocean(args.scenario, args.out, args.seed, args.steps, args.seeds)
            print_ocean(result, args.out)
        elif has_formation:
            result = run_formation(
                args.scenario, args.out, args.seed, args.steps, args.seeds, rerun=args.rerun
            )
            print_formation(result, args.out)
        else:
            run_open_loop(args.scenario, args.out, args.seed, args.steps, rerun=args.rerun)
    except ScenarioError as e:
        print(f"shoal: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # e.g. --out not writable
        print(f"shoal: {e.strerror or e}: {e.filename or args.out}", file=sys.stderr)
        return 2
    if args.rerun is not None:
        print(f"wrote {args.rerun} (open it with: rerun {args.rerun})")
    return 0
