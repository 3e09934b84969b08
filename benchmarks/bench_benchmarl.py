"""MAPPO and IPPO on Shoal-Bench tasks through BenchMARL's runner, scored by the suite.

Each (algorithm, task, seed) is one BenchMARL ``Experiment`` on
``shoal_agents.benchmarl.ShoalTask`` (BenchMARL's own MAPPO / IPPO and MLP configs, a few
experiment settings changed: ``SETTINGS`` below), its env the batched ``ShoalEnv`` (one
``FormationTask`` of ``on_policy_n_envs_per_worker`` envs). The trained group policy
(``policy_of``: its deterministic action) is then flown by ``shoal_agents.bench`` on the task's
first ``--episodes`` test seeds beside the adaptive SMC, as the suite flies every row
(docs/bench.md): slot RMSE IQM with its 95 % CI, P(better than SMC).

First it measures the env steps/s of the two TorchRL routes under random actions (``rates``):
the batched ``ShoalEnv`` and one PettingZoo env through TorchRL's ``PettingZooWrapper``
(``make_pettingzoo_env``, the route BenchMARL batched in a ``SerialEnv`` before). Writes
``benchmarl.json`` to ``out/bench_benchmarl/`` (``--out``), or with ``--write-results`` at the
committed budget (``PROTOCOL``; ``destination.py``) to ``benchmarks/results/benchmarl/`` and
then rewrites the docs' results blocks (``benchmarks/docs_tables.py``: docs/agents.md's
BenchMARL section).

    python benchmarks/bench_benchmarl.py --write-results   # the documented run
    python benchmarks/bench_benchmarl.py --frames 12800     # a quick look (scratch folder)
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

import destination

ROOT = Path(__file__).resolve().parent.parent
COMMITTED = destination.COMMITTED / "benchmarl"
NAME = "benchmarl.json"
TASKS = ("paper-v1", "paper-noisy-v2")
ALGOS = ("mappo", "ippo")
#: ExperimentConfig settings changed from BenchMARL's defaults (base_experiment.yaml) to the
#: suite's PPO's batch shape (agents/shoal_agents/configs/native_ppo.toml): batches of 8 envs ×
#: 256 control steps (one batched ShoalEnv), 5 passes of 8 minibatches of 256 env steps (512
#: follower samples), learning rate 3·10⁻⁴; evaluations of 4 whole episodes (one batched env of
#: 4), CSV logging only, no checkpoints. The algorithms and the model are BenchMARL's own.
SETTINGS: dict[str, Any] = {
    "on_policy_collected_frames_per_batch": 2048,
    "on_policy_n_envs_per_worker": 8,
    "on_policy_n_minibatch_iters": 5,
    "on_policy_minibatch_size": 256,
    "lr": 3e-4,
    "evaluation_episodes": 4,
    "render": False,
    "loggers": ["csv"],
    "checkpoint_at_end": False,
    "checkpoint_interval": 0,
}
#: Training env steps per run: 74 batches, the suite's learned rows' 151 552 per seed.
FRAMES = 151_552
#: Evaluations (BenchMARL's, training scenario) every this many env steps (37 batches).
EVAL_EVERY = 75_776
#: The committed run's budget (``destination.Protocol``).
PROTOCOL = {"frames": FRAMES, "tasks": TASKS, "algos": ALGOS, "seeds": 1, "episodes": 20}


def experiment_config(frames: int, folder: str) -> Any:
    from benchmarl.experiment import ExperimentConfig

    cfg = ExperimentConfig.get_from_yaml()
    for key, value in SETTINGS.items():
        setattr(cfg, key, value)
    batch = SETTINGS["on_policy_collected_frames_per_batch"]
    frames = max(batch, frames // batch * batch)
    cfg.max_n_frames = frames
    cfg.max_n_iters = None
    every = max(batch, min(EVAL_EVERY, frames) // batch * batch)
    cfg.evaluation_interval = every if frames % every == 0 else frames  # and at the end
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
        curve = [[frames, math.inf if v is None else v] for frames, v in callback.history]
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
        "benchmarl_eval_slot_rmse_curve": curve,
        "benchmarl_eval_slot_rmse": callback.last,
        "benchmarl_mean_return": float(experiment.mean_return),
        "score_s": score_s,
        "slot_rmse": metric(mine, "slot_rmse"),
        "p95_distance": metric(mine, "p95_distance"),
        "ended_early": int(mine["ended_early"]),
        "p_better_than_smc": mine["improvement_over_reference"]["p"],
        "adaptive_smc_slot_rmse": metric(smc, "slot_rmse"),
    }


def rates(task: str, num_envs: int, steps: int, wrapper_steps: int) -> dict[str, Any]:
    """Env steps/s of the two TorchRL routes under random actions (``env.rollout``, episodes
    reset as they end): the batched ``ShoalEnv`` of ``num_envs`` envs, and one PettingZoo env
    through ``PettingZooWrapper`` (BenchMARL's ``SerialEnv`` of them steps each in turn, so
    its rate is at most this)."""
    from shoal_agents.benchmarl import make_env, make_pettingzoo_env

    out: dict[str, Any] = {"task": task, "random_actions": True}
    routes = (("batched", make_env(task, 0, num_envs=num_envs), steps),
              ("pettingzoo_wrapper", make_pettingzoo_env(task, 0), wrapper_steps))  # fmt: skip
    for route, env, n in routes:
        env.rollout(5, break_when_any_done=False)  # warm-up
        t0 = time.perf_counter()
        env.rollout(n, break_when_any_done=False)
        dt = time.perf_counter() - t0
        envs = env.batch_size.numel()
        out[route] = {"num_envs": envs, "steps": n, "env_steps": n * envs, "s": dt,
                      "env_steps_per_s": n * envs / dt}  # fmt: skip
        env.close()
    batched, wrapper = (out[r]["env_steps_per_s"] for r in ("batched", "pettingzoo_wrapper"))
    out["speed_up"] = batched / wrapper
    return out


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
    batch = SETTINGS["on_policy_collected_frames_per_batch"]
    parser.add_argument("--frames", type=int, default=FRAMES,
                        help=f"env steps per run (whole batches of {batch})")  # fmt: skip
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--seed", type=int, default=0, help="the first training seed")
    parser.add_argument("--seeds", type=int, default=1, help="seeds per (algorithm, task)")
    parser.add_argument("--episodes", type=int, default=20, help="test episodes scored")
    parser.add_argument("--rate-steps", type=int, default=400,
                        help="steps of the batched env timed (the wrapper: half)")  # fmt: skip
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="torch's threads (one: two contended with the simulator here, "
                        "2.5× slower a batch)")  # fmt: skip
    destination.add_arguments(parser, "--out", what="benchmarl.json")
    args = parser.parse_args(argv)
    folder = destination.destination(args, "bench_benchmarl", committed=COMMITTED,
                                     protocol=PROTOCOL, given=args.out, flag="--out")  # fmt: skip
    path = folder if folder.suffix == ".json" else folder / NAME
    import torch

    torch.set_num_threads(args.torch_threads)
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
    envs = SETTINGS["on_policy_n_envs_per_worker"]
    rate = rates(args.tasks[0], envs, args.rate_steps, max(10, args.rate_steps // 2))
    print(f"{rate['task']}: env steps/s under random actions: batched ShoalEnv of {envs} "
          f"{rate['batched']['env_steps_per_s']:.0f}, PettingZooWrapper "
          f"{rate['pettingzoo_wrapper']['env_steps_per_s']:.1f} "
          f"({rate['speed_up']:.0f}×)", flush=True)  # fmt: skip
    runs = []
    for task in args.tasks:
        for algo in args.algos:
            for seed in range(args.seed, args.seed + args.seeds):
                run = run_one(algo, task, args.frames, seed, args.episodes)
                runs.append(run)
                print(f"{task:16s} benchmarl-{algo:6s} seed {seed} {run['env_steps']:6d} env "
                      f"steps {run['train_s']:6.0f} s ({run['env_steps_per_s']:.0f}/s)  slot "
                      f"RMSE {_num(run['slot_rmse']['iqm'])} m "
                      f"[{_num(run['slot_rmse']['ci95'][0])}, "
                      f"{_num(run['slot_rmse']['ci95'][1])}]  ended early "
                      f"{run['ended_early']}/{args.episodes}  (SMC "
                      f"{_num(run['adaptive_smc_slot_rmse']['iqm'])} m)", flush=True)  # fmt: skip
    out = {
        "format": "shoal-benchmarl/2",
        "command": "python benchmarks/bench_benchmarl.py " + " ".join(argv or sys.argv[1:]),
        "settings": {
            **SETTINGS,
            "max_n_frames": args.frames,
            "evaluation_every": EVAL_EVERY,
            "torch_threads": args.torch_threads,
            "env": "shoal_agents.benchmarl.ShoalEnv (batched: one FormationTask)",
            "model": "BenchMARL's MlpConfig (mlp.yaml: 256, 256, tanh)",
            "algorithms": "BenchMARL's mappo.yaml and ippo.yaml",
        },
        "episodes": args.episodes,
        "rates": rate,
        "runs": runs,
        "versions": versions(),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    from shoal_agents.evaluation import json_safe

    path.write_text(json.dumps(json_safe(out), indent=2, allow_nan=False) + "\n")
    print(f"wrote {path}")
    if destination.writes_committed(path):
        import docs_tables  # docs/agents.md's BenchMARL blocks follow the file just written

        docs_tables.update()
    return 0


if __name__ == "__main__":
    sys.exit(main())
