"""RLlib multi-agent PPO on the formation task: ``shoal-agents train --backend rllib``.

The learned followers are RLlib agents; one policy (RLModule ``shared``) is shared by all of
them, or one per follower (``policies="per_follower"``: module id = the follower's name). The
followers not learned and the leader are flown by their controllers inside the Rust step.
Env runners (``num_env_runners`` remote actors of 1 CPU each, ``num_envs_per_env_runner`` envs
each) spread over whichever Ray cluster :func:`shoal_agents.cluster.connect` reaches; the
learner runs in the driver process.

Two env routes give the same episodes for the same seeds (tested):

- ``native`` (default): :class:`FormationMultiAgentEnv`, an RLlib ``MultiAgentEnv`` straight
  over ``FormationTask`` (no PettingZoo dicts of infos, no per-agent spaces lookups);
- ``pettingzoo``: RLlib's ``ParallelPettingZooEnv`` over ``shoal.formation_v1.parallel_env``.
  ``benchmarks/bench_ray.py`` measures both.

What a run writes to ``out``: ``checkpoint/`` (the final algorithm, RLlib's
``Algorithm.save_to_path`` layout plus ``shoal_agents.json``: the task and the policy mapping),
``checkpoints/env_steps_N/`` (periodic), ``best_checkpoint/`` (with ``eval_every``: the best
evaluation's), ``metrics.jsonl`` (one line per training iteration — env steps, agent steps,
episode return, throughput — and one per evaluation with the formation score),
``tensorboard/`` (the same numbers) and ``config.json``. ``resume=True`` continues from the
latest checkpoint of ``out`` with the same task.

``evaluate`` and ``leaderboard`` take a checkpoint folder like an SB3 ``model.zip``
(:func:`load_rllib_policy`: the module's deterministic action, the distribution's mean).
"""

from __future__ import annotations

import inspect
import json
import logging
import math
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import shoal
from gymnasium import spaces
from numpy.typing import NDArray
from shoal.formation import FormationTask
from shoal.seeding import next_world_seed

from shoal_agents.cluster import connect, require_ray
from shoal_agents.config import read_config
from shoal_agents.evaluation import evaluate, json_safe
from shoal_agents.files import atomic_write
from shoal_agents.policies import Policy
from shoal_agents.version import __version__

log = logging.getLogger(__name__)

ENV_NAME = "shoal-formation"
RECORD = "shoal_agents.json"
RECORD_FORMAT = "shoal-agents.rllib/1"
SHARED = "shared"
ROUTES = ("native", "pettingzoo")
POLICY_MODES = ("shared", "per_follower")
#: The value function's input: the agent's own observation (independent PPO), or with the
#: PettingZoo global state appended (MAPPO's centralised critic; the policy still acts on the
#: agent's own observation).
CRITICS = ("local", "centralised")
CONFIG_KEYS = ("fcnet_hiddens", "fcnet_activation")  # RLModule model_config, not training()
EVAL_SEED = 10_000  # as SB3 training's evaluations


# ---- the environment ---------------------------------------------------------------------


def _multi_agent_env_base() -> type:
    require_ray()
    try:
        from ray.rllib.env.multi_agent_env import MultiAgentEnv
    except ImportError as err:
        raise ValueError(
            f"the RLlib backend needs ray[rllib] ({err}): pip install 'shoal-agents[ray]'"
        ) from None

    return MultiAgentEnv


