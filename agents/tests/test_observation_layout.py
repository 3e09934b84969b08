"""shoal-agents reads the observation's layout from the core (``shoal._core.observation_layout``)
and restates none of it: an exported policy's contract lists the core's layout, and the
baselines' action size read off an observation follows the core's block sizes (the packet's age
on an acoustic link, the controller state) — for the paper (no extras) and the ocean (acoustic:
extras 1), with and without the controller state, observation versions 1 and 2."""

from __future__ import annotations

import numpy as np
import pytest
import shoal
from shoal._core import (
    OBS_BASE,
    OBS_CONTROLLER_STATE,
    OBSERVATION_VERSIONS,
    observation_bounds,
    observation_layout,
)
from shoal.formation import FormationTask
from shoal_agents.deploy import make_contract, read_contract
from shoal_agents.loading import (
    ACTION_SIZES,
    OBSERVATION_EXTRAS,
    _action_dim,
    load_policy,
    observation_readings,
)

#: (scenario, its action size, its extras): the packet's age is observed on the ocean's link.
SCENARIOS = [("paper", 3, 0), ("ocean", 5, 1), ("paper_wrench", 6, 0)]
CASES = [(s, a, e, v, cs) for s, a, e in SCENARIOS for v in OBSERVATION_VERSIONS
         for cs in (False, True)]  # fmt: skip


def _task(scenario: str, version: int, controller_state: bool) -> FormationTask:
    return FormationTask(scenario=scenario, num_envs=1, learned="all", observation_version=version,
                         controller_state=controller_state)  # fmt: skip


@pytest.mark.parametrize(("scenario", "a", "extras", "version", "cs"), CASES,
                         ids=[f"{c[0]}-v{c[3]}{'-cs' if c[4] else ''}" for c in CASES])  # fmt: skip
def test_the_contract_is_the_core_s_layout(tmp_path, scenario, a, extras, version, cs) -> None:
    task = _task(scenario, version, cs)
    assert (task.action_dim, task.world.observation_extras) == (a, extras)
    core = observation_layout(a, extras, version, cs)
    low, high = observation_bounds(a, extras, cs)
    assert len(core) == task.obs_dim == OBS_BASE + a + extras + cs * OBS_CONTROLLER_STATE
    assert [v["index"] for v in core] == list(range(len(core)))
    assert ("packet_age" in [v["name"] for v in core]) == (extras == 1)
    record = {"scenario": scenario, "observation_version": version, "controller_state": cs}
    c = make_contract(task, b"model", model_name="m.onnx", source="test", record=record)
    ins = c["input"]
    assert ins["values"] == core
    assert ins["shape"] == ["batch", len(core)]
    np.testing.assert_array_equal(ins["low"], low)
    np.testing.assert_array_equal(ins["high"], high)
    np.testing.assert_array_equal([v["low"] for v in core], low)
    np.testing.assert_array_equal([v["high"] for v in core], high)
    assert (ins["observation_version"], ins["controller_state"]) == (version, cs)
    # Read back, the contract's sizes and names are the core's.
    read = read_contract(tmp_path / "m.json", c)
    assert (read["obs_dim"], read["action_dim"]) == (len(core), a)
    assert read["names"] == [v["name"] for v in core]


@pytest.mark.parametrize(("scenario", "a", "extras", "version", "cs"), CASES,
                         ids=[f"{c[0]}-v{c[3]}{'-cs' if c[4] else ''}" for c in CASES])  # fmt: skip
def test_the_baselines_action_size_follows_the_core_s_layout(scenario, a, extras, version,
                                                             cs) -> None:  # fmt: skip
    task = _task(scenario, version, cs)
    task.reset([1])
    obs = task.observations()[0]
    assert obs.shape == (task.num_learned, len(observation_layout(a, extras, version, cs)))
    # Every reading of this size is a layout of the core's, this task's among them.
    readings = observation_readings(obs.shape[-1])
    assert (a, extras, cs) in readings
    for ra, rx, rcs in readings:
        assert len(observation_layout(ra, rx, version, rcs)) == obs.shape[-1]
    for name in ("zero", "random"):
        policy = load_policy(name)
        assert policy.act_in(a)(obs).shape == (len(obs), a)  # what evaluate asks
        if len({r[0] for r in readings}) == 1:
            assert _action_dim(obs, None) == a
            assert policy.act(obs).shape == (len(obs), a)
        else:  # 30 values: 5 actions and the packet's age, or 6 actions
            with pytest.raises(ValueError, match=f"observation of {obs.shape[-1]} values"):
                policy.act(obs)


def test_every_observation_size_is_read_as_the_core_lays_it_out() -> None:
    # By the core's block sizes, not "24 + A": every (A, extras, controller state).
    sizes: dict[int, set[int]] = {}
    for a in ACTION_SIZES:
        for e in OBSERVATION_EXTRAS:
            for cs in (False, True):
                n = OBS_BASE + a + e + cs * OBS_CONTROLLER_STATE
                assert (a, e, cs) in observation_readings(n)
                sizes.setdefault(n, set()).add(a)
    for n, actions in sizes.items():
        obs = np.zeros((2, n), np.float32)
        if len(actions) == 1:
            assert _action_dim(obs, None) == actions.pop()
        else:
            with pytest.raises(ValueError, match=" or ".join(map(str, sorted(actions)))):
                _action_dim(obs, None)
        assert _action_dim(obs, 4) == 4  # a given size is taken as it is
    with pytest.raises(ValueError, match="is no Shoal task's"):
        _action_dim(np.zeros((1, OBS_BASE)), None)


def test_the_action_sizes_and_extras_are_the_core_s() -> None:
    worlds = [shoal.World(p, 1) for p in shoal.scenario_presets()]
    assert {w.action_dim for w in worlds} == set(ACTION_SIZES)
    assert {w.actuation_mode for w in worlds} == {"thrusters", "propeller_fins", "wrench"}
    assert {w.observation_extras for w in worlds} == set(OBSERVATION_EXTRAS)
    with pytest.raises(ValueError, match="extras must be 0 or 1"):
        observation_layout(3, max(OBSERVATION_EXTRAS) + 1)
