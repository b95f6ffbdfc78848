"""``boxqp``: a compiled active-set solver of the allocation QP class, and its two stages.

The problem class: a diagonal, strictly positive cost (the tie-break cost ``h = c'``),
box bounds and a few equality rows::

    minimise    sum_i h_i tau_i^2
    subject to  A tau = b,  lower <= tau <= upper

Dual Newton (:func:`dual_newton`)
    The dual function ``g(y) = -b^T y + sum_i min_{l_i <= t <= u_i} (h_i t^2 + s_i t)``,
    ``s = A^T y``, is concave, once differentiable and piecewise quadratic in the ``m``
    multipliers alone: its gradient is ``A t(y) - b`` with ``t_i(y) = clip(-s_i / (2 h_i),
    l_i, u_i)`` and its (generalized) Hessian ``-A_F D_F A_F^T`` over the free set ``F``
    (the actuators ``t(y)`` leaves strictly inside their box), ``D = diag(1 / (2 h))``.
    Every iteration solves the face ``F`` (the others held where ``t(y)`` clips them):
    the least-norm problem ``min sum h tau_F^2, A_F tau_F = b - A_B tau_B`` by Householder
    QR of ``(A_F D_F^(1/2))^T`` with unit-norm rows, ``tau_F = D_F^(1/2) Q v`` (no
    cancellation, however far the tie-break spreads ``h``: computing ``t(y)`` from ``y``
    loses ``eps |y| / h_i`` to round-off), with column pivoting when a row depends on the
    others. If that point keeps its bounds and the held actuators' multipliers have the
    right signs, it is the optimum (an active-set method's stopping test), returned with
    its multipliers. Otherwise a Newton step towards the face's multipliers, with the
    exact line search along the piecewise-linear directional derivative (breakpoints
    where an actuator reaches or leaves a bound), so ``g`` rises every step; on a face
    whose free columns do not span the rows, a step along the part of the gradient
    outside their range (the dual rises linearly there), and the multipliers outside it
    are ``y``'s. An unbounded dual (a line search with no maximiser) is a ray ``p``
    with ``p^T b > max_box p^T A tau``: the demand is unreachable. Column norms spread
    over more than three decades are scaled to 1 first (:func:`solve_scaled`).

Least residual (:func:`bounded_least_squares`)
    Stage one of an unreachable demand: ``argmin ||W (A tau - b)||_2`` over the box
    (``W = diag(demand_weights)``), by the active-set method of Stark and Parker (BVLS)
    on unit-norm columns, least squares by Householder QR with column pivoting (rank
    revealing: dependent and duplicate columns), dead actuators and zero columns held.

Stage two (:func:`least_residual_two_stage`)
    With ``rho = b - A tau_1`` and ``w = W^2 rho``, ``w^T A tau <= sigma =
    sum_i max(l_i a_i, u_i a_i)`` (``a = A^T w``) for every ``tau`` in the box, so
    ``||W (A tau - b)||_2 >= (w^T b - sigma) / ||W rho||_2``: a lower bound that equals
    the residual at the least-squares point (a duality gap of stage one, checked; it also
    proves the demand unreachable). Every ``tau`` that reaches ``A tau_1`` keeps the
    actuators with ``a_i != 0`` on the bound ``tau_1`` holds; the rest solve a reduced
    problem of the same class (rows reduced to an orthonormal basis of the range of
    their columns) by :func:`dual_newton`, and its multipliers plus ``lambda w`` (the
    pinned actuators' multipliers signed by the choice of ``lambda``) certify the result
    for the stage-two demand ``A tau_1`` with the true cost
    (:mod:`allocation.qp.certificate`).

:func:`solve_certified` and :func:`least_residual_two_stage` are what ``qp`` calls
(:mod:`allocation.qp.native`), each with the certificate in the same compiled call.
Everything here is compiled (numba, ``cache=True``) and loaded by
:func:`compile_kernels`, which ``qp``'s :meth:`~allocation.qp.native.FastQP.warm_up`
calls. Tolerances are arguments, never globals (numba's cache would keep a changed one).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from numba import njit

from . import certificate, kkt
from .kkt import certify_into

_EPS = 2.220446049250313e-16
#: A result is accepted when its residual is within this share of the demand tolerance
#: (tolerances are arguments, never globals: numba's cache would keep a changed one).
_ACCEPT_SHARE = 0.1
#: Rank threshold of the pivoted QR on unit-norm columns.
_RANK_TOL = 1e-11

# Outcome codes of least_residual_two_stage.
SOLVED = 1        # unreachable, both stages solved, stage two certified
REACHABLE = 2     # the bounded least squares meets the demand: not unreachable
UNPROVEN = 0      # something did not check out: leave it to the general path


# Rows of the float work array of dual_newton (one heap allocation: numba allocates every
# array, and every view costs reference counting, on the hot path).
_S, _V, _ROOT, _DIAG_D, _XF, _Z, _EVA, _EVS, _H = 0, 1, 2, 3, 4, 5, 6, 7, 8  # n (2 n: _EV*)
_HH, _LO, _UP, _T = 9, 10, 11, 12  # n: copies of h, lower, upper and t(y) (fewer arguments)
_NORM = 13  # n: column norms (solve_scaled)
_GRAD, _RHS, _Q, _P, _U, _YF, _BETA, _RDIAG, _RNORM, _VT, _WT, _Y, _BV = range(14, 27)  # m
_BT = 27  # then m rows of B (n columns), m rows of the range basis U (m columns), 2 more
# Rows of the integer work array.
_EVC, _ORDER, _FREE, _PERM, _LIVE, _IDX = 0, 1, 2, 3, 4, 5


@njit(cache=True, error_model="numpy")
def _work(m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The float and integer work arrays of :func:`dual_newton` for ``A`` ``(m, n)``."""
    width = max(2 * n, m, 1)
    return np.empty((_BT + 2 * m + 2, width)), np.empty((6, width), dtype=np.int64)


