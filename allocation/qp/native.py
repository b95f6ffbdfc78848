"""``qp``: the fast exact default, DAQP's native API.

DAQP (a dual active-set method, exact for strictly convex QPs) is called directly:
``daqp.solve(H, f, A, bupper, blower, sense)`` with ``H = 2 diag(c')`` (``c'``, the
tie-break cost of :mod:`~allocation.qp.formulation`), the bounds as DAQP's simple
bounds and the demand as equality rows; a ``warm_start`` is passed as DAQP's
``primal_start`` (its nearly active bounds start the active set). Every result is
checked (demand, bounds); otherwise :func:`~allocation.qp.formulation.recover`
handles an unreachable demand (two stages), a rank-deficient ``A`` (row reduction)
or a failure (bounded least squares, FAILED).

A closed-form shortcut (the weighted pseudoinverse with ``c'`` as weights, exact when
it keeps the bounds) was measured slower than DAQP here, which solves an
unconstrained-optimal instance in a few microseconds: it is not used.
"""

from __future__ import annotations

import daqp
import numpy as np

from ..base import Allocator, Outcome
from ..problem import AllocationProblem
from ..result import Status
from ..settings import solver_settings
from .formulation import optimal, recover, tie_break_cost

_EQUALITY = 5  # DAQP's sense flag of an equality row
_SENSE: dict[tuple[int, int], np.ndarray] = {}  # per (n, m): bounds, then equality rows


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
    info = {"exitflag": exitflag, "iterations": details["iterations"]}
    return (tau if exitflag == 1 else None), info


class FastQP(Allocator):
    """The exact allocation QP by DAQP's native API (module docs).

    If DAQP fails on a reachable demand even when restarted (it has been seen to
    report a degenerate feasible problem infeasible), ``qp:clarabel`` (an interior-point
    method) solves it, with the active-set polish: ``info["path"]`` says which.

    Parameters
    ----------
    **settings
        DAQP settings (``primal_tol``, ``iter_limit``, ...).
    """

    name = "qp"

    def __init__(self, **settings) -> None:
        self.settings = solver_settings("daqp") | settings
        self._rescue = None

    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        tau, info = self._daqp(problem, warm_start)
        outcome = optimal(problem, tau, info)
        if outcome is not None:
            return outcome
        outcome = recover(problem, self._daqp, info)
        if outcome.status is not Status.FAILED:
            return outcome
        if self._rescue is None:
            from .qpsolvers_backend import QpsolversAllocator

            self._rescue = QpsolversAllocator("clarabel")
        rescued = self._rescue._solve(problem, warm_start)
        rescued.info.update(path="qp:clarabel after daqp failed", daqp=info)
        return rescued

    def _daqp(self, problem: AllocationProblem, warm_start: np.ndarray | None):
        tau, info = solve_daqp(problem, warm_start, **self.settings)
        info["solver"] = self.name
        return tau, info
