"""Render every measured number in README.md and docs/*.md from benchmarks/results/*.json.

``python benchmarks/docs_tables.py`` rewrites the generated blocks in place;
``python benchmarks/docs_tables.py --check`` changes nothing and exits 1 naming every block whose
text differs from what the results files give (``tests/test_docs_numbers.py`` runs it).

A generated block sits between two HTML comments, which Markdown does not show:

    <!-- results: control-table -->
    …rendered text…
    <!-- /results -->

or inline, within one line of prose:
``… at <!-- results: lb-value pid formation_score -->0.980<!-- /results --> …``.
The first word after ``results:`` names a renderer in ``RENDERERS`` below; any further words
are its arguments. A block whose opening comment ends its line is rendered as whole lines
(a table, a paragraph); otherwise the text between the comments is replaced as it stands.
Every renderer is a function of the results files only, so a number in the docs is either
rendered here or is not a measurement (paper reference values and targets such as "≤ 0.05 m"
stay literal text).

Which script writes which file, and how the docs follow:

- ``benchmarks/bench.py`` → ``bench.json`` (the Speed section), ``bench_control.py`` →
  ``control.json`` (the control-quality table, docs/control.md), ``bench_ray.py`` → ``ray.json``
  (the Ray section, docs/ray.md), ``bench_render.py`` → ``render.json`` (docs/envs.md): each
  calls ``update()`` at its end, so running a benchmark rewrites the docs' blocks from what it
  just measured (and prints which blocks changed); review the diff before committing.
- ``shoal-agents leaderboard`` and ``train`` write ``leaderboard.json`` and each run's
  ``config.json``; copy them into ``benchmarks/results/agents/`` and run this script.

Numbers are formatted by a few rules (``sig``, ``pm``, ``metres``): three significant figures
for rates and ratios, a 95 % CI to two significant figures with its mean to the same decimal
place, control errors in metres to the millimetre.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
AXES = ("x", "y", "z")

# The start comment, its name and arguments, the body, the end comment.
BLOCK = re.compile(r"<!-- results: ([^>]*?) -->(.*?)<!-- /results -->", re.DOTALL)


class Results:
    """The results files of one directory, each read once: ``r["control"]`` is control.json,
    ``r["agents/leaderboard"]`` agents/leaderboard.json."""

    def __init__(self, directory: Path = RESULTS) -> None:
        self.directory = Path(directory)
        self._cache: dict[str, Any] = {}

    def __getitem__(self, name: str) -> Any:
        if name not in self._cache:
            path = self.directory / f"{name}.json"
            if not path.is_file():
                raise KeyError(f"no results file {path}")
            self._cache[name] = json.loads(path.read_text())
        return self._cache[name]


# ---------------------------------------------------------------- number formats


def sig(x: float, digits: int = 3) -> str:
    """``digits`` significant figures, never in exponent form (781, 33.6, 2.26, 0.0054)."""
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(x))))
    return f"{x:.{decimals}f}"


def pm(mean: float, ci: float) -> str:
    """``mean ± ci``, the CI to two significant figures and the mean to the same place."""
    if ci <= 0 or not math.isfinite(ci):
        return f"{sig(mean)} ± 0"
    decimals = max(0, 1 - math.floor(math.log10(ci)))
    return f"{mean:.{decimals}f} ± {ci:.{decimals}f}"


def metres(x: float) -> str:
    return f"{x:.3f}"


def rate(x: float) -> str:
    """A rate in k or M, three significant figures: 2.1 M, 134 k."""
    if x >= 1e6:
        return f"{sig(x / 1e6)} M"
    if x >= 1e3:
        return f"{sig(x / 1e3)} k"
    return sig(x)


def ratio(x: float) -> str:
    return f"{sig(x)}×"


def met(ok: bool) -> str:
    return "**met**" if ok else "**not met**"


def spaced(n: int) -> str:
    """An integer with thin-space thousands: 1 003 520."""
    return f"{n:,}".replace(",", " ")


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


# ---------------------------------------------------------------- control.json

PAPER_MAX = (0.05, 0.08, 0.06)  # the paper's Table 2, left follower, max |e| after 11 s (m)
PAPER_RMSE = (0.20, 0.05, 0.10)  # the paper's Table 2, position RMSE (m)


def _seed0(r: Results, kind: str, condition: str = "water") -> dict[str, Any]:
    return r["control"]["paper"][kind][condition]["seed_0"]


def _seeds(r: Results, kind: str, condition: str = "water") -> dict[str, Any]:
    return r["control"]["paper"][kind][condition]["seeds"]


def _triple(values: list[float]) -> str:
    return " / ".join(metres(v) for v in values) + " m"


def control_table(r: Results) -> str:
    c = r["control"]
    n = len(c["seeds"])
    ada, trad = _seed0(r, "adaptive_smc"), _seed0(r, "traditional_smc")
    pmax, prmse = ada["position_max"], ada["position_rmse"]
    seeds = _seeds(r, "adaptive_smc")["left_follower"]["position_error"]
    over = " / ".join(
        f"{metres(seeds[a]['max']['mean'])} ± {metres(seeds[a]['max']['ci95'])}" for a in AXES
    )
    chat = ada["chattering_index"], trad["chattering_index"]
    step = c["current_step"]
    smc, mpc = step["adaptive_smc"], step["adaptive_smc_mpc"]

    def pk(v: dict[str, Any]) -> str:
        return f"{metres(v['peak_distance']['mean'])} ± {metres(v['peak_distance']['ci95'])}"

    mp, ms = c["mpc_solve_us_paper"], c["mpc_solve_us_current_step"]
    robust = max(
        (c["variants"][v]["left_follower"]["position_error"][a]["max"] for v in c["variants"]
         if v.startswith("model_error") for a in AXES),
        key=lambda s: s["mean"],
    )  # fmt: skip
    torpedo = c["paper_torpedo"]["max_slot_distance_after_m"]
    solve_ok = mp["median"] <= 25 and mp["p99"] <= 200 and ms["median"] <= 25 and ms["p99"] <= 200
    rows = [
        ["paper, seed 0, left follower: max \\|e\\| after 11 s ≤ the paper's 0.05 / 0.08 / 0.06 m",
         _triple(pmax) + ("" if all(v <= p for v, p in zip(pmax, PAPER_MAX, strict=True))
                          else " (not met)")],
        ["position RMSE from t = 0 ≤ 1.5× the paper's 0.20 / 0.05 / 0.10 m",
         _triple(prmse) + ("" if all(v <= 1.5 * p for v, p in zip(prmse, PAPER_RMSE, strict=True))
                           else " (not met)")],
        ["adaptive beats traditional SMC on RMSE, ≥ 5× less chattering",
         f"RMSE {_triple(trad['position_rmse'])} for the traditional SMC; chattering "
         f"{chat[0]:.0f} vs {chat[1]:.0f} N/s ({ratio(chat[1] / chat[0])})"
         + ("" if all(a < t for a, t in zip(prmse, trad["position_rmse"], strict=True))
            and chat[1] >= 5 * chat[0] else " (not met)")],
        [f"over {n} seeds (mean ± 95 % CI), max \\|e\\| after 11 s", over + " m"],
        [f"`current_step` (the current switches abruptly), {n} seeds, 20 s after the change: the "
         "MPC ≥ 1.5× better than the SMC on peak error and chattering",
         f"peak slot distance {pk(mpc)} vs {pk(smc)} m "
         f"({ratio(step['ratio_peak_distance']['mean'])}), chattering "
         f"{sig(mpc['chattering']['mean'], 2)} vs "
         f"{smc['chattering']['mean']:.0f} N/s ({ratio(step['ratio_chattering']['mean'])})"],
        ["the forecast is what anticipates the change",
         f"MPC peak {metres(mpc['peak_distance']['mean'])} m with the flow forecast, "
         f"{metres(step['mpc_nowcast']['peak_distance']['mean'])} m with the current now only, "
         f"{metres(step['mpc_no_flow_knowledge']['peak_distance']['mean'])} m without flow "
         "knowledge"],
        ["MPC solve time (median ≤ 25 µs, p99 ≤ 200 µs)",
         f"{mp['median']:.0f} µs, {mp['p99']:.0f} µs (paper); {ms['median']:.0f} µs, "
         f"{ms['p99']:.0f} µs (`current_step`)" + ("" if solve_ok else " (**not met**)")],
        [f"robustness to ±30 % model error ({n} seeds)",
         f"max \\|e\\| after 11 s ≤ {metres(robust['mean'])} ± {metres(robust['ci95'])} m"],
        ["stretch: the torpedo (`paper_torpedo`) converges to ≤ 0.25 m after convergence",
         (f"{metres(torpedo)} m" if torpedo <= 0.25 else f"**not met**: {sig(torpedo, 2)} m "
          "(not the 1 m raster: without it seed 0 misses by as much; the current alone and the "
          "±20 N disturbance alone are each more than a vehicle without sway authority "
          "answers; the real LAUV is the ocean tier's, docs/ocean.md)")],
    ]  # fmt: skip
    intro = (
        f"Measured with `python benchmarks/bench_control.py` ({n} seeds; "
        "`benchmarks/results/control.json`); the paper scenario flies the three-thruster model:"
    )
    return intro + "\n\n" + table(["target", "measured"], rows)


def still_water(r: Results) -> str:
    """The adaptive SMC's x RMSE in still water (seed 0) and over the seeds in the flow."""
    still = _seed0(r, "adaptive_smc", "still_water")["position_rmse"][0]
    water = _seeds(r, "adaptive_smc")["left_follower"]["position_error"]["x"]["rmse"]
    return (
        f"{metres(still)} m in still water and {metres(water['mean'])} ± "
        f"{metres(water['ci95'])} m over the seeds in the flow"
    )


