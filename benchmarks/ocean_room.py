"""How much room `ocean-v2` leaves a learned follower: where the adaptive SMC's error comes from.

``python benchmarks/ocean_room.py`` flies the adaptive SMC on ``--episodes`` validation seeds
of ``ocean-v2`` (``VALIDATION_SEEDS``: training seeds) and splits each follower's true slot
error after the window start into what its controller could act on and what it could not:

- **belief tracking**: its navigation estimate against its slot as it believes it (what any
  controller of this follower sees and can drive to zero);
- **estimation**: the true error less that (the belief's own error: the slot as believed
  against the truth, less the navigation error) — what no controller of this follower can
  remove with its information, since it cannot see it.

It also flies the SMC with a perfect link and exact navigation (the information's own cost)
and measures how the adaptive SMC answers a **residual** added to its command (the residual
action mode): a constant residual on the propeller and the fins is a disturbance to the SMC,
whose integral and adaptive terms cancel it. Writes
``ocean-room.json``.

The committed file is written only with ``--write-results`` and the committed protocol
(``PROTOCOL``); otherwise the file goes to ``--results DIR`` or ``out/ocean_room/``
(``destination.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

import destination
import numpy as np
import shoal.tasks
from shoal import Scenario
from shoal.formation import FormationTask
from shoal.ocean import oracle
from shoal_agents.native_ppo import VALIDATION_SEEDS

ROOT = Path(__file__).resolve().parent.parent
SUITE = destination.COMMITTED / "suite"
TASK = "ocean-v2"


def _rms(x: list[np.ndarray]) -> float:
    return float(np.sqrt(np.mean(np.square(np.concatenate([np.ravel(a) for a in x])))))


def decompose(scenario: str, seeds: list[int]) -> dict[str, float]:
    """RMS (over followers, samples after the window and episodes) of the true slot distance,
    the belief-tracking distance and the estimation distance, for the adaptive SMC."""
    task = FormationTask(scenario=scenario, num_envs=len(seeds), learned="all", expert=False,
                         observation_version=2)  # fmt: skip
    for name in task.learned:
        task.world.set_controller(name, "adaptive_smc")
    task.reset([shoal.tasks.world_seed(s) for s in seeds])
    window = shoal.tasks.get(TASK).window_start()
    true, belief, estimation = [], [], []
    zeros = np.zeros((len(seeds), task.num_learned, task.action_dim))
    for _ in range(task.max_episode_steps):
        task.step(zeros)
        if task.time()[0] < window - 1e-9:
            continue
        info, state = task.world.control_info(), task.state
        slots = task.world.references()["eta"][:, 1:, :3]
        err = state["position"][:, 1:] - slots
        bel = info["believed_position"][:, 1:] - info["believed_slot"][:, 1:]
        true.append(np.linalg.norm(err, axis=-1))
        belief.append(np.linalg.norm(bel, axis=-1))
        estimation.append(np.linalg.norm(err - bel, axis=-1))
    return {"true": _rms(true), "belief_tracking": _rms(belief), "estimation": _rms(estimation)}


def residual_response(scenario: str, seed: int, steps: int = 600) -> dict[str, float]:
    """The mean slot distance after the window with a zero and with a constant residual (0.5 of
    the residual range on every command): how much of it reaches the slot."""
    out = {}
    for level in (0.0, 0.5):
        task = FormationTask(scenario=scenario, num_envs=1, learned="all",
                             action_mode="residual", residual_scale=0.2, expert=False)  # fmt: skip
        task.reset([shoal.tasks.world_seed(seed)])
        action = np.full((1, task.num_learned, task.action_dim), level)
        window = shoal.tasks.get(TASK).window_start()
        d = []
        for _ in range(steps):
            task.step(action)
            if task.time()[0] >= window:
                d.append(task.slot_distance()[0])
        out[f"residual_{level}"] = float(np.sqrt(np.mean(np.square(d))))
    return out


#: The committed run's budget (``destination.Protocol``).
PROTOCOL = {"episodes": 10}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--episodes", type=int, default=10)
    destination.add_arguments(p, what="ocean-room.json")
    args = p.parse_args(argv)
    args.results = destination.destination(args, "ocean_room", committed=SUITE, protocol=PROTOCOL,
                                           given=args.results)  # fmt: skip
    task = shoal.tasks.get(TASK)
    seeds = list(VALIDATION_SEEDS)[: args.episodes]
    smc = decompose(task.scenario, seeds)
    with tempfile.TemporaryDirectory() as tmp:
        # The same sea with exact information (shoal.ocean.oracle: the leader's true state
        # over a perfect link, navigation on the true state): only the information moves.
        perfect = Path(tmp) / "perfect.toml"
        perfect.write_text(oracle(Scenario(task.scenario)).to_toml())
        exact = decompose(str(perfect), seeds)
    room = {
        "task": TASK, "episodes": args.episodes,
        "validation_seeds": [seeds[0], seeds[-1] + 1],
        "adaptive_smc": smc,
        "adaptive_smc_perfect_link": exact,
        "perfect_tracking_bound": smc["estimation"],
        "control_share": 1.0 - smc["estimation"] / smc["true"],
        **residual_response(task.scenario, seeds[0]),
    }  # fmt: skip
    room["residual_effect"] = room["residual_0.5"] / room["residual_0.0"] - 1.0
    args.results.mkdir(parents=True, exist_ok=True)
    path = args.results / "ocean-room.json"
    path.write_text(json.dumps(room, indent=1) + "\n")
    print(json.dumps(room, indent=1))
    assert all(math.isfinite(v) for v in smc.values())


if __name__ == "__main__":
    main()
