"""Train Shoal-Bench's learned baselines on the training scenario and seeds of each task, and
score them beside the analytic controllers.

``python benchmarks/train_suite.py`` runs, one after the other, for every task that has learned
rows (``LEARNED_TASKS``: the exact-information v1 tasks and the v2 tasks; the v1 tasks with a
link keep the observation that leaks, so learned rows there would not count) and every
training seed (``--seeds``, 5 by default), the commands a user would type:

- **bc**: an expert dataset of the adaptive SMC recorded with exploration noise (DART,
  ``--noise 0.2``) and the follower's own controller state in the observation
  (``--controller-state``), ``--episodes`` episodes from environment seed 100 (training seeds),
  then ``shoal-agents bc --hidden 64 64`` (no DAgger);
- **bc+dagger**: the same dataset and ``shoal-agents bc --dagger 2``;
- **ppo**: ``shoal-agents train --backend native`` (the native PPO, absolute actions, the
  packaged ``native_ppo.toml``), ``--timesteps`` follower steps, evaluated every
  ``--eval-every`` on validation seeds (the learning curve);
- **mappo**: the same with ``--critic centralised`` (``native_mappo.toml``: the value function
  reads the global state), the same data per follower as PPO;
- **bc+ppo**: the native PPO started from that seed's BC policy (``--init``,
  ``native_finetune.toml``) — reinforcement learning from the expert's imitation.

Each run's numbers (wall-clock, throughput, the learning curve and the adaptive SMC's RMSE on
the same validation seeds, the time to 2× and 1× of it) go to ``RESULTS/training-<baseline>.json``
and the curves to ``RESULTS/curves.png``; ``--export`` writes every trained model as ONNX to
``RESULTS/models/`` (the files that ship), and ``bench_suite_command()`` is the ``bench``
command that scores the rows trained (``--bench`` runs it). ``RESULTS`` is where
``destination.py``'s rule puts them: ``benchmarks/results/suite`` (the committed results) only
with ``--write-results`` and the committed protocol's budget (``protocol()``: BC rows 5 seeds and
20 episodes, native rows 3 seeds of 300 000 follower steps evaluated on 10 episodes; a
subset of ``--tasks`` or ``--baselines`` replaces only those rows), else
``--results DIR`` or ``out/train_suite/``. The printed bench command names only the models this
run trained (with ``--no-train``: the ones shipped in RESULTS).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import destination
from shoal import ANALYTIC_KINDS

ROOT = Path(__file__).resolve().parent.parent
RESULTS = destination.COMMITTED / "suite"
CLI = [str(Path(sys.executable).with_name("shoal-agents"))]
ANALYTIC = ANALYTIC_KINDS
#: The tasks with learned rows: the exact-information v1 tasks and the v2 tasks.
LEARNED_TASKS = ("paper-v1", "current-step-v1", "torpedo-v1", "paper-noisy-v2", "ocean-v2",
                 "ocean-gridded-v2", "swarm-v2")  # fmt: skip
BASELINES = ("bc", "bc+dagger", "ppo", "mappo", "bc+ppo")
#: The clones' hidden layers: small networks, so that every row's models ship (25–30 kB each).
BC_HIDDEN = (64, 64)
#: Where each baseline's models are, per task and seed (``{task}``, ``{seed}``).
MODELS = {
    "bc": "bc-{task}-s{seed}.pt",
    "bc+dagger": "bcdagger-{task}-s{seed}.pt",
    "ppo": "ppo-{task}-s{seed}/model.pt",
    "mappo": "mappo-{task}-s{seed}/model.pt",
    "bc+ppo": "bcppo-{task}-s{seed}/model.pt",
}
#: The committed rows' budget (``destination.Protocol``), per family of baselines.
PROTOCOL_BC = {"seeds": 5, "episodes": 20}
PROTOCOL_NATIVE = {"seeds": 3, "timesteps": 300_000, "eval_episodes": 10, "episodes": 20}
NATIVE = ("ppo", "mappo", "bc+ppo")


def protocol(baselines: list[str], train: bool = True) -> dict[str, Any]:
    """The committed protocol of the baselines trained (none: nothing to check)."""
    if not train:
        return {}
    parts = [PROTOCOL_BC] if any(b not in NATIVE for b in baselines) else []
    parts += [PROTOCOL_NATIVE] if any(b in NATIVE for b in baselines) else []
    return destination.merged(*parts)


def _run(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([*CLI, *argv], check=True)
    return time.perf_counter() - t0


def shipped(results: Path, name: str, task: str, seed: int) -> Path:
    """Where a trained model's ONNX export ships: ``results/models/<baseline>/<task>-s<seed>``."""
    return results / "models" / name.replace("+", "") / f"{task}-s{seed}.onnx"


