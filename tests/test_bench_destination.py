"""The benchmark scripts cannot overwrite the committed results by accident
(``benchmarks/destination.py``): a reduced budget or another destination leaves
``benchmarks/results/`` byte-identical, ``--write-results`` below the committed protocol is
refused before anything runs, and the bench command ``train_suite.py`` prints names only what
it trained."""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import destination
import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"
COMMITTED = BENCH / "results"


def _digest(folder: Path = COMMITTED) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}  # fmt: skip


def _script(name: str, *argv: str, cwd: Path, bench: Path = BENCH) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(bench / name), *argv], cwd=cwd,
                          capture_output=True, text=True, timeout=300)  # fmt: skip


# ---- the rule ------------------------------------------------------------------------------


def _args(**kw: Any) -> argparse.Namespace:
    return argparse.Namespace(**{"write_results": False, **kw})


def test_the_rule(tmp_path, capsys) -> None:
    protocol = {"seeds": 20, "steps": None, "quick": False, "tasks": ("a", "b"),
                "eval_every": destination.AtMost(100),
                "mode": destination.Exactly("x")}  # fmt: skip
    full = {"seeds": 20, "steps": None, "quick": False, "tasks": ["b", "a", "c"],
            "eval_every": 50, "mode": "x"}  # fmt: skip
    assert destination.reduced(full, protocol) == []
    assert destination.reduced({**full, "seeds": 40}, protocol) == []  # a larger budget
    cut = {"seeds": 2, "steps": 150, "quick": True, "tasks": ["a"], "eval_every": 200,
           "mode": "y"}  # fmt: skip
    below = destination.reduced(cut, protocol)
    assert [b.split()[0] for b in below] == ["--seeds", "--steps", "--quick", "--tasks",
                                             "--eval-every", "--mode"]  # fmt: skip
    # Nothing asked: the scratch folder, or the folder given.
    assert destination.destination(_args(**cut), "x", protocol=protocol) == (
        destination.SCRATCH / "x")  # fmt: skip
    assert destination.destination(_args(**cut), "x", given=tmp_path) == tmp_path
    # --write-results with the full protocol: the committed folder.
    committed = destination.destination(_args(**full, write_results=True), "x", protocol=protocol)
    assert committed == destination.COMMITTED
    # Refused, one line, exit 2: a reduced budget; a given folder inside the committed results;
    # --write-results with another folder.
    for kw, given, says in (
        ({**cut, "write_results": True}, None, "--write-results refused: --seeds 2"),
        (full, COMMITTED / "suite", "inside the committed results"),
        ({**full, "write_results": True}, tmp_path, "drop --results"),
    ):
        with pytest.raises(SystemExit) as exit_:
            destination.destination(_args(**kw), "x", protocol=protocol, given=given)
        assert exit_.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("x: ") and says in err[0], err


def test_every_script_that_writes_results_follows_it() -> None:
    """Each script under benchmarks/ that writes into benchmarks/results/ takes
    --write-results and names no results folder of its own."""
    skip = {"destination.py", "docs_tables.py", "reference_model.py",
            "instructions.py"}  # fmt: skip
    for path in sorted(BENCH.glob("*.py")):
        if path.name in skip:
            continue
        text = path.read_text()
        if "write_text" not in text and "savefig" not in text:
            continue
        assert "destination.add_arguments" in text, path.name
        assert '/ "results"' not in text, f"{path.name} names the results folder itself"


# ---- train_suite.py ------------------------------------------------------------------------


