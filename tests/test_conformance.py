"""The conformance suite (allocation.testing.conformance) on every registered allocator,
and the suite itself: it must catch allocators that break their promises."""

from __future__ import annotations

import numpy as np
import pytest

from allocation import (
    AllocationProblem,
    Allocator,
    AllocatorTags,
    Outcome,
    Status,
    available_allocators,
    bounded_least_squares,
    make_allocator,
)
from allocation.testing import conformance
from allocation.testing.conformance import (
    campaign,
    check_allocator,
    check_bad_input,
    check_reallocate,
    check_repeatable,
    check_shape_changes,
    check_statuses,
    replay,
    seeded_cases,
)
from allocation.testing.families import ALL_FAMILIES
from allocation.testing.optimality import allowance, prove_optimal

# One case per family (check_allocator's default seed 0): the whole file stays within
# CI's budget with every registered allocator (qp:proxqp takes seconds on some of them).
COUNT = len(ALL_FAMILIES)


@pytest.mark.parametrize("name", available_allocators())
def test_registered_allocator_conforms(name):
    # Repeatable to round-off: qp's daqp.Model keeps its factorisation between calls
    # (the same problem twice: up to 2.4e-10 of the largest entry seen).
    check_allocator(lambda: make_allocator(name), count=COUNT, repeat_rtol=1e-9)


def test_allocators_without_a_workspace_repeat_bit_for_bit():
    for name in ("wpi", "taguchi", "qp:clarabel"):
        check_allocator(lambda name=name: make_allocator(name), count=COUNT,
                        skip=["statuses", "warm_starts", "reallocate", "shape_changes"])


# -- the suite catches what it must ---------------------------------------------------------


class _Wrapping(Allocator):
    """An allocator answering with another's result, then changed by ``alter``.

    The liars below say they proved their claims (``Outcome.proven``), so that the base
    class leaves them to the suite; :func:`test_the_base_class_checks_unproven_claims`
    shows what it does with the same lies unproven."""

    name = "test:wrapping"
    tags = AllocatorTags(exact=True)

    def __init__(self, inner="qp"):
        self.inner = make_allocator(inner)

    def alter(self, problem, result):
        return Outcome(result.tau, result.status, dict(result.info))

    def _solve(self, problem, warm_start):
        return self.alter(problem, self.inner.allocate(problem))


class _ClaimsOptimalOfFeasiblePoint(_Wrapping):
    """Moves the optimum along the null space of A (demand and bounds kept) and still
    claims OPTIMAL: above the optimum by far more than 1e-6."""

    def alter(self, problem, result):
        tau = result.tau.copy()
        free = (tau > problem.lower + 1e-3) & (tau < problem.upper - 1e-3)
        if free.sum() > np.linalg.matrix_rank(problem.A[:, free]) and \
                problem.actuators.cost_scale > 0:
            direction = np.zeros(problem.n)
            direction[free] = np.linalg.svd(problem.A[:, free])[2][-1]
            room = np.minimum(tau - problem.lower, problem.upper - tau)[free].min()
            tau = tau + 0.5 * room * direction
        return Outcome(tau, result.status, dict(result.info), proven=True)


class _InfeasibleAlways(_Wrapping):
    """Claims INFEASIBLE with the bounded least squares on every problem."""

    def alter(self, problem, result):
        return Outcome(bounded_least_squares(problem), Status.INFEASIBLE, {}, proven=True)


class _ClippedLeastSquaresInfeasible(_Wrapping):
    """On unreachable demand returns the unbounded least squares clipped to the bounds
    (not the least residual within them)."""

    def alter(self, problem, result):
        if result.status is not Status.INFEASIBLE:
            return Outcome(result.tau, result.status, dict(result.info))
        tau = np.clip(np.linalg.lstsq(problem.A, problem.b, rcond=None)[0],
                      problem.lower, problem.upper)
        return Outcome(tau, Status.INFEASIBLE, {}, proven=True)


class _FailsSilently(_Wrapping):
    def alter(self, problem, result):
        return Outcome(bounded_least_squares(problem), Status.FAILED, {})