@njit(cache=True, error_model="numpy")
def _line_search(W, K, n, psi0, pb):
    """The exact line search of :func:`dual_newton` along ``p`` (``v = A^T p`` in row
    ``_V``, ``s = A^T y`` in row ``_S``): the least ``alpha >= 0`` where ``psi(alpha) =
    p^T grad g(y + alpha p)`` (non-increasing, piecewise linear, ``psi(0) = psi0 > 0``)
    reaches 0.

    Returns (alpha, psi left at alpha, size of psi's terms, unbounded): ``unbounded``
    when no actuator is free beyond the last breakpoint (then ``alpha`` is that
    breakpoint and psi, evaluated afresh from ``pb = p^T b``, is constant beyond it:
    positive on a ray, zero up to round-off on a plateau of maximisers). ``h``, the
    bounds: rows ``_HH``, ``_LO``, ``_UP``."""
    events = 0
    active = 0
    slope = 0.0
    for i in range(n):
        vi = W[_V, i]
        if vi == 0.0 or W[_LO, i] == W[_UP, i]:
            continue  # constant along the line (dead actuators never move)
        two_h = 2.0 * W[_HH, i]
        weight = vi * vi / two_h
        si = W[_S, i]
        at_lower = (-two_h * W[_LO, i] - si) / vi  # alpha where the unclipped t hits a bound
        at_upper = (-two_h * W[_UP, i] - si) / vi
        if vi > 0.0:  # the unclipped t decreases: from above upper to below lower
            enter, leave = at_upper, at_lower
        else:
            enter, leave = at_lower, at_upper
        if enter <= 0.0 and leave > 0.0:
            active += 1
            slope -= weight
        if enter > 0.0 and enter < np.inf:
            W[_EVA, events] = enter
            W[_EVS, events] = -weight
            K[_EVC, events] = 1
            events += 1
        if leave > 0.0 and leave < np.inf:
            W[_EVA, events] = leave
            W[_EVS, events] = weight
            K[_EVC, events] = -1
            events += 1
    for k in range(events):  # insertion sort of at most 2 n breakpoints
        K[_ORDER, k] = k
        j = k
        while j > 0 and W[_EVA, K[_ORDER, j - 1]] > W[_EVA, K[_ORDER, j]]:
            K[_ORDER, j - 1], K[_ORDER, j] = K[_ORDER, j], K[_ORDER, j - 1]
            j -= 1
    alpha = 0.0
    psi = psi0
    for k in range(events):
        e = K[_ORDER, k]
        following = psi + slope * (W[_EVA, e] - alpha)
        if following <= 0.0:
            return alpha + psi / (-slope), 0.0, 0.0, False
        psi = following
        alpha = W[_EVA, e]
        slope += W[_EVS, e]
        active += K[_EVC, e]
        if active == 0:
            slope = 0.0  # exactly: no actuator left free along the ray
    if active > 0 and slope < 0.0:
        return alpha + psi / (-slope), 0.0, 0.0, False
    # No actuator becomes free again: psi keeps its last value for ever, evaluated
    # afresh (the walk's sum cancels): p^T (A t(inf) - b) = sum_i v_i t_i(inf) - p^T b.
    # Its terms' size tells a ray (the demand unreachable) from round-off on a plateau.
    left = -pb
    size = abs(pb)
    for i in range(n):
        vi = W[_V, i]
        if vi == 0.0:
            continue
        if W[_LO, i] == W[_UP, i] or vi > 0.0:
            end = W[_LO, i]
        else:
            end = W[_UP, i]
        left += vi * end
        size += abs(vi * end)
    return alpha, left, size, True


@njit(cache=True, error_model="numpy")
def _face_solve(A, W, K) -> int:
    """The optimum of the face of free actuators ``K[_FREE]`` (the others held at
    ``tau``): ``min sum h tau_F^2`` subject to ``A_F tau_F = b - A_B tau_B``, by
    Householder QR of ``B^T``, ``B = A_F D_F^(1/2)`` (row ``_ROOT``: ``sqrt(D) =
    1 / sqrt(2 h)``) with unit-norm rows; with column pivoting (rows with no free
    actuator, or dependent on the others, dropped) when the plain factorisation meets a
    pivot below ``1e-6``. Row ``_XF`` receives ``tau_i`` for the free ``i`` (``root_i
    (Q v)_i``: no cancellation, whatever the spread of ``h``), row ``_YF`` the
    multipliers (0 on dropped rows). Returns the rank."""
    m, n = A.shape
    k = 0
    for i in range(n):
        if K[_FREE, i]:
            K[_IDX, k] = i
            k += 1
    # B (m, k) in rows _BT..: row r is row r of A over the free actuators, times root.
    for r in range(m):
        acc = W[_BV, r]
        for i in range(n):
            if not K[_FREE, i]:
                acc -= A[r, i] * W[_T, i]
        total = 0.0
        for c in range(k):
            i = K[_IDX, c]
            value = A[r, i] * W[_ROOT, i]
            W[_BT + r, c] = value
            total += value * value
        K[_PERM, r] = r
        if total > 0.0:
            norm = np.sqrt(total)
            W[_RNORM, r] = norm
            inverse = 1.0 / norm
            for c in range(k):
                W[_BT + r, c] *= inverse
            W[_U, r] = acc * inverse
        else:
            W[_RNORM, r] = 0.0
            W[_U, r] = acc
    rank = _householder(W, K, m, k, False)
    if rank < 0:  # a small pivot: again from the start, pivoting
        for r in range(m):
            norm = W[_RNORM, r]
            if norm > 0.0:
                inverse = 1.0 / norm
                for c in range(k):
                    i = K[_IDX, c]
                    W[_BT + r, c] = A[r, i] * W[_ROOT, i] * inverse
            K[_PERM, r] = r
        rank = _householder(W, K, m, k, True)
    # R^T v = u (permuted), R[q, j] = B^T[q, perm[j]] above the diagonal.
    for j in range(rank):
        col = K[_PERM, j]
        acc = W[_U, col]
        for q in range(j):
            acc -= W[_BT + col, q] * W[_VT, q]
        W[_VT, j] = acc / W[_RDIAG, j]
    # Multipliers: y_perm = -R^-1 v (dropped rows 0), unscaled by the row norms.
    for j in range(rank - 1, -1, -1):
        acc = W[_VT, j]
        for q in range(j + 1, rank):
            acc -= W[_BT + K[_PERM, q], j] * W[_WT, q]
        W[_WT, j] = acc / W[_RDIAG, j]
    for r in range(m):
        W[_YF, r] = 0.0
    for j in range(rank):
        col = K[_PERM, j]
        W[_YF, col] = -W[_WT, j] / W[_RNORM, col]
    # tau_F = root * Q [v; 0], Q = H_0 ... H_(rank-1).
    for c in range(k):
        W[_Z, c] = W[_VT, c] if c < rank else 0.0
    for j in range(rank - 1, -1, -1):
        col = K[_PERM, j]
        dot = 0.0
        for c in range(j, k):
            dot += W[_BT + col, c] * W[_Z, c]
        factor = W[_BETA, j] * dot
        for c in range(j, k):
            W[_Z, c] -= factor * W[_BT + col, c]
    for c in range(k):
        i = K[_IDX, c]
        W[_XF, i] = W[_Z, c] * W[_ROOT, i]
    return rank


