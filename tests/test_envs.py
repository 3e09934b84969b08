"""The environments against their peers' checkers and their own contracts."""

from __future__ import annotations

import pickle
import subprocess
import sys

import gymnasium
import numpy as np
import pytest
import shoal
from gymnasium.utils.env_checker import check_env as gym_check_env
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
)
from pettingzoo.utils.conversions import parallel_to_aec
from shoal import formation_v1
from shoal._core import OBS_PREVIOUS_ACTION
from shoal.gym_env import FormationEnv, FormationVectorEnv

IDS = [
    "shoal/Formation-v1",
    "shoal/FormationResidual-v1",
    "shoal/FormationWrench-v1",
    "shoal/FormationTorpedo-v1",
    "shoal/FormationCurrentStep-v1",
]
# The default scenario, paper, flies three thrusters: A = 3 actions, 24 + A = 27 observations.
A = 3
OBS = 24 + A


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_checker_and_make(env_id: str) -> None:
    env = gymnasium.make(env_id)  # the passive checker runs; warnings are errors here
    gym_check_env(env.unwrapped)
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert "expert_action" in info
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert isinstance(reward, float)
        assert isinstance(terminated, bool)
        assert isinstance(truncated, bool)
    env.close()
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_checker(env_id: str) -> None:
    from stable_baselines3.common.env_checker import check_env

    check_env(gymnasium.make(env_id).unwrapped)


def test_make_from_a_bare_interpreter() -> None:
    code = (
        "import gymnasium; e = gymnasium.make('shoal:shoal/Formation-v1'); "
        "o, _ = e.reset(seed=0); print(o.shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"({OBS},)"


def test_expert_action_in_info_is_in_the_action_space(off_slot_scenario: str) -> None:
    env = FormationEnv(scenario=off_slot_scenario)
    _, info = env.reset(seed=0)
    assert env.action_space.contains(info["expert_action"])
    assert info["slot_distance"] > 2.0
    for _ in range(30):
        _, _, _, _, info = env.step(info["expert_action"])
    # Flying the expert brings the follower onto its slot.
    assert info["slot_distance"] < 1.0
    assert set(info) >= {"reward_formation", "reward_effort", "reward_smoothness",
                         "reward_collision", "diverged"}  # fmt: skip


def test_pettingzoo_checkers() -> None:
    parallel_api_test(formation_v1.parallel_env(), num_cycles=300)
    api_test(parallel_to_aec(formation_v1.parallel_env()), num_cycles=100)
    seed_test(lambda: parallel_to_aec(formation_v1.parallel_env()), num_cycles=20)
    parallel_seed_test(formation_v1.parallel_env)
    render_test(lambda render_mode=None: formation_v1.env(render_mode=render_mode))
    max_cycles_test(formation_v1)  # the module: parallel_env, env and raw_env by PettingZoo's names


def test_pettingzoo_registry_and_spaces() -> None:
    import pettingzoo

    env = pettingzoo.make("parallel", "shoal/formation-v1", learned=["follower_1"])
    assert env.possible_agents == ["follower_1"]
    assert env.observation_space("follower_1") is env.observation_space("follower_1")
    obs, infos = env.reset(seed=0)
    assert env.observation_space("follower_1").contains(obs["follower_1"])
    assert "expert_action" in infos["follower_1"]


def test_pettingzoo_bad_agents_and_actions() -> None:
    env = formation_v1.parallel_env()
    env.reset(seed=0)
    assert env.action_space("follower_0").shape == (A,)
    good = {a: np.zeros(A, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="unknown or finished agents"):
        env.step({**good, "follower_7": np.zeros(A, np.float32)})
    with pytest.raises(ValueError, match="missing"):
        env.step({"follower_0": np.zeros(A, np.float32)})
    with pytest.raises(ValueError, match="shape"):
        env.step({**good, "follower_0": np.zeros(A + 1, np.float32)})
    with pytest.raises(ValueError, match="finite"):
        env.step({**good, "follower_0": np.full(A, np.nan, np.float32)})


@pytest.mark.parametrize(
    ("action", "exc", "match"),
    [
        (np.zeros(A + 1, np.float32), ValueError, "shape"),
        (np.zeros((1, A), np.float32), ValueError, "shape"),
        (np.array([np.nan] * A, np.float32), ValueError, "finite"),
        (np.array([np.inf] * A), ValueError, "finite"),
        (["a"] * A, TypeError, "float array"),
    ],
)
def test_gym_bad_actions(action: object, exc: type[Exception], match: str) -> None:
    env = FormationEnv()
    assert env.action_space.shape == (A,)
    env.reset(seed=0)
    with pytest.raises(exc, match=match):
        env.step(action)  # type: ignore[arg-type]


@pytest.mark.parametrize("scenario", ["paper", "paper_wrench"])
def test_out_of_range_actions_are_clipped(scenario: str) -> None:
    a, b = FormationEnv(scenario=scenario), FormationEnv(scenario=scenario)
    a.reset(seed=2)
    b.reset(seed=2)
    big = np.array([5.0, -3.0, 0.5, -9.0, 1.5, 0.5], np.float32)[: a.action_space.shape[0]]
    oa, ra, *_ = a.step(big)
    ob, rb, *_ = b.step(np.clip(big, -1, 1))
    np.testing.assert_array_equal(oa, ob)
    assert ra == rb


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"speed": 3}, TypeError, "unexpected keyword argument"),
        ({"action_mode": "delta"}, ValueError, "action_mode"),
        ({"learned": ["follower_9"]}, ValueError, "not one of"),
        ({"learned": "all"}, ValueError, "exactly one"),
        ({"others": "lqr"}, ValueError, "others"),
        ({"observation_noise": -1.0}, ValueError, "observation_noise"),
        ({"render_mode": "ascii"}, ValueError, "render_mode"),
    ],
)
def test_bad_env_kwargs(kwargs: dict, exc: type[Exception], match: str) -> None:
    with pytest.raises(exc, match=match):
        FormationEnv(**kwargs)