def mpc_measured(r: Results) -> str:
    c = r["control"]
    step = c["current_step"]
    n = len(c["seeds"])
    mp = c["mpc_solve_us_paper"]

    def peak(name: str) -> str:
        v = step[name]["peak_distance"]
        return f"{metres(v['mean'])} ± {metres(v['ci95'])} m"

    res = step["mpc_smc_residual"]
    return (
        f"Measured on this project's 2-core machine (`python benchmarks/bench_control.py`, {n} "
        f"seeds): median {mp['median']:.0f} µs, p99 {mp['p99']:.0f} µs in the paper scenario; in "
        "`current_step` the MPC holds the followers' peak slot distance in the 20 s after the "
        f"current switches to {peak('adaptive_smc_mpc')} against the SMC's {peak('adaptive_smc')}, "
        f"with {sig(step['adaptive_smc_mpc']['chattering']['mean'], 2)} N/s of chattering against "
        f"{step['adaptive_smc']['chattering']['mean']:.0f} N/s. Without the forecast the MPC's "
        f"peak is {metres(step['mpc_nowcast']['peak_distance']['mean'])} m (nowcast) or "
        f"{metres(step['mpc_no_flow_knowledge']['peak_distance']['mean'])} m (no flow "
        "knowledge); with the SMC's switching estimate instead of the observer, "
        f"{metres(res['peak_distance']['mean'])} m and {res['chattering']['mean']:.0f} N/s."
    )


# ---------------------------------------------------------------- agents/

LEADERBOARD_LABELS = {  # leaderboard.json's policy → the README's label
    "residual1m/model.zip": "residual PPO, 1 M steps",
    "adaptive_smc": "adaptive SMC",
    "bc.pt": "BC (10 SMC episodes)",
    "adaptive_smc_mpc": "adaptive SMC + MPC",
    "ppo1m/model.zip": "PPO, 1 M steps",
    "traditional_smc": "traditional SMC",
    "pid": "PID",
    "dagger.pt": "BC + 4 DAgger rounds",
    "zero": "zero",
    "random": "random",
}


def _lb_row(r: Results, policy: str) -> dict[str, Any]:
    for row in r["agents/leaderboard"]["rows"]:
        if policy in (row["policy"], LEADERBOARD_LABELS.get(row["policy"])):
            return row
    raise KeyError(f"no leaderboard row for {policy!r}")


def _ci(side: dict[str, Any], key: str) -> str:
    mean, ci = side.get(key), side.get(f"{key}_ci95")
    if mean is None:
        return "∞ (a collision)" if side.get("collisions") else "∞ (ended early)"
    return pm(mean, ci) if ci is not None else sig(mean)


def leaderboard_table(r: Results) -> str:
    lb = r["agents/leaderboard"]
    rows = []
    best = min(row["scenario"]["position_rmse_ss"] for row in lb["rows"]
               if row["scenario"]["position_rmse_ss"] is not None)  # fmt: skip
    for row in lb["rows"]:
        s, u = row["scenario"], row["unseen"]
        rmse = _ci(s, "position_rmse_ss")
        # Bold every row whose CI reaches the best mean (the best and those it cannot separate).
        if s["position_rmse_ss"] is not None and (
            s["position_rmse_ss"] - s["position_rmse_ss_ci95"] <= best
        ):
            rmse = f"**{rmse}**"
        rows.append([
            LEADERBOARD_LABELS.get(row["policy"], row["policy"]), rmse,
            _ci(s, "max_error_after"), f"{s['formation_score']:.3f}",
            f"{s['formation_score_tight']:.3f}", _ci(u, "position_rmse_ss"),
            f"{s['chattering_index']:.0f}",
        ])  # fmt: skip
    first, n = lb["seed"], lb["episodes"]
    caption = (
        f"{n} episodes per policy and flow set, held-out world seeds {first}–{first + n - 1}; "
        f"mean ± 95 % CI over the {n} seeds:"
    )
    header = ["policy", "steady-state RMSE (m)", "max error after convergence (m)",
              "score, ℓ = 1 m", "score, ℓ = 0.25 m", "unseen: RMSE (m)",
              "chattering (N/s)"]  # fmt: skip
    return caption + "\n\n" + table(header, rows)


def lb_ratio(r: Results, a: str, b: str, key: str = "position_rmse_ss") -> str:
    """How many times policy a's ``key`` is policy b's (in the scenario's flow): ``25``."""
    va, vb = _lb_row(r, a)["scenario"][key], _lb_row(r, b)["scenario"][key]
    return sig(va / vb, 2)


def lb_value(r: Results, policy: str, key: str) -> str:
    """One leaderboard number: a score to 3 decimals, a length in m or mm."""
    v = _lb_row(r, policy)["scenario"][key]
    if key.startswith("formation_score"):
        return f"{v:.3f}"
    return f"{sig(1e3 * v, 2)} mm" if v < 0.01 else f"{sig(v, 2)} m"


def lb_score_range(r: Results) -> str:
    """The range of the ℓ = 1 m score over the controllers that keep their slot (RMSE < 0.25 m)."""
    scores = [row["scenario"]["formation_score"] for row in r["agents/leaderboard"]["rows"]
              if row["scenario"]["position_rmse_ss"] is not None
              and row["scenario"]["position_rmse_ss"] < 0.25]  # fmt: skip
    return f"{min(scores):.2f}–{max(scores):.3f}"


