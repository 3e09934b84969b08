"""Gridded currents against the analytic jet: accuracy and speed (not a timed test).

    python benchmarks/bench_gridded.py [--quick] [--replot]

The paper's meandering jet is sampled on regular grids, written as CF NetCDF files
(``shoal.currents.write_field``) and flown as ``[flow] kind = "gridded"`` beside the analytic
field it came from:

1. **Accuracy**, for grid spacings h = 1 m / 1 s, 2 m / 2 s and 4 m / 4 s (horizontal spacing
   and time step; the depth levels are h apart too, 0 to 20 m). The grid spans north and east
   from −2 to 82 m, depth 0 to 20 m and time 0 to 122 s (the workspace is 80 × 80 × 20 m, the
   episode 120 s). Two source fields:

   - ``continuous``: the jet without its raster (``base = "paper"``, ``[flow] raster_cell =
     0``), the clean convergence study: linear interpolation errs by O(h²) where the field is
     smooth;
   - ``raster``: the ``paper`` preset's own field, the jet evaluated at the centre of each 1 m
     square. It is piecewise constant in x and y, so a grid sampled at its nodes (integer
     metres, on the squares' corners) is a half-cell-shifted, smoothed copy of it and not the
     same field, even at h = 1 m; the row ``raster, cell centres`` samples it at the squares'
     centres instead (h = 1 m only).

   The three depth layers (speed factors 1, 1/2.4, 1/4) are piecewise constant in depth with
   jumps at z = 20/3 and 40/3 m: linear interpolation between depth levels smears each jump over
   the one depth cell that holds it, in both variants. The velocity error is therefore given
   over random points of the workspace and the episode (200 000, uniform) and again over
   those outside the two depth cells that hold a jump. Each field is flown in the paper
   scenario with the built-in controllers (seeds 0, 1, 2; the disturbance is the same per seed
   in both flows), and reported: the largest distance |p_gridded − p_analytic| over the
   vehicles and seeds at the end of the episode and over the whole episode, and the followers'
   largest slot distance after convergence (t ≥ 11 s) in each flow. For scale, the same
   distance between the continuous jet and the jet with its peak speed 1 + 10⁻⁴ times higher:
   the closed loop's own spread under a change of the flow far smaller than any grid's error.
2. **Speed**: env-steps/s of the native vector env (``FormationVectorEnv``, what ``bench.py``
   times) with 1024 envs on the ``paper`` preset (the analytic jet) and on the 1 m / 1 s grid of
   the jet, measured in one process, interleaved (jet, gridded, jet, …), best of 3 rounds of a
   few hundred steps each; the target is gridded ≥ 0.75× the jet. A 4 m / 4 s grid (1.3 MB,
   in cache, against the 1 m grid's 22 MB compressed, 224 MB in memory) is timed beside them:
   what it gains over the 1 m grid is the memory traffic's share of the cost. Wall-clock rates
   on a shared machine move with the other load, so the jet and the 1 m grid are also timed
   on one thread in the process's CPU time, the steadier ratio.

Saves ``gridded.json`` and ``gridded.png`` (left: position difference against h; middle:
velocity error against h; right: the speed): with ``--write-results`` (not with ``--quick``)
into ``benchmarks/results/``, then rewrites the docs' results blocks (``docs_tables.py``,
renderer ``gridded-table``); else into ``--results DIR`` or ``out/bench_gridded/``
(``destination.py``). About three minutes on a 2-core machine; ``--quick`` flies one seed and
times fewer steps, ``--replot`` only redraws the figure from ``gridded.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np
from numpy.typing import NDArray

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_core  # noqa: E402
import destination  # noqa: E402
import shoal  # noqa: E402
from shoal.currents import write_field  # noqa: E402
from shoal.gym_env import FormationVectorEnv  # noqa: E402

#: The committed run's budget (``destination.Protocol``).
PROTOCOL = {"quick": False}
SPACINGS = (1.0, 2.0, 4.0)  # m horizontally and in depth, s in time
HORIZONTAL = (-2.0, 82.0)  # north and east span of the grids (m)
DEPTH = (0.0, 20.0)
TIME = (0.0, 122.0)
LAYER_JUMPS = (20.0 / 3.0, 40.0 / 3.0)  # depths of the paper's layer boundaries (m)
CONTINUOUS = 'base = "paper"\n[flow]\nraster_cell = 0.0\n'
SENSITIVITY = 1e-4  # relative change of the jet's peak speed: the closed loop's own spread
RATIO_TARGET = 0.75
SPEED_ENVS = 1024
VELOCITY_POINTS = 200_000

Array = NDArray[np.float64]


def nodes(lo: float, hi: float, h: float, offset: float = 0.0) -> Array:
    """Nodes ``offset + k h`` from the last one ≤ lo to the first one ≥ hi."""
    k0 = math.floor((lo - offset) / h + 1e-9)
    k1 = math.ceil((hi - offset) / h - 1e-9)
    return offset + h * np.arange(k0, k1 + 1, dtype=np.float64)


def sample(world: shoal.World, axes: dict[str, Array]) -> NDArray[np.float32]:
    """The world's flow at every node: (time, depth, north, east, 3), north, east, down."""
    t, z, n, e = axes["time"], axes["depth"], axes["north"], axes["east"]
    zz, nn, ee = (a.ravel() for a in np.meshgrid(z, n, e, indexing="ij"))
    out = np.empty((t.size, z.size, n.size, e.size, 3), np.float32)
    for i, ti in enumerate(t):
        u, v, w = world.flow_velocity(nn, ee, zz, np.full(zz.size, ti))
        out[i] = np.stack([u, v, w], axis=-1).reshape(z.size, n.size, e.size, 3)
    return out


