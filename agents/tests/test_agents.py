"""shoal-agents: evaluation against the core's metrics, the leaderboard's error columns, training
(the task saved with the model, true step counts, VecMonitor, best model), datasets (the Minari
view is the multi-agent episode), behaviour cloning (either view, weights-only files) and the
CLI's errors."""

from __future__ import annotations

import importlib.metadata
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shoal

pytest.importorskip("stable_baselines3")
from scipy import stats
from shoal_agents import __version__, evaluate, load_policy
from shoal_agents.cli import build_parser, main

TINY_PPO = ('algo = "ppo"\nnum_envs = 2\nn_steps = 64\nbatch_size = 128\nn_epochs = 1\n'
            "net_arch = [32, 32]\n")  # fmt: skip


@pytest.fixture(scope="module")
def smc_dataset(tmp_path_factory) -> Path:
    """Two adaptive-SMC episodes (environment seeds 3 and 4), both views."""
    pytest.importorskip("minari")
    out = tmp_path_factory.mktemp("data") / "ds"
    assert main(["dataset", "--controller", "adaptive_smc", "--episodes", "2", "--seed", "3",
                 "--out", str(out), "--workers", "1"]) == 0  # fmt: skip
    return out


def _one_line_error(capsys, argv: list[str], status: int = 2) -> str:
    try:
        rc = main(argv)
    except SystemExit as exit_:  # argparse's usage errors
        rc = exit_.code
    err = capsys.readouterr().err
    assert rc == status, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


# ---- evaluation ------------------------------------------------------------------------------


def test_evaluate_of_the_smc_equals_shoal_run_on_the_same_seed() -> None:
    steps = 150
    r = evaluate(load_policy("adaptive_smc"), episodes=2, seed=5, steps=steps)
    for i, seed in enumerate((5, 6)):
        world = shoal.World("paper")
        world.reset(seed=seed)  # shoal run's default: every follower on adaptive_smc
        for _ in range(steps):
            world.step(np.zeros((1, 3, world.action_dim)))
        expected = world.metrics(0)["followers"]
        assert r.episodes[i]["followers"] == expected
    assert r.seeds == [5, 6]
    assert 0.0 < r.formation_score <= 1.0
    assert math.isfinite(r.formation_score_ci95)


def test_the_slot_errors_are_the_samples_of_the_core_metrics() -> None:
    """The steady-state columns come from the samples World.metrics() is computed from: they
    reproduce its score, its mean distance after convergence and its per-axis maxima."""
    r = evaluate(load_policy("traditional_smc"), episodes=1, seed=2, steps=200)
    ep = r.episodes[0]
    for name, core in ep["followers"].items():
        mine = ep["slot_errors"][name]
        assert mine["formation_score"] == pytest.approx(core["formation_score"], rel=1e-12)
        assert mine["mean_distance_after"] == pytest.approx(core["mean_distance_after"],
                                                            rel=1e-12)  # fmt: skip
        axis_max = np.array(core["position_max"])
        # ‖e‖'s maximum lies between the largest per-axis maximum and their norm.
        assert axis_max.max() <= mine["max_error_after"] <= np.linalg.norm(axis_max) + 1e-12
        # RMS ≥ mean of the same samples.
        assert mine["position_rmse_ss"] >= core["mean_distance_after"]
    assert r.position_rmse_ss == pytest.approx(
        math.sqrt(np.mean([f["position_rmse_ss"] ** 2 for f in ep["slot_errors"].values()]))
    )
    assert r.max_error_after == max(f["max_error_after"] for f in ep["slot_errors"].values())


def test_confidence_intervals_use_the_exact_student_t_quantile() -> None:
    r = evaluate(load_policy("pid"), episodes=3, seed=0, steps=120)
    for key in ("formation_score", "position_rmse_ss", "max_error_after"):
        x = np.array([e[key] for e in r.episodes])
        half = stats.t.ppf(0.975, 2) * x.std(ddof=1) / math.sqrt(3)  # 4.303, not a table's
        assert getattr(r, f"{key}_ci95") == pytest.approx(half, rel=1e-12)


