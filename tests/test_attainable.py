"""demand_scale: the largest share of the demand's direction the bounds allow, checked
independently (bounded least squares by scipy's BVLS), in closed form on small cases and
on the generated families."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
from scipy.optimize import OptimizeResult, lsq_linear

from allocation import AllocationProblem, SolverFailure
from allocation.attainable import Unattainable, demand_scale
from allocation.testing.families import ALL_FAMILIES, cases, draw_case


def least_residual(problem: AllocationProblem, target: np.ndarray) -> tuple[float, float]:
    """``max |A tau - target|`` of the bounded least squares (scipy's BVLS and its
    trust-region method, the better of the two: BVLS alone stops short on near-dependent
    rows; dead actuators held, unit-norm columns) and the demand tolerance of that point,
    independently of the package's own bounded least squares."""
    A, lower, upper = problem.A, problem.lower, problem.upper
    column = np.linalg.norm(A, axis=0)
    free = (lower < upper) & (column > 0)
    tau = np.clip(np.zeros(problem.n), lower, upper)
    tau[lower == upper] = lower[lower == upper]
    best = None
    for method, tol in (("bvls", 1e-14), ("trf", 1e-15)):
        if free.any():
            scale = column[free]
            rest = target - A[:, ~free] @ tau[~free]
            x = lsq_linear(A[:, free] / scale, rest, method=method, tol=tol, lsq_solver="exact",
                           bounds=(lower[free] * scale, upper[free] * scale)).x
            tau[free] = np.clip(x / scale, lower[free], upper[free])
        residual = float(np.abs(A @ tau - target).max())
        if best is None or residual < best[0]:  # a NaN (trf on infinite bounds) never wins
            best = residual, problem.with_demand(target).demand_tolerance(tau)
    return best


def reachable(problem: AllocationProblem, target: np.ndarray) -> bool:
    """Whether the bounded least squares meets ``target`` to the demand tolerance."""
    residual, tolerance = least_residual(problem, target)
    return residual <= tolerance


def exactly_unreachable(problem: AllocationProblem, target: np.ndarray) -> bool:
    """Whether the least bounded residual is clearly above round-off (1e-3 of the demand
    tolerance, 1e-11 relative: BVLS reaches ~1e-15 on a reachable target). A point a
    little past alpha* is unreachable, but may be within the demand tolerance when the
    ray leaves the attainable set at a grazing angle: this is the test of maximality."""
    residual, tolerance = least_residual(problem, target)
    return residual > 1e-3 * tolerance


def assert_scale(problem: AllocationProblem, alpha: float, tau: np.ndarray) -> None:
    """alpha in [0, 1], tau inside the bounds exactly and meeting A tau = alpha b to the
    demand tolerance (which proves alpha b reachable), alpha b reachable by the bounded
    least squares too and, below 1, maximal."""
    b = problem.b
    assert 0.0 <= alpha <= 1.0
    assert np.all(tau >= problem.lower) and np.all(tau <= problem.upper)
    target = alpha * b
    assert np.abs(problem.A @ tau - target).max() <= \
        problem.with_demand(target).demand_tolerance(tau)
    assert reachable(problem, target)
    if alpha < 1.0:
        assert exactly_unreachable(problem, (alpha * (1 + 1e-6) + 1e-9) * b), alpha


# -- closed forms -------------------------------------------------------------------------


@pytest.mark.parametrize(("a", "bound", "expected"), [
    (2.0, (-1.0, 3.0), 0.6),    # tau = 5 alpha <= 3
    (-2.0, (-1.0, 3.0), 0.2),   # tau = -5 alpha >= -1
    (2.0, (1.0, 3.0), 0.6),     # alpha in [0.2, 0.6]: 0 excluded, still an interval
    (2.0, (4.0, 6.0), 1.0),     # alpha in [0.8, 1.2]
    (2.0, (-np.inf, np.inf), 1.0),
    (2.0, (0.0, np.inf), 1.0),
    (2.0, (-np.inf, 0.0), 0.0),  # only alpha = 0
])
def test_one_actuator_closed_form(a, bound, expected):
    problem = AllocationProblem([[a]], [10.0], [1.0], [bound[0]], [bound[1]])
    alpha, tau = demand_scale(problem)
    assert alpha == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert tau[0] == pytest.approx(alpha * 10.0 / a, rel=1e-12, abs=1e-15)
    assert_scale(problem, alpha, tau)


def test_one_actuator_unattainable():
    # a tau = 10 alpha needs tau in [0, 5]: the box [6, 7] leaves no alpha in [0, 1].
    with pytest.raises(Unattainable, match="infeasible"):
        demand_scale(AllocationProblem([[2.0]], [10.0], [1.0], [6.0], [7.0]))
    # b = 0 with a box that excludes 0: A tau = 0 is not reachable either.
    with pytest.raises(Unattainable):
        demand_scale(AllocationProblem([[2.0]], [0.0], [1.0], [1.0], [3.0]))
    assert issubclass(Unattainable, SolverFailure)