def export_models(
    out: Path, results: Path, seeds: int, trained: dict[str, dict[str, list[int]]] | None = None
) -> list[Path]:
    """Export every trained model of ``out`` (with ``trained``: only those, baseline → task →
    seeds) to ONNX beside the results (``shipped``): what the suite's bench flies, so that
    anyone re-benches the rows from the shipped files."""
    from shoal_agents.deploy import export_onnx
    from shoal_agents.loading import load_policy

    written = []
    for name in BASELINES:
        for task in LEARNED_TASKS:
            for seed in range(seeds):
                model = out / MODELS[name].format(task=task, seed=seed)
                if trained is not None and seed not in trained.get(name, {}).get(task, []):
                    continue
                if model.exists():
                    target = shipped(results, name, task, seed)
                    export_onnx(load_policy(str(model)), target)
                    written.append(target)
    return written


def shipped_seeds(results: Path, name: str, seeds: int) -> int:
    """How many training seeds (0 … n−1) of a baseline ship for at least one task."""
    found = [s for s in range(seeds) for t in LEARNED_TASKS
             if (ROOT / shipped(results, name, t, s)).is_file()]  # fmt: skip
    return max(found) + 1 if found else 0


def bench_suite_command(
    results: Path, seeds: int, episodes: int = 20, *,
    trained: dict[str, dict[str, list[int]]] | None = None, models: Path | None = None,
    shipped_from: Path | None = None, tasks: list[str] | None = None,
) -> list[str]:  # fmt: skip
    """The ``shoal-agents bench`` arguments scoring the analytic and the learned baselines.

    Without ``trained``: on every task, the learned rows the shipped ONNX exports
    (``export_models``), each only on the tasks it was trained for (``{task}`` expands per
    task, ``--skip-missing``), with the training seeds that ship (a row trained on fewer seeds
    lists fewer; none: no row). With ``trained`` (baseline → task → the seeds this run
    trained): only those rows, on only those tasks, with those seeds — the ONNX exports in
    ``results`` if ``models`` is None, else the trained models in ``models`` (the ``--out``
    folder). ``shipped_from``: where the ONNX exports are, if not in ``results`` (the bench
    writes to ``results`` either way). ``tasks``: with nothing trained, only these tasks."""
    source = results if shipped_from is None else shipped_from
    rows = []
    only_tasks, tasks = tasks, []
    for name in BASELINES:
        if trained is None:
            n = shipped_seeds(source, name, seeds)
            picked = list(range(n))
        else:
            per = trained.get(name, {})
            tasks += [t for t in per if t not in tasks]
            picked = sorted({s for ss in per.values() for s in ss})
        if not picked:
            continue
        if models is None or trained is None:
            specs = [str(shipped(source, name, "{task}", s)) for s in picked]
        else:
            specs = [str(models / MODELS[name].format(task="{task}", seed=s)) for s in picked]
        rows.append(f"{name}={','.join(specs)}")
    if trained is None and only_tasks:  # nothing trained: the shipped rows on these tasks
        tasks = list(only_tasks)
    only = ["--tasks", *[t for t in LEARNED_TASKS if t in tasks]] if tasks else []
    return ["bench", *only, "--policies", *ANALYTIC, *rows, "--episodes", str(episodes),
            "--skip-missing", "--out", str(results)]  # fmt: skip


def _dataset(task: str, args: argparse.Namespace) -> Path:
    data = args.out / f"data-{task}"
    if not data.exists():
        _run(["dataset", "--controller", "adaptive_smc", "--task", task, "--episodes",
              str(args.episodes), "--seed", "100", "--noise", "0.2", "--controller-state",
              "--out", str(data)])  # fmt: skip
    return data


def _bc(task: str, seed: int, args: argparse.Namespace, dagger: int) -> dict[str, Any]:
    data = _dataset(task, args)
    name = "bc+dagger" if dagger else "bc"
    out = args.out / MODELS[name].format(task=task, seed=seed)
    wall = _run(["bc", "--dataset", str(data), "--seed", str(seed), "--dagger", str(dagger),
                 "--hidden", *map(str, BC_HIDDEN), "--out", str(out)])  # fmt: skip
    return {"task": task, "baseline": name, "seed": seed, "episodes": args.episodes,
            "dagger": dagger, "command_s": wall}  # fmt: skip


