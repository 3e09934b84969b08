"""Cross-check of the Rust core against the independent NumPy reference (benchmarks/).

The reference re-implements docs/model.md from the page alone; here both run the same
scenarios side by side (without the seeded disturbance, which the reference cannot reproduce)
and must agree to 1e-6 in position and velocity after ~20 s of simulated time.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from reference_model import ReferenceWorld, jet_max_speed, set_table

shoal = pytest.importorskip("shoal")

SECONDS = 20.0
NUM_ENVS = 3
TOL = 1e-6

UNIFORM_FLOW = """
kind = "uniform"
velocity = [0.3, -0.2, 0.05]
layer_divisors = [1.0, 2.0]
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


def run_side_by_side(text: str) -> None:
    """Step Rust and the reference together and assert they agree at every control step."""
    rust = shoal.World.from_toml(text, NUM_ENVS, threads=1)
    ref = ReferenceWorld(text, NUM_ENVS)
    assert (rust.num_vehicles, rust.action_dim, rust.substeps) == (
        ref.num_vehicles,
        ref.action_dim,
        ref.substeps,
    )
    limit = np.asarray(rust.action_limit, dtype=np.float64).reshape(-1)
    obs_r, obs_n = rust.reset(seed=0), ref.reset(seed=0)
    np.testing.assert_array_equal(obs_r["position"], obs_n["position"])
    worst = {"position": 0.0, "attitude": 0.0, "body_velocity": 0.0, "thrust": 0.0}
    for k in range(round(SECONDS / rust.control_dt)):
        a = actions_at(k, NUM_ENVS, rust.num_vehicles, limit)
        obs_r, obs_n = rust.step(a), ref.step(a)
        for key in worst:
            worst[key] = max(worst[key], float(np.abs(obs_r[key] - obs_n[key]).max()))
    np.testing.assert_allclose(obs_r["time"], obs_n["time"], rtol=0, atol=1e-12)
    assert (obs_r["status"] == 0).all()
    assert (obs_n["status"] == 0).all()
    # The run is not trivial: the vehicles moved and turned.
    assert np.abs(obs_r["position"] - rust.reset(seed=0)["position"]).max() > 5.0
    assert worst["position"] < TOL, worst
    assert worst["attitude"] < TOL, worst
    assert worst["body_velocity"] < TOL, worst
    assert worst["thrust"] < TOL, worst


def test_paper_wrench() -> None:
    """The paper preset (layered, rasterised meandering jet; wrench mode)."""
    run_side_by_side(scenario_text("paper"))


def test_paper_thrusters() -> None:
    """The paper preset with the three-thruster model (eq. 24) and its first-order lag."""
    run_side_by_side(scenario_text("paper_thrusters"))


def test_uniform_layered_current() -> None:
    """A uniform, depth-layered current with a vertical component."""
    run_side_by_side(scenario_text("paper", UNIFORM_FLOW))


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


def test_reference_refuses_random_parts() -> None:
    """The seeded disturbance and Gauss–Markov current are not reproduced by the reference."""
    with pytest.raises(NotImplementedError):
        ReferenceWorld(shoal.World("paper").scenario_toml)
    gm = 'kind = "gauss_markov"\nmean = [0.1, 0.0, 0.0]\nstd = [0.05, 0.05, 0.0]\nmax_speed = 0.5'
    with pytest.raises(NotImplementedError):
        ReferenceWorld(scenario_text("paper", gm))
