"""Follower policies: the analytic controllers (flown inside the Rust step), trivial baselines,
and learned policies (SB3 ``model.zip``, RLlib checkpoint folders, behaviour-cloned ``.pt``)
acting on the environments' observations.

A learned policy carries the task it was trained on (``Policy.task``: the scenario, the action
mode and the other keyword arguments of ``FormationTask`` that change what an observation or an
action means), read from the saved model itself, so that it is evaluated on the task it learned.
"""

from __future__ import annotations

import json
import logging
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from shoal.formation import OBS_DIM_WITHOUT_ACTION

log = logging.getLogger(__name__)

ANALYTIC = ("adaptive_smc", "adaptive_smc_mpc", "traditional_smc", "pid")
BASELINES = ("zero", "random")
# The FormationTask arguments saved with a learned policy (what it was trained on) ...
TASK_KEYS = ("scenario", "action_mode", "residual_scale", "observation_noise", "leader_delay",
             "max_episode_steps", "start_offset", "path_shift", "flow_speed",
             "disturbance_scale", "model_error")  # fmt: skip
# ... and those that evaluation reuses: what an observation or an action means. The
# randomisation and the episode length are the evaluation's own conditions.
EVAL_TASK_KEYS = ("action_mode", "residual_scale", "observation_noise", "leader_delay")
# The key under which `train` stores the task in SB3's model data (model.zip's "data" file).
MODEL_KEY = "shoal_agents"
MODEL_FORMAT = "shoal-agents.model/1"

ActFn = Callable[[NDArray[np.float32]], NDArray[np.float32]]


@dataclass
class Policy:
    """A follower policy. ``controller`` names an analytic controller flown by the core;
    otherwise ``act`` maps observations (n, obs_dim) to normalised actions (n, A).

    ``task`` holds the ``FormationTask`` arguments a learned policy was trained with
    (``scenario``, ``action_mode`` …; empty for the analytic controllers and baselines) and
    ``task_source`` where they were read from."""

    name: str
    controller: str | None = None
    act: ActFn | None = None
    task: dict[str, Any] = field(default_factory=dict)
    obs_dim: int | None = None
    action_dim: int | None = None
    task_source: str = "none"
    #: Called with each episode's world seed before it starts (a stateful policy's re-seed).
    reset: Callable[[int], None] | None = None

    @property
    def is_analytic(self) -> bool:
        return self.controller is not None

    @property
    def scenario(self) -> str | None:
        """The scenario the policy was trained on, if it records one."""
        scenario = self.task.get("scenario")
        return None if scenario is None else str(scenario)

    def task_kwargs(self) -> dict[str, Any]:
        """The ``FormationTask`` arguments evaluation must use for this policy."""
        return {k: self.task[k] for k in EVAL_TASK_KEYS if self.task.get(k) is not None}

    def check_task(self, obs_dim: int, action_dim: int, scenario: str) -> None:
        """A ``ValueError`` if the policy cannot act in a task of these dimensions."""
        trained = f" (trained on {self.scenario!r})" if self.scenario else ""
        if self.action_dim is not None and self.action_dim != action_dim:
            raise ValueError(f"{self.name} acts in {self.action_dim} dimensions{trained}; "
                             f"scenario {scenario!r} takes {action_dim}")  # fmt: skip
        if self.obs_dim is not None and self.obs_dim != obs_dim:
            raise ValueError(f"{self.name} reads {self.obs_dim} observation values{trained}; "
                             f"scenario {scenario!r} gives {obs_dim}")  # fmt: skip


def _action_dim(obs: NDArray[np.float32], action_dim: int | None) -> int:
    """The action size: given, or read off the observation (24 + A values, see FormationEnv)."""
    return obs.shape[-1] - OBS_DIM_WITHOUT_ACTION if action_dim is None else action_dim


