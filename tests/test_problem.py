"""AllocationProblem validates its arguments and names the bad one."""

import numpy as np
import pytest

from allocation import AllocationProblem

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
