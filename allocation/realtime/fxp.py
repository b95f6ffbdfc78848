"""``fxp``: the fixed-point method of Burken, Lu, Wu and Bahm (2001).

On the weighted least-squares problem of ``wls`` written with a weight ``eps`` in
(0, 1)::

    minimise    (1 - eps) ||W_v (A tau - b)||^2 + eps ||W_u tau||^2
    subject to  lower <= tau <= upper

(the same minimiser as ``wls`` with ``gamma = (1 - eps) / eps``), iterate a fixed number
of times, from a start within the bounds::

    tau <- sat((1 - eps) omega A^T Q b - (omega H - I) tau)
    H = (1 - eps) A^T Q A + eps W,    omega = 1 / ||H||_F,    Q = W_v^2,  W = W_u^2

(J. Burken, P. Lu, Z. Wu, C. Bahm, "Two reconfigurable flight-control design methods:
robust servomechanism and control allocation", J. Guidance, Control, and Dynamics 24(3),
2001; QCAT 1.2's ``fxp_alloc.m``). ``sat`` clips to the bounds, so every iterate keeps
them. Each step is a projected gradient step of length ``omega`` (at most ``1 /
lambda_max(H)``), so the iterates converge to the bounded minimiser, at a rate set by
``1 - omega lambda_min(H)``: slowly when ``eps W`` is small beside ``A^T Q A`` (a weak
effort weight, zero-cost actuators): the fixed count is what real-time code runs, not a
convergence test.

``W_u^2 = tie_break_cost`` and ``W_v = demand_weights`` (ones when the problem has none),
as ``wls``. Written here in a compiled kernel (numba): the set-up (``H``, ``omega``) and
the iterations in one call, no allocation per iteration.

Status: SATURATED (bounds kept; the demand is relaxed and the iterations stop early), or
SUBOPTIMAL when the result meets the demand to the package's tolerance; never OPTIMAL.
"""

from __future__ import annotations

import numbers

import numpy as np
from numba import njit

from .. import dense
from ..base import Allocator, AllocatorTags, Outcome
from ..dense import clipped_start
from ..problem import AllocationProblem
from .cgi import bounded_outcome
from .wls import _ones, check_count

# The kernels here call allocation.dense's: recompiled when it changes (dense's docs).
_SOURCES = dense.fingerprint(dense)


@njit(cache=True)
def _built_with() -> int:
    return _SOURCES


freshness = dense.Freshness(__name__, _built_with, _SOURCES)

#: QCAT 1.2 ``fxp_alloc.m``: ``gamma = 1e3``, i.e. ``eps = 1 / (1 + gamma)``, and
#: ``imax = 100`` iterations.
DEFAULT_EPS = 1.0 / (1.0 + 1e3)
DEFAULT_ITERATIONS = 100


@njit(cache=True, error_model="numpy")
def fixed_point(A: np.ndarray, b: np.ndarray, q: np.ndarray, w: np.ndarray, eps: float,
                lower: np.ndarray, upper: np.ndarray, start: np.ndarray,
                iterations: int) -> np.ndarray:
    """``iterations`` fixed-point steps (module docs) from ``start`` (clipped to the
    bounds first; empty: the middle of the bounds, 0 clipped to them where a bound is
    infinite); ``q = W_v^2`` ``(m,)``, ``w = W_u^2`` ``(n,)``. Returns the last iterate,
    within the bounds."""
    m, n = A.shape
    H = np.empty((n, n))
    weighted = np.empty((m, n))
    for k in range(m):
        for i in range(n):
            weighted[k, i] = q[k] * A[k, i]
    square = 0.0
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for k in range(m):
                s += weighted[k, i] * A[k, j]
            s *= 1.0 - eps
            if i == j:
                s += eps * w[i]
                square += s * s
            else:
                square += 2.0 * s * s
            H[i, j] = s
            H[j, i] = s
    omega = 1.0 / np.sqrt(square)
    c = np.empty(n)
    for i in range(n):
        s = 0.0
        for k in range(m):
            s += weighted[k, i] * b[k]
        c[i] = (1.0 - eps) * omega * s
    # G = omega H - I
    for i in range(n):
        for j in range(n):
            H[i, j] *= omega
        H[i, i] -= 1.0
    x = np.empty(n)
    for i in range(n):
        x[i] = clipped_start(start, lower, upper, i)
    y = np.empty(n)
    for _ in range(iterations):
        for i in range(n):
            s = c[i]
            for j in range(n):
                s -= H[i, j] * x[j]
            y[i] = min(max(s, lower[i]), upper[i])
        x, y = y, x
    return x


def check_eps(eps) -> float:
    """``eps`` as a float in (0, 1) (else ValueError naming it)."""
    if isinstance(eps, bool) or not isinstance(eps, numbers.Real) or not 0.0 < float(eps) < 1.0:
        raise ValueError(f"eps must be a number in (0, 1), got {eps!r}")
    return float(eps)


class FixedPoint(Allocator):
    """``fxp``: the fixed-point method of Burken et al. (module docs).

    Parameters
    ----------
    eps : float, default ``1 / (1 + 1e3)``
        Weight of the effort against the demand's residual, in (0, 1) [QCAT 1.2
        ``fxp_alloc``: ``gamma = 1e3``, ``eps = 1 / (gamma + 1)``; Burken et al. take a
        small ``eps`` so that the demand dominates].
    iterations : int, default 100
        Fixed-point steps per call, >= 1 [QCAT 1.2 ``fxp_alloc``: ``imax = 100``].

    The start is ``warm_start`` when given (a previous ``tau``; clipped to the bounds),
    else the middle of the bounds (QCAT's start; 0 clipped to the bounds where a bound
    is infinite). ``info``: ``solver``, ``iterations``, ``eps``, ``warm``.

    Raises
    ------
    ValueError
        At construction, naming ``eps`` or ``iterations`` when not valid.
    """

    name = "fxp"
    tags = AllocatorTags(exact=False, respects_bounds=True)

    def __init__(self, eps: float = DEFAULT_EPS, iterations: int = DEFAULT_ITERATIONS) -> None:
        self.eps = check_eps(eps)
        self.iterations = check_count(iterations, "iterations")

    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        # Writable float64 copies: one kernel signature whatever the caller passed.
        start = _NO_START if warm_start is None else np.array(warm_start, dtype=float)
        weights = problem.demand_weights
        q = _ones(problem.m) if weights is None else weights * weights
        if not freshness.done:
            freshness.ensure()
        tau = fixed_point(np.ascontiguousarray(problem.A), problem.b, q,
                          problem.actuators.tie_break_cost, self.eps, problem.lower,
                          problem.upper, start, self.iterations)
        return bounded_outcome(problem, tau, {"solver": self.name, "iterations": self.iterations,
                                              "eps": self.eps, "warm": warm_start is not None})


_NO_START = np.empty(0)

