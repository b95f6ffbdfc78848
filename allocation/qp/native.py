"""``qp``: the fast exact default, a compiled active-set method with DAQP behind it.

Fast path: :mod:`allocation.qp.boxqp`, a dual Newton (active-set) method specialised to
this problem class (diagonal cost ``c'``, the tie-break cost of
:mod:`~allocation.qp.formulation`; box bounds; a few equality rows), compiled, with the
duality-gap certificate of :mod:`allocation.qp.certificate` in the same call: OPTIMAL
only when that gap proves it, for the true cost. An unreachable demand (the dual
unbounded, or the method not finished) under the default demand policy goes to the
compiled two stages (:func:`~allocation.qp.boxqp.least_residual_two_stage`: a bounded
least squares whose optimality and the demand's unreachability are proven by the
same kind of gap, then the least-cost point of what it reaches, certified): INFEASIBLE.

Everything else (a result not certified, the ``direction`` policy, a demand the bounded
least squares meets after all) goes to DAQP, the independent solver behind it:
DAQP's native API ``daqp.solve(H, f, A, bupper, blower, sense)`` with ``H = 2
diag(c')``, the bounds as DAQP's simple bounds and the demand as equality rows, through
one ``daqp.Model`` workspace per problem shape. Every DAQP result is checked (demand,
bounds, certificate); otherwise :func:`~allocation.qp.formulation.recover` handles an
unreachable demand (two stages), a rank-deficient ``A`` (row reduction) or a failure
(bounded least squares, FAILED), and a Clarabel rescue follows.
"""

from __future__ import annotations

from time import perf_counter

import daqp
import numpy as np

from ..base import NUMERICAL_ERRORS, Allocator, AllocatorTags, Outcome
from ..dense import entry_point
from ..problem import AllocationProblem
from ..result import Allocation, Status, make_allocation
from ..settings import RESIDUAL_TOL, TIE_BREAK_WEIGHT, solver_settings
from .boxqp import (
    CERTIFIED,
    CONVERGED,
    SOLVED,
    compile_kernels,
    ensure_fresh,
    least_residual_two_stage,
    solve_certified,
)
from .certificate import certifies
from .formulation import recover, tie_break_cost
from .kkt import clip_certify_measure

_EQUALITY = 5  # DAQP's sense flag of an equality row
_SENSE: dict[tuple[int, int], np.ndarray] = {}  # per (n, m): bounds, then equality rows
_ONES: dict[int, np.ndarray] = {}  # read-only unit demand weights per m (one kernel type)
# The compiled entry points of boxqp's kernels for an AllocationProblem's arrays (C-ordered,
# read-only float64; outputs writable), resolved on first use: numba's dispatch, which
# resolves the argument types on every call, costs more than the solve of the UVMS problem.
_KERNEL: list = [None, None]  # solve_certified, least_residual_two_stage


def _unit_weights(m: int) -> np.ndarray:
    weights = _ONES.get(m)
    if weights is None:
        weights = _ONES[m] = np.ones(m)
        weights.setflags(write=False)
    return weights


def solve_daqp(problem: AllocationProblem, warm_start: np.ndarray | None = None,
               **settings) -> tuple[np.ndarray | None, dict]:
    """One call of DAQP's native API on ``problem`` (module docs); ``tau`` is None unless
    DAQP reports success (exit flag 1)."""
    n, m = problem.n, problem.m
    sense = _SENSE.get((n, m))
    if sense is None:
        sense = _SENSE[(n, m)] = np.zeros(n + m, dtype=np.int32)
        sense[n:] = _EQUALITY
    if warm_start is not None:
        settings = settings | {"primal_start": np.array(warm_start, dtype=float)}
    # DAQP writes into its arrays and refuses read-only ones, so it gets fresh copies.
    tau, _, exitflag, details = daqp.solve(
        np.diag(2.0 * tie_break_cost(problem)), np.zeros(n), np.array(problem.A),
        np.concatenate((problem.upper, problem.b)), np.concatenate((problem.lower, problem.b)),
        sense.copy(), **settings)
    info = {"exitflag": exitflag, "iterations": details["iterations"],
            "y": details["lam"][n:]}
    return (tau if exitflag == 1 else None), info


