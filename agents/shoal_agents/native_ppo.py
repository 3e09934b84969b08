"""PPO and MAPPO on Shoal's native batched task, in torch — the fast training route.

One ``FormationTask`` of ``num_envs`` worlds steps every learned follower of every world in one
Rust call; the policy acts on all of them in one torch call; there is no per-env Python, no
VecEnv, no SB3 machinery in the loop. One policy is shared by the learned followers (parameter
sharing). What it implements, as the PPO and MAPPO papers practise it (Schulman et al. 2017;
Yu et al. 2022, "The Surprising Effectiveness of PPO in Cooperative Multi-Agent Games"):

- clipped surrogate, generalised advantage estimation, advantages standardised per minibatch,
  several epochs of minibatches over each rollout, gradient-norm clipping, a linearly decayed
  learning rate;
- **input normalisation**: running statistics of the observations (floored standard deviation,
  clipped, ``shoal_agents.mlp``), frozen within a rollout and saved with the policy;
- **value normalisation**: the critic predicts standardised returns (running statistics of the
  targets, PopArt's normalisation without its output rescaling);
- time limits bootstrapped (a truncated episode's last value is V(final observation)), not
  learned as terminal states;
- ``critic = "centralised"`` (MAPPO): the value function reads the world's global state
  (``FormationTask.global_state``: every learned follower's observation and every vehicle's
  true pose and velocity) with the agent's index one-hot — centralised training, the policy
  still acts on its own observation only (decentralised execution).

Episodes are drawn from the training seeds only: world env e's episodes come from the
generator ``numpy.random.default_rng([seed, e])`` (the environments' rule for env seeds:
``reset(seed=s)`` flies world seed ``default_rng(s)``'s first draw); evaluations during
training fly validation seeds of the training range (``VALIDATION_SEEDS``), never test seeds.

The result is a ``.pt`` (``torch.save`` of tensors, numbers, strings, lists and dicts, loaded
with ``weights_only=True``) that records its task; ``load_policy`` reads it like a BC policy.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal_agents.files import atomic_write
from shoal_agents.mlp import CLIP, STD_FLOOR, RunningStats, follower_module, mlp
from shoal_agents.policies import Policy
from shoal_agents.version import versions

log = logging.getLogger(__name__)

FORMAT = "shoal-agents.native-ppo/1"
#: Environment seeds of the evaluations during training: in the training range (0–999 999),
#: disjoint from the episodes training draws only by chance (2⁻⁶³ per draw), never test seeds.
VALIDATION_SEEDS = range(900_000, 900_100)
CRITICS = ("local", "centralised")


@dataclass
class NativeConfig:
    """Hyperparameters of the native PPO (TOML keys of ``native_ppo.toml``)."""

    num_envs: int = 32
    n_steps: int = 128
    epochs: int = 5
    minibatches: int = 4
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    hidden: list[int] = field(default_factory=lambda: [128, 128])
    critic_hidden: list[int] = field(default_factory=lambda: [128, 128])
    log_std_init: float = -0.5
    #: Updates at the start in which only the critic learns (a policy started from behaviour
    #: cloning keeps its actions until its critic knows their values).
    critic_warmup: int = 0
    critic: str = "local"
    obs_norm: bool = True
    value_norm: bool = True
    std_floor: float = STD_FLOOR
    torch_threads: int = 1
    pipeline: bool = False

    @classmethod
    def from_dict(cls, cfg: dict[str, Any], where: str = "config") -> NativeConfig:
        known = {f.name: f for f in fields(cls)}
        for key in cfg:
            if key not in known and key != "algo":
                raise ValueError(f"{where}: unknown key {key!r} for the native PPO (accepted: "
                                 f"{', '.join(sorted(known))})")  # fmt: skip
        c = cls(**{k: v for k, v in cfg.items() if k != "algo"})
        c.check(where)
        return c

    def check(self, where: str = "config") -> None:
        ints = (("num_envs", 1), ("n_steps", 1), ("epochs", 1), ("minibatches", 1),
                ("torch_threads", 1), ("critic_warmup", 0))  # fmt: skip
        for name, low in ints:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{where}: {name} must be an int ≥ {low}, got {v!r}")
        for name in ("learning_rate", "gamma", "gae_lambda", "clip_range", "ent_coef",
                     "vf_coef", "max_grad_norm", "log_std_init", "std_floor"):  # fmt: skip
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{where}: {name} must be a finite number, got {v!r}")
        if not (0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1):
            raise ValueError(f"{where}: gamma must be in (0, 1] and gae_lambda in [0, 1]")
        if self.learning_rate <= 0 or self.clip_range <= 0 or self.std_floor <= 0:
            raise ValueError(f"{where}: learning_rate, clip_range and std_floor must be > 0")
        for name in ("hidden", "critic_hidden"):
            h = getattr(self, name)
            if not (isinstance(h, list) and h and all(isinstance(x, int) and x >= 1 for x in h)):
                raise ValueError(f"{where}: {name} must be a non-empty list of ints ≥ 1")
        if self.critic not in CRITICS:
            raise ValueError(f"{where}: critic must be one of {CRITICS}, got {self.critic!r}")


def load_native_config(path: str | Path | None, critic: str | None = None) -> NativeConfig:
    """The packaged ``native_ppo.toml`` (``native_mappo.toml`` for a centralised critic), or a
    TOML file of your own; ``critic`` overrides the file's."""
    from shoal_agents.config import read_config

    packaged = "native_mappo.toml" if critic == "centralised" else "native_ppo.toml"
    cfg, where = read_config(packaged, path)
    if critic is not None:
        cfg["critic"] = critic
    return NativeConfig.from_dict(cfg, where)


