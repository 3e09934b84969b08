"""Cross-check of the Rust core against the independent NumPy reference (benchmarks/).

The reference re-implements docs/model.md from the page alone; here both run the same
scenarios side by side (without the seeded disturbance, which the reference cannot reproduce)
and must agree to 1e-6 in position and velocity after ~20 s of simulated time: the three paper
presets (thrusters with force allocation on the LAUV without Munk terms, the wrench ablation,
the torpedo with Munk terms), a uniform current, the REMUS 100 (hull lift, cross-flow drag,
damping fade, no Munk terms, fins) and a LAUV at the free surface (buoyancy × s(z)).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from reference_model import ReferenceWorld, jet_max_speed, read_vehicle_model, set_table

shoal = pytest.importorskip("shoal")
from shoal.kinematics import rotation_matrices  # noqa: E402

SECONDS = 20.0
NUM_ENVS = 3
TOL = 1e-6

Actions = Callable[[int, int, int, np.ndarray], np.ndarray]

UNIFORM_FLOW = """
kind = "uniform"
velocity = [0.3, -0.2, 0.05]
layer_divisors = [1.0, 2.0]
"""

# Two REMUS 100 in a big workspace, one cruising forward, one started turning and backing up
# (its actions below), in a uniform current: hull lift and drag on both signs of u_r, cross-flow
# drag from sway and yaw, the damping fade, no Munk terms, the two fins.
REMUS_SCENARIO = """
name = "remus_crosscheck"

[time]
physics_dt = 0.01
control_dt = 0.1

[workspace]
min = [-500.0, -500.0, -10.0]
max = [500.0, 500.0, 200.0]

[[vehicles]]
name = "cruiser"
model = "remus100"
position = [0.0, 0.0, 10.0]

[[vehicles]]
name = "reverser"
model = "remus100"
position = [0.0, 20.0, 12.0]
attitude = [0.1, -0.1, 0.5]
body_velocity = [1.5, 0.1, -0.1, 0.0, 0.02, 0.05]

[actuation]
mode = "wrench"
wrench_limit = [60.0, 20.0, 20.0, 2.0, 10.0, 10.0]

[flow]
kind = "uniform"
velocity = [0.3, -0.2, 0.05]
"""

# LAUVs at the free surface in still water: one starts with its axis 5 cm deep (s ≈ 0.8), one
# 10 cm above the surface (s = 0, it falls in); heave forces then push them up and down through
# the surface. The heave limit is raised so the commands are never clipped. The text is given
# raw to both (the `lauv` preset by name, `free_surface` left to its default, true).
LAUV_DIAMETER = 0.15
FREE_SURFACE_SCENARIO = """
name = "free_surface_crosscheck"

[workspace]
min = [-100.0, -100.0, -5.0]
max = [100.0, 100.0, 20.0]

[[vehicles]]
name = "floater"
model = "lauv"
position = [0.0, 0.0, 0.05]

[[vehicles]]
name = "dropped"
model = "lauv"
position = [0.0, 5.0, -0.1]
attitude = [0.0, 0.05, 0.0]

[actuation]
mode = "wrench"
wrench_limit = [60.0, 60.0, 250.0, 5.0, 20.0, 20.0]

[flow]
kind = "none"
"""

# Every optional term on one inline vehicle, passed as raw text to both (so the defaults are
# cross-checked too: no `strips`, so 20; `density` 1000 instead of 1026): a LAUV hull with the
# Munk terms, quadratic couplings, hull lift, cross-flow drag, the fade and fins.
ALL_TERMS_SCENARIO = """
name = "all_terms"

[workspace]
min = [-200.0, -200.0, -10.0]
max = [200.0, 200.0, 100.0]

[[vehicles]]
name = "auv"
position = [0.0, 0.0, 10.0]
body_velocity = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]

[vehicles.params]
length = 1.08
diameter = 0.15
mass = 18.0
weight = 176.58
buoyancy = 177.0
density = 1000.0
center_of_gravity = [0.0, 0.0, 0.01]
center_of_buoyancy = [0.0, 0.0, 0.0]
inertia = [0.05, 1.77, 1.77]
inertia_products = [0.0, 0.01, 0.0]
added_mass = [1.0, 16.0, 16.0, 0.005, 1.3, 1.3]
linear_damping = [2.4, 23.0, 23.0, 0.3, 9.7, 9.7]
quadratic_damping = [2.4, 80.0, 80.0, 0.0006, 9.1, 9.1]
linear_damping_fade = 1.5
munk_moment = true

