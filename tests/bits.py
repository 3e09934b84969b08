"""Digests of Shoal's observable behaviour: the trajectories of every preset, the pickled state
of a World, the Gymnasium, vector, PettingZoo and SB3 envs, and expert dataset episodes.

``tests/test_same_bits.py`` recomputes them and compares with ``tests/data/digests.json``, so a
change that alters any bit of what users see fails. A deliberate change of behaviour rewrites
the file (and says why in its commit):

    .venv/bin/python tests/bits.py --write
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

DIGESTS = Path(__file__).with_name("data") / "digests.json"
STEPS = 120


def _portable(text: str) -> str:
    """The text with the checkout's own folder left out: a gridded flow's saved state names
    its field file by absolute path, which differs from clone to clone."""
    import shoal.currents

    data = str(shoal.currents.data_dir().resolve())
    return text.replace(data, "<shoal data>") if data in text else text


class Digest:
    """A SHA-256 over arrays, numbers, strings and nested dicts/lists, by value and type."""

    def __init__(self) -> None:
        self.h = hashlib.sha256()

    def add(self, x: Any) -> None:
        h = self.h
        if isinstance(x, dict):
            h.update(b"{")
            for k in sorted(x, key=str):
                self.add(str(k))
                self.add(x[k])
            h.update(b"}")
        elif isinstance(x, list | tuple):
            h.update(b"[")
            for v in x:
                self.add(v)
            h.update(b"]")
        elif isinstance(x, str):
            h.update(b"s" + _portable(x).encode())
        elif isinstance(x, bytes):
            h.update(
                b"b"
                + _portable(x.decode(errors="surrogateescape")).encode(errors="surrogateescape")
            )
        elif isinstance(x, np.ndarray | np.generic | bool | int | float):
            a = np.asarray(x)
            h.update(f"a{a.dtype.str}{a.shape}".encode())
            h.update(np.ascontiguousarray(a).tobytes())
        elif x is None:
            h.update(b"n")
        else:
            raise TypeError(f"cannot digest {type(x).__name__}")

    def hexdigest(self) -> str:
        return self.h.hexdigest()


def _actions(rng: np.random.Generator, shape: tuple[int, ...], limit: Any) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, shape) * np.asarray(limit)


def preset_world(name: str) -> str:
    """Every preset flown by its own controllers over three seeded envs, then pickled and
    continued: each step's full state, the metrics, the expert actions, the state JSON."""
    import shoal

    d = Digest()
    world = shoal.World(name, 3, expert=True)
    d.add(world.scenario_toml)
    d.add(world.reset(seed=[0, 1, 2]))
    zeros = np.zeros((3, world.num_vehicles, world.action_dim))
    for i in range(STEPS):
        d.add(world.step(zeros))
        if i % 30 == 0:
            d.add(world.expert_action())
            d.add(world.references())
    d.add([json.dumps(world.metrics(e), sort_keys=True) for e in range(3)])
    # The pickled state, byte for byte, and the copy continuing exactly.
    reduced = world.__reduce__()
    d.add(reduced[1][1])
    copy = pickle.loads(pickle.dumps(world))
    for _ in range(10):
        d.add(copy.step(zeros))
    return d.hexdigest()


def external_world(name: str) -> str:
    """Every vehicle external, seeded random commands, one env reset mid-run."""
    import shoal

    d = Digest()
    world = shoal.World(name, 2, controllers="external", expert=True)
    rng = np.random.default_rng(7)
    d.add(world.reset(seed=5))
    for i in range(STEPS):
        a = _actions(rng, (2, world.num_vehicles, world.action_dim), world.action_limit)
        d.add(world.step(a * 0.3))
        if i == 60:
            d.add(world.reset_envs([1], seeds=[11]))
    info = world.control_info()
    # The controllers' outputs; the belief keys (navigation, acoustic link) are digested by
    # the scenarios that have them (test_ocean.py checks their bits directly).
    d.add({k: info[k] for k in CONTROL_INFO_KEYS})
    d.add(world.__reduce__()[1][1])
    return d.hexdigest()


#: control_info()'s keys of the analytic controllers' outputs.
CONTROL_INFO_KEYS = ("sigma", "u1", "u2", "command", "mpc_solved", "mpc_micros")


def gym_env(env_id: str) -> str:
    import gymnasium

    d = Digest()
    env = gymnasium.make(env_id)
    env.action_space.seed(3)
    d.add(list(env.reset(seed=3)))
    for _ in range(STEPS):
        d.add(list(env.step(env.action_space.sample())))
    env.close()
    return d.hexdigest()


def vector_env() -> str:
    import gymnasium

    d = Digest()
    env = gymnasium.make_vec("shoal/Formation-v1", num_envs=3, max_episode_steps=40)
    env.action_space.seed(4)
    d.add(list(env.reset(seed=4)))
    for _ in range(STEPS):
        d.add(list(env.step(env.action_space.sample())))
    env.close()
    return d.hexdigest()


def parallel_env() -> str:
    from shoal import formation_v1

    d = Digest()
    env = formation_v1.parallel_env(max_cycles=50)
    obs, infos = env.reset(seed=9)
    d.add([obs, infos, env.state()])
    rng = np.random.default_rng(9)
    for _ in range(STEPS):
        if not env.agents:
            obs, infos = env.reset(seed=10)
            d.add([obs, infos])
        acts = {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32)
                for a in env.agents}  # fmt: skip
        d.add(list(env.step(acts)))
        d.add(env.state())
    return d.hexdigest()


def sb3_vec_env() -> str:
    from shoal.sb3 import FormationVecEnv

    d = Digest()
    env = FormationVecEnv(num_envs=2, learned="all", max_episode_steps=45)
    env.seed(12)
    d.add(env.reset())
    d.add(env.reset_infos)
    rng = np.random.default_rng(12)
    for _ in range(STEPS):
        obs, rew, done, infos = env.step(
            rng.uniform(-1, 1, (env.num_envs, *env.action_space.shape)).astype(np.float32)
        )
        d.add([obs, rew, done, infos])
    return d.hexdigest()


def dataset_episode(controller: str) -> str:
    from shoal_agents.dataset import episode

    d = Digest()
    d.add(episode("paper", controller, 1))
    return d.hexdigest()


def cases() -> dict[str, Callable[[], str]]:
    import shoal

    out: dict[str, Callable[[], str]] = {}
    for name in shoal.scenario_presets():
        out[f"preset/{name}"] = lambda n=name: preset_world(n)
        out[f"external/{name}"] = lambda n=name: external_world(n)
    for env_id in shoal._GYM_VARIANTS:  # every registered Gymnasium id
        out[f"gym/{env_id}"] = lambda i=env_id: gym_env(i)
    out["vector/Formation-v1"] = vector_env
    out["pettingzoo/formation-v1"] = parallel_env
    out["sb3/FormationVecEnv"] = sb3_vec_env
    for controller in ("adaptive_smc", "adaptive_smc_mpc"):
        out[f"dataset/{controller}"] = lambda c=controller: dataset_episode(c)
    return out


def compute() -> dict[str, str]:
    return {name: fn() for name, fn in cases().items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--write", action="store_true", help=f"write {DIGESTS}")
    args = p.parse_args()
    digests = compute()
    if args.write:
        DIGESTS.parent.mkdir(exist_ok=True)
        DIGESTS.write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
    stored = json.loads(DIGESTS.read_text()) if DIGESTS.exists() else {}
    for name, value in digests.items():
        mark = "same" if stored.get(name) == value else "DIFFERS"
        print(f"{mark:8} {name} {value[:16]}")


if __name__ == "__main__":
    main()
