"""The fast training route against SB3: end-to-end training throughput and time to skill, on
the same task and machine, in one run.

``python benchmarks/bench_train.py`` trains PPO on ``paper-v1``'s training scenario with
stable-baselines3 (the packaged ``ppo.toml``, Shoal's SB3 VecEnv) and with the native PPO
(``train --backend native``: the packaged ``native_ppo.toml``, and ``native_fast.toml``, the
fast route: 64 worlds, two minibatches, the pipelined collection), interleaved, ``--rounds``
times each for ``--timesteps`` follower steps without evaluations (throughput: follower steps
per second of training, env included), then once each for ``--learn-timesteps`` with
evaluations on the validation seeds every ``--eval-every`` steps (time to 2× and 1× the
adaptive SMC's validation slot RMSE: skill per wall-clock). Writes ``train.json`` and
``train.png``: into ``benchmarks/results/`` with ``--write-results`` and the committed protocol
(``PROTOCOL``: ``--timesteps 100000 --rounds 2 --learn-timesteps 300000 --eval-every 75000``,
every route), else into ``--out DIR`` or ``out/bench_train/`` (``destination.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import destination
import shoal.tasks
from shoal_agents.native_ppo import (
    VALIDATION_SEEDS,
    load_native_config,
    time_to_skill,
    train_native,
    validation_reference,
    validation_rmse,
)
from shoal_agents.policies import Policy

ROOT = Path(__file__).resolve().parent.parent
TASK = "paper-v1"


def sb3_run(timesteps: int, seed: int, eval_every: int = 0, episodes: int = 5) -> dict[str, Any]:
    """SB3 PPO with the packaged config on the task; with ``eval_every``, the validation curve
    (the evaluations' own time left out of the wall-clock)."""
    from shoal.sb3 import FormationVecEnv
    from shoal_agents.train import CONFIG_KEYS, load_config
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    task = shoal.tasks.get(TASK)
    cfg = load_config("ppo")
    hyper = {k: v for k, v in cfg.items() if k not in CONFIG_KEYS}
    env = FormationVecEnv(num_envs=int(cfg["num_envs"]), scenario=task.scenario, **task.kwargs)
    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0,
                policy_kwargs={"net_arch": list(cfg["net_arch"])}, **hyper)  # fmt: skip
    curve: list[dict[str, Any]] = []
    clock = {"t0": 0.0, "eval": 0.0, "next": eval_every}

    class Curve(BaseCallback):
        def _on_step(self) -> bool:
            if eval_every and self.num_timesteps >= clock["next"]:
                clock["next"] += eval_every
                te = time.perf_counter()
                model_ = self.model
                policy = Policy("sb3", task={"scenario": task.scenario, **task.kwargs},
                                act=lambda o: model_.predict(o, deterministic=True)[0])  # fmt: skip
                rmse = validation_rmse(policy, task.scenario, episodes)
                clock["eval"] += time.perf_counter() - te
                curve.append({"timesteps": self.num_timesteps,
                              "env_steps": self.num_timesteps // 2,
                              "wall_s": time.perf_counter() - clock["t0"] - clock["eval"],
                              "slot_rmse": rmse})  # fmt: skip
            return True

    clock["t0"] = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=Curve())
    wall = time.perf_counter() - clock["t0"] - clock["eval"]
    return {"timesteps": int(model.num_timesteps), "wall_s": wall,
            "timesteps_per_s": model.num_timesteps / wall, "curve": curve}  # fmt: skip


def native_run(timesteps: int, seed: int, config: str | None, eval_every: int = 0,
               episodes: int = 5) -> dict[str, Any]:  # fmt: skip
    """The native PPO with a packaged config (``None``: native_ppo.toml)."""
    task = shoal.tasks.get(TASK)
    path = None if config is None else CONFIGS / config
    cfg = load_native_config(path)
    with tempfile.TemporaryDirectory() as tmp:
        r = train_native(scenario=task.scenario, timesteps=timesteps, seed=seed, out=Path(tmp),
                         config=cfg, task_kwargs=dict(task.kwargs), eval_every=eval_every,
                         eval_episodes=episodes)  # fmt: skip
    return {"timesteps": r["timesteps"], "wall_s": r["training_wall_time_s"],
            "timesteps_per_s": r["timesteps_per_s"], "curve": r["curve"]}  # fmt: skip


