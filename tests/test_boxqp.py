"""The compiled active-set method behind ``qp`` (allocation.qp.boxqp) and its fast path.

Its optimum is checked against DAQP (the solver it replaced on the fast path, kept behind
it) and against an independent reference (Clarabel and the independent proof of
:mod:`allocation.testing.optimality`), on every generated family, degenerate ones
included; its two stages against scipy's BVLS and the same reference.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from allocation import ActuatorSet, AllocationProblem, Status, make_allocator
from allocation.qp import boxqp, certificate, kkt
from allocation.qp.native import FastQP
from allocation.result import Allocation, make_allocation
from allocation.settings import RESIDUAL_TOL, TIE_BREAK_WEIGHT
from allocation.testing.families import ALL_FAMILIES, cases, draw_case
from allocation.testing.optimality import allowance, prove_optimal, reference_optimum

GAP = 1e-6


def _solve(problem: AllocationProblem):
    tau = np.empty(problem.n)
    code, _, residual, tolerance, objective = boxqp.solve_certified(
        problem.A, problem.b, problem.cost, problem.lower, problem.upper, tau,
        RESIDUAL_TOL, TIE_BREAK_WEIGHT)
    return code, tau, residual, tolerance, objective


def _close(f: float, g: float, problem: AllocationProblem, tau: np.ndarray) -> bool:
    return abs(f - g) <= GAP * max(abs(f), abs(g)) + allowance(problem, tau)


def _family_cases(per_family: int, seed: int):
    rng = np.random.default_rng(seed)
    return [draw_case(family, rng) for family in ALL_FAMILIES for _ in range(per_family)]


def test_tie_break_computed_in_the_kernel_is_the_actuator_sets():
    # solve_certified derives h from the cost (an argument fewer on the hot path): it
    # must be ActuatorSet.tie_break_cost exactly, the cost every exact solver minimises.
    rng = np.random.default_rng(3)
    for cost in ([0.0, 0.0], [0.0, 2.0, 1e-30], rng.uniform(0, 3, 9) * (rng.random(9) < 0.6)):
        actuators = ActuatorSet(cost, -np.ones(len(cost)), np.ones(len(cost)))
        top = max(actuators.cost)
        floor = TIE_BREAK_WEIGHT * (top if top > 0 else 1.0)
        expected = np.where(actuators.cost > 0, actuators.cost, floor)
        np.testing.assert_array_equal(actuators.tie_break_cost, expected)


def test_closed_forms():
    # Unbounded: the weighted pseudoinverse; one bound active: the rest share the demand.
    problem = AllocationProblem([[1.0, 2.0]], [2.0], [1.0, 1.0])
    code, tau, *_ = _solve(problem)
    assert code == boxqp.CERTIFIED
    np.testing.assert_allclose(tau, [0.4, 0.8], rtol=1e-14)
    problem = AllocationProblem([[1.0, 1.0]], [3.0], [1.0, 1.0], [-5.0, -5.0], [1.0, 5.0])
    code, tau, *_ = _solve(problem)
    assert code == boxqp.CERTIFIED
    np.testing.assert_array_equal(tau[0], 1.0)  # on its bound exactly
    np.testing.assert_allclose(tau, [1.0, 2.0], rtol=1e-14)
    # A dead actuator, a zero column, an unbounded zero-cost actuator and m = n.
    problem = AllocationProblem([[1.0, 0.0, 1.0, 0.0], [0.0, 0.0, 1.0, 1.0]], [2.0, 1.0],
                                [1.0, 1.0, 1.0, 0.0], [0.5, -1.0, -3.0, -np.inf],
                                [0.5, 2.0, 3.0, np.inf])
    code, tau, *_ = _solve(problem)
    assert code == boxqp.CERTIFIED
    assert tau[0] == 0.5 and tau[1] == 0.0  # held; nearest 0 in its box
    np.testing.assert_allclose(tau[2:], [1.5, -0.5], rtol=1e-12)
    square = AllocationProblem(np.array([[2.0, 1.0], [1.0, 3.0]]), [1.0, 2.0], [1.0, 1.0])
    code, tau, *_ = _solve(square)
    assert code == boxqp.CERTIFIED
    np.testing.assert_allclose(square.A @ tau, square.b, rtol=1e-13)


def test_unreachable_demand_is_an_unbounded_dual_and_two_stages_answer():
    problem = AllocationProblem([[1.0, 1.0, 0.5]], [10.0], [0.0, 1.0, 1.0],
                                [-1.0, -1.0, 0.0], [1.0, 0.25, 1.0])
    code, tau, *_ = _solve(problem)
    assert code == boxqp.UNBOUNDED
    assert np.all(tau >= problem.lower) and np.all(tau <= problem.upper)
    result = make_allocator("qp").allocate(problem)
    assert result.status is Status.INFEASIBLE and result.info["path"] == "boxqp"
    np.testing.assert_array_equal(result.tau, problem.upper)  # every actuator saturated
    assert result.info["least_residual"] == pytest.approx(10.0 - 1.75, rel=1e-14)


def test_optimum_equals_daqp_and_an_independent_reference_on_every_family():
    # Every family twice per seed (dependent rows, dead actuators, zero costs, infinite
    # bounds, column scales over decades, ...): wherever the compiled method certifies a
    # result, DAQP (qp's own path behind it) and Clarabel reach the same objective, and
    # the independent proof accepts it.
    qp = FastQP()
    compared = {"reachable": 0, "boxqp": 0, "daqp": 0, "reference": 0}
    for case in _family_cases(3, seed=7):
        problem = case.problem
        compared["reachable"] += case.reachable
        code, tau, residual, tolerance, objective = _solve(problem)
        if code != boxqp.CERTIFIED:
            continue
        compared["boxqp"] += 1
        assert residual <= tolerance
        assert np.all(tau >= problem.lower) and np.all(tau <= problem.upper)
        assert objective == pytest.approx(problem.objective(tau), rel=1e-13)
        verdict = prove_optimal(problem, tau)
        assert verdict.proven, (case.family, verdict.describe())
        daqp = qp._solve_daqp(problem, None)
        if daqp.status is Status.OPTIMAL:
            compared["daqp"] += 1
            assert _close(objective, problem.objective(daqp.tau), problem, tau), case.family
        reference = reference_optimum(problem)
        if reference.feasible:
            compared["reference"] += 1
            assert objective <= reference.objective * (1 + GAP) + allowance(problem, tau), \
                case.family
    assert compared["boxqp"] >= 0.75 * compared["reachable"], compared
    assert compared["daqp"] >= 0.7 * compared["boxqp"] and compared["reference"] > 0


def test_certified_results_match_daqp_on_the_campaign_families():
    # More draws of the original families (the benchmark's set), against DAQP only.
    qp = FastQP()
    certified = 0
    for case in cases(260, seed=11):
        problem = case.problem
        code, tau, _, _, objective = _solve(problem)
        if code != boxqp.CERTIFIED:
            continue
        certified += 1
        daqp = qp._solve_daqp(problem, None)
        if daqp.status is Status.OPTIMAL:
            assert _close(objective, problem.objective(daqp.tau), problem, tau), case.family
        elif daqp.status is Status.SUBOPTIMAL:
            assert objective <= problem.objective(daqp.tau) * (1 + GAP) + \
                allowance(problem, tau), case.family
    assert certified >= 200


@pytest.mark.parametrize("weighted", [False, True])
def test_two_stages_against_bvls_and_the_reference(weighted):
    # Unreachable demands: stage one is the least (weighted) residual, as scipy's BVLS
    # finds it; stage two the least cost of what it reaches, as Clarabel finds it.
    rng = np.random.default_rng(5)
    solved = 0
    for case in cases(240, seed=2, families=["unreachable", "mixed", "one_sided_bounds"]):
        problem = case.problem
        if case.reachable:
            continue
        if weighted:
            problem = problem.with_policy("least_residual",
                                          10.0 ** rng.uniform(-2, 2, size=problem.m))
        weights = np.ones(problem.m) if problem.demand_weights is None \
            else problem.demand_weights
        second = np.clip(np.zeros(problem.n), problem.lower, problem.upper)  # the start
        code, least, residual, _, _ = boxqp.least_residual_two_stage(
            problem.A, problem.b, weights, problem.cost, problem.lower, problem.upper,
            second, RESIDUAL_TOL, TIE_BREAK_WEIGHT)
        if code != boxqp.SOLVED:
            continue
        solved += 1
        assert np.all(second >= problem.lower) and np.all(second <= problem.upper)
        live = problem.lower < problem.upper
        M = problem.A[:, live] * weights[:, None]
        rest = weights * (problem.b - problem.A[:, ~live] @ problem.lower[~live])
        scipy_best = lsq_linear(M, rest, bounds=(problem.lower[live], problem.upper[live]),
                                method="bvls", tol=1e-15, lsq_solver="exact")
        best = np.linalg.norm(M @ scipy_best.x - rest)
        first = np.empty(problem.n)  # stage one alone, from the same start
        assert boxqp.bounded_least_squares(problem.A, problem.b, weights, problem.lower,
                                           problem.upper, np.clip(np.zeros(problem.n),
                                           problem.lower, problem.upper), first)
        for tau in (first, second):
            ours = np.linalg.norm(weights * (problem.A @ tau - problem.b))
            assert ours <= best * (1 + 1e-7) + 1e-9 * np.linalg.norm(rest), case.family
        assert least == pytest.approx(np.abs(problem.A @ first - problem.b).max(), rel=1e-12)
        assert residual == pytest.approx(np.abs(problem.A @ second - problem.b).max(), rel=1e-12)
        reached = problem.with_policy().with_demand(problem.A @ first)
        verdict = prove_optimal(reached, second)
        assert verdict.proven, (case.family, verdict.describe())
    assert solved >= 20


def test_bounded_least_squares_matches_scipy_on_rank_deficient_boxes():
    rng = np.random.default_rng(9)
    for _ in range(60):
        m, n = rng.integers(1, 7), rng.integers(1, 10)
        A = rng.normal(size=(m, n))
        if n > 1 and rng.random() < 0.4:
            A[:, 1] = A[:, 0]  # duplicate column
        if m > 1 and rng.random() < 0.3:
            A[1] = 2.0 * A[0]  # dependent row
        lower, upper = -rng.uniform(0, 2, n), rng.uniform(0, 2, n)
        b = rng.normal(scale=4.0, size=m)
        tau = np.empty(n)
        assert boxqp.bounded_least_squares(A, b, np.ones(m), lower, upper, np.zeros(n), tau)
        assert np.all(tau >= lower) and np.all(tau <= upper)
        reference = lsq_linear(A, b, bounds=(lower, upper), method="bvls", tol=1e-15,
                               lsq_solver="exact").x
        best = np.linalg.norm(A @ reference - b)
        assert np.linalg.norm(A @ tau - b) <= best * (1 + 1e-9) + 1e-12


def test_kkt_without_free_slopes_is_the_certificates_bit_for_bit():
    rng = np.random.default_rng(4)
    for _ in range(200):
        m, n = rng.integers(1, 6), rng.integers(1, 9)
        A = rng.normal(size=(m, n)) * (rng.random((m, n)) < 0.8)
        cost = rng.uniform(0, 2, n) * (rng.random(n) < 0.5)
        tau = rng.normal(size=n)
        lower, upper = tau - rng.uniform(0, 1, n) * (rng.random(n) < 0.8), tau + 1.0
        y = rng.normal(size=m)
        np.testing.assert_array_equal(
            kkt.without_free_slopes(A, cost, tau, lower, upper, y, 1e-9),
            certificate.without_free_slopes(A, cost, tau, lower, upper, y, 1e-9))


def test_fast_path_is_the_base_class_path_bit_for_bit_and_repeatable():
    qp = make_allocator("qp")
    for case in cases(60, seed=4):
        problem = case.problem
        fast = qp.allocate(problem)
        again = qp.allocate(problem)
        checked = qp._timed(qp._solve, problem, None)  # the base class's checks
        for other in (again, checked):
            assert other.status is fast.status
            np.testing.assert_array_equal(other.tau, fast.tau)
            assert other.objective == fast.objective and other.residual == fast.residual
        assert np.isfinite(fast.tau).all() and fast.solve_time > 0
        if fast.info.get("path") == "boxqp" and fast.status is Status.OPTIMAL:
            assert fast.residual <= problem.demand_tolerance(fast.tau)
            assert fast.bound_violation == 0.0 == problem.bound_violation(fast.tau)
            assert fast.objective == pytest.approx(problem.objective(fast.tau), rel=1e-13)


def test_fast_path_answers_the_uvms_shape_and_falls_back_where_the_tie_break_moves_it():
    qp = make_allocator("qp")
    upper = np.r_[145.6, 145.6, 100, 20, 20, 30, 8, 8, 6, 8, 8, 6]
    actuators = ActuatorSet(np.r_[np.zeros(6), np.ones(6)], -upper, upper)
    rng = np.random.default_rng(0)
    A = np.zeros((4, 12))
    A[0, 0] = A[1, 1] = A[2, 5] = 1.0
    A[:, 6:] = rng.normal(scale=2.0, size=(4, 6))
    problem = actuators.problem(A, [20.0, -10.0, 3.0, 40.0])
    result = qp.allocate(problem)
    assert result.status is Status.OPTIMAL and result.info["path"] == "boxqp"
    assert prove_optimal(problem, result.tau).proven
    # Costs over 20 decades with zero costs beside them: the tie-break (1e-9 of the largest)
    # outweighs the cheapest real cost and moves the optimum; the kernel's second attempt,
    # with the tie-break relative to the cheapest cost, is certified.
    skewed = AllocationProblem([[1.0, 1.0, 1.0]], [1.0], [1e10, 1e-10, 0.0],
                               [-1.0, -1.0, -0.5], [1.0, 1.0, 0.5])
    result = qp.allocate(skewed)
    assert result.status is Status.OPTIMAL and result.info["path"] == "boxqp"
    assert prove_optimal(skewed, result.tau).proven
    # Columns over 12 decades against costs of one scale: where the compiled method does
    # not certify, DAQP's path behind it answers (and is proven).
    behind = 0
    for case in cases(150, seed=3, families=["column_scales"]):
        if _solve(case.problem)[0] == boxqp.CERTIFIED:
            continue
        result = qp.allocate(case.problem)
        assert result.info["path"] != "boxqp" and result.success
        if result.status is Status.OPTIMAL:
            assert prove_optimal(case.problem, result.tau).proven
        behind += 1
    assert behind > 0


def test_per_step_bounds_and_demand_weights_take_the_fast_path():
    qp = make_allocator("qp")
    actuators = ActuatorSet([0.0, 1.0, 1.0, 2.0], -np.ones(4), np.ones(4))
    A = np.array([[1.0, 1.0, 0.0, 1.0], [0.0, 1.0, 1.0, -1.0]])
    problem = actuators.problem(A, [0.5, 0.2]).updated(lower=[-0.1, -1.0, -1.0, -1.0])
    result = qp.allocate(problem)
    assert result.status is Status.OPTIMAL and result.info["path"] == "boxqp"
    assert result.tau[0] >= -0.1
    weighted = actuators.problem(A, [10.0, -10.0], demand_weights=[100.0, 1.0])
    result = qp.allocate(weighted)
    assert result.status is Status.INFEASIBLE and result.info["path"] == "boxqp"
    # The heavily weighted first row is met as far as the box allows.
    assert (A @ result.tau)[0] == pytest.approx(3.0, rel=1e-9)


def test_problem_arrays_are_row_major_whatever_the_input():
    # The compiled entry point takes them as C-ordered without checking.
    A = np.asfortranarray(np.arange(8, dtype=np.int64).reshape(2, 4))
    problem = AllocationProblem(A, [1, 2], np.ones(4))
    assert problem.A.flags.c_contiguous and not problem.A.flags.writeable
    assert problem.updated(np.asfortranarray(np.ones((2, 4)))).A.flags.c_contiguous
    result = make_allocator("qp").allocate(problem)
    assert result.status is Status.OPTIMAL
    np.testing.assert_allclose(problem.A @ result.tau, problem.b, atol=1e-12)


def test_make_allocation_is_the_dataclass():
    tau = np.arange(3.0)
    made = make_allocation(tau, Status.OPTIMAL, 1.0, 2.0, 0.0, 1e-6, {"solver": "x"}, None)
    plain = Allocation(tau, Status.OPTIMAL, 1.0, 2.0, 0.0, 1e-6, {"solver": "x"}, None)
    assert made == plain and repr(made) == repr(plain) and type(made) is Allocation
    with pytest.raises(AttributeError):
        made.objective = 3.0


def test_compiled_kernels_know_the_certificate_they_were_built_with():
    # numba's cache does not see changes in the files a cached kernel calls into (the
    # certificate): the kernels carry a fingerprint of those sources, checked at warm-up.
    make_allocator("qp")
    assert boxqp._built_with() == boxqp._SOURCES
    assert boxqp.ensure_fresh() is False
