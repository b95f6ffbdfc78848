"""The fast path's check of a ``qp`` result in one compiled pass.

In numpy the dozen small vector operations of the check cost more than DAQP's whole
solve on the UVMS problem; compiled they cost a fraction of a microsecond.
:func:`without_free_slopes` is :func:`allocation.qp.certificate.without_free_slopes`
written without temporary arrays (numba allocates every temporary on the heap) and with
a normal instead of a subnormal floor of the activity width: the same operations in the
same order, the same result to the last bit but for efforts below 1e-281 (a test compares
them), 10x cheaper.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .certificate import duality_gap, gap_allowance


@njit(cache=True, error_model="numpy")
def without_free_slopes(A: np.ndarray, cost: np.ndarray, tau: np.ndarray, lower: np.ndarray,
                        upper: np.ndarray, y: np.ndarray, active_tol: float = 1e-9) -> np.ndarray:
    """``y`` minus its part in the span of the columns of the zero-cost actuators strictly
    inside their bounds (:func:`allocation.qp.certificate.without_free_slopes`: modified
    Gram-Schmidt over those columns, twice, dependent ones dropped, then one
    projection), with one work array."""
    m = A.shape[0]
    work = np.empty((m + 2, max(m, 1)))
    return _without_free_slopes(A, cost, tau, lower, upper, y, active_tol, work)


@njit(cache=True, error_model="numpy")
def _without_free_slopes(A, cost, tau, lower, upper, y, active_tol, work) -> np.ndarray:
    """:func:`without_free_slopes` in ``work`` (at least ``(m + 2, m)``: the basis in
    its first ``m`` rows, the column in row ``m``, the result in row ``m + 1``, returned
    as a view)."""
    m, n = A.shape
    column, result = m, m + 1
    rank = 0
    for i in range(n):
        if cost[i] != 0.0 or rank == m:
            continue
        # The certificate's floor is 1e-300, whose width (1e-309) is subnormal: every
        # operation on it takes a microcode assist (about 20 ns each on x86, the most of
        # this function's time on the UVMS problem, where zero columns sit at 0). 1e-290
        # decides the same but for |tau_i| or a bound below 1e-281; either way the result
        # is only a candidate of multipliers, which the duality gap proves or not.
        width = active_tol * max(abs(tau[i]), 1e-290)
        if not (tau[i] > lower[i] + width and tau[i] < upper[i] - width):
            continue
        total = 0.0
        for r in range(m):
            value = A[r, i]
            work[column, r] = value
            total += value * value
        size = np.sqrt(total)
        if size == 0.0:
            continue
        for _ in range(2):  # twice is enough (Kahan-Parlett)
            for k in range(rank):
                dot = 0.0
                for r in range(m):
                    dot += work[r, k] * work[column, r]
                for r in range(m):
                    work[column, r] -= dot * work[r, k]
        total = 0.0
        for r in range(m):
            total += work[column, r] * work[column, r]
        left = np.sqrt(total)
        if left > 1e-10 * size:
            for r in range(m):
                work[r, rank] = work[column, r] / left
            rank += 1
    for r in range(m):
        work[result, r] = y[r]
    for k in range(rank):
        dot = 0.0
        for r in range(m):
            dot += work[r, k] * work[result, r]
        for r in range(m):
            work[result, r] -= dot * work[r, k]
    return work[result, :m]


@njit(cache=True, error_model="numpy")
def certify_point(A: np.ndarray, b: np.ndarray, cost: np.ndarray, tau: np.ndarray,
                  y: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray) -> tuple[float, float, float, bool]:
    """(``max |A tau - b|``, its tolerance's scale, ``sum cost tau^2``, whether ``y``,
    with the slopes of free zero-cost actuators projected out or as it is, certifies
    ``tau`` by the duality gap of :mod:`allocation.qp.certificate`); ``tau`` must keep
    the bounds. The tolerance is
    :meth:`~allocation.problem.AllocationProblem.demand_tolerance`'s scale (``max |b|``
    and ``max_p sum_i |A_pi tau_i|``), to be multiplied by the residual tolerance."""
    m = A.shape[0]
    return certify_into(A, b, cost, tau, y, lower, upper, np.empty((m + 2, max(m, 1))))


@njit(cache=True, error_model="numpy")
def certify_into(A, b, cost, tau, y, lower, upper, work) -> tuple[float, float, float, bool]:
    """:func:`certify_point` with the work array of :func:`_without_free_slopes`."""
    m, n = A.shape
    worst = 0.0
    scale = 0.0
    for p in range(m):
        row = -b[p]
        scale = max(scale, abs(b[p]))
        terms = 0.0
        for i in range(n):
            row += A[p, i] * tau[i]
            terms += abs(A[p, i] * tau[i])
        if row != row:  # NaN: no demand is met
            return np.inf, 0.0, np.inf, False
        worst = max(worst, abs(row))
        scale = max(scale, terms)
    allowance, objective = gap_allowance(A, b, cost, tau)
    if objective == 0.0 and allowance == 0.0:
        # Every cost zero, or every costed effort exactly zero: f = 0 <= f*.
        return worst, scale, objective, True
    # A true optimum's multipliers have no slope on free zero-cost actuators; a solver's
    # tie-break leaves them one, which projecting out removes (a no-op otherwise).
    projected = _without_free_slopes(A, cost, tau, lower, upper, y, 1e-9, work)
    if duality_gap(A, b, cost, tau, projected, lower, upper) <= allowance:
        return worst, scale, objective, True
    return worst, scale, objective, duality_gap(A, b, cost, tau, y, lower, upper) <= allowance


@njit(cache=True, error_model="numpy")
def clip_certify_measure(A: np.ndarray, b: np.ndarray, cost: np.ndarray, tau: np.ndarray,
                         y: np.ndarray, lower: np.ndarray,
                         upper: np.ndarray) -> tuple[float, float, float, bool]:
    """Project ``tau`` (writable) onto ``[lower, upper]`` in place, then return
    (``max |A tau - b|``, its tolerance, ``sum cost tau^2``, whether ``y`` certifies
    ``tau``: see :mod:`allocation.qp.certificate`). The tolerance is
    :meth:`~allocation.problem.AllocationProblem.demand_tolerance`'s scale (``max |b|``
    and ``max_p sum_i |A_pi tau_i|``), to be multiplied by the residual tolerance."""
    for i in range(tau.shape[0]):
        tau[i] = min(max(tau[i], lower[i]), upper[i])
    m, n = A.shape
    worst = 0.0
    scale = 0.0
    for p in range(m):
        row = -b[p]
        size = abs(b[p])
        terms = 0.0
        for i in range(n):
            row += A[p, i] * tau[i]
            terms += abs(A[p, i] * tau[i])
        if row != row:  # NaN: no demand is met
            return np.inf, 0.0, np.inf, False
        worst = max(worst, abs(row))
        scale = max(scale, size, terms)
    allowance, objective = gap_allowance(A, b, cost, tau)
    if objective == 0.0 and allowance == 0.0:
        # Every cost zero, or every costed effort exactly zero: f = 0 <= f*.
        return worst, scale, objective, True
    # A true optimum's multipliers have no slope on free zero-cost actuators; DAQP's
    # tie-break leaves them one, which projecting out removes (a no-op otherwise).
    projected = without_free_slopes(A, cost, tau, lower, upper, y, 1e-9)
    return worst, scale, objective, \
        duality_gap(A, b, cost, tau, projected, lower, upper) <= allowance
