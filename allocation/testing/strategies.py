"""Hypothesis strategies over the problem families (needs ``hypothesis``).

Each strategy draws an integer seed and builds the family's case from it, so a failing
example prints as ``draw_case('mixed', default_rng(123))`` and shrinks over seeds (the
families' generators decide the structure; hypothesis explores their seeds).

>>> from hypothesis import given
>>> from allocation.testing.strategies import family_cases
>>> @given(family_cases("square"))
... def test_square(drawn):
...     assert drawn.case.problem.m == drawn.case.problem.n
>>> test_square()
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .families import ALL_FAMILIES, Case, draw_case

#: Seeds drawn, as numpy's default_rng takes them.
MAX_SEED = 2**32 - 1


@dataclass(frozen=True)
class Drawn:
    """A case and how it was drawn (its repr replays it)."""

    family: str
    seed: int
    case: Case

    def __repr__(self) -> str:
        p = self.case.problem
        return (f"draw_case({self.family!r}, np.random.default_rng({self.seed})) "
                f"# m={p.m}, n={p.n}, reachable={self.case.reachable}")


def _draw(family: str, seed: int) -> Drawn:
    return Drawn(family, seed, draw_case(family, np.random.default_rng(seed)))


def family_cases(family: str):
    """Cases of one family (a key of :data:`~allocation.testing.families.ALL_FAMILIES`)."""
    from hypothesis import strategies as st

    if family not in ALL_FAMILIES:
        raise ValueError(f"unknown problem family {family!r}; known: {', '.join(ALL_FAMILIES)}")
    return st.integers(0, MAX_SEED).map(lambda seed: _draw(family, seed))


def any_cases(families: Sequence[str] | None = None):
    """Cases of any of ``families`` (default all)."""
    from hypothesis import strategies as st

    names = list(ALL_FAMILIES) if families is None else list(families)
    return st.sampled_from(names).flatmap(family_cases)


def strategies() -> dict:
    """One strategy per family, by name."""
    return {family: family_cases(family) for family in ALL_FAMILIES}
