"""Hostile input, round 3: ``shoal-agents bench`` and ``export`` and the ONNX loader.

Results are never lost or paired with another run's (``--out`` checked before anything flies;
every results file written atomically; bench.json/md/png and policy.onnx/json replaced as sets
tied by a run id or a digest); ONNX models are checked against their contract and the task at
load, and bounded at run time; bad arguments, policies and stored results are one-line errors.
Everything here is real: files on disk, onnx models built with ``onnx.helper`` and run by
onnxruntime, OS errors from the kernel (RLIMIT_FSIZE), signals sent to this process, and the
CLI run as a subprocess where its exit status and stderr are what is tested."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from shoal.formation import FormationTask

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
pytest.importorskip("rliable")
from onnx import TensorProto as T  # noqa: E402
from onnx import helper as h  # noqa: E402
from shoal_agents.bench import (  # noqa: E402
    bench,
    check_results,
    plot,
    read_results,
    rebench,
    run_id,
    write_results,
)
from shoal_agents.cli import Terminated, main, terminate_as_interrupt  # noqa: E402
from shoal_agents.deploy import make_contract, write_onnx  # noqa: E402
from shoal_agents.evaluation import json_safe  # noqa: E402
from shoal_agents.files import atomic_write, held_signals, replace_set  # noqa: E402
from shoal_agents.loading import load_policy  # noqa: E402
from shoal_agents.policies import PolicyError  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
#: The cheapest task to fly (a straight run: ~0.2 s an episode).
TASK, SCENARIO = "current-step-v1", "current_step"
RECORD = {"scenario": SCENARIO, "action_mode": "absolute", "observation_version": 1}
SET = ("bench.json", "bench.md", "bench.png")


def _cli() -> list[str]:
    script = Path(sys.executable).with_name("shoal-agents")
    return [str(script)] if script.exists() else [sys.executable, "-m", "shoal_agents.cli"]


def _run(argv: list[str], timeout: float = 120) -> tuple[int, str]:
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    return proc.returncode, proc.stderr


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def task() -> FormationTask:
    return FormationTask(scenario=SCENARIO, num_envs=1, learned="all", expert=False,
                         observation_version=1)  # fmt: skip


# ---- ONNX models, built with onnx.helper --------------------------------------------------


def model(
    *, obs: int = 27, act: int = 3, weight: float = 0.01, in_type: int = T.FLOAT,
    in_shape: list[Any] | None = None, input_name: str = "observation",
    body: list[Any] | None = None, inits: list[Any] | None = None,
) -> bytes:  # fmt: skip
    """action = tanh(observation · W): a follower's MLP in miniature; or ``body`` (nodes from
    ``observation`` to ``action``) with ``inits``."""
    np_type = np.float64 if in_type == T.DOUBLE else np.float32
    w = h.make_tensor("W", in_type, [obs, act], np.full(obs * act, weight, np_type))
    nodes = body or [h.make_node("Flatten", [input_name], ["flat"], axis=1),
                     h.make_node("MatMul", ["flat", "W"], ["m"]),
                     h.make_node("Tanh", ["m"], ["t"]),
                     h.make_node("Cast", ["t"], ["action"], to=T.FLOAT)]  # fmt: skip
    g = h.make_graph(nodes, "policy",
                     [h.make_tensor_value_info(input_name, in_type, in_shape or ["batch", obs])],
                     [h.make_tensor_value_info("action", T.FLOAT, ["batch", act])],
                     [w, *(inits or [])] if body is None else list(inits or []))  # fmt: skip
    m = h.make_model(g, opset_imports=[h.make_opsetid("", 18)])
    return m.SerializeToString()


def pair(folder: Path, task: FormationTask, blob: bytes,
         edit: Callable[[dict[str, Any]], None] | None = None) -> Path:  # fmt: skip
    """``folder/policy.onnx`` and its contract, written by Shoal's own writer (``edit``
    changes the contract before it is written)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / "policy.onnx"
    contract = make_contract(task, blob, model_name=out.name, source="test", record=dict(RECORD))
    if edit is not None:
        edit(contract)
    write_onnx(out, blob, contract)
    return out


