"""Train a follower policy shared by the learned followers, on Shoal's own SB3 VecEnv.

What a run writes to ``out``: ``model.zip`` (the final model), ``best_model.zip`` (with
``eval_every``: the model of the best evaluation so far, lowest steady-state position RMSE,
EvalCallback-style), ``checkpoints/``, ``tensorboard/`` (SB3's logs, ``rollout/ep_rew_mean``
and ``rollout/ep_len_mean`` from a ``VecMonitor`` among them, and ``eval/*`` with
``eval_every``) and ``config.json`` (everything that reproduces the run).

Every saved model records its task — the scenario, the action mode and the other
``FormationTask`` arguments — in SB3's model data (key ``shoal_agents``), so ``evaluate``,
``leaderboard`` and the evaluations during training fly it on the task it learned.

SB3 trains in whole rollouts: PPO collects ``n_steps`` steps of every sub-env (world envs ×
learned followers) before each update, SAC one step of every sub-env. A request that is not a
whole number of them is rounded up — said before training (a log warning) and reported: the
count in ``config.json`` and on the command line is the number of steps actually trained.
"""

from __future__ import annotations

import inspect
import json
import logging
import math
import time
from pathlib import Path
from typing import Any

import shoal

from shoal_agents.config import read_config
from shoal_agents.evaluation import evaluate, json_safe
from shoal_agents.files import atomic_write
from shoal_agents.policies import MODEL_FORMAT, MODEL_KEY, Policy
from shoal_agents.version import __version__

log = logging.getLogger(__name__)

ALGOS = ("ppo", "sac")
# Config keys that are not the algorithm's own keyword arguments.
CONFIG_KEYS = ("algo", "num_envs", "net_arch")
# Keyword arguments the config may not set (train sets them).
RESERVED = ("self", "policy", "env", "seed", "device", "verbose", "tensorboard_log",
            "policy_kwargs", "_init_setup_model")  # fmt: skip
EVAL_SEED = 10_000  # evaluations during training: world seeds 10000, 10001, …


def load_config(algo: str, path: str | Path | None = None) -> dict[str, Any]:
    """Hyperparameters: the packaged file for ``algo``, or a TOML file of your own. Raises
    ``ValueError`` (one line) for an unreadable or invalid file, a config for another algorithm
    or a key the algorithm does not take."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    cfg, where = read_config(f"{algo}.toml", path)
    if cfg.get("algo", algo) != algo:
        raise ValueError(f"config {where} is for {cfg['algo']!r}, not {algo!r}")
    accepted = algo_kwargs(algo)
    for key in cfg:
        if key not in accepted and key not in CONFIG_KEYS:
            raise ValueError(f"config {where}: unknown key {key!r} for {algo} (accepted: "
                             f"{', '.join(sorted((*accepted, *CONFIG_KEYS)))})")  # fmt: skip
    num_envs = cfg.get("num_envs", 4)
    if not (isinstance(num_envs, int) and num_envs >= 1):
        raise ValueError(f"config {where}: num_envs must be an int ≥ 1, got {num_envs!r}")
    return cfg


def algo_kwargs(algo: str) -> set[str]:
    """The keyword arguments of ``algo``'s SB3 class that a config may set."""
    from stable_baselines3 import PPO, SAC

    cls: Any = {"ppo": PPO, "sac": SAC}[algo]
    return set(inspect.signature(cls).parameters) - set(RESERVED)


def planned_timesteps(algo: str, requested: int, n_envs: int, hyper: dict[str, Any]) -> int:
    """The timesteps SB3 will train for ``requested``: whole PPO rollouts (``n_steps`` ×
    ``n_envs``), or whole vector steps (``n_envs``) for SAC."""
    chunk = int(hyper.get("n_steps", 2048)) * n_envs if algo == "ppo" else n_envs
    return math.ceil(requested / chunk) * chunk