def test_unknown_kwargs_in_other_adapters() -> None:
    with pytest.raises(TypeError, match="unexpected keyword argument"):
        formation_v1.parallel_env(max_episode_steps=3)
    with pytest.raises(TypeError, match="unexpected keyword argument"):
        gymnasium.make_vec("shoal/Formation-v1", num_envs=2, colour="red")


def _rollout(env, steps: int, seed: int):
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, info)]
    for _ in range(steps):
        a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        out.append(env.step(a))
    return out


def _same(a, b) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, tuple | list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _same(x, y)
    else:
        np.testing.assert_array_equal(a, b)


def test_full_episode_determinism_500_steps() -> None:
    # Same seed → identical observations, rewards and infos over 500 steps.
    _same(_rollout(FormationEnv(), 500, 7), _rollout(FormationEnv(), 500, 7))
    assert not np.array_equal(_rollout(FormationEnv(), 5, 7)[-1][0],
                              _rollout(FormationEnv(), 5, 8)[-1][0])  # fmt: skip


def test_vector_env_any_size_and_threads_equals_single_envs() -> None:
    steps = 500
    ref = [_rollout(FormationEnv(), steps, 0)]
    rng = np.random.default_rng(0)
    for n, threads in ((1, 1), (3, 1), (3, 2)):
        vec = FormationVectorEnv(num_envs=n, threads=threads)
        obs, _ = vec.reset(seed=0)
        np.testing.assert_array_equal(obs[0], ref[0][0][0])
        rng = np.random.default_rng(0)
        for k in range(steps):
            a0 = rng.uniform(-1, 1, (A,)).astype(np.float32)
            actions = np.stack([a0] + [np.zeros(A, np.float32)] * (n - 1))
            obs, rew, term, trunc, info = vec.step(actions)
            o, r, te, tr, inf = ref[0][k + 1]
            np.testing.assert_array_equal(obs[0], o)
            assert rew[0] == r
            assert (term[0], trunc[0]) == (te, tr)
            np.testing.assert_array_equal(info["expert_action"][0], inf["expert_action"])


