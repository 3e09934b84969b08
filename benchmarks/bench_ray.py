"""Shoal on Ray: ``python benchmarks/bench_ray.py [--part dataset|throughput|curve|all]``.

- ``dataset``: expert-dataset episodes per second with ``dataset --backend ray`` at 1 and 2
  workers (shards at once) on a local Ray of 2 CPUs, in one Ray session (its worker processes
  warmed up first), one episode per shard, the Minari view left out (it is written once, at
  the end, by the driver); the local process-pool backend beside it. Ratio: 2 workers / 1.
- ``throughput``: PPO training throughput in env steps per wall-clock second (an env step =
  both learned followers of ``paper`` acting once): SB3 PPO on Shoal's VecEnv (the packaged
  ppo.toml; its timesteps count agent steps, halved here), and RLlib PPO (the packaged
  rllib_ppo.toml, 2 env runners × 8 envs) by the native ``MultiAgentEnv`` route and by the
  ``ParallelPettingZooEnv`` route, end to end (sampling and learning) and sampling alone.
- ``curve``: an RLlib PPO learning curve on ``paper`` (absolute actions, the packaged
  config): evaluations on held-out seeds every ``--eval-every`` env steps until the formation
  score reaches the adaptive SMC's on the same seeds, or ``--curve-steps`` (2 M) env steps.

Writes ``ray.json`` (each part's numbers, merged into what is there) and ``ray.png`` (the
scaling, the throughputs and the learning curve): into ``benchmarks/results/`` with
``--write-results`` and the committed protocol of the parts run (``PROTOCOL``), then README's and
docs/'s results blocks follow; else into ``--results DIR`` or ``out/bench_ray/``
(``destination.py``). Numbers depend on the machine: the JSON records its CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import destination

#: The committed run's budget per part (``destination.Protocol``).
PROTOCOL = {
    "dataset": {"episodes": 64},
    "throughput": {"iterations": 4},
    "curve": {"curve_steps": 2_000_000, "eval_every": destination.AtMost(100_000)},
}


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def bench_dataset(episodes: int, scratch: Path) -> dict[str, Any]:
    import ray
    from shoal_agents.dataset import generate, generate_ray

    out: dict[str, Any] = {"episodes": episodes, "controller": "adaptive_smc"}
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR")
    try:
        generate_ray("adaptive_smc", 2, 900, scratch / "warm", workers=2, minari_dataset=False,
                     episodes_per_shard=1, progress=False)  # fmt: skip
        for workers in (1, 2):
            t0 = time.perf_counter()
            generate_ray("adaptive_smc", episodes, 0, scratch / f"ray{workers}", workers=workers,
                         episodes_per_shard=1, minari_dataset=False,
                         progress=False)  # fmt: skip
            wall = time.perf_counter() - t0
            out[f"ray_{workers}_workers"] = {"wall_s": wall, "episodes_per_s": episodes / wall}
            print(f"dataset --backend ray, {workers} worker(s): {episodes / wall:.2f} episodes/s")
    finally:
        ray.shutdown()
    for workers in (1, 2):
        t0 = time.perf_counter()
        generate("adaptive_smc", episodes, 0, scratch / f"local{workers}", workers=workers,
                 minari_dataset=False)  # fmt: skip
        wall = time.perf_counter() - t0
        out[f"local_{workers}_workers"] = {"wall_s": wall, "episodes_per_s": episodes / wall}
        print(f"dataset --backend local, {workers} worker(s): {episodes / wall:.2f} episodes/s")
    out["ray_scaling_2_over_1"] = (out["ray_2_workers"]["episodes_per_s"]
                                   / out["ray_1_workers"]["episodes_per_s"])  # fmt: skip
    print(f"Ray scaling, 2 workers / 1: {out['ray_scaling_2_over_1']:.2f}×")
    return out


def _rllib(route: str, iterations: int, scratch: Path) -> dict[str, Any]:
    import ray
    from shoal_agents.rllib import build_config, load_rllib_config, register_rllib_env

    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR")
    try:
        register_rllib_env()
        cfg = build_config({"scenario": "paper", "action_mode": "absolute"},
                           load_rllib_config(), seed=0, num_env_runners=2,
                           num_envs_per_env_runner=8, route=route)  # fmt: skip
        algo = cfg.build_algo()
        try:
            algo.train()  # warm-up: the runners' first episodes, torch's first passes
            steps = sample_s = 0.0
            t0 = time.perf_counter()
            for _ in range(iterations):
                r = algo.train()
                steps += r["env_runners"]["num_env_steps_sampled"]
                sample_s += r["timers"]["env_runner_sampling_timer"]
            wall = time.perf_counter() - t0
        finally:
            algo.stop()
    finally:
        ray.shutdown()
    return {"env_steps": int(steps), "wall_s": wall, "env_steps_per_s": steps / wall,
            "sampling_env_steps_per_s": steps / sample_s}  # fmt: skip


def bench_throughput(iterations: int, scratch: Path) -> dict[str, Any]:
    import torch
    from shoal_agents.train import load_config, planned_timesteps, train

    torch.set_num_threads(1)
    out: dict[str, Any] = {}
    hyper = load_config("ppo")
    sub_envs = int(hyper["num_envs"]) * 2
    rollout = planned_timesteps("ppo", 1, sub_envs, hyper)
    train(algo="ppo", scenario="paper", timesteps=rollout, seed=0, out=scratch / "sb3warm")
    agent_steps = rollout * iterations
    t0 = time.perf_counter()
    cfg = train(algo="ppo", scenario="paper", timesteps=agent_steps, seed=0, out=scratch / "sb3")
    wall = time.perf_counter() - t0
    env_steps = cfg["timesteps"] / 2
    out["sb3_ppo"] = {"env_steps": env_steps, "wall_s": wall, "env_steps_per_s": env_steps / wall,
                      "config": "ppo.toml: 8 envs × 2 followers, n_steps 256"}  # fmt: skip
    print(f"SB3 PPO: {env_steps / wall:.0f} env steps/s end to end")
    for route in ("native", "pettingzoo"):
        r = _rllib(route, iterations, scratch)
        out[f"rllib_ppo_{route}"] = {**r, "config": "rllib_ppo.toml: 2 env runners × 8 envs"}
        print(f"RLlib PPO, {route} route: {r['env_steps_per_s']:.0f} env steps/s end to end, "
              f"{r['sampling_env_steps_per_s']:.0f} sampling")  # fmt: skip
    native = out["rllib_ppo_native"]["env_steps_per_s"]
    out["rllib_native_over_pettingzoo"] = native / out["rllib_ppo_pettingzoo"]["env_steps_per_s"]
    out["rllib_native_over_sb3"] = native / out["sb3_ppo"]["env_steps_per_s"]
    return out


def bench_curve(max_steps: int, eval_every: int, out_dir: Path) -> dict[str, Any]:
    from shoal_agents import evaluate, load_policy
    from shoal_agents.rllib import EVAL_SEED, train_rllib

    smc = evaluate(load_policy("adaptive_smc"), episodes=2, seed=EVAL_SEED)
    print(f"adaptive SMC on the evaluation seeds: formation score {smc.formation_score:.6f}")
    shutil.rmtree(out_dir, ignore_errors=True)
    cfg = train_rllib(scenario="paper", timesteps=max_steps, seed=0, out=out_dir,
                      eval_every=eval_every, eval_episodes=2, num_env_runners=2,
                      num_envs_per_env_runner=8, stop_score=smc.formation_score,
                      progress=True)  # fmt: skip
    hist = cfg["eval_history"]
    reached = next((h for h in hist if h["formation_score"] >= smc.formation_score), None)
    best = max(hist, key=lambda h: h["formation_score"])
    where = "did not reach the SMC's"
    if reached:
        where = (f"reached the SMC's at {reached['env_steps']} env steps, "
                 f"{reached['wall_time_s']:.0f} s")  # fmt: skip
    print(f"best formation score {best['formation_score']:.6f} at {best['env_steps']} env "
          f"steps; {where}")  # fmt: skip
    return {"smc_formation_score": smc.formation_score,
            "smc_formation_score_tight": smc.formation_score_tight,
            "smc_position_rmse_ss": smc.position_rmse_ss, "history": hist,
            "reached": reached, "best": best, "env_steps": cfg["env_steps"],
            "wall_s": cfg["training_wall_time_s"], "run": str(out_dir)}  # fmt: skip


def plot(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    d = results.get("dataset")
    if d:
        names = ["local, 1", "local, 2", "Ray, 1", "Ray, 2"]
        keys = ["local_1_workers", "local_2_workers", "ray_1_workers", "ray_2_workers"]
        axes[0].bar(names, [d[k]["episodes_per_s"] for k in keys],
                    color=["0.6", "0.6", "tab:blue", "tab:blue"])  # fmt: skip
        axes[0].set_ylabel("episodes / s")
        axes[0].set_title(f"expert dataset (Ray 2/1 workers: {d['ray_scaling_2_over_1']:.2f}×)")
    t = results.get("throughput")
    if t:
        names = ["SB3 PPO", "RLlib native", "RLlib PettingZoo"]
        keys = ["sb3_ppo", "rllib_ppo_native", "rllib_ppo_pettingzoo"]
        axes[1].bar(names, [t[k]["env_steps_per_s"] for k in keys], color="tab:green",
                    label="end to end")  # fmt: skip
        sampling = [t[k]["sampling_env_steps_per_s"] for k in keys[1:]]
        axes[1].bar(names[1:], sampling, color="none", edgecolor="k", hatch="//",
                    label="RLlib sampling alone")  # fmt: skip
        axes[1].set_ylabel("env steps / s")
        axes[1].set_title("PPO training throughput, paper")
        axes[1].legend()
    c = results.get("curve")
    if c:
        h = c["history"]
        x = [e["env_steps"] / 1e6 for e in h]
        ax = axes[2]
        ax.semilogy(x, [1 - e["formation_score"] for e in h], "o-", color="tab:blue",
                    label="RLlib PPO: 1 − formation score (ℓ = 1 m)")  # fmt: skip
        ax.axhline(1 - c["smc_formation_score"], color="tab:blue", ls="--",
                   label="adaptive SMC: 1 − score")  # fmt: skip
        ax.semilogy(x, [e["position_rmse_ss"] for e in h], "s-", color="tab:red",
                    label="RLlib PPO: steady-state RMSE (m)")  # fmt: skip
        ax.axhline(c["smc_position_rmse_ss"], color="tab:red", ls="--",
                   label="adaptive SMC: RMSE (m)")  # fmt: skip
        if c.get("reached"):
            ax.axvline(c["reached"]["env_steps"] / 1e6, color="k", lw=0.8)
        ax.set_xlabel("env steps (millions)")
        ax.set_ylabel("lower is better (2 held-out seeds)")
        ax.set_title("RLlib PPO (absolute actions) on paper")
        ax.legend(fontsize=7, loc="upper right")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"Shoal on Ray — {results.get('machine', {}).get('cpu', '')}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=("dataset", "throughput", "curve", "all"),
                        default="all")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=16, help="dataset episodes per run")
    parser.add_argument("--iterations", type=int, default=4, help="timed training iterations")
    parser.add_argument("--curve-steps", type=int, default=2_000_000)
    parser.add_argument("--eval-every", type=int, default=100_000)
    parser.add_argument("--curve-out", type=Path, default=Path("out/bench_rllib_curve"))
    parser.add_argument("--plot-only", action="store_true", help="redraw ray.png from ray.json")
    destination.add_arguments(parser, what="ray.json and ray.png")
    args = parser.parse_args(argv)
    parts = ("dataset", "throughput", "curve") if args.part == "all" else (args.part,)
    protocol = {} if args.plot_only else destination.merged(*(PROTOCOL[p] for p in parts))
    out = destination.destination(args, "bench_ray", protocol=protocol, given=args.results)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "ray.json"
    # Merged into what is there: the destination's file, else (a first scratch run, or
    # --plot-only) the committed one's numbers.
    source = path if path.is_file() else destination.COMMITTED / "ray.json"
    results: dict[str, Any] = json.loads(source.read_text()) if source.is_file() else {}
    if args.plot_only:
        plot(results, out / "ray.png")
        return
    import ray

    results["machine"] = {"cpu": _cpu(), "cpus": os.cpu_count(), "ray": ray.__version__}
    with tempfile.TemporaryDirectory(prefix="shoal-bench-ray-") as tmp:
        scratch = Path(tmp)
        if args.part in ("dataset", "all"):
            results["dataset"] = bench_dataset(args.episodes, scratch)
        if args.part in ("throughput", "all"):
            results["throughput"] = bench_throughput(args.iterations, scratch)
        if args.part in ("curve", "all"):
            results["curve"] = bench_curve(args.curve_steps, args.eval_every, args.curve_out)
    path.write_text(json.dumps(results, indent=2, default=str) + "\n")
    plot(results, out / "ray.png")
    print(f"wrote {path} and {out / 'ray.png'}")
    if destination.writes_committed(out):
        import docs_tables  # README's and docs/'s results blocks follow the file just written

        docs_tables.update()


if __name__ == "__main__":
    main()