def _fake_training(train_suite: Any, monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, int]]:
    """Replace the training commands by a record of what was asked and a stand-in model."""
    asked: list[tuple[str, int]] = []

    def fake(task: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
        asked.append((task, seed))
        model = args.out / train_suite.MODELS["ppo"].format(task=task, seed=seed)
        model.parent.mkdir(parents=True, exist_ok=True)
        model.write_bytes(b"stand-in")
        curve = [{"env_steps": 100, "wall_s": 1.0, "slot_rmse": 1.0}]
        return {"task": task, "baseline": "ppo", "seed": seed, "timesteps": args.timesteps,
                "command_s": 0.0, "curve": curve, "smc_slot_rmse": 0.01}  # fmt: skip

    monkeypatch.setitem(train_suite.TRAIN, "ppo", fake)
    return asked


def _bench_line(out: str) -> str:
    [line] = [x for x in out.splitlines() if x.startswith("shoal-agents bench")]
    return line


def test_a_reduced_train_suite_run_leaves_the_results_and_names_only_its_models(
    tmp_path, monkeypatch, capsys
) -> None:
    """The issue's command: `--timesteps 4096 --tasks current-step-v1 --baselines ppo --out
    elsewhere` (two seeds): the committed records are untouched, its records and curves go to
    out/train_suite/ (here a temporary one), and the printed bench command names the two
    models it trained, on that task, and nothing else."""
    import train_suite

    monkeypatch.setattr(destination, "SCRATCH", tmp_path / "out")
    asked = _fake_training(train_suite, monkeypatch)
    before = _digest()
    train_suite.main(["--timesteps", "4096", "--tasks", "current-step-v1", "--baselines", "ppo",
                      "--seeds", "2", "--out", str(tmp_path / "runs")])  # fmt: skip
    assert _digest() == before
    assert asked == [("current-step-v1", 0), ("current-step-v1", 1)]
    record = json.loads((tmp_path / "out" / "train_suite" / "training-ppo.json").read_text())
    assert [(r["task"], r["seed"]) for r in record["runs"]] == asked
    line = _bench_line(capsys.readouterr().out)
    models = [w for w in line.split() if "=" in w]
    runs = tmp_path / "runs"
    assert models == [f"ppo={runs}/ppo-{{task}}-s0/model.pt,{runs}/ppo-{{task}}-s1/model.pt"]
    assert "--tasks current-step-v1 --policies" in line
    assert f"--out {tmp_path / 'out' / 'train_suite'}" in line


def test_train_suite_refuses_write_results_with_a_reduced_budget(tmp_path) -> None:
    """Refused before anything runs (a real run of the script: a second or two)."""
    before = _digest()
    r = _script("train_suite.py", "--timesteps", "4096", "--tasks", "current-step-v1",
                "--baselines", "ppo", "--out", str(tmp_path / "runs"), "--write-results",
                cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert "--write-results refused: --timesteps 4096 (committed: ≥ 300000)" in r.stderr
    assert "--seeds" not in r.stderr  # 5 seeds, the default: not below the committed 3
    assert not (tmp_path / "runs").exists()
    assert _digest() == before


def test_train_suite_write_results_replaces_only_its_rows(tmp_path, monkeypatch, capsys) -> None:
    """--write-results at the committed budget, into a copy of the committed records: the
    task's three runs are replaced, the other tasks' kept (21 runs stay 21)."""
    import train_suite

    copy = tmp_path / "results"
    (copy / "suite").mkdir(parents=True)
    shutil.copy(COMMITTED / "suite" / "training-ppo.json", copy / "suite")
    monkeypatch.setattr(destination, "COMMITTED", copy)
    monkeypatch.setattr(train_suite, "RESULTS", copy / "suite")
    _fake_training(train_suite, monkeypatch)
    old = json.loads((copy / "suite" / "training-ppo.json").read_text())["runs"]
    before = _digest()
    train_suite.main(["--timesteps", "300000", "--tasks", "current-step-v1", "--baselines", "ppo",
                      "--seeds", "3", "--out", str(tmp_path / "runs"),
                      "--write-results"])  # fmt: skip
    assert _digest() == before  # the real committed results: untouched
    new = json.loads((copy / "suite" / "training-ppo.json").read_text())["runs"]
    assert len(new) == len(old) == 21
    assert [r for r in new if r["task"] != "current-step-v1"] == [
        r for r in old if r["task"] != "current-step-v1"]  # fmt: skip
    assert [(r["seed"], r["command_s"]) for r in new if r["task"] == "current-step-v1"] == [
        (0, 0.0), (1, 0.0), (2, 0.0)]  # fmt: skip
    assert (copy / "suite" / "curves.png").is_file()
    line = _bench_line(capsys.readouterr().out)
    assert [w.split("=")[0] for w in line.split() if "=" in w] == ["ppo"]
    assert line.count("/model.pt") == 3


# ---- bench_ocean.py ------------------------------------------------------------------------


def test_bench_ocean_with_two_seeds_does_not_touch_ocean_json(tmp_path) -> None:
    """The issue's `bench_ocean.py --seeds 2` (with short episodes), a real run of a copy of
    benchmarks/ (its results folder a copy of ocean.json and ocean.png): the copy's committed
    files are left as they were, the run's go to out/bench_ocean/; --write-results with two
    seeds is refused."""
    bench = tmp_path / "benchmarks"
    (bench / "results").mkdir(parents=True)
    for p in BENCH.glob("*.py"):
        shutil.copy(p, bench)
    for name in ("ocean.json", "ocean.png"):
        shutil.copy(COMMITTED / name, bench / "results")
    before, committed_before = _digest(bench / "results"), _digest()
    r = _script("bench_ocean.py", "--seeds", "2", "--write-results", cwd=tmp_path, bench=bench)
    assert r.returncode == 2 and "--seeds 2 (committed: ≥ 20)" in r.stderr, r.stderr
    r = _script("bench_ocean.py", "--seeds", "2", "--steps", "10", "--speed-steps", "1",
                cwd=tmp_path, bench=bench)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert _digest(bench / "results") == before
    assert _digest() == committed_before
    out = json.loads((tmp_path / "out" / "bench_ocean" / "ocean.json").read_text())
    assert out["seeds"] == [0, 1]
    assert (tmp_path / "out" / "bench_ocean" / "ocean.png").is_file()


def test_bench_ocean_writes_the_committed_files_only_with_the_full_protocol() -> None:
    import bench_ocean

    full = _args(seeds=20, steps=None, speed_steps=100, write_results=True, results=None)
    assert destination.destination(full, "bench_ocean", protocol=bench_ocean.PROTOCOL) == (
        destination.COMMITTED)  # fmt: skip
    assert destination.reduced({**vars(full), "steps": 150}, bench_ocean.PROTOCOL) == [
        "--steps 150 (committed: unset)"]  # fmt: skip