def write_grid(folder: Path, name: str, source: shoal.World, h: float, offset: float) -> Path:
    """Sample ``source`` on the grid of spacing h, write it and a scenario flying it."""
    axes = {
        "time": nodes(*TIME, h),
        "depth": nodes(*DEPTH, h),
        "north": nodes(*HORIZONTAL, h, offset),
        "east": nodes(*HORIZONTAL, h, offset),
    }
    field = folder / f"{name}.nc"
    write_field(field, time=axes["time"], depth=axes["depth"], north=axes["north"],
                east=axes["east"], velocity=sample(source, axes))  # fmt: skip
    scenario = folder / f"{name}.toml"
    scenario.write_text(f'base = "paper"\n[flow]\nkind = "gridded"\npath = "{field.name}"\n')
    return scenario


def fly(scenario: str | Path, seeds: list[int]) -> dict[str, Any]:
    """Fly one episode per seed (one env each) with the scenario's built-in controllers."""
    world = shoal.World(str(scenario), len(seeds))
    world.reset(seed=seeds)
    zeros = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    convergence = world.scenario.metrics["convergence_time"]
    positions, distance, times = [], [], []
    for _ in range(round(world.duration / world.control_dt)):
        state = world.step(zeros)
        positions.append(state["position"].copy())
        refs = world.references()["eta"][..., :3]
        distance.append(np.linalg.norm(state["position"] - refs, axis=-1))
        times.append(state["time"][0])
    after = np.array(times) >= convergence
    dist = np.array(distance)[after][:, :, 1:]  # (K, E, followers)
    peak_step = int(np.unravel_index(int(dist.argmax()), dist.shape)[0])
    metrics = [world.metrics(e)["followers"] for e in range(world.num_envs)]
    axis_max = np.array([[f["position_max"] for f in m.values()] for m in metrics])
    return {
        "world": world,
        "position": np.array(positions),  # (K, E, V, 3)
        "time": np.array(times),
        "max_slot_distance_after_m": float(dist.max()),
        "max_slot_distance_time_s": float(np.array(times)[after][peak_step]),
        "mean_slot_distance_after_m": float(
            np.mean([f["mean_distance_after"] for m in metrics for f in m.values()])
        ),
        "position_max_m": axis_max.max(axis=(0, 1)).tolist(),  # max |e| per axis, after conv.
    }


