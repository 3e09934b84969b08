"""Environment throughput against peers, measured in one process (not a timed test).

    python benchmarks/bench_envs.py [--quick]

Env-steps per second (one step() of one env, all its agents) of:
- Shoal's PettingZoo parallel API (paper scenario, two learned followers), and mpe2's
  ``simple_spread`` (3 agents) through the same API;
- Shoal's native Gymnasium vector env at 1, 64, 1024, 4096 envs, and VMAS ``simple_spread``
  (torch, CPU) at the same counts;
- Shoal's SB3 VecEnv (world envs × 2 learned followers).
Targets: the PettingZoo API ≥ 10× mpe2; the vector env at 4096 envs ≥ VMAS at 4096.
Saves ``envs.json`` (into ``benchmarks/results/`` with ``--write-results``, else into
``--results DIR`` or ``out/bench_envs/``: ``destination.py``) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from typing import Any

import destination
import numpy as np
import shoal  # noqa: F401  (registers the environments)
from shoal import formation_v1
from shoal.gym_env import FormationVectorEnv

#: The committed run's budget (``destination.Protocol``): it ran with ``--quick``.
PROTOCOL: dict[str, Any] = {}


def rate(step: Callable[[], Any], batch: int, min_time: float) -> float:
    """Env-steps per second of `step` (which advances `batch` envs), after a warm-up."""
    step()
    n, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < min_time:
        step()
        n += 1
    return n * batch / elapsed


def pettingzoo_rate(make: Callable[[], Any], min_time: float) -> float:
    """Parallel-API env-steps/s with the actions drawn up front (1000 random action dicts,
    cycled), so the time is the env's, not the action sampler's."""
    env = make()
    env.reset(seed=0)
    for a in env.possible_agents:
        env.action_space(a).seed(0)
    drawn = [{a: env.action_space(a).sample() for a in env.possible_agents} for _ in range(1000)]
    k = 0

    def step() -> None:
        nonlocal k
        if not env.agents:
            env.reset()
        env.step({a: drawn[k][a] for a in env.agents})
        k = (k + 1) % len(drawn)

    return rate(step, 1, min_time)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    destination.add_arguments(parser, what="envs.json")
    args = parser.parse_args(argv)
    results = destination.destination(args, "bench_envs", protocol=PROTOCOL,
                                      given=args.results)  # fmt: skip
    t_min = 0.3 if args.quick else 1.5
    counts = (1, 64, 1024) if args.quick else (1, 64, 1024, 4096)
    rows: list[dict[str, Any]] = []

    def add(system: str, setting: str, num_envs: int, value: float) -> None:
        rows.append({"system": system, "setting": setting, "num_envs": num_envs,
                     "env_steps_per_s": value})  # fmt: skip
        print(f"  {system:<28}{setting:<26}{num_envs:>6}{value:>14.4g}")

    print(f"  {'system':<28}{'setting':<26}{'envs':>6}{'env-steps/s':>14}")
    shoal_pz = pettingzoo_rate(formation_v1.parallel_env, t_min)
    add("shoal formation_v1", "parallel API, 2 learned", 1, shoal_pz)
    import mpe2

    # mpe2 1.2 renamed the env simple_spread_v4 (same task); older releases have v3.
    simple_spread = getattr(mpe2, "simple_spread_v4", None) or mpe2.simple_spread_v3

    mpe = pettingzoo_rate(
        lambda: simple_spread.parallel_env(N=3, continuous_actions=True, max_cycles=25),
        t_min,
    )
    add("mpe2 simple_spread", "parallel API, 3 agents", 1, mpe)

    import torch
    import vmas

    torch.set_num_threads(2)
    shoal_vec: dict[int, float] = {}
    vmas_vec: dict[int, float] = {}
    for n in counts:
        env = FormationVectorEnv(num_envs=n)
        env.reset(seed=0)
        actions = np.zeros((n, env.single_action_space.shape[0]), np.float32)
        shoal_vec[n] = rate(lambda env=env, a=actions: env.step(a), n, t_min)
        add("shoal Formation-v1", "native vector env", n, shoal_vec[n])
        venv = vmas.make_env("simple_spread", num_envs=n, device="cpu",
                             continuous_actions=True, seed=0)  # fmt: skip
        venv.reset()
        acts = [torch.zeros(n, 2) for _ in venv.agents]
        vmas_vec[n] = rate(lambda venv=venv, acts=acts: venv.step(acts), n, t_min)
        add("VMAS simple_spread", "torch CPU, 3 agents", n, vmas_vec[n])
    from shoal.sb3 import FormationVecEnv

    for n in (1, 64):
        sb3 = FormationVecEnv(num_envs=n)
        sb3.reset()
        a = np.zeros((sb3.num_envs, *sb3.action_space.shape), np.float32)
        add("shoal SB3 VecEnv", "2 learned per world", n,
            rate(lambda sb3=sb3, a=a: sb3.step(a), n, t_min))  # fmt: skip

    top = max(counts)
    checks = {
        "pettingzoo_vs_mpe2": shoal_pz / mpe,
        f"vector_vs_vmas_at_{top}": shoal_vec[top] / vmas_vec[top],
    }
    print(f"\nShoal PettingZoo API ÷ mpe2: {checks['pettingzoo_vs_mpe2']:.2f}× (target ≥ 10×)")
    print(f"Shoal vector env ÷ VMAS at {top} envs: {checks[f'vector_vs_vmas_at_{top}']:.2f}× "
          "(target ≥ 1×)")  # fmt: skip
    results.mkdir(parents=True, exist_ok=True)
    out = {"machine": platform.platform(), "rows": rows, "ratios": checks, "quick": args.quick}
    (results / "envs.json").write_text(json.dumps(out, indent=2) + "\n")
    print(f"saved {results / 'envs.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
