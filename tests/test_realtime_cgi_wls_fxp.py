"""The classic real-time allocators ``cgi``, ``wls`` and ``fxp`` against what their
algorithms guarantee, on generated problems far from the paper's.

Optima are computed here independently of the allocators: the weighted least-squares
objective's minimiser is proven by its KKT conditions in exact rational arithmetic
(``fractions``: a strictly convex problem, so a KKT point is the minimiser), reached by
an exact primal active-set continuation from whatever working set it is handed; and
compared with scipy's bounded least squares (``lsq_linear``) on well-conditioned cases.
"""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear

from allocation import AllocationProblem, Status, available_allocators, make_allocator
from allocation.realtime.cgi import redistribute
from allocation.realtime.fxp import DEFAULT_EPS, DEFAULT_ITERATIONS, FixedPoint
from allocation.realtime.wls import (
    DEFAULT_GAMMA,
    DEFAULT_MAX_ITERATIONS,
    WeightedLeastSquares,
    active_set,
    wls_kernel,
)
from allocation.testing.conformance import replay
from allocation.testing.families import ALL_FAMILIES, draw_case
from allocation.testing.strategies import any_cases

REALTIME = ("cgi", "wls", "fxp")
# overall_scales: A up to 1e9 with gamma = 1e6 makes the objective mostly gamma times the
# round-off of A tau - b (the exact optimum rounded to floats is up to 1e30 times above
# it): no float method can be held to a relative gap there; it is kept for the bounds.
WLS_FAMILIES = [family for family in ALL_FAMILIES if family != "overall_scales"]
SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


# -- an exact reference ------------------------------------------------------------------


def _fractions(values) -> list[Fraction]:
    return [Fraction(float(value)) for value in np.ravel(values)]


