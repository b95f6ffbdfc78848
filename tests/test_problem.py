"""AllocationProblem validates its arguments and names the bad one."""

import numpy as np
import pytest

from allocation import ActuatorSet, AllocationProblem

A = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, -1.0]])
GOOD = {"A": A, "b": [1.0, 2.0], "cost": [1.0, 0.0, 2.0], "lower": [-1.0, -np.inf, -2.0],
        "upper": [1.0, np.inf, 2.0], "names": ["a", "b", "c"]}


def test_good_problem_is_read_only():
    problem = AllocationProblem(**GOOD)
    assert problem.n == 3 and problem.m == 2 and problem.has_bounds
    with pytest.raises(ValueError):
        problem.A[0, 0] = 5.0
    assert problem.objective(np.array([1.0, 1.0, 1.0])) == pytest.approx(3.0)
    assert problem.residual(np.array([1.0, 2.0, 0.0])) == 0.0
    assert problem.bound_violation(np.array([1.5, 0.0, -2.5])) == pytest.approx(0.5)


@pytest.mark.parametrize(("changes", "argument"), [
    ({"A": [1.0, 2.0, 3.0]}, "A"),
    ({"A": np.zeros((2, 0))}, "A"),
    ({"A": [[1.0, np.nan, 0.0], [0.0, 1.0, 0.0]]}, "A"),
    ({"A": [["x", 0, 0], [0, 1, 0]]}, "A"),
    ({"b": [1.0]}, "b"),
    ({"b": [1.0, np.inf]}, "b"),
    ({"cost": [1.0, 1.0]}, "cost"),
    ({"cost": [1.0, -1.0, 1.0]}, "cost"),
    ({"cost": [1.0, np.nan, 1.0]}, "cost"),
    ({"lower": [0.0, 0.0]}, "lower"),
    ({"lower": [np.nan, 0.0, 0.0]}, "lower"),
    ({"upper": [[1.0, 1.0, 1.0]]}, "upper"),
    ({"lower": [2.0, 0.0, 0.0]}, "lower must be <= upper"),
    ({"lower": [np.inf, 0.0, 0.0], "upper": [np.inf, 1.0, 1.0]}, r"lower may not be \+inf"),
    ({"names": ["a", "b"]}, "names"),
    ({"names": ["a", "a", "c"]}, "names"),
])
def test_bad_input_names_the_argument(changes, argument):
    with pytest.raises(ValueError, match=argument):
        AllocationProblem(**(GOOD | changes))


def test_caller_arrays_are_not_modified_or_aliased():
    A_in = A.copy()
    problem = AllocationProblem(A_in, [1.0, 2.0], [1.0, 1.0, 1.0])
    A_in[0, 0] = 99.0
    assert problem.A[0, 0] == 1.0
    assert np.all(np.isneginf(problem.lower)) and np.all(np.isposinf(problem.upper))


def test_updated_shares_the_validated_parts_and_checks_the_new_ones():
    problem = AllocationProblem(**GOOD)
    next_step = problem.updated(A=2 * A, b=[3.0, 4.0])
    assert next_step.cost is problem.cost and next_step.lower is problem.lower
    np.testing.assert_array_equal(next_step.A, 2 * A)
    np.testing.assert_array_equal(next_step.b, [3.0, 4.0])
    np.testing.assert_array_equal(problem.b, [1.0, 2.0])  # the original is untouched
    with pytest.raises(ValueError):
        next_step.A[0, 0] = 1.0
    for changes, argument in (({"A": A[:1]}, "A"), ({"b": [1.0]}, "b"),
                              ({"A": np.full_like(A, np.nan)}, "A"),
                              ({"b": [np.inf, 0.0]}, "b")):
        with pytest.raises(ValueError, match=argument):
            problem.updated(**changes)


def test_complex_values_and_a_bare_string_of_names_are_refused():
    with pytest.raises(ValueError, match="A must be real"):
        AllocationProblem(GOOD["A"] + 1j, GOOD["b"], GOOD["cost"])
    with pytest.raises(ValueError, match="names"):
        AllocationProblem(**(GOOD | {"names": "abc"}))


