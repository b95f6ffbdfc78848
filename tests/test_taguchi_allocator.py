"""``taguchi`` as an allocator: the interface, its options, bad input, the optimum."""

import numpy as np
import pytest

from allocation import AllocationProblem, Status, make_allocator, w_fixed
from allocation.wpi import weighted_pseudoinverse
from benchmarks.problems import uvms_like_problems
from taguchi import TaguchiAllocator, determine_looped


@pytest.fixture(scope="module")
def problems():
    return uvms_like_problems(30, seed=1)


def joint_y(tau: np.ndarray) -> float:
    return float(np.sum(tau[6:] ** 2))


def test_registry_makes_it_with_options():
    allocator = make_allocator("taguchi", iterations=5, return_best=True)
    assert isinstance(allocator, TaguchiAllocator)
    assert allocator.name == "taguchi"
    assert allocator.iterations == 5 and allocator.return_best


def test_allocate_applies_the_determined_weights(problems):
    allocator = TaguchiAllocator()
    for problem in problems[:10]:
        result = allocator.allocate(problem)
        info = result.info
        assert result.status is Status.SUBOPTIMAL
        assert result.residual <= 1e-8 * max(1.0, np.abs(problem.b).max())
        assert info["solver"] == "taguchi" and info["iterations"] == 8
        assert info["weights"].shape == (9, 12) and info["d"].shape == (9, 12)
        assert info["best_y"].shape == (8,) and info["types"].shape == (8, 12)
        assert info["sn"].shape == (8, 12, 3)
        np.testing.assert_array_equal(info["weights"][0], w_fixed())
        np.testing.assert_array_equal(info["d"][0], 0.5)
        np.testing.assert_array_equal(info["applied_weights"], info["weights"][-1])
        np.testing.assert_allclose(result.tau, weighted_pseudoinverse(
            problem.A, problem.b, info["weights"][-1]), rtol=1e-12, atol=1e-12)
        assert info["y"] == pytest.approx(result.objective)  # cost is the joints here
        reference = determine_looped(problem.A, problem.b, w_fixed(), np.full(12, 0.5), 8,
                                     range(6, 12))
        np.testing.assert_allclose(info["weights"], reference, rtol=1e-12)


def test_reallocate_before_any_search_is_w_fixed(problems):
    taguchi, fixed = TaguchiAllocator(), make_allocator("wpi")
    result = taguchi.reallocate(problems[0])
    np.testing.assert_allclose(result.tau, fixed.allocate(problems[0]).tau, rtol=1e-12)
    assert result.info["iterations"] == 0 and result.info["applied"] == "reused"
    assert taguchi.last_weights is None


def test_reallocate_reuses_the_last_weights_without_searching(problems):
    allocator = TaguchiAllocator()
    searched = allocator.allocate(problems[0])
    other = problems[1]
    reused = allocator.reallocate(other)
    weights = searched.info["applied_weights"]
    np.testing.assert_allclose(reused.tau, weighted_pseudoinverse(other.A, other.b, weights),
                               rtol=1e-12)
    assert reused.info["iterations"] == 0
    np.testing.assert_array_equal(reused.info["applied_weights"], weights)
    np.testing.assert_array_equal(allocator.last_weights, weights)
    # a fresh search on the other problem would have chosen other weights
    assert not np.allclose(TaguchiAllocator().allocate(other).info["applied_weights"], weights)


def test_reset_true_restarts_from_w_fixed(problems):
    allocator = TaguchiAllocator()
    first = allocator.allocate(problems[2])
    second = allocator.allocate(problems[2])
    np.testing.assert_array_equal(first.tau, second.tau)
    np.testing.assert_array_equal(second.info["weights"][0], w_fixed())


def test_reset_false_carries_weights_and_widths(problems):
    allocator = TaguchiAllocator(reset=False)
    first = allocator.allocate(problems[2])
    second = allocator.allocate(problems[3])
    np.testing.assert_array_equal(second.info["weights"][0], first.info["weights"][-1])
    np.testing.assert_array_equal(second.info["d"][0], first.info["d"][-1])
    assert np.any(second.info["d"][0] < 0.5)


