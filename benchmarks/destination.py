"""Where a benchmark script writes: the one rule every script under ``benchmarks/`` follows.

``benchmarks/results/`` holds the committed results (the README's and docs' numbers are
rendered from them, ``docs_tables.py``). A script writes there only when asked:

- without ``--write-results`` its files go to its own scratch folder, ``out/<script>/``
  (ignored by git), or to the folder (or file) its own flag names (``--results DIR`` and the
  like); a flag that names a place inside ``benchmarks/results/`` is refused, and the docs are
  not rewritten;
- ``--write-results`` writes into the committed folder (and then rewrites the docs' results
  blocks, for the scripts that do) — only with the committed protocol's budget: a run with
  fewer seeds, episodes, timesteps, tasks, … than the run that made the committed files
  (``PROTOCOL`` of each script; ``reduced``) is refused before anything runs, naming the
  arguments below it. A larger budget is accepted.

Refusals are one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
#: The committed results.
COMMITTED = HERE / "results"
#: The scratch folders' parent: ``out/<script>/`` (git ignores ``/out/``).
SCRATCH = ROOT / "out"


@dataclass(frozen=True)
class AtMost:
    """A protocol entry that must not exceed ``value`` (an evaluation interval, say)."""

    value: float


@dataclass(frozen=True)
class Exactly:
    """A protocol entry that must equal ``value`` (a setting, not a budget)."""

    value: Any


#: A script's committed protocol: argument (``argparse`` dest) → what the committed run used.
#: An int or float is a minimum; ``None``: the argument must be left unset (its default is the
#: full run, e.g. ``--steps``: the whole episode); a bool, ``Exactly``: that value; a tuple,
#: list or set: every item of it must be among the argument's; ``AtMost``: a maximum.
Protocol = Mapping[str, Any]


def add_arguments(parser: argparse.ArgumentParser, flag: str | None = "--results",
                  what: str = "the results") -> None:  # fmt: skip
    """``--write-results`` and, if ``flag``, the script's own destination flag (a folder,
    default None: the scratch folder)."""
    parser.add_argument(
        "--write-results",
        action="store_true",
        help="write into the committed benchmarks/results/ (only with the committed "
        "protocol's budget; without it everything goes to out/<script>/ or the destination "
        "flag's folder)",
    )
    if flag is not None:
        parser.add_argument(flag, type=Path, default=None,
                            help=f"where {what} go (default: out/<script>/; the committed "
                            "folder needs --write-results instead)")  # fmt: skip


def _below(value: Any, need: Any) -> bool:
    if isinstance(need, Exactly):
        return value != need.value
    if isinstance(need, AtMost):
        return value is None or value > need.value
    if need is None:
        return value is not None
    if isinstance(need, bool):
        return bool(value) != need
    if isinstance(need, tuple | list | set | frozenset):
        return not set(need) <= set(value or ())
    return value is None or value < need


def _show(need: Any) -> str:
    if isinstance(need, Exactly):
        return f"= {need.value}"
    if isinstance(need, AtMost):
        return f"≤ {need.value:g}" if isinstance(need.value, float) else f"≤ {need.value}"
    if need is None:
        return "unset"
    if isinstance(need, bool):
        return "on" if need else "off"
    if isinstance(need, tuple | list | set | frozenset):
        return "all of " + " ".join(map(str, need))
    return f"≥ {need}"


def reduced(args: argparse.Namespace | Mapping[str, Any], protocol: Protocol) -> list[str]:
    """The arguments of ``args`` below the committed protocol, each as ``--name value (the
    committed run: …)``; empty for a full run."""
    values = args if isinstance(args, Mapping) else vars(args)
    out = []
    for name, need in protocol.items():
        value = values.get(name)
        if _below(value, need):
            shown = " ".join(map(str, value)) if isinstance(value, list | tuple) else value
            out.append(f"--{name.replace('_', '-')} {shown} (committed: {_show(need)})")
    return out


def refuse(script: str, message: str) -> NoReturn:
    """One line on stderr, exit status 2."""
    print(f"{script}: {' '.join(message.split())}", file=sys.stderr)
    raise SystemExit(2)


def inside_committed(path: Path, committed: Path | None = None) -> bool:
    """Whether ``path`` is inside ``committed`` (default: the committed results folder)."""
    base = COMMITTED if committed is None else committed
    return Path(path).resolve().is_relative_to(base.resolve())


def destination(
    args: argparse.Namespace,
    script: str,
    *,
    committed: Path | None = None,
    protocol: Protocol | None = None,
    given: Path | None = None,
    flag: str = "--results",
) -> Path:
    """The folder (or file) the script writes (the module's rule): ``committed`` with
    ``--write-results`` and the full protocol, else ``given`` (the script's own flag, which
    must not be inside the committed results), else ``out/<script>/``. Refuses (``refuse``)
    before anything is written. ``committed`` is a folder or file under
    ``benchmarks/results/`` (``COMMITTED`` when the script is run from a copy of
    ``benchmarks/``: the copy's; default ``COMMITTED``)."""
    committed = COMMITTED if committed is None else committed
    if getattr(args, "write_results", False):
        if given is not None and not inside_committed(given, committed):
            refuse(script, f"--write-results writes {committed}: drop {flag} {given}, or "
                   "drop --write-results to write there")  # fmt: skip
        below = reduced(args, protocol or {})
        if below:
            refuse(script, f"--write-results refused: {'; '.join(below)}. The committed "
                   f"results come from the full protocol; without --write-results this run "
                   f"writes to {SCRATCH / script}/ (or a folder given by {flag})")  # fmt: skip
        return committed
    if given is not None:
        if inside_committed(given):
            refuse(script, f"{flag} {given} is inside the committed results "
                   f"({COMMITTED}): add --write-results (with the full protocol) to write "
                   "them")  # fmt: skip
        return Path(given)
    return SCRATCH / script


def writes_committed(path: Path) -> bool:
    """Whether ``path`` (a ``destination``) is in the committed results: the scripts rewrite
    the docs' results blocks (``docs_tables.update``) only then."""
    return inside_committed(path)


def merged(*protocols: Protocol) -> dict[str, Any]:
    """One protocol holding every entry of ``protocols`` (a later one's minimum raises an
    earlier one's: the larger minimum wins)."""
    out: dict[str, Any] = {}
    for p in protocols:
        for k, v in p.items():
            old = out.get(k)
            keep_old = (isinstance(v, int | float) and not isinstance(v, bool)
                        and isinstance(old, int | float) and old > v)  # fmt: skip
            if not keep_old:
                out[k] = v
    return out
