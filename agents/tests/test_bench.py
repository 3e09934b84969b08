"""Shoal-Bench: the frozen tasks through ``shoal-agents bench``, the scoring against rliable, and
ONNX export round trips (the real CLI, rliable, torch.onnx and onnxruntime)."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import shoal.tasks
from shoal_agents import load_policy
from shoal_agents.bench import bench, improvement, improvement_probability, iqm, iqm_ci
from shoal_agents.cli import main

rliable = pytest.importorskip("rliable")
from rliable import library as rly  # noqa: E402
from rliable import metrics  # noqa: E402

TINY_PPO = ('algo = "ppo"\nnum_envs = 2\nn_steps = 64\nbatch_size = 128\nn_epochs = 1\n'
            "net_arch = [32, 32]\n")  # fmt: skip


def test_list_json_names_the_tasks_with_disjoint_seeds(capsys) -> None:
    assert main(["bench", "--list", "--json"]) == 0
    tasks = json.loads(capsys.readouterr().out)
    names = [t["name"] for t in tasks]
    assert names == ["paper-v1", "paper-noisy-v1", "current-step-v1", "torpedo-v1", "ocean-v1",
                     "ocean-gridded-v1", "swarm-v1", "paper-noisy-v2", "ocean-v2",
                     "ocean-gridded-v2", "swarm-v2", "ocean-v3"]  # fmt: skip
    assert {t["kwargs"]["observation_version"] for t in tasks} == {1, 2}
    for t in tasks:
        train, test = range(*t["train_seeds"]), range(*t["test_seeds"])
        assert len(test) >= 20 and len(train) > len(test)
        assert not set(range(train.start, train.stop)) & set(test), t["name"]
        assert t["gym_id"] == f"shoal/bench-{t['name']}"


def test_two_tasks_two_policies_three_episodes_reproduce_bit_for_bit(tmp_path, capsys) -> None:
    argv = ["bench", "--tasks", "paper-v1", "ocean-v1", "--policies", "adaptive_smc", "pid",
            "--episodes", "3", "--reps", "500"]  # fmt: skip
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    assert main([*argv, "--out", str(tmp_path / "b")]) == 0
    a = (tmp_path / "a" / "bench.json").read_bytes()
    assert a == (tmp_path / "b" / "bench.json").read_bytes()
    for f in ("bench.md", "bench.png"):
        assert (tmp_path / "a" / f).stat().st_size > 0
    r = json.loads(a)
    for task in ("paper-v1", "ocean-v1"):
        for policy in ("adaptive_smc", "pid"):
            cell = r["results"][task][policy]
            assert [e["seed"] for e in cell["episodes"]] == [1_000_000, 1_000_001, 1_000_002]
            for k in shoal.tasks.METRICS:
                lo, hi = cell[k]["ci95"]
                assert lo <= cell[k]["iqm"] <= hi, (task, policy, k)
            assert 0.0 <= cell["improvement_over_reference"]["p"] <= 1.0
        # The ocean is graded far above the paper; the PID trails the SMC in both.
        ocean, paper = r["results"]["ocean-v1"], r["results"]["paper-v1"]
    assert ocean["adaptive_smc"]["p95_distance"]["iqm"] > 4 * paper["adaptive_smc"][
        "p95_distance"]["iqm"]  # fmt: skip
    assert paper["pid"]["improvement_over_reference"]["p"] == 0.0
    assert ocean["adaptive_smc"]["packets"]["iqm"] > 100 and paper["pid"]["packets"]["iqm"] == 0
    out = capsys.readouterr().out
    assert "### ocean-v1" in out and "P(better than SMC)" in out


def test_bench_checks_everything_before_it_writes(tmp_path, capsys) -> None:
    for argv, why in (
        (["--tasks", "paper-v9"], "unknown task 'paper-v9'"),
        (["--tasks", "paper-v1", "paper-v1"], "tasks repeat"),
        (["--policies", "adaptive_smc", "nope.zip"], "no such file"),
        (["--policies", "a=adaptive_smc", "a=pid"], "policy labels repeat"),
        (["--episodes", "101"], "has 100 test seeds"),
    ):
        rc = main(["bench", *argv, "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err
        assert rc == 2 and why in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x").exists()


def test_iqm_and_improvement_are_rliables_on_fixed_numbers() -> None:
    rng = np.random.default_rng(3)
    for n in (3, 4, 5, 8, 10, 13):
        x, y = rng.random((n, 1)), rng.random((n, 1))
        y[0] = x[0]  # a tie counts one half
        assert iqm(x) == pytest.approx(metrics.aggregate_iqm(x), rel=1e-14)
        assert improvement_probability(x, y) == pytest.approx(
            metrics.probability_of_improvement(x, y), rel=1e-14
        )
    # The intervals are rliable's own bootstrap: with rliable's metric functions and the same
    # resamples (rliable draws them from NumPy's global generator) they are the same numbers.
    values = [0.31, 0.12, 0.55, 0.18, 0.27, 0.9, 0.22, 0.15, 0.4, 0.33]
    point, lo, hi = iqm_ci(values, reps=1000, seed=5)
    np.random.seed(5)  # noqa: NPY002
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        p, ci = rly.get_interval_estimates({"x": np.array(values)[:, None]},
                                           lambda s: np.array([metrics.aggregate_iqm(s)]),
                                           reps=1000)  # fmt: skip
    assert point == pytest.approx(p["x"][0], rel=1e-14)
    assert (lo, hi) == pytest.approx(tuple(ci["x"][:, 0]), rel=1e-12)
    assert point == pytest.approx(np.mean(sorted(values)[2:8]))  # ⌊10/4⌋ cut from each end
    other = [v + 0.05 for v in values]
    pt, plo, phi = improvement(values, other, reps=1000, seed=5)
    np.random.seed(5)  # noqa: NPY002
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        p, ci = rly.get_interval_estimates(
            {"p": (-np.array(values)[:, None], -np.array(other)[:, None])},
            metrics.probability_of_improvement, reps=1000,
        )  # fmt: skip
    assert (pt, plo, phi) == pytest.approx((float(p["p"]), *np.ravel(ci["p"])), rel=1e-12)
    assert 0.5 < pt < 1.0  # lower errors than ``other`` more often than not


def test_the_seed_of_the_bootstrap_does_not_leak_into_numpys_global_generator() -> None:
    np.random.seed(11)  # noqa: NPY002
    before = np.random.random()  # noqa: NPY002
    np.random.seed(11)  # noqa: NPY002
    iqm_ci([1.0, 2.0, 3.0, 4.0], reps=200)
    assert np.random.random() == before  # noqa: NPY002


@pytest.fixture(scope="module")
def tiny_ppo(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ppo")
    (root / "tiny.toml").write_text(TINY_PPO)
    out = root / "run"
    assert main(["train", "--algo", "ppo", "--timesteps", "256", "--seed", "2", "--out",
                 str(out), "--config", str(root / "tiny.toml"), "--episode-steps", "40",
                 "--eval-every", "0"]) == 0  # fmt: skip
    return out / "model.zip"


def test_onnx_export_acts_as_the_source_policy(tiny_ppo, tmp_path, capsys) -> None:
    onnx_path = tmp_path / "policy.onnx"
    assert main(["export", "--policy", str(tiny_ppo), "--out", str(onnx_path)]) == 0
    assert "max |ONNX − source|" in capsys.readouterr().out
    contract = json.loads(onnx_path.with_suffix(".json").read_text())
    assert contract["input"]["shape"] == ["batch", 27] and contract["output"]["shape"] == [
        "batch", 3]  # fmt: skip
    assert contract["task"]["scenario"] == "paper" and contract["max_abs_difference"] <= 1e-5
    source, exported = load_policy(str(tiny_ppo)), load_policy(str(onnx_path))
    assert exported.task == source.task
    rng = np.random.default_rng(1)
    obs = rng.normal(0.0, 2.0, (64, 27)).astype(np.float32)
    assert source.act is not None and exported.act is not None
    np.testing.assert_allclose(exported.act(obs), source.act(obs), atol=1e-5, rtol=0)
    # Through the evaluation: the same episode, action for action to 1e-5.
    from shoal_agents.evaluation import evaluate

    a = evaluate(source, episodes=1, steps=60)
    b = evaluate(exported, episodes=1, steps=60)
    assert b.position_rmse_ss == pytest.approx(a.position_rmse_ss, abs=1e-4)


def test_export_refuses_what_it_cannot_export(tiny_ppo, tmp_path, capsys) -> None:
    rc = main(["export", "--policy", "adaptive_smc", "--out", str(tmp_path / "p.onnx")])
    err = capsys.readouterr().err
    assert rc == 2 and "cannot be exported" in err
    (tmp_path / "bad.onnx").write_bytes(b"not a model")
    (tmp_path / "bad.json").write_text('{"format": "shoal-agents.onnx-contract/1"}')
    with pytest.raises(ValueError, match="not an ONNX model"):
        load_policy(str(tmp_path / "bad.onnx"))
    # A real model under another contract: refused at load, not at its first action.
    good = tmp_path / "good.onnx"
    assert main(["export", "--policy", str(tiny_ppo), "--out", str(good)]) == 0
    contract = json.loads(good.with_suffix(".json").read_text())
    contract["input"].update(shape=["batch", 30], low=[0.0] * 30, high=[0.0] * 30,
                             values=contract["input"]["values"] * 2)  # fmt: skip
    contract["input"]["values"] = contract["input"]["values"][:30]
    good.with_suffix(".json").write_text(json.dumps(contract))
    with pytest.raises(ValueError, match="does not match its contract"):
        load_policy(str(good))
    contract["input"]["shape"] = None
    good.with_suffix(".json").write_text(json.dumps(contract))
    with pytest.raises(ValueError, match=r"input\.shape must be \['batch', N\]"):
        load_policy(str(good))
    (tmp_path / "lone.onnx").write_bytes(b"x")
    with pytest.raises(ValueError, match="contract"):
        load_policy(str(tmp_path / "lone.onnx"))


def test_a_learned_policy_per_task_by_its_placeholder(tiny_ppo, tmp_path) -> None:
    # {task} in the spec: one file per task (here the same model under the task's name).
    folder = tmp_path / "paper-v1"
    folder.mkdir()
    (folder / "model.zip").write_bytes(tiny_ppo.read_bytes())
    r = bench(["paper-v1"], ["smc=adaptive_smc", f"ppo={tmp_path}/{{task}}/model.zip"],
              tmp_path / "out", episodes=2, reps=200)  # fmt: skip
    cell = r["results"]["paper-v1"]["ppo"]
    assert cell["specs"] == [f"{tmp_path}/paper-v1/model.zip"]
    assert r["results"]["paper-v1"]["smc"]["slot_rmse"]["iqm"] < cell["slot_rmse"]["iqm"]
    # Two models (training seeds) pooled into one row: both fly the same test episodes.
    r = bench(["paper-v1"], [f"two={tiny_ppo},{folder / 'model.zip'}"], tmp_path / "p",
              episodes=2, reps=200)  # fmt: skip
    eps = r["results"]["paper-v1"]["two"]["episodes"]
    assert [(e["model"], e["seed"]) for e in eps] == [(0, 1_000_000), (0, 1_000_001),
                                                       (1, 1_000_000), (1, 1_000_001)]  # fmt: skip
    assert eps[0]["slot_rmse"] == eps[2]["slot_rmse"]  # the same model bytes
    assert r["results"]["paper-v1"]["two"]["models"] == 2
    with pytest.raises(ValueError, match="acts in 3 dimensions"):  # a paper model on the ocean
        bench(["ocean-v1"], [str(tiny_ppo)], tmp_path / "o", episodes=1, reps=200)
    # A model trained before observation versions learned version 1: not a v2 task's.
    with pytest.raises(ValueError, match="observation of version 1"):
        bench(["paper-noisy-v2"], [str(tiny_ppo)], tmp_path / "v", episodes=1, reps=200)
    # --skip-missing: a row is left out of the tasks it has no model for.
    r = bench(["paper-v1", "current-step-v1"], ["smc=adaptive_smc",
              f"ppo={tmp_path}/{{task}}/model.zip"], tmp_path / "s", episodes=1, reps=200,
              skip_missing=True)  # fmt: skip
    assert "ppo" in r["results"]["paper-v1"] and "ppo" not in r["results"]["current-step-v1"]
    md = (tmp_path / "s" / "bench.md").read_text()
    sections = {part.split("\n", 1)[0]: part for part in md.split("### ")[1:]}
    assert "| ppo" in sections["paper-v1"] and "| ppo" not in sections["current-step-v1"]
    # The reference is the row flying the adaptive SMC under any label: P(better) is computed
    # against "smc" (never silently dropped), and bench.md names the row.
    assert r["reference"] == "smc"
    assert "improvement_over_reference" in r["results"]["paper-v1"]["ppo"]
    assert "P(better than smc)" in md and "(row smc)" in md
    # With no row flying it, bench.md says the probability was not computed, and why.
    r = bench(["paper-v1"], ["pid"], tmp_path / "n", episodes=1, reps=100)
    assert r["reference"] is None
    assert "improvement_over_reference" not in r["results"]["paper-v1"]["pid"]
    assert "not computed: no row flies adaptive_smc" in (tmp_path / "n" / "bench.md").read_text()


def test_training_seeds_are_resampled_before_episodes() -> None:
    """A row of several models (training seeds): its CI comes from a bootstrap over the seeds,
    then the episodes — wider than pooling every episode as independent when the seeds differ,
    the same IQM."""
    from shoal_agents.bench import improvement_seeds, iqm_ci_seeds

    rng = np.random.default_rng(0)
    groups = [rng.normal(m, 0.01, 20) for m in (0.10, 0.14, 0.11, 0.19, 0.12)]
    point, lo, hi = iqm_ci_seeds(groups, reps=2000)
    pooled = iqm_ci(np.concatenate(groups).tolist(), reps=2000)
    assert point == pytest.approx(pooled[0]) and lo <= point <= hi
    assert hi - lo > 2 * (pooled[2] - pooled[1])  # the seeds' spread counts
    assert iqm_ci_seeds(groups, reps=500) == iqm_ci_seeds(groups, reps=500)  # seeded
    # P(better) of one seed-resampled row against a reference: near 1 for a clearly better one.
    ref = rng.normal(0.3, 0.01, 20)
    p, plo, phi = improvement_seeds(groups, ref, reps=500)
    assert p == 1.0 and plo == 1.0
    p, plo, phi = improvement_seeds([g + 0.08 for g in groups], np.full(20, 0.2), reps=500)
    assert 0.0 < plo < p < phi < 1.0


def test_a_python_callable_is_a_policy_with_or_without_memory(tmp_path) -> None:
    """bench takes Python policies: a callable, and one with memory (``reset`` before each
    batch of episodes, state kept between calls) — here a clone of the adaptive SMC held by a
    policy that copies its own last action, so it is called row by row in the same order."""
    calls = {"reset": 0, "rows": set()}

    class Hold:
        """The previous action (obs[21:24]) plus a small pull towards the slot: a policy whose
        state is its own last output, as an ONNX memory would carry it."""

        def __init__(self) -> None:
            self.last: np.ndarray | None = None

        def reset(self, seed: int) -> None:
            calls["reset"] += 1
            self.last = None

        def __call__(self, obs: np.ndarray) -> np.ndarray:
            calls["rows"].add(len(obs))
            pull = np.clip(-obs[:, 0:3], -0.2, 0.2)
            self.last = pull if self.last is None else 0.5 * self.last + 0.5 * pull
            return self.last.astype(np.float32)

    r = bench(["paper-v1"], ["adaptive_smc", ("zero-ish", lambda o: np.zeros((len(o), 3))),
              ("hold", Hold())], tmp_path / "py", episodes=2, reps=200)  # fmt: skip
    cells = r["results"]["paper-v1"]
    assert cells["zero-ish"]["slot_rmse"]["iqm"] > 1.0  # flies nowhere near its slot
    assert calls["reset"] == 1 and calls["rows"] == {4}  # one batch of 2 episodes × 2 followers
    assert [p["spec"] for p in r["policies"]] == ["adaptive_smc", "<python>", "<python>"]
    with pytest.raises(TypeError, match="a Python policy is"):
        bench(["paper-v1"], [("bad", 3)], tmp_path / "bad", episodes=1, reps=200)


def test_a_reader_that_goes_away_is_not_an_error() -> None:
    import subprocess
    import sys

    script = Path(sys.executable).with_name("shoal-agents")
    cli = [str(script)] if script.exists() else [sys.executable, "-m", "shoal_agents.cli"]
    with subprocess.Popen([*cli, "bench", "--list", "--json"], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE) as proc:  # fmt: skip
        assert proc.stdout is not None and proc.stderr is not None
        proc.stdout.close()  # `| head -c 0`: nothing is read
        err = proc.stderr.read().decode()
        rc = proc.wait(timeout=120)
    assert rc == 0, err
    assert "Broken pipe" not in err and "Traceback" not in err


def test_episodes_that_ended_early_make_infinite_not_missing_bounds() -> None:
    inf = float("inf")
    point, lo, hi = iqm_ci([1.0, 2.0, 3.0, inf, 5.0, 6.0, 7.0, 8.0], reps=300)
    assert point == pytest.approx(np.mean([3.0, 5.0, 6.0, 7.0])) and hi == inf and lo < point
    assert iqm_ci([inf] * 6, reps=300) == (inf, inf, inf)
    point, lo, hi = iqm_ci([1.0, inf, inf, inf, 2.0, 3.0, inf, 4.0], reps=300)
    assert point == inf and hi == inf and math.isfinite(lo)


@pytest.mark.parametrize("tasks", [1, 2, 7])
def test_the_figure_title_is_whole_for_any_number_of_tasks(tasks) -> None:
    import matplotlib.pyplot as plt
    from shoal_agents.bench import figure

    names = [f"task-{i}" for i in range(tasks)]
    cell = {k: {"iqm": 0.1, "ci95": [0.05, 0.2]} for k in ("slot_rmse", "p95_distance")}
    result = {"episodes": 20, "policies": [{"label": "adaptive_smc", "spec": "adaptive_smc"}],
              "results": {n: {"adaptive_smc": cell} for n in names}}  # fmt: skip
    fig = figure(result)
    fig.canvas.draw()
    box, page = fig._suptitle.get_window_extent(), fig.bbox
    plt.close(fig)
    assert page.x0 <= box.x0 and box.x1 <= page.x1 and box.y1 <= page.y1, (box, page)
