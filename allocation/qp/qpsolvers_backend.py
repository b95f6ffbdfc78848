"""``qp:<backend>``: the allocation QP through :mod:`qpsolvers`, any installed backend.

    minimise    1/2 tau^T P tau,   P = 2 diag(c')      (c': tie-break cost, see formulation)
    subject to  A tau = b,  lower <= tau <= upper

A result is accepted as it is when the backend's own multipliers prove it optimal
(:func:`~allocation.qp.formulation.certified`, checked here); otherwise it is polished
(:func:`~allocation.qp.formulation.polish`): the backend identifies the active bounds,
exact linear algebra finishes the job.

Backend settings come from ``data/defaults.toml`` (one table per backend) and can be
overridden by keyword options. OSQP, a first-order method, is run at
``eps_abs = eps_rel = 1e-10`` with polishing: at its defaults (1e-3) about a fifth of
bounded solves break a bound by more than 1e-3.
"""

from __future__ import annotations

import contextlib
import os
import sys
import warnings

import numpy as np
import qpsolvers
from scipy import sparse

from ..base import Allocator, AllocatorTags, Outcome
from ..problem import AllocationProblem
from ..settings import solver_settings
from .certificate import certifies
from .formulation import is_feasible, polish, solve_exact, tie_break_cost
from .native import solve_daqp


def _short_of_bounds(problem: AllocationProblem, tau: np.ndarray,
                     tol: float = 1e-6) -> bool:
    """Whether some component of ``tau`` sits near a bound without being on it (within
    ``tol * max(1, |bound|)``): an interior-point stop, not an active-set point."""
    with np.errstate(invalid="ignore"):  # infinite bounds give NaN margins: never near
        gap_lower = tau - problem.lower
        gap_upper = problem.upper - tau
        near = ((gap_lower > 0) & (gap_lower <= tol * np.maximum(1.0, np.abs(problem.lower)))
                ) | ((gap_upper > 0) & (gap_upper <= tol * np.maximum(1.0, np.abs(problem.upper))))
    return bool(near.any())


@contextlib.contextmanager
def _stdout_closed():
    """The process's standard output (file descriptor 1, which C libraries write to)
    sent to the null device meanwhile."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def qpsolvers_backends() -> list[str]:
    """The qpsolvers backends installed here, sorted."""
    return sorted(qpsolvers.available_solvers)


class QpsolversAllocator(Allocator):
    """The exact allocation QP solved by one qpsolvers backend.

    Parameters
    ----------
    backend : str
        A name of :func:`qpsolvers_backends`.
    **settings
        Backend options, overriding the accuracy defaults of ``data/defaults.toml``.
    """

    tags = AllocatorTags(exact=True)

    def __init__(self, backend: str, **settings) -> None:
        if backend not in qpsolvers.available_solvers:
            raise ValueError(f"unknown or uninstalled qpsolvers backend {backend!r}; "
                             f"available: {', '.join(qpsolvers_backends())}")
        self.backend = backend
        self.name = f"qp:{backend}"
        self.settings = solver_settings(backend) | settings
        self._sparse = backend not in qpsolvers.dense_solvers
        if settings:
            with _stdout_closed():
                self._probe(settings)
        elif backend == "highs":
            # HiGHS prints its banner from C on its first use in the process, whatever
            # `verbose` says: let that use be now, silenced, not the first allocation.
            with _stdout_closed():
                self._solve_from(AllocationProblem([[1.0]], [0.5], [1.0], [0.0], [1.0]), None)

    def _probe(self, settings: dict) -> None:
        """Refuse, now rather than at every allocation, settings the backend rejects."""
        probe = AllocationProblem([[1.0, 1.0]], [1.0], [1.0, 1.0], [-1.0, -1.0], [1.0, 1.0])
        try:
            tau, _ = self._solve_from(probe, None)
        except Exception as exc:
            raise ValueError(f"{self.name}: bad setting(s) {sorted(settings)}: "
                             f"{type(exc).__name__}: {exc}") from None
        if tau is None:
            raise ValueError(f"{self.name}: with setting(s) {sorted(settings)} the backend "
                             "fails a two-variable test problem")

    def warm_up(self) -> None:
        """As :meth:`Allocator.warm_up`, with the process's standard output closed
        meanwhile: HiGHS prints its banner from C on its first use, whatever ``verbose``
        says, and that first use is now."""
        with _stdout_closed():
            super().warm_up()

    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        return solve_exact(problem, self._solve_from, warm_start)

    def _solve_from(self, problem: AllocationProblem, warm_start: np.ndarray | None):
        diagonal = 2.0 * tie_break_cost(problem)
        if self._sparse:
            P = sparse.diags(diagonal, format="csc")
            A = sparse.csc_matrix(problem.A)
        else:
            P, A = np.diag(diagonal), np.array(problem.A)
        lower = upper = None
        if problem.has_bounds:
            lower, upper = np.array(problem.lower), np.array(problem.upper)
        qp = qpsolvers.Problem(P, np.zeros(problem.n), A=A, b=np.array(problem.b),
                               lb=lower, ub=upper)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # qpsolvers warns about conversions, not errors
            solution = qpsolvers.solve_problem(qp, self.backend, initvals=warm_start,
                                               **self.settings)
        info = {"solver": self.name, "found": bool(solution.found)}
        iterations = getattr(solution, "extras", {}).get("iter")
        if iterations is not None:
            info["iterations"] = iterations
        tau = None if solution.x is None else np.asarray(solution.x, dtype=float)
        y = None if solution.y is None else np.asarray(solution.y, dtype=float)
        if not solution.found and self.backend == "daqp":
            # qpsolvers (4.13) gives DAQP's equality rows the lower bound -1e30, from which
            # DAQP 0.11 reports some feasible problems infeasible; the same solver called
            # with both bounds at b solves them.
            tau, details = solve_daqp(problem, warm_start, **self.settings)
            y = details.pop("y")
            info.update(details, workaround="native daqp call (qpsolvers equality bounds)")
        elif not solution.found:
            tau = None
        if tau is not None and (_short_of_bounds(problem, tau) or not (
                is_feasible(problem, tau) and certifies(problem, tau, y))):
            # Interior-point and first-order backends stop near the optimum, short of
            # the bounds they make active (PIQP has left stationarity errors of 2e-4 at
            # eps 1e-10, a point 1e-9 from optimal but no KKT point), and HiGHS flags
            # solutions whose rows are off by 1e-4: the active-set polish makes either
            # exact. A polish that fails keeps a certified result.
            polished = polish(problem, tau)
            if polished is not None or not (is_feasible(problem, tau)
                                            and certifies(problem, tau, y)):
                tau, y = polished, None
            info["polished"] = polished is not None
        if y is not None:
            info["y"] = y
        return tau, info