def ppo_runs(r: Results) -> str:
    runs = [r["agents/ppo_1m_config"], r["agents/ppo_residual_1m_config"]]
    steps = {run["timesteps"] for run in runs}
    if len(steps) != 1:
        raise ValueError("the PPO runs trained different step counts")
    (total,) = steps
    per_rollout = runs[0]["sub_envs"] * runs[0]["hyperparameters"]["n_steps"]
    times = " and ".join(f"{run['training_wall_time_s']:.0f} s" for run in runs)
    return (
        f"Each PPO run trains {spaced(total)} steps ({total // per_rollout} rollouts of "
        f"{spaced(per_rollout)}) in {times} on this machine"
    )


# ---------------------------------------------------------------- ray.json


def ray_table(r: Results) -> str:
    ray = r["ray"]
    d, t, c = ray["dataset"], ray["throughput"], ray["curve"]

    def eps(key: str) -> str:
        return f"{d[key]['episodes_per_s']:.1f}"

    reached = c.get("reached")
    curve = (
        f"at **{sig(reached['env_steps'] / 1e6, 2)} M env steps**, "
        f"{spaced(round(reached['wall_time_s']))} s ({reached['formation_score']:.5f})"
        if reached else "**not reached**"
    )  # fmt: skip
    rows = [
        [f"expert dataset, `--backend ray`, 1 / 2 workers ({d['episodes']} episodes, local Ray of "
         f"{ray['machine']['cpus']} CPUs)",
         f"{eps('ray_1_workers')} / {eps('ray_2_workers')} episodes/s: "
         f"**{d['ray_scaling_2_over_1']:.2f}×** (target ≥ 1.7×)"],
        ["the same, the local process-pool backend, 1 / 2 workers",
         f"{eps('local_1_workers')} / {eps('local_2_workers')} episodes/s"],
        ["PPO training, env steps/s end to end: SB3 on Shoal's VecEnv",
         spaced(round(t["sb3_ppo"]["env_steps_per_s"]))],
        ["RLlib, 2 env runners × 8 envs, native `MultiAgentEnv` (sampling alone)",
         f"{spaced(round(t['rllib_ppo_native']['env_steps_per_s']))} "
         f"({spaced(round(t['rllib_ppo_native']['sampling_env_steps_per_s']))})"],
        ["RLlib, the same over `ParallelPettingZooEnv` (sampling alone)",
         f"{spaced(round(t['rllib_ppo_pettingzoo']['env_steps_per_s']))} "
         f"({spaced(round(t['rllib_ppo_pettingzoo']['sampling_env_steps_per_s']))})"],
        ["RLlib PPO learning curve, absolute actions: formation score ≥ the adaptive SMC's "
         f"({c['smc_formation_score']:.5f})", curve],
    ]  # fmt: skip
    intro = (
        f"Measured on this machine ({ray['machine']['cpu']}, {ray['machine']['cpus']} cores; "
        "`python benchmarks/bench_ray.py`, `benchmarks/results/ray.json` and `ray.png`):"
    )
    return intro + "\n\n" + table(["measurement", "value"], rows)


def ray_prose(r: Results) -> str:
    ray = r["ray"]
    d, t, c = ray["dataset"], ray["throughput"], ray["curve"]
    one = d["ray_1_workers"]["episodes_per_s"] / d["local_1_workers"]["episodes_per_s"]
    two = d["ray_2_workers"]["episodes_per_s"] / d["local_2_workers"]["episodes_per_s"]
    reached = c.get("reached") or c["best"]
    return (
        f"On one {ray['machine']['cpus']}-core machine RLlib trains at "
        f"{t['rllib_native_over_sb3']:.2f}× SB3's speed (the native route "
        f"{t['rllib_native_over_pettingzoo']:.2f}× the PettingZoo one): its per-step connector "
        "pipeline and the module's inference cost more than Shoal's step; Ray pays off when the "
        "env runners spread over more machines than one. Its single-worker dataset rate is "
        f"{one:.2f}× the local pool's (a task's round trip and the driver's writing), its "
        f"two-worker rate {two:.2f}×. The learning curve's best evaluation, at "
        f"{sig(reached['env_steps'] / 1e6, 2)} M env steps "
        f"({sig(reached['agent_steps'] / 1e6, 2)} M agent steps), scores "
        f"{reached['formation_score']:.5f} against the SMC's "
        f"{c['smc_formation_score']:.5f}, but in metres the policy is not there: steady-state RMSE "
        f"{sig(1e3 * reached['position_rmse_ss'], 2)} mm against the SMC's "
        f"{sig(1e3 * c['smc_position_rmse_ss'], 2)} mm — the ℓ = 1 m score hardly sees the "
        "difference (see the leaderboard above)."
    )


def ray_route_ratio(r: Results) -> str:
    """The native route's speed over the PettingZoo route's, end to end and in sampling."""
    t = r["ray"]["throughput"]
    e2e = t["rllib_native_over_pettingzoo"]
    samp = (t["rllib_ppo_native"]["sampling_env_steps_per_s"]
            / t["rllib_ppo_pettingzoo"]["sampling_env_steps_per_s"])  # fmt: skip
    if f"{e2e:.2f}" == f"{samp:.2f}":
        return f"{e2e:.2f}× faster end to end and in sampling"
    return f"{e2e:.2f}× faster end to end, {samp:.2f}× in sampling"


def ray_runner_step(r: Results) -> str:
    """One env runner's time per env step, from the native route's sampling rate."""
    native = r["ray"]["throughput"]["rllib_ppo_native"]
    runners = int(native["config"].split("env runners")[0].split(":")[-1].strip())
    per_runner = native["sampling_env_steps_per_s"] / runners
    return f"~{sig(1e3 / per_runner, 2)} ms, about {sig(per_runner, 2)} env-steps/s per runner"


# ---------------------------------------------------------------- bench.json


def _core(r: Results, impl: str, threads: int | None, n: int) -> float:
    for row in r["bench"]["core"]["results"]:
        if row["implementation"] == impl and row["threads"] == threads and row["num_envs"] == n:
            return float(row["vehicle_steps_per_s"])
    raise KeyError(f"bench.json has no {impl} row for {threads} threads, {n} envs")


