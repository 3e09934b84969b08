"""Leaderboard: a set of policies on the same held-out seeds, in the scenario's own flow and in
flows, disturbances and model errors not used in training, ranked by error in metres.

Columns (``evaluate`` defines them; means over the episodes ± the 95 % Student-t CI
half-width): the steady-state position RMSE and the mean of each episode's maximum slot error
after convergence (t ≥ 11 s), in metres, then the scenario's formation-keeping score (ℓ = 1 m)
and a tighter one (ℓ = 0.25 m), the same two errors in the unseen flows, the chattering index
and the episodes with a collision. Rank: steady-state RMSE in the scenario's flow (an episode
that ended before convergence counts as ∞), ties by the ℓ = 0.25 m score.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import IO, Any

from shoal import Scenario

from shoal_agents.evaluation import (
    EvaluationResult,
    episode_row,
    evaluate,
    json_safe,
    metrics_config,
    summarize,
)
from shoal_agents.files import atomic_write, check_out_folder, replace_set
from shoal_agents.loading import load_policy, policy_on_node, policy_ref
from shoal_agents.policies import Policy

# Conditions: the scenario as trained on, and an unseen set (per-episode randomisation of the
# current speed, disturbance and the analytic controllers' model error, and a shifted path),
# both from seeds far from training's.
UNSEEN = {
    "flow_speed": [0.6, 1.6],
    "disturbance": [0.5, 1.5],
    "model_error": [-0.3, 0.3],
    "path_shift": 6.0,
    "start_offset": 1.0,
}
HELD_OUT_SEED = 50_000
CONDITIONS = ("scenario", "unseen")  # the keys of each row
KEYS = ("position_rmse_ss", "max_error_after", "formation_score", "formation_score_tight",
        "chattering_index", "control_effort", "collisions", "ended_early")  # fmt: skip


def _row(r: EvaluationResult) -> dict[str, Any]:
    row: dict[str, Any] = {k: getattr(r, k) for k in KEYS}
    for k in ("position_rmse_ss", "max_error_after", "formation_score", "formation_score_tight"):
        row[f"{k}_ci95"] = getattr(r, f"{k}_ci95")
    return row


def _fmt(mean: float | None, ci: float | None, digits: int) -> str:
    if mean is None or not math.isfinite(mean):
        return "∞ (ended early)" if mean == math.inf else "n/a"
    text = f"{mean:.{digits}f}"
    if ci is not None and math.isfinite(ci):
        text += f" ± {ci:.{digits}f}"
    return text


def _metres(mean: float | None, ci: float | None) -> str:
    """Errors in metres with the digits their size needs (at least 3 significant)."""
    if mean is None or not math.isfinite(mean) or mean <= 0:
        return _fmt(mean, ci, 4)
    digits = min(max(3 - math.floor(math.log10(mean)) - 1, 1), 6)
    return _fmt(mean, ci, digits)


def rank_key(row: dict[str, Any]) -> tuple[float, float]:
    """Lower is better: (steady-state RMSE in the scenario's flow, −its ℓ = 0.25 m score)."""
    p = row["scenario"]
    rmse = p["position_rmse_ss"]
    rmse = math.inf if rmse is None or math.isnan(rmse) else rmse
    tight = p["formation_score_tight"]
    return rmse, -(tight if tight is not None and math.isfinite(tight) else -math.inf)


def leaderboard(
    policies: list[str], out: Path, *, episodes: int = 5, steps: int | None = None,
    scenario: str = "paper", backend: str = "local", address: str | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Evaluate ``policies`` (names or paths, see ``load_policy``) on ``scenario`` and on the
    unseen flows; write ``leaderboard.md``, ``.json`` and ``.png`` to ``out``. Every policy is
    loaded and checked before anything is written: a ``ValueError`` leaves ``out`` untouched.

    ``backend="ray"``: every (policy, flow set, seed) episode is a Ray task on the cluster
    ``address`` (or ``RAY_ADDRESS``, or a local Ray) reaches, spread over its nodes; model
    files and scenario files are shipped by value. An episode's numbers depend on the policy,
    the scenario and the seed only, so the table is the local backend's, to the last digit
    (tested)."""
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if not policies:
        raise ValueError("no policies to compare")
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be an int ≥ 1, got {episodes!r}")
    if steps is not None and not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps must be an int ≥ 1, got {steps!r}")
    from shoal.formation import FormationTask

    out = check_out_folder(out)  # before anything flies
    FormationTask(scenario=scenario, num_envs=1, learned="all")  # ScenarioError early
    loaded: list[tuple[str, Policy]] = []
    for spec in policies:
        policy = load_policy(spec)
        if not policy.is_analytic:  # in the environment it is evaluated in (its own settings)
            probe = FormationTask(scenario=scenario, num_envs=1, learned="all",
                                  **policy.task_kwargs())  # fmt: skip
            policy.check_task(probe.obs_dim, probe.action_dim, scenario)
        loaded.append((spec, policy))
    out.mkdir(parents=True, exist_ok=True)
    unseen_text = Scenario(scenario).derive({"randomize": UNSEEN}).to_toml()
    unseen = atomic_write(out / "unseen.toml", unseen_text)
    conditions = (("scenario", scenario), ("unseen", os.fspath(unseen)))
    rows = []
    if backend == "ray":
        results, nodes = _ray_results(loaded, conditions, episodes, steps, address)
    for k, (spec, policy) in enumerate(loaded):
        row: dict[str, Any] = {"policy": spec, "task": policy.task or None}
        for cond, scen in conditions:
            if backend == "ray":
                r = results[k, cond]
            else:
                r = evaluate(policy, scenario=scen, episodes=episodes, seed=HELD_OUT_SEED,
                             steps=steps)  # fmt: skip
            row[cond] = _row(r)
        rows.append(row)
    rows.sort(key=rank_key)
    header = (
        "| rank | policy | steady-state RMSE (m) | max error after convergence (m) | "
        "score, ℓ = 1 m | score, ℓ = 0.25 m | unseen flows: RMSE (m) | unseen flows: max "
        "error (m) | chattering (N/s) | collisions |"
    )
    lines = [header, "|" + "---|" * 10]
    for k, row in enumerate(rows, 1):
        p, u = row["scenario"], row["unseen"]
        lines.append(
            f"| {k} | {row['policy']}"
            f" | {_metres(p['position_rmse_ss'], p['position_rmse_ss_ci95'])}"
            f" | {_metres(p['max_error_after'], p['max_error_after_ci95'])}"
            f" | {_fmt(p['formation_score'], p['formation_score_ci95'], 3)}"
            f" | {_fmt(p['formation_score_tight'], p['formation_score_tight_ci95'], 3)}"
            f" | {_metres(u['position_rmse_ss'], u['position_rmse_ss_ci95'])}"
            f" | {_metres(u['max_error_after'], u['max_error_after_ci95'])}"
            f" | {p['chattering_index']:.1f} | {p['collisions'] + u['collisions']} |"
        )
    table = "\n".join(lines) + "\n"
    result = {
        "episodes": episodes,
        "steps": steps,
        "seed": HELD_OUT_SEED,
        "scenario": scenario,
        "unseen_scenario": unseen_text,
        "ranked_by": "scenario.position_rmse_ss (lower first), then "
        "scenario.formation_score_tight (higher first)",
        "backend": backend,
        "rows": rows,
    }
    # One set (files.replace_set): every file rendered first, the renames back to back.
    replace_set([
        (out / "leaderboard.md", table),
        (out / "leaderboard.png", lambda f: _plot(rows, f, episodes)),
        (out / "leaderboard.json", json.dumps(json_safe(result), indent=2) + "\n"),
    ])  # fmt: skip
    extra = {"episode_nodes": nodes} if backend == "ray" else {}
    return {"table": table, **result, **extra}


# ---- the Ray backend ---------------------------------------------------------------------

_tasks: dict[tuple[str, tuple[str, str]], Any] = {}


def _episode_task(ref: tuple[str, Any], scenario_ref: tuple[str, str], seed: int,
                  steps: int | None) -> tuple[dict[str, Any], str]:  # fmt: skip
    """A Ray task: one evaluation episode's row (and the node that flew it)."""
    from shoal_agents.cluster import node_id
    from shoal_agents.dataset import scenario_on_node
    from shoal_agents.evaluation import make_task

    key, policy = policy_on_node(ref)
    with scenario_on_node(scenario_ref) as scen:
        task = None
        if not policy.is_analytic:  # one task per policy and scenario in this worker
            task = _tasks.get((key, scenario_ref))
            if task is None:
                task = _tasks[key, scenario_ref] = make_task(policy, scen)
        return episode_row(policy, scen, seed, steps, task=task), node_id()


def _ray_results(
    loaded: list[tuple[str, Policy]], conditions: tuple[tuple[str, str], ...], episodes: int,
    steps: int | None, address: str | None,
) -> tuple[dict[tuple[int, str], EvaluationResult], list[str]]:  # fmt: skip
    """Every (policy, condition, seed) episode as a Ray task; the results as ``evaluate``'s."""
    import sys

    from tqdm import tqdm

    from shoal_agents.cluster import connect, gather, require_ray
    from shoal_agents.dataset import scenario_ref

    ray = require_ray()
    seeds = [HELD_OUT_SEED + i for i in range(episodes)]
    scen_refs = {cond: scenario_ref(scen) for cond, scen in conditions}
    cfgs = {cond: metrics_config(Scenario(scen)) for cond, scen in conditions}
    rows: dict[tuple[int, str], list[Any]] = {}
    nodes: list[str] = []
    with connect(address) as cluster:
        task = ray.remote(num_cpus=1, max_retries=2, scheduling_strategy="SPREAD")(_episode_task)
        jobs = {}
        for k, (spec, _) in enumerate(loaded):
            ref = ray.put(policy_ref(spec))
            for cond, _scen in conditions:
                rows[k, cond] = [None] * episodes
                for i, s in enumerate(seeds):
                    jobs[task.remote(ref, scen_refs[cond], s, steps)] = (k, cond, i)
        bar = tqdm(total=len(jobs), unit="episode", desc=f"leaderboard on {cluster.describe()}",
                   disable=not sys.stderr.isatty())  # fmt: skip

        def land(key: tuple[int, str, int], result: tuple[dict[str, Any], str]) -> None:
            k, cond, i = key
            rows[k, cond][i], node = result
            nodes.append(node)

        gather(jobs, land, bar)
    results = {}
    for k, (_, policy) in enumerate(loaded):
        for cond, scen in conditions:
            results[k, cond] = summarize(policy, scen, seeds, rows[k, cond], cfgs[cond], steps)
    return results, nodes


def _plot(rows: list[dict[str, Any]], path: Path | IO[bytes], episodes: int) -> None:
    """Three panels, one point per policy and condition with its 95 % CI whiskers: the
    steady-state RMSE and the max error after convergence (log scales, m) and the ℓ = 0.25 m
    score. An episode that ended before convergence (∞) is marked at the panel's right edge."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [r["policy"] for r in rows]
    y = np.arange(len(rows))
    fig, axes = plt.subplots(1, 3, figsize=(13, 0.5 * len(rows) + 2.0), sharey=True)
    panels = (("position_rmse_ss", "steady-state position RMSE (m)", True),
              ("max_error_after", "max error after convergence (m)", True),
              ("formation_score_tight", "formation score, ℓ = 0.25 m", False))  # fmt: skip
    conditions = (("scenario", "the scenario's flow", "tab:blue", -0.15),
                  ("unseen", "unseen flows", "tab:orange", 0.15))  # fmt: skip
    for ax, (key, label, log) in zip(axes, panels, strict=True):
        values = [r[c][key] for r in rows for c, *_ in conditions]
        finite = [v for v in values if v is not None and math.isfinite(v) and v > 0]
        if log and finite:
            lo_lim, hi_lim = min(finite) / 2.5, max(finite) * 4.0
            ax.set_xscale("log")
            ax.set_xlim(lo_lim, hi_lim)
        elif not log:
            hi_lim = 1.02
            ax.set_xlim(0, hi_lim)
        for cond, name, color, off in conditions:
            for i, r in enumerate(rows):
                m, c = r[cond][key], r[cond][f"{key}_ci95"]
                if m is None or not math.isfinite(m):
                    if log and finite:  # ended before convergence: ∞
                        ax.plot([hi_lim], [i + off], ">", color=color, clip_on=False)
                        ax.annotate("∞", (hi_lim, i + off), xytext=(-14, -4),
                                    textcoords="offset points", color=color)  # fmt: skip
                    continue
                c = 0.0 if c is None or not math.isfinite(c) else c
                lower = min(c, 0.9 * m) if log else c  # a log axis has no room below 0
                ax.errorbar([m], [i + off], xerr=[[lower], [c]], fmt="o", color=color,
                            ms=5, capsize=3, label=name if i == 0 else None)  # fmt: skip
        ax.set_xlabel(label)
        ax.grid(axis="x", alpha=0.3, which="both")
    axes[0].set_yticks(y, names)
    axes[0].set_ylim(len(rows) - 0.5, -0.5)  # rank 1 on top
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, frameon=False)
    fig.suptitle(f"ranked by steady-state RMSE (lower is better); points: mean over {episodes} "
                 "held-out seeds, whiskers: 95 % CI", fontsize=10)  # fmt: skip
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)
