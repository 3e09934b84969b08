"""Hostile input, round 3: every numeric key of `[acoustic]`, `[navigation]`, `[actuation]` with
mode = "propeller_fins" (and the vehicles' `[[fins]]` it deflects), `[disturbance]`, the
model-error keys and the start-offset keys (docs/robustness.md).

Each key, given NaN, ±Inf, 1e308, a negative value or zero where neither means anything, a
value past its physical bound, or a value of the wrong type (a string, a bool, a table, an
array of the wrong length), is a one-line `ScenarioError` that names the field, never an abort,
a panic, a hang, a traceback or a NaN in a trajectory; a meaningful value (zero or negative
where it means something) is accepted, kept as given and flown finitely.

The key list is written out here (from the structs: `AcousticConfig`, `NavigationConfig`,
`PropellerFinsConfig`, `Fin`, `DisturbanceConfig`, `RandomizeConfig`, `ParameterError` and
`ControllerConfig::model_error`), so it cannot shrink unnoticed: a test checks that every
numeric key the resolved presets write is in it. None of these sections can be set per vehicle
(`[[vehicles]]` has no such keys); the fins are per vehicle, tested on one follower.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest
import shoal
from shoal import Scenario, ScenarioError, World

NAN, INF = float("nan"), float("inf")


@dataclass(frozen=True)
class Key:
    """One scenario key: its dotted name (as errors name it), the preset that enables its
    section, what kind of number it is, values that mean something (accepted) and further
    values of the right type that do not (refused)."""

    field: str
    base: str
    # positive: > 0 (periods, rates, time steps, speeds, things divided by);
    # nonneg: 0 means something (none, no lag, no noise), negative does not;
    # signed: any sign means something; count: an integer ≥ 1;
    # vec3 / vec3+: three numbers (any sign / ≥ 0);
    # range+ / range0 / range: [lo, hi] with lo ≤ hi and 0 < lo / 0 ≤ lo / any sign.
    kind: str
    good: tuple = ()
    bad: tuple = ()


FIN = "vehicles[1].params.fins[0]"

KEYS: tuple[Key, ...] = (
    # [acoustic] (AcousticConfig)
    Key("acoustic.period", "ocean", "positive", (2.0, 0.1), (0.04, 4000.0)),
    Key("acoustic.processing_delay", "ocean", "nonneg", (0.5,), (61.0,)),
    Key("acoustic.sound_speed", "ocean", "positive", (1480.0,), (50.0, 20_000.0)),
    Key("acoustic.loss", "ocean", "nonneg", (0.2, 1.0), (1.5,)),
    Key("acoustic.max_range", "ocean", "positive", (1000.0,), ()),
    Key("acoustic.position_noise", "ocean", "nonneg", (0.03,), (101.0,)),
    Key("acoustic.velocity_noise", "ocean", "nonneg", (0.01,), (11.0,)),
    Key("acoustic.track_position_noise", "ocean", "positive", (0.2,), (101.0,)),
    Key("acoustic.track_velocity_noise", "ocean", "positive", (0.05,), (11.0,)),
    Key("acoustic.track_acceleration", "ocean", "positive", (0.05,), (11.0,)),
    Key("acoustic.track_turn_acceleration", "ocean", "positive", (0.005,), (11.0,)),
    Key("acoustic.relative_range_noise", "ocean", "nonneg", (0.05,), (101.0,)),
    Key("acoustic.relative_bearing_noise", "ocean", "nonneg", (0.02,), (1.5,)),
    # [navigation] (NavigationConfig)
    Key("navigation.dvl_noise", "ocean", "nonneg", (0.02,), (11.0,)),
    Key("navigation.dvl_bias", "ocean", "nonneg", (0.01,), (11.0,)),
    Key("navigation.fix_period", "ocean", "nonneg", (1.0,), (4000.0,)),
    Key("navigation.fix_noise", "ocean", "nonneg", (0.5,), (1001.0,)),
    Key("navigation.fix_range_noise", "ocean", "nonneg", (0.01,), (1.5,)),
    Key("navigation.transceiver", "ocean", "vec3", ([10.0, -5.0, 0.0], [-20.0, 90.0, 3.0]), ()),
    Key("navigation.initial_error", "ocean", "nonneg", (0.5,), (101.0,)),
    Key("navigation.depth_noise", "ocean", "nonneg", (0.05,), (101.0,)),
    Key("navigation.current_noise", "ocean_v3", "nonneg", (0.03,), (11.0,)),
    Key("navigation.current_bias", "ocean_v3", "nonneg", (0.02,), (11.0,)),
    Key("navigation.current_time_constant", "ocean_v3", "nonneg", (5.0,), (4000.0,)),
    # [actuation] mode = "propeller_fins" (PropellerFinsConfig)
    Key("actuation.max_thrust", "ocean", "positive", (30.0,), (2e4,)),
    Key("actuation.max_reverse", "ocean", "nonneg", (5.0,), (2e4,)),
    Key("actuation.time_constant", "ocean", "nonneg", (0.2,), (11.0,)),
    Key("actuation.max_deflection", "ocean", "positive", (0.3,), (1.5,)),
    Key("actuation.fin_rate", "ocean", "positive", (1.0,), (101.0,)),
    Key("actuation.fin_time_constant", "ocean", "nonneg", (0.05,), (11.0,)),
    # the fins it deflects (a vehicle's [[fins]], Fin)
    Key(f"{FIN}.position", "ocean", "vec3", ([-0.8, 0.0, 0.1],), ()),
    Key(f"{FIN}.normal", "ocean", "vec3", ([0.0, 1.0, 0.0], [0.0, -2.0, 0.0]), ([0.0, 0.0, 0.0],)),
    Key(f"{FIN}.lift_constant", "ocean", "nonneg", (5.0,), ()),
    # [disturbance] (DisturbanceConfig) and its per-episode multiplier
    Key("disturbance.bound", "ocean", "vec3+", ([1.0, 0.0, 3.0],), ([2e4, 0.0, 0.0],)),
    Key("disturbance.components", "ocean", "count", (1, 16), (17,)),
    Key("disturbance.frequency_range", "ocean", "range+", ([0.02, 0.2],), ([0.01, 60.0],)),
    Key("randomize.disturbance", "ocean", "range0", ([0.5, 1.5], [0.0, 1.0]), ([0.0, 11.0],)),
    Key("randomize.flow_speed", "ocean", "range0", ([0.5, 1.5], [0.0, 0.0]), ([0.0, 11.0],)),
    # the model-error keys
    Key("controller.model_error", "paper", "signed", (-0.3, 0.25), (0.9, -0.9, 5.0)),
    Key("randomize.model_error", "paper", "range", ([-0.2, 0.3],), ([-0.95, 0.0], [0.0, 0.95])),
    Key("randomize.parameter_error.mass", "ocean", "nonneg", (0.1,), (0.9,)),
    Key("randomize.parameter_error.added_mass", "ocean", "nonneg", (0.1,), (0.9,)),
    Key("randomize.parameter_error.damping", "ocean", "nonneg", (0.1,), (0.9,)),
    Key("randomize.parameter_error.buoyancy", "ocean", "nonneg", (0.1,), (0.9,)),
    # the start-offset keys
    Key("randomize.start_offset", "paper", "nonneg", (2.0,), (1001.0,)),
    Key("randomize.path_shift", "paper", "nonneg", (3.0,), (1001.0,)),
    Key("randomize.start_distance", "ocean", "range0", ([0.5, 3.0], [0.0, 0.0]), ([0.0, 1001.0],)),
    Key("randomize.start_heading", "ocean", "nonneg", (0.3,), (3.2,)),
)

# Keys that are not numbers: a wrong type is still a ScenarioError naming the field.
NON_NUMERIC: tuple[tuple[str, str, tuple], ...] = (
    ("acoustic.tracking", "ocean", (1.0, True, "nope", [1.0], {"x": 1.0})),
    ("acoustic.relative", "ocean", (1, 1.0, "yes", [True], {"x": 1.0})),
    ("navigation.current", "ocean", (3, True, "nope", ["oracle"])),
    ("actuation.mode", "ocean", (1, True, "nope", {"x": 1.0})),
)

# What each kind refuses besides the key's own `bad` values.
WRONG_TYPES = ("1.0", True, {"x": 1.0}, [1.0], [])
NON_FINITE = (NAN, INF, -INF, 1e308, -1e308)


def hostile(key: Key) -> list[object]:
    k = key.kind
    if k in ("positive", "nonneg", "signed"):
        out: list[object] = [*NON_FINITE, *WRONG_TYPES]
        if k == "positive":
            out += [0.0, -1.0, -1e-9]
        elif k == "nonneg":
            out += [-1.0, -1e-9]
    elif k == "count":
        out = [0, -1, 1.5, 2.0, 10**9, -(10**12), NAN, INF, 1e308, "3", True, {"x": 1}, [3]]
    elif k in ("vec3", "vec3+"):
        out = [[1.0, x, 1.0] for x in NON_FINITE]
        out += [[1.0, 2.0], [1.0, 2.0, 3.0, 4.0], [], [1.0, "x", 1.0], [True, 1.0, 1.0]]
        out += [[1.0, [1.0], 1.0], [1.0, {"x": 1.0}, 1.0], "1.0", True, 1.0, {"x": 1.0}]
        if k == "vec3+":
            out += [[1.0, -1.0, 1.0]]
    else:  # range+, range0, range
        out = [[x, 1.0] for x in NON_FINITE] + [[0.1, x] for x in NON_FINITE]
        out += [[0.5, 0.4], [0.1], [0.1, 0.2, 0.3], [], [0.1, "x"], [True, 0.2], "0.1", 0.1]
        out += [{"x": 0.1}, True]
        if k == "range+":
            out += [[0.0, 0.1], [-0.1, 0.1]]
        elif k == "range0":
            out += [[-0.1, 1.0], [-1.0, -0.5]]
    return out + list(key.bad)


def accepted(key: Key) -> list[object]:
    out = list(key.good)
    if key.kind == "nonneg":
        out.append(0.0)
    if key.kind == "signed":
        out.append(0.0)
    return out


def tv(v: object) -> str:
    """A TOML value (scalars, arrays, inline tables)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int | str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(tv(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {tv(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def resolved(base: str) -> dict:
    return tree(Scenario(base))


def tree(sc: Scenario) -> dict:
    """The resolved scenario as nested dicts: its sections and vehicles (``Scenario``)."""
    return {**{name: sc.section(name) for name in sc.sections}, "vehicles": sc.vehicles}


def fin_scenario(key: Key, value: object) -> str:
    """The preset with its [[vehicles]] written out inline, follower 1's first fin edited."""
    cfg = resolved(key.base)
    name = key.field.rsplit(".", 1)[1]
    cfg["vehicles"][1]["params"]["fins"][0][name] = value
    lines = [f'base = "{key.base}"']
    for v in cfg["vehicles"]:
        lines.append("[[vehicles]]")
        lines += [f"{k} = {tv(x)}" for k, x in v.items()]
    return "\n".join(lines) + "\n"


def scenario(key: Key, value: object) -> str:
    if key.field.startswith("vehicles["):
        return fin_scenario(key, value)
    section, name = key.field.rsplit(".", 1)
    return f'base = "{key.base}"\n[{section}]\n{name} = {tv(value)}\n'


def case_id(v: object) -> str:
    return re.sub(r"\s+", "", tv(v))[:40]


HOSTILE = [pytest.param(k, v, id=f"{k.field}={case_id(v)}") for k in KEYS for v in hostile(k)]
ACCEPTED = [pytest.param(k, v, id=f"{k.field}={case_id(v)}") for k in KEYS for v in accepted(k)]


def assert_names(message: str, field: str) -> None:
    assert "\n" not in message.strip(), message
    assert "panicked" not in message and "Traceback" not in message, message
    assert field in message, f"{field!r} not named in {message!r}"


@pytest.mark.parametrize(("key", "value"), HOSTILE)
def test_a_hostile_value_is_a_scenario_error_naming_the_field(key: Key, value: object) -> None:
    with pytest.raises(ScenarioError) as err:
        World.from_toml(scenario(key, value), 1)
    assert_names(str(err.value), key.field)


@pytest.mark.parametrize(("field", "base", "values"), NON_NUMERIC)
def test_a_wrong_type_of_a_non_numeric_key_names_the_field(
    field: str, base: str, values: tuple
) -> None:
    section, name = field.rsplit(".", 1)
    for v in values:
        with pytest.raises(ScenarioError) as err:
            World.from_toml(f'base = "{base}"\n[{section}]\n{name} = {tv(v)}\n', 1)
        assert_names(str(err.value), field)


def lookup(cfg: dict, field: str) -> object:
    """The value of `field` in a resolved scenario (a key left out is its zero default)."""
    node: object = cfg
    for part in re.findall(r"[a-z_0-9]+|\[\d+\]", field):
        if part.startswith("["):
            node = node[int(part[1:-1])]  # type: ignore[index]
        elif part in node:  # type: ignore[operator]
            node = node[part]  # type: ignore[index]
        else:
            return 0.0
    return node


def fly(w: World) -> None:
    """3 s of the expert (the acoustic packets, every 1 s, and the USBL fixes, every 2 s,
    arrive and are fused): every number stays finite and no env is flagged non-finite."""
    w.reset(seed=[3, 4])
    for _ in range(round(3.0 / w.control_dt)):
        state = w.step(w.expert_action())
        assert (state["status"] != shoal.STATUS_NON_FINITE).all()
    for name, arr in state.items():
        if np.asarray(arr).dtype.kind == "f":
            assert np.isfinite(arr).all(), name


@pytest.mark.parametrize(("key", "value"), ACCEPTED)
def test_a_meaningful_value_is_kept_and_flies_finitely(key: Key, value: object) -> None:
    w = World.from_toml(scenario(key, value), 2)
    got = lookup(tree(w.scenario), key.field)
    assert got == value, (got, value)
    fly(w)


TINY = [
    pytest.param(k, v, id=f"{k.field}={v!r}")
    for k in KEYS
    if k.kind in ("positive", "nonneg")
    for v in (1e-300, 5e-324)
]


@pytest.mark.parametrize(("key", "value"), TINY)
def test_a_tiny_positive_value_is_refused_or_flies_finitely(key: Key, value: float) -> None:
    # A variance of 1e-600 underflows to 0: such values must not reach a filter as a number.
    try:
        w = World.from_toml(scenario(key, value), 2)
    except ScenarioError as err:
        assert_names(str(err), key.field)
        return
    fly(w)


def numeric_keys(table: dict, prefix: str) -> set[str]:
    out = set()
    for k, v in table.items():
        if isinstance(v, dict):
            out |= numeric_keys(v, f"{prefix}.{k}")
        elif not isinstance(v, bool | str):
            out.add(f"{prefix}.{k}")
    return out


def test_the_key_list_covers_every_numeric_key_the_presets_resolve_to() -> None:
    listed = {k.field for k in KEYS}
    assert len(KEYS) == len(listed) == 48
    for base in ("ocean", "ocean_v3", "paper"):
        cfg = resolved(base)
        found = set()
        for section in ("acoustic", "navigation", "disturbance", "randomize"):
            found |= numeric_keys(cfg.get(section, {}), section)
        if cfg["actuation"]["mode"] == "propeller_fins":
            found |= numeric_keys(cfg["actuation"], "actuation")
            found |= {f"{FIN}.{k}" for k in cfg["vehicles"][1]["params"]["fins"][0]}
        found.add("controller.model_error")
        assert found <= listed, sorted(found - listed)


CLI_CASES = [
    ("acoustic.period", "ocean", "0.0"),
    ("acoustic.max_range", "ocean", "nan"),
    ("navigation.fix_period", "ocean", '"2"'),
    ("navigation.transceiver", "ocean", "[1.0, 2.0]"),
    ("actuation.fin_rate", "ocean", "-1.0"),
    ("disturbance.frequency_range", "ocean", "[0.1, inf]"),
    ("randomize.start_offset", "paper", "true"),
]


@pytest.mark.parametrize(("field", "base", "text"), CLI_CASES)
def test_shoal_run_exits_2_with_one_line_naming_the_field(
    tmp_path, field: str, base: str, text: str
) -> None:
    section, name = field.rsplit(".", 1)
    path = tmp_path / "hostile.toml"
    path.write_text(f'base = "{base}"\n[{section}]\n{name} = {text}\n')
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "shoal", "run", str(path), "--steps", "1", "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert field in lines[0], lines[0]
    assert not out.exists()


def test_presets_still_load() -> None:
    for base in ("ocean", "ocean_v3", "paper"):
        World(base, 1)
    assert shoal.preset_toml("ocean")