class Agent:
    """The actor (Gaussian: the MLP's mean, a state-independent log std) and the critic."""

    def __init__(
        self, obs_dim: int, act_dim: int, critic_dim: int, cfg: NativeConfig,
        actor: Any = None,
    ) -> None:  # fmt: skip
        import torch

        #: Whether the actor's mean ends in a tanh (a behaviour-cloned start's).
        self.out_tanh = actor is not None
        linears = [m for m in actor if isinstance(m, torch.nn.Linear)] if actor is not None else []
        self.hidden = [m.out_features for m in linears[:-1]] if linears else list(cfg.hidden)
        self.actor = actor if actor is not None else mlp(obs_dim, act_dim, cfg.hidden)
        self.critic = mlp(critic_dim, 1, cfg.critic_hidden)
        self.log_std = torch.nn.Parameter(torch.full((act_dim,), float(cfg.log_std_init)))
        # Orthogonal initialisation, a small last actor layer (the usual PPO practice).
        fresh = [(self.critic, 1.0)] if actor is not None else [(self.actor, 0.01),
                                                                (self.critic, 1.0)]  # fmt: skip
        for net, gain in fresh:
            linears = [m for m in net if isinstance(m, torch.nn.Linear)]
            for i, layer in enumerate(linears):
                torch.nn.init.orthogonal_(layer.weight, math.sqrt(2) if i < len(linears) - 1
                                          else gain)  # fmt: skip
                torch.nn.init.zeros_(layer.bias)

    def parameters(self) -> list[Any]:
        return [*self.actor.parameters(), *self.critic.parameters(), self.log_std]


def _standardise(x: NDArray[Any], stats: RunningStats | None, floor: float) -> NDArray[Any]:
    if stats is None:
        return np.asarray(x, dtype=np.float32)
    z = (np.asarray(x, dtype=np.float64) - stats.mean) / stats.std(floor)
    return np.clip(z, -CLIP, CLIP).astype(np.float32)


@dataclass
class Behaviour:
    """What a rollout is flown with: a copy of the actor, critic, log std and the normalisers
    (frozen for the rollout; the pipelined mode trains the live ones meanwhile)."""

    actor: Any
    critic: Any
    log_std: NDArray[np.float64]
    obs_stats: RunningStats | None
    state_stats: RunningStats | None
    ret_stats: RunningStats | None


