"""Compiled helpers shared by the kernels of other files (numba): Cholesky's method, a
result's measures, the start point of the iterative methods, the finiteness test of a
step's problem; the freshness check those files need for them, and the loaded entry point
of a kernel for Python callers.

numba's disk cache keys a compiled function on its own file: a kernel that calls
:func:`cholesky_in_place` keeps the code it was compiled with after this file changes.
A file whose kernels call these writes, once::

    _SOURCES = dense.fingerprint(dense)

    @njit(cache=True)
    def _built_with() -> int:
        return _SOURCES

    freshness = dense.Freshness(__name__, _built_with, _SOURCES)

and calls ``freshness.ensure()`` before its kernels' first use (``if not
freshness.done``: once a process, not at import, since loading the first cached kernel
costs numba's start-up): a cached ``_built_with`` returns the fingerprint of the sources
it was compiled against, and on a mismatch every kernel of that file is recompiled
(caches rewritten).
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
from numba import njit, typeof
from numba.core.dispatcher import Dispatcher


@njit(cache=True, error_model="numpy")
def cholesky_in_place(G: np.ndarray, m: int, floor: float) -> bool:
    """Cholesky's method on the lower triangle of ``G[:m, :m]``, in place: afterwards
    ``L = tril(G[:m, :m])`` with ``L L^T`` the matrix given (its upper triangle is not
    read). False, ``G`` part-way, as soon as a pivot is not above ``floor`` (0: positive
    definite; NaN fails)."""
    for j in range(m):
        s = G[j, j]
        for p in range(j):
            s -= G[j, p] * G[j, p]
        if not s > floor:
            return False
        d = np.sqrt(s)
        G[j, j] = d
        for k in range(j + 1, m):
            t = G[k, j]
            for p in range(j):
                t -= G[k, p] * G[j, p]
            G[k, j] = t / d
    return True


@njit(cache=True, error_model="numpy")
def cholesky_solve(L: np.ndarray, r: np.ndarray, y: np.ndarray, m: int) -> None:
    """``y[:m]`` = the solution of ``L L^T y = r`` (``L`` from :func:`cholesky_in_place`):
    ``L z = r`` forwards, then ``L^T y = z`` backwards, in ``y``."""
    for k in range(m):
        s = r[k]
        for p in range(k):
            s -= L[k, p] * y[p]
        y[k] = s / L[k, k]
    for k in range(m - 1, -1, -1):
        s = y[k]
        for p in range(k + 1, m):
            s -= L[p, k] * y[p]
        y[k] = s / L[k, k]


@njit(cache=True, error_model="numpy")
def residual_and_scale(A: np.ndarray, b: np.ndarray, tau: np.ndarray) -> tuple[float, float]:
    """``max |A tau - b|`` (NaN if ``tau`` is not finite) and ``max(max |b|, max_p sum_i
    |A_pi tau_i|)`` (:meth:`~allocation.problem.AllocationProblem.demand_tolerance`'s
    scale), in one pass."""
    m, n = A.shape
    residual = 0.0
    scale = 0.0
    for k in range(m):
        produced = 0.0
        magnitude = 0.0
        for i in range(n):
            term = A[k, i] * tau[i]
            produced += term
            magnitude += abs(term)
        miss = abs(produced - b[k])
        if not miss <= residual:  # NaN propagates
            residual = miss
        scale = max(scale, abs(b[k]), magnitude)
    return residual, scale


@njit(cache=True, error_model="numpy")
def measures(A: np.ndarray, b: np.ndarray, cost: np.ndarray, lower: np.ndarray,
             upper: np.ndarray, tau: np.ndarray) -> tuple[float, float, float, float]:
    """``(residual, demand scale, bound violation, objective)`` of ``tau``:
    :func:`residual_and_scale`, the largest excess over the bounds (0 inside) and
    ``sum cost_i tau_i^2``."""
    residual, scale = residual_and_scale(A, b, tau)
    violation = 0.0
    objective = 0.0
    for i in range(tau.size):
        violation = max(violation, lower[i] - tau[i], tau[i] - upper[i])
        objective += cost[i] * tau[i] * tau[i]
    return residual, scale, violation, objective


@njit(cache=True, error_model="numpy")
def clipped_start(start: np.ndarray, lower: np.ndarray, upper: np.ndarray, i: int) -> float:
    """Where an iterative method starts actuator ``i``: ``start[i]`` (when ``start`` is
    not empty), else the middle of its bounds (0 where one is infinite), clipped to them."""
    if start.size:
        value = start[i]
    elif np.isfinite(lower[i]) and np.isfinite(upper[i]):
        value = 0.5 * (lower[i] + upper[i])
    else:
        value = 0.0
    return min(max(value, lower[i]), upper[i])


@njit(cache=True, error_model="numpy", nogil=True)
def finite_pair(A: np.ndarray, b: np.ndarray) -> bool:
    """Whether ``A`` (2-D) and ``b`` (1-D) hold no NaN and no inf: ``x * 0`` is 0 for a
    finite ``x``, NaN otherwise (no overflow at any size, no warning)."""
    total = 0.0
    for value in A.ravel():
        total += value * 0.0
    for value in b:
        total += value * 0.0
    return total == 0.0


def entry_point(dispatcher, *args):
    """The compiled function behind the numba ``dispatcher`` for the types of ``args``
    (compiled or loaded now by calling it on them): callable without numba's dispatch,
    which resolves the arguments' types on every call (about half a microsecond for
    seven read-only arrays, more than the solve of a small problem). The caller must
    pass exactly those types (dtype, dimensions, layout); the dispatcher itself if numba
    does not expose the entry point."""
    dispatcher(*args)
    try:
        return dispatcher.overloads[tuple(typeof(arg) for arg in args)].entry_point
    except (AttributeError, KeyError, TypeError):  # another numba: the safe way
        return dispatcher


def fingerprint(*modules: ModuleType) -> int:
    """A number that changes when the source of any of ``modules`` does."""
    digest = hashlib.sha256(b"".join(Path(module.__file__).read_bytes() for module in modules))
    return int(digest.hexdigest()[:15], 16)


class Freshness:
    """The check of one file whose kernels call these (the module docs)."""

    def __init__(self, module_name: str, built_with: Dispatcher, expected: int) -> None:
        self.module_name, self.built_with, self.expected = module_name, built_with, expected
        self.done = False

    def ensure(self) -> bool:
        """:func:`refresh` the file's kernels, the first time this process asks; True if
        they were recompiled."""
        if self.done:
            return False
        refreshed = refresh(self.built_with, self.expected, sys.modules[self.module_name])
        self.done = True  # after: a refresh that raised is tried again
        return refreshed


def refresh(built_with: Dispatcher, expected: int, module: ModuleType) -> bool:
    """Recompile every kernel defined in ``module`` if ``built_with()`` (its cached
    fingerprint) is not ``expected``; True if it did."""
    if built_with() == expected:
        return False
    for value in list(vars(module).values()):
        if isinstance(value, Dispatcher) and value.py_func.__module__ == module.__name__ \
                and value is not built_with:
            value.recompile()
    # Last: until here a crash leaves the old fingerprint cached, hence a retry.
    built_with.recompile()
    return True