class ExactWls:
    """``||W_u tau||^2 + gamma ||W_v (A tau - b)||^2`` of a problem in exact arithmetic
    (``W_u^2 = tie_break_cost``, ``W_v = demand_weights`` or ones)."""

    def __init__(self, problem: AllocationProblem, gamma: float) -> None:
        self.p = problem
        self.m, self.n = problem.A.shape
        self.A = [_fractions(row) for row in problem.A]
        self.b = _fractions(problem.b)
        self.w = _fractions(problem.actuators.tie_break_cost)
        weights = problem.demand_weights
        self.q = [Fraction(1)] * self.m if weights is None else \
            [value * value for value in _fractions(weights)]
        self.gamma = Fraction(float(gamma))
        # None for an infinite bound
        self.lower = [Fraction(float(v)) if np.isfinite(v) else None for v in problem.lower]
        self.upper = [Fraction(float(v)) if np.isfinite(v) else None for v in problem.upper]
        self.dead = [bool(lo == hi) for lo, hi in zip(problem.lower, problem.upper,
                                                      strict=True)]

    def residual(self, tau: list[Fraction]) -> list[Fraction]:
        return [sum((a * t for a, t in zip(row, tau, strict=True)), Fraction(0)) - b
                for row, b in zip(self.A, self.b, strict=True)]

    def objective(self, tau) -> Fraction:
        tau = [t if isinstance(t, Fraction) else Fraction(float(t)) for t in tau]
        r = self.residual(tau)
        return sum((w * t * t for w, t in zip(self.w, tau, strict=True)), Fraction(0)) + \
            self.gamma * sum((q * v * v for q, v in zip(self.q, r, strict=True)), Fraction(0))

    def gradient(self, tau: list[Fraction]) -> list[Fraction]:
        """Half the gradient: ``W tau + gamma A^T Q (A tau - b)``."""
        r = self.residual(tau)
        return [self.w[i] * tau[i] + self.gamma * sum(
            (self.A[k][i] * self.q[k] * r[k] for k in range(self.m)), Fraction(0))
            for i in range(self.n)]

    def _free_solution(self, working: list[int], tau: list[Fraction]) -> list[Fraction]:
        """The minimiser over the free actuators with the others at ``tau``."""
        free = [i for i in range(self.n) if working[i] == 0]
        out = list(tau)
        if not free:
            return out
        rest = [self.b[k] - sum((self.A[k][i] * tau[i] for i in range(self.n)
                                 if working[i] != 0), Fraction(0)) for k in range(self.m)]
        H = [[(self.w[i] if i == j else Fraction(0)) + self.gamma * sum(
            (self.A[k][i] * self.q[k] * self.A[k][j] for k in range(self.m)), Fraction(0))
            for j in free] + [self.gamma * sum((self.A[k][i] * self.q[k] * rest[k]
                                                for k in range(self.m)), Fraction(0))]
            for i in free]
        size = len(free)
        for c in range(size):  # Gauss-Jordan, exact (H is positive definite)
            pivot = next(r for r in range(c, size) if H[r][c] != 0)
            H[c], H[pivot] = H[pivot], H[c]
            for r in range(size):
                if r != c and H[r][c] != 0:
                    factor = H[r][c] / H[c][c]
                    H[r] = [x - factor * y for x, y in zip(H[r], H[c], strict=True)]
        for row, i in enumerate(free):
            out[i] = H[row][size] / H[row][row]
        return out

    def _outside(self, i: int, value: Fraction) -> bool:
        return (self.lower[i] is not None and value < self.lower[i]) or \
            (self.upper[i] is not None and value > self.upper[i])

    def optimum(self, working, start, max_iterations: int = 500) -> list[Fraction]:
        """The exact minimiser within the bounds, proven by the exact KKT conditions, by a
        primal active-set method in exact arithmetic from ``working`` (-1/0/+1) and the
        feasible ``start``."""
        W = [(-1 if self.dead[i] else int(v)) for i, v in enumerate(working)]
        tau = []
        for i in range(self.n):
            if W[i] < 0 and self.lower[i] is not None:
                tau.append(self.lower[i])
            elif W[i] > 0 and self.upper[i] is not None:
                tau.append(self.upper[i])
            else:
                W[i] = 0
                value = Fraction(float(start[i]))
                if self.lower[i] is not None:
                    value = max(value, self.lower[i])
                if self.upper[i] is not None:
                    value = min(value, self.upper[i])
                tau.append(value)
        for _ in range(max_iterations):
            candidate = self._free_solution(W, tau)
            blocked = [i for i in range(self.n) if W[i] == 0 and self._outside(i, candidate[i])]
            if not blocked:
                tau = candidate
                gradient = self.gradient(tau)
                # multiplier of a bound: -W_i * gradient_i, >= 0 at the optimum
                wrong = [(-W[i] * gradient[i], i) for i in range(self.n)
                         if W[i] != 0 and not self.dead[i] and -W[i] * gradient[i] < 0]
                if not wrong:
                    return tau
                W[min(wrong)[1]] = 0
                continue
            alpha, hit = Fraction(1), None
            for i in range(self.n):
                step = candidate[i] - tau[i]
                if W[i] != 0 or step == 0:
                    continue
                bound = self.lower[i] if step < 0 else self.upper[i]
                if bound is not None and (bound - tau[i]) / step < alpha:
                    alpha, hit = (bound - tau[i]) / step, i
            side = 1 if candidate[hit] > tau[hit] else -1
            tau = [t + alpha * (c - t) for t, c in zip(tau, candidate, strict=True)]
            tau[hit] = self.upper[hit] if side > 0 else self.lower[hit]  # exactly, already
            W[hit] = side
        raise AssertionError("the exact active-set method did not converge")


