"""`shoal.Scenario`: the compiled scenario as a typed object — its facts, its variants
(`derive`), its text, and the worlds built from it — as a Python user meets it."""

from __future__ import annotations

import math
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import shoal
from shoal import Scenario, ScenarioError, World
from shoal.cli import OCEAN_RUNS, RUNS, condition_scenario
from shoal.formation import ANALYTIC
from shoal.ocean import PERFECT_LINK, oracle

ROOT = Path(__file__).resolve().parent.parent


def fly(world: World, steps: int = 60, seed: int = 3) -> dict[str, np.ndarray]:
    world.reset(seed=[seed + e for e in range(world.num_envs)])
    zero = np.zeros((world.num_envs, world.num_vehicles, world.action_dim))
    for _ in range(steps):
        state = world.step(zero)
    return state


def assert_same_flight(a: World, b: World, steps: int = 60) -> None:
    sa, sb = fly(a, steps), fly(b, steps)
    assert sa.keys() == sb.keys()
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)  # bit for bit


@pytest.mark.parametrize("name", shoal.scenario_presets())
def test_a_preset_reads_as_the_world_built_from_it(name: str) -> None:
    sc = Scenario(name)
    w = World(name, 1)
    assert sc == w.scenario and sc.to_toml() == w.scenario_toml
    assert (sc.name, sc.physics_dt, sc.control_dt, sc.substeps, sc.duration) == (
        w.scenario_name,
        w.physics_dt,
        w.control_dt,
        w.substeps,
        w.duration,
    )
    assert sc.workspace == w.workspace and sc.vehicle_names == w.vehicle_names
    assert sc.controllers == w.controllers and sc.actuation_mode == w.actuation_mode
    assert sc.action_dim == w.action_dim and sc.action_limit == w.action_limit.tolist()
    assert sc.control_steps == round(w.duration / w.control_dt)
    assert shoal.preset_control_steps(name) == sc.control_steps  # read without compiling
    assert [v["name"] for v in sc.vehicles] == sc.vehicle_names
    assert set(sc.sections) <= set(shoal.SCENARIO_SECTIONS)
    for section in shoal.SCENARIO_SECTIONS:
        assert (sc.section(section) is not None) == (section in sc.sections), section
    assert sc.metrics == {k: sc.section("metrics")[k] for k in shoal.METRICS_DEFAULTS}
    files = sc.flow_files
    assert (sc.flow_kind == "gridded") == bool(files["files"])
    held_out = sc.flow_kind == "gridded" and sc.section("flow")["split"] == "test"
    flown = files["test_files" if held_out else "files"]
    assert [f["file"] for f in w.flow_fields] == [m for fs in flown for m in fs]
    # Its text is a file that loads to it, and it pickles (a Ray task's argument).
    assert Scenario.from_toml(sc.to_toml()) == sc
    assert pickle.loads(pickle.dumps(sc)) == sc


def test_the_defaults_and_the_kinds_are_the_cores() -> None:
    assert Scenario("still_water").metrics == shoal.METRICS_DEFAULTS  # no [metrics] in it
    assert shoal.CONTROLLER_KINDS[-1] == "external"
    assert shoal.ANALYTIC_KINDS == shoal.CONTROLLER_KINDS[:-1] == ANALYTIC == OCEAN_RUNS
    assert set(RUNS) < set(ANALYTIC) and "pid" not in RUNS
    w = World("paper", 1)
    for kind in shoal.CONTROLLER_KINDS:  # every kind the core names, the core accepts
        w.set_controller("follower_0", kind)
        assert w.scenario.controllers[1] == kind
    with pytest.raises(ValueError, match="nosuch"):
        w.set_controller("follower_0", "nosuch")


def test_a_world_is_built_from_a_scenario_and_flies_the_same_bits() -> None:
    sc = Scenario("ocean")
    assert_same_flight(World(sc, 2), World("ocean", 2))
    w = World(sc, 1, controllers={"follower_1": "pid"})
    assert w.scenario.controllers == ["adaptive_smc", "adaptive_smc", "pid"]
    assert sc.controllers == ["adaptive_smc"] * 3  # the Scenario itself is not changed
    assert Scenario(sc) == sc  # a copy


