"""The environments through the real clients of the ecosystem: TorchRL, Gymnasium's wrappers
and vector API, SB3's VecEnv wrappers, PettingZoo's registry and test suite, and the Rerun
viewer's recording read back. No mocks: every test drives the library itself."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium
import numpy as np
import pettingzoo
import pytest
import shoal
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers import TimeAwareObservation
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    seed_test,
    state_test,
)
from pettingzoo.utils.wrappers import OrderEnforcingWrapper
from shoal import formation_v1
from shoal.formation import STEP_FLAGS
from shoal.gym_env import FormationEnv, FormationVectorEnv
from shoal.sb3 import FormationVecEnv

A = 3
OBS = 24 + A
TERMS = ("reward_formation", "reward_effort", "reward_smoothness", "reward_collision")
TORCHRL_PZ_VERSION = "ignore:PettingZoo in TorchRL is tested:UserWarning"


def _expert_rollout(env, steps: int, seed: int = 0):
    """Fly the expert's action (from the info) for up to `steps` steps; returns the step at
    which the episode ended and the flags."""
    _, info = env.reset(seed=seed)
    for k in range(1, steps + 1):
        _, _, term, trunc, info = env.step(info["expert_action"])
        if term or trunc:
            return k, term, trunc
    return None, False, False


# -- infos: the same keys and types after reset and step ------------------------------------


def test_reset_and_step_infos_have_the_same_keys_types_and_shapes() -> None:
    def layout(info: dict) -> dict:
        return {k: (type(v), np.shape(v), np.asarray(v).dtype) for k, v in info.items()}

    env = FormationEnv()
    _, reset_info = env.reset(seed=0)
    _, _, _, _, step_info = env.step(env.action_space.sample())
    assert layout(reset_info) == layout(step_info)
    assert all(reset_info[k] == 0.0 for k in TERMS)
    assert not any(reset_info[k] for k in STEP_FLAGS)
    par = formation_v1.parallel_env()
    _, infos = par.reset(seed=0)
    _, _, _, _, step_infos = par.step({a: np.zeros(A, np.float32) for a in par.agents})
    for a in par.possible_agents:
        assert layout(infos[a]) == layout(step_infos[a]) == layout(reset_info)
    # Every info's reward terms add up to its reward.
    _, infos = par.reset(seed=1)
    _, rewards, *_, infos = par.step({a: np.full(A, 0.3, np.float32) for a in par.agents})
    for a in par.possible_agents:
        assert rewards[a] == pytest.approx(sum(infos[a][k] for k in TERMS), abs=1e-12)


# -- TorchRL --------------------------------------------------------------------------------


def test_torchrl_gymenv_rollout_with_frame_skip_and_infos() -> None:
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    # TorchRL passes frameskip=…; the env's standard TypeError makes it skip frames itself.
    env = GymEnv("shoal/Formation-v1")
    check_env_specs(env)
    td = env.rollout(30)
    assert td["next", "observation"].shape == (30, OBS)
    assert td["action"].shape == (30, A)
    env = GymEnv("shoal/Formation-v1", frame_skip=2).auto_register_info_dict()
    check_env_specs(env)
    td = env.rollout(6)
    np.testing.assert_allclose(td["next", "time"].numpy(), 0.2 * np.arange(1, 7), atol=1e-9)
    assert td["next", "slot_distance"].shape == (6,)
    assert td["next", "expert_action"].shape == (6, A)


@pytest.mark.filterwarnings(TORCHRL_PZ_VERSION)
def test_torchrl_pettingzoo_wrapper_parallel_with_infos_and_state() -> None:
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import MarlGroupMapType, check_env_specs

    par = formation_v1.parallel_env(max_cycles=10)
    env = PettingZooWrapper(par, return_state=True, use_mask=True)
    assert env.group_map == {"follower": ["follower_0", "follower_1"]}
    check_env_specs(env)
    # 25 steps cross two episode ends (max_cycles 10): the wrapper resets by itself.
    td = env.rollout(25, break_when_any_done=False)
    nxt = td["next"]
    assert nxt["state"].shape == (25, par.state_space.shape[0])
    assert nxt["follower", "observation"].shape == (25, 2, OBS)
    info = nxt["follower", "info"]
    assert set(info.keys()) >= {"expert_action", "slot_distance", "time", *TERMS, *STEP_FLAGS}
    reward = nxt["follower", "reward"][..., 0]
    terms = sum(info[k] for k in TERMS)
    np.testing.assert_allclose(reward.numpy(), terms.numpy(), atol=1e-5)
    done = nxt["done"][:, 0].numpy()
    assert done.sum() == 2 and done[9] and done[19]
    # The state's last entry is the elapsed fraction of the episode.
    np.testing.assert_allclose(nxt["state"][:10, -1].numpy(), np.arange(1, 11) / 10, atol=1e-6)
    # Any grouping TorchRL offers.
    one = PettingZooWrapper(
        formation_v1.parallel_env(max_cycles=5),
        return_state=True,
        group_map=MarlGroupMapType.ONE_GROUP_PER_AGENT,
    )
    check_env_specs(one)
    td = one.rollout(5)
    assert td["next", "follower_1", "info", "reward_formation"].shape == (5, 1)


@pytest.mark.filterwarnings(TORCHRL_PZ_VERSION)
def test_torchrl_pettingzoo_wrapper_aec() -> None:
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(formation_v1.env(max_cycles=4), return_state=True, use_mask=True)
    check_env_specs(env)
    td = env.rollout(8)
    assert td["next", "follower_0", "info", "slot_distance"].shape == (8, 1)
    assert td["next", "state"].shape[0] == 8


# -- Gymnasium ------------------------------------------------------------------------------


def test_registered_specs_carry_the_scenarios_episode_length() -> None:
    for env_id in (
        "shoal/Formation-v1",
        "shoal/FormationResidual-v1",
        "shoal/FormationWrench-v1",
        "shoal/FormationTorpedo-v1",
        "shoal/FormationCurrentStep-v1",
    ):
        spec = gymnasium.spec(env_id)
        world = shoal.World(spec.kwargs.get("scenario", "paper"), 1)
        assert spec.max_episode_steps == round(world.duration / world.control_dt)
        env = gymnasium.make(env_id)
        assert env.spec.max_episode_steps == spec.max_episode_steps
        assert env.unwrapped.max_episode_steps is None  # the TimeLimit wrapper truncates
    assert gymnasium.spec("shoal/FormationCurrentStep-v1").max_episode_steps == 600


def test_make_max_episode_steps_sets_the_length() -> None:
    # Longer than the scenario's 1200 steps: the env truncates where the wrapper says.
    env = gymnasium.make("shoal/Formation-v1", max_episode_steps=1500)
    assert env.spec.max_episode_steps == 1500
    assert _expert_rollout(env, 1600) == (1500, False, True)
    # 2000 steps, far beyond current_step's 600 (its leader stays in the
    # workspace; the paper's leaves it at about 200 s).
    env = gymnasium.make("shoal/FormationCurrentStep-v1", max_episode_steps=2000)
    assert _expert_rollout(env, 2100) == (2000, False, True)
    env = gymnasium.make("shoal/Formation-v1", max_episode_steps=7)
    assert _expert_rollout(env, 20) == (7, False, True)
    # The registered length when make gets none; FormationEnv itself keeps the scenario's.
    assert _expert_rollout(gymnasium.make("shoal/FormationCurrentStep-v1"), 700) == (
        600,
        False,
        True,
    )
    assert FormationEnv().max_episode_steps == 1200
    assert _expert_rollout(FormationEnv(max_episode_steps=9), 20) == (9, False, True)


def test_make_vec_reads_the_length_too() -> None:
    vec = gymnasium.make_vec("shoal/Formation-v1", num_envs=2)
    assert vec.max_episode_steps == 1200
    vec = gymnasium.make_vec("shoal/Formation-v1", num_envs=2, max_episode_steps=4)
    vec.reset(seed=0)
    for _ in range(4):
        *_, trunc, _ = vec.step(np.zeros((2, A), np.float32))
    assert trunc.all()


def test_time_aware_observation() -> None:
    env = TimeAwareObservation(
        gymnasium.make("shoal/Formation-v1", max_episode_steps=25), normalize_time=True
    )
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (OBS + 1,)
    assert env.observation_space.contains(obs) and obs[-1] == 0.0
    for k in range(1, 26):
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert obs[-1] == pytest.approx(k / 25)
    assert trunc and not term
    flat = TimeAwareObservation(gymnasium.make("shoal/Formation-v1"))
    assert flat.observation_space.high[-1] == 1200
    obs, _ = flat.reset(seed=0)
    assert flat.observation_space.contains(obs)


def test_make_spec_round_trips() -> None:
    kwargs = {"observation_noise": 0.05, "flow_speed": (0.8, 1.2), "learned": "follower_1"}
    env = gymnasium.make("shoal/Formation-v1", max_episode_steps=12, **kwargs)
    again = gymnasium.make(env.spec)
    assert again.spec == env.spec
    assert again.spec.max_episode_steps == 12
    from_json = gymnasium.make(EnvSpec.from_json(env.spec.to_json()))

    def rollout(e) -> list:
        rng = np.random.default_rng(3)
        out = [e.reset(seed=5)[0]]
        for _ in range(12):
            out.extend(e.step(rng.uniform(-1, 1, A).astype(np.float32))[:4])
        return out

    reference = rollout(env)
    assert reference[-1] is True  # truncated at the spec's 12 steps
    for other in (again, from_json):
        for x, y in zip(reference, rollout(other), strict=True):
            np.testing.assert_array_equal(x, y)


def test_gymnasium_checker_on_made_and_pickled_envs() -> None:
    import pickle

    env = gymnasium.make("shoal/Formation-v1", max_episode_steps=50)
    gym_check_env(env.unwrapped)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped.spec == env.unwrapped.spec
    assert clone.unwrapped.max_episode_steps is None
    assert _expert_rollout(clone, 60) == (50, False, True)


def _vec_pair(mode: AutoresetMode, steps: int, n: int = 3):
    native = gymnasium.make_vec(
        "shoal/Formation-v1", num_envs=n, max_episode_steps=steps, autoreset_mode=mode
    )
    sync = gymnasium.make_vec(
        "shoal/Formation-v1",
        num_envs=n,
        max_episode_steps=steps,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": mode},
    )
    assert isinstance(native, FormationVectorEnv)
    assert native.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"] == mode
    return native, sync


def _assert_infos_agree(native: dict, sync: dict) -> None:
    """The native vector info against SyncVectorEnv's over FormationEnv: the present values
    agree; the native env masks the reward terms and flags where no step was taken, where the
    synchronous one shows the single env's reset info (zeros)."""
    assert {k for k in native if not k.startswith("_")} >= {
        k for k in sync if not k.startswith("_") and not k.startswith("final")
    }
    for key in ("expert_action", "slot_distance", "time"):
        np.testing.assert_array_equal(native["_" + key], sync["_" + key])
        np.testing.assert_array_equal(native[key], sync[key])
    for key in (*TERMS, *STEP_FLAGS):
        mask = native["_" + key]
        assert not (mask & ~sync["_" + key]).any()
        np.testing.assert_array_equal(native[key][mask], sync[key][mask].astype(native[key].dtype))
        assert not np.asarray(native[key][~mask], dtype=float).any()
        assert not np.asarray(sync[key][~mask & sync["_" + key]], dtype=float).any()
    if "final_obs" in sync:
        np.testing.assert_array_equal(native["_final_obs"], sync["_final_obs"])
        for e in np.flatnonzero(sync["_final_obs"]):
            np.testing.assert_array_equal(native["final_obs"][e], sync["final_obs"][e])
        for key in ("slot_distance", *TERMS):
            done = sync["_final_info"]
            np.testing.assert_array_equal(
                native["final_info"][key][done], sync["final_info"][key][done]
            )
    else:
        assert "final_obs" not in native


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_native_vector_env_matches_gymnasium_sync_in_every_autoreset_mode(
    mode: AutoresetMode,
) -> None:
    native, sync = _vec_pair(mode, steps=4)
    rng = np.random.default_rng(0)
    out_n, out_s = native.reset(seed=10), sync.reset(seed=10)
    np.testing.assert_array_equal(out_n[0], out_s[0])
    _assert_infos_agree(out_n[1], out_s[1])
    saw_reset_step = False
    ended = np.zeros(3, dtype=bool)
    for k in range(11):
        resets = []
        if k == 2:  # a partial reset staggers the episodes
            resets.append(np.array([False, True, False]))
        if mode == AutoresetMode.DISABLED and ended.any():
            resets.append(ended.copy())
        for mask in resets:
            out_n = native.reset(options={"reset_mask": mask})
            out_s = sync.reset(options={"reset_mask": mask.copy()})
            np.testing.assert_array_equal(out_n[0], out_s[0])
            _assert_infos_agree(out_n[1], out_s[1])
            ended &= ~mask
        actions = rng.uniform(-1, 1, (3, A)).astype(np.float32)
        out_n, out_s = native.step(actions), sync.step(actions)
        for x, y in zip(out_n[:4], out_s[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        _assert_infos_agree(out_n[4], out_s[4])
        ended = out_n[2] | out_n[3]
        if mode == AutoresetMode.NEXT_STEP and (out_n[1] == 0).any():
            saw_reset_step = True
            e = np.flatnonzero(out_n[1] == 0)[0]
            # The autoreset step: reward 0 and no reward terms presented for it.
            assert not out_n[4]["_reward_formation"][e] and out_n[4]["reward_formation"][e] == 0
            assert out_n[4]["time"][e] == 0.0
    assert saw_reset_step or mode != AutoresetMode.NEXT_STEP


def test_vector_env_autoreset_modes_and_reset_mask() -> None:
    for value in ("SameStep", "same_step", AutoresetMode.SAME_STEP):
        vec = gymnasium.make_vec("shoal/Formation-v1", num_envs=2, autoreset_mode=value)
        assert vec.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    with pytest.raises(ValueError, match="autoreset_mode"):
        FormationVectorEnv(num_envs=2, autoreset_mode="sometimes")
    # Gymnasium itself refuses vector_kwargs for a vector entry point (they are kwargs there).
    with pytest.raises(gymnasium.error.Error, match="vector_kwargs"):
        gymnasium.make_vec(
            "shoal/Formation-v1", num_envs=2, vector_kwargs={"autoreset_mode": "SameStep"}
        )
    vec = FormationVectorEnv(num_envs=2, max_episode_steps=2, autoreset_mode="Disabled")
    vec.reset(seed=0)
    zeros = np.zeros((2, A), np.float32)
    vec.step(zeros)
    *_, trunc, info = vec.step(zeros)
    assert trunc.all()
    np.testing.assert_allclose(info["time"], [0.2, 0.2])
    with pytest.raises(RuntimeError, match="reset_mask"):
        vec.step(zeros)
    _, info = vec.reset(options={"reset_mask": np.array([True, False])})
    assert info["_time"].tolist() == [True, False] and info["time"][0] == 0.0
    with pytest.raises(RuntimeError, match=r"envs \[1\]"):
        vec.step(zeros)
    vec.reset(options={"reset_mask": np.array([False, True])})
    vec.step(zeros)
    for bad in (np.array([1, 0]), np.zeros(3, bool), np.zeros(2, bool), [True, False]):
        with pytest.raises((TypeError, ValueError), match="reset_mask"):
            vec.reset(options={"reset_mask": bad})


def test_vector_env_renders_each_env_with_its_own_trails() -> None:
    vec = FormationVectorEnv(num_envs=2, render_mode="rgb_array", start_offset=2.0)
    vec.reset(seed=0)
    for _ in range(3):
        vec.step(np.zeros((2, A), np.float32))
        frames = vec.render()
    single = FormationEnv(render_mode="rgb_array", start_offset=2.0)
    single.reset(seed=1)
    for _ in range(3):
        single.step(np.zeros(A, np.float32))
        frame = single.render()
    np.testing.assert_array_equal(frames[1], frame)


# -- stable-baselines3 ----------------------------------------------------------------------


def test_sb3_vec_video_recorder_writes_an_mp4(tmp_path) -> None:
    from moviepy import VideoFileClip
    from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor, VecVideoRecorder

    venv = FormationVecEnv(num_envs=2, render_mode="rgb_array", max_episode_steps=6)
    assert venv.metadata["render_fps"] == 10
    venv.reset()
    frames = venv.get_images()
    assert len(frames) == 4 and frames[0].shape == (480, 480, 3) and frames[0] is frames[1]
    rec = VecVideoRecorder(
        VecMonitor(VecCheckNan(venv, raise_exception=True)),
        str(tmp_path),
        record_video_trigger=lambda step: step == 0,
        video_length=10,
        name_prefix="shoal",
    )
    rec.reset()
    rng = np.random.default_rng(0)
    for _ in range(12):  # crosses an episode end (6 steps): rendering follows the resets
        rec.step(rng.uniform(-1, 1, (4, A)).astype(np.float32))
    rec.close()
    (video,) = tmp_path.glob("shoal-step-0-to-step-10.mp4")
    clip = VideoFileClip(str(video))
    try:
        assert clip.size == [480 * 2, 480 * 2]  # 4 sub-envs tiled 2 × 2
        assert clip.fps == 10 and clip.duration == pytest.approx(1.1, abs=0.15)
    finally:
        clip.close()


def test_sb3_get_attr_and_env_method_behave_as_for_a_dummy_vec_env() -> None:
    venv = FormationVecEnv(num_envs=2, learned="follower_0", max_episode_steps=8)
    assert venv.num_envs == 2
    specs = venv.get_attr("spec")
    assert len(specs) == 2 and all(isinstance(s, EnvSpec) for s in specs)
    assert specs[0].max_episode_steps == 8 and specs[0].kwargs["learned"] == ["follower_0"]
    made = gymnasium.make(specs[0])
    assert made.observation_space == venv.observation_space
    assert made.spec.max_episode_steps == 8
    assert venv.get_attr("spec", indices=1)[0] == specs[1]
    assert venv.get_attr("metadata")[0]["render_fps"] == 10
    assert venv.get_attr("action_space") == [venv.action_space] * 2
    assert venv.has_attr("spec") and not venv.has_attr("no_such_attribute")
    venv.seed(3)
    obs = venv.reset()
    # env_method("reset") resets the sub-env as FormationEnv.reset does, seed included.
    [(o1, i1)] = venv.env_method("reset", seed=7, indices=[1])
    single = FormationEnv(max_episode_steps=8)
    np.testing.assert_array_equal(o1, single.reset(seed=7)[0])
    assert set(i1) >= {"expert_action", "slot_distance", *TERMS}
    assert venv.reset_infos[1] is i1
    a = np.zeros((2, A), np.float32)
    a[1] = 0.5
    obs, *_ = venv.step(a)
    np.testing.assert_array_equal(obs[1], single.step(a[1])[0])
    results = venv.env_method("reset")
    assert len(results) == 2 and all(len(r) == 2 for r in results)
    assert venv.env_method("render") == [None, None]
    with pytest.warns(UserWarning, match="rgb_array"):
        assert venv.get_images() == [None, None]


def test_sb3_vecenv_with_several_followers_shares_frames_and_resets() -> None:
    venv = FormationVecEnv(num_envs=2, render_mode="rgb_array")  # 2 worlds × 2 followers
    venv.reset()
    out = venv.env_method("reset", seed=1, indices=[2, 3])
    np.testing.assert_array_equal(out[0][1]["time"], 0.0)
    assert [s.kwargs["learned"] for s in venv.get_attr("spec")] == [
        ["follower_0"],
        ["follower_1"],
    ] * 2
    frames = venv.env_method("render", indices=[0, 1, 2])
    assert frames[0] is frames[1] and frames[2] is not frames[0]


# -- PettingZoo -----------------------------------------------------------------------------


def test_learned_accepts_a_single_name_everywhere() -> None:
    assert formation_v1.parallel_env(learned="follower_1").possible_agents == ["follower_1"]
    assert formation_v1.env(learned="follower_1").possible_agents == ["follower_1"]
    env = FormationEnv(learned="follower_1")
    assert env.task.learned == ["follower_1"]
    assert FormationVectorEnv(num_envs=2, learned="follower_1").task.learned == ["follower_1"]
    assert FormationVecEnv(num_envs=2, learned="follower_1").num_envs == 2
    assert gymnasium.make("shoal/Formation-v1", learned="follower_1").unwrapped.task.learned == [
        "follower_1"
    ]
    with pytest.raises(ValueError, match="not one of"):
        formation_v1.parallel_env(learned="leader")


def test_pettingzoo_naming_and_both_registries() -> None:
    par = formation_v1.parallel_env()
    assert isinstance(par, pettingzoo.ParallelEnv)
    raw = formation_v1.raw_env()
    assert isinstance(raw, pettingzoo.AECEnv) and not isinstance(raw, OrderEnforcingWrapper)
    wrapped = formation_v1.env()
    assert isinstance(wrapped, OrderEnforcingWrapper) and wrapped.unwrapped is not None
    aec = pettingzoo.make("aec", "shoal/formation-v1", learned=["follower_0"], max_cycles=5)
    assert isinstance(aec, pettingzoo.AECEnv) and aec.possible_agents == ["follower_0"]
    aec.reset(seed=0)
    steps = 0
    for agent in aec.agent_iter():
        _, _, term, trunc, _ = aec.last()
        aec.step(None if term or trunc else aec.action_space(agent).sample())
        steps += 1
    assert steps == 6  # 5 cycles of one agent, then its final step(None)
    assert isinstance(pettingzoo.make("parallel", "shoal/formation-v1"), pettingzoo.ParallelEnv)
    assert pettingzoo.spec("aec", "shoal/formation-v1").entry_point == "shoal.formation_v1:env"


def test_pettingzoo_test_suite_on_both_forms() -> None:
    parallel_api_test(formation_v1.parallel_env(), num_cycles=200)
    api_test(formation_v1.env(), num_cycles=60)
    api_test(formation_v1.raw_env(), num_cycles=30)
    seed_test(formation_v1.env, num_cycles=20)
    seed_test(formation_v1.raw_env, num_cycles=10)
    parallel_seed_test(formation_v1.parallel_env)
    state_test(formation_v1.env(), formation_v1.parallel_env(), num_cycles=30)
    max_cycles_test(formation_v1)  # the module itself: env, parallel_env, raw_env


def test_global_state_holds_what_the_docs_say() -> None:
    env = formation_v1.parallel_env(max_cycles=20, learned=["follower_1"])
    task = env.task
    v = task.world.num_vehicles
    assert env.state_space.shape == (OBS + 12 * v + 1,)
    obs, _ = env.reset(seed=2)
    lo, hi = (np.asarray(b) for b in task.world.workspace)
    rng = np.random.default_rng(0)
    for k in range(1, 21):
        obs, *_ = env.step({"follower_1": rng.uniform(-1, 1, A).astype(np.float32)})
        s = env.state()
        assert s.dtype == np.float32 and env.state_space.contains(s)
        np.testing.assert_array_equal(s[:OBS], obs["follower_1"])
        world = task.world.state()
        per_vehicle = s[OBS:-1].reshape(v, 12)
        np.testing.assert_allclose(per_vehicle[:, :3], world["position"][0] - (lo + hi) / 2,
                                   rtol=1e-6, atol=1e-4)  # fmt: skip
        att = world["attitude"][0]
        np.testing.assert_allclose(per_vehicle[:, 6:9], np.sin(att), atol=1e-6)
        np.testing.assert_allclose(per_vehicle[:, 9:12], np.cos(att), atol=1e-6)
        assert s[-1] == pytest.approx(k / 20, abs=1e-6)
    assert not env.agents  # the episode ended and the state is still defined
    assert env.state().shape == env.state_space.shape


# -- the Rerun viewer -----------------------------------------------------------------------


def _read_rrd(path):
    """{entity: {column: values}} of the static and the time-indexed chunks of an .rrd file,
    read with Rerun's own reader (timelines as integers: ns for ``time``)."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    static, series = {}, {}
    for chunk in RrdReader(path).stream().collect().stream():
        batch = chunk.to_record_batch()
        target = static if chunk.is_static else series
        entry = target.setdefault(chunk.entity_path, {})
        for name, column in zip(batch.schema.names, batch.columns, strict=True):
            if pa.types.is_temporal(column.type):
                column = column.cast(pa.int64())
            entry.setdefault(name, []).extend(column.to_pylist())
    return static, series


def test_viewer_recording_reads_back(tmp_path) -> None:
    from shoal import viewer
    from shoal.cli import condition_scenario, fly

    world, rec = fly("paper", "adaptive_smc", [0, 1], 40)
    water = shoal.World(condition_scenario("paper", "water"), 1)
    water.reset(seed=0)
    path = tmp_path / "episode.rrd"
    viewer.write_rrd(path, water, rec, flow_every=10)
    static, series = _read_rrd(path)
    names = world.vehicle_names
    for i, name in enumerate(names):
        entity = series[f"/world/vehicles/{name}"]
        np.testing.assert_allclose(
            np.array(entity["Points3D:positions"])[:, 0], rec.position[:, i], rtol=1e-6
        )
        times = np.array(entity["time"]) / 1e9
        np.testing.assert_allclose(times, rec.time, atol=1e-9)
        assert entity["step"] == list(range(41))
        assert static[f"/world/vehicles/{name}"]["Points3D:labels"] == [[name]]
        assert f"/world/vehicles/{name}/heading" in series
    for name in names[1:]:
        slots = np.array(series[f"/world/slots/{name}"]["Points3D:positions"])[:, 0]
        np.testing.assert_allclose(slots, rec.reference[:, names.index(name), :3], rtol=1e-6)
        dist = np.array(series[f"/metrics/slot_distance/{name}"]["Scalars:scalars"])[:, 0]
        assert dist.shape == (41,) and np.all(dist >= 0)
    path_points = np.array(static["/world/leader_path"]["LineStrips3D:strips"][0][0])
    np.testing.assert_allclose(path_points, rec.reference[:, 0, :3], rtol=1e-6)
    flow = series["/world/flow"]
    assert flow["step"] == [0, 10, 20, 30, 40]
    origins = np.array(flow["Arrows3D:origins"][2])
    vectors = np.array(flow["Arrows3D:vectors"][2])
    u, v, w = shoal.flow_velocity(origins[:, 0], origins[:, 1], origins[:, 2], rec.time[20],
                                  water)  # fmt: skip
    np.testing.assert_allclose(vectors, np.stack([u, v, w], -1) * viewer.FLOW_ARROW_SECONDS,
                               rtol=1e-5, atol=1e-6)  # fmt: skip
    assert "/world/workspace" in static and "/world" in static


def test_viewer_without_a_formation(tmp_path) -> None:
    from shoal import viewer
    from shoal.cli import open_loop_command
    from shoal.episode import record

    world = shoal.World("still_water", 1)
    world.reset(seed=0)
    rec = record(world, 12, open_loop_command(world))
    viewer.write_rrd(tmp_path / "open.rrd", world, rec, formation=False, flow_every=4)
    static, series = _read_rrd(tmp_path / "open.rrd")
    assert not any(e.startswith("/world/slots") for e in series)
    assert "/world/leader_path" not in static
    assert series["/world/flow"]["step"] == [0, 4, 8, 12]


def test_shoal_run_stays_free_of_rerun_without_the_flag() -> None:
    code = (
        "import contextlib, json, sys, shoal.cli\n"
        "with contextlib.suppress(SystemExit):\n"
        "    shoal.cli.main(['run', '--help'])\n"
        "print(json.dumps('rerun' in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "--rerun" in out.stdout
    assert json.loads(out.stdout.splitlines()[-1]) is False


@pytest.mark.slow
def test_shoal_run_rerun_flag(tmp_path, capsys) -> None:
    from shoal.cli import fly, main

    rrd = tmp_path / "paper.rrd"
    assert main(["run", "paper", "--out", str(tmp_path / "out"), "--steps", "20", "--seeds",
                 "2", "--rerun", str(rrd)]) == 0  # fmt: skip
    assert f"wrote {rrd}" in capsys.readouterr().out
    _, series = _read_rrd(rrd)
    _, rec = fly("paper", "adaptive_smc", [0, 1], 20)
    got = np.array(series["/world/vehicles/follower_0"]["Points3D:positions"])[:, 0]
    np.testing.assert_allclose(got, rec.position[:, 1], rtol=1e-6)
