"""Why behaviour cloning from the adaptive SMC failed, and what fixes it: one variable at a time.

``python benchmarks/bc_diagnosis.py`` records adaptive-SMC datasets of ``--episodes`` episodes
(environment seeds 100…, training seeds) on each task's training scenario, with and without
exploration noise (DART) and the controller state in the observation, clones each with
``shoal-agents bc``'s function (seed 0, its defaults; the standardisation floor and the frames
as the variant says) and flies the clone on the validation seeds (``VALIDATION_SEEDS``, training
seeds, never test seeds). Writes ``bc-diagnosis.json``: per task and
variant the validation slot RMSE (IQM), the episodes that ended early, the clone's final
training loss (the part of the expert's action the observation cannot explain) and the
adaptive SMC's RMSE on the same seeds.

The committed file is written only with ``--write-results`` and the committed protocol
(``PROTOCOL``); otherwise the file goes to ``--results DIR`` or ``out/bc_diagnosis/``
(``destination.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import destination
import shoal.tasks
from shoal_agents.bc import train_bc
from shoal_agents.dataset import Recipe, generate
from shoal_agents.evaluation import iqm, json_safe
from shoal_agents.loading import load_policy
from shoal_agents.native_ppo import VALIDATION_SEEDS, validation_runs

ROOT = Path(__file__).resolve().parent.parent
SUITE = destination.COMMITTED / "suite"
#: (label, exploration noise, controller state, standardisation floor, frames).
VARIANTS = (
    ("as shipped before: clean data, floor 1e-6", 0.0, False, 1e-6, 1),
    ("clean data, floor 0.05", 0.0, False, 0.05, 1),
    ("DART 0.2", 0.2, False, 0.05, 1),
    ("DART 0.2 + 4 frames", 0.2, False, 0.05, 4),
    ("controller state, clean data", 0.0, True, 0.05, 1),
    ("DART 0.2 + controller state", 0.2, True, 0.05, 1),
)


def validation(policy: Any, scenario: str, episodes: int) -> tuple[float, int]:
    """(IQM slot RMSE, episodes ended early) over the first validation seeds."""
    values = validation_runs(policy, scenario, episodes)
    return iqm(values), sum(not math.isfinite(v) for v in values)


#: The committed run's budget (``destination.Protocol``).
PROTOCOL = {"tasks": ("paper-v1", "ocean-v2"), "episodes": 10, "eval_episodes": 10}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["paper-v1", "ocean-v2"])
    p.add_argument("--episodes", type=int, default=10, help="dataset episodes")
    p.add_argument("--eval-episodes", type=int, default=10)
    destination.add_arguments(p, what="bc-diagnosis.json")
    args = p.parse_args(argv)
    args.results = destination.destination(args, "bc_diagnosis", committed=SUITE, protocol=PROTOCOL,
                                           given=args.results)  # fmt: skip
    import torch

    torch.set_num_threads(1)
    rows = []
    for name in args.tasks:
        task = shoal.tasks.get(name)
        version = int(task.kwargs["observation_version"])
        smc, _ = validation(load_policy("adaptive_smc"), task.scenario, args.eval_episodes)
        with tempfile.TemporaryDirectory() as tmp:
            data: dict[tuple[float, bool], Path] = {}
            for label, noise, cs, floor, frames in VARIANTS:
                key = (noise, cs)
                if key not in data:
                    data[key] = Path(tmp) / f"data-{noise}-{cs}"
                    generate("adaptive_smc", args.episodes, 100, data[key], scenario=task.scenario,
                             recipe=Recipe(noise=noise, observation_version=version,
                                           controller_state=cs))  # fmt: skip
                t0 = time.perf_counter()
                r = train_bc(data[key], Path(tmp) / "bc.pt", std_floor=floor, frames=frames)
                fit_s = time.perf_counter() - t0
                rmse, ended = validation(load_policy(str(Path(tmp) / "bc.pt")), task.scenario,
                                         args.eval_episodes)  # fmt: skip
                rows.append({"task": name, "variant": label, "noise": noise,
                             "controller_state": cs, "std_floor": floor, "frames": frames,
                             "episodes": args.episodes, "samples": r["samples"],
                             "final_loss": r["losses"][-1], "fit_s": fit_s,
                             "slot_rmse": rmse, "ended_early": ended, "smc_slot_rmse": smc,
                             "ratio": rmse / smc})  # fmt: skip
                print(
                    f"{name} | {label}: {rmse:.4g} m ({rmse / smc:.2f}× the SMC's {smc:.4g}), "
                    f"{ended} ended early, loss {r['losses'][-1]:.3g}",
                    flush=True,
                )
    args.results.mkdir(parents=True, exist_ok=True)
    out = {"episodes": args.episodes, "eval_episodes": args.eval_episodes,
           "validation_seeds": [VALIDATION_SEEDS.start, VALIDATION_SEEDS.start
                                + args.eval_episodes], "rows": rows}  # fmt: skip
    (args.results / "bc-diagnosis.json").write_text(json.dumps(json_safe(out), indent=1) + "\n")


if __name__ == "__main__":
    main()
