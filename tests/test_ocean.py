"""The ocean tier's parts as a user meets them: the leader heard over an acoustic link
(`[acoustic]`, `formation.anchor = "acoustic"`), underwater navigation (`[navigation]`), the
harder sea, the real LAUV's propeller and fins, and the `ocean` preset that combines them."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
import shoal
from gymnasium.utils.env_checker import check_env
from shoal import ocean
from shoal._core import _world_from_state

ACOUSTIC = """
base = "paper"
[formation]
shape = "triangle"
spacing = 4.0
anchor = "acoustic"
[acoustic]
period = {period}
processing_delay = {processing}
loss = {loss}
max_range = {max_range}
"""

NAVIGATION = """
base = "paper"
[navigation]
dvl_noise = 0.01
dvl_bias = {bias}
fix_period = {fix_period}
fix_noise = 0.1
fix_range_noise = 0.005
transceiver = [40.0, 40.0, 0.0]
initial_error = 0.1
"""


FINLESS_LEADER = """
[[vehicles]]
name = "leader"
position = [40.0, 20.0, 4.0]
[vehicles.params]
length = 1.0
diameter = 0.2
mass = 20.0
weight = 196.0
buoyancy = 196.0
center_of_gravity = [0.0, 0.0, 0.01]
inertia = [0.1, 2.0, 2.0]
added_mass = [1.0, 16.0, 16.0, 0.01, 1.0, 1.0]
linear_damping = [2.0, 20.0, 20.0, 0.3, 9.0, 9.0]
quadratic_damping = [2.0, 80.0, 80.0, 0.0, 9.0, 9.0]
"""


def _acoustic(period=1.0, processing=0.2, loss=0.05, max_range=500.0) -> str:
    return ACOUSTIC.format(period=period, processing=processing, loss=loss, max_range=max_range)


def _run(world: shoal.World, steps: int, record=None) -> list:
    zero = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    out = []
    for _ in range(steps):
        state = world.step(zero)
        if record is not None:
            out.append(record(world, state))
    return out


def test_packets_are_lost_as_configured() -> None:
    # 64 envs × 2 followers × 61 broadcasts at ~5.7 m: the loss is 0.3 + 0.7 (r / 400)² ≈ 0.30.
    w = shoal.World.from_toml(_acoustic(period=0.5, loss=0.3, max_range=400.0), 64)
    w.reset(seed=11)
    _run(w, 300)
    info = w.control_info()
    sent = info["packets_sent"][:, 1:].sum()
    received = info["packets_received"][:, 1:].sum()
    assert info["packets_sent"][:, 0].sum() == 0  # the leader hears no one
    assert sent == 64 * 2 * 61  # at t = 0, 0.5, …, 30 s
    r = np.linalg.norm(w.state()["position"][:, 1:] - w.state()["position"][:, :1], axis=-1)
    p_loss = 0.3 + 0.7 * (r.mean() / 400.0) ** 2
    # Binomial: within 4 standard deviations (in flight at the end: at most one per link).
    expected = sent * (1 - p_loss)
    sd = np.sqrt(sent * p_loss * (1 - p_loss))
    assert abs(received - expected) < 4 * sd + 128, (received, expected, sd)


def test_beyond_the_range_nothing_arrives_and_the_followers_dead_reckon() -> None:
    w = shoal.World.from_toml(_acoustic(max_range=3.0), 2)
    w.reset(seed=0)
    ages = _run(w, 100, lambda w, s: w.control_info()["packet_age"][:, 1:].copy())
    info = w.control_info()
    assert info["packets_received"].sum() == 0
    # The age is the time since the start (the mission plan is the last thing known).
    np.testing.assert_allclose(np.array(ages)[-1], 10.0, atol=1e-9)


def test_packets_arrive_after_travel_time_and_processing() -> None:
    # No loss: every second a packet, arriving 0.3 s + range / 1500 m/s later, so at the control
    # step 0.4 s after it was sent; the age cycles through 0.4 … 1.3 s.
    w = shoal.World.from_toml(_acoustic(period=1.0, processing=0.3, loss=0.0), 1)
    w.reset(seed=2)
    ages = np.array(_run(w, 200, lambda w, s: w.control_info()["packet_age"][0, 1:].copy()))
    late = ages[20:]
    assert late.min() == pytest.approx(0.4, abs=1e-9)
    assert late.max() == pytest.approx(1.3, abs=1e-9)
    info = w.control_info()
    # All arrived but the last one, sent at 20 s and still in flight.
    assert np.all(info["packets_received"][0, 1:] == info["packets_sent"][0, 1:] - 1)


def test_the_packet_age_is_observed_and_the_metrics_use_the_truth(tmp_path) -> None:
    (tmp_path / "acoustic.toml").write_text(_acoustic())
    env = gym.make("shoal/Formation-v1", scenario=str(tmp_path / "acoustic.toml"))
    obs, _ = env.reset(seed=4)
    base = env.unwrapped
    world = base.task.world
    assert world.observation_extras == 1
    assert env.observation_space.shape == (shoal._core.OBS_BASE + world.action_dim + 1,)
    for _ in range(25):
        obs, _, _, _, info = env.step(env.action_space.sample() * 0)
    age = world.control_info()["packet_age"][0, 1]
    assert obs[-1] == pytest.approx(age, abs=1e-6)
    # The reward's slot distance is to the true slot (references()), not the believed one.
    refs = world.references()["eta"][0, 1, :3]
    believed = world.control_info()["believed_slot"][0, 1]
    truth = world.state()["position"][0, 1]
    assert info["slot_distance"] == pytest.approx(np.linalg.norm(truth - refs), rel=1e-6)
    assert np.linalg.norm(refs - believed) > 1e-6
    check_env(env.unwrapped, skip_render_check=True)


def _navigation(bias=0.005, fix_period=2.0) -> str:
    return NAVIGATION.format(bias=bias, fix_period=fix_period)


def _nav_errors(toml: str, n: int = 8, steps: int = 600) -> tuple[np.ndarray, np.ndarray]:
    w = shoal.World.from_toml(toml, n)
    w.reset(seed=21)

    def rec(w, s):
        info = w.control_info()
        return info["believed_position"] - s["position"], info["navigation_sigma"]

    out = _run(w, steps, rec)
    return np.array([e for e, _ in out]), np.array([s for _, s in out])


def test_dead_reckoning_drifts_and_the_fixes_bound_it() -> None:
    drift, _ = _nav_errors(_navigation(bias=0.02, fix_period=0.0))
    fixed, sigma = _nav_errors(_navigation(bias=0.02, fix_period=2.0))
    d_drift = np.linalg.norm(drift, axis=-1)
    d_fixed = np.linalg.norm(fixed, axis=-1)
    # Without fixes the error grows with time (a 0.02 m/s bias: ~1 m a minute).
    assert d_drift[-50:].mean() > 4 * d_drift[50:100].mean()
    assert d_drift[-1].mean() > 0.5
    # With fixes it stays bounded: the last minute no worse than the second.
    assert d_fixed[-100:].mean() < 1.5 * d_fixed[100:200].mean()
    assert d_fixed[-100:].mean() < 0.3
    # The filter's own bound holds: each axis within 3 σ at ≥ 97 % of the samples.
    inside = np.abs(fixed[50:]) <= 3 * sigma[50:]
    assert inside.mean() > 0.97, inside.mean()


def test_the_controllers_fly_the_estimate() -> None:
    # Navigation changes what the SMC sees, so the trajectory; the metrics are the truth's.
    w_nav = shoal.World.from_toml(_navigation(), 1)
    w = shoal.World("paper", 1)
    for x in (w_nav, w):
        x.reset(seed=3)
    a = _run(w_nav, 200, lambda w, s: s["position"].copy())
    b = _run(w, 200, lambda w, s: s["position"].copy())
    assert np.abs(np.array(a) - np.array(b)).max() > 1e-3
    m = w_nav.metrics(0)["followers"]["follower_0"]
    assert np.all(np.isfinite(m["position_rmse"]))


OCEAN_PARTS = _acoustic().replace('base = "paper"\n', "") + _navigation().replace(
    'base = "paper"\n', ""
)
COMBINED = 'base = "paper"\n' + OCEAN_PARTS


def _bits(n: int, threads: int, env: int = 3) -> np.ndarray:
    w = shoal.World.from_toml(COMBINED, n, threads=threads)
    w.reset(seed=[100 + e for e in range(n)])
    rows = _run(
        w,
        60,
        lambda w, s: np.concatenate(
            [
                s["position"][env].ravel(),
                w.control_info()["believed_position"][env].ravel(),
                w.control_info()["packet_age"][env].ravel(),
            ]
        ),
    )
    return np.array(rows)


def test_the_link_and_the_navigation_are_the_same_bits_for_any_batch_and_threads() -> None:
    want = _bits(4, 1)
    for n, threads in ((8, 2), (13, 2), (4, 2)):
        np.testing.assert_array_equal(_bits(n, threads), want, err_msg=f"{n} envs {threads}")


def test_a_pickled_world_continues_the_link_and_the_filter_exactly() -> None:
    w = shoal.World.from_toml(COMBINED, 2)
    w.reset(seed=8)
    _run(w, 37)
    copy = pickle.loads(pickle.dumps(w))

    def rec(w, s):
        return np.concatenate(
            [s["position"].ravel(), w.control_info()["believed_position"].ravel()]
        )

    np.testing.assert_array_equal(np.array(_run(copy, 40, rec)), np.array(_run(w, 40, rec)))


@pytest.mark.parametrize(
    ("toml", "match"),
    [
        (_acoustic(period=0.0), r"acoustic\.period"),
        (_acoustic(loss=1.5), r"acoustic\.loss"),
        (_acoustic(max_range=-1.0), r"acoustic\.max_range"),
        (_acoustic(processing=-0.1), r"acoustic\.processing_delay"),
        (_acoustic() + "sound_speed = 0.0\n", r"acoustic\.sound_speed"),
        (_acoustic() + "position_noise = -1.0\n", r"acoustic\.position_noise"),
        (_acoustic() + "latency = 1.0\n", r"an unknown field, expected one of `period`"),
        (_acoustic().replace('anchor = "acoustic"', 'anchor = "leader_path"'), r"acoustic"),
        ('base = "paper"\n[formation]\nanchor = "acoustic"\n', r"needs an \[acoustic\]"),
        (_navigation(bias=-1.0), r"navigation\.dvl_bias"),
        (_navigation(fix_period=-2.0), r"navigation\.fix_period"),
        (_navigation().replace("dvl_noise = 0.01", "dvl_noise = nan"), r"navigation\.dvl_noise"),
        (_navigation() + "usbl = 1\n", r"an unknown field, expected one of `dvl_noise`"),
        (
            _navigation() + "[sensors]\nposition_noise = 0.1\n",
            r"sensors\.position_noise.*navigation",
        ),
    ],
)
def test_bad_ocean_keys_are_named(toml: str, match: str) -> None:
    with pytest.raises(shoal.ScenarioError, match=match):
        shoal.World.from_toml(toml)


def test_an_acoustic_scenario_round_trips_through_its_toml() -> None:
    w = shoal.World.from_toml(COMBINED)
    sc = w.scenario
    assert sc.section("acoustic")["period"] == 1.0 and sc.section("navigation")["fix_period"] == 2.0
    again = shoal.World.from_toml(w.scenario_toml)
    assert again.scenario_toml == w.scenario_toml


def test_the_ocean_preset_is_a_gymnasium_and_a_pettingzoo_env() -> None:
    from pettingzoo.test import parallel_api_test
    from shoal import formation_v1

    env = gym.make("shoal/FormationOcean-v1")
    assert env.spec is not None and env.spec.max_episode_steps == 1800
    assert env.action_space.shape == (5,)  # the propeller's thrust and four fin deflections
    assert env.observation_space.shape == (shoal._core.OBS_BASE + 5 + 1,)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()
    parallel_api_test(formation_v1.parallel_env(scenario="ocean", max_cycles=40), num_cycles=40)


def test_the_ocean_starts_are_off_their_slots_as_configured() -> None:
    w = shoal.World("ocean", 32)
    state = w.reset(seed=list(range(32)))
    slots = w.scenario.vehicles
    start = np.array([v["position"] for v in slots])
    d = np.linalg.norm(state["position"][:, 1:] - start[1:], axis=-1)
    assert d.min() >= 1.0 - 1e-9 and d.max() <= 2.0 + 1e-9
    heading = state["attitude"][:, 1:, 2]
    assert np.abs(heading).max() <= np.radians(30) + 1e-9
    assert np.abs(heading).max() > np.radians(25)  # 64 draws reach near the bound
    np.testing.assert_array_equal(state["attitude"][:, 0, 2], 0.0)  # the leader on its path


def test_the_fins_are_rate_limited_and_bounded_in_the_plant() -> None:
    w = shoal.World("ocean", 1, controllers="external")
    w.reset(seed=0)
    cmd = np.zeros((1, 3, 5))
    cmd[..., 0] = 10.0
    cmd[..., 1:] = [1.0, -1.0, 0.2, 0.0]  # beyond the limit, the other way, inside, zero
    limit = w.action_limit
    np.testing.assert_allclose(limit, [20.0, 0.4363, 0.4363, 0.4363, 0.4363])
    fins = []
    for _ in range(10):
        s = w.step(cmd)
        fins.append(s["fins"][0, 1].copy())
    fins = np.array(fins)
    # Per control step (10 physics steps of 0.01 s) at most 1.5 rad/s × 0.1 s.
    steps = np.abs(np.diff(np.vstack([np.zeros(4), fins]), axis=0))
    assert steps.max() <= 0.15 + 1e-12
    assert fins[-1, 0] == pytest.approx(0.4363, abs=1e-3)  # the servo lag: not quite there
    assert fins[-1, 1] == pytest.approx(-0.4363, abs=1e-3)
    assert np.abs(fins).max() <= 0.4363
    assert 0.19 < fins[-1, 2] <= 0.2 and fins[-1, 3] == 0.0


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        ('[actuation]\nmode = "propeller_fins"\nmax_thrust = -1.0\n', r"actuation\.max_thrust"),
        ('[actuation]\nmode = "propeller_fins"\nmax_deflection = 3.0\n', r"max_deflection"),
        ('[actuation]\nmode = "propeller_fins"\nfin_rate = 0.0\n', r"actuation\.fin_rate"),
        ('[actuation]\nmode = "propeller_fins"\n', r"vehicles\[0\].*4 tail fins"),
        ("[randomize]\nstart_distance = [2.0, 1.0]\n", r"randomize\.start_distance"),
        ("[randomize]\nstart_heading = 4.0\n", r"randomize\.start_heading"),
        ("[randomize.parameter_error]\nmass = 0.95\n", r"randomize\.parameter_error\.mass"),
        (
            "[randomize.parameter_error]\ninertia = 0.1\n",
            r"an unknown field, expected one of `mass`",
        ),
    ],
)
def test_bad_ocean_tier_keys_are_named(extra: str, match: str) -> None:
    # The paper's lauv_paper hulls have four fins; a finless vehicle is refused for the fins.
    toml = 'base = "paper"\n' + extra
    if "tail fins" in match:
        toml = 'base = "paper"\n' + FINLESS_LEADER + extra
    with pytest.raises(shoal.ScenarioError, match=match):
        shoal.World.from_toml(toml)


def _ocean_trajectory(world: shoal.World, steps: int = 150) -> np.ndarray:
    zero = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    rows = []
    for _ in range(steps):
        s = world.step(zero)
        rows.append(np.concatenate([s["position"], s["attitude"], s["fins"]], axis=-1))
    return np.array(rows)


@pytest.mark.parametrize("preset", ["ocean", "ocean_v3"])
def test_the_ocean_is_the_same_bits_on_every_kernel_batch_and_thread_count(preset: str) -> None:
    # The propeller and fins (servo steps lane by lane, lift at every stage), the link, the
    # navigation (ocean_v3: the water-track current) and the per-parameter model error: env 3
    # alone and inside batches.
    seeds = list(range(40, 53))
    alone = shoal.World(preset, 1)
    alone.reset(seed=[seeds[3]])
    want = _ocean_trajectory(alone)[:, 0]
    for n, threads in ((8, 1), (13, 2)):
        for kernel in ("scalar", "avx2", "avx512"):
            world = shoal.World(preset, n, threads=threads)
            try:
                world.kernel = kernel
            except (ValueError, shoal.SimulationError):
                continue  # this CPU lacks the instruction set
            world.reset(seed=seeds[:n])
            got = _ocean_trajectory(world)[:, 3]
            np.testing.assert_array_equal(got, want, err_msg=f"{n} envs {threads} {kernel}")
    # The scalar reference model (vehicle.rs and a classical RK4) agrees to rounding.
    ref = shoal.World(preset, 1)
    ref.kernel = "reference"
    ref.reset(seed=[seeds[3]])
    np.testing.assert_allclose(_ocean_trajectory(ref)[:, 0], want, atol=1e-9, rtol=0)


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        ("[controller.smc]\nresponse_margin = 0.5\n", r"controller\.smc\.response_margin"),
        ("[controller.smc]\nsign_layer = -0.1\n", r"controller\.smc\.sign_layer"),
        ('[controller.smc]\ndiscretization = "tustin"\n', r"an unknown variant"),
        ("[controller.guidance]\nmax_crab = 2.0\n", r"controller\.guidance\.max_crab"),
        ("[controller.guidance]\ncrab_time_constant = 0.0\n", r"guidance\.crab_time_constant"),
    ],
)
def test_bad_controller_keys_of_the_tier_are_named(extra: str, match: str) -> None:
    with pytest.raises(shoal.ScenarioError, match=match):
        shoal.World.from_toml('base = "paper"\n' + extra)


def _ocean_variant(old: str, new: str) -> str:
    text = shoal.World("ocean").scenario_toml
    assert text.count(old) == 1, old
    return text.replace(old, new)


def _flown(text: str, steps: int = 600, seeds: tuple[int, ...] = (0, 1, 2, 3)) -> dict:
    """RMS of the followers' true slot distance after 30 s, and the worst depth belief error."""
    w = shoal.World.from_toml(text, len(seeds))
    w.reset(seed=list(seeds))
    zero = np.zeros((w.num_envs, w.num_vehicles, w.action_dim))
    dist, depth = [], []
    for k in range(steps):
        s = w.step(zero)
        if k >= 300:
            ref = w.references()["eta"][:, 1:, :3]
            dist.append(np.linalg.norm(s["position"][:, 1:] - ref, axis=-1))
            believed = w.control_info()["believed_position"]
            depth.append(np.abs(believed[..., 2] - s["position"][..., 2]))
    return {
        "rms": float(np.sqrt(np.mean(np.square(dist)))),
        "depth_error": float(np.max(depth)),
        "depth_sigma": float(w.control_info()["navigation_sigma"][..., 2].max()),
    }