@njit(cache=True, error_model="numpy")
def _householder(W, K, m, k, pivoting) -> int:
    """Householder QR of ``B^T`` (rows ``_BT..`` of ``W`` hold ``B``, ``m`` by ``k``) in
    place, its row order in ``K[_PERM]``; without ``pivoting``, -1 as soon as a pivot
    falls below ``1e-6`` (the rows have unit norm), else the numerical rank."""
    rank = 0
    for j in range(min(k, m)):
        if pivoting:
            best = -1
            best_norm = 0.0
            for r in range(j, m):
                col = K[_PERM, r]
                if W[_RNORM, col] == 0.0:
                    continue
                acc = 0.0
                for c in range(j, k):
                    acc += W[_BT + col, c] * W[_BT + col, c]
                if acc > best_norm:
                    best, best_norm = r, acc
            if best < 0 or best_norm <= 1e-24:
                break
            K[_PERM, j], K[_PERM, best] = K[_PERM, best], K[_PERM, j]
        else:
            best_norm = 0.0
            if W[_RNORM, j] != 0.0:
                for c in range(j, k):
                    best_norm += W[_BT + j, c] * W[_BT + j, c]
            if best_norm <= 1e-12:
                return -1
        col = K[_PERM, j]
        norm = np.sqrt(best_norm)
        alpha = -norm if W[_BT + col, j] >= 0.0 else norm
        W[_BT + col, j] -= alpha
        vv = 0.0
        for c in range(j, k):
            vv += W[_BT + col, c] * W[_BT + col, c]
        beta = 2.0 / vv
        W[_BETA, j] = beta
        for r in range(j + 1, m):
            other = K[_PERM, r]
            dot = 0.0
            for c in range(j, k):
                dot += W[_BT + col, c] * W[_BT + other, c]
            factor = beta * dot
            for c in range(j, k):
                W[_BT + other, c] -= factor * W[_BT + col, c]
        W[_RDIAG, j] = alpha  # R[j, j]; column j below the diagonal holds the vector
        rank += 1
    if not pivoting and rank < m:
        return -1  # fewer free actuators than rows: the pivoted factorisation decides
    return rank


@njit(cache=True, error_model="numpy")
def _range_basis(A, W, K) -> int:
    """Rows ``_BT + m + r``, columns ``:rank`` of ``W`` := an orthonormal basis ``U`` of
    the range of the free columns of ``A`` (Gram-Schmidt, twice; columns within
    ``1e-10`` of the span of the others dropped; row ``_Q`` is work). Returns the rank."""
    m, n = A.shape
    basis = 0
    for i in range(n):
        if not K[_FREE, i] or basis == m:
            continue
        top = 0.0
        for r in range(m):
            top = max(top, abs(A[r, i]))
        if top == 0.0:
            continue
        size = 0.0
        for r in range(m):
            W[_Q, r] = A[r, i] / top
            size += W[_Q, r] * W[_Q, r]
        _project_out(W, n, m, basis, _Q)
        left = 0.0
        for r in range(m):
            left += W[_Q, r] * W[_Q, r]
        if left > 1e-20 * size:
            left = np.sqrt(left)
            for r in range(m):
                W[_BT + m + r, basis] = W[_Q, r] / left
            basis += 1
    return basis


@njit(cache=True, error_model="numpy")
def _project_out(W, n, m, basis, row) -> None:
    """Row ``row`` of ``W`` (length ``m``) minus its part in the range of the basis of
    :func:`_range_basis`, twice."""
    for _ in range(2):
        for j in range(basis):
            dot = 0.0
            for r in range(m):
                dot += W[_BT + m + r, j] * W[row, r]
            for r in range(m):
                W[row, r] -= dot * W[_BT + m + r, j]


@njit(cache=True, error_model="numpy")
def dual_newton(A: np.ndarray, b: np.ndarray, h: np.ndarray, lower: np.ndarray,
                upper: np.ndarray, y: np.ndarray, tau: np.ndarray, max_iter: int,
                residual_tol: float) -> tuple[int, int]:
    """Maximise the dual of ``min sum h tau^2, A tau = b, lower <= tau <= upper``
    (module docs) from the multipliers ``y`` (updated in place); ``tau`` receives the
    point, always inside the bounds.

    Every iteration solves the current face (:func:`_face_solve`); when that point keeps
    its bounds and the held actuators' multipliers have the right signs it is the
    optimum, returned with its multipliers (on a face whose free columns do not span the
    rows, the multipliers outside their range are ``y``'s). Otherwise a step towards the
    face's multipliers (or, when the demand has a part outside that range, along it),
    with the exact line search.

    Returns (flag, iterations): flag 1 when ``max |A tau - b|`` is within a tenth of
    the demand tolerance (``residual_tol / 10`` of ``max(max |b|, max_p sum_i |A_pi
    tau_i|)``), -1
    when the dual is unbounded (the demand is unreachable), 0 otherwise (iteration
    limit, a singular step: not solved)."""
    m, n = A.shape
    W, K = _work(m, n)
    return _dual_newton(A, b, h, lower, upper, y, tau, max_iter, _ACCEPT_SHARE * residual_tol,
                        W, K)


