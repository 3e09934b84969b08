"""Policies from their names or paths: ``load_policy`` dispatches to the loaders — the analytic
controllers and the baselines here, an SB3 ``model.zip`` here (``read_model_record``: the task
``train`` stored in it), a behaviour-cloned ``.pt`` to ``shoal_agents.bc.load_bc``, an RLlib
checkpoint folder to ``shoal_agents.rllib.load_rllib_policy``. The backends are imported when a
policy of theirs is loaded."""

from __future__ import annotations

import functools
import io
import json
import logging
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from shoal._core import observation_bounds

from shoal_agents.policies import ANALYTIC, BASELINES, MODEL_FORMAT, MODEL_KEY, ActFn, Policy

if TYPE_CHECKING:
    from shoal_agents.cluster import PackedFile

log = logging.getLogger(__name__)

#: The action sizes of the core's actuation modes: thrusters 3, propeller and fins 5 (the
#: thrust and four fins), wrench 6 (checked against every preset by the tests).
ACTION_SIZES = (3, 5, 6)
#: What ``World.observation_extras`` can be: 0, or 1 with an acoustic link (the packet's age).
OBSERVATION_EXTRAS = (0, 1)


@functools.cache
def observation_readings(obs_dim: int) -> tuple[tuple[int, int, bool], ...]:
    """Every (action size, extras, controller state) of a task whose observation has
    ``obs_dim`` values, by the core's layout (``observation_bounds``: ``OBS_BASE`` + A, then
    the packet's age on a link, then ``OBS_CONTROLLER_STATE`` values with the controller
    state). More than one action size may fit: 30 values are 5 actions and the packet's age
    (``ocean``) or 6 actions (``paper_wrench``)."""
    return tuple((a, e, cs) for cs in (False, True) for e in OBSERVATION_EXTRAS
                 for a in ACTION_SIZES
                 if len(observation_bounds(a, e, cs)[0]) == obs_dim)  # fmt: skip


def _action_dim(obs: NDArray[np.float32], action_dim: int | None) -> int:
    """The action size: given (what ``Policy.act_in`` passes: the task's), or read off the
    observation's size where it tells one (``observation_readings``); a ``ValueError`` where it
    does not."""
    if action_dim is not None:
        return action_dim
    n = int(obs.shape[-1])
    sizes = sorted({a for a, _, _ in observation_readings(n)})
    if len(sizes) == 1:
        return sizes[0]
    what = (f"is that of {' or '.join(map(str, sizes))} actions" if sizes
            else "is no Shoal task's")  # fmt: skip
    raise ValueError(f"an observation of {n} values {what}: give the action size "
                     "(load_policy(..., action_dim=A), or policy.act_in(task.action_dim) as "
                     "evaluate does)")  # fmt: skip