def test_each_part_of_the_ocean_baseline_earns_its_place() -> None:
    # Seeds 0-3, 30-60 s: the preset against itself with one part taken out. Measured: 0.10 m
    # against 0.20 (the last packet dead-reckoned), 0.26 (the crab angle for the current),
    # 0.15 (the leader's own navigation instead of the relative fix).
    ocean = _flown(shoal.World("ocean").scenario_toml)["rms"]
    assert ocean < 0.13
    last_packet = _flown(_ocean_variant('tracking = "filter"', 'tracking = "last_packet"'))
    crab = _flown(_ocean_variant('current = "measured"', 'current = "crab"'))
    absolute = _flown(_ocean_variant("relative = true", "relative = false"))
    assert ocean < 0.7 * last_packet["rms"], (ocean, last_packet)
    assert ocean < 0.6 * crab["rms"], (ocean, crab)
    assert ocean < 0.8 * absolute["rms"], (ocean, absolute)


def test_the_pressure_sensor_holds_the_depth_estimate() -> None:
    with_sensor = _flown(shoal.World("ocean").scenario_toml, steps=400, seeds=(0, 1))
    without = _flown(_ocean_variant("depth_noise = 0.02\n", ""), steps=400, seeds=(0, 1))
    # 2 cm samples every control step: the estimate stays within a few of them and the filter
    # knows it; USBL alone (0.1 m + 0.5 % of the range every 2 s) wanders several times more.
    assert with_sensor["depth_error"] < 0.06 and with_sensor["depth_sigma"] < 0.01
    assert without["depth_error"] > 2 * with_sensor["depth_error"]
    assert without["depth_sigma"] > 4 * with_sensor["depth_sigma"]