def assert_wls_optimal(problem: AllocationProblem, tau: np.ndarray, gamma: float,
                       working, rtol: float = 1e-9) -> float:
    """``tau`` within the bounds and its objective within ``rtol`` of the exact optimum,
    plus 10 times what storing the optimum as floats costs (that rounding, and the
    residual's change from a few ulps of every entry, weighed by ``gamma``); returns the
    relative gap."""
    assert problem.bound_violation(tau) == 0.0
    exact = ExactWls(problem, gamma)
    optimum = exact.optimum(working, tau)
    best = exact.objective(optimum)
    stored = np.clip(np.array([float(v) for v in optimum]), problem.lower, problem.upper)
    q = np.ones(problem.m) if problem.demand_weights is None else problem.demand_weights ** 2
    ulps = gamma * float(q @ (4 * np.finfo(float).eps * (np.abs(problem.A) @ np.abs(stored)))
                         ** 2)
    floor = exact.objective(stored) - best + Fraction(ulps)
    gap = exact.objective(tau) - best
    assert gap <= rtol * best + 10 * floor, \
        f"objective {float(exact.objective(tau))!r} above the exact optimum {float(best)!r} " \
        f"by {float(gap / best):.3g} relative (round-off floor {float(floor / best):.3g})"
    return float(gap / best) if best else 0.0


def _wls_objective(problem: AllocationProblem, tau: np.ndarray, gamma: float) -> float:
    return float(ExactWls(problem, gamma).objective(tau))


def _cases(families, seeds):
    return [(family, seed, draw_case(family, np.random.default_rng(seed)))
            for family in families for seed in seeds]


# -- registry -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", REALTIME)
def test_registered_not_exact_and_bound_respecting(name):
    assert name in available_allocators()
    allocator = make_allocator(name)
    assert allocator.name == name
    assert not allocator.tags.exact and allocator.tags.respects_bounds
    assert not allocator.tags.searching


@pytest.mark.parametrize("name", REALTIME)
def test_never_optimal_nor_infeasible_and_always_within_bounds(name):
    allocator = make_allocator(name)
    statuses = set()
    for _, _, case in _cases(ALL_FAMILIES, range(8)):
        result = allocator.allocate(case.problem)
        statuses.add(result.status)
        assert result.status in (Status.SUBOPTIMAL, Status.SATURATED), result.info
        assert case.problem.bound_violation(result.tau) == 0.0
        met = result.residual <= case.problem.demand_tolerance(result.tau)
        assert met == (result.status is Status.SUBOPTIMAL)
    assert Status.SATURATED in statuses


# -- wls ----------------------------------------------------------------------------------


def test_wls_defaults_are_qcat_s():
    allocator = WeightedLeastSquares()
    assert allocator.gamma == DEFAULT_GAMMA == 1e6
    assert allocator.max_iterations == DEFAULT_MAX_ITERATIONS == 100


def test_wls_reaches_the_exact_optimum_of_its_objective_on_every_family():
    allocator = make_allocator("wls")
    gaps, reachable, unreachable, compiled = [], 0, 0, 0
    for family, seed, case in _cases(WLS_FAMILIES, range(10)):
        result = allocator.allocate(case.problem)
        assert result.info["converged"], (family, seed)
        gaps.append(assert_wls_optimal(case.problem, result.tau, DEFAULT_GAMMA,
                                       result.info["working_set"]))
        reachable += case.reachable
        unreachable += not case.reachable
        compiled += result.info["compiled"]
    assert reachable > 20 and unreachable > 20
    assert 0 < compiled < len(gaps)  # both the kernel and the stacked fallback are checked
    assert max(gaps) <= 1e-9


@pytest.mark.parametrize("gamma", [1.0, 1e3, 1e9])
def test_wls_optimal_for_other_gammas(gamma):
    allocator = make_allocator("wls", gamma=gamma)
    for _, _, case in _cases(["mixed", "unreachable", "weighted_demand", "fixed_actuators"],
                             range(5)):
        result = allocator.allocate(case.problem)
        assert_wls_optimal(case.problem, result.tau, gamma, result.info["working_set"])