def test_derive_is_the_file_written_with_base() -> None:
    # The still-water condition, as a file would say it and as derive says it: the same world.
    text = 'base = "ocean"\n[flow]\nkind = "none"\n[disturbance]\nbound = [0.0, 0.0, 0.0]\n'
    still = condition_scenario("ocean", "still_water")
    assert still == Scenario.from_toml(text) and still.flow_kind == "none"
    assert_same_flight(World(still, 2), World.from_toml(text, 2))
    # Drop a whole section, then merge one in: the oracle (perfect link, exact navigation).
    sea = Scenario("ocean")
    exact = oracle(sea)
    assert "navigation" not in exact.sections and exact.section("acoustic")["loss"] == 0.0
    assert exact.section("acoustic")["tracking"] == "filter"  # dropped: its default again
    by_hand = sea.section("acoustic")
    assert by_hand is not None and by_hand["position_noise"] == 0.0
    assert exact == sea.derive({"acoustic": dict(PERFECT_LINK)}, drop=["acoustic", "navigation"])
    assert oracle(Scenario("paper_lauv")).sections == Scenario("paper_lauv").sections  # no link
    # Key by key inside a table; a retagged table replaces the base's whole.
    short = sea.derive({"time": {"duration": 12.5}})
    assert short.duration == 12.5 and short.control_dt == sea.control_dt
    assert short.control_steps == 125
    # NumPy's float64 is a Python float: accepted, its value kept.
    assert sea.derive({"time": {"duration": np.float64(12.5)}}) == short
    # Nothing asked: the same scenario.
    assert sea.derive() == sea and sea.derive({}, drop=[]) == sea


def test_relative_paths_in_a_derived_scenario_resolve_against_its_file(tmp_path) -> None:
    shutil.copy(ROOT / "scenarios" / "vehicles" / "lauv.toml", tmp_path / "mine.toml")
    (tmp_path / "s.toml").write_text('base = "still_water"\n')
    sc = Scenario(tmp_path / "s.toml")
    assert sc.base_dir == tmp_path
    entry = {"name": "auv", "model": "mine.toml", "position": [10.0, 40.0, 10.0]}
    derived = sc.derive({"vehicles": [entry]})
    assert derived.vehicles[0]["params"] == Scenario("still_water").vehicles[0]["params"]
    with pytest.raises(ScenarioError, match=r"mine\.toml"):
        Scenario("still_water").derive({"vehicles": [entry]})  # a preset has no folder


@pytest.mark.parametrize(
    ("overrides", "drop", "error", "match"),
    [
        ({"time": {"control_dt": -1.0}}, None, ScenarioError, r"time\.control_dt"),
        ({"time": {"control_dt": math.nan}}, None, ScenarioError, r"time\.control_dt"),
        ({"time": {"duration": 1e308 * 10}}, None, ScenarioError, r"time\.duration"),
        ({"time": {"no_such_key": 1.0}}, None, ScenarioError, "unknown field"),
        ({"acoustic": {"period": "often"}}, None, ScenarioError, "acoustic"),
        ({"base": "paper"}, None, ScenarioError, "base"),
        (None, ["vehicles"], ScenarioError, '"vehicles" is not a section'),
        (None, ["navigaton"], ScenarioError, '"navigaton" is not a section'),
        (None, "acoustic", TypeError, "list of section names"),
        (None, [3], TypeError, "section names are str"),
        (None, 3, TypeError, "list of section names"),
        ("acoustic", None, TypeError, "overrides must be a dict"),
        ({"time": object()}, None, TypeError, r'overrides\["time"\]'),
        ({3: {}}, None, TypeError, "keys are str"),
        ({"time": {"duration": 2**70}}, None, ValueError, "64-bit"),
    ],
)
def test_a_bad_derivation_names_what_is_wrong(overrides, drop, error, match) -> None:
    with pytest.raises(error, match=match):
        Scenario("paper").derive(overrides, drop=drop)


@pytest.mark.parametrize("bad", [3, None, 2.5, b"paper", ["paper"]])
def test_a_bad_scenario_argument_is_a_type_error(bad) -> None:
    with pytest.raises(TypeError, match="scenario must be"):
        Scenario(bad)


def test_an_unknown_scenario_names_the_presets() -> None:
    with pytest.raises(ScenarioError, match=r"not a preset .*paper"):
        Scenario("nosuch")
    with pytest.raises(ValueError, match="no section"):
        Scenario("paper").section("nosuch")
    with pytest.raises(ScenarioError, match="no scenario preset"):
        shoal.preset_control_steps("nosuch")