def test_the_ocean_layers_blend_over_their_transition() -> None:
    # Three 6.67 m layers, 2 m transitions: at a boundary the speed is halfway between its
    # layers', a metre away it is the layer's own; the paper's layers are steps.
    x, y, t = np.full(5, 50.0), np.full(5, 45.0), np.zeros(5)
    z = np.array([5.0, 5.6, 20.0 / 3.0, 7.7, 8.5])
    u = shoal.flow_velocity(x, y, z, t, scenario="ocean")[0]
    top, second = u[0], u[0] / 2.4
    assert u[1] == pytest.approx(top, rel=1e-12)
    assert u[2] == pytest.approx(0.5 * (top + second), rel=1e-12)
    assert u[3] == pytest.approx(second, rel=1e-12) and u[4] == pytest.approx(second, rel=1e-12)
    assert np.all(np.diff(u) <= 0.0)
    paper = shoal.flow_velocity(x, y, z, t, scenario="paper")[0]
    assert paper[2] == pytest.approx(paper[4], rel=1e-12)  # the paper: a step at 6.67 m


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ('tracking = "filter"', 'tracking = "kalman"', r"unknown variant"),
        ("track_position_noise = 0.05", "track_position_noise = 0.0", r"track_position_noise"),
        ("track_velocity_noise = 0.03", "track_velocity_noise = nan", r"track_velocity_noise"),
        ("track_acceleration = 0.02", "track_acceleration = -1.0", r"track_acceleration"),
        (
            "track_turn_acceleration = 0.002",
            "track_turn_acceleration = 11.0",
            r"track_turn_acceleration",
        ),
        ("relative_range_noise = 0.02", "relative_range_noise = -0.1", r"relative_range_noise"),
        (
            "relative_bearing_noise = 0.01",
            "relative_bearing_noise = inf",
            r"relative_bearing_noise",
        ),
        ("depth_noise = 0.02", "depth_noise = -0.02", r"navigation\.depth_noise"),
        ("layer_transition = 2.0", "layer_transition = -1.0", r"flow\.layer_transition.*≥ 0"),
        ("layer_transition = 2.0", "layer_transition = 7.0", r"at most one layer"),
        ("raster_cell = 0.0", "raster_cell = 1.0", r"layer_transition.*raster_cell"),
        ('current = "measured"', 'current = "gps"', r"unknown variant"),
    ],
)
def test_bad_keys_of_the_ocean_baseline_are_named(old: str, new: str, match: str) -> None:
    with pytest.raises(shoal.ScenarioError, match=match):
        shoal.World.from_toml(_ocean_variant(old, new))


