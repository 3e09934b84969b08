"""Every command and snippet in README.md and docs/*.md runs as written (with a small budget).

The fenced ``sh``, ``python`` and ``toml`` blocks are read from the files themselves, so a doc
edited without its command working fails here. Each ``sh`` line (continuations joined, comments
dropped) is classified by ``RULES``, first match wins, and a line no rule matches fails the test:

- **run**: ``shoal``, ``shoal-agents`` and ``python benchmarks/…`` commands are run in a fresh
  folder per block, in the block's order (a ``train`` writes what the ``bench`` below it reads),
  with their counts cut by ``BUDGET`` (``--timesteps 1000000`` → 2 048, ``--episodes 20`` → 1, …:
  the command, its arguments, the files it reads and writes, not the result's quality);
- **parse**: a command aimed at a cluster this machine does not have (``HEAD_IP``) has its
  arguments parsed by the command's own parser;
- **skip**, with the reason: the README's ``make`` targets (CI runs ``make test``; ``make run`` is
  the end-to-end job), other programs (``ray start``, ``copernicusmarine``).

``python`` blocks are run (one reading a remote server is compiled only); ``toml`` blocks are
parsed, the sweep's through the sweep loader.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

#: The small budget: an option's value replaced wherever a documented command gives it.
BUDGET = {
    "--timesteps": "2048",
    "--eval-every": "0",
    "--episodes": "1",
    "--seeds": "1",
    "--dagger": "1",
    "--num-env-runners": "1",
    "--num-envs-per-env-runner": "2",
    "--steps": "150",
}
#: The trainers' hyperparameters at the small budget (``--config`` of a ``train`` that gives
#: none): a rollout of a few hundred steps, one epoch, a small network.
TINY = {
    "sb3": 'algo = "ppo"\nnum_envs = 2\nn_steps = 64\nbatch_size = 128\nn_epochs = 1\n'
           "net_arch = [32, 32]\n",
    "native": 'algo = "ppo"\nnum_envs = 2\nn_steps = 64\nepochs = 1\nminibatches = 1\n'
              "hidden = [32, 32]\ncritic_hidden = [32, 32]\n",
    "rllib": "train_batch_size_per_learner = 256\nminibatch_size = 128\nnum_epochs = 1\n"
             "fcnet_hiddens = [32, 32]\n",
}  # fmt: skip
#: Options added to a command (by its program and first word) that gives none of its own.
EXTRA = {
    ("shoal", "run"): ["--seeds", "1", "--steps", "150"],
    ("shoal-agents", "evaluate"): ["--steps", "150"],
    ("shoal-agents", "leaderboard"): ["--episodes", "1", "--steps", "150"],
    ("shoal-agents", "bench"): ["--episodes", "1", "--reps", "100"],
    ("shoal-agents", "bc"): ["--epochs", "1", "--dagger-episodes", "1"],
    ("python", "benchmarks/bench_ocean.py"): ["--seeds", "1", "--steps", "150", "--speed-steps",
                                             "10", "--results", "results"],
    ("python", "benchmarks/train_suite.py"): ["--tasks", "paper-v1", "--seeds", "1",
                                              "--episodes", "2", "--eval-episodes", "1",
                                              "--out", "runs/suite", "--results", "results",
                                              "--bench-episodes", "1"],
}  # fmt: skip


@dataclass(frozen=True)
class Command:
    doc: str
    line: int
    block: int
    argv: tuple[str, ...]
    env: tuple[tuple[str, str], ...]

    def __str__(self) -> str:
        return f"{self.doc}:{self.line}: {' '.join(self.argv)}"


def _blocks(path: Path) -> list[tuple[str, int, str]]:
    """(language, first line, text) of each fenced block."""
    out, lang, start, body = [], None, 0, []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if line.startswith("```"):
            if lang is None:
                lang, start, body = line[3:].strip(), n + 1, []
            else:
                out.append((lang, start, "\n".join(body)))
                lang = None
        elif lang is not None:
            body.append(line)
    return out


def _commands(path: Path) -> list[Command]:
    found = []
    for b, (lang, start, text) in enumerate(_blocks(path)):
        if lang != "sh":
            continue
        joined, first = "", start
        for n, line in enumerate(text.splitlines(), start):
            if not joined:
                first = n
            if line.rstrip().endswith("\\"):  # continued (sh has no comment before it)
                joined += line.rstrip()[:-1] + " "
                continue
            argv = shlex.split(joined + line, comments=True)
            joined = ""
            env = []
            while argv and re.fullmatch(r"[A-Z_]+=\S*", argv[0]):
                key, value = argv.pop(0).split("=", 1)
                env.append((key, value))
            if argv:
                found.append(Command(path.name, first, b, tuple(argv), tuple(env)))
    return found


COMMANDS = [c for doc in DOCS for c in _commands(doc)]


def _backend(argv: list[str]) -> str:
    return argv[argv.index("--backend") + 1] if "--backend" in argv else "local"


def _budget(argv: tuple[str, ...], configs: Path | None = None) -> list[str]:
    """The command with the small budget; ``--write-results`` dropped (a cut budget never
    writes the committed results: the test checks they are left alone). ``configs``: where
    the tiny trainer configs are (``TINY``)."""
    out = [w for w in argv if w != "--write-results"]
    if configs is not None and out[:2] == ["shoal-agents", "train"] and "--config" not in out:
        trainer = {"local": "sb3", "sb3": "sb3"}.get(_backend(out), _backend(out))
        out += ["--config", str(configs / f"{trainer}.toml")]
    for i, word in enumerate(out[:-1]):
        if word in BUDGET:
            out[i + 1] = BUDGET[word]
    if _backend(out) == "rllib" and "--timesteps" in out:  # one RLlib iteration (TINY's)
        out[out.index("--timesteps") + 1] = "256"
    extra = None if "--list" in out or len(out) < 2 else EXTRA.get((out[0], out[1]))
    for j in range(0, len(extra or []), 2):
        key, value = extra[j], extra[j + 1]  # type: ignore[index]
        if key not in out:
            out += [key, value]
    return out


#: (what a command matches, the action, the reason of a skip). First match wins.
RULES: list[tuple[Callable[[Command], bool], str, str]] = [
    (lambda c: c.argv[:2] in (("make", "run"), ("make", "test")), "skip",
     "the README's two set-up commands: CI runs `make test` (.ci/run), `make run` the main job"),
    (lambda c: c.argv[0] in ("ray", "copernicusmarine"), "skip",
     "another program (a Ray cluster's start, the Copernicus Marine client)"),
    (lambda c: any("HEAD_IP" in w or w == "auto" for w in c.argv + tuple(v for _, v in c.env)),
     "parse", "a running Ray cluster this machine does not have"),
    (lambda c: c.argv[0] in ("shoal", "shoal-agents"), "run", ""),
    (lambda c: c.argv[0] == "python" and c.argv[1].startswith("benchmarks/"), "run", ""),
]  # fmt: skip


def _rule(c: Command) -> tuple[str, str]:
    for match, action, why in RULES:
        if match(c):
            return action, why
    raise AssertionError(f"{c}: no rule in tests/test_docs_commands.py says how to check it")


def test_every_documented_command_has_a_rule() -> None:
    assert len(COMMANDS) > 30, "the docs' command blocks were not found"
    for c in COMMANDS:
        _rule(c)


def _parse(c: Command) -> None:
    if c.argv[0] == "shoal-agents":
        from shoal_agents.cli import build_parser

        build_parser().parse_args(list(c.argv[1:]))
    else:
        raise AssertionError(f"{c}: no parser to check it with")


def _program(argv: list[str]) -> list[str]:
    """The argv of a subprocess that runs ``argv`` with this venv's tools."""
    bindir = Path(sys.executable).parent
    if argv[0] == "python":
        return [sys.executable, *argv[1:]]
    return [str(bindir / argv[0]), *argv[1:]]


