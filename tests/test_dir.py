"""``dir``, direct allocation: keeps the demand's direction and is maximal along it, keeps
the bounds, meets reachable demands at the least weighted L1 effort (against an
independent reference), holds dead actuators; generated problems far from the paper's."""

from __future__ import annotations

import itertools
from time import perf_counter

import numpy as np
import pytest
from scipy.optimize import linprog
from test_attainable import exactly_unreachable, reachable

from allocation import AllocationProblem, Status, make_allocator
from allocation.realtime.direct import DirectAllocator
from allocation.testing.families import ALL_FAMILIES, cases, draw_case
from benchmarks.problems import bluerov2_heavy_problems, uvms_like_problems


def l1_cost(problem: AllocationProblem, tau: np.ndarray) -> float:
    return float(problem.actuators.tie_break_cost @ np.abs(tau))


def assert_direction_kept_and_maximal(problem: AllocationProblem, result) -> float:
    """A tau = alpha b (parallel, same sense) to the demand tolerance, alpha in [0, 1] the
    result's ``info["scale"]``, maximal (checked by bounded least squares); returns alpha."""
    alpha = result.info["scale"]
    assert result.info["direction_kept"] is True
    assert 0.0 <= alpha <= 1.0
    achieved, b = result.achieved, problem.b
    target = alpha * b
    tolerance = problem.with_demand(target).demand_tolerance(result.tau)
    assert np.abs(achieved - target).max() <= tolerance
    if np.abs(b).max() > 0 and np.abs(achieved).max() > 100 * tolerance:
        # The same sense: no component against the demand beyond the tolerance.
        assert achieved @ b > 0
        # Parallel: the part of A tau orthogonal to b is within the tolerance.
        along = (achieved @ b) / (b @ b)
        assert np.abs(achieved - along * b).max() <= 2 * tolerance
    if alpha < 1.0:
        assert exactly_unreachable(problem, (alpha * (1 + 1e-6) + 1e-9) * b), alpha
        assert result.status is Status.SATURATED
    else:
        assert result.status is Status.SUBOPTIMAL
    return alpha


def reference_l1(problem: AllocationProblem, alpha: float = 1.0) -> float:
    """The least ``sum c_i |tau_i|`` over ``A tau = alpha b`` within the bounds by
    HiGHS's interior-point method (not the simplex ``dir`` uses), written here in the
    auxiliary form ``t >= |tau|`` (not ``dir``'s split variables), on columns scaled to
    unit norm by this test."""
    A, lower, upper = problem.A, problem.lower, problem.upper
    c = problem.actuators.tie_break_cost
    n = problem.n
    s = np.linalg.norm(A, axis=0)
    s[s == 0] = 1.0
    unit = max(float(np.abs(alpha * problem.b).max()), 1e-300)
    # x = s tau / unit; c |tau| = (c unit / s) |x|; variables [x, t].
    weight = c / s
    weight = weight / weight.max()
    eye = np.eye(n)
    A_ub = np.block([[eye, -eye], [-eye, -eye]])
    bounds = [(lo, hi) for lo, hi in zip(lower * s / unit, upper * s / unit, strict=True)]
    bounds += [(0, None)] * n
    result = linprog(np.r_[np.zeros(n), weight], A_ub=A_ub, b_ub=np.zeros(2 * n),
                     A_eq=np.hstack([A / s, np.zeros_like(A)]), b_eq=alpha * problem.b / unit,
                     bounds=bounds, method="highs-ipm")
    assert result.status == 0, result.message
    tau = result.x[:n] / s * unit
    return l1_cost(problem, tau)


def brute_force_l1(problem: AllocationProblem) -> float:
    """The least ``sum c_i |tau_i|`` over ``A tau = b`` within a finite box by enumeration:
    per sign orthant the cost is linear, so its minimum is at a basic solution (``m``
    basic columns, the others at a bound of the orthant's box)."""
    A, b = problem.A, problem.b
    m, n = A.shape
    c = problem.actuators.tie_break_cost
    best = np.inf
    for signs in itertools.product((-1.0, 1.0), repeat=n):
        signs = np.array(signs)
        low = np.where(signs > 0, np.maximum(problem.lower, 0), problem.lower)
        high = np.where(signs > 0, problem.upper, np.minimum(problem.upper, 0))
        if np.any(low > high):
            continue
        for basis in itertools.combinations(range(n), m):
            basic = np.zeros(n, dtype=bool)
            basic[list(basis)] = True
            B = A[:, basic]
            if abs(np.linalg.det(B)) < 1e-12:
                continue
            rest = np.flatnonzero(~basic)
            for choice in itertools.product((0, 1), repeat=rest.size):
                tau = np.zeros(n)
                tau[rest] = np.where(np.array(choice, dtype=bool), high[rest], low[rest])
                tau[basic] = np.linalg.solve(B, b - A[:, ~basic] @ tau[~basic])
                if np.all(tau >= low - 1e-12) and np.all(tau <= high + 1e-12):
                    best = min(best, float(c @ np.abs(tau)))
    return best


