"""The allocator interface that every method honours.

An allocator is an object with a ``name`` and ``allocate(problem, warm_start=None)``
returning an :class:`~allocation.result.Allocation`. Subclasses implement
``_solve``; :meth:`Allocator.allocate` times the call, turns any exception or
non-finite answer into status FAILED with the documented fallback, and fills in the
objective, residual and bound violation, so no allocator can hand a controller NaN.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from time import perf_counter
from typing import Any, NamedTuple

import numpy as np
from scipy.optimize import lsq_linear

from .problem import AllocationProblem
from .result import Allocation, Status
from .settings import BOUND_TOL, RESIDUAL_TOL


class Outcome(NamedTuple):
    """What ``_solve`` returns: the efforts, a status, solver details and, when the
    solver already computed them, ``problem.residual(tau)``,
    ``problem.bound_violation(tau)`` and ``problem.objective(tau)`` (saves recomputing
    them on the hot path)."""

    tau: np.ndarray
    status: Status
    info: dict[str, Any]
    residual: float | None = None
    bound_violation: float | None = None
    objective: float | None = None


def demand_met(problem: AllocationProblem, residual: float) -> bool:
    """Whether ``residual`` (max abs of ``A tau - b``) meets the demand tolerance."""
    return residual <= RESIDUAL_TOL * problem.demand_scale


def within_bounds(problem: AllocationProblem, violation: float) -> bool:
    """Whether a bound violation is within the bound tolerance."""
    return violation == 0.0 or violation <= BOUND_TOL * problem.bound_scale


def bounded_least_squares(problem: AllocationProblem) -> np.ndarray:
    """Stage one of the two-stage fallback: ``argmin ||A tau - b||`` over the bounds.

    Uses :func:`scipy.optimize.lsq_linear` (BVLS, an exact active-set method for small
    dense problems). Finite for any valid problem; with infinite bounds BVLS is given
    the least-squares solution's scale instead of infinity.
    """
    lower, upper = problem.lower, problem.upper
    if not problem.has_bounds:
        return np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
    result = lsq_linear(problem.A, problem.b, bounds=(lower, upper), method="bvls",
                        tol=1e-14, lsq_solver="exact")
    return np.clip(result.x, lower, upper)


def fallback_tau(problem: AllocationProblem) -> np.ndarray:
    """The documented fallback of a failed allocation.

    The bounded least-squares solution (:func:`bounded_least_squares`): it meets the
    demand whenever the demand is reachable and stays within the bounds; it ignores
    the cost. If even that raises, the minimum-norm least-squares solution clipped to
    the bounds; if that is not finite, zeros clipped to the bounds.
    """
    for candidate in (bounded_least_squares, _clipped_lstsq):
        try:
            tau = candidate(problem)
        except Exception:
            continue
        if np.all(np.isfinite(tau)):
            return tau
    return np.clip(np.zeros(problem.n), problem.lower, problem.upper)


def _clipped_lstsq(problem: AllocationProblem) -> np.ndarray:
    tau = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
    return np.clip(tau, problem.lower, problem.upper)


class Allocator(ABC):
    """Base class of every allocator.

    Subclasses set ``name`` and implement ``_solve(problem, warm_start) -> Outcome``;
    searching allocators also override ``_solve_reusing`` (what :meth:`reallocate`
    runs). Both may raise: :meth:`allocate` reports that as FAILED with
    :func:`fallback_tau`, never as an exception.
    """

    name: str = "allocator"

    def allocate(self, problem: AllocationProblem,
                 warm_start: np.ndarray | None = None) -> Allocation:
        """Allocate ``problem.b`` over the actuators.

        Parameters
        ----------
        problem : AllocationProblem
        warm_start : ndarray, shape (n,), optional
            A previous ``tau``; solvers that can use it do, others ignore it.

        Returns
        -------
        Allocation
            Always finite ``tau``; ``solve_time`` is the wall clock of this call.
        """
        return self._timed(self._solve, problem, warm_start)

    def reallocate(self, problem: AllocationProblem,
                   warm_start: np.ndarray | None = None) -> Allocation:
        """Allocate reusing what the last :meth:`allocate` determined, without searching.

        For searching allocators (the Taguchi search) this applies the last searched
        weights, so a controller can search every 50 ms and reallocate every step. For
        the others it is :meth:`allocate`. Same guarantees as :meth:`allocate`.
        """
        return self._timed(self._solve_reusing, problem, warm_start)

    def _timed(self, solve, problem: AllocationProblem,
               warm_start: np.ndarray | None) -> Allocation:
        start = perf_counter()
        try:
            outcome = solve(problem, warm_start)
            tau = outcome.tau
            if tau.shape != (problem.n,):
                raise ValueError(f"{self.name} returned tau of shape {tau.shape}")
            residual = outcome.residual
            if residual is None:
                residual = problem.residual(tau)
            # Any NaN or inf in tau makes A tau - b NaN or inf (0 * inf is NaN), so one
            # scalar check proves tau finite.
            if not math.isfinite(residual):
                raise FloatingPointError(f"{self.name} returned a non-finite tau")
        except Exception as exc:  # reported as a status, by contract
            outcome = Outcome(fallback_tau(problem), Status.FAILED,
                              {"solver": self.name, "error": f"{type(exc).__name__}: {exc}",
                               "fallback": "bounded least squares"})
            tau = outcome.tau
            residual = problem.residual(tau)
        violation = outcome.bound_violation
        if violation is None:
            violation = problem.bound_violation(tau)
        objective = outcome.objective
        if objective is None:
            objective = problem.objective(tau)
        return Allocation(tau, outcome.status, objective, residual, violation,
                          perf_counter() - start, outcome.info)

    def _solve_reusing(self, problem: AllocationProblem,
                       warm_start: np.ndarray | None) -> Outcome:
        """What :meth:`reallocate` solves; by default the same as ``_solve``."""
        return self._solve(problem, warm_start)

    @abstractmethod
    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        """Solve ``problem``; may raise."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"
