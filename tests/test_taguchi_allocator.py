"""``taguchi`` as an allocator: the interface, its options, bad input, the optimum, any
size. The paper's set-up (start ``W_fixed``, the six joints, L27) is
:func:`models.paper.taguchi_allocator`; the defaults derive from the problem."""

import numpy as np
import pytest

from allocation import AllocationProblem, AllocatorTags, Status, make_allocator
from allocation.base import within_bounds
from allocation.wpi import weighted_pseudoinverse
from benchmarks.problems import uvms_like_problems
from models.paper import fixed_allocator, taguchi_allocator, w_fixed
from taguchi import TaguchiAllocator, determine_looped


@pytest.fixture(scope="module")
def problems():
    return uvms_like_problems(30, seed=1)


def joint_y(tau: np.ndarray) -> float:
    return float(np.sum(tau[6:] ** 2))


def assert_status_tells_the_bounds(problem, result):
    """Demand met: SUBOPTIMAL inside the bounds, BOUNDS_VIOLATED (never a success) outside."""
    assert result.residual <= 1e-8 * max(1.0, np.abs(problem.b).max())
    if within_bounds(problem, result.bound_violation):
        assert result.status is Status.SUBOPTIMAL and result.success
    else:
        assert result.status is Status.BOUNDS_VIOLATED and not result.success


def test_tags():
    assert TaguchiAllocator.tags == AllocatorTags(searching=True, respects_bounds=False)
    assert make_allocator("taguchi").tags.searching


def test_registry_makes_it_with_options():
    allocator = make_allocator("taguchi", iterations=5, return_best=True)
    assert isinstance(allocator, TaguchiAllocator)
    assert allocator.name == "taguchi"
    assert allocator.iterations == 5 and allocator.return_best


def test_allocate_applies_the_determined_weights(problems):
    allocator = taguchi_allocator()
    for problem in problems[:10]:
        result = allocator.allocate(problem)
        info = result.info
        assert_status_tells_the_bounds(problem, result)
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


def test_reallocate_before_any_search_is_the_start(problems):
    # The paper's set-up: W_fixed, the fixed baseline.
    taguchi, fixed = taguchi_allocator(), fixed_allocator()
    result = taguchi.reallocate(problems[0])
    np.testing.assert_allclose(result.tau, fixed.allocate(problems[0]).tau, rtol=1e-12)
    assert result.info["iterations"] == 0 and result.info["applied"] == "start"
    assert taguchi.last_weights is None
    # The defaults: the problem's tie-break cost, the default wpi.
    generic = TaguchiAllocator().reallocate(problems[0])
    np.testing.assert_array_equal(generic.info["applied_weights"],
                                  problems[0].actuators.tie_break_cost)
    np.testing.assert_allclose(generic.tau, make_allocator("wpi").allocate(problems[0]).tau,
                               rtol=1e-12)


def test_reallocate_reuses_the_last_weights_without_searching(problems):
    allocator = taguchi_allocator()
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
    assert not np.allclose(taguchi_allocator().allocate(other).info["applied_weights"], weights)


def test_reset_true_restarts_from_the_start_weights(problems):
    allocator = taguchi_allocator()
    first = allocator.allocate(problems[2])
    second = allocator.allocate(problems[2])
    np.testing.assert_array_equal(first.tau, second.tau)
    np.testing.assert_array_equal(second.info["weights"][0], w_fixed())
    generic = TaguchiAllocator()
    generic.allocate(problems[2])
    np.testing.assert_array_equal(generic.allocate(problems[3]).info["weights"][0],
                                  problems[3].actuators.tie_break_cost)


def test_reset_false_carries_weights_and_widths(problems):
    allocator = taguchi_allocator(reset=False)
    first = allocator.allocate(problems[2])
    second = allocator.allocate(problems[3])
    np.testing.assert_array_equal(second.info["weights"][0], first.info["weights"][-1])
    np.testing.assert_array_equal(second.info["d"][0], first.info["d"][-1])
    assert np.any(second.info["d"][0] < 0.5)