def test_reset_weights_carries_weights_and_restarts_widths(problems):
    allocator = TaguchiAllocator(reset="weights")
    first = allocator.allocate(problems[2])
    second = allocator.allocate(problems[3])
    np.testing.assert_array_equal(second.info["weights"][0], first.info["weights"][-1])
    np.testing.assert_array_equal(second.info["d"][0], 0.5)


def test_return_best_is_never_worse_than_w_fixed_nor_the_paper(problems):
    best, paper, fixed = TaguchiAllocator(return_best=True), TaguchiAllocator(), \
        make_allocator("wpi")
    chosen = []
    for problem in problems:
        y_best = best.allocate(problem)
        chosen.append(y_best.info["applied"])
        assert joint_y(y_best.tau) <= joint_y(fixed.allocate(problem).tau) * (1 + 1e-12)
        assert joint_y(y_best.tau) <= joint_y(paper.allocate(problem).tau) * (1 + 1e-12)
    assert "best" in chosen  # the option changes something on these problems


def test_no_mode_beats_the_exact_optimum(problems):
    exact = make_allocator("qp")
    for options in ({}, {"return_best": True}, {"objective": "limit_aware"}):
        allocator = TaguchiAllocator(**options)
        for problem in problems:
            free = AllocationProblem(problem.A, problem.b, problem.cost)
            optimum = exact.allocate(free)
            assert optimum.status is Status.OPTIMAL
            result = allocator.allocate(problem)
            assert result.objective >= optimum.objective * (1 - 1e-7) - 1e-9


def test_limit_aware_breaks_bounds_less_often():
    problems = uvms_like_problems(60, seed=2)
    paper, aware = TaguchiAllocator(), TaguchiAllocator(objective="limit_aware")
    broken_paper = sum(paper.allocate(p).bound_violation > 1e-6 for p in problems)
    broken_aware = sum(aware.allocate(p).bound_violation > 1e-6 for p in problems)
    assert broken_aware < broken_paper


def test_deadline_returns_after_one_round(problems):
    result = TaguchiAllocator(deadline=1e-12).allocate(problems[0])
    assert result.status is Status.SUBOPTIMAL
    assert result.info["iterations"] == 1 and result.info["deadline_hit"]
    np.testing.assert_array_equal(result.info["applied_weights"], result.info["weights"][1])


def test_initial_weights_and_counted_options(problems):
    start = np.linspace(1.0, 12.0, 12)
    result = TaguchiAllocator(initial_weights=start, counted=[9, 10, 11]).allocate(problems[0])
    np.testing.assert_array_equal(result.info["weights"][0], start)
    reference = determine_looped(problems[0].A, problems[0].b, start, np.full(12, 0.5), 8,
                                 [9, 10, 11])
    np.testing.assert_allclose(result.info["weights"], reference, rtol=1e-12)


def test_other_actuator_counts_use_the_cost_and_a_fitting_array():
    rng = np.random.default_rng(0)
    problem = AllocationProblem(rng.normal(size=(2, 4)), [1.0, -2.0], [1.0, 1.0, 0.0, 2.0])
    result = TaguchiAllocator(array="auto").allocate(problem)
    assert result.status is Status.SUBOPTIMAL and result.info["array"] == "L9"
    assert result.info["weights"].shape == (9, 4)
    np.testing.assert_array_equal(result.info["weights"][0], 1.0)
    assert result.info["y"] == pytest.approx(result.objective)


def test_problem_too_large_for_the_array_fails_naming_it(problems):
    allocator = TaguchiAllocator(array="L9")
    with pytest.raises(ValueError, match="array"):
        allocator.prepare(12)
    result = allocator.allocate(problems[0])
    assert result.status is Status.FAILED
    assert "array" in result.info["error"]
    assert np.all(np.isfinite(result.tau))


