"""Hostile input and faults, round 2 (docs/robustness.md): text and query sizes under a real
address-space limit, fork safety of the thread pools, bounded index lists, errors that never
echo a file's contents, errors that name the call or argument."""

from __future__ import annotations

import json
import pathlib
import pickle
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import shoal
from shoal import ScenarioError, SimulationError, World, _core


def run_child(code: str, timeout: float = 120) -> str:
    """Run `code` in a fresh interpreter (a timeout fails rather than hangs); its stdout."""
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, f"child died ({proc.returncode}): {proc.stderr[-2000:]}"
    return proc.stdout


# ---- sizes: text caps and fallible query outputs ---------------------------------------------


def test_text_longer_than_the_limit_is_refused_with_its_name() -> None:
    text = "x = [" + "1," * (_core.MAX_TEXT_BYTES // 2) + "]\n"
    assert len(text) > _core.MAX_TEXT_BYTES
    with pytest.raises(ScenarioError, match="MAX_TEXT_BYTES"):
        World.from_toml(text)
    good = pickle.dumps(World("paper", 2))
    _, (sc, state, threads) = pickle.loads(good).__reduce__()
    with pytest.raises(ScenarioError, match="MAX_TEXT_BYTES"):
        _core._world_from_state(sc + "\n#" + " " * _core.MAX_TEXT_BYTES, state, threads)
    assert _core.MAX_STATE_BYTES == _core.MAX_VEHICLE_SLOTS * 4096


LIMITED = """
    import resource, numpy as np, shoal
    from shoal import _core
    resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
    def attempt(name, f):
        try:
            f()
            print(name, "ok")
        except (MemoryError, ValueError) as e:
            print(name, type(e).__name__, str(e)[:160].replace(chr(10), " "))
"""


def test_huge_texts_under_an_address_space_limit_are_errors_not_aborts() -> None:
    out = run_child(
        LIMITED.format(limit=1 << 30)
        + """
    huge = "x = [" + "1," * 5_000_000 + "]"
    attempt("toml_5M", lambda: shoal.World.from_toml(huge))
    near = "x = [" + "1," * (_core.MAX_TEXT_BYTES // 2 - 8) + "]"
    attempt("toml_at_limit", lambda: shoal.World.from_toml(near))
    w = shoal.World("paper", 2)
    _, (sc, state, th) = w.__reduce__()
    bad = state.replace('"disturbance":[', '"disturbance":[' + "0," * 5_000_000, 1)
    attempt("state_5M", lambda: _core._world_from_state(sc, bad, th))
    attempt("scenario_5M", lambda: _core._world_from_state(huge, state, th))
    """
    )
    lines = dict(line.split(" ", 1) for line in out.splitlines())
    assert lines["toml_5M"].startswith("ScenarioError") and "MAX_TEXT_BYTES" in lines["toml_5M"]
    assert lines["toml_at_limit"].startswith("ScenarioError"), lines["toml_at_limit"]
    assert lines["state_5M"].startswith(("ScenarioError", "MemoryError")), lines["state_5M"]
    assert "MAX_TEXT_BYTES" in lines["scenario_5M"]


def test_huge_queries_under_an_address_space_limit_are_memory_errors() -> None:
    out = run_child(
        LIMITED.format(limit=3 << 29)
        + """
    w = shoal.World("paper", 1)
    w.reset(seed=0)
    n = 100_000_000  # outputs of 2.4 GB (the inputs are views of one number)
    x = np.broadcast_to(np.zeros(1), (n,))
    attempt("flow", lambda: w.flow_velocity(x, x, x, x))
    attempt("shoal_flow", lambda: shoal.flow_velocity(x, x, x, x, w))
    attempt("force", lambda: w.disturbance_force(0, 1, x))
    u, v, ww = w.flow_velocity(x[:10], x[:10], x[:10], x[:10])
    print("after", u.shape[0])
    """
    )
    lines = dict(line.split(" ", 1) for line in out.splitlines())
    for name in ("flow", "shoal_flow", "force"):
        assert lines[name].startswith("MemoryError"), (name, lines[name])
    assert lines["after"] == "10"


# ---- fork safety ---------------------------------------------------------------------------

FORK = """
    import hashlib, multiprocessing, os, sys, numpy as np, shoal

    def digest(w, steps=4):
        w.reset(seed=7)
        h = hashlib.sha256()
        for _ in range(steps):
            s = w.step(w.expert_action())
            for k in sorted(s):
                h.update(np.ascontiguousarray(s[k]).tobytes())
        return h.hexdigest()

    def child(w, threads, expected):
        ok = digest(w) == expected
        ok &= digest(shoal.World("paper", 64, threads=threads)) == expected
        os._exit(0 if ok else 3)

    threads = {threads}
    w = shoal.World("paper", 64, threads=threads)
    expected = digest(w)  # the pool has run in the parent
    pid = os.fork()
    if pid == 0:
        child(w, threads, expected)
    _, status = os.waitpid(pid, 0)
    print("os.fork", os.waitstatus_to_exitcode(status))
    p = multiprocessing.get_context("fork").Process(target=child, args=(w, threads, expected))
    p.start()
    p.join(60)
    print("multiprocessing", p.exitcode)
    print("parent", digest(w) == expected)
"""


@pytest.mark.parametrize("threads", [None, 2], ids=["global_pool", "private_pool"])
def test_a_child_forked_after_the_pool_ran_steps_the_same_bits(threads: int | None) -> None:
    out = run_child(FORK.format(threads=threads), timeout=120)
    assert out.split() == ["os.fork", "0", "multiprocessing", "0", "parent", "True"], out


# ---- bounded index lists, clear messages ---------------------------------------------------


def test_reset_envs_refuses_repeated_and_too_many_indices() -> None:
    w = World("paper", 4)
    w.reset(seed=0)
    start = time.perf_counter()
    with pytest.raises(ValueError, match="indices"):
        w.reset_envs([0] * 10_000_000)
    with pytest.raises(ValueError, match=r"indices\[1\] = 0 appears more than once"):
        w.reset_envs([0, 0])
    with pytest.raises(ValueError, match="indices: more than 4"):
        w.reset_envs(iter(range(10**9)))
    assert time.perf_counter() - start < 5
    w.reset_envs([3, 1])
    w.configure_task([1], max_episode_steps=10)
    with pytest.raises(ValueError, match=r"envs\[2\] = 1 appears more than once"):
        w.task_reset(seed=0, envs=[1, 2, 1])


def test_errors_name_the_call_and_the_argument() -> None:
    w = World("paper", 2)
    with pytest.raises(SimulationError, match=r"^reset_envs\(\) called before reset\(\)"):
        w.reset_envs([0])
    with pytest.raises(SimulationError, match=r"^step\(\) called before reset\(\)"):
        w.step(w.expert_action())
    w.configure_task([1], max_episode_steps=10)
    with pytest.raises(SimulationError, match=r"^task_step\(\) called before reset\(\)"):
        w.task_step(np.zeros((2, 1, w.action_dim)))
    with pytest.raises(SimulationError, match=r"^task_reset\(\) called before reset"):
        w.task_reset(seed=0, envs=[1])
    _, (sc, state, _) = World("paper", 2).__reduce__()
    with pytest.raises(ValueError, match="threads"):
        _core._world_from_state(sc, state, -3)
    for bad in (True, 1.5, "2"):
        with pytest.raises(TypeError, match="threads"):
            _core._world_from_state(sc, state, bad)
    assert _core._world_from_state(sc, state, 2).threads == 2


# ---- errors never echo a file's contents ---------------------------------------------------

MARK = "ZQXMARK"
NUM = 777777  # an integer of the file (within ±MAX_MAGNITUDE)

VEHICLE = 'model = "lauv_paper"\nposition = [40.0, 20.0, 4.0]\n'
HOSTILE = {
    "unknown_field": (f"[flow]\n{MARK} = 1\n", "[flow]"),
    "unknown_key": (f"{MARK} = 1\n", None),
    "unknown_table": (f"[{MARK}]\nx = 1\n", None),
    "unknown_variant": (f'[flow]\nkind = "{MARK}"\n', "[flow]"),
    "string_for_number": (f'[time]\nduration = "{MARK}"\n', "[time]"),
    "integer_for_string": (f"name = {NUM}\n", None),
    "integer_for_bool": (f"[[vehicles]]\nname = 'a'\n{VEHICLE}controller = {NUM}\n", None),
    "unknown_model": (
        f'[[vehicles]]\nname = "a"\nmodel = "{MARK}"\nposition = [1.0, 1.0, 1.0]\n',
        None,
    ),
    "duplicate_names": (
        f'[[vehicles]]\nname = "{MARK}"\n{VEHICLE}[[vehicles]]\nname = "{MARK}"\n{VEHICLE}',
        None,
    ),
    "vehicle_field": (f'[[vehicles]]\nname = "a"\n{VEHICLE}{MARK} = 2\n', None),
    "duplicate_key": (f"[flow]\n{MARK} = 1\n{MARK} = 2\n", None),
    "number_out_of_range": ("[time]\nduration = 7777777.0\n", None),
    # Within ±MAX_MAGNITUDE but refused by the section's own check (a negative time step).
    "number_refused_by_its_section": ("[time]\nphysics_dt = -0.7777777\n", None),
    "vehicle_number_refused": (
        f'[[vehicles]]\nname = "a"\n{VEHICLE}[vehicles.params]\nmass = -7777777.0\n',
        None,
    ),
}


def assert_clean(message: str) -> None:
    assert MARK not in message and str(NUM) not in message and "7777777" not in message, message


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_errors_never_quote_a_base_files_contents(case: str, tmp_path: pathlib.Path) -> None:
    body, section = HOSTILE[case]
    base = tmp_path / "foreign.toml"
    base.write_text('base = "paper"\n' + body)
    top = tmp_path / "mine.toml"
    top.write_text(f"base = {json.dumps(str(base))}\n")
    for load in (
        lambda: World(top),
        lambda: World(base),
        lambda: World.from_toml(base.read_text()),
    ):
        with pytest.raises(ScenarioError) as err:
            load()
        message = str(err.value)
        assert_clean(message)
        # The message still says where: the file (or the text), a section, field or line.
        assert any(s in message for s in (str(top), str(base), "TOML text", "field `")), message
    with pytest.raises(ScenarioError) as err:
        World(top)
    if section is not None:
        assert section in str(err.value), str(err.value)
    # Without a base the parser's own line and column are given.
    plain = tmp_path / "plain.toml"
    plain.write_text(shoal.preset_toml("paper").split("[[vehicles]]")[0] + body)
    with pytest.raises(ScenarioError) as err:
        World(plain)
    assert_clean(str(err.value))


@pytest.mark.parametrize(
    "tamper",
    [
        lambda s: s.replace('"num_envs"', f'"{MARK}"', 1),
        lambda s: s.replace('"num_envs":2', f'"num_envs":"{MARK}"', 1),
        lambda s: s.replace('"num_envs":2', f'"num_envs":{NUM}.5', 1),
        lambda s: s.replace('"schema":"shoal.state/2"', f'"schema":"{MARK}"', 1),
        lambda s: s.replace('"is_reset":', f'"is_reset":"{MARK}","x":', 1),
        lambda s: s[: len(s) // 2] + f'"{MARK}',
    ],
    ids=["unknown_key", "string", "number", "schema", "duplicate", "truncated"],
)
def test_state_errors_never_quote_the_state(tamper) -> None:
    _, (sc, state, threads) = World("paper", 2).__reduce__()
    with pytest.raises(ScenarioError) as err:
        _core._world_from_state(sc, tamper(state), threads)
    assert_clean(str(err.value))
    assert "state" in str(err.value)