@pytest.fixture(scope="module")
def direct():
    return DirectAllocator()


# -- small cases in closed form -------------------------------------------------------------


def test_box_around_a_two_dimensional_demand_is_scaled_not_clipped(direct):
    # A = I, box [-1, 1]^2, b = (3, 1): clipping would give (1, 1), the wrong direction;
    # direct allocation gives (1, 1/3), alpha = 1/3.
    problem = AllocationProblem(np.eye(2), [3.0, 1.0], [1.0, 1.0], [-1, -1], [1, 1])
    result = direct.allocate(problem)
    np.testing.assert_allclose(result.tau, [1.0, 1 / 3], rtol=1e-12)
    assert result.info["scale"] == pytest.approx(1 / 3, rel=1e-12)
    assert result.status is Status.SATURATED and result.success is False
    assert result.at_upper.tolist() == [True, False]
    np.testing.assert_allclose(result.unmet, [2.0, 2 / 3], rtol=1e-12)
    assert_direction_kept_and_maximal(problem, result)


def test_reachable_redundant_demand_takes_the_cheapest_actuator_first(direct):
    # tau_0 + tau_1 = 1.5, costs 1 and 2: the L1 optimum (1, 0.5) costs 2, (0.5, 1) 2.5.
    problem = AllocationProblem([[1.0, 1.0]], [1.5], [1.0, 2.0], [-1, -1], [1, 1])
    result = direct.allocate(problem)
    np.testing.assert_allclose(result.tau, [1.0, 0.5], rtol=1e-12)
    assert result.status is Status.SUBOPTIMAL and result.info["scale"] == 1.0
    assert result.info["l1_cost"] == pytest.approx(2.0, rel=1e-12)
    # Beyond the attainable set: both at their upper bound, alpha = 2 / 3.
    result = direct.allocate(problem.with_demand([3.0]))
    np.testing.assert_allclose(result.tau, [1.0, 1.0])
    assert result.info["scale"] == pytest.approx(2 / 3, rel=1e-12)
    assert result.status is Status.SATURATED


def test_dead_actuators_are_held(direct):
    # tau_0 dead at 0.5; 0.5 + tau_1 + tau_2 = alpha * 4 with tau_1, tau_2 in [-1, 1].
    problem = AllocationProblem([[1.0, 1.0, 1.0]], [4.0], [1.0, 1.0, 1.0], [0.5, -1, -1],
                                [0.5, 1, 1])
    result = direct.allocate(problem)
    assert result.tau[0] == 0.5
    assert result.info["scale"] == pytest.approx(2.5 / 4, rel=1e-12)
    assert_direction_kept_and_maximal(problem, result)
    rng = np.random.default_rng(7)
    held = 0
    for family in ("fixed_actuators", "per_step_bounds", "unreachable"):
        for _ in range(15):
            case = draw_case(family, rng)
            p = case.problem
            result = direct.allocate(p)
            assert np.array_equal(result.tau[p.fixed], p.lower[p.fixed]), family
            held += int(p.fixed.sum())
    assert held > 20


def test_no_point_on_the_ray_gives_the_bounded_least_squares(direct):
    # tau_0 dead at 1 pushes along the first row; the demand asks for the second only:
    # A tau = alpha (0, 1) has no solution, whatever alpha.
    problem = AllocationProblem(np.eye(2), [0.0, 1.0], [1.0, 1.0], [1.0, -1.0], [1.0, 1.0])
    result = direct.allocate(problem)
    assert result.status is Status.SATURATED
    assert result.info["direction_kept"] is False and result.info["scale"] is None
    np.testing.assert_allclose(result.tau, [1.0, 1.0])
    assert result.bound_violation == 0.0


def test_tags_and_registry():
    allocator = make_allocator("dir")
    assert isinstance(allocator, DirectAllocator)
    assert allocator.tags.respects_bounds and not allocator.tags.exact
    assert not allocator.tags.searching


