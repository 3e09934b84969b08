"""Core speed benchmark: vehicle-steps per second of the Rust world against the NumPy reference.

A *vehicle-step* is one RK4 physics step of one vehicle, flow included. The scenario is the
``paper_wrench`` preset (the paper scenario flown fully actuated, with a body wrench; ``paper``
itself flies three thrusters) without its bounded disturbance (so the NumPy reference can run it
too): three LAUVs, the layered and rasterised meandering jet, wrench actuation, RK4 at 0.01 s,
ten physics steps per control step.

Measured, through the Python API (``shoal.World``): num_envs = 1, 64, 4096 (3 vehicles each)
with ``threads=1`` and ``threads=2``, and the NumPy reference (``reference_model.py``) at the
same sizes in the same process. Before timing, a 60 s side-by-side run checks that the two
implementations agree. Results go to ``core.json``: ``benchmarks/results/core.json`` with
``--write-results``, else ``--output FILE`` or ``out/bench_core/core.json``
(``destination.py``).

Usage::

    python benchmarks/bench_core.py [--quick]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import destination  # noqa: E402
import shoal  # noqa: E402
from reference_model import ReferenceWorld, set_table  # noqa: E402

SIZES = (1, 64, 4096)
RUST_THREADS = (1, 2)
TARGET_SINGLE_CORE = 2e6  # vehicle-steps/s, threads=1
TARGET_RATIO = 200.0  # Rust (threads=1) / NumPy at the same size
CROSSCHECK_SECONDS = 60.0
CROSSCHECK_ENVS = 4
#: The committed run's budget (``destination.Protocol``): it ran with ``--quick``.
PROTOCOL: dict[str, Any] = {}


# ---------------------------------------------------------------------------------------------
# Scenario and actions
# ---------------------------------------------------------------------------------------------


def benchmark_scenario() -> str:
    """The paper_wrench scenario as self-contained TOML, without the ``[disturbance]`` table."""
    text = shoal.World("paper_wrench", controllers="external").scenario_toml
    return set_table(text, "disturbance")


def constant_actions(num_envs: int, num_vehicles: int, seed: int = 7) -> np.ndarray:
    """Non-trivial constant wrenches [X Y Z K M N], different for every env and vehicle.

    Surge 10–30 N, small sway/heave forces and roll/pitch/yaw moments: the vehicles cruise at
    1–2 m/s on curved, climbing or diving paths through the jet without reaching the pitch
    singularity.
    """
    rng = np.random.default_rng(seed)
    lo = np.array([10.0, -2.0, -2.0, -0.1, -0.3, -1.0])
    hi = np.array([30.0, 2.0, 2.0, 0.1, 0.3, 1.0])
    return np.ascontiguousarray(rng.uniform(lo, hi, size=(num_envs, num_vehicles, 6)))


# ---------------------------------------------------------------------------------------------
# Cross-check
# ---------------------------------------------------------------------------------------------


def crosscheck(text: str, seconds: float = CROSSCHECK_SECONDS) -> dict[str, Any]:
    """Run Rust and the reference side by side; the largest differences over the run."""
    rust = shoal.World.from_toml(text, CROSSCHECK_ENVS, threads=1)
    ref = ReferenceWorld(text, CROSSCHECK_ENVS)
    obs_r, obs_n = rust.reset(seed=0), ref.reset(seed=0)
    actions = constant_actions(CROSSCHECK_ENVS, rust.num_vehicles)
    steps = round(seconds / rust.control_dt)
    worst = {"position": 0.0, "attitude": 0.0, "body_velocity": 0.0}
    t0 = time.perf_counter()
    for _ in range(steps):
        obs_r, obs_n = rust.step(actions), ref.step(actions)
        for key in worst:
            worst[key] = max(worst[key], float(np.abs(obs_r[key] - obs_n[key]).max()))
    elapsed = time.perf_counter() - t0
    return {
        "simulated_seconds": float(obs_r["time"][0]),
        "num_envs": CROSSCHECK_ENVS,
        "num_vehicles": rust.num_vehicles,
        "max_abs_position_diff_m": worst["position"],
        "max_abs_attitude_diff_rad": worst["attitude"],
        "max_abs_body_velocity_diff": worst["body_velocity"],
        "time_equal": bool(np.array_equal(obs_r["time"], obs_n["time"])),
        "status_rust": obs_r["status"].tolist(),
        "status_reference": obs_n["status"].tolist(),
        "final_position_range_m": [
            obs_r["position"].min(axis=(0, 1)).tolist(),
            obs_r["position"].max(axis=(0, 1)).tolist(),
        ],
        "wall_seconds": elapsed,
    }


# ---------------------------------------------------------------------------------------------
# Timing
# ---------------------------------------------------------------------------------------------


class _Stepper:
    """Uniform handle on a Rust world or a reference world for the timing loop."""

    def __init__(self, world: Any, actions: np.ndarray):
        self.world = world
        self.actions = actions

    def reset(self) -> None:
        self.world.reset(seed=0)

    def step(self) -> None:
        self.world.step(self.actions)

    def all_running(self) -> bool:
        return bool((np.asarray(self.world.state()["status"]) == 0).all())


def measure(
    stepper: _Stepper,
    work_per_step: int,
    min_time: float,
    repeats: int,
    episode_steps: int,
) -> dict[str, Any]:
    """Vehicle-steps per second of ``stepper``.

    After a warm-up, each repetition steps for at least ``min_time`` seconds of wall time; the
    world is reset (untimed) after every episode of ``episode_steps`` control steps (60 s of
    simulated time), so the vehicles stay in a realistic state. Only the ``step`` calls are
    timed, in batches between clock reads. The median over the repetitions is the result.
    """
    stepper.reset()
    t0 = time.perf_counter()
    stepper.step()  # warm-up (first-touch allocations, caches)
    estimate = time.perf_counter() - t0
    for _ in range(min(3, episode_steps - 1)):
        stepper.step()
    batch = max(1, min(episode_steps, int(min_time / max(estimate, 1e-9) / 10)))
    rates: list[float] = []
    frozen = False
    steps_total = 0
    for _ in range(repeats):
        stepper.reset()
        since_reset = 0
        elapsed, steps = 0.0, 0
        while elapsed < min_time:
            if since_reset >= episode_steps:
                frozen |= not stepper.all_running()
                stepper.reset()
                since_reset = 0
            n = min(batch, episode_steps - since_reset)
            step = stepper.step
            t0 = time.perf_counter()
            for _ in range(n):
                step()
            elapsed += time.perf_counter() - t0
            steps += n
            since_reset += n
        frozen |= not stepper.all_running()
        rates.append(steps * work_per_step / elapsed)
        steps_total += steps
    return {
        "vehicle_steps_per_s": statistics.median(rates),
        "best_vehicle_steps_per_s": max(rates),
        "repeats": repeats,
        "rates": rates,
        "control_steps_timed": steps_total,
        "batch": batch,
        "all_envs_running": not frozen,
    }


def run_benchmarks(text: str, quick: bool) -> list[dict[str, Any]]:
    """Time every (implementation, threads, num_envs) configuration."""
    min_time = 0.2 if quick else 0.5
    results: list[dict[str, Any]] = []
    configs: list[tuple[str, int | None, int]] = [
        ("rust", threads, n) for threads in RUST_THREADS for n in SIZES
    ]
    configs += [("numpy", None, n) for n in SIZES]
    for impl, threads, num_envs in configs:
        world: Any
        if impl == "rust":
            world = shoal.World.from_toml(text, num_envs, threads=threads)
        else:
            world = ReferenceWorld(text, num_envs)
        num_vehicles = world.num_vehicles
        substeps = world.substeps
        episode_steps = round(60.0 / world.control_dt)
        actions = constant_actions(num_envs, num_vehicles)
        # The reference at 4096 envs takes ~0.1 s a step: one repetition is enough there.
        repeats = 1 if quick or (impl == "numpy" and num_envs >= 4096) else 3
        label = f"{impl:5s} threads={threads or '-'} num_envs={num_envs}"
        print(f"  timing {label} ...", end="", flush=True)
        r = measure(
            _Stepper(world, actions),
            num_envs * num_vehicles * substeps,
            min_time,
            repeats,
            episode_steps,
        )
        print(f" {r['vehicle_steps_per_s']:.3e} vehicle-steps/s", flush=True)
        r.update(
            implementation=impl,
            threads=threads,
            num_envs=num_envs,
            num_vehicles=num_vehicles,
            substeps=substeps,
            min_time_s=min_time,
        )
        results.append(r)
    return results


# ---------------------------------------------------------------------------------------------
# Reporting
# ---------------------------------------------------------------------------------------------


def machine_info() -> dict[str, Any]:
    """Platform, CPU model (from /proc/cpuinfo), core counts, load and library versions."""
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "cpu_model": cpu,
        "logical_cpus": os.cpu_count(),
        "numpy": np.__version__,
        "shoal": getattr(shoal, "__version__", "unknown"),
    }
    if hasattr(os, "sched_getaffinity"):
        info["usable_cpus"] = len(os.sched_getaffinity(0))
    if hasattr(os, "getloadavg"):
        info["load_average_1_5_15"] = list(os.getloadavg())
    return info


def ratios(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rust / NumPy speed ratio for every Rust configuration, at the same num_envs."""
    numpy_rate = {
        r["num_envs"]: r["vehicle_steps_per_s"] for r in results if r["implementation"] == "numpy"
    }
    out = []
    for r in results:
        if r["implementation"] == "rust" and r["num_envs"] in numpy_rate:
            out.append(
                {
                    "threads": r["threads"],
                    "num_envs": r["num_envs"],
                    "ratio": r["vehicle_steps_per_s"] / numpy_rate[r["num_envs"]],
                }
            )
    return out