def test_reset_weights_carries_weights_and_restarts_widths(problems):
    allocator = taguchi_allocator(reset="weights")
    first = allocator.allocate(problems[2])
    second = allocator.allocate(problems[3])
    np.testing.assert_array_equal(second.info["weights"][0], first.info["weights"][-1])
    np.testing.assert_array_equal(second.info["d"][0], 0.5)


def test_return_best_is_never_worse_than_w_fixed_nor_the_paper(problems):
    best, paper, fixed = taguchi_allocator(return_best=True), taguchi_allocator(), \
        fixed_allocator()
    chosen = []
    for problem in problems:
        y_best = best.allocate(problem)
        chosen.append(y_best.info["applied"])
        assert joint_y(y_best.tau) <= joint_y(fixed.allocate(problem).tau) * (1 + 1e-12)
        assert joint_y(y_best.tau) <= joint_y(paper.allocate(problem).tau) * (1 + 1e-12)
    assert "best" in chosen  # the option changes something on these problems


@pytest.mark.parametrize("make", [TaguchiAllocator, taguchi_allocator])
def test_no_mode_beats_the_exact_optimum(problems, make):
    exact = make_allocator("qp")
    for options in ({}, {"return_best": True}, {"objective": "limit_aware"}):
        allocator = make(**options)
        for problem in problems:
            free = AllocationProblem(problem.A, problem.b, problem.cost)
            optimum = exact.allocate(free)
            assert optimum.status is Status.OPTIMAL
            result = allocator.allocate(problem)
            assert result.objective >= optimum.objective * (1 - 1e-7) - 1e-9


def test_limit_aware_breaks_bounds_less_often():
    problems = uvms_like_problems(60, seed=2)
    paper, aware = taguchi_allocator(), taguchi_allocator(objective="limit_aware")
    results = {"paper": [paper.allocate(p) for p in problems],
               "aware": [aware.allocate(p) for p in problems]}
    for problem, result in zip(problems * 2, results["paper"] + results["aware"], strict=True):
        assert_status_tells_the_bounds(problem, result)
    broken = {name: sum(r.status is Status.BOUNDS_VIOLATED for r in rs)
              for name, rs in results.items()}
    assert 0 < broken["paper"]  # the paper's search breaks bounds here ...
    assert broken["aware"] < broken["paper"]  # ... the limit-aware one less often


def test_deadline_returns_after_one_round(problems):
    result = TaguchiAllocator(deadline=1e-12).allocate(problems[0])
    assert_status_tells_the_bounds(problems[0], result)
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
    result = TaguchiAllocator().allocate(problem)
    assert result.status is Status.SUBOPTIMAL and result.info["array"] == "L9"
    assert result.info["weights"].shape == (9, 4)
    # Start: the tie-break cost (the zero cost becomes 1e-9 * max(cost)); y = the cost.
    np.testing.assert_array_equal(result.info["weights"][0], [1.0, 1.0, 2e-9, 2.0])
    assert result.info["y"] == pytest.approx(result.objective)


def test_problem_too_large_for_the_array_raises_naming_it(problems):
    allocator = TaguchiAllocator(array="L9")
    with pytest.raises(ValueError, match="array"):
        allocator.prepare(12)
    for call in (allocator.allocate, allocator.reallocate):
        with pytest.raises(ValueError, match="array L9 has 4 columns"):
            call(problems[0])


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
    ({"initial_weights": np.ones(14), "array": "L27"}, "array"),
    ({"initial_weights": np.ones(4), "counted": [6]}, "counted"),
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


def test_options_that_do_not_fit_the_problem_raise_at_allocate():
    problem = AllocationProblem(np.eye(2, 4), [1.0, 1.0], np.ones(4))
    for options, message in (({"counted": [5]}, "counted index 5 out of range for 4"),
                             ({"initial_weights": np.ones(12)},
                              "initial_weights have 12 entries, problem has 4"),
                             ({"array": "L3"}, "array L3 has 1 columns")):
        allocator = TaguchiAllocator(**options)
        for call in (allocator.allocate, allocator.reallocate):
            with pytest.raises(ValueError, match=message):
                call(problem)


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