@njit(cache=True, error_model="numpy")
def _dual_newton(A, b, h, lower, upper, y, tau, max_iter, accept, W, K) -> tuple[int, int]:
    """:func:`dual_newton` on the work arrays of :func:`_work` (at least that size);
    ``accept``: the relative residual accepted."""
    m, n = A.shape
    demand = 0.0
    for r in range(m):
        demand = max(demand, abs(b[r]))
    for r in range(m):
        W[_BV, r] = b[r]
    for i in range(n):
        W[_HH, i] = h[i]
        W[_LO, i] = lower[i]
        W[_UP, i] = upper[i]
        W[_DIAG_D, i] = 0.5 / h[i]
        W[_ROOT, i] = np.sqrt(W[_DIAG_D, i])
        live = lower[i] != upper[i]
        if live:
            live = False
            for r in range(m):
                if A[r, i] != 0.0:
                    live = True
                    break
        K[_LIVE, i] = live  # dead actuators and zero columns: never free (t is constant)
    iterations = 0
    previous = np.inf
    while True:
        for i in range(n):
            acc = 0.0
            for r in range(m):
                acc += A[r, i] * y[r]
            W[_S, i] = acc
            raw = -acc * W[_DIAG_D, i]
            K[_FREE, i] = K[_LIVE, i] and lower[i] < raw and raw < upper[i]
            value = min(max(raw, lower[i]), upper[i])
            tau[i] = value
            W[_T, i] = value
        residual = 0.0
        size = demand
        for r in range(m):
            acc = -b[r]
            terms = 0.0
            for i in range(n):
                term = A[r, i] * tau[i]
                acc += term
                terms += abs(term)
            W[_GRAD, r] = acc
            residual = max(residual, abs(acc))
            size = max(size, terms)
        if not residual <= 1e300:
            return 0, iterations  # NaN or overflow: no answer here
        if residual <= 4.0 * _EPS * size:
            return 1, iterations  # round-off: nothing left to gain (also b = 0, tau = 0)
        accepted = residual <= accept * size
        # The face's own optimum, and whether it is the problem's.
        rank = _face_solve(A, W, K)
        basis = 0
        if rank < m:
            # The face's free columns do not span the rows: its multipliers are unique
            # only in the range of those columns (U, orthonormal); outside it they are
            # taken from y, whose held actuators have the right signs by construction.
            basis = _range_basis(A, W, K)
            for r in range(m):
                W[_RHS, r] = y[r] - W[_YF, r]
            _project_out(W, n, m, basis, _RHS)
            for r in range(m):
                W[_YF, r] += W[_RHS, r]
        xmax = 0.0
        for i in range(n):
            if K[_FREE, i]:
                xmax = max(xmax, abs(W[_XF, i]))
        inside = True   # the face's point keeps its bounds
        optimal = True  # and the face's multipliers have the held actuators' signs
        for i in range(n):
            if K[_FREE, i]:
                x = W[_XF, i]
                width = 1e-10 * abs(x) + 1e-13 * xmax
                if x < lower[i] - width or x > upper[i] + width:
                    inside = False
                    break
            elif optimal and lower[i] != upper[i]:
                # z_i = -(2 h_i tau_i + a_i^T y): >= 0 at an upper bound, <= 0 at a lower.
                slope = 2.0 * h[i] * tau[i]
                magnitude = abs(slope)
                for r in range(m):
                    term = A[r, i] * W[_YF, r]
                    slope += term
                    magnitude += abs(term)
                if (tau[i] == upper[i] and slope > 1e-9 * magnitude) or \
                        (tau[i] == lower[i] and slope < -1e-9 * magnitude):
                    optimal = False
        if inside and optimal:
            face_residual = 0.0
            face_size = demand
            for r in range(m):
                acc = -b[r]
                terms = 0.0
                for i in range(n):
                    value = W[_XF, i] if K[_FREE, i] else tau[i]
                    value = min(max(value, lower[i]), upper[i])
                    term = A[r, i] * value
                    acc += term
                    terms += abs(term)
                face_residual = max(face_residual, abs(acc))
                face_size = max(face_size, terms)
            if face_residual <= accept * face_size:
                for i in range(n):
                    if K[_FREE, i]:
                        tau[i] = min(max(W[_XF, i], lower[i]), upper[i])
                for r in range(m):
                    y[r] = W[_YF, r]
                return 1, iterations
        if iterations >= max_iter or (accepted and residual > 0.25 * previous):
            return (1 if accepted else 0), iterations
        previous = residual
        for r in range(m):
            W[_P, r] = W[_YF, r] - y[r]
        if rank < m:
            # If the demand has a part outside the free columns' range, the dual rises
            # linearly along it (no curvature) until a held actuator is freed: go that
            # way (steepest ascent in that subspace).
            for r in range(m):
                W[_RHS, r] = W[_GRAD, r]
            _project_out(W, n, m, basis, _RHS)
            outside = 0.0
            for r in range(m):
                outside = max(outside, abs(W[_RHS, r]))
            if outside > 1e-3 * accept * size:
                for r in range(m):
                    W[_P, r] = W[_RHS, r]
        psi0 = 0.0
        pb = 0.0
        for r in range(m):
            psi0 += W[_P, r] * W[_GRAD, r]
            pb += W[_P, r] * b[r]
        if not psi0 > 0.0:
            return (1 if accepted else 0), iterations
        for i in range(n):
            acc = 0.0
            magnitude = 0.0
            for r in range(m):
                term = A[r, i] * W[_P, r]
                acc += term
                magnitude += abs(term)
            # A slope change below round-off is none (a free actuator along a direction
            # orthogonal to its column must not bend the line search).
            W[_V, i] = acc if abs(acc) > 1e-13 * magnitude else 0.0
        alpha, left, terms, unbounded = _line_search(W, K, n, psi0, pb)
        if unbounded and left > 1e-10 * terms:
            # The ray's point: every actuator v moves on at the bound it goes to (the
            # bounded least squares starts there).
            for i in range(n):
                if W[_V, i] > 0.0:
                    tau[i] = lower[i]
                elif W[_V, i] < 0.0:
                    tau[i] = upper[i]
            return -1, iterations
        if not alpha > 0.0 or not alpha < np.inf:
            return (1 if accepted else 0), iterations
        for r in range(m):
            y[r] += alpha * W[_P, r]
        iterations += 1