[vehicles.params.linear_damping_couplings]
y_r = 11.5
z_q = -11.5
m_w = 3.1
n_v = -3.1

[vehicles.params.quadratic_damping_couplings]
y_rr = 0.3
z_qq = -0.3
m_ww = 1.5
n_vv = -1.5

[vehicles.params.hull_lift]
area = 0.11
span = 0.15
cd0 = 0.1
oswald = 0.8

[vehicles.params.crossflow_drag]
cd = 1.2
draft = 0.15

[[vehicles.params.fins]]
position = [-0.4, 0.0, 0.0]
normal = [0.0, 1.0, 0.0]
lift_constant = 19.7

[[vehicles.params.fins]]
position = [-0.4, 0.0, 0.0]
normal = [0.0, 0.3, 1.0]
lift_constant = 19.7

[actuation]
mode = "wrench"

[flow]
kind = "uniform"
velocity = [0.2, 0.1, 0.0]
"""


def scenario_text(preset: str, flow: str | None = None) -> str:
    """A preset's self-contained TOML without [disturbance], optionally with another [flow]."""
    text = set_table(shoal.World(preset, controllers="external").scenario_toml, "disturbance")
    if flow is not None:
        text = set_table(text, "flow", flow)
    return text


def actions_at(k: int, num_envs: int, num_vehicles: int, limit: np.ndarray) -> np.ndarray:
    """Smoothly varying commands (held over each control step), different per env/vehicle.

    In wrench mode they stay within a fraction of the limits that keeps the vehicles away from
    the pitch singularity; in thruster mode they also exercise the thrust lag and clipping.
    """
    e = np.arange(num_envs)[:, None, None]
    v = np.arange(num_vehicles)[None, :, None]
    i = np.arange(limit.size)[None, None, :]
    phase = 0.05 * k * (1.0 + 0.3 * i) + 0.7 * e + 1.3 * v + 0.4 * i
    if limit.size == 6:  # wrench [X Y Z K M N]
        scale = np.array([0.3, 0.04, 0.04, 0.02, 0.015, 0.05])
        bias = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    else:  # thrusters: mostly forward, differential for yaw, ± heave; overshoots the limit
        scale = np.array([0.8, 0.8, 0.2])
        bias = np.array([0.5, 0.5, 0.0])
    return np.ascontiguousarray((bias + scale * np.sin(phase)) * limit)


def remus_actions(k: int, num_envs: int, num_vehicles: int, limit: np.ndarray) -> np.ndarray:
    """Varied wrenches for the REMUS: vehicle 0 mostly forward (0–45 N), vehicle 1 mostly
    astern (−36–+12 N), both with sway, heave, roll, pitch and yaw commands."""
    e = np.arange(num_envs)[:, None, None]
    v = np.arange(num_vehicles)[None, :, None]
    i = np.arange(limit.size)[None, None, :]
    phase = 0.05 * k * (1.0 + 0.3 * i) + 0.7 * e + 1.3 * v + 0.4 * i
    surge_bias = np.where(v == 1, -0.2, 0.35)
    bias = surge_bias * np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    scale = np.array([0.4, 0.3, 0.3, 0.1, 0.1, 0.15])
    return np.ascontiguousarray((bias + scale * np.sin(phase)) * limit)


def surface_actions(k: int, num_envs: int, num_vehicles: int, limit: np.ndarray) -> np.ndarray:
    """Heave forces of −70…+10 N that lift the LAUVs into the surface and push them back down;
    small surge, sway and moments (little forward speed: the LAUV's Munk moment would pitch it
    over at the surface)."""
    del limit  # absolute forces, well inside the scenario's limits
    e = np.arange(num_envs)[:, None, None]
    v = np.arange(num_vehicles)[None, :, None]
    i = np.arange(6)[None, None, :]
    phase = 0.06 * k + 0.7 * e + 1.3 * v + 0.4 * i
    bias = np.array([0.0, 0.0, -30.0, 0.0, 0.0, 0.0])
    scale = np.array([0.5, 0.5, 40.0, 0.01, 0.05, 0.3])
    return np.ascontiguousarray(bias + scale * np.sin(phase))


