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
        ds = minari.load_dataset("shoal/paper-adaptive-smc-v1", download=False)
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
    assert policy.task == {"scenario": "paper", "action_mode": "absolute",
                           "observation_version": 2, "controller_state": False}  # fmt: skip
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
    assert blob["format"] == "shoal-agents.bc/2"
    evil = tmp_path / "evil.pt"
    torch.save({"obs_mean": np.zeros(3)}, evil)  # numpy objects need a full unpickler
    with pytest.raises(ValueError, match="weights_only"):
        load_policy(str(evil))
    line = _one_line_error(capsys, ["evaluate", "--policy", str(evil), "--steps", "5"])
    assert "not a policy saved by shoal-agents bc or train" in line


def test_exploration_noise_records_the_experts_clean_labels(tmp_path, capsys) -> None:
    """DART: the followers fly the expert's action plus seeded noise, each recorded state is
    labelled with the expert's clean action there; the recipe is in the metadata and the
    Minari view's infos; only the adaptive SMC records with noise."""
    from shoal.formation import FormationTask
    from shoal_agents.dataset import episode_seed, load, load_minari

    out = tmp_path / "dart"
    argv = ["dataset", "--task", "paper-v1", "--episodes", "1", "--seed", "7", "--noise",
            "0.3", "--controller-state", "--out", str(out), "--workers", "1"]  # fmt: skip
    assert main(argv) == 0
    meta, [ep] = load(out)
    assert meta["recipe"] == {"noise": 0.3, "observation_version": 1, "controller_state": True,
                              "task": "paper-v1"}  # fmt: skip
    flown, labels = ep["actions"], ep["expert_actions"]
    assert ep["observations"].shape[-1] == 27 + 12  # the controller state appended
    spread = np.std(flown - labels)
    assert 0.2 < spread < 0.32  # the noise (clipped at ±1) separates flight from label
    # Replaying the flown actions gives the recorded states, and the expert labels them.
    task = FormationTask(num_envs=1, learned="all", observation_version=1, controller_state=True)
    task.reset([episode_seed(7)])
    for k in range(40):
        np.testing.assert_allclose(task.observations()[0], ep["observations"][k], atol=1e-6)
        np.testing.assert_allclose(task.expert_actions()[0], labels[k], atol=1e-6)
        task.step(flown[k].astype(np.float64)[None])
    _, [view] = load_minari(out)
    np.testing.assert_array_equal(view["expert_actions"][:, 0], labels[:, 0])
    np.testing.assert_array_equal(view["actions"][:, 0], flown[:, 0])
    line = _one_line_error(capsys, ["dataset", "--controller", "pid", "--noise", "0.1",
                                    "--out", str(tmp_path / "x")])  # fmt: skip
    assert "exploration noise needs --controller adaptive_smc" in line
    line = _one_line_error(capsys, ["dataset", "--task", "ocean-v2", "--seed", "999999",
                                    "--episodes", "2", "--out", str(tmp_path / "y")])  # fmt: skip
    assert "trains on environment seeds 0–999999" in line
    line = _one_line_error(capsys, ["dataset", "--noise", "1.5", "--out", str(tmp_path / "z")])
    assert "--noise" in line


def test_behaviour_cloning_from_noisy_demonstrations_flies_like_the_expert(tmp_path) -> None:
    """The recipe that makes the expert imitable (docs/agents.md): three adaptive-SMC episodes
    of the paper scenario recorded with exploration noise 0.2 and the controller state in the
    observation, 10 epochs of cloning: the clone keeps its slot within 1.5× the expert's
    steady-state RMSE on validation seeds, where the clone of clean demonstrations without the
    controller state drifts far off (a real fit, no mock)."""
    from shoal_agents.bc import train_bc
    from shoal_agents.native_ppo import validation_rmse

    good, bad = tmp_path / "good", tmp_path / "bad"
    assert main(["dataset", "--episodes", "3", "--seed", "100", "--noise", "0.2",
                 "--controller-state", "--out", str(good), "--workers", "2"]) == 0  # fmt: skip
    assert main(["dataset", "--episodes", "3", "--seed", "100", "--out", str(bad),
                 "--workers", "2"]) == 0  # fmt: skip
    train_bc(good, tmp_path / "good.pt", epochs=10)
    train_bc(bad, tmp_path / "bad.pt", epochs=10)
    smc = validation_rmse(load_policy("adaptive_smc"), "paper", 3)
    clone = validation_rmse(load_policy(str(tmp_path / "good.pt")), "paper", 3)
    naive = validation_rmse(load_policy(str(tmp_path / "bad.pt")), "paper", 3)
    assert clone < 1.5 * smc, (clone, smc)
    assert naive > 3 * smc, (naive, smc)