def speed_table(r: Results) -> str:
    b = r["bench"]
    m = b["machine"]
    env = b["environments"]
    sub = env["substeps_per_step"]
    sizes = (1, 64, 4096)
    numpy = {n: _core(r, "numpy", None, n) for n in sizes}
    rows = []
    for threads, ns in ((1, sizes), (2, (4096,))):
        for n in ns:
            v = _core(r, "rust", threads, n)
            vs = "the NumPy reference" if not rows else "NumPy"
            unit = " vehicle-steps/s" if not rows else ""
            label = (
                f"core, {n} env{'s' if n > 1 else ''}, {threads} thread{'s' if threads > 1 else ''}"
            )
            rows.append([label, f"{rate(v)}{unit}", f"{ratio(v / numpy[n])} {vs}"])
    lanes = [_core(r, "rust", 1, n) for n in sizes]
    scalar = [_core(r, "rust_reference", 1, n) for n in sizes]
    rows.append([
        "lane kernel ÷ the scalar model (`kernel=\"reference\"`), 1 / 64 / 4096 envs",
        " / ".join(rate(v)[:-2] for v in lanes) + " M vs "
        + " / ".join(rate(v)[:-2] for v in scalar) + " M",
        " / ".join(ratio(a / s) for a, s in zip(lanes, scalar, strict=True)),
    ])  # fmt: skip
    vec_sizes = [k for k in ("1", "64", "1024", "4096") if k in env["vector"]]
    rows.append([
        "native vector env, " + " / ".join(vec_sizes) + " envs (`shoal/Formation-v1`)",
        " / ".join(rate(env["vector"][k]) for k in vec_sizes)
        + f" env-steps/s ({sub} substeps each)",
        "physics substeps ÷ VMAS `simple_spread`: "
        + " / ".join(ratio(env["vector"][k] * sub / env["vmas"][k]) for k in vec_sizes),
    ])  # fmt: skip
    rows.append(["PettingZoo parallel API, 1 env, actions drawn up front",
                 f"{rate(env['pettingzoo'])} env-steps/s",
                 f"{ratio(env['pettingzoo'] / env['mpe2'])} mpe2 `simple_spread`"])  # fmt: skip
    sc, ex, ad = b["scenarios"], b["expert"], b["adapters"]
    oc, gr = sc["ocean"], sc["gridded"]
    rows.append([f"native vector env, `ocean` / `ocean_v3` over `paper`, {oc['num_envs']} envs",
                 f"{rate(oc['best']['ocean'])} / {rate(oc['best']['ocean_v3'])} vs "
                 f"{rate(oc['best']['paper'])} env-steps/s",
                 f"{ratio(oc['ratio_ocean_over_paper'])} / "
                 f"{ratio(oc['ratio_ocean_v3_over_paper'])}"])  # fmt: skip
    rows.append([f"native vector env, the jet on a 1 m / 1 s grid over the jet, "
                 f"{gr['num_envs']} envs",
                 f"{rate(gr['best_env_steps_per_s']['gridded'])} vs "
                 f"{rate(gr['best_env_steps_per_s']['jet'])} env-steps/s",
                 ratio(gr["ratio_gridded_over_jet"])])  # fmt: skip
    vs = ex["vehicle_steps_per_s"]
    rows.append(["core, 4096 envs, 1 thread: the expert not asked for over following every "
                 "vehicle", f"{rate(vs['not_asked'])} vs {rate(vs['follows_every_vehicle'])}",
                 ratio(ex["ratio"])])  # fmt: skip
    us = ad["step_us"]
    rows.append(["1 env: vector env step / PettingZoo step (the core's `task_step` in it)",
                 f"{us['vector']:.0f} µs ({us['vector_core']:.0f}) / {us['pettingzoo']:.0f} µs "
                 f"({us['pettingzoo_core']:.0f})",
                 f"Python {100 * ad['vector_python_share']:.0f} % / "
                 f"{100 * ad['pettingzoo_python_share']:.0f} %"])  # fmt: skip
    if b.get("instructions"):
        ins = b["instructions"]
        rows.append(["instructions per vehicle-step (callgrind, 64 envs): expert not asked for / "
                     "following every vehicle",
                     f"{ins['not_asked']['instructions_per_vehicle_step']:,.0f} / "
                     f"{ins['follows_every_vehicle']['instructions_per_vehicle_step']:,.0f}",
                     ""])  # fmt: skip
    rows.append(["MPC shell, paper scenario",
                 f"median {b['mpc']['median_us']:.0f} µs, p99 {b['mpc']['p99_us']:.0f} µs per "
                 "control step", ""])  # fmt: skip
    cpu = m["cpu_model"].replace("(R)", "").replace(" Processor", "")
    intro = (
        f"On this machine ({cpu}, {m['logical_cpus']} cores, kernel `{b['kernel']}`"
        f"{', quick run' if b.get('quick') else ''}), one run:"
    )
    return intro + "\n\n" + table(["measurement", "value", "ratio"], rows)


def crosscheck(r: Results) -> str:
    cc = r["bench"]["core"]["crosscheck"]
    return f"{cc['max_abs_position_diff_m']:.0e} m over {cc['simulated_seconds']:.0f} s"


SPEED_TARGETS = (  # bench.json's checks key → what the README calls it
    ("core_4096_1t_over_numpy", "≥ {t:g}× NumPy at 4096 envs", ratio),
    ("core_4096_1t_vehicle_steps", "≥ {T} vehicle-steps/s at 4096 envs on one core", rate),
    ("substeps_over_vmas_4096", "≥ {t:g}× VMAS per physics substep at 4096 envs", ratio),
    ("pettingzoo_over_mpe2", "PettingZoo ≥ {t:g}× mpe2", ratio),
    ("ocean_over_paper", "`ocean` ≥ {t:g}× `paper`", ratio),
    ("gridded_over_jet", "the gridded jet ≥ {t:g}× the jet", ratio),
    (
        "vector_1_python_share",
        "Python ≤ {P} of the 1-env vector step",
        lambda v: f"{100 * v:.0f} %",
    ),
    ("mpc_median_us", "MPC median ≤ {t:g} µs", lambda v: f"{v:.0f} µs"),
    ("mpc_p99_us", "MPC p99 ≤ {t:g} µs", lambda v: f"{v:.0f} µs"),
)
#: Targets that are ceilings (the others are floors).
SPEED_CEILINGS = ("mpc_median_us", "mpc_p99_us", "vector_1_python_share")


def speed_targets(r: Results) -> str:
    b = r["bench"]
    parts = []
    for key, text, fmt in SPEED_TARGETS:
        target, value = b["targets"][key], b["checks"][key]
        ok = value <= target if key in SPEED_CEILINGS else value >= target
        label = text.format(t=target, T=rate(target), P=f"{100 * target:.0f} %")
        parts.append(f"{label} {met(ok)} ({fmt(value)})")
    return "Targets of the speed work and what they measured: " + "; ".join(parts) + "."


def physics_dt_table(r: Results) -> str:
    d = r["bench"]["physics_dt"]
    dts = sorted({row["physics_dt"] for row in d})

    def err(dt: float, closed: bool) -> str:
        v = next(x for x in d if x["physics_dt"] == dt and x["closed_loop"] is closed)
        return f"{v['max_position_error_m']:.1e} m".replace("e-0", "e-")

    header = ["physics_dt (s)"] + [f"{dt:g}" + (" (default)" if dt == 0.01 else "") for dt in dts]
    rows = [["open loop (constant thrusts)"] + [err(dt, False) for dt in dts],
            ["closed loop (adaptive SMC)"] + [err(dt, True) for dt in dts]]  # fmt: skip
    return table(header, rows)


def step_seconds(r: Results, work: str) -> str:
    """How long a step of ``work`` vehicle physics steps takes at bench.json's one-thread
    4096-env rate."""
    seconds = float(work) / _core(r, "rust", 1, 4096)
    return f"about {sig(seconds, 2)} s on one core at `bench.py`'s 4096-env rate"


# ---------------------------------------------------------------- render.json


def render_ms(r: Results) -> str:
    x = r["render"]
    return f"{x['median_ms']:.1f} ms a frame (median)"


# ---------------------------------------------------------------- gridded.json


