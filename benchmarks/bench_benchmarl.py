"""MAPPO and IPPO on Shoal-Bench tasks through BenchMARL's runner, scored by the suite.

Each (algorithm, task) is one BenchMARL ``Experiment`` on ``shoal_agents.benchmarl.ShoalTask``
(BenchMARL's own MAPPO / IPPO and MLP configs, a few settings changed for a budget of minutes:
``SETTINGS`` below), one seed. The trained group policy (``policy_of``: its deterministic
action) is then flown by ``shoal_agents.bench`` on the task's first ``--episodes`` test seeds
beside the adaptive SMC, as the suite flies every row (docs/bench.md): slot RMSE IQM with its
95 % CI, P(better than SMC). Writes ``benchmarks/results/benchmarl/benchmarl.json`` and
prints a table; ``benchmarks/docs_tables.py`` renders docs/agents.md's BenchMARL section from
it and from the suite's results.

    python benchmarks/bench_benchmarl.py                # the documented run (~25 min, 2 cores)
    python benchmarks/bench_benchmarl.py --frames 2400   # a quick look
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "benchmarks" / "results" / "benchmarl" / "benchmarl.json"
TASKS = ("paper-v1", "paper-noisy-v2")
ALGOS = ("mappo", "ippo")
#: ExperimentConfig settings changed from BenchMARL's defaults (base_experiment.yaml): a batch
#: of two full episodes (two envs of 1200 control steps), a learning rate for a short run, one
#: evaluation episode at the end, CSV logging only, no checkpoints.
SETTINGS: dict[str, Any] = {
    "on_policy_collected_frames_per_batch": 2400,
    "on_policy_n_envs_per_worker": 2,
    "on_policy_n_minibatch_iters": 10,
    "on_policy_minibatch_size": 600,
    "lr": 3e-4,
    "evaluation_episodes": 1,
    "render": False,
    "loggers": ["csv"],
    "checkpoint_at_end": False,
    "checkpoint_interval": 0,
}


def experiment_config(frames: int, folder: str) -> Any:
    from benchmarl.experiment import ExperimentConfig

    cfg = ExperimentConfig.get_from_yaml()
    for key, value in SETTINGS.items():
        setattr(cfg, key, value)
    batch = SETTINGS["on_policy_collected_frames_per_batch"]
    frames = max(batch, frames // batch * batch)
    cfg.max_n_frames = frames
    cfg.max_n_iters = None
    cfg.evaluation_interval = frames  # one evaluation, at the end
    cfg.save_folder = folder
    return cfg


def run_one(algo: str, task: str, frames: int, seed: int, episodes: int) -> dict[str, Any]:
    """Train ``algo`` on ``task`` through BenchMARL, then score it as the suite does."""
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import MlpConfig
    from shoal_agents.bench import bench
    from shoal_agents.benchmarl import ShoalTask, SlotRmseCallback, policy_of

    algorithm = {"mappo": MappoConfig, "ippo": IppoConfig}[algo].get_from_yaml()
    member = ShoalTask[task.upper().replace("-", "_")]
    with tempfile.TemporaryDirectory() as folder:
        cfg = experiment_config(frames, folder)
        callback = SlotRmseCallback()
        t0 = time.perf_counter()
        experiment = Experiment(task=member.get_task(), algorithm_config=algorithm,
                                model_config=MlpConfig.get_from_yaml(), seed=seed, config=cfg,
                                callbacks=[callback])  # fmt: skip
        experiment.run()
        train_s = time.perf_counter() - t0
        act = policy_of(experiment)
        label = f"benchmarl-{algo}"
        t0 = time.perf_counter()
        result = bench([task], ["adaptive_smc", (label, act)], Path(folder) / "bench",
                       episodes=episodes, progress=False)  # fmt: skip
        score_s = time.perf_counter() - t0
        frames_done = int(experiment.total_frames)
    cells = result["results"][task]
    mine, smc = cells[label], cells["adaptive_smc"]

    def metric(cell: dict[str, Any], key: str) -> dict[str, Any]:
        return {"iqm": cell[key]["iqm"], "ci95": list(cell[key]["ci95"])}

    return {
        "algo": algo,
        "task": task,
        "seed": seed,
        "env_steps": frames_done,
        "agent_steps": frames_done * result["tasks"][task]["followers"],
        "train_s": train_s,
        "env_steps_per_s": frames_done / train_s,
        "benchmarl_eval_slot_rmse": callback.last,
        "benchmarl_mean_return": float(experiment.mean_return),
        "score_s": score_s,
        "slot_rmse": metric(mine, "slot_rmse"),
        "p95_distance": metric(mine, "p95_distance"),
        "ended_early": int(mine["ended_early"]),
        "p_better_than_smc": mine["improvement_over_reference"]["p"],
        "adaptive_smc_slot_rmse": metric(smc, "slot_rmse"),
    }


def versions() -> dict[str, str]:
    import benchmarl
    import tensordict
    import torch
    import torchrl

    return {"python": platform.python_version(), "benchmarl": benchmarl.__version__,
            "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
            "torch": torch.__version__}  # fmt: skip


def _num(x: float | None) -> str:
    return "∞" if x is None or not math.isfinite(x) else f"{x:.4g}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument(
        "--frames",
        type=int,
        default=4800,
        help="env steps of training per run (whole batches of 2400)",
    )
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=20, help="test episodes scored")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    runs = []
    for task in args.tasks:
        for algo in args.algos:
            run = run_one(algo, task, args.frames, args.seed, args.episodes)
            runs.append(run)
            print(f"{task:16s} benchmarl-{algo:6s} {run['env_steps']:6d} env steps "
                  f"{run['train_s']:6.0f} s  slot RMSE {_num(run['slot_rmse']['iqm'])} m "
                  f"[{_num(run['slot_rmse']['ci95'][0])}, {_num(run['slot_rmse']['ci95'][1])}]"
                  f"  ended early {run['ended_early']}/{args.episodes}  (SMC "
                  f"{_num(run['adaptive_smc_slot_rmse']['iqm'])} m)", flush=True)  # fmt: skip
    out = {
        "format": "shoal-benchmarl/1",
        "command": "python benchmarks/bench_benchmarl.py " + " ".join(argv or sys.argv[1:]),
        "settings": {
            **SETTINGS,
            "max_n_frames": args.frames,
            "model": "BenchMARL's MlpConfig (mlp.yaml: 256, 256, tanh)",
            "algorithms": "BenchMARL's mappo.yaml and ippo.yaml",
        },
        "episodes": args.episodes,
        "runs": runs,
        "versions": versions(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from shoal_agents.evaluation import json_safe

    args.out.write_text(json.dumps(json_safe(out), indent=2, allow_nan=False) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