def test_vector_env_next_step_autoreset() -> None:
    vec = gymnasium.make_vec("shoal/Formation-v1", num_envs=2, max_episode_steps=5)
    assert isinstance(vec, FormationVectorEnv)
    assert vec.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    single = [FormationEnv(max_episode_steps=5) for _ in range(2)]
    obs, _ = vec.reset(seed=4)
    for e, s in enumerate(single):
        np.testing.assert_array_equal(obs[e], s.reset(seed=4 + e)[0])
    zeros = np.zeros((2, A), np.float32)
    for _ in range(5):
        obs, rew, term, trunc, _ = vec.step(zeros)
    assert trunc.all() and not term.any()
    # The next step resets: reward 0, no flags, and the observation of the next episode,
    # which a single env reset with no seed (continuing its RNG) also starts from.
    obs, rew, term, trunc, _ = vec.step(zeros)
    assert (rew == 0).all() and not term.any() and not trunc.any()
    for e, s in enumerate(single):
        for _ in range(5):
            s.step(zeros[e])
        np.testing.assert_array_equal(obs[e], s.reset()[0])


def test_sync_and_async_vectorisation() -> None:
    for mode in ("sync", "async"):
        vec = gymnasium.make_vec("shoal/Formation-v1", num_envs=2, vectorization_mode=mode)
        obs, _ = vec.reset(seed=0)
        obs, _rew, *_ = vec.step(np.zeros((2, A), np.float32))
        assert obs.shape == (2, OBS)
        vec.close()


def test_envs_pickle() -> None:
    env = FormationEnv(scenario="paper_torpedo")
    clone = pickle.loads(pickle.dumps(env))
    _same(_rollout(env, 20, 3), _rollout(clone, 20, 3))
    par = pickle.loads(pickle.dumps(formation_v1.parallel_env()))
    assert par.possible_agents == ["follower_0", "follower_1"]


def test_sb3_vecenv_matches_single_envs_and_its_contracts() -> None:
    from shoal.sb3 import FormationVecEnv

    vec = FormationVecEnv(num_envs=2, learned=["follower_0"], max_episode_steps=8)
    vec.seed(11)
    obs = vec.reset()
    singles = [FormationEnv(max_episode_steps=8) for _ in range(2)]
    for e, s in enumerate(singles):
        np.testing.assert_array_equal(obs[e], s.reset(seed=11 + e)[0])
    rng = np.random.default_rng(1)
    for _ in range(8):
        a = rng.uniform(-1, 1, (2, A)).astype(np.float32)
        obs, rew, done, infos = vec.step(a)
        res = [s.step(a[e]) for e, s in enumerate(singles)]
        for e, (o, r, te, tr, _) in enumerate(res):
            assert rew[e] == np.float32(r)
            assert done[e] == (te or tr)
            if done[e]:
                np.testing.assert_array_equal(infos[e]["terminal_observation"], o)
                assert infos[e]["TimeLimit.truncated"] == (tr and not te)
            else:
                np.testing.assert_array_equal(obs[e], o)
    assert done.all()
    # After the episode end the returned observation is the next episode's start.
    for e, s in enumerate(singles):
        np.testing.assert_array_equal(obs[e], s.reset()[0])


def test_sb3_vecenv_shares_parameters_over_followers() -> None:
    from shoal.sb3 import FormationVecEnv

    vec = FormationVecEnv(num_envs=3)
    assert vec.num_envs == 6  # 3 worlds × 2 learned followers
    obs = vec.reset()
    assert obs.shape == (6, OBS)
    assert len(vec.reset_infos) == 6
    assert vec.get_attr("render_mode") == [None] * 6
    assert vec.env_is_wrapped(gymnasium.Wrapper) == [False] * 6


