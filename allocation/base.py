"""The allocator interface that every method honours.

An allocator is an object with a ``name``, capability ``tags`` and
``allocate(problem, warm_start=None)`` returning an :class:`~allocation.result.Allocation`.
Subclasses implement ``_solve``; :meth:`Allocator.allocate` validates the call, times
it, turns a solver failure or a non-finite answer into status FAILED with the
documented fallback, checks the claimed status against the result (a success that
misses the demand is FAILED, one that breaks a bound is BOUNDS_VIOLATED; a SATURATED
answer that meets the demand is SUBOPTIMAL, one that breaks a bound and misses the
demand is FAILED), and fills in
the objective, residual and bound violation, so no allocator can hand a controller NaN
or an untrue success.

Strict mode (:func:`strict_mode`; the environment variable ``UVMS_ALLOCATION_STRICT=1``
or :func:`set_strict`): exceptions inside ``_solve`` that are not solver or numerical
failures (a ``TypeError``, ``IndexError``, ``KeyError``, ... : a bug) are re-raised
instead of becoming FAILED. The tests run in strict mode; production keeps the
catch-all, so that a controller always gets a finite ``tau``.

``scipy.optimize`` (the least-residual fallback's ``lsq_linear``, the certificates', the
LPs of :mod:`allocation.attainable`) is imported where it is used, and by
:meth:`Allocator.warm_up`: importing ``allocation`` does not pay its 0.2-0.5 s (the
command line's errors come at once), and an allocator made by
:func:`~allocation.registry.make_allocator` never pays it in a call.
"""

from __future__ import annotations

import copy
import math
import os
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from time import perf_counter
from typing import Any, NamedTuple

import numpy as np

from .problem import AllocationProblem, all_finite
from .result import Allocation, Status, make_allocation
from .settings import BOUND_TOL


class SolverFailure(RuntimeError):  # noqa: N818 (a status, not an error to the caller)
    """A solver or numerical failure inside an allocator (reported as FAILED)."""


#: Exceptions that are solver or numerical failures, never re-raised by strict mode.
#: CasADi reports IPOPT's failures as RuntimeError.
NUMERICAL_ERRORS = (np.linalg.LinAlgError, ArithmeticError, RuntimeError, MemoryError)
#: Subclasses of those that are programming errors all the same (numpy never raises
#: ZeroDivisionError; NotImplementedError and RecursionError are bugs).
_BUGS = (NotImplementedError, RecursionError, ZeroDivisionError)
#: Allocations of a controller's first problem that :meth:`Allocator.prepare_for` makes
#: and discards, so that the first real one runs warm.
PREPARE_REHEARSALS = 3


def is_numerical_failure(exc: BaseException) -> bool:
    """Whether ``exc`` is a solver or numerical failure (not a bug: see strict mode)."""
    return isinstance(exc, NUMERICAL_ERRORS) and not isinstance(exc, _BUGS)


_strict: bool | None = None


def strict_mode() -> bool:
    """Whether allocators re-raise programming errors (see the module docs)."""
    if _strict is not None:
        return _strict
    return os.environ.get("UVMS_ALLOCATION_STRICT", "") not in ("", "0")


def set_strict(strict: bool | None) -> None:
    """Turn strict mode on or off for this process; None defers to the environment."""
    global _strict
    _strict = strict


@dataclass(frozen=True)
class AllocatorTags:
    """What an allocator is, for benchmarks, models and tests to read (never its name).

    Attributes
    ----------
    exact : bool
        Its OPTIMAL results are optima of the problem as given, certified.
    searching : bool
        ``allocate`` searches and ``reallocate`` reuses what the search found.
    respects_bounds : bool
        It never returns a success or INFEASIBLE ``tau`` outside the bounds; a
        bound-blind method (False) reports such results as BOUNDS_VIOLATED.
    takes_actuator_model : bool
        It accepts an ``actuator_model`` option
        (:class:`~allocation.actuators.ActuatorModel`).
    """

    exact: bool = False
    searching: bool = False
    respects_bounds: bool = True
    takes_actuator_model: bool = False


