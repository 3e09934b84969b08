"""Hostile input and faults at the environments and the CLI: every misuse is a clear, typed
error in Shoal's words, and copies and pickles of envs continue their episode exactly
(docs/robustness.md, docs/envs.md)."""

from __future__ import annotations

import copy
import pathlib
import pickle
import subprocess
import sys

import gymnasium
import numpy as np
import pytest
import shoal  # noqa: F401  (registers the envs)
from gymnasium.error import ResetNeeded
from shoal import formation_v1
from shoal.formation import FormationTask
from shoal.gym_env import FormationEnv, FormationVectorEnv

ROOT = pathlib.Path(__file__).resolve().parents[1]

# -- 1. the CLI: a bad argument is one line on stderr and exit status 2 ---------------------


def shoal_cli(*args: str, cwd: pathlib.Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "shoal", *args],
        capture_output=True, text=True, timeout=120, cwd=cwd,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "--out", "A_FILE"], "not a folder"),
        (["run", "--out", "A_FILE/sub"], "not a folder"),
        (["run", "--steps", "-1"], "--steps"),
        (["run", "--steps", "0"], "--steps"),
        (["run", "--steps", "many"], "--steps"),
        (["run", "--seed", "-1"], "--seed"),
        (["run", "--seeds", "0"], "--seeds"),
        (["run", "--seed", str(2**64 - 1), "--seeds", "2"], "2**64"),
        (["run", "--rerun", "."], "--rerun"),
        (["run", "no_such_scenario.toml", "--steps", "1"], "no_such_scenario.toml"),
        (["run", "--bogus"], "--bogus"),
        ([], "command"),
        (["nope"], "nope"),
    ],
)
def test_cli_bad_arguments_are_one_line_and_exit_2(
    tmp_path: pathlib.Path, args: list[str], needle: str
) -> None:
    (tmp_path / "A_FILE").write_text("not a folder\n")
    r = shoal_cli(*args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert needle in lines[0]
    assert not (tmp_path / "out").exists()  # nothing was written


# -- 2. gymnasium.make's max_episode_steps --------------------------------------------------


@pytest.mark.parametrize("steps", [0, -2, -100, 1.5, True])
def test_make_max_episode_steps_is_a_value_error(steps: object) -> None:
    with pytest.raises(ValueError, match="max_episode_steps"):
        gymnasium.make("shoal/Formation-v1", max_episode_steps=steps)


@pytest.mark.parametrize("steps", [0, -1, -5])
def test_make_vec_max_episode_steps_is_a_value_error(steps: int) -> None:
    with pytest.raises(ValueError, match="max_episode_steps"):
        gymnasium.make_vec("shoal/Formation-v1", 2, max_episode_steps=steps)


def test_make_max_episode_steps_good_values_still_work() -> None:
    assert gymnasium.make("shoal/Formation-v1", max_episode_steps=3)._max_episode_steps == 3
    env = gymnasium.make("shoal/Formation-v1", max_episode_steps=-1)  # Gymnasium: no TimeLimit
    assert "TimeLimit" not in str(env)


# -- 3. NaN actions name the element --------------------------------------------------------


def test_vector_env_nan_action_names_env_and_element() -> None:
    env = FormationVectorEnv(num_envs=3)
    env.reset(seed=0)
    a = np.zeros((3, env.task.action_dim), np.float32)
    a[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"action\[2, 1\] is not finite") as e:
        env.step(a)
    assert "\n" not in str(e.value)


def test_single_env_nan_action_names_the_element() -> None:
    env = FormationEnv()
    env.reset(seed=0)
    a = np.zeros(env.action_space.shape, np.float32)
    a[2] = np.inf
    with pytest.raises(ValueError, match=r"action\[2\] is not finite \(inf\)"):
        env.step(a)


# -- 4. negative seeds in seed lists --------------------------------------------------------


def test_vector_env_negative_seed_in_list_names_the_element() -> None:
    env = FormationVectorEnv(num_envs=3)
    with pytest.raises(ValueError, match=r"seed\[1\] must be an int ≥ 0, got -4"):
        env.reset(seed=[0, -4, 2])
    with pytest.raises(ValueError, match="seed must be an int ≥ 0, got -1"):
        env.reset(seed=-1)
    with pytest.raises(TypeError, match=r"seed\[0\]"):
        env.reset(seed=[1.5, 1, 2])


def test_sb3_negative_seed_is_shoal_wording() -> None:
    pytest.importorskip("stable_baselines3")
    from shoal.sb3 import FormationVecEnv

    env = FormationVecEnv(num_envs=2)
    with pytest.raises(ValueError, match="seed must be an int ≥ 0, got -1"):
        env.seed(-1)
    env._seeds = [0, 1, -3, 4]  # as a caller setting per-sub-env seeds would
    with pytest.raises(ValueError, match=r"seed\[2\] must be an int ≥ 0, got -3"):
        env.reset()
    with pytest.raises(ValueError, match="seed must be an int ≥ 0"):
        env.env_method("reset", seed=-2, indices=[0])


def test_task_negative_seed_names_the_element() -> None:
    task = FormationTask(num_envs=2)
    with pytest.raises(ValueError, match=r"seeds\[1\] must be an int ≥ 0, got -7"):
        task.reset([3, -7])
    with pytest.raises(TypeError, match=r"seeds\[0\]"):
        task.reset(["3", 1])


def test_parallel_env_bad_seed() -> None:
    env = formation_v1.parallel_env()
    with pytest.raises(ValueError, match="seed must be an int ≥ 0, got -1"):
        env.reset(seed=-1)
    with pytest.raises(TypeError, match="seed must be an int"):
        env.reset(seed=[1])


# -- 5. the PettingZoo env given lists ------------------------------------------------------


def test_parallel_env_list_misuses_are_clear() -> None:
    env = formation_v1.parallel_env()
    env.reset(seed=0)
    a = np.zeros(env.task.action_dim, np.float32)
    with pytest.raises(TypeError, match="actions must be a dict"):
        env.step([a, a])
    with pytest.raises(TypeError, match="actions must be a dict"):
        env.step(np.zeros((2, env.task.action_dim)))
    with pytest.raises(TypeError, match="agent names"):
        env.step({("follower_0",): a, "follower_1": a})
    with pytest.raises(TypeError, match="observation_space"):
        env.observation_space(["follower_0"])
    with pytest.raises(TypeError, match="action_space"):
        env.action_space(["follower_0"])
    with pytest.raises(ValueError, match="one of"):
        env.action_space("leader")
    with pytest.raises(ValueError, match="learned"):
        formation_v1.parallel_env(learned=[["follower_0"]])
    with pytest.raises(ValueError, match="shape"):
        env.step({"follower_0": [a], "follower_1": a})


# -- 6. render() before reset() -------------------------------------------------------------


@pytest.mark.parametrize(
    "make",
    [
        lambda: FormationEnv(render_mode="rgb_array"),
        lambda: formation_v1.parallel_env(render_mode="rgb_array"),
        lambda: FormationVectorEnv(num_envs=2, render_mode="rgb_array"),
    ],
    ids=["gym", "parallel", "vector"],
)
def test_render_before_reset_is_reset_needed(make) -> None:
    env = make()
    with pytest.raises(ResetNeeded, match="call reset"):
        env.render()
    env.reset(seed=0)
    assert env.render() is not None


# -- 7. copies and pickles continue the episode ---------------------------------------------


def _pickled(env):
    return pickle.loads(pickle.dumps(env))


def _same(x, y) -> None:
    if isinstance(x, dict):
        assert x.keys() == y.keys()
        for k in x:
            _same(x[k], y[k])
    elif isinstance(x, tuple | list):
        assert len(x) == len(y)
        for a, b in zip(x, y, strict=True):
            _same(a, b)
    elif isinstance(x, np.ndarray) and x.dtype == object:
        assert x.shape == y.shape
        for a, b in zip(x.ravel(), y.ravel(), strict=True):
            _same(a, b)
    else:
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("how", [copy.deepcopy, _pickled], ids=["deepcopy", "pickle"])
@pytest.mark.parametrize("wrapped", [False, True], ids=["env", "make"])
def test_gym_env_copy_continues_the_episode(how, wrapped: bool) -> None:
    env = (
        gymnasium.make("shoal/Formation-v1", max_episode_steps=12, render_mode="rgb_array")
        if wrapped
        else FormationEnv(render_mode="rgb_array", observation_noise=0.1, start_offset=0.5)
    )
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    shape = env.action_space.shape
    for _ in range(5):
        env.step(rng.uniform(-1, 1, shape).astype(np.float32))
    env.render()
    twin = how(env)
    for _ in range(10):  # past the TimeLimit: both truncate at the same step
        a = rng.uniform(-1, 1, shape).astype(np.float32)
        out, twin_out = env.step(a), twin.step(a)
        _same(out, twin_out)
        if out[2] or out[3]:
            _same(env.reset(), twin.reset())  # the episode seeds continue alike too
    assert twin.render().shape == env.render().shape


@pytest.mark.parametrize("how", [copy.deepcopy, _pickled], ids=["deepcopy", "pickle"])
def test_parallel_env_copy_continues_the_episode(how) -> None:
    env = formation_v1.parallel_env(max_cycles=9, leader_delay=2)
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    dim = env.task.action_dim

    def acts():
        return {a: rng.uniform(-1, 1, dim).astype(np.float32) for a in env.possible_agents}

    for _ in range(4):
        env.step(acts())
    twin = how(env)
    assert twin.agents == env.agents
    for _ in range(5):
        a = acts()
        _same(env.step(a), twin.step(a))
        _same(env.state(), twin.state())
    assert env.agents == twin.agents == []  # the episode ended at max_cycles in both
    _same(env.reset(), twin.reset())


@pytest.mark.parametrize("how", [copy.deepcopy, _pickled], ids=["deepcopy", "pickle"])
@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_vector_env_copy_continues_the_episode(how, mode: str) -> None:
    env = gymnasium.make_vec(
        "shoal/Formation-v1", 3, max_episode_steps=6, autoreset_mode=mode,
        render_mode="rgb_array",
    )  # fmt: skip
    env.reset(seed=[5, 6, 7])
    rng = np.random.default_rng(2)
    for _ in range(4):
        env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
    env.render()
    twin = how(env)
    for _ in range(8):  # through the autoresets
        a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        _same(env.step(a), twin.step(a))
    assert len(twin.render()) == 3
