"""Shoal's speed, in one table of ratios measured in one run (what `make bench` prints).

    python benchmarks/bench.py [--quick]

Rows, every ratio taken between numbers measured in this process:
1. **Core**: vehicle-steps/s (one RK4 physics step of one vehicle, flow included; the
   `paper_wrench` scenario without its disturbance, every vehicle `external`) at 1, 64 and
   4096 envs with 1 and 2 threads, through `shoal.World.step`, ÷ the NumPy reference model at
   the same size — and the same with `kernel = "reference"` (the scalar model), so the lane
   kernel's own gain shows.
2. **Environments**: the native Gymnasium vector env (`shoal/Formation-v1`) at 1, 64, 1024 and
   4096 envs in env-steps/s and physics substeps/s, beside VMAS `simple_spread` (torch CPU, one
   substep per step) at the same counts; the PettingZoo parallel API beside mpe2
   `simple_spread` with actions drawn up front.
3. **MPC**: the shell's time per control step (median, p99) in the paper scenario.
4. **physics_dt** against trajectory error: the paper formation flown for 60 s (closed loop,
   the adaptive SMC) and open loop (constant thrusts), every dt against dt = 0.0025 s.
5. **Scenarios**: the vector env at 1024 envs on `ocean` and `ocean_v3` over `paper`
   (`bench_ocean.speed`), on the jet rasterised to a 1 m / 1 s grid over the jet itself
   (`bench_gridded.speed`), interleaved, best of the rounds.
6. **The expert**: the core at 4096 envs with the expert not asked for (every vehicle
   external: nothing reads it) over the same world whose expert follows every vehicle (what
   every step paid before it was opt-in).
7. **Adapters**: at 1 env, the vector env's and the PettingZoo env's step beside the core's
   `task_step` of the same world: the Python share of a step.
8. **Instructions per vehicle-step** (callgrind, where valgrind is installed; not with
   ``--quick``), with the expert not asked for and following every vehicle
   (`instructions.py`).
Saves `bench.json` and `bench.png`: into `benchmarks/results/` with `--write-results` (not
with `--quick`; then README's and docs/'s results blocks follow), else into `--results DIR` or
`out/bench/` (`destination.py`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_core  # noqa: E402
import destination  # noqa: E402
import instructions  # noqa: E402
import shoal  # noqa: E402
from bench_envs import pettingzoo_rate, rate  # noqa: E402

#: The committed run's budget (``destination.Protocol``).
PROTOCOL = {"quick": False}

TARGETS = {
    "core_4096_1t_over_numpy": 10.0,
    "core_4096_1t_vehicle_steps": 3e6,
    "substeps_over_vmas_4096": 1.5,
    "pettingzoo_over_mpe2": 7.0,
    "ocean_over_paper": 0.75,
    "gridded_over_jet": 0.9,
    "vector_1_python_share": 0.30,
    "mpc_median_us": 25.0,
    "mpc_p99_us": 200.0,
}
#: Targets that are ceilings (the others are floors).
CEILINGS = ("mpc_median_us", "mpc_p99_us", "vector_1_python_share")


def core(quick: bool) -> dict[str, Any]:
    """Rows of the core benchmark, lane kernel and scalar reference path, and NumPy."""
    text = bench_core.benchmark_scenario()
    check = bench_core.crosscheck(text, seconds=60.0)
    results = bench_core.run_benchmarks(text, quick)
    # The scalar model through the same API (the lane kernel's own gain).
    min_time = 0.2 if quick else 0.5
    for n in bench_core.SIZES:
        world = shoal.World.from_toml(text, n, threads=1)
        world.kernel = "reference"
        actions = bench_core.constant_actions(n, world.num_vehicles)
        r = bench_core.measure(
            bench_core._Stepper(world, actions),
            n * world.num_vehicles * world.substeps,
            min_time,
            1 if quick else 3,
            round(60.0 / world.control_dt),
        )
        r.update(implementation="rust_reference", threads=1, num_envs=n)
        print(f"  timing rust kernel=reference num_envs={n} ... {r['vehicle_steps_per_s']:.3e}")
        results.append(r)
    kernel = shoal.World("paper_wrench").kernel
    return {"crosscheck": check, "results": results, "kernel": kernel}


def environments(quick: bool) -> dict[str, Any]:
    import mpe2
    import torch
    import vmas

    # mpe2 1.2 renamed the env simple_spread_v4 (same task); older releases have v3.
    simple_spread = getattr(mpe2, "simple_spread_v4", None) or mpe2.simple_spread_v3
    from shoal import formation_v1
    from shoal.gym_env import FormationVectorEnv

    t_min = 0.3 if quick else 1.5
    counts = (1, 64, 1024, 4096)
    torch.set_num_threads(2)
    rows: dict[str, Any] = {"vector": {}, "vmas": {}}
    for n in counts:
        env = FormationVectorEnv(num_envs=n)
        env.reset(seed=0)
        actions = np.zeros((n, env.single_action_space.shape[0]), np.float32)
        rows["vector"][n] = rate(lambda env=env, a=actions: env.step(a), n, t_min)
        substeps = env.task.world.substeps
        venv = vmas.make_env(
            "simple_spread", num_envs=n, device="cpu", continuous_actions=True, seed=0
        )
        venv.reset()
        acts = [torch.zeros(n, 2) for _ in venv.agents]
        rows["vmas"][n] = rate(lambda venv=venv, acts=acts: venv.step(acts), n, t_min)
        print(
            f"  vector env {n:5d} envs: {rows['vector'][n]:.3e} env-steps/s "
            f"({rows['vector'][n] * substeps:.3e} substeps/s); VMAS {rows['vmas'][n]:.3e}"
        )
    rows["substeps_per_step"] = substeps
    rows["pettingzoo"] = pettingzoo_rate(formation_v1.parallel_env, t_min * 2)
    rows["mpe2"] = pettingzoo_rate(
        lambda: simple_spread.parallel_env(N=3, continuous_actions=True, max_cycles=25),
        t_min * 2,
    )
    print(f"  PettingZoo API: shoal {rows['pettingzoo']:.3e}, mpe2 {rows['mpe2']:.3e} steps/s")
    return rows


def scenarios(quick: bool) -> dict[str, Any]:
    """The vector env on the ocean presets and on a gridded jet, each over the paper's jet."""
    import tempfile

    import bench_gridded
    import bench_ocean

    steps = 60 if quick else 200
    ocean = bench_ocean.speed(steps, rounds=3 if quick else 5)
    with tempfile.TemporaryDirectory(prefix="shoal-bench-") as tmp:
        gridded = bench_gridded.speed(Path(tmp), steps, rounds=3)
    return {"ocean": ocean, "gridded": gridded}