def test_the_error_columns_discriminate_where_the_1m_score_does_not() -> None:
    smc = evaluate(load_policy("adaptive_smc"), episodes=2, steps=200)
    pid = evaluate(load_policy("pid"), episodes=2, steps=200)
    # The 1 m score barely moves; the errors in metres differ several-fold.
    assert pid.formation_score > 0.9 * smc.formation_score
    assert pid.position_rmse_ss > 3 * smc.position_rmse_ss
    assert pid.max_error_after > 3 * smc.max_error_after
    assert (1 - pid.formation_score_tight) > 1.5 * (1 - smc.formation_score_tight)


def test_the_smc_beats_doing_nothing() -> None:
    smc = evaluate(load_policy("adaptive_smc"), episodes=2, steps=200)
    zero = evaluate(load_policy("zero"), episodes=2, steps=200)
    rand = evaluate(load_policy("random"), episodes=2, steps=200)
    assert smc.formation_score > 3 * max(zero.formation_score, rand.formation_score)
    assert smc.position_rmse_ss < 0.1 * min(zero.position_rmse_ss, rand.position_rmse_ss)


@pytest.mark.parametrize(("scenario", "action_dim"), [("paper", 3), ("paper_wrench", 6)])
def test_zero_and_random_act_in_the_scenarios_action_space(scenario, action_dim) -> None:
    from shoal.formation import FormationTask

    assert FormationTask(scenario=scenario).action_dim == action_dim
    for name in ("zero", "random"):
        r = evaluate(load_policy(name), scenario=scenario, episodes=1, steps=20)
        assert r.scenario == scenario
        assert 0.0 <= r.formation_score <= 1.0


def test_unknown_policy_is_a_clear_error(capsys) -> None:
    with pytest.raises(ValueError, match="unknown policy"):
        load_policy("smc")
    assert "unknown policy" in _one_line_error(capsys, ["evaluate", "--policy", "nope.zip"])


# ---- training ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def residual_run(tmp_path_factory) -> Path:
    """A tiny residual PPO run: 300 asked, whole rollouts of 2 worlds × 2 followers × 64."""
    root = tmp_path_factory.mktemp("train")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY_PPO)
    out = root / "run"
    argv = ["train", "--algo", "ppo", "--timesteps", "300", "--seed", "1", "--out", str(out),
            "--config", str(cfg), "--action-mode", "residual", "--episode-steps", "40",
            "--eval-every", "256", "--eval-episodes", "1"]  # fmt: skip
    assert main(argv) == 0
    return out


def test_train_reports_the_steps_it_trained(residual_run, capsys) -> None:
    config = json.loads((residual_run / "config.json").read_text())
    assert config["timesteps_requested"] == 300
    assert config["timesteps"] == 512  # two whole rollouts of 256, and it says so
    assert config["sub_envs"] == 4
    assert config["hyperparameters"]["n_steps"] == 64
    assert "--seed 1" in config["reproduce"]
    assert "--action-mode residual" in config["reproduce"]
    assert [h["timesteps"] for h in config["eval_history"]] == [256, 512]
    out = residual_run.parent / "exact"
    cfg = residual_run.parent / "tiny.toml"
    capsys.readouterr()
    assert main(["train", "--timesteps", "256", "--out", str(out), "--config", str(cfg),
                 "--episode-steps", "40"]) == 0  # fmt: skip
    captured = capsys.readouterr()
    assert "for 256 timesteps in" in captured.out
    assert "rounded" not in captured.out + captured.err
    assert json.loads((out / "config.json").read_text())["timesteps"] == 256


def test_train_logs_episode_returns_and_keeps_the_best_model(residual_run) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = list((residual_run / "tensorboard").rglob("events.out.tfevents.*"))
    assert events
    acc = EventAccumulator(str(events[0].parent))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    # VecMonitor: 40-step episodes end within the run, so SB3 logs their returns.
    assert {"rollout/ep_rew_mean", "rollout/ep_len_mean"} <= tags
    assert acc.Scalars("rollout/ep_len_mean")[-1].value == 40
    assert "eval/position_rmse_ss" in tags
    config = json.loads((residual_run / "config.json").read_text())
    best = config["best_model"]
    assert best["position_rmse_ss"] == min(h["position_rmse_ss"] for h in config["eval_history"])
    assert (residual_run / "best_model.zip").is_file()
    assert list((residual_run / "checkpoints").glob("ppo_*.zip"))


