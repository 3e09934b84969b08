"""An exported policy travels: ``export`` writes one self-contained ``.onnx`` and its contract,
nothing else; the pair copied anywhere loads and flies; a model whose weights would not fit
inside one file (protobuf's 2 GB) is refused at export, and an old pair whose weights sit in an
``.onnx.data`` beside it is refused at load, saying to export it again. Shipped to another node,
the ``.onnx`` goes with its contract and the run's inference budget, and the node's private
copy is removed once the policy is loaded, whether it loads or not (test_ray.py flies one on a
real cluster and checks the nodes' temporary folders after a run that passes and one that
fails)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
pytest.importorskip("rliable")
torch = pytest.importorskip("torch")
from onnx import TensorProto as T  # noqa: E402
from onnx import helper as h  # noqa: E402
from shoal.formation import FormationTask  # noqa: E402
from shoal.tasks import get  # noqa: E402
from shoal_agents import cluster, deploy  # noqa: E402
from shoal_agents.bench import batch_metrics  # noqa: E402
from shoal_agents.loading import load_policy, policy_on_node, policy_ref  # noqa: E402
from shoal_agents.policies import Policy, PolicyError  # noqa: E402

#: The cheapest task to fly (a straight run).
TASK, SCENARIO = "current-step-v1", "current_step"
RECORD = {"scenario": SCENARIO, "action_mode": "absolute", "observation_version": 1}


def _tiny_policy(module: Any, name: str = "tiny") -> Policy:
    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return module(torch.as_tensor(obs, dtype=torch.float32)).numpy()

    return Policy(name, act=act, task=dict(RECORD), task_source="test", obs_dim=27,
                  action_dim=3, module=module)  # fmt: skip


def _leftovers(root: str | Path) -> list[str]:
    return sorted(p.name for p in Path(root).glob(f"{cluster.UNPACK_PREFIX}*"))


@pytest.fixture(scope="module")
def source() -> Policy:
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(27, 16), torch.nn.Tanh(), torch.nn.Linear(16, 3),
                              torch.nn.Tanh())  # fmt: skip
    return _tiny_policy(net.eval())


@pytest.fixture(scope="module")
def exported(source, tmp_path_factory) -> Path:
    """The pair, exported over an old export's ``p.onnx.data`` (which goes), then moved to
    another folder and the export folder removed."""
    first = tmp_path_factory.mktemp("export")
    (first / "p.onnx.data").write_bytes(b"an older export's weights")
    deploy.export_onnx(source, first / "p.onnx")
    assert sorted(p.name for p in first.iterdir()) == ["p.json", "p.onnx"]
    other = tmp_path_factory.mktemp("elsewhere") / "deployed"
    other.mkdir()
    for name in ("p.onnx", "p.json"):
        shutil.copy(first / name, other / name)
    shutil.rmtree(first)
    return other / "p.onnx"


def _nan_pair(folder: Path) -> Path:
    """An ``.onnx`` (with its contract) whose actions are NaN."""
    task = FormationTask(scenario=SCENARIO, num_envs=1, learned="all", expert=False,
                         observation_version=1)  # fmt: skip
    w = h.make_tensor("W", T.FLOAT, [27, 3], np.full(81, np.nan, np.float32))
    g = h.make_graph([h.make_node("MatMul", ["observation", "W"], ["action"])], "nan",
                     [h.make_tensor_value_info("observation", T.FLOAT, ["batch", 27])],
                     [h.make_tensor_value_info("action", T.FLOAT, ["batch", 3])], [w])  # fmt: skip
    blob = h.make_model(g, opset_imports=[h.make_opsetid("", 18)]).SerializeToString()
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / "nan.onnx"
    contract = deploy.make_contract(task, blob, model_name=out.name, source="test",
                                    record=dict(RECORD))  # fmt: skip
    deploy.write_onnx(out, blob, contract)
    return out


# ---- export: one file, and it travels ------------------------------------------------------


def test_the_moved_pair_loads_and_flies_as_its_source(source, exported) -> None:
    policy = load_policy(str(exported))
    assert policy.task_source == str(exported.with_suffix(".json"))
    obs = np.random.default_rng(1).normal(0.0, 2.0, (32, 27)).astype(np.float32)
    assert source.act is not None and policy.act is not None
    np.testing.assert_allclose(policy.act(obs), source.act(obs), atol=1e-5, rtol=0)
    task = get(TASK)
    seeds = list(task.test_seeds)[:1]
    a, b = (batch_metrics(p, task, seeds)[0]["slot_rmse"] for p in (policy, source))
    assert a == pytest.approx(b, rel=1e-4)


def test_weights_above_protobufs_limit_are_refused_at_export(tmp_path) -> None:
    """The size rule, measured without the memory: a ``meta``-device network of 2.1 GB."""
    limit = deploy.PROTOBUF_LIMIT - deploy.GRAPH_ALLOWANCE
    deploy.check_inline_size(limit, "fits")
    with pytest.raises(ValueError, match="protobuf's 2 GB limit"):
        deploy.check_inline_size(limit + 1, "too big")
    shared = torch.nn.Linear(4, 4)
    assert deploy.weights_bytes(torch.nn.Sequential(shared, shared)) == (16 + 4) * 4
    big = torch.nn.Sequential(torch.nn.Linear(27, 2**15, device="meta"),
                              torch.nn.Linear(2**15, 2**14, device="meta"),
                              torch.nn.Linear(2**14, 3, device="meta"))  # fmt: skip
    assert deploy.weights_bytes(big) > deploy.PROTOBUF_LIMIT
    out = tmp_path / "big" / "p.onnx"
    with pytest.raises(ValueError, match=r"big has 2\.15 GB of weights: .* not exported"):
        deploy.export_onnx(_tiny_policy(big, "big"), out)
    assert not out.parent.exists() or not list(out.parent.iterdir())


def test_an_old_pair_with_an_onnx_data_sidecar_is_refused_saying_to_export_again(
    exported, tmp_path
) -> None:  # fmt: skip
    """What export wrote before contract format 3: the weights in ``p.onnx.data``, a format-2
    contract without a digest."""
    model = onnx.load(str(exported))
    onnx.save_model(model, str(tmp_path / "p.onnx"), save_as_external_data=True,
                    all_tensors_to_one_file=True, location="p.onnx.data",
                    size_threshold=0)  # fmt: skip
    contract = json.loads(exported.with_suffix(".json").read_text())
    contract["format"] = "shoal-agents.onnx-contract/2"
    del contract["model_sha256"]
    (tmp_path / "p.json").write_text(json.dumps(contract))
    assert (tmp_path / "p.onnx.data").is_file()
    with pytest.raises(
        ValueError, match=r"refers to external data .*its weights are outside it"
    ) as err:
        load_policy(str(tmp_path / "p.onnx"))
    msg = str(err.value)
    assert "external data" in msg and "p.onnx.data beside it is not read" in msg
    assert "export it again" in msg and "shoal-agents export --policy MODEL --out p.onnx" in msg


# ---- shipping: the contract travels, the copies do not stay --------------------------------


def test_a_shipped_onnx_carries_its_contract_and_budget_and_leaves_no_copy(
    exported, tmp_path, monkeypatch
) -> None:  # fmt: skip
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    link = tmp_path / "linked" / "p.onnx"
    link.parent.mkdir()
    link.symlink_to(exported)
    link.with_suffix(".json").symlink_to(exported.with_suffix(".json"))
    kind, shipped = policy_ref(str(link), inference_budget=0.5)
    assert kind == "file" and shipped.inference_budget == 0.5
    monkeypatch.setenv("SHOAL_ONNX_BUDGET_S", "3")  # resolved where the command runs
    assert policy_ref(str(exported))[1].inference_budget == 3.0
    with cluster.unpacked(shipped.packed) as there:  # the links' bytes, side by side
        assert sorted(p.name for p in there.parent.iterdir()) == ["p.json", "p.onnx"]
        assert there.read_bytes() == exported.read_bytes() and not there.is_symlink()
    key, policy = policy_on_node((kind, shipped))
    assert policy_on_node((kind, shipped))[1] is policy and key.endswith(":0.5")
    assert policy.name == "onnx:p.onnx" and policy.task_source == str(link.with_suffix(".json"))
    assert _leftovers(tmp_path) == []
    nan = policy_ref(str(_nan_pair(tmp_path / "nan")))
    flown = policy_on_node(nan)[1]
    assert flown.act is not None
    with pytest.raises(
        PolicyError, match=f"^{re.escape(str(tmp_path))}/nan/nan\\.onnx: output 'action' is not"
    ):
        flown.act(np.zeros((2, 27), np.float32))
    lone = tmp_path / "lone" / "p.onnx"
    lone.parent.mkdir()
    shutil.copy(exported, lone)
    with pytest.raises(ValueError, match=r"p\.json: the contract is missing"):
        policy_ref(str(lone))
    with pytest.raises(RuntimeError), cluster.unpacked(shipped.packed):
        raise RuntimeError("a load that fails")
    assert _leftovers(tmp_path) == []


def test_folders_of_killed_processes_are_swept(tmp_path) -> None:
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    dead = tmp_path / f"{cluster.UNPACK_PREFIX}{gone.pid}-abc"
    live = tmp_path / f"{cluster.UNPACK_PREFIX}{os.getpid()}-abc"
    other = tmp_path / f"{cluster.UNPACK_PREFIX}xyz"
    for d in (dead, live, other):
        (d / "p.onnx").parent.mkdir()
    now = time.time()
    assert cluster.sweep_stale(tmp_path, now=now) == []  # too recent: maybe still filling
    assert cluster.sweep_stale(tmp_path, now=now + 120) == [dead]
    assert _leftovers(tmp_path) == sorted([live.name, other.name])
