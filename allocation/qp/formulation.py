"""What every exact allocator shares: the tie-break, the certificate, the scaled
reformulation, the polish and the two-stage handling of unreachable demand.

Tie-break
    The cost ``sum c_i tau_i^2`` is only positive semidefinite when some ``c_i = 0``
    (the paper gives the vehicle no cost), so its minimiser need not be unique. Exact
    solvers first minimise ``sum c'_i tau_i^2`` with the actuator set's
    ``tie_break_cost``: ``c'_i = c_i`` where ``c_i > 0`` and ``eps * max(c)`` where
    ``c_i = 0`` (``eps = tie_break.relative_weight`` in ``data/defaults.toml``, 1e-9):
    among the minimisers of the true cost, the one with the least squared zero-cost
    effort. When the costs span many decades that weight can exceed the cheapest real
    cost and move the optimum; the certificate then fails and the scaled
    reformulation below gives the zero-cost actuators ``eps`` times the cheapest
    positive cost in its units instead. The reported objective is always the
    unregularised one.

Certificate
    Nothing is OPTIMAL on a solver's word: the result must meet the demand, keep the
    bounds and have a duality gap (:mod:`allocation.qp.certificate`) of at most 1e-7
    relative, proven with the solver's multipliers or with multipliers fitted here.
    A feasible result that cannot be certified is SUBOPTIMAL with
    ``info["uncertified"]``.

Scaled reformulation (when the direct solve is not certified)
    An exact change of the problem that keeps the solvers' tolerances meaningful:
    dead actuators (``lower == upper``) are fixed and moved into ``b``, zero columns
    get the point of their box nearest 0, columns of ``A`` are scaled to unit norm,
    the demand to unit size, the rows to unit norm (zero rows with zero demand are
    dropped), the cost to a largest entry of 1; dependent rows are reduced to an
    equivalent full-row-rank set (:func:`row_reduced`).

Proximal refinement
    When the tie-break itself keeps the result from the optimum (zero-cost efforts that
    must be large: weak columns, cancelling actuators), proximal-point rounds re-solve
    in the zero-cost efforts' offsets from the last round, so that the pull shrinks
    every round (:func:`proximal_refinement`).

Active-set polish
    An approximate optimum (an interior-point result, or one a backend flagged as
    inaccurate) is polished by fixing the bounds it touches and solving the remaining
    equality-constrained QP in closed form, one active-set change per round.

Unreachable demand (two stages, as QCAT's ``sls_alloc``)
    Stage 1, by the problem's demand policy
    (:attr:`~allocation.problem.AllocationProblem.demand_policy`):
    ``"least_residual"``: ``tau_1 = argmin ||D (A tau - b)||`` over the bounds, ``D``
    the ``demand_weights`` (BVLS, see :func:`allocation.base.bounded_least_squares`);
    its ``A tau_1`` is unique (the projection of ``b`` on the attainable set in the
    ``D`` norm). ``"direction"``: the largest ``alpha`` with ``alpha b`` attainable and a
    point ``tau_1`` reaching it (one LP, :func:`allocation.attainable.demand_scale`);
    when no multiple ``alpha`` in ``[0, 1]`` is attainable (held actuators whose effort
    the others cannot cancel), the least residual instead.
    Stage 2: the least-cost ``tau`` with ``A tau = A tau_1`` within the bounds, solved
    and certified as above; if stage 2 fails, ``tau_1`` is returned. Status INFEASIBLE
    either way; ``info["stage_two"]`` says which, ``info["demand_scale"]`` is ``alpha``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..attainable import Unattainable, demand_scale
from ..base import Outcome, bounded_least_squares, demand_met, norms, within_bounds
from ..problem import AllocationProblem
from ..result import Status
from ..settings import TIE_BREAK_WEIGHT
from .certificate import certifies

# A solver of one problem from an optional starting point: returns tau or None (failed)
# and details for ``info``; ``details["y"]``, when present, holds its equality
# multipliers in the convention ``2 c' tau + A^T y + z = 0``.
FeasibleSolve = Callable[[AllocationProblem, np.ndarray | None], tuple[np.ndarray | None, dict]]


def tie_break_cost(problem: AllocationProblem) -> np.ndarray:
    """The strictly positive cost ``c'`` exact solvers minimise first (module docs)."""
    return problem.actuators.tie_break_cost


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
    return problem.actuators.problem(A, U[:, :rank].T @ problem.b, problem.lower,
                                     problem.upper)


