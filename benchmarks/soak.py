"""Soak test: memory (RSS) and step-time drift of the fused task over a long run.

    python benchmarks/soak.py [--env-steps 10000000] [--num-envs 64] [--variants task,mpc]

Each variant runs a ``shoal.World`` of the ``paper`` scenario as the environments do
(``configure_task`` + ``task_step``, follower_0 learned with random actions, the others flown
by the adaptive SMC) for ``--env-steps`` env-steps in total, split evenly over the variants:

* ``task``: the other followers flown by the adaptive SMC;
* ``mpc``: follower_1 flown by the adaptive SMC with the MPC shell (``adaptive_smc_mpc``),
  whose diagnostics (solve times) are the suspected growth.

Episodes end as in the vector env (termination, or truncation after ``--max-episode-steps``)
and those envs are reset with ``task_reset(envs=...)``; ``metrics()``, ``control_info()``,
``expert_action()`` and ``task_observe()`` are called periodically so their accumulators are
exercised. About every 1 % of a variant's run the resident set size (``/proc/self/statm``) and
the mean step time since the last sample are recorded. Drift: RSS at the end − RSS after the
warm-up (the first ``--warmup`` fraction of the run), and the mean step time of the last tenth
of the samples ÷ that of the first tenth after the warm-up. Target: RSS flat within 1 MB.
Saves ``soak.json`` and ``soak.png``: into ``benchmarks/results/`` with ``--write-results``
and the committed protocol (``PROTOCOL``: the defaults), else into ``--out DIR`` or
``out/soak/`` (``destination.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import destination
import numpy as np
import shoal

HERE = Path(__file__).resolve().parent
#: The committed run's budget and settings (``destination.Protocol``).
PROTOCOL = {"env_steps": 10_000_000, "num_envs": destination.Exactly(64),
            "threads": destination.Exactly(1), "variants": destination.Exactly("task,mpc"),
            "max_episode_steps": destination.Exactly(1200), "samples": 100,
            "warmup": destination.Exactly(0.05), "seed": destination.Exactly(0)}  # fmt: skip
PAGE = os.sysconf("SC_PAGE_SIZE")
RSS_TARGET_BYTES = 1 << 20  # flat within 1 MB


def rss_bytes() -> int:
    """Resident set size of this process now (bytes)."""
    with open("/proc/self/statm", encoding="ascii") as f:
        return int(f.read().split()[1]) * PAGE


def make_world(variant: str, num_envs: int, threads: int | None, max_steps: int) -> shoal.World:
    world = shoal.World("paper", num_envs, threads=threads, expert=True)
    names = world.vehicle_names
    learned = names.index("follower_0")
    other = "adaptive_smc_mpc" if variant == "mpc" else "adaptive_smc"
    for name in names[1:]:
        if name != "follower_0":
            world.set_controller(name, other)
    world.configure_task([learned], max_episode_steps=max_steps)
    return world


def soak(
    variant: str,
    env_steps: int,
    num_envs: int,
    threads: int | None,
    max_steps: int,
    samples: int,
    seed: int,
) -> dict[str, Any]:
    """Run one variant; returns its samples."""
    world = make_world(variant, num_envs, threads, max_steps)
    a = world.action_dim
    rng = np.random.default_rng(seed)
    pool = [rng.uniform(-1.0, 1.0, (num_envs, 1, a)) for _ in range(16)]
    calls = max(env_steps // num_envs, 1)
    every = max(calls // samples, 1)
    next_seed = seed * 1_000_003
    world.task_reset(seed=next_seed)
    next_seed += num_envs
    rows: list[dict[str, Any]] = []
    resets = episodes_done = 0
    t_interval = 0.0
    n_interval = 0
    print(
        f"\n[{variant}] {calls * num_envs:,} env-steps = {calls:,} task_step calls of "
        f"{num_envs} envs, a sample every {every} calls"
    )
    print(
        f"{'done':>6} {'env-steps':>12} {'RSS MB':>9} {'ΔRSS KB':>9} {'µs/env-step':>12} "
        f"{'episodes':>9} {'load':>5}"
    )
    rss0 = rss_bytes()
    t_start = time.perf_counter()
    for i in range(1, calls + 1):
        t0 = time.perf_counter()
        out = world.task_step(pool[i % 16])
        t_interval += time.perf_counter() - t0
        n_interval += 1
        done = out["terminated"] | out["truncated"]
        if done.any():
            envs = np.flatnonzero(done).tolist()
            world.task_reset(seed=next_seed, envs=envs)
            next_seed += len(envs)
            resets += 1
            episodes_done += len(envs)
        if i % 50 == 0:
            world.metrics(i % num_envs)
            world.control_info()
            world.expert_action()
            world.task_observe()
        if i % every == 0 or i == calls:
            for e in range(num_envs):
                world.metrics(e)
            rss = rss_bytes()
            us = t_interval / max(n_interval, 1) / num_envs * 1e6
            row = {
                "call": i,
                "env_steps": i * num_envs,
                "rss_bytes": rss,
                "us_per_env_step": us,
                "episodes": episodes_done,
                "resets": resets,
                "wall_s": time.perf_counter() - t_start,
                "load1": os.getloadavg()[0],
            }
            rows.append(row)
            t_interval, n_interval = 0.0, 0
            if len(rows) % 10 == 1 or i == calls:
                print(
                    f"{i / calls:6.1%} {i * num_envs:12,} {rss / 2**20:9.2f} "
                    f"{(rss - rss0) / 1024:9.0f} {us:12.3f} {episodes_done:9,} "
                    f"{row['load1']:5.1f}"
                )
    return {"variant": variant, "num_envs": num_envs, "calls": calls, "samples": rows}


def drift(run: dict[str, Any], warmup: float) -> dict[str, Any]:
    """RSS and step-time drift of one variant's samples."""
    rows = run["samples"]
    total = rows[-1]["env_steps"]
    after = [r for r in rows if r["env_steps"] >= warmup * total] or rows[-1:]
    warm = after[0]
    k = max(len(after) // 10, 1)
    first = float(np.mean([r["us_per_env_step"] for r in after[:k]]))
    last = float(np.mean([r["us_per_env_step"] for r in after[-k:]]))
    # The fastest interval of each decile is less sensitive to other load on the machine.
    fast_first = float(np.min([r["us_per_env_step"] for r in after[:k]]))
    fast_last = float(np.min([r["us_per_env_step"] for r in after[-k:]]))
    rss = [r["rss_bytes"] for r in after]
    d = rows[-1]["rss_bytes"] - warm["rss_bytes"]
    return {
        "rss_after_warmup_mb": warm["rss_bytes"] / 2**20,
        "rss_last_mb": rows[-1]["rss_bytes"] / 2**20,
        "rss_drift_kb": d / 1024,
        "rss_max_minus_min_after_warmup_kb": (max(rss) - min(rss)) / 1024,
        "rss_flat_within_1mb": abs(d) <= RSS_TARGET_BYTES,
        "step_us_first_decile": first,
        "step_us_last_decile": last,
        "step_time_ratio_last_over_first": last / first if first else float("nan"),
        "fastest_step_us_first_decile": fast_first,
        "fastest_step_us_last_decile": fast_last,
        "fastest_step_ratio_last_over_first": fast_last / fast_first if fast_first else 0.0,
        "load1_first_decile": float(np.mean([r["load1"] for r in after[:k]])),
        "load1_last_decile": float(np.mean([r["load1"] for r in after[-k:]])),
        "episodes": rows[-1]["episodes"],
        "wall_s": rows[-1]["wall_s"],
    }


def figure(runs: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    load_ax = ax2.twinx()
    for i, run in enumerate(runs):
        c = f"C{i}"
        x = [r["env_steps"] for r in run["samples"]]
        ax1.plot(x, [r["rss_bytes"] / 2**20 for r in run["samples"]], c, label=run["variant"])
        ax2.plot(x, [r["us_per_env_step"] for r in run["samples"]], c, label=run["variant"])
        load = [r.get("load1", float("nan")) for r in run["samples"]]
        load_ax.plot(x, load, c, ls=":", lw=0.8, label=f"{run['variant']}: load average")
    ax1.set_ylabel("RSS (MB)")
    ax2.set_ylabel("step time (µs per env-step)")
    load_ax.set_ylabel("1-min load average (dotted)")
    ax2.set_xlabel("env-steps (of the variant)")
    ax1.legend()
    ax1.set_title("Shoal soak: paper scenario, configure_task + task_step")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="RSS and step-time drift over a long run")
    p.add_argument("--env-steps", type=int, default=10_000_000, help="total, all variants")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--threads", type=int, default=1, help="0: the global rayon pool")
    p.add_argument("--variants", default="task,mpc", help="comma-separated: task, mpc")
    p.add_argument("--max-episode-steps", type=int, default=1200, help="truncation (steps)")
    p.add_argument("--samples", type=int, default=100, help="samples per variant (~1 %% each)")
    p.add_argument("--warmup", type=float, default=0.05, help="fraction of a run before drift")
    p.add_argument("--seed", type=int, default=0)
    destination.add_arguments(p, flag="--out", what="soak.json and soak.png")
    p.add_argument("--replot", action="store_true",
                   help="redraw soak.png from soak.json (the destination's, else the "
                   "committed one)")  # fmt: skip
    args = p.parse_args(argv)
    protocol = {} if args.replot else PROTOCOL
    folder = destination.destination(args, "soak", protocol=protocol, given=args.out,
                                     flag="--out")  # fmt: skip
    args.out = str(folder)
    if args.replot:
        source = folder / "soak.json"
        if not source.is_file():
            source = destination.COMMITTED / "soak.json"
        doc = json.loads(source.read_text(encoding="utf-8"))
        folder.mkdir(parents=True, exist_ok=True)
        figure(doc["runs"], folder / "soak.png")
        return 0
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    for v in variants:
        if v not in ("task", "mpc"):
            p.error(f"unknown variant {v!r}")
    threads = args.threads or None
    per_variant = args.env_steps // len(variants)
    runs = [
        soak(
            v,
            per_variant,
            args.num_envs,
            threads,
            args.max_episode_steps,
            args.samples,
            args.seed + i,
        )
        for i, v in enumerate(variants)
    ]
    summary = {run["variant"]: drift(run, args.warmup) for run in runs}
    print(
        f"\n{'variant':<8} {'RSS warm MB':>12} {'RSS last MB':>12} {'drift KB':>9} "
        f"{'flat<1MB':>9} {'µs first':>9} {'µs last':>9} {'ratio':>6} {'fastest':>8} "
        f"{'load':>9} {'episodes':>9}"
    )
    for name, d in summary.items():
        print(
            f"{name:<8} {d['rss_after_warmup_mb']:12.2f} {d['rss_last_mb']:12.2f} "
            f"{d['rss_drift_kb']:9.0f} {'yes' if d['rss_flat_within_1mb'] else 'NO':>9} "
            f"{d['step_us_first_decile']:9.3f} {d['step_us_last_decile']:9.3f} "
            f"{d['step_time_ratio_last_over_first']:6.3f} "
            f"{d['fastest_step_ratio_last_over_first']:8.3f} "
            f"{d['load1_first_decile']:4.1f}→{d['load1_last_decile']:<4.1f} {d['episodes']:9,}"
        )
    print(
        "ratio: mean step time of the last tenth of the samples ÷ the first (after warm-up); "
        "fastest: the same of each tenth's fastest interval; load: 1-min load average (other "
        "work on the machine inflates step times)"
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "args": vars(args),
        "shoal_version": shoal.__version__,
        "kernel": shoal.World("paper").kernel,
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "summary": summary,
        "runs": runs,
    }
    (out / "soak.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    figure(runs, out / "soak.png")
    print(f"\nsaved {out / 'soak.json'} and {out / 'soak.png'}")
    return 0 if all(d["rss_flat_within_1mb"] for d in summary.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
