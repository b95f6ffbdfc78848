"""Demand policies on unreachable demands (issue 9, item 3): every exact allocator honours
``least_residual`` (with ``demand_weights``) and ``direction``, checked against
references computed here (scipy's bounded least squares; a scan of the demand's ray),
and the second stage is the least cost of what is reached (the conformance suite's
independent proof)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from allocation import AllocationProblem, Status, available_allocators, make_allocator
from allocation.testing.conformance import check_allocator
from allocation.testing.optimality import prove_optimal

EXACT = [name for name in available_allocators()
         if name != "taguchi" and make_allocator(name).tags.exact]


def _box_problem(**policy) -> AllocationProblem:
    # Two demanded forces (x, y), three actuators in [-1, 1]: the attainable set is
    # |x|, |y| <= 2, |x - y| <= 2, and b = (3, -1.5) is outside it (x - y = 4.5); y alone
    # is reachable.
    A = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    return AllocationProblem(A, [3.0, -1.5], [1.0, 2.0, 0.5], -np.ones(3), np.ones(3),
                             **policy)


@pytest.mark.parametrize("name", EXACT)
def test_weights_decide_which_demanded_force_is_kept(name):
    allocator = make_allocator(name)
    plain = allocator.allocate(_box_problem())
    first = allocator.allocate(_box_problem(demand_weights=[1.0, 1e3]))
    assert plain.status is first.status is Status.INFEASIBLE
    # The heavily weighted second row is met (it is reachable alone), the first is not.
    # Closed forms: weighted, y = -1.5 is kept and x = y + 2 = 0.5; unweighted, the
    # projection on the edge x - y = 2 is (1.75, -0.25): the error is shared.
    np.testing.assert_allclose(first.achieved, [0.5, -1.5], atol=1e-5)
    np.testing.assert_allclose(plain.achieved, [1.75, -0.25], atol=1e-8)
    # Independent: the weighted bounded least squares of scipy gives the same A tau.
    D = np.diag([1.0, 1e3])
    reference = lsq_linear(D @ _box_problem().A, D @ _box_problem().b, bounds=(-1, 1),
                           method="bvls", tol=1e-15).x
    np.testing.assert_allclose(first.achieved, _box_problem().A @ reference, atol=1e-7)


@pytest.mark.parametrize("name", EXACT)
def test_direction_keeps_the_direction_at_the_largest_scale(name):
    problem = _box_problem(demand_policy="direction")
    result = make_allocator(name).allocate(problem)
    assert result.status is Status.INFEASIBLE
    alpha = result.info["demand_scale"]
    np.testing.assert_allclose(result.achieved, alpha * problem.b, atol=1e-8)
    # Independent: the largest reachable multiple by a fine scan with scipy's BVLS.
    reachable = [s for s in np.linspace(0.0, 1.0, 2001)
                 if np.linalg.norm(lsq_linear(problem.A, s * problem.b, bounds=(-1, 1),
                                              method="bvls", tol=1e-15).fun) < 1e-9]
    assert alpha == pytest.approx(max(reachable), abs=6e-4)
    assert alpha == pytest.approx(4.0 / 9.0, rel=1e-8)  # closed form: 4.5 alpha = 2
    # Stage two: the least cost among the points reaching alpha b, proven independently.
    assert prove_optimal(problem.with_policy().with_demand(alpha * problem.b),
                         result.tau).proven


def test_the_direction_differs_from_the_least_residual():
    qp = make_allocator("qp")
    least = qp.allocate(_box_problem())
    direction = qp.allocate(_box_problem(demand_policy="direction"))
    cosine = least.achieved @ _box_problem().b / (
        np.linalg.norm(least.achieved) * np.linalg.norm(_box_problem().b))
    assert cosine < 0.999  # the least residual turns the demand
    assert np.linalg.norm(direction.unmet) > np.linalg.norm(least.unmet)


def test_reachable_demands_are_met_whatever_the_policy():
    for policy in ({"demand_policy": "direction"}, {"demand_weights": [5.0, 0.1]}):
        problem = _box_problem(**policy).with_demand([0.5, 0.5])
        result = make_allocator("qp").allocate(problem)
        assert result.status is Status.OPTIMAL and result.residual < 1e-12


def test_direction_falls_back_to_the_least_residual_when_no_multiple_is_attainable():
    # A dead actuator produces (1, 0) that nothing cancels: no alpha b with b = (0, 1)
    # in [0, 1] is attainable.
    A = np.array([[1.0, 0.0], [0.0, 1.0]])
    problem = AllocationProblem(A, [0.0, 5.0], [1.0, 1.0], [1.0, -1.0], [1.0, 1.0],
                                demand_policy="direction")
    result = make_allocator("qp").allocate(problem)
    assert result.status is Status.INFEASIBLE
    assert "unattainable" in result.info["demand_scale"]
    np.testing.assert_allclose(result.tau, [1.0, 1.0])


@pytest.mark.parametrize("name", EXACT)
def test_generated_policy_problems_conform(name):
    check_allocator(lambda: make_allocator(name), count=24,
                    families=["weighted_demand", "direction_demand"],
                    skip=["repeatable", "warm_starts", "shape_changes"])


def test_policy_validation():
    with pytest.raises(ValueError, match="demand_policy"):
        _box_problem(demand_policy="nearest")
    with pytest.raises(ValueError, match="demand_weights"):
        _box_problem(demand_weights=[1.0])
    with pytest.raises(ValueError, match="demand_weights"):
        _box_problem(demand_weights=[1.0, -1.0])
    with pytest.raises(ValueError, match="demand_weights"):
        _box_problem(demand_weights=[1.0, np.nan])
    with pytest.raises(ValueError, match="apply to"):
        _box_problem(demand_policy="direction", demand_weights=[1.0, 1.0])
    problem = _box_problem(demand_weights=[1.0, 2.0])
    assert problem.updated(b=[1.0, 1.0]).demand_weights.tolist() == [1.0, 2.0]
    assert problem.with_policy().demand_weights is None


def test_nlp_with_an_actuator_model_honours_both_policies():
    from test_allocators import _Tilting  # the two-thruster toy model

    A = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5]])
    b = np.array([20.0, 5.0])
    # Two thrusters of magnitude <= 3 at any angle make the disk of radius 6; the joint
    # adds t c, c = (0.5, 0.5), |t| <= 1. Largest alpha with |alpha b - t c| <= 6: for each
    # t the larger root of a quadratic in alpha, maximised over a fine scan of t.
    c = np.array([0.5, 0.5])
    t = np.linspace(-1.0, 1.0, 200001)
    bc, bb, cc = b @ c, b @ b, c @ c
    expected = ((t * bc + np.sqrt((t * bc) ** 2 - bb * (t * t * cc - 36.0))) / bb).max()
    problem = AllocationProblem(A, b, [0.0, 0.0, 1.0], [-10, -10, -1], [10, 10, 1],
                                demand_policy="direction")
    nlp = make_allocator("nlp:ipopt", actuator_model=_Tilting(), dt=10.0)
    result = nlp.allocate(problem)
    assert result.status is Status.INFEASIBLE, result.info
    alpha = result.info["demand_scale"]
    assert alpha == pytest.approx(expected, abs=1e-4)
    np.testing.assert_allclose(result.achieved, alpha * b, atol=1e-6)
    # Weighted: the second row (5) is kept exactly when it weighs most.
    weighted = make_allocator("nlp:ipopt", actuator_model=_Tilting(), dt=10.0).allocate(
        problem.with_policy("least_residual", [1.0, 1e4]))
    assert weighted.status is Status.INFEASIBLE
    assert abs(weighted.unmet[1]) < 1e-4 and abs(weighted.unmet[0]) > 10.0