@njit(cache=True, error_model="numpy")
def solve_scaled(A: np.ndarray, b: np.ndarray, h: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray, y: np.ndarray, tau: np.ndarray, max_iter: int,
                 accept: float, W: np.ndarray, K: np.ndarray) -> tuple[int, int]:
    """:func:`dual_newton` in unit-norm columns when the column norms spread over more
    than three decades (an exact change of variables, ``x_i = |a_i| tau_i``: the multipliers
    are the same; columns over many decades otherwise leave ``t(y)`` at the mercy of
    round-off in ``y``); ``tau`` is mapped back and clipped to the original bounds.
    ``W``, ``K``: work arrays of :func:`_work`."""
    m, n = A.shape
    norm = W[_NORM, :n]
    smallest = np.inf
    largest = 0.0
    plain = True  # squared norms compared (no square root unless scaling)
    for i in range(n):
        acc = 0.0
        for r in range(m):
            acc += A[r, i] * A[r, i]
        if acc != 0.0 and not (acc > 1e-300 and acc < 1e300):  # beyond a plain sum
            plain = False
        norm[i] = acc
        if acc > 0.0:
            smallest = min(smallest, acc)
            largest = max(largest, acc)
    if plain and not largest > 1e6 * smallest:
        return _dual_newton(A, b, h, lower, upper, y, tau, max_iter, accept, W, K)
    smallest = np.inf
    largest = 0.0
    for i in range(n):
        if plain:
            norm[i] = np.sqrt(norm[i])
        else:
            top = 0.0
            for r in range(m):
                top = max(top, abs(A[r, i]))
            acc = 0.0
            if top > 0.0:
                for r in range(m):
                    acc += (A[r, i] / top) ** 2
            norm[i] = top * np.sqrt(acc)
        if norm[i] > 0.0:
            smallest = min(smallest, norm[i])
            largest = max(largest, norm[i])
    if not largest > 1e3 * smallest:
        return _dual_newton(A, b, h, lower, upper, y, tau, max_iter, accept, W, K)
    work = np.empty(m * n + 3 * n)
    As = work[:m * n].reshape((m, n))
    hs, ls, us = work[m * n:m * n + n], work[m * n + n:m * n + 2 * n], work[m * n + 2 * n:]
    for i in range(n):
        c = norm[i] if norm[i] > 0.0 else 1.0
        for r in range(m):
            As[r, i] = A[r, i] / c
        hs[i] = h[i] / (c * c)
        ls[i] = lower[i] * c
        us[i] = upper[i] * c
        if lower[i] == upper[i]:
            us[i] = ls[i]
    flag, iterations = _dual_newton(As, b, hs, ls, us, y, tau, max_iter, accept, W, K)
    for i in range(n):
        c = norm[i] if norm[i] > 0.0 else 1.0
        tau[i] = min(max(tau[i] / c, lower[i]), upper[i])
    return flag, iterations


#: Codes of :func:`solve_certified` (and :func:`dual_newton`'s flags below them).
CERTIFIED = 2     # OPTIMAL: the demand met and the duality gap proving the optimum
CONVERGED = 1     # the demand met, no certificate
UNBOUNDED = -1    # the dual unbounded: the demand is unreachable


@njit(cache=True, error_model="numpy")
def solve_certified(A: np.ndarray, b: np.ndarray, cost: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray, tau: np.ndarray, residual_tol: float,
                    tie_break: float) -> tuple[int, int, float, float, float]:
    """:func:`solve_scaled` from ``y = 0`` with the tie-break cost ``h`` (``cost`` where
    positive, ``tie_break * max(cost)`` (``tie_break`` if every cost is 0) where zero:
    :attr:`~allocation.problem.ActuatorSet.tie_break_cost`, computed here to save an
    argument), then the demand tolerance (``residual_tol`` times its scale) and the
    certificate with the true ``cost``, in one compiled call; ``tau`` receives the point
    (inside the bounds).

    Returns (code, iterations, ``max |A tau - b|``, the demand tolerance, objective):
    code :data:`CERTIFIED` when the residual is within the tolerance and the duality gap
    proves ``tau`` optimal, :data:`CONVERGED` when not proven, 0 (not solved) or
    :data:`UNBOUNDED` from :func:`dual_newton`."""
    m, n = A.shape
    W, K = _work(m, n)
    top = 0.0
    for i in range(n):
        top = max(top, cost[i])
    floor = tie_break * (top if top > 0.0 else 1.0)
    h = W[_H, :n]
    for i in range(n):
        h[i] = cost[i] if cost[i] > 0.0 else floor
    y = W[_Y, :m]
    for r in range(m):
        y[r] = 0.0
    flag, iterations = solve_scaled(A, b, h, lower, upper, y, tau, 10 + 4 * n,
                                    _ACCEPT_SHARE * residual_tol, W, K)
    if flag != 1:
        return flag, iterations, np.inf, 0.0, np.inf
    residual, scale, objective, proven = certify_into(A, b, cost, tau, y, lower, upper,
                                                      W[_BT:])
    tolerance = residual_tol * scale
    if proven and residual <= tolerance:
        return CERTIFIED, iterations, residual, tolerance, objective
    # Not proven: when costs span decades, the tie-break (relative to the largest cost)
    # can outweigh the cheapest real cost and move the optimum. Once more with the
    # tie-break relative to the cheapest positive cost (as the scaled reformulation of
    # allocation.qp.formulation does), from the multipliers reached.
    cheapest = np.inf
    zero = False
    for i in range(n):
        if cost[i] > 0.0:
            cheapest = min(cheapest, cost[i])
        else:
            zero = True
    if zero and cheapest < top:
        for i in range(n):
            if not cost[i] > 0.0:
                h[i] = tie_break * cheapest
        flag, more = solve_scaled(A, b, h, lower, upper, y, tau, 10 + 4 * n,
                                  _ACCEPT_SHARE * residual_tol, W, K)
        iterations += more
        if flag != 1:
            return flag, iterations, np.inf, 0.0, np.inf
        residual, scale, objective, proven = certify_into(A, b, cost, tau, y, lower, upper,
                                                          W[_BT:])
        tolerance = residual_tol * scale
        if proven and residual <= tolerance:
            return CERTIFIED, iterations, residual, tolerance, objective
    return CONVERGED, iterations, residual, tolerance, objective


