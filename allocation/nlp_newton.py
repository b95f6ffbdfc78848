"""Tracking an NLP's local optimum from one control step to the next: Newton's method on
the KKT conditions of a guessed active set, verified to first and second order.

The NLP (:mod:`allocation.nlp`) is ``min f(x)`` subject to ``lbg <= g(x) <= ubg`` and
``lbx <= x <= ubx``, with the Lagrangian ``L = f + lam_g^T g + lam_x^T x`` (CasADi's
signs: a multiplier is >= 0 on an upper bound it holds, <= 0 on a lower one). Between
two control steps its data move little, so the previous step's active set is almost
always this step's. On that set ``A`` (bounds held at a side; equality rows, and
components with ``lbx == ubx``, always held) the optimum solves the equations

    grad f(x) + J_A(x)^T lam_A + e_B lam_B = 0,   g_A(x) = bound_A,   x_B = bound_B,

which Newton's method (the Lagrangian's exact Hessian, the SQP step of an equality
constrained problem) solves from the previous optimum in one or two steps. The point
is accepted only if, evaluated afresh at it:

* the stationarity residual is at most ``dual_tol * s`` (``s = max |grad f|``) on the
  components not held at a bound;
* every constraint not in the set holds within ``primal_tol * (1 + |bound|)``;
* every multiplier has its side's sign within ``dual_tol * s``;
* the active constraints' gradients are linearly independent and the Lagrangian's
  Hessian is positive definite on their null space: the second-order sufficient
  conditions of a strict local minimum (stronger than an interior-point stop, which
  verifies first order only).

A violated constraint joins the set, or a wrong-signed multiplier leaves it (one change
at a time, a few at most); anything else (a singular system, no convergence, a saddle)
is reported, and the caller solves the NLP from scratch.

``kkt_values`` is the layout of the evaluation the caller hands in (one CasADi call):
``[grad f (nx), g (ng), J (ng x nx, column-major), H (nx x nx, column-major)]``.
Everything here is compiled (numba, ``cache=True``); the kernels call
:mod:`allocation.dense`'s, and are recompiled when it changes (its docs).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import dense
from .dense import cholesky_in_place, measures

_SOURCES = dense.fingerprint(dense)


@njit(cache=True)
def _built_with() -> int:
    return _SOURCES


freshness = dense.Freshness(__name__, _built_with, _SOURCES)

# Side of each constraint in the active set (the int8 array ``states``: ``g``, then ``x``).
INACTIVE, LOWER, UPPER, EQUAL = 0, -1, 1, 2

# Verdicts of verify().
ACCEPT, ADD, DROP, REJECT = 0, 1, 2, 3

#: Pivots below this share of the matrix's largest entry make a system singular.
_PIVOT_TOL = 1e-14
#: The active gradients count as dependent below this share of the largest pivot.
_RANK_TOL = 1e-10
#: The reduced Hessian counts as positive definite above this share of its largest entry.
_CURVATURE_TOL = 1e-12


def layout(nx: int, ng: int) -> dict[str, slice]:
    """Where ``store`` keeps each array: ``x``, ``lam_g``, ``lam_x``, ``lbg``, ``ubg``,
    ``lbx``, ``ubx`` (one float array, so that the kernels take few arguments)."""
    sizes = (("x", nx), ("lam_g", ng), ("lam_x", nx), ("lbg", ng), ("ubg", ng),
             ("lbx", nx), ("ubx", nx))
    slices, offset = {}, 0
    for name, size in sizes:
        slices[name] = slice(offset, offset + size)
        offset += size
    return slices


def work_size(nx: int, ng: int) -> int:
    """Entries of the float ``work`` buffer the kernels need."""
    size = nx + ng
    return size * size + 4 * nx * nx + 2 * size


@njit(cache=True)
def _parts(store, nx, ng):
    x = store[0:nx]
    lam_g = store[nx:nx + ng]
    lam_x = store[nx + ng:2 * nx + ng]
    lbg = store[2 * nx + ng:2 * nx + 2 * ng]
    ubg = store[2 * nx + 2 * ng:2 * nx + 3 * ng]
    lbx = store[2 * nx + 3 * ng:3 * nx + 3 * ng]
    ubx = store[3 * nx + 3 * ng:4 * nx + 3 * ng]
    return x, lam_g, lam_x, lbg, ubg, lbx, ubx


@njit(cache=True)
def load_problem(A, b, lower, upper, cost, previous, dt, free, produced, p, store, states,
                 nx, ng):
    """Write one step's data where the evaluation and the kernels read them.

    ``p = [vec(A) (column-major), cost, previous, dt, b]`` (the NLP's parameters); the
    bounds: ``x = [tau[free], commands]`` keeps ``lower``/``upper`` on its first
    ``free.size`` entries (the commands' bounds stay as set), ``g = [A tau (= b),
    tau[produced], the model's constraints]`` its ``b`` and ``lower``/``upper`` rows (the
    model's stay). Components whose bounds meet are EQUAL; EQUAL ones whose bounds no
    longer meet, and ones held at a bound that became infinite, become INACTIVE.
    """
    m, n = A.shape
    for j in range(n):
        for i in range(m):
            p[j * m + i] = A[i, j]
        p[m * n + j] = cost[j]
    k = previous.size
    for c in range(k):
        p[m * n + n + c] = previous[c]
    p[m * n + n + k] = dt
    for i in range(m):
        p[m * n + n + k + 1 + i] = b[i]
    _, _, _, lbg, ubg, lbx, ubx = _parts(store, nx, ng)
    for a in range(free.size):
        lbx[a] = lower[free[a]]
        ubx[a] = upper[free[a]]
    for i in range(m):
        lbg[i] = b[i]
        ubg[i] = b[i]
    for a in range(produced.size):
        lbg[m + a] = lower[produced[a]]
        ubg[m + a] = upper[produced[a]]
    for i in range(ng + nx):
        low, up = (lbg[i], ubg[i]) if i < ng else (lbx[i - ng], ubx[i - ng])
        if low == up:
            states[i] = EQUAL
        elif states[i] == EQUAL or (states[i] == UPPER and not np.isfinite(up)) or (
                states[i] == LOWER and not np.isfinite(low)):
            states[i] = INACTIVE


@njit(cache=True)
def _target(state, lower, upper):
    return upper if state == UPPER else lower


@njit(cache=True)
def newton_step(kkt_values, store, states, work, nx, ng):
    """One Newton step on the active set, in place on ``store``'s ``x``, ``lam_g`` and
    ``lam_x``. Returns ``max |dx| / (1 + max |x|)`` (the new ``x``), or -1.0 when the
    Newton system is singular."""
    x, lam_g, lam_x, lbg, ubg, lbx, ubx = _parts(store, nx, ng)
    jac = nx + ng
    hes = jac + ng * nx
    # Unknowns: dx of the free components, then the active rows' multipliers.
    index = np.empty(nx + ng, dtype=np.int64)
    n_free = 0
    for j in range(nx):
        if states[ng + j] == INACTIVE:
            index[n_free] = j
            n_free += 1
    n_rows = 0
    for i in range(ng):
        if states[i] != INACTIVE:
            index[n_free + n_rows] = i
            n_rows += 1
    size = n_free + n_rows
    K = work[:size * size].reshape(size, size)
    r = work[size * size:size * size + size]
    dx = work[size * size + size:size * size + size + nx]
    for j in range(nx):
        state = states[ng + j]
        dx[j] = 0.0 if state == INACTIVE else _target(state, lbx[j], ubx[j]) - x[j]
    for a in range(n_free):
        j = index[a]
        acc = -kkt_values[j]
        for c in range(nx):
            if states[ng + c] != INACTIVE:
                acc -= kkt_values[hes + c * nx + j] * dx[c]
        r[a] = acc
        for b in range(n_free):
            K[a, b] = kkt_values[hes + index[b] * nx + j]
        for b in range(n_rows):
            value = kkt_values[jac + j * ng + index[n_free + b]]
            K[a, n_free + b] = value
            K[n_free + b, a] = value
    for a in range(n_rows):
        i = index[n_free + a]
        acc = _target(states[i], lbg[i], ubg[i]) - kkt_values[nx + i]
        for c in range(nx):
            if states[ng + c] != INACTIVE:
                acc -= kkt_values[jac + c * ng + i] * dx[c]
        r[n_free + a] = acc
        for b in range(n_rows):
            K[n_free + a, n_free + b] = 0.0
    if not _solve_in_place(K, r, size):
        return -1.0
    step, largest = 0.0, 0.0
    for a in range(n_free):
        dx[index[a]] = r[a]
    for j in range(nx):
        step = max(step, abs(dx[j]))
        x[j] += dx[j]
        largest = max(largest, abs(x[j]))
    for i in range(ng):
        lam_g[i] = 0.0
    for a in range(n_rows):
        lam_g[index[n_free + a]] = r[n_free + a]
    _bound_multipliers(kkt_values, nx, ng, lam_g, lam_x, states, dx)
    return step / (1.0 + largest)


@njit(cache=True)
def _bound_multipliers(kkt_values, nx, ng, lam_g, lam_x, states, dx):
    """``lam_x`` of the held components from stationarity (linearised by ``dx``; at a
    converged point ``dx = 0`` and it is exact); 0 on the free ones."""
    jac = nx + ng
    hes = jac + ng * nx
    for j in range(nx):
        if states[ng + j] == INACTIVE:
            lam_x[j] = 0.0
            continue
        acc = kkt_values[j]
        for c in range(nx):
            acc += kkt_values[hes + c * nx + j] * dx[c]
        for i in range(ng):
            acc += kkt_values[jac + j * ng + i] * lam_g[i]
        lam_x[j] = -acc


@njit(cache=True)
def _solve_in_place(K, r, size):
    """Gaussian elimination with partial pivoting; False if a pivot is negligible."""
    largest = 0.0
    for a in range(size):
        for b in range(size):
            largest = max(largest, abs(K[a, b]))
    if not largest > 0.0:
        return size == 0
    for col in range(size):
        pivot = col
        for a in range(col + 1, size):
            if abs(K[a, col]) > abs(K[pivot, col]):
                pivot = a
        if not abs(K[pivot, col]) > _PIVOT_TOL * largest:
            return False
        if pivot != col:
            for b in range(size):
                K[col, b], K[pivot, b] = K[pivot, b], K[col, b]
            r[col], r[pivot] = r[pivot], r[col]
        for a in range(col + 1, size):
            factor = K[a, col] / K[col, col]
            if factor != 0.0:
                for b in range(col, size):
                    K[a, b] -= factor * K[col, b]
                r[a] -= factor * r[col]
    for col in range(size - 1, -1, -1):
        acc = r[col]
        for b in range(col + 1, size):
            acc -= K[col, b] * r[b]
        r[col] = acc / K[col, col]
    return True


@njit(cache=True)
def verify(kkt_values, store, states, work, nx, ng, primal_tol, dual_tol):
    """The verdict on ``x`` (``kkt_values`` evaluated at ``x`` and ``lam_g``), with
    ``lam_x`` refreshed from stationarity: ``(ACCEPT, -1, 0)``, ``(ADD, index, side)``
    for the worst violated constraint (index into ``[g, x]``), ``(DROP, index, 0)`` for
    the worst wrong-signed multiplier, or ``(REJECT, -1, 0)``."""
    x, lam_g, lam_x, lbg, ubg, lbx, ubx = _parts(store, nx, ng)
    jac = nx + ng
    zero = work[:nx]
    zero[:] = 0.0
    _bound_multipliers(kkt_values, nx, ng, lam_g, lam_x, states, zero)
    scale = 0.0
    for j in range(nx):
        scale = max(scale, abs(kkt_values[j]))
    stationarity = 0.0
    for j in range(nx):
        if states[ng + j] == INACTIVE:
            acc = kkt_values[j]
            for i in range(ng):
                acc += kkt_values[jac + j * ng + i] * lam_g[i]
            stationarity = max(stationarity, abs(acc))
    if not stationarity <= dual_tol * scale:
        return REJECT, -1, 0
    for i in range(ng):  # the held rows hold (Newton's last step is not trusted alone)
        if states[i] != INACTIVE:
            target = _target(states[i], lbg[i], ubg[i])
            if not abs(kkt_values[nx + i] - target) <= primal_tol * (1.0 + abs(target)):
                return REJECT, -1, 0
    worst, worst_index, worst_side = 0.0, -1, 0
    for i in range(ng + nx):
        if i < ng:
            value, low, up = kkt_values[nx + i], lbg[i], ubg[i]
        else:
            value, low, up = x[i - ng], lbx[i - ng], ubx[i - ng]
        if not (value == value):
            return REJECT, -1, 0
        if states[i] != INACTIVE:
            continue
        if value > up + primal_tol * (1.0 + abs(up)):
            excess = (value - up) / (1.0 + abs(up))
            if excess > worst:
                worst, worst_index, worst_side = excess, i, UPPER
        elif value < low - primal_tol * (1.0 + abs(low)):
            excess = (low - value) / (1.0 + abs(low))
            if excess > worst:
                worst, worst_index, worst_side = excess, i, LOWER
    if worst_index >= 0:
        return ADD, worst_index, worst_side
    wrong, wrong_index = dual_tol * scale, -1
    for i in range(ng + nx):
        multiplier = lam_g[i] if i < ng else lam_x[i - ng]
        if states[i] == UPPER and -multiplier > wrong:
            wrong, wrong_index = -multiplier, i
        elif states[i] == LOWER and multiplier > wrong:
            wrong, wrong_index = multiplier, i
    if wrong_index >= 0:
        return DROP, wrong_index, 0
    if not _second_order(kkt_values, states, lam_g, lam_x, dual_tol * scale, work, nx, ng):
        return REJECT, -1, 0
    return ACCEPT, -1, 0


@njit(cache=True)
def _strongly_held(states, lam_g, lam_x, i, ng, weak):
    """Constraint ``i`` of ``[g, x]`` is held with a multiplier above ``weak`` (or is an
    equality): the ones whose null space the second-order condition is tested on."""
    if states[i] == EQUAL:
        return True
    if states[i] == INACTIVE:
        return False
    return abs(lam_g[i] if i < ng else lam_x[i - ng]) > weak


@njit(cache=True)
def _second_order(kkt_values, states, lam_g, lam_x, weak, work, nx, ng):
    """Whether the Lagrangian's Hessian is positive definite on the null space of the
    strongly held constraints' gradients (equalities, and held bounds whose multiplier
    is above ``weak``): the second-order sufficient condition, also where strict
    complementarity fails (a weakly held bound's direction is tested too), and the
    gradients independent.

    Elimination with complete pivoting of those gradients ``C`` (rows) picks ``r``
    basic components; the null space is spanned by ``Z = [-C_B^-1 C_N; I]`` (one column
    per other component), and Cholesky's method on ``Z^T H Z`` decides."""
    jac = nx + ng
    hes = jac + ng * nx
    n_active = 0
    for i in range(ng + nx):
        if _strongly_held(states, lam_g, lam_x, i, ng, weak):
            n_active += 1
    if n_active > nx:
        return False
    C = work[:n_active * nx].reshape(n_active, nx)
    row = 0
    for i in range(ng):
        if _strongly_held(states, lam_g, lam_x, i, ng, weak):
            for j in range(nx):
                C[row, j] = kkt_values[jac + j * ng + i]
            row += 1
    for j in range(nx):
        if _strongly_held(states, lam_g, lam_x, ng + j, ng, weak):
            for c in range(nx):
                C[row, c] = 0.0
            C[row, j] = 1.0
            row += 1
    columns = np.arange(nx)
    first = 0.0
    for k in range(n_active):
        best, best_row, best_col = 0.0, k, k
        for a in range(k, n_active):
            for c in range(k, nx):
                if abs(C[a, c]) > best:
                    best, best_row, best_col = abs(C[a, c]), a, c
        if k == 0:
            first = best
        if not best > _RANK_TOL * first or best == 0.0:
            return False
        if best_row != k:
            for c in range(nx):
                C[k, c], C[best_row, c] = C[best_row, c], C[k, c]
        if best_col != k:
            for a in range(n_active):
                C[a, k], C[a, best_col] = C[a, best_col], C[a, k]
            columns[k], columns[best_col] = columns[best_col], columns[k]
        for a in range(k + 1, n_active):
            factor = C[a, k] / C[k, k]
            if factor != 0.0:
                for c in range(k, nx):
                    C[a, c] -= factor * C[k, c]
    n_null = nx - n_active
    if n_null == 0:
        return True
    # Z (nx x n_null) in the original order: basic part by back substitution.
    Z = work[n_active * nx:n_active * nx + nx * n_null].reshape(nx, n_null)
    for q in range(n_null):
        for c in range(nx):
            Z[c, q] = 0.0
        Z[columns[n_active + q], q] = 1.0
        for k in range(n_active - 1, -1, -1):
            acc = C[k, n_active + q]
            for c in range(k + 1, n_active):
                acc += C[k, c] * Z[columns[c], q]
            Z[columns[k], q] = -acc / C[k, k]
    offset = n_active * nx + nx * n_null
    HZ = work[offset:offset + nx * n_null].reshape(nx, n_null)
    for a in range(nx):
        for q in range(n_null):
            acc = 0.0
            for c in range(nx):
                acc += kkt_values[hes + c * nx + a] * Z[c, q]
            HZ[a, q] = acc
    offset += nx * n_null
    R = work[offset:offset + n_null * n_null].reshape(n_null, n_null)
    largest = 0.0
    for q in range(n_null):
        for t in range(n_null):
            acc = 0.0
            for c in range(nx):
                acc += Z[c, q] * HZ[c, t]
            R[q, t] = acc
            largest = max(largest, abs(acc))
    return cholesky_in_place(R, n_null, _CURVATURE_TOL * largest)


@njit(cache=True)
def efforts(A, b, lower, upper, cost, kkt_values, store, free, produced, tau, nx):
    """``tau`` (written) from ``x`` and the produced rows of ``g`` (rows ``m..``), and
    its measures (:func:`allocation.dense.measures`: residual, demand scale, bound
    violation, objective) in the same call."""
    m = A.shape[0]
    for a in range(free.size):
        tau[free[a]] = store[a]
    for a in range(produced.size):
        tau[produced[a]] = kkt_values[nx + m + a]
    return measures(A, b, cost, lower, upper, tau)


def states_from_solution(values: np.ndarray, lam: np.ndarray, lower: np.ndarray,
                         upper: np.ndarray, closeness: float) -> np.ndarray:
    """The active set of an interior-point solution: UPPER where ``values`` is within
    ``closeness * (1 + |upper|)`` of ``upper`` and ``lam >= 0``, LOWER likewise, EQUAL
    where ``lower == upper``; int8 of the shape of ``values``. (Multipliers alone do not
    tell: an interior point's inactive ones are small, not zero, and so can the active
    ones be when the cost is.)"""
    with np.errstate(invalid="ignore"):  # an infinite bound is never held
        at_upper = (np.isfinite(upper) & (upper - values <= closeness * (1.0 + np.abs(upper)))
                    & (lam >= 0.0))
        at_lower = (np.isfinite(lower) & (values - lower <= closeness * (1.0 + np.abs(lower)))
                    & (lam <= 0.0))
    states = np.where(at_upper, UPPER, np.where(at_lower, LOWER, INACTIVE))
    states[lower == upper] = EQUAL
    return states.astype(np.int8)


def compile_kernels() -> None:
    """Load (or, on a fresh install, compile) the kernels here for the caller's types
    (the problem's arrays are read-only: a type of their own to numba)."""
    def frozen(*values):
        array = np.array(values, dtype=float)
        array.setflags(write=False)
        return array

    freshness.ensure()
    nx, ng = 2, 1
    # f = x0^2 + x1^2, g = x0 + x1 = 1: one Newton step lands on (0.5, 0.5).
    values = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 0.0, 0.0, 2.0])
    store = np.zeros(4 * nx + 3 * ng)
    parts = layout(nx, ng)
    store[parts["lbx"]], store[parts["ubx"]] = -np.inf, np.inf
    states = np.array([EQUAL, INACTIVE, INACTIVE], dtype=np.int8)
    work = np.empty(work_size(nx, ng))
    A, b = frozen(1.0, 1.0).reshape(1, 2), frozen(1.0)
    lower, upper, cost = frozen(-np.inf, -np.inf), frozen(np.inf, np.inf), frozen(1.0, 1.0)
    free, produced = np.arange(2), np.arange(0)
    load_problem(A, b, lower, upper, cost, np.zeros(0), 1.0, free, produced, np.empty(6),
                 store, states, nx, ng)
    newton_step(values, store, states, work, nx, ng)
    verify(values, store, states, work, nx, ng, 1e-10, 1e-9)
    efforts(A, b, lower, upper, cost, values, store, free, produced, np.empty(2), nx)

