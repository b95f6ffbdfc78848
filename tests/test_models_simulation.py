"""The closed-loop valve turn: closure, accuracy, the paper's headline comparison."""

from __future__ import annotations

import math

import numpy as np
import pytest

from allocation import Status, available_allocators, make_allocator
from models import (
    ACTUATOR_NAMES,
    Controller,
    DivergenceError,
    ModelError,
    ParameterError,
    Plant,
    UvmsModel,
    actuator_set,
    allocation_bounds,
    allocation_problem,
    compute_kinematics,
    constraint_jacobians,
    default_params_dict,
    load_params,
    operating_point,
    reduced_dynamics,
    simulate,
    valve_friction,
    w_fixed,
)

DURATION = 30.0  # the 24.5 s turn with 2.75 s holds on both sides
JOINTS = ACTUATOR_NAMES[6:]
# A 2 deg turn that fits in a 1 s run, for tests of the machinery rather than the physics.
SHORT_TURN = {"trajectory.turn_deg": 2.0, "trajectory.ramp_time": 0.1}
ERROR_SOURCES = ("joint_friction", "backlash", "thruster_gain", "link_length", "current",
                 "valve_rust")


@pytest.fixture(scope="module")
def runs():
    # The same 30 s runs (seed 0) as test_paper_setup's pinned numbers, made once.
    from test_paper_setup import DURATION as PINNED_DURATION
    from test_paper_setup import paper_run

    assert PINNED_DURATION == DURATION
    return {name: paper_run(name) for name in ("fixed", "qp", "taguchi")}


def test_result_series_have_consistent_shapes(runs):
    result = runs["fixed"]
    T = result.time.size
    assert T == round(DURATION / 0.001) + 1
    assert result.q_u.shape == result.q_u_error.shape == (T, 4)
    assert result.tau.shape == result.tau_applied.shape == (T, 12)
    assert result.thruster_commands.shape == (T, 8)
    assert result.weights.shape == (T, 12)
    # wpi: the paper's W_fixed throughout.
    np.testing.assert_array_equal(result.weights, np.broadcast_to(w_fixed(), (T, 12)))
    assert result.alloc_time.shape == (T,) and np.all(result.alloc_time > 0)
    np.testing.assert_allclose(result.q_u_error, result.q_u - result.q_u_desired)
    assert set(result.summary["max_abs_tau"]) == set(ACTUATOR_NAMES)
    for key in ("final_valve_error_deg", "max_valve_error_deg", "max_constraint_violation",
                "joint_torque_sq_sum", "alloc_time_median_s"):
        assert math.isfinite(result.summary[key])


def _world_tool_poses(model: UvmsModel, q_all: np.ndarray, arm: int) -> np.ndarray:
    """Forward kinematics of one arm over a run, (T, 3) ``[px, py, phi]``, written out
    here in numpy (not models.tool_pose) from the model's link lengths and base."""
    l1, l2, l3 = model.link_lengths[arm]
    bx, by = model.base[arm]
    x, y, psi = q_all[:, 0], q_all[:, 1], q_all[:, 2]
    t1 = q_all[:, 3 + 3 * arm]
    t12 = t1 + q_all[:, 4 + 3 * arm]
    t123 = t12 + q_all[:, 5 + 3 * arm]
    body = np.stack([bx + l1 * np.cos(t1) + l2 * np.cos(t12) + l3 * np.cos(t123),
                     by + l1 * np.sin(t1) + l2 * np.sin(t12) + l3 * np.sin(t123)])
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([x + c * body[0] - s * body[1], y + s * body[0] + c * body[1],
                     psi + t123], axis=1)


def _wrapped(angles: np.ndarray) -> np.ndarray:
    return (angles + np.pi) % (2.0 * np.pi) - np.pi