# -- stage one: the bounded least squares -----------------------------------------------


@njit(cache=True, error_model="numpy")
def _least_squares(C, columns, k, target, z, Q, rhs, perm) -> int:
    """``z[columns[:k]]`` := a least-squares solution of ``C[:, columns[:k]] z = target``
    (basic: Householder QR with column pivoting, columns beyond the numerical rank set
    to 0; ``C`` has unit-norm columns). Returns the rank."""
    m = C.shape[0]
    for c in range(k):
        perm[c] = columns[c]
        for r in range(m):
            Q[r, c] = C[r, columns[c]]
    for r in range(m):
        rhs[r] = target[r]
    rank = 0
    for j in range(min(m, k)):
        best = -1
        best_norm = 0.0
        for c in range(j, k):
            acc = 0.0
            for r in range(j, m):
                acc += Q[r, c] * Q[r, c]
            if acc > best_norm:
                best, best_norm = c, acc
        if best < 0 or best_norm <= _RANK_TOL * _RANK_TOL:
            break
        if best != j:
            for r in range(m):
                Q[r, j], Q[r, best] = Q[r, best], Q[r, j]
            perm[j], perm[best] = perm[best], perm[j]
        norm = np.sqrt(best_norm)
        alpha = -norm if Q[j, j] >= 0.0 else norm
        Q[j, j] -= alpha  # v = Q[j:, j], Householder vector
        vv = 0.0
        for r in range(j, m):
            vv += Q[r, j] * Q[r, j]
        for c in range(j + 1, k):
            dot = 0.0
            for r in range(j, m):
                dot += Q[r, j] * Q[r, c]
            factor = 2.0 * dot / vv
            for r in range(j, m):
                Q[r, c] -= factor * Q[r, j]
        dot = 0.0
        for r in range(j, m):
            dot += Q[r, j] * rhs[r]
        factor = 2.0 * dot / vv
        for r in range(j, m):
            rhs[r] -= factor * Q[r, j]
        Q[j, j] = alpha
        rank += 1
    for c in range(rank, k):
        z[perm[c]] = 0.0
    for i in range(rank - 1, -1, -1):
        acc = rhs[i]
        for c in range(i + 1, rank):
            acc -= Q[i, c] * z[perm[c]]
        z[perm[i]] = acc / Q[i, i]
    return rank


@njit(cache=True, error_model="numpy")
def bounded_least_squares(A: np.ndarray, b: np.ndarray, weights: np.ndarray,
                          lower: np.ndarray, upper: np.ndarray, start: np.ndarray,
                          tau: np.ndarray) -> bool:
    """``tau`` := ``argmin ||diag(weights) (A tau - b)||_2`` over the bounds (module docs),
    from ``start`` (clipped to the bounds); False if the iteration limit is reached
    (``tau`` then keeps the bounds but need not be optimal)."""
    m, n = A.shape
    C = np.empty((m, n))
    norm = np.zeros(n)
    low = np.empty(n)
    high = np.empty(n)
    x = np.zeros(n)
    state = np.zeros(n, dtype=np.int64)  # 0 free, -1 lower, 1 upper, 2 held
    target = np.empty(m)
    for r in range(m):
        target[r] = weights[r] * b[r]
    for i in range(n):
        top = 0.0
        for r in range(m):
            C[r, i] = weights[r] * A[r, i]
            top = max(top, abs(C[r, i]))
        if top > 0.0:
            acc = 0.0
            for r in range(m):
                acc += (C[r, i] / top) ** 2
            norm[i] = top * np.sqrt(acc)
        if lower[i] == upper[i] or not norm[i] > 0.0:
            state[i] = 2
            tau[i] = lower[i] if lower[i] == upper[i] else min(max(0.0, lower[i]), upper[i])
            for r in range(m):
                target[r] -= C[r, i] * tau[i]
            continue
        for r in range(m):
            C[r, i] /= norm[i]
        low[i] = lower[i] * norm[i]
        high[i] = upper[i] * norm[i]
        x[i] = min(max(start[i] * norm[i], low[i]), high[i])
        if not np.isfinite(x[i]):
            x[i] = min(max(0.0, low[i]), high[i])
        state[i] = -1 if x[i] <= low[i] else (1 if x[i] >= high[i] else 0)
        if low[i] == -np.inf and high[i] == np.inf:
            state[i] = 0
    columns = np.empty(n, dtype=np.int64)
    perm = np.empty(n, dtype=np.int64)
    z = np.zeros(n)
    Q = np.empty((m, n))
    rhs = np.empty(m)
    rest = np.empty(m)
    residual = np.empty(m)
    excluded = np.zeros(n, dtype=np.bool_)
    freed = -1
    solved = False
    for _ in range(6 * n + 20):
        # Least squares on the free set, stepping back to the box while it leaves it.
        moved = False
        for _inner in range(n + 1):
            k = 0
            for r in range(m):
                rest[r] = target[r]
            for i in range(n):
                if state[i] == 0:
                    columns[k] = i
                    k += 1
                elif state[i] != 2:
                    for r in range(m):
                        rest[r] -= C[r, i] * x[i]
            if k == 0:
                break
            _least_squares(C, columns, k, rest, z, Q, rhs, perm)
            step = 1.0
            blocking = -1
            for c in range(k):
                i = columns[c]
                if z[i] < low[i]:
                    fraction = (low[i] - x[i]) / (z[i] - x[i])
                elif z[i] > high[i]:
                    fraction = (high[i] - x[i]) / (z[i] - x[i])
                else:
                    continue
                fraction = max(0.0, fraction)
                if fraction < step:
                    step, blocking = fraction, i
            if blocking < 0:
                for c in range(k):
                    x[columns[c]] = z[columns[c]]
                moved = True
                break
            if blocking == freed and step == 0.0:
                # The bound just freed blocks at once: its gradient's sign was round-off.
                state[freed] = -1 if x[freed] <= low[freed] else 1
                excluded[freed] = True
                break
            moved = moved or step > 0.0
            for c in range(k):
                i = columns[c]
                x[i] += step * (z[i] - x[i])
                if i == blocking or x[i] <= low[i] or x[i] >= high[i]:
                    if x[i] <= low[i] or (i == blocking and z[i] < low[i]):
                        x[i], state[i] = low[i], -1
                    else:
                        x[i], state[i] = high[i], 1
        freed = -1
        if moved:  # progress: a bound excluded as round-off may be freed again
            for i in range(n):
                excluded[i] = False
        # Optimality of the bounds held: the gradient's sign.
        total = 0.0
        for r in range(m):
            acc = target[r]
            for i in range(n):
                if state[i] != 2:
                    acc -= C[r, i] * x[i]
            residual[r] = acc
            total += acc * acc
        threshold = 1e-12 * np.sqrt(total)
        worst = 0.0
        chosen = -1
        for i in range(n):
            if (state[i] != -1 and state[i] != 1) or excluded[i]:
                continue
            acc = 0.0
            for r in range(m):
                acc += C[r, i] * residual[r]
            wrong = acc if state[i] == -1 else -acc
            if wrong > threshold and wrong > worst:
                worst, chosen = wrong, i
        if chosen < 0:
            solved = True
            break
        state[chosen] = 0
        freed = chosen
    for i in range(n):
        if state[i] != 2:
            tau[i] = min(max(x[i] / norm[i], lower[i]), upper[i])
            if state[i] == -1:
                tau[i] = lower[i]
            elif state[i] == 1:
                tau[i] = upper[i]
    return solved


