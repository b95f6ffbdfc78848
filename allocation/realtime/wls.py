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
allocation"), written here anew: a primal active-set method on the working set
``W_i`` in {-1 (at lower), 0 (free), +1 (at upper)}. Each iteration solves the free
actuators' unconstrained sub-problem with the others at their bounds; if that point
keeps the bounds it is taken and the working set's multipliers are checked (all of the
right sign: optimal; else the most negative is freed); if not, the step goes as far as
the first bound it meets, which joins the working set. Feasible throughout, so the
result keeps the bounds whenever it stops.

Here the sub-problem is solved in its dual form, ``(A_f W_f^-1 A_f^T + (gamma W_v^2)^-1)
y = r``, ``tau_f = W_f^-1 A_f^T y`` (one Cholesky solve of size ``m``, positive definite
whatever the rank of ``A_f``; ``y`` is also the demand's multiplier, which a residual
recomputed and multiplied by ``gamma`` would bury in round-off), with the stacked least
squares ``[sqrt(gamma) W_v A_f; W_u,f]`` on unit-norm columns as a fallback when that
system is too ill-conditioned (when what its solution misses of the sub-problem's
stationarity could move the objective by 1e-12 relative). The multipliers' sign test is
relative to the terms that sum to them (QCAT tests against ``-eps`` absolutely, which
stalls on round-off at other scales), a bound released and re-entered at once without a
move is not released again until the point moves (its multiplier's sign was round-off),
and two feasible iterates in a row that do not lower the objective by 1e-12 (relative)
end the iterations (in exact arithmetic each release lowers it: round-off is going in
circles). Dead actuators (``lower == upper``) stay in the working set.
The allocator keeps the last working set per problem shape ``(m, n)`` and starts the
next call from it (as QCAT's ``qp_sim`` feeds ``W`` back), so a controller's next step
usually takes one iteration. The iterations run in a compiled kernel (numba,
:func:`wls_kernel`); a sub-problem it cannot solve accurately in the dual form hands the
state to the numpy implementation (:func:`active_set`, the same method with the stacked
fallback).

Status: SATURATED (bounds kept, demand missed by the relaxation or unreachable), or
SUBOPTIMAL when the result happens to meet the demand to the package's tolerance (1e-8
relative); never OPTIMAL (the result optimises the relaxed objective, not the problem's).
"""

from __future__ import annotations

import math
import numbers

import numpy as np
from numba import njit
from scipy.linalg import lapack

from .. import dense
from ..base import Allocator, AllocatorTags, Outcome
from ..dense import cholesky_in_place, cholesky_solve, clipped_start
from ..problem import AllocationProblem
from .cgi import bounded_outcome

# The kernels here call allocation.dense's: recompiled when it changes (dense's docs).
_SOURCES = dense.fingerprint(dense)


@njit(cache=True)
def _built_with() -> int:
    return _SOURCES


freshness = dense.Freshness(__name__, _built_with, _SOURCES)

#: QCAT 1.2 ``wls_alloc.m``'s defaults: ``gamma = 1e6``, ``imax = 100``.
DEFAULT_GAMMA = 1e6
DEFAULT_MAX_ITERATIONS = 100
#: Relative tolerance of the multipliers' sign test (to the magnitudes of the terms that
#: sum to them) and the largest relative change of the sub-problem's objective that the
#: round-off of its dual solution may cause (else the stacked least squares solves it).
_SIGN_RTOL = 1e-10
_STATIONARY_RTOL = 1e-9
#: The least relative decrease of the objective between feasible iterates that counts as
#: progress (see :func:`active_set`).
_PROGRESS_RTOL = 1e-12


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
        # Stationarity of the sub-problem: W x = A^T gamma W_v^2 (r - A x) on the free
        # ones, i.e. y = gamma W_v^2 (r - A x). What the computed residual misses, "pull",
        # must move the sub-problem's objective by less than _STATIONARY_RTOL.
        pull = regularisation * y - (r - A.dot(x))
        if (2.0 * np.abs(y) + np.abs(pull) / regularisation).dot(np.abs(pull)) <= \
                _STATIONARY_RTOL * (w.dot(x * x) + regularisation.dot(y * y)):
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
    # The multipliers from the sub-problem's stationarity, A_f^T y = W_f x_f: they fix y
    # on the range of A_f (all of it at rank m). Off that range y = gamma W_v^2 (r - A x)
    # from the residual (QCAT's way), whose part there is N^T r for W_v = I (A x lies in
    # the range): no cancellation. On the range the residual is mostly round-off (it is
    # about 1 / gamma of r), and multipliers from it send the iterations round in
    # circles releasing bounds whose multipliers only look wrong.
    if k == 0:
        return x, (r - A.dot(x)) / regularisation
    free_columns = A[:, columns]
    y, _, rank, _ = np.linalg.lstsq(free_columns.T, w[columns] * x[columns], rcond=None)
    if rank == m:
        return x, y
    basis = np.linalg.svd(free_columns, full_matrices=True)[0][:, rank:]
    return x, y + basis.dot(basis.T.dot((r - A.dot(x)) / regularisation))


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
    best, stalls = np.inf, 0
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
            # After a release the next feasible point is cheaper in exact arithmetic: two
            # in a row that are not (by _PROGRESS_RTOL) are round-off going in circles.
            objective = w.dot(tau * tau) + regularisation.dot(y * y)
            if objective < best * (1.0 - _PROGRESS_RTOL):
                best, stalls = objective, 0
            else:
                stalls += 1
            if not wrong.any() or stalls >= 2:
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


#: :func:`wls_kernel`'s exit codes.
CONVERGED, CAPPED, ILL_CONDITIONED = 0, 1, 2


@njit(cache=True, error_model="numpy")
def wls_kernel(A: np.ndarray, b: np.ndarray, w: np.ndarray, q: np.ndarray, gamma: float,
               lower: np.ndarray, upper: np.ndarray, working: np.ndarray, start: np.ndarray,
               max_iterations: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    """:func:`active_set` compiled, with the dual sub-problem only.

    ``working`` as there (not changed: the kernel works on a copy); ``start`` the free
    efforts' start, or empty for the middle of the bounds (0 clipped to them where a
    bound is infinite). Returns ``(tau, W, iterations, code)``: ``code`` is
    :data:`CONVERGED`, :data:`CAPPED` (``max_iterations`` ran) or
    :data:`ILL_CONDITIONED` (the dual sub-problem of the last iteration failed its
    stationarity test or its Cholesky factorisation: ``tau``, ``W`` are the state
    before it, for :func:`active_set` to continue from).
    """
    m, n = A.shape
    W = working.copy()
    tau = np.empty(n)
    for i in range(n):
        if W[i] < 0 and not np.isfinite(lower[i]):
            W[i] = 0
        elif W[i] > 0 and not np.isfinite(upper[i]):
            W[i] = 0
        if lower[i] == upper[i]:
            W[i] = -1
        if W[i] < 0:
            tau[i] = lower[i]
        elif W[i] > 0:
            tau[i] = upper[i]
        else:
            tau[i] = clipped_start(start, lower, upper, i)
    regularisation = np.empty(m)
    for k in range(m):
        regularisation[k] = 1.0 / (gamma * q[k])
    G = np.empty((m, m))
    r = np.empty(m)
    y = np.empty(m)
    x = np.zeros(n)
    stuck = np.zeros(n, dtype=np.bool_)
    released = -1
    best = np.inf
    stalls = 0
    for iteration in range(1, max_iterations + 1):
        for k in range(m):
            s = b[k]
            for i in range(n):
                if W[i] != 0:
                    s -= A[k, i] * tau[i]
            r[k] = s
        for k in range(m):
            for j in range(k + 1):
                s = 0.0
                for i in range(n):
                    if W[i] == 0:
                        s += A[k, i] * A[j, i] / w[i]
                G[k, j] = s
            G[k, k] += regularisation[k]
        if not cholesky_in_place(G, m, 0.0):
            return tau, W, iteration, ILL_CONDITIONED
        cholesky_solve(G, r, y, m)
        for i in range(n):
            if W[i] == 0:
                s = 0.0
                for k in range(m):
                    s += A[k, i] * y[k]
                x[i] = s / w[i]
            else:
                x[i] = 0.0
        error = 0.0  # as in _sub_problem
        size = 0.0
        for k in range(m):
            produced = 0.0
            for i in range(n):
                produced += A[k, i] * x[i]
            pull = abs(regularisation[k] * y[k] - (r[k] - produced))
            error += (2.0 * abs(y[k]) + pull / regularisation[k]) * pull
            size += regularisation[k] * y[k] * y[k]
        for i in range(n):
            size += w[i] * x[i] * x[i]
        if not error <= _STATIONARY_RTOL * size:
            return tau, W, iteration, ILL_CONDITIONED
        outside = False
        for i in range(n):
            if W[i] == 0 and (x[i] < lower[i] or x[i] > upper[i]):
                outside = True
                break
        if not outside:
            moved = False
            for i in range(n):
                if W[i] == 0:
                    if x[i] != tau[i]:
                        moved = True
                    tau[i] = x[i]
            if moved:
                stuck[:] = False
            objective = 0.0  # as in active_set: no progress twice is round-off
            for i in range(n):
                objective += w[i] * tau[i] * tau[i]
            for k in range(m):
                objective += regularisation[k] * y[k] * y[k]
            if objective < best * (1.0 - _PROGRESS_RTOL):
                best = objective
                stalls = 0
            else:
                stalls += 1
            if stalls >= 2:
                return tau, W, iteration, CONVERGED
            release = -1
            most = 0.0
            for i in range(n):
                if W[i] == 0 or lower[i] == upper[i] or stuck[i]:
                    continue
                slope = 0.0
                scale = w[i] * abs(tau[i])
                for k in range(m):
                    slope += y[k] * A[k, i]
                    scale += abs(y[k] * A[k, i])
                multiplier = W[i] * (slope - w[i] * tau[i])
                if multiplier < -_SIGN_RTOL * scale and (release < 0 or multiplier < most):
                    release = i
                    most = multiplier
            if release < 0:
                return tau, W, iteration, CONVERGED
            W[release] = 0
            released = release
        else:
            alpha = 1.0
            hit = -1
            for i in range(n):
                if W[i] != 0:
                    continue
                step = x[i] - tau[i]
                if step < 0.0:
                    distance = (lower[i] - tau[i]) / step
                elif step > 0.0:
                    distance = (upper[i] - tau[i]) / step
                else:
                    continue
                if distance < alpha:
                    alpha = distance
                    hit = i
            alpha = max(alpha, 0.0)
            if alpha > 0.0:
                stuck[:] = False
            elif hit == released:
                stuck[hit] = True
            released = -1
            side = 1 if x[hit] > tau[hit] else -1
            for i in range(n):
                if W[i] == 0:
                    tau[i] = min(max(tau[i] + alpha * (x[i] - tau[i]), lower[i]), upper[i])
            tau[hit] = upper[hit] if side > 0 else lower[hit]
            W[hit] = side
    return tau, W, max_iterations, CAPPED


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
        # Writable float64 copies: one kernel signature whatever the caller passed.
        start = _NO_START if warm_start is None else np.array(warm_start, dtype=float)
        weights = problem.demand_weights
        q = _ones(problem.m) if weights is None else weights * weights
        A, b, w = problem.A, problem.b, problem.actuators.tie_break_cost
        lower, upper = problem.lower, problem.upper
        if not freshness.done:
            freshness.ensure()
        tau, W, iterations, code = wls_kernel(A, b, w, q, self.gamma, lower, upper, working,
                                              start, self.max_iterations)
        converged = code == CONVERGED
        if code == ILL_CONDITIONED:
            done = iterations - 1
            tau, W, more, converged = active_set(A, b, w, q, self.gamma, lower, upper,
                                                 problem.fixed, W, tau,
                                                 self.max_iterations - done)
            iterations = done + more
        self._working[shape] = W
        return bounded_outcome(problem, tau, {
            "solver": self.name, "iterations": iterations, "converged": converged,
            "working_set": W.copy(), "warm": previous is not None,
            "compiled": code != ILL_CONDITIONED})


_NO_START = np.empty(0)
_ONES: dict[int, np.ndarray] = {}


def _ones(m: int) -> np.ndarray:
    ones = _ONES.get(m)
    if ones is None:
        ones = _ONES[m] = np.ones(m)
    return ones