def _best_rate(step: Any, calls: int, rounds: int) -> float:
    """Calls per second of `step`, the best of `rounds` timings of `calls` calls."""
    best = 0.0
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(calls):
            step()
        best = max(best, calls / (time.perf_counter() - t0))
    return best


def expert(quick: bool) -> dict[str, Any]:
    """The core at 4096 envs, 1 thread: the expert not asked for over following every vehicle,
    interleaved (best of the rounds)."""
    text = bench_core.benchmark_scenario()
    n = 4096
    worlds = {k: shoal.World.from_toml(text, n, threads=1, expert=k == "follows_every_vehicle")
              for k in ("not_asked", "follows_every_vehicle")}  # fmt: skip
    actions = bench_core.constant_actions(n, 3)
    rates: dict[str, float] = dict.fromkeys(worlds, 0.0)
    for w in worlds.values():
        w.reset(seed=0)
        w.step(actions)
    for _ in range(2 if quick else 4):
        for k, w in worlds.items():
            r = _best_rate(lambda w=w: w.step(actions), 2 if quick else 5, 1)
            rates[k] = max(rates[k], r * n * w.num_vehicles * w.substeps)
    out = {"num_envs": n, "vehicle_steps_per_s": rates,
           "ratio": rates["not_asked"] / rates["follows_every_vehicle"]}  # fmt: skip
    print(f"  expert not asked {rates['not_asked']:.3e} vehicle-steps/s, following every "
          f"vehicle {rates['follows_every_vehicle']:.3e}: {out['ratio']:.2f}×")  # fmt: skip
    return out