def test_a_policy_with_memory_exports_and_acts_as_itself(smc_dataset, tmp_path) -> None:
    """BC with frames = 3 is a policy with memory (its last observations): its ONNX file has a
    memory input and output, its contract says how to feed it back, and the exported policy
    flies the episode the source flies. One self-contained file: copied elsewhere with its
    contract, it loads."""
    import shutil

    from shoal_agents.bc import train_bc
    from shoal_agents.deploy import export_onnx
    from shoal_agents.evaluation import run_episodes

    train_bc(smc_dataset, tmp_path / "mem.pt", epochs=2, frames=3)
    source = load_policy(str(tmp_path / "mem.pt"))
    assert source.memory_dim == 2 * 27
    contract = export_onnx(source, tmp_path / "mem.onnx")
    assert contract["memory"]["shape"] == ["batch", 54] and contract["memory"]["initial"] == 0.0
    assert [v["name"] for v in contract["input"]["values"]][:3] == [
        "slot_error_x", "slot_error_y", "slot_error_z"]  # fmt: skip
    assert sorted(p.name for p in tmp_path.glob("mem.onnx*")) == ["mem.onnx"]
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    shutil.copy(tmp_path / "mem.onnx", moved)
    shutil.copy(tmp_path / "mem.json", moved)
    exported = load_policy(str(moved / "mem.onnx"))
    assert exported.memory_dim == 54 and exported.reset is not None
    a = run_episodes(source, "paper", [5], steps=80)[0]["errors"]["position_rmse_ss"]
    b = run_episodes(exported, "paper", [5], steps=80)[0]["errors"]["position_rmse_ss"]
    assert b == pytest.approx(a, rel=1e-3)


def test_the_native_ppo_learns(tmp_path) -> None:
    """The fast route learns, not only runs: 40 000 follower steps of the native PPO on the
    paper scenario with short episodes raise the mean episode return from the first
    episodes' level to past it by a margin, and the policy file reloads and exports."""
    from shoal_agents.deploy import export_onnx
    from shoal_agents.native_ppo import NativeConfig, train_native

    cfg = NativeConfig(num_envs=16, n_steps=64, epochs=4, minibatches=4, hidden=[32, 32],
                       critic_hidden=[32, 32], obs_norm=False, value_norm=False,
                       log_std_init=0.0, learning_rate=1e-3)  # fmt: skip
    r = train_native(scenario="paper", timesteps=40_000, seed=1, out=tmp_path / "run", config=cfg,
                     task_kwargs={"max_episode_steps": 100}, eval_every=20_000,
                     eval_episodes=1)  # fmt: skip
    returns = r["episode_returns"]
    first, last = np.mean(returns[:32]), np.mean(returns[-32:])
    assert last > first + 10.0, (first, last)
    assert r["curve"] and r["smc_slot_rmse"] > 0 and r["timesteps"] >= 40_000
    policy = load_policy(str(tmp_path / "run" / "model.pt"))
    assert policy.task["scenario"] == "paper" and policy.obs_dim == 27
    export_onnx(policy, tmp_path / "ppo.onnx")


def test_the_native_backend_from_the_cli_on_a_task_and_from_a_clone(smc_dataset, tmp_path,
                                                                     capsys) -> None:  # fmt: skip
    """``train --backend native --task``: the task's scenario and environment recorded in the
    model; ``--init``: PPO started from a behaviour-cloned policy flies as the clone before its
    first update (the critic trains alone first); both bench on the task."""
    from shoal_agents.bc import train_bc
    from shoal_agents.evaluation import run_episodes

    tiny = tmp_path / "tiny.toml"
    tiny.write_text("num_envs = 4\nn_steps = 32\nepochs = 1\nminibatches = 2\n"
                    "hidden = [16, 16]\ncritic_hidden = [16, 16]\ncritic_warmup = 5\n")  # fmt: skip
    run = tmp_path / "run"
    assert main(["train", "--backend", "native", "--task", "paper-v1", "--timesteps", "256",
                 "--out", str(run), "--config", str(tiny)]) == 0  # fmt: skip
    assert "trained native PPO" in capsys.readouterr().out
    policy = load_policy(str(run / "model.pt"))
    assert policy.task["observation_version"] == 1  # paper-v1's environment
    record = json.loads((run / "config.json").read_text())
    assert record["timesteps"] == 256 and record["config"]["num_envs"] == 4
    train_bc(smc_dataset, tmp_path / "bc.pt", epochs=2, hidden=(16, 16))
    warm = tmp_path / "warm"
    assert main(["train", "--backend", "native", "--timesteps", "512", "--out", str(warm),
                 "--config", str(tiny), "--init", str(tmp_path / "bc.pt")]) == 0  # fmt: skip
    clone, started = load_policy(str(tmp_path / "bc.pt")), load_policy(str(warm / "model.pt"))
    a = run_episodes(clone, "paper", [3], steps=30)[0]["errors"]
    b = run_episodes(started, "paper", [3], steps=30)[0]["errors"]
    assert a == b  # critic-only updates: the clone's own actions
    capsys.readouterr()
    line = _one_line_error(capsys, ["train", "--backend", "native", "--algo", "sac", "--out",
                                    str(tmp_path / "x")])  # fmt: skip
    assert "--backend native trains PPO" in line
    line = _one_line_error(capsys, ["train", "--task", "paper-v9", "--out", str(tmp_path / "y")])
    assert "unknown task 'paper-v9'" in line
    line = _one_line_error(capsys, ["train", "--task", "paper-v1", "--scenario", "ocean",
                                    "--out", str(tmp_path / "z")])  # fmt: skip
    assert "give --task or --scenario" in line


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