def velocity_error(
    gridded: shoal.World, analytic: shoal.World, h: float, rng: np.random.Generator
) -> dict[str, float]:
    """RMS and max of |v_gridded − v_analytic| at random points and times of the episode, all of
    them and those outside the depth cells that hold a layer jump."""
    n = VELOCITY_POINTS
    x, y = rng.uniform(0.0, 80.0, n), rng.uniform(0.0, 80.0, n)
    z, t = rng.uniform(*DEPTH, n), rng.uniform(0.0, 120.0, n)
    a = np.stack(analytic.flow_velocity(x, y, z, t), axis=-1)
    g = np.stack(gridded.flow_velocity(x, y, z, t), axis=-1)
    err = np.linalg.norm(g - a, axis=-1)
    cell = np.floor(z / h)
    smooth = np.ones(n, bool)
    for jump in LAYER_JUMPS:
        smooth &= cell != math.floor(jump / h)
    return {
        "rms": float(np.sqrt(np.mean(err**2))),
        "max": float(err.max()),
        "rms_away_from_layer_jumps": float(np.sqrt(np.mean(err[smooth] ** 2))),
        "max_away_from_layer_jumps": float(err[smooth].max()),
        "rms_analytic_speed": float(np.sqrt(np.mean(np.sum(a**2, axis=-1)))),
    }


def compare(
    name: str, scenario: Path, analytic: dict[str, Any], seeds: list[int], h: float, seed: int
) -> dict[str, Any]:
    """One gridded field against its analytic source: velocity error and flown trajectories."""
    run = fly(scenario, seeds)
    diff = np.linalg.norm(run["position"] - analytic["position"], axis=-1)  # (K, E, V)
    vel = velocity_error(run["world"], analytic["world"], h, np.random.default_rng(seed))
    field = Path(scenario).with_suffix(".nc")
    row = {
        "variant": name,
        "spacing_m": h,
        "time_step_s": h,
        "depth_levels": int(nodes(*DEPTH, h).size),
        "file_mb": field.stat().st_size / 1e6,
        "velocity_error_m_s": vel,
        "end_position_difference_m": float(diff[-1].max()),
        "max_position_difference_m": float(diff.max()),
        "max_position_difference_time_s": float(run["time"][diff.max(axis=(1, 2)).argmax()]),
        "max_slot_distance_after_m": run["max_slot_distance_after_m"],
        "max_slot_distance_time_s": run["max_slot_distance_time_s"],
        "mean_slot_distance_after_m": run["mean_slot_distance_after_m"],
        "position_max_m": run["position_max_m"],
    }
    print(
        f"  {name:<22}{h:>4g} {vel['rms']:>10.2e} {vel['rms_away_from_layer_jumps']:>10.2e}"
        f"{row['end_position_difference_m']:>11.2e}{row['max_position_difference_m']:>11.2e}"
        f"{analytic['max_slot_distance_after_m']:>9.4f}{run['max_slot_distance_after_m']:>9.4f}"
        f"{run['max_slot_distance_time_s']:>7.1f}"
    )
    return row