class Outcome(NamedTuple):
    """What ``_solve`` returns: the efforts, a status, solver details and, when the
    solver already computed them, ``problem.residual(tau)``,
    ``problem.bound_violation(tau)``, ``problem.objective(tau)`` and
    ``problem.demand_tolerance(tau)`` (saves recomputing them on the hot path).

    ``proven``: the solver itself proved an OPTIMAL claim (a duality gap) or an
    INFEASIBLE one (the bounded least squares); otherwise :meth:`Allocator.allocate`
    checks the claim (a certificate, a bounded least squares)."""

    tau: np.ndarray
    status: Status
    info: dict[str, Any]
    residual: float | None = None
    bound_violation: float | None = None
    objective: float | None = None
    demand_tolerance: float | None = None
    proven: bool = False


def warm_up_problem(n: int = 5) -> AllocationProblem:
    """The problem :meth:`Allocator.warm_up` allocates: two rows, ``max(n, 5)`` actuators
    (a pattern of five repeated), an active bound and a zero cost among them. Two rows
    and five actuators at least: numpy's reductions take other code paths on arrays of
    one element than on longer ones, loaded on their first use too."""
    n = max(int(n), 5)
    def tiled(*values):
        return np.resize(np.array(values, dtype=float), n)

    A = np.vstack([tiled(1.0, 1.0, 0.5, 0.0, 0.2), tiled(0.0, 0.5, 1.0, 1.0, -0.3)])
    return AllocationProblem(A, [1.5, 0.5], tiled(0.0, 1.0, 1.0, 0.0, 2.0),
                             tiled(-1.0, -1.0, 0.0, -1.0, -1.0), tiled(1.0, 0.25, 1.0, 1.0, 1.0))


def demand_met(problem: AllocationProblem, residual: float,
               tau: np.ndarray | None = None) -> bool:
    """Whether ``residual`` (max abs of ``A tau - b``) meets the demand tolerance
    (:meth:`~allocation.problem.AllocationProblem.demand_tolerance`, of ``tau`` when
    given)."""
    return residual <= problem.demand_tolerance(tau)


def within_bounds(problem: AllocationProblem, violation: float) -> bool:
    """Whether a bound violation is within the bound tolerance."""
    return violation == 0.0 or violation <= BOUND_TOL * problem.bound_scale


def norms(A: np.ndarray, axis: int = 0) -> np.ndarray:
    """2-norms of the columns (``axis=0``) or rows (``axis=1``) of ``A``, without
    overflow for entries near the float limit (scaled by the largest entry first)."""
    top = np.abs(A).max(axis=axis, initial=0.0)
    safe = np.where(top > 0, top, 1.0)
    scaled = A / (safe if axis == 0 else safe[:, None])
    return top * np.sqrt(np.einsum("ij,ij->j" if axis == 0 else "ij,ij->i", scaled, scaled))


def bounded_least_squares(problem: AllocationProblem) -> np.ndarray:
    """Stage one of the two-stage fallback: ``argmin ||D (A tau - b)||_2`` over the
    bounds, ``D = diag(problem.demand_weights)`` (the identity by default).

    Dead actuators (``lower == upper``) are held at their value and zero columns at the
    point of their box nearest 0; the rest goes to :func:`scipy.optimize.lsq_linear`
    (BVLS, an exact active-set method for small dense problems) with unit-norm columns
    (an exact change of variables that keeps BVLS's tolerances meaningful when column
    scales differ by many decades), then one refinement: the least-squares solve on the
    components BVLS left strictly inside their bounds, by SVD, kept when it stays
    inside and lowers the residual (BVLS's normal-equation steps lose accuracy on
    ill-conditioned ``A``). Finite for any valid problem; inside the bounds.
    """
    lower, upper = problem.lower, problem.upper
    A, b = problem.A, problem.b
    if problem.demand_weights is not None:
        A, b = A * problem.demand_weights[:, None], b * problem.demand_weights
    column = norms(A)
    tau = np.clip(np.zeros(problem.n), lower, upper)
    free = ~problem.fixed & (column > 0)
    tau[problem.fixed] = lower[problem.fixed]
    if not free.any():
        return tau
    demand = b - A[:, ~free] @ tau[~free]
    scale = column[free]
    columns = A[:, free] / scale
    if not problem.has_bounds:
        tau[free] = np.linalg.lstsq(columns, demand, rcond=None)[0] / scale
        return tau
    low, high = lower[free] * scale, upper[free] * scale
    from scipy.optimize import lsq_linear  # on use: loaded by warm_up (module docs)

    result = lsq_linear(columns, demand, bounds=(low, high), method="bvls", tol=1e-14,
                        lsq_solver="exact", max_iter=50 * int(free.sum()))
    x = np.clip(result.x, low, high)
    inside = (x > low) & (x < high)
    if inside.any():
        refined = x.copy()
        rest = demand - columns[:, ~inside] @ x[~inside]
        refined[inside] = np.linalg.lstsq(columns[:, inside], rest, rcond=None)[0]
        if np.all((refined >= low) & (refined <= high)) and \
                np.linalg.norm(columns @ refined - demand) < np.linalg.norm(columns @ x - demand):
            x = refined
    tau[free] = np.clip(x / scale, lower[free], upper[free])
    return tau