def adapters(quick: bool) -> dict[str, Any]:
    """At 1 env: the vector env's and the PettingZoo env's step beside the core's task_step of
    the same world, interleaved; the Python share is 1 − core / step."""
    from shoal import formation_v1
    from shoal.gym_env import FormationVectorEnv

    calls, rounds = (500, 3) if quick else (2000, 5)
    vec = FormationVectorEnv(num_envs=1, max_episode_steps=10**6)
    vec.reset(seed=0)
    va = np.zeros((1, vec.single_action_space.shape[0]), np.float32)
    vw, vcore = vec.task.world, np.zeros((1, 1, vec.task.action_dim))
    par = formation_v1.parallel_env(max_cycles=10**6)
    par.reset(seed=0)
    pa = {ag: np.zeros(par.action_space(ag).shape, np.float32) for ag in par.agents}
    pw, pcore = par.task.world, np.zeros((1, len(par.agents), par.task.action_dim))

    def pz_step() -> None:
        if not par.agents:  # zero thrust drifts out of formation: a new episode
            par.reset(seed=0)
        par.step(pa)

    def pz_core() -> None:
        out = pw.task_step(pcore, state=False)
        if out["terminated"][0] or out["truncated"][0]:
            pw.task_reset(seed=0, state=False)

    steps = {
        "vector": lambda: vec.step(va),
        "vector_core": lambda: vw.task_step(vcore, state=False, vector_info=True),
        "pettingzoo": pz_step,
        "pettingzoo_core": pz_core,
    }
    best: dict[str, float] = dict.fromkeys(steps, 0.0)
    for _ in range(rounds):
        for k, f in steps.items():
            best[k] = max(best[k], _best_rate(f, calls, 1))
    us = {k: 1e6 / v for k, v in best.items()}
    out = {
        "step_us": us,
        "vector_python_share": 1.0 - us["vector_core"] / us["vector"],
        "pettingzoo_python_share": 1.0 - us["pettingzoo_core"] / us["pettingzoo"],
    }
    print(f"  vector env step {us['vector']:.1f} µs (core {us['vector_core']:.1f}: Python "
          f"{out['vector_python_share']:.0%}); PettingZoo {us['pettingzoo']:.1f} µs (core "
          f"{us['pettingzoo_core']:.1f}: Python {out['pettingzoo_python_share']:.0%})")  # fmt: skip
    return out


def mpc(quick: bool) -> dict[str, Any]:
    from bench_control import batch

    run = batch('base = "paper"\n', "adaptive_smc_mpc", list(range(2 if quick else 4)))
    m = run["mpc_micros"]
    return {
        "median_us": float(np.median(m)),
        "p99_us": float(np.quantile(m, 0.99)),
        "max_us": float(m.max()),
        "solves": int(m.size),
    }


