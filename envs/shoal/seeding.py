"""Environment seeds → world seeds: the one rule every Shoal environment follows (stdlib only;
NumPy is imported by :func:`world_seed` when it runs).

An environment keeps a NumPy ``Generator``, ``numpy.random.default_rng(seed)`` after
``reset(seed=seed)``, and flies each episode on the world seed it draws next from it
(:func:`next_world_seed`: one ``integers(0, 2⁶³ − 1)`` draw, in [0, 2⁶³ − 1)). So episode 1 of
environment seed s flies :func:`world_seed` (s), and a reset without a seed continues the
generator. ``FormationEnv``, ``FormationVectorEnv`` (one generator per env), ``formation_v1``,
the SB3 ``FormationVecEnv`` (one per world env), the learners' batched envs (RLlib, the native
PPO, BenchMARL) and the expert datasets all draw with :func:`next_world_seed`.

>>> from shoal.seeding import world_seed
>>> world_seed(0) == world_seed(0) != world_seed(1)
True
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

__all__ = ["next_world_seed", "world_seed"]


def next_world_seed(rng: np.random.Generator) -> int:
    """The world seed of an environment's next episode: the next draw of its generator ``rng``
    in [0, 2⁶³ − 1) (one draw; a Python int)."""
    return int(rng.integers(0, 2**63 - 1))


def world_seed(seed: int) -> int:
    """The world seed of the episode an environment reset with ``seed`` flies: the first draw
    of ``numpy.random.default_rng(seed)`` (:func:`next_world_seed`)."""
    import numpy as np

    return next_world_seed(np.random.default_rng(seed))