def test_layer_transitions_need_layers() -> None:
    toml = 'base = "paper"\n[flow]\nkind = "uniform"\nvelocity = [0.2, 0.0, 0.0]\n'
    with pytest.raises(shoal.ScenarioError, match=r"at least two layer_divisors"):
        shoal.World.from_toml(toml + "layer_transition = 1.0\n")
    shoal.World.from_toml(toml + "layer_divisors = [1.0, 2.0]\nlayer_transition = 1.0\n")


# ---------------------------------------------------------------- the current as it is known


def _other_water(text: str) -> str:
    """The same scenario in a different sea: the jet 40 % faster."""
    assert text.count("peak_speed = 0.5\n") == 1
    return text.replace("peak_speed = 0.5\n", "peak_speed = 0.7\n")


@pytest.mark.parametrize(("preset", "estimated"), [("ocean_v3", True), ("ocean", False)])
def test_a_follower_flies_the_current_it_estimated_not_the_sea(preset: str, estimated: bool):
    # Move the true current (the same world's state in a faster jet): a follower that estimates
    # the current from its DVL commands the same until its next sample; the oracle nowcast
    # follows the sea at once.
    world = shoal.World(preset, 1)
    world.reset(seed=[5])
    zero = np.zeros((1, world.num_vehicles, world.action_dim))
    for _ in range(80):
        world.step(zero)
    _, (text, state, threads) = world.__reduce__()
    moved = _world_from_state(_other_water(text), state, threads)
    probe = [np.array([40.0]), np.array([40.0]), np.array([4.0]), np.array([8.0])]
    assert not np.allclose(moved.flow_velocity(*probe, env=0), world.flow_velocity(*probe, env=0))
    same = np.array_equal(moved.expert_action(), world.expert_action())
    assert same == estimated
    if estimated:
        # After a step the estimate has sampled the new sea: the commands part.
        world.step(zero)
        moved.step(zero)
        assert not np.array_equal(moved.expert_action(), world.expert_action())


