"""Start-up of the command lines: ``python benchmarks/bench_cli.py``.

Times, warm (the first run of each discarded, so the files are in the page cache and the
bytecode written), the commands a user types first and the usage errors they meet: ``shoal
--help``, ``shoal --version``, ``shoal run --help``, ``shoal-agents --help``, ``bench --help``,
``bench --list``, a ``train`` naming an unknown scenario and an ``export`` to a non-``.onnx``
file. Each is run ``--runs`` times in a fresh interpreter; the median wall time is printed
beside two baselines run the same way in the same process: ``python -c pass`` (the
interpreter) and ``python -c "import numpy"`` (what no light command should pay). The target
is ≤ 1 s per command. Writes ``cli.json`` and ``cli.png`` to ``--results DIR`` or
``out/bench_cli/`` (``--write-results``: ``benchmarks/results/``; ``destination.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import destination

#: The committed run's budget (``destination.Protocol``).
PROTOCOL = {"runs": 5}
TARGET_S = 1.0


def _commands(scratch: Path) -> list[tuple[str, list[str]]]:
    bindir = Path(sys.executable).parent
    shoal, agents = str(bindir / "shoal"), str(bindir / "shoal-agents")
    return [
        ("python -c pass", [sys.executable, "-c", "pass"]),
        ("python -c 'import numpy'", [sys.executable, "-c", "import numpy"]),
        ("shoal --help", [shoal, "--help"]),
        ("shoal --version", [shoal, "--version"]),
        ("shoal run --help", [shoal, "run", "--help"]),
        ("shoal-agents --help", [agents, "--help"]),
        ("shoal-agents bench --help", [agents, "bench", "--help"]),
        ("shoal-agents bench --list", [agents, "bench", "--list"]),
        ("train --scenario nosuch (error)",
         [agents, "train", "--scenario", "nosuch", "--out", str(scratch / "t")]),
        ("export --out x.txt (error)", [agents, "export", "--policy", "a.zip", "--out", "x.txt"]),
    ]  # fmt: skip


def _time(argv: list[str], runs: int, env: dict[str, str]) -> list[float]:
    subprocess.run(argv, capture_output=True, env=env, check=False)  # warm-up, discarded
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(argv, capture_output=True, env=env, check=False)
        times.append(time.perf_counter() - t0)
    return times


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="timed runs per command")
    destination.add_arguments(parser, what="cli.json and cli.png")
    args = parser.parse_args(argv)
    results = destination.destination(args, "bench_cli", protocol=PROTOCOL, given=args.results)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for name, cmd in _commands(Path(scratch)):
            times = _time(cmd, args.runs, env)
            rows.append({"command": name, "median_s": statistics.median(times),
                         "min_s": min(times), "max_s": max(times)})  # fmt: skip
            print(f"{statistics.median(times):6.3f} s  (min {min(times):.3f}, max "
                  f"{max(times):.3f})  {name}")  # fmt: skip
    base = rows[0]["median_s"]
    worst = max(r["median_s"] for r in rows[2:])
    print(f"slowest command {worst:.3f} s = {worst / base:.1f}× the bare interpreter; target "
          f"≤ {TARGET_S:g} s: {'met' if worst <= TARGET_S else 'NOT met'}")  # fmt: skip
    out = {"machine": platform.platform(), "processor": platform.processor(),
           "cpus": os.cpu_count(), "python": platform.python_version(), "runs": args.runs,
           "target_s": TARGET_S, "rows": rows}  # fmt: skip
    results.mkdir(parents=True, exist_ok=True)
    (results / "cli.json").write_text(json.dumps(out, indent=2) + "\n")
    _plot(rows, results / "cli.png")
    print(f"saved {results / 'cli.json'} and cli.png")


def _plot(rows: list[dict[str, float | str]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 0.35 * len(rows) + 1.2))
    names = [str(r["command"]) for r in rows]
    ax.barh(names, [float(r["median_s"]) for r in rows], color="tab:blue")
    ax.axvline(TARGET_S, color="tab:red", ls="--", label=f"target {TARGET_S:g} s")
    ax.invert_yaxis()
    ax.set_xlabel("median wall time, warm (s)")
    ax.legend(loc="lower right", frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