@pytest.mark.parametrize(("b", "lower", "upper", "expected"), [
    ([3.0, 1.0], [-1, -1], [1, 1], 1 / 3),
    ([0.5, -0.5], [-1, -1], [1, 1], 1.0),
    ([4.0, -6.0], [-1, -3], [2, 1], 0.5),     # min(2 / 4, 3 / 6)
    ([4.0, -1.0], [-1, -3], [2, 1], 0.5),     # the first side binds
    ([0.0, 5.0], [-1, -3], [2, 1], 0.2),
    ([0.0, 0.0], [-1, -3], [2, 1], 1.0),      # b = 0
])
def test_box_around_a_two_dimensional_demand(b, lower, upper, expected):
    # A = I: the attainable set is the box itself; alpha = min over sides.
    problem = AllocationProblem(np.eye(2), b, [1.0, 1.0], lower, upper)
    alpha, tau = demand_scale(problem)
    assert alpha == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(tau, alpha * np.asarray(b), rtol=1e-12, atol=1e-14)
    assert_scale(problem, alpha, tau)


@pytest.mark.parametrize("a_scale", [1e-9, 1.0, 1e9])
@pytest.mark.parametrize("tau_scale", [1e-9, 1e9])
def test_scale_invariant_with_column_scales_over_twelve_decades(a_scale, tau_scale):
    # A rotated box: the exact alpha is that of the unscaled problem, whatever the units.
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 6))
    lower, upper = -rng.uniform(0.5, 2, size=6), rng.uniform(0.5, 2, size=6)
    b = 3.0 * A @ upper
    reference, _ = demand_scale(AllocationProblem(A, b, np.ones(6), lower, upper))
    assert 0 < reference < 1
    columns = 10.0 ** np.linspace(-6, 6, 6)
    problem = AllocationProblem(A * columns * a_scale, b * a_scale * tau_scale, np.ones(6),
                                lower / columns * tau_scale, upper / columns * tau_scale)
    alpha, tau = demand_scale(problem)
    assert alpha == pytest.approx(reference, rel=1e-9)
    assert_scale(problem, alpha, tau)


def test_dead_actuators_are_held_and_infinite_bounds_allowed():
    # tau_0 dead at 1: 1 + tau_1 = 3 alpha with tau_1 in [-1, 1] gives alpha = 2 / 3.
    problem = AllocationProblem([[1.0, 1.0]], [3.0], [1.0, 1.0], [1.0, -1.0], [1.0, 1.0])
    alpha, tau = demand_scale(problem)
    assert alpha == pytest.approx(2 / 3, rel=1e-12) and tau[0] == 1.0
    assert_scale(problem, alpha, tau)
    # A one-sided actuator makes the demand reachable.
    problem = AllocationProblem([[1.0, 1.0, 1.0]], [30.0], np.ones(3), [1.0, -1.0, 0.0],
                                [1.0, 1.0, np.inf])
    alpha, tau = demand_scale(problem)
    assert alpha == 1.0 and tau[0] == 1.0
    assert_scale(problem, alpha, tau)


def test_problem_is_left_unchanged():
    problem = AllocationProblem([[1.0, 2.0]], [9.0], [1.0, 1.0], [-1.0, -1.0], [1.0, 1.0])
    before = [array.copy() for array in (problem.A, problem.b, problem.lower, problem.upper)]
    assert demand_scale(problem)[0] == pytest.approx(1 / 3)
    for array, copy in zip((problem.A, problem.b, problem.lower, problem.upper), before,
                           strict=True):
        assert np.array_equal(array, copy)


def test_highs_failure_raises_solver_failure_with_its_message(monkeypatch):
    def failing(*args, **kwargs):
        return OptimizeResult(status=4, message="Numerical difficulties encountered", x=None)

    monkeypatch.setattr(scipy.optimize, "linprog", failing)  # imported where it is used
    problem = AllocationProblem([[1.0, 2.0]], [9.0], [1.0, 1.0], [-1.0, -1.0], [1.0, 1.0])
    with pytest.raises(SolverFailure, match="Numerical difficulties") as error:
        demand_scale(problem)
    assert not isinstance(error.value, Unattainable)


# -- generated problems ----------------------------------------------------------------------


def test_generated_problems_reachable_give_one_and_the_rest_are_maximal():
    seen = {"one": 0, "below": 0, "unattainable": 0}
    drawn = cases(3 * len(ALL_FAMILIES), seed=11, families=list(ALL_FAMILIES))
    rng = np.random.default_rng(12)
    drawn += [draw_case("unreachable", rng) for _ in range(40)]
    for case in drawn:
        problem = case.problem
        try:
            alpha, tau = demand_scale(problem)
        except Unattainable:
            assert not case.reachable, case.family
            # No point of the ray on a grid of alpha is reachable either.
            assert not any(reachable(problem, a * problem.b) for a in np.linspace(0, 1, 11))
            seen["unattainable"] += 1
            continue
        if case.reachable:
            assert alpha == 1.0, (case.family, alpha)
        assert_scale(problem, alpha, tau)
        seen["one" if alpha == 1.0 else "below"] += 1
    assert seen["below"] >= 10 and seen["one"] >= 3 * len(ALL_FAMILIES) - 10, seen