def fallback_tau(problem: AllocationProblem) -> tuple[np.ndarray, str]:
    """The documented fallback of a failed allocation, and its name for ``info``.

    ``"bounded least squares"`` (:func:`bounded_least_squares`): it meets the demand
    whenever the demand is reachable and stays within the bounds; it ignores the cost.
    If that raises or is not finite: ``"clipped least squares"`` (the minimum-norm
    least-squares solution clipped to the bounds); if that is not finite either:
    ``"zeros clipped to the bounds"``.
    """
    for name, candidate in (("bounded least squares", bounded_least_squares),
                            ("clipped least squares", _clipped_lstsq)):
        try:
            tau = candidate(problem)
        except (*NUMERICAL_ERRORS, ValueError):
            if strict_mode():
                raise
            continue
        if np.all(np.isfinite(tau)):
            return tau, name
    return np.clip(np.zeros(problem.n), problem.lower, problem.upper), \
        "zeros clipped to the bounds"


def _clipped_lstsq(problem: AllocationProblem) -> np.ndarray:
    tau = np.linalg.lstsq(problem.A, problem.b, rcond=None)[0]
    return np.clip(tau, problem.lower, problem.upper)


def failed(problem: AllocationProblem, info: dict, error: str) -> Outcome:
    """A FAILED outcome with the fallback ``tau`` and its name in ``info``."""
    tau, name = fallback_tau(problem)
    info.update(error=error, fallback=name)
    return Outcome(tau, Status.FAILED, info)


def _check_call(problem, warm_start) -> None:
    if not isinstance(problem, AllocationProblem):
        raise ValueError(f"problem must be an AllocationProblem, got {type(problem).__name__}")
    if warm_start is not None:
        shape = np.shape(warm_start)
        if shape != (problem.n,):
            raise ValueError(f"warm_start must have shape ({problem.n},), got {shape}")
        if type(warm_start) is np.ndarray and warm_start.dtype == np.float64:
            finite = all_finite(warm_start)  # a controller's previous tau: one dot
        else:
            try:
                values = np.asarray(warm_start, dtype=float)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"warm_start must be a numeric array: {exc}") from None
            finite = bool(np.isfinite(values).all())
        if not finite:
            raise ValueError("warm_start must be finite (found NaN or inf)")