def test_a_residual_model_is_evaluated_in_residual_mode(residual_run, tmp_path) -> None:
    from shoal_agents.loading import read_model_record
    from shoal_agents.policies import Policy

    record = read_model_record(residual_run / "model.zip")
    assert record is not None
    assert record["task"]["action_mode"] == "residual"
    assert record["task"]["scenario"] == "paper"
    assert record["timesteps"] == 512
    report = tmp_path / "eval.json"
    assert main(["evaluate", "--policy", str(residual_run / "model.zip"), "--episodes", "2",
                 "--steps", "150", "--json", str(report)]) == 0  # fmt: skip
    result = json.loads(report.read_text())
    assert result["task"]["action_mode"] == "residual"
    assert len(result["episodes"]) == 2
    # A barely trained residual is about the SMC; the same network read as absolute thrusts
    # is about nothing — what evaluating in the wrong mode reported.
    smc = evaluate(load_policy("adaptive_smc"), episodes=2, steps=150)
    assert result["formation_score"] > 0.9 * smc.formation_score
    policy = load_policy(str(residual_run / "model.zip"))
    absolute = Policy("as-absolute", act=policy.act, task={"action_mode": "absolute"})
    wrong = evaluate(absolute, episodes=2, steps=150)
    assert wrong.formation_score < 0.5 * result["formation_score"]
    # The best model carries its task too.
    best = read_model_record(residual_run / "best_model.zip")
    assert best is not None
    assert best["task"]["action_mode"] == "residual"


def test_a_model_cannot_be_flown_in_another_action_space(residual_run, capsys) -> None:
    line = _one_line_error(capsys, ["evaluate", "--policy", str(residual_run / "model.zip"),
                                    "--scenario", "paper_wrench", "--steps", "5"])  # fmt: skip
    assert "acts in 3 dimensions" in line
    assert "takes 6" in line


# ---- datasets and behaviour cloning ------------------------------------------------------------


def test_dataset_round_trips_and_replays_the_expert(smc_dataset) -> None:
    from shoal.formation import FormationTask
    from shoal_agents.dataset import episode_seed, load

    meta, eps = load(smc_dataset)
    assert meta["format"] == "shoal.multiagent/1"
    assert meta["seeds"] == [3, 4]
    assert meta["world_seeds"] == [episode_seed(3), episode_seed(4)]
    assert meta["agents"] == ["follower_0", "follower_1"]
    ep = eps[0]
    assert int(ep["world_seed"]) == episode_seed(3)
    t = len(ep["actions"])
    # The paper flies three thrusters: A = 3 actions, 24 + A observations.
    assert ep["observations"].shape == (t + 1, 2, 27)
    assert ep["actions"].shape == (t, 2, 3)
    assert np.abs(ep["actions"]).max() <= 1.0
    # Replaying the recorded actions on external followers reproduces the episode.
    task = FormationTask(num_envs=1, learned="all")
    task.reset([episode_seed(3)])
    for k in range(50):
        np.testing.assert_allclose(task.observations()[0], ep["observations"][k], atol=1e-6)
        # The recorded action is the adaptive SMC's expert action in the replayed state.
        np.testing.assert_allclose(task.expert_actions()[0], ep["actions"][k], atol=1e-6)
        action = ep["actions"][k].astype(np.float64)[None]
        task.step(action)
        task.outcome()