def gridded_table(r: Results) -> str:
    """The gridded-flow benchmark: velocity and trajectory error against the analytic jet per grid
    spacing, the closed loop's own spread, and the vector env's speed on the grid."""
    g = r["gridded"]
    acc, spd = g["accuracy"], g["speed"]
    by = {(row["variant"], row["spacing_m"]): row for row in acc["rows"]}
    spacings = sorted({row["spacing_m"] for row in acc["rows"] if row["variant"] == "continuous"})

    def cells(variant: str, h: float) -> list[str]:
        row = by.get((variant, h))
        if row is None:
            return ["", ""]
        v = row["velocity_error_m_s"]
        return [
            f"{sig(v['rms'], 2)} ({sig(v['rms_away_from_layer_jumps'], 2)})",
            sig(row["end_position_difference_m"], 2),
        ]

    rows = [[f"{h:g} m / {h:g} s", *cells("continuous", h), *cells("raster", h)]
            for h in spacings]  # fmt: skip
    if ("raster, cell centres", 1.0) in by:
        rows.append(["1 m / 1 s, nodes at the raster's cell centres", "", "",
                     *cells("raster, cell centres", 1.0)])  # fmt: skip
    seeds = g["seeds"]
    flown = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}–{seeds[-1]}"
    intro = (
        "The paper's jet sampled on grids (depth levels as far apart as the horizontal nodes) and "
        'flown as `kind = "gridded"` beside the analytic field with the built-in controllers, '
        f"{flown} (`python benchmarks/bench_gridded.py`, `benchmarks/results/gridded.json` and "
        "`gridded.png`). Velocity: the RMS of \\|v_gridded − v_analytic\\| at random points of "
        "the workspace and the episode, in brackets outside the two depth cells that hold a "
        "layer jump; position: the largest \\|p_gridded − p_analytic\\| over the vehicles and "
        "seeds at the end of the episode:"
    )
    header = ["grid spacing", "continuous jet: velocity RMS error (m/s)",
              "continuous: position difference (m)", "paper raster: velocity RMS error (m/s)",
              "raster: position difference (m)"]  # fmt: skip
    spread = acc["closed_loop_sensitivity"]

    def span(values: list[float]) -> str:
        lo, hi = metres(min(values)), metres(max(values))
        return lo if lo == hi else f"{lo}–{hi}"

    slots = [row["max_slot_distance_after_m"] for row in acc["rows"]]
    analytic = [v["max_slot_distance_after_m"] for v in acc["analytic"].values()]
    closed = (
        "For scale, raising the continuous jet's peak speed by a factor 1 + "
        f"{spread['relative_peak_speed_change']:g} moves the vehicles by up to "
        f"{sig(spread['max_position_difference_m'], 2)} m in the closed loop "
        f"({sig(spread['end_position_difference_m'], 2)} m at the end). The followers' largest "
        f"slot distance after convergence is {span(analytic)} m in the analytic flows and "
        f"{span(slots)} m in the gridded ones."
    )
    best = spd["best_env_steps_per_s"]
    m = g["machine"]
    cpu = m["cpu_model"].replace("(R)", "").replace(" Processor", "")
    speed = (
        f"Speed, the native vector env with {spd['num_envs']} envs ({cpu}, "
        f"{m['logical_cpus']} cores{', quick run' if g.get('quick') else ''}): "
        f"{rate(best['jet'])} env-steps/s on the analytic jet, {rate(best['gridded'])} on its "
        f"1 m / 1 s grid: {ratio(spd['ratio_gridded_over_jet'])} (target ≥ "
        f"{spd['target_ratio']:g}×{'' if spd['met'] else ', **not met**'}); "
        f"{ratio(spd['ratio_gridded_4m_over_jet'])} on the 4 m / 4 s grid; on one thread in CPU "
        f"time, {ratio(spd['one_thread_cpu_time']['ratio_gridded_over_jet'])} on the 1 m grid."
    )
    return "\n\n".join([intro, table(header, rows), closed, speed])


# ---------------------------------------------------------------- ocean.json


_OCEAN_HEADER = ["run", "every seed converges", "max slot distance after 30 s: mean / p95 (seeds × "
                 "followers) / p95 (each seed's worst) / worst (m)", "steady-state slot distance: "
                 "mean / RMS (m)", "thrust variation (N/s)", "fin rate (rad/s)", "σ sign changes",
                 "fin reversals", "propulsive energy (J)", "packets received"]  # fmt: skip


def _ocean_row(name: str, x: dict[str, Any]) -> list[str]:
    return [
        name,
        "yes" if x["all_converged"] else "no",
        f"{metres(x['max_after_mean'])} / {metres(x['max_after_p95'])} / "
        f"{metres(x['max_after_p95_worst'])} / {metres(x['max_after_worst'])} "
        f"(seed {x['worst_seed']})",
        f"{metres(x['steady_mean'])} / {metres(x['steady_rms'])}",
        f"{x['thrust_chattering_n_per_s']:.1f}",
        f"{x['fin_rate_rad_per_s']:.2f}",
        f"{100 * x['sigma_flips']:.0f} %",
        f"{100 * x['fin_reversals']:.0f} %",
        f"{x['energy_j_mean']:.0f}",
        f"{100 * x['packets_received_fraction']:.0f} %" if x["packets_received_fraction"] else "—",
    ]


def _verdict(ok: bool) -> str:
    return "met" if ok else "**not met**"


def ocean_table(r: Results) -> str:
    """The ocean preset's table: every analytic controller, the adaptive SMC with exact
    information, the ablations, the targets, the σ sign flips in `paper`, the speed ratio."""
    o = r["ocean"]
    seeds = o["seeds"]
    rows = [_ocean_row(k, v) for k, v in o["table"].items()]
    for name, variant in o["ablations"].items():
        # Each ablation's own controller rows (its exact-information row repeats the table's).
        for kind, x in variant.items():
            if "(" not in kind:
                rows.append(_ocean_row(f"{kind}, {name}", x))
    met = o["met"]
    t = o["targets"]
    sp = o["speed"]
    flips = o["sign_flips_paper"]
    smc = o["table"]["adaptive_smc"]
    lines = [
        f"{len(seeds)} seeds ({seeds[0]}–{seeds[-1]}), every follower, distances to the true "
        "slots (`python benchmarks/bench_ocean.py`, `benchmarks/results/ocean.json` and "
        "`ocean.png`; `shoal run ocean` prints the first five rows). σ sign changes: the worst "
        "slot's fraction of control steps after 30 s in which the law's σ changes sign (the "
        "worst seed); fin reversals: the same for the direction of a fin's motion:",
        table(_OCEAN_HEADER, rows),
        "Targets (the adaptive SMC): every seed converges — "
        f"{_verdict(met['all_converged'])}; p95 over seeds × followers of the max slot distance "
        f"after 30 s ≤ {t['max_after_p95']:g} m — {_verdict(met['max_after_p95'])} "
        f"({metres(smc['max_after_p95'])}); mean steady-state slot distance ≤ "
        f"{t['steady_mean']:g} m — {_verdict(met['steady_mean'])} "
        f"({metres(smc['steady_mean'])}; its RMS {metres(smc['steady_rms'])}); `ocean` steps at "
        f"≥ {t['speed_ratio']:g}× `paper`'s "
        f"env-steps/s (vector env, {sp['num_envs']} envs) — {_verdict(met['speed_ratio'])} "
        f"({ratio(sp['ratio_ocean_over_paper'])}: {rate(sp['best']['ocean'])} vs "
        f"{rate(sp['best']['paper'])}, best of {len(sp['ratio_per_round'])} rounds each; the "
        f"rounds' own ratios {min(sp['ratio_per_round']):.2f}–{max(sp['ratio_per_round']):.2f})"
        f"; in `paper` σ flips sign in < {100 * t['flips']:g} % of "
        f"the control steps after 11 s — {_verdict(met['flips'])} (at most "
        f"{100 * flips['max']:.1f} %, seeds 0–4).",
    ]
    return "\n\n".join(lines)