class Collector:
    """The batched task and its episodes: flies rollouts of ``n_steps`` control steps of every
    world env with a ``Behaviour`` and returns them with their advantages."""

    def __init__(self, scenario: str, kwargs: dict[str, Any], cfg: NativeConfig, seed: int) -> None:
        from shoal.formation import FormationTask

        self.cfg = cfg
        self.task = FormationTask(scenario=scenario, num_envs=cfg.num_envs, learned="all",
                                  expert=False, **kwargs)  # fmt: skip
        self.rng = np.random.default_rng([seed, 1])  # the actions' exploration noise
        self.env_rngs = [np.random.default_rng([seed, e]) for e in range(cfg.num_envs)]
        t = self.task
        self.central = cfg.critic == "centralised"
        self.state_dim = len(t.state_low)
        self.critic_dim = self.state_dim + t.num_learned if self.central else t.obs_dim
        self.eye = np.eye(t.num_learned, dtype=np.float32)
        t.reset(self._seeds(range(t.num_envs)))
        self.obs = t.observations()
        self.state = t.global_state() if self.central else None
        self.ep_return = np.zeros((t.num_envs, t.num_learned))
        self.returns_done: list[float] = []
        self.env_time = 0.0

    def _seeds(self, envs: Any) -> list[int]:
        from shoal.seeding import next_world_seed

        return [next_world_seed(self.env_rngs[e]) for e in envs]

    def critic_input(
        self, obs: NDArray[Any], state: NDArray[Any] | None, b: Behaviour
    ) -> NDArray[np.float32]:
        if not self.central:
            return _standardise(obs, b.obs_stats, self.cfg.std_floor)
        assert state is not None
        e_, l_ = obs.shape[:2]
        s = _standardise(state, b.state_stats, self.cfg.std_floor)
        return np.concatenate([np.repeat(s[:, None], l_, 1),
                               np.broadcast_to(self.eye, (e_, l_, l_))], -1)  # fmt: skip

    def value(self, x: NDArray[np.float32], b: Behaviour) -> NDArray[np.float64]:
        import torch

        with torch.no_grad():
            v = b.critic(torch.as_tensor(x)).squeeze(-1).numpy().astype(np.float64)
        if b.ret_stats is not None:
            v = v * b.ret_stats.std(1e-8)[0] + b.ret_stats.mean[0]
        return v

    def collect(self, b: Behaviour) -> dict[str, Any]:
        """One rollout: the arrays of ``update`` and the raw observations for the
        normalisers."""
        import torch

        cfg, t = self.cfg, self.task
        e_, l_, a_ = t.num_envs, t.num_learned, t.action_dim
        shape = (cfg.n_steps, e_, l_)
        out = {
            "obs": np.zeros((*shape, t.obs_dim), np.float32),
            "critic": np.zeros((*shape, self.critic_dim), np.float32),
            "act": np.zeros((*shape, a_), np.float32),
            "logp": np.zeros(shape, np.float32),
            "val": np.zeros(shape),
            "rew": np.zeros(shape),
            "done": np.zeros(shape, bool),  # the episode ended after this step
            "raw_obs": np.zeros((*shape, t.obs_dim), np.float32),
            "raw_state": (np.zeros((cfg.n_steps, e_, self.state_dim), np.float32)
                          if self.central else None),
        }  # fmt: skip
        std = np.exp(b.log_std)
        for k in range(cfg.n_steps):
            x = _standardise(self.obs, b.obs_stats, cfg.std_floor)
            c = self.critic_input(self.obs, self.state, b)
            with torch.no_grad():
                mean = b.actor(torch.as_tensor(x)).numpy()
            action = (mean + std * self.rng.standard_normal(mean.shape)).astype(np.float32)
            out["logp"][k] = (-0.5 * ((action - mean) / std) ** 2 - np.log(std)
                              - 0.5 * math.log(2 * math.pi)).sum(-1)  # fmt: skip
            out["obs"][k], out["critic"][k], out["act"][k] = x, c, action
            out["val"][k] = self.value(c, b)
            out["raw_obs"][k] = self.obs
            if self.central:
                out["raw_state"][k] = self.state
            ts = time.perf_counter()
            t.step(np.clip(action, -1.0, 1.0).astype(np.float64))
            self.env_time += time.perf_counter() - ts
            o = t.outcome()
            reward = o["reward"]
            self.ep_return += reward
            ended = o["terminated"] | o["truncated"]
            nxt = t.observations()
            nstate = t.global_state() if self.central else None
            # A time limit is not a terminal state: bootstrap from the final observation.
            trunc = o["truncated"] & ~o["terminated"]
            if trunc.any():
                fin = self.value(self.critic_input(nxt, nstate, b), b)
                reward = reward + cfg.gamma * np.where(trunc[:, None], fin, 0.0)
            out["rew"][k] = reward
            out["done"][k] = np.repeat(ended[:, None], l_, 1)
            if ended.any():
                done_envs = np.flatnonzero(ended)
                self.returns_done += self.ep_return[done_envs].mean(1).tolist()
                self.ep_return[done_envs] = 0.0
                t.reset(self._seeds(done_envs), envs=done_envs.tolist())
                nxt = t.observations()
                nstate = t.global_state() if self.central else None
            self.obs, self.state = nxt, nstate
        # Generalised advantage estimation over the rollout.
        last = self.value(self.critic_input(self.obs, self.state, b), b)
        adv = np.zeros(shape)
        gae = np.zeros((e_, l_))
        for k in reversed(range(cfg.n_steps)):
            nv = last if k == cfg.n_steps - 1 else out["val"][k + 1]
            live = ~out["done"][k]
            delta = out["rew"][k] + cfg.gamma * nv * live - out["val"][k]
            gae = delta + cfg.gamma * cfg.gae_lambda * live * gae
            adv[k] = gae
        out["adv"] = adv
        out["targets"] = adv + out["val"]
        return out