def test_ppo_learning_smoke() -> None:
    from shoal.sb3 import FormationVecEnv
    from stable_baselines3 import PPO

    model = PPO(
        "MlpPolicy", FormationVecEnv(num_envs=2), n_steps=256, batch_size=128, n_epochs=2,
        seed=0, device="cpu",
    )  # fmt: skip
    model.learn(3072)
    losses = {k: v for k, v in model.logger.name_to_value.items() if "loss" in k}
    assert losses
    assert all(np.isfinite(v) for v in losses.values())


def test_rgb_array_render_and_record_video(tmp_path) -> None:
    env = gymnasium.make("shoal/Formation-v1", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8
    assert frame.shape == (480, 480, 3)
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3  # water, flow, vehicles, slots
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    rec = RecordVideo(
        gymnasium.make("shoal/Formation-v1", render_mode="rgb_array", max_episode_steps=20),
        str(tmp_path / "videos"), episode_trigger=lambda ep: True, disable_logger=True,
    )  # fmt: skip
    rec.reset(seed=0)
    for _ in range(20):
        rec.step(rec.action_space.sample())
    rec.close()
    assert list((tmp_path / "videos").glob("*.mp4"))


def test_shoal_import_registers_everything() -> None:
    assert all(i in gymnasium.registry for i in IDS)
    assert gymnasium.registry["shoal/Formation-v1"].vector_entry_point is not None
    assert shoal.World is not None


def test_randomisation_knobs_are_seeded_per_episode() -> None:
    kwargs = {"start_offset": 1.0, "path_shift": 3.0, "flow_speed": (0.5, 1.5),
              "disturbance_scale": (0.0, 1.0), "model_error": (0.1, 0.3)}  # fmt: skip
    env = FormationEnv(**kwargs)
    o1, _ = env.reset(seed=0)
    o2, _ = env.reset(seed=0)
    o3, _ = env.reset(seed=1)
    np.testing.assert_array_equal(o1, o2)
    assert not np.array_equal(o1, o3)
    # The native vector env draws the same episodes as the single envs.
    vec = FormationVectorEnv(num_envs=2, **kwargs)
    obs, _ = vec.reset(seed=0)
    np.testing.assert_array_equal(obs[0], o1)
    np.testing.assert_array_equal(obs[1], o3)
    with pytest.raises(ValueError, match="pair"):
        FormationEnv(flow_speed=(0.5,))
    with pytest.raises(shoal.ScenarioError, match=r"randomize\.flow_speed"):
        FormationEnv(flow_speed=(1.5, 0.5))


def test_the_supersuit_route_keeps_working() -> None:
    ss = pytest.importorskip("supersuit")
    from stable_baselines3 import PPO

    vec = ss.pettingzoo_env_to_vec_env_v1(formation_v1.parallel_env())
    vec = ss.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="stable_baselines3")
    obs = vec.reset()
    assert obs.shape == (4, OBS)
    PPO("MlpPolicy", vec, n_steps=64, batch_size=64, n_epochs=1, device="cpu").learn(128)


