"""The small hyperparameter sweep behind the packaged native PPO/MAPPO configs, on training seeds.

``python benchmarks/sweep_native.py [--timesteps N] [--tasks …]`` trains the native PPO
(``train_native``) with each configuration of ``GRID`` (changes to ``native_ppo.toml``) on each
task's training scenario and environment, seed 0, and scores it by the validation slot RMSE
(``VALIDATION_SEEDS``: training seeds, never test seeds) at the end and over the run (the mean
of its evaluations: how fast it got there). Writes ``sweep-native.json`` and prints the
ranking; the packaged config is the best mean rank.

The committed file is written only with ``--write-results`` and the committed protocol
(``PROTOCOL``); otherwise the file goes to ``--results DIR`` or ``out/sweep_native/``
(``destination.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
from pathlib import Path
from typing import Any

import destination
import shoal.tasks
from shoal_agents.native_ppo import load_native_config, train_native

ROOT = Path(__file__).resolve().parent.parent
SUITE = destination.COMMITTED / "suite"
#: The configurations tried: changes to the packaged native_ppo.toml's values.
GRID: dict[str, dict[str, Any]] = {
    "wide, annealed lr": {"num_envs": 32, "n_steps": 64, "minibatches": 8, "epochs": 5,
                          "learning_rate": 3e-4, "anneal_lr": True},
    "wide": {"num_envs": 32, "n_steps": 64, "minibatches": 8, "epochs": 5,
             "learning_rate": 3e-4, "anneal_lr": False},
    "wide-1e-3": {"num_envs": 32, "n_steps": 64, "minibatches": 8, "epochs": 5,
                  "learning_rate": 1e-3, "anneal_lr": False},
    "sb3-like": {"num_envs": 8, "n_steps": 256, "minibatches": 8, "epochs": 5,
                 "learning_rate": 3e-4, "anneal_lr": False},
    "lean-1e-3": {"num_envs": 64, "n_steps": 32, "minibatches": 2, "epochs": 4,
                  "learning_rate": 1e-3, "anneal_lr": False},
    "sb3-like-64": {"num_envs": 8, "n_steps": 256, "minibatches": 8, "epochs": 5,
                    "learning_rate": 3e-4, "anneal_lr": False, "hidden": [64, 64],
                    "critic_hidden": [64, 64]},
}  # fmt: skip


def run(task_name: str, label: str, change: dict[str, Any], timesteps: int) -> dict[str, Any]:
    task = shoal.tasks.get(task_name)
    cfg = dataclasses.replace(load_native_config(None), **change)
    with tempfile.TemporaryDirectory() as tmp:
        r = train_native(scenario=task.scenario, timesteps=timesteps, seed=0, out=Path(tmp),
                         config=cfg, task_kwargs=dict(task.kwargs),
                         eval_every=max(timesteps // 5, 1), eval_episodes=5)  # fmt: skip
    rmses = [c["slot_rmse"] for c in r["curve"]]
    finite = [x for x in rmses if math.isfinite(x)]
    return {"task": task_name, "config": label, "change": change, "timesteps": r["timesteps"],
            "final_rmse": rmses[-1], "mean_rmse": (sum(finite) / len(finite)
                                                   if len(finite) == len(rmses) else math.inf),
            "smc_rmse": r["smc_slot_rmse"], "timesteps_per_s": r["timesteps_per_s"],
            "training_s": r["training_wall_time_s"], "curve": r["curve"]}  # fmt: skip


#: The committed run's budget (``destination.Protocol``).
PROTOCOL = {"timesteps": 400_000, "tasks": ("paper-v1", "ocean-v2"), "configs": tuple(GRID)}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--timesteps", type=int, default=400_000)
    p.add_argument("--tasks", nargs="+", default=["paper-v1", "ocean-v2"])
    p.add_argument("--configs", nargs="+", default=list(GRID), choices=list(GRID))
    destination.add_arguments(p, what="sweep-native.json")
    args = p.parse_args(argv)
    args.results = destination.destination(args, "sweep_native", committed=SUITE, protocol=PROTOCOL,
                                           given=args.results)  # fmt: skip
    runs = []
    for task in args.tasks:
        for label in args.configs:
            r = run(task, label, GRID[label], args.timesteps)
            runs.append(r)
            print(
                f"{task} {label}: final {r['final_rmse']:.4g} m, mean {r['mean_rmse']:.4g} m "
                f"(SMC {r['smc_rmse']:.4g}), {r['timesteps_per_s']:.0f} steps/s",
                flush=True,
            )
    ranks: dict[str, list[int]] = {c: [] for c in args.configs}
    for task in args.tasks:
        order = sorted((r for r in runs if r["task"] == task),
                       key=lambda r: (r["final_rmse"], r["mean_rmse"]))  # fmt: skip
        for i, r in enumerate(order):
            ranks[r["config"]].append(i + 1)
    best = min(ranks, key=lambda c: sum(ranks[c]))
    args.results.mkdir(parents=True, exist_ok=True)
    out = {"timesteps": args.timesteps, "tasks": args.tasks, "grid": GRID, "runs": runs,
           "ranks": ranks, "best": best}  # fmt: skip
    (args.results / "sweep-native.json").write_text(json.dumps(out, indent=1) + "\n")
    print(f"best mean rank: {best} {GRID[best]}")


if __name__ == "__main__":
    main()