def load_policy(spec: str, *, action_dim: int | None = None, seed: int = 0,
                inference_budget: float | None = None) -> Policy:  # fmt: skip
    """A policy from its name: an analytic controller, ``zero``, ``random``, or the path of an
    SB3 ``model.zip`` (PPO or SAC) or of a behaviour-cloned ``.pt``.

    ``zero`` and ``random`` act in ``action_dim`` dimensions; by default in the evaluated
    task's (3 thrusts for ``paper``, 6 wrench components for ``paper_wrench``: evaluation asks
    ``Policy.act_in`` with the task's size); their ``act`` without a size reads it off each
    observation's size where that tells one (``observation_readings``). ``inference_budget``:
    the seconds each inference call of an ``.onnx`` may take (``deploy.inference_budget``).
    Raises ``ValueError`` (one line) for anything else."""
    if not isinstance(spec, str):
        raise TypeError(f"a policy spec is a name or a path (str), got {type(spec).__name__}")
    if spec in ANALYTIC:
        return Policy(spec, controller=spec)
    if spec == "zero":

        def zero_for(dim: int | None) -> ActFn:
            return lambda obs: np.zeros((len(obs), _action_dim(obs, dim)), np.float32)

        return Policy("zero", act=zero_for(action_dim), act_for=zero_for)
    if spec == "random":
        # Re-seeded at each episode from (seed, the episode's world seed): an episode's actions
        # do not depend on the episodes evaluated before it, nor on where it runs.
        rng = [np.random.default_rng(seed)]

        def random_for(dim: int | None) -> ActFn:
            def act(obs: NDArray[np.float32]) -> NDArray[np.float32]:
                shape = (len(obs), _action_dim(obs, dim))
                return rng[0].uniform(-1, 1, shape).astype(np.float32)

            return act

        def reset(episode_seed: int) -> None:
            rng[0] = np.random.default_rng([seed, episode_seed])

        return Policy("random", act=random_for(action_dim), reset=reset, act_for=random_for)
    path = Path(spec)
    if path.is_dir() and (path / "shoal_agents.json").is_file():
        from shoal_agents.rllib import load_rllib_policy

        return load_rllib_policy(path)
    if path.suffix in (".pt", ".zip", ".onnx") and not path.exists():
        raise ValueError(f"unknown policy {spec!r}: no such file")
    if path.suffix == ".pt" and path.is_file():
        return _load_torch(path)
    if path.suffix == ".zip" and path.is_file():
        return _load_sb3(path)
    if path.suffix == ".onnx" and path.is_file():
        from shoal_agents.deploy import load_onnx

        return load_onnx(path, budget_s=inference_budget)
    raise ValueError(
        f"unknown policy {spec!r}: expected one of {', '.join(ANALYTIC + BASELINES)}, "
        "the path of an SB3 model.zip, of an RLlib checkpoint folder (train --backend "
        "rllib), of a behaviour-cloned policy .pt, or of an exported .onnx"
    )


def _load_torch(path: Path) -> Policy:
    """A shoal-agents ``.pt``: behaviour-cloned (``bc``) or the native PPO/MAPPO's, by its
    record's format."""
    from shoal_agents import native_ppo
    from shoal_agents.bc import load_bc, read_torch

    blob = read_torch(path)
    if blob.get("format") == native_ppo.FORMAT:
        return native_ppo.load_native(blob, path)
    return load_bc(path, blob)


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


class UnsafeModelError(ValueError):
    """An SB3 zip holding a pickled object that Shoal does not rebuild itself (it is never
    unpickled)."""


# The entries that SB3 pickles (cloudpickle, base64 in the zip's "data" JSON) in the PPO and
# SAC models that `train` saves. ``_safe_objects`` rebuilds each from its plain JSON fields and
# hands them to SB3's ``load(custom_objects=...)``, which then never unpickles them; a model
# with any other pickled entry is refused. The PyTorch files of the zip (policy.pth,
# *.optimizer.pth, pytorch_variables.pth) are read by SB3 2.9 with ``th.load(...,
# weights_only=True)``: tensors and plain containers only.
_UNUSED_STATE = ("_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer",
                 "ep_success_buffer", "rollout_buffer_class", "replay_buffer_class",
                 "lr_schedule")  # fmt: skip
_POLICY_MODULES = {"PPO": "stable_baselines3.common.policies",
                   "SAC": "stable_baselines3.sac.policies"}  # fmt: skip


class _WrongAlgoError(Exception):
    """The model is the other algorithm's: SB3 is not asked to load it with this one."""