class FastQP(Allocator):
    """The exact allocation QP: the compiled active-set method first, DAQP behind it
    (module docs); ``info["path"]`` says which answered (``"boxqp"``, ``"daqp.Model"``,
    ``"daqp.solve"``, ``"scaled"``, ``"qp:clarabel after daqp was not certified"``).

    The compiled method keeps no state between calls (the same problem gives the same
    ``tau`` bit for bit) and starts every call from zero multipliers; ``warm_start`` is
    ignored. DAQP keeps one ``daqp.Model`` workspace per problem shape ``(n, m)``, the
    interface DAQP recommends for real-time use: set up once, then per call only ``A``
    and the bounds are updated (and ``H`` when the cost changes). Each update passes a
    fresh (empty) working set, but the workspace still keeps state between calls (the
    iteration counts of one problem solved twice differ; its ``tau`` agrees to round-off
    only, up to 2.4e-10 of the largest entry seen), so its results are repeatable to
    round-off, not bit for bit. A warm start from the previous call's active set has
    returned a non-optimal point flagged optimal (see ``tests``): no result is taken on
    a solver's word, the duality-gap certificate decides.
    If the workspace solve fails, a fresh ``daqp.solve`` and then
    :func:`~allocation.qp.formulation.recover` follow; if DAQP still fails on a
    reachable demand (it has been seen to report a degenerate feasible problem
    infeasible), ``qp:clarabel`` (interior point, with the active-set polish) solves it.

    Parameters
    ----------
    **settings
        DAQP settings (``primal_tol``, ``iter_limit``, ...), for the DAQP path behind
        the compiled method.
    """

    name = "qp"
    tags = AllocatorTags(exact=True)

    def __init__(self, **settings) -> None:
        unknown = set(settings) - set(daqp.Model().settings)
        if unknown:
            raise ValueError(f"unknown DAQP setting(s) {sorted(unknown)}; known: "
                             f"{sorted(daqp.Model().settings)}")
        self.settings = solver_settings("daqp") | settings
        self._workspaces: dict[tuple[int, int], _Workspace] = {}
        self._rescue = None
        # Whether a subclass validates its configuration (the base class's hook is empty).
        self._validates = type(self)._validate is not Allocator._validate

    def allocate(self, problem: AllocationProblem,
                 warm_start: np.ndarray | None = None) -> Allocation:
        """:meth:`~allocation.base.Allocator.allocate`. A result the compiled method
        certified (the demand met within its tolerance, the bounds kept exactly, the
        optimum proven by the duality gap for the true cost: what the base class checks of
        an OPTIMAL claim) is returned at once; every other call goes through the base
        class's checks, its time included."""
        start = perf_counter()
        kernel = _KERNEL[0]
        if kernel is None or warm_start is not None or type(problem) is not AllocationProblem:
            return self._timed(self._solve, problem, warm_start)
        if self._validates:
            self._validate(problem)
        actuators = problem.actuators
        tau = np.empty(actuators.n)
        try:
            code, iterations, residual, _, objective = kernel(
                problem.A, problem.b, actuators.cost, problem.lower, problem.upper, tau,
                RESIDUAL_TOL, TIE_BREAK_WEIGHT)
            if code == CERTIFIED:
                info = {"solver": "qp", "path": "boxqp", "iterations": iterations}
                return make_allocation(tau, Status.OPTIMAL, objective, residual, 0.0,
                                       perf_counter() - start, info, problem)
            outcome = None
            if code != CONVERGED and problem.demand_policy == "least_residual":
                outcome = self._two_stage(problem, tau)
        except Exception:  # the base class's path runs it again and reports it
            return self._timed(self._solve, problem, warm_start, start)
        if outcome is not None:  # proven INFEASIBLE, inside the bounds exactly
            return make_allocation(outcome.tau, Status.INFEASIBLE, outcome.objective,
                                   outcome.residual, 0.0, perf_counter() - start,
                                   outcome.info, problem)
        return self._timed(self._solve_daqp, problem, warm_start, start)

    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        actuators = problem.actuators
        tau = np.empty(actuators.n)
        args = (problem.A, problem.b, actuators.cost, problem.lower, problem.upper, tau,
                RESIDUAL_TOL, TIE_BREAK_WEIGHT)
        kernel = _KERNEL[0]
        if kernel is None or type(problem) is not AllocationProblem:
            kernel = solve_certified
            if type(problem) is AllocationProblem:  # every array C-ordered, read-only
                ensure_fresh()
                _KERNEL[0] = entry_point(solve_certified, *args)
        code, iterations, residual, tolerance, objective = kernel(*args)
        if code == CERTIFIED:
            return Outcome(tau, Status.OPTIMAL, {"solver": "qp", "path": "boxqp",
                                                 "iterations": iterations},
                           residual, 0.0, objective, tolerance, True)
        return self._after_kernel(code, tau, problem, warm_start)

    def _after_kernel(self, code: int, tau: np.ndarray, problem: AllocationProblem,
                      warm_start: np.ndarray | None) -> Outcome:
        """What follows a compiled solve that certified nothing (``code``, its last point
        ``tau``): the compiled two stages when the demand looks unreachable, else DAQP."""
        if code != CONVERGED and problem.demand_policy == "least_residual":
            outcome = self._two_stage(problem, tau)
            if outcome is not None:
                return outcome
        return self._solve_daqp(problem, warm_start)

    def _two_stage(self, problem: AllocationProblem, tau: np.ndarray) -> Outcome | None:
        """The compiled two stages from the dual method's last point ``tau`` (overwritten),
        or None when they do not prove the demand unreachable and certify stage two."""
        weights = problem.demand_weights
        if weights is None:
            weights = _unit_weights(problem.m)
        args = (problem.A, problem.b, weights, problem.actuators.cost, problem.lower,
                problem.upper, tau, RESIDUAL_TOL, TIE_BREAK_WEIGHT)
        kernel = _KERNEL[1]
        if kernel is None or type(problem) is not AllocationProblem:
            kernel = least_residual_two_stage
            if type(problem) is AllocationProblem:
                ensure_fresh()
                _KERNEL[1] = entry_point(least_residual_two_stage, *args)
        code, least, residual, _, objective = kernel(*args)
        if code != SOLVED:
            return None
        info = {"solver": "qp", "path": "boxqp", "stage": "two-stage",
                "least_residual": least, "stage_two": "solved, certified"}
        return Outcome(tau, Status.INFEASIBLE, info, residual, 0.0, objective, None, True)

    def _solve_daqp(self, problem: AllocationProblem,
                    warm_start: np.ndarray | None) -> Outcome:
        """DAQP's workspace, then :func:`~allocation.qp.formulation.recover`, then the
        Clarabel rescue (the class docs)."""
        tau, info = self._workspace(problem).solve(problem)
        if tau is None:
            tau, info = self._daqp(problem, None)
        y = info.pop("y", None)
        if tau is not None:
            # DAQP keeps inactive bounds to its primal tolerance only; projecting onto
            # the box makes the bounds exact (a change within that tolerance), and the
            # residual check proves the demand still met. DAQP's flag is not trusted
            # alone: its multipliers must prove the point optimal for the true cost (a
            # duality gap), all in one compiled pass.
            residual, scale, objective, proven = clip_certify_measure(
                problem.A, problem.b, problem.cost, tau, y, problem.lower, problem.upper)
            tolerance = RESIDUAL_TOL * scale
            if residual <= tolerance:
                if proven or certifies(problem, tau, y):
                    return Outcome(tau, Status.OPTIMAL, info, residual, 0.0, objective,
                                   tolerance, True)
            else:
                tau = None
        outcome = recover(problem, self._daqp, info, tau)
        if outcome.status is Status.OPTIMAL or outcome.status is Status.INFEASIBLE:
            return outcome
        if self._rescue is None:
            from .qpsolvers_backend import QpsolversAllocator

            self._rescue = QpsolversAllocator("clarabel")
        rescued = self._rescue._solve(problem, warm_start)
        if rescued.status is Status.OPTIMAL or (
                rescued.status is Status.SUBOPTIMAL
                and problem.objective(rescued.tau) < problem.objective(outcome.tau)):
            rescued.info.update(path="qp:clarabel after daqp was not certified", daqp=info)
            return rescued
        return outcome

    def warm_up(self) -> None:
        """:meth:`~allocation.base.Allocator.warm_up` (the compiled method and its two
        stages, which answer its two allocations), then DAQP's path behind them on the
        same problems (its workspace, the recovery's bounded least squares and scaled
        reformulation), so that a first fallback is not late either; state restored."""
        compile_kernels(RESIDUAL_TOL, TIE_BREAK_WEIGHT)
        super().warm_up()
        workspaces, rescue = dict(self._workspaces), self._rescue
        problem = AllocationProblem([[1.0, 1.0, 0.5]], [1.5], [0.0, 1.0, 1.0],
                                    [-1.0, -1.0, 0.0], [1.0, 0.25, 1.0])
        for demand in (problem.b, [10.0]):
            try:
                self._solve_daqp(problem.with_demand(demand), None)
            except (ValueError, *NUMERICAL_ERRORS):
                pass
        self._workspaces, self._rescue = workspaces, rescue

    def _workspace(self, problem: AllocationProblem) -> _Workspace:
        key = (problem.n, problem.m)
        workspace = self._workspaces.get(key)
        if workspace is None:
            workspace = self._workspaces[key] = _Workspace(self.settings)
        return workspace

    def _daqp(self, problem: AllocationProblem, warm_start: np.ndarray | None):
        tau, info = solve_daqp(problem, warm_start, **self.settings)
        info.update(solver=self.name, path="daqp.solve")
        return tau, info