def is_feasible(problem: AllocationProblem, tau: np.ndarray | None) -> bool:
    """Whether ``tau`` is finite, meets the demand and keeps the bounds (tolerances)."""
    if tau is None or tau.shape != (problem.n,):
        return False
    # A NaN or inf in tau makes the residual NaN, which fails the demand check.
    return demand_met(problem, problem.residual(tau), tau) and \
        within_bounds(problem, problem.bound_violation(tau))


def optimal(problem: AllocationProblem, tau: np.ndarray | None, info: dict,
            y: np.ndarray | None = None) -> Outcome | None:
    """An OPTIMAL outcome if ``tau`` is feasible and certified (``y``, else fitted
    multipliers); else None. ``tau`` is first projected onto the box (solvers keep
    bounds to their own tolerance; the demand is checked after the projection), so an
    exact result never leaves the bounds, not even by round-off."""
    if tau is not None:
        tau = np.clip(tau, problem.lower, problem.upper)
    if not is_feasible(problem, tau) or not certifies(problem, tau, y):
        return None
    return Outcome(tau, Status.OPTIMAL, info, proven=True)


def polish(problem: AllocationProblem, tau: np.ndarray | None, active_tol: float = 1e-6,
           rounds: int | None = None) -> np.ndarray | None:
    """The active-set polish of an approximate optimum ``tau`` (module docs), or None.

    Minimises ``sum c'_i tau_i^2`` (the tie-break cost, strictly positive).
    Bounds within ``active_tol * max(1, |bound|)`` of ``tau`` start as active; each
    round solves the equality-constrained QP on the free components, then fixes the
    free component that left its bounds the most or, if none did, frees the fixed one
    whose multiplier has the most wrong sign; at most ``rounds`` rounds (default
    ``2 n``). It returns only a feasible KKT point of that cost.
    """
    if tau is None or tau.shape != (problem.n,) or not np.isfinite(tau).all():
        return None
    lower, upper = problem.lower, problem.upper
    with np.errstate(invalid="ignore"):  # infinite bounds give NaN margins: never active
        at_lower = tau <= lower + active_tol * np.maximum(1.0, np.abs(lower))
        at_upper = (tau >= upper - active_tol * np.maximum(1.0, np.abs(upper))) & ~at_lower
    at_lower |= problem.fixed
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
        slack = 1e-9 * max(1e-300, float(np.abs(2.0 * cost * polished).max()),
                           float(np.abs(problem.A.T @ multipliers).max()))
        if np.abs(gradient[free]).max(initial=0.0) > slack:
            return None  # too few free components to balance the gradient: not a KKT point
        # One change per round, the largest first (as an active-set method): fixing
        # every violated component at once can fix one that the optimum leaves free.
        wrong_sign = np.where(at_upper, gradient, 0.0) - np.where(at_lower, gradient, 0.0)
        wrong_sign[problem.fixed] = 0.0
        excess = np.where(free, np.maximum(polished - upper, lower - polished), 0.0)
        if excess.max() > 0.0:
            worst = int(excess.argmax())
            at_lower[worst], at_upper[worst] = polished[worst] < lower[worst], \
                polished[worst] > upper[worst]
        elif wrong_sign.max() > slack:
            worst = int(wrong_sign.argmax())
            at_lower[worst] = at_upper[worst] = False
        else:
            return polished if is_feasible(problem, polished) else None
    return None