def test_the_water_track_estimate_is_near_the_current_and_not_it() -> None:
    # End to end, in the jet: the estimate control_info reports errs by its bias, its averaged
    # noise and its lag, a few cm/s, and is never the truth (the Rust test checks the
    # statistics and the lag against the configuration).
    text = shoal.World("ocean_v3").scenario_toml
    world = shoal.World.from_toml(text, 4)
    world.reset(seed=[1, 2, 3, 4])
    zero = np.zeros((4, world.num_vehicles, world.action_dim))
    for _ in range(50):
        world.step(zero)
    info = world.control_info()
    est = info["current_estimate"]
    assert est.shape == (4, world.num_vehicles, 3)
    pos = world.state()["position"]
    t = np.full(world.num_vehicles, world.control_dt * 50)
    truth = np.stack(
        [np.stack(world.flow_velocity(*pos[e].T, t, env=e), axis=-1) for e in range(4)]
    )
    err = np.abs(est - truth)[..., :2]
    # 1 cm/s bias, 2 cm/s noise averaged over 2 s (≈ 0.3 cm/s), 2 s of lag in a sheared jet.
    assert err.max() < 0.1, err.max()
    assert err.mean() > 1e-4  # not the truth


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        ('[navigation]\ncurrent = "adcp"\n', r"an unknown variant"),
        ("[navigation]\ncurrent_noise = 0.02\n", r"navigation\.current_noise.*water_track"),
        ("[navigation]\ncurrent_time_constant = 3.0\n", r"navigation\.current_time_constant"),
        (
            '[navigation]\ncurrent = "water_track"\ncurrent_noise = -0.1\n',
            r"navigation\.current_noise",
        ),
        (
            '[navigation]\ncurrent = "water_track"\ncurrent_bias = nan\n',
            r"navigation\.current_bias",
        ),
        (
            '[navigation]\ncurrent = "water_track"\ncurrent_time_constant = -2.0\n',
            r"navigation\.current_time_constant",
        ),
    ],
)
def test_bad_current_estimate_keys_are_named(extra: str, match: str) -> None:
    with pytest.raises(shoal.ScenarioError, match=match):
        shoal.World.from_toml('base = "ocean"\n' + extra)