# -- stage two ---------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def least_residual_two_stage(A: np.ndarray, b: np.ndarray, weights: np.ndarray,
                             cost: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                             tau: np.ndarray, residual_tol: float,
                             tie_break: float) -> tuple[int, float, float, float, float]:
    """Both stages of an unreachable demand under the least-residual policy (module docs).

    ``tau``: in, the start of the bounded least squares (stage one, ``tau_1``); out, the
    stage-two point (the least cost of ``A tau_1`` with the tie-break cost of
    :func:`solve_certified`, certified with the true cost). Returns (code,
    ``max |A tau_1 - b|``, ``max |A tau - b|``, ``max |A tau - A tau_1|`` over its demand
    tolerance's scale (<= the residual tolerance), ``sum cost tau^2``): code
    :data:`SOLVED` when the demand is proven unreachable, ``tau_1`` proven of least
    weighted residual and ``tau`` certified the least cost of ``A tau_1``;
    :data:`REACHABLE` when ``tau_1`` meets the demand; :data:`UNPROVEN` otherwise (then
    ``tau`` keeps the bounds but is no answer)."""
    m, n = A.shape
    tau1 = np.empty(n)
    if not bounded_least_squares(A, b, weights, lower, upper, tau, tau1):
        for i in range(n):
            tau[i] = tau1[i]
        return UNPROVEN, np.inf, np.inf, np.inf, np.inf
    top = 0.0
    for i in range(n):
        top = max(top, cost[i])
    floor = tie_break * (top if top > 0.0 else 1.0)
    width = max(m, n)
    F = np.empty((10 + 2 * m, width))  # rows: the vectors below, U (m rows), work (m + 2)
    RHO, WV, REACHED, SLOPE, SIG, Y = 0, 1, 2, 3, 4, 5
    BASIS, REST = 8, 8 + m
    least = 0.0
    scale = 0.0
    weighted = 0.0
    for r in range(m):
        acc = 0.0
        terms = 0.0
        for i in range(n):
            acc += A[r, i] * tau1[i]
            terms += abs(A[r, i] * tau1[i])
        F[REACHED, r] = acc
        rho = b[r] - acc
        F[RHO, r] = rho
        F[WV, r] = weights[r] * weights[r] * rho
        weighted += (weights[r] * rho) ** 2
        least = max(least, abs(rho))
        scale = max(scale, abs(b[r]), terms)
    if least <= residual_tol * scale:
        return REACHABLE, least, np.inf, np.inf, np.inf
    # The bound of every tau in the box: w^T A tau <= sigma, so that
    # ||W (A tau - b)|| >= (w^T b - sigma) / ||W rho||.
    sigma = 0.0
    size = 0.0
    gap = 0.0
    w_one = 0.0
    w_top = 0.0
    for r in range(m):
        gap += F[WV, r] * b[r]
        size += abs(F[WV, r] * b[r])
        w_one += abs(F[WV, r])
        w_top = max(w_top, abs(F[WV, r]))
    for i in range(n):
        acc = 0.0
        magnitude = 0.0
        column = 0.0
        for r in range(m):
            acc += A[r, i] * F[WV, r]
            magnitude += abs(A[r, i] * F[WV, r])
            column += abs(A[r, i])
        F[SLOPE, i] = acc
        # a_i is round-off below 1e-9 of |A_i|_1 max |w| (not of sum_r |A_ri w_r|: the rows
        # the least squares meets leave w round-off, which a column on those rows sees).
        F[SIG, i] = column * w_top
        if acc > 0.0:
            bound = upper[i]
        elif acc < 0.0:
            bound = lower[i]
        else:
            continue
        if not np.isfinite(bound):
            return UNPROVEN, least, np.inf, np.inf, np.inf
        sigma += acc * bound
        size += (magnitude + abs(acc)) * abs(bound)
    gap -= sigma
    gap -= 4.0 * (n + m + 2) * _EPS * size
    norm = np.sqrt(weighted)
    # Proven: the demand is unreachable by more than its tolerance (in the max norm,
    # |w^T (b - A tau)| <= ||w||_1 max |b - A tau|), and tau1's weighted residual the least.
    if not gap > residual_tol * scale * w_one or not norm <= gap / norm * (1.0 + 1e-7):
        return UNPROVEN, least, np.inf, np.inf, np.inf
    # Stage two: the actuators w pushes hold tau1's bound; the others solve a reduced
    # problem on an orthonormal basis U of their columns' range.
    index = np.empty(n, dtype=np.int64)  # the free ones, then (from the end) the pinned
    k = 0
    pinned = n
    for i in range(n):
        if lower[i] == upper[i] or abs(F[SLOPE, i]) > 1e-9 * F[SIG, i]:
            pinned -= 1
            index[pinned] = i
            tau[i] = lower[i] if (lower[i] == upper[i] or F[SLOPE, i] < 0.0) else upper[i]
            if tau[i] != tau1[i]:
                return UNPROVEN, least, np.inf, np.inf, np.inf
        else:
            index[k] = i
            k += 1
    for r in range(m):
        F[Y, r] = 0.0
    rank = 0
    for c in range(k):  # Gram-Schmidt, twice
        i = index[c]
        top = 0.0
        for r in range(m):
            top = max(top, abs(A[r, i]))
        if top == 0.0 or rank == m:
            continue
        total = 0.0
        for r in range(m):
            F[REST, r] = A[r, i] / top
            total += F[REST, r] * F[REST, r]
        for _ in range(2):
            for j in range(rank):
                dot = 0.0
                for r in range(m):
                    dot += F[BASIS + r, j] * F[REST, r]
                for r in range(m):
                    F[REST, r] -= dot * F[BASIS + r, j]
        left = 0.0
        for r in range(m):
            left += F[REST, r] * F[REST, r]
        if left > 1e-20 * total:
            left = np.sqrt(left)
            for r in range(m):
                F[BASIS + r, rank] = F[REST, r] / left
            rank += 1
    if k > 0 and rank == 0:
        for c in range(k):
            i = index[c]
            tau[i] = min(max(0.0, lower[i]), upper[i])
    elif k > 0:
        reduced = np.empty((rank, k))
        G = np.empty((6, max(k, rank)))  # h, lower, upper, tau and y of the reduced, demand
        for c in range(k):
            i = index[c]
            G[0, c] = cost[i] if cost[i] > 0.0 else floor
            G[1, c] = lower[i]
            G[2, c] = upper[i]
        for j in range(rank):
            total = 0.0
            for c in range(k):
                i = index[c]
                acc = 0.0
                for r in range(m):
                    acc += F[BASIS + r, j] * A[r, i]
                reduced[j, c] = acc
                total += acc * tau1[i]
            G[5, j] = total
            G[4, j] = 0.0
        flag, _ = dual_newton(reduced, G[5, :rank], G[0, :k], G[1, :k], G[2, :k],
                              G[4, :rank], G[3, :k], 10 + 4 * k, residual_tol)
        if flag != 1:
            return UNPROVEN, least, np.inf, np.inf, np.inf
        for c in range(k):
            tau[index[c]] = G[3, c]
        for r in range(m):
            acc = 0.0
            for j in range(rank):
                acc += F[BASIS + r, j] * G[4, j]
            F[Y, r] = acc
    # w without its part in that range (zero in exact arithmetic).
    for j in range(rank):
        dot = 0.0
        for r in range(m):
            dot += F[BASIS + r, j] * F[WV, r]
        for r in range(m):
            F[WV, r] -= dot * F[BASIS + r, j]
    # lambda: every pinned actuator's multiplier of the right sign for the true cost,
    # z_i = -(2 c_i tau_i + a_i^T y) >= 0 at an upper bound, <= 0 at a lower one.
    lam = np.inf
    for c in range(pinned, n):
        i = index[c]
        if lower[i] == upper[i]:
            continue
        slope = 0.0
        base = 2.0 * cost[i] * tau[i]
        for r in range(m):
            slope += A[r, i] * F[WV, r]
            base += A[r, i] * F[Y, r]
        if slope * F[SLOPE, i] <= 0.0:
            return UNPROVEN, least, np.inf, np.inf, np.inf
        sign = 1.0 if F[SLOPE, i] > 0.0 else -1.0
        lam = min(lam, -sign * base / abs(slope))
    y = F[Y, :m]
    if lam < np.inf:
        for r in range(m):
            y[r] += lam * F[WV, r]
    residual, scale2, objective, proven = certify_into(A, F[REACHED, :m], cost, tau, y,
                                                      lower, upper, F[BASIS:])
    if not proven or not residual <= residual_tol * scale2:
        return UNPROVEN, least, np.inf, np.inf, np.inf
    worst = 0.0
    for r in range(m):
        acc = -b[r]
        for i in range(n):
            acc += A[r, i] * tau[i]
        worst = max(worst, abs(acc))
    return SOLVED, least, worst, residual / scale2 if scale2 > 0.0 else 0.0, objective


