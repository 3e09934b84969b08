"""The learners' batched envs and the expert datasets fly the environments' world seeds
(``shoal.seeding``): RLlib's native env as formation_v1, the native PPO's world env e from
``default_rng([seed, e])``, BenchMARL's env e of seed s as the PettingZoo env of seed s + e, a
dataset episode of seed s as an env reset with s. The environments themselves:
tests/test_seeding.py."""

from __future__ import annotations

import numpy as np
import pytest
from shoal.formation import FormationTask
from shoal.seeding import next_world_seed, world_seed


def _draws(seed: int | list[int], n: int) -> list[int]:
    rng = np.random.default_rng(seed)
    return [next_world_seed(rng) for _ in range(n)]


@pytest.fixture
def resets(monkeypatch: pytest.MonkeyPatch) -> list[tuple[list[int], list[int] | None]]:
    """Every ``FormationTask.reset`` call from now on, as (seeds, envs)."""
    calls: list[tuple[list[int], list[int] | None]] = []
    original = FormationTask.reset

    def reset(self: FormationTask, seeds: list[int], envs: list[int] | None = None) -> None:
        seeds = list(seeds)
        calls.append((seeds, None if envs is None else [int(e) for e in envs]))
        return original(self, seeds, envs)

    monkeypatch.setattr(FormationTask, "reset", reset)
    return calls


def test_the_dataset_episode_seed_is_the_rule(resets) -> None:
    from shoal_agents.dataset import episode_seed
    from shoal_agents.dataset.episodes import episode

    assert episode_seed is world_seed
    ep = episode("paper", "adaptive_smc", 3)
    assert resets == [([world_seed(3)], None)]
    assert int(ep["world_seed"]) == world_seed(3)


def test_the_native_ppo_flies_world_env_e_from_default_rng_seed_e(resets) -> None:
    pytest.importorskip("torch")
    from shoal_agents.native_ppo import Collector, NativeConfig

    collector = Collector("paper", {}, NativeConfig(num_envs=3), seed=4)
    assert resets == [([_draws([4, e], 1)[0] for e in range(3)], None)]
    assert collector._seeds([2, 0]) == [_draws([4, 2], 2)[1], _draws([4, 0], 2)[1]]


def test_rllib_s_native_env_flies_the_pettingzoo_env_s_world_seeds(resets) -> None:
    pytest.importorskip("ray.rllib")
    from shoal_agents.rllib import make_env

    env = make_env({"route": "native", "task": {"scenario": "paper"}})
    env.reset(seed=7)
    env.reset()
    assert resets == [([s], None) for s in _draws(7, 2)]


def test_benchmarl_s_env_e_of_seed_s_flies_the_world_seeds_of_s_plus_e(resets) -> None:
    pytest.importorskip("benchmarl")
    import torch
    from shoal_agents.benchmarl import make_env

    env = make_env("paper-v1", seed=3, num_envs=2, max_steps=4)
    resets.clear()
    first = env.reset()
    assert resets == [([world_seed(3), world_seed(4)], None)]
    resets.clear()
    # TorchRL's partial reset (a "_reset" mask): env 1 draws its generator's next world seed.
    mask = env.rand_step(first.clone())["next"].clone()
    mask.set("_reset", torch.tensor([[False], [True]]))
    env.reset(mask)
    assert resets == [([_draws(4, 2)[1]], [1])]
