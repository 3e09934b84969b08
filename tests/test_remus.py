"""Open-loop behaviour of the REMUS 100 and of a floating LAUV, against known references.

REMUS 100: Fossen's Python Vehicle Simulator (remus100.py) cruises at 2.554 m/s with its
propeller at 1525 rpm, which delivers 39.84 N there. The same constant surge force, with no
current, must settle at that speed straight and level, and a yaw-rate kick at cruise must die
out (the hull with its fins is directionally stable). The NumPy reference (benchmarks/) flies
the same open-loop run and must agree.

Free surface: the LAUV is buoyant by 0.42 N; released at rest at 2 m depth it rises and floats
with its axis just below the surface (docs/model.md, "The free surface"), and without the free
surface it would keep rising into the air.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference_model import ReferenceWorld

shoal = pytest.importorskip("shoal")

CRUISE_FORCE = 39.84  # N, Fossen's propeller at 1525 rpm and 2.554 m/s
CRUISE_SPEED = 2.554  # m/s
CRUISE_SECONDS = 150.0
KICK_RATE = 0.02  # rad/s
LAUV_DIAMETER = 0.15

REMUS_OPEN_LOOP = """
name = "remus_open_loop"

[time]
physics_dt = 0.01
control_dt = 0.1
duration = 200.0

[workspace]
min = [-1000.0, -1000.0, -10.0]
max = [1000.0, 1000.0, 200.0]

[[vehicles]]
name = "remus"
model = "remus100"
position = [0.0, 0.0, 10.0]

[actuation]
mode = "wrench"

[flow]
kind = "none"
"""

LAUV_FLOAT = """
name = "lauv_float"

[time]
physics_dt = 0.01
control_dt = 0.1
duration = 300.0

[workspace]
min = [-50.0, -50.0, -10.0]
max = [50.0, 50.0, 20.0]
free_surface = {free_surface}

[[vehicles]]
name = "lauv"
model = "lauv"
position = [0.0, 0.0, 2.0]

[actuation]
mode = "wrench"