def print_table(results: list[dict[str, Any]], ratio_rows: list[dict[str, Any]]) -> None:
    """The results table (rich if installed, plain text otherwise)."""
    ratio = {(q["threads"], q["num_envs"]): q["ratio"] for q in ratio_rows}
    header = ["implementation", "threads", "num_envs", "vehicles", "vehicle-steps/s", "× NumPy"]
    rows = []
    for r in results:
        q = ratio.get((r["threads"], r["num_envs"])) if r["implementation"] == "rust" else None
        rows.append(
            [
                "Rust (shoal)" if r["implementation"] == "rust" else "NumPy reference",
                str(r["threads"] or "-"),
                str(r["num_envs"]),
                str(r["num_envs"] * r["num_vehicles"]),
                f"{r['vehicle_steps_per_s']:.3e}" + ("" if r["all_envs_running"] else " (!)"),
                f"{q:.0f}×" if q is not None else "",
            ]
        )
    try:
        from rich.console import Console  # type: ignore[import-not-found, unused-ignore]
        from rich.table import Table  # type: ignore[import-not-found, unused-ignore]
    except ImportError:
        widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(header)]
        line = "  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True))
        print(line)
        print("-" * len(line))
        for row in rows:
            print("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)))
        return
    table = Table(
        title="Shoal core: vehicle-steps per second (paper_wrench scenario, no disturbance)"
    )
    for h in header:
        table.add_column(h, justify="right")
    for row in rows:
        table.add_row(*row)
    Console().print(table)


def main(argv: list[str] | None = None) -> int:
    """Run the cross-check and the benchmark, print the table and save the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="≥ 0.2 s per measurement, one repetition"
    )
    destination.add_arguments(parser, flag=None)
    parser.add_argument("--output", type=Path, default=None,
                        help="JSON results file (default: out/bench_core/core.json; the "
                        "committed one needs --write-results instead)")  # fmt: skip
    args = parser.parse_args(argv)
    given = args.output.parent if args.output is not None else None
    folder = destination.destination(args, "bench_core", protocol=PROTOCOL, given=given,
                                     flag="--output")  # fmt: skip
    args.output = args.output if args.output is not None else folder / "core.json"

    text = benchmark_scenario()
    machine = machine_info()
    print(f"machine: {machine['cpu_model']} ({machine['logical_cpus']} logical CPUs), ", end="")
    print(f"{machine['platform']}, numpy {machine['numpy']}, shoal {machine['shoal']}")

    print(f"cross-check: Rust vs NumPy reference, {CROSSCHECK_SECONDS:.0f} s simulated ...")
    check = crosscheck(text)
    print(
        f"  max |Δposition| = {check['max_abs_position_diff_m']:.3e} m, "
        f"max |Δattitude| = {check['max_abs_attitude_diff_rad']:.3e} rad, "
        f"max |Δbody velocity| = {check['max_abs_body_velocity_diff']:.3e} "
        f"over {check['simulated_seconds']:.1f} s × {check['num_envs']} envs × "
        f"{check['num_vehicles']} vehicles (expected ≲ 1e-9)"
    )
    if check["max_abs_position_diff_m"] > 1e-9 or not check["time_equal"]:
        print("  WARNING: Rust and the reference disagree beyond 1e-9 m")

    print("benchmark:")
    results = run_benchmarks(text, args.quick)
    ratio_rows = ratios(results)
    print()
    print_table(results, ratio_rows)

    single = max(
        r["vehicle_steps_per_s"]
        for r in results
        if r["implementation"] == "rust" and r["threads"] == 1
    )
    print()
    ok = "met" if single >= TARGET_SINGLE_CORE else "NOT met"
    print(
        f"target single core (threads=1, best size): {single:.3e} vs ≥ {TARGET_SINGLE_CORE:.0e}"
        f" vehicle-steps/s: {ok}"
    )
    print(f"Rust / NumPy (target ≥ {TARGET_RATIO:.0f}× single core):")
    for q in ratio_rows:
        mark = "met" if q["ratio"] >= TARGET_RATIO else "below"
        print(f"  threads={q['threads']} num_envs={q['num_envs']:5d}: {q['ratio']:8.1f}×  {mark}")
    if not all(r["all_envs_running"] for r in results):
        print("(!) some envs froze (pitch singularity / non-finite) during timing")

    report = {
        "benchmark": "core",
        "unit": "vehicle-steps per second (one RK4 physics step of one vehicle, flow included)",
        "scenario": "paper_wrench preset without [disturbance]",
        "timestamp": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "quick": args.quick,
        "machine": machine,
        "crosscheck": check,
        "results": results,
        "ratios_rust_over_numpy": ratio_rows,
        "targets": {
            "single_core_vehicle_steps_per_s": TARGET_SINGLE_CORE,
            "single_core_measured": single,
            "ratio_over_numpy": TARGET_RATIO,
        },
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    print(f"saved {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
