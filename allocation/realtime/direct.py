"""``dir``: direct allocation, the demand's direction kept and its magnitude scaled to
the attainable set (Durham's attainable-moment-set method, as QCAT's ``dir_alloc``
states it: ``max alpha`` subject to ``A tau = alpha b`` within the bounds), then the
least weighted L1 effort among the points that produce that demand.

Two linear programs, both solved by HiGHS through :func:`scipy.optimize.linprog` on
unit-norm columns and unit demand (:class:`allocation.attainable.ScaledProblem`):

1. ``alpha* = max alpha`` in ``[0, 1]`` with ``A tau = alpha b``, ``lower <= tau <=
   upper`` (:func:`allocation.attainable.demand_scale`);
2. ``minimise sum_i c_i |tau_i|`` subject to ``A tau = alpha* b`` within the bounds,
   ``c`` the problem's ``tie_break_cost`` (its cost, zero costs at ``1e-9 max(cost)``),
   as an LP in the split variables ``tau = p - q``, ``p, q >= 0`` (with positive ``c``
   no optimal vertex has both positive).

A controller's demand is reachable most of the time, so (2) is tried first at
``alpha = 1``: when HiGHS finds it feasible and its point meets the demand to the
package's tolerance, that is the answer (one LP); otherwise (1) then (2) at ``alpha*``.
QCAT's ``dir_alloc`` stops after (1) (any point of the ray's tip); (2) picks the
cheapest of those, which for ``alpha* < 1`` is usually the only one.

Status: SUBOPTIMAL when ``alpha* = 1`` (the demand is met; the L1 optimum is not the
problem's quadratic one), SATURATED when ``alpha* < 1`` (bounds kept, ``A tau = alpha*
b``; the base class makes a SATURATED answer that meets the demand SUBOPTIMAL).
``info["scale"]`` is ``alpha*``, ``info["l1_cost"]`` ``sum_i c_i |tau_i|``. When no
``alpha`` in ``[0, 1]`` is feasible (dead actuators whose effort leaves the demand's
ray, or bounds that exclude ``A tau = 0``) the direction cannot be kept: ``tau`` is the
bounded least squares, status SATURATED, ``info["scale"]`` None and
``info["direction_kept"]`` False.
"""

from __future__ import annotations

import numpy as np

from ..attainable import (
    ScaledProblem,
    Unattainable,
    checked_point,
    demand_scale,
    solve_lp,
)
from ..base import Allocator, AllocatorTags, Outcome, SolverFailure, bounded_least_squares
from ..problem import AllocationProblem
from ..result import Status

#: When HiGHS calls the least-cost LP infeasible at ``alpha*`` (its tolerance against
#: the first LP's), it is solved once more at ``alpha* (1 - BACKOFF)``.
BACKOFF = 1e-9


def least_l1(problem: AllocationProblem, scaled: ScaledProblem, alpha: float) -> np.ndarray:
    """``argmin sum_i c_i |tau_i|`` subject to ``A tau = alpha b`` within the bounds,
    ``c = problem.actuators.tie_break_cost``: one HiGHS LP in the split scaled variables.

    Returns ``tau`` inside the bounds exactly and meeting ``A tau = alpha b`` to the
    demand tolerance. Raises :class:`~allocation.attainable.Unattainable` when HiGHS
    finds the LP infeasible, :class:`~allocation.base.SolverFailure` when it fails or
    its point misses the tolerance.
    """
    live = scaled.live
    if not live.any():  # every actuator held: the LP has no variable
        try:
            return checked_point(problem, scaled, np.zeros(0), alpha, "dir (least L1)")
        except SolverFailure as exc:
            raise Unattainable(f"dir (least L1): every actuator is held: {exc}") from None
    # c_i |tau_i| = (c_i beta / |a_i|) |y_i|: relative weights, largest 1.
    weight = problem.actuators.tie_break_cost[live] / scaled.scale
    weight = weight / weight.max()
    low, high = scaled.low, scaled.high
    bounds = np.column_stack([np.r_[np.maximum(low, 0.0), np.maximum(-high, 0.0)],
                              np.r_[np.maximum(high, 0.0), np.maximum(-low, 0.0)]])
    A_eq = np.hstack([scaled.columns, -scaled.columns])
    b_eq = alpha * scaled.demand - scaled.held
    result = solve_lp(np.r_[weight, weight], A_eq, b_eq, bounds, "dir (least L1)")
    k = weight.size
    return checked_point(problem, scaled, result.x[:k] - result.x[k:], alpha, "dir (least L1)")


class DirectAllocator(Allocator):
    """``dir``: direct allocation (see the module docs). No options.

    Keeps the bounds on every answer; keeps the demand's direction (``A tau = alpha b``,
    ``alpha`` in ``[0, 1]`` the largest the bounds allow) whenever some ``alpha`` in
    ``[0, 1]`` is feasible. ``warm_start`` is ignored (HiGHS through linprog starts
    cold).
    """

    name = "dir"
    tags = AllocatorTags(exact=False, respects_bounds=True)

    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        scaled = ScaledProblem.of(problem)
        info: dict = {"solver": self.name}
        try:
            tau = least_l1(problem, scaled, 1.0)
            alpha = 1.0
        except SolverFailure as first:  # unreachable (or HiGHS at its tolerance): scale
            try:
                alpha, tau = demand_scale(problem)
            except Unattainable as exc:
                tau = bounded_least_squares(problem)
                info.update(scale=None, direction_kept=False, lp=str(exc))
                return Outcome(tau, Status.SATURATED, info)
            tau = self._cheapest(problem, scaled, alpha, tau, info, first)
            alpha = info.pop("alpha", alpha)
        info.update(scale=alpha, direction_kept=True,
                    l1_cost=float(problem.actuators.tie_break_cost @ np.abs(tau)))
        return Outcome(tau, Status.SUBOPTIMAL if alpha == 1.0 else Status.SATURATED, info)

    @staticmethod
    def _cheapest(problem: AllocationProblem, scaled: ScaledProblem, alpha: float,
                  tau: np.ndarray, info: dict, first: SolverFailure) -> np.ndarray:
        """The least-L1 point at ``alpha``, else at ``alpha (1 - BACKOFF)`` (then
        ``info["alpha"]``), else ``demand_scale``'s own point (``info["least_cost"]``
        False, with HiGHS's message)."""
        if alpha == 1.0:
            # demand_scale met the whole demand where the least-L1 LP at 1 did not.
            info["least_cost"] = False
            info["lp"] = str(first)
            return tau
        for share in (alpha, alpha * (1.0 - BACKOFF)):
            try:
                cheapest = least_l1(problem, scaled, share)
            except SolverFailure as exc:
                error = exc
                continue
            if share != alpha:
                info["alpha"] = share
            return cheapest
        info["least_cost"] = False
        info["lp"] = str(error)
        return tau