def primal_active_set(problem: AllocationProblem, start: np.ndarray,
                      iterations: int | None = None) -> np.ndarray | None:
    """The textbook primal active-set method from a feasible ``start``, or None.

    Minimises ``sum c'_i tau_i^2`` (the tie-break cost, strictly positive) subject to
    ``A tau = b`` and the bounds. Every iterate stays feasible: the working set holds
    bounds at their values; each iteration moves towards the equality-constrained
    optimum of the free components (a weighted least-squares solve) as far as the
    bounds allow, adding the blocking bound, or, at that optimum, drops the bound with
    the most wrong-signed multiplier. Finite for a strictly convex QP (barring
    degenerate cycling, cut at ``iterations``, default ``20 n``). This is the recovery
    step when a backend returns nothing usable: the bounded least-squares point is a
    feasible start, and exact linear algebra finishes the job.
    """
    if not is_feasible(problem, start):
        return None
    A, lower, upper = problem.A, problem.lower, problem.upper
    cost = tie_break_cost(problem)
    tau = np.clip(start, lower, upper)
    with np.errstate(invalid="ignore"):
        at_lower = (tau <= lower) | problem.fixed
        at_upper = (tau >= upper) & ~at_lower
    dropped = -1
    for _ in range(20 * problem.n if iterations is None else iterations):
        working = at_lower | at_upper
        free = ~working
        target = tau.copy()
        if free.any():
            root = 1.0 / np.sqrt(cost[free])
            demand = problem.b - A[:, working] @ tau[working]
            target[free] = root * np.linalg.lstsq(A[:, free] * root, demand, rcond=None)[0]
        step = target - tau
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(step < 0, (lower - tau) / step, np.where(step > 0,
                            (upper - tau) / step, np.inf))
        room[working] = np.inf
        blocking = int(room.argmin())
        if blocking == dropped and room[blocking] <= 1e-12:
            # The bound just dropped blocks at once: its multiplier's wrong sign was
            # round-off. Dropping it again would cycle; this is the point to certify.
            return tau if is_feasible(problem, tau) else None
        dropped = -1
        if room[blocking] < 1.0:  # a bound blocks the step: go to it and hold it
            tau = tau + room[blocking] * step
            if step[blocking] < 0:
                tau[blocking], at_lower[blocking] = lower[blocking], True
            else:
                tau[blocking], at_upper[blocking] = upper[blocking], True
            continue
        # At the optimum of the working set (the full step): the bounds' multipliers
        # decide. 2 c' tau + A^T y + z = 0, z > 0 only at an upper bound, < 0 at a lower.
        tau = target
        multipliers = np.zeros(problem.m)
        if free.any():
            multipliers = np.linalg.lstsq(A[:, free].T, -2.0 * cost[free] * tau[free],
                                          rcond=None)[0]
        z = -(2.0 * cost * tau + A.T @ multipliers)
        wrong = np.where(at_upper, -z, 0.0) + np.where(at_lower, z, 0.0)
        wrong[problem.fixed] = 0.0
        worst = int(wrong.argmax())
        scale = max(1e-300, float(np.abs(2.0 * cost * tau).max()),
                    float(np.abs(A.T @ multipliers).max()))
        if wrong[worst] <= 1e-10 * scale:
            return tau if is_feasible(problem, tau) else None
        at_lower[worst] = at_upper[worst] = False
        dropped = worst
    return None


