"""``taguchi``: the paper's weighting-matrix search as an allocator.

>>> from allocation import make_allocator                     # doctest: +SKIP
>>> allocator = make_allocator("taguchi")                      # doctest: +SKIP
>>> result = allocator.allocate(problem)      # one determination, its weights applied
>>> result = allocator.reallocate(problem)    # the last weights again, no search

A controller determines every 50 ms with :meth:`~allocation.base.Allocator.allocate` and
allocates every control step with :meth:`~allocation.base.Allocator.reallocate`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from allocation.base import Allocator, Outcome
from allocation.problem import AllocationProblem
from allocation.settings import w_fixed
from allocation.wpi import pseudoinverse_outcome, validate_weights, weighted_pseudoinverse

from .arrays import basic_factors, smallest_array_for
from .search import SearchPlan, Trace
from .settings import parameters

_OBJECTIVES = ("paper", "limit_aware")
_ENGINES = ("auto", "numpy", "numba")


def _numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


class _Plan(NamedTuple):
    """Per-size constants: the search's, and the start of a reset determination."""

    search: SearchPlan
    start_weights: np.ndarray
    start_d: np.ndarray


def _check_fraction(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number in (0, 1), got {value!r}")
    value = float(value)
    if not 0.0 < value < 1.0:
        raise ValueError(f"{name} must be in (0, 1), got {value!r}")
    return value


class TaguchiAllocator(Allocator):
    """The paper's Taguchi search of the diagonal weighting matrix (``taguchi``).

    One :meth:`allocate` runs one determination (``iterations`` rounds of the
    orthogonal array's experiments, see :mod:`taguchi.search`) and applies its weights:
    ``tau = W^-1 A^T (A W^-1 A^T)^-1 b``. :meth:`reallocate` applies the last
    determined weights without searching (before any determination: the start
    weights). The defaults are the paper's (``data/taguchi.toml``); every departure
    from it is an option.

    Parameters
    ----------
    iterations : int, default 8
        Rounds per determination, >= 1 [paper: 8].
    d0 : float, default 0.5
        Initial search width of every variable, in (0, 1) [paper].
    s_scale : float, default 0.5
        Factor on a variable's width when its best level is O (type M), in (0, 1) [paper].
    array : str, default "L27"
        Orthogonal array (``"L9"``, ``"L27"``, ``"L81"``, ...; variable ``i`` on column
        ``i``), or ``"auto"``: the smallest one with a column per actuator.
    counted : sequence of int or "cost", optional
        Actuators whose squared efforts sum to ``y``. Default: the paper's six joints
        (indices 6..11) when ``n == 12``, else the problem's cost
        (``y = sum cost_i tau_i^2``); ``"cost"`` always uses the cost.
    reset : {True, False, "weights"}, default True
        Start of each determination. True: ``initial_weights`` and ``d0`` (the
        paper's: the extremes it reports need it). False: carry over the last
        determination's applied weights and widths (widths then only shrink, so the
        search freezes over time). ``"weights"``: carry over the weights, restart the
        widths at ``d0`` (a warm start of ours).
    deadline : float, optional
        Seconds: no further round starts once a determination has run this long; the
        weights so far are applied. At least one round always runs.
    objective : {"paper", "limit_aware"}, default "paper"
        ``"paper"``: ``y`` = sum of squared counted efforts (Eq. 30), bounds ignored.
        ``"limit_aware"`` (ours): ``y + penalty * sum of squared excess over the
        problem's bounds``, all actuators.
    penalty : float, optional
        The ``limit_aware`` penalty, > 0; default from ``data/taguchi.toml`` (1e3).
    initial_weights : array_like, shape (n,), optional
        Start weights, positive and finite. Default ``W_fixed`` when ``n == 12``, else
        ones. Fixes ``n``: problems of another size then fail.
    engine : {"auto", "numpy", "numba"}, default "auto"
        How a determination is computed: ``"numpy"`` vectorised rounds (one batched
        pseudoinverse per round), ``"numba"`` the compiled kernel of
        :mod:`taguchi.kernel` (the same maths, a few times faster), ``"auto"`` numba
        when it is installed. Both give the same traces to round-off.
    return_best : bool, default False
        Which weights a determination applies. False (the paper's): the last update's
        weights, ``info["weights"][-1]``, never themselves an experiment. True (ours):
        whichever has the least ``y`` among those and every experiment of the rounds;
        round 1's all-I experiment is ``W_fixed`` scaled (when all widths are equal), so
        this is never worse than ``W_fixed`` in ``y``.

    Raises
    ------
    ValueError
        At construction, naming the option: non-positive or non-finite weights, ``d0``
        or ``s_scale`` outside (0, 1), unknown ``array``, ``array`` with fewer columns
        than ``initial_weights`` or the largest ``counted`` index needs, ``iterations``
        < 1, a bad ``reset``, ``objective``, ``penalty``, ``deadline`` or ``counted``.
        What depends on the problem (its ``n`` against the array's columns, a
        ``counted`` index >= ``n``) can only be checked at :meth:`allocate` time, where
        the base class reports it as status FAILED with ``info["error"]`` naming the
        option; call :meth:`prepare` with the actuator count to check it up front.

    Notes
    -----
    ``info`` of a determination: ``solver`` ("taguchi"), ``iterations`` (rounds run),
    ``weights`` (k + 1, n) and ``d`` (k + 1, n) (row 0 the start, row r after r
    updates), ``best_y`` (k,), ``types`` (k, n) of "L"/"S"/"M", ``sn`` (k, n, 3) the
    sensitivities in dB (levels I, O, D), ``applied_weights`` (n,), ``applied``
    ("final" or "best"), ``y`` (of the applied ``tau``), ``deadline_hit``, ``array``,
    ``objective``. :meth:`reallocate` gives the same keys for zero rounds. Status is
    SUBOPTIMAL when the demand is met (like ``wpi``: optimality is not proven, bounds
    may be broken), else INFEASIBLE with the weighted least-squares ``tau``.
    """

    name = "taguchi"

    def __init__(self, *, iterations: int | None = None, d0: float | None = None,
                 s_scale: float | None = None, array: str | None = None,
                 counted: Sequence[int] | str | None = None, reset: bool | str = True,
                 deadline: float | None = None, objective: str = "paper",
                 penalty: float | None = None, initial_weights=None,
                 return_best: bool = False, engine: str = "auto") -> None:
        self._plans: dict[int, _Plan] = {}
        self._last_weights: np.ndarray | None = None
        self._last_d: np.ndarray | None = None
        defaults = parameters()
        search = defaults["search"]
        iterations = search["iterations"] if iterations is None else iterations
        if isinstance(iterations, bool) or not isinstance(iterations, int | np.integer) \
                or iterations < 1:
            raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
        self.iterations = int(iterations)
        self.d0 = _check_fraction(search["d0"] if d0 is None else d0, "d0")
        self.s_scale = _check_fraction(search["s_scale"] if s_scale is None else s_scale,
                                       "s_scale")
        array = search["array"] if array is None else array
        if array != "auto":
            basic_factors(array)  # raises naming `array`
        self.array = array
        if not (reset is True or reset is False or reset == "weights"):
            raise ValueError(f"reset must be one of True, False, 'weights', got {reset!r}")
        self.reset = reset
        if deadline is not None:
            if isinstance(deadline, bool) or not isinstance(deadline, int | float) \
                    or not (math.isfinite(deadline) and deadline > 0):
                raise ValueError(f"deadline must be a positive number of seconds, "
                                 f"got {deadline!r}")
            deadline = float(deadline)
        self.deadline = deadline
        if objective not in _OBJECTIVES:
            raise ValueError(f"objective must be one of {_OBJECTIVES}, got {objective!r}")
        self.objective = objective
        penalty = defaults["limit_aware"]["penalty"] if penalty is None else penalty
        if isinstance(penalty, bool) or not isinstance(penalty, int | float) \
                or not (math.isfinite(penalty) and penalty > 0):
            raise ValueError(f"penalty must be a positive finite number, got {penalty!r}")
        self.penalty = float(penalty)
        if engine not in _ENGINES:
            raise ValueError(f"engine must be one of {_ENGINES}, got {engine!r}")
        if engine == "numba" and not _numba_available():
            raise ValueError("engine 'numba' needs the numba package, which is not installed")
        self.engine = engine if engine != "auto" else ("numba" if _numba_available()
                                                      else "numpy")
        if not isinstance(return_best, bool):
            raise ValueError(f"return_best must be True or False, got {return_best!r}")
        self.return_best = return_best
        self.counted = self._check_counted(counted)
        self._paper_counted = np.array(search["counted"], dtype=np.intp)
        self.initial_weights = None
        if initial_weights is not None:
            weights = validate_weights(initial_weights, np.size(initial_weights),
                                       "initial_weights")
            if weights.ndim != 1:
                raise ValueError(f"initial_weights must be one-dimensional, got shape "
                                 f"{weights.shape}")
            weights = weights.copy()
            weights.setflags(write=False)
            self.initial_weights = weights
            self.prepare(weights.size)
        elif isinstance(self.counted, np.ndarray) and self.array != "auto":
            # The array must at least reach the largest counted actuator.
            columns = (3 ** basic_factors(self.array) - 1) // 2
            if self.counted.max() >= columns:
                raise ValueError(f"counted index {self.counted.max()} needs more columns than "
                                 f"array {self.array} has ({columns})")

    @staticmethod
    def _check_counted(counted) -> np.ndarray | str | None:
        if counted is None or (isinstance(counted, str) and counted == "cost"):
            return counted
        if isinstance(counted, str):
            raise ValueError(f"counted must be a sequence of indices or 'cost', got {counted!r}")
        try:
            indices = np.array(counted)
        except (TypeError, ValueError):
            raise ValueError(f"counted must be a sequence of indices, got {counted!r}") from None
        if indices.ndim != 1 or indices.size == 0 or indices.dtype.kind not in "iu":
            raise ValueError(f"counted must be a non-empty sequence of integers, got {counted!r}")
        if np.any(indices < 0) or np.unique(indices).size != indices.size:
            raise ValueError(f"counted must hold distinct non-negative indices, got {counted!r}")
        return indices.astype(np.intp)

    # -- per-size constants -------------------------------------------------------------

    def prepare(self, n: int) -> SearchPlan:
        """Build (once) and return the search's constants for ``n`` actuators.

        Raises
        ------
        ValueError
            Naming ``array``, ``initial_weights`` or ``counted`` when they do not fit ``n``.
        """
        return self._plan(n).search

    def _plan(self, n: int) -> _Plan:
        plan = self._plans.get(n)
        if plan is not None:
            return plan
        if self.initial_weights is not None and self.initial_weights.size != n:
            raise ValueError(f"initial_weights have {self.initial_weights.size} entries, "
                             f"problem has {n} actuators")
        if isinstance(self.counted, np.ndarray) and self.counted.max() >= n:
            raise ValueError(f"counted index {self.counted.max()} out of range for {n} actuators")
        array = smallest_array_for(n) if self.array == "auto" else self.array
        d0 = np.full(n, self.d0)
        d0.setflags(write=False)
        plan = self._plans[n] = _Plan(SearchPlan(n, array, self.s_scale), self.start_weights(n), d0)
        return plan

    def start_weights(self, n: int) -> np.ndarray:
        """The start of a reset determination: ``initial_weights``, else ``W_fixed`` (n == 12)
        or ones."""
        if self.initial_weights is not None:
            return self.initial_weights
        return w_fixed() if n == 12 else np.ones(n)

    def _counted_vector(self, problem: AllocationProblem) -> np.ndarray:
        counted = self.counted
        if counted is None and problem.n == 12:
            counted = self._paper_counted
        if counted is None or isinstance(counted, str):
            return problem.cost
        vector = np.zeros(problem.n)
        vector[counted] = 1.0
        return vector

    # -- allocation ---------------------------------------------------------------------

    @property
    def last_weights(self) -> np.ndarray | None:
        """The weights the last determination applied (a copy), None before any."""
        return None if self._last_weights is None else self._last_weights.copy()

    def determine(self, problem: AllocationProblem,
                  counted: np.ndarray | None = None) -> Trace:
        """Run one determination on ``problem`` without applying it or keeping state.

        ``counted`` (shape (n,)) overrides the objective's actuator weights; by default
        those of the ``counted`` option.
        """
        plan = self._plan(problem.n)
        w0, d0 = plan.start_weights, plan.start_d
        if self.reset is not True and self._last_weights is not None \
                and self._last_weights.size == problem.n:
            w0 = self._last_weights
            if self.reset is False:
                d0 = self._last_d
        limit_aware = self.objective == "limit_aware"
        return plan.search.determine(problem.A, problem.b, w0, d0, self.iterations,
                              self._counted_vector(problem) if counted is None else counted,
                              lower=problem.lower, upper=problem.upper,
                              penalty=self.penalty if limit_aware else 0.0,
                              deadline=self.deadline, engine=self.engine)

    def _y(self, problem: AllocationProblem, counted: np.ndarray, tau: np.ndarray) -> float:
        y = float(counted @ (tau * tau))
        if self.objective == "limit_aware":
            excess = np.maximum(np.maximum(tau - problem.upper, problem.lower - tau), 0.0)
            y += self.penalty * float(excess @ excess)
        return y

    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        plan = self._plan(problem.n)  # validates the options against n first
        counted = self._counted_vector(problem)
        try:
            trace = self.determine(problem, counted)
            weights = trace.weights[-1]
            tau = weighted_pseudoinverse(problem.A, problem.b, weights)
        except (np.linalg.LinAlgError, FloatingPointError) as exc:
            # A (nearly) rank-deficient A, an arm singularity, or efforts that overflow:
            # the experiments cannot be compared, so apply the last weights by the
            # least-squares rule instead of failing.
            outcome = self._solve_reusing(problem, warm_start)
            outcome.info["error"] = f"search skipped: {type(exc).__name__}: {exc}"
            return outcome
        y = self._y(problem, counted, tau)
        applied = "final"
        best_y = float(trace.best_y.min())
        if self.return_best and best_y < y:
            weights, tau, y, applied = trace.best_weights, trace.best_tau, best_y, "best"
        self._last_weights = weights.copy()
        self._last_d = trace.d[-1].copy()
        info = {"solver": self.name, "iterations": trace.iterations, "weights": trace.weights,
                "d": trace.d, "best_y": trace.best_y, "types": trace.types, "sn": trace.sn,
                "applied_weights": weights, "applied": applied, "y": y,
                "deadline_hit": trace.iterations < self.iterations,
                "array": plan.search.array_name, "objective": self.objective}
        return pseudoinverse_outcome(problem, weights, info, tau)

    def _solve_reusing(self, problem: AllocationProblem,
                       warm_start: np.ndarray | None) -> Outcome:
        plan = self._plan(problem.n)
        weights = self._last_weights
        if weights is None:
            weights = plan.start_weights
        elif weights.size != problem.n:
            raise ValueError(f"the last determined weights have {weights.size} entries, "
                             f"problem has {problem.n} actuators")
        d = plan.start_d if self._last_d is None else self._last_d
        outcome = pseudoinverse_outcome(problem, weights, {})
        tau = outcome.tau
        info = {"solver": self.name, "iterations": 0, "weights": weights[None, :],
                "d": d[None, :], "best_y": np.empty(0),
                "types": np.empty((0, problem.n), dtype="<U1"),
                "sn": np.empty((0, problem.n, 3)), "applied_weights": weights,
                "applied": "reused", "y": self._y(problem, self._counted_vector(problem), tau),
                "deadline_hit": False, "array": plan.search.array_name,
                "objective": self.objective}
        return outcome._replace(info=info)