# -- generated problems far from the paper's -------------------------------------------------


def test_generated_problems_keep_direction_bounds_and_are_maximal(direct):
    drawn = cases(4 * len(ALL_FAMILIES), seed=21, families=list(ALL_FAMILIES))
    rng = np.random.default_rng(22)
    drawn += [draw_case("unreachable", rng) for _ in range(40)]
    counts = {"met": 0, "scaled": 0, "lost": 0}
    for case in drawn:
        p = case.problem
        result = direct.allocate(p)
        assert result.bound_violation == 0.0, case.family  # clipped: the bounds exactly
        assert result.status in (Status.SUBOPTIMAL, Status.SATURATED), result.info
        if not result.info["direction_kept"]:
            assert not case.reachable
            assert not any(reachable(p, a * p.b) for a in np.linspace(0, 1, 11))
            counts["lost"] += 1
            continue
        alpha = assert_direction_kept_and_maximal(p, result)
        if case.reachable:
            assert alpha == 1.0 and result.success, case.family
        counts["met" if alpha == 1.0 else "scaled"] += 1
    assert counts["scaled"] >= 15 and counts["met"] >= sum(c.reachable for c in drawn), counts


def test_reachable_demands_meet_the_demand_at_the_least_l1_cost(direct):
    compared = 0
    for case in cases(4 * len(ALL_FAMILIES), seed=31, families=list(ALL_FAMILIES)):
        if not case.reachable:
            continue
        p = case.problem
        result = direct.allocate(p)
        assert result.success and result.residual <= p.demand_tolerance(result.tau)
        reference = reference_l1(p)
        cost = l1_cost(p, result.tau)
        assert cost == pytest.approx(reference, rel=1e-6, abs=1e-9 * cost), case.family
        compared += 1
    assert compared >= 3 * len(ALL_FAMILIES)


def test_least_l1_cost_on_scaled_demands_against_the_reference(direct):
    rng = np.random.default_rng(41)
    compared = 0
    for _ in range(30):
        case = draw_case("unreachable", rng)
        p = case.problem
        result = direct.allocate(p)
        alpha = result.info["scale"]
        if alpha is None or alpha == 0.0:
            continue
        # The reference at the same alpha: no cheaper point produces alpha b.
        assert l1_cost(p, result.tau) <= reference_l1(p, alpha) * (1 + 1e-6) + 1e-12
        compared += 1
    assert compared >= 10


def test_tiny_cases_against_brute_force_over_vertices(direct):
    rng = np.random.default_rng(51)
    for _ in range(25):
        m, n = int(rng.integers(1, 3)), int(rng.integers(3, 6))
        A = rng.normal(size=(m, n))
        cost = rng.uniform(0.1, 3.0, size=n)
        cost[rng.random(n) < 0.3] = 0.0
        lower, upper = -rng.uniform(0.1, 2, size=n), rng.uniform(0.1, 2, size=n)
        tau0 = lower + rng.random(n) * (upper - lower)
        problem = AllocationProblem(A, A @ tau0, cost, lower, upper)
        result = direct.allocate(problem)
        assert result.success
        assert l1_cost(problem, result.tau) == pytest.approx(brute_force_l1(problem), rel=1e-9)


# -- time, against wpi and qp in the same run ---------------------------------------------


def _median_us(allocator, problems) -> float:
    times = []
    for problem in problems:
        start = perf_counter()
        allocator.allocate(problem)
        times.append(perf_counter() - start)
    return 1e6 * float(np.median(times))


@pytest.mark.parametrize("problems", [uvms_like_problems(60, 0), bluerov2_heavy_problems(60, 0)],
                         ids=["uvms_4x12", "bluerov2_6x8"])
def test_time_per_call_against_wpi_and_qp(problems, direct, record_property):
    medians = {name: _median_us(allocator, problems) for name, allocator in
               (("dir", direct), ("wpi", make_allocator("wpi")), ("qp", make_allocator("qp")))}
    for name, value in medians.items():
        record_property(f"{name}_median_us", round(value, 1))
    print(f"{problems[0].m}x{problems[0].n} median us: " +
          ", ".join(f"{name} {value:.1f}" for name, value in medians.items()) +
          f"; dir / qp {medians['dir'] / medians['qp']:.0f}x")
    # Two HiGHS LPs through linprog cost milliseconds, not a control period's budget.
    assert medians["dir"] < 20_000
    statuses = {direct.allocate(p).status for p in problems}
    assert statuses <= {Status.SUBOPTIMAL, Status.SATURATED}