# numba's cache is keyed on the cached function's own file: a change in a function it calls
# from another file (the certificate!) would not be seen, and the cached kernel would keep
# the old one. The sources of those files are fingerprinted into the compiled code here;
# ensure_fresh compares and, if they changed, recompiles (and rewrites the caches).
_CALLEES = (kkt, certificate)
_SOURCES = int(hashlib.sha256(b"".join(Path(module.__file__).read_bytes()
                                       for module in _CALLEES)).hexdigest()[:15], 16)


@njit(cache=True)
def _built_with() -> int:
    return _SOURCES


def ensure_fresh() -> bool:
    """Recompile this module's and :mod:`allocation.qp.kkt`'s kernels if their cache was
    built against other sources of the files they call (numba does not check those);
    True if it did."""
    if _built_with() == _SOURCES:
        return False
    from numba.core.dispatcher import Dispatcher

    for module in (globals(), vars(kkt)):
        for value in list(module.values()):
            if isinstance(value, Dispatcher) and value.py_func.__module__ in (
                    __name__, kkt.__name__):
                value.recompile()
    return True


def compile_kernels(residual_tol: float, tie_break: float) -> None:
    """Load (or, on a fresh install, compile) the kernels here now, for the argument types
    of an :class:`~allocation.problem.AllocationProblem` (read-only arrays): a reachable
    and an unreachable demand on a small problem, after :func:`ensure_fresh`."""
    ensure_fresh()
    def frozen(*values):
        array = np.array(values, dtype=float)
        array.setflags(write=False)
        return array

    A = frozen(1.0, 1.0, 0.5).reshape(1, 3)
    cost, lower, upper = frozen(0.0, 1.0, 1.0), frozen(-1.0, -1.0, 0.0), frozen(1.0, 0.25, 1.0)
    tau = np.empty(3)
    solve_certified(A, frozen(1.5), cost, lower, upper, tau, residual_tol, tie_break)
    solve_certified(A, frozen(10.0), cost, lower, upper, tau, residual_tol, tie_break)
    least_residual_two_stage(A, frozen(10.0), frozen(1.0), cost, lower, upper, tau,
                             residual_tol, tie_break)
