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
``GAP_TOL * f(tau) + FLOOR * scale`` (:func:`gap_allowance`: ``scale`` at most
``max(c) * max(tau^2)``), which proves it within that of the
true optimum of the problem as given (costs, bounds, demand: no tie-break). A
zero-cost actuator with no bound on the side ``a_i`` pushes towards makes ``g = -inf``
unless ``a_i = 0``; a slope below round-off (``1e-12`` of ``sum_p |A_pi|`` times the
multipliers' scale, ``max(max |y|, max |2 c tau| / max |A|)``) is taken as 0 and
charged ``|a_i tau_i|``.

The gap as computed carries a bound on its own round-off (huge multipliers, along a
dependent row's direction, would otherwise let round-off pass for a small gap).

``y`` comes from the solver (DAQP's multipliers, on the fast path) or is fitted here
from ``tau`` alone (:func:`free_fit`: least squares of stationarity on the actuators
strictly inside their bounds; :func:`fitted_multipliers`: the same with the bound
multipliers, sign-constrained), each also with :func:`without_free_slopes`, always with
the true cost: the certificate does not depend on the tie-break a solver used.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..base import norms

#: Relative duality gap that certifies a result (the promise is 1e-6: a margin of 2, with
#: the round-off of the gap itself added to it).
GAP_TOL = 5e-7
#: Absolute floor of the gap, in units of the objective's natural scale (the promise is
#: 1e-12 of ``max(c) * max(tau^2)``; :func:`gap_allowance`).
FLOOR = 1e-13
_SLOPE_ROUNDOFF = 1e-12


@njit(cache=True, error_model="numpy")
def duality_gap(A: np.ndarray, b: np.ndarray, cost: np.ndarray, tau: np.ndarray,
                y: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """``f(tau) - g(y)`` (module docs) plus a bound on its own round-off; ``inf`` when
    ``y`` proves nothing."""
    m, n = A.shape
    gap = 0.0
    # The scale of a multiplier: max |y|, or the gradient over the largest entry of A
    # when y is itself round-off (a slope is round-off only far below its column times
    # that, whatever the column's norm).
    gradient = 0.0
    entry = 0.0
    y_size = 0.0
    for i in range(n):
        gradient = max(gradient, abs(2.0 * cost[i] * tau[i]))
    for p in range(m):
        y_size = max(y_size, abs(y[p]))
        for i in range(n):
            entry = max(entry, abs(A[p, i]))
    if entry > 0.0:
        y_size = max(y_size, gradient / entry)
    # What the arithmetic below can get wrong, bounded term by term, is added to the gap:
    # with huge multipliers (a dependent row's direction) its own round-off could
    # otherwise pass for a small, even negative, gap.
    roundoff = 0.0
    for i in range(n):
        a = 0.0
        size = 0.0
        magnitude = 0.0
        for p in range(m):
            a += A[p, i] * y[p]
            size += abs(A[p, i])
            magnitude += abs(A[p, i] * y[p])
        size *= y_size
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
            if abs(a) <= _SLOPE_ROUNDOFF * size:
                gap += abs(a * tau[i])
                continue
            return np.inf
        gap += (tau[i] - t) * (c * (tau[i] + t) + a)
        roundoff += (magnitude + abs(a)) * (abs(tau[i]) + abs(t)) \
            + c * (tau[i] * tau[i] + t * t)
    for p in range(m):
        row = b[p]
        terms = abs(b[p])
        for i in range(n):
            row -= A[p, i] * tau[i]
            terms += abs(A[p, i] * tau[i])
        gap += y[p] * row
        roundoff += abs(y[p]) * terms
    gap += 4.0 * (n + m + 2) * 2.220446049250313e-16 * roundoff
    if gap != gap:
        return np.inf
    return gap


@njit(cache=True, error_model="numpy")
def gap_allowance(A: np.ndarray, b: np.ndarray, cost: np.ndarray,
                  tau: np.ndarray) -> tuple[float, float]:
    """(``GAP_TOL * f(tau) + FLOOR * scale``, ``f(tau)``): the gap that certifies ``tau``.

    ``scale`` is the objective's natural scale: the smaller of ``max(c) * max(tau^2)``
    and ``min_j c_j (D / |A_j|)^2`` over the costed actuators with a non-zero column,
    ``D`` the larger of ``max |b|`` and the largest demand a costed actuator produces
    (``|A_i| |tau_i|``, ``|A_j|`` the column's 2-norm): the cost of producing the demand
    with the cheapest actuator. The second keeps the floor meaningful when zero-cost
    actuators carry huge, cancelling efforts (``max(tau^2)`` then says nothing about
    what the costed actuators must do).
    """
    m, n = A.shape
    objective = 0.0
    top_cost = 0.0
    top_square = 0.0
    demand = 0.0
    cheapest = np.inf  # min_j c_j / |A_j|^2 over the costed, non-zero columns
    for p in range(m):
        demand = max(demand, abs(b[p]))
    for i in range(n):
        square = tau[i] * tau[i]
        objective += cost[i] * square
        top_cost = max(top_cost, cost[i])
        top_square = max(top_square, square)
        if cost[i] > 0.0:
            norm = 0.0
            for p in range(m):
                norm += A[p, i] * A[p, i]
            demand = max(demand, np.sqrt(norm) * abs(tau[i]))
            if norm > 0.0:
                cheapest = min(cheapest, cost[i] / norm)
    scale = min(top_cost * top_square, cheapest * demand * demand)
    return GAP_TOL * objective + FLOOR * scale, objective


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
    allowance, _ = gap_allowance(A, b, cost, tau)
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
    row_norms = norms(A, axis=1)
    rows = row_norms > 0
    y = np.zeros(m)
    if not rows.any():
        return y
    bound = np.flatnonzero(~free)
    scaled = (A[rows] / row_norms[rows, None]).T                 # (n, r)
    system = np.hstack([scaled, np.eye(n)[:, bound]])            # unknowns [y_r, z_bound]
    fixed = (lower == upper)[bound]  # a dead actuator's multiplier has either sign
    pushes_down = at_upper[bound] & ~fixed   # z >= 0
    pushes_up = ~at_upper[bound] & ~fixed    # z <= 0
    low = np.concatenate([np.full(scaled.shape[1], -np.inf),
                          np.where(pushes_down, 0.0, -np.inf)])
    high = np.concatenate([np.full(scaled.shape[1], np.inf), np.where(pushes_up, 0.0, np.inf)])
    gradient = -2.0 * cost * tau
    column_norms = np.maximum(np.sqrt(np.einsum("ij,ij->j", system, system)), 1e-300)
    from scipy.optimize import lsq_linear  # on use (Allocator.warm_up loads it)

    solution = lsq_linear(system / column_norms, gradient, bounds=(low * column_norms,
                          high * column_norms), method="bvls", tol=1e-14, lsq_solver="exact",
                          max_iter=50 * system.shape[1])
    y[rows] = solution.x[:scaled.shape[1]] / column_norms[:scaled.shape[1]] / row_norms[rows]
    return y


def _unique_point_certifies(problem, tau: np.ndarray) -> bool:
    """With ``rank A = n`` the demand has one solution ``tau0 = tau - delta``, and
    ``|delta| <= |A tau - b| / sigma_min``; then ``f(tau) - f* <= 2 |c tau| |delta|``
    whatever the multipliers (which an ill-conditioned square ``A`` leaves inaccurate)."""
    singular = np.linalg.svd(problem.A, compute_uv=False)
    if singular[-1] <= singular[0] * problem.n * np.finfo(float).eps:
        return False
    delta = np.linalg.norm(problem.A @ tau - problem.b) / singular[-1]
    allowance, _ = gap_allowance(problem.A, problem.b, problem.cost, tau)
    return bool(2.0 * np.linalg.norm(problem.cost * tau) * delta <= allowance)


def certifies(problem, tau: np.ndarray, y: np.ndarray | None = None) -> bool:
    """Whether ``tau`` is proven optimal: by ``y`` when given, else (or then) by
    :func:`free_fit` and :func:`fitted_multipliers`; each as it is, then with
    :func:`without_free_slopes`.
    ``tau`` must already meet the demand and keep the bounds.
    """
    A, b, cost, lower, upper = problem.A, problem.b, problem.cost, problem.lower, problem.upper
    if problem.actuators.cost_scale == 0.0:
        return True  # every cost zero: every feasible point is optimal (f = f* = 0)
    if problem.m >= problem.n and _unique_point_certifies(problem, tau):
        return True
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


def compile_kernels() -> None:
    """Load (or, on a fresh install, compile) every compiled function of the certificate
    now, whichever path the first allocations take (:meth:`Allocator.warm_up`)."""
    A, b, one = np.ones((1, 2)), np.ones(1), np.ones(2)
    duality_gap(A, b, one, one, b, -one, one)
    gap_allowance(A, b, one, one)
    without_free_slopes(A, one, one, -one, one, b, 1e-9)
