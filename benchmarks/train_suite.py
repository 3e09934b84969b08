"""Train Shoal-Bench's learned baselines on every task's training scenario and seeds.

``python benchmarks/train_suite.py [--timesteps N] [--out runs/suite]`` runs, one after the
other, for every task of ``shoal.tasks``:

- PPO (SB3, 500 000 timesteps, the packaged ``ppo.toml``: one policy shared by the task's
  followers, absolute actions), training seeds 0, 1, 2 (``shoal-agents train --algo ppo
  --scenario <preset>``);
- BC: an expert dataset of the adaptive SMC (10 episodes, environment seeds 100-109: training
  seeds), then ``shoal-agents bc`` with seeds 0, 1, 2 and 2 DAgger rounds;
- MAPPO (RLlib, ``--critic centralised``: the value function reads the agent's observation and
  PettingZoo's global state, the shared policy its own observation), PPO's data: 500 000
  follower steps (``--mappo-agent-steps``), i.e. 250 000 env steps with two followers, 62 500
  with the swarm's eight (every follower acts in each env step); training seeds 0, 1, 2, one
  env runner of 8 envs. ``--mappo-timesteps N`` gives every task N env steps instead.

``--baselines ppo bc mappo`` picks which (all by default; they may run as separate processes
side by side, each writing its own ``training-<baseline>.json``).

Each run's wall-clock (training, and the whole command) and throughput (timesteps per second
of training: follower steps for SB3, env steps for RLlib) go to
``benchmarks/results/suite/training-<baseline>.json``; ``bench_suite_command()`` is the
``bench`` command that scores them beside the analytic controllers.

``--rebench LABEL …`` (after retraining one baseline) re-flies only those rows of
``benchmarks/results/suite/bench.json`` and keeps the others: it first re-flies the reference
(adaptive SMC) row and refuses unless its episodes equal the stored ones exactly (the kept rows
are then what this code flies), and writes what the whole ``bench`` command would write (every
interval is bootstrapped from its own seed; ``episode_nodes`` stays the stored run's).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import shoal.tasks

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "suite"
CLI = [str(Path(sys.executable).with_name("shoal-agents"))]
SEEDS = (0, 1, 2)
ANALYTIC = ("adaptive_smc", "adaptive_smc_mpc", "traditional_smc", "pid")


def _run(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([*CLI, *argv], check=True)
    return time.perf_counter() - t0


def bench_suite_command(out: Path, episodes: int = 20) -> list[str]:
    """The ``shoal-agents bench`` arguments scoring the analytic and the learned baselines."""
    ppo = ",".join(f"{out}/ppo-{{task}}-s{s}/model.zip" for s in SEEDS)
    mappo = ",".join(f"{out}/mappo-{{task}}-s{s}/checkpoint" for s in SEEDS)
    bc = ",".join(f"{out}/bc-{{task}}-s{s}.pt" for s in SEEDS)
    return ["bench", "--policies", *ANALYTIC, f"ppo={ppo}", f"mappo={mappo}",
            f"bc+dagger={bc}", "--episodes", str(episodes), "--out", str(RESULTS)]  # fmt: skip


def rebench(labels: list[str]) -> None:
    """Re-fly the rows ``labels`` of the suite's results (module docstring)."""
    import math
    import tempfile

    from shoal_agents.bench import (
        METRICS,
        REFERENCE,
        bench,
        parse_entries,
        summarize,
        write_results,
    )
    from shoal_agents.evaluation import json_safe

    stored = json.loads((RESULTS / "bench.json").read_text())
    entries = parse_entries([f"{x['label']}={x['spec']}" for x in stored["policies"]])
    unknown = set(labels) - {e.label for e in entries}
    if unknown:
        raise SystemExit(f"no rows {sorted(unknown)} in {RESULTS / 'bench.json'}")
    fly = [f"{e.label}={e.spec}" for e in entries if e.label in labels or e.label == REFERENCE]
    tasks = list(stored["tasks"])
    with tempfile.TemporaryDirectory() as tmp:
        fresh = json_safe(bench(tasks, fly, Path(tmp), episodes=stored["episodes"],
                                reps=stored["reps"]))  # fmt: skip
    rows: dict[str, dict[str, list[dict[str, object]]]] = {}
    for t in tasks:
        ref = stored["results"][t][REFERENCE]["episodes"]
        if fresh["results"][t][REFERENCE]["episodes"] != ref:
            raise SystemExit(f"{t}: the reference's episodes differ from the stored ones: the "
                             "stored suite is stale, run the whole bench command")  # fmt: skip
        rows[t] = {}
        for e in entries:
            src = fresh if e.label in labels else stored
            eps = src["results"][t][e.label]["episodes"]
            # JSON's None is an ended episode's ∞ (json_safe); summarize wants the ∞ back.
            rows[t][e.label] = [{k: (math.inf if k in METRICS and v is None else v)
                                 for k, v in x.items()} for x in eps]  # fmt: skip
    result = summarize([shoal.tasks.get(t) for t in tasks], entries, rows, stored["episodes"],
                       stored["reps"])  # fmt: skip
    if "episode_nodes" in stored:
        result["episode_nodes"] = stored["episode_nodes"]
    write_results(result, RESULTS)
    print(f"re-flew {labels} on {len(tasks)} tasks into {RESULTS}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--timesteps", type=int, default=500_000)
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "suite")
    p.add_argument(
        "--mappo-agent-steps",
        type=int,
        default=500_000,
        help="MAPPO's budget in follower steps (env steps x followers)",
    )
    p.add_argument(
        "--mappo-timesteps",
        type=int,
        default=None,
        help="MAPPO's budget in env steps, the same on every task",
    )
    p.add_argument("--tasks", nargs="+", default=shoal.tasks.names())
    p.add_argument("--baselines", nargs="+", default=["ppo", "bc", "mappo"],
                   choices=["ppo", "bc", "mappo"])  # fmt: skip
    p.add_argument("--rebench", nargs="+", metavar="LABEL",
                   help="re-fly these rows of the stored results (no training)")  # fmt: skip
    args = p.parse_args()
    if args.rebench:
        rebench(args.rebench)
        return
    args.out.mkdir(parents=True, exist_ok=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    for baseline in args.baselines:
        record_path = RESULTS / f"training-{baseline}.json"
        record: dict[str, object] = {"runs": [], "timesteps": args.timesteps
                                     if baseline == "ppo" else None}  # fmt: skip
        if baseline == "mappo":
            record["timesteps"] = args.mappo_timesteps
            record["agent_steps"] = None if args.mappo_timesteps else args.mappo_agent_steps
        for name in args.tasks:
            record["runs"] += TRAIN[baseline](shoal.tasks.get(name), args)
            record_path.write_text(json.dumps(record, indent=1) + "\n")
    print(" ".join(["shoal-agents", *bench_suite_command(args.out)]))


def _ppo(task: shoal.tasks.Task, args: argparse.Namespace) -> list[dict[str, object]]:
    runs: list[dict[str, object]] = []
    name = task.name
    for seed in SEEDS:
        out = args.out / f"ppo-{name}-s{seed}"
        wall = _run(["train", "--algo", "ppo", "--scenario", task.scenario, "--timesteps",
                     str(args.timesteps), "--seed", str(seed), "--out", str(out)])  # fmt: skip
        cfg = json.loads((out / "config.json").read_text())
        trained, train_s = int(cfg["timesteps"]), float(cfg["training_wall_time_s"])
        runs.append({"task": name, "baseline": "ppo", "seed": seed, "timesteps": trained,
                     "training_s": train_s, "command_s": wall,
                     "timesteps_per_s": trained / train_s})  # fmt: skip
        print(f"{name} ppo seed {seed}: {trained} steps in {wall:.0f} s", flush=True)
    return runs


def _bc(task: shoal.tasks.Task, args: argparse.Namespace) -> list[dict[str, object]]:
    runs: list[dict[str, object]] = []
    name = task.name
    data = args.out / f"data-{name}"
    if not data.exists():
        _run(["dataset", "--controller", "adaptive_smc", "--scenario", task.scenario,
              "--episodes", "10", "--seed", "100", "--out", str(data)])  # fmt: skip
    for seed in SEEDS:
        out = args.out / f"bc-{name}-s{seed}.pt"
        wall = _run(["bc", "--dataset", str(data), "--seed", str(seed), "--dagger", "2",
                     "--out", str(out)])  # fmt: skip
        runs.append({"task": name, "baseline": "bc+dagger", "seed": seed, "command_s": wall})
        print(f"{name} bc seed {seed}: {wall:.0f} s", flush=True)
    return runs


def _mappo_env_steps(task: shoal.tasks.Task, args: argparse.Namespace) -> int:
    if args.mappo_timesteps:
        return int(args.mappo_timesteps)
    followers = shoal.World(task.scenario, 1).num_vehicles - 1
    return -(-int(args.mappo_agent_steps) // followers)


def _mappo(task: shoal.tasks.Task, args: argparse.Namespace) -> list[dict[str, object]]:
    runs: list[dict[str, object]] = []
    for seed in SEEDS:
        out = args.out / f"mappo-{task.name}-s{seed}"
        if out.exists():
            shutil.rmtree(out)
        wall = _run(["train", "--backend", "rllib", "--critic", "centralised", "--scenario",
                     task.scenario, "--timesteps", str(_mappo_env_steps(task, args)), "--seed",
                     str(seed),
                     "--num-env-runners", "1", "--num-envs-per-env-runner", "8",
                     "--out", str(out)])  # fmt: skip
        cfg = json.loads((out / "config.json").read_text())
        steps, train_s = int(cfg["env_steps"]), float(cfg["training_wall_time_s"])
        runs.append({"task": task.name, "baseline": "mappo", "seed": seed, "env_steps": steps,
                     "agent_steps": int(cfg["agent_steps"]), "training_s": train_s,
                     "command_s": wall, "env_steps_per_s": steps / train_s})  # fmt: skip
        print(f"{task.name} mappo seed {seed}: {steps} env steps in {wall:.0f} s", flush=True)
    return runs


TRAIN = {"ppo": _ppo, "bc": _bc, "mappo": _mappo}


if __name__ == "__main__":
    main()