def _define_env() -> type:
    """Define the env class on first use: its base, RLlib's ``MultiAgentEnv``, imports Ray and
    torch, which an argument error or ``--help`` should not wait for."""

    class FormationMultiAgentEnv(_multi_agent_env_base()):  # type: ignore[misc]
        """The learned followers of a formation as an RLlib ``MultiAgentEnv``, straight over
        ``FormationTask(num_envs=1)``: observations, actions, rewards and episode ends of
        ``shoal.formation_v1`` (all agents end together), the same episode for the same reset seed.
        ``config``: ``FormationTask`` keyword arguments (``learned`` defaults to every follower)."""

        def __init__(self, config: dict[str, Any] | None = None,
                     critic: str = "local") -> None:  # fmt: skip
            super().__init__()
            kwargs = dict(config or {})
            kwargs.setdefault("learned", "all")
            if critic not in CRITICS:
                raise ValueError(f"critic must be one of {CRITICS}, got {critic!r}")
            self.task = FormationTask(num_envs=1, **kwargs)
            self.centralised = critic == "centralised"
            self.possible_agents = list(self.task.learned)
            self.agents = list(self.possible_agents)
            low, high = self.task.obs_low, self.task.obs_high
            if self.centralised:  # each agent's observation, then the global state
                low = np.concatenate([low, self.task.state_low])
                high = np.concatenate([high, self.task.state_high])
            obs = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
            act = spaces.Box(-1.0, 1.0, (self.task.action_dim,), dtype=np.float32)
            self.observation_spaces = dict.fromkeys(self.possible_agents, obs)
            self.action_spaces = dict.fromkeys(self.possible_agents, act)
            self._rng = np.random.default_rng()

        def reset(
            self, *, seed: int | None = None, options: dict[str, Any] | None = None
        ) -> tuple[dict[str, NDArray[np.float32]], dict[str, dict[str, Any]]]:
            if seed is not None:
                self._rng = np.random.default_rng(seed)
            # The world seed as formation_v1.parallel_env draws it: the same episode.
            self.task.reset([next_world_seed(self._rng)])
            self.agents = list(self.possible_agents)
            obs = self._observations()
            return {a: obs[i] for i, a in enumerate(self.agents)}, {}

        def _observations(self) -> NDArray[np.float32]:
            obs = self.task.observations()[0]
            if not self.centralised:
                return obs
            state = self.task.global_state()[0]
            return np.concatenate([obs, np.broadcast_to(state, (len(obs), len(state)))], axis=1)

        def step(self, action_dict: dict[str, Any]) -> tuple[dict[str, Any], ...]:
            agents = self.agents
            try:
                a = np.stack([np.asarray(action_dict[ag], dtype=np.float64) for ag in agents])
            except KeyError as err:
                raise ValueError(f"actions missing for agent {err.args[0]!r}") from None
            if a.shape != (len(agents), self.task.action_dim):
                raise ValueError(f"each action must have shape ({self.task.action_dim},)")
            self.task.step(np.clip(a, -1.0, 1.0)[None])
            out = self.task.outcome()
            obs = self._observations()
            term, trunc = bool(out["terminated"][0]), bool(out["truncated"][0])
            rewards = out["reward"][0].tolist()
            if term or trunc:
                self.agents = []
            return (
                {ag: obs[i] for i, ag in enumerate(agents)},
                {ag: rewards[i] for i, ag in enumerate(agents)},
                {**dict.fromkeys(agents, term), "__all__": term},
                {**dict.fromkeys(agents, trunc), "__all__": trunc},
                {},
            )

    FormationMultiAgentEnv.__qualname__ = "FormationMultiAgentEnv"  # pickled by reference
    FormationMultiAgentEnv.__module__ = __name__
    return FormationMultiAgentEnv


def _define_critic_module() -> type:
    """MAPPO's RLModule: a Gaussian policy on the agent's own observation (the first
    ``local_obs_dim`` values of its input) and a value function on the whole input (the
    observation and the global state: a centralised, agent-specific critic)."""
    require_ray()
    import torch
    from ray.rllib.core.columns import Columns
    from ray.rllib.core.distribution.torch.torch_distribution import TorchDiagGaussian
    from ray.rllib.core.rl_module.apis import ValueFunctionAPI
    from ray.rllib.core.rl_module.torch import TorchRLModule

    def mlp(inputs: int, hidden: list[int], outputs: int, activation: str) -> Any:
        act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[activation]
        layers: list[Any] = []
        for h in hidden:
            layers += [torch.nn.Linear(inputs, h), act()]
            inputs = h
        layers.append(torch.nn.Linear(inputs, outputs))
        return torch.nn.Sequential(*layers)

    class CentralisedCriticModule(TorchRLModule, ValueFunctionAPI):  # type: ignore[misc]
        def setup(self) -> None:
            cfg = self.model_config
            self.local_dim = int(cfg["local_obs_dim"])
            hidden = list(cfg.get("fcnet_hiddens", [128, 128]))
            activation = cfg.get("fcnet_activation", "tanh")
            actions = int(self.action_space.shape[0])
            self._pi = mlp(self.local_dim, hidden, 2 * actions, activation)
            if not self.inference_only:
                self._vf = mlp(int(self.observation_space.shape[0]), hidden, 1, activation)
            self.action_dist_cls = TorchDiagGaussian

        def _forward(self, batch: dict[str, Any], **kwargs: Any) -> dict[str, Any]:
            local = batch[Columns.OBS][..., : self.local_dim]
            return {Columns.ACTION_DIST_INPUTS: self._pi(local)}

        def compute_values(self, batch: dict[str, Any], embeddings: Any = None) -> Any:
            return self._vf(batch[Columns.OBS]).squeeze(-1)

    CentralisedCriticModule.__qualname__ = "CentralisedCriticModule"  # pickled by reference
    CentralisedCriticModule.__module__ = __name__
    return CentralisedCriticModule