def _problem_of_size(n: int, seed: int, m: int | None = None,
                     zero_costs: bool = True) -> AllocationProblem:
    rng = np.random.default_rng(seed)
    m = (1 if n == 1 else min(n - 1, 4)) if m is None else m
    cost = rng.uniform(0.5, 2.0, size=n)
    if zero_costs:
        cost[rng.random(n) < 0.3] = 0.0
    upper = rng.uniform(1.0, 5.0, size=n)
    return AllocationProblem(rng.normal(size=(m, n)), rng.normal(size=m), cost, -upper, upper)


@pytest.mark.parametrize("engine", ["numpy", "numba"])
@pytest.mark.parametrize("n", [1, 2, 3, 13, 14, 27, 40])
def test_any_size_gives_a_finite_result(n, engine):
    allocator = TaguchiAllocator(engine=engine)
    problem = _problem_of_size(n, seed=n)
    result = allocator.allocate(problem)
    assert np.all(np.isfinite(result.tau)) and result.status is not Status.FAILED, result.info
    assert_status_tells_the_bounds(problem, result)
    assert result.info["array"] == {1: "L3", 2: "L9", 3: "L9", 13: "L27"}.get(
        n, "L81")
    assert result.info["weights"].shape == (9, n) and "error" not in result.info
    np.testing.assert_array_equal(result.info["weights"][0], problem.actuators.tie_break_cost)
    assert result.info["y"] == pytest.approx(result.objective)
    again = allocator.reallocate(problem)
    np.testing.assert_array_equal(again.tau, result.tau)


def test_engines_agree_on_every_size():
    for n in (1, 2, 3, 13, 14, 27, 40):
        # Positive costs: start weights of like magnitude, y accurate to round-off.
        problem = _problem_of_size(n, seed=100 + n, zero_costs=False)
        numpy_result, numba_result = (TaguchiAllocator(engine=engine).allocate(problem)
                                      for engine in ("numpy", "numba"))
        np.testing.assert_array_equal(numba_result.info["types"], numpy_result.info["types"])
        np.testing.assert_allclose(numba_result.info["weights"], numpy_result.info["weights"],
                                   rtol=1e-12)
        np.testing.assert_allclose(numba_result.tau, numpy_result.tau, rtol=1e-9, atol=1e-12)
        # Zero costs: start weights 1e-9 apart make A W^-1 A^T ill-conditioned, y is then
        # accurate to about 1e-7 and the engines may settle a near-tie differently; their
        # objectives still agree.
        problem = _problem_of_size(n, seed=200 + n)
        numpy_result, numba_result = (TaguchiAllocator(engine=engine).allocate(problem)
                                      for engine in ("numpy", "numba"))
        assert numba_result.objective == pytest.approx(numpy_result.objective, rel=1e-6,
                                                       abs=1e-12)


def test_when_weights_cannot_change_tau_the_search_does_not_move():
    # One actuator, or square A: tau = A^-1 b whatever the weights; y differs only by
    # round-off, which is a tie.
    for problem in (_problem_of_size(1, seed=3), _problem_of_size(1, seed=4, zero_costs=False),
                    _problem_of_size(3, seed=4, m=3, zero_costs=False)):
        for engine in ("numpy", "numba"):
            result = TaguchiAllocator(engine=engine).allocate(problem)
            assert (result.info["types"] == "M").all()
            np.testing.assert_array_equal(result.info["applied_weights"],
                                          problem.actuators.tie_break_cost)


