"""The frozen Shoal-Bench tasks (shoal.tasks): they load and step from Gymnasium and PettingZoo,
their seeds are split, they are frozen, and the swarm's observation does not grow with the team."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pettingzoo
import pytest
import shoal
import shoal.tasks
from shoal.formation import FormationTask

TASKS = list(shoal.tasks.TASKS.values())


@pytest.mark.parametrize("task", TASKS, ids=lambda t: t.name)
def test_each_task_loads_and_steps_in_gymnasium_and_pettingzoo(task) -> None:
    task.check_frozen()
    env = gym.make(task.gym_id)
    obs, _ = env.reset(seed=task.test_seeds[0])
    assert env.observation_space.contains(obs)
    # The facts the task states without building a world (bench --list) are the envs'.
    assert env.observation_space.shape == (task.observation_size,)
    assert env.action_space.shape == (task.action_size,)
    metrics = shoal.Scenario(task.test_scenario).metrics
    assert task.window_start() == metrics["convergence_time"]
    for _ in range(3):
        obs, reward, terminated, _, _ = env.step(env.action_space.sample())
        assert np.isfinite(reward) and not terminated
    env.close()
    par = pettingzoo.make("parallel", task.gym_id)
    obs, _ = par.reset(seed=task.test_seeds[0])
    world = shoal.World(task.scenario, 1)
    assert sorted(obs) == sorted(world.vehicle_names[1:])
    assert len(par.possible_agents) == task.followers
    # docs/envs.md's global-state length: L·D + 12 V + 1 (D with the packet's age on a link).
    vehicles = task.followers + 1
    assert par.state_space.shape == (task.followers * task.observation_size + 12 * vehicles + 1,)
    par.step({a: par.action_space(a).sample() for a in par.agents})
    assert par.state().shape == par.state_space.shape
    par.close()


def test_train_and_test_seeds_are_disjoint_and_the_test_field_is_held_out() -> None:
    for t in TASKS:
        assert t.train_seeds.stop <= t.test_seeds.start or t.test_seeds.stop <= t.train_seeds.start
        assert len(set(map(shoal.tasks.world_seed, t.test_seeds))) == len(t.test_seeds)
    gridded = shoal.tasks.get("ocean-gridded-v1")
    train = {f["file"] for f in shoal.World(gridded.scenario, 1).flow_fields}
    test = {f["file"] for f in shoal.World(gridded.test_scenario, 1).flow_fields}
    assert len(train) == 3 and len(test) == 1 and not train & test


def test_a_task_never_changes_under_its_name(monkeypatch) -> None:
    task = shoal.tasks.get("ocean-v1")
    changed = shoal.tasks.Task(**{**task.__dict__, "scenario_sha256": ("0" * 64, "0" * 64)})
    with pytest.raises(shoal.tasks.TaskChangedError, match="never changes under its name"):
        changed.check_frozen()
    assert issubclass(shoal.tasks.TaskChangedError, ValueError)  # one line from the CLIs
    with pytest.raises(ValueError, match="unknown task 'ocean-v9'"):
        shoal.tasks.get("ocean-v9")
    # The digest does not depend on where Shoal is installed: data paths are written relative.
    assert "shoal/data/fields/eddies" in shoal.World("ocean_gridded", 1).scenario_toml.replace(
        str(shoal.currents.data_dir()) + "/", "shoal/data/"
    )  # fmt: skip


def test_the_test_episode_is_what_the_gym_env_flies_on_that_seed() -> None:
    task = shoal.tasks.get("torpedo-v1")
    seed = task.test_seeds[4]
    env = gym.make(task.gym_id)
    obs, _ = env.reset(seed=seed)
    ft = FormationTask(scenario=task.test_scenario, num_envs=1)
    ft.reset([shoal.tasks.world_seed(seed)])
    np.testing.assert_array_equal(obs, ft.observations()[0, 0])


def test_the_swarm_observation_does_not_depend_on_the_team_size() -> None:
    swarm = FormationTask(scenario="swarm", num_envs=1, learned="all")
    trio = FormationTask(scenario="ocean", num_envs=1, learned="all")
    assert swarm.num_learned == 8 and trio.num_learned == 2
    assert swarm.obs_dim == trio.obs_dim
    swarm.reset([1])
    assert swarm.observations().shape == (1, 8, trio.obs_dim)
    # One policy for any team: the same act function flies both teams.
    par = pettingzoo.make("parallel", "shoal/bench-swarm-v1")
    par.reset(seed=0)
    assert {par.observation_space(a).shape for a in par.agents} == {(trio.obs_dim,)}


@pytest.mark.parametrize("preset", ["paper_noisy", "paper_lauv", "ocean_gridded_test", "swarm"])
def test_shoal_run_flies_each_task_preset(preset, tmp_path, capsys) -> None:
    from shoal.cli import main

    # paper_lauv hears its leader exactly: the exact-information row must not add a link.
    assert main(["run", preset, "--seeds", "1", "--steps", "40", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "results.json").is_file()
    assert "adaptive_smc" in capsys.readouterr().out


def test_the_v2_tasks_fly_the_v1_scenarios_with_the_honest_observation() -> None:
    for name in ("paper-noisy", "ocean", "ocean-gridded", "swarm"):
        v1, v2 = shoal.tasks.get(f"{name}-v1"), shoal.tasks.get(f"{name}-v2")
        assert (v1.scenario, v1.test_scenario, v1.scenario_sha256) == (
            v2.scenario, v2.test_scenario, v2.scenario_sha256)  # fmt: skip
        assert v1.kwargs["observation_version"] == 1 and v2.kwargs["observation_version"] == 2
        env = gym.make(v2.gym_id)
        assert env.unwrapped.task.observation_version == 2
        env.close()
    # Gymnasium points a user of a superseded id at its successor.
    with pytest.warns(DeprecationWarning, match="upgrading to version `v2`"):
        gym.make("shoal/bench-swarm-v1").close()
    # The ocean tier's newest is its second round, ocean-v3.
    with pytest.warns(DeprecationWarning, match="upgrading to version `v3`"):
        gym.make("shoal/bench-ocean-v2").close()
    for name in ("paper", "current-step", "torpedo"):  # exact information: v1 stays current
        assert shoal.tasks.get(f"{name}-v1").kwargs == {"observation_version": 1}
        assert f"{name}-v2" not in shoal.tasks.TASKS


def test_the_v2_reward_has_no_terms_the_metric_does_not_score() -> None:
    env = gym.make("shoal/bench-ocean-v2")
    env.reset(seed=3)
    _, reward, *_, info = env.step(env.action_space.sample())
    assert info["reward_effort"] == 0.0 and info["reward_smoothness"] == 0.0
    assert reward == pytest.approx(np.exp(-((info["slot_distance"] / 1.0) ** 2)))
    env.close()


def test_the_envs_register_whatever_the_import_order() -> None:
    """import shoal registers with Gymnasium/PettingZoo when they are imported (shoal.hooks),
    also after a library probed for them with importlib.util.find_spec (TorchRL does)."""
    import subprocess
    import sys

    check = ("import pettingzoo, gymnasium\nassert 'shoal/bench-paper-v1' in "
             "pettingzoo.parallel_registry\n"
             "assert 'shoal/Formation-v1' in gymnasium.registry\n")  # fmt: skip
    for first in ("import shoal", "import pettingzoo, shoal",
                  "import shoal, importlib.util\nimportlib.util.find_spec('pettingzoo')\n"
                  "importlib.util.find_spec('gymnasium')"):  # fmt: skip
        r = subprocess.run([sys.executable, "-c", first + "\n" + check], capture_output=True,
                           text=True, timeout=120)  # fmt: skip
        assert r.returncode == 0, (first, r.stderr)