def dt_study(quick: bool) -> list[dict[str, Any]]:
    """Trajectory error of the paper formation against dt = 0.0025 s after 60 s."""
    seconds = 30.0 if quick else 60.0
    dts = (0.005, 0.01, 0.02, 0.05, 0.1)

    def fly(dt: float, closed: bool) -> np.ndarray:
        text = (
            f'base = "paper"\n[time]\nphysics_dt = {dt!r}\ncontrol_dt = 0.1\n'
            f"duration = {seconds!r}\n[disturbance]\nbound = [0.0, 0.0, 0.0]\n"
        )
        w = shoal.World.from_toml(text, 1, controllers=None if closed else "external")
        w.reset(seed=0)
        a = np.zeros((1, w.num_vehicles, w.action_dim))
        if not closed:
            a[..., :2] = [12.0, 9.0]  # a slow turn with heave at rest
            a[..., 2] = -1.0
        for _ in range(round(seconds / 0.1)):
            state = w.step(a)
        return state["position"][0]

    rows = []
    for closed in (True, False):
        ref = fly(0.0025, closed)
        for dt in dts:
            err = float(np.abs(fly(dt, closed) - ref).max())
            rows.append({"physics_dt": dt, "closed_loop": closed, "max_position_error_m": err})
            print(f"  dt {dt:<6} {'closed' if closed else 'open  '} loop: {err:.2e} m")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    destination.add_arguments(parser, what="bench.json and bench.png")
    args = parser.parse_args(argv)
    results = destination.destination(args, "bench", protocol=PROTOCOL, given=args.results)
    machine = bench_core.machine_info()
    print(f"machine: {machine['cpu_model']} ({machine['logical_cpus']} logical CPUs)")
    t0 = time.perf_counter()
    print("core:")
    c = core(args.quick)
    print("environments:")
    e = environments(args.quick)
    print("MPC:")
    m = mpc(args.quick)
    print(f"  median {m['median_us']:.1f} µs, p99 {m['p99_us']:.1f} µs")
    print("physics_dt:")
    d = dt_study(args.quick)
    print("scenarios (vector env, 1024 envs, interleaved):")
    sc = scenarios(args.quick)
    print("the expert (core, 4096 envs, 1 thread):")
    ex = expert(args.quick)
    print("adapters (1 env):")
    ad = adapters(args.quick)
    instr = None
    if not args.quick and instructions.available():
        print("instructions per vehicle-step (callgrind, 64 envs; a few minutes):")
        instr = {k: instructions.count(64, expert=k == "follows_every_vehicle")
                 for k in ("not_asked", "follows_every_vehicle")}  # fmt: skip
        for k, v in instr.items():
            print(f"  expert {k.replace('_', ' ')}: {v['instructions_per_vehicle_step']:.0f}")

    def core_rate(impl: str, threads: int, n: int) -> float:
        return next(
            r["vehicle_steps_per_s"]
            for r in c["results"]
            if r["implementation"] == impl and r["threads"] == threads and r["num_envs"] == n
        )

    numpy = {n: core_rate("numpy", None, n) for n in bench_core.SIZES}  # type: ignore[arg-type]
    rows: list[tuple[str, str, str, float | None, float | None]] = []
    for threads in (1, 2):
        for n in bench_core.SIZES:
            v = core_rate("rust", threads, n)
            rows.append((f"core, {n} envs, {threads} thread(s)", f"{v:.3g} vehicle-steps/s",
                         "÷ NumPy", v / numpy[n], None))  # fmt: skip
    for n in bench_core.SIZES:
        v = core_rate("rust", 1, n)
        ref = core_rate("rust_reference", 1, n)
        rows.append((f"core, {n} envs, lanes vs scalar model", f"{v:.3g} vs {ref:.3g}",
                     "÷ scalar", v / ref, None))  # fmt: skip
    sub = e["substeps_per_step"]
    for n in (1, 64, 1024, 4096):
        v = e["vector"][n]
        rows.append((f"vector env, {n} envs", f"{v:.3g} env-steps/s, {v * sub:.3g} substeps/s",
                     "substeps ÷ VMAS", v * sub / e["vmas"][n], None))  # fmt: skip
    rows.append(("PettingZoo parallel API, 1 env", f"{e['pettingzoo']:.3g} env-steps/s",
                 "÷ mpe2", e["pettingzoo"] / e["mpe2"], None))  # fmt: skip
    ocean, gridded = sc["ocean"], sc["gridded"]
    rows.append(("vector env, ocean over paper, 1024 envs",
                 f"{ocean['best']['ocean']:.3g} vs {ocean['best']['paper']:.3g} env-steps/s",
                 "÷ paper", ocean["ratio_ocean_over_paper"], None))  # fmt: skip
    rows.append(("vector env, gridded jet over the jet",
                 f"{gridded['best_env_steps_per_s']['gridded']:.3g} vs "
                 f"{gridded['best_env_steps_per_s']['jet']:.3g} env-steps/s",
                 "÷ jet", gridded["ratio_gridded_over_jet"], None))  # fmt: skip
    rows.append(("core, 4096 envs, expert not asked",
                 f"{ex['vehicle_steps_per_s']['not_asked']:.3g} vs "
                 f"{ex['vehicle_steps_per_s']['follows_every_vehicle']:.3g}",
                 "÷ expert on", ex["ratio"], None))  # fmt: skip
    rows.append(("MPC step, paper scenario", f"median {m['median_us']:.1f} µs, "
                 f"p99 {m['p99_us']:.1f} µs", "", None, None))  # fmt: skip
    print(f"\nShoal speed ({machine['cpu_model']}, kernel {c['kernel']}, one run, "
          f"{time.perf_counter() - t0:.0f} s)")  # fmt: skip
    print(f"{'measurement':<42}{'value':<44}{'ratio':>22}")
    for name, value, rname, ratio, _ in rows:
        rtxt = f"{ratio:.2f}× {rname}" if ratio is not None else ""
        print(f"{name:<42}{value:<44}{rtxt:>22}")
    checks = {
        "core_4096_1t_over_numpy": core_rate("rust", 1, 4096) / numpy[4096],
        "core_4096_1t_vehicle_steps": core_rate("rust", 1, 4096),
        "substeps_over_vmas_4096": e["vector"][4096] * sub / e["vmas"][4096],
        "pettingzoo_over_mpe2": e["pettingzoo"] / e["mpe2"],
        "ocean_over_paper": ocean["ratio_ocean_over_paper"],
        "gridded_over_jet": gridded["ratio_gridded_over_jet"],
        "vector_1_python_share": ad["vector_python_share"],
        "mpc_median_us": m["median_us"],
        "mpc_p99_us": m["p99_us"],
    }
    print("\ntargets:")
    for key, value in checks.items():
        target = TARGETS[key]
        ok = value <= target if key in CEILINGS else value >= target
        print(f"  [{'met' if ok else 'NOT met'}] {key}: {value:.4g} (target "
              f"{'≤' if key in CEILINGS else '≥'} {target:.4g})")  # fmt: skip
    print(f"\ncross-check with the NumPy reference over 60 s: "
          f"{c['crosscheck']['max_abs_position_diff_m']:.2e} m")  # fmt: skip
    print("physics_dt vs max position error after the run (m), closed / open loop:")
    for dt in sorted({r["physics_dt"] for r in d}):
        cl = next(r for r in d if r["physics_dt"] == dt and r["closed_loop"])
        ol = next(r for r in d if r["physics_dt"] == dt and not r["closed_loop"])
        print(f"  {dt:<6} {cl['max_position_error_m']:.2e} / {ol['max_position_error_m']:.2e}")
    out = {
        "machine": machine,
        "quick": args.quick,
        "kernel": c["kernel"],
        "core": c,
        "environments": {k: v for k, v in e.items()},
        "mpc": m,
        "physics_dt": d,
        "scenarios": sc,
        "expert": ex,
        "adapters": ad,
        "instructions": instr,
        "checks": checks,
        "targets": TARGETS,
    }
    results.mkdir(parents=True, exist_ok=True)
    (results / "bench.json").write_text(json.dumps(out, indent=2, default=str) + "\n")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5))
    ns = list(bench_core.SIZES)
    for impl, label in (("rust", "Shoal lanes"), ("rust_reference", "Shoal scalar model")):
        a1.loglog(ns, [core_rate(impl, 1, n) for n in ns], "o-", label=f"{label}, 1 thread")
    a1.loglog(ns, [core_rate("rust", 2, n) for n in ns], "o-", label="Shoal lanes, 2 threads")
    a1.loglog(ns, [numpy[n] for n in ns], "o--", label="NumPy reference")
    a1.set_xlabel("envs (3 vehicles each)")
    a1.set_ylabel("vehicle-steps/s")
    a1.legend()
    a1.grid(alpha=0.3, which="both")
    counts = (1, 64, 1024, 4096)
    a2.loglog(counts, [e["vector"][n] * sub for n in counts], "o-", label="Shoal vector env")
    a2.loglog(counts, [e["vmas"][n] for n in counts], "o--", label="VMAS simple_spread")
    a2.set_xlabel("envs")
    a2.set_ylabel("physics substeps/s (all envs)")
    a2.legend()
    a2.grid(alpha=0.3, which="both")
    fig.suptitle(f"Shoal speed, {machine['cpu_model']}")
    fig.tight_layout()
    fig.savefig(results / "bench.png", dpi=110)
    plt.close(fig)
    print(f"saved {results / 'bench.json'} and bench.png")
    if destination.writes_committed(results):
        import docs_tables  # README's and docs/'s results blocks follow the file just written

        docs_tables.update()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