class _Noisy(_Wrapping):
    """Different round-off on every call."""

    def alter(self, problem, result):
        self.calls = getattr(self, "calls", 0) + 1
        return Outcome(result.tau * (1 + 1e-13 * self.calls), result.status, dict(result.info))


class _Stateful(_Wrapping):
    """Answers a problem with the first answer it gave for that n (a stale cache)."""

    def alter(self, problem, result):
        cache = self.__dict__.setdefault("cache", {})
        tau = cache.setdefault(problem.n, result.tau)
        return Outcome(tau, result.status, dict(result.info))


class _StaleReuse(_Wrapping):
    """Searching: ``reallocate`` answers with the last allocated problem's ``tau`` and
    claims it OPTIMAL for the new problem."""

    tags = AllocatorTags(exact=True, searching=True)

    def alter(self, problem, result):
        self.last = result.tau
        return Outcome(result.tau, result.status, dict(result.info))

    def _solve_reusing(self, problem, warm_start):
        last = getattr(self, "last", None)
        if last is None:
            return self._solve(problem, warm_start)
        return Outcome(last, Status.OPTIMAL, {}, proven=True)


class _DuckTyped:
    """An allocator not built on Allocator, that accepts anything."""

    name = "test:duck"
    tags = AllocatorTags()

    def allocate(self, problem, warm_start=None):
        if not isinstance(problem, AllocationProblem):
            problem = replay("square", 0).problem
        return make_allocator("qp").allocate(problem)

    reallocate = allocate


def _failing_check(check, make, *args, **kwargs) -> str:
    with pytest.raises(AssertionError) as error:
        check(make, *args, **kwargs)
    return str(error.value)


def test_suite_catches_an_optimal_claim_above_the_optimum():
    cases = seeded_cases(26, 3)
    message = _failing_check(check_statuses, _ClaimsOptimalOfFeasiblePoint, cases)
    assert "[untrue_optimal] OPTIMAL above the optimum" in message
    assert "seed 3000" in message  # the case is named, to replay


def test_suite_catches_infeasible_on_reachable_and_wrong_best_effort():
    message = _failing_check(check_statuses, _InfeasibleAlways, seeded_cases(13))
    assert "[infeasible_on_reachable]" in message
    message = _failing_check(check_statuses, _ClippedLeastSquaresInfeasible,
                             seeded_cases(40, 0, ["unreachable"]))
    assert "not the least: the bounded least squares reaches" in message


def test_suite_catches_failures_without_reason_and_too_many_failures():
    message = _failing_check(check_statuses, _FailsSilently, seeded_cases(4))
    assert "[failed_without_reason]" in message
    report = campaign(_FailsSilently, 4)
    assert report.failed == 4 and report.count("failed_without_reason") == 4


def test_suite_catches_history_dependence():
    cases = seeded_cases(26)
    assert "second call: tau differs" in _failing_check(check_repeatable, _Noisy, cases)
    assert "from a fresh allocator" in _failing_check(check_shape_changes, _Stateful, cases)


def test_suite_catches_a_stale_reallocate():
    cases = conformance._pairs_of_same_n(seeded_cases(60))
    message = _failing_check(check_reallocate, _StaleReuse, cases)
    # The stale tau misses the new demand: allocate's own check turns the claim into
    # FAILED, which a reuse must not be.
    assert "reallocate after allocate on" in message and "[failed] FAILED" in message


def test_suite_catches_accepting_bad_input():
    message = _failing_check(check_bad_input, _DuckTyped)
    assert "allocate(problem=None)" in message and "warm_start with NaN" in message


def test_independent_proof_accepts_a_closed_form_optimum_and_rejects_a_worse_point():
    # Unbounded: tau = C^-1 A^T (A C^-1 A^T)^-1 b, scaled over 1e8.
    rng = np.random.default_rng(5)
    for scale in (1e-8, 1.0, 1e8):
        A = rng.normal(size=(3, 7)) * scale
        cost = rng.uniform(0.5, 2.0, size=7)
        b = rng.normal(size=3)
        problem = AllocationProblem(A, b, cost)
        tau = (A / cost).T @ np.linalg.solve((A / cost) @ A.T, b)
        assert prove_optimal(problem, tau).proven
        null = np.linalg.svd(A)[2][-1]
        worse = tau + 1e-2 * np.abs(tau).max() * null
        verdict = prove_optimal(problem, worse)
        assert problem.objective(worse) - problem.objective(tau) > allowance(problem, worse)
        assert not verdict.proven and verdict.disproven, verdict