def _model_data(path: Path, blob: bytes) -> dict[str, Any]:
    try:
        with zipfile.ZipFile(io.BytesIO(blob)) as z:
            data = json.loads(z.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise ValueError(f"{path} is not an SB3 model: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} is not an SB3 model: its data is not a JSON object")
    return data


def _floats(text: Any, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """A Box bound from its JSON text: a number, or numpy's printed array (every value)."""
    if not isinstance(text, str) or "..." in text:
        raise ValueError(f"unreadable bound {text!r}")
    values = np.array([float(v) for v in text.replace("[", " ").replace("]", " ").split()])
    if values.size == 1:
        return np.full(shape, values[0])
    if values.size != int(np.prod(shape)):
        raise ValueError(f"bound {text!r} does not have shape {shape}")
    return values.reshape(shape)


def _box(entry: dict[str, Any]) -> Any:
    from gymnasium.spaces import Box

    if entry.get(":type:") != "<class 'gymnasium.spaces.box.Box'>":
        raise ValueError(f"a {entry.get(':type:')} space (only Box spaces are read)")
    shape = tuple(int(n) for n in entry["_shape"])
    dtype = np.dtype(str(entry["dtype"]))
    if dtype.kind != "f":
        raise ValueError(f"a Box space of {dtype} (only floating-point ones are read)")
    low, high = _floats(entry["low"], shape), _floats(entry["high"], shape)
    return Box(low.astype(dtype), high.astype(dtype), shape, dtype.type)


def _schedule(entry: dict[str, Any]) -> Any:
    from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule

    m = re.fullmatch(r"ConstantSchedule\(val=([-+0-9.eE]+)\)", str(entry.get("value_schedule")))
    if entry.get(":type:") != "<class 'stable_baselines3.common.utils.FloatSchedule'>" or not m:
        raise ValueError("a schedule other than a constant one")
    return FloatSchedule(ConstantSchedule(float(m.group(1))))


def _safe_objects(cls: Any, data: dict[str, Any]) -> dict[str, Any]:
    """``custom_objects`` replacing every pickled entry of ``data``, rebuilt without
    unpickling; ``UnsafeModelError`` for an entry that Shoal does not know."""
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

    custom: dict[str, Any] = {}
    for key, entry in data.items():
        if not (isinstance(entry, dict) and ":serialized:" in entry):
            continue
        try:
            if key in ("observation_space", "action_space"):
                custom[key] = _box(entry)
            elif key == "policy_class" and entry.get("__module__") in _POLICY_MODULES.values():
                if entry["__module__"] != _POLICY_MODULES.get(cls.__name__):  # the other algo's
                    raise _WrongAlgoError(f"its policy class is in {entry['__module__']}")
                custom[key] = cls.policy_aliases["MlpPolicy"]
            elif key == "clip_range":
                custom[key] = _schedule(entry)
            elif key == "train_freq":  # (n, unit) of further training: not read to act
                custom[key] = TrainFreq(1, TrainFrequencyUnit.STEP)
            elif key in _UNUSED_STATE:  # training state, rebuilt by SB3 or not used to act
                custom[key] = None
            else:
                raise ValueError(f"a pickled {entry.get(':type:', 'object')}")
        except _WrongAlgoError:
            raise
        except (KeyError, TypeError, ValueError) as err:
            msg = (f"refusing model entry {key!r}: {err}; Shoal loads SB3 models without "
                   "unpickling them, and reads only the PPO and SAC models that shoal-agents "
                   "train saves")  # fmt: skip
            raise UnsafeModelError(msg) from None
    return custom


def _load_sb3(path: Path) -> Policy:
    record = read_model_record(path)
    task, source, algo = _task_of(path, record)
    from stable_baselines3 import PPO, SAC

    classes: dict[str, Any] = {"ppo": PPO, "sac": SAC}
    order: list[Any] = [classes[algo]] if algo in classes else [PPO, SAC]
    model: Any = None
    errors = []
    try:
        blob = path.read_bytes()  # read once: what is checked is what is loaded
    except OSError as err:
        raise ValueError(f"{path} is unreadable: {err.strerror or err}") from None
    for cls in order:
        try:
            custom = _safe_objects(cls, _model_data(path, blob))
            model = cls.load(io.BytesIO(blob), device="cpu", custom_objects=custom)
            break
        except UnsafeModelError:
            raise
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
                  action_dim=int(model.action_space.shape[0]),
                  module=_sb3_module(model))  # fmt: skip


def _sb3_module(model: Any) -> Any:
    """A torch module computing ``model.predict(obs, deterministic=True)`` for a batch: PPO's
    Gaussian mean clipped to the action space, SAC's squashed mean scaled to it (the operations
    SB3 runs, without its distribution objects, which ONNX export does not take)."""
    import torch

    policy = model.policy
    space = model.action_space
    low = torch.as_tensor(space.low, dtype=torch.float32)
    high = torch.as_tensor(space.high, dtype=torch.float32)

    class Deterministic(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.policy = policy

        def forward(self, obs: Any) -> Any:
            p = self.policy
            if hasattr(p, "actor") and hasattr(p.actor, "mu"):  # SAC
                a = p.actor
                latent = a.latent_pi(a.extract_features(obs, a.features_extractor))
                squashed = torch.tanh(a.mu(latent))
                return low + 0.5 * (squashed + 1.0) * (high - low)
            features = p.extract_features(obs, p.pi_features_extractor)
            mean = p.action_net(p.mlp_extractor.forward_actor(features))
            return torch.clamp(mean, low, high)

    return Deterministic().eval()


# ---- policies on other nodes (the Ray backends of leaderboard and bench) ----------------

_on_node: dict[str, Policy] = {}


@dataclass(frozen=True)
class ShippedPolicy:
    """A policy file on its way to another node: its bytes with the files it is read with
    (``cluster.pack_file``: an ``.onnx`` with its contract), the spec it was given as (what
    the node's messages name, not the node's private copy) and, for an ``.onnx``, the
    inference budget resolved where the command runs (its ``--inference-budget`` or
    ``SHOAL_ONNX_BUDGET_S``, not the node's)."""

    packed: PackedFile
    source: str
    inference_budget: float | None = None

    @property
    def key(self) -> str:
        return f"{self.packed.digest}:{self.inference_budget}"


def policy_ref(spec: str | Policy, *, inference_budget: float | None = None) -> tuple[str, Any]:
    """A policy as a task on another node gets it: its name, its model's bytes
    (``ShippedPolicy``: a file, an RLlib checkpoint folder, an ``.onnx`` with its contract), or
    a Python policy object itself (pickled by Ray with cloudpickle). ``inference_budget``: the
    seconds each call of an ``.onnx`` may take (``deploy.inference_budget``, resolved here)."""
    from shoal_agents.cluster import pack_file

    if isinstance(spec, Policy):
        return ("object", spec)
    if spec not in ANALYTIC + BASELINES and Path(spec).exists():
        budget = None
        if Path(spec).suffix == ".onnx":
            from shoal_agents.deploy import inference_budget as budget_of

            budget = budget_of(inference_budget)
        return ("file", ShippedPolicy(pack_file(spec), spec, budget))
    return ("name", spec)


def policy_on_node(ref: tuple[str, Any]) -> tuple[str, Policy]:
    """(a key, the policy) for a ``policy_ref``, loaded once per process. A shipped file is
    unpacked into a private temporary folder for as long as it loads, then removed
    (``cluster.unpacked``): the node keeps the policy, not a copy of its files; its name and
    messages name the spec it was shipped as."""
    kind, value = ref
    if kind == "object":
        return f"object:{value.name}:{id(value)}", value
    key = value if kind == "name" else value.key
    if key not in _on_node:
        _on_node[key] = load_policy(value) if kind == "name" else _load_shipped(value)
    return key, _on_node[key]


def _load_shipped(shipped: ShippedPolicy) -> Policy:
    from shoal_agents.cluster import unpacked

    with unpacked(shipped.packed) as local:
        here, root = str(local), str(local.parent)
        there, beside = shipped.source, str(Path(shipped.source).parent)

        def named(text: str) -> str:  # the node's private copy → the spec it was shipped as
            return text.replace(here, there).replace(root, beside)

        try:
            if local.suffix == ".onnx":
                from shoal_agents.deploy import load_onnx

                policy = load_onnx(local, budget_s=shipped.inference_budget, shown_as=there)
            else:
                policy = load_policy(here)
        except ValueError as err:
            raise ValueError(named(str(err))) from None
    policy.name, policy.task_source = named(policy.name), named(policy.task_source)
    return policy
