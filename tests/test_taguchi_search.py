"""The vectorised search against a plain re-implementation and the paper's rules."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from allocation.wpi import weighted_pseudoinverse
from benchmarks.problems import uvms_like_problems
from models.paper import w_fixed
from taguchi import (
    SYMBOL_SIGN,
    SearchPlan,
    determine_looped,
    orthogonal_array,
    smallest_array_for,
)

JOINTS = np.r_[np.zeros(6), np.ones(6)]
D0 = np.full(12, 0.5)
ENGINES = pytest.mark.parametrize("engine", ["numpy", "numba"])


def random_problem(seed: int, m: int = 4, n: int = 12):
    """A full-row-rank (m, n) problem with UVMS-like vehicle columns when n == 12."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(m, n))
    if n == 12:
        A[:, :6] = 0.0
        A[0, 0] = A[1, 1] = A[2, 5] = 1.0
    b = rng.normal(scale=10.0, size=m)
    return A, b


@pytest.fixture(scope="module")
def plan():
    return SearchPlan(12, "L27", 0.5)


@ENGINES
def test_matches_the_looped_reference_on_seeded_problems(plan, engine):
    for problem in uvms_like_problems(40, seed=3):
        trace = plan.determine(problem.A, problem.b, w_fixed(), D0, 8, JOINTS, engine=engine)
        reference = determine_looped(problem.A, problem.b, w_fixed(), D0, 8, range(6, 12))
        np.testing.assert_allclose(trace.weights, reference, rtol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), iterations=st.integers(1, 10),
       d0=st.floats(0.05, 0.95), engine=st.sampled_from(["numpy", "numba"]))
def test_matches_the_looped_reference_on_random_problems(seed, iterations, d0, engine):
    A, b = random_problem(seed)
    plan = SearchPlan(12, "L27", 0.5)
    d = np.full(12, d0)
    trace = plan.determine(A, b, w_fixed(), d, iterations, JOINTS, engine=engine)
    reference = determine_looped(A, b, w_fixed(), d, iterations, range(6, 12))
    np.testing.assert_allclose(trace.weights, reference, rtol=1e-12)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), iterations=st.integers(1, 12),
       d0=st.floats(0.01, 0.99), s_scale=st.floats(0.01, 0.99))
def test_no_trace_leaves_the_range_k_updates_allow(seed, iterations, d0, s_scale):
    A, b = random_problem(seed)
    trace = SearchPlan(12, "L27", s_scale).determine(A, b, w_fixed(), np.full(12, d0),
                                                     iterations, JOINTS)
    k = np.arange(iterations + 1)[:, None]
    low, high = w_fixed() * (1 - d0) ** k, w_fixed() * (1 + d0) ** k
    assert np.all(trace.weights >= low * (1 - 1e-12))
    assert np.all(trace.weights <= high * (1 + 1e-12))
    assert np.all(trace.d <= d0) and np.all(trace.d > 0)


def test_updates_follow_the_types(plan):
    A, b = random_problem(7)
    trace = plan.determine(A, b, w_fixed(), D0, 8, JOINTS)
    ratio = trace.weights[1:] / trace.weights[:-1]
    d = trace.d[:-1]
    types = trace.types
    assert set(np.unique(types)) <= {"L", "S", "M"}
    np.testing.assert_allclose(ratio[types == "L"], 1 + d[types == "L"], rtol=1e-14)
    np.testing.assert_allclose(ratio[types == "S"], 1 - d[types == "S"], rtol=1e-14)
    np.testing.assert_array_equal(ratio[types == "M"], 1.0)
    shrink = trace.d[1:] / d
    np.testing.assert_allclose(shrink[types == "M"], 0.5)
    np.testing.assert_array_equal(shrink[types != "M"], 1.0)
    # all three types occur on this problem, so the assertions above bite
    assert {"L", "S", "M"} <= set(np.unique(types))


def test_first_round_sensitivities_by_hand(plan):
    """S/N and best y of round 1, recomputed experiment by experiment from Eq. 28-32."""
    A, b = random_problem(11)
    trace = plan.determine(A, b, w_fixed(), D0, 1, JOINTS)
    array = orthogonal_array("L27")[:, :12]
    y = []
    for row in array:
        weights = w_fixed() * (1 + 0.5 * SYMBOL_SIGN[row])
        tau = weighted_pseudoinverse(A, b, weights)
        y.append(float(np.sum(tau[6:] ** 2)))
    y = np.array(y)
    for i in range(12):
        for symbol in range(3):
            expected = -10 * math.log10(np.mean(y[array[:, i] == symbol] ** 2))
            assert trace.sn[0, i, symbol] == pytest.approx(expected, rel=1e-12)
    assert trace.best_y[0] == pytest.approx(y.min(), rel=1e-12)
    np.testing.assert_array_equal(trace.levels[0], trace.sn[0].argmax(axis=1))
    np.testing.assert_allclose(trace.best_weights, w_fixed() * (1 + 0.5 * SYMBOL_SIGN[
        array[y.argmin()]]))


@ENGINES
def test_best_experiment_is_consistent(plan, engine):
    A, b = random_problem(5)
    trace = plan.determine(A, b, w_fixed(), D0, 8, JOINTS, engine=engine)
    tau = weighted_pseudoinverse(A, b, trace.best_weights)
    np.testing.assert_allclose(trace.best_tau, tau, rtol=1e-10, atol=1e-12)
    assert np.sum(tau[6:] ** 2) == pytest.approx(trace.best_y.min(), rel=1e-10)