def run_side_by_side(
    text: str, actions: Actions = actions_at, min_travel: float = 5.0
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """Step Rust and the reference together and assert they agree at every control step.

    Returns the worst absolute differences and the Rust trajectory (position, attitude and
    body velocity per control step, shape (steps, E, V, ·)).
    """
    rust = shoal.World.from_toml(text, NUM_ENVS, threads=1)
    ref = ReferenceWorld(text, NUM_ENVS)
    assert (rust.num_vehicles, rust.action_dim, rust.substeps) == (
        ref.num_vehicles,
        ref.action_dim,
        ref.substeps,
    )
    limit = np.asarray(rust.action_limit, dtype=np.float64).reshape(-1)
    obs_r, obs_n = rust.reset(seed=0), ref.reset(seed=0)
    start = obs_r["position"]
    np.testing.assert_array_equal(start, obs_n["position"])
    worst = {"position": 0.0, "attitude": 0.0, "body_velocity": 0.0, "thrust": 0.0}
    history: dict[str, list[np.ndarray]] = {"position": [], "attitude": [], "body_velocity": []}
    for k in range(round(SECONDS / rust.control_dt)):
        a = actions(k, NUM_ENVS, rust.num_vehicles, limit)
        obs_r, obs_n = rust.step(a), ref.step(a)
        for key in worst:
            worst[key] = max(worst[key], float(np.abs(obs_r[key] - obs_n[key]).max()))
        for key, rows in history.items():
            rows.append(obs_r[key])
    np.testing.assert_allclose(obs_r["time"], obs_n["time"], rtol=0, atol=1e-12)
    assert (obs_r["status"] == 0).all()
    assert (obs_n["status"] == 0).all()
    # The run is not trivial: the vehicles moved and turned.
    assert np.abs(obs_r["position"] - start).max() > min_travel
    assert worst["position"] < TOL, worst
    assert worst["attitude"] < TOL, worst
    assert worst["body_velocity"] < TOL, worst
    assert worst["thrust"] < TOL, worst
    return worst, {key: np.array(rows) for key, rows in history.items()}


def munk_flags(text: str) -> list[bool]:
    """Each vehicle's munk_moment flag in a self-contained scenario (default true)."""
    cfg = ReferenceWorld(text).config
    return [bool(v["params"].get("munk_moment", True)) for v in cfg["vehicles"]]


def test_paper() -> None:
    """The paper preset: layered, rasterised meandering jet; eq. 24 thrusters with their lag
    (force allocation), flown by the LAUV without Munk terms (`lauv_paper`)."""
    text = scenario_text("paper")
    assert munk_flags(text) == [False, False, False]
    assert ReferenceWorld(text).actuator.mode == "thrusters"
    run_side_by_side(text)


def test_paper_wrench() -> None:
    """The fully actuated ablation (wrench mode), same vehicles and flow."""
    text = scenario_text("paper_wrench")
    assert munk_flags(text) == [False, False, False]
    assert ReferenceWorld(text).actuator.mode == "wrench"
    run_side_by_side(text)


def test_paper_torpedo() -> None:
    """The torpedo preset: three thrusters, the UUV Simulator LAUV with its Munk terms."""
    text = scenario_text("paper_torpedo")
    assert munk_flags(text) == [True, True, True]
    assert ReferenceWorld(text).actuator.mode == "thrusters"
    run_side_by_side(text)


@pytest.mark.parametrize("preset", ["paper_wrench", "paper_torpedo"])
def test_uniform_layered_current(preset: str) -> None:
    """A uniform, depth-layered current with a vertical component (C_A and the Munk terms on
    ν_r ≠ ν, the current's body-frame rotation)."""
    run_side_by_side(scenario_text(preset, UNIFORM_FLOW))


def test_remus100() -> None:
    """REMUS 100 (hull lift and drag, cross-flow drag, damping fade, no Munk terms, fins) in
    wrench mode with varied commands, forward and astern, in a uniform current."""
    text = shoal.World.from_toml(REMUS_SCENARIO, 1).scenario_toml
    params = ReferenceWorld(text).config["vehicles"][0]["params"]
    assert {"hull_lift", "crossflow_drag", "fins"} <= params.keys()
    assert params["munk_moment"] is False
    assert params["linear_damping_fade"] > 0.0
    _, history = run_side_by_side(text, remus_actions)
    # Both signs of the surge velocity relative to the water were flown (the mirrored lift).
    rot = rotation_matrices(history["attitude"])
    u_c = np.einsum("...ji,j->...i", rot, np.array([0.3, -0.2, 0.05]))[..., 0]
    u_r = history["body_velocity"][..., 0] - u_c
    assert u_r.max() > 1.5
    assert u_r.min() < -1.0


def test_free_surface() -> None:
    """LAUVs pushed up and down through the free surface: the buoyancy × s(z) in every regime
    (fully submerged, partly, out of the water)."""
    assert "free_surface = true" in shoal.World.from_toml(FREE_SURFACE_SCENARIO).scenario_toml
    _, history = run_side_by_side(FREE_SURFACE_SCENARIO, surface_actions, min_travel=1.0)
    z = history["position"][..., 2]
    half = 0.5 * LAUV_DIAMETER
    # Out of the water (s = 0), partly out (0 < s < ½), partly in (½ < s < 1), fully in.
    assert (z < -half).any()
    assert ((z > -half) & (z < 0.0)).mean() > 0.05
    assert ((z > 0.0) & (z < half)).mean() > 0.2
    assert (z > half).mean() > 0.2


@pytest.mark.parametrize("density", ["density = 1000.0\n", ""], ids=["1000", "default"])
def test_all_terms_inline(density: str) -> None:
    """One inline vehicle with every optional term, the raw text given to both (defaults too:
    cross-flow strips; density 1000, then left to its default 1026)."""
    text = ALL_TERMS_SCENARIO.replace("density = 1000.0\n", density)
    run_side_by_side(text, remus_actions, min_travel=5.0)


@pytest.mark.parametrize("model", ["lauv", "lauv_paper", "remus100"])
def test_vehicle_presets_agree(model: str) -> None:
    """The reference reads the vehicle presets (and their `base`) as the core does."""
    text = f"""
[[vehicles]]
name = "auv"
model = "{model}"
position = [10.0, 10.0, 10.0]
"""
    ours = read_vehicle_model(model)
    theirs = ReferenceWorld(shoal.World.from_toml(text).scenario_toml).config["vehicles"][0]
    theirs = theirs["params"]
    assert "base" not in ours
    for key, value in ours.items():
        assert theirs[key] == value, key


def test_jet_flow_field_agrees() -> None:
    """The flow fields agree pointwise: jet, speed scale, layers and raster cells."""
    text = scenario_text("paper")
    rust = shoal.World.from_toml(text, 1)
    rust.reset(seed=0)
    ref = ReferenceWorld(text, 1)
    rng = np.random.default_rng(3)
    n = 20_000
    x = rng.uniform(-10.0, 90.0, n)
    y = rng.uniform(-10.0, 90.0, n)
    z = rng.uniform(-2.0, 22.0, n)
    t = rng.uniform(0.0, 300.0, n)
    got = shoal.flow_velocity(x, y, z, t, rust)
    want = ref.flow_velocity(x, y, z, t)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-12)
    # The top layer's peak speed is peak_speed (0.5 m/s), reached somewhere.
    assert np.hypot(want[0], want[1]).max() <= 0.5 + 1e-12
    assert ref.flow.speed_scale * jet_max_speed(1.2, 0.3, 0.82) == pytest.approx(0.5)