def test_rank_deficient_problem_skips_the_search_without_failing():
    A = np.zeros((4, 12))
    A[0, 0] = A[1, 1] = 1.0
    A[2, 6:] = A[3, 6:] = np.arange(1.0, 7.0)  # two equal rows
    problem = AllocationProblem(A, [1.0, 2.0, 3.0, 3.0], np.r_[np.zeros(6), np.ones(6)])
    result = TaguchiAllocator().allocate(problem)
    assert result.status is Status.SUBOPTIMAL
    assert "search skipped" in result.info["error"]
    assert result.residual < 1e-8


@pytest.mark.parametrize(("options", "name"), [
    ({"initial_weights": np.r_[w_fixed()[:11], 0.0]}, "initial_weights"),
    ({"initial_weights": np.r_[w_fixed()[:11], -1.0]}, "initial_weights"),
    ({"initial_weights": np.r_[w_fixed()[:11], np.nan]}, "initial_weights"),
    ({"initial_weights": np.r_[w_fixed()[:11], np.inf]}, "initial_weights"),
    ({"initial_weights": np.ones((2, 12))}, "initial_weights"),
    ({"initial_weights": np.ones(14)}, "array"),
    ({"d0": 0.0}, "d0"), ({"d0": 1.0}, "d0"), ({"d0": -0.5}, "d0"), ({"d0": np.nan}, "d0"),
    ({"d0": "0.5"}, "d0"),
    ({"s_scale": 0.0}, "s_scale"), ({"s_scale": 1.0}, "s_scale"), ({"s_scale": 2}, "s_scale"),
    ({"array": "L8"}, "array"), ({"array": "L27x"}, "array"),
    ({"array": "L9", "counted": [6, 7]}, "counted"),
    ({"iterations": 0}, "iterations"), ({"iterations": 2.5}, "iterations"),
    ({"iterations": True}, "iterations"),
    ({"reset": "yes"}, "reset"), ({"reset": 1}, "reset"),
    ({"deadline": 0.0}, "deadline"), ({"deadline": -1.0}, "deadline"),
    ({"deadline": np.inf}, "deadline"),
    ({"objective": "fast"}, "objective"),
    ({"penalty": 0.0}, "penalty"), ({"penalty": np.nan}, "penalty"),
    ({"counted": []}, "counted"), ({"counted": [-1]}, "counted"), ({"counted": [6, 6]}, "counted"),
    ({"counted": [6.5]}, "counted"), ({"counted": "joints"}, "counted"),
    ({"return_best": 1}, "return_best"),
])
def test_bad_options_raise_naming_the_option(options, name):
    with pytest.raises(ValueError, match=name):
        TaguchiAllocator(**options)


def test_counted_index_beyond_the_problem_fails_at_allocate():
    problem = AllocationProblem(np.eye(2, 4), [1.0, 1.0], np.ones(4))
    result = TaguchiAllocator(counted=[5]).allocate(problem)
    assert result.status is Status.FAILED and "counted" in result.info["error"]


def test_engine_option():
    assert make_allocator("taguchi").engine == "numba"  # numba is a dependency
    assert make_allocator("taguchi", engine="numpy").engine == "numpy"
    with pytest.raises(ValueError, match="engine"):
        make_allocator("taguchi", engine="gpu")


@pytest.mark.parametrize("engine", ["numpy", "numba"])
def test_overflowing_or_singular_problems_skip_the_search_and_stay_finite(engine):
    allocator = make_allocator("taguchi", engine=engine)
    rng = np.random.default_rng(2)
    huge = AllocationProblem(rng.normal(size=(4, 12)) * 1e200, rng.normal(size=4),
                             np.r_[np.zeros(6), np.ones(6)])
    A = rng.normal(size=(4, 12))
    A[3] = A[0]
    singular = AllocationProblem(A, A @ rng.normal(size=12), np.r_[np.zeros(6), np.ones(6)])
    for problem in (huge, singular):
        result = allocator.allocate(problem)
        assert np.all(np.isfinite(result.tau))
        assert result.status is not Status.FAILED, result.info
        assert result.info["error"].startswith("search skipped")