def test_the_minari_episode_is_the_multiagent_episode_of_the_same_seed(smc_dataset) -> None:
    import gymnasium
    import minari
    from shoal import formation_v1
    from shoal_agents.dataset import load, load_minari

    _, eps = load(smc_dataset)
    os.environ["MINARI_DATASETS_PATH"] = str(smc_dataset / "minari")
    try:
        ds = minari.load_dataset("shoal/formation-adaptive-smc-v1", download=False)
    finally:
        del os.environ["MINARI_DATASETS_PATH"]
    assert ds.total_episodes == 2
    seeds = [m["seed"] for m in ds.storage.get_episode_metadata([0, 1])]
    assert seeds == [3, 4]
    for ep, multi in zip(ds.iterate_episodes(), eps, strict=True):
        np.testing.assert_array_equal(ep.observations, multi["observations"][:, 0])
        np.testing.assert_array_equal(ep.actions, multi["actions"][:, 0])
        np.testing.assert_array_equal(ep.rewards, multi["rewards"][:, 0])
        np.testing.assert_array_equal(ep.truncations, multi["truncations"])
    # Seed 3 is what the environments fly when reset with seed 3.
    env = gymnasium.make("shoal/Formation-v1")
    obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, eps[0]["observations"][0, 0])
    par = formation_v1.parallel_env()
    pobs, _ = par.reset(seed=3)
    np.testing.assert_array_equal(np.stack(list(pobs.values())), eps[0]["observations"][0])
    # load_minari reads it from the dataset folder as load() reads the multi-agent format.
    meta, view = load_minari(smc_dataset)
    assert meta["controller"] == "adaptive_smc"
    assert meta["seeds"] == [3, 4]
    assert view[0]["observations"].shape == (len(eps[0]["actions"]) + 1, 1, 27)


def test_interrupted_dataset_write_leaves_nothing(tmp_path, monkeypatch) -> None:
    from shoal_agents import dataset
    from shoal_agents.dataset import local

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(local, "write_minari", boom)
    with pytest.raises(KeyboardInterrupt):
        dataset.generate("adaptive_smc", 1, 0, tmp_path / "ds", workers=1)
    assert list(tmp_path.iterdir()) == []


def test_bc_loss_decreases_and_the_policy_flies(smc_dataset, tmp_path) -> None:
    from shoal_agents.bc import train_bc

    r = train_bc(smc_dataset, tmp_path / "bc.pt", epochs=5)
    assert r["losses"][-1] < 0.5 * r["losses"][0]
    d = train_bc(smc_dataset, tmp_path / "dagger.pt", epochs=2, dagger=1,
                 dagger_episodes=1, dagger_epochs=1)  # fmt: skip
    assert d["samples"] > r["samples"]  # learner states were added
    policy = load_policy(str(tmp_path / "bc.pt"))
    assert policy.task == {"scenario": "paper", "action_mode": "absolute"}
    result = evaluate(policy, episodes=1, steps=50)
    assert 0.0 <= result.formation_score <= 1.0


def test_bc_reads_the_minari_view(smc_dataset, tmp_path) -> None:
    from shoal_agents.bc import train_bc

    both = train_bc(smc_dataset, tmp_path / "multi.pt", epochs=1)
    minari_view = train_bc(smc_dataset / "minari", tmp_path / "minari.pt", epochs=1)
    assert minari_view["samples"] * 2 == both["samples"]  # follower_0 of the same episodes
    assert main(["bc", "--dataset", str(smc_dataset), "--view", "minari", "--out",
                 str(tmp_path / "cli.pt"), "--epochs", "1"]) == 0  # fmt: skip
    assert load_policy(str(tmp_path / "cli.pt")).action_dim == 3


def test_bc_files_load_with_weights_only_and_nothing_else_does(smc_dataset, tmp_path,
                                                               capsys) -> None:  # fmt: skip
    import torch
    from shoal_agents.bc import train_bc

    train_bc(smc_dataset, tmp_path / "bc.pt", epochs=1)
    blob = torch.load(tmp_path / "bc.pt", weights_only=True)  # tensors and plain data only
    assert blob["format"] == "shoal-agents.bc/1"
    evil = tmp_path / "evil.pt"
    torch.save({"obs_mean": np.zeros(3)}, evil)  # numpy objects need a full unpickler
    with pytest.raises(ValueError, match="weights_only"):
        load_policy(str(evil))
    line = _one_line_error(capsys, ["evaluate", "--policy", str(evil), "--steps", "5"])
    assert "not a behaviour-cloned policy" in line


# ---- the leaderboard ---------------------------------------------------------------------------


