"""Time the environments' ``rgb_array`` frames: ``python benchmarks/bench_render.py``.

Flies the paper scenario's learned follower on the adaptive SMC's expert action and times
``Renderer.frame`` alone (the step is not timed) over ``--frames`` frames of the default
480 × 480 top view, with the trails filling up as they would in a recorded episode. Prints the
median and mean milliseconds per frame and, timing ``shoal.render`` at the default size,
writes them to ``render.json``: with ``--write-results`` (and the committed protocol: 300
frames) ``benchmarks/results/render.json``, then the docs follow it
(``benchmarks/docs_tables.py``), else ``--results DIR`` or ``out/bench_render/``
(``destination.py``); ``--png`` saves the last frame. ``--module FILE`` times
the ``Renderer`` of another copy of ``render.py`` instead (a before/after comparison, e.g.
``git show HEAD~1:envs/shoal/render.py > /tmp/old.py``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import statistics
import time
from pathlib import Path

import destination
import numpy as np
from shoal import render
from shoal.formation import FormationTask

#: The committed run's budget (``destination.Protocol``).
PROTOCOL = {"frames": 300}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--size", type=int, default=480)
    parser.add_argument("--png", type=Path, default=None, help="save the last frame here")
    parser.add_argument("--module", type=Path, default=None, help="time this render.py instead")
    destination.add_arguments(parser, what="render.json")
    args = parser.parse_args(argv)
    results = destination.destination(args, "bench_render", protocol=PROTOCOL,
                                      given=args.results)  # fmt: skip
    module = render
    if args.module is not None:
        spec = importlib.util.spec_from_file_location("render_under_test", args.module)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    Renderer = module.Renderer
    task = FormationTask(num_envs=1)
    task.reset([0])
    renderer = Renderer(task.world, list(task.learned_idx), size=args.size)
    times = []
    frame = renderer.frame(task.state)  # warm-up (imports, font loading)
    for _ in range(args.frames):
        action = task.expert_actions().astype(np.float64)
        task.step(action)
        t0 = time.perf_counter()
        frame = renderer.frame(task.state)
        times.append(time.perf_counter() - t0)
    ms = [1e3 * t for t in times]
    name = args.module or "shoal.render"
    print(f"{name}: {args.size}×{args.size} frame: median {statistics.median(ms):.2f} ms, "
          f"mean {statistics.fmean(ms):.2f} ms over {len(ms)} frames")  # fmt: skip
    if args.module is None and args.size == 480:
        out = {
            "machine": platform.platform(),
            "python": platform.python_version(),
            "size": args.size,
            "frames": len(ms),
            "median_ms": statistics.median(ms),
            "mean_ms": statistics.fmean(ms),
        }
        results.mkdir(parents=True, exist_ok=True)
        (results / "render.json").write_text(json.dumps(out, indent=2) + "\n")
        print(f"saved {results / 'render.json'}")
        if destination.writes_committed(results):
            import docs_tables

            docs_tables.update()
    if args.png is not None:
        import matplotlib.pyplot as plt

        plt.imsave(args.png, frame)
        print(f"saved {args.png}")


if __name__ == "__main__":
    main()