def test_huge_finite_entries_are_accepted_by_both_constructors():
    # The sum of these finite entries overflows to inf; that is no reason to refuse them.
    huge = np.array([[1e308, 1e308, 0.0], [0.0, 1.0, -1.0]])
    problem = AllocationProblem(huge, [1.0, 2.0], [1.0, 1.0, 1.0])
    assert problem.updated(A=huge).A[0, 0] == 1e308


def test_actuator_set_is_validated_once_and_shared_by_every_step():
    from allocation import ActuatorSet
    actuators = ActuatorSet([1.0, 0.0, 2.0], [-1.0, 0.5, -2.0], [1.0, 0.5, 2.0], ["a", "b", "c"])
    assert actuators.n == 3 and actuators.fixed.tolist() == [False, True, False]
    assert actuators.cost_scale == 2.0 and actuators.bound_scale == 2.0
    with pytest.raises(AttributeError):
        actuators.cost = np.ones(3)
    with pytest.raises(ValueError):
        actuators.cost[0] = 3.0
    step = actuators.problem(A, [1.0, 2.0])
    assert step.actuators is actuators and step.cost is actuators.cost
    assert step.lower is actuators.lower and step.names == ("a", "b", "c")
    # Per-step bounds (a fault, a rate limit): validated, the set untouched.
    faulty = step.updated(lower=[-1.0, 0.5, 0.0], upper=[1.0, 0.5, 0.0])
    assert faulty.fixed.tolist() == [False, True, True] and actuators.fixed[2] == False  # noqa: E712
    assert faulty.updated(b=[0.0, 0.0]).upper.tolist() == [1.0, 0.5, 0.0]  # kept per step
    for changes, argument in (({"lower": [0.0, 0.0]}, "lower"),
                              ({"upper": [np.nan, 1.0, 1.0]}, "upper"),
                              ({"lower": [2.0, 0.5, 0.0]}, "lower must be <= upper")):
        with pytest.raises(ValueError, match=argument):
            step.updated(**changes)
    with pytest.raises(ValueError, match="3 columns"):
        actuators.problem(np.ones((2, 4)), [1.0, 2.0])
    with pytest.raises(ValueError, match="ActuatorSet"):
        AllocationProblem(A, [1.0, 2.0], cost=[1.0, 1.0, 1.0], actuators=actuators)


@pytest.mark.parametrize("scale", [1e-9, 1.0, 1e9])
def test_tolerances_are_relative_at_every_scale(scale):
    # No absolute floor: at 1e-9, an error of 1e-9 is 100 % of the demand, not "met".
    problem = AllocationProblem(np.array([[1.0, 1.0]]), [2.0 * scale], [1.0, 1.0],
                                [0.0, 0.0], [2.0 * scale, 2.0 * scale])
    exact = np.array([scale, scale])
    assert problem.residual(exact) <= problem.demand_tolerance(exact)
    off = exact * (1 + 1e-6)
    assert problem.residual(off) > problem.demand_tolerance(off)
    assert problem.bound_scale == 2.0 * scale


def test_problems_and_actuator_sets_survive_pickle_and_copy():
    # A process pool's tasks and a Dask cluster's pickle them; copy.deepcopy too.
    import copy
    import pickle

    from allocation import make_allocator

    actuators = ActuatorSet([1.0, 0.0, 2.0], [-1.0, -1.0, -1.0], [1.0, 1.0, 1.0],
                            names=["a", "b", "c"])
    problems = [actuators.problem([[1.0, 1.0, 0.5]], [0.5], [-0.5, -1.0, 0.2],
                                  [0.5, 1.0, 0.2], demand_weights=[2.0]),
                actuators.problem([[1.0, 1.0, 0.5]], [9.0], demand_policy="direction")]
    qp = make_allocator("qp")
    for problem in problems:
        for clone in (pickle.loads(pickle.dumps(problem)), copy.deepcopy(problem),
                      copy.copy(problem)):
            for name in ("A", "b", "lower", "upper", "cost"):
                np.testing.assert_array_equal(getattr(clone, name), getattr(problem, name))
            assert clone.names == problem.names
            np.testing.assert_array_equal(clone.actuators.tie_break_cost,
                                          problem.actuators.tie_break_cost)
            assert clone.demand_policy == problem.demand_policy
            assert (clone.demand_weights is None) == (problem.demand_weights is None)
            assert not clone.A.flags.writeable
            ours, theirs = qp.allocate(clone), qp.allocate(problem)
            assert ours.status is theirs.status
            np.testing.assert_array_equal(ours.tau, theirs.tau)
    clone = pickle.loads(pickle.dumps(actuators))
    assert clone.names == actuators.names
    np.testing.assert_array_equal(clone.fixed, actuators.fixed)