def ocean_v3_table(r: Results) -> str:
    """`ocean_v3` (the task ocean-v3): the four laws, the SMC on the oracle current and with
    exact information, each liberty given back and harder probes; its targets."""
    o = r["ocean"]
    v3 = o["v3"]
    t = o["targets"]
    sp = o["speed"]
    smc = v3["table"]["adaptive_smc"]
    met = v3["met"]
    rows = [_ocean_row(k, x) for k, x in v3["table"].items()]
    rows += [_ocean_row(f"adaptive_smc, {k}", x) for k, x in v3["ablations"].items()
             if k != "the current known (oracle nowcast)"]  # fmt: skip
    lines = [
        f"{len(o['seeds'])} seeds, the columns as in the table above:",
        table(_OCEAN_HEADER, rows),
        "Targets (the adaptive SMC on the estimated current): every seed converges — "
        f"{_verdict(met['all_converged'])}; p95 ≤ {t['max_after_p95']:g} m — "
        f"{_verdict(met['max_after_p95'])} ({metres(smc['max_after_p95'])}); mean ≤ "
        f"{t['steady_mean']:g} m — {_verdict(met['steady_mean'])} "
        f"({metres(smc['steady_mean'])}); σ sign changes < {100 * t['flips']:g} % — "
        f"{_verdict(met['flips'])} ({100 * smc['sigma_flips']:.0f} %); fin reversals < "
        f"{100 * t['fin_reversals']:g} % — {_verdict(met['fin_reversals'])} "
        f"({100 * smc['fin_reversals']:.0f} %); speed ≥ {t['speed_ratio']:g}× `paper` — "
        f"{_verdict(met['speed_ratio'])} ({ratio(sp['ratio_ocean_v3_over_paper'])}, rounds "
        f"{min(sp['ratio_v3_per_round']):.2f}–{max(sp['ratio_v3_per_round']):.2f}).",
    ]
    return "\n\n".join(lines)


def ocean_chatter(r: Results) -> str:
    """Where ocean_v3's σ sign changes and fin reversals come from (bench_ocean's
    chatter_sources): the adaptive SMC with each source of noise taken away in turn."""
    v3 = r["ocean"]["v3"]
    rows = [[name, f"{100 * x['sigma_flips_mean']:.0f} % ({100 * x['sigma_flips']:.0f} %)",
             f"{100 * x['fin_reversals_mean']:.0f} % ({100 * x['fin_reversals']:.0f} %)",
             f"{x['fin_rate_rad_per_s']:.2f}", f"{x['thrust_chattering_n_per_s']:.1f}",
             metres(x["max_after_p95"])]
            for name, x in v3["chatter_sources"].items()]  # fmt: skip
    header = ["adaptive SMC in", "σ sign changes: mean (worst seed)", "fin reversals: mean "
              "(worst seed)", "fin rate (rad/s)", "thrust variation (N/s)", "p95 (m)"]  # fmt: skip
    return (
        "Where the chattering comes from (the worst slot's σ, the worst fin, after 30 s; "
        "`bench_ocean.py`'s `chatter_sources`):\n\n" + table(header, rows)
    )


def ocean_v3_bench(r: Results) -> str:
    """The four laws on ocean-v3 under the suite's protocol (``shoal-agents bench``: IQM
    [95 % CI] over the 20 test episodes)."""
    b = r["ocean-v3-bench/bench"]
    per = b["results"]["ocean-v3"]
    cols = (("slot_rmse", "slot RMSE (m)"), ("p95_distance", "p95 (m)"),
            ("max_distance", "max (m)"), ("energy", "energy (J)"))  # fmt: skip
    rows = [[f"`{p['label']}`", *(_suite_cell(per[p["label"]][k]) for k, _ in cols)]
            for p in b["policies"]]  # fmt: skip
    return table(["policy", *(c for _, c in cols)], rows)


