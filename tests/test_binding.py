"""The compiled core as a Python user meets it: shapes, errors, seeding, pickling."""

from __future__ import annotations

import pickle
import threading

import numpy as np
import pytest
import shoal

from conftest import random_actions, zero_actions


def test_import_and_presets() -> None:
    assert {"paper", "paper_wrench", "paper_torpedo", "still_water"} <= set(
        shoal.scenario_presets()
    )
    assert {"lauv", "lauv_paper", "remus100"} <= set(shoal.vehicle_presets())
    # The paper flies its equivalent three-thruster model; paper_wrench is the 6-D ablation.
    paper, wrench = shoal.World("paper"), shoal.World("paper_wrench")
    assert (paper.actuation_mode, paper.action_dim) == ("thrusters", 3)
    assert (wrench.actuation_mode, wrench.action_dim) == ("wrench", 6)
    np.testing.assert_array_equal(paper.action_limit, [50.0] * 3)
    np.testing.assert_array_equal(wrench.action_limit, [60.0, 60.0, 60.0, 5.0, 20.0, 20.0])
    assert "meandering_jet" in shoal.preset_toml("paper")
    assert issubclass(shoal.ScenarioError, ValueError)
    assert issubclass(shoal.SimulationError, RuntimeError)
    assert shoal.ScenarioError.__module__ == "shoal"


def test_state_dict_shapes_and_fresh_arrays(paper: shoal.World) -> None:
    a = paper.state()
    b = paper.state()
    shapes = {
        "position": (2, 3, 3),
        "attitude": (2, 3, 3),
        "body_velocity": (2, 3, 6),
        "thrust": (2, 3, 3),
        "applied_wrench": (2, 3, 6),
        "time": (2,),
        "status": (2,),
    }
    assert {k: v.shape for k, v in a.items()} == shapes
    assert a["status"].dtype == np.uint8
    # Fresh objects every call: mutating one does not touch the world or another copy.
    a["position"][:] = 1e9
    np.testing.assert_array_equal(b["position"], paper.state()["position"])
    assert paper.state()["position"][0, 0, 0] != 1e9


def test_step_advances_time_by_control_dt(paper: shoal.World) -> None:
    s = paper.step(zero_actions(paper))
    np.testing.assert_allclose(s["time"], [paper.control_dt] * 2)
    assert paper.substeps == round(paper.control_dt / paper.physics_dt)


@pytest.mark.parametrize(
    ("actions", "exc", "match"),
    [
        # A = the world's action_dim (3 thrusts for the paper fixture).
        (lambda a: np.zeros((2, 3, a - 1)), ValueError, r"shape \[2, 3, {a}\]"),
        (lambda a: np.zeros((3, 3, a)), ValueError, "shape"),
        (lambda a: np.zeros((2, 3, a), dtype=np.int64), TypeError, "dtype float32 or float64"),
        (lambda a: np.zeros((2, 3, a), dtype=np.complex128), TypeError, "dtype"),
        (lambda a: [[[0.0] * a] * 3] * 2, TypeError, "numpy.ndarray"),
        (lambda a: "left", TypeError, "numpy.ndarray"),
    ],
)
def test_bad_actions_raise_named_errors(
    paper: shoal.World, actions: object, exc: type[Exception], match: str
) -> None:
    a = paper.action_dim
    with pytest.raises(exc, match=match.format(a=a)):
        paper.step(actions(a))  # type: ignore[operator]


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_name_the_element(paper: shoal.World, bad: float) -> None:
    a = zero_actions(paper)
    last = paper.action_dim - 1
    a[1, 2, last] = bad
    before = paper.state()
    with pytest.raises(ValueError, match=rf"actions\[1, 2, {last}\] is not finite"):
        paper.step(a)
    # Nothing was stepped.
    np.testing.assert_array_equal(before["position"], paper.state()["position"])
    np.testing.assert_array_equal(before["time"], paper.state()["time"])