def _loop_forever() -> bytes:
    """A ``Loop`` of 2**62 iterations around an Add: a model that never answers."""
    body = h.make_graph(
        [h.make_node("Identity", ["c_in"], ["c_out"]),
         h.make_node("Add", ["x_in", "one"], ["x_out"])],
        "body",
        [h.make_tensor_value_info("i", T.INT64, []), h.make_tensor_value_info("c_in", T.BOOL, []),
         h.make_tensor_value_info("x_in", T.FLOAT, ["batch", 3])],
        [h.make_tensor_value_info("c_out", T.BOOL, []),
         h.make_tensor_value_info("x_out", T.FLOAT, ["batch", 3])],
        [h.make_tensor("one", T.FLOAT, [], [1e-30])],
    )  # fmt: skip
    nodes = [h.make_node("Slice", ["observation", "s0", "s1", "ax"], ["x0"]),
             h.make_node("Loop", ["trips", "go", "x0"], ["action"], body=body)]  # fmt: skip
    inits = [h.make_tensor("trips", T.INT64, [], [2**62]), h.make_tensor("go", T.BOOL, [], [True]),
             h.make_tensor("s0", T.INT64, [1], [0]), h.make_tensor("s1", T.INT64, [1], [3]),
             h.make_tensor("ax", T.INT64, [1], [1])]  # fmt: skip
    return model(body=nodes, inits=inits)


# ---- 1. results are never lost or mismatched ---------------------------------------------


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("flown") / "bench"
    r = bench([TASK], ["adaptive_smc", "z=zero"], out, episodes=1, reps=100, progress=False)
    return out, r


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_out_that_cannot_be_written_is_refused_before_any_episode_flies(tmp_path) -> None:
    calls = []
    blocker = tmp_path / "results.txt"
    blocker.write_text("not a folder\n")
    for out, why in ((blocker / "sub", "is a file, not a folder"),
                     (blocker, "exists and is not a folder"),
                     (Path("/proc/shoal-bench-out"), "cannot write in /proc")):  # fmt: skip
        with pytest.raises(ValueError, match=why):
            bench([TASK], [("count", lambda o: calls.append(1) or np.zeros((len(o), 3)))], out,
                  episodes=1, reps=100, progress=False)  # fmt: skip
    assert calls == [] and blocker.read_text() == "not a folder\n"
    t0 = time.monotonic()
    rc, err = _run([*_cli(), "bench", "--tasks", TASK, "--policies", "adaptive_smc",
                    "--episodes", "100", "--out", str(blocker / "sub")])  # fmt: skip
    assert rc == 2 and "is a file, not a folder" in _one_line(err)
    assert time.monotonic() - t0 < 60  # 100 episodes were not flown first
    # export checks its --out before it loads the policy.
    assert main(["export", "--policy", "missing.zip", "--out", str(blocker / "p.onnx")]) == 2
    (tmp_path / "d.onnx").mkdir()
    assert main(["export", "--policy", "missing.zip", "--out", str(tmp_path / "d.onnx")]) == 2


