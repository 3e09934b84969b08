"""The Minari view beyond the paper scenario: its recorded environment spec (episode length, the
task's environment settings) and its id per scenario or task, and that
``recover_environment()`` flies the recorded episodes again."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("minari")
import minari
import shoal
from shoal.tasks import TASKS
from shoal_agents.cli import main
from shoal_agents.dataset import Recipe, load, load_minari
from shoal_agents.dataset.minari_view import minari_id


def _minari(out: Path, dataset_id: str) -> Any:
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(out / "minari")
    try:
        return minari.load_dataset(dataset_id, download=False)
    finally:
        if old is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _replay(ds: Any) -> int:
    """Fly every recorded episode again in ``recover_environment()``: reset with its seed,
    step with its actions; the observations, rewards and episode ends must be the recorded
    ones, the episode as long. The episodes replayed."""
    env = ds.recover_environment()
    seeds = [m["seed"] for m in ds.storage.get_episode_metadata(ds.episode_indices)]
    n = 0
    try:
        for ep, seed in zip(ds.iterate_episodes(), seeds, strict=True):
            obs, _ = env.reset(seed=int(seed))
            np.testing.assert_allclose(obs, ep.observations[0], atol=1e-5)
            steps = len(ep.actions)
            for k in range(steps):
                obs, reward, term, trunc, _ = env.step(ep.actions[k])
                np.testing.assert_allclose(obs, ep.observations[k + 1], atol=1e-5)
                assert reward == pytest.approx(ep.rewards[k], abs=1e-5)
                assert (term, trunc) == (ep.terminations[k], ep.truncations[k]), k
                if term or trunc:
                    break
            assert k == steps - 1  # the environment ended the episode where it was recorded
            n += 1
    finally:
        env.close()
    return n


def test_a_non_paper_scenario_records_its_episode_length_and_replays(tmp_path) -> None:
    """current_step's episodes are 600 control steps (paper's 1200): the spec says 600, the
    id names the scenario, and the recovered environment flies the episode again."""
    out = tmp_path / "cs"
    assert main(["dataset", "--scenario", "current_step", "--episodes", "1", "--seed", "2",
                 "--out", str(out), "--workers", "1"]) == 0  # fmt: skip
    ds = _minari(out, "shoal/current_step-adaptive-smc-v1")
    spec = ds.env_spec
    assert spec.id == "shoal/Formation-v1"
    assert spec.max_episode_steps == 600 != shoal.World("paper").duration / 0.1
    assert spec.kwargs == {"scenario": "current_step", "observation_version": 2,
                           "controller_state": False}  # fmt: skip
    assert ds.total_steps == 600
    assert _replay(ds) == 1


def test_a_task_dataset_records_the_tasks_environment_and_replays(tmp_path) -> None:
    """``--task ocean-v2``: the episodes fly the task's environment (its reward weights), the
    spec is the task's Gymnasium id with its kwargs and its scenario's 1800 steps, the id is
    the task's, and the recovered environment flies the recorded episode again."""
    task = TASKS["ocean-v2"]
    out = tmp_path / "ocean"
    assert main(["dataset", "--task", task.name, "--episodes", "1", "--seed", "5",
                 "--out", str(out), "--workers", "1"]) == 0  # fmt: skip
    meta, [multi] = load(out)
    assert meta["recipe"]["task"] == task.name and meta["scenario"] == "ocean"
    ds = _minari(out, "shoal/bench-ocean-v2-adaptive-smc-v1")
    spec = ds.env_spec
    assert spec.id == task.gym_id
    assert spec.max_episode_steps == 1800
    assert spec.kwargs == {"scenario": task.scenario, **task.kwargs, "controller_state": False}
    assert len(multi["actions"]) == 1800
    # follower_0's recorded rewards are the task's (collision weight 10, no effort term).
    ep = next(ds.iterate_episodes())
    np.testing.assert_array_equal(ep.rewards, multi["rewards"][:, 0])
    assert _replay(ds) == 1
    view_meta, _ = load_minari(out)
    assert view_meta["recipe"]["task"] == task.name
    assert view_meta["dataset_id"] == "shoal/bench-ocean-v2-adaptive-smc-v1"


def test_one_minari_id_per_scenario_or_task(tmp_path) -> None:
    smc = "adaptive_smc"
    assert minari_id(smc, True) == "shoal/paper-adaptive-smc-v1"
    assert minari_id(smc, True, "ocean") == "shoal/ocean-adaptive-smc-v1"
    assert minari_id(smc, True, "ocean_v3") == "shoal/ocean_v3-adaptive-smc-v1"
    assert minari_id(smc, True, "ocean", Recipe(task="ocean-v2")) == (
        "shoal/bench-ocean-v2-adaptive-smc-v1")  # fmt: skip
    assert minari_id(smc, True, str(tmp_path / "my trial.v2.toml")) == (
        "shoal/file-my-trial-v2-adaptive-smc-v1")  # fmt: skip
    assert minari_id("pid", True, "ocean") is None
    assert minari_id(smc, False, "ocean") is None
    ids = {minari_id(smc, True, s) for s in shoal.scenario_presets()}
    ids |= {minari_id(smc, True, t.scenario, Recipe(observation_version=t.kwargs.get(
        "observation_version", 2), task=t.name)) for t in TASKS.values()}  # fmt: skip
    assert len(ids) == len(shoal.scenario_presets()) + len(TASKS)
    for i in ids:
        minari.dataset.minari_dataset.parse_dataset_id(i)  # a valid Minari id


def test_a_recipes_task_must_match_its_scenario_and_observation() -> None:
    with pytest.raises(ValueError, match="unknown task"):
        Recipe(task="nope-v1").check("adaptive_smc")
    with pytest.raises(ValueError, match="observes version 1"):
        Recipe(task="ocean-v1", observation_version=2).check("adaptive_smc")
    with pytest.raises(ValueError, match="trains on scenario 'ocean'"):
        Recipe(task="ocean-v2").check("adaptive_smc", "paper")
    Recipe(task="ocean-v2").check("adaptive_smc", "ocean")
    assert Recipe().to_dict() == {"noise": 0.0, "observation_version": 2,
                                  "controller_state": False}  # fmt: skip
    kwargs = Recipe(task="ocean-v2", controller_state=True).task_kwargs()
    assert kwargs == {**TASKS["ocean-v2"].kwargs, "controller_state": True}