def test_fortran_ordered_and_float32_actions_are_read_in_logical_order() -> None:
    rng = np.random.default_rng(1)
    ref, fort, f32 = (shoal.World("paper", 2, controllers="external") for _ in range(3))
    for w in (ref, fort, f32):
        w.reset(seed=4)
    for _ in range(5):
        a = random_actions(ref, rng).astype(np.float32).astype(np.float64)
        s_ref = ref.step(a)
        s_fort = fort.step(np.asfortranarray(a))
        s_f32 = f32.step(a.astype(np.float32))
        # A strided view (every other element of a bigger array) too.
        assert not np.asfortranarray(a).flags.c_contiguous
    np.testing.assert_array_equal(s_ref["position"], s_fort["position"])
    np.testing.assert_array_equal(s_ref["position"], s_f32["position"])
    strided = shoal.World("paper", 2, controllers="external")
    strided.reset(seed=4)
    big = np.zeros((2, 3, 2 * strided.action_dim))
    big[:, :, ::2] = random_actions(strided, rng)
    view = big[:, :, ::2]
    assert not view.flags.c_contiguous
    s1 = strided.step(view)
    s2 = shoal.World("paper", 2, controllers="external")
    s2.reset(seed=4)
    s2 = s2.step(np.ascontiguousarray(view))
    np.testing.assert_array_equal(s1["position"], s2["position"])


@pytest.mark.parametrize("scenario", ["paper", "paper_wrench"])
def test_actions_are_clipped_to_the_limit(scenario: str) -> None:
    a, b = (
        shoal.World(scenario, 1, controllers="external"),
        shoal.World(scenario, 1, controllers="external"),
    )
    a.reset(seed=0)
    b.reset(seed=0)
    shape = (1, 3, a.action_dim)
    big = np.full(shape, 1e6)
    s_big = a.step(big)
    s_lim = b.step(np.broadcast_to(b.action_limit, shape).copy())
    for k in s_big:
        np.testing.assert_array_equal(s_big[k], s_lim[k])
    if a.actuation_mode == "wrench":
        np.testing.assert_array_equal(s_big["applied_wrench"][0, 0], a.action_limit)
    else:
        # The thrusters lag (first order) towards the clipped command: never past the limit,
        # and at it once the lag has died out.
        assert np.all(s_big["thrust"] <= a.action_limit)
        assert np.all(s_big["thrust"] > 0.5 * a.action_limit)
        for _ in range(30):
            s_big = a.step(big)
        np.testing.assert_allclose(s_big["thrust"][0, 0], a.action_limit, rtol=1e-12)


def test_step_before_reset_is_a_simulation_error() -> None:
    w = shoal.World("paper", 1)
    with pytest.raises(shoal.SimulationError, match="reset"):
        w.step(zero_actions(w))


@pytest.mark.parametrize(
    ("seed", "exc", "match"),
    [
        (-1, ValueError, "seed must be a non-negative int"),
        ("abc", TypeError, "seed must be an int"),
        (1.5, TypeError, "seed must be an int"),
        ([1, 2, 3], ValueError, "expected 2 seeds"),
        (True, TypeError, "bool"),
    ],
)
def test_bad_seeds(seed: object, exc: type[Exception], match: str) -> None:
    w = shoal.World("paper", 2)
    with pytest.raises(exc, match=match):
        w.reset(seed=seed)  # type: ignore[arg-type]


def test_seed_convention_env_e_is_spawned_from_the_seed() -> None:
    """An int seed spawns env e's stream from (seed, e); a list gives env e its own seed, as a
    one-env world would take it; None draws fresh entropy (docs/robustness.md)."""
    w = shoal.World("paper", 3)
    w.reset(seed=10)
    keys = w.seeds
    assert len(set(keys)) == 3
    w.reset(seed=10)
    assert w.seeds == keys
    one = shoal.World("paper", 1)
    w.reset(seed=[7, 3, 9])
    for e, s in enumerate([7, 3, 9]):
        one.reset(seed=s)
        assert w.seeds[e] == one.seeds[0]
    w.reset(seed=None)
    assert len(set(w.seeds)) == 3


def test_same_seed_same_trajectory_any_batch_size_and_threads() -> None:
    rng = np.random.default_rng(0)
    dim = shoal.World("paper").action_dim
    acts = [rng.uniform(-20, 20, (64, 3, dim)) for _ in range(20)]
    out = {}
    for n, threads in [(64, 1), (64, 2), (64, None)]:
        w = shoal.World("paper", n, threads=threads, controllers="external")
        w.reset(seed=100)
        for a in acts:
            s = w.step(a)
        out[(n, threads)] = s["position"]
    small = shoal.World("paper", 6, controllers="external")
    small.reset(seed=100)
    for a in acts:
        s1 = small.step(np.ascontiguousarray(a[:6]))
    np.testing.assert_array_equal(out[(64, 1)], out[(64, 2)])
    np.testing.assert_array_equal(out[(64, 1)], out[(64, None)])
    np.testing.assert_array_equal(out[(64, 1)][:6], s1["position"])