def test_finite_checks_take_any_finite_size_without_a_warning_and_name_the_bad_array():
    import warnings

    from allocation import make_allocator
    from allocation.base import _check_call
    from allocation.problem import all_finite

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a sum of squares overflowed here, with a warning
        huge = AllocationProblem(np.full((4, 12), 1e200), np.full(4, 1e300), np.ones(12))
        huge.updated(np.full((4, 12), -1.7e308), np.full(4, 1.7e308))
        _check_call(huge, np.full(12, 1.7e308))  # allocate's check of a warm start
        for bad in (np.nan, np.inf, -np.inf):
            for position in (0, 5, 47):
                A = np.full((4, 12), 1e300)
                A.flat[position] = bad
                assert not all_finite(A)
                with pytest.raises(ValueError, match="A must be finite"):
                    huge.updated(A, np.ones(4))
            with pytest.raises(ValueError, match="b must be finite"):
                huge.updated(b=np.array([1.0, bad, 1.0, 1.0]))
            with pytest.raises(ValueError, match="warm_start must be finite"):
                _check_call(huge, np.full(12, bad))
    with pytest.raises(ValueError, match="warm_start must be a numeric array"):
        make_allocator("wpi").allocate(huge, warm_start=["x"] * 12)
    assert all_finite(np.full(7, 5e-324)) and all_finite(np.zeros(3))


def test_a_controllers_step_is_checked_and_made_as_the_constructor_makes_it():
    """updated(A, b) with float64 arrays of the problem's shapes (the per-step case,
    compiled finiteness test): the same problem as the constructor's, C-ordered read-only
    copies, every NaN or inf found in either array at any position, the array named."""
    from allocation import problem as module

    rng = np.random.default_rng(5)
    actuators = ActuatorSet(rng.uniform(0.0, 2.0, 7), -np.ones(7), np.ones(7))
    first = actuators.problem(rng.normal(size=(3, 7)), rng.normal(size=3))
    assert first.demand_scale > 0  # a cache of b's scale: the next step must not keep it
    for scale in (1e-300, 1.0, 1e300):
        A_in = np.asfortranarray(scale * rng.normal(size=(3, 7)))  # e.g. Gamma.T
        b_in = scale * rng.normal(size=3)
        step = first.updated(A_in, b_in)
        reference = actuators.problem(A_in, b_in)
        for name in ("A", "b", "lower", "upper", "demand_policy", "demand_weights"):
            np.testing.assert_array_equal(getattr(step, name), getattr(reference, name))
        assert step.A.flags.c_contiguous and not step.A.flags.writeable
        assert not step.b.flags.writeable and step.A is not A_in and step.b is not b_in
        assert step.demand_scale == reference.demand_scale == float(np.abs(b_in).max())
        assert step.bound_scale == reference.bound_scale and step.has_bounds
        A_in[0, 0] = b_in[0] = 7.0  # the caller's arrays are the caller's
        assert step.A[0, 0] != 7.0 and step.b[0] != 7.0
    for bad in (np.nan, np.inf, -np.inf):
        for position in range(21):
            A_bad = rng.normal(size=(3, 7))
            A_bad.flat[position] = bad
            assert not module._finite_pair(A_bad, np.ones(3))
            with pytest.raises(ValueError, match="A must be finite"):
                first.updated(A_bad, np.ones(3))
        for position in range(3):
            b_bad = np.ones(3)
            b_bad[position] = bad
            with pytest.raises(ValueError, match="b must be finite"):
                first.updated(np.ones((3, 7)), b_bad)
    assert module._finite_pair(np.full((3, 7), 1.7e308), np.full(3, -1.7e308))
    assert module._finite_pair(np.full((3, 7), 5e-324), np.zeros(3))
    with pytest.raises(ValueError, match=r"A must keep shape \(3, 7\)"):
        first.updated(np.ones((7, 3)), np.ones(3))
    with pytest.raises(ValueError, match=r"b must keep shape \(3,\)"):
        first.updated(np.ones((3, 7)), np.ones(4))
