"""nlp:ipopt's tracking (allocation.nlp_newton): the verified Newton step from the last
optimum, against IPOPT from scratch, against closed forms, and its kernels' verdicts."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from allocation import ActuatorSet, AllocationProblem, Status, available_allocators, make_allocator
from allocation import nlp_newton as nn

pytestmark = pytest.mark.skipif("nlp:ipopt" not in available_allocators(),
                                reason="IPOPT not available")


class PolarThruster:
    """One thruster of magnitude ``f`` (|f| <= max_thrust) tilted by ``alpha`` (|alpha|
    <= max_tilt, at most ``rate`` rad/s): efforts ``tau[0:2] = f (cos alpha, sin alpha)``."""

    indices = (0, 1)
    command_names = ("f", "alpha")

    def __init__(self, max_thrust: float = 2.0, max_tilt: float = 1.2,
                 rate: float | None = None) -> None:
        self.command_lower = np.array([-max_thrust, -max_tilt])
        self.command_upper = np.array([max_thrust, max_tilt])
        self.rate = rate

    def effort(self, v):
        import casadi as ca

        return ca.vertcat(v[0] * ca.cos(v[1]), v[0] * ca.sin(v[1]))

    def constraints(self, v, previous, dt):
        import casadi as ca

        if self.rate is None:
            return ca.SX(0, 1), np.zeros(0), np.zeros(0)
        return (v[1] - previous[1]) / dt, np.array([-self.rate]), np.array([self.rate])

    def command_cost(self, v):
        import casadi as ca

        return 1e-9 * ca.sumsqr(v)

    def initial_commands(self) -> np.ndarray:
        return np.array([0.1, 0.0])


# tau = [thrust x, thrust y, joint]: the joint costs 1, the thruster nothing but the
# tie-break, so the thruster takes what it can and the joint the rest.
ACTUATORS = ActuatorSet([0.0, 0.0, 1.0], [-10.0, -10.0, -5.0], [10.0, 10.0, 5.0])
A = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


def _tracker(**options):
    return make_allocator("nlp:ipopt", actuator_model=PolarThruster(**options.pop("model", {})),
                          dt=0.01, **options)


def _paths(allocator, problems):
    results = []
    for problem in problems:
        results.append(allocator.allocate(problem, None if not results else results[-1].tau))
    return results, Counter(result.info.get("path") for result in results)


def test_thrust_limit_joins_and_leaves_the_active_set_as_the_closed_form_says():
    # b = (b0, 0.3): the thruster alone meets it while |b| <= 2; beyond, |f| = 2 binds,
    # alpha = asin(0.3 / 2) and the joint takes b0 - 2 cos(alpha).
    b0 = np.concatenate([np.linspace(0.5, 3.0, 60), np.linspace(3.0, 0.5, 60)])
    problems = [ACTUATORS.problem(A, [value, 0.3]) for value in b0]
    results, paths = _paths(_tracker(), problems)
    assert paths["newton"] >= 110, paths  # IPOPT only for the first call (and a few)
    assert sum(result.info.get("active_set_changes", 0) for result in results) >= 2
    alpha = math.asin(0.3 / 2.0)
    for value, result in zip(b0, results, strict=True):
        assert result.status is Status.OPTIMAL
        joint = max(0.0, value - 2.0 * math.cos(alpha)) if value ** 2 + 0.09 > 4.0 else 0.0
        assert result.tau[2] == pytest.approx(joint, abs=1e-6)
        f, tilt = result.info["commands"]
        assert abs(f) <= 2.0 + 1e-12 and abs(tilt) <= 1.2 + 1e-12
        np.testing.assert_allclose(result.tau[:2], [f * math.cos(tilt), f * math.sin(tilt)],
                                   atol=1e-12)
        assert result.residual <= 1e-9


def test_tracking_agrees_with_ipopt_from_scratch_at_every_step():
    rng = np.random.default_rng(7)
    # A wandering demand, a tilt-rate limit that binds now and then, a joint that dies.
    steps = 150
    b = np.cumsum(rng.normal(0.0, 0.08, size=(steps, 2)), axis=0) + np.array([1.0, 0.2])
    problems = []
    for k in range(steps):
        lower, upper = ACTUATORS.lower.copy(), ACTUATORS.upper.copy()
        if k >= 100:
            lower[2] = upper[2] = 0.25
        problems.append(ACTUATORS.problem(A, b[k], lower, upper))
    model = {"rate": 3.0, "max_thrust": 2.5}
    tracked, paths = _paths(_tracker(model=model), problems)
    ipopt, ipopt_paths = _paths(_tracker(model=model, tracking=False), problems)
    assert ipopt_paths["newton"] == 0
    # The rate limit makes some demands unreachable (IPOPT's two stages); of the others,
    # most are tracked (some need an active-set change Newton's method cannot make).
    optimal = [k for k, result in enumerate(ipopt) if result.status is Status.OPTIMAL]
    assert 0.4 * steps < len(optimal) < steps
    tracked_optimal = sum(tracked[k].info.get("path") == "newton" for k in optimal)
    assert tracked_optimal >= 0.75 * len(optimal), (tracked_optimal, len(optimal), paths)
    for k, (ours, theirs) in enumerate(zip(tracked, ipopt, strict=True)):
        assert ours.status is theirs.status, k
        np.testing.assert_allclose(ours.tau, theirs.tau, atol=1e-6, err_msg=f"step {k}")
        if ours.status is Status.OPTIMAL:
            # No point IPOPT finds is cheaper than the tracked one.
            assert ours.objective <= theirs.objective * (1 + 1e-7) + 1e-12, k


def test_an_unreachable_step_goes_to_ipopts_two_stages_and_tracking_resumes():
    demands = [[1.0, 0.2], [1.1, 0.2], [40.0, 0.2], [1.2, 0.2], [1.25, 0.2], [1.3, 0.2]]
    problems = [ACTUATORS.problem(A, demand) for demand in demands]
    results, _ = _paths(_tracker(), problems)
    paths = [result.info.get("path") for result in results]
    assert results[2].status is Status.INFEASIBLE
    assert paths[1] == "newton" and paths[2] != "newton"
    assert paths[-1] == "newton"
    reference, _ = _paths(_tracker(tracking=False), problems)
    for ours, theirs in zip(results, reference, strict=True):
        assert ours.status is theirs.status
        np.testing.assert_allclose(ours.tau, theirs.tau, atol=1e-6)


def test_reset_forgets_the_tracked_optimum():
    allocator = _tracker()
    problem = ACTUATORS.problem(A, [1.0, 0.2])
    assert allocator.allocate(problem).info["path"] == "ipopt"
    assert allocator.allocate(problem).info["path"] == "newton"
    allocator.reset()
    assert allocator.allocate(problem).info["path"] == "ipopt"


def test_without_a_model_the_plain_problem_still_goes_to_ipopt():
    nlp = make_allocator("nlp:ipopt")
    problem = AllocationProblem(A, [1.0, 0.2], [0.1, 0.1, 1.0])
    for _ in range(3):
        result = nlp.allocate(problem)
        assert result.status is Status.OPTIMAL and "path" not in result.info


# The kernels on hand-written KKT values: [grad f (nx), g (ng), J (ng x nx, column-major),
# H (nx x nx, column-major)].

def _store(x, lam_g, lbg, ubg, lbx, ubx):
    nx, ng = len(x), len(lam_g)
    store = np.zeros(4 * nx + 3 * ng)
    parts = nn.layout(nx, ng)
    for name, value in (("x", x), ("lam_g", lam_g), ("lbg", lbg), ("ubg", ubg),
                        ("lbx", lbx), ("ubx", ubx)):
        store[parts[name]] = value
    return store, parts


def _values(grad, g, J, H):
    return np.concatenate([grad, g, np.asarray(J, float).ravel(order="F"),
                           np.asarray(H, float).ravel(order="F")])


def _verdict(grad, H, x, states, lbx, ubx, g=(0.0,), J=((0.0, 0.0),), lam_g=(0.0,),
             lbg=(-np.inf,), ubg=(np.inf,)):
    store, parts = _store(x, lam_g, lbg, ubg, lbx, ubx)
    values = _values(grad, g, J, H)
    states = np.array(states, dtype=np.int8)
    work = np.empty(nn.work_size(2, 1))
    return nn.verify(values, store, states, work, 2, 1, 1e-10, 1e-9)[:2], store[parts["lam_x"]]


def test_verify_adds_a_violated_bound_and_drops_a_wrong_signed_one():
    inf = np.inf
    # f = (x0 - 1)^2 + x1^2 at its unconstrained minimum (1, 0), x0 <= 0.5 not held: ADD.
    verdict, _ = _verdict([0.0, 0.0], [[2, 0], [0, 2]], [1.0, 0.0], [0, 0, 0],
                          [-inf, -inf], [0.5, inf])
    assert verdict == (nn.ADD, 1)  # index 1 of [g, x]: x0
    # Held at 0.5: the multiplier -(grad) = 1 >= 0 on an upper bound: ACCEPT.
    verdict, lam_x = _verdict([-1.0, 0.0], [[2, 0], [0, 2]], [0.5, 0.0], [0, 1, 0],
                              [-inf, -inf], [0.5, inf])
    assert verdict == (nn.ACCEPT, -1) and lam_x[0] == pytest.approx(1.0)
    # f = x0^2 held at x0 = 0.5 from above: the multiplier is -1, wrong-signed: DROP.
    verdict, _ = _verdict([1.0, 0.0], [[2, 0], [0, 2]], [0.5, 0.0], [0, 1, 0],
                          [-inf, -inf], [0.5, inf])
    assert verdict == (nn.DROP, 1)


def test_verify_rejects_a_saddle_and_dependent_gradients():
    inf = np.inf
    # f = -x0^2 + x1^2 under x1 = 0: stationary at 0, negative curvature along x0.
    saddle = dict(g=[0.0], J=[[0.0, 1.0]], lbg=[0.0], ubg=[0.0])
    verdict, _ = _verdict([0.0, 0.0], [[-2, 0], [0, 2]], [0.0, 0.0], [nn.EQUAL, 0, 0],
                          [-inf, -inf], [inf, inf], **saddle)
    assert verdict == (nn.REJECT, -1)
    verdict, _ = _verdict([0.0, 0.0], [[2, 0], [0, 2]], [0.0, 0.0], [nn.EQUAL, 0, 0],
                          [-inf, -inf], [inf, inf], **saddle)
    assert verdict == (nn.ACCEPT, -1)
    # g = x1 held and x1 held at its bound too: the same gradient twice.
    verdict, _ = _verdict([0.0, 0.0], [[2, 0], [0, 2]], [0.0, 0.0], [nn.EQUAL, 0, nn.EQUAL],
                          [-inf, 0.0], [inf, 0.0], **saddle)
    assert verdict == (nn.REJECT, -1)


def test_newton_step_solves_an_equality_constrained_quadratic_in_one_step():
    # f = x0^2 + 3 x1^2, x0 + x1 = 1: x = (0.75, 0.25), lam = -1.5.
    store, parts = _store([0.0, 0.0], [0.0], [1.0], [1.0], [-np.inf] * 2, [np.inf] * 2)
    values = _values([0.0, 0.0], [0.0], [[1.0, 1.0]], [[2, 0], [0, 6]])
    states = np.array([nn.EQUAL, 0, 0], dtype=np.int8)
    work = np.empty(nn.work_size(2, 1))
    step = nn.newton_step(values, store, states, work, 2, 1)
    np.testing.assert_allclose(store[parts["x"]], [0.75, 0.25])
    assert store[parts["lam_g"]][0] == pytest.approx(-1.5)
    assert step == pytest.approx(0.75 / 1.75)
    # A singular system (no curvature, no constraint on x1): reported, x untouched.
    values = _values([0.0, 1.0], [0.0], [[1.0, 0.0]], [[2, 0], [0, 0]])
    assert nn.newton_step(values, store, states, work, 2, 1) == -1.0
    np.testing.assert_allclose(store[parts["x"]], [0.75, 0.25])


def _counting(call, paths: Counter):
    def counted(problem, warm_start=None):
        result = call(problem, warm_start)
        paths[result.info.get("path")] += 1
        return result
    return counted


def test_the_uvms_valve_turn_is_tracked_and_matches_ipopt_at_every_step():
    from models import load_params, simulate
    from models.simulation import make_run_allocator

    params = load_params()
    runs, paths = {}, Counter()
    for tracking in (True, False):
        allocator, _ = make_run_allocator("nlp:ipopt", params, {"tracking": tracking})
        if tracking:
            for name in ("allocate", "reallocate"):
                setattr(allocator, name, _counting(getattr(allocator, name), paths))
        runs[tracking] = simulate(allocator, duration=1.1, turn_deg=2.0, params=params)
    tracked, ipopt = runs[True], runs[False]
    steps = tracked.time.size
    assert tracked.summary["status_counts"]["optimal"] == steps
    assert ipopt.summary["status_counts"]["optimal"] == steps
    # simulate calls prepare_for (IPOPT on the first problem): every step is tracked.
    assert paths["newton"] == steps, paths
    np.testing.assert_allclose(tracked.tau, ipopt.tau, rtol=0, atol=1e-8)
    np.testing.assert_allclose(tracked.thruster_commands, ipopt.thruster_commands, rtol=0,
                               atol=1e-7)
    np.testing.assert_allclose(tracked.q_u, ipopt.q_u, rtol=0, atol=1e-10)


@pytest.mark.parametrize("seed", range(8))
def test_tracked_local_optima_are_no_worse_than_ipopt_at_every_step(seed):
    # Nonconvex (a thrust can point backwards: two pieces of the attainable set that meet
    # only at zero thrust), so both are local optima; tracking stays in its piece, IPOPT
    # from its start may land in either. Over 25 such sequences tracking was worse on 3
    # steps of 2,000 and IPOPT on 86.
    rng = np.random.default_rng(seed)
    scale = 10 ** rng.uniform(-2, 2)
    b = (np.cumsum(rng.normal(0.0, 0.05, size=(60, 2)), axis=0) + rng.normal(0, 1, 2)) * scale
    limit = 10 ** rng.uniform(-1, 1) * scale
    actuators = ActuatorSet([0.0, 0.0, 10 ** rng.uniform(-3, 3)],
                            [-10 * scale, -10 * scale, -limit], [10 * scale, 10 * scale, limit])
    model = {"max_thrust": 2.0 * scale * rng.uniform(0.5, 2), "max_tilt": rng.uniform(0.3, 1.5),
             "rate": [None, 5.0, 50.0][rng.integers(3)]}
    problems = [actuators.problem(A, demand) for demand in b]
    ours, paths = _paths(_tracker(model=dict(model)), problems)
    theirs, _ = _paths(_tracker(model=dict(model), tracking=False), problems)
    worse = 0
    for mine, reference in zip(ours, theirs, strict=True):
        if mine.status is Status.OPTIMAL:
            f, tilt = mine.info["commands"]
            np.testing.assert_allclose(mine.tau[:2], [f * np.cos(tilt), f * np.sin(tilt)],
                                       rtol=0, atol=1e-12 * scale)
            assert abs(f) <= model["max_thrust"] * (1 + 1e-12)
            assert abs(tilt) <= model["max_tilt"] * (1 + 1e-12)
            assert mine.residual <= mine.problem.demand_tolerance(mine.tau)
            if reference.status is Status.OPTIMAL:
                tolerance = 1e-6 * max(mine.objective, reference.objective) + 1e-12 * scale ** 2
                worse += mine.objective > reference.objective + tolerance
    assert worse <= 2, worse
    reachable = sum(result.status is Status.OPTIMAL for result in theirs)
    assert paths["newton"] >= reachable // 2, (paths, reachable)


@pytest.mark.parametrize("tracking", [True, False])
def test_a_zero_demand_after_a_moving_one_is_optimal_not_infeasible(tracking):
    # The demand tolerance is relative with no floor: at b = 0 IPOPT's point (1.7e-8
    # efforts) missed it and two stages from the last commands reported INFEASIBLE.
    allocator = _tracker(tracking=tracking)
    first = allocator.allocate(ACTUATORS.problem(A, [0.2, 0.06]))
    zero = allocator.allocate(ACTUATORS.problem(A, [0.0, 0.0]), first.tau)
    assert zero.status is Status.OPTIMAL and zero.residual == 0.0
    np.testing.assert_allclose(zero.tau, 0.0, atol=1e-12)


def test_a_degenerate_start_does_not_make_a_reachable_demand_infeasible():
    # Zero thrust with the tilt at its bound: the effort's Jacobian in the tilt vanishes
    # there, and IPOPT's least residual from it stopped at a local minimum (0.65).
    allocator = _tracker(model={"max_thrust": 2.5}, tracking=False)
    allocator.previous_commands = np.array([0.0, 1.18])
    problem = ACTUATORS.problem(A, [0.98, -0.515], [-10.0, -10.0, 0.43], [10.0, 10.0, 0.43])
    result = allocator.allocate(problem)
    assert result.status is Status.OPTIMAL, result.info
    f, tilt = result.info["commands"]
    np.testing.assert_allclose([f * math.cos(tilt), f * math.sin(tilt)], [0.55, -0.515],
                               atol=1e-9)


class _UnboundedTilt(PolarThruster):
    def __init__(self) -> None:
        super().__init__()
        self.command_lower, self.command_upper = np.array([-2.0, -np.inf]), np.array([2.0, np.inf])


@pytest.mark.parametrize("case", ["tilt", "efforts"])
def test_infinite_bounds_are_never_held_so_tracking_runs(case):
    # An infinite bound passed the closeness test (inf <= inf): held at +-inf, every
    # Newton step was NaN and every call went to IPOPT.
    model = _UnboundedTilt() if case == "tilt" else PolarThruster()
    actuators = ACTUATORS if case == "tilt" else ActuatorSet(
        [0.0, 0.0, 1.0], [-np.inf, -np.inf, -5.0], [np.inf, np.inf, 5.0])
    allocator = make_allocator("nlp:ipopt", actuator_model=model, dt=0.01)
    problems = [actuators.problem(A, [1.0 + 0.01 * k, 0.2]) for k in range(6)]
    results, paths = _paths(allocator, problems)
    assert paths == Counter({"ipopt": 1, "newton": 5})
    assert all(result.status is Status.OPTIMAL for result in results)
    assert nn.states_from_solution(np.array([0.3, 0.3]), np.array([1e-14, -1e-14]),
                                   np.full(2, -np.inf), np.full(2, np.inf), 1e-8).tolist() \
        == [nn.INACTIVE, nn.INACTIVE]


def test_verify_tests_the_direction_of_a_weakly_held_bound():
    # f = -x0^2 + x1^2 + x1 / 2 with x0 <= 0 held at 0 by a zero multiplier: stationary,
    # but f decreases along x0 < 0. Testing only the held set's null space accepted it.
    inf = np.inf
    verdict, _ = _verdict([0.0, 0.0], [[-2, 0], [0, 2]], [0.0, -0.25], [0, nn.UPPER, 0],
                          [-inf, -inf], [0.0, inf])
    assert verdict == (nn.REJECT, -1)
    verdict, _ = _verdict([-1.0, 0.0], [[-2, 0], [0, 2]], [0.0, -0.25], [0, nn.UPPER, 0],
                          [-inf, -inf], [0.0, inf])  # strongly held: x0 cannot move
    assert verdict == (nn.ACCEPT, -1)