@pytest.mark.parametrize("scenario", ["paper", "paper_wrench", "paper_torpedo"])
def test_pickled_world_continues_exactly(scenario: str) -> None:
    rng = np.random.default_rng(3)
    w = shoal.World(scenario, 3, controllers="external")
    w.reset(seed=8)
    for _ in range(7):
        w.step(random_actions(w, rng))
    clone = pickle.loads(pickle.dumps(w))
    assert isinstance(clone, shoal.World)
    for _ in range(20):
        a = random_actions(w, rng)
        s1, s2 = w.step(a), clone.step(a)
    for k in s1:
        np.testing.assert_array_equal(s1[k], s2[k])


def test_unreset_world_pickles_and_still_needs_reset() -> None:
    clone = pickle.loads(pickle.dumps(shoal.World("paper", 1)))
    with pytest.raises(shoal.SimulationError):
        clone.step(zero_actions(clone))


def test_reset_envs_resets_only_those(paper: shoal.World) -> None:
    for _ in range(5):
        paper.step(np.full((2, 3, paper.action_dim), 5.0))
    s = paper.reset_envs([1], [1])
    assert s["time"][0] > 0
    assert s["time"][1] == 0
    fresh = shoal.World("paper", 2, controllers="external")
    fresh.reset(seed=0)
    np.testing.assert_array_equal(s["position"][1], fresh.state()["position"][1])
    with pytest.raises(ValueError, match="out of range"):
        paper.reset_envs([2])
    with pytest.raises(ValueError, match="expected 2 seeds"):
        paper.reset_envs([0, 1], [1])


def test_gil_is_released_while_stepping() -> None:
    w = shoal.World("paper", 512)
    w.reset(seed=0)
    a = zero_actions(w)
    ticks = 0
    done = threading.Event()

    def count() -> None:
        nonlocal ticks
        while not done.is_set():
            ticks += 1

    t = threading.Thread(target=count)
    t.start()
    for _ in range(5):
        w.step(a)
    done.set()
    t.join()
    assert ticks > 1000


def test_scenario_errors_name_the_field(tmp_path) -> None:
    text = shoal.World("paper").scenario_toml
    cases = {
        "physics_dt = 0.01": ("physics_dt = 0.0", "time.physics_dt"),
        "mass = 18.0": ("mass = -3.0", "vehicles[0].params.mass"),
        "position = [36.0, 16.0, 4.0]": ("position = [36.0, 95.0, 4.0]", "vehicles[1].position"),
        "layer_divisors = [1.0, 2.4, 4.0]": ("layer_divisors = [1.0, 0.0, 4.0]", "layer_divisors"),
        "peak_speed = 0.5": ("peak_sped = 0.5", "an unknown field, expected one of `peak_speed`"),
    }
    for old, (new, needle) in cases.items():
        assert old in text, old
        bad = text.replace(old, new, 1)
        with pytest.raises(
            shoal.ScenarioError, match=needle.replace("[", r"\[").replace("]", r"\]")
        ):
            shoal.World.from_toml(bad)
        path = tmp_path / "bad.toml"
        path.write_text(bad)
        with pytest.raises(shoal.ScenarioError):
            shoal.World(str(path))
    with pytest.raises(shoal.ScenarioError, match="not a preset"):
        shoal.World("no_such_scenario")
    with pytest.raises(ValueError, match="num_envs"):
        shoal.World("paper", 0)


def test_scenario_file_with_relative_vehicle_model(tmp_path) -> None:
    (tmp_path / "boat.toml").write_text(shoal.preset_toml("lauv"))
    text = shoal.preset_toml("still_water").replace('model = "lauv"', 'model = "boat.toml"')
    (tmp_path / "s.toml").write_text(text)
    w = shoal.World(str(tmp_path / "s.toml"))
    assert w.vehicle_names == ["auv"]
    assert shoal.World.from_toml(w.scenario_toml).scenario_toml == w.scenario_toml