def _behaviour(agent: Agent, obs_stats: Any, state_stats: Any, ret_stats: Any) -> Behaviour:
    """A frozen copy of what the next rollout flies with."""
    import copy

    return Behaviour(copy.deepcopy(agent.actor).eval(), copy.deepcopy(agent.critic).eval(),
                     agent.log_std.detach().numpy().astype(np.float64).copy(),
                     copy.deepcopy(obs_stats), copy.deepcopy(state_stats),
                     copy.deepcopy(ret_stats))  # fmt: skip


def _update(
    agent: Agent, opt: Any, batch: dict[str, Any], cfg: NativeConfig, ret_stats: Any,
    gen: Any, critic_only: bool = False,
) -> None:  # fmt: skip
    """``cfg.epochs`` epochs of ``cfg.minibatches`` minibatches of the clipped PPO loss (the
    value loss alone with ``critic_only``)."""
    import torch

    targets = batch["targets"]
    if ret_stats is not None:
        ret_stats.update(targets.reshape(-1, 1))
        targets = (targets - ret_stats.mean[0]) / ret_stats.std(1e-8)[0]
    n = batch["logp"].size
    tx = torch.as_tensor(batch["obs"].reshape(n, -1))
    tc = torch.as_tensor(batch["critic"].reshape(n, -1))
    ta = torch.as_tensor(batch["act"].reshape(n, -1))
    tlp = torch.as_tensor(batch["logp"].reshape(n))
    tadv = torch.as_tensor(batch["adv"].reshape(n), dtype=torch.float32)
    tret = torch.as_tensor(targets.reshape(n), dtype=torch.float32)
    size = max(1, n // cfg.minibatches)
    half_log_2pi = 0.5 * math.log(2 * math.pi)
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        for i in range(0, n, size):
            idx = perm[i : i + size]
            mean = agent.actor(tx[idx])
            log_std = agent.log_std.expand_as(mean)
            lp = (-0.5 * ((ta[idx] - mean) / log_std.exp()) ** 2 - log_std
                  - half_log_2pi).sum(-1)  # fmt: skip
            ratio = (lp - tlp[idx]).exp()
            a = tadv[idx]
            a = (a - a.mean()) / (a.std() + 1e-8)
            pg = -torch.min(ratio * a, ratio.clamp(1 - cfg.clip_range,
                                                   1 + cfg.clip_range) * a).mean()  # fmt: skip
            v = agent.critic(tc[idx]).squeeze(-1)
            vloss = 0.5 * ((v - tret[idx]) ** 2).mean()
            entropy = (log_std + half_log_2pi + 0.5).sum(-1).mean()
            loss = cfg.vf_coef * vloss
            if not critic_only:
                loss = loss + pg - cfg.ent_coef * entropy
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
            opt.step()


def _collect_into(collector: Collector, behaviour: Behaviour, into: dict[str, Any]) -> None:
    """The pipelined mode's worker: one rollout into ``into``."""
    into.update(collector.collect(behaviour))


def train_native(
    *, scenario: str, timesteps: int, seed: int, out: Path, config: NativeConfig | None = None,
    task_kwargs: dict[str, Any] | None = None, eval_every: int = 0, eval_episodes: int = 5,
    progress: bool = False, init: Path | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Train for ``timesteps`` follower steps (rounded up to whole rollouts) and write the run
    folder ``out``: ``model.pt`` (the policy) and ``config.json`` (the training record, also
    saved in the policy): throughput, the learning curve of the evaluations (slot RMSE on
    validation seeds against follower steps, env steps and wall-clock), the adaptive SMC's
    RMSE on the same seeds and the time each skill level took.

    With ``pipeline`` the next rollout is flown (on the other core: the simulator releases the
    GIL, torch too) while the update trains on the last one; the rollout's policy is then one
    update old, which the clipped ratio of the stored behaviour probabilities accounts for.

    ``init``: a behaviour-cloned ``.pt`` (``shoal-agents bc``) to start the policy from — its
    network is the actor's mean, its standardisation the observation's (frozen), its
    observation settings the task's; the critic starts fresh (``critic_warmup`` updates of it
    alone first)."""
    import threading

    import torch
    from tqdm import tqdm

    cfg = config or NativeConfig()
    cfg.check()
    if not (isinstance(timesteps, int) and timesteps >= 1):
        raise ValueError(f"timesteps must be an int ≥ 1, got {timesteps!r}")
    if not (isinstance(eval_every, int) and eval_every >= 0):
        raise ValueError(f"eval_every must be an int ≥ 0, got {eval_every!r}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} exists and is not a folder (the run folder)")
    kwargs = dict(task_kwargs or {})
    start = _init_actor(init, kwargs) if init is not None else None
    collector = Collector(scenario, kwargs, cfg, seed)
    task = collector.task
    torch.manual_seed(seed)
    torch.set_num_threads(cfg.torch_threads)
    e_, l_, a_ = task.num_envs, task.num_learned, task.action_dim
    central = collector.central
    if start is not None and start[0].shape[0] != task.obs_dim:
        raise ValueError(f"{init} reads {start[0].shape[0]} observation values; this task gives "
                         f"{task.obs_dim}")  # fmt: skip
    agent = Agent(task.obs_dim, a_, collector.critic_dim, cfg,
                  actor=None if start is None else start[2])  # fmt: skip
    opt = torch.optim.Adam(agent.parameters(), lr=cfg.learning_rate, eps=1e-5)
    obs_stats = RunningStats(task.obs_dim) if cfg.obs_norm else None
    if start is not None:
        obs_stats = RunningStats.fixed(start[0], start[1])
    state_stats = RunningStats(collector.state_dim) if (cfg.obs_norm and central) else None
    ret_stats = RunningStats(1) if cfg.value_norm else None
    batch_steps = cfg.n_steps * e_ * l_
    updates = max(1, math.ceil(timesteps / batch_steps))
    trained = updates * batch_steps
    if trained != timesteps:
        log.warning("the native PPO trains in whole rollouts of %d follower steps: training "
                    "%d for the %d asked", batch_steps, trained, timesteps)  # fmt: skip
    record_task = {"scenario": scenario, "action_mode": kwargs.get("action_mode", "absolute"),
                   **{k: v for k, v in kwargs.items() if k != "action_mode"}}  # fmt: skip
    smc = validation_reference(scenario, eval_episodes) if eval_every else None
    curve: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    eval_time = 0.0
    steps_done = 0
    next_eval = eval_every
    bar = tqdm(total=trained, unit="step", desc=f"native {cfg.critic} PPO", disable=not progress)
    gen = torch.Generator().manual_seed(seed)
    batch = collector.collect(_behaviour(agent, obs_stats, state_stats, ret_stats))
    for update in range(updates):
        if cfg.anneal_lr:
            for g in opt.param_groups:
                g["lr"] = cfg.learning_rate * (1.0 - update / updates)
        # The normalisers learn from the rollout just collected (frozen while it was flown).
        if obs_stats is not None:
            obs_stats.update(batch["raw_obs"].reshape(-1, task.obs_dim))
        if state_stats is not None and batch["raw_state"] is not None:
            state_stats.update(batch["raw_state"].reshape(-1, collector.state_dim))
        nxt: dict[str, Any] = {}
        worker = None
        last = update == updates - 1
        if cfg.pipeline and not last:
            # The next rollout flies with a copy of the policy as it is now (before this
            # update), on the other core, while this update trains.
            behaviour = _behaviour(agent, obs_stats, state_stats, ret_stats)
            worker = threading.Thread(target=_collect_into, args=(collector, behaviour, nxt))
            worker.start()
        _update(agent, opt, batch, cfg, ret_stats, gen, critic_only=update < cfg.critic_warmup)
        if worker is not None:
            worker.join()
            batch = nxt
        elif not last:
            batch = collector.collect(_behaviour(agent, obs_stats, state_stats, ret_stats))
        steps_done += batch_steps
        bar.update(batch_steps)
        if eval_every and (steps_done >= next_eval or last):
            while next_eval <= steps_done:
                next_eval += eval_every
            te = time.perf_counter()
            policy = _policy(agent, obs_stats, cfg, task.obs_dim, a_, record_task, "eval")
            rmse = validation_rmse(policy, scenario, eval_episodes)
            eval_time += time.perf_counter() - te
            done = collector.returns_done
            # Wall-clock of training only (the evaluations' own time left out).
            ret = float(np.mean(done[-64:])) if done else None
            curve.append({"timesteps": steps_done, "env_steps": steps_done // l_,
                          "wall_s": time.perf_counter() - t0 - eval_time, "slot_rmse": rmse,
                          "episode_return": ret})  # fmt: skip
            log.info("native PPO at %d steps: validation slot RMSE %.4g m", steps_done, rmse)
    bar.close()
    wall = time.perf_counter() - t0 - eval_time
    done = collector.returns_done
    record = {
        "format": FORMAT, "algo": "mappo" if central else "ppo", "backend": "native",
        "task": record_task, "seed": seed, "timesteps": steps_done,
        "init": None if init is None else str(init),
        "env_steps": steps_done // l_, "learned_followers": l_,
        "config": asdict(cfg), "training_wall_time_s": wall, "env_time_s": collector.env_time,
        "timesteps_per_s": steps_done / wall, "eval_s": eval_time,
        "validation_seeds": [VALIDATION_SEEDS.start, VALIDATION_SEEDS.start + eval_episodes],
        "curve": curve, "smc_slot_rmse": smc,
        "episode_return_last": float(np.mean(done[-64:])) if done else None,
        #: Every finished training episode's return (mean over its followers), in order.
        "episode_returns": [float(x) for x in done],
        "versions": versions(),
    }  # fmt: skip
    record["time_to_skill"] = time_to_skill(curve, smc)
    out.mkdir(parents=True, exist_ok=True)
    save(out / "model.pt", agent, obs_stats, cfg, task.obs_dim, a_, record)
    atomic_write(out / "config.json", json.dumps(_plain(record), indent=1) + "\n")
    return record


def _init_actor(init: Path, kwargs: dict[str, Any]) -> tuple[Any, Any, Any]:
    """(mean, std, network) of a behaviour-cloned ``.pt`` to start from; its observation
    settings go into ``kwargs`` (``ValueError`` if they contradict them)."""
    from shoal_agents.bc import FORMAT as BC_FORMAT
    from shoal_agents.bc import network, read_torch

    blob = read_torch(Path(init))
    if blob.get("format") != BC_FORMAT:
        raise ValueError(f"--init {init}: not a policy saved by shoal-agents bc ({BC_FORMAT})")
    if int(blob.get("frames", 1)) != 1:
        raise ValueError(f"--init {init}: a policy with memory (frames) cannot start a PPO")
    task = blob.get("task", {})
    for key in ("observation_version", "controller_state"):
        if key in task:
            if key in kwargs and kwargs[key] != task[key]:
                raise ValueError(f"--init {init} learned {key} = {task[key]!r}; the task has "
                                 f"{kwargs[key]!r}")  # fmt: skip
            kwargs[key] = task[key]
    if task.get("action_mode", "absolute") != kwargs.get("action_mode", "absolute"):
        raise ValueError(f"--init {init} acts in absolute actions, not "
                         f"{kwargs.get('action_mode')!r}")  # fmt: skip
    return blob["obs_mean"].numpy(), blob["obs_std"].numpy(), network(blob)


def time_to_skill(curve: list[dict[str, Any]], smc: float | None) -> dict[str, Any]:
    """The first evaluation at which the validation slot RMSE is within 2× and 1× of the
    adaptive SMC's on the same seeds: its follower steps, env steps and wall-clock (None if
    never)."""
    outcome: dict[str, Any] = {}
    for label, factor in (("2x", 2.0), ("1x", 1.0)):
        hit = None
        if smc is not None:
            hit = next((c for c in curve if c["slot_rmse"] <= factor * smc), None)
        outcome[label] = (None if hit is None else
                          {k: hit[k] for k in ("timesteps", "env_steps", "wall_s")})  # fmt: skip
    return outcome


def validation_runs(policy: Policy, scenario: str, episodes: int) -> list[float]:
    """Slot RMSE (bench's ``slot_rmse``: every follower, the task's window; ∞ for an episode
    that ended early) of each of the first ``episodes`` validation seeds, flown in batches as
    bench flies test seeds."""
    from shoal.seeding import world_seed

    from shoal_agents.evaluation import EPISODE_BATCH, run_episodes

    seeds = [world_seed(s) for s in list(VALIDATION_SEEDS)[:episodes]]
    values = []
    for i in range(0, len(seeds), EPISODE_BATCH):
        for r in run_episodes(policy, scenario, seeds[i : i + EPISODE_BATCH]):
            values.append(math.inf if r["ended_early"] else r["errors"]["position_rmse_ss"])
    return values


def validation_rmse(policy: Policy, scenario: str, episodes: int) -> float:
    """The IQM of ``validation_runs``: the learning curve's point."""
    from shoal_agents.evaluation import iqm

    return iqm(validation_runs(policy, scenario, episodes))


