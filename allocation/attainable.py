"""How much of a demand's direction the bounds allow: the attainable-set scale.

The attainable set ``{A tau : lower <= tau <= upper}`` is a (possibly unbounded) convex
polytope. :func:`demand_scale` finds how far along the demand ``b`` it reaches::

    alpha* = max alpha   subject to   A tau = alpha b,  lower <= tau <= upper,
             0 <= alpha <= 1

one linear program solved by HiGHS (:func:`scipy.optimize.linprog`, ``method="highs"``),
the first step of direct allocation (Durham's attainable-moment-set method; QCAT's
``dir_alloc``: keep the direction, scale the magnitude). ``alpha* = 1`` means the
demand is reachable; ``b = 0`` gives 1 (when ``A tau = 0`` is reachable).

Scaling, so that HiGHS's absolute tolerances mean something whatever the units: dead
actuators (``lower == upper``) and zero columns are held (at their value, at the point
of their box nearest 0) and their effort moved to the right-hand side; the other columns
are scaled to unit norm and the demand to unit size (``y = |a_i| tau_i / beta``,
``beta = max(max |b|, max |held effort|)``), an exact change of variables. The point
HiGHS returns is mapped back, clipped to the bounds (which it then keeps exactly) and
checked: it meets ``A tau = alpha b`` to the package's demand tolerance
(``problem.with_demand(alpha * b).demand_tolerance(tau)``), after at most one
least-squares correction of the components strictly inside their bounds, or the call
raises :class:`~allocation.base.SolverFailure`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import SolverFailure, norms
from .problem import AllocationProblem

#: HiGHS's feasibility tolerances on the scaled problem (its smallest accepted value):
#: the unit-scaled residual then stays about 1e-10, under the demand tolerance of 1e-8.
HIGHS_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


#: An ``alpha`` this close below 1 whose point meets the whole demand (to the demand
#: tolerance, 1e-8) is reported as 1: HiGHS stops within its tolerance of the bound.
SNAP = 1e-9


class Unattainable(SolverFailure):
    """No ``alpha`` in ``[0, 1]`` admits ``A tau = alpha b`` within the bounds (HiGHS
    found the linear program infeasible): the held actuators, or bounds that exclude
    ``A tau = 0``, leave no point on the demand's ray."""


@dataclass(frozen=True)
class ScaledProblem:
    """The unit-scaled variables of :func:`demand_scale` (and of direct allocation's
    least-cost step, :mod:`allocation.realtime.dir`).

    ``tau[live] = y * beta / scale``; held actuators (dead, or zero columns) sit at
    ``held_tau`` and produce ``A[:, ~live] @ tau[~live] = beta * held_unit``.

    Attributes
    ----------
    live : ndarray of bool, (n,)
        Actuators that are LP variables.
    scale : ndarray, (k,)
        Column norms of the live actuators.
    beta : float
        The demand's unit.
    columns : ndarray, (m, k)
        ``A[:, live] / scale``, unit norm.
    demand, held : ndarray, (m,)
        ``b / beta`` and the held actuators' effort ``/ beta``.
    low, high : ndarray, (k,)
        Bounds of ``y`` (infinite where ``tau``'s are).
    base_tau : ndarray, (n,)
        ``tau`` with the held actuators at their value, 0 elsewhere.
    """

    live: np.ndarray
    scale: np.ndarray
    beta: float
    columns: np.ndarray
    demand: np.ndarray
    held: np.ndarray
    low: np.ndarray
    high: np.ndarray
    base_tau: np.ndarray

    @classmethod
    def of(cls, problem: AllocationProblem) -> ScaledProblem:
        A, b = problem.A, problem.b
        lower, upper = problem.lower, problem.upper
        column = norms(A)
        live = (column > 0) & ~problem.fixed
        # Dead actuators at their value, zero columns at their box's point nearest 0.
        base = np.where(live, 0.0, np.clip(0.0, lower, upper))
        effort = A @ base
        scale = column[live]
        beta = max(float(np.abs(b).max()), float(np.abs(effort).max()))
        low, high = lower[live] * scale, upper[live] * scale
        if beta == 0.0:  # b = 0, nothing held: the unit of the finite bounds
            finite = np.abs(np.concatenate([low, high]))
            finite = finite[np.isfinite(finite) & (finite > 0)]
            beta = float(finite.max()) if finite.size else 1.0
        return cls(live, scale, beta, A[:, live] / scale, b / beta, effort / beta,
                   low / beta, high / beta, base)

    def tau(self, y: np.ndarray, problem: AllocationProblem) -> np.ndarray:
        """``tau`` of the scaled point ``y``, clipped to the problem's bounds."""
        tau = self.base_tau.copy()
        tau[self.live] = y * self.beta / self.scale
        return np.clip(tau, problem.lower, problem.upper)


