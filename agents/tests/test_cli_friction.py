"""The CLI's friction: usage errors and missing files are reported before torch or Ray is
imported, counts are bounded with the limit named, and the help and messages say what they
mean."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest
from shoal_agents.cli import MAX_EPISODES, build_parser, main


def _in_fresh_process(argv: list[str]) -> tuple[int, str, list[str]]:
    """``main(argv)`` in a new interpreter: its exit status, stderr and the heavy modules it
    imported."""
    code = ("import sys\nfrom shoal_agents.cli import main\ntry:\n    rc = main(sys.argv[1:])\n"
            "except SystemExit as e:\n    rc = e.code\n"
            "heavy = [m for m in ('torch', 'ray', 'stable_baselines3') if m in sys.modules]\n"
            "print(rc, *heavy)\n")  # fmt: skip
    p = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                       timeout=120)  # fmt: skip
    rc, *heavy = p.stdout.split()
    return int(rc), p.stderr, heavy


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