def train(
    *, algo: str, scenario: str, timesteps: int, seed: int, out: Path,
    action_mode: str = "absolute", residual_scale: float | None = None,
    max_episode_steps: int | None = None, config_path: str | Path | None = None,
    eval_every: int = 0, eval_episodes: int = 2, progress: bool = False,
    task_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Train and write ``model.zip``, ``config.json``, TensorBoard logs, checkpoints and (with
    ``eval_every`` > 0) ``best_model.zip``; returns the config.json dict. ``task_kwargs``: more
    ``FormationTask`` arguments (a bench task's environment, the controller state)."""
    if not (isinstance(timesteps, int) and timesteps >= 1):
        raise ValueError(f"timesteps must be an int ≥ 1, got {timesteps!r}")
    if not (isinstance(eval_every, int) and eval_every >= 0):
        raise ValueError(f"eval_every must be an int ≥ 0, got {eval_every!r}")
    cfg = load_config(algo, config_path)
    from shoal.sb3 import FormationVecEnv
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecMonitor

    num_envs = int(cfg.get("num_envs", 4))
    hyper = {k: v for k, v in cfg.items() if k not in CONFIG_KEYS}
    policy_kwargs = {"net_arch": list(cfg.get("net_arch", [64, 64]))}
    task: dict[str, Any] = {"scenario": scenario, "action_mode": action_mode,
                            **(task_kwargs or {})}  # fmt: skip
    if residual_scale is not None:
        task["residual_scale"] = residual_scale
    if max_episode_steps is not None:
        task["max_episode_steps"] = max_episode_steps
    base_env = FormationVecEnv(num_envs=num_envs, **task)  # validates the task (ValueError)
    env = VecMonitor(base_env)  # episode returns and lengths → rollout/ep_rew_mean, ep_len_mean
    planned = planned_timesteps(algo, timesteps, env.num_envs, hyper)
    if planned != timesteps:
        log.warning("%s trains in %s: training %d timesteps for the %d asked", algo.upper(),
                    _unit(algo, env.num_envs, hyper), planned, timesteps)  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    cls = {"ppo": PPO, "sac": SAC}[algo]
    try:
        model = cls("MlpPolicy", env, seed=seed, device="cpu", verbose=0,
                    tensorboard_log=str(out / "tensorboard"), policy_kwargs=policy_kwargs,
                    **hyper)  # fmt: skip
    except (TypeError, AssertionError) as err:
        where = config_path or f"the packaged {algo}.toml"
        raise ValueError(f"config {where}: {str(err).splitlines()[0]}") from None
    record = {"format": MODEL_FORMAT, "algo": algo, "task": task, "seed": seed,
              "shoal_agents_version": __version__,
              "shoal_version": shoal.__version__}  # fmt: skip
    # An attribute of the model is saved in its data by SB3 (and read back by load_policy).
    setattr(model, MODEL_KEY, record)
    history: list[dict[str, float]] = []
    best: dict[str, Any] = {}

    class EvalScore(BaseCallback):
        """Every ``eval_every`` timesteps: the policy on held-out seeds, flown on its task;
        the best (lowest steady-state RMSE, then highest score) saved as best_model.zip."""

        next_eval = eval_every

        def _evaluate(self) -> None:
            model = self.model
            policy = Policy(f"{algo}@{self.num_timesteps}", task=task,
                            act=lambda o: model.predict(o, deterministic=True)[0])  # fmt: skip
            r = evaluate(policy, scenario=scenario, episodes=eval_episodes, seed=EVAL_SEED)
            entry = {"timesteps": self.num_timesteps, "formation_score": r.formation_score,
                     "formation_score_tight": r.formation_score_tight,
                     "position_rmse_ss": r.position_rmse_ss,
                     "max_error_after": r.max_error_after}  # fmt: skip
            history.append(entry)
            for key in ("formation_score", "formation_score_tight", "position_rmse_ss",
                        "max_error_after"):  # fmt: skip
                if math.isfinite(entry[key]):
                    self.logger.record(f"eval/{key}", entry[key])
            rank = (entry["position_rmse_ss"], -entry["formation_score"])
            if not best or rank < best["rank"]:
                best.update(rank=rank, **entry)
                atomic_write(out / "best_model.zip", model.save)
            log.info(
                "evaluation at %d timesteps: steady-state RMSE %.4g m, score %.4f",
                self.num_timesteps,
                entry["position_rmse_ss"],
                entry["formation_score"],
            )

        def _on_step(self) -> bool:
            if eval_every and self.num_timesteps >= self.next_eval:
                self._evaluate()
                while self.next_eval <= self.num_timesteps:
                    self.next_eval += eval_every
            return True

        def _on_training_end(self) -> None:
            if eval_every and (not history or history[-1]["timesteps"] != self.num_timesteps):
                self._evaluate()  # the final model competes for best_model.zip too

    # CheckpointCallback counts calls (one per vector step of env.num_envs timesteps).
    checkpoint_every = max(planned // 4 // env.num_envs, 1)
    callbacks = CallbackList([
        CheckpointCallback(checkpoint_every, str(out / "checkpoints"), name_prefix=algo),
        EvalScore(),
    ])  # fmt: skip
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=callbacks, progress_bar=progress)
    wall = time.perf_counter() - t0
    trained = int(model.num_timesteps)
    record["timesteps"] = trained
    atomic_write(out / "model.zip", model.save)
    reproduce = (f"shoal-agents train --algo {algo} --scenario {scenario} --timesteps "
                 f"{timesteps} --seed {seed} --out {out} --action-mode {action_mode}")  # fmt: skip
    if residual_scale is not None:
        reproduce += f" --residual-scale {residual_scale}"
    if max_episode_steps is not None:
        reproduce += f" --episode-steps {max_episode_steps}"
    if config_path is not None:
        reproduce += f" --config {config_path}"
    if eval_every:
        reproduce += f" --eval-every {eval_every}"
    config = {
        "shoal_version": shoal.__version__,
        "shoal_agents_version": __version__,
        "algo": algo,
        "scenario": scenario,
        "timesteps": trained,
        "timesteps_requested": timesteps,
        "seed": seed,
        "action_mode": action_mode,
        "task": task,
        "sub_envs": env.num_envs,
        "torch_threads": _torch_threads(),
        "hyperparameters": cfg,
        "training_wall_time_s": wall,
        "eval_history": history,
        "best_model": (None if not best else {k: v for k, v in best.items() if k != "rank"}),
        "reproduce": reproduce,
    }
    atomic_write(out / "config.json", json.dumps(json_safe(config), indent=2) + "\n")
    return config


def _unit(algo: str, n_envs: int, hyper: dict[str, Any]) -> str:
    if algo == "ppo":
        n = int(hyper.get("n_steps", 2048))
        return f"whole rollouts of {n_envs} sub-envs × n_steps {n} = {n_envs * n} timesteps"
    return f"whole vector steps of {n_envs} sub-envs"


def _torch_threads() -> int:
    import torch

    return int(torch.get_num_threads())
