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

# A feasible-problem solver: returns tau or None (failed), and details for ``info``.
FeasibleSolve = Callable[[AllocationProblem], tuple[np.ndarray | None, dict]]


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
    """
    if tau is None or tau.shape != (problem.n,) or not np.isfinite(tau).all():
        return None
    residual = problem.residual(tau)
    violation = problem.bound_violation(tau)
    if demand_met(problem, residual) and within_bounds(problem, violation):
        return Outcome(tau, Status.OPTIMAL, info, residual, violation)
    return None


def is_solution(problem: AllocationProblem, tau: np.ndarray | None) -> bool:
    """Whether ``tau`` is finite, meets the demand and keeps the bounds (tolerances)."""
    return optimal(problem, tau, {}) is not None


def recover(problem: AllocationProblem, solve: FeasibleSolve, info: dict) -> Outcome:
    """What to do when the direct solve did not return a solution.

    Decides between an unreachable demand (two stages, INFEASIBLE), a rank-deficient
    ``A`` (solve the row-reduced problem, OPTIMAL) and a solver failure on a reachable
    demand (FAILED, with the bounded least-squares ``tau``, which meets the demand).
    """
    least_squares = bounded_least_squares(problem)
    least_residual = problem.residual(least_squares)
    if not demand_met(problem, least_residual):
        reachable = problem.with_demand(problem.A @ least_squares)
        tau, details = _solve_reduced(reachable, solve)
        stage_two = is_solution(reachable, tau)
        info.update(details, stage="two-stage", least_residual=least_residual,
                    stage_two="solved" if stage_two else "failed, bounded least squares kept")
        return Outcome(tau if stage_two else least_squares, Status.INFEASIBLE, info)
    tau, details = _solve_reduced(problem, solve)
    info.update(details)
    outcome = optimal(problem, tau, info)
    if outcome is not None:
        return outcome
    info.setdefault("error", "solver returned no solution on a reachable demand")
    info["fallback"] = "bounded least squares"
    return Outcome(least_squares, Status.FAILED, info)


def _solve_reduced(problem: AllocationProblem, solve: FeasibleSolve):
    reduced = row_reduced(problem)
    if reduced is None:
        return solve(problem)
    tau, details = solve(reduced)
    details["row_reduced"] = f"rank {reduced.m} of {problem.m} rows"
    return tau, details


def solve_exact(problem: AllocationProblem, solve: FeasibleSolve) -> Outcome:
    """Solve directly, and :func:`recover` if that gives no solution."""
    tau, info = solve(problem)
    outcome = optimal(problem, tau, info)
    return outcome if outcome is not None else recover(problem, solve, info)