class _Workspace:
    """A ``daqp.Model`` for one problem shape and the arrays it was last given.

    The arrays are kept referenced until the next update, whatever DAQP does with them.
    """

    def __init__(self, settings: dict) -> None:
        self.settings = settings
        self.model: daqp.Model | None = None
        self.cost: np.ndarray | None = None
        self.cost_bytes = b""  # comparing bytes is several times cheaper than array_equal
        self.arrays: tuple = ()

    def solve(self, problem: AllocationProblem) -> tuple[np.ndarray | None, dict]:
        n, m = problem.n, problem.m
        cost = tie_break_cost(problem)
        A = np.array(problem.A)
        upper = np.concatenate((problem.upper, problem.b))
        lower = np.concatenate((problem.lower, problem.b))
        if self.model is None:
            sense = np.zeros(n + m, dtype=np.int32)
            sense[n:] = _EQUALITY
            H = np.diag(2.0 * cost)
            self.model = daqp.Model()
            if self.settings:
                self.model.settings = self.settings
            status, _ = self.model.setup(H, np.zeros(n), A, upper, lower, sense)
            self.cost, self.cost_bytes = cost, cost.tobytes()
            self.arrays = (H, A, upper, lower, sense)
        else:
            # A fresh sense array: an empty working set. Warm-started from the previous one,
            # DAQP 0.11 has returned non-optimal points with exit flag 1 (a bound of the
            # previous problem active where the new one has none).
            sense = self.arrays[4].copy()
            if cost is self.cost or cost.tobytes() == self.cost_bytes:
                status = self.model.update(A=A, bupper=upper, blower=lower, sense=sense)
                self.arrays = (self.arrays[0], A, upper, lower, self.arrays[4], sense)
            else:
                H = np.diag(2.0 * cost)
                status = self.model.update(H=H, A=A, bupper=upper, blower=lower, sense=sense)
                self.cost, self.cost_bytes = cost, cost.tobytes()
                self.arrays = (H, A, upper, lower, self.arrays[4], sense)
        if status < 0:
            self.model = None  # start afresh next time
            return None, {"solver": "qp", "path": "daqp.Model", "exitflag": int(status)}
        tau, _, exitflag, details = self.model.solve()
        info = {"solver": "qp", "path": "daqp.Model", "exitflag": exitflag,
                "iterations": details["iterations"], "y": details["lam"][n:]}
        if exitflag != 1:
            self.model = None  # a failed solve leaves a working set not worth starting from
            return None, info
        return tau, info
