"""What every exact QP allocator shares: the tie-break, the row reduction and the
two-stage handling of unreachable demand.

Tie-break
    The cost ``sum c_i tau_i^2`` is only positive semidefinite when some ``c_i = 0``
    (the paper gives the vehicle no cost), so its minimiser need not be unique. Exact
    solvers minimise ``sum c'_i tau_i^2`` with ``c'_i = c_i`` where ``c_i > 0`` and
    ``c'_i = eps * max(c)`` where ``c_i = 0`` (``eps = tie_break.relative_weight`` in
    ``data/defaults.toml``, 1e-9): among the minimisers of the true cost, the one with
    the least squared zero-cost effort. The true optimum moves by ``O(eps)`` relative
    (measured on the UVMS-shaped benchmark: below 1e-11); the reported objective is
    always the unregularised one.

Active-set polish
    An approximate optimum (an interior-point result, or a solution a backend found but
    flagged as inaccurate) is polished by fixing the bounds it touches and solving the
    remaining equality-constrained QP in closed form; the polished point is used only
    when it keeps the bounds, meets the demand and its bound multipliers have the right
    sign (so it satisfies the KKT conditions exactly, up to round-off).

Unreachable demand (two stages, as QCAT's ``sls_alloc``)
    Stage 1: ``tau_1 = argmin ||A tau - b||`` over the bounds (BVLS, see
    :func:`allocation.base.bounded_least_squares`). Stage 2: the least-cost ``tau``
    with ``A tau = A tau_1`` within the bounds, by the same solver; if stage 2 fails
    numerically (its feasible set is a face of the box), ``tau_1`` is returned. Status
    INFEASIBLE either way.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..base import Outcome, bounded_least_squares, demand_met, within_bounds
from ..problem import AllocationProblem
from ..result import Status
from ..settings import TIE_BREAK_WEIGHT
from .kkt import certify

# A solver of one problem from an optional starting point: returns tau or None (failed),
# and details for ``info``.
FeasibleSolve = Callable[[AllocationProblem, np.ndarray | None], tuple[np.ndarray | None, dict]]


def tie_break_cost(problem: AllocationProblem) -> np.ndarray:
    """The strictly positive cost ``c'`` that exact solvers minimise (module docs).

    Computed once per problem (cached on it), read-only.
    """
    cost = problem._cache.get("tie_break_cost")
    if cost is None:
        top = float(problem.cost.max())
        floor = TIE_BREAK_WEIGHT * (top if top > 0 else 1.0)
        cost = np.where(problem.cost > 0, problem.cost, floor)
        cost.setflags(write=False)
        problem._cache["tie_break_cost"] = cost
    return cost


def row_reduced(problem: AllocationProblem, rcond: float = 1e-10) -> AllocationProblem | None:
    """An equivalent problem with full-row-rank ``A``, or None if ``A`` already has it.

    Rows are replaced by ``diag(s_r) V_r^T`` of the SVD ``A = U S V^T`` and ``b`` by
    ``U_r^T b``: the same solution set whenever ``b`` is in the range of ``A``.
    """
    U, s, Vt = np.linalg.svd(problem.A, full_matrices=False)
    rank = int(np.sum(s > rcond * s[0])) if s.size and s[0] > 0 else 0
    if rank == problem.m or rank == 0:
        return None
    A = s[:rank, None] * Vt[:rank]
    return AllocationProblem(A, U[:, :rank].T @ problem.b, problem.cost, problem.lower,
                             problem.upper, problem.names)


def optimal(problem: AllocationProblem, tau: np.ndarray | None, info: dict) -> Outcome | None:
    """An OPTIMAL outcome if ``tau`` (from a solver that reported success) is finite,
    meets the demand and keeps the bounds to the tolerances; else None.

    Solvers' own success flags are not trusted alone: this is checked on every result.
    A NaN or inf in ``tau`` makes the residual NaN, which fails the demand check.
    """
    if tau is None or tau.shape != (problem.n,):
        return None
    residual = problem.residual(tau)
    violation = problem.bound_violation(tau)
    if demand_met(problem, residual) and within_bounds(problem, violation):
        return Outcome(tau, Status.OPTIMAL, info, residual, violation)
    return None


def polish(problem: AllocationProblem, tau: np.ndarray | None, active_tol: float = 1e-6,
           rounds: int | None = None) -> np.ndarray | None:
    """The active-set polish of an approximate optimum ``tau`` (module docs), or None.

    Bounds within ``active_tol * max(1, |bound|)`` of ``tau`` start as active; each
    round solves the equality-constrained QP on the free components, then fixes the
    free component that left its bounds the most or, if none did, frees the fixed one
    whose multiplier has the most wrong sign; at most ``rounds`` rounds (default
    ``2 n``). It returns only a point that meets the KKT conditions.
    """
    if tau is None or tau.shape != (problem.n,) or not np.isfinite(tau).all():
        return None
    lower, upper = problem.lower, problem.upper
    with np.errstate(invalid="ignore"):  # infinite bounds give NaN margins: never active
        at_lower = tau <= lower + active_tol * np.maximum(1.0, np.abs(lower))
        at_upper = (tau >= upper - active_tol * np.maximum(1.0, np.abs(upper))) & ~at_lower
    cost = tie_break_cost(problem)
    for _ in range(2 * problem.n if rounds is None else rounds):
        fixed = at_lower | at_upper
        free = ~fixed
        polished = np.where(at_lower, lower, np.where(at_upper, upper, tau))
        A_free = problem.A[:, free]
        demand = problem.b - problem.A[:, fixed] @ polished[fixed]
        multipliers = np.zeros(problem.m)
        if free.any():
            root = 1.0 / np.sqrt(cost[free])
            polished[free] = root * np.linalg.lstsq(A_free * root, demand, rcond=None)[0]
            multipliers = np.linalg.lstsq(A_free.T, -2.0 * cost[free] * polished[free],
                                          rcond=None)[0]
        # Stationarity: gradient + mu_upper - mu_lower = 0 with mu >= 0.
        gradient = 2.0 * cost * polished + problem.A.T @ multipliers
        slack = 1e-9 * max(1.0, float(np.abs(gradient).max()))
        if np.abs(gradient[free]).max(initial=0.0) > slack:
            return None  # too few free components to balance the gradient: not a KKT point
        # One change per round, the largest first (as an active-set method): fixing
        # every violated component at once can fix one that the optimum leaves free.
        wrong_sign = np.where(at_upper, gradient, 0.0) - np.where(at_lower, gradient, 0.0)
        excess = np.where(free, np.maximum(polished - upper, lower - polished), 0.0)
        if excess.max() > 0.0:
            worst = int(excess.argmax())
            at_lower[worst], at_upper[worst] = polished[worst] < lower[worst], \
                polished[worst] > upper[worst]
        elif wrong_sign.max() > slack:
            worst = int(wrong_sign.argmax())
            at_lower[worst] = at_upper[worst] = False
        else:
            return polished if is_solution(problem, polished) else None
    return None


CERTIFICATE_TOL = 1e-9  # KKT residual allowed, relative to the gradient's scale


def certified(problem: AllocationProblem, tau: np.ndarray | None, y: np.ndarray | None,
              z_box: np.ndarray | None, tol: float = CERTIFICATE_TOL) -> bool:
    """Whether the backend's multipliers prove ``tau`` optimal (KKT, checked here).

    The convention of qpsolvers and DAQP: ``P tau + A^T y + z_box = 0`` with
    ``z_box > 0`` only at an upper bound and ``< 0`` only at a lower one. The check is
    compiled (:func:`~allocation.qp.kkt.certify`; ``qp`` calls its fused variant).
    """
    if tau is None or y is None or tau.shape != (problem.n,):
        return False
    z_box = np.zeros(problem.n) if z_box is None or np.size(z_box) == 0 else z_box
    # Some backends hand back lists: the compiled check wants float arrays.
    y, z_box = np.asarray(y, dtype=float), np.asarray(z_box, dtype=float)
    return certify(problem.A, problem.b, tie_break_cost(problem), tau, y, z_box,
                   problem.lower, problem.upper, tol, tol * problem.bound_scale) >= 0.0


def is_solution(problem: AllocationProblem, tau: np.ndarray | None) -> bool:
    """Whether ``tau`` is finite, meets the demand and keeps the bounds (tolerances)."""
    return optimal(problem, tau, {}) is not None


def recover(problem: AllocationProblem, solve: FeasibleSolve, info: dict) -> Outcome:
    """What to do when the direct solve did not return a solution.

    Decides between an unreachable demand (two stages, INFEASIBLE), a rank-deficient
    ``A`` or a solver that failed from its default start (solve again, row-reduced when
    ``A`` is rank-deficient, started at the bounded least-squares point: OPTIMAL), and
    a solver failure on a reachable demand (FAILED, with the bounded least-squares
    ``tau``, which meets the demand) unless the active-set polish started from that
    point reaches a KKT point (OPTIMAL, ``info["polished"]`` says so). The restart
    matters in practice: qpsolvers'
    DAQP interface gives equality rows a lower bound of -1e30, from which DAQP 0.11
    reports some feasible problems infeasible; started at a feasible point it solves.
    """
    least_squares = bounded_least_squares(problem)
    least_residual = problem.residual(least_squares)
    if not demand_met(problem, least_residual):
        reachable = problem.with_demand(problem.A @ least_squares)
        tau, details = _solve_reduced(reachable, solve, least_squares)
        stage_two = is_solution(reachable, tau)
        info.update(details, stage="two-stage", least_residual=least_residual,
                    stage_two="solved" if stage_two else "failed, bounded least squares kept")
        return Outcome(tau if stage_two else least_squares, Status.INFEASIBLE, info)
    tau, details = _solve_reduced(problem, solve, least_squares)
    info.update(details, restarted="from bounded least squares")
    outcome = optimal(problem, tau, info)
    if outcome is not None:
        return outcome
    polished = polish(problem, least_squares, rounds=4 * problem.n)
    if polished is not None:
        info["polished"] = "from bounded least squares"
        return Outcome(polished, Status.OPTIMAL, info)
    info.setdefault("error", "solver returned no solution on a reachable demand")
    info["fallback"] = "bounded least squares"
    return Outcome(least_squares, Status.FAILED, info)


def _solve_reduced(problem: AllocationProblem, solve: FeasibleSolve, start: np.ndarray):
    reduced = row_reduced(problem)
    if reduced is None:
        return solve(problem, start)
    tau, details = solve(reduced, start)
    details["row_reduced"] = f"rank {reduced.m} of {problem.m} rows"
    return tau, details


def solve_exact(problem: AllocationProblem, solve: FeasibleSolve) -> Outcome:
    """Solve directly (``solve(problem, None)``, row-reduced when ``A`` is
    rank-deficient), and :func:`recover` if that gives no solution."""
    # Dependent equality rows trip several backends (quadprog has returned non-optimal
    # points from them): solve the equivalent full-row-rank problem when there is one.
    reduced = row_reduced(problem)
    tau, info = solve(problem if reduced is None else reduced, None)
    outcome = optimal(problem, tau, info)
    return outcome if outcome is not None else recover(problem, solve, info)