def __getattr__(name: str) -> Any:
    """``FormationMultiAgentEnv`` and ``CentralisedCriticModule``, defined (Ray imported) when
    first asked for."""
    makers = {"FormationMultiAgentEnv": _define_env,
              "CentralisedCriticModule": _define_critic_module}  # fmt: skip
    if name in makers:
        key = f"_class_{name}"
        cls = globals().get(key) or makers[name]()
        globals()[key] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_env(env_config: dict[str, Any]) -> Any:
    """The env creator registered as ``shoal-formation``: ``{"route": "native" |
    "pettingzoo", "task": FormationTask kwargs, "critic": "local" | "centralised"}``."""
    cfg = dict(env_config)
    route = cfg.get("route", "native")
    task = dict(cfg.get("task", {}))
    critic = cfg.get("critic", "local")
    if route == "native":
        return __getattr__("FormationMultiAgentEnv")(task, critic)
    if critic != "local":
        raise ValueError("a centralised critic needs the native env route")
    if route == "pettingzoo":
        from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
        from shoal.formation_v1 import parallel_env

        steps = task.pop("max_episode_steps", None)
        return ParallelPettingZooEnv(parallel_env(max_cycles=steps, **task))
    raise ValueError(f"env route must be one of {ROUTES}, got {route!r}")


def make_pettingzoo_env(env_config: dict[str, Any]) -> Any:
    """An env creator for your own RLlib config over any of Shoal's PettingZoo ids, the
    Shoal-Bench ids included: ``{"id": "shoal/bench-paper-v1", **keyword arguments of
    pettingzoo.make}`` → RLlib's ``ParallelPettingZooEnv``. Registered by your script
    (``register_env("shoal-bench", make_pettingzoo_env)``), it is pickled by reference, so a
    remote env runner imports this module, and with it ``shoal``, whose import registers the
    ids: a creator of your own must ``import shoal`` itself (docs/ray.md)."""
    import pettingzoo
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    cfg = dict(env_config)
    env_id = cfg.pop("id", None)
    if not isinstance(env_id, str):
        raise ValueError(f"env_config needs a PettingZoo id under 'id' (e.g. "
                         f"'shoal/bench-paper-v1'), got {env_id!r}")  # fmt: skip
    return ParallelPettingZooEnv(pettingzoo.make("parallel", env_id, **cfg))


def register_rllib_env() -> None:
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_env)


def map_shared(agent_id: str, episode: Any = None, **kwargs: Any) -> str:
    """Policy mapping: every learned follower → the shared module."""
    return SHARED


def map_per_follower(agent_id: str, episode: Any = None, **kwargs: Any) -> str:
    """Policy mapping: each learned follower → its own module (named after it)."""
    return agent_id


# ---- configuration -----------------------------------------------------------------------


def training_kwargs() -> set[str]:
    """The keyword arguments of ``PPOConfig.training`` (and ``AlgorithmConfig.training``)."""
    from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
    from ray.rllib.algorithms.ppo import PPOConfig

    names = set(inspect.signature(PPOConfig.training).parameters)
    names |= set(inspect.signature(AlgorithmConfig.training).parameters)
    return names - {"self", "kwargs"}


def load_rllib_config(path: str | Path | None = None) -> dict[str, Any]:
    """RLlib PPO hyperparameters: the packaged ``rllib_ppo.toml`` or a TOML of your own (the
    keyword arguments of ``PPOConfig.training`` and the RLModule's ``fcnet_hiddens`` /
    ``fcnet_activation``). ``ValueError`` naming the file and key otherwise."""
    cfg, where = read_config("rllib_ppo.toml", path)
    cfg.pop("algo", None)
    accepted = training_kwargs() | set(CONFIG_KEYS)
    for key in cfg:
        if key not in accepted:
            raise ValueError(f"config {where}: unknown key {key!r} for RLlib PPO (accepted: the "
                             "keyword arguments of PPOConfig.training, fcnet_hiddens, "
                             "fcnet_activation)")  # fmt: skip
    return cfg


