"""The fast path's check of a ``qp`` result in one compiled pass.

In numpy the dozen small vector operations of the check cost more than DAQP's whole
solve on the UVMS problem; compiled they cost a fraction of a microsecond.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .certificate import duality_gap, gap_allowance, without_free_slopes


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
