"""One rule from an environment's seed to its episodes' world seeds (``shoal.seeding``): its
draws are pinned, every environment resets its task with them (the Gymnasium env, made or
constructed, the vector env, the PettingZoo env, the SB3 VecEnv), and the rule is written out in
``shoal.seeding`` only. The learners' batched envs and the datasets:
agents/tests/test_learner_seeds.py.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import shoal.tasks
from shoal import formation_v1
from shoal.formation import FormationTask
from shoal.gym_env import FormationEnv, FormationVectorEnv
from shoal.seeding import next_world_seed, world_seed

ROOT = Path(__file__).resolve().parent.parent

#: The first three world seeds of environment seeds 0, 7 and test seed 1_000_004 (the draws of
#: ``numpy.random.default_rng(seed)`` in [0, 2⁶³ − 1)): the bits every recorded episode, stored
#: digest and dataset depends on.
PINNED = {
    0: [5874934615388537134, 2488343231644625808, 377914054924498011],
    7: [5765488047046174020, 8275336682942969161, 7154437704795913392],
    1_000_004: [1012400859143230652, 1562353865188157630, 5088836880675838050],
}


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


def test_the_draws_are_the_pinned_ones() -> None:
    for seed, draws in PINNED.items():
        assert _draws(seed, 3) == draws
        assert world_seed(seed) == draws[0]
        assert shoal.tasks.world_seed(seed) == draws[0]  # the bench's name for it
        assert all(type(d) is int for d in _draws(seed, 3))


def test_the_module_imports_no_numpy() -> None:
    code = "import sys, shoal.seeding; print('numpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True)  # fmt: skip
    assert out.stdout.strip() == "False", out.stderr


@pytest.mark.parametrize("made", [False, True], ids=["constructed", "gymnasium.make"])
def test_the_gymnasium_env_flies_the_world_seeds_of_its_seed(resets, made: bool) -> None:
    env = gymnasium.make("shoal/Formation-v1") if made else FormationEnv()
    env.reset(seed=7)
    env.reset()  # continues the generator
    env.reset()
    env.reset(seed=0)
    assert resets == [([s], None) for s in (*PINNED[7], PINNED[0][0])]


def test_the_vector_env_flies_env_e_on_the_world_seeds_of_seed_plus_e(resets) -> None:
    vec = FormationVectorEnv(num_envs=3, max_episode_steps=2)
    vec.reset(seed=5)
    assert resets == [([world_seed(5 + e) for e in range(3)], [0, 1, 2])]
    resets.clear()
    # A list of seeds, None continuing that env's generator.
    vec.reset(seed=[0, None, 7])
    assert resets == [([PINNED[0][0], _draws(6, 2)[1], PINNED[7][0]], [0, 1, 2])]
    resets.clear()
    # A masked reset draws the masked envs' next world seeds only.
    vec.reset(options={"reset_mask": np.array([False, True, True])})
    assert resets == [([_draws(6, 3)[2], PINNED[7][1]], [1, 2])]
    resets.clear()
    # NEXT_STEP autoreset: the step after the episode's end draws every env's next seed.
    zeros = np.zeros((3, vec.task.action_dim), np.float32)
    for _ in range(3):
        vec.step(zeros)
    assert resets == [([PINNED[0][1], _draws(6, 4)[3], PINNED[7][2]], [0, 1, 2])]


def test_the_pettingzoo_env_flies_the_world_seeds_of_its_seed(resets) -> None:
    env = formation_v1.parallel_env()
    env.reset(seed=7)
    env.reset()
    assert resets == [([PINNED[7][0]], None), ([PINNED[7][1]], None)]


def test_the_sb3_vecenv_flies_world_w_on_the_world_seeds_of_its_first_sub_env(resets) -> None:
    from shoal.sb3 import FormationVecEnv

    # Two learned followers per world: sub-env i gets seed + i, world w its first sub-env's.
    vec = FormationVecEnv(num_envs=2, max_episode_steps=2)
    assert vec.per_world == 2
    vec.seed(7)
    vec.reset()
    assert resets == [([PINNED[7][0], world_seed(9)], [0, 1])]
    resets.clear()
    zeros = np.zeros((vec.num_envs, vec.task.action_dim), np.float32)
    for _ in range(2):  # the episode ends: every world draws its next seed
        vec.step(zeros)
    assert resets == [([PINNED[7][1], _draws(9, 2)[1]], [0, 1])]


#: The rule, however spaced: a draw of ``integers`` from 0 to 2⁶³ − 1 (written in Python).
RULE = re.compile(r"integers\(\s*0\s*,\s*2\s*\*\*\s*63\s*-\s*1\s*\)")
HOME = "envs/shoal/seeding.py"
#: Files that still write the rule out, each to import it from the home module instead; an
#: entry is an error once its file no longer has it (remove the entry).
PENDING: set[str] = set()


def test_the_rule_is_written_in_its_home_module_only() -> None:
    found = set()
    for top in ("envs", "agents", "benchmarks", "tests", "fuzz", "docs", "scenarios"):
        for path in (ROOT / top).rglob("*.py"):
            if RULE.search(path.read_text(encoding="utf-8", errors="replace")):
                found.add(path.relative_to(ROOT).as_posix())
    found |= {p.name for p in ROOT.glob("*.py") if RULE.search(p.read_text(encoding="utf-8"))}
    assert HOME in found
    assert found - {HOME} - PENDING == set(), "import next_world_seed / world_seed from " + HOME
    gone = sorted(PENDING - found)
    assert not gone, f"{gone} no longer write the rule: drop them from PENDING"
