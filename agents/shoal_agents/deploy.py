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

import json
import logging
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal_agents.policies import Policy

CONTRACT_FORMAT = "shoal-agents.onnx-contract/2"
#: Contracts this version still reads (no memory, the observation listed by blocks).
READABLE_FORMATS = (CONTRACT_FORMAT, "shoal-agents.onnx-contract/1")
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
    task = FormationTask(scenario=policy.scenario or "paper", num_envs=1, learned="all",
                         **policy.task_kwargs())  # fmt: skip
    policy.check_task(task.obs_dim, task.action_dim, policy.scenario or "paper")
    module = policy.module.eval()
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
    with warnings.catch_warnings():
        # The observation and the memory share the batch axis, which the exporter notes.
        warnings.filterwarnings("ignore", message="# The axis name: batch will not be used")
        torch.onnx.export(module, dummy, str(out), input_names=names_in,
                          output_names=names_out, opset_version=OPSET, dynamo=True,
                          external_data=False, dynamic_shapes=tuple({0: batch} for _ in dummy),
                          verbose=False)  # fmt: skip
    for stray in (out.with_name(out.name + ".data"),):  # an exporter that still split weights
        if stray.exists():
            stray.unlink()
            out.unlink(missing_ok=True)
            raise ValueError(f"the exporter wrote {stray.name} beside {out.name}: not a "
                             "self-contained model, not written")  # fmt: skip
    rng = np.random.default_rng(0)
    low = np.maximum(task.obs_low, -10.0)
    high = np.minimum(task.obs_high, 10.0)
    obs = rng.uniform(low, high, (check, policy.obs_dim)).astype(np.float32)
    session = _session(out)
    if memory:
        diff = _compare_memory(policy, session, obs)
    else:
        assert policy.act is not None
        want = np.asarray(policy.act(obs), dtype=np.float32)
        got = session.run(["action"], {"observation": obs})[0]
        diff = float(np.max(np.abs(got - want)))
    if not diff <= 1e-5:
        out.unlink(missing_ok=True)
        raise ValueError(f"the exported {out.name} differs from {policy.name} by {diff:.3g} "
                         "(> 1e-5): not written")  # fmt: skip
    layout = task.observation_layout()
    contract = {
        "format": CONTRACT_FORMAT,
        "model": out.name,
        "source": policy.name,
        "input": {"name": "observation", "shape": ["batch", policy.obs_dim], "dtype": "float32",
                  "values": layout, "low": task.obs_low.tolist(), "high": task.obs_high.tolist(),
                  "frames": "body: the follower's body frame (x forward, y starboard, z down) "
                            "from its own navigation attitude; body*: the controller state's "
                            "inertial slots turned into it; inertial axes are NED",
                  "slot": SLOT, "previous_action": PREVIOUS_ACTION,
                  "observation_version": task.observation_version,
                  "controller_state": task.controller_state},
        "output": {"name": "action", "shape": ["batch", policy.action_dim], "dtype": "float32",
                   "range": [-1.0, 1.0],
                   "meaning": f"the command divided by its limit ({task.world.actuation_mode} "
                              "mode); values beyond ±1 are clipped by the vehicle",
                   "mode": policy.task.get("action_mode", "absolute"),
                   "residual": ("the action × residual_scale × limit is added to the adaptive "
                                "SMC's command, the sum clipped to the limits"
                                if policy.task.get("action_mode") == "residual" else None),
                   "limits": task.limit.tolist()},
        "memory": (None if not memory else
                   {"input": "memory", "output": "memory_out", "shape": ["batch", memory],
                    "initial": 0.0, "meaning": "the policy's memory: zeros at an episode's "
                    "start; feed memory_out back as memory at the next control step, one row "
                    "per follower"}),
        "task": policy.task,
        "control_dt": task.world.control_dt,
        "opset": OPSET,
        "max_abs_difference": diff,
        "checked_observations": check,
    }  # fmt: skip
    out.with_suffix(".json").write_text(json.dumps(contract, indent=1) + "\n")
    return contract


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


def _session(path: Path) -> Any:
    import onnxruntime

    opts = onnxruntime.SessionOptions()
    opts.intra_op_num_threads = 1  # a small MLP: one thread, no contention with the simulator
    opts.inter_op_num_threads = 1
    return onnxruntime.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def load_onnx(path: Path) -> Policy:
    """An exported policy, run by onnxruntime; its contract (``path.with_suffix(".json")``)
    gives the task, the sizes and the memory. ``ValueError`` (one line) if either file is not
    one."""
    path = Path(path)
    side = path.with_suffix(".json")
    try:
        contract = json.loads(side.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: its contract {side.name} is missing or unreadable ({err}); "
                         "export writes both") from None  # fmt: skip
    if not isinstance(contract, dict) or contract.get("format") not in READABLE_FORMATS:
        raise ValueError(f"{side} is not a contract written by shoal-agents export")
    try:
        session = _session(path)
    except Exception as err:  # onnxruntime raises its own exception types
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"{path} is not an ONNX model onnxruntime can run: {first}") from None
    try:
        obs_dim = int(contract["input"]["shape"][1])
        action_dim = int(contract["output"]["shape"][1])
        task = dict(contract.get("task") or {})
        mem = contract.get("memory") or None
        memory = int(mem["shape"][1]) if mem else 0
    except (KeyError, IndexError, TypeError, ValueError) as err:
        raise ValueError(f"{side}: unreadable input/output shapes, memory or task "
                         f"({err!r})") from None  # fmt: skip
    inputs, outputs = session.get_inputs(), session.get_outputs()
    names = ([i.name for i in inputs], [o.name for o in outputs])
    want_names = ((["observation", "memory"], ["action", "memory_out"]) if memory
                  else (["observation"], ["action"]))  # fmt: skip
    if (
        names != want_names
        or inputs[0].shape[-1] != obs_dim
        or (outputs[0].shape[-1] != action_dim)
        or (memory and inputs[1].shape[-1] != memory)
    ):
        raise ValueError(f"{path} does not match its contract: the model takes "
                         f"{[(i.name, i.shape) for i in inputs]} and gives "
                         f"{[(o.name, o.shape) for o in outputs]}; the contract says observation "
                         f"[batch, {obs_dim}] → action [batch, {action_dim}]"
                         + (f" with memory [batch, {memory}]" if memory else ""))  # fmt: skip
    state: dict[str, NDArray[np.float32] | None] = {"memory": None}

    def act(obs: NDArray[np.float32]) -> NDArray[np.float32]:
        x = np.ascontiguousarray(obs, dtype=np.float32).reshape(-1, obs_dim)
        if not memory:
            return np.asarray(session.run(["action"], {"observation": x})[0], dtype=np.float32)
        m = state["memory"]
        if m is None or len(m) != len(x):
            m = np.zeros((len(x), memory), np.float32)
        a, state["memory"] = session.run(["action", "memory_out"],
                                         {"observation": x, "memory": m})  # fmt: skip
        return np.asarray(a, dtype=np.float32)

    def reset(_seed: int) -> None:
        state["memory"] = None

    return Policy(f"onnx:{path.name}", act=act, task=task, task_source=str(side),
                  obs_dim=obs_dim, action_dim=action_dim, memory_dim=memory,
                  reset=reset if memory else None)  # fmt: skip