@ENGINES
def test_zero_objective_is_guarded_and_keeps_the_weights(plan, engine):
    # Only the vehicle columns are counted and they are zero: y = 0 in every experiment.
    A, b = random_problem(2)
    counted = np.zeros(12)
    counted[[2, 3, 4]] = 1.0
    trace = plan.determine(A, b, w_fixed(), D0, 5, counted, engine=engine)
    assert np.all(np.isfinite(trace.sn))
    assert np.all(trace.types == "M")
    np.testing.assert_array_equal(trace.weights, np.broadcast_to(w_fixed(), (6, 12)))
    np.testing.assert_allclose(trace.d[-1], 0.5 * 0.5**5)
    assert np.all(trace.best_y == 0.0)


@ENGINES
def test_limit_penalty_raises_y_of_experiments_that_break_bounds(plan, engine):
    A, b = random_problem(4)
    upper = np.full(12, 0.05)
    plain = plan.determine(A, b, w_fixed(), D0, 1, JOINTS, engine=engine)
    penalised = plan.determine(A, b, w_fixed(), D0, 1, JOINTS, lower=-upper, upper=upper,
                               penalty=1e3, engine=engine)
    excess = np.maximum(np.abs(plain.best_tau) - upper, 0.0)
    assert excess.any()
    assert penalised.best_y[0] > plain.best_y[0]


@ENGINES
def test_deadline_stops_after_the_first_round(plan, engine):
    A, b = random_problem(1)
    trace = plan.determine(A, b, w_fixed(), D0, 8, JOINTS, deadline=1e-12, engine=engine)
    assert trace.iterations == 1
    assert trace.weights.shape == (2, 12) and trace.sn.shape == (1, 12, 3)


def test_plan_refuses_more_variables_than_columns():
    with pytest.raises(ValueError, match="array"):
        SearchPlan(12, "L9")
    with pytest.raises(ValueError, match="array"):
        SearchPlan(14, "L27")


@pytest.mark.parametrize(("n", "array"), [(4, "L9"), (3, "L9"), (20, "L81")])
@ENGINES
def test_other_sizes_match_the_reference(n, array, engine):
    A, b = random_problem(9, m=2, n=n)
    counted = np.ones(n)
    w0, d0 = np.ones(n), np.full(n, 0.5)
    trace = SearchPlan(n, array).determine(A, b, w0, d0, 6, counted, engine=engine)
    reference = determine_looped(A, b, w0, d0, 6, range(n), array=array)
    np.testing.assert_allclose(trace.weights, reference, rtol=1e-12)
    assert not np.allclose(trace.weights[-1], w0)  # the search moved


@pytest.mark.parametrize("n", [1, 2, 3, 13, 14, 27, 40])
def test_engines_agree_on_the_smallest_array_of_every_size(n):
    rng = np.random.default_rng(n)
    m = 1 if n == 1 else min(n - 1, 4)
    A, b = rng.normal(size=(m, n)), rng.normal(scale=3.0, size=m)
    counted = rng.uniform(0.0, 2.0, size=n)
    w0, d0 = rng.uniform(0.5, 5.0, size=n), np.full(n, 0.5)
    lower, upper = -np.ones(n), np.ones(n)
    plan = SearchPlan(n, smallest_array_for(n))
    for penalty in (0.0, 10.0):
        numpy_trace, numba_trace = (plan.determine(A, b, w0, d0, 8, counted, lower=lower,
                                                   upper=upper, penalty=penalty, engine=engine)
                                    for engine in ("numpy", "numba"))
        np.testing.assert_array_equal(numba_trace.levels, numpy_trace.levels)
        np.testing.assert_allclose(numba_trace.weights, numpy_trace.weights, rtol=1e-12)
        np.testing.assert_allclose(numba_trace.sn, numpy_trace.sn, rtol=1e-9, atol=1e-9)
    reference = determine_looped(A, b, w0, d0, 8, range(n), array=smallest_array_for(n))
    trace = plan.determine(A, b, w0, d0, 8, np.ones(n), engine="numba")
    np.testing.assert_allclose(trace.weights, reference, rtol=1e-12)


@ENGINES
def test_engines_agree_with_each_other_including_the_penalty(plan, engine):
    for problem in uvms_like_problems(20, seed=8):
        args = (problem.A, problem.b, w_fixed(), D0, 8, JOINTS)
        bounds = {"lower": problem.lower, "upper": problem.upper, "penalty": 1e3}
        numpy_trace = plan.determine(*args, **bounds)
        other = plan.determine(*args, **bounds, engine=engine)
        np.testing.assert_array_equal(other.levels, numpy_trace.levels)
        np.testing.assert_allclose(other.weights, numpy_trace.weights, rtol=1e-12)
        np.testing.assert_allclose(other.sn, numpy_trace.sn, rtol=1e-9)
        np.testing.assert_allclose(other.best_tau, numpy_trace.best_tau, rtol=1e-9, atol=1e-12)


@ENGINES
def test_rank_deficient_a_raises(plan, engine):
    A, b = random_problem(3)
    A[3] = A[0]
    with pytest.raises(np.linalg.LinAlgError):
        plan.determine(A, b, w_fixed(), D0, 8, JOINTS, engine=engine)


def test_unknown_engine_is_refused(plan):
    A, b = random_problem(3)
    with pytest.raises(ValueError, match="engine"):
        plan.determine(A, b, w_fixed(), D0, 8, JOINTS, engine="fortran")
