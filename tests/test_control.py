"""The controllers and the main job as a Python user meets them."""

from __future__ import annotations

import json
import math
import pickle
import subprocess
import sys

import numpy as np
import pytest
import shoal
from shoal.cli import RUNS, main

from conftest import OFF_SLOT_TOML


def test_default_controllers_and_overrides() -> None:
    w = shoal.World("paper")
    assert w.controllers == ["adaptive_smc"] * 3
    w = shoal.World("paper", controllers={"follower_0": "external", 2: "pid"})
    assert w.controllers == ["adaptive_smc", "external", "pid"]
    w.set_controller("leader", "traditional_smc")
    assert w.controllers[0] == "traditional_smc"
    assert 'controller = "traditional_smc"' in w.scenario_toml
    assert shoal.World("still_water").controllers == ["external"]


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"controllers": "smc"}, ValueError, "unknown controller"),
        ({"controllers": {"follower_9": "pid"}}, ValueError, "unknown vehicle"),
        ({"controllers": {"follower_0": 3}}, TypeError, "controller names"),
        ({"controllers": 5}, TypeError, "controller name or a dict"),
        ({"controllers": {7: "pid"}}, ValueError, "out of range"),
    ],
)
def test_bad_controller_arguments(kwargs: dict, exc: type[Exception], match: str) -> None:
    with pytest.raises(exc, match=match):
        shoal.World("paper", **kwargs)


@pytest.mark.parametrize("scenario", ["paper", "paper_wrench", "paper_torpedo"])
def test_expert_action_drives_an_external_follower_like_the_smc(scenario: str) -> None:
    ext = shoal.World(scenario, controllers={"follower_0": "external"}, expert=["follower_0"])
    own = shoal.World(scenario)
    ext.reset(seed=3)
    own.reset(seed=3)
    for _ in range(100):
        expert = ext.expert_action()
        assert expert.shape == (1, 3, ext.action_dim)
        s_ext = ext.step(expert)
        s_own = own.step(np.zeros((1, 3, own.action_dim)))
    np.testing.assert_array_equal(s_ext["position"], s_own["position"])
    # The expert is available without stepping and does not change the world.
    before = ext.state()
    a1, a2 = ext.expert_action(), ext.expert_action()
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(before["position"], ext.state()["position"])


def test_references_control_info_and_metrics() -> None:
    w = shoal.World("paper", 2)
    w.reset(seed=0)
    for _ in range(150):
        w.step(np.zeros((2, 3, w.action_dim)))
    refs = w.references()
    assert refs["eta"].shape == (2, 3, 6)
    # Follower slots sit 4 m behind and 4 m to the side of the leader's path point.
    d = np.linalg.norm(refs["eta"][0, 1, :3] - refs["eta"][0, 0, :3])
    assert math.isclose(d, 4 * math.sqrt(2), rel_tol=1e-9)
    info = w.control_info()
    # The sliding surface lives in the 6 DOF; the command is what is sent (3 thrusts here).
    assert info["sigma"].shape == (2, 3, 6) and info["command"].shape == (2, 3, w.action_dim)
    assert np.all(np.abs(info["command"]) <= w.action_limit + 1e-12)
    m = w.metrics(1)
    f0 = m["followers"]["follower_0"]
    assert 0.0 < f0["formation_score"] <= 1.0
    assert len(f0["position_rmse"]) == 3
    assert m["collision_steps"] == 0 and m["min_separation"] > 1.0
    with pytest.raises(ValueError, match="out of range"):
        w.metrics(2)


def _sigma_sign_flips(toml: str, seed: int = 0) -> tuple[np.ndarray, dict]:
    """Per follower and axis, the fraction of control steps after the paper's 11 s at which σ
    changes sign, and the left follower's metrics."""
    w = shoal.World.from_toml(toml)
    w.reset(seed=seed)
    zero = np.zeros((1, 3, w.action_dim))
    sigma = []
    for _ in range(round(w.duration / w.control_dt)):
        w.step(zero)
        sigma.append(w.control_info()["sigma"][0, 1:, :3].copy())
    s = np.array(sigma)[round(11.0 / w.control_dt) :]
    flips = (np.sign(s[1:]) != np.sign(s[:-1])) & (s[1:] != 0)
    return flips.mean(axis=0), w.metrics()["followers"]["follower_0"]


def test_the_adaptive_smc_does_not_chatter_in_the_paper_scenario() -> None:
    # The implicit discretisation (docs/control.md): σ keeps its sign over runs of steps, the
    # command is smooth, and the left follower still meets Table 2's max after convergence.
    # The explicit (forward-Euler) reading of the same law, the control case, flips σ in
    # about half the steps.
    paper = shoal.World("paper").scenario_toml
    flips, m = _sigma_sign_flips(paper)
    assert flips.max() < 0.10, flips
    table2_max = {"x": 0.05, "y": 0.08, "z": 0.06}
    for axis, bound in zip("xyz", m["position_max"], strict=True):
        assert bound < table2_max[axis], (axis, m["position_max"])
    assert 'discretization = "implicit"' in paper
    explicit = paper.replace('discretization = "implicit"', 'discretization = "explicit"')
    flips_explicit, m_explicit = _sigma_sign_flips(explicit)
    assert flips_explicit.max() > 0.3, flips_explicit
    assert m["chattering_index"] < 0.25 * m_explicit["chattering_index"]