@dataclass(frozen=True)
class Scaled:
    """The scaled reformulation of a problem (module docs) and the maps back.

    ``problem`` has variables ``x`` for the kept actuators ``kept`` (neither dead nor
    with a zero column): ``tau[kept] = x * tau_scale``; its cost is strictly positive
    (the tie-break is already in it). ``unreachable`` is True when a zero row carries
    a demand that no actuator can meet (then ``problem`` is None).
    """

    problem: AllocationProblem | None
    kept: np.ndarray
    tau_scale: np.ndarray
    base_tau: np.ndarray          # tau of the removed actuators (kept entries 0)
    rows: np.ndarray              # rows of the original problem kept
    row_scale: np.ndarray         # row r of problem.A = row_scale * (rows of A_kept D)
    multiplier_scale: float       # y = multiplier_scale * y_scaled / row_scale
    unreachable: bool = False
    zero_cost: np.ndarray | None = None   # kept actuators of zero true cost
    unscalable: bool = False              # scales beyond the float range

    @classmethod
    def of(cls, problem: AllocationProblem) -> Scaled:
        A, lower, upper, cost = problem.A, problem.lower, problem.upper, problem.cost
        column_norms = norms(A)
        kept = ~problem.fixed & (column_norms > 0)
        base = np.where(problem.fixed, lower, np.clip(0.0, lower, upper))
        base[kept] = 0.0
        demand = problem.b - A @ base
        column = 1.0 / column_norms[kept]
        D = A[:, kept] * column
        row_norms = norms(D, axis=1)
        rows = row_norms > 0
        empty = np.zeros(0)
        if np.any(np.abs(demand[~rows]) > 0) and not demand_met(
                problem, float(np.abs(demand[~rows]).max(initial=0.0)), base):
            return cls(None, kept, empty, base, rows, empty, 1.0, True)
        if not kept.any() or not rows.any():
            return cls(None, kept, empty, base, rows, empty, 1.0, False)
        size = float(np.abs(demand[rows]).max(initial=0.0))
        beta = size if size > 0 else 1.0
        tau_scale = beta * column
        A_s = D[rows] / row_norms[rows, None]
        b_s = demand[rows] / (beta * row_norms[rows])
        h = cost[kept] * tau_scale**2
        positive = h > 0
        top = float(h.max()) if positive.any() else 1.0
        h = h / top
        floor = TIE_BREAK_WEIGHT * (float(h[positive].min()) if positive.any() else 1.0)
        h = np.where(positive, h, floor) if positive.any() else np.ones_like(h)
        if not (np.isfinite(h).all() and np.isfinite(tau_scale).all() and h.min() > 0):
            # Scales beyond the float range (columns 1e400 apart): no reformulation.
            return cls(None, kept, empty, base, rows, empty, 1.0, False, None, True)
        scaled = AllocationProblem(A_s, b_s, h, lower[kept] / tau_scale,
                                   upper[kept] / tau_scale)
        return cls(scaled, kept, tau_scale, base, rows, row_norms[rows],
                   top / beta if positive.any() else 0.0, zero_cost=~positive)

    def tau(self, x: np.ndarray | None) -> np.ndarray | None:
        """The original problem's ``tau`` of the scaled solution ``x`` (None stays None)."""
        if x is None:
            return None
        tau = self.base_tau.copy()
        tau[self.kept] = x * self.tau_scale
        return tau

    def y(self, y_scaled: np.ndarray | None, m: int) -> np.ndarray | None:
        """The original equality multipliers of the scaled problem's (None stays None)."""
        if y_scaled is None or self.multiplier_scale == 0.0:
            return None
        y = np.zeros(m)
        y[self.rows] = self.multiplier_scale * np.asarray(y_scaled) / self.row_scale
        return y


def _solve_reduced(problem: AllocationProblem, solve: FeasibleSolve,
                   start: np.ndarray | None):
    """``solve`` on ``problem``, row-reduced when ``A`` is rank-deficient (the
    multipliers of a reduced problem are dropped: they belong to other rows)."""
    reduced = row_reduced(problem)
    if reduced is None:
        return solve(problem, start)
    tau, details = solve(reduced, start)
    details.pop("y", None)
    details["row_reduced"] = f"rank {reduced.m} of {problem.m} rows"
    return tau, details


