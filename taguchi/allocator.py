"""``taguchi``: the paper's weighting-matrix search as an allocator.

>>> from allocation import make_allocator                     # doctest: +SKIP
>>> allocator = make_allocator("taguchi")                      # doctest: +SKIP
>>> result = allocator.allocate(problem)        # doctest: +SKIP
>>> result = allocator.reallocate(problem)      # doctest: +SKIP

``allocate`` runs one determination and applies its weights; ``reallocate`` applies the
last weights again, without searching.

The defaults know no vehicle: start weights, objective and orthogonal array derive
from the problem (see :class:`TaguchiAllocator`); the paper's UVMS set-up is
:func:`models.paper.taguchi_allocator`.

A controller determines every 50 ms with :meth:`~allocation.base.Allocator.allocate` and
allocates every control step with :meth:`~allocation.base.Allocator.reallocate`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from allocation.base import Allocator, AllocatorTags, Outcome
from allocation.problem import AllocationProblem
from allocation.wpi import (
    dead_held,
    pseudoinverse_outcome,
    restore_dead,
    saturated_outcome,
    validate_saturate,
    validate_weights,
    weighted_pseudoinverse,
)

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
    """Per-size constants: the search's, and the start widths of a reset determination."""

    search: SearchPlan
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
    ``tau = W^-1 A^T (A W^-1 A^T)^-1 b``. :meth:`reallocate` applies the last weights
    determined for the problem's size without searching. The search settings default to
    the paper's (``data/taguchi.toml``); everything that depends on the vehicle derives
    from the problem, by one rule for every size ``n``:

    * start weights: the actuator set's ``tie_break_cost`` (``cost`` where positive,
      ``1e-9 * max(cost)`` where zero, 1 if every cost is zero; the weights of the
      unbounded optimum of the problem's own cost);
    * objective: ``y = sum_i cost_i tau_i^2``;
    * array: the smallest 3-level orthogonal array with a column per actuator
      (``L3`` for 1, ``L9`` for 2..4, ``L27`` for 5..13, ``L81`` for 14..40, ...).

    The paper's set-up for its UVMS (start ``W_fixed``, ``y`` = the six squared joint
    torques, ``L27``) is :func:`models.paper.taguchi_allocator`.

    One object handles problems of any size, in any order: the per-size constants are
    built once per ``n``, and the last determined weights (and widths) are kept per
    ``n``. :meth:`allocate` on a size not seen before starts from that problem's start
    weights; :meth:`reallocate` on a size never determined applies that problem's start
    weights.

    Parameters
    ----------
    iterations : int, default 8
        Rounds per determination, >= 1 [paper: 8].
    d0 : float, default 0.5
        Initial search width of every variable, in (0, 1) [paper].
    s_scale : float, default 0.5
        Factor on a variable's width when its best level is O (type M), in (0, 1) [paper].
    array : str, default "auto"
        ``"auto"``: the smallest orthogonal array with a column per actuator, chosen per
        problem size (``L27`` for the paper's 12). Or a fixed array, ``"L9"``,
        ``"L27"``, ``"L81"``, ... (variable ``i`` on column ``i``): problems with more
        actuators than its columns then raise ValueError at :meth:`allocate`.
    counted : sequence of int or "cost", optional
        Indices of the actuators whose squared efforts sum to ``y`` (``y = sum_{i in
        counted} tau_i^2``, the paper's Eq. 30 form). Default (None, or ``"cost"``):
        ``y = sum_i cost_i tau_i^2`` with the problem's cost.
    reset : {True, False, "weights"}, default True
        Start of each determination. True: the start weights and ``d0`` (the
        paper's: the extremes it reports need it). False: carry over the last
        determination's applied weights and widths of the same size (widths then only
        shrink, so the search freezes over time). ``"weights"``: carry over the weights,
        restart the widths at ``d0`` (a warm start of ours).
    deadline : float, optional
        Seconds: no further round starts once a determination has run this long; the
        weights so far are applied. At least one round always runs.
    objective : {"paper", "limit_aware"}, default "paper"
        ``"paper"``: ``y`` as ``counted`` says (Eq. 30), bounds ignored.
        ``"limit_aware"`` (ours): ``y + penalty * sum of squared excess over the
        problem's bounds``, all actuators.
    penalty : float, optional
        The ``limit_aware`` penalty, > 0; default from ``data/taguchi.toml`` (1e3).
    initial_weights : array_like, shape (n,), optional
        Start weights, positive and finite, instead of the problem's
        ``tie_break_cost``. They fix ``n``: :meth:`allocate` on a problem of another
        size raises ValueError.
    engine : {"auto", "numpy", "numba"}, default "auto"
        How a determination is computed: ``"numpy"`` vectorised rounds (one batched
        pseudoinverse per round), ``"numba"`` the compiled kernel of
        :mod:`taguchi.kernel` (the same maths, a few times faster), ``"auto"`` numba
        when it is installed. Both give the same traces to round-off.
    return_best : bool, default False
        Which weights a determination applies. False (the paper's): the last update's
        weights, ``info["weights"][-1]``, never themselves an experiment. True (ours):
        whichever has the least ``y`` among those and every experiment of the rounds;
        round 1's all-I experiment is the start weights scaled (when all widths are
        equal), so this is never worse than the start weights in ``y``.
    saturate : {None, "clip", "redistribute"}, default None
        How the applied weights' ``tau`` meets the bounds, in :meth:`allocate` and
        :meth:`reallocate` alike (the search itself is unchanged). None (the paper's):
        not at all, bound-blind. ``"clip"``: the pseudoinverse's ``tau`` clipped to the
        bounds. ``"redistribute"``: the cascaded generalized inverse's rounds with the
        applied weights (:func:`allocation.realtime.cgi.redistribute`: the actuators
        that leave their bounds fixed there, the rest re-solved). With either, the
        instance's ``tags.respects_bounds`` is True, and the status is SUBOPTIMAL or
        SATURATED (never INFEASIBLE); ``info["y"]`` is then of the saturated ``tau``.

    Raises
    ------
    ValueError
        At construction, naming the option: non-positive or non-finite weights, ``d0``
        or ``s_scale`` outside (0, 1), unknown ``array``, ``array`` with fewer columns
        than ``initial_weights`` or the largest ``counted`` index needs, a ``counted``
        index beyond ``initial_weights``, ``iterations`` < 1, a bad ``reset``,
        ``objective``, ``penalty``, ``deadline``, ``counted`` or ``saturate``. At :meth:`allocate`
        and :meth:`reallocate` (:meth:`_validate`, never as status FAILED), naming the
        option, what depends on the problem: ``initial_weights`` of another length than
        its ``n``, a ``counted`` index >= ``n``, a fixed ``array`` with fewer than ``n``
        columns. :meth:`prepare` checks the same for an actuator count up front.

    Notes
    -----
    ``info`` of a determination: ``solver`` ("taguchi"), ``iterations`` (rounds run),
    ``weights`` (k + 1, n) and ``d`` (k + 1, n) (row 0 the start, row r after r
    updates), ``best_y`` (k,), ``types`` (k, n) of "L"/"S"/"M", ``sn`` (k, n, 3) the
    sensitivities in dB (levels I, O, D), ``applied_weights`` (n,), ``applied``
    ("final" or "best"; "start" when the search was skipped or :meth:`reallocate` meets a
    size never determined, "reused" when it reuses a determination), ``y`` (of the
    applied ``tau``), ``deadline_hit``, ``array``, ``objective``. :meth:`reallocate`
    gives the same keys for zero rounds. Status:
    SUBOPTIMAL when the demand is met within the bounds (optimality is not proven);
    BOUNDS_VIOLATED when the demand is met but ``tau`` leaves the bounds (the paper's
    search does not see them; assigned by the base class, never a success); INFEASIBLE
    with the weighted least-squares ``tau`` when ``b`` is outside the range of ``A``.
    """

    name = "taguchi"
    tags = AllocatorTags(searching=True, respects_bounds=False)

    def __init__(self, *, iterations: int | None = None, d0: float | None = None,
                 s_scale: float | None = None, array: str | None = None,
                 counted: Sequence[int] | str | None = None, reset: bool | str = True,
                 deadline: float | None = None, objective: str = "paper",
                 penalty: float | None = None, initial_weights=None,
                 return_best: bool = False, engine: str = "auto",
                 saturate: str | None = None) -> None:
        self._plans: dict[int, _Plan] = {}
        # Per actuator count: the last determination's applied weights and final widths.
        self._last: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._last_n: int | None = None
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
        columns = None
        if array != "auto":
            columns = (3 ** basic_factors(array) - 1) // 2  # raises naming `array`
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
        self.saturate = validate_saturate(saturate)
        if self.saturate is not None:  # per instance: this one keeps the bounds
            self.tags = AllocatorTags(searching=True, respects_bounds=True)
        self.counted = self._check_counted(counted)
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
            self.prepare(weights.size)  # the array and counted against this n
        elif isinstance(self.counted, np.ndarray) and columns is not None \
                and self.counted.max() >= columns:
            # The array must at least reach the largest counted actuator.
            raise ValueError(f"counted index {self.counted.max()} needs more columns than "
                             f"array {self.array} has ({columns})")

    @staticmethod
    def _check_counted(counted) -> np.ndarray | None:
        if counted is None or (isinstance(counted, str) and counted == "cost"):
            return None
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
        indices = indices.astype(np.intp)
        indices.setflags(write=False)
        return indices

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
        if self.counted is not None and self.counted.max() >= n:
            raise ValueError(f"counted index {self.counted.max()} out of range for {n} actuators")
        array = smallest_array_for(n) if self.array == "auto" else self.array
        d0 = np.full(n, self.d0)
        d0.setflags(write=False)
        plan = self._plans[n] = _Plan(SearchPlan(n, array, self.s_scale), d0)
        return plan

    def _warm_up_actuators(self) -> int:
        if self.initial_weights is not None:
            return self.initial_weights.size
        if isinstance(self.counted, np.ndarray) and self.counted.size:
            return int(self.counted.max()) + 1
        return 5

    def _validate(self, problem: AllocationProblem) -> None:
        self._plan(problem.n)

    def start_weights(self, problem: AllocationProblem) -> np.ndarray:
        """The start of a reset determination on ``problem``: ``initial_weights``, else
        the problem's ``tie_break_cost`` (see the class docstring)."""
        if self.initial_weights is not None:
            return self.initial_weights
        return problem.actuators.tie_break_cost

    def _counted_vector(self, problem: AllocationProblem) -> np.ndarray:
        if self.counted is None:
            return problem.cost
        vector = np.zeros(problem.n)
        vector[self.counted] = 1.0
        return vector

    # -- allocation ---------------------------------------------------------------------

    @property
    def last_weights(self) -> np.ndarray | None:
        """The weights the most recent determination applied, whatever its size (a copy);
        None before any."""
        return None if self._last_n is None else self.last_weights_for(self._last_n)

    def last_weights_for(self, n: int) -> np.ndarray | None:
        """The weights the last determination on ``n`` actuators applied (a copy); None
        if there was none (:meth:`reallocate` then applies the start weights)."""
        last = self._last.get(n)
        return None if last is None else last[0].copy()

    def _start(self, problem: AllocationProblem) -> tuple[np.ndarray, np.ndarray]:
        """Weights and widths a determination on ``problem`` starts from (``reset``)."""
        plan = self._plan(problem.n)
        w0, d0 = self.start_weights(problem), plan.start_d
        last = self._last.get(problem.n)
        if self.reset is not True and last is not None:
            w0 = last[0]
            if self.reset is False:
                d0 = last[1]
        return w0, d0

    def determine(self, problem: AllocationProblem,
                  counted: np.ndarray | None = None) -> Trace:
        """Run one determination on ``problem`` without applying it or keeping state.

        ``counted`` (shape (n,)) overrides the objective's per-actuator weights
        (``y = counted @ tau**2``); by default those of the ``counted`` option.

        Raises
        ------
        ValueError
            As :meth:`prepare`, when the options do not fit ``problem.n``.
        """
        plan = self._plan(problem.n)
        w0, d0 = self._start(problem)
        limit_aware = self.objective == "limit_aware"
        live = dead_held(problem)  # dead actuators held at their value, out of the search
        return plan.search.determine(live.A, live.b, w0, d0, self.iterations,
                                     self._counted_vector(problem) if counted is None
                                     else counted,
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
        plan = self._plan(problem.n)
        counted = self._counted_vector(problem)
        try:
            trace = self.determine(problem, counted)
            weights = trace.weights[-1]
            live = dead_held(problem)
            tau = restore_dead(problem, weighted_pseudoinverse(live.A, live.b, weights))
        except (np.linalg.LinAlgError, FloatingPointError) as exc:
            # A (nearly) rank-deficient A, an arm singularity, or efforts that overflow:
            # the experiments cannot be compared, so apply the weights this
            # determination would have started from (not the previous problem's: the
            # answer must not depend on what came before) by the least-squares rule.
            outcome = self._apply(problem, *self._start(problem), "start")
            outcome.info["error"] = f"search skipped: {type(exc).__name__}: {exc}"
            return outcome
        y = self._y(problem, counted, tau)
        applied = "final"
        # The search's y leaves out the dead actuators' fixed effort: add it back.
        fixed = problem.fixed
        best_y = float(trace.best_y.min()) + float(counted[fixed] @ problem.lower[fixed] ** 2)
        if self.return_best and best_y < y:
            weights, tau, applied = trace.best_weights, restore_dead(problem, trace.best_tau), \
                "best"
            y = self._y(problem, counted, tau)
        self._last[problem.n] = (weights.copy(), trace.d[-1].copy())
        self._last_n = problem.n
        info = {"solver": self.name, "iterations": trace.iterations, "weights": trace.weights,
                "d": trace.d, "best_y": trace.best_y, "types": trace.types, "sn": trace.sn,
                "applied_weights": weights, "applied": applied, "y": y,
                "deadline_hit": trace.iterations < self.iterations,
                "array": plan.search.array_name, "objective": self.objective}
        if self.saturate is not None:
            return self._saturated(problem, weights, info, counted, tau)
        return pseudoinverse_outcome(problem, weights, info, tau)

    def _saturated(self, problem: AllocationProblem, weights: np.ndarray, info: dict,
                   counted: np.ndarray, tau: np.ndarray | None = None) -> Outcome:
        """The applied weights' ``tau`` kept within the bounds (option ``saturate``), its
        ``y`` in ``info``."""
        outcome = saturated_outcome(problem, weights, info, self.saturate, tau)
        info["y"] = self._y(problem, counted, outcome.tau)
        return outcome

    def _solve_reusing(self, problem: AllocationProblem,
                       warm_start: np.ndarray | None) -> Outcome:
        plan = self._plan(problem.n)
        last = self._last.get(problem.n)
        if last is None:  # never determined on this size: its start
            weights, d = self.start_weights(problem), plan.start_d
            return self._apply(problem, weights, d, "start")
        weights, d = last
        return self._apply(problem, weights, d, "reused")

    def _apply(self, problem: AllocationProblem, weights: np.ndarray, d: np.ndarray,
               applied: str) -> Outcome:
        """The pseudoinverse of ``weights`` without a search, with a zero-round trace."""
        plan = self._plan(problem.n)
        outcome = pseudoinverse_outcome(problem, weights, {}) if self.saturate is None \
            else saturated_outcome(problem, weights, {}, self.saturate)
        tau = outcome.tau
        info = {"solver": self.name, "iterations": 0, "weights": weights[None, :],
                "d": d[None, :], "best_y": np.empty(0),
                "types": np.empty((0, problem.n), dtype="<U1"),
                "sn": np.empty((0, problem.n, 3)), "applied_weights": weights,
                "applied": applied, "y": self._y(problem, self._counted_vector(problem), tau),
                "deadline_hit": False, "array": plan.search.array_name,
                "objective": self.objective}
        if self.saturate is not None:
            info.update(saturate=outcome.info["saturate"], rounds=outcome.info["rounds"])
        return outcome._replace(info=info)