def accuracy(folder: Path, seeds: list[int]) -> dict[str, Any]:
    (folder / "continuous.toml").write_text(CONTINUOUS)
    sources: dict[str, str | Path] = {"continuous": folder / "continuous.toml", "raster": "paper"}
    analytic = {k: fly(v, seeds) for k, v in sources.items()}
    print(
        f"  {'variant':<22}{'h':>4} {'v RMS':>10} {'v RMS*':>10}{'end |Δp|':>11}{'max |Δp|':>11}"
        f"{'slot an.':>9}{'slot gr.':>9}{'at t':>7}"
    )
    rows: list[dict[str, Any]] = []
    cases = [(k, k, h, 0.0) for k in sources for h in SPACINGS]
    cases.append(("raster, cell centres", "raster", 1.0, 0.5))
    for i, (name, source, h, offset) in enumerate(cases):
        src = analytic[source]["world"]
        scenario = write_grid(folder, f"grid_{i}", src, h, offset)
        rows.append(compare(name, scenario, analytic[source], seeds, h, seed=i))
        rows[-1]["source"] = source
        rows[-1]["node_offset_m"] = offset
        for suffix in (".nc", ".toml"):  # the 1 m fields are 22 MB each
            scenario.with_suffix(suffix).unlink()
    print(
        "  (v RMS: m/s over the workspace and episode; v RMS*: outside the layer-jump cells;\n"
        "   |Δp| (m): the largest over vehicles and seeds, at the end and over the episode;\n"
        "   slot: the followers' largest slot distance after convergence (m), analytic and\n"
        "   gridded, and when (s) the gridded one peaks)"
    )
    # How far the closed loop spreads for a change of the flow far below any grid's error.
    speed = 0.5 * (1.0 + SENSITIVITY)
    (folder / "perturbed.toml").write_text(CONTINUOUS + f"peak_speed = {speed!r}\n")
    run = fly(folder / "perturbed.toml", seeds)
    diff = np.linalg.norm(run["position"] - analytic["continuous"]["position"], axis=-1)
    sensitivity = {
        "relative_peak_speed_change": SENSITIVITY,
        "end_position_difference_m": float(diff[-1].max()),
        "max_position_difference_m": float(diff.max()),
        "max_position_difference_time_s": float(run["time"][diff.max(axis=(1, 2)).argmax()]),
        "max_slot_distance_after_m": run["max_slot_distance_after_m"],
    }
    print(
        f"  closed-loop spread: the continuous jet's peak speed × (1 + {SENSITIVITY:g}) moves the "
        f"vehicles by {sensitivity['end_position_difference_m']:.2e} m at the end, "
        f"{sensitivity['max_position_difference_m']:.2e} m at most "
        f"(t = {sensitivity['max_position_difference_time_s']:.1f} s)"
    )
    for k, v in analytic.items():
        print(
            f"  analytic {k}: followers' max slot distance after convergence "
            f"{v['max_slot_distance_after_m']:.4f} m at t = {v['max_slot_distance_time_s']:.1f} s"
        )
    return {
        "grid": {
            "north_east_m": list(HORIZONTAL),
            "depth_m": list(DEPTH),
            "time_s": list(TIME),
            "depth_levels": "spaced h, like the horizontal nodes and the time steps",
            "layer_jumps_m": list(LAYER_JUMPS),
        },
        "analytic": {
            k: {key: v[key] for key in v if key not in ("world", "position", "time")}
            for k, v in analytic.items()
        },
        "rows": rows,
        "closed_loop_sensitivity": sensitivity,
    }


def timed(
    env: FormationVectorEnv,
    actions: NDArray[np.float32],
    steps: int,
    clock: Any = time.perf_counter,
) -> float:
    """Env-steps per second of ``clock`` (wall time, or the process's CPU time) after a warm-up."""
    env.step(actions)
    t0 = clock()
    for _ in range(steps):
        env.step(actions)
    return steps * env.num_envs / (clock() - t0)