def test_one_object_alternates_sizes_and_shapes_without_stale_state():
    small, large, wide = (_problem_of_size(5, seed=1), uvms_like_problems(1, seed=6)[0],
                          _problem_of_size(5, seed=2, m=2))
    for reset in (True, False, "weights"):
        allocator = TaguchiAllocator(reset=reset)
        fresh = {id(p): TaguchiAllocator(reset=reset).allocate(p) for p in (small, large)}
        first_small = allocator.allocate(small)
        first_large = allocator.allocate(large)  # a new size: its own start, not small's
        np.testing.assert_array_equal(first_large.info["weights"][0],
                                      large.actuators.tie_break_cost)
        np.testing.assert_array_equal(first_large.tau, fresh[id(large)].tau)
        np.testing.assert_array_equal(first_small.tau, fresh[id(small)].tau)
        # reallocate uses the weights determined for that size
        np.testing.assert_array_equal(allocator.reallocate(small).info["applied_weights"],
                                      first_small.info["applied_weights"])
        np.testing.assert_array_equal(allocator.reallocate(large).info["applied_weights"],
                                      first_large.info["applied_weights"])
        np.testing.assert_array_equal(allocator.last_weights, first_large.info["applied_weights"])
        # another shape of the same size (m = 2): the size's state carries over
        second_small = allocator.allocate(wide)
        start = (wide.actuators.tie_break_cost if reset is True
                 else first_small.info["applied_weights"])
        np.testing.assert_array_equal(second_small.info["weights"][0], start)
        expected_d = (first_small.info["d"][-1] if reset is False else np.full(5, 0.5))
        np.testing.assert_array_equal(second_small.info["d"][0], expected_d)
        np.testing.assert_array_equal(allocator.last_weights_for(5),
                                      second_small.info["applied_weights"])
        np.testing.assert_array_equal(allocator.last_weights_for(12),
                                      first_large.info["applied_weights"])


def test_reallocate_on_a_size_never_determined_uses_its_start_weights(problems):
    allocator = taguchi_allocator()
    allocator.allocate(problems[0])  # 12 actuators, W_fixed start
    generic = TaguchiAllocator()
    generic.allocate(problems[0])
    other = _problem_of_size(7, seed=5)
    assert generic.last_weights_for(7) is None
    result = generic.reallocate(other)
    assert result.info["iterations"] == 0 and result.info["applied"] == "start"
    np.testing.assert_array_equal(result.info["applied_weights"], other.actuators.tie_break_cost)
    np.testing.assert_allclose(result.tau, make_allocator("wpi").allocate(other).tau,
                               rtol=1e-12)
    # the paper's set-up fixes n = 12 (W_fixed): another size is a configuration error
    with pytest.raises(ValueError, match="initial_weights"):
        allocator.reallocate(other)


def test_a_result_outside_the_bounds_is_never_success():
    problem = uvms_like_problems(1, seed=11)[0]
    tight = AllocationProblem(problem.A, problem.b, problem.cost, problem.lower * 1e-3,
                              problem.upper * 1e-3)
    for allocator in (TaguchiAllocator(), taguchi_allocator(), make_allocator("wpi"),
                      fixed_allocator()):
        result = allocator.allocate(tight)
        assert result.status is Status.BOUNDS_VIOLATED and not result.success
        assert result.bound_violation > 0 and result.residual < 1e-8


@pytest.mark.parametrize("name", ["wpi", "taguchi"])
def test_dead_actuators_are_held_by_the_pseudoinverse_methods(name):
    # A dead thruster (lower == upper) stays where it is; the others meet the demand.
    rng = np.random.default_rng(4)
    A = rng.normal(size=(3, 8))
    lower, upper = -10 * np.ones(8), 10 * np.ones(8)
    lower[[1, 5]] = upper[[1, 5]] = [0.0, 2.0]
    problem = AllocationProblem(A, rng.normal(size=3), np.ones(8), lower, upper)
    allocator = make_allocator(name)
    for result in (allocator.allocate(problem), allocator.reallocate(problem)):
        assert result.tau[[1, 5]].tolist() == [0.0, 2.0], name
        assert result.residual <= 1e-8 * max(1.0, np.abs(problem.b).max()), name
        assert result.status is Status.SUBOPTIMAL, (name, result.status)