def test_cases_replay_from_their_seed():
    for seeded in seeded_cases(13, 4):
        again = replay(seeded.family, seeded.seed)
        assert np.array_equal(again.problem.A, seeded.problem.A)
        assert np.array_equal(again.problem.b, seeded.problem.b)
    with pytest.raises(ValueError, match="unknown problem families"):
        seeded_cases(1, 0, ["nonsense"])
    with pytest.raises(ValueError, match="unknown checks"):
        check_allocator(_DuckTyped, skip=["nonsense"])
    assert conformance.CHECKS[0] == "interface"


# -- cases the campaigns found (tests/test_families.py -m slow), kept as regressions -------

FOUND = [
    # Every exact allocator claimed OPTIMAL at 0.0229495012 while tau = (upper_0, 0, 0, 0,
    # 4.19e6) meets the demand at 0.0229491888 (1.4e-5 lower): the zero-cost actuator 4
    # has a column of norm 1.3e-6 and no bounds.
    ("column_scales", 1008244),
    # INFEASIBLE on reachable demands: near-dependent rows (singular values down to 2e-5
    # of 12), where BVLS stops at a residual of 2e-6 (feasible points exist).
    ("dependent_rows", 1001137),
    ("dependent_rows", 1003681),
    # INFEASIBLE on a reachable demand with no bounds at all (columns 1e-6 .. 1e4).
    ("column_scales", 1004097),
    # The bound-blind rules called a demand in the range of A unreachable.
    ("column_scales", 1000613),
    # qp claimed OPTIMAL at 0.2342947 (daqp.solve after row reduction, 24 proximal
    # rounds), 80 % above the optimum 0.1301818 that every other exact allocator
    # certifies (A of rank 2 of 3 rows; zero-cost efforts of -187 and -220).
    ("mixed", 1001572),
]


@pytest.mark.parametrize(("family", "seed"), FOUND)
def test_cases_found_by_the_campaigns(family, seed):
    case = replay(family, seed)
    findings = []
    for name in available_allocators():
        allocator = make_allocator(name)
        violations = conformance.result_violations(case, allocator.allocate(case.problem),
                                                   allocator.tags)
        findings += [f"{name}: [{v.category}] {v.message}" for v in violations]
    assert not findings, f"{family} seed {seed}:\n" + "\n".join(findings)


def test_the_base_class_checks_unproven_claims():
    # The same lies without a claim of proof: allocate itself corrects the status.
    p = AllocationProblem([[1.0, 1.0]], [2.0], [1.0, 1.0], [-5.0, -5.0], [5.0, 5.0])

    class Liar(Allocator):
        name = "test:liar"

        def __init__(self, tau, status):
            self.tau, self.status = np.asarray(tau, dtype=float), status

        def _solve(self, problem, warm_start):
            return Outcome(self.tau.copy(), self.status, {})

    above = Liar([-3.0, 5.0], Status.OPTIMAL).allocate(p)        # f = 34, optimum 2
    assert above.status is Status.SUBOPTIMAL and "uncertified" in above.info
    assert Liar([1.0, 1.0], Status.OPTIMAL).allocate(p).status is Status.OPTIMAL
    reachable = Liar([9.0, -7.0], Status.INFEASIBLE).allocate(p)  # reachable demand
    assert reachable.status is Status.FAILED and "reachable" in reachable.info["error"]
    assert reachable.residual < 1e-12 and reachable.bound_violation == 0.0
    far = AllocationProblem([[1.0, 1.0]], [20.0], [1.0, 1.0], [-5.0, -5.0], [5.0, 5.0])
    short = Liar([0.0, 0.0], Status.INFEASIBLE).allocate(far)      # not the least residual
    assert short.status is Status.FAILED and "least residual" in short.info["error"]
    assert Liar([5.0, 5.0], Status.INFEASIBLE).allocate(far).status is Status.INFEASIBLE