def test_submerged_fraction() -> None:
    """s(z) of the reference: the circular segment, ½ at the axis, C¹ at ±D/2."""
    plant = ReferenceWorld(FREE_SURFACE_SCENARIO).plant
    half = 0.5 * LAUV_DIAMETER
    z = np.array([-1.0, -half, 0.0, half, 1.0])[:, None]
    np.testing.assert_allclose(plant.submerged_fraction(z)[:, 0], [0, 0, 0.5, 1, 1], atol=1e-15)
    # Symmetric about the axis, s(z) + s(−z) = 1, and flat at the ends.
    zz = np.linspace(-half, half, 101)[:, None]
    np.testing.assert_allclose(
        plant.submerged_fraction(zz) + plant.submerged_fraction(-zz), 1.0, atol=1e-14
    )
    # Slope 4/(πD) at the axis, → 0 at ±D/2 (continuously differentiable).
    eps = 1e-6
    s_at = plant.submerged_fraction(np.array([[-eps], [eps], [-half + eps], [half - eps]]))[:, 0]
    assert (s_at[1] - s_at[0]) / (2 * eps) == pytest.approx(4 / (np.pi * LAUV_DIAMETER))
    assert s_at[2] / eps < 0.1
    assert (1.0 - s_at[3]) / eps < 0.1


def test_reference_refuses_random_parts() -> None:
    """The seeded disturbance and Gauss–Markov current are not reproduced by the reference."""
    with pytest.raises(NotImplementedError):
        ReferenceWorld(shoal.World("paper").scenario_toml)
    gm = 'kind = "gauss_markov"\nmean = [0.1, 0.0, 0.0]\nstd = [0.05, 0.05, 0.0]\nmax_speed = 0.5'
    with pytest.raises(NotImplementedError):
        ReferenceWorld(scenario_text("paper", gm))
