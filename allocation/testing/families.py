"""Seeded generators of valid allocation problems far from any one vehicle's.

Each family draws problems of one hard trait (costs over many decades, column and
overall scales, duplicate and zero columns, dependent rows, dead actuators, one-sided
and infinite bounds, demands on the edge of the attainable set, ``m`` from 1 to ``n``)
and says, by construction, whether the demand is reachable:

* reachable: ``b = A tau0`` with ``tau0`` inside the bounds;
* on the edge: ``tau0`` maximises ``d^T A tau`` over the box for a random direction
  ``d`` (closed form: each ``tau0_i`` at the bound the sign of ``(A^T d)_i`` picks), so
  ``b`` lies on the boundary of the attainable set;
* unreachable: ``b`` is pushed past that boundary along ``d``: ``d^T b`` exceeds
  ``max d^T A tau`` over the box, so no ``tau`` within the bounds meets it.

>>> import numpy as np
>>> case = draw_case("cost_decades", np.random.default_rng(0))
>>> case.reachable
True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..problem import ActuatorSet, AllocationProblem


@dataclass(frozen=True)
class Case:
    """One generated problem and what is known of it by construction.

    Attributes
    ----------
    family : str
    problem : AllocationProblem
    reachable : bool
        Whether some ``tau`` within the bounds meets ``A tau = b`` exactly.
    """

    family: str
    problem: AllocationProblem
    reachable: bool


def _shape(rng: np.random.Generator, max_n: int = 14) -> tuple[int, int]:
    n = int(rng.integers(1, max_n + 1))
    m = int(rng.integers(1, n + 1))
    return m, n


def _costs(rng: np.random.Generator, n: int, decades: float = 0.0,
           zero_share: float = 0.3) -> np.ndarray:
    cost = rng.uniform(0.1, 3.0, size=n) if decades == 0 else \
        10.0 ** rng.uniform(-decades / 2, decades / 2, size=n)
    cost[rng.random(n) < zero_share] = 0.0
    return cost


def _box(rng: np.random.Generator, tau0: np.ndarray, free_share: float = 0.2):
    n = tau0.size
    margin = rng.uniform(0.0, 1.0, size=(2, n)) * np.abs(tau0) + 0.05 * rng.random((2, n))
    # Some bounds exactly at tau0, so that optima sit on them.
    margin[rng.random((2, n)) < 0.15] = 0.0
    lower, upper = tau0 - margin[0], tau0 + margin[1]
    free = rng.random(n) < free_share
    lower[free], upper[free] = -np.inf, np.inf
    return lower, upper


def _feasible(rng, A, cost, scale: float = 1.0, free_share: float = 0.2):
    tau0 = rng.normal(scale=2.0, size=A.shape[1]) * scale
    lower, upper = _box(rng, tau0, free_share)
    return A @ tau0, lower, upper


def cost_decades(rng: np.random.Generator) -> Case:
    """Zero costs beside positive costs spanning 16 decades."""
    m, n = _shape(rng)
    A = rng.normal(size=(m, n))
    cost = _costs(rng, n, decades=16.0)
    b, lower, upper = _feasible(rng, A, cost)
    return Case("cost_decades", AllocationProblem(A, b, cost, lower, upper), True)


def all_zero_cost(rng: np.random.Generator) -> Case:
    """Every cost zero: every feasible ``tau`` is optimal."""
    m, n = _shape(rng)
    A = rng.normal(size=(m, n))
    cost = np.zeros(n)
    b, lower, upper = _feasible(rng, A, cost)
    return Case("all_zero_cost", AllocationProblem(A, b, cost, lower, upper), True)


def column_scales(rng: np.random.Generator) -> Case:
    """Columns of ``A`` scaled over 12 decades (bounds scaled inversely)."""
    m, n = _shape(rng)
    scales = 10.0 ** rng.uniform(-6.0, 6.0, size=n)
    A = rng.normal(size=(m, n)) * scales
    cost = _costs(rng, n)
    tau0 = rng.normal(scale=2.0, size=n) / scales
    lower, upper = _box(rng, tau0)
    return Case("column_scales", AllocationProblem(A, A @ tau0, cost, lower, upper), True)


def overall_scales(rng: np.random.Generator) -> Case:
    """``A``, the efforts and the costs each scaled by a factor in 1e-9 .. 1e9."""
    m, n = _shape(rng)
    a_scale, tau_scale, cost_scale = 10.0 ** rng.uniform(-9.0, 9.0, size=3)
    A = rng.normal(size=(m, n)) * a_scale
    cost = _costs(rng, n) * cost_scale
    b, lower, upper = _feasible(rng, A, cost, scale=tau_scale)
    return Case("overall_scales", AllocationProblem(A, b, cost, lower, upper), True)


def duplicate_columns(rng: np.random.Generator) -> Case:
    """Repeated and zero columns of ``A``."""
    m, n = _shape(rng)
    n = max(n, 3)
    m = min(m, n)
    A = rng.normal(size=(m, n))
    for j in rng.choice(n, size=max(1, n // 3), replace=False):
        A[:, j] = A[:, int(rng.integers(n))] * (1.0 if rng.random() < 0.5 else -2.0)
    A[:, rng.random(n) < 0.2] = 0.0
    cost = _costs(rng, n)
    b, lower, upper = _feasible(rng, A, cost)
    return Case("duplicate_columns", AllocationProblem(A, b, cost, lower, upper), True)


def zero_rows(rng: np.random.Generator) -> Case:
    """Zero rows of ``A`` with zero demand."""
    m, n = _shape(rng)
    m = max(m, 2)
    A = rng.normal(size=(m, n))
    A[rng.choice(m, size=max(1, m // 2), replace=False)] = 0.0
    cost = _costs(rng, n)
    b, lower, upper = _feasible(rng, A, cost)
    b[~A.any(axis=1)] = 0.0
    return Case("zero_rows", AllocationProblem(A, b, cost, lower, upper), True)


def dependent_rows(rng: np.random.Generator) -> Case:
    """Rows that are exact or near (1e-4 relative) combinations of others.

    Near means a condition number of about 1e4 while the row stays a real constraint:
    a dependence within the demand tolerance (1e-8) would make the problem as given
    ambiguous (points that meet the demand to tolerance reach lower costs than the
    exact optimum), which is not what a status can promise about.
    """
    m, n = _shape(rng)
    m = max(m, 2)
    n = max(n, m)
    A = rng.normal(size=(m, n))
    base = max(1, m // 2)
    combination = rng.normal(size=(m - base, base))
    A[base:] = combination @ A[:base]
    if rng.random() < 0.5:
        A[base:] += 1e-4 * rng.normal(size=(m - base, n))
    cost = _costs(rng, n)
    b, lower, upper = _feasible(rng, A, cost)
    return Case("dependent_rows", AllocationProblem(A, b, cost, lower, upper), True)


def fixed_actuators(rng: np.random.Generator) -> Case:
    """Dead actuators: ``lower == upper``, sometimes at zero."""
    m, n = _shape(rng)
    A = rng.normal(size=(m, n))
    cost = _costs(rng, n)
    tau0 = rng.normal(scale=2.0, size=n)
    lower, upper = _box(rng, tau0)
    dead = rng.random(n) < 0.35
    tau0[dead & (rng.random(n) < 0.5)] = 0.0
    lower[dead] = upper[dead] = tau0[dead]
    return Case("fixed_actuators", AllocationProblem(A, A @ tau0, cost, lower, upper), True)


def one_sided_bounds(rng: np.random.Generator) -> Case:
    """Bounds finite on one side only (``[0, inf)``, ``(-inf, u]``) or on neither."""
    m, n = _shape(rng)
    A = rng.normal(size=(m, n))
    cost = _costs(rng, n)
    tau0 = rng.normal(scale=2.0, size=n)
    lower, upper = _box(rng, tau0, free_share=0.0)
    side = rng.integers(0, 3, size=n)
    lower[side == 1] = -np.inf
    upper[side == 2] = np.inf
    positive = rng.random(n) < 0.3  # motors: [0, inf) or [0, 1]
    tau0[positive] = np.abs(tau0[positive])
    lower[positive] = 0.0
    upper[positive] = np.maximum(upper[positive], tau0[positive])
    return Case("one_sided_bounds", AllocationProblem(A, A @ tau0, cost, lower, upper), True)


def _edge_point(rng, A, lower, upper) -> tuple[np.ndarray, np.ndarray]:
    """A direction ``d`` and the box point maximising ``d^T A tau`` (finite box)."""
    d = rng.normal(size=A.shape[0])
    gradient = A.T @ d
    return d, np.where(gradient > 0, upper, lower)


def edge_demand(rng: np.random.Generator) -> Case:
    """``b`` on the boundary of the attainable set ``{A tau : lower <= tau <= upper}``."""
    m, n = _shape(rng)
    A = rng.normal(size=(m, n))
    cost = _costs(rng, n)
    lower = -rng.uniform(0.1, 3.0, size=n)
    upper = rng.uniform(0.1, 3.0, size=n)
    _, tau0 = _edge_point(rng, A, lower, upper)
    return Case("edge_demand", AllocationProblem(A, A @ tau0, cost, lower, upper), True)


def square(rng: np.random.Generator) -> Case:
    """``m == n``: a unique feasible point when ``A`` is invertible."""
    n = int(rng.integers(1, 9))
    A = rng.normal(size=(n, n))
    cost = _costs(rng, n)
    b, lower, upper = _feasible(rng, A, cost)
    return Case("square", AllocationProblem(A, b, cost, lower, upper), True)


def unreachable(rng: np.random.Generator) -> Case:
    """``b`` past the attainable set along a direction ``d``; some actuators dead."""
    m, n = _shape(rng)
    A = rng.normal(size=(m, n))
    cost = _costs(rng, n, decades=4.0 if rng.random() < 0.5 else 0.0)
    lower = -rng.uniform(0.1, 3.0, size=n)
    upper = rng.uniform(0.1, 3.0, size=n)
    dead = rng.random(n) < 0.25
    lower[dead] = upper[dead] = np.where(rng.random(n) < 0.5, 0.0, upper)[dead]
    d, tau_edge = _edge_point(rng, A, lower, upper)
    if not np.any(A.T @ d):
        d = np.ones(m)
    b = A @ tau_edge + rng.uniform(0.05, 2.0) * d / np.linalg.norm(d)
    reachable = float(d @ b) <= float(np.maximum((A.T @ d) * lower, (A.T @ d) * upper).sum())
    return Case("unreachable", AllocationProblem(A, b, cost, lower, upper), reachable)


def mixed(rng: np.random.Generator) -> Case:
    """Several traits at once: decades of cost, column scales, dead and one-sided bounds."""
    m, n = _shape(rng, 20)
    scales = 10.0 ** rng.uniform(-3.0, 3.0, size=n)
    A = rng.normal(size=(m, n)) * scales
    if m >= 2 and rng.random() < 0.3:
        A[-1] = A[0] - 0.5 * A[1]
    cost = _costs(rng, n, decades=8.0)
    tau0 = rng.normal(scale=2.0, size=n) / scales
    lower, upper = _box(rng, tau0)
    dead = rng.random(n) < 0.15
    lower[dead] = upper[dead] = tau0[dead]
    upper[rng.random(n) < 0.15] = np.inf
    problem = AllocationProblem(A, A @ tau0, cost, lower, upper)
    return Case("mixed", problem, True)


FAMILIES: dict[str, Callable[[np.random.Generator], Case]] = {
    "cost_decades": cost_decades,
    "all_zero_cost": all_zero_cost,
    "column_scales": column_scales,
    "overall_scales": overall_scales,
    "duplicate_columns": duplicate_columns,
    "zero_rows": zero_rows,
    "dependent_rows": dependent_rows,
    "fixed_actuators": fixed_actuators,
    "one_sided_bounds": one_sided_bounds,
    "edge_demand": edge_demand,
    "square": square,
    "unreachable": unreachable,
    "mixed": mixed,
}
"""Every family by name, each ``rng -> Case``."""


def per_step_bounds(rng: np.random.Generator) -> Case:
    """One actuator set, then a step's own bounds inside its box: rate limits around a
    previous effort, actuators failed at a value (``lower == upper`` this step only)."""
    m, n = _shape(rng)
    A = rng.normal(size=(m, n))
    cost = _costs(rng, n)
    box_lower, box_upper = -rng.uniform(0.5, 4.0, size=n), rng.uniform(0.5, 4.0, size=n)
    box_lower[rng.random(n) < 0.2] = -np.inf
    box_upper[rng.random(n) < 0.2] = np.inf
    actuators = ActuatorSet(cost, box_lower, box_upper)
    previous = np.clip(rng.normal(size=n), box_lower, box_upper)
    rate = rng.uniform(0.05, 1.0, size=n)
    lower = np.maximum(box_lower, previous - rate)
    upper = np.minimum(box_upper, previous + rate)
    failed = rng.random(n) < 0.2
    lower[failed] = upper[failed] = np.where(rng.random(n) < 0.5, 0.0, previous)[failed] \
        .clip(box_lower[failed], box_upper[failed])
    tau0 = lower + rng.random(n) * (upper - lower)
    at_bound = rng.random(n) < 0.2
    tau0[at_bound] = np.where(rng.random(n) < 0.5, lower, upper)[at_bound]
    return Case("per_step_bounds", actuators.problem(A, A @ tau0, lower, upper), True)


def small_zero_cost_columns(rng: np.random.Generator) -> Case:
    """Zero-cost actuators whose columns are 1e-3 .. 1e-7 of the others', with loose or
    no bounds: the optimum leans on them hard, and a tie-break cost set in the
    efforts' units weighs them wrongly."""
    m, n = _shape(rng)
    n = max(n, 2)
    # Few rows, so that the cheap actuators often span them alone (then only the boxes
    # that exclude 0 cost anything at the optimum).
    m = int(rng.integers(1, min(3, n - 1) + 1)) if rng.random() < 0.7 else min(m, n - 1)
    A = rng.normal(size=(m, n))
    cost = _costs(rng, n, zero_share=0.0)
    cheap = rng.random(n) < 0.4
    cheap[int(rng.integers(n))] = True
    cost[cheap] = 0.0
    A[:, cheap] *= 10.0 ** rng.uniform(-7.0, -3.0, size=int(cheap.sum()))
    tau0 = rng.normal(scale=2.0, size=n)
    lower, upper = _box(rng, tau0)
    loose = cheap & (rng.random(n) < 0.5)
    lower[loose], upper[loose] = tau0[loose] - 1e8, tau0[loose] + 1e8
    free = cheap & ~loose & (rng.random(n) < 0.7)
    lower[free], upper[free] = -np.inf, np.inf
    return Case("small_zero_cost_columns", AllocationProblem(A, A @ tau0, cost, lower, upper),
                True)


