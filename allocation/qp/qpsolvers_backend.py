"""``qp:<backend>``: the allocation QP through :mod:`qpsolvers`, any installed backend.

    minimise    1/2 tau^T P tau,   P = 2 diag(c')      (c': tie-break cost, see formulation)
    subject to  A tau = b,  lower <= tau <= upper

Backend settings come from ``data/defaults.toml`` (one table per backend) and can be
overridden by keyword options. OSQP, a first-order method, is run at
``eps_abs = eps_rel = 1e-10`` with polishing: at its defaults (1e-3) about a fifth of
bounded solves break a bound by more than 1e-3.
"""

from __future__ import annotations

import warnings

import numpy as np
import qpsolvers
from scipy import sparse

from ..base import Allocator, Outcome
from ..problem import AllocationProblem
from ..settings import solver_settings
from .formulation import solve_exact, tie_break_cost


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

    def __init__(self, backend: str, **settings) -> None:
        if backend not in qpsolvers.available_solvers:
            raise ValueError(f"unknown or uninstalled qpsolvers backend {backend!r}; "
                             f"available: {', '.join(qpsolvers_backends())}")
        self.backend = backend
        self.name = f"qp:{backend}"
        self.settings = solver_settings(backend) | settings
        self._sparse = backend not in qpsolvers.dense_solvers
        self._warm_start: np.ndarray | None = None

    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        self._warm_start = warm_start
        return solve_exact(problem, self._solve_feasible)

    def _solve_feasible(self, problem: AllocationProblem):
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
            solution = qpsolvers.solve_problem(qp, self.backend, initvals=self._warm_start,
                                               **self.settings)
        info = {"solver": self.name, "found": bool(solution.found)}
        iterations = getattr(solution, "extras", {}).get("iter")
        if iterations is not None:
            info["iterations"] = iterations
        if not solution.found or solution.x is None:
            return None, info
        return np.asarray(solution.x, dtype=float), info
