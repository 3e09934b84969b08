"""Policies for deployment: ONNX files and their observation/action contract (docs/bench.md).

``export_onnx(policy, out)`` writes ``out`` (one self-contained ONNX model, by
``torch.onnx.export``, weights inside: input ``observation`` (n, obs_dim) float32, output
``action`` (n, A) float32, the normalised action in [−1, 1] that the environments take; a
policy with memory has a second input ``memory`` (n, M) and output ``memory_out``, zeros at
the start of an episode) and ``out.with_suffix(".json")``, the contract: every observation
value (index, name, meaning, unit, frame, bounds: the core's layout, ``observation_layout``),
how the slot and the previous action are defined, what the action is (the limits that scale
it, the actuation mode), the memory, the control period and the task the policy was trained
on. A vehicle's computer (onnxruntime, a ROS 2 node) runs it from those two files.
``load_onnx(path)`` is the policy back, evaluated by onnxruntime, for ``evaluate`` and
``bench``. Deterministic policies export: SB3 PPO/SAC (the deterministic action), torch
``.pt`` policies (behaviour-cloned, with or without memory; the native PPO/MAPPO's), RLlib
checkpoints with one shared module.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import signal
import tempfile
import threading
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal_agents.files import check_out_file, replace_set
from shoal_agents.policies import Policy

#: Format 3 records the model's SHA-256 (``model_sha256``), which the loader checks.
CONTRACT_FORMAT = "shoal-agents.onnx-contract/3"
#: Contracts this version still reads: 2 (no digest), 1 (no memory, the observation listed by
#: blocks).
READABLE_FORMATS = (CONTRACT_FORMAT, "shoal-agents.onnx-contract/2",
                    "shoal-agents.onnx-contract/1")  # fmt: skip
OPSET = 18
#: What the contract says of the slot and of the previous action (docs/envs.md).
SLOT = ("the follower's slot: the leader's position plus the follower's formation offset, "
        "turned by the leader's heading (its course over ground where the slots ride on what "
        "the follower hears), with the slot's velocity and heading; in the follower's belief "
        "(its navigation estimate against the leader as it reckons it), where the scores "
        "measure the true slot")  # fmt: skip
PREVIOUS_ACTION = ("the normalised action the follower applied over the last control step "
                   "(clipped to [−1, 1]); zeros after a reset — a deployed follower feeds back "
                   "its own last output")  # fmt: skip
#: protobuf's limit on one serialised message (2 GiB − 1 B): the most an ONNX model can hold
#: inside its one file. Its weights and the graph around them must fit.
PROTOBUF_LIMIT = 2**31 - 1
#: What is kept for the graph, its names and metadata beside the weights.
GRAPH_ALLOWANCE = 16 * 2**20


def weights_bytes(module: Any) -> int:
    """The bytes of a torch module's parameters and buffers as the exporter writes them (each
    tensor once, however often it is shared; a ``meta``-device module is measured without its
    memory)."""
    seen: set[int] = set()
    total = 0
    for t in (*module.parameters(), *module.buffers()):
        if id(t) not in seen:
            seen.add(id(t))
            total += t.numel() * t.element_size()
    return total


def check_inline_size(n_bytes: int, what: str) -> None:
    """A ``ValueError`` if ``n_bytes`` of weights cannot be held inside one ONNX file
    (``PROTOBUF_LIMIT`` less ``GRAPH_ALLOWANCE``): Shoal exports self-contained models only,
    never a model with its weights in a separate ``.onnx.data``."""
    limit = PROTOBUF_LIMIT - GRAPH_ALLOWANCE
    if n_bytes > limit:
        raise ValueError(f"{what} has {n_bytes / 1e9:.2f} GB of weights: an ONNX model holds at "
                         f"most {limit / 1e9:.2f} GB inside its one file (protobuf's 2 GB "
                         "limit), and export writes self-contained models only (no .onnx.data "
                         "beside it): a network this large is not exported")  # fmt: skip


def export_onnx(policy: Policy, out: Path, *, check: int = 256) -> dict[str, Any]:
    """Write ``out`` and its contract; returns the contract with ``max_abs_difference``: the
    largest |ONNX action − source action| over ``check`` observations drawn in the observation
    space (for a policy with memory: over ``check`` steps from zero memory; ``ValueError`` if
    above 1e-5: the file would not act as the policy does)."""
    import torch
    from shoal.formation import FormationTask

    if policy.module is None or policy.obs_dim is None or policy.action_dim is None:
        raise ValueError(
            f"{policy.name} cannot be exported: SB3 PPO/SAC models, torch .pt policies (bc, "
            "train --backend native) and RLlib checkpoints with one shared module are (the "
            "analytic controllers run in Shoal's core)"
        )
    out = Path(out)
    if out.suffix != ".onnx":
        raise ValueError(f"--out must end in .onnx, got {out}")
    side = out.with_suffix(".json")
    check_out_file(out)
    check_out_file(side, what="the contract")
    task = FormationTask(scenario=policy.scenario or "paper", num_envs=1, learned="all",
                         **policy.task_kwargs())  # fmt: skip
    policy.check_task(task.obs_dim, task.action_dim, policy.scenario or "paper")
    module = policy.module.eval()
    check_inline_size(weights_bytes(module), policy.name)
    memory = int(policy.memory_dim)
    dummy: tuple[Any, ...] = (torch.zeros((1, policy.obs_dim), dtype=torch.float32),)
    names_in, names_out = ["observation"], ["action"]
    if memory:
        dummy = (*dummy, torch.zeros((1, memory), dtype=torch.float32))
        names_in, names_out = ["observation", "memory"], ["action", "memory_out"]
    out.parent.mkdir(parents=True, exist_ok=True)
    batch = torch.export.Dim("batch", min=1)
    # The exporter warns for each torchvision operator it cannot register: none is used here.
    logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)
    # Exported into a private folder beside ``out``: nothing at ``out`` or its contract changes
    # until both are checked and written together (``replace_set``).
    with tempfile.TemporaryDirectory(prefix=f".{out.stem}.export-", dir=out.parent) as tmp:
        staged = Path(tmp) / out.name
        with warnings.catch_warnings():
            # The observation and the memory share the batch axis, which the exporter notes.
            warnings.filterwarnings("ignore", message="# The axis name: batch will not be used")
            torch.onnx.export(module, dummy, str(staged), input_names=names_in,
                              output_names=names_out, opset_version=OPSET, dynamo=True,
                              external_data=False,
                              dynamic_shapes=tuple({0: batch} for _ in dummy),
                              verbose=False)  # fmt: skip
        strays = sorted(p.name for p in Path(tmp).iterdir() if p != staged)
        if strays:  # an exporter that still split the weights out
            raise ValueError(f"the exporter wrote {', '.join(strays)} beside {out.name}: not a "
                             "self-contained model, not written")  # fmt: skip
        blob = staged.read_bytes()
    check_inline_size(len(blob), out.name)
    rng = np.random.default_rng(0)
    low = np.maximum(task.obs_low, -10.0)
    high = np.minimum(task.obs_high, 10.0)
    obs = rng.uniform(low, high, (check, policy.obs_dim)).astype(np.float32)
    session = _session(blob)
    if memory:
        diff = _compare_memory(policy, session, obs)
    else:
        assert policy.act is not None
        want = np.asarray(policy.act(obs), dtype=np.float32)
        got = session.run(["action"], {"observation": obs})[0]
        diff = float(np.max(np.abs(got - want)))
    if not diff <= 1e-5:
        raise ValueError(f"the exported {out.name} differs from {policy.name} by {diff:.3g} "
                         "(> 1e-5): not written")  # fmt: skip
    contract = make_contract(task, blob, model_name=out.name, source=policy.name,
                             record=policy.task, memory=memory, diff=diff, check=check)  # fmt: skip
    # What is written passes what the loader checks (the contract as JSON gives it back).
    read_contract(side, json.loads(json.dumps(contract)))
    _check_io(out, session, dict(zip(names_in, (policy.obs_dim, memory), strict=False)),
              dict(zip(names_out, (policy.action_dim, memory), strict=False)))  # fmt: skip
    write_onnx(out, blob, contract)
    # An earlier export to ``out`` may have split its weights into ``out.onnx.data``: only the
    # model just replaced read it, so it goes too (a stray copied along would mislead).
    stale = sidecar_of(out)
    if stale.is_file() and not stale.is_symlink():
        stale.unlink()
    return contract


def make_contract(
    task: Any, blob: bytes, *, model_name: str, source: str, record: dict[str, Any],
    memory: int = 0, diff: float | None = None, check: int = 0,
) -> dict[str, Any]:  # fmt: skip
    """The contract of the ONNX model ``blob`` acting in ``task`` (a ``FormationTask``): its
    observation and action (the task's layout, bounds, limits, control period), its memory,
    the task ``record`` it was trained on and the model's SHA-256."""
    mode = record.get("action_mode", "absolute")
    return {
        "format": CONTRACT_FORMAT,
        "model": model_name,
        "model_sha256": hashlib.sha256(blob).hexdigest(),
        "source": source,
        "input": {"name": "observation", "shape": ["batch", task.obs_dim], "dtype": "float32",
                  "values": task.observation_layout(), "low": task.obs_low.tolist(),
                  "high": task.obs_high.tolist(),
                  "frames": "body: the follower's body frame (x forward, y starboard, z down) "
                            "from its own navigation attitude; body*: the controller state's "
                            "inertial slots turned into it; inertial axes are NED",
                  "slot": SLOT, "previous_action": PREVIOUS_ACTION,
                  "observation_version": task.observation_version,
                  "controller_state": task.controller_state},
        "output": {"name": "action", "shape": ["batch", task.action_dim], "dtype": "float32",
                   "range": [-1.0, 1.0],
                   "meaning": f"the command divided by its limit ({task.world.actuation_mode} "
                              "mode); values beyond ±1 are clipped by the vehicle",
                   "mode": mode,
                   "residual": ("the action × residual_scale × limit is added to the adaptive "
                                "SMC's command, the sum clipped to the limits"
                                if mode == "residual" else None),
                   "limits": task.limit.tolist()},
        "memory": (None if not memory else
                   {"input": "memory", "output": "memory_out", "shape": ["batch", memory],
                    "initial": 0.0, "meaning": "the policy's memory: zeros at an episode's "
                    "start; feed memory_out back as memory at the next control step, one row "
                    "per follower"}),
        "task": record,
        "control_dt": task.world.control_dt,
        "opset": OPSET,
        "max_abs_difference": diff,
        "checked_observations": check,
    }  # fmt: skip


def write_onnx(out: Path, blob: bytes, contract: dict[str, Any]) -> None:
    """``out`` and its contract (``out.with_suffix(".json")``) as one set
    (``files.replace_set``): the model first, the contract, which records the model's SHA-256,
    last. A reader that finds a contract finds its model, or is told (``load_onnx``) that the
    two are from different exports."""
    out = Path(out)
    replace_set([(out, blob), (out.with_suffix(".json"), json.dumps(contract, indent=1) + "\n")])


def sidecar_of(model: Path) -> Path:
    """Where ``torch.onnx.export`` with external data put a model's weights:
    ``model.onnx.data`` (shoal-agents export before contract format 3). Never written, never
    read: a model that refers to it is refused (``load_onnx``)."""
    return Path(model).with_name(Path(model).name + ".data")


def _compare_memory(policy: Policy, session: Any, obs: NDArray[np.float32]) -> float:
    """The largest action difference over ``len(obs)`` steps of one follower from zero memory:
    the source policy (its act advances its own memory) against the ONNX model fed back its
    ``memory_out``."""
    assert policy.act is not None
    if policy.reset is not None:
        policy.reset(0)
    memory = np.zeros((1, policy.memory_dim), np.float32)
    diff = 0.0
    for row in obs:
        want = np.asarray(policy.act(row[None]), dtype=np.float32)
        got, memory = session.run(["action", "memory_out"],
                                  {"observation": row[None], "memory": memory})  # fmt: skip
        diff = max(diff, float(np.max(np.abs(got - want))))
    if policy.reset is not None:
        policy.reset(0)
    return diff


#: onnxruntime's own log: nothing below FATAL reaches stderr (its warnings about a hostile or
#: odd model are not Shoal's messages; what matters is raised as one of ours).
_ORT_QUIET = 4


def _session(model: bytes) -> Any:
    """An onnxruntime session of the model's bytes (what was checked is what runs)."""
    import onnxruntime

    opts = onnxruntime.SessionOptions()
    opts.intra_op_num_threads = 1  # a small MLP: one thread, no contention with the simulator
    opts.inter_op_num_threads = 1
    opts.log_severity_level = _ORT_QUIET
    return onnxruntime.InferenceSession(model, opts, providers=["CPUExecutionProvider"])


def inference_budget(budget_s: float | None = None) -> float:
    """The run-time budget of one inference call (s): ``budget_s``, else the environment's
    ``SHOAL_ONNX_BUDGET_S``, else ``INFERENCE_BUDGET_S``; a ``ValueError`` unless it is a
    finite number > 0."""
    import os

    source = "inference budget"
    if budget_s is None:
        text = os.environ.get("SHOAL_ONNX_BUDGET_S")
        if text is None:
            return INFERENCE_BUDGET_S
        source = "SHOAL_ONNX_BUDGET_S"
        try:
            budget_s = float(text)
        except ValueError:
            raise ValueError(f"{source} must be a number of seconds, got {text!r}") from None
    if isinstance(budget_s, bool) or not isinstance(budget_s, int | float):
        raise TypeError(f"{source} must be a number of seconds, got {type(budget_s).__name__}")
    if not (math.isfinite(budget_s) and 0 < budget_s <= MAX_INFERENCE_BUDGET_S):
        raise ValueError(f"{source} must be within (0, {MAX_INFERENCE_BUDGET_S:g}] s, got "
                         f"{budget_s!r}")  # fmt: skip
    return float(budget_s)


#: The default run-time budget of one inference call (s): an exported follower is a small MLP
#: that answers a batch in well under a millisecond.
INFERENCE_BUDGET_S = 1.0
MAX_INFERENCE_BUDGET_S = 3600.0


class _Watchdog:
    """Runs inference calls each within its budget: one daemon thread (started with the first
    call) sets a late call's ``RunOptions.terminate`` once its deadline passes (onnxruntime
    then stops between two kernels, inside a ``Loop`` too, and raises)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._calls: dict[int, tuple[Any, float]] = {}
        self._thread: threading.Thread | None = None

    def run(self, session: Any, names: list[str], feeds: dict[str, Any],
            budget: float) -> tuple[list[Any], bool]:  # fmt: skip
        """(the outputs, False), or ([], True) if the call ran out of its budget."""
        import onnxruntime

        opts = onnxruntime.RunOptions()
        opts.log_severity_level = _ORT_QUIET
        key = id(opts)
        with self._cond:
            if self._thread is None:
                self._thread = threading.Thread(target=self._watch, name="shoal-onnx-budget",
                                                daemon=True)  # fmt: skip
                self._thread.start()
            self._calls[key] = (opts, time.monotonic() + budget)
            self._cond.notify()
        try:
            return session.run(names, feeds, opts), False
        except Exception:
            if opts.terminate:
                return [], True
            raise
        finally:
            with self._cond:
                self._calls.pop(key, None)

    def _watch(self) -> None:
        with contextlib.suppress(Exception):  # signals are the main thread's to handle
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        with self._cond:
            while True:
                if not self._calls:
                    self._cond.wait()
                    continue
                now = time.monotonic()
                for key, (opts, deadline) in list(self._calls.items()):
                    if deadline <= now:
                        opts.terminate = True
                        del self._calls[key]
                if self._calls:
                    self._cond.wait(min(d for _, d in self._calls.values()) - now)


_WATCHDOG = _Watchdog()


def _external_data(model: Any) -> list[str]:
    """The external-data locations every tensor of ``model`` (an ``onnx.ModelProto``: its
    initializers, its nodes' tensor attributes, the subgraphs of ``Loop``/``If``/``Scan``)
    refers to."""
    import onnx

    found: list[str] = []

    def tensor(t: Any) -> None:
        if t.data_location == onnx.TensorProto.EXTERNAL or len(t.external_data):
            where = {e.key: e.value for e in t.external_data}.get("location", "?")
            found.append(f"{t.name or '(unnamed)'} → {where}")

    def graph(g: Any) -> None:
        for t in g.initializer:
            tensor(t)
        for st in g.sparse_initializer:
            tensor(st.values)
            tensor(st.indices)
        for node in g.node:
            for a in node.attribute:
                if a.HasField("t"):
                    tensor(a.t)
                for t in a.tensors:
                    tensor(t)
                if a.HasField("g"):
                    graph(a.g)
                for sub in a.graphs:
                    graph(sub)

    graph(model.graph)
    for f in model.functions:
        for node in f.node:
            for a in node.attribute:
                if a.HasField("t"):
                    tensor(a.t)
                if a.HasField("g"):
                    graph(a.g)
    return found


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return " ".join(text.splitlines()[0].split()) if text else type(err).__name__


def _field(side: Path, name: str, why: str) -> ValueError:
    return ValueError(f"{side}: {name} {why}")


def _size(side: Path, name: str, shape: Any) -> int:
    """N of a contract's ``["batch", N]``."""
    ok = (isinstance(shape, list) and len(shape) == 2 and shape[0] == "batch"
          and type(shape[1]) is int and 1 <= shape[1] <= 1_000_000)  # fmt: skip
    if not ok:
        raise _field(side, name, f"must be ['batch', N] with N an int ≥ 1, got {shape!r}")
    return int(shape[1])


def _numbers(side: Path, name: str, values: Any, n: int, *, positive: bool = False) -> list[float]:
    if not (isinstance(values, list) and len(values) == n):
        raise _field(side, name, f"must list {n} numbers, got {values!r:.80}")
    what = "finite numbers > 0" if positive else "numbers"
    for v in values:
        number = not isinstance(v, bool) and isinstance(v, int | float)
        if not number or (positive and not (math.isfinite(v) and v > 0)):
            raise _field(side, name, f"must list {n} {what}, got {v!r}")
    return [float(v) for v in values]


def _contract_json(side: Path) -> dict[str, Any]:
    """A contract's JSON object, of a format this version reads."""
    try:
        contract = json.loads(side.read_text())
    except OSError as err:
        raise ValueError(f"{side}: the contract is missing or unreadable "
                         f"({err.strerror or err}); export writes it beside the "
                         "model, and the two travel together") from None  # fmt: skip
    except (ValueError, RecursionError) as err:
        raise ValueError(f"{side}: the contract is not JSON ({_first_line(err)}); export it "
                         "again") from None  # fmt: skip
    if not isinstance(contract, dict) or contract.get("format") not in READABLE_FORMATS:
        raise ValueError(f"{side} is not a contract written by shoal-agents export")
    return contract


def _digest(side: Path, contract: dict[str, Any]) -> str | None:
    """The model's SHA-256 a contract records (format 3; None before)."""
    if contract["format"] != CONTRACT_FORMAT:
        return None
    digest = contract.get("model_sha256")
    if not (isinstance(digest, str) and len(digest) == 64
            and all(c in "0123456789abcdef" for c in digest)):  # fmt: skip
        raise _field(side, "model_sha256", f"must be the model's SHA-256 (64 hex digits), "
                     f"got {digest!r:.80}")  # fmt: skip
    return digest


def read_contract(side: Path, contract: dict[str, Any] | None = None) -> dict[str, Any]:
    """A contract's fields (``contract``: its JSON, already read), every one checked for type
    and consistency (its sizes, dtypes, action range and limits, control period, memory and
    task); a ``ValueError`` naming the field otherwise. Returns the parsed values
    (``obs_dim``, ``action_dim``, ``memory``, ``limits``, ``control_dt``, ``task``, ``names``:
    the observation values' names, or None for a contract of format 1, ``sha256``: the model's
    recorded digest, or None before format 3)."""
    if contract is None:
        contract = _contract_json(side)
    fmt = contract["format"]
    ins, outs = contract.get("input"), contract.get("output")
    if not isinstance(ins, dict) or not isinstance(outs, dict):
        raise _field(side, "input/output", "must be objects")
    for part, key, want in (("input", ins, "observation"), ("output", outs, "action")):
        if key.get("name") != want:
            raise _field(side, f"{part}.name", f"must be {want!r}, got {key.get('name')!r}")
        if key.get("dtype") != "float32":
            raise _field(side, f"{part}.dtype", f"must be 'float32', got {key.get('dtype')!r}")
    obs_dim = _size(side, "input.shape", ins.get("shape"))
    action_dim = _size(side, "output.shape", outs.get("shape"))
    if outs.get("range") != [-1.0, 1.0]:
        raise _field(side, "output.range", f"must be [-1.0, 1.0], got {outs.get('range')!r}")
    limits = _numbers(side, "output.limits", outs.get("limits"), action_dim, positive=True)
    for key in ("low", "high"):
        if key in ins:
            _numbers(side, f"input.{key}", ins[key], obs_dim)
    dt = contract.get("control_dt")
    number = not isinstance(dt, bool) and isinstance(dt, int | float)
    if not (number and math.isfinite(dt) and dt > 0):
        raise _field(side, "control_dt", f"must be a finite number > 0 (s), got {dt!r}")
    task = contract.get("task")
    if task is None:
        task = {}
    if not isinstance(task, dict):
        raise _field(side, "task", f"must be an object, got {type(task).__name__}")
    # The task a trainer recorded may hold more of FormationTask's keys than evaluation reads
    # (``EVAL_TASK_KEYS``: what an observation or an action means); those it reads are checked.
    if not all(isinstance(k, str) for k in task):
        raise _field(side, "task", "must have string keys")
    if "controller_state" in task and not isinstance(task["controller_state"], bool):
        raise _field(side, "task.controller_state", f"must be true or false, got "
                     f"{task['controller_state']!r}")  # fmt: skip
    for key in ("residual_scale", "observation_noise", "leader_delay"):
        v = task.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                              or not (math.isfinite(v) and v >= 0)):  # fmt: skip
            raise _field(side, f"task.{key}", f"must be a finite number ≥ 0, got {v!r}")
    if "scenario" in task and not (isinstance(task["scenario"], str) and task["scenario"]):
        raise _field(side, "task.scenario", f"must be a scenario's name, got {task['scenario']!r}")
    if task.get("action_mode", "absolute") not in ("absolute", "residual"):
        raise _field(side, "task.action_mode", f"must be absolute or residual, got "
                     f"{task['action_mode']!r}")  # fmt: skip
    from shoal._core import OBSERVATION_VERSIONS

    version = task.get("observation_version")
    if version is not None and (type(version) is not int or version not in OBSERVATION_VERSIONS):
        raise _field(side, "task.observation_version", f"must be one of "
                     f"{list(OBSERVATION_VERSIONS)}, got {version!r}")  # fmt: skip
    for key in ("observation_version", "controller_state"):
        if key in ins and key in task and ins[key] != task[key]:
            raise _field(side, f"input.{key}", f"{ins[key]!r} contradicts task.{key} "
                         f"{task[key]!r}")  # fmt: skip
    mode = outs.get("mode")
    if mode is not None and mode != task.get("action_mode", "absolute"):
        raise _field(side, "output.mode", f"{mode!r} contradicts task.action_mode "
                     f"{task.get('action_mode', 'absolute')!r}")  # fmt: skip
    mem = contract.get("memory")
    memory = 0
    if mem is not None:
        if not (isinstance(mem, dict) and mem.get("input") == "memory"
                and mem.get("output") == "memory_out"):  # fmt: skip
            raise _field(side, "memory", "must be null or name input 'memory' and output "
                         "'memory_out'")  # fmt: skip
        memory = _size(side, "memory.shape", mem.get("shape"))
    names = None
    values = ins.get("values")
    if fmt != "shoal-agents.onnx-contract/1":
        named = isinstance(values, list) and all(
            isinstance(v, dict) and isinstance(v.get("name"), str) for v in values
        )
        if not (named and len(values) == obs_dim):
            raise _field(side, "input.values", f"must describe {obs_dim} observation values, "
                         "each with its name")  # fmt: skip
        names = [v["name"] for v in values]
    digest = _digest(side, contract)
    return {"format": fmt, "obs_dim": obs_dim, "action_dim": action_dim, "memory": memory,
            "limits": limits, "control_dt": float(dt), "task": dict(task), "names": names,
            "sha256": digest}  # fmt: skip


def _check_io(path: Path, session: Any, want: dict[str, int], outputs: dict[str, int]) -> None:
    """The model's inputs and outputs are exactly ``want``/``outputs`` (name → size N of a
    float32 [batch, N] tensor with a free batch axis); a ``ValueError`` naming the first that
    is not."""
    for kind, args, sizes in (("input", session.get_inputs(), want),
                              ("output", session.get_outputs(), outputs)):  # fmt: skip
        names = [a.name for a in args]
        if names != list(sizes):
            raise ValueError(f"{path} does not match its contract: its {kind}s are {names}, "
                             f"the contract says {list(sizes)}")  # fmt: skip
        for a in args:
            what = f"{path} does not match its contract: {kind} {a.name!r}"
            if a.type != "tensor(float)":
                raise ValueError(f"{what} is {a.type}, the contract says tensor(float) "
                                 "(float32)")  # fmt: skip
            shape = list(a.shape or [])
            if len(shape) != 2:
                raise ValueError(f"{what} has rank {len(shape)} (shape {shape}), the contract "
                                 f"says [batch, {sizes[a.name]}]")  # fmt: skip
            if isinstance(shape[0], int):
                raise ValueError(f"{what} has a fixed batch axis of {shape[0]}: the "
                                 "contract's is free (one row per follower of a batch of "
                                 "episodes)")  # fmt: skip
            if shape[1] != sizes[a.name]:
                raise ValueError(f"{what} has {shape[1]} values per row, the contract says "
                                 f"{sizes[a.name]}")  # fmt: skip


def load_onnx(path: Path, *, budget_s: float | None = None, shown_as: str | None = None) -> Policy:
    """An exported policy, run by onnxruntime; its contract (``path.with_suffix(".json")``)
    gives the task, the sizes and the memory. Checked at load, a one-line ``ValueError``
    naming what does not hold: the contract's every field (``read_contract``); for a contract
    of format 3, the model's SHA-256 against the one it records (a model and a contract of
    different exports are never paired); the model self-contained (no external data); its
    inputs' and outputs' names, dtypes (float32), ranks (2, a free batch axis) and sizes
    against the contract. Flown in a task, ``Policy.check_env`` compares the contract's
    observation, action limits and control period with the task's. Each inference call runs
    within ``budget_s`` seconds (``inference_budget``); a call that fails or runs out of it,
    or that returns anything but finite float32 (n, A) actions, raises ``PolicyError`` naming
    the file (``shown_as``, where given: the path a shipped copy came from).

    A model that keeps its weights in external data (an ``.onnx.data`` beside it, as
    shoal-agents export wrote before contract format 3) is refused, the error saying to export
    it again: Shoal reads no file a model names. A file above protobuf's 2 GB limit is refused
    before it is read."""
    import onnx
    from google.protobuf.message import DecodeError

    from shoal_agents.policies import PolicyError

    path = Path(path)
    side = path.with_suffix(".json")
    shown = Path(shown_as) if shown_as is not None else path
    budget = inference_budget(budget_s)
    contract = _contract_json(side)
    recorded = _digest(side, contract)
    try:
        size = path.stat().st_size
        if size > PROTOBUF_LIMIT:
            raise ValueError(f"{path} is {size / 1e9:.2f} GB: above protobuf's 2 GB limit, not "
                             "an ONNX model written by shoal-agents export")  # fmt: skip
        blob = path.read_bytes()
    except OSError as err:
        raise ValueError(f"{path} is unreadable: {err.strerror or err}") from None
    if recorded is not None:  # first: a torn pair is said to be one, whatever the bytes are
        digest = hashlib.sha256(blob).hexdigest()
        if digest != recorded:
            raise ValueError(f"{path} is not the model its contract {side.name} was written "
                             f"for: its SHA-256 is {digest[:16]}…, the contract records "
                             f"{recorded[:16]}… (the files are from different exports: "
                             "export again)")  # fmt: skip
    try:
        model = onnx.load_model_from_string(blob)
    except (DecodeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{path} is not an ONNX model: {_first_line(err)}") from None
    c = read_contract(side, contract)
    external = _external_data(model)
    if external:
        data = sidecar_of(path)
        beside = f" ({data.name} beside it is not read)" if data.exists() else ""
        raise ValueError(f"{path} refers to external data ({'; '.join(external[:3])}){beside}: "
                         "its weights are outside it, and Shoal loads self-contained models "
                         "only and reads no file a model names; export it again from "
                         "its source model (shoal-agents export --policy MODEL --out "
                         f"{path.name}), which writes the weights inside the .onnx")  # fmt: skip
    del model
    try:
        session = _session(blob)
    except Exception as err:  # onnxruntime raises its own exception types
        raise ValueError(f"{path} is not an ONNX model onnxruntime can run: "
                         f"{_first_line(err)}") from None  # fmt: skip
    obs_dim, action_dim, memory = c["obs_dim"], c["action_dim"], c["memory"]
    if memory:
        _check_io(path, session, {"observation": obs_dim, "memory": memory},
                  {"action": action_dim, "memory_out": memory})  # fmt: skip
    else:
        _check_io(path, session, {"observation": obs_dim}, {"action": action_dim})
    state: dict[str, NDArray[np.float32] | None] = {"memory": None}
    name = f"onnx:{shown.name}"

    def run(names: list[str], feeds: dict[str, Any]) -> list[Any]:
        n = len(feeds["observation"])
        try:
            outs, late = _WATCHDOG.run(session, names, feeds, budget)
        except Exception as err:  # onnxruntime's own types
            raise PolicyError(f"{shown}: inference failed on a batch of {n} observations: "
                              f"{_first_line(err)}") from None  # fmt: skip
        if late:
            raise PolicyError(f"{shown}: an inference call ran past its budget of {budget:g} s "
                              "and was stopped (bench --inference-budget, or "
                              "SHOAL_ONNX_BUDGET_S, sets it)")  # fmt: skip
        for key, value, size in zip(names, outs, (action_dim, memory), strict=False):
            a = np.asarray(value)
            if a.dtype != np.float32 or a.shape != (n, size):
                raise PolicyError(f"{shown}: output {key!r} of a batch of {n} observations is "
                                  f"{a.dtype} {a.shape}, the contract says float32 "
                                  f"({n}, {size})")  # fmt: skip
            if not np.isfinite(a).all():
                raise PolicyError(f"{shown}: output {key!r} is not finite (NaN or ∞) for a "
                                  f"batch of {n} observations")  # fmt: skip
        return outs

    def act(obs: NDArray[np.float32]) -> NDArray[np.float32]:
        x = np.ascontiguousarray(obs, dtype=np.float32).reshape(-1, obs_dim)
        if not memory:
            return np.asarray(run(["action"], {"observation": x})[0], dtype=np.float32)
        m = state["memory"]
        if m is None or len(m) != len(x):
            m = np.zeros((len(x), memory), np.float32)
        a, state["memory"] = run(["action", "memory_out"], {"observation": x, "memory": m})
        return np.asarray(a, dtype=np.float32)

    def reset(_seed: int) -> None:
        state["memory"] = None

    def check_env(task: Any, scenario: str) -> None:
        """The contract against the task the policy is about to fly (``make_task``)."""
        where = f"{shown.with_suffix('.json')}: the contract's"
        scenario = f"scenario {scenario!r}"
        limit = np.asarray(task.limit, dtype=np.float64)
        if limit.shape != (action_dim,) or not np.allclose(c["limits"], limit, rtol=1e-9, atol=0):
            raise ValueError(f"{where} output.limits {c['limits']} are not the action limits "
                             f"{limit.tolist()} of {scenario} (the normalised action would "
                             "mean another command)")  # fmt: skip
        dt = float(task.world.control_dt)
        if not math.isclose(c["control_dt"], dt, rel_tol=1e-9):
            raise ValueError(f"{where} control_dt {c['control_dt']:g} s is not the control "
                             f"period {dt:g} s of {scenario}")  # fmt: skip
        if c["names"] is not None:
            names = [v["name"] for v in task.observation_layout()]
            if names != c["names"]:
                k = next((i for i, (a, b) in enumerate(zip(names, c["names"], strict=False))
                          if a != b), min(len(names), len(c["names"])))  # fmt: skip
                got = c["names"][k] if k < len(c["names"]) else "(none)"
                want = names[k] if k < len(names) else "(none)"
                raise ValueError(f"{where} input.values differ from {scenario}'s observation "
                                 f"at index {k}: {got!r}, the task's is {want!r}")  # fmt: skip

    return Policy(name, act=act, task=c["task"], task_source=str(shown.with_suffix(".json")),
                  obs_dim=obs_dim, action_dim=action_dim, memory_dim=memory,
                  reset=reset if memory else None, check_env=check_env)  # fmt: skip
