"""``wls``: Härkegård's active-set solver of the weighted least-squares allocation.

    minimise    ||W_u tau||^2 + gamma ||W_v (A tau - b)||^2
    subject to  lower <= tau <= upper

with ``W_u = diag(sqrt(tie_break_cost))`` (the problem's cost, its zeros at ``1e-9
max(cost)``: strictly positive, so the objective is strictly convex and its minimiser
unique) and ``W_v = diag(demand_weights)`` (ones when the problem has none). The demand
is relaxed: a large ``gamma`` makes missing it expensive, so a reachable demand is met
only to about ``1 / gamma`` (relative, in the problem's units), and an unreachable one
gives the least weighted residual, traded against the cost. ``gamma`` is therefore in
the problem's units: QCAT's default (1e6) assumes demands and efforts of order one.

The method of QCAT 1.2's ``wls_alloc.m`` (Härkegård 2002, "Efficient active set
algorithms for solving constrained least squares problems in aircraft control
allocation"), written here in numpy: a primal active-set method on the working set
``W_i`` in {-1 (at lower), 0 (free), +1 (at upper)}. Each iteration solves the free
actuators' unconstrained sub-problem with the others at their bounds; if that point
keeps the bounds it is taken and the working set's multipliers are checked (all of the
right sign: optimal; else the most negative is freed); if not, the step goes as far as
the first bound it meets, which joins the working set. Feasible throughout, so the
result keeps the bounds whenever it stops.

Here the sub-problem is solved in its dual form, ``(A_f W_f^-1 A_f^T + (gamma W_v^2)^-1)
y = r``, ``tau_f = W_f^-1 A_f^T y`` (one Cholesky solve of size ``m``, positive definite
whatever the rank of ``A_f``), with the stacked least squares ``[sqrt(gamma) W_v A_f;
W_u,f]`` by LAPACK as a fallback when that system is too ill-conditioned to satisfy the
sub-problem's stationarity; the multipliers' sign test is relative to the terms that sum
to them (QCAT tests against ``-eps`` absolutely, which stalls on round-off at other
scales). Dead actuators (``lower == upper``) stay in the working set. The allocator keeps
the last working set per problem shape ``(m, n)`` and starts the next call from it (as
QCAT's ``qp_sim`` feeds ``W`` back), so a controller's next step usually takes one
iteration.

Status: SATURATED (bounds kept, demand missed by the relaxation or unreachable), or
SUBOPTIMAL when the result happens to meet the demand to the package's tolerance (1e-8
relative); never OPTIMAL (the result optimises the relaxed objective, not the problem's).
"""

from __future__ import annotations

import math
import numbers

import numpy as np
from scipy.linalg import lapack

from ..base import Allocator, AllocatorTags, Outcome
from ..problem import AllocationProblem
from .cgi import saturated_outcome

#: QCAT 1.2 ``wls_alloc.m``'s defaults: ``gamma = 1e6``, ``imax = 100``.
DEFAULT_GAMMA = 1e6
DEFAULT_MAX_ITERATIONS = 100
#: Relative tolerance of the multipliers' sign test and of the sub-problem's
#: stationarity (to the magnitudes of the terms that sum to them).
_SIGN_RTOL = 1e-10
_STATIONARY_RTOL = 1e-12


def check_gamma(gamma, name: str = "gamma") -> float:
    """``gamma`` as a float: a real number, finite and > 0 (else ValueError naming it)."""
    if isinstance(gamma, bool) or not isinstance(gamma, numbers.Real):
        raise ValueError(f"{name} must be a positive finite number, got {gamma!r}")
    value = float(gamma)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {gamma!r}")
    return value


def check_count(count, name: str) -> int:
    """``count`` as an int >= 1 (else ValueError naming it)."""
    if isinstance(count, bool) or not isinstance(count, numbers.Integral) or count < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {count!r}")
    return int(count)