class Allocator(ABC):
    """Base class of every allocator.

    Subclasses set ``name`` and ``tags`` and implement
    ``_solve(problem, warm_start) -> Outcome``; searching allocators also override
    ``_solve_reusing`` (what :meth:`reallocate` runs). Both may raise:
    :meth:`allocate` reports a solver failure as FAILED with :func:`fallback_tau`,
    never as an exception (programming errors are re-raised in :func:`strict_mode`).
    """

    name: str = "allocator"
    tags: AllocatorTags = AllocatorTags()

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
            Always finite ``tau``; ``solve_time`` is the wall clock of this call; the
            status is checked against ``tau`` (see :class:`~allocation.result.Status`).

        Raises
        ------
        ValueError
            If ``problem`` is not an :class:`AllocationProblem`, ``warm_start`` has
            the wrong shape or is not finite, or the allocator's configuration does not
            fit the problem (:meth:`_validate`).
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

    def _timed(self, solve, problem: AllocationProblem, warm_start: np.ndarray | None,
               start: float | None = None) -> Allocation:
        """``solve(problem, warm_start)`` checked and timed (the class docs); ``start``:
        the ``perf_counter()`` the call began at, when the caller did work before."""
        if start is None:
            start = perf_counter()
        if warm_start is not None or type(problem) is not AllocationProblem:
            _check_call(problem, warm_start)
        self._validate(problem)
        try:
            outcome = solve(problem, warm_start)
            tau, status, info, residual, violation, objective, tolerance, proven = outcome
            if not isinstance(tau, np.ndarray) or tau.shape != problem.A.shape[1:]:
                raise SolverFailure(f"{self.name} returned tau of shape {np.shape(tau)}")
            if residual is None:
                residual = problem.residual(tau)
            # Any NaN or inf in tau makes A tau - b NaN or inf (0 * inf is NaN), so one
            # scalar check proves tau finite.
            if not math.isfinite(residual):
                raise FloatingPointError(f"{self.name} returned a non-finite tau")
        except Exception as exc:  # reported as a status, by contract
            if strict_mode() and not is_numerical_failure(exc):
                raise
            outcome = failed(problem, {"solver": self.name},
                             f"{type(exc).__name__}: {exc}")
            tau, status, info, _, violation, objective, tolerance, proven = outcome
            residual = problem.residual(tau)
        if violation is None:
            violation = problem.bound_violation(tau)
        if status is Status.OPTIMAL or status is Status.SUBOPTIMAL:
            # The claim is checked against the result: a controller acts on it.
            if tolerance is None:
                tolerance = problem.demand_tolerance(tau)
            if not residual <= tolerance:
                outcome = failed(problem, info, f"{self.name} claimed {status.value} with "
                                 f"demand residual {residual:.3g}")
                tau, status, objective = outcome.tau, Status.FAILED, None
                residual = problem.residual(tau)
                violation = problem.bound_violation(tau)
                info = outcome.info
            elif violation != 0.0 and not within_bounds(problem, violation):
                status = Status.BOUNDS_VIOLATED
            elif status is Status.OPTIMAL and not proven:
                from .qp.certificate import certifies  # allocation.qp imports this module

                if not certifies(problem, np.clip(tau, problem.lower, problem.upper)):
                    status = Status.SUBOPTIMAL
                    info["uncertified"] = f"{self.name} claimed optimal; no certificate found"
        elif status is Status.SATURATED:
            # A saturating method does not know whether it met the demand: the result says.
            if tolerance is None:
                tolerance = problem.demand_tolerance(tau)
            inside = violation == 0.0 or within_bounds(problem, violation)
            if residual <= tolerance:
                status = Status.SUBOPTIMAL if inside else Status.BOUNDS_VIOLATED
            elif not inside:
                outcome = failed(problem, info, f"{self.name} claimed saturated with bound "
                                 f"violation {violation:.3g}")
                tau, status, info, objective = outcome.tau, Status.FAILED, outcome.info, None
                residual = problem.residual(tau)
                violation = problem.bound_violation(tau)
        elif status is Status.INFEASIBLE and not proven:
            outcome, status = self._checked_infeasible(problem, outcome)
            tau, info, objective = outcome.tau, outcome.info, outcome.objective
            if status is Status.FAILED:
                residual = problem.residual(tau)
                violation = problem.bound_violation(tau)
        if objective is None:
            objective = problem.objective(tau)
        return make_allocation(tau, status, objective, residual, violation,
                               perf_counter() - start, info, problem)

    def _checked_infeasible(self, problem: AllocationProblem,
                            outcome: Outcome) -> tuple[Outcome, Status]:
        """An unproven INFEASIBLE claim against the bounded least squares: FAILED (with
        that point, which meets the demand) when the demand is reachable; for a
        bound-respecting allocator also when ``tau`` is not of least residual."""
        least = bounded_least_squares(problem)
        least_residual = problem.residual(least)
        weights = 1.0 if problem.demand_weights is None else problem.demand_weights
        if demand_met(problem, least_residual, least):
            error = f"{self.name} claimed infeasible; the demand is reachable"
        elif self.tags.respects_bounds and problem.demand_policy == "least_residual" and \
                problem.weighted_residual(outcome.tau) \
                > problem.weighted_residual(least) * (1 + 1e-6) \
                + problem.demand_tolerance(least) * np.max(weights):
            error = f"{self.name} claimed infeasible without the least residual"
        else:
            return outcome, Status.INFEASIBLE
        outcome.info.update(error=error, fallback="bounded least squares")
        return Outcome(least, Status.FAILED, outcome.info), Status.FAILED

    def warm_up(self) -> None:
        """Load or compile now what the first :meth:`allocate` would (compiled kernels,
        solver libraries), so that a controller's first step is not late:
        :func:`~allocation.registry.make_allocator` calls it. Two allocations of a small
        problem with an active bound and a zero cost, one demand reachable and one not,
        their results discarded and the allocator's state restored (and, for exact
        allocators, every compiled kernel of the certificate loaded); a failure there is
        left for the real calls to report."""
        if self.tags.exact:
            from .qp.certificate import compile_kernels  # allocation.qp imports this module

            compile_kernels()  # the recovery paths' kernels too, not only the fast path's
        import scipy.optimize  # noqa: F401 (the fallbacks' and certificates': loaded here)

        problem = warm_up_problem(self._warm_up_actuators())
        # Reachable, then not (the recovery's kernels too).
        self._rehearse([problem, problem.with_demand([10.0, -10.0])])

    def _rehearse(self, problems: Sequence[AllocationProblem]) -> None:
        """Allocate each of ``problems``, results discarded, and restore this allocator's
        state afterwards (the previous commands of a rate limit, a search's last
        weights): only what was loaded, compiled or touched stays. A failure is left for
        the real calls to report."""
        state = {key: copy.copy(value) if isinstance(value, dict | list) else value
                 for key, value in vars(self).items()}
        for problem in problems:
            try:
                self.allocate(problem)
            except (ValueError, *NUMERICAL_ERRORS):
                pass
        vars(self).clear()
        vars(self).update(state)

    def prepare_for(self, problem: AllocationProblem) -> None:
        """Build now what the first :meth:`allocate` of problems like ``problem`` would
        (solvers of its shape, a first solution to track), so that a controller's first
        step costs what the others do; what :meth:`allocate` returns afterwards is what
        it would have returned (state that shapes results, such as previous commands or
        a search's weights, is not changed). A controller calls it with its first
        problem before its loop. Here: :data:`PREPARE_REHEARSALS` allocations of
        ``problem`` by a deep copy of this allocator, discarded (nothing of this one
        changes; an allocator that cannot be deep-copied is only validated);
        ``nlp:ipopt`` with a model builds and solves
        (:meth:`allocation.nlp.NlpAllocator.prepare_for`).

        Raises
        ------
        ValueError
            As :meth:`allocate`, for a problem this allocator cannot take.
        """
        self._check_preparable(problem)
        # The first calls on a problem of the loop's own kind run on cold caches and
        # unspecialised bytecode (qp: 27-35 us, then 12-16, 7-9, 5): rehearsed here, by
        # a deep copy, so that nothing of this allocator changes, not even the state of
        # one it wraps.
        try:
            understudy = copy.deepcopy(self)
        except (TypeError, AttributeError, ValueError, RecursionError, copy.Error):
            return  # an allocator that cannot be copied: validated only
        understudy._rehearse([problem] * PREPARE_REHEARSALS)

    def _check_preparable(self, problem: AllocationProblem) -> None:
        _check_call(problem, None)
        self._validate(problem)

    def _warm_up_actuators(self) -> int:
        """Actuators of the warm-up problem: at least what this allocator's configuration
        needs (fixed weights, counted actuators, a model's indices), so that the warm-up
        runs the real code; 5 for an allocator that fits any size."""
        return 5

    def _validate(self, problem: AllocationProblem) -> None:  # noqa: B027 (optional hook)
        """Raise ValueError if this allocator's configuration does not fit ``problem``
        (e.g. fixed weights of another length). Called by :meth:`allocate` outside the
        failure handling: a misconfiguration is an error, not a solver failure."""

    def _solve_reusing(self, problem: AllocationProblem,
                       warm_start: np.ndarray | None) -> Outcome:
        """What :meth:`reallocate` solves; by default the same as ``_solve``."""
        return self._solve(problem, warm_start)

    @abstractmethod
    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        """Solve ``problem``; may raise."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"