def validation_reference(scenario: str, episodes: int) -> float:
    """The adaptive SMC's validation slot RMSE (``validation_rmse``) in ``scenario``."""
    return validation_rmse(Policy("adaptive_smc", controller="adaptive_smc"), scenario, episodes)


def _policy(
    agent: Agent, stats: RunningStats | None, cfg: NativeConfig, obs_dim: int, act_dim: int,
    task: dict[str, Any], name: str,
) -> Policy:  # fmt: skip
    """The deterministic policy (the Gaussian's mean, clipped) as a Policy, with its module."""
    import copy

    from shoal_agents.mlp import act_function

    mean = np.zeros(obs_dim) if stats is None else stats.mean
    std = np.ones(obs_dim) if stats is None else stats.std(cfg.std_floor)
    module = follower_module(copy.deepcopy(agent.actor).eval(), mean, std)
    return Policy(name, act=act_function(module), task=dict(task), task_source="model",
                  obs_dim=obs_dim, action_dim=act_dim, module=module)  # fmt: skip


def save(
    path: Path, agent: Agent, stats: RunningStats | None, cfg: NativeConfig, obs_dim: int,
    act_dim: int, record: dict[str, Any],
) -> None:  # fmt: skip
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    mean = np.zeros(obs_dim) if stats is None else stats.mean
    std = np.ones(obs_dim) if stats is None else stats.std(cfg.std_floor)
    blob = {
        "format": FORMAT,
        "actor": agent.actor.state_dict(),
        "log_std": agent.log_std.detach().clone(),
        "hidden": [int(h) for h in agent.hidden],
        "out_tanh": bool(agent.out_tanh),
        "obs_dim": int(obs_dim),
        "act_dim": int(act_dim),
        "obs_mean": torch.tensor(mean, dtype=torch.float64),
        "obs_std": torch.tensor(std, dtype=torch.float64),
        "task": record["task"],
        "record": _plain(record),
    }
    atomic_write(path, lambda f: torch.save(blob, f))


def _plain(x: Any) -> Any:
    """``x`` with tuples as lists and non-finite floats as None (what weights_only loads)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, np.generic):
        return _plain(x.item())
    return x


def load_native(blob: dict[str, Any], path: Path) -> Policy:
    """The policy of a native PPO ``.pt`` (already read by ``torch.load``)."""
    from shoal_agents.mlp import act_function

    net = mlp(int(blob["obs_dim"]), int(blob["act_dim"]), blob["hidden"],
              out_tanh=bool(blob.get("out_tanh", False)))  # fmt: skip
    net.load_state_dict(blob["actor"])
    module = follower_module(net.eval(), blob["obs_mean"].numpy(), blob["obs_std"].numpy())
    rec = blob.get("record", {})
    name = f"{rec.get('algo', 'ppo')}:{path.name}"
    return Policy(name, act=act_function(module), task=dict(blob.get("task", {})),
                  task_source="model", obs_dim=int(blob["obs_dim"]),
                  action_dim=int(blob["act_dim"]), module=module)  # fmt: skip
