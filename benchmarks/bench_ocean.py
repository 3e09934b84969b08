"""The ocean tier measured (not a timed test).

    python benchmarks/bench_ocean.py [--seeds 20] [--steps N] [--speed-steps 100]

1. The ocean preset's table over the seeds (`shoal.ocean.ocean_table`): every analytic
   controller flying the followers, and the adaptive SMC with exact information (the leader's
   true state, the true navigation) so the cost of information is visible; then the ablations
   that show what each part costs or buys: each of the two information sources alone, without
   the per-parameter model error, without the start offsets, the paper's layer steps, the
   leader's own position instead of the relative fix, no depth sensor, guidance on the crab
   angle instead of the measured current, the last packet instead of the leader filter, and
   the MPC with the oracle forecast of the future field. Targets: every seed converges; p95
   (over seeds × followers) of the max slot distance after 30 s ≤ 0.30 m; mean steady-state
   slot distance ≤ 0.10 m.
   The same for `ocean_v3` (the task ocean-v3: the current estimated, a slower modem), with the
   SMC on the oracle current beside it and each of its liberties given back in turn (and
   harder probes); its σ sign changes and fin reversals (< 10 % of control steps targeted).
2. The paper scenario's σ sign flips after convergence (< 10 % of control steps, the implicit
   SMC).
3. Speed: the vector env of `ocean` and `ocean_v3` against `paper`'s, 1024 envs, interleaved,
   best of 5 rounds each (target ≥ 0.75×); each round's ratio is saved too.
Prints, saves `ocean.json` and `ocean.png`: into `benchmarks/results/` with `--write-results`
(the committed protocol: 20 seeds, whole episodes, 100 speed steps), else into `--results DIR`
or `out/bench_ocean/` (`destination.py`).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import destination
import matplotlib.pyplot as plt
import numpy as np
import shoal
from shoal import ocean
from shoal.gym_env import FormationVectorEnv

#: The committed run's budget (``destination.Protocol``).
PROTOCOL = {"seeds": 20, "steps": None, "speed_steps": 100}
SPEED_ENVS = 1024
RUNS = list(shoal.ANALYTIC_KINDS)
TARGETS = {
    "max_after_p95": 0.30,
    "steady_mean": 0.10,
    "speed_ratio": 0.75,
    "flips": 0.10,
    "fin_reversals": 0.10,
}


#: An edit of a scenario: (section, key, the value it must hold, the new value; None removes
#: the key, so it takes its default).
Edit = tuple[str, str, Any, Any]


def _set(scenario: shoal.Scenario, *edits: Edit) -> shoal.Scenario:
    """``scenario`` with each edit made (``Scenario.derive``). A key that does not hold the
    value the edit expects stops the run: the preset changed under the benchmark."""
    tables: dict[str, dict[str, Any]] = {}
    for section, key, old, new in edits:
        top, *inner = section.split(".")
        table = tables.setdefault(top, scenario.section(top) or {})
        for name in inner:
            table = table.get(name, {})
        if table.get(key) != old:
            raise SystemExit(f"the preset {scenario.name!r} no longer holds {section}.{key} = "
                             f"{old!r} (it holds {table.get(key)!r})")  # fmt: skip
        if new is None:
            table.pop(key, None)
        else:
            table[key] = new
    return scenario.derive(tables, drop=list(tables))


def sign_flips(seeds: list[int]) -> dict[str, Any]:
    """σ sign changes per control step after 11 s in `paper`, both followers, x y z."""
    rates = []
    for seed in seeds:
        w = shoal.World("paper", 1)
        w.reset(seed=seed)
        zero = np.zeros((1, 3, w.action_dim))
        sig = []
        for _ in range(round(w.duration / w.control_dt)):
            w.step(zero)
            sig.append(w.control_info()["sigma"][0, 1:, :3].copy())
        rates.append(float(ocean.sign_changes(np.array(sig)[110:]).max()))
    return {"per_seed_max": rates, "max": max(rates), "mean": float(np.mean(rates))}


def speed(steps: int, rounds: int = 5) -> dict[str, Any]:
    envs = {
        k: FormationVectorEnv(num_envs=SPEED_ENVS, scenario=k)
        for k in ("paper", "ocean", "ocean_v3")
    }
    rates: dict[str, list[float]] = {k: [] for k in envs}
    for env in envs.values():
        env.reset(seed=0)
    for r in range(rounds):
        for name, env in envs.items():
            shape = env.single_action_space.shape
            assert shape is not None
            actions = np.zeros((env.num_envs, *shape), np.float32)
            env.step(actions)
            t0 = time.perf_counter()
            for _ in range(steps):
                env.step(actions)
            rates[name].append(steps * env.num_envs / (time.perf_counter() - t0))
            print(f"  round {r + 1}, {name:<8} {rates[name][-1]:.3e} env-steps/s")
    for env in envs.values():
        env.close()
    best = {k: max(v) for k, v in rates.items()}
    # Each round's ratio too: this machine's wall clock wanders by ±30 %, so one round says
    # little; the best of each is the figure (the least disturbed run of each).
    per_round = [o / p for o, p in zip(rates["ocean"], rates["paper"], strict=True)]
    per_round_v3 = [o / p for o, p in zip(rates["ocean_v3"], rates["paper"], strict=True)]
    return {
        "num_envs": SPEED_ENVS,
        "steps_per_round": steps,
        "env_steps_per_s": rates,
        "best": best,
        "ratio_ocean_over_paper": best["ocean"] / best["paper"],
        "ratio_per_round": per_round,
        "ratio_ocean_v3_over_paper": best["ocean_v3"] / best["paper"],
        "ratio_v3_per_round": per_round_v3,
    }


#: ocean_v3's liberties, each given back (the value `ocean` flies), and harder probes: what each
#: costs the adaptive SMC. (line in the resolved ocean_v3 TOML, its replacement)
V3_ABLATIONS: dict[str, list[Edit]] = {
    "the current known (oracle nowcast)": [
        ("navigation", "current", "water_track", None),
        ("navigation", "current_noise", 0.02, None),
        ("navigation", "current_bias", 0.01, None),
        ("navigation", "current_time_constant", 2.0, None),
    ],
    "water track without lag (τ = 0)": [("navigation", "current_time_constant", 2.0, 0.0)],
    "water track without bias": [("navigation", "current_bias", 0.01, 0.0)],
    "a packet a second, 10 % lost": [
        ("acoustic", "period", 2.0, 1.0),
        ("acoustic", "loss", 0.2, 0.1),
    ],
    "packets not quantised": [
        ("acoustic", "position_noise", 0.029, 0.0),
        ("acoustic", "velocity_noise", 0.006, 0.0),
    ],
    "high-end bearing (0.01 rad)": [("acoustic", "relative_bearing_noise", 0.0175, 0.01)],
    "fins' lag 0.1 s": [("actuation", "fin_time_constant", 0.2, 0.1)],
    "harder: low-cost bearing (2°)": [("acoustic", "relative_bearing_noise", 0.0175, 0.0349)],
    "harder: a packet every 4 s, 40 % lost": [
        ("acoustic", "period", 2.0, 4.0),
        ("acoustic", "loss", 0.2, 0.4),
    ],
    "harder: USBL fixes every 10 s": [("navigation", "fix_period", 2.0, 10.0)],
    "harder: disturbance 6 N": [("disturbance", "bound", [2.0] * 3, [6.0] * 3)],
}


def tier_v3(seeds: list[int], steps: int | None) -> dict[str, Any]:
    """ocean_v3: the four laws, the adaptive SMC with the oracle current and with exact
    information, and the cost of each liberty (V3_ABLATIONS)."""
    v3 = shoal.Scenario("ocean_v3")
    table = ocean.ocean_table(v3, RUNS, seeds, steps)
    ablations: dict[str, Any] = {}
    for name, edits in V3_ABLATIONS.items():
        world = shoal.World(_set(v3, *edits), len(seeds))
        ablations[name] = ocean.fly_table(world, seeds, steps)
    table["adaptive_smc (oracle current)"] = ablations["the current known (oracle nowcast)"]
    print(f"\nocean_v3:\n{ocean.format_table(table)}")
    print(f"\nocean_v3, each liberty given back, and harder:\n{ocean.format_table(ablations)}")
    return {"scenario": "ocean_v3", "table": table, "ablations": ablations}


def chatter_sources(seeds: list[int], steps: int | None) -> dict[str, Any]:
    """Where ocean_v3's σ sign changes and fin reversals come from: the adaptive SMC with each
    source of noise taken away in turn (and all of them)."""
    v3 = shoal.Scenario("ocean_v3")
    quiet = v3.derive(drop=["sensors"])
    variants = {
        "ocean_v3": v3,
        "no attitude and rate noise": quiet,
        "… and no DVL noise": _set(quiet, ("navigation", "dvl_noise", 0.01, 0.0)),
        "… and exact navigation (the current known)": ocean.oracle(quiet, link=False),
        "… and a perfect link (exact information)": ocean.oracle(quiet),
        # A law that corrects less of σ per step (it assumes a stronger response than the
        # nominal model's): less deadbeat on the noise, and the tracking it costs.
        "ocean_v3, the law's response margin 2": _set(
            v3, ("controller.smc", "response_margin", 1.0, 2.0)
        ),
        "ocean_v3, the law's response margin 4": _set(
            v3, ("controller.smc", "response_margin", 1.0, 4.0)
        ),
    }
    out = {}
    for name, variant in variants.items():
        out[name] = ocean.fly_table(shoal.World(variant, len(seeds)), seeds, steps)
        r = out[name]
        print(f"  {name:<44} σ sign changes {100 * r['sigma_flips_mean']:.0f} % (worst seed "
              f"{100 * r['sigma_flips']:.0f} %), fin reversals {100 * r['fin_reversals_mean']:.0f}"
              f" %, p95 {r['max_after_p95']:.3f} m")  # fmt: skip
    return out


def figure(out: dict[str, Any], path: Path) -> None:
    """Each follower's max slot distance after 30 s (seeds × followers), per run, in `ocean`
    (v1) and `ocean_v3`, with the p95 target."""
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), sharey=True)
    for ax, (title, rows) in zip(
        axes, [("ocean (v1)", out["table"]), ("ocean_v3", out["v3"]["table"])], strict=True
    ):
        names = list(rows)
        for i, name in enumerate(names):
            mx = [d for e in rows[name]["envs"] for d in e["max_after_per_follower"]]
            ax.scatter(np.full(len(mx), i) + np.linspace(-0.25, 0.25, len(mx)), mx, s=9)
            ax.plot([i - 0.3, i + 0.3], [rows[name]["max_after_p95"]] * 2, color="k", lw=1)
        ax.axhline(TARGETS["max_after_p95"], color="k", linestyle="--", label="target p95 0.30 m")
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels(
            [n.replace(" (", "\n(").replace(", ", ",\n") for n in names],
            fontsize=6.5,
            rotation=30,
            ha="right",
        )
        ax.set_yscale("log")
        ax.set_title(f"{title}: every follower (bars: p95 over seeds × followers)", fontsize=9)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("max slot distance after 30 s (m)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--speed-steps", type=int, default=100)
    destination.add_arguments(p, what="ocean.json and ocean.png")
    args = p.parse_args(argv)
    results = destination.destination(args, "bench_ocean", protocol=PROTOCOL,
                                      given=args.results)  # fmt: skip
    seeds = list(range(args.seeds))
    sea = shoal.Scenario("ocean")
    t0 = time.perf_counter()
    table = ocean.ocean_table(sea, RUNS, seeds, args.steps)
    print(ocean.format_table(table))
    randomize = sea.section("randomize") or {}
    ablations = {
        "exact leader (navigation on)": ocean.oracle(sea, navigation=False),
        "exact navigation (acoustic link on)": ocean.oracle(sea, link=False),
        "no parameter error": _set(
            sea, ("randomize", "parameter_error", randomize.get("parameter_error"), None)
        ),
        "no start offsets": _set(
            sea,
            ("randomize", "start_distance", [1.0, 2.0], [0.0, 0.0]),
            ("randomize", "start_heading", 0.5236, 0.0),
        ),
        "layers as steps (the paper's)": _set(sea, ("flow", "layer_transition", 2.0, None)),
        "the leader's own position (no relative fix)": _set(
            sea, ("acoustic", "relative", True, False)
        ),
        "no depth sensor": _set(sea, ("navigation", "depth_noise", 0.02, None)),
        "guidance on the crab angle (no current measured)": _set(
            sea, ("controller.guidance", "current", "measured", "crab")
        ),
        "the last packet (no leader filter)": _set(
            sea, ("acoustic", "tracking", "filter", "last_packet")
        ),
    }
    ablation_rows = {}
    for name, variant in ablations.items():
        rows = ocean.ocean_table(variant, ["adaptive_smc"], seeds, args.steps)
        print(f"\n{name}:\n{ocean.format_table(rows)}")
        ablation_rows[name] = rows
    oracle_mpc = _set(sea, ("controller.mpc", "forecast", "now", "path"))
    rows = ocean.ocean_table(oracle_mpc, ["adaptive_smc_mpc"], seeds, args.steps)
    rows.pop("adaptive_smc (perfect link, exact navigation)")
    print(f"\nthe MPC with the oracle forecast (path):\n{ocean.format_table(rows)}")
    ablation_rows["the MPC with the oracle forecast (path)"] = rows
    v3 = tier_v3(seeds, args.steps)
    print("\nocean_v3: where the chattering comes from")
    v3["chatter_sources"] = chatter_sources(seeds, args.steps)
    flips = sign_flips(list(range(5)))
    print(f"\npaper: σ sign flips after 11 s, max over axes and followers: {flips}")
    sp = speed(args.speed_steps)
    print(f"speed: ocean / paper = {sp['ratio_ocean_over_paper']:.2f}")
    smc = table["adaptive_smc"]
    smc3 = v3["table"]["adaptive_smc"]
    v3["met"] = {
        "all_converged": smc3["all_converged"],
        "max_after_p95": smc3["max_after_p95"] <= TARGETS["max_after_p95"],
        "steady_mean": smc3["steady_mean"] <= TARGETS["steady_mean"],
        "flips": smc3["sigma_flips"] < TARGETS["flips"],
        "fin_reversals": smc3["fin_reversals"] < TARGETS["fin_reversals"],
        "speed_ratio": sp["ratio_ocean_v3_over_paper"] >= TARGETS["speed_ratio"],
    }
    print("ocean_v3 targets met:", v3["met"])
    out = {
        "machine": {"platform": platform.platform(), "processor": platform.processor()},
        "seeds": seeds,
        "table": table,
        "ablations": ablation_rows,
        "v3": v3,
        "sign_flips_paper": flips,
        "speed": sp,
        "targets": TARGETS,
        "met": {
            "all_converged": smc["all_converged"],
            "max_after_p95": smc["max_after_p95"] <= TARGETS["max_after_p95"],
            "steady_mean": smc["steady_mean"] <= TARGETS["steady_mean"],
            "flips": flips["max"] < TARGETS["flips"],
            "speed_ratio": sp["ratio_ocean_over_paper"] >= TARGETS["speed_ratio"],
        },
        "wall_time_s": time.perf_counter() - t0,
    }
    print("targets met:", out["met"])
    results.mkdir(parents=True, exist_ok=True)
    (results / "ocean.json").write_text(json.dumps(out, indent=1) + "\n")
    figure(out, results / "ocean.png")
    print(f"saved {results / 'ocean.json'} and ocean.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
