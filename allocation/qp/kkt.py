"""The KKT certificate of a QP result, compiled (it runs on every ``qp`` call).

In numpy the dozen small vector operations of the check cost more than DAQP's whole
solve on the UVMS problem; compiled they cost a fraction of a microsecond.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def certify(A: np.ndarray, b: np.ndarray, cost: np.ndarray, tau: np.ndarray, y: np.ndarray,
            z_box: np.ndarray, lower: np.ndarray, upper: np.ndarray, tol: float,
            slack: float) -> float:
    """``max |A tau - b|`` if the multipliers prove ``tau`` optimal, else -1.

    Optimal means: ``2 cost tau + A^T y + z_box = 0`` to ``tol`` times the gradient's
    scale, and each bound multiplier pushes only from a bound that ``tau`` touches (to
    ``slack``).
    """
    m, n = A.shape
    scale = 1.0
    for i in range(n):
        scale = max(scale, abs(2.0 * cost[i] * tau[i]))
    scale *= tol
    for i in range(n):
        residual = 2.0 * cost[i] * tau[i] + z_box[i]
        for p in range(m):
            residual += A[p, i] * y[p]
        if not abs(residual) <= scale:
            return -1.0
        if z_box[i] > scale and tau[i] < upper[i] - slack:
            return -1.0
        if z_box[i] < -scale and tau[i] > lower[i] + slack:
            return -1.0
    worst = 0.0
    for p in range(m):
        row = -b[p]
        for i in range(n):
            row += A[p, i] * tau[i]
        if row != row:  # NaN: no demand is met
            return np.inf
        worst = max(worst, abs(row))
    return worst


@njit(cache=True, error_model="numpy")
def clip_certify_measure(A: np.ndarray, b: np.ndarray, cost: np.ndarray,
                         true_cost: np.ndarray, tau: np.ndarray, y: np.ndarray,
                         z_box: np.ndarray, lower: np.ndarray, upper: np.ndarray, tol: float,
                         slack: float) -> tuple[float, float]:
    """Project ``tau`` (writable) onto ``[lower, upper]`` in place, then return
    (:func:`certify`'s result, ``sum true_cost tau^2``): the whole check of a ``qp``
    result in one call."""
    objective = 0.0
    for i in range(tau.shape[0]):
        tau[i] = min(max(tau[i], lower[i]), upper[i])
        objective += true_cost[i] * tau[i] * tau[i]
    return certify(A, b, cost, tau, y, z_box, lower, upper, tol, slack), objective