@st.composite
def conditioned_problems(draw, reachable: bool | None = None):
    """Well-conditioned problems (positive costs of one decade, normal A), demands
    reachable or not, bounds near the demand's effort so that many bind."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.integers(2, 12))
    m = draw(st.integers(1, min(n, 6)))
    A = rng.normal(size=(m, n))
    cost = rng.uniform(0.3, 3.0, size=n)
    tau0 = rng.normal(scale=2.0, size=n)
    lower = tau0 - rng.uniform(0.0, 1.5, size=n)
    upper = tau0 + rng.uniform(0.0, 1.5, size=n)
    push = draw(st.booleans()) if reachable is None else not reachable
    b = A @ tau0 + (rng.normal(scale=5.0, size=m) if push else 0.0)
    return AllocationProblem(A, b, cost, lower, upper)


@given(conditioned_problems())
@SETTINGS
def test_wls_equals_scipy_bounded_least_squares_of_the_stacked_problem(problem):
    gamma = DEFAULT_GAMMA
    result = make_allocator("wls").allocate(problem)
    w = problem.actuators.tie_break_cost
    stacked = np.vstack([np.sqrt(gamma) * problem.A, np.diag(np.sqrt(w))])
    rhs = np.r_[np.sqrt(gamma) * problem.b, np.zeros(problem.n)]
    reference = lsq_linear(stacked, rhs, bounds=(problem.lower, problem.upper),
                           method="bvls", tol=1e-15, lsq_solver="exact").x
    reference = np.clip(reference, problem.lower, problem.upper)
    ours, theirs = (_wls_objective(problem, t, gamma) for t in (result.tau, reference))
    assert ours <= theirs * (1 + 1e-10) + 1e-14
    scale = max(1.0, float(np.abs(reference).max()))
    assert np.abs(result.tau - reference).max() <= 1e-6 * scale


def test_wls_warm_start_gives_the_same_result():
    cases = [case for _, _, case in _cases(WLS_FAMILIES, range(6))]
    warm = make_allocator("wls")
    at_once = 0
    for case in cases + cases[::-1]:  # every shape seen before on the way back
        problem = case.problem
        fresh = make_allocator("wls").allocate(problem)
        again = warm.allocate(problem)
        scale = max(float(np.abs(fresh.tau).max()), 1e-300)
        assert np.abs(again.tau - fresh.tau).max() <= 1e-9 * scale
        repeat = warm.allocate(problem)  # from its own working set
        assert repeat.info["warm"] and repeat.info["iterations"] <= 3
        # one iteration, but where a multiplier is round-off: released and put back
        at_once += repeat.info["iterations"] == 1
        assert np.abs(repeat.tau - fresh.tau).max() <= 1e-9 * scale
        for start in (np.zeros(problem.n), fresh.tau, -fresh.tau):
            started = make_allocator("wls").allocate(problem, warm_start=start)
            assert np.abs(started.tau - fresh.tau).max() <= 1e-9 * scale
    assert at_once >= 0.9 * 2 * len(cases)


@pytest.mark.parametrize(("family", "seed"), [
    # Found by a 10^4-case campaign (seed 1): the active set went round in circles on
    # round-off multipliers until the cap, 100 iterations, at the optimum all along.
    ("overall_scales", 1001584), ("all_zero_cost", 1001837), ("all_zero_cost", 1003112),
    ("all_zero_cost", 1003775)])
def test_wls_stops_where_round_off_goes_in_circles(family, seed):
    problem = replay(family, seed).problem
    result = make_allocator("wls").allocate(problem)
    assert result.info["converged"] and result.info["iterations"] < 60
    assert_wls_optimal(problem, result.tau, DEFAULT_GAMMA, result.info["working_set"],
                       rtol=1e-9 if family != "overall_scales" else 1e-6)


def test_wls_keeps_a_working_set_per_shape():
    allocator = make_allocator("wls")
    small = draw_case("square", np.random.default_rng(3)).problem
    other = draw_case("unreachable", np.random.default_rng(4)).problem
    assert small.A.shape != other.A.shape
    first = allocator.allocate(small)
    assert not first.info["warm"]
    kept = allocator.working_set(small.m, small.n)
    assert np.array_equal(kept, first.info["working_set"])
    allocator.allocate(other)
    assert np.array_equal(allocator.working_set(small.m, small.n), kept)
    assert allocator.allocate(small).info["warm"]


def test_wls_respects_its_iteration_cap_and_descends():
    # A problem the cold start needs several iterations on.
    problem = next(case.problem for _, _, case in _cases(["edge_demand"], range(40))
                   if make_allocator("wls").allocate(case.problem).info["iterations"] >= 5)
    final = make_allocator("wls").allocate(problem)
    objectives = []
    for cap in range(1, final.info["iterations"] + 1):
        result = WeightedLeastSquares(max_iterations=cap).allocate(problem)
        assert result.info["iterations"] <= cap
        assert result.info["converged"] == (cap == final.info["iterations"])
        assert problem.bound_violation(result.tau) == 0.0
        assert result.status in (Status.SUBOPTIMAL, Status.SATURATED)
        objectives.append(_wls_objective(problem, result.tau, DEFAULT_GAMMA))
    # A primal active-set method never goes uphill, and its last iterate is the optimum.
    assert all(later <= earlier * (1 + 1e-12) for earlier, later in
               itertools.pairwise(objectives))
    assert objectives[0] > objectives[-1]
    assert np.array_equal(result.tau, final.tau)


def test_wls_kernel_and_numpy_iterations_agree():
    agreed = 0
    for _, _, case in _cases(WLS_FAMILIES, range(6)):
        p = case.problem
        q = np.ones(p.m) if p.demand_weights is None else p.demand_weights ** 2
        w = p.actuators.tie_break_cost
        start = np.zeros(p.n)
        tau, W, _, code = wls_kernel(p.A, p.b, w, q, DEFAULT_GAMMA, p.lower, p.upper,
                                     np.zeros(p.n, dtype=np.int8), start, 100)
        if code != 0:
            continue
        other, W_other, _, converged = active_set(p.A, p.b, w, q, DEFAULT_GAMMA, p.lower,
                                                  p.upper, p.fixed, np.zeros(p.n, np.int8),
                                                  start, 100)
        assert converged and np.array_equal(W, W_other)
        assert np.abs(tau - other).max() <= 1e-9 * max(float(np.abs(tau).max()), 1e-300)
        agreed += 1
    assert agreed > 10


def test_wls_meets_a_demand_it_can_reach_to_about_one_over_gamma():
    # One row, two actuators of cost 1, no bound in the way: the relaxed optimum is
    # tau = b / (2 + 1 / gamma) * (1, 1) in closed form.
    problem = AllocationProblem([[1.0, 1.0]], [3.0], [1.0, 1.0], [-5.0, -5.0], [5.0, 5.0])
    for gamma in (1e2, 1e6, 1e12):
        result = make_allocator("wls", gamma=gamma).allocate(problem)
        expected = 3.0 / (2.0 + 1.0 / gamma)
        assert np.allclose(result.tau, expected, rtol=1e-12, atol=0)
        assert result.status is (Status.SUBOPTIMAL if gamma >= 1e12 else Status.SATURATED)


# -- cgi ----------------------------------------------------------------------------------


def test_cgi_worked_example():
    # Round 1: W^-1 A^T (A W^-1 A^T)^-1 b with w = (1, 1, 8): tau = (40, 40, 5) / 17,
    # above 2 twice; round 2: the third actuator produces 5 - 4 = 1 alone.
    problem = AllocationProblem([[1.0, 1.0, 1.0]], [5.0], [1.0, 1.0, 8.0], [-2.0] * 3,
                                [2.0] * 3)
    result = make_allocator("cgi").allocate(problem)
    assert np.allclose(result.tau, [2.0, 2.0, 1.0], rtol=0, atol=1e-15)
    assert result.info["rounds"] == 2 and result.status is Status.SUBOPTIMAL
    short = make_allocator("cgi").allocate(problem.with_demand([7.0]))
    assert np.array_equal(short.tau, [2.0, 2.0, 2.0]) and short.status is Status.SATURATED
    assert np.allclose(short.unmet, [1.0])


@given(any_cases())
@SETTINGS
def test_cgi_keeps_the_bounds_terminates_in_n_rounds_and_meets_what_its_free_columns_can(drawn):
    problem = drawn.case.problem
    result = make_allocator("cgi").allocate(problem)
    assert problem.bound_violation(result.tau) == 0.0
    assert 0 <= result.info["rounds"] <= problem.n
    dead = problem.fixed
    assert np.array_equal(result.tau[dead], problem.lower[dead])
    # The last round's free actuators (strictly inside their bounds) got the closed-form
    # pseudoinverse of what was left: if their columns span the rows, the demand is met.
    inside = (result.tau > problem.lower) & (result.tau < problem.upper)
    if inside.any() and np.linalg.matrix_rank(problem.A[:, inside]) == problem.m \
            and np.linalg.cond(problem.A[:, inside]) < 1e6:
        assert result.status is Status.SUBOPTIMAL, result.residual


def test_cgi_redistributes_over_several_rounds_and_never_more_than_n():
    most = 0
    for _, _, case in _cases(ALL_FAMILIES, range(30)):
        _, rounds = redistribute(case.problem, case.problem.actuators.tie_break_cost)
        assert rounds <= case.problem.n
        most = max(most, rounds)
    assert most >= 3


def test_cgi_equals_wpi_when_no_bound_is_hit():
    compared = 0
    for _, _, case in _cases(ALL_FAMILIES, range(25)):
        problem = case.problem.with_policy()  # no demand weights: round 1 is wpi's rule
        wpi = make_allocator("wpi").allocate(problem)
        if not wpi.success or wpi.bound_violation > 0:
            continue
        cgi = make_allocator("cgi").allocate(problem)
        assert cgi.info["rounds"] == (0 if problem.fixed.all() else 1)
        assert np.array_equal(cgi.tau, wpi.tau)
        compared += 1
    assert compared > 30


def test_cgi_with_user_weights():
    problem = AllocationProblem([[1.0, 1.0]], [2.0], [1.0, 1.0], [-5.0, -5.0], [5.0, 5.0])
    result = make_allocator("cgi", weights=[1.0, 3.0]).allocate(problem)
    assert np.allclose(result.tau, [1.5, 0.5], rtol=1e-14)
    with pytest.raises(ValueError, match="weights have 2 entries, problem has 3"):
        make_allocator("cgi", weights=[1.0, 3.0]).allocate(
            AllocationProblem([[1.0, 1.0, 1.0]], [2.0], [1.0, 1.0, 1.0]))


def test_cgi_rank_lost_round_takes_the_weighted_least_squares():
    # After round 1 the only actuator left free cannot produce the second row: the round
    # takes the least-squares split, weighted by demand_weights.
    A = [[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]
    problem = AllocationProblem(A, [4.0, 1.0], [1.0, 1.0, 1.0], [-1.0, -1.0, -9.0],
                                [1.0, 1.0, 9.0])
    plain = make_allocator("cgi").allocate(problem)
    assert problem.bound_violation(plain.tau) == 0.0 and plain.status is Status.SATURATED
    weighted = make_allocator("cgi").allocate(problem.with_policy("least_residual",
                                                                  [10.0, 1.0]))
    # the first row weighs more: its residual is smaller than with equal weights
    assert abs(weighted.unmet[0]) < abs(plain.unmet[0])


# -- fxp ----------------------------------------------------------------------------------


def test_fxp_defaults_are_qcat_s():
    allocator = FixedPoint()
    assert allocator.eps == DEFAULT_EPS == 1.0 / 1001.0
    assert allocator.iterations == DEFAULT_ITERATIONS == 100


@pytest.mark.parametrize("iterations", [1, 7, 100])
def test_fxp_keeps_the_bounds_always(iterations):
    allocator = make_allocator("fxp", iterations=iterations)
    for _, _, case in _cases(ALL_FAMILIES, range(6)):
        result = allocator.allocate(case.problem)
        assert case.problem.bound_violation(result.tau) == 0.0
        assert result.info["iterations"] == iterations
        warm = allocator.allocate(case.problem, warm_start=10 * np.abs(result.tau) + 1.0)
        assert case.problem.bound_violation(warm.tau) == 0.0


@given(conditioned_problems())
@SETTINGS
def test_fxp_descends_and_converges_to_the_wls_optimum(problem):
    eps = 0.05
    gamma = (1 - eps) / eps  # the same minimiser: fxp's objective is eps times wls's
    objectives = []
    for iterations in (1, 10, 100, 1000, 10**5):
        tau = make_allocator("fxp", eps=eps, iterations=iterations).allocate(problem).tau
        objectives.append(_wls_objective(problem, tau, gamma))
    # a projected gradient step of length 1 / ||H||_F <= 1 / lambda_max never goes uphill
    assert all(later <= earlier * (1 + 1e-12) for earlier, later in
               itertools.pairwise(objectives))
    best = make_allocator("wls", gamma=gamma).allocate(problem)
    gap = assert_wls_optimal(problem, tau, gamma, best.info["working_set"], rtol=1e-8)
    assert gap <= 1e-8


def test_fxp_optimum_is_its_fixed_point():
    eps = 0.01
    gamma = (1 - eps) / eps
    for _, _, case in _cases(["mixed", "unreachable", "fixed_actuators"], range(4)):
        problem = case.problem
        optimum = make_allocator("wls", gamma=gamma).allocate(problem).tau
        stays = make_allocator("fxp", eps=eps, iterations=5).allocate(problem,
                                                                         warm_start=optimum)
        assert np.abs(stays.tau - optimum).max() <= 1e-7 * max(1.0, np.abs(optimum).max())
        assert stays.info["warm"]


def test_fxp_honours_demand_weights():
    # Two rows that one actuator cannot both meet: the weighted one is kept.
    problem = AllocationProblem([[1.0], [1.0]], [1.0, -1.0], [1.0], [-5.0], [5.0])
    heavy_first = problem.with_policy("least_residual", [10.0, 1.0])
    tau = make_allocator("fxp", iterations=10**4).allocate(heavy_first).tau
    assert tau[0] > 0.9  # (100 - 1) / (101 + eps / (1 - eps)) from the closed form
    assert np.isclose(tau[0], 99.0 / (101.0 + DEFAULT_EPS / (1 - DEFAULT_EPS)), rtol=1e-9)


# -- bad options --------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "options", "named"), [
    ("wls", {"gamma": 0.0}, "gamma"),
    ("wls", {"gamma": -1.0}, "gamma"),
    ("wls", {"gamma": float("nan")}, "gamma"),
    ("wls", {"gamma": float("inf")}, "gamma"),
    ("wls", {"gamma": "1e6"}, "gamma"),
    ("wls", {"gamma": True}, "gamma"),
    ("wls", {"max_iterations": 0}, "max_iterations"),
    ("wls", {"max_iterations": 2.5}, "max_iterations"),
    ("wls", {"max_iterations": True}, "max_iterations"),
    ("fxp", {"eps": 0.0}, "eps"),
    ("fxp", {"eps": 1.0}, "eps"),
    ("fxp", {"eps": float("nan")}, "eps"),
    ("fxp", {"eps": "small"}, "eps"),
    ("fxp", {"iterations": 0}, "iterations"),
    ("fxp", {"iterations": 10.0}, "iterations"),
    ("cgi", {"weights": [1.0, -1.0]}, "weights"),
    ("cgi", {"weights": [1.0, float("nan")]}, "weights"),
    ("cgi", {"weights": [[1.0, 2.0]]}, "weights"),
    ("wls", {"imax": 5}, "imax"),
])
def test_bad_options_raise_value_error_naming_the_option(name, options, named):
    with pytest.raises(ValueError, match=named):
        make_allocator(name, **options)
