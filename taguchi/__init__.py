"""The paper's Taguchi weighting-matrix search (Moon et al. 2021, Section 3).

* :func:`orthogonal_array` / :func:`three_level_array`: 3-level strength-2 arrays.
* :class:`SearchPlan`: the vectorised search (:mod:`taguchi.search` documents the
  algorithm and which reading of the paper's 8 iterations it follows).
* :class:`TaguchiAllocator`: the search as an allocator, ``make_allocator("taguchi")``.
"""

from .allocator import TaguchiAllocator
from .arrays import orthogonal_array, smallest_array_for, three_level_array
from .search import SYMBOL_SIGN, SYMBOL_TYPE, SearchPlan, Trace, determine_looped
from .settings import parameters

__all__ = [
    "SYMBOL_SIGN",
    "SYMBOL_TYPE",
    "SearchPlan",
    "TaguchiAllocator",
    "Trace",
    "determine_looped",
    "orthogonal_array",
    "parameters",
    "smallest_array_for",
    "three_level_array",
]