CONFIGS = ROOT / "agents" / "shoal_agents" / "configs"
ROUTES = {
    "sb3": lambda n, s, e=0, k=5: sb3_run(n, s, e, k),
    "native": lambda n, s, e=0, k=5: native_run(n, s, None, e, k),
    "native-fast": lambda n, s, e=0, k=5: native_run(n, s, "native_fast.toml", e, k),
}


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    routes = list(result["throughput"])
    rates = [result["throughput"][r]["best"] for r in routes]
    a.barh(routes, rates, color=["tab:gray", "tab:blue", "tab:green"][: len(routes)])
    for i, v in enumerate(rates):
        a.text(v, i, f" {v:,.0f}", va="center", fontsize=8)
    a.set_xlabel("follower steps / s of training (env included)")
    a.set_title(f"PPO on {TASK}: throughput (best of {result['rounds']})", fontsize=9)
    smc = result["smc_slot_rmse"]
    for route, run in result["learning"].items():
        xs = [c["wall_s"] for c in run["curve"]]
        ys = [c["slot_rmse"] if c["slot_rmse"] is not None else math.inf for c in run["curve"]]
        b.plot(xs, ys, marker="o", ms=3, label=route)
    b.axhline(smc, color="k", ls="--", lw=1, label="adaptive SMC")
    b.axhline(2 * smc, color="k", ls=":", lw=1, label="2× SMC")
    b.set_yscale("log")
    b.set_xlabel("training wall-clock (s)")
    b.set_ylabel("validation slot RMSE (m)")
    b.set_title("time to skill", fontsize=9)
    b.legend(fontsize=7)
    b.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: The committed run's budget (``destination.Protocol``; docs/bench.md's command).
PROTOCOL = {"timesteps": 100_000, "rounds": 2, "learn_timesteps": 300_000, "eval_episodes": 5,
            "routes": tuple(ROUTES)}  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--timesteps", type=int, default=200_000)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--learn-timesteps", type=int, default=1_000_000)
    p.add_argument("--eval-every", type=int, default=100_000)
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--routes", nargs="+", default=list(ROUTES), choices=list(ROUTES))
    destination.add_arguments(p, flag="--out", what="train.json and train.png")
    args = p.parse_args(argv)
    args.out = destination.destination(args, "bench_train", protocol=PROTOCOL, given=args.out,
                                       flag="--out")  # fmt: skip
    import torch

    torch.set_num_threads(1)
    through: dict[str, list[float]] = {r: [] for r in args.routes}
    for k in range(args.rounds):  # interleaved: the machine's drift hits every route alike
        for route in args.routes:
            r = ROUTES[route](args.timesteps, k)
            through[route].append(r["timesteps_per_s"])
            print(f"round {k} {route}: {r['timesteps_per_s']:,.0f} follower steps/s", flush=True)
    smc = validation_reference(shoal.tasks.get(TASK).scenario, args.eval_episodes)
    learning = {}
    for route in args.routes:
        r = ROUTES[route](args.learn_timesteps, 0, args.eval_every, args.eval_episodes)
        r["time_to_skill"] = time_to_skill(r["curve"], smc)
        learning[route] = r
        print(f"{route}: time to skill {r['time_to_skill']}", flush=True)
    best = {r: max(v) for r, v in through.items()}
    result = {
        "task": TASK, "machine": {"platform": platform.platform(),
                                  "processor": platform.processor() or platform.machine()},
        "rounds": args.rounds, "timesteps": args.timesteps,
        "throughput": {r: {"rounds": v, "best": best[r]} for r, v in through.items()},
        "ratio_over_sb3": {r: best[r] / best["sb3"] for r in best if "sb3" in best},
        "learning": learning, "smc_slot_rmse": smc,
        "validation_seeds": [VALIDATION_SEEDS.start, VALIDATION_SEEDS.start + args.eval_episodes],
    }  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "train.json").write_text(json.dumps(result, indent=1) + "\n")
    plot(result, args.out / "train.png")
    print(json.dumps(result["ratio_over_sb3"]))


if __name__ == "__main__":
    main()
