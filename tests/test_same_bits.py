"""What users see is the same bits as the digests stored in tests/data/digests.json: every
preset's trajectories and pickled state, the Gymnasium, vector, PettingZoo and SB3 envs, and
expert dataset episodes (tests/bits.py computes them; `python tests/bits.py --write` renews the
file after a deliberate change of behaviour)."""

from __future__ import annotations

import json

import bits
import pytest

STORED = json.loads(bits.DIGESTS.read_text())


@pytest.mark.parametrize("case", sorted(bits.cases()))
def test_the_bits_are_the_stored_ones(case: str) -> None:
    assert case in STORED, f"no stored digest for {case}: run tests/bits.py --write"
    assert bits.cases()[case]() == STORED[case]


def test_every_stored_digest_is_still_computed() -> None:
    assert set(STORED) == set(bits.cases())
