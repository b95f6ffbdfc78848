"""The closed-loop valve turn: closure, accuracy, the paper's headline comparison."""

from __future__ import annotations

import math

import numpy as np
import pytest

from allocation import available_allocators, make_allocator, w_fixed
from models import (
    ACTUATOR_NAMES,
    DivergenceError,
    Plant,
    UvmsModel,
    closure_residual,
    compute_kinematics,
    load_params,
    simulate,
)

DURATION = 30.0  # the 24.5 s turn with 2.75 s holds on both sides
JOINTS = ACTUATOR_NAMES[6:]
# A 2 deg turn that fits in a 1 s run, for tests of the machinery rather than the physics.
SHORT_TURN = {"trajectory.turn_deg": 2.0, "trajectory.ramp_time": 0.1}
ERROR_SOURCES = ("joint_friction", "backlash", "thruster_gain", "link_length", "current",
                 "valve_rust")


@pytest.fixture(scope="module")
def runs():
    return {name: simulate(name, duration=DURATION) for name in ("fixed", "qp", "taguchi")}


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


@pytest.mark.parametrize("name", ["fixed", "qp", "taguchi"])
def test_closure_constraints_hold_over_the_run(runs, name):
    result = runs[name]
    assert result.summary["max_constraint_violation"] < 1e-10
    # The recorded joint motion is the constraint Jacobian's: dq_all/dt = Lambda q_u'
    # on the plant's own (perturbed) geometry, rebuilt from the same seed.
    plant = Plant(UvmsModel.from_params(), np.random.default_rng(0))
    dt = result.time[1] - result.time[0]
    for k in range(2000, result.time.size - 1, 5000):
        compute_kinematics(plant.model, plant.data, result.q_u[k])
        np.testing.assert_allclose(plant.data.q_all, result.q_all[k], atol=1e-12)
        rate = (result.q_all[k + 1] - result.q_all[k]) / dt
        np.testing.assert_allclose(rate, plant.data.Lambda @ result.qd_u[k + 1], atol=1e-3)
        assert closure_residual(plant.model, result.q_all[k]) < 1e-10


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
