"""Property tests over the problem families: every exact allocator reaches the optimum,
proven here by KKT multipliers fitted by the tests themselves (a duality gap,
allocation.testing.optimality, no solver's word) and by agreement of independent
backends; every status is checked against what it promises.

CI (``CI=1``) replays a fixed set of examples quickly. The campaign of the issue's
targets (10^4 cases per allocator) is marked ``slow``: ``pytest -m slow``, with
``UVMS_CAMPAIGN_COUNT`` to change the count.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from allocation import Status, available_allocators, make_allocator
from allocation.testing.conformance import (
    MAX_FAILED_SHARE,
    campaign,
    least_residual,
    result_violations,
)
from allocation.testing.families import ALL_FAMILIES, draw_case
from allocation.testing.optimality import allowance, demand_tolerance, prove_optimal
from allocation.testing.strategies import Drawn, family_cases

EXACT = [name for name in available_allocators() if make_allocator(name).tags.exact]
EXAMPLES = 12 if os.environ.get("CI") else 40
PROPERTY = settings(max_examples=EXAMPLES, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def exact_allocators():
    return {name: make_allocator(name) for name in EXACT}


def _kkt_proof(drawn: Drawn, name: str, result):
    verdict = prove_optimal(drawn.case.problem, result.tau)
    assert verdict.proven, f"{name} on {drawn!r}: OPTIMAL but {verdict.describe()}"
    return verdict


@pytest.mark.parametrize("family", list(ALL_FAMILIES))
@PROPERTY
@given(data=st.data())
def test_exact_allocators_are_optimal_and_agree(exact_allocators, family, data):
    drawn = data.draw(family_cases(family))
    case = drawn.case
    p = case.problem
    results = {name: allocator.allocate(p) for name, allocator in exact_allocators.items()}
    verdicts = {}
    for name, result in results.items():
        violations = result_violations(case, result, exact_allocators[name].tags)
        assert not violations, f"{name} on {drawn!r}: {result.status}: {violations}"
        if result.status is Status.OPTIMAL:
            verdicts[name] = _kkt_proof(drawn, name, result)
        if result.status is Status.FAILED:
            assert result.info.get("error"), (name, drawn, result.info)
    if case.reachable:
        # An exact allocator must certify the optimum of a feasible problem; say whether
        # the answers it did not certify are optimal all the same (a certificate miss).
        assert verdicts, f"no exact allocator certified an optimum on {drawn!r}: " + str({
            name: (r.status.name, r.info.get("uncertified"),
                   "optimal all the same (proven here)" if r.status is Status.SUBOPTIMAL
                   and prove_optimal(p, r.tau).proven else "")
            for name, r in results.items()})
        # Agreement of the backends. Each meets the demand only to its tolerance, and
        # where A is nearly rank-deficient that moves the cost by more than 1e-6, so
        # objectives are compared at the demand as given: f(tau) + y^T (A tau - b), with
        # the multipliers y of the tightest proof (first order; exact for exact demand).
        tightest = min(verdicts.values(), key=lambda v: v.gap)
        exact = {name: tightest.exact_objective(p, r.tau) for name, r in results.items()
                 if r.status in (Status.OPTIMAL, Status.SUBOPTIMAL)}
        best = min(exact[name] for name in verdicts)
        slack = 2 * max(allowance(p, results[name].tau) for name in exact)
        for name in verdicts:
            assert exact[name] - best <= slack, (name, drawn, exact, slack)
        # A feasible SUBOPTIMAL answer can not beat a proven optimum.
        for name, value in exact.items():
            assert value >= best - slack, (name, drawn, exact, slack)
    else:
        least = float(np.linalg.norm(p.A @ least_residual(p) - p.b))
        plain = p.demand_policy == "least_residual" and p.demand_weights is None
        for name, r in results.items():
            assert r.status in (Status.INFEASIBLE, Status.FAILED), (name, drawn, r.status)
            norm = float(np.linalg.norm(p.A @ r.tau - p.b))
            # Other demand policies give up more of ||A tau - b|| (result_violations
            # checked their own promise above).
            if plain:
                assert norm <= least * (1 + 1e-6) + demand_tolerance(p, r.tau), (name, drawn)
            else:
                assert norm >= least * (1 - 1e-6) - demand_tolerance(p, r.tau), (name, drawn)


@pytest.mark.parametrize("family", list(ALL_FAMILIES))
@settings(max_examples=3 * EXAMPLES, deadline=None)
@given(data=st.data())
def test_bound_blind_allocators_never_report_a_broken_bound_as_success(family, data):
    drawn = data.draw(family_cases(family))
    p = drawn.case.problem
    for name in ("wpi", "taguchi"):
        result = make_allocator(name).allocate(p)
        assert np.all(np.isfinite(result.tau)), (name, drawn)
        if result.success:
            assert result.bound_violation <= 1e-9 * p.bound_scale, (name, drawn, result.status)
            assert result.residual <= demand_tolerance(p, result.tau), (name, drawn)


@pytest.mark.parametrize("family", list(ALL_FAMILIES))
def test_strategies_draw_their_family(family):
    @settings(max_examples=5, deadline=None)
    @given(family_cases(family))
    def draws(drawn):
        assert drawn.family == family and drawn.case.family == family
        assert repr(drawn).startswith(f"draw_case({family!r}, np.random.default_rng(")

    draws()


# -- the targets: a campaign of 10^4 cases per allocator ----------------------------

CAMPAIGN_COUNT = int(os.environ.get("UVMS_CAMPAIGN_COUNT", "10000"))


@pytest.mark.slow
@pytest.mark.parametrize("name", [*EXACT, "wpi", "taguchi",
                                  *(n for n in ("cgi", "wls", "fxp", "dir")
                                    if n in available_allocators())])
def test_campaign_meets_the_targets(name):
    report = campaign(lambda: make_allocator(name), CAMPAIGN_COUNT, seed=1)
    print("\n" + report.describe(limit=20))
    detail = report.describe(limit=20)
    assert report.exceptions == 0, detail
    assert report.count("non_finite") == 0, detail
    assert report.count("malformed") == 0, detail
    assert sum(report.categories.values()) == 0, detail  # no broken promise of any kind
    if make_allocator(name).tags.exact:
        assert report.count("untrue_optimal") == 0, detail
        assert report.count("infeasible_on_reachable") == 0, detail
        assert report.count("failed_without_reason") == 0, detail
        assert report.failed_share <= MAX_FAILED_SHARE, \
            f"{report.failed} FAILED: {dict(report.failed_reasons)}\n{detail}"
    else:
        assert report.success_outside_bounds() == 0, detail


# Feasible problems on which no exact allocator certifies an optimum:
# * mixed 73614 (found by the property test above, exploring): every exact allocator
#   answered SUBOPTIMAL ("no solution of this solver could be proven optimal") with a tau
#   that is optimal (duality gap <= 0 here, Clarabel reference within 1e-11); A has
#   rank 11 of 12;
# * one_sided_bounds 1009878 (the slow campaign, seed 1): every exact allocator but
#   qp:proxqp answered SUBOPTIMAL at 1.5994 (qp:proxqp at 0.0578) where the optimum is
#   0.034917 (tau with zero-cost efforts of -4.4e4, -2.2e4, -3.1e3, residual 4e-11): the
#   tie-break cost on those efforts outweighs the real costs.
NO_CERTIFIED_OPTIMUM = [("mixed", 73614), ("one_sided_bounds", 1009878)]


@pytest.mark.parametrize(("family", "seed"), NO_CERTIFIED_OPTIMUM)
def test_some_exact_allocator_certifies_these_optima(family, seed):
    p = draw_case(family, np.random.default_rng(seed)).problem
    results = {name: make_allocator(name).allocate(p) for name in EXACT}
    assert any(r.status is Status.OPTIMAL for r in results.values()), {
        name: (r.status.name, prove_optimal(p, r.tau).proven) for name, r in results.items()}