def load_policy(spec: str, *, action_dim: int | None = None, seed: int = 0) -> Policy:
    """A policy from its name: an analytic controller, ``zero``, ``random``, or the path of an
    SB3 ``model.zip`` (PPO or SAC) or of a behaviour-cloned ``.pt``.

    ``zero`` and ``random`` act in ``action_dim`` dimensions; by default in the evaluated
    scenario's (3 thrusts for ``paper``, 6 wrench components for ``paper_wrench``), read off
    each observation. Raises ``ValueError`` (one line) for anything else."""
    if spec in ANALYTIC:
        return Policy(spec, controller=spec)
    if spec == "zero":
        return Policy(
            "zero",
            act=lambda obs: np.zeros((len(obs), _action_dim(obs, action_dim)), np.float32),
        )
    if spec == "random":
        # Re-seeded at each episode from (seed, the episode's world seed): an episode's actions
        # do not depend on the episodes evaluated before it, nor on where it runs.
        rng = [np.random.default_rng(seed)]

        def act(obs: NDArray[np.float32]) -> NDArray[np.float32]:
            shape = (len(obs), _action_dim(obs, action_dim))
            return rng[0].uniform(-1, 1, shape).astype(np.float32)

        def reset(episode_seed: int) -> None:
            rng[0] = np.random.default_rng([seed, episode_seed])

        return Policy("random", act=act, reset=reset)
    path = Path(spec)
    if path.is_dir() and (path / "shoal_agents.json").is_file():
        from shoal_agents.rllib import load_rllib_policy

        return load_rllib_policy(path)
    if path.suffix in (".pt", ".zip") and not path.exists():
        raise ValueError(f"unknown policy {spec!r}: no such file")
    if path.suffix == ".pt" and path.is_file():
        from shoal_agents.bc import load_bc

        return load_bc(path)
    if path.suffix == ".zip" and path.is_file():
        return _load_sb3(path)
    raise ValueError(
        f"unknown policy {spec!r}: expected one of {', '.join(ANALYTIC + BASELINES)}, "
        "the path of an SB3 model.zip, of an RLlib checkpoint folder (train --backend "
        "rllib), or of a behaviour-cloned policy .pt"
    )


def read_model_record(path: Path) -> dict[str, Any] | None:
    """What ``train`` stored in an SB3 ``model.zip`` (its ``MODEL_KEY`` entry of the model
    data: algorithm, task, timesteps), read without torch; None for other zips."""
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise ValueError(f"{path} is not an SB3 model: {err}") from None
    record = data.get(MODEL_KEY)
    return record if isinstance(record, dict) and record.get("format") == MODEL_FORMAT else None


def _task_of(path: Path, record: dict[str, Any] | None) -> tuple[dict[str, Any], str, str | None]:
    """(task, where it came from, algorithm) of a model: its record, else the config.json that
    `train` wrote beside it (older runs), else the default task (with a warning)."""
    if record is not None:
        return dict(record.get("task", {})), "model", record.get("algo")
    sidecar = path.with_name("config.json")
    if sidecar.is_file():
        try:
            cfg = json.loads(sidecar.read_text())
        except (OSError, ValueError):
            cfg = {}
        task = cfg.get("task") or {k: cfg[k] for k in ("scenario", "action_mode") if k in cfg}
        if task:
            return dict(task), str(sidecar), cfg.get("algo")
    log.warning("%s records no task: evaluating it as an absolute-action policy (it was not "
                "saved by shoal-agents train)", path)  # fmt: skip
    return {"action_mode": "absolute"}, "assumed", None


def _load_sb3(path: Path) -> Policy:
    record = read_model_record(path)
    task, source, algo = _task_of(path, record)
    from stable_baselines3 import PPO, SAC

    classes: dict[str, Any] = {"ppo": PPO, "sac": SAC}
    order: list[Any] = [classes[algo]] if algo in classes else [PPO, SAC]
    model: Any = None
    errors = []
    for cls in order:
        try:
            model = cls.load(path, device="cpu")
            break
        except Exception as e:
            errors.append(f"{cls.__name__}: {str(e).splitlines()[0] if str(e) else repr(e)}")
    if model is None:
        raise ValueError(f"{path} is not a PPO or SAC model: {'; '.join(errors)}")

    def act(obs: NDArray[np.float32]) -> NDArray[np.float32]:
        action, _ = model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)

    name = path.stem if path.stem != "model" else str(path)
    return Policy(name, act=act, task=task, task_source=source,
                  obs_dim=int(model.observation_space.shape[0]),
                  action_dim=int(model.action_space.shape[0]))  # fmt: skip