@pytest.mark.parametrize("name", ["fixed", "qp", "taguchi"])
def test_closure_constraints_hold_over_the_run(runs, name):
    result = runs[name]
    T, h = result.time.size, result.time[1] - result.time[0]
    # The plant's own (perturbed) geometry, rebuilt from the run's seed. Precondition,
    # not a check: the same inverse kinematics of the same q_u gives the same q_all.
    plant = Plant(UvmsModel.from_params(), np.random.default_rng(0))
    compute_kinematics(plant.model, plant.data, result.q_u[T // 2])
    np.testing.assert_array_equal(plant.data.q_all, result.q_all[T // 2])
    # Premise of the quadrature below (the plant's semi-implicit Euler step):
    # q_u moves on a straight line at q_u'[k+1] from sample k to k+1.
    np.testing.assert_allclose(np.diff(result.q_u, axis=0), h * result.qd_u[1:],
                               rtol=0, atol=1e-15)

    # Independent check of the constraint Jacobian against the recorded configuration:
    # q_all comes from the inverse kinematics of q_u, Lambda from its closed form, so
    # q_all(t) - q_all(0) = int Lambda(q_u) q_u' dt holds only if Lambda is right (on the
    # plant's geometry). Trapezoid rule over every step, cumulative over the run.
    step = np.diff(result.q_all, axis=0)
    step[:, 2:] = _wrapped(step[:, 2:])  # angles: no 2 pi jumps of atan2
    Lambda = np.empty((T, 10, 4))
    for k in range(T):
        compute_kinematics(plant.model, plant.data, result.q_u[k])
        Lambda[k] = plant.data.Lambda
    trapezoid = 0.5 * h * np.einsum("kij,kj->ki", Lambda[:-1] + Lambda[1:], result.qd_u[1:])
    motion = np.abs(step).sum(axis=0)  # path length per coordinate over the run
    drift = np.abs(np.cumsum(trapezoid - step, axis=0)).max(axis=0)
    print(f"{name}: trapezoid drift / motion {np.max(drift / motion):.2e}")
    assert np.all(drift <= 1e-7 * motion), drift / motion

    # The rate check, per step: (q_all[k+1] - q_all[k]) / h = Lambda(midpoint) q_u'[k+1]
    # up to O(h^2) (measured: 2e-8 of the step), every tenth step.
    picked = np.arange(0, T - 1, 10)
    midpoint = np.empty((picked.size, 10))
    for row, k in enumerate(picked):
        compute_kinematics(plant.model, plant.data, 0.5 * (result.q_u[k] + result.q_u[k + 1]))
        midpoint[row] = plant.data.Lambda @ result.qd_u[k + 1]
    rate = step[picked] / h
    error = np.linalg.norm(midpoint - rate, axis=1)
    print(f"{name}: midpoint rate error / rate {np.max(error / np.linalg.norm(rate, axis=1)):.2e}")
    assert np.all(error <= 1e-6 * np.linalg.norm(rate, axis=1) + 1e-12)

    # Consistency of the inverse kinematics (true by construction for a correct IK):
    # forward kinematics of the recorded q_all on the plant's geometry puts the working
    # tool on the valve handle circle at the recorded valve angle and the clamping tool
    # on the pipe. max_constraint_violation is the plant's own residual of the same kind.
    assert result.summary["max_constraint_violation"] < 1e-10
    model, qV = plant.model, result.q_u[:, 3]
    working = _world_tool_poses(model, result.q_all, 0)
    centre, r = np.array(model.valve_centre), model.grasp_radius
    np.testing.assert_allclose(working[:, :2], centre + r * np.stack([np.cos(qV), np.sin(qV)], 1),
                               rtol=0, atol=1e-10)
    np.testing.assert_allclose(_wrapped(working[:, 2] - qV - model.working_tool_offset), 0.0,
                               atol=1e-10)
    clamping = _world_tool_poses(model, result.q_all, 1)
    np.testing.assert_allclose(clamping[:, :2], np.broadcast_to(model.clamp_point, (T, 2)),
                               rtol=0, atol=1e-10)
    np.testing.assert_allclose(_wrapped(clamping[:, 2] - model.clamp_angle), 0.0, atol=1e-10)


def test_valve_friction_feedforward_switch(runs):
    """control.valve_friction_feedforward adds exactly the nominal valve friction to u[3]."""
    on_params = load_params()
    off_params = load_params(overrides={"control.valve_friction_feedforward": False})
    assert on_params["control.valve_friction_feedforward"] is True  # today's behaviour
    result = runs["fixed"]
    k = int(np.argmax(np.abs(result.qd_u[:, 3])))  # mid-turn: the friction is well away from 0
    state = (result.q_u[k], result.qd_u[k], result.q_u_desired[k], np.zeros(4), np.zeros(4))
    on = Controller(UvmsModel.from_params(on_params), make_allocator("wpi"), 1).demand(*state)
    off = Controller(UvmsModel.from_params(off_params), make_allocator("wpi"), 1).demand(*state)
    model = UvmsModel.from_params(on_params)
    friction = valve_friction(result.qd_u[k, 3], model.valve_coulomb, model.valve_viscous,
                              model.valve_stribeck)
    assert abs(friction) > 0.5 * model.valve_coulomb > 0
    np.testing.assert_array_equal(on[:3], off[:3])
    assert on[3] == off[3] + friction
    # The key is validated like every other: a bool, and required.
    with pytest.raises(ParameterError, match=r"valve_friction_feedforward.*must be a bool"):
        load_params(overrides={"control.valve_friction_feedforward": 1})
    tree = default_params_dict()
    del tree["control"]["valve_friction_feedforward"]
    with pytest.raises(ParameterError, match=r"missing key 'control\.valve_friction_feedforward'"):
        load_params(tree)


@pytest.mark.parametrize("name", ["fixed", "qp", "taguchi"])
def test_valve_reaches_135_degrees(runs, name):
    result = runs[name]
    print(f"{name}: final valve {result.valve_angle_deg[-1]:.4f} deg, error "
          f"{result.summary['final_valve_error_deg']:+.4f} deg, max |error| "
          f"{result.summary['max_valve_error_deg']:.4f} deg")
    assert result.valve_angle_deg[-1] == pytest.approx(135.0, abs=1.0)
    assert abs(result.summary["final_valve_error_deg"]) < 1.0
    assert result.summary["max_valve_error_deg"] < 5.0
    assert result.summary["failed_allocations"] == 0


def test_headline_taguchi_against_fixed_and_qp(runs):
    fixed, taguchi, qp = (runs[name].summary for name in ("fixed", "taguchi", "qp"))
    print("\nmax |tau|      fixed    taguchi   change")
    for name in ACTUATOR_NAMES:
        a, b = fixed["max_abs_tau"][name], taguchi["max_abs_tau"][name]
        change = f"{100 * (b - a) / a:+.1f}%" if a else "-"
        print(f"  {name:3s}  {a:10.4f} {b:10.4f}   {change}")
    print(f"joint_torque_sq_sum: fixed {fixed['joint_torque_sq_sum']:.4f}, taguchi "
          f"{taguchi['joint_torque_sq_sum']:.4f}, qp {qp['joint_torque_sq_sum']:.4f} "
          f"(qp below taguchi by {taguchi['joint_torque_sq_sum'] - qp['joint_torque_sq_sum']:.4f})")
    # The paper's direction: every joint's maximum torque falls ...
    for joint in JOINTS:
        assert taguchi["max_abs_tau"][joint] < fixed["max_abs_tau"][joint], joint
    # ... because the vehicle pushes more.
    assert taguchi["max_abs_tau"]["Fx"] > fixed["max_abs_tau"]["Fx"]
    assert taguchi["max_abs_tau"]["Fy"] > fixed["max_abs_tau"]["Fy"]
    assert taguchi["vehicle_force_sq_sum"] > fixed["vehicle_force_sq_sum"]
    assert taguchi["max_abs_thrust_N"] > fixed["max_abs_thrust_N"]
    # The exact optimum does at least as well on the paper's objective.
    assert taguchi["joint_torque_sq_sum"] < fixed["joint_torque_sq_sum"]
    assert qp["joint_torque_sq_sum"] <= taguchi["joint_torque_sq_sum"]


def test_taguchi_searches_every_search_period(runs):
    result = runs["taguchi"]
    searched = np.flatnonzero(result.searched)
    np.testing.assert_array_equal(np.diff(searched), 50)  # 50 ms at the 1 ms plant step
    # Weights change only at searches.
    changes = np.flatnonzero(np.any(np.diff(result.weights, axis=0) != 0, axis=1)) + 1
    assert set(changes) <= set(searched)
    assert result.summary["alloc_time_search_median_s"] > result.summary["alloc_time_median_s"]


def test_without_error_sources_the_valve_tracks_closely():
    off = {f"plant.{source}.enabled": False for source in ERROR_SOURCES}
    result = simulate("fixed", duration=DURATION, params=load_params(overrides=off))
    print(f"no error sources: final {result.summary['final_valve_error_deg']:+.2e} deg, "
          f"max {result.summary['max_valve_error_deg']:.2e} deg")
    assert abs(result.summary["final_valve_error_deg"]) < 1e-3
    assert result.summary["max_valve_error_deg"] < 0.05
    np.testing.assert_allclose(result.tau_applied[:-1], result.tau[:-1], atol=1e-9)


def test_runs_are_seeded():
    params = load_params(overrides=SHORT_TURN)
    a = simulate("fixed", duration=1.0, seed=3, params=params)
    b = simulate("fixed", duration=1.0, seed=3, params=params)
    c = simulate("fixed", duration=1.0, seed=4, params=params)
    np.testing.assert_array_equal(a.q_u, b.q_u)
    assert np.abs(a.q_u - c.q_u).max() > 1e-9


def test_allocator_object_and_search_period_option():
    params = load_params(overrides=SHORT_TURN)
    result = simulate(make_allocator("wpi"), duration=1.0, params=params, search_period=0.01)
    np.testing.assert_array_equal(np.diff(np.flatnonzero(result.searched)), 10)
    with pytest.raises(ValueError, match="unknown allocator"):
        simulate("no-such-allocator", duration=1.0, params=params)


@pytest.mark.skipif("nlp:ipopt" not in available_allocators(), reason="IPOPT not available")
def test_nlp_allocates_thruster_commands_in_the_loop():
    params = load_params(overrides={"trajectory.turn_deg": 0.5, "trajectory.ramp_time": 0.05})
    result = simulate("nlp:ipopt", duration=0.25, params=params)
    from models import ThrusterModel

    thrusters = ThrusterModel(params)
    np.testing.assert_allclose(thrusters.wrench(result.thruster_commands), result.tau[:, :6],
                               atol=1e-6)
    assert result.summary["failed_allocations"] == 0
    assert np.abs(result.q_u_error[:, 3]).max() < math.radians(0.5)


def test_diverging_run_raises_naming_the_time():
    params = load_params(overrides={"control.kp": [1e7] * 4})
    with pytest.raises(DivergenceError, match=r"diverged at t = \d+\.\d+ s"):
        simulate("fixed", duration=DURATION, params=params)
    assert issubclass(DivergenceError, ValueError)


def test_path_outside_the_workspace_is_refused():
    params = load_params(overrides={"geometry.valve_centre": [1.55, 0.0]})
    message = r"desired path at qV = 45\.000 deg.*outside the workspace"
    with pytest.raises(ValueError, match=message):
        simulate("fixed", duration=DURATION, params=params)


# -- what a newcomer calls first: dotted overrides, a short turn, the summary, a problem --

QUICK = {"duration": 4.0, "turn_deg": 5.0}  # a 5 deg turn (1.8 s) centred in 4 s


def test_simulate_takes_dotted_overrides_like_the_cli():
    dotted = simulate("qp", **QUICK, params={"plant.current.enabled": False})
    explicit = simulate("qp", **QUICK, params=load_params(overrides={
        "plant.current.enabled": False}))
    np.testing.assert_array_equal(dotted.q_u, explicit.q_u)
    with_current = simulate("qp", **QUICK)
    assert np.abs(with_current.q_u - dotted.q_u).max() > 1e-6  # the override took effect
    # overrides= on top of params, the same again.
    again = simulate("qp", **QUICK, overrides={"plant.current.enabled": False})
    np.testing.assert_array_equal(again.q_u, dotted.q_u)
    with pytest.raises(ParameterError, match=r"unknown key 'plant\.curent\.enabled'.*did you "
                                             r"mean 'plant\.current\.enabled'"):
        simulate("qp", **QUICK, params={"plant.curent.enabled": False})
    with pytest.raises(ParameterError, match="dotted override"):
        simulate("qp", **QUICK, params={"plant.current.enabled": False, "geometry": {}})


def test_short_run_is_a_smaller_turn_and_the_error_says_so():
    result = simulate("qp", **QUICK)
    assert result.time[-1] == pytest.approx(4.0)
    assert result.valve_angle_deg[0] == pytest.approx(45.0, abs=0.1)
    np.testing.assert_allclose(np.degrees(result.q_u_desired[-1, 3]), 50.0, atol=1e-9)
    with pytest.raises(ModelError, match=r"shorter than the valve turn \(24\.500 s.*give "
                                         r"duration >= 24\.500, or a smaller turn "
                                         r"\(turn_deg=16\.8 fits in 5 s\)") as caught:
        simulate("qp", duration=5.0)
    assert isinstance(caught.value, ValueError)
    # The suggested turn does fit.
    assert simulate("fixed", duration=5.0, turn_deg=16.8).time[-1] == pytest.approx(5.0)
    with pytest.raises(ParameterError, match=r"turn_deg must be .* >= 1\.875"):
        simulate("qp", duration=5.0, turn_deg=1.0)
    with pytest.raises(ModelError, match="duration must be a number"):
        simulate("qp", duration="5")


def test_summary_counts_statuses_bound_violations_and_allocator_time():
    exact = simulate("qp", **QUICK)
    s = exact.summary
    assert s["status_counts"] == {**dict.fromkeys(exact.status_counts, 0),
                                  "optimal": s["n_steps"]}
    assert s["max_bound_violation"] == 0.0
    assert s["allocator_time_s"] == pytest.approx(exact.alloc_time.sum(), rel=1e-12)
    assert 0 < s["allocator_time_s"] < s["wall_time_s"]
    # The bound-blind paper baseline under tight joint limits breaks them, and says so.
    tight = simulate("fixed", **QUICK, params={"control.joint_torque_max": [0.3, 0.3, 0.3]})
    t = tight.summary
    assert sum(t["status_counts"].values()) == t["n_steps"]
    assert t["status_counts"]["bounds_violated"] > 0
    assert t["max_bound_violation"] == tight.bound_violation.max() > 0.1
    joints = np.abs(tight.tau[:, 6:]) - np.array([0.3, 0.3, 0.3] * 2)
    assert t["max_bound_violation"] == pytest.approx(joints.max(), rel=1e-9)


def test_operating_point_is_the_models_gamma_and_demand():
    point = operating_point(t=30.0)
    assert point.time == 30.0
    # Mid-turn of the 60 s run: the valve at 90 deg, turning at 3.75 deg/s.
    assert np.degrees(point.q_u[3]) == pytest.approx(90.0, abs=1e-6)
    assert np.degrees(point.qd_u[3]) == pytest.approx(3.75, rel=1e-9)
    model = UvmsModel.from_params()
    Gamma, _ = constraint_jacobians(model, point.q_u)
    np.testing.assert_array_equal(point.Gamma, Gamma)
    M, D = reduced_dynamics(model, point.q_u)
    friction = valve_friction(point.qd_u[3], model.valve_coulomb, model.valve_viscous,
                              model.valve_stribeck)
    np.testing.assert_allclose(point.u, M @ point.qdd_u + D @ point.qd_u
                               + [0, 0, 0, friction], rtol=1e-12, atol=1e-15)
    assert abs(point.u[3]) > 0.5  # the valve is being turned against its friction
    np.testing.assert_array_equal(point.problem.A, Gamma.T)
    np.testing.assert_array_equal(point.problem.b, point.u)
    lower, upper = allocation_bounds(model)
    np.testing.assert_array_equal(point.problem.lower, lower)
    np.testing.assert_array_equal(point.problem.upper, upper)
    assert point.problem.names == ACTUATOR_NAMES
    np.testing.assert_array_equal(point.actuators.cost, [0.0] * 6 + [1.0] * 6)
    assert make_allocator("qp").allocate(point.problem).status is Status.OPTIMAL
    # The default is the middle of the run; a configuration of one's own, at rest, asks
    # for nothing; allocation_problem is the same problem.
    np.testing.assert_array_equal(operating_point().q_u, point.q_u)
    np.testing.assert_array_equal(allocation_problem(t=30.0).b, point.u)
    still = allocation_problem(q_u=point.q_u)
    np.testing.assert_array_equal(still.A, point.problem.A)
    np.testing.assert_array_equal(still.b, np.zeros(4))
    with pytest.raises(ValueError, match=r"t must be a time in \[0, duration = 60\] s"):
        operating_point(t=61.0)
    with pytest.raises(ValueError, match="q_u must be 4 finite numbers"):
        operating_point(q_u=[0.0, 0.0, 0.0])
    assert actuator_set().names == ACTUATOR_NAMES


def test_models_imports_lazily_and_exports_what_it_lists():
    import subprocess
    import sys

    import models

    assert set(models.__all__) == set(models._EXPORTS)
    for name in models.__all__:
        assert getattr(models, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        models.nope  # noqa: B018
    # models.params alone (what uvms-bench checks --set with) loads no dynamics.
    code = ("import sys, models.params; "
            "print(sorted(m for m in sys.modules if m.startswith(('models.', 'allocation'))))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True).stdout
    assert loaded.strip() == "['models.errors', 'models.params']"
