"""Instructions per vehicle-step of the core, counted by callgrind (valgrind): deterministic
where wall-clock rates on a shared machine are not.

    python benchmarks/instructions.py [--envs 64] [--expert]

Runs a child Python under ``valgrind --tool=callgrind`` twice, stepping the core benchmark's
world (``bench_core.benchmark_scenario``: ``paper_wrench`` without its disturbance, every
vehicle external) ``SHORT`` and ``LONG`` control steps; the difference of the two totals
divided by the difference of vehicle-steps is the count per vehicle-step, start-up and import
cancelling out. ``--expert``: the world's expert follows every vehicle (what every step paid
before the expert was made opt-in). Prints JSON; `bench.py` calls `count()`.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SHORT, LONG = 5, 25

CHILD = """
import sys
sys.path.insert(0, {here!r})
import shoal, bench_core
text = bench_core.benchmark_scenario()
w = shoal.World.from_toml(text, {envs}, threads=1, expert={expert})
w.reset(seed=0)
a = bench_core.constant_actions({envs}, w.num_vehicles)
for _ in range({steps}):
    w.step(a)
print(w.num_vehicles * w.substeps)
"""


def available() -> bool:
    """Whether valgrind is on this machine."""
    return shutil.which("valgrind") is not None


def _total(envs: int, steps: int, expert: bool) -> tuple[int, int]:
    """(instructions of the whole child run, vehicle-steps per control step per env)."""
    code = CHILD.format(here=str(HERE), envs=envs, steps=steps, expert=expert)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
        proc = subprocess.run(
            ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
             sys.executable, "-c", code],
            capture_output=True, text=True, env=env, check=True,
        )  # fmt: skip
        m = re.search(r"^(?:summary|totals):\s+(\d+)", out.read_text(), re.MULTILINE)
        if m is None:
            raise RuntimeError(f"no instruction total in callgrind's output ({out})")
        per_env = int(proc.stdout.strip().splitlines()[-1])
    return int(m.group(1)), per_env


def count(envs: int = 64, expert: bool = False) -> dict[str, float | int | bool]:
    """Instructions per vehicle-step at `envs` envs (one thread)."""
    short, per_env = _total(envs, SHORT, expert)
    long, _ = _total(envs, LONG, expert)
    vehicle_steps = (LONG - SHORT) * envs * per_env
    return {
        "num_envs": envs,
        "expert_follows_every_vehicle": expert,
        "instructions_per_vehicle_step": (long - short) / vehicle_steps,
        "control_steps": [SHORT, LONG],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--expert", action="store_true")
    args = p.parse_args()
    if not available():
        sys.exit("valgrind is not installed: no instruction counts on this machine")
    print(json.dumps(count(args.envs, args.expert), indent=1))


if __name__ == "__main__":
    main()
