"""An independent proof (or disproof) that a ``tau`` is optimal for an allocation problem.

Nothing here calls the package's solvers or its certificate (:mod:`allocation.qp`):
the conformance suite (:mod:`allocation.testing.conformance`) must be able to catch
them out. The method:

Scaling
    The problem is first rewritten in units where it is well conditioned, an exact
    change of variables: ``tau = s D x`` with ``D`` the inverse column norms of ``A``
    and ``s = max |b|``, rows of ``A D`` scaled to unit norm, the cost to a largest
    entry of 1. Every number below is computed in those units and converted back.

Lower bound (the proof)
    For any multipliers ``y`` of the equalities, weak duality of the partial
    Lagrangian (bounds kept inside) gives::

        f*  >=  g(y) = -y^T b + sum_i min_{l_i <= t <= u_i} (c_i t^2 + a_i t),  a = A^T y

    and, for any ``tau``, ``f(tau) - g(y)`` is, exactly in algebra,
    ``sum_i phi_i(tau_i) - phi_i(t_i) + y^T (b - A tau)`` with ``phi_i(t) = c_i t^2 +
    a_i t`` and ``t_i`` its minimiser over the box. ``tau`` is proven within
    ``allowance`` of the optimum when that gap is at most ``allowance``. The
    multipliers tried, until one proves it: ``y = 0``; fits of the KKT conditions at
    ``tau`` (stationarity ``2 c tau + A^T y + z = 0`` with the bound multipliers ``z``
    sign-constrained on the bounds ``tau`` touches, the slopes of zero-cost actuators
    inside their bounds exactly zero, by bounded least squares,
    :func:`scipy.optimize.lsq_linear`), unweighted and weighted by ``1 / (2 sqrt c)``
    (which makes the squared residual the gap's own terms), at several activity
    tolerances; each also projected on zero free slopes; then the same at a reference
    optimum solved independently (below) and that solver's own multipliers; then a
    few semismooth Newton steps of the dual from the best of those.

Upper bound (the disproof)
    The reference optimum (the best of :data:`REFERENCE_BACKENDS` through
    :mod:`qpsolvers` directly, each also refined by an active-set polish of its own),
    clipped to the bounds, when it meets the demand: a feasible point cheaper than
    ``tau`` by more than the allowance proves the claim untrue.

A slope ``a_i`` pushing a zero-cost actuator towards an infinite bound makes
``g = -inf``; one below round-off (``1e-12`` of ``|A|^T |y| + max |2 c x|``) is taken
as zero and charged ``|a_i| max(1, max|x|)``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.optimize import lsq_linear

from ..problem import AllocationProblem

#: The promise of OPTIMAL: within this relative objective gap...
RELATIVE_GAP = 1e-6
#: ... with this absolute floor, in units of ``max(cost) * max(tau^2)``.
ABSOLUTE_GAP = 1e-12
_ROUNDOFF_SLOPE = 1e-12
# (activity tolerance, weight floor) of the multiplier fits tried, in this order.
_FITS = ((1e-9, None), (1e-9, 1e-16), (1e-6, None), (1e-6, 1e-16), (1e-12, None),
         (1e-9, 1e-8), (1e-3, None), (1e-3, 1e-16))


def allowance(problem: AllocationProblem, tau: np.ndarray) -> float:
    """``RELATIVE_GAP * f(tau) + ABSOLUTE_GAP * max(cost) * max(tau^2)``."""
    cost = problem.cost
    return RELATIVE_GAP * abs(problem.objective(tau)) + \
        ABSOLUTE_GAP * float(cost.max()) * float(np.max(tau * tau))


@dataclass
class Scaled:
    """The problem in well-conditioned units: ``tau = scale * x`` (per actuator),
    ``f(tau) = objective_unit * f_scaled(x)``; rows of ``A`` scaled (equivalent
    constraints)."""

    A: np.ndarray
    b: np.ndarray
    cost: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    scale: np.ndarray
    row: np.ndarray
    objective_unit: float

    @classmethod
    def of(cls, problem: AllocationProblem) -> Scaled:
        A = problem.A
        norms = np.sqrt(np.einsum("ij,ij->j", A, A))
        column = np.where(norms > 0, 1.0 / np.where(norms > 0, norms, 1.0), 1.0)
        demand = float(np.abs(problem.b).max())
        if not demand > 0:
            finite = np.abs(np.concatenate([problem.lower, problem.upper]))
            finite = finite[np.isfinite(finite) & (finite > 0)]
            demand = float(finite.max()) if finite.size else 1.0
        scale = column * demand
        # Zero columns: the effort's own scale (their bounds), as nothing else sets it.
        for i in np.flatnonzero(norms == 0):
            edges = np.abs([problem.lower[i], problem.upper[i]])
            edges = edges[np.isfinite(edges) & (edges > 0)]
            scale[i] = float(edges.max()) if edges.size else 1.0
        As = A * scale
        rows = np.sqrt(np.einsum("ij,ij->i", As, As))
        row = np.where(rows > 0, 1.0 / np.where(rows > 0, rows, 1.0), 1.0)
        cost = problem.cost * scale * scale
        unit = float(cost.max())
        if not unit > 0:
            unit = 1.0
        return cls(As * row[:, None], problem.b * row, cost / unit, problem.lower / scale,
                   problem.upper / scale, scale, row, unit)

    def x(self, tau: np.ndarray) -> np.ndarray:
        return tau / self.scale

    def tau(self, x: np.ndarray) -> np.ndarray:
        return x * self.scale

    def y_original(self, y: np.ndarray) -> np.ndarray:
        """Multipliers of the original rows (convention ``2 c tau + A^T y + z = 0``)."""
        return y * self.row * self.objective_unit


def dual_gap(S: Scaled, x: np.ndarray, y: np.ndarray) -> float:
    """``f(x) - g(y)`` in scaled units (module docs); ``inf`` when ``y`` proves nothing."""
    if not np.all(np.isfinite(y)):
        return math.inf
    A, c, lower, upper = S.A, S.cost, S.lower, S.upper
    a = A.T @ y
    # Round-off of a slope: relative to the terms that sum to it and to the gradient.
    size = np.abs(A).T @ np.abs(y) + float(np.max(np.abs(2.0 * c * x)))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(c > 0, np.clip(-a / np.where(c > 0, 2.0 * c, 1.0), lower, upper),
                     np.where(a > 0, lower, np.where(a < 0, upper, x)))
    infinite = ~np.isfinite(t)
    charge = 0.0
    if infinite.any():
        if np.any(np.abs(a[infinite]) > _ROUNDOFF_SLOPE * size[infinite]):
            return math.inf
        t = np.where(infinite, x, t)
        charge = float(np.abs(a[infinite]).sum()) * max(1.0, float(np.abs(x).max()))
    terms = (x - t) * (c * (x + t) + a)
    gap = float(terms.sum()) + charge + float(y @ (S.b - A @ x))
    return gap if math.isfinite(gap) else math.inf


def _active(S: Scaled, x: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(invalid="ignore"):
        at_lower = x <= S.lower + tol * np.maximum(1.0, np.abs(S.lower))
        at_upper = x >= S.upper - tol * np.maximum(1.0, np.abs(S.upper))
    return at_lower, at_upper


def _null_space(M: np.ndarray) -> np.ndarray:
    """Orthonormal basis ``(m, r)`` of the ``y`` with ``M^T y = 0`` (``M`` is ``(m, k)``)."""
    U, s, _ = np.linalg.svd(M, full_matrices=True)
    rank = int(np.sum(s > 1e-12 * s[0])) if s.size and s[0] > 0 else 0
    return U[:, rank:]


def fitted_multipliers(S: Scaled, x: np.ndarray, tol: float,
                       weight_floor: float | None = None) -> np.ndarray:
    """``y`` fitted to the KKT conditions at ``x``: least stationarity residual
    ``||W (2 c x + A^T y + z)||`` with ``z_i >= 0`` on the upper bounds ``x`` touches
    (within ``tol``), ``z_i <= 0`` on the lower ones, free on dead actuators and
    ``z_i = 0`` elsewhere (bounded least squares, BVLS), and the slopes of zero-cost
    actuators strictly inside their bounds exactly zero (``y`` in a null space).

    ``W = I``, or with ``weight_floor`` ``W = diag(1 / (2 sqrt(max(c, floor))))``: then
    the squared residual of an actuator inside its bounds is exactly its term of the
    duality gap, so the fit maximises the dual's quadratic model.
    """
    m = S.A.shape[0]
    c = S.cost
    at_lower, at_upper = _active(S, x, tol)
    both = at_lower & at_upper
    active = at_lower | at_upper
    hard = ~active & (c == 0)
    N = _null_space(S.A[:, hard]) if hard.any() else np.eye(m)
    if N.shape[1] == 0:
        return np.zeros(m)
    rows = np.flatnonzero(~hard)
    if rows.size == 0:
        return N @ np.zeros(N.shape[1])
    weight = np.ones(rows.size) if weight_floor is None else \
        0.5 / np.sqrt(np.maximum(c[rows], weight_floor))
    slopes = (S.A.T @ N)[rows] * weight[:, None]
    act = active[rows]
    z = np.zeros((rows.size, int(act.sum())))
    z[np.flatnonzero(act), np.arange(int(act.sum()))] = weight[act]
    matrix = np.hstack([slopes, z])
    r = N.shape[1]
    lower_z = np.where(at_lower[rows][act] & ~both[rows][act], -np.inf, 0.0)
    upper_z = np.where(at_upper[rows][act] & ~both[rows][act], np.inf, 0.0)
    lower_z[both[rows][act]] = -np.inf
    upper_z[both[rows][act]] = np.inf
    low = np.r_[np.full(r, -np.inf), lower_z]
    high = np.r_[np.full(r, np.inf), upper_z]
    target = -2.0 * c[rows] * x[rows] * weight
    if np.all(np.isinf(low)) and np.all(np.isinf(high)):
        solution = np.linalg.lstsq(matrix, target, rcond=None)[0]
    else:
        solution = lsq_linear(matrix, target, bounds=(low, high), method="bvls",
                              tol=1e-14, lsq_solver="exact").x
    return N @ solution[:r]


def _without_free_slopes(S: Scaled, x: np.ndarray, y: np.ndarray, tol: float) -> np.ndarray:
    """``y`` projected on the multipliers that give every zero-cost actuator strictly
    inside its bounds a zero slope (as at an optimum)."""
    at_lower, at_upper = _active(S, x, tol)
    loose = (S.cost == 0) & ~at_lower & ~at_upper
    if not loose.any():
        return y
    N = _null_space(S.A[:, loose])
    return N @ (N.T @ y)


def _dual_newton(S: Scaled, x: np.ndarray, y: np.ndarray, steps: int = 8) -> np.ndarray:
    """A few semismooth Newton steps on ``max g(y)`` with a backtracking line search:
    ``grad g = A t(y) - b``, Hessian ``-A_F diag(1 / 2c) A_F^T`` over the actuators with
    ``c > 0`` strictly inside (regularised for the others). Returns the best ``y``."""
    A, b, c, lower, upper = S.A, S.b, S.cost, S.lower, S.upper
    best, best_gap = y, dual_gap(S, x, y)
    if not math.isfinite(best_gap):
        return y
    for _ in range(steps):
        a = A.T @ best
        with np.errstate(divide="ignore", invalid="ignore"):
            raw = -a / np.where(c > 0, 2.0 * c, 1.0)
            t = np.where(c > 0, np.clip(raw, lower, upper),
                         np.where(a > 0, lower, np.where(a < 0, upper, x)))
        t = np.where(np.isfinite(t), t, x)
        gradient = A @ t - b
        inside = (c > 0) & (raw > lower) & (raw < upper)
        weight = np.where(inside, 1.0 / np.where(c > 0, 2.0 * c, 1.0), 0.0)
        H = (A * weight) @ A.T
        H += 1e-12 * max(1.0, float(np.trace(H))) * np.eye(A.shape[0])
        try:
            step = np.linalg.solve(H, gradient)
        except np.linalg.LinAlgError:
            break
        improved = False
        length = 1.0
        for _ in range(20):
            candidate = best + length * step
            gap = dual_gap(S, x, candidate)
            if gap < best_gap:
                best, best_gap, improved = candidate, gap, True
                break
            length *= 0.5
        if not improved:
            break
    return best


@dataclass
class Reference:
    """An independently solved optimum of one problem (original units) or None."""

    tau: np.ndarray | None
    objective: float
    feasible: bool
    y: list[np.ndarray] = field(default_factory=list)  # scaled multipliers
    note: str = ""


_references: dict[int, tuple[AllocationProblem, Reference]] = {}


def reference_optimum(problem: AllocationProblem) -> Reference:
    """The problem solved by Clarabel through :mod:`qpsolvers` directly (scaled units,
    tight tolerances, exactly dependent rows removed), cached per problem object."""
    key = id(problem)
    hit = _references.get(key)
    if hit is not None and hit[0] is problem:
        return hit[1]
    reference = _solve_reference(problem)
    if len(_references) > 256:
        _references.clear()
    _references[key] = (problem, reference)
    return reference


#: Reference backends, in order: Clarabel (interior point, takes the semidefinite cost as
#: it is), quadprog (dual active set; zero costs floored at 1e-14 of the largest).
REFERENCE_BACKENDS = ("clarabel", "quadprog")


def _backend_solution(S: Scaled, A_r, b_r, backend: str):
    import qpsolvers

    if backend not in qpsolvers.available_solvers:
        return None
    n = S.cost.size
    cost = S.cost if backend == "clarabel" else np.maximum(S.cost, 1e-14)
    options = {"clarabel": {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12,
                            "max_iter": 500}}.get(backend, {})
    lower, upper = S.lower, S.upper
    if backend == "quadprog":  # no infinite box entries
        lower = np.where(np.isfinite(lower), lower, -1e20)
        upper = np.where(np.isfinite(upper), upper, 1e20)
    P, A = np.diag(2.0 * cost), A_r if A_r.shape[0] else None
    if backend == "clarabel":  # takes sparse matrices (qpsolvers warns when it converts)
        P = sparse.csc_matrix(P)
        A = None if A is None else sparse.csc_matrix(A)
    qp = qpsolvers.Problem(P=P, q=np.zeros(n), A=A, b=b_r if A_r.shape[0] else None,
                           lb=lower, ub=upper)
    try:
        with warnings.catch_warnings():  # e.g. "AlmostSolved": the result is checked here
            warnings.simplefilter("ignore")
            solution = qpsolvers.solve_problem(qp, solver=backend, verbose=False, **options)
    except Exception:  # a reference that fails says nothing: no disproof
        return None
    if solution.x is None or not np.all(np.isfinite(solution.x)):
        return None
    return solution


def _active_set_polish(S: Scaled, x: np.ndarray, rounds: int = 10) -> np.ndarray | None:
    """A primal active-set refinement of ``x``: bounds it touches fixed, the equality
    constrained least-cost rest solved exactly (minimum-norm KKT solution), the worst
    leaver fixed, until the point stays inside; None if it does not."""
    at_lower, at_upper = _active(S, x, 1e-9)
    fixed = at_lower | at_upper
    value = np.where(at_lower, S.lower, np.where(at_upper, S.upper, x))
    for _ in range(rounds):
        free = ~fixed
        k = int(free.sum())
        if k == 0:
            return value
        A_f = S.A[:, free]
        rest = S.b - S.A[:, fixed] @ value[fixed]
        m = S.A.shape[0]
        K = np.block([[np.diag(2.0 * S.cost[free]), A_f.T], [A_f, np.zeros((m, m))]])
        solution = np.linalg.lstsq(K, np.r_[np.zeros(k), rest], rcond=1e-13)[0]
        candidate = value.copy()
        candidate[free] = solution[:k]
        excess = np.maximum(S.lower - candidate, candidate - S.upper)
        if not np.any(excess > 1e-12 * np.maximum(1.0, np.abs(candidate))):
            return np.clip(candidate, S.lower, S.upper)
        worst = int(np.argmax(np.where(free, excess, -np.inf)))
        fixed[worst] = True
        value[worst] = S.lower[worst] if candidate[worst] < S.lower[worst] else S.upper[worst]
    return None


def _solve_reference(problem: AllocationProblem) -> Reference:
    S = Scaled.of(problem)
    U, s, Vt = np.linalg.svd(S.A, full_matrices=False)
    rank = int(np.sum(s > 1e-12 * s[0])) if s.size and s[0] > 0 else 0
    A_r, b_r = s[:rank, None] * Vt[:rank], U[:, :rank].T @ S.b
    best: Reference | None = None
    ys = []
    notes = []
    for backend in REFERENCE_BACKENDS:
        solution = _backend_solution(S, A_r, b_r, backend)
        if solution is None:
            notes.append(f"{backend} found no solution")
            continue
        if rank and solution.y is not None and np.all(np.isfinite(solution.y)):
            ys.append(U[:, :rank] @ solution.y)
        raw = np.clip(solution.x, S.lower, S.upper)
        for x in (raw, _active_set_polish(S, raw)):
            if x is None:
                continue
            for tol, floor in _FITS[:2]:
                ys.append(fitted_multipliers(S, x, tol, floor))
            tau = S.tau(x)
            feasible = bool(problem.residual(tau) <= demand_tolerance(problem, tau))
            objective = problem.objective(tau)
            if best is None or (feasible, -objective) > (best.feasible, -best.objective):
                best = Reference(tau, objective, feasible, note=backend)
    if best is None:
        return Reference(None, math.inf, False, ys, "; ".join(notes))
    best.y = ys
    return best


def demand_tolerance(problem: AllocationProblem, tau: np.ndarray) -> float:
    """The contract's demand tolerance (the problem's own definition when it has one)."""
    method = getattr(problem, "demand_tolerance", None)
    if method is not None:
        return float(method(tau))
    from ..settings import RESIDUAL_TOL

    return RESIDUAL_TOL * problem.demand_scale


@dataclass
class Verdict:
    """What :func:`prove_optimal` found (original units)."""

    proven: bool
    gap: float            # proven upper bound of f(tau) - f*
    allowance: float
    objective: float
    lower_bound: float    # f(tau) - gap
    reference: float      # objective of the feasible reference point (inf: none)
    disproven: bool       # the reference is feasible and cheaper by more than allowance
    multipliers: np.ndarray | None = None  # the best y, original units

    def exact_objective(self, problem: AllocationProblem, tau: np.ndarray) -> float:
        """``f(tau) + y^T (A tau - b)``: to first order, the optimum of the demand as
        given, when ``tau`` is optimal for the demand ``A tau`` it meets (tolerance)."""
        if self.multipliers is None:
            return problem.objective(tau)
        return problem.objective(tau) + float(self.multipliers @ (problem.A @ tau - problem.b))

    def describe(self) -> str:
        return (f"objective {self.objective:.17g}, proven lower bound of the optimum "
                f"{self.lower_bound:.17g} (gap {self.gap:.3g} against allowance "
                f"{self.allowance:.3g}), independent reference optimum {self.reference:.17g}")


def prove_optimal(problem: AllocationProblem, tau: np.ndarray) -> Verdict:
    """Whether ``tau`` is proven within :func:`allowance` of the optimum (module docs).

    ``tau`` should meet the demand and keep the bounds (checked by the caller); the
    lower bound holds whatever it is.
    """
    tau = np.asarray(tau, dtype=float)
    f = problem.objective(tau)
    allowed = allowance(problem, tau)
    if problem.actuators.cost_scale == 0.0:
        return Verdict(True, 0.0, allowed, f, 0.0, 0.0, False, np.zeros(problem.m))
    S = Scaled.of(problem)
    x = S.x(tau)
    best = math.inf
    best_y = None

    def consider(y: np.ndarray) -> bool:
        nonlocal best, best_y
        for candidate in (y, _without_free_slopes(S, x, y, 1e-9)):
            gap = dual_gap(S, x, candidate) * S.objective_unit
            if gap < best:
                best, best_y = gap, candidate
        return best <= allowed

    proven = consider(np.zeros(problem.m))
    for tol, floor in _FITS:
        if proven:
            break
        proven = consider(fitted_multipliers(S, x, tol, floor))
    reference = None
    if not proven:
        reference = reference_optimum(problem)
        proven = any(consider(y) for y in reference.y)
    if not proven and best_y is not None and math.isfinite(best):
        proven = consider(_dual_newton(S, x, best_y))
    if reference is None:
        ref_objective = math.nan  # not computed: the proof did not need it
        disproven = False
    else:
        ref_objective = reference.objective if reference.feasible else math.inf
        disproven = bool(not proven and reference.feasible and ref_objective < f - allowed)
    y = None if best_y is None else S.y_original(best_y)
    return Verdict(bool(proven), best, allowed, f, f - best, ref_objective, disproven, y)
