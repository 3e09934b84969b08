"""Shared fixtures: small worlds built from the shipped presets."""

from __future__ import annotations

import numpy as np
import pytest
import shoal


@pytest.fixture
def paper() -> shoal.World:
    world = shoal.World("paper", num_envs=2, controllers="external")
    world.reset(seed=0)
    return world


def zero_actions(world: shoal.World) -> np.ndarray:
    return np.zeros((world.num_envs, world.num_vehicles, world.action_dim))


def random_actions(world: shoal.World, rng: np.random.Generator) -> np.ndarray:
    limit = world.action_limit
    return rng.uniform(-0.3, 0.3, (world.num_envs, world.num_vehicles, world.action_dim)) * limit
