"""Train a follower policy shared by the learned followers, on Shoal's own SB3 VecEnv."""

from __future__ import annotations

import json
import time
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import shoal
from shoal.sb3 import FormationVecEnv

from shoal_agents.evaluate import evaluate
from shoal_agents.policies import Policy

ALGOS = ("ppo", "sac")


def load_config(algo: str, path: str | None = None) -> dict[str, Any]:
    """Hyperparameters: the packaged file for `algo`, or a TOML file of your own."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if path is not None:
        return tomllib.loads(Path(path).read_text())
    return tomllib.loads(
        resources.files("shoal_agents").joinpath(f"configs/{algo}.toml").read_text()
    )


def train(
    *, algo: str, scenario: str, timesteps: int, seed: int, out: Path,
    action_mode: str = "absolute", config_path: str | None = None, eval_every: int = 0,
    eval_episodes: int = 2, progress: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """Train and write ``model.zip``, ``config.json``, TensorBoard logs and checkpoints."""
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback

    cfg = load_config(algo, config_path)
    if cfg.get("algo", algo) != algo:
        raise ValueError(f"config {config_path} is for {cfg['algo']!r}, not {algo!r}")
    num_envs = int(cfg.get("num_envs", 4))
    hyper = {k: v for k, v in cfg.items() if k not in ("algo", "num_envs", "net_arch")}
    policy_kwargs = {"net_arch": list(cfg.get("net_arch", [64, 64]))}
    out.mkdir(parents=True, exist_ok=True)
    env = FormationVecEnv(num_envs=num_envs, scenario=scenario, action_mode=action_mode)
    cls = {"ppo": PPO, "sac": SAC}[algo]
    model = cls("MlpPolicy", env, seed=seed, device="cpu", verbose=0,
                tensorboard_log=str(out / "tensorboard"), policy_kwargs=policy_kwargs,
                **hyper)  # fmt: skip
    history: list[dict[str, float]] = []

    class EvalScore(BaseCallback):
        """Every `eval_every` steps: the formation-keeping score on held-out seeds."""

        def _on_step(self) -> bool:
            if eval_every and self.num_timesteps % eval_every < env.num_envs:
                model = self.model
                policy = Policy(
                    f"{algo}@{self.num_timesteps}",
                    act=lambda o: model.predict(o, deterministic=True)[0],
                )
                r = evaluate(policy, scenario=scenario, episodes=eval_episodes, seed=10_000)
                history.append(
                    {"timesteps": self.num_timesteps, "formation_score": r.formation_score}
                )
                self.logger.record("eval/formation_score", r.formation_score)
            return True

    callbacks = CallbackList([
        CheckpointCallback(max(timesteps // 4, 1), str(out / "checkpoints"), name_prefix=algo),
        EvalScore(),
    ])  # fmt: skip
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=callbacks, progress_bar=progress)
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    config = {
        "shoal_version": shoal.__version__,
        "algo": algo,
        "scenario": scenario,
        "timesteps": timesteps,
        "seed": seed,
        "action_mode": action_mode,
        "hyperparameters": cfg,
        "training_wall_time_s": wall,
        "eval_history": history,
        "reproduce": (
            f"shoal-agents train --algo {algo} --scenario {scenario} --timesteps {timesteps} "
            f"--seed {seed} --out {out} --action-mode {action_mode}"
        ),
    }
    (out / "config.json").write_text(json.dumps(config, indent=2, default=float) + "\n")
    return config