def _meets(problem: AllocationProblem, tau: np.ndarray, target: np.ndarray) -> tuple[bool, float]:
    residual = float(np.abs(problem.A @ tau - target).max())
    return residual <= problem.with_demand(target).demand_tolerance(tau), residual


def checked_point(problem: AllocationProblem, scaled: ScaledProblem, y: np.ndarray,
                  alpha: float, what: str) -> np.ndarray:
    """``tau`` of the scaled LP solution ``y``: inside the bounds exactly and meeting
    ``A tau = alpha b`` to the demand tolerance, after at most one least-squares
    correction of the live components strictly inside their bounds (kept only when it
    stays inside them and lowers the residual). Raises SolverFailure otherwise."""
    target = alpha * problem.b
    tau = scaled.tau(y, problem)
    met, residual = _meets(problem, tau, target)
    if met:
        return tau
    lower, upper = problem.lower, problem.upper
    inside = scaled.live & (tau > lower) & (tau < upper)
    if inside.any():
        columns = problem.A[:, inside]
        unit = norms(columns)
        step = np.linalg.lstsq(columns / unit, target - problem.A @ tau, rcond=None)[0] / unit
        corrected = tau.copy()
        corrected[inside] += step
        if np.all((corrected[inside] >= lower[inside]) & (corrected[inside] <= upper[inside])):
            corrected_met, corrected_residual = _meets(problem, corrected, target)
            if corrected_met:
                return corrected
            if corrected_residual < residual:
                residual = corrected_residual
    raise SolverFailure(f"{what}: HiGHS's point misses A tau = alpha b (alpha = {alpha:.17g}) "
                        f"by {residual:.3g}, above the demand tolerance")


def solve_lp(c, A_eq, b_eq, bounds, what: str):
    """``linprog(method="highs")`` of ``min c x`` s.t. ``A_eq x = b_eq``, ``bounds``
    (``(k, 2)``, infinite allowed) at :data:`HIGHS_OPTIONS`; raises :class:`Unattainable`
    when HiGHS finds it infeasible, :class:`SolverFailure` (HiGHS's status and message)
    on any other failure; ``what`` opens the message."""
    from scipy.optimize import linprog  # on use (Allocator.warm_up loads it)

    result = linprog(c, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs",
                     options=HIGHS_OPTIONS)
    if result.status == 2:
        raise Unattainable(f"{what}: HiGHS: {result.message}")
    if result.status != 0 or result.x is None:
        raise SolverFailure(f"{what}: HiGHS status {result.status}: {result.message}")
    return result


def demand_scale(problem: AllocationProblem) -> tuple[float, np.ndarray]:
    """``alpha* = max alpha`` in ``[0, 1]`` s.t. ``A tau = alpha b``,
    ``lower <= tau <= upper``, and a ``tau`` that reaches it.

    Parameters
    ----------
    problem : AllocationProblem
        Read only; infinite bounds allowed, dead actuators held at their value.

    Returns
    -------
    alpha : float
        In ``[0, 1]``; 1 when ``b`` is reachable (and for ``b = 0``).
    tau : ndarray, shape (n,)
        Inside the bounds exactly, meeting ``A tau = alpha b`` to
        ``problem.with_demand(alpha * b).demand_tolerance(tau)``.

    Raises
    ------
    Unattainable
        (A :class:`~allocation.base.SolverFailure`.) No ``alpha`` in ``[0, 1]`` is
        feasible; HiGHS's message says so.
    SolverFailure
        HiGHS failed (its status and message), or its point misses the demand tolerance.
    """
    scaled = ScaledProblem.of(problem)
    k = scaled.scale.size
    # Variables [y, alpha]: columns y - alpha demand = -held; maximise alpha.
    c = np.zeros(k + 1)
    c[-1] = -1.0
    A_eq = np.column_stack([scaled.columns, -scaled.demand])
    bounds = np.column_stack([np.r_[scaled.low, 0.0], np.r_[scaled.high, 1.0]])
    result = solve_lp(c, A_eq, -scaled.held, bounds, "demand_scale")
    alpha = float(np.clip(result.x[-1], 0.0, 1.0))
    if not problem.b.any():
        alpha = 1.0
    tau = checked_point(problem, scaled, result.x[:-1], alpha, "demand_scale")
    if alpha < 1.0 and 1.0 - alpha <= SNAP and _meets(problem, tau, problem.b)[0]:
        alpha = 1.0  # HiGHS stopped within its tolerance of 1 and tau meets the demand
    return alpha, tau