def speed(folder: Path, steps: int, rounds: int = 3) -> dict[str, Any]:
    """The vector env on the jet, on its 1 m / 1 s grid and on its 4 m / 4 s grid (whose
    1.3 MB fit in cache: the difference from the 1 m grid is the memory's share), interleaved;
    beside them the jet and the 1 m grid on one thread in CPU time (steady under other load)."""
    source = shoal.World("paper", 1)
    grids = {name: write_grid(folder, f"speed_{name}", source, h, 0.0)
             for name, h in (("gridded", 1.0), ("gridded_4m", 4.0))}  # fmt: skip
    scenarios = {"jet": "paper", **{k: str(v) for k, v in grids.items()}}
    envs = {k: FormationVectorEnv(num_envs=SPEED_ENVS, scenario=v) for k, v in scenarios.items()}
    single = {k: FormationVectorEnv(num_envs=SPEED_ENVS, scenario=scenarios[k], threads=1)
              for k in ("jet", "gridded")}  # fmt: skip
    rates: dict[str, list[float]] = {k: [] for k in envs}
    cpu: dict[str, list[float]] = {k: [] for k in single}
    for env in (*envs.values(), *single.values()):
        env.reset(seed=0)
    for r in range(rounds):
        for group, out, clock, n in ((envs, rates, time.perf_counter, steps),
                                     (single, cpu, time.process_time, steps // 2)):  # fmt: skip
            for name, env in group.items():
                shape = env.single_action_space.shape
                assert shape is not None
                actions = np.zeros((env.num_envs, *shape), np.float32)
                out[name].append(timed(env, actions, n, clock))
                unit = "env-steps/s" if out is rates else "env-steps per CPU s, 1 thread"
                print(f"  round {r + 1}, {name:<11} {out[name][-1]:.3e} {unit}")
    for env in (*envs.values(), *single.values()):
        env.close()
    best = {k: max(v) for k, v in rates.items()}
    ratio = best["gridded"] / best["jet"]
    cpu_best = {k: max(v) for k, v in cpu.items()}
    return {
        "num_envs": SPEED_ENVS,
        "steps_per_round": steps,
        "rounds": rounds,
        "threads": envs["jet"].task.world.threads,
        "substeps_per_step": source.substeps,
        "grid": "1 m / 1 s, depth levels 1 m apart",
        "env_steps_per_s": rates,
        "best_env_steps_per_s": best,
        "ratio_gridded_over_jet": ratio,
        "ratio_gridded_4m_over_jet": best["gridded_4m"] / best["jet"],
        # Each round's gridded rate over the jet's just before it.
        "paired_ratios": [g / j for g, j in zip(rates["gridded"], rates["jet"], strict=True)],
        "one_thread_cpu_time": {
            "steps_per_round": steps // 2,
            "env_steps_per_cpu_s": cpu,
            "best": cpu_best,
            "ratio_gridded_over_jet": cpu_best["gridded"] / cpu_best["jet"],
        },
        "target_ratio": RATIO_TARGET,
        "met": ratio >= RATIO_TARGET,
    }


def figure(out: dict[str, Any], results: Path) -> None:
    """Left: trajectory difference against h; middle: velocity error against h; right: speed."""
    acc, spd, seeds = out["accuracy"], out["speed"], out["seeds"]
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(16, 4.8))
    variants = (("continuous", "C0", "continuous jet"), ("raster", "C1", "paper raster"))
    for variant, color, label in variants:
        rows = [r for r in acc["rows"] if r["variant"] == variant]
        h = [r["spacing_m"] for r in rows]
        a1.loglog(h, [r["end_position_difference_m"] for r in rows], "o-", color=color,
                  label=f"{label}, end of episode")  # fmt: skip
        a1.loglog(h, [r["max_position_difference_m"] for r in rows], "s--", color=color,
                  alpha=0.6, label=f"{label}, max over the episode")  # fmt: skip
        v = [r["velocity_error_m_s"] for r in rows]
        a2.loglog(h, [x["rms"] for x in v], "o-", color=color, label=f"{label}, all points")
        a2.loglog(h, [x["rms_away_from_layer_jumps"] for x in v], "s--", color=color,
                  label=f"{label}, outside the layer-jump cells")  # fmt: skip
    for r in (r for r in acc["rows"] if r["variant"] == "raster, cell centres"):
        a1.loglog([r["spacing_m"]], [r["end_position_difference_m"]], "*", color="C1", ms=12,
                  label="paper raster, nodes at cell centres, end")  # fmt: skip
        a2.loglog([r["spacing_m"]], [r["velocity_error_m_s"]["rms_away_from_layer_jumps"]], "*",
                  color="C1", ms=12, label="paper raster, nodes at cell centres")  # fmt: skip
    spread = acc["closed_loop_sensitivity"]
    a1.axhline(spread["max_position_difference_m"], color="k", lw=0.8, alpha=0.6,
               label=f"continuous jet vs its peak speed × (1 + {SENSITIVITY:g}), max")  # fmt: skip
    cont = [r for r in acc["rows"] if r["variant"] == "continuous"]
    h0 = cont[0]["spacing_m"]
    e0 = cont[0]["velocity_error_m_s"]["rms_away_from_layer_jumps"]
    hs = np.array([SPACINGS[0], SPACINGS[-1]])
    a2.loglog(hs, e0 * (hs / h0) ** 2, ":", color="grey", label="∝ h²")
    flown = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}–{seeds[-1]}"
    a1.set_title(f"vehicles, paper scenario, {flown}, built-in controllers", fontsize=10)
    a1.set_ylabel("max |p_gridded − p_analytic| over vehicles, seeds (m)")
    a2.set_title("water velocity at random points of the workspace and episode", fontsize=10)
    a2.set_ylabel("RMS |v_gridded − v_analytic| (m/s)")
    for ax in (a1, a2):
        ax.set_xlabel("grid spacing h (m; s in time; depth levels h apart)")
        ax.set_xticks(list(SPACINGS), [f"{h:g}" for h in SPACINGS])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.grid(alpha=0.3, which="both")
    lo, hi = a1.get_ylim()
    a1.set_ylim(lo, hi * 12)  # room for the legend above the lines
    a1.legend(fontsize=7, loc="upper right")
    a2.legend(fontsize=7)
    names = ["jet", "gridded", "gridded_4m"]
    best = [spd["best_env_steps_per_s"][k] for k in names]
    labels = ["analytic jet", "gridded\n1 m / 1 s", "gridded\n4 m / 4 s"]
    a3.bar(labels, best, color=["C0", "C2", "C2"], alpha=0.8, label="best of the rounds")
    for i, k in enumerate(names):
        a3.plot([i] * len(spd["env_steps_per_s"][k]), spd["env_steps_per_s"][k], "k.",
                label="each round" if i == 0 else None)  # fmt: skip
    a3.legend(fontsize=8)
    a3.set_ylabel(f"env-steps/s, vector env, {spd['num_envs']} envs")
    a3.set_title(
        f"gridded ÷ jet = {spd['ratio_gridded_over_jet']:.2f} (target ≥ {RATIO_TARGET})\n"
        f"one thread, CPU time: {spd['one_thread_cpu_time']['ratio_gridded_over_jet']:.2f}",
        fontsize=10,
    )
    a3.grid(alpha=0.3, axis="y")
    fig.suptitle(f"Gridded currents against the analytic jet, {out['machine']['cpu_model']}")
    fig.tight_layout()
    fig.savefig(results / "gridded.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one seed, 100 steps per round")
    parser.add_argument("--replot", action="store_true",
                        help="only redraw gridded.png from gridded.json (the destination's, "
                        "else the committed one)")  # fmt: skip
    destination.add_arguments(parser, what="gridded.json and gridded.png")
    args = parser.parse_args(argv)
    results = destination.destination(args, "bench_gridded", protocol=PROTOCOL,
                                      given=args.results)  # fmt: skip
    if args.replot:
        source = results / "gridded.json"
        if not source.is_file():
            source = destination.COMMITTED / "gridded.json"
        results.mkdir(parents=True, exist_ok=True)
        figure(json.loads(source.read_text()), results)
        print(f"saved {results / 'gridded.png'} from {source}")
        return 0
    seeds = [0] if args.quick else [0, 1, 2]
    machine = bench_core.machine_info()
    print(f"machine: {machine['cpu_model']} ({machine['logical_cpus']} logical CPUs)")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="shoal-gridded-") as tmp:
        print(f"accuracy (seeds {seeds}; depth levels spaced h, like the horizontal nodes):")
        acc = accuracy(Path(tmp), seeds)
        print(f"speed (vector env, {SPEED_ENVS} envs, interleaved, best of 3):")
        spd = speed(Path(tmp), 100 if args.quick else 300)
    wall = time.perf_counter() - t0
    print(
        f"\nvector env, {SPEED_ENVS} envs: jet {spd['best_env_steps_per_s']['jet']:.3e}, gridded "
        f"{spd['best_env_steps_per_s']['gridded']:.3e} env-steps/s: "
        f"{spd['ratio_gridded_over_jet']:.3f}× [{'met' if spd['met'] else 'NOT met'}: target "
        f"≥ {RATIO_TARGET}]; per round {', '.join(f'{x:.3f}' for x in spd['paired_ratios'])}; "
        f"the 4 m / 4 s grid {spd['ratio_gridded_4m_over_jet']:.3f}×; one thread, CPU time: "
        f"{spd['one_thread_cpu_time']['ratio_gridded_over_jet']:.3f}× ({wall:.0f} s in all)"
    )
    out = {
        "machine": machine,
        "quick": args.quick,
        "seeds": seeds,
        "wall_time_s": wall,
        "accuracy": acc,
        "speed": spd,
    }
    results.mkdir(parents=True, exist_ok=True)
    (results / "gridded.json").write_text(json.dumps(out, indent=2) + "\n")
    figure(out, results)
    print(f"saved {results / 'gridded.json'} and gridded.png")
    if destination.writes_committed(results):
        import docs_tables  # the docs' results blocks follow the file just written

        docs_tables.update()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