def build_config(
    task: dict[str, Any], hyper: dict[str, Any], *, seed: int, num_env_runners: int,
    num_envs_per_env_runner: int, policies: str = "shared", route: str = "native",
    critic: str = "local",
) -> Any:  # fmt: skip
    """The ``PPOConfig`` of a run (no Ray connection needed to build it). ``critic =
    "centralised"``: MAPPO (``CentralisedCriticModule`` on the observation + global state)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    if policies not in POLICY_MODES:
        raise ValueError(f"policies must be one of {POLICY_MODES}, got {policies!r}")
    if route not in ROUTES:
        raise ValueError(f"env route must be one of {ROUTES}, got {route!r}")
    if critic not in CRITICS:
        raise ValueError(f"critic must be one of {CRITICS}, got {critic!r}")
    if critic == "centralised" and route != "native":
        raise ValueError("a centralised critic needs the native env route")
    probe = FormationTask(num_envs=1, **{"learned": "all", **task})  # ValueError early
    agents = list(probe.learned)
    model = {k: hyper[k] for k in CONFIG_KEYS if k in hyper}
    model.setdefault("fcnet_hiddens", [128, 128])
    training = {k: v for k, v in hyper.items() if k not in CONFIG_KEYS}
    if "lambda" in training:  # the TOML may use RLlib's attribute name
        training["lambda_"] = training.pop("lambda")
    module_ids = [SHARED] if policies == "shared" else agents
    mapping = map_shared if policies == "shared" else map_per_follower
    if critic == "centralised":
        cls = __getattr__("CentralisedCriticModule")
        model["local_obs_dim"] = probe.obs_dim
        specs = {m: RLModuleSpec(module_class=cls, model_config=dict(model)) for m in module_ids}
    else:
        specs = {m: RLModuleSpec(model_config=dict(model)) for m in module_ids}
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config={"route": route, "task": task, "critic": critic})
        .multi_agent(policies=set(module_ids), policy_mapping_fn=mapping)
        .env_runners(
            num_env_runners=num_env_runners,
            num_envs_per_env_runner=num_envs_per_env_runner,
            num_cpus_per_env_runner=1,
        )
        .learners(num_learners=0)
        .training(**training)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs=specs))
        .debugging(seed=seed, log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=20)
    )


# ---- training ----------------------------------------------------------------------------


def _act_fn(modules: dict[str, Any], order: list[str], pad: int = 0) -> Any:
    """Deterministic actions (n, A) for observations (n, D), row i acted by ``order[i]``'s
    module (every row by one module when ``order`` has one entry). ``pad``: the width of the
    global state a centralised-critic module's input carries after the observation (zeros here:
    its policy reads the observation only)."""
    import torch

    def one(module: Any, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        if pad:
            obs = np.concatenate([obs, np.zeros((len(obs), pad), np.float32)], axis=1)
        with torch.no_grad():
            out = module.forward_inference({"obs": torch.as_tensor(obs, dtype=torch.float32)})
            dist = module.get_inference_action_dist_cls().from_logits(out["action_dist_inputs"])
            action = dist.to_deterministic().sample().numpy()
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def act(obs: NDArray[np.float32]) -> NDArray[np.float32]:
        obs = np.asarray(obs, dtype=np.float32)
        if len(order) == 1:
            return one(modules[order[0]], obs)
        if len(obs) != len(order):
            raise ValueError(f"this per-follower policy acts for {len(order)} followers "
                             f"({', '.join(order)}), got {len(obs)} observations")  # fmt: skip
        return np.concatenate([one(modules[m], obs[i : i + 1]) for i, m in enumerate(order)])

    return act


def _torch_policy(rl_module: Any, pad: int, action_dim: int) -> Any:
    """``_act_fn`` of one shared module as a plain torch module (obs → action), for export: the
    Gaussian's mean (the first half of the distribution inputs), clipped to [−1, 1]."""
    import torch

    class Deterministic(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.rl_module = rl_module

        def forward(self, obs: Any) -> Any:
            if pad:
                obs = torch.cat([obs, obs.new_zeros((obs.shape[0], pad))], dim=1)
            out = self.rl_module.forward_inference({"obs": obs})["action_dist_inputs"]
            return torch.clamp(out[..., :action_dim], -1.0, 1.0)

    return Deterministic().eval()


def _record(task: dict[str, Any], policies: str, agents: list[str], route: str, seed: int,
            env_steps: int, agent_steps: int, critic: str = "local",
            state_dim: int = 0) -> dict[str, Any]:  # fmt: skip
    return {
        "format": RECORD_FORMAT,
        "algo": "rllib-mappo" if critic == "centralised" else "rllib-ppo",
        "critic": critic,
        "state_dim": state_dim,
        "task": task,
        "policies": policies,
        "agents": agents,
        "modules": [SHARED] if policies == "shared" else agents,
        "env_route": route,
        "seed": seed,
        "env_steps": env_steps,
        "agent_steps": agent_steps,
        "shoal_version": shoal.__version__,
        "shoal_agents_version": __version__,
        "ray_version": require_ray().__version__,
    }


def _save(algo: Any, path: Path, record: dict[str, Any]) -> None:
    """The algorithm's checkpoint at ``path``, replaced whole (written beside it, renamed)."""
    tmp = path.with_name(f".{path.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    algo.save_to_path(str(tmp.resolve()))
    (tmp / RECORD).write_text(json.dumps(record, indent=2) + "\n")
    old = path.with_name(f".{path.name}.old")
    if path.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)


def latest_checkpoint(out: Path) -> Path | None:
    """The checkpoint of ``out`` with the most env steps (final or periodic), if any."""
    found = []
    for c in [out / "checkpoint", *sorted((out / "checkpoints").glob("env_steps_*"))]:
        rec = read_record(c)
        if rec is not None:
            found.append((int(rec.get("env_steps", 0)), c))
    return max(found)[1] if found else None


def read_record(path: Path) -> dict[str, Any] | None:
    """The ``shoal_agents.json`` record of an RLlib checkpoint folder, None if there is none."""
    f = Path(path) / RECORD
    if not f.is_file():
        return None
    try:
        rec = json.loads(f.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{f} is unreadable: {err}") from None
    return rec if isinstance(rec, dict) and rec.get("format") == RECORD_FORMAT else None


def _get(result: dict[str, Any], *keys: str, default: float = math.nan) -> float:
    d: Any = result
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    try:
        return float(d)
    except (TypeError, ValueError):
        return default


def _count(result: dict[str, Any], *keys: str) -> int:
    """An integer count of RLlib's results; 0 when absent or NaN (an iteration in which no
    episode ended reports no episode statistics)."""
    value = _get(result, *keys, default=0.0)
    return int(value) if math.isfinite(value) else 0


def train_rllib(
    *, scenario: str, timesteps: int, seed: int, out: Path, action_mode: str = "absolute",
    residual_scale: float | None = None, max_episode_steps: int | None = None,
    config_path: str | Path | None = None, eval_every: int = 0, eval_episodes: int = 2,
    address: str | None = None, num_env_runners: int = 2, num_envs_per_env_runner: int = 8,
    policies: str = "shared", env_route: str = "native", resume: bool = False,
    checkpoint_every: int | None = None, progress: bool = False,
    stop_score: float | None = None, critic: str = "local",
    task_kwargs: dict[str, Any] | None = None, bench_task: str | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Train RLlib PPO (``critic="centralised"``: MAPPO) for ``timesteps`` env steps (one env
    step = every learned follower acting once; RLlib trains whole iterations, so the count
    reached is reported); returns the
    ``config.json`` dict. See the module docs for what is written. ``stop_score``: stop at the
    first evaluation (``eval_every``) whose formation score reaches it. ``task_kwargs``: more
    ``FormationTask`` arguments (a bench task's environment: its observation version and
    reward, ``bench_task`` its name, which the printed command repeats)."""
    if stop_score is not None and not eval_every:
        raise ValueError("stop_score needs evaluations: set eval_every")
    for name, value, low in (("timesteps", timesteps, 1), ("eval_every", eval_every, 0),
                             ("num_env_runners", num_env_runners, 0),
                             ("num_envs_per_env_runner", num_envs_per_env_runner, 1),
                             ("eval_episodes", eval_episodes, 1)):  # fmt: skip
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
            raise ValueError(f"{name} must be an int ≥ {low}, got {value!r}")
    hyper = load_rllib_config(config_path)
    task: dict[str, Any] = {"scenario": scenario, "action_mode": action_mode,
                            **(task_kwargs or {})}  # fmt: skip
    if residual_scale is not None:
        task["residual_scale"] = residual_scale
    if max_episode_steps is not None:
        task["max_episode_steps"] = max_episode_steps
    out = Path(out)
    start_from = latest_checkpoint(out) if resume else None
    if resume and start_from is None:
        raise ValueError(f"--resume: {out} holds no checkpoint of a shoal-agents RLlib run")
    if start_from is not None:
        rec = read_record(start_from) or {}
        if (rec.get("task") != task or rec.get("policies") != policies
                or rec.get("critic", "local") != critic):  # fmt: skip
            raise ValueError(f"--resume: {start_from} was trained on task {rec.get('task')} "
                             f"with {rec.get('policies')} policies and a "
                             f"{rec.get('critic', 'local')} critic, not {task} with "
                             f"{policies} and {critic}")  # fmt: skip
    elif (out / "checkpoint").exists():
        raise ValueError(f"{out} already holds a trained run: --resume to continue it, or "
                         "another --out")  # fmt: skip
    config = build_config(task, hyper, seed=seed, num_env_runners=num_env_runners,
                          num_envs_per_env_runner=num_envs_per_env_runner,
                          policies=policies, route=env_route, critic=critic)  # fmt: skip
    probe = FormationTask(num_envs=1, **{"learned": "all", **task})
    agents = list(probe.learned)
    state_dim = len(probe.state_low) if critic == "centralised" else 0
    with connect(address) as cluster:
        out.mkdir(parents=True, exist_ok=True)
        register_rllib_env()
        if num_env_runners > cluster.cpus:
            log.warning("%d env runners of 1 CPU on %s: some will wait for a CPU",
                        num_env_runners, cluster.describe())  # fmt: skip
        algo = config.build_algo()
        try:
            return _train_loop(algo, cluster, task, hyper, agents, out, timesteps=timesteps,
                               seed=seed, policies=policies, route=env_route,
                               eval_every=eval_every, eval_episodes=eval_episodes,
                               start_from=start_from, checkpoint_every=checkpoint_every,
                               progress=progress, num_env_runners=num_env_runners,
                               num_envs_per_env_runner=num_envs_per_env_runner,
                               config_path=config_path, stop_score=stop_score,
                               critic=critic, state_dim=state_dim,
                               bench_task=bench_task)  # fmt: skip
        finally:
            algo.stop()


def _train_loop(algo: Any, cluster: Any, task: dict[str, Any], hyper: dict[str, Any],
                agents: list[str], out: Path, *, timesteps: int, seed: int, policies: str,
                route: str, eval_every: int, eval_episodes: int, start_from: Path | None,
                checkpoint_every: int | None, progress: bool, num_env_runners: int,
                num_envs_per_env_runner: int, config_path: str | Path | None,
                stop_score: float | None = None, critic: str = "local",
                state_dim: int = 0, bench_task: str | None = None) -> dict[str, Any]:  # fmt: skip
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    env_steps = agent_steps = 0
    wall_before = 0.0  # wall time of the run being resumed
    history: list[dict[str, Any]] = []
    if start_from is not None:
        algo.restore_from_path(str(start_from.resolve()))
        rec = read_record(start_from) or {}
        env_steps, agent_steps = int(rec.get("env_steps", 0)), int(rec.get("agent_steps", 0))
        old = out / "config.json"
        if old.is_file():
            before = json.loads(old.read_text())
            history = before.get("eval_history", [])
            wall_before = float(before.get("training_wall_time_s", 0.0))
        log.info("resumed from %s at %d env steps", start_from, env_steps)
    modules = [SHARED] if policies == "shared" else agents
    every = checkpoint_every or max(timesteps // 4, 1)
    next_ckpt = (env_steps // every + 1) * every
    next_eval = (env_steps // eval_every + 1) * eval_every if eval_every else math.inf
    best: dict[str, Any] = {}
    for h in history:
        if not best or (h["position_rmse_ss"], -h["formation_score"]) < best["rank"]:
            best = {**h, "rank": (h["position_rmse_ss"], -h["formation_score"])}
    writer = SummaryWriter(str(out / "tensorboard"))
    metrics_file = (out / "metrics.jsonl").open("a")
    node_ids = _runner_nodes(algo)

    def record() -> dict[str, Any]:
        return _record(task, policies, agents, route, seed, env_steps, agent_steps, critic,
                       state_dim)  # fmt: skip

    def evaluate_now() -> dict[str, Any]:
        act = _act_fn({m: algo.get_module(m) for m in modules},
                      [SHARED] if policies == "shared" else agents, state_dim)  # fmt: skip
        policy = Policy(f"rllib@{env_steps}", act=act, task=task)
        r = evaluate(policy, scenario=task["scenario"], episodes=eval_episodes, seed=EVAL_SEED)
        entry = {"env_steps": env_steps, "agent_steps": agent_steps,
                 "formation_score": r.formation_score,
                 "formation_score_tight": r.formation_score_tight,
                 "position_rmse_ss": r.position_rmse_ss, "max_error_after": r.max_error_after,
                 "wall_time_s": time.perf_counter() - t0 + wall_before}  # fmt: skip
        for k in ("formation_score", "formation_score_tight", "position_rmse_ss",
                  "max_error_after"):  # fmt: skip
            if math.isfinite(entry[k]):
                writer.add_scalar(f"eval/{k}", entry[k], env_steps)
        metrics_file.write(json.dumps(json_safe({"eval": entry})) + "\n")
        metrics_file.flush()
        history.append(entry)
        rank = (entry["position_rmse_ss"], -entry["formation_score"])
        if not best or rank < best["rank"]:
            best.update(rank=rank, **entry)
            _save(algo, out / "best_checkpoint", record())
        log.info("evaluation at %d env steps: steady-state RMSE %.4g m, score %.4f", env_steps,
                 entry["position_rmse_ss"], entry["formation_score"])  # fmt: skip
        return entry

    bar = tqdm(total=timesteps, initial=min(env_steps, timesteps), unit="env step",
               desc=f"RLlib PPO on {cluster.describe()}, {num_env_runners} env runners",
               disable=not progress)  # fmt: skip
    t0 = time.perf_counter()
    iteration = 0
    try:
        while env_steps < timesteps:
            result = algo.train()
            iteration += 1
            n_env = _count(result, "env_runners", "num_env_steps_sampled")
            per_agent = result.get("env_runners", {}).get("num_agent_steps_sampled", {}) or {}
            n_agent = int(sum(per_agent.values()))
            env_steps += n_env
            agent_steps += n_agent
            bar.update(min(env_steps, timesteps) - bar.n)
            row = {
                "iteration": iteration,
                "env_steps": env_steps,
                "agent_steps": agent_steps,
                "episode_return_mean": _get(result, "env_runners", "episode_return_mean"),
                "episode_len_mean": _get(result, "env_runners", "episode_len_mean"),
                "episodes": _count(result, "env_runners", "num_episodes"),
                "time_s": time.perf_counter() - t0 + wall_before,
                "iteration_time_s": _get(result, "time_this_iter_s"),
            }
            row["env_steps_per_s"] = n_env / row["iteration_time_s"] if row[
                "iteration_time_s"] > 0 else math.nan  # fmt: skip
            metrics_file.write(json.dumps(json_safe(row)) + "\n")
            metrics_file.flush()
            for k in ("episode_return_mean", "episode_len_mean", "env_steps_per_s"):
                if math.isfinite(row[k]):
                    writer.add_scalar(f"rollout/{k}", row[k], env_steps)
            if env_steps >= next_eval:
                entry = evaluate_now()
                while next_eval <= env_steps:
                    next_eval += eval_every
                if stop_score is not None and entry["formation_score"] >= stop_score:
                    log.info("formation score %.6f ≥ %.6f: stopping", entry["formation_score"],
                             stop_score)  # fmt: skip
                    break
            if env_steps >= next_ckpt and env_steps < timesteps:
                _save(algo, out / "checkpoints" / f"env_steps_{env_steps:09d}", record())
                while next_ckpt <= env_steps:
                    next_ckpt += every
        final_eval = None
        if eval_every:
            done = history and history[-1]["env_steps"] == env_steps
            final_eval = history[-1] if done else evaluate_now()
    finally:
        bar.close()
        writer.close()
        metrics_file.close()
    wall = time.perf_counter() - t0 + wall_before
    _save(algo, out / "checkpoint", record())
    which = f"--task {bench_task}" if bench_task else f"--scenario {task['scenario']}"
    if task.get("controller_state"):
        which += " --controller-state"
    reproduce = (f"shoal-agents train --backend rllib {which} "
                 f"--timesteps {timesteps} --seed {seed} --out {out} --action-mode "
                 f"{task['action_mode']} --num-env-runners {num_env_runners} "
                 f"--num-envs-per-env-runner {num_envs_per_env_runner} --policies "
                 f"{policies} --env-route {route}")  # fmt: skip
    if "residual_scale" in task:
        reproduce += f" --residual-scale {task['residual_scale']}"
    if "max_episode_steps" in task:
        reproduce += f" --episode-steps {task['max_episode_steps']}"
    if config_path is not None:
        reproduce += f" --config {config_path}"
    if eval_every:
        reproduce += f" --eval-every {eval_every} --eval-episodes {eval_episodes}"
    config = {
        "backend": "rllib",
        "shoal_version": shoal.__version__,
        "shoal_agents_version": __version__,
        "ray_version": require_ray().__version__,
        "algo": "ppo",
        "scenario": task["scenario"],
        "task": task,
        "policies": policies,
        "critic": critic,
        "modules": modules,
        "env_route": route,
        "env_steps": env_steps,
        "agent_steps": agent_steps,
        "timesteps": env_steps,
        "timesteps_requested": timesteps,
        "seed": seed,
        "num_env_runners": num_env_runners,
        "num_envs_per_env_runner": num_envs_per_env_runner,
        "env_runner_nodes": node_ids,
        "cluster": {"nodes": cluster.nodes, "cpus": cluster.cpus, "address": cluster.address},
        "hyperparameters": hyper,
        "training_wall_time_s": wall,
        "eval_history": history,
        "final_evaluation": final_eval,
        "stop_score": stop_score,
        "best_checkpoint": None if not best else {k: v for k, v in best.items() if k != "rank"},
        "reproduce": reproduce,
    }
    atomic_write(out / "config.json", json.dumps(json_safe(config), indent=2) + "\n")
    return config


def _runner_nodes(algo: Any) -> list[str]:
    """The Ray node of each remote env runner (the driver's node when there are none)."""
    from shoal_agents.cluster import node_id

    try:
        group = algo.env_runner_group
        if group.num_remote_env_runners() == 0:
            return [node_id()]
        return [str(n) for n in group.foreach_env_runner(lambda r: node_id(),
                                                          local_env_runner=False)]  # fmt: skip
    except Exception as err:  # diagnostics only
        log.debug("env runner nodes unknown: %s", err)
        return []


# ---- checkpoints as policies -------------------------------------------------------------


def load_rllib_policy(path: str | os.PathLike[str]) -> Policy:
    """An RLlib checkpoint folder written by :func:`train_rllib` as a ``Policy`` (its task
    from ``shoal_agents.json``; deterministic actions). ``ValueError`` naming the path
    otherwise. Needs torch and ray[rllib], not a running cluster."""
    p = Path(path)
    rec = read_record(p)
    if rec is None:
        raise ValueError(f"{p} is not an RLlib checkpoint written by shoal-agents train "
                         f"--backend rllib (no {RECORD})")  # fmt: skip
    require_ray()
    from ray.rllib.core.rl_module.rl_module import RLModule

    modules = {}
    quiet = logging.getLogger("ray.rllib")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # RLlib's own deprecation notice on every load
    try:
        for m in rec["modules"]:
            if not (isinstance(m, str) and m.replace("_", "").isalnum()):
                raise ValueError(f"{p}/{RECORD}: module {m!r} is not a module name")
            where = p / "learner_group" / "learner" / "rl_module" / m
            try:
                modules[m] = RLModule.from_checkpoint(str(where.resolve()))
            except Exception as err:
                msg = str(err).splitlines()[0] if str(err) else type(err).__name__
                raise ValueError(f"{p}: cannot load module {m!r} ({msg})") from None
            modules[m].eval()
    finally:
        quiet.setLevel(level)
    order = [SHARED] if rec["policies"] == "shared" else list(rec["agents"])
    some = modules[rec["modules"][0]]
    pad = int(rec.get("state_dim", 0)) if rec.get("critic") == "centralised" else 0
    obs_dim = int(some.observation_space.shape[0]) - pad
    action_dim = int(some.action_space.shape[0])
    name = p.name if p.name not in ("checkpoint", "best_checkpoint") else str(p)
    module = _torch_policy(some, pad, action_dim) if len(order) == 1 else None
    return Policy(name, act=_act_fn(modules, order, pad), task=dict(rec.get("task", {})),
                  module=module,
                  obs_dim=obs_dim, action_dim=action_dim,
                  task_source=str(p / RECORD))  # fmt: skip
