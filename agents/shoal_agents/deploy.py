"""Policies for deployment: ONNX files and their observation/action contract (docs/bench.md).

``export_onnx(policy, out)`` writes ``out`` (an ONNX model, by ``torch.onnx.export``: input
``observation`` (n, obs_dim) float32, output ``action`` (n, A) float32, the normalised action
in [−1, 1] that the environments take) and ``out.with_suffix(".json")``, the contract: what
each observation value and each action value is, the action limits that scale it, the task the
policy was trained on. A vehicle's computer (onnxruntime, a ROS 2 node) runs it from those two
files. ``load_onnx(path)`` is the policy back, evaluated by onnxruntime, for ``evaluate`` and
``bench``. Only deterministic, stateless policies export: SB3 PPO/SAC (the deterministic
action), behaviour-cloned ``.pt``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shoal_agents.policies import Policy

CONTRACT_FORMAT = "shoal-agents.onnx-contract/1"
OPSET = 18
#: What the observation's values are (FormationEnv's docs; A = the action size, E = extras).
OBSERVATION = [
    ("0-2", "slot position error (position − slot), follower body frame", "m"),
    ("3-5", "slot velocity error, body frame", "m/s"),
    ("6-11", "sin, cos of roll, pitch and heading error", "-"),
    ("12-17", "body velocity u v w p q r", "m/s, rad/s"),
    ("18-20", "leader velocity as the follower knows it, body frame", "m/s"),
    ("21..21+A", "previous action (normalised)", "-"),
    ("21+A", "range to the nearest teammate", "m"),
    ("22+A, 23+A", "sin, cos of the nearest teammate's horizontal bearing", "-"),
    ("24+A..", "extras: the age of the last acoustic packet (scenarios with a link)", "s"),
]


def export_onnx(policy: Policy, out: Path, *, check: int = 256) -> dict[str, Any]:
    """Write ``out`` and its contract; returns the contract with ``max_abs_difference``: the
    largest |ONNX action − source action| over ``check`` observations drawn in the observation
    space (``ValueError`` if above 1e-5: the file would not act as the policy does)."""
    import torch
    from shoal.formation import FormationTask

    if policy.module is None or policy.obs_dim is None or policy.action_dim is None:
        raise ValueError(f"{policy.name} cannot be exported: SB3 PPO/SAC models, "
                         "behaviour-cloned .pt policies and RLlib checkpoints with one shared "
                         "module are (the analytic controllers run in Shoal's core)")  # fmt: skip
    out = Path(out)
    if out.suffix != ".onnx":
        raise ValueError(f"--out must end in .onnx, got {out}")
    task = FormationTask(scenario=policy.scenario or "paper", num_envs=1, learned="all",
                         **policy.task_kwargs())  # fmt: skip
    policy.check_task(task.obs_dim, task.action_dim, policy.scenario or "paper")
    module = policy.module.eval()
    dummy = torch.zeros((1, policy.obs_dim), dtype=torch.float32)
    out.parent.mkdir(parents=True, exist_ok=True)
    batch = torch.export.Dim("batch", min=1)
    # The exporter warns for each torchvision operator it cannot register: none is used here.
    logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)
    torch.onnx.export(module, (dummy,), str(out), input_names=["observation"],
                      output_names=["action"], opset_version=OPSET, dynamo=True,
                      dynamic_shapes=({0: batch},), verbose=False)  # fmt: skip
    rng = np.random.default_rng(0)
    low = np.maximum(task.obs_low, -10.0)
    high = np.minimum(task.obs_high, 10.0)
    obs = rng.uniform(low, high, (check, policy.obs_dim)).astype(np.float32)
    assert policy.act is not None
    want = np.asarray(policy.act(obs), dtype=np.float32)
    got = _session(out).run(["action"], {"observation": obs})[0]
    diff = float(np.max(np.abs(got - want)))
    if not diff <= 1e-5:
        out.unlink(missing_ok=True)
        raise ValueError(f"the exported {out.name} differs from {policy.name} by {diff:.3g} "
                         "(> 1e-5): not written")  # fmt: skip
    contract = {
        "format": CONTRACT_FORMAT,
        "model": out.name,
        "source": policy.name,
        "input": {"name": "observation", "shape": ["batch", policy.obs_dim], "dtype": "float32",
                  "values": [{"index": i, "meaning": m, "unit": u} for i, m, u in OBSERVATION],
                  "low": task.obs_low.tolist(), "high": task.obs_high.tolist()},
        "output": {"name": "action", "shape": ["batch", policy.action_dim], "dtype": "float32",
                   "range": [-1.0, 1.0],
                   "meaning": f"the command divided by its limit ({task.world.actuation_mode} "
                              "mode); values beyond ±1 are clipped by the vehicle",
                   "limits": task.limit.tolist()},
        "task": policy.task,
        "control_dt": task.world.control_dt,
        "opset": OPSET,
        "max_abs_difference": diff,
        "checked_observations": check,
    }  # fmt: skip
    out.with_suffix(".json").write_text(json.dumps(contract, indent=1) + "\n")
    return contract


def _session(path: Path) -> Any:
    import onnxruntime

    opts = onnxruntime.SessionOptions()
    opts.intra_op_num_threads = 1  # a small MLP: one thread, no contention with the simulator
    opts.inter_op_num_threads = 1
    return onnxruntime.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def load_onnx(path: Path) -> Policy:
    """An exported policy, run by onnxruntime; its contract (``path.with_suffix(".json")``)
    gives the task and the sizes. ``ValueError`` (one line) if either file is not one."""
    path = Path(path)
    side = path.with_suffix(".json")
    try:
        contract = json.loads(side.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: its contract {side.name} is missing or unreadable ({err}); "
                         "export writes both") from None  # fmt: skip
    if not isinstance(contract, dict) or contract.get("format") != CONTRACT_FORMAT:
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
    except (KeyError, IndexError, TypeError, ValueError) as err:
        raise ValueError(f"{side}: unreadable input/output shapes or task ({err!r})") from None
    inputs, outputs = session.get_inputs(), session.get_outputs()
    names = ([i.name for i in inputs], [o.name for o in outputs])
    if (
        names != (["observation"], ["action"])
        or inputs[0].shape[-1] != obs_dim
        or (outputs[0].shape[-1] != action_dim)
    ):
        raise ValueError(f"{path} does not match its contract: the model takes "
                         f"{[(i.name, i.shape) for i in inputs]} and gives "
                         f"{[(o.name, o.shape) for o in outputs]}; the contract says observation "
                         f"[batch, {obs_dim}] → action [batch, {action_dim}]")  # fmt: skip

    def act(obs: NDArray[np.float32]) -> NDArray[np.float32]:
        x = np.ascontiguousarray(obs, dtype=np.float32).reshape(-1, obs_dim)
        return np.asarray(session.run(["action"], {"observation": x})[0], dtype=np.float32)

    return Policy(f"onnx:{path.name}", act=act, task=task, task_source=str(side),
                  obs_dim=obs_dim, action_dim=action_dim)  # fmt: skip