[flow]
kind = "none"
"""


def surge(world: shoal.World | ReferenceWorld, force: float) -> np.ndarray:
    """A constant surge force for every vehicle, nothing else."""
    a = np.zeros((world.num_envs, world.num_vehicles, 6))
    a[..., 0] = force
    return a


def fly(world: shoal.World | ReferenceWorld, action: np.ndarray, seconds: float) -> dict:
    """Step with one held action; returns the per-control-step history of the state."""
    history: dict[str, list[np.ndarray]] = {"position": [], "attitude": [], "body_velocity": []}
    for _ in range(round(seconds / world.control_dt)):
        obs = world.step(action)
        for key, rows in history.items():
            rows.append(obs[key][0, 0])
    assert (obs["status"] == 0).all()
    return {key: np.array(rows) for key, rows in history.items()}


@pytest.fixture(scope="module")
def cruise() -> tuple[shoal.World, dict]:
    """The REMUS after 150 s of 39.84 N surge force from rest at 10 m depth."""
    world = shoal.World.from_toml(REMUS_OPEN_LOOP, 1)
    world.reset(seed=0)
    history = fly(world, surge(world, CRUISE_FORCE), CRUISE_SECONDS)
    return world, history


def test_remus_cruises_at_fossens_speed(cruise: tuple[shoal.World, dict]) -> None:
    """39.84 N → 2.554 m/s ± 2 %, straight and level, steady."""
    _, h = cruise
    u, v, w, p, q, r = h["body_velocity"][-1]
    roll, pitch, yaw = h["attitude"][-1]
    assert u == pytest.approx(CRUISE_SPEED, rel=0.02)
    assert abs(pitch) < math.radians(1.0)
    assert abs(roll) < math.radians(0.1)
    # Straight: no sway, no turn, on the initial heading and track.
    assert abs(yaw) < 1e-6
    assert abs(h["position"][-1, 1]) < 1e-6
    assert max(abs(v), abs(p), abs(r)) < 1e-6
    # Level: the depth has settled (the start-up transient sinks it < 1 m).
    depth = h["position"][:, 2]
    assert abs(depth[-1] - 10.0) < 1.0
    assert abs(depth[-1] - depth[-11]) < 1e-3  # < 1 mm/s over the last second
    assert abs(w) < 1e-3
    assert abs(q) < 1e-3
    # Steady: the speed no longer changes.
    assert abs(h["body_velocity"][-1, 0] - h["body_velocity"][-101, 0]) < 1e-3


def test_remus_yaw_kick_decays(cruise: tuple[shoal.World, dict]) -> None:
    """A yaw rate of 0.02 rad/s set at cruise dies out within 10 s and does not come back."""
    world, h = cruise
    nu = h["body_velocity"][-1].copy()
    nu[5] = KICK_RATE
    world.set_vehicle_state(0, 0, h["position"][-1].tolist(), h["attitude"][-1].tolist(), nu)
    after = fly(world, surge(world, CRUISE_FORCE), 30.0)
    r = np.abs(after["body_velocity"][:, 5])
    steps = round(10.0 / world.control_dt)
    # Below 0.002 rad/s for good within 10 s (it swings through zero once, to −0.0027 rad/s
    # at 1.9 s, and stays below 0.002 from 2.7 s on), and no growth afterwards.
    large = np.flatnonzero(r >= 0.002)
    settled = large[-1] + 1 if large.size else 0
    assert settled < steps
    assert r[steps:].max() < 0.002
    # The envelope keeps shrinking; it ends at rest in yaw, still cruising.
    assert r[2 * steps :].max() <= r[steps : 2 * steps].max()
    assert r[-1] < 1e-4
    assert after["body_velocity"][-1, 0] == pytest.approx(CRUISE_SPEED, rel=0.02)
    assert abs(after["attitude"][-1, 0]) < math.radians(1.0)


def test_remus_open_loop_matches_reference() -> None:
    """The Rust core and the NumPy reference fly the same 150 s cruise and the yaw kick."""
    rust = shoal.World.from_toml(REMUS_OPEN_LOOP, 1)
    ref = ReferenceWorld(rust.scenario_toml, 1)
    rust.reset(seed=0)
    ref.reset(seed=0)
    h_rust = fly(rust, surge(rust, CRUISE_FORCE), CRUISE_SECONDS)
    h_ref = fly(ref, surge(ref, CRUISE_FORCE), CRUISE_SECONDS)
    for key in h_rust:
        np.testing.assert_allclose(h_ref[key], h_rust[key], rtol=0, atol=1e-6, err_msg=key)
    nu = h_rust["body_velocity"][-1].copy()
    nu[5] = KICK_RATE
    state = (h_rust["position"][-1].tolist(), h_rust["attitude"][-1].tolist(), nu.tolist())
    rust.set_vehicle_state(0, 0, *state)
    ref.set_vehicle_state(0, 0, *state)
    k_rust = fly(rust, surge(rust, CRUISE_FORCE), 10.0)
    k_ref = fly(ref, surge(ref, CRUISE_FORCE), 10.0)
    for key in k_rust:
        np.testing.assert_allclose(k_ref[key], k_rust[key], rtol=0, atol=1e-6, err_msg=key)


def float_lauv(free_surface: bool) -> tuple[shoal.World, dict]:
    text = LAUV_FLOAT.format(free_surface=str(free_surface).lower())
    world = shoal.World.from_toml(text, 1)
    world.reset(seed=0)
    return world, fly(world, np.zeros((1, 1, 6)), 300.0)


def test_lauv_floats_at_the_surface() -> None:
    """Released at rest at 2 m with no command, the LAUV (+0.42 N) rises and floats."""
    world, h = float_lauv(True)
    params = ReferenceWorld(world.scenario_toml).config["vehicles"][0]["params"]
    assert params["diameter"] == LAUV_DIAMETER
    assert params["buoyancy"] - params["weight"] == pytest.approx(0.42)
    half = 0.5 * LAUV_DIAMETER
    z = h["position"][:, 2]
    assert -half < z[-1] < half
    assert z.min() > -half  # never out of the water
    assert z[0] > 1.9 and z[-1] < 0.1  # it did rise
    # It stays there: the last 100 s within a millimetre, at rest.
    last = z[-1000:]
    assert -half < last.min() and last.max() < half
    assert last.max() - last.min() < 1e-3
    assert np.abs(h["body_velocity"][-1]).max() < 1e-4
    # Where it floats, B·s(z) = W (the reference's s(z)).
    plant = ReferenceWorld(world.scenario_toml).plant
    s = float(plant.submerged_fraction(np.array([[z[-1]]]))[0, 0])
    assert params["buoyancy"] * s == pytest.approx(params["weight"], abs=1e-3)


def test_lauv_without_free_surface_rises_into_the_air() -> None:
    """With free_surface = false nothing stops the buoyant LAUV at z = 0."""
    _, h = float_lauv(False)
    assert h["position"][-1, 2] < -1.0