def test_leaderboard_ranks_by_error_in_metres(tmp_path) -> None:
    out = tmp_path / "lb"
    assert main(["leaderboard", "--policies", "zero", "pid", "adaptive_smc", "--episodes", "2",
                 "--steps", "150", "--out", str(out)]) == 0  # fmt: skip
    lines = (out / "leaderboard.md").read_text().splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header[:6] == ["rank", "policy", "steady-state RMSE (m)",
                          "max error after convergence (m)", "score, ℓ = 1 m",
                          "score, ℓ = 0.25 m"]  # fmt: skip
    assert [row.split("|")[2].strip() for row in lines[2:]] == ["adaptive_smc", "pid", "zero"]
    data = json.loads((out / "leaderboard.json").read_text())
    rmse = [r["scenario"]["position_rmse_ss"] for r in data["rows"]]
    assert rmse == sorted(rmse)
    assert all(r["scenario"]["position_rmse_ss_ci95"] is not None for r in data["rows"])
    assert {r["policy"] for r in data["rows"]} == {"adaptive_smc", "pid", "zero"}
    assert (out / "leaderboard.png").stat().st_size > 5_000


def test_leaderboard_validates_before_writing(tmp_path, capsys) -> None:
    out = tmp_path / "lb"
    line = _one_line_error(capsys, ["leaderboard", "--policies", "adaptive_smc", "nope.zip",
                                    "--out", str(out)])  # fmt: skip
    assert "nope.zip" in line
    assert not out.exists()


# ---- the CLI -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "why"),
    [
        (["train", "--out", "x", "--timesteps", "-5"], "--timesteps: must be ≥ 1"),
        (["train", "--out", "x", "--timesteps", "many"], "is not an integer"),
        (["evaluate", "--policy", "pid", "--steps", "-5"], "--steps: must be ≥ 1"),
        (["evaluate", "--policy", "pid", "--episodes", "0"], "--episodes: must be ≥ 1"),
        (["bc", "--dataset", ".", "--out", "x.pt", "--dagger", "-1"], "--dagger: must be ≥ 0"),
        (["bc", "--dataset", ".", "--out", "x.pt", "--epochs", "0"], "--epochs: must be ≥ 1"),
        (["bc", "--dataset", "no/such/dataset", "--out", "x.pt"], "does not exist"),
        (["train", "--out", "x", "--config", "no/such.toml"], "does not exist"),
        (["leaderboard", "--episodes", "-1"], "--episodes: must be ≥ 1"),
    ],
)
def test_bad_arguments_are_one_line_usage_errors(argv, why, capsys) -> None:
    assert why in _one_line_error(capsys, argv)


def test_bad_files_and_data_are_one_line_errors(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("n_steps = [\n")
    line = _one_line_error(capsys, ["train", "--out", str(tmp_path / "r"), "--config", str(bad)])
    assert "not valid TOML" in line
    unknown = tmp_path / "unknown.toml"
    unknown.write_text('algo = "ppo"\nn_stepz = 64\n')
    line = _one_line_error(capsys, ["train", "--out", str(tmp_path / "r"), "--config",
                                    str(unknown)])  # fmt: skip
    assert "unknown key 'n_stepz'" in line
    sac = tmp_path / "sac.toml"
    sac.write_text('algo = "sac"\n')
    assert "is for 'sac'" in _one_line_error(capsys, ["train", "--out", str(tmp_path / "r"),
                                                      "--config", str(sac)])  # fmt: skip
    assert not (tmp_path / "r").exists()
    (tmp_path / "empty").mkdir()
    line = _one_line_error(capsys, ["bc", "--dataset", str(tmp_path / "empty"), "--out",
                                    str(tmp_path / "m.pt")])  # fmt: skip
    assert "no manifest.json" in line
    line = _one_line_error(capsys, ["evaluate", "--policy", "pid", "--scenario",
                                    str(tmp_path / "missing.toml")])  # fmt: skip
    assert "missing.toml" in line


def test_version_module_entry_point_and_help() -> None:
    assert __version__ == importlib.metadata.version("shoal-agents")
    r = subprocess.run([sys.executable, "-m", "shoal_agents", "--version"], capture_output=True,
                       text=True, timeout=120, check=True)  # fmt: skip
    assert r.stdout.strip() == f"shoal-agents {__version__}"
    parser = build_parser()
    texts = [parser.format_help()]
    sub = next(a for a in parser._actions if a.dest == "command")
    texts += [p.format_help() for p in sub.choices.values()]  # type: ignore[union-attr]
    for text in texts:
        assert "``" not in text
    assert "--timesteps" in texts[1 + list(sub.choices).index("train")]  # type: ignore[union-attr]