def _native(task: str, seed: int, args: argparse.Namespace, name: str) -> dict[str, Any]:
    out = (args.out / MODELS[name].format(task=task, seed=seed)).parent
    if out.exists():
        shutil.rmtree(out)
    argv = ["train", "--backend", "native", "--task", task, "--timesteps", str(args.timesteps),
            "--seed", str(seed), "--eval-every", str(args.eval_every), "--eval-episodes",
            str(args.eval_episodes), "--out", str(out)]  # fmt: skip
    if name == "mappo":
        argv += ["--critic", "centralised"]
    if name == "bc+ppo":
        init = args.out / MODELS["bc"].format(task=task, seed=seed)
        if not init.exists():
            _bc(task, seed, args, 0)
        config = ROOT / "agents" / "shoal_agents" / "configs" / "native_finetune.toml"
        argv += ["--init", str(init), "--config", str(config), "--controller-state"]
    wall = _run(argv)
    cfg = json.loads((out / "config.json").read_text())
    return {"task": task, "baseline": name, "seed": seed, "timesteps": cfg["timesteps"],
            "env_steps": cfg["env_steps"], "training_s": cfg["training_wall_time_s"],
            "command_s": wall, "timesteps_per_s": cfg["timesteps_per_s"],
            "curve": cfg["curve"], "smc_slot_rmse": cfg["smc_slot_rmse"],
            "time_to_skill": cfg["time_to_skill"]}  # fmt: skip


TRAIN = {
    "bc": lambda t, s, a: _bc(t, s, a, 0),
    "bc+dagger": lambda t, s, a: _bc(t, s, a, 2),
    "ppo": lambda t, s, a: _native(t, s, a, "ppo"),
    "mappo": lambda t, s, a: _native(t, s, a, "mappo"),
    "bc+ppo": lambda t, s, a: _native(t, s, a, "bc+ppo"),
}


def rebench(labels: list[str], results: Path) -> None:
    """Re-fly the rows ``labels`` of ``results/bench.json`` and keep the others
    (``shoal_agents.bench.rebench``: the same as ``shoal-agents bench --rebench LABEL --out
    RESULTS``): it first re-flies the reference (adaptive SMC) row and refuses unless its
    episodes equal the stored ones, then writes the three files as one set. A missing or
    damaged bench.json, an unknown row or a row whose models are gone is one line on stderr,
    exit status 2."""
    from shoal_agents.bench import rebench as refly

    try:
        result = refly(labels, results)
    except (ValueError, OSError) as err:
        print(f"train_suite.py: {' '.join(str(err).split())}", file=sys.stderr)
        raise SystemExit(2) from None
    print(f"re-flew {labels} on {len(result['tasks'])} tasks into {results}")