def test_formation_score_is_exp_of_the_squared_slot_distance() -> None:
    # Hand check from the recorded series: mean over samples of exp(−(e/ℓ)²), ℓ = 1 m. The
    # followers start ~2 m off their slots, so e sweeps the whole range of the score.
    from shoal.episode import record

    w = shoal.World.from_toml(OFF_SLOT_TOML)
    w.reset(seed=1)
    rec = record(w, 60)
    e = np.linalg.norm(rec.position_error[:, 1], axis=1)
    assert e.max() > 2.0 and e.min() < 0.5
    expected = np.mean(np.exp(-(e**2)))
    got = w.metrics()["followers"]["follower_0"]["formation_score"]
    assert math.isclose(got, expected, rel_tol=1e-9)


def test_shoal_run_writes_results_matching_the_schema(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    assert main(["run", "paper", "--out", str(out), "--steps", "150", "--seeds", "3"]) == 0
    printed = capsys.readouterr().out
    assert "Table 2, left follower" in printed and "traditional_smc" in printed
    assert "still water" in printed and "3 seeds" in printed
    results = json.loads((out / "results.json").read_text())
    assert results["schema"] == "shoal.results/2"
    assert results["seeds"] == [0, 1, 2]
    assert (results["actuation"], results["allocation"]) == ("thrusters", "force")
    for kind in RUNS:
        for condition in ("water", "still_water"):
            r = results["runs"][kind][condition]
            for key in ("formation_score", "chattering_index", "control_effort"):
                assert isinstance(r[key], float) and math.isfinite(r[key])
            assert r["convergence_time_s"] is None or r["convergence_time_s"] >= 0.0
            assert set(r["followers"]) == {"follower_0", "follower_1"}
            for f in r["followers"].values():
                for kind_err in ("position_error", "velocity_error"):
                    for axis in "xyz":
                        stats = f[kind_err][axis]
                        assert set(stats) == {"min", "max", "rmse"}
                        assert 0.0 <= stats["min"] <= stats["max"]
                        assert stats["rmse"] >= 0.0
            seeds = r["seed_statistics"]
            assert seeds["n"] == 3
            for kind_err in ("position_error", "velocity_error"):
                for axis in "xyz":
                    for stat in ("max", "rmse"):
                        s = seeds["left_follower"][kind_err][axis][stat]
                        tol = 1e-12 * max(1.0, abs(s["mean"]))
                        assert s["n"] == 3
                        assert s["min"] - tol <= s["mean"] <= s["max"] + tol
                        assert s["ci95"] >= 0.0
            # Seed 0 is env 0 of the batch: its value is one of the three the stats summarise.
            one = r["followers"]["follower_0"]["position_error"]["x"]["rmse"]
            s = seeds["left_follower"]["position_error"]["x"]["rmse"]
            assert s["min"] <= one <= s["max"]
        # Still water is the same run without the random water: the seeds agree exactly.
        still = results["runs"][kind]["still_water"]["seed_statistics"]
        assert still["formation_score"]["min"] == still["formation_score"]["max"]
        water = results["runs"][kind]["water"]["seed_statistics"]
        assert water["formation_score"]["min"] < water["formation_score"]["max"]
    assert results["runs"]["adaptive_smc_mpc"]["water"]["mpc"]["solves"] == 300
    for name in (
        "flow_2d.png",
        "flow_3d.png",
        "formation_3d.png",
        "control_inputs.png",
        "phase_portraits.png",
        "tracking_errors.png",
        "mpc_vs_smc.png",
        "ablation.png",
    ):
        assert (out / name).stat().st_size > 10_000, name


def test_shoal_command_reports_bad_scenarios(tmp_path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "shoal", "run", "no_such", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "not a preset" in proc.stderr


def test_the_expert_follows_only_whom_someone_reads() -> None:
    # The adaptive SMC's own vehicles are always followed (it is their controller); an
    # external vehicle only when asked for, and reading an unfollowed one names it.
    w = shoal.World("paper", controllers={"follower_0": "external"})
    assert w.expert == [True, False, True]
    w.reset(seed=0)
    with pytest.raises(ValueError, match=r"does not follow vehicle 1 \("):
        w.expert_action()
    w.follow_expert("follower_0")
    assert w.expert == [True, True, True]
    assert np.isfinite(w.expert_action()).all()
    assert shoal.World("paper", controllers="external", expert=True).expert == [True] * 3
    assert shoal.World("paper", controllers="external", expert=[2]).expert == [False, False, True]
    bad_args = ((1, TypeError), ("leader", TypeError), (["nobody"], ValueError), ([7], ValueError))
    for bad, err in bad_args:
        with pytest.raises(err):
            shoal.World("paper", expert=bad)


@pytest.mark.parametrize("scenario", ["paper", "ocean_v3"])
def test_an_unread_expert_changes_no_output_and_its_request_survives_pickling(scenario: str):
    # Every vehicle external with seeded commands: followed by the expert or not, every output
    # is the same bits (only the unread memory in the saved state differs).
    def fly(expert: bool) -> tuple[list[dict[str, np.ndarray]], shoal.World]:
        w = shoal.World(scenario, 2, controllers="external", expert=expert)
        rng = np.random.default_rng(7)
        outs = [w.reset(seed=5)]
        for _ in range(60):
            a = rng.uniform(-1, 1, (2, w.num_vehicles, w.action_dim)) * w.action_limit
            outs.append(w.step(a * 0.3))
            outs.append(w.control_info())
        return outs, w

    (on, w_on), (off, w_off) = fly(True), fly(False)
    for a, b in zip(on, off, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert [w_on.metrics(e) for e in range(2)] == [w_off.metrics(e) for e in range(2)]
    again = pickle.loads(pickle.dumps(w_off))
    assert again.expert == [False] * 3
    zeros = np.zeros((2, 3, w_on.action_dim))
    np.testing.assert_array_equal(again.step(zeros)["position"], w_off.step(zeros)["position"])