def solve_scaled(problem: AllocationProblem, solve: FeasibleSolve,
                 start: np.ndarray | None = None, scaled: Scaled | None = None
                 ) -> tuple[Outcome | None, np.ndarray | None]:
    """Solve the scaled reformulation: (an OPTIMAL outcome or None, the best feasible
    uncertified ``tau`` or None). ``start`` is a ``tau`` of the original problem;
    ``scaled`` its :meth:`Scaled.of`, when the caller already has it."""
    scaled = Scaled.of(problem) if scaled is None else scaled
    info: dict = {"path": "scaled"}
    if scaled.unreachable or scaled.unscalable:
        return None, None
    if scaled.problem is None:  # nothing left to choose: the removed actuators decide
        tau = scaled.tau(np.zeros(0))
        return optimal(problem, tau, info), tau if is_feasible(problem, tau) else None
    x_start = None if start is None else start[scaled.kept] / scaled.tau_scale
    x, details = _solve_reduced(scaled.problem, solve, x_start)
    info.update(details)
    y = scaled.y(info.pop("y", None), problem.m)
    tau = scaled.tau(x)
    outcome = optimal(problem, tau, info, y)
    if outcome is not None:
        return outcome, None
    feasible = tau if is_feasible(problem, tau) else None
    for origin, guess in (("solver", x), ("start", x_start)):
        polished = polish(scaled.problem, guess, rounds=4 * scaled.problem.n)
        outcome = optimal(problem, scaled.tau(polished), info | {"polished": origin})
        if outcome is not None:
            return outcome, None
        if feasible is None and is_feasible(problem, scaled.tau(polished)):
            feasible = scaled.tau(polished)
    if feasible is not None and scaled.zero_cost.any():
        outcome, better = proximal_refinement(problem, scaled, solve,
                                              feasible[scaled.kept] / scaled.tau_scale, info)
        if outcome is not None:
            return outcome, None
        if better is not None and problem.objective(better) < problem.objective(feasible):
            feasible = better
    return None, feasible


def proximal_refinement(problem: AllocationProblem, scaled: Scaled, solve: FeasibleSolve,
                        x: np.ndarray, info: dict, rounds: int = 40):
    """Undo the tie-break's pull on the zero-cost actuators (module docs): proximal
    point iterations on the scaled problem (an OPTIMAL outcome or None, the last
    feasible ``tau`` or None).

    The tie-break ``eps x_i^2`` keeps zero-cost efforts near 0; when the optimum needs
    them large (a weak actuator, or cancelling ones) that costs more than the cheapest
    real effort and the result is not optimal. Round ``k`` solves the same problem in
    the zero-cost efforts' offsets from round ``k - 1`` (``x_i = x_i^(k-1) + delta_i``,
    tie-break on ``delta``: an allocation problem again, bounds and demand shifted),
    so the pull shrinks every round; certified as soon as it is optimal.
    """
    target = scaled.problem
    zero = scaled.zero_cost
    last = None
    for k in range(1, rounds + 1):
        shift = np.where(zero, x, 0.0)
        shifted = target.actuators.problem(target.A, target.b - target.A @ shift,
                                           target.lower - shift, target.upper - shift)
        delta, _ = _solve_reduced(shifted, solve, None)
        if delta is None:
            return None, last
        x = np.clip(shift + delta, target.lower, target.upper)
        tau = scaled.tau(x)
        if not is_feasible(problem, tau):
            return None, last
        last = tau
        if k % 4 == 0 or k == rounds:  # the certificate costs more than a round
            outcome = optimal(problem, tau, info | {"proximal_rounds": k})
            if outcome is not None:
                return outcome, None
    return None, last


def solve_exact(problem: AllocationProblem, solve: FeasibleSolve,
                warm_start: np.ndarray | None = None) -> Outcome:
    """The whole exact pipeline around one solver (module docs).

    1. ``solve`` on the problem as given (row-reduced when ``A`` is rank-deficient),
       certified: OPTIMAL.
    2. Otherwise the scaled reformulation, then the polish: OPTIMAL when certified.
    3. Otherwise the bounded least-squares point decides: an unreachable demand goes to
       the two stages (INFEASIBLE); a reachable one is restarted from it (scaled) and
       polished; if still not certified, the best feasible point found is returned
       SUBOPTIMAL with ``info["uncertified"]``.
    """
    tau, info = _solve_reduced(problem, solve, warm_start)
    outcome = optimal(problem, tau, info, info.pop("y", None))
    if outcome is not None:
        return outcome
    return recover(problem, solve, info, tau if is_feasible(problem, tau) else None)