@contextlib.contextmanager
def _file_size_limit(limit: int) -> Iterator[None]:
    """Files of this process may not grow beyond ``limit`` bytes: the kernel fails the write
    with EFBIG (SIGXFSZ ignored), as a full disk fails it with ENOSPC."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old)


def test_a_write_that_fails_leaves_the_complete_results_untouched(flown, tmp_path) -> None:
    out = tmp_path / "bench"
    shutil.copytree(flown[0], out)
    before = _snapshot(out)
    again = {**flown[1], "reps": 101}  # another run id
    with _file_size_limit(1024), pytest.raises(OSError, match="File too large") as info:
        write_results(again, out)
    assert info.value.errno == errno.EFBIG and Path(info.value.filename).parent == out
    with _file_size_limit(1024), pytest.raises(OSError, match=r"File too large: .*bench\.json"):
        atomic_write(out / "bench.json", json.dumps(again, indent=1))
    assert _snapshot(out) == before  # no 1 024 bytes of broken JSON, no temporary left
    assert check_results(out) == flown[1]["run_id"]


def test_a_signal_while_the_set_is_written_leaves_the_old_set_whole(flown, tmp_path) -> None:
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        pytest.skip("SIGTERM is handled by the test runner")
    out = tmp_path / "bench"
    shutil.copytree(flown[0], out)
    before = _snapshot(out)
    again = {**flown[1], "reps": 101}
    # SIGTERM to this process while bench.png renders (after bench.md's text is made).
    timer = threading.Timer(0.02, os.kill, (os.getpid(), signal.SIGTERM))

    def fly_and_write() -> None:
        with terminate_as_interrupt():
            timer.start()
            write_results(again, out)
            time.sleep(5)  # a signal that came after the set was written still lands here

    with pytest.raises(Terminated):
        fly_and_write()
    timer.join()
    now = _snapshot(out)
    assert now == before or check_results(out) != flown[1]["run_id"]  # old set, or all new
    assert set(now) == set(SET)
    # Inside the renames SIGINT is held, then delivered.
    seen = []

    def hold() -> None:
        with held_signals():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            seen.append("held")

    with pytest.raises(KeyboardInterrupt):
        hold()
    assert seen == ["held"]
    # A mixed set (another run's bench.png beside this bench.json) is told apart.
    other = tmp_path / "other"
    shutil.copytree(flown[0], other)
    plot({**again, "run_id": "0" * 64}, other / "bench.png")
    shutil.copy(other / "bench.png", out / "bench.png")
    with pytest.raises(ValueError, match=r"bench\.png is not of the run"):
        check_results(out)


def test_an_onnx_model_beside_another_exports_contract_is_refused(task, tmp_path) -> None:
    a = pair(tmp_path / "a", task, model(weight=0.01))
    b = pair(tmp_path / "b", task, model(weight=0.02))
    assert load_policy(str(a)).act(np.zeros((2, 27), np.float32)).shape == (2, 3)
    old = _snapshot(a.parent)
    # A re-export interrupted by SIGINT while its model is written: the old pair stays.
    new = b.read_bytes()

    def interrupted(f: Any) -> None:
        f.write(new[: len(new) // 2])
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(1)

    with pytest.raises(KeyboardInterrupt):
        replace_set([(a, interrupted), (a.with_suffix(".json"), "{}")])
    assert _snapshot(a.parent) == old
    # The torn pair the old writer could leave: the new model beside the old contract.
    shutil.copy(b, a)
    with pytest.raises(ValueError, match=r"SHA-256 is .* the contract records"):
        load_policy(str(a))
    assert main(["bench", "--tasks", TASK, "--policies", str(a), "--episodes", "1",
                 "--out", str(tmp_path / "out")]) == 2  # fmt: skip
    assert not (tmp_path / "out").exists()


# ---- 2. ONNX models checked against their contract and the task, at load -----------------


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(c: dict[str, Any]) -> None:
        *parents, key = path.split(".")
        for p in parents:
            c = c[p]
        c[key] = value

    return edit


def _external() -> bytes:
    w = h.make_tensor("W", T.FLOAT, [27, 3], np.zeros(81, np.float32))
    w.ClearField("float_data")
    w.data_location = T.EXTERNAL
    for k, v in (("location", "../../../etc/passwd"), ("offset", "0"), ("length", "324")):
        w.external_data.add(key=k, value=v)
    g = h.make_graph([h.make_node("MatMul", ["observation", "W"], ["action"])], "p",
                     [h.make_tensor_value_info("observation", T.FLOAT, ["batch", 27])],
                     [h.make_tensor_value_info("action", T.FLOAT, ["batch", 3])], [w])  # fmt: skip
    return h.make_model(g, opset_imports=[h.make_opsetid("", 18)]).SerializeToString()


def _names(c: dict[str, Any]) -> None:
    c["input"]["values"][3]["name"] = "leader_speed"


LOAD_CASES = [
    ("float64 input", lambda: model(in_type=T.DOUBLE), None, r"'observation' is tensor\(double\)"),
    ("rank-3 input", lambda: model(in_shape=["batch", 1, 27]), None, "has rank 3"),
    ("fixed batch", lambda: model(in_shape=[1, 27]), None, "fixed batch axis of 1"),
    ("output of 4", lambda: model(act=4), None, "'action' has 4 values per row, the contract "
     "says 3"),
    ("input name", lambda: model(input_name="obs"), None, r"inputs are \['obs'\]"),
    ("contract 30 obs", model, _set("input.shape", ["batch", 30]), "input.low must list 30"),
    ("action range", model, _set("output.range", [-2.0, 2.0]), "output.range must be"),
    ("limits size", model, _set("output.limits", [50.0, 50.0]), "output.limits must list 3"),
    ("dtype", model, _set("output.dtype", "float64"), "output.dtype must be 'float32'"),
    ("scenario", model, _set("task.scenario", 7), "task.scenario must be"),
    ("task state", model, _set("task.controller_state", "yes"), "task.controller_state must be"),
    ("control_dt", model, _set("control_dt", -0.1), "control_dt must be a finite number"),
    ("digest", model, _set("model_sha256", "0" * 64), "SHA-256 is"),
    ("external data", _external, None, "refers to external data .*etc/passwd"),
]  # fmt: skip


@pytest.mark.parametrize(("blob", "edit", "why"), [c[1:] for c in LOAD_CASES],
                         ids=[c[0] for c in LOAD_CASES])  # fmt: skip
def test_an_onnx_model_that_contradicts_its_contract_is_refused_at_load(
    task, tmp_path, blob, edit, why
) -> None:
    path = pair(tmp_path, task, blob(), edit)
    with pytest.raises(ValueError, match=why) as info:
        load_policy(str(path))
    assert "\n" not in str(info.value)


TASK_CASES = [
    ("limits", _set("output.limits", [10.0] * 3), "output.limits .* are not the action limits"),
    ("control_dt", _set("control_dt", 0.05), "control_dt 0.05 s is not the control period 0.1 s"),
    ("observation", _names, "input.values differ .* at index 3: 'leader_speed'"),
]  # fmt: skip


@pytest.mark.parametrize(("edit", "why"), [c[1:] for c in TASK_CASES],
                         ids=[c[0] for c in TASK_CASES])  # fmt: skip
def test_an_onnx_contract_that_contradicts_the_task_is_refused_before_anything_flies(
    task, tmp_path, edit, why
) -> None:
    path = pair(tmp_path, task, model(), edit)
    load_policy(str(path))  # a consistent contract: it loads
    with pytest.raises(ValueError, match=why):
        bench([TASK], [f"p={path}"], tmp_path / "out", episodes=1, reps=100, progress=False)
    assert not (tmp_path / "out").exists()


def test_an_onnx_policy_of_another_observation_size_is_refused_naming_it(task, tmp_path) -> None:
    # Model and contract agree with each other (30 values), not with the task (27).
    def wide(c: dict[str, Any]) -> None:
        i = c["input"]
        i.update(shape=["batch", 30], values=i["values"] + i["values"][:3],
                 low=i["low"] + [0.0] * 3, high=i["high"] + [0.0] * 3)  # fmt: skip

    path = pair(tmp_path / "wide", task, model(obs=30), wide)
    assert load_policy(str(path)).obs_dim == 30
    with pytest.raises(ValueError, match=r"row 'p' .* on current-step-v1: .*reads 30 observation "
                       r"values .*; scenario 'current_step' gives 27"):  # fmt: skip
        bench([TASK], [f"p={path}"], tmp_path / "out", episodes=1, reps=100, progress=False)
    assert not (tmp_path / "out").exists()


def test_an_onnx_policy_that_fails_or_returns_nan_stops_bench_naming_it(task, tmp_path) -> None:
    gather = [h.make_node("Gather", ["observation", "idx"], ["action"], axis=1)]
    oob = model(body=gather, inits=[h.make_tensor("idx", T.INT64, [3], [100, 101, 102])])
    nan = model(body=[h.make_node("Slice", ["observation", "s0", "s1", "ax"], ["x"]),
                      h.make_node("Mul", ["x", "nan"], ["action"])],
                inits=[h.make_tensor("s0", T.INT64, [1], [0]),
                       h.make_tensor("s1", T.INT64, [1], [3]),
                       h.make_tensor("ax", T.INT64, [1], [1]),
                       h.make_tensor("nan", T.FLOAT, [], [float("nan")])])  # fmt: skip
    for name, blob, why in (("oob", oob, "inference failed on a batch of 2 observations"),
                            ("nan", nan, "output 'action' is not finite")):  # fmt: skip
        path = pair(tmp_path / name, task, blob)
        with pytest.raises(PolicyError, match=f"row 'p' .* on {TASK}, test seeds .*{why}"):
            bench([TASK], [f"p={path}"], tmp_path / "out", episodes=1, reps=100, progress=False)
        assert not (tmp_path / "out").exists()


def test_an_onnx_model_that_never_answers_is_stopped_by_its_budget(task, tmp_path) -> None:
    path = pair(tmp_path / "loop", task, _loop_forever())
    t0 = time.monotonic()
    with pytest.raises(PolicyError, match=r"ran past its budget of 0\.2 s"):
        bench([TASK], [f"p={path}"], tmp_path / "out", episodes=1, reps=100, progress=False,
              inference_budget=0.2)  # fmt: skip
    assert time.monotonic() - t0 < 10 and not (tmp_path / "out").exists()
    # The CLI: one line of ours, exit status 2, no hang and nothing of onnxruntime's log.
    rc, err = _run([*_cli(), "bench", "--tasks", TASK, "--policies", str(path), "--episodes",
                    "1", "--inference-budget", "0.2", "--out", str(tmp_path / "out")])  # fmt: skip
    line = _one_line(err)
    assert rc == 2 and str(path) in line and "budget of 0.2 s" in line, err
    assert "onnxruntime" not in err.lower() and not (tmp_path / "out").exists()


def test_onnxruntime_warnings_do_not_reach_stderr(task, tmp_path, capfd) -> None:
    unused = h.make_tensor("unused", T.FLOAT, [2], [1.0, 2.0])  # onnxruntime warns it away
    path = pair(tmp_path, task, model(inits=[unused]))
    capfd.readouterr()
    policy = load_policy(str(path))
    assert policy.act(np.ones((4, 27), np.float32)).shape == (4, 3)
    assert capfd.readouterr().err == ""


# ---- 3. arguments, Python policies and stored results -----------------------------------


def test_bench_arguments_and_python_policies_are_checked_with_clear_errors(tmp_path) -> None:
    out = tmp_path / "out"
    zero = ("zero-ish", lambda o: np.zeros((len(o), 3)))
    for kwargs, err, why in (
        ({"episodes": True}, TypeError, "episodes must be an int, got bool"),
        ({"episodes": 2.0}, TypeError, "episodes must be an int, got float"),
        ({"episodes": 0}, ValueError, "episodes must be an int ≥ 1"),
        ({"episodes": 10**18}, ValueError, f"task {TASK} has 100 test seeds, not {10**18}"),
        ({"reps": True}, TypeError, "reps must be an int"),
        ({"reps": 10**12}, ValueError, "reps must be an int ≥ 100 and ≤"),
        ({"tasks": TASK}, TypeError, "tasks must be a list, got str"),
        ({"tasks": [5]}, TypeError, "a task is named by a str"),
        ({"tasks": ["nope-v1"]}, ValueError, "unknown task 'nope-v1'"),
        ({"policies": ["nope"]}, ValueError, "unknown policy 'nope'"),
        ({"policies": [5]}, TypeError, "a policy is SPEC"),
        ({"out": 5}, TypeError, "out must be a folder's path"),
        ({"inference_budget": 0}, ValueError, "inference budget must be within"),
    ):
        args: dict[str, Any] = {"tasks": [TASK], "policies": [zero], "out": out, "episodes": 1,
                                "reps": 100, "progress": False, **kwargs}  # fmt: skip
        with pytest.raises(err, match=why) as info:
            bench(args.pop("tasks"), args.pop("policies"), args.pop("out"), **args)
        assert "\n" not in str(info.value)

    def raises(o: np.ndarray) -> np.ndarray:
        raise RuntimeError("the policy's own bug")

    for label, fn, why in (
        ("raiser", raises, "policy raiser raised RuntimeError at control step 0 .*own bug"),
        ("narrow", lambda o: np.zeros((len(o), 2)), r"shape \(4, 2\) .* take \(4, 3\)"),
        ("flat", lambda o: np.zeros(len(o) * 3), r"shape \(12,\)"),
        ("nan", lambda o: np.full((len(o), 3), np.nan), "non-finite action .* never flown"),
        ("text", lambda o: "full ahead", "returned str, not numbers"),
    ):
        with pytest.raises(PolicyError, match=f"row '{label}' .* on {TASK}, test seeds 1000000"
                           f"–1000001: .*{why}"):  # fmt: skip
            bench([TASK], [(label, fn)], out, episodes=2, reps=100, progress=False)
    assert not out.exists()


def _damaged(flown: tuple[Path, dict[str, Any]], folder: Path, change: Callable[[str], str],
             *, signed: bool = False) -> Path:  # fmt: skip
    """A copy of the flown results with bench.json's text changed (``signed``: and its run id
    made to match, as a bench.json another Shoal wrote would)."""
    shutil.copytree(flown[0], folder)
    text = change((folder / "bench.json").read_text())
    if signed:
        stored = json.loads(text)
        stored["run_id"] = run_id(stored)
        text = json.dumps(stored, indent=1) + "\n"
    (folder / "bench.json").write_text(text)
    return folder


def test_rebench_refuses_missing_damaged_or_tampered_results(flown, tmp_path, capsys) -> None:
    sha = flown[1]["tasks"][TASK]["scenario_sha256"][0]
    cases = (
        (tmp_path / "empty", "cannot read it"),
        (_damaged(flown, tmp_path / "cut", lambda t: t[:1024]), "is not JSON"),
        (_damaged(flown, tmp_path / "list", lambda t: "[]"), "not a JSON object"),
        (_damaged(flown, tmp_path / "eps", lambda t: t.replace('"episodes": 1,',
                                                              '"episodes": "1",', 1)),
         "episodes is '1'"),
        (_damaged(flown, tmp_path / "edit", lambda t: t.replace('"packets": 0.0', '"packets": 1.0',
                                                                1)), "does not give its run_id"),
        (_damaged(flown, tmp_path / "task", lambda t: t.replace(sha, "0" * 64), signed=True),
         f"task {TASK} was flown with scenarios"),
    )  # fmt: skip
    (tmp_path / "empty").mkdir()
    for folder, why in cases:
        before = _snapshot(folder)
        assert main(["bench", "--rebench", "z", "--out", str(folder)]) == 2
        assert why in _one_line(capsys.readouterr().err), folder
        assert _snapshot(folder) == before
    assert main(["bench", "--rebench", "nope", "--out", str(flown[0])]) == 2
    assert "no rows ['nope']" in capsys.readouterr().err
    assert main(["bench", "--rebench", "z", "--episodes", "2", "--out", str(flown[0])]) == 2
    assert "drop --episodes" in capsys.readouterr().err
    # The committed suite's own script: one line, exit status 2.
    rc, err = _run([sys.executable, str(ROOT / "benchmarks" / "train_suite.py"), "--rebench",
                    "z", "--results", str(tmp_path / "cut")])  # fmt: skip
    assert rc == 2 and "is not JSON" in _one_line(err)


def test_rebench_refuses_a_row_whose_models_are_gone_and_reflies_a_row(
    task, flown, tmp_path
) -> None:
    path = pair(tmp_path / "model", task, model())
    out = tmp_path / "with-onnx"
    r = bench([TASK], ["adaptive_smc", f"o={path}"], out, episodes=1, reps=100, progress=False)
    path.unlink()
    before = _snapshot(out)
    with pytest.raises(ValueError, match=f"row 'o' on {TASK}: {path} missing"):
        rebench(["o"], out)
    assert _snapshot(out) == before and check_results(out) == r["run_id"]
    # A row re-flown, the others kept: the same numbers, one set written.
    again = tmp_path / "again"
    shutil.copytree(flown[0], again)
    fresh = rebench(["z"], again)
    assert json_safe(fresh["results"]) == read_results(flown[0])["results"]
    assert check_results(again) == fresh["run_id"] == flown[1]["run_id"]