def _suite_num(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "∞"
    if x == 0:
        return "0"
    digits = max(0, min(4, 2 - math.floor(math.log10(abs(x)))))
    return f"{x:.{digits}f}"


def _suite_cell(c: dict[str, Any]) -> str:
    lo, hi = c["ci95"]
    return f"{_suite_num(c['iqm'])} [{_suite_num(lo)}, {_suite_num(hi)}]"


def suite_table(r: Results, metric: str = "slot_rmse") -> str:
    """The Shoal-Bench suite (benchmarks/results/suite/bench.json): one row per task, one column
    per policy, the metric's IQM [95 % CI] over the test episodes."""
    suite = r["suite/bench"]
    labels = [p["label"] for p in suite["policies"]]
    rows = []
    for task, per in suite["results"].items():
        rows.append([f"`{task}`", *(_suite_cell(per[label][metric]) if label in per else "–"
                                    for label in labels)])  # fmt: skip
    return table(["task", *labels], rows)


def suite_detail(r: Results) -> str:
    """Every task's full table (all metrics), as ``shoal-agents bench`` writes bench.md."""
    suite = r["suite/bench"]
    cols = (("slot_rmse", "slot RMSE (m)"), ("p95_distance", "p95 (m)"),
            ("max_distance", "max (m)"), ("energy", "energy (J)"),
            ("chattering", "chattering"), ("collisions", "collisions"),
            ("packets", "packets"))  # fmt: skip
    out = []
    for task, per in suite["results"].items():
        rows = []
        for label, cell in per.items():
            imp = cell.get("improvement_over_reference")
            p = (
                "–"
                if imp is None
                else (f"{imp['p']:.2f} [{imp['ci95'][0]:.2f}, {imp['ci95'][1]:.2f}]")
            )
            rows.append([label, *(_suite_cell(cell[k]) for k, _ in cols), p])
        out.append(f"**{task}**\n\n" + table(["policy", *(h for _, h in cols),
                                                "P(better than SMC)"], rows))  # fmt: skip
    return "\n\n".join(out)


def suite_value(r: Results, task: str, policy: str, metric: str) -> str:
    """One IQM of the suite (a metric of a policy on a task)."""
    return _suite_num(r["suite/bench"]["results"][task][policy][metric]["iqm"])


def suite_ratio(r: Results, task: str, other: str, metric: str = "p95_distance",
                policy: str = "adaptive_smc") -> str:  # fmt: skip
    """How many times ``policy``'s IQM of ``metric`` on ``task`` is its IQM on ``other``."""
    res = r["suite/bench"]["results"]
    return sig(res[task][policy][metric]["iqm"] / res[other][policy][metric]["iqm"], 2)


def suite_vs(r: Results, task: str, a: str, b: str, metric: str = "slot_rmse") -> str:
    """How many times policy ``a``'s IQM of ``metric`` on ``task`` is policy ``b``'s."""
    res = r["suite/bench"]["results"][task]
    return sig(res[a][metric]["iqm"] / res[b][metric]["iqm"], 2)


def suite_p(r: Results, task: str, policy: str) -> str:
    """A policy's probability of improvement on the adaptive SMC on a task."""
    return f"{r['suite/bench']['results'][task][policy]['improvement_over_reference']['p']:.2f}"


def suite_ended(r: Results, task: str, policy: str) -> str:
    """How many of a policy's test episodes on a task ended early: "K of N"."""
    cell = r["suite/bench"]["results"][task][policy]
    return f"{cell['ended_early']} of {len(cell['episodes'])}"


def suite_poi(r: Results) -> str:
    """The probability that each policy improves on the adaptive SMC (slot RMSE), per task."""
    suite = r["suite/bench"]
    tasks = list(suite["results"])
    rows = []
    for p in suite["policies"]:
        cells = []
        for t in tasks:
            cell = suite["results"][t].get(p["label"])
            if cell is None:
                cells.append("–")
                continue
            imp = cell["improvement_over_reference"]
            cells.append(f"{imp['p']:.2f} [{imp['ci95'][0]:.2f}, {imp['ci95'][1]:.2f}]")
        rows.append([p["label"], *cells])
    return table(["policy", *(f"`{t}`" for t in tasks)], rows)


#: The suite's training records (benchmarks/results/suite/training-<file>.json), in row order.
TRAINING = (("bc", "bc"), ("bc+dagger", "bcdagger"), ("ppo", "ppo"), ("mappo", "mappo"),
            ("bc+ppo", "bcppo"))  # fmt: skip


def _training_runs(r: Results) -> list[dict[str, Any]]:
    runs: list[dict[str, Any]] = []
    for _, name in TRAINING:
        path = r.directory / "suite" / f"training-{name}.json"
        if path.is_file():
            runs += r[f"suite/training-{name}"]["runs"]
    return runs


def suite_training(r: Results) -> str:
    """The learned baselines' training runs (benchmarks/results/suite/training-*.json): per
    task and baseline, the seeds' training wall-clock and throughput."""
    rows = []
    runs = _training_runs(r)
    for baseline, _ in TRAINING:
        mine_all = [x for x in runs if x["baseline"] == baseline]
        for task in dict.fromkeys(x["task"] for x in mine_all):
            mine = [x for x in mine_all if x["task"] == task]
            n = len(mine)
            if "timesteps" not in mine[0]:
                wall = ", ".join(f"{x['command_s']:.0f}" for x in mine)
                what = f"{mine[0]['episodes']} DART episodes" + (
                    f" + {mine[0]['dagger']} DAgger rounds" if mine[0]["dagger"] else ""
                )
                rows.append([f"`{task}`", baseline, what, n, f"{wall} (whole command)", "–"])
                continue
            wall = ", ".join(f"{x['training_s']:.0f}" for x in mine)
            rate = ", ".join(rate_str(x["timesteps_per_s"]) for x in mine)
            rows.append([f"`{task}`", baseline, f"{spaced(int(mine[0]['timesteps']))} follower "
                         "steps", n, wall, rate])  # fmt: skip
    return table(
        [
            "task",
            "baseline",
            "per run",
            "seeds",
            "training wall-clock per seed (s)",
            "follower steps/s of training",
        ],
        [[str(c) for c in row] for row in rows],
    )


def time_to_skill(r: Results) -> str:
    """Per task and native baseline: the median over its seeds of the env steps and the
    training wall-clock to the first validation evaluation within 2× and within 1× the adaptive
    SMC's validation RMSE ("never": not within the run, "k of n" when only some seeds got
    there), and the last evaluation's RMSE (median)."""
    import statistics

    rows = []
    for run_list in _by_task_and_baseline(_training_runs(r)):
        first = run_list[0]
        cells = []
        for level in ("2x", "1x"):
            hits = [x["time_to_skill"][level] for x in run_list if x["time_to_skill"][level]]
            if not hits:
                cells += ["never", "–"]
                continue
            share = "" if len(hits) == len(run_list) else f" ({len(hits)} of {len(run_list)})"
            cells += [spaced(int(statistics.median(h["env_steps"] for h in hits))) + share,
                      f"{statistics.median(h['wall_s'] for h in hits):.0f}"]  # fmt: skip
        last = [x["curve"][-1]["slot_rmse"] for x in run_list if x["curve"]]
        finite = [v for v in last if v is not None]
        final = metres(statistics.median(finite)) if len(finite) == len(last) else "∞"
        rows.append([f"`{first['task']}`", first["baseline"], metres(first["smc_slot_rmse"]),
                     *cells, final])  # fmt: skip
    return table(["task", "baseline", "SMC (validation)", "env steps to 2× SMC",
                  "wall-clock (s)", "env steps to 1× SMC", "wall-clock (s)",
                  "last evaluation"], rows)  # fmt: skip


def _by_task_and_baseline(runs: list[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for x in runs:
        if x.get("curve"):
            groups.setdefault((x["task"], x["baseline"]), []).append(x)
    return list(groups.values())


def sweep_table(r: Results) -> str:
    """The native PPO's sweep (benchmarks/results/suite/sweep-native.json): per configuration
    and task, the last validation RMSE and the mean over the run's evaluations."""
    d = r["suite/sweep-native"]
    rows = []
    for label, change in d["grid"].items():
        mine = [x for x in d["runs"] if x["config"] == label]
        if not mine:
            continue
        shape = ", ".join(f"{k} {v}" for k, v in change.items())
        cells = []
        for task in d["tasks"]:
            x = next((y for y in mine if y["task"] == task), None)
            if x is None:
                cells.append("–")
                continue
            final = "∞" if x["final_rmse"] is None else metres(x["final_rmse"])
            cells.append(f"{final} (SMC {metres(x['smc_rmse'])})")
        rank = sum(d["ranks"].get(label, [])) if len(d["ranks"].get(label, [])) == len(
            d["tasks"]) else "–"  # fmt: skip
        rows.append([f"`{label}`" + (" **best**" if label == d["best"] else ""), shape, *cells,
                     str(rank)])  # fmt: skip
    return table(["configuration", "changes to native_ppo.toml", *(f"`{t}` last RMSE"
                  for t in d["tasks"]), "sum of ranks"], rows)  # fmt: skip


def train_table(r: Results) -> str:
    """The training-speed benchmark (benchmarks/results/train.json): each route's throughput
    (best of its rounds), the ratio over SB3, and its time to 2× and 1× the adaptive SMC."""
    d = r["train"]
    rows = []
    for route, t in d["throughput"].items():
        learn = d["learning"].get(route, {})
        skill = learn.get("time_to_skill", {})
        cells = []
        for level in ("2x", "1x"):
            hit = skill.get(level)
            cells.append("never" if not hit else f"{hit['wall_s']:.0f} s "
                         f"({spaced(int(hit['timesteps']))} steps)")  # fmt: skip
        rows.append([route, rate_str(t["best"]), f"{sig(d['ratio_over_sb3'][route])}×",
                     *cells])  # fmt: skip
    return table(["route", "follower steps/s of training", "÷ SB3", "time to 2× SMC",
                  "time to 1× SMC"], rows)  # fmt: skip


def rate_str(x: float) -> str:
    return spaced(round(x))


def suite_episodes(r: Results) -> str:
    suite = r["suite/bench"]
    return f"{suite['episodes']} test episodes per task and policy ({suite['reps']} resamples)"


def bc_diagnosis(r: Results) -> str:
    """Behaviour cloning's variants (benchmarks/results/suite/bc-diagnosis.json): per task, the
    clone's validation slot RMSE against the adaptive SMC's, episodes ended, the final loss."""
    d = r["suite/bc-diagnosis"]
    rows = []
    for row in d["rows"]:
        rmse = row["slot_rmse"]
        ratio = row["ratio"]
        cells = ("∞" if rmse is None else metres(rmse),
                 "∞" if ratio is None else f"{sig(ratio, 2)}×")  # fmt: skip
        ended = f"{row['ended_early']} of {d['eval_episodes']}"
        rows.append([f"`{row['task']}`", row["variant"], *cells, ended,
                     f"{row['final_loss']:.2g}", metres(row["smc_slot_rmse"])])  # fmt: skip
    return table(["task", "recording and observation", "clone's slot RMSE", "× the SMC",
                  "ended early", "final loss", "adaptive SMC"], rows)  # fmt: skip


def ocean_room(r: Results, *key: str) -> str:
    """One number of benchmarks/results/suite/ocean-room.json: a distance (``adaptive_smc
    true``, …) in metres, a share in per cent (``control_share``, ``residual_effect``)."""
    d: Any = r["suite/ocean-room"]
    for k in key:
        d = d[k]
    if key[-1] in ("control_share", "residual_effect"):
        return f"{100 * float(d):.1f} %"
    return metres(float(d))


def observation_table(_r: Results, scenario: str = "ocean", *options: str) -> str:
    """The observation's layout (the core's ``observation_layout``: index, name, meaning, unit,
    frame, bounds) for ``scenario`` and version 2; option ``controller_state`` appends that
    block. Not a measurement: the docs' copy of the core's list, checked like one."""
    from shoal.formation import FormationTask

    task = FormationTask(scenario=scenario, learned="all",
                         controller_state="controller_state" in options)  # fmt: skip
    lines = ["| index | name | meaning | unit | frame | bounds |", "|---|---|---|---|---|---|"]
    for e in task.observation_layout():
        lo, hi = (f"{x:g}" for x in (e["low"], e["high"]))
        lines.append(f"| {e['index']} | `{e['name']}` | {e['meaning']} | {e['unit']} | "
                     f"{e['frame']} | [{lo}, {hi}] |")  # fmt: skip
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- benchmarl/benchmarl.json


def _suite_trained(r: Results, label: str, task: str) -> str:
    """The suite's training budget of a learned row on a task: env steps per seed × seeds."""
    name = {"ppo": "training-ppo", "mappo": "training-mappo"}[label]
    runs = [x for x in r[f"suite/{name}"]["runs"] if x["task"] == task]
    steps = {int(x["env_steps"]) for x in runs}
    return f"{rate(max(steps))} × {len(runs)} seeds" if runs else "–"


def benchmarl_table(r: Results) -> str:
    """BenchMARL's MAPPO and IPPO (benchmarks/results/benchmarl/benchmarl.json, scored on the
    suite's test episodes) beside the suite's adaptive SMC, PPO and MAPPO rows of the same
    tasks (suite/bench.json): slot RMSE IQM [95 % CI] (m), episodes ended early, training."""
    bm = r["benchmarl/benchmarl"]
    suite = r["suite/bench"]["results"]
    rows = []
    for task in dict.fromkeys(run["task"] for run in bm["runs"]):
        for run in (x for x in bm["runs"] if x["task"] == task):
            rows.append([f"`{task}`", f"BenchMARL {run['algo'].upper()}",
                         f"{rate(run['env_steps'])} × 1 seed ({run['train_s'] / 60:.0f} min)",
                         _suite_cell(run["slot_rmse"]),
                         f"{run['ended_early']} of {bm['episodes']}"])  # fmt: skip
        for label in ("adaptive_smc", "ppo", "mappo"):
            cell = suite[task][label]
            trained = "–" if label == "adaptive_smc" else _suite_trained(r, label, task)
            rows.append([f"`{task}`", f"suite: {label}", trained, _suite_cell(cell["slot_rmse"]),
                         f"{cell['ended_early']} of {len(cell['episodes'])}"])  # fmt: skip
    return table(["task", "policy", "trained (env steps)", "slot RMSE (m)", "ended early"], rows)


def benchmarl_rate(r: Results) -> str:
    """BenchMARL's training throughput on this machine (env steps/s), the runs' range."""
    rates = [run["env_steps_per_s"] for run in r["benchmarl/benchmarl"]["runs"]]
    return f"{sig(min(rates), 2)}–{sig(max(rates), 2)}"


def benchmarl_routes(r: Results) -> str:
    """The env steps/s of BenchMARL's two TorchRL routes under random actions (the JSON's
    ``rates``): the batched ``ShoalEnv`` and one PettingZoo env through ``PettingZooWrapper``."""
    x = r["benchmarl/benchmarl"]["rates"]
    b, w = x["batched"], x["pettingzoo_wrapper"]
    return (f"{rate_str(b['env_steps_per_s'])} env steps/s for the batched `ShoalEnv` of "
            f"{b['num_envs']} envs, {sig(w['env_steps_per_s'], 2)} for one PettingZoo env "
            f"through `PettingZooWrapper` ({x['speed_up']:.0f}×)")  # fmt: skip


RENDERERS: dict[str, Callable[..., str]] = {
    "observation-table": observation_table,
    "time-to-skill": time_to_skill,
    "sweep-table": sweep_table,
    "train-table": train_table,
    "bc-diagnosis": bc_diagnosis,
    "ocean-room": ocean_room,
    "suite-table": suite_table,
    "suite-detail": suite_detail,
    "suite-episodes": suite_episodes,
    "suite-training": suite_training,
    "suite-poi": suite_poi,
    "suite-value": suite_value,
    "suite-ratio": suite_ratio,
    "suite-p": suite_p,
    "suite-ended": suite_ended,
    "suite-vs": suite_vs,
    "benchmarl-table": benchmarl_table,
    "benchmarl-rate": benchmarl_rate,
    "benchmarl-routes": benchmarl_routes,
    "control-table": control_table,
    "still-water": still_water,
    "mpc-measured": mpc_measured,
    "leaderboard-table": leaderboard_table,
    "lb-ratio": lb_ratio,
    "lb-value": lb_value,
    "lb-score-range": lb_score_range,
    "ppo-runs": ppo_runs,
    "ocean-table": ocean_table,
    "ocean-v3-table": ocean_v3_table,
    "ocean-chatter": ocean_chatter,
    "ocean-v3-bench": ocean_v3_bench,
    "ray-table": ray_table,
    "ray-prose": ray_prose,
    "ray-route-ratio": ray_route_ratio,
    "ray-runner-step": ray_runner_step,
    "speed-table": speed_table,
    "crosscheck": crosscheck,
    "speed-targets": speed_targets,
    "physics-dt-table": physics_dt_table,
    "step-seconds": step_seconds,
    "render-ms": render_ms,
    "gridded-table": gridded_table,
}


def wrap(text: str, width: int = 100) -> str:
    """Fill a block's prose paragraphs to ``width`` columns; tables stay one row a line."""
    paragraphs = text.split("\n\n")
    return "\n\n".join(
        p if p.startswith("|") else textwrap.fill(p, width, break_long_words=False,
                                                  break_on_hyphens=False)
        for p in paragraphs
    )  # fmt: skip


def doc_files(root: Path = ROOT) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def render_text(text: str, results: Results, where: str = "") -> tuple[str, list[str]]:
    """The text with every block rendered, and the names (``file: block``) of those that
    changed. An unknown renderer or a missing results entry raises ``ValueError`` naming it."""
    changed: list[str] = []

    def one(match: re.Match[str]) -> str:
        spec, body = match.group(1).strip(), match.group(2)
        name, *args = spec.split()
        if name not in RENDERERS:
            raise ValueError(f"{where}: unknown results block {name!r}")
        try:
            rendered = RENDERERS[name](results, *args)
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: block {spec!r} cannot be rendered: {exc}") from exc
        new = f"\n{wrap(rendered)}\n" if body.startswith("\n") else rendered
        if new != body:
            changed.append(f"{where}: {spec}")
        return f"<!-- results: {spec} -->{new}<!-- /results -->"

    return BLOCK.sub(one, text), changed


def run(check: bool, root: Path = ROOT, results_dir: Path | None = None) -> list[str]:
    """Render every doc's blocks; write them back unless ``check``. Returns the changed blocks."""
    results = Results(results_dir if results_dir is not None else root / "benchmarks" / "results")
    changed: list[str] = []
    used: set[str] = set()
    for path in doc_files(root):
        text = path.read_text()
        used |= {m.group(1).split()[0] for m in BLOCK.finditer(text)}
        new, diff = render_text(text, results, path.relative_to(root).as_posix())
        changed += diff
        if diff and not check:
            path.write_text(new)
    unused = set(RENDERERS) - used
    if unused:
        raise ValueError(f"renderers used by no doc: {', '.join(sorted(unused))}")
    return changed


def update() -> None:
    """Rewrite the docs from the results (what the benchmark scripts call at their end)."""
    changed = run(check=False)
    for name in changed:
        print(f"docs updated: {name}")
    if not changed:
        print("docs: every results block already matches")


def main(argv: list[str] | None = None, root: Path = ROOT) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="change nothing; exit 1 naming each block that differs")  # fmt: skip
    args = parser.parse_args(argv)
    try:
        changed = run(check=args.check, root=root)
    except ValueError as exc:
        print(f"docs_tables: {exc}", file=sys.stderr)
        return 2
    for name in changed:
        print(f"{'differs' if args.check else 'rewrote'}: {name}")
    if args.check and changed:
        print("run `python benchmarks/docs_tables.py` to regenerate", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
