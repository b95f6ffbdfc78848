"""Three-level orthogonal arrays of strength 2 (Taguchi's L9, L27, L81, ...).

The arrays are the classical linear (Rao-Hamming) construction over GF(3). With
``k`` basic factors ``x = (x_1, ..., x_k)`` in ``{0, 1, 2}^k`` (``x_1`` slowest, so run
``r`` has ``x`` = the base-3 digits of ``r``), every column is ``c . x mod 3`` for a
coefficient vector ``c``, one per one-dimensional subspace of GF(3)^k: that makes
``(3^k - 1) / 2`` columns and ``3^k`` runs. Two such columns are linearly
independent, so every pair of columns holds each of the 9 level pairs exactly
``3^(k-2)`` times: strength 2.

Column order (DESIGN section 3): the columns of ``k - 1`` factors, followed by the
new factor ``x_k`` plus every combination ``u`` of the earlier ones, ``u`` running
over GF(3)^(k-1) with ``x_1`` fastest. For ``k = 2`` (L9) that is
``[a, b, a+b, 2a+b]``; for ``k = 3`` (L27)::

    [a, b, a+b, 2a+b, c, a+c, 2a+c, b+c, a+b+c, 2a+b+c, 2b+c, a+2b+c, 2a+2b+c]

the standard order of Taguchi's tables. Symbols are 0-based here (Taguchi's tables
print them 1-based).
"""

from __future__ import annotations

import re
from functools import cache

import numpy as np

#: Largest number of basic factors accepted (3^8 = 6561 runs, 3280 columns).
MAX_BASIC_FACTORS = 8

_NAME = re.compile(r"L(\d+)")


def _coefficients(k: int) -> np.ndarray:
    """Coefficient vectors of the columns, shape ``(k, (3^k - 1) / 2)``, in table order."""
    blocks = []
    for j in range(k):
        # u over GF(3)^j with x_1 fastest: the base-3 digits of 0..3^j-1, least significant
        # digit first.
        u = (np.arange(3**j)[None, :] // 3 ** np.arange(j)[:, None]) % 3
        block = np.zeros((k, 3**j), dtype=np.int64)
        block[:j] = u
        block[j] = 1
        blocks.append(block)
    return np.concatenate(blocks, axis=1)


@cache
def _full_array(k: int) -> np.ndarray:
    # Run r has basic factors = base-3 digits of r, x_1 the most significant (slowest).
    runs = np.arange(3**k)
    x = (runs[:, None] // 3 ** np.arange(k - 1, -1, -1)[None, :]) % 3
    array = (x @ _coefficients(k)) % 3
    array = array.astype(np.int8)
    array.setflags(write=False)
    return array


def three_level_array(k: int, columns: int | None = None) -> np.ndarray:
    """The 3-level strength-2 orthogonal array with ``3**k`` runs.

    Parameters
    ----------
    k : int
        Number of basic factors, ``1 <= k <= MAX_BASIC_FACTORS``.
    columns : int, optional
        Keep only the first ``columns`` columns (``1 .. (3**k - 1) // 2``); default all.

    Returns
    -------
    ndarray of int8, shape (3**k, columns)
        0-based level symbols in table order (module docstring). Read-only.

    Raises
    ------
    ValueError
        ``k`` or ``columns`` out of range.
    """
    if isinstance(k, bool) or not isinstance(k, int | np.integer) \
            or not 1 <= k <= MAX_BASIC_FACTORS:
        raise ValueError(f"k must be an integer in 1..{MAX_BASIC_FACTORS}, got {k!r}")
    full = _full_array(int(k))
    if columns is None:
        return full
    available = full.shape[1]
    if isinstance(columns, bool) or not isinstance(columns, int | np.integer) or not (
            1 <= columns <= available):
        raise ValueError(f"columns must be an integer in 1..{available} for L{3**k}, "
                         f"got {columns!r}")
    return full[:, :columns]


def basic_factors(name: str) -> int:
    """``k`` of a 3-level array name ``"L{3**k}"`` (``"L9"`` -> 2, ``"L27"`` -> 3).

    Raises
    ------
    ValueError
        Naming ``array``, if ``name`` is not ``"L"`` followed by a power of 3 of at least 3.
    """
    match = _NAME.fullmatch(name) if isinstance(name, str) else None
    if match is not None:
        runs = int(match.group(1))
        k = 1
        while 3**k < runs:
            k += 1
        if 3**k == runs and k <= MAX_BASIC_FACTORS:
            return k
    names = ", ".join(f"L{3**k}" for k in range(1, MAX_BASIC_FACTORS + 1))
    raise ValueError(f"array must be the name of a 3-level orthogonal array ({names}), "
                     f"got {name!r}")


def orthogonal_array(name: str) -> np.ndarray:
    """Taguchi's 3-level orthogonal array by name, with all its columns.

    Parameters
    ----------
    name : str
        ``"L9"`` (3^4: 9 runs, 4 columns), ``"L27"`` (3^13: 27 runs, 13 columns), or
        any ``"L{3**k}"`` up to ``L6561``.

    Returns
    -------
    ndarray of int8, shape (3**k, (3**k - 1) // 2)
        0-based symbols, standard column order; read-only.

    Raises
    ------
    ValueError
        Naming ``array``, for an unknown name.

    Examples
    --------
    >>> orthogonal_array("L9").tolist()[:4]
    [[0, 0, 0, 0], [0, 1, 1, 1], [0, 2, 2, 2], [1, 0, 1, 2]]
    """
    return three_level_array(basic_factors(name))


def smallest_array_for(factors: int) -> str:
    """Name of the smallest 3-level array with at least ``factors`` columns.

    Raises
    ------
    ValueError
        If ``factors < 1`` or more than the largest array holds.
    """
    for k in range(1, MAX_BASIC_FACTORS + 1):
        if 1 <= factors <= (3**k - 1) // 2:
            return f"L{3**k}"
    raise ValueError(f"factors must be in 1..{(3**MAX_BASIC_FACTORS - 1) // 2}, got {factors}")