def _unreachable_or_not(rng: np.random.Generator) -> tuple[Case, AllocationProblem]:
    """An :func:`unreachable` case, a fifth of them with the demand pulled back inside
    (half-way to a box point, so reachable by construction)."""
    case = unreachable(rng)
    problem = case.problem
    if rng.random() < 0.2:
        inside = problem.lower + rng.random(problem.n) * (problem.upper - problem.lower)
        problem = problem.with_demand(problem.A @ inside)
        return Case(case.family, problem, True), problem
    return case, problem


def weighted_demand(rng: np.random.Generator) -> Case:
    """Demand policy ``least_residual`` with ``demand_weights`` over six decades (which
    demanded forces to keep first), on mostly unreachable demands."""
    case, problem = _unreachable_or_not(rng)
    weights = 10.0 ** rng.uniform(-3.0, 3.0, size=problem.m)
    return Case("weighted_demand", problem.with_policy("least_residual", weights),
                case.reachable)


def direction_demand(rng: np.random.Generator) -> Case:
    """Demand policy ``direction`` (the demand scaled down until reachable), on mostly
    unreachable demands."""
    case, problem = _unreachable_or_not(rng)
    return Case("direction_demand", problem.with_policy("direction"), case.reachable)


MORE_FAMILIES: dict[str, Callable[[np.random.Generator], Case]] = {
    "per_step_bounds": per_step_bounds,
    "small_zero_cost_columns": small_zero_cost_columns,
    "weighted_demand": weighted_demand,
    "direction_demand": direction_demand,
}
"""Families added after :data:`FAMILIES` was fixed (kept apart so that :func:`cases` and
the benchmarks built on it draw the same problems as before); :func:`draw_case` knows
them, :data:`ALL_FAMILIES` holds both."""

ALL_FAMILIES: dict[str, Callable[[np.random.Generator], Case]] = {**FAMILIES, **MORE_FAMILIES}


def draw_case(family: str, rng: np.random.Generator) -> Case:
    """One problem of ``family`` (a key of :data:`FAMILIES` or :data:`MORE_FAMILIES`)
    drawn with ``rng``."""
    try:
        generator = ALL_FAMILIES[family]
    except KeyError:
        raise ValueError(f"unknown problem family {family!r}; known: "
                         f"{', '.join(ALL_FAMILIES)}") from None
    return generator(rng)


def cases(count: int, seed: int = 0, families: list[str] | None = None) -> list[Case]:
    """``count`` cases cycling over ``families`` (default all), the same for the same seed."""
    names = list(FAMILIES) if families is None else families
    rng = np.random.default_rng(seed)
    return [draw_case(names[k % len(names)], rng) for k in range(count)]