def _sub_problem(A: np.ndarray, r: np.ndarray, inverse: np.ndarray, regularisation: np.ndarray,
                 w: np.ndarray, free: np.ndarray,
                 sqrt_gamma_wv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x = argmin ||W_u x||^2 + gamma ||W_v (A_f x - r)||^2`` over the free actuators
    (the others' entries 0; ``inverse`` = ``1 / w`` on the free ones, 0 elsewhere) and
    ``y = gamma W_v^2 (r - A x)``, the demand's multipliers (from the dual solve: as
    a recomputed residual times ``gamma`` it would be mostly round-off)."""
    gram = (A * inverse).dot(A.T)
    gram.flat[::gram.shape[0] + 1] += regularisation
    _, y, status = lapack.dposv(gram, r)
    if status == 0:
        x = inverse * y.dot(A)
        # Stationarity of the sub-problem: W x = A^T gamma W_v^2 (r - A x), on the free ones.
        pull = regularisation * y - (r - A.dot(x))  # 0 when y = gamma W_v^2 (r - A x)
        if np.all(np.abs(pull) <= _STATIONARY_RTOL * (np.abs(r) + np.abs(A).dot(np.abs(x))
                                                      + regularisation * np.abs(y))):
            return x, y
    # The primal form: the stacked least squares on unit-norm columns (SVD by LAPACK, no
    # squared conditioning), when one column's weight drowns the others' in the Gram matrix.
    columns = np.flatnonzero(free)
    m, k = A.shape[0], columns.size
    stacked = np.zeros((m + k, k))
    stacked[:m] = A[:, columns] * sqrt_gamma_wv[:, None]
    stacked[m + np.arange(k), np.arange(k)] = np.sqrt(w[columns])
    scale = np.sqrt(np.einsum("ij,ij->j", stacked, stacked))
    rhs = np.zeros(m + k)
    rhs[:m] = sqrt_gamma_wv * r
    x = np.zeros(A.shape[1])
    x[columns] = np.linalg.lstsq(stacked / scale, rhs, rcond=None)[0] / scale
    # The multipliers from the sub-problem's stationarity, A_f^T y = W_f x_f, when the free
    # columns determine them (rank m); else from the residual (QCAT's way).
    if k >= m:
        y, _, rank, _ = np.linalg.lstsq(A[:, columns].T, w[columns] * x[columns], rcond=None)
        if rank == m:
            return x, y
    return x, (r - A.dot(x)) / regularisation


def active_set(A: np.ndarray, b: np.ndarray, w: np.ndarray, q: np.ndarray, gamma: float,
               lower: np.ndarray, upper: np.ndarray, dead: np.ndarray, working: np.ndarray,
               start: np.ndarray, max_iterations: int) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """Härkegård's active-set iterations (module docs).

    Parameters
    ----------
    A, b : the problem's ``(m, n)``, ``(m,)``.
    w : ``(n,)`` positive, ``W_u^2``.
    q : ``(m,)`` positive, ``W_v^2``.
    gamma : positive.
    lower, upper : ``(n,)`` bounds; ``dead`` ``(n,)`` bool, ``lower == upper``.
    working : ``(n,)`` int8 in {-1, 0, 1}: the start's working set (a copy is changed;
        entries pointing at an infinite bound are freed, dead actuators set to -1).
    start : ``(n,)`` the start's free efforts (clipped to the bounds here).
    max_iterations : the cap (QCAT's ``imax``).

    Returns
    -------
    tau, working, iterations, converged
        ``tau`` within the bounds; ``converged`` False when the cap stopped it.
    """
    n = A.shape[1]
    W = working.astype(np.int8, copy=True)
    W[(W < 0) & ~np.isfinite(lower)] = 0
    W[(W > 0) & ~np.isfinite(upper)] = 0
    W[dead] = -1
    tau = np.where(W < 0, lower, np.where(W > 0, upper, np.minimum(np.maximum(start, lower),
                                                                    upper)))
    free = W == 0
    inverse_all = 1.0 / w
    regularisation = 1.0 / (gamma * q)
    sqrt_gamma_wv = np.sqrt(gamma * q)
    live = ~dead
    # Released, then put back at once without a move: its multiplier's sign is round-off;
    # not released again until the point moves (no cycling on it).
    stuck = np.zeros(n, dtype=bool)
    released = -1
    for iteration in range(1, max_iterations + 1):
        inverse = np.where(free, inverse_all, 0.0)
        held = np.where(free, 0.0, tau)
        r = b - A.dot(held)
        x, y = _sub_problem(A, r, inverse, regularisation, w, free, sqrt_gamma_wv)
        candidate = np.where(free, x, tau)
        outside = free & ((candidate < lower) | (candidate > upper))
        if not outside.any():
            if np.any(candidate != tau):
                stuck[:] = False
            tau = candidate
            # Multipliers of the working set: W_i (gamma A^T W_v^2 (b - A tau) - w tau)_i,
            # of the right sign when >= 0.
            slope = y.dot(A)
            multipliers = W * (slope - w * tau)
            scale = np.abs(y).dot(np.abs(A)) + w * np.abs(tau)
            wrong = live & (W != 0) & ~stuck & (multipliers < -_SIGN_RTOL * scale)
            if not wrong.any():
                return tau, W, iteration, True
            released = int(np.argmin(np.where(wrong, multipliers, np.inf)))
            W[released] = 0
            free[released] = True
        else:
            step = candidate - tau
            distance = np.ones(n)
            down, up = free & (step < 0), free & (step > 0)
            distance[down] = (lower[down] - tau[down]) / step[down]
            distance[up] = (upper[up] - tau[up]) / step[up]
            hit = int(np.argmin(distance))
            alpha = min(max(float(distance[hit]), 0.0), 1.0)
            if alpha > 0.0:
                stuck[:] = False
            elif hit == released:
                stuck[hit] = True
            released = -1
            tau = np.minimum(np.maximum(tau + alpha * step, lower), upper)
            side = 1 if step[hit] > 0 else -1
            tau[hit] = upper[hit] if side > 0 else lower[hit]
            W[hit] = side
            free[hit] = False
    return tau, W, max_iterations, False


class WeightedLeastSquares(Allocator):
    """``wls``: Härkegård's active-set weighted least squares (module docs).

    Parameters
    ----------
    gamma : float, default 1e6
        Weight of the demand's residual against the effort, > 0 and finite [QCAT 1.2
        ``wls_alloc``: 1e6].
    max_iterations : int, default 100
        Cap on the active-set iterations, >= 1 [QCAT 1.2 ``wls_alloc``: ``imax = 100``].
        When it stops the method, ``tau`` is the last feasible iterate and
        ``info["converged"]`` is False.

    ``info``: ``solver``, ``iterations``, ``converged``, ``working_set`` (``(n,)`` int8,
    -1 at lower, +1 at upper, 0 free), ``warm`` (whether the call started from a
    previous working set of the same shape). A ``warm_start`` ``tau`` gives the free
    actuators' start (clipped to the bounds); without one they start at the middle of
    their bounds (QCAT's start; 0 clipped to the bounds where a bound is infinite).

    Raises
    ------
    ValueError
        At construction, naming ``gamma`` or ``max_iterations`` when not valid.
    """

    name = "wls"
    tags = AllocatorTags(exact=False, respects_bounds=True)

    def __init__(self, gamma: float = DEFAULT_GAMMA,
                 max_iterations: int = DEFAULT_MAX_ITERATIONS) -> None:
        self.gamma = check_gamma(gamma)
        self.max_iterations = check_count(max_iterations, "max_iterations")
        self._working: dict[tuple[int, int], np.ndarray] = {}

    def working_set(self, m: int, n: int) -> np.ndarray | None:
        """The last working set kept for problems of shape ``(m, n)`` (a copy), or None."""
        working = self._working.get((m, n))
        return None if working is None else working.copy()

    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        shape = (problem.m, problem.n)
        previous = self._working.get(shape)
        working = np.zeros(problem.n, dtype=np.int8) if previous is None else previous
        lower, upper = problem.lower, problem.upper
        if warm_start is None:
            both = np.isfinite(lower) & np.isfinite(upper)
            start = np.where(both, 0.5 * (np.where(both, lower, 0.0) + np.where(both, upper, 0.0)),
                             0.0)
        else:
            start = warm_start
        weights = problem.demand_weights
        q = np.ones(problem.m) if weights is None else weights * weights
        tau, W, iterations, converged = active_set(
            problem.A, problem.b, problem.actuators.tie_break_cost, q, self.gamma, lower, upper,
            problem.fixed, working, start, self.max_iterations)
        self._working[shape] = W
        return saturated_outcome(problem, tau, {
            "solver": self.name, "iterations": iterations, "converged": converged,
            "working_set": W.copy(), "warm": previous is not None})