def _in_process(argv: list[str]) -> bool:
    """Run in this process (no interpreter and torch start-up): the CLIs' commands that start
    no Ray; those that do (a Ray backend, sweeps) and the scripts run in their own process."""
    return argv[0] in ("shoal", "shoal-agents") and not _uses_ray(argv)


def _uses_ray(argv: list[str]) -> bool:
    return (
        _backend(argv) in ("ray", "rllib")
        or argv[1] == "sweep"
        or any(w.endswith("checkpoint") for w in argv)
    )


def _run(c: Command, cwd: Path) -> None:
    (cwd / ".tiny").mkdir(exist_ok=True)
    for name, text in TINY.items():
        (cwd / ".tiny" / f"{name}.toml").write_text(text)
    argv = _budget(c.argv, cwd / ".tiny")
    if argv[0] == "python":  # the scripts live in the checkout
        argv[1] = str(ROOT / argv[1])
    start = time.perf_counter()
    if _in_process(argv):
        rc, err = _main(argv, cwd)
    else:
        env = {**os.environ, **dict(c.env), "PYTHONUNBUFFERED": "1"}
        r = subprocess.run(_program(argv), cwd=cwd, env=env, capture_output=True, text=True,
                           timeout=900)  # fmt: skip
        rc, err = r.returncode, r.stderr.strip() or r.stdout.strip()
    print(f"{time.perf_counter() - start:6.1f} s  {' '.join(argv)}")
    assert rc == 0, f"{c}\n  ran: {' '.join(argv)}\n  exit {rc}: {err[-3000:]}"


