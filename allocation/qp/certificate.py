"""The optimality certificate of every OPTIMAL claim: a duality gap, checked here.

For the allocation QP (``minimise sum c_i tau_i^2`` s.t. ``A tau = b``,
``lower <= tau <= upper``) every multiplier vector ``y`` (shape ``(m,)``) gives a lower
bound on the optimum by weak duality::

    f*  >=  g(y) = -y^T b + sum_i min_{lower_i <= t <= upper_i} (c_i t^2 + a_i t),
    a = A^T y

The inner minimum has a closed form per actuator (``t_i = clip(-a_i / 2 c_i)`` when
``c_i > 0``, the bound ``a_i`` pushes towards when ``c_i = 0``), so for a ``tau`` that
meets the demand and keeps the bounds the gap ``f(tau) - g(y)`` bounds
``f(tau) - f*`` from above. Written per actuator it needs no cancellation::

    f(tau) - g(y) = sum_i (tau_i - t_i) (c_i (tau_i + t_i) + a_i)  +  y^T (b - A tau)

with every term of the sum >= 0. A result is certified when the gap is at most
``GAP_TOL * f(tau) + FLOOR * max(c) * max(tau^2)``, which proves it within that of the
true optimum of the problem as given (costs, bounds, demand: no tie-break). A
zero-cost actuator with no bound on the side ``a_i`` pushes towards makes ``g = -inf``
unless ``a_i = 0``; a slope below round-off (``1e-12`` of ``|A|^T |y|`` plus the
largest ``|2 c_j tau_j|``) is taken as 0 and charged ``|a_i tau_i|``.

``y`` comes from the solver (DAQP's multipliers, on the fast path) or is fitted here
from ``tau`` alone (:func:`fitted_multipliers`: least squares of stationarity on the
actuators strictly inside their bounds, with the true cost), which makes the
certificate independent of the tie-break a solver used.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.optimize import lsq_linear

#: Relative duality gap that certifies a result (the promise is 1e-6: a margin of 10).
GAP_TOL = 1e-7
#: Absolute floor of the gap, in units of ``max(c) * max(tau^2)`` (the promise is 1e-12).
FLOOR = 1e-13
_SLOPE_ROUNDOFF = 1e-12


@njit(cache=True, error_model="numpy")
def duality_gap(A: np.ndarray, b: np.ndarray, cost: np.ndarray, tau: np.ndarray,
                y: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """``f(tau) - g(y)`` (module docs); ``inf`` when ``y`` proves nothing."""
    m, n = A.shape
    gap = 0.0
    gradient = 0.0  # max |2 c_i tau_i|: a slope far below it is round-off
    for i in range(n):
        gradient = max(gradient, abs(2.0 * cost[i] * tau[i]))
    for i in range(n):
        a = 0.0
        size = 0.0
        for p in range(m):
            a += A[p, i] * y[p]
            size += abs(A[p, i] * y[p])
        c = cost[i]
        if c > 0.0:
            t = min(max(-a / (2.0 * c), lower[i]), upper[i])
        elif a > 0.0:
            t = lower[i]
        elif a < 0.0:
            t = upper[i]
        else:
            t = tau[i]
        if t == -np.inf or t == np.inf:
            if abs(a) <= _SLOPE_ROUNDOFF * (size + gradient):
                gap += abs(a * tau[i])
                continue
            return np.inf
        gap += (tau[i] - t) * (c * (tau[i] + t) + a)
    for p in range(m):
        row = b[p]
        for i in range(n):
            row -= A[p, i] * tau[i]
        gap += y[p] * row
    if gap != gap:
        return np.inf
    return gap


@njit(cache=True, error_model="numpy")
def gap_allowance(cost: np.ndarray, tau: np.ndarray) -> tuple[float, float]:
    """(``GAP_TOL * f(tau) + FLOOR * max(c) * max(tau^2)``, ``f(tau)``)."""
    objective = 0.0
    top_cost = 0.0
    top_square = 0.0
    for i in range(tau.shape[0]):
        square = tau[i] * tau[i]
        objective += cost[i] * square
        top_cost = max(top_cost, cost[i])
        top_square = max(top_square, square)
    return GAP_TOL * objective + FLOOR * top_cost * top_square, objective


@njit(cache=True, error_model="numpy")
def without_free_slopes(A: np.ndarray, cost: np.ndarray, tau: np.ndarray, lower: np.ndarray,
                        upper: np.ndarray, y: np.ndarray, active_tol: float = 1e-9) -> np.ndarray:
    """``y`` minus its part in the span of the columns of the zero-cost actuators strictly
    inside their bounds, so that their slopes ``a_i`` vanish as at a true optimum.

    A solver that minimised a tie-break cost ``eps tau_i^2`` for them leaves them
    ``a_i = -2 eps tau_i``; the dual bound then puts ``t_i`` at a far bound and the
    gap grows with the bound's distance, although the point is optimal. Modified
    Gram-Schmidt over those columns (dependent ones dropped), then one projection.
    """
    m, n = A.shape
    basis = np.zeros((m, m))
    rank = 0
    for i in range(n):
        if cost[i] != 0.0 or rank == m:
            continue
        width = active_tol * max(abs(tau[i]), 1e-300)
        if not (tau[i] > lower[i] + width and tau[i] < upper[i] - width):
            continue
        v = A[:, i].copy()
        size = np.sqrt(np.sum(v * v))
        if size == 0.0:
            continue
        for _ in range(2):  # twice is enough (Kahan-Parlett)
            for k in range(rank):
                v -= np.sum(basis[:, k] * v) * basis[:, k]
        left = np.sqrt(np.sum(v * v))
        if left > 1e-10 * size:
            basis[:, rank] = v / left
            rank += 1
    out = y.copy()
    for k in range(rank):
        out -= np.sum(basis[:, k] * out) * basis[:, k]
    return out


def gap_certifies(A, b, cost, tau, y, lower, upper) -> bool:
    """Whether ``y`` certifies ``tau`` (which must meet the demand and keep the bounds)."""
    if y is None:
        return False
    allowance, _ = gap_allowance(cost, tau)
    return bool(duality_gap(A, b, cost, tau, np.asarray(y, dtype=float), lower, upper)
                <= allowance)


def _free(tau: np.ndarray, lower: np.ndarray, upper: np.ndarray,
          active_tol: float = 1e-9) -> np.ndarray:
    """Actuators strictly inside their bounds (by ``active_tol`` relative to ``|tau|``)."""
    with np.errstate(invalid="ignore"):
        width = active_tol * np.maximum(np.abs(tau), 1e-300)
        return (tau > lower + width) & (tau < upper - width)


def free_fit(A: np.ndarray, cost: np.ndarray, tau: np.ndarray, lower: np.ndarray,
             upper: np.ndarray) -> np.ndarray:
    """``y`` of least ``||A_F^T y + 2 c_F tau_F||`` over the actuators ``F`` strictly
    inside their bounds, restricted to ``a_i = 0`` on the zero-cost ones among them
    (``y`` in the orthogonal complement of their columns), computed from ``tau`` alone."""
    m = A.shape[0]
    free = _free(tau, lower, upper)
    y = np.zeros(m)
    if not free.any():
        return y
    loose = free & (cost == 0)
    basis = np.eye(m)
    if loose.any():
        U, s, _ = np.linalg.svd(A[:, loose], full_matrices=True)
        rank = int(np.sum(s > 1e-12 * s[0])) if s.size and s[0] > 0 else 0
        basis = U[:, rank:]
        if basis.shape[1] == 0:
            return y
    target = -2.0 * cost[free] * tau[free]
    return basis @ np.linalg.lstsq((basis.T @ A[:, free]).T, target, rcond=None)[0]


def fitted_multipliers(A: np.ndarray, cost: np.ndarray, tau: np.ndarray, lower: np.ndarray,
                       upper: np.ndarray, active_tol: float = 1e-9) -> np.ndarray:
    """The ``y`` that best explains ``tau`` as an optimum, computed from ``tau`` alone.

    Least squares of stationarity ``2 c tau + A^T y + z = 0`` over ``y`` and the bound
    multipliers ``z`` with their signs imposed (``z_i >= 0`` at an upper bound,
    ``<= 0`` at a lower one, 0 strictly inside: a bounded least-squares problem,
    :func:`scipy.optimize.lsq_linear`), so that at a degenerate point, where ``y`` is
    not unique, one with the right signs is found. Rows of ``A`` are scaled to unit
    norm for the solve (zero rows get ``y = 0``).
    """
    m, n = A.shape
    free = _free(tau, lower, upper, active_tol)
    with np.errstate(invalid="ignore"):
        at_upper = ~free & (np.abs(tau - upper) <= np.abs(tau - lower))
    norms = np.sqrt(np.einsum("ij,ij->i", A, A))
    rows = norms > 0
    y = np.zeros(m)
    if not rows.any():
        return y
    bound = np.flatnonzero(~free)
    scaled = (A[rows] / norms[rows, None]).T                     # (n, r)
    system = np.hstack([scaled, np.eye(n)[:, bound]])            # unknowns [y_r, z_bound]
    low = np.concatenate([np.full(scaled.shape[1], -np.inf),
                          np.where(at_upper[bound], 0.0, -np.inf)])
    high = np.concatenate([np.full(scaled.shape[1], np.inf),
                           np.where(at_upper[bound], np.inf, 0.0)])
    gradient = -2.0 * cost * tau
    column_norms = np.maximum(np.sqrt(np.einsum("ij,ij->j", system, system)), 1e-300)
    solution = lsq_linear(system / column_norms, gradient, bounds=(low * column_norms,
                          high * column_norms), method="bvls", tol=1e-14, lsq_solver="exact")
    y[rows] = solution.x[:scaled.shape[1]] / column_norms[:scaled.shape[1]] / norms[rows]
    return y


def certifies(problem, tau: np.ndarray, y: np.ndarray | None = None) -> bool:
    """Whether ``tau`` is proven optimal: by ``y`` when given, else (or then) by
    :func:`free_fit` and :func:`fitted_multipliers`; each as it is, then with
    :func:`without_free_slopes`.
    ``tau`` must already meet the demand and keep the bounds.
    """
    A, b, cost, lower, upper = problem.A, problem.b, problem.cost, problem.lower, problem.upper
    if problem.actuators.cost_scale == 0.0:
        return True  # every cost zero: every feasible point is optimal (f = f* = 0)
    candidates = [] if y is None else [np.asarray(y, dtype=float)]
    for k in range(2):
        if k == 1:
            candidates = [free_fit(A, cost, tau, lower, upper),
                          fitted_multipliers(A, cost, tau, lower, upper)]
        for candidate in candidates:
            if gap_certifies(A, b, cost, tau, candidate, lower, upper) or gap_certifies(
                    A, b, cost, tau, without_free_slopes(A, cost, tau, lower, upper, candidate),
                    lower, upper):
                return True
    return False
