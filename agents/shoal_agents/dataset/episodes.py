"""One expert episode: every follower flown by an analytic controller, on the world seed an
environment reset with the same seed flies (``episode_seed``)."""

from __future__ import annotations

import numpy as np
from shoal.formation import FormationTask


def _task(scenario: str, controller: str, learned: str | list[str]) -> FormationTask:
    task = FormationTask(scenario=scenario, num_envs=1, learned=learned)
    for name in task.learned:
        task.world.set_controller(name, controller)
    return task


def episode_seed(seed: int) -> int:
    """The world seed of the episode an environment reset with ``seed`` flies: the first draw
    of ``numpy.random.default_rng(seed)`` in [0, 2⁶³ − 1), as ``FormationEnv.reset``,
    ``formation_v1`` and ``FormationVecEnv`` draw it (tested against them)."""
    return int(np.random.default_rng(seed).integers(0, 2**63 - 1))


def episode(scenario: str, controller: str, seed: int) -> dict[str, np.ndarray]:
    """One expert episode of every follower, environment seed ``seed`` (module level so
    processes can run it)."""
    task = _task(scenario, controller, "all")
    world_seed = episode_seed(seed)
    task.reset([world_seed])
    obs, acts, cmds, rews, terms, truncs = [task.observations()[0]], [], [], [], [], []
    zeros = np.zeros((1, task.num_learned, task.action_dim))
    for _ in range(task.max_episode_steps):
        task.step(zeros)
        command = task.world.control_info()["command"][0, task.learned_idx]
        action = np.clip(command / task.limit, -1.0, 1.0)
        out = task.outcome()
        obs.append(task.observations()[0])
        acts.append(action)
        cmds.append(command)
        rews.append(out["reward"][0])
        terms.append(bool(out["terminated"][0]))
        truncs.append(bool(out["truncated"][0]))
        if terms[-1] or truncs[-1]:
            break
    return {
        "observations": np.array(obs, np.float32),
        "actions": np.array(acts, np.float32),
        "commands": np.array(cmds),
        "rewards": np.array(rews),
        "terminations": np.array(terms),
        "truncations": np.array(truncs),
        "seed": np.array(seed),
        "world_seed": np.array(world_seed),
    }