def _main(argv: list[str], cwd: Path) -> tuple[int, str]:
    """The CLI's ``main`` in this process, in ``cwd``: its exit status and stderr."""
    import io

    if argv[0] == "shoal":
        from shoal.cli import main
    else:
        from shoal_agents.cli import main
    err = io.StringIO()
    with (contextlib.chdir(cwd), contextlib.redirect_stdout(io.StringIO()),
          contextlib.redirect_stderr(err)):  # fmt: skip
        try:
            rc = main(argv[1:])
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else 2
    return int(rc), err.getvalue().strip()


BLOCKS = sorted({(c.doc, c.block) for c in COMMANDS})
#: The benchmark scripts' runs so far: a script documented twice with the same arguments runs
#: once.
_SCRIPTS_RUN: set[tuple[str, ...]] = set()


def _results_digest() -> dict[str, int]:
    folder = ROOT / "benchmarks" / "results"
    return {str(p.relative_to(folder)): hash(p.read_bytes()) for p in sorted(folder.rglob("*"))
            if p.is_file()}  # fmt: skip


@pytest.mark.parametrize(("doc", "block"), BLOCKS, ids=[f"{d}#{b}" for d, b in BLOCKS])
def test_each_documented_command_block_runs(doc: str, block: int, tmp_path: Path) -> None:
    """The block's commands in order, in one fresh folder; the sweep's TOML from `--example`
    (as the README's comment says) with its budget cut too."""
    before = _results_digest()
    commands = [c for c in COMMANDS if (c.doc, c.block) == (doc, block)]
    _run_block(commands, tmp_path)
    assert _results_digest() == before, "a documented command with a cut budget changed "
    "benchmarks/results/"


def _run_block(commands: list[Command], tmp_path: Path) -> None:
    for c in commands:
        action, _ = _rule(c)
        if action == "parse":
            _parse(c)
        elif action == "run":
            if c.argv[0] == "python":
                key = tuple(_budget(c.argv))
                if key in _SCRIPTS_RUN:
                    continue
                _SCRIPTS_RUN.add(key)
            if c.argv[:2] == ("shoal-agents", "sweep") and "--config" in c.argv:
                _sweep_config(tmp_path / c.argv[c.argv.index("--config") + 1])
            _run(c, tmp_path)


def _sweep_config(path: Path) -> None:
    """``shoal-agents sweep --example > sweep.toml``, with one trial of a short training."""
    r = subprocess.run(_program(["shoal-agents", "sweep", "--example"]), capture_output=True,
                       text=True, check=True)  # fmt: skip
    text = re.sub(r"(?m)^timesteps = .*$", "timesteps = 512", r.stdout)
    text = re.sub(r"(?m)^num_samples = .*$", "num_samples = 1", text)
    text = re.sub(r"(?m)^eval_episodes = .*$", "eval_episodes = 1", text)
    path.write_text(text)


PYTHON = [(d.name, n, t) for d in DOCS for lang, n, t in _blocks(d) if lang == "python"]


@pytest.mark.parametrize(("doc", "line", "text"), PYTHON, ids=[f"{d}:{n}" for d, n, _ in PYTHON])
def test_each_python_snippet_runs(doc: str, line: int, text: str, tmp_path: Path) -> None:
    """Each snippet as a user's script, ``python snippet.py`` in a fresh folder: its own
    process (a snippet that starts Ray or installs signal handlers leaves this one alone)."""
    compile(text, f"{doc}:{line}", "exec")
    if "https://" in text:  # reads a remote server: compiled, not run
        return
    script = tmp_path / "snippet.py"
    script.write_text(text)
    # RAY_ADDRESS=local: a snippet that starts Ray starts its own (Ray would otherwise attach
    # to whatever cluster this machine last recorded, a dead one included, and wait for it).
    env = {**os.environ, "RAY_ADDRESS": "local"}
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0, f"{doc}:{line}: exit {r.returncode}: {r.stderr.strip()[-3000:]}"


TOML = [(d.name, n, t) for d in DOCS for lang, n, t in _blocks(d) if lang == "toml"]


@pytest.mark.parametrize(("doc", "line", "text"), TOML, ids=[f"{d}:{n}" for d, n, _ in TOML])
def test_each_toml_snippet_parses(doc: str, line: int, text: str, tmp_path: Path) -> None:
    table = tomllib.loads(text)
    if "sweep" in table:  # a sweep config: its own loader checks every key
        from shoal_agents.sweep import load_sweep

        path = tmp_path / "sweep.toml"
        path.write_text(text)
        load_sweep(path)
    else:  # a scenario excerpt: the sections it sets are the scenario's
        assert set(table) <= {"base", "flow", "time", "formation", "metrics"}, (doc, line)