def _reference_observations(task) -> np.ndarray:
    """The observation table of docs/envs.md computed in numpy from the public state."""
    from shoal.kinematics import rotation_matrices

    s, refs, idx = task.world.state(), task.world.references(), task.learned_idx
    rot = rotation_matrices(s["attitude"])
    vel = np.einsum("evij,evj->evi", rot, s["body_velocity"][..., :3])
    rot_t = np.swapaxes(rot[:, idx], -1, -2)
    pos_err = s["position"][:, idx] - refs["eta"][:, idx, :3]
    vel_err = vel[:, idx] - refs["eta_dot"][:, idx, :3]
    att = s["attitude"][:, idx]
    heading = (att[..., 2] - refs["eta"][:, idx, 5] + np.pi) % (2 * np.pi) - np.pi
    angles = np.stack([att[..., 0], att[..., 1], heading], -1)
    rel = s["position"][:, None, :, :] - s["position"][:, idx, None, :]
    dist = np.linalg.norm(rel, axis=-1)
    for li, v in enumerate(idx):
        dist[:, li, v] = np.inf
    near = np.argmin(dist, axis=-1)
    rel_n = np.take_along_axis(rel, near[..., None, None], 2)[:, :, 0]
    rb = np.einsum("elij,elj->eli", rot_t, rel_n)
    bearing = np.arctan2(rb[..., 1], rb[..., 0])
    obs = np.concatenate([
        np.einsum("elij,elj->eli", rot_t, pos_err),
        np.einsum("elij,elj->eli", rot_t, vel_err),
        np.sin(angles), np.cos(angles),
        s["body_velocity"][:, idx],
        np.einsum("elij,ej->eli", rot_t, vel[:, 0]),
        # The previous action is the task's own (no public state holds it): read off the obs.
        task.observations()[..., OBS_PREVIOUS_ACTION : OBS_PREVIOUS_ACTION + A],
        np.stack([np.take_along_axis(dist, near[..., None], -1)[..., 0],
                  np.sin(bearing), np.cos(bearing)], -1),
    ], -1)  # fmt: skip
    return np.clip(obs, task.obs_low, task.obs_high).astype(np.float32)


def test_observations_follow_the_documented_table() -> None:
    env = formation_v1.parallel_env()
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs, *_ = env.step({a: rng.uniform(-1, 1, A).astype(np.float32) for a in env.agents})
        expected = _reference_observations(env.task)
        got = np.stack([obs[a] for a in env.possible_agents])
        np.testing.assert_allclose(got, expected[0], rtol=1e-5, atol=1e-5)


def test_human_render_mode_is_headless_safe() -> None:
    env = gymnasium.make("shoal/Formation-v1", render_mode="human")
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    env.close()


@pytest.mark.parametrize("action_mode", ["absolute", "residual"])
def test_the_vector_info_built_in_the_core_is_the_adapters_own(action_mode: str) -> None:
    # The vector env's info of a step every env took comes from the core in one pass; it is
    # the info the adapter would build (same keys, dtypes, shapes, values), and fresh.
    from shoal.gym_env import FormationVectorEnv

    env = FormationVectorEnv(num_envs=3, action_mode=action_mode)
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(5):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, (3, 3)).astype(np.float32))
    task = env.task
    everyone = np.ones(3, dtype=bool)
    own = env._vector_info(task.outcome(), stepped=everyone, current=everyone)
    assert list(info) == list(own)
    for key, value in own.items():
        assert info[key].dtype == value.dtype and info[key].shape == value.shape, key
        np.testing.assert_array_equal(info[key], value, err_msg=key)
        for internal in task._out.values():
            if isinstance(internal, np.ndarray) and key != "vector_info":
                assert not np.shares_memory(info[key], internal), key
    info["time"][:] = -1.0
    assert (task.time() >= 0).all()


def test_the_task_arguments_table_is_formation_tasks_signature() -> None:
    import inspect

    from shoal.formation import TASK_ARGUMENTS, FormationTask
    from shoal.gym_env import TASK_ARGS

    params = set(inspect.signature(FormationTask.__init__).parameters) - {"self", "num_envs"}
    assert set(TASK_ARGUMENTS) == params  # a new argument is placed in the table
    assert {k for k, a in TASK_ARGUMENTS.items() if a.env} == TASK_ARGS
    assert all(a.env for a in TASK_ARGUMENTS.values() if a.saved)  # saved: an env can take it
    assert all(a.saved for a in TASK_ARGUMENTS.values() if a.meaning)
    with pytest.raises(TypeError, match="expert"):
        gymnasium.make("shoal/Formation-v1", expert=False)  # the task's own, not the envs'