def plot_curves(results: Path) -> Path | None:
    """``curves.png``: per task, each native baseline's validation slot RMSE against env steps
    (top) and training wall-clock (bottom), one line per training seed, the adaptive SMC's RMSE
    on the same validation seeds dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    runs = []
    for name in ("ppo", "mappo", "bc+ppo"):
        path = results / f"training-{name.replace('+', '')}.json"
        if path.is_file():
            runs += json.loads(path.read_text())["runs"]
    tasks = [t for t in LEARNED_TASKS if any(r["task"] == t for r in runs)]
    if not tasks:
        return None
    colours = {"ppo": "tab:blue", "mappo": "tab:orange", "bc+ppo": "tab:green"}
    fig, axes = plt.subplots(2, len(tasks), figsize=(3.2 * len(tasks), 5.6), squeeze=False)
    for j, task in enumerate(tasks):
        smc = None
        for r in (r for r in runs if r["task"] == task):
            xs = [c["env_steps"] for c in r["curve"]]
            ws = [c["wall_s"] for c in r["curve"]]
            ys = [c["slot_rmse"] if c["slot_rmse"] is not None else math.inf for c in r["curve"]]
            lab = r["baseline"] if r["seed"] == 0 else None
            axes[0, j].plot(xs, ys, color=colours[r["baseline"]], lw=1, alpha=0.8, label=lab)
            axes[1, j].plot(ws, ys, color=colours[r["baseline"]], lw=1, alpha=0.8)
            smc = r["smc_slot_rmse"]
        for ax in axes[:, j]:
            if smc is not None:
                ax.axhline(smc, color="k", ls="--", lw=1)
                ax.axhline(2 * smc, color="k", ls=":", lw=1)
            ax.set_yscale("log")
            ax.grid(alpha=0.3, which="both")
        axes[0, j].set_title(task, fontsize=9)
        axes[0, j].xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:.0f}k"))
        axes[0, j].set_xlabel("env steps", fontsize=8)
        axes[1, j].set_xlabel("training wall-clock (s)", fontsize=8)
    axes[0, 0].set_ylabel("validation slot RMSE (m)")
    axes[1, 0].set_ylabel("validation slot RMSE (m)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Learning curves (validation seeds; dashed: the adaptive SMC, dotted: 2×)",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    path = results / "curves.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _here(path: Path) -> Path:
    path = path.resolve()
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--timesteps", type=int, default=1_000_000,
                   help="follower steps per native run")  # fmt: skip
    p.add_argument("--eval-every", type=int, default=100_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--episodes", type=int, default=20, help="episodes of the BC datasets")
    p.add_argument("--seeds", type=int, default=5, help="training seeds 0 … N−1 per row")
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "suite",
                   help="where the trained models and datasets go")  # fmt: skip
    destination.add_arguments(p, what="the training records, curves and exports")
    p.add_argument("--tasks", nargs="+", default=list(LEARNED_TASKS), choices=LEARNED_TASKS)
    p.add_argument("--baselines", nargs="+", default=list(BASELINES), choices=BASELINES)
    p.add_argument(
        "--export",
        action="store_true",
        help="export the trained models to RESULTS/models/ (ONNX: what bench flies)",
    )
    p.add_argument("--bench", action="store_true", help="then run the bench command")
    p.add_argument("--bench-episodes", type=int, default=20,
                   help="test episodes per task and row (the suite's: 20)")  # fmt: skip
    p.add_argument("--no-train", action="store_true",
                   help="train nothing (--export, --bench: the models in --out)")  # fmt: skip
    p.add_argument("--rebench", nargs="+", metavar="LABEL",
                   help="re-fly these rows of RESULTS/bench.json (no training)")  # fmt: skip
    args = p.parse_args(argv)
    train = not (args.no_train or args.rebench)
    rule = protocol(args.baselines, train)
    if args.bench:  # the bench's episodes are the committed bench.json's
        rule = destination.merged(rule, {"bench_episodes": 20})
    args.results = destination.destination(
        args, "train_suite", committed=RESULTS, protocol=rule, given=args.results
    )
    if args.rebench:
        rebench(args.rebench, args.results)
        return
    args.out.mkdir(parents=True, exist_ok=True)
    args.results.mkdir(parents=True, exist_ok=True)
    trained: dict[str, dict[str, list[int]]] = {}
    for baseline in [] if args.no_train else args.baselines:
        record_path = args.results / f"training-{baseline.replace('+', '')}.json"
        old = json.loads(record_path.read_text())["runs"] if record_path.is_file() else []
        keep = [r for r in old if r["task"] not in args.tasks]  # other tasks' runs stay
        record: dict[str, Any] = {"baseline": baseline, "timesteps": args.timesteps,
                                  "episodes": args.episodes, "runs": keep}  # fmt: skip
        for name in args.tasks:
            for seed in range(args.seeds):
                run = TRAIN[baseline](name, seed, args)
                record["runs"].append(run)
                trained.setdefault(baseline, {}).setdefault(name, []).append(seed)
                record_path.write_text(json.dumps(record, indent=1) + "\n")
                print(f"{name} {baseline} seed {seed}: {run['command_s']:.0f} s", flush=True)
    plot_curves(args.results)
    if args.export:
        written = export_models(args.out, args.results, args.seeds, trained or None)
        print(f"exported {len(written)} models")
    # Paths relative to the checkout where they are in it: bench.json records every row's
    # specs, and the committed one must name the shipped files wherever it is cloned.
    here = _here(args.results)
    models = None if args.export or not trained else args.out.resolve()
    # Nothing trained: the rows are the shipped exports, the destination's if it has any,
    # else the committed ones (a re-bench of the committed models into a scratch folder).
    shipped_from = None if trained or (args.results / "models").is_dir() else _here(RESULTS)
    subset = None if set(args.tasks) == set(LEARNED_TASKS) else args.tasks
    command = bench_suite_command(here, args.seeds, args.bench_episodes, trained=trained or None,
                                  models=models, shipped_from=shipped_from,
                                  tasks=subset)  # fmt: skip
    print(" ".join(["shoal-agents", *command]))
    if args.bench:
        t0 = time.perf_counter()
        subprocess.run([*CLI, *command], check=True, cwd=ROOT)
        print(f"bench: {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