def test_the_water_track_defaults_are_written_out() -> None:
    text = shoal.World.from_toml('base = "ocean"\n[navigation]\ncurrent = "water_track"\n')
    toml = text.scenario_toml
    for key in ("current_noise = 0.02", "current_bias = 0.01", "current_time_constant = 2.0"):
        assert key in toml
    assert "current_noise" not in shoal.World("ocean").scenario_toml  # the oracle: none


def test_the_tier_reports_sign_changes_and_reversals_per_step() -> None:
    x = np.array([[1.0, 1.0], [-1.0, 2.0], [-2.0, 0.0], [3.0, -1.0], [4.0, -2.0]])
    # Column 0 changes sign twice in four steps; column 1 meets zero (no change counted).
    np.testing.assert_allclose(ocean.sign_changes(x), [0.5, 0.0])
    world = shoal.World("ocean_v3", 2)
    row = ocean.fly_table(world, [0, 1], steps=400)
    for key in (
        "max_after_p95",
        "max_after_p95_worst",
        "steady_mean",
        "steady_rms",
        "thrust_chattering_n_per_s",
        "fin_rate_rad_per_s",
        "sigma_flips",
        "fin_reversals",
    ):
        assert np.isfinite(row[key]), key  # fmt: skip
    assert row["steady_mean"] <= row["steady_rms"]
    assert 0.0 <= row["sigma_flips"] <= 1.0 and 0.0 <= row["fin_reversals"] <= 1.0
    per_follower = [d for e in row["envs"] for d in e["max_after_per_follower"]]
    assert len(per_follower) == 4
    assert row["max_after_p95"] <= max(per_follower)