def recover(problem: AllocationProblem, solve: FeasibleSolve, info: dict,
            feasible: np.ndarray | None = None) -> Outcome:
    """Steps 2-3 of :func:`solve_exact`, after a direct solve that was not certified
    (``feasible``: its result when it met the demand and bounds)."""
    info.pop("y", None)
    scaled = Scaled.of(problem)  # one reformulation for every attempt below
    outcome, candidate = solve_scaled(problem, solve, scaled=scaled)
    if outcome is not None:
        outcome.info.update(direct=info)
        return outcome
    feasible = feasible if feasible is not None else candidate
    least_squares = bounded_least_squares(problem)
    least_residual = problem.residual(least_squares)
    if not demand_met(problem, least_residual, least_squares):
        return two_stage(problem, solve, info, least_squares, least_residual)
    outcome, candidate = solve_scaled(problem, solve, least_squares, scaled)
    if outcome is not None:
        outcome.info.update(direct=info, restarted="from bounded least squares")
        return outcome
    if scaled.problem is not None and not scaled.unscalable:
        x = primal_active_set(scaled.problem, least_squares[scaled.kept] / scaled.tau_scale)
        outcome = optimal(problem, scaled.tau(x),
                          info | {"active_set": "primal, from bounded least squares"})
        if outcome is not None:
            return outcome
    feasible = feasible if feasible is not None else candidate
    if feasible is None or problem.objective(least_squares) < problem.objective(feasible):
        feasible = least_squares
        info["fallback"] = "bounded least squares"
    info["uncertified"] = "no solution of this solver could be proven optimal"
    return Outcome(feasible, Status.SUBOPTIMAL, info)


def two_stage(problem: AllocationProblem, solve: FeasibleSolve, info: dict,
              least_squares: np.ndarray, least_residual: float) -> Outcome:
    """The unreachable-demand answer (module docs): INFEASIBLE, the least-cost point of
    the demand policy's stage-1 demand when stage 2 solves, else the stage-1 point
    (``least_squares``: the bounded least squares of the problem, which decided that
    the demand is unreachable)."""
    try:
        alpha, start = demand_scale(problem) if problem.demand_policy == "direction" \
            else (None, None)
    except Unattainable:  # no multiple of b is: the least residual instead (documented)
        alpha = None
        info["demand_scale"] = "unattainable: least residual instead"
    if alpha is not None:
        least_squares = start
        reachable = problem.with_policy().with_demand(alpha * problem.b)
        least_residual = problem.residual(least_squares)
        info["demand_scale"] = alpha
    else:
        reachable = problem.with_policy().with_demand(problem.A @ least_squares)
    tau, details = _solve_reduced(reachable, solve, least_squares)
    details.pop("y", None)
    info.update(details, stage="two-stage", least_residual=least_residual)
    outcome = optimal(reachable, tau, info)
    if outcome is None:
        outcome, candidate = solve_scaled(reachable, solve, least_squares)
        tau = candidate if outcome is None else outcome.tau
    if outcome is not None:
        info["stage_two"] = "solved, certified"
        return Outcome(outcome.tau, Status.INFEASIBLE, info, proven=True)
    if is_feasible(reachable, tau) and reachable.objective(tau) <= \
            reachable.objective(least_squares):
        info["stage_two"] = "solved, not certified"
        return Outcome(tau, Status.INFEASIBLE, info, proven=True)
    info["stage_two"] = "failed, bounded least squares kept"
    return Outcome(least_squares, Status.INFEASIBLE, info, proven=True)
