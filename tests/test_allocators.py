"""Every allocator honours the interface; the exact ones reach the optimum.

Optimality is checked by the tests themselves (KKT conditions with multipliers fitted
here, agreement across independent solvers, closed forms), never by a solver's word.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import feasible_problems, kkt_violation
from hypothesis import HealthCheck, given, settings

from allocation import (
    AllocationProblem,
    Allocator,
    Outcome,
    Status,
    available_allocators,
    make_allocator,
    register_allocator,
)

EXACT = [name for name in available_allocators() if make_allocator(name).tags.exact]
REQUIRED = {"wpi", "qp", "qp:osqp", "qp:clarabel", "qp:daqp", "nlp:ipopt"}
GAP, RESIDUAL = 1e-6, 1e-8
SLOW = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def exact_allocators():
    return {name: make_allocator(name) for name in EXACT}


def test_registry_lists_what_is_installed():
    names = available_allocators()
    assert REQUIRED <= set(names)
    import qpsolvers
    assert {f"qp:{backend}" for backend in qpsolvers.available_solvers} <= set(names)
    for name in names:
        if name == "taguchi":
            continue
        allocator = make_allocator(name)
        assert isinstance(allocator, Allocator) and allocator.name == name


def test_unknown_allocator_lists_the_available_ones():
    with pytest.raises(ValueError, match=r"available: .*qp:daqp"):
        make_allocator("qp:nonexistent")
    with pytest.raises(ValueError, match="unknown"):
        make_allocator("simplex")


def test_register_allocator_at_run_time():
    from allocation import registry
    register_allocator("test:wpi-ones", lambda: make_allocator("wpi", weights=np.ones(3)))
    try:
        assert "test:wpi-ones" in available_allocators()
        assert make_allocator("test:wpi-ones").weights.tolist() == [1.0, 1.0, 1.0]
    finally:  # other tests run every registered allocator on problems of other sizes
        registry._registered.pop("test:wpi-ones")


@SLOW
@given(feasible_problems())
def test_exact_allocators_satisfy_kkt_and_agree(exact_allocators, problem):
    results = {name: allocator.allocate(problem) for name, allocator in exact_allocators.items()}
    objectives = []
    for name, result in results.items():
        assert result.status is Status.OPTIMAL, (name, result.info)
        assert result.residual <= RESIDUAL * problem.demand_scale, name
        assert result.bound_violation <= 1e-9 * problem.bound_scale, name
        violation = kkt_violation(problem, result.tau)
        assert violation["stationarity"] <= 1e-5, (name, violation)
        assert violation["dual_sign"] <= 1e-5, (name, violation)
        assert result.objective == pytest.approx(problem.objective(result.tau))
        objectives.append(result.objective)
    best = min(objectives)
    for name, result in results.items():
        assert result.objective - best <= GAP * max(best, 1e-9) + 1e-12, (name, objectives)


def test_exact_allocators_on_rank_deficient_a_with_zero_costs(exact_allocators):
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 8))
    A[2] = 2.0 * A[0] - A[1]
    tau0 = rng.normal(size=8)
    cost = np.array([0, 0, 1, 1, 2, 0, 1, 3], dtype=float)
    problem = AllocationProblem(A, A @ tau0, cost, tau0 - 0.3, tau0 + 0.3)
    objectives = {}
    for name, allocator in exact_allocators.items():
        result = allocator.allocate(problem)
        assert result.status is Status.OPTIMAL, (name, result.info)
        assert kkt_violation(problem, result.tau)["stationarity"] <= 1e-5, name
        objectives[name] = result.objective
    best = min(objectives.values())
    assert max(objectives.values()) - best <= GAP * best


def test_zero_cost_tie_break_is_the_least_squared_zero_cost_effort():
    # Two free zero-cost actuators share a demand: the tie-break splits it evenly.
    problem = AllocationProblem([[1.0, 1.0, 1.0]], [4.0], [0.0, 0.0, 1.0])
    result = make_allocator("qp").allocate(problem)
    np.testing.assert_allclose(result.tau, [2.0, 2.0, 0.0], atol=1e-6)
    assert result.objective == pytest.approx(problem.objective(result.tau))
    assert result.objective < 1e-10


def test_unbounded_optimum_is_the_cost_weighted_closed_form(exact_allocators):
    rng = np.random.default_rng(7)
    A, cost = rng.normal(size=(4, 12)), rng.uniform(0.5, 2.0, 12)
    b = rng.normal(size=4)
    closed_form = (A.T / cost[:, None]) @ np.linalg.solve((A / cost) @ A.T, b)
    problem = AllocationProblem(A, b, cost)
    for name, allocator in exact_allocators.items():
        np.testing.assert_allclose(allocator.allocate(problem).tau, closed_form, atol=1e-6,
                                   err_msg=name)


@given(feasible_problems(bounded=False, zero_costs=False, rank_deficient=False))
def test_wpi_is_the_closed_form_and_minimises_the_weighted_norm(problem):
    rng = np.random.default_rng(problem.n)
    weights = rng.uniform(0.1, 10.0, size=problem.n)
    result = make_allocator("wpi", weights=weights).allocate(problem)
    W_inverse = np.diag(1.0 / weights)
    gram = problem.A @ W_inverse @ problem.A.T
    expected = W_inverse @ problem.A.T @ np.linalg.inv(gram) @ problem.b
    np.testing.assert_allclose(result.tau, expected, rtol=1e-8, atol=1e-9)
    assert result.status is Status.SUBOPTIMAL
    # Any other solution of A tau = b (tau + null-space step) has a larger weighted norm.
    null_space = np.linalg.svd(problem.A)[2][problem.m:]
    for step in null_space[:3]:
        other = result.tau + 0.1 * step
        assert other @ (weights * other) > result.tau @ (weights * result.tau)


def test_wpi_default_follows_the_cost_on_any_vehicle_and_larger_weight_means_smaller_effort():
    # A random 12-actuator vehicle gets no robot's weights: the default is the problem's
    # own cost (its tie-break), so with costs ones wpi is the least-norm solution.
    rng = np.random.default_rng(3)
    for n in (11, 12, 13):
        A = rng.normal(size=(4, n))
        problem = AllocationProblem(A, rng.normal(size=4), np.ones(n))
        tau = make_allocator("wpi").allocate(problem).tau
        np.testing.assert_allclose(tau, np.linalg.pinv(A) @ problem.b, atol=1e-12)
    A = np.array([[1.0, 1.0]])
    tau = make_allocator("wpi", weights=[1.0, 4.0]).allocate(
        AllocationProblem(A, [5.0], [1.0, 1.0])).tau
    np.testing.assert_allclose(tau, [4.0, 1.0])


def test_wpi_rejects_bad_weights():
    for weights, message in (([1.0, -1.0], "> 0"), ([1.0, np.nan], "finite"),
                             ([[1.0, 1.0]], "one-dimensional")):
        with pytest.raises(ValueError, match=message):
            make_allocator("wpi", weights=weights)
    allocator = make_allocator("wpi", weights=[1.0, 2.0])
    with pytest.raises(ValueError, match="weights"):  # a misconfiguration, not a failure
        allocator.allocate(AllocationProblem([[1.0, 1.0, 1.0]], [1.0], [1.0, 1.0, 1.0]))


def test_wpi_on_unreachable_demand_is_the_weighted_least_squares():
    problem = AllocationProblem([[1.0, 1.0], [1.0, 1.0]], [1.0, 3.0], [1.0, 1.0])
    result = make_allocator("wpi", weights=[1.0, 1.0]).allocate(problem)
    assert result.status is Status.INFEASIBLE
    np.testing.assert_allclose(result.tau, [1.0, 1.0])


@pytest.mark.parametrize("seed", range(6))
def test_unreachable_demand_gives_least_residual_then_least_cost(exact_allocators, seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 6))
    cost = rng.uniform(0.5, 2.0, 6)
    cost[0] = 0.0
    problem = AllocationProblem(A, 50.0 * rng.normal(size=3), cost, -np.ones(6), np.ones(6))
    # Independent reference: stage 1 by a fine sampled search is too weak, so use the
    # defining property instead: no point of the box has a smaller residual norm, checked
    # against scipy's trust-region least squares.
    from scipy.optimize import lsq_linear
    reference = lsq_linear(A, problem.b, bounds=(-1, 1), method="trf", tol=1e-12)
    least = np.linalg.norm(A @ reference.x - problem.b)
    for name, allocator in exact_allocators.items():
        result = allocator.allocate(problem)
        assert result.status is Status.INFEASIBLE, name
        assert np.all(np.isfinite(result.tau)) and result.bound_violation <= 1e-9, name
        assert np.linalg.norm(A @ result.tau - problem.b) <= least * (1 + 1e-6) + 1e-9, name


def test_unreachable_demand_second_stage_minimises_cost():
    # tau1 + tau2 is reachable only up to 2; any split with tau1 + tau2 = 2 within [-1, 1]
    # is forced here to (1, 1); a third actuator outside the equality stays at 0.
    problem = AllocationProblem([[1.0, 1.0, 0.0]], [5.0], [1.0, 1.0, 1.0], -np.ones(3),
                                np.ones(3))
    for name in ("qp", "qp:clarabel", "nlp:ipopt"):
        result = make_allocator(name).allocate(problem)
        assert result.status is Status.INFEASIBLE
        np.testing.assert_allclose(result.tau, [1.0, 1.0, 0.0], atol=1e-6)


class _Exploding(Allocator):
    name = "test:exploding"

    def _solve(self, problem, warm_start):
        raise RuntimeError("solver crashed")


class _NaN(Allocator):
    name = "test:nan"

    def _solve(self, problem, warm_start):
        return Outcome(np.full(problem.n, np.nan), Status.OPTIMAL, {})


@pytest.mark.parametrize("allocator", [_Exploding(), _NaN()])
def test_a_failing_solver_is_a_status_with_a_finite_fallback(allocator):
    problem = AllocationProblem([[1.0, 1.0]], [1.0], [1.0, 1.0], [-2.0, -2.0], [2.0, 2.0])
    result = allocator.allocate(problem)
    assert result.status is Status.FAILED
    assert np.all(np.isfinite(result.tau)) and result.residual < 1e-9
    assert result.info["fallback"] == "bounded least squares" and result.info["error"]


def test_solver_failure_inside_a_real_backend_is_reported_not_raised(monkeypatch):
    # The backend itself raises on every call: allocate reports FAILED, with the finite
    # bounded least-squares fallback that meets the (reachable) demand.
    import qpsolvers

    def broken(*args, **kwargs):
        raise RuntimeError("backend crashed")

    monkeypatch.setattr(qpsolvers, "solve_problem", broken)
    problem = AllocationProblem(np.ones((1, 4)), [3.5], np.ones(4), -np.ones(4), np.ones(4))
    result = make_allocator("qp:clarabel").allocate(problem)
    assert result.status is Status.FAILED
    assert "backend crashed" in result.info["error"]
    assert result.info["fallback"] == "bounded least squares"
    assert np.all(np.isfinite(result.tau)) and result.residual < 1e-8
    assert result.bound_violation == 0.0


def test_daqp_giving_up_is_recovered_exactly():
    # An iteration limit of 1 makes DAQP give up on a problem with active bounds; `qp`
    # recovers (restart, polish or its Clarabel rescue) and still proves the optimum.
    problem = AllocationProblem(np.ones((1, 4)), [3.5], np.ones(4), -np.ones(4), np.ones(4))
    result = make_allocator("qp", iter_limit=1).allocate(problem)
    assert result.status is Status.OPTIMAL
    np.testing.assert_allclose(result.tau, [0.875] * 4, atol=1e-9)


def test_allocation_fields_and_timing():
    problem = AllocationProblem([[1.0, 2.0]], [2.0], [1.0, 1.0], [-1.0, -1.0], [1.0, 1.0])
    result = make_allocator("qp").allocate(problem)
    np.testing.assert_allclose(result.tau, [0.4, 0.8], atol=1e-9)
    assert result.objective == pytest.approx(0.8)
    assert result.solve_time > 0 and result.info["solver"] == "qp" and result.success


class _Tilting:
    """Two thrusters of magnitude f_i and angle alpha_i giving (Fx, Fy): a toy model."""

    indices = (0, 1)
    command_names = ("f1", "alpha1", "f2", "alpha2")
    command_lower = np.array([0.0, -np.pi, 0.0, -np.pi])
    command_upper = np.array([3.0, np.pi, 3.0, np.pi])

    def effort(self, v):
        return ca.vertcat(v[0] * ca.cos(v[1]) + v[2] * ca.cos(v[3]),
                          v[0] * ca.sin(v[1]) + v[2] * ca.sin(v[3]))

    def constraints(self, v, previous, dt):
        rate = ca.vertcat(v[1] - previous[1], v[3] - previous[3]) / dt
        return rate, np.full(2, -2.0), np.full(2, 2.0)

    def command_cost(self, v):
        return 1e-6 * (v[0] ** 2 + v[2] ** 2)

    def __init__(self, initial_tilts=(0.0, np.pi / 2)):
        self.initial = np.array([0.0, initial_tilts[0], 0.0, initial_tilts[1]])

    def initial_commands(self):
        return self.initial


def test_nlp_with_an_actuator_model_meets_the_demand_and_the_model_limits():
    A = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5]])
    problem = AllocationProblem(A, [2.0, 1.0], [0.0, 0.0, 1.0], [-10, -10, -1], [10, 10, 1])
    nlp = make_allocator("nlp:ipopt", actuator_model=_Tilting(), dt=1.0)
    result = nlp.allocate(problem)
    assert result.status is Status.OPTIMAL, result.info
    v = result.info["commands"]
    produced = [v[0] * np.cos(v[1]) + v[2] * np.cos(v[3]),
                v[0] * np.sin(v[1]) + v[2] * np.sin(v[3])]
    np.testing.assert_allclose(result.tau[:2], produced, atol=1e-8)
    assert result.residual < 1e-8 and abs(result.tau[2]) < 1e-6  # the joint is not needed
    assert abs(v[1] - 0.0) <= 2.0 + 1e-9 and abs(v[3] - np.pi / 2) <= 2.0 + 1e-9  # rate limits
    np.testing.assert_allclose(nlp.previous_commands, v)


def test_nlp_actuator_model_rate_limit_binds():
    # Both thrusters start pointing along x. A pure y demand needs them turned by pi/2;
    # one step of dt = 0.1 s allows 0.2 rad, within which no non-negative thrust gives
    # Fx = 0 and Fy > 0: the joint must take the demand, cost 2^2 = 4.
    A = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    problem = AllocationProblem(A, [0.0, 2.0], [0.0, 0.0, 1.0], [-10, -10, -5], [10, 10, 5])
    model = _Tilting(initial_tilts=(0.0, 0.0))
    limited = make_allocator("nlp:ipopt", actuator_model=model, dt=0.1)
    first = limited.allocate(problem)
    unlimited = make_allocator("nlp:ipopt", actuator_model=model).allocate(problem)
    assert first.status is Status.OPTIMAL and unlimited.status is Status.OPTIMAL
    assert first.objective == pytest.approx(4.0, rel=1e-6)
    assert unlimited.objective < 1e-6
    tilt_change = first.info["commands"][[1, 3]] - model.initial[[1, 3]]
    assert np.all(np.abs(tilt_change) <= 0.2 + 1e-9)


def test_nlp_rejects_bad_options():
    with pytest.raises(ValueError, match="dt"):
        make_allocator("nlp:ipopt", dt=-1.0)
    with pytest.raises(ValueError, match="actuator_model"):
        make_allocator("nlp:ipopt", actuator_model=object())


def test_qp_workspace_reuse_matches_fresh_solves_across_costs_and_shapes():
    # One `qp` allocator keeps a DAQP workspace per shape and warm-starts it; a sequence
    # of unrelated problems (other costs, other shapes) must give what fresh solves give.
    rng = np.random.default_rng(11)
    reused = make_allocator("qp")
    for index in range(30):
        n = 12 if index % 3 else 8
        A = rng.normal(size=(4, n))
        tau0 = rng.normal(size=n)
        cost = rng.uniform(0.0, 2.0, size=n) * (rng.random(n) < 0.7)
        problem = AllocationProblem(A, A @ tau0, cost, tau0 - rng.uniform(0, 1, n),
                                    tau0 + rng.uniform(0, 1, n))
        fresh = make_allocator("qp").allocate(problem)
        again = reused.allocate(problem)
        reference = make_allocator("qp:clarabel").allocate(problem)
        assert again.status is Status.OPTIMAL and fresh.status is Status.OPTIMAL
        np.testing.assert_allclose(again.tau, fresh.tau, atol=1e-7)
        assert again.objective <= reference.objective * (1 + GAP) + 1e-12


def test_qp_after_an_unrelated_problem_still_reaches_the_optimum():
    # Found by hypothesis: warm-started from the first problem's active set (a bound on
    # actuator 4 active, which the second problem does not bound), DAQP 0.11 returned a
    # point 11 times the optimal cost with exit flag 1. `qp` must not be fooled.
    inf = np.inf
    first = AllocationProblem(
        [[1.1598792, -0.87806572, 0.6529442, 0.08847822, 0.22293222, -0.14735072]],
        [-6.45146865], [0.7039059, 0.45208563, 2.21389539, 1.33123055, 0.0, 1.52050364],
        [-2.48823983, 0.43995265, -5.86077367, -2.553901, -2.71234193, 0.46643478],
        [-0.56250147, 1.05435057, -1.22819185, -0.05172491, -1.33500268, 1.25213564])
    second = AllocationProblem(
        [[1.05311575, 1.7764913, -2.55329184, -0.13796506, 1.01371941, 1.35214183]],
        [10.63829456], [2.07176122, 0.45661989, 0.0, 0.0, 0.12579784, 2.93842593],
        [-0.10772122, 0.32031926, -2.11470441, -2.40042767, -inf, 0.33322465],
        [0.01965288, 5.27202235, -0.93893486, -0.70223874, inf, 0.768202])
    allocator = make_allocator("qp")
    allocator.allocate(first)
    result = allocator.allocate(second)
    reference = make_allocator("qp:clarabel").allocate(second)
    assert result.objective == pytest.approx(reference.objective, rel=1e-6)
    assert kkt_violation(second, result.tau)["dual_sign"] <= 1e-6


def test_certificate_accepts_true_multipliers_and_rejects_wrong_ones():
    from allocation.qp.certificate import certifies, gap_certifies
    # min tau1^2 + tau2^2, tau1 + tau2 = 3, tau1 <= 1: optimum (1, 2), y = -4.
    problem = AllocationProblem([[1.0, 1.0]], [3.0], [1.0, 1.0], [-5.0, -5.0], [1.0, 5.0])
    tau = np.array([1.0, 2.0])
    args = (problem.A, problem.b, problem.cost)
    assert gap_certifies(*args, tau, np.array([-4.0]), problem.lower, problem.upper)
    # The unconstrained optimum's multiplier does not prove the bounded point optimal.
    assert not gap_certifies(*args, tau, np.array([-3.0]), problem.lower, problem.upper)
    assert not gap_certifies(*args, tau, np.array([4.0]), problem.lower, problem.upper)
    # A point that is not optimal is never certified, whatever the multipliers.
    worse = np.array([0.5, 2.5])
    assert not certifies(problem, worse)
    assert not any(gap_certifies(*args, worse, np.array([y]), problem.lower, problem.upper)
                   for y in np.linspace(-10, 10, 201))
    assert certifies(problem, tau)  # multipliers fitted from tau alone


@pytest.mark.parametrize(("name", "options"), [
    ("qp", {"bogus": 1}), ("qp:osqp", {"bogus": 1}), ("qp:daqp", {"bogus": 1}),
    ("qp:clarabel", {"bogus": 1}), ("qp:osqp", {"eps_abs": "tight"}),
    ("nlp:ipopt", {"bogus": 1}), ("wpi", {"bogus": 1}), ("taguchi", {"bogus": 1})])
def test_bad_options_are_refused_when_the_allocator_is_made(name, options):
    with pytest.raises(ValueError, match=next(iter(options))):
        make_allocator(name, **options)


def test_good_backend_options_are_accepted_and_used():
    allocator = make_allocator("qp:osqp", eps_abs=1e-9, eps_rel=1e-9)
    assert allocator.settings["eps_abs"] == 1e-9
    problem = AllocationProblem([[1.0, 2.0]], [2.0], [1.0, 1.0])
    assert allocator.allocate(problem).status is Status.OPTIMAL


class _Claims(Allocator):
    """Claims OPTIMAL for whatever tau it is given: the base class must check it."""

    name = "test:claims"

    def __init__(self, tau):
        self.tau = np.asarray(tau, dtype=float)

    def _solve(self, problem, warm_start):
        return Outcome(self.tau.copy(), Status.OPTIMAL, {"solver": self.name})


def test_claims_are_checked_against_the_result():
    problem = AllocationProblem([[1.0, 1.0]], [1.0], [1.0, 1.0], [0.0, 0.0], [0.8, 0.8])
    broken_bound = _Claims([1.2, -0.2]).allocate(problem)  # meets the demand only
    assert broken_bound.status is Status.BOUNDS_VIOLATED and not broken_bound.success
    missed = _Claims([0.1, 0.1]).allocate(problem)         # within bounds, demand missed
    assert missed.status is Status.FAILED and "claimed optimal" in missed.info["error"]
    assert missed.residual < 1e-12 and missed.info["fallback"] == "bounded least squares"


class _Buggy(Allocator):
    name = "test:buggy"

    def _solve(self, problem, warm_start):
        missing = None
        return missing[0]  # a programming error (TypeError), not a solver failure


def test_strict_mode_surfaces_bugs_and_production_reports_them():
    from allocation import set_strict
    problem = AllocationProblem([[1.0, 1.0]], [1.0], [1.0, 1.0])
    with pytest.raises(TypeError):
        _Buggy().allocate(problem)  # the tests run in strict mode (conftest)
    set_strict(False)
    try:
        result = _Buggy().allocate(problem)
    finally:
        set_strict(True)
    assert result.status is Status.FAILED and "TypeError" in result.info["error"]


def test_bad_calls_raise_naming_the_argument():
    problem = AllocationProblem([[1.0, 1.0]], [1.0], [1.0, 1.0])
    allocator = make_allocator("qp")
    with pytest.raises(ValueError, match="problem must be an AllocationProblem"):
        allocator.allocate(None)
    with pytest.raises(ValueError, match=r"warm_start must have shape \(2,\)"):
        allocator.allocate(problem, warm_start=np.zeros(3))
    with pytest.raises(ValueError, match="warm_start must be finite"):
        allocator.allocate(problem, warm_start=[np.nan, 0.0])


def _optimum_without_bounds(A, b, cost):
    """min sum c tau^2 s.t. A tau = b, no bounds, some c = 0: the zero-cost actuators
    absorb the range of their columns, so the costed ones meet the projected demand
    N^T A_P tau_P = N^T b (N: orthonormal complement of range(A_Z)) at least cost."""
    zero = cost == 0
    U, s, _ = np.linalg.svd(A[:, zero], full_matrices=True)
    rank = int(np.sum(s > 1e-12 * s[0])) if s.size else 0
    N = U[:, rank:]
    if N.shape[1] == 0:
        return 0.0
    M = N.T @ A[:, ~zero]
    root = 1.0 / np.sqrt(cost[~zero])
    tau_p = root * (np.linalg.pinv(M * root) @ (N.T @ b))
    return float(cost[~zero] @ tau_p**2)


@pytest.mark.parametrize("seed", range(8))
def test_costs_over_sixteen_decades_with_zeros_reach_the_closed_form_optimum(
        exact_allocators, seed):
    # The case: a tie-break of 1e-9 * max(cost) gave the free actuators more cost
    # than the cheapest real ones, and every exact allocator claimed OPTIMAL far above
    # the optimum. Here the optimum is computed in closed form, independently.
    rng = np.random.default_rng(seed)
    n, m = 8, 3
    A = rng.normal(size=(m, n))
    cost = 10.0 ** rng.uniform(-8, 8, size=n)
    cost[:2] = 0.0
    cost[2] = 1e-8
    problem = AllocationProblem(A, rng.normal(size=m), cost)
    best = _optimum_without_bounds(A, problem.b, cost)
    for name, allocator in exact_allocators.items():
        result = allocator.allocate(problem)
        assert result.status in (Status.OPTIMAL, Status.SUBOPTIMAL), (name, result.info)
        if result.status is Status.OPTIMAL:
            floor = 1e-12 * cost.max() * np.max(result.tau**2)
            assert result.objective <= best * (1 + 1e-6) + floor, (name, result.objective, best)
    assert exact_allocators["qp"].allocate(problem).status is Status.OPTIMAL


@pytest.mark.parametrize("seed", range(6))
def test_dead_actuators_with_unreachable_demand_are_infeasible_with_the_least_residual(
        exact_allocators, seed):
    from scipy.optimize import lsq_linear
    rng = np.random.default_rng(seed)
    n, m = 7, 3
    A = rng.normal(size=(m, n))
    lower, upper = -np.ones(n), np.ones(n)
    lower[:2] = upper[:2] = [0.0, 0.5]   # two dead actuators, one stuck at 0.5
    problem = AllocationProblem(A, 20.0 * rng.normal(size=m), rng.uniform(0.5, 2, n),
                                lower, upper)
    # Independent stage 1: the live actuators' bounded least squares, by scipy's TRF.
    live = slice(2, None)
    reference = lsq_linear(A[:, live], problem.b - A[:, :2] @ lower[:2],
                           bounds=(-1.0, 1.0), method="trf", tol=1e-12)
    least = np.linalg.norm(A[:, live] @ reference.x + A[:, :2] @ lower[:2] - problem.b)
    for name, allocator in exact_allocators.items():
        result = allocator.allocate(problem)
        assert result.status is Status.INFEASIBLE, (name, result.info)
        assert result.bound_violation <= 1e-9 and result.tau[:2].tolist() == [0.0, 0.5], name
        assert np.linalg.norm(A @ result.tau - problem.b) <= least * (1 + 1e-6), name
        assert "fallback" not in result.info, name


def test_dead_actuators_on_reachable_demand_are_optimal(exact_allocators):
    A = np.array([[1.0, 1.0, 1.0, 0.5], [0.0, 1.0, -1.0, 1.0]])
    problem = AllocationProblem(A, [1.0, 0.3], np.ones(4), [-1, 0.2, -1, -1], [1, 0.2, 1, 1])
    # With tau_2 = 0.2 fixed: min tau1^2 + tau3^2 + tau4^2 s.t. the two rows, closed form.
    rest = A[:, [0, 2, 3]]
    tau = np.linalg.pinv(rest) @ (problem.b - A[:, 1] * 0.2)
    best = 0.04 + float(tau @ tau)
    for name, allocator in exact_allocators.items():
        result = allocator.allocate(problem)
        assert result.status is Status.OPTIMAL, (name, result.info)
        assert result.objective == pytest.approx(best, rel=1e-6), name


def test_column_scaled_problems_raise_no_programming_error():
    # Before the restructure `qp` reported `TypeError: 'NoneType' object is not
    # subscriptable` as FAILED on about 4 % of these (the workspace's failure path lost
    # DAQP's multipliers); strict mode (conftest) now re-raises any such bug.
    from allocation.testing.families import cases
    qp = make_allocator("qp")
    statuses = [qp.allocate(case.problem).status
                for case in cases(200, seed=3, families=["column_scales"])]
    assert Status.FAILED not in statuses
    assert statuses.count(Status.OPTIMAL) >= 195


def test_make_allocator_warms_up_without_leaving_state():
    # make_allocator runs two small allocations (kernels and libraries loaded now, not
    # in a controller's first step) and restores the allocator's state afterwards.
    taguchi = make_allocator("taguchi")
    assert taguchi.last_weights is None and taguchi.last_weights_for(3) is None
    nlp = make_allocator("nlp:ipopt", actuator_model=_Tilting(), dt=0.1)
    np.testing.assert_array_equal(nlp.previous_commands, _Tilting().initial_commands())
    qp = make_allocator("qp")
    assert qp._rescue is None and not qp._workspaces
