"""The CLI's friction: usage errors and missing files are reported before torch or Ray is
imported, counts are bounded with the limit named, and the help and messages say what they
mean."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest
from shoal_agents.cli import MAX_EPISODES, build_parser, main

HEAVY = ("torch", "ray", "stable_baselines3")
#: What a usage error, --help, --version or bench --list never imports: the learners, and
#: NumPy, Gymnasium, PettingZoo, matplotlib and the current readers beside them.
LIGHT = (*HEAVY, "numpy", "gymnasium", "pettingzoo", "matplotlib", "xarray", "scipy", "onnx")


def _in_fresh_process(
    argv: list[str], heavy: tuple[str, ...] = HEAVY, block: tuple[str, ...] = (),
    module: str = "shoal_agents.cli",
) -> tuple[int, str, list[str]]:  # fmt: skip
    """``main(argv)`` of ``module`` in a new interpreter, ``block`` made unimportable (as if not
    installed): its exit status, stderr and which of ``heavy`` it imported."""
    code = (f"import sys\nfor m in {block!r}:\n    sys.modules[m] = None\n"
            f"from {module} import main\ntry:\n    rc = main(sys.argv[1:])\n"
            "except SystemExit as e:\n    rc = e.code\n"
            f"heavy = [m for m in {heavy!r} if sys.modules.get(m) is not None]\n"
            "print('@@', rc, *heavy)\n")  # fmt: skip
    p = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                       timeout=120)  # fmt: skip
    rc, *imported = p.stdout.rsplit("@@", 1)[1].split()
    return int(rc), p.stderr, imported


@pytest.mark.parametrize(
    ("module", "argv"),
    [
        ("shoal_agents.cli", ["--help"]),
        ("shoal_agents.cli", ["--version"]),
        ("shoal_agents.cli", ["bench", "--help"]),
        ("shoal_agents.cli", ["bench", "--list"]),
        ("shoal_agents.cli", ["bench", "--list", "--json"]),
        ("shoal.cli", ["--help"]),
        ("shoal.cli", ["--version"]),
        ("shoal.cli", ["run", "--help"]),
    ],
)
def test_help_version_and_the_task_list_import_nothing_heavy(module, argv) -> None:
    # Also without the current readers installed (a plain `pip install shoal`, no [currents]).
    rc, err, imported = _in_fresh_process(argv, LIGHT, ("xarray", "netCDF4", "h5netcdf"), module)
    assert rc == 0 and imported == [], (rc, err, imported)


def test_bench_list_shows_what_a_policy_for_each_task_needs(capsys) -> None:
    from shoal.tasks import TASKS

    assert main(["bench", "--list"]) == 0
    out = capsys.readouterr().out
    head, *rows = out.split("\n\n")[0].splitlines()
    assert head.split()[:2] == ["task", "scenario"] and "obs size" in head and "action size" in head
    assert len(rows) == len(TASKS)
    for row, t in zip(rows, TASKS.values(), strict=True):
        words = row.split()
        assert words[0] == t.name and words[1] == t.scenario
        assert [str(t.observation_size), str(t.action_size), str(t.followers)] == [
            w for w in words if w.isdigit()
        ][:3]
    assert "train --task NAME" in out


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["train", "--scenario", "nosuch", "--out", "OUT"], "unknown scenario 'nosuch'"),
        (["train", "--task", "nosuch-v1", "--out", "OUT"], "unknown task 'nosuch-v1'"),
        (["export", "--policy", "a.zip", "--out", "x.txt"], "must end in .onnx"),
        (["bench", "--out", "FILE/sub"], "is a file, not a folder"),
        (["train", "--out", "FILE/run"], "is a file, not a folder"),
        (["bc", "--dataset", ".", "--out", "FILE/bc.pt"], "is not a folder"),
        (["dataset", "--out", "FILE/d"], "is a file, not a folder"),
        (["leaderboard", "--out", "FILE/lb"], "is a file, not a folder"),
    ],
)
def test_usage_errors_come_before_any_heavy_import(argv, named, tmp_path) -> None:
    (tmp_path / "file").write_text("")
    argv = [a.replace("OUT", str(tmp_path / "o")).replace("FILE", str(tmp_path / "file"))
            for a in argv]  # fmt: skip
    rc, err, imported = _in_fresh_process(argv, LIGHT)
    assert rc == 2 and named in err and len(err.strip().splitlines()) == 1, err
    assert imported == [], f"imported {imported} before reporting: {err}"


def test_reps_below_what_the_interval_needs_is_a_usage_error(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["bench", "--reps", "10", "--out", "unused"])
    assert e.value.code == 2 and "must be ≥ 100" in capsys.readouterr().err
    text = build_parser()._subparsers._group_actions[0].choices["bench"].format_help()
    assert "%%" not in text and "95 %" in text


@pytest.mark.parametrize(
    "argv",
    [
        ["evaluate", "--policy", "no/such/model.zip"],
        ["leaderboard", "--policies", "no/such/model.zip", "--out", "unused"],
        ["train", "--config", "no/such/config.toml", "--out", "unused"],
    ],
)
def test_a_missing_file_is_reported_before_torch_is_imported(argv, tmp_path) -> None:
    argv = [a if a != "unused" else str(tmp_path / "out") for a in argv]
    rc, err, heavy = _in_fresh_process(argv)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "no/such" in err, err
    assert heavy == [], f"imported {heavy} before reporting the error"


def test_counts_are_bounded_with_the_limit_named(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["dataset", "--episodes", str(10**12), "--out", "unused"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "MAX_EPISODES" in err[0] and f"{MAX_EPISODES:_}" in err[0], err
    for argv in (["train", "--timesteps", str(10**30), "--out", "x"],
                 ["evaluate", "--policy", "zero", "--steps", str(10**12)],
                 ["bc", "--dataset", ".", "--out", "x", "--epochs", str(10**9)]):  # fmt: skip
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2 and "(MAX_" in capsys.readouterr().err


def test_the_episode_limit_is_the_datasets() -> None:
    import shoal_agents.dataset as dataset

    assert getattr(dataset, "MAX_EPISODES", MAX_EPISODES) == MAX_EPISODES


def test_every_option_has_help_and_one_default() -> None:
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for name, p in sub.choices.items():
        for action in p._actions:
            assert action.help, f"{name} {action.option_strings} has no help"
        assert "(default: None)" not in p.format_help(), name
        formatter = p._get_formatter()
        for action in p._actions:
            shown = formatter._get_help_string(action) or ""
            if "default" in (action.help or ""):  # said by hand: not added again
                assert shown == action.help, (name, action.option_strings, shown)


def test_episodes_shorter_than_the_convergence_time_say_so(capsys) -> None:
    assert main(["evaluate", "--policy", "traditional_smc", "--episodes", "1",
                 "--steps", "50"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "1 episode:" in out and "1 episodes" not in out
    assert "∞" not in out
    assert ("the episodes (50 steps = 5 s) are shorter than the convergence time (11 s): "
            "--steps 110 or more") in out  # fmt: skip
