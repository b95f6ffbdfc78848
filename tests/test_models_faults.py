"""Actuator faults and slew limits in the closed loop (issue 9, items 4-5): the plant's
fault, the controller's per-step bounds, the summary's unmet demand, the valve
benchmark's scenarios, and bad input at construction."""

from __future__ import annotations

import numpy as np
import pytest

import models
from allocation import rate_limited_bounds
from models.controller import Controller, allocation_bounds
from models.plant import Fault, Plant
from models.thrusters import ThrusterModel

DURATION, TURN = 14.0, 20.0          # s, deg: the turn (5.8 s) centred, holds of 4 s
FAULT = {"plant.fault.enabled": True, "plant.fault.actuator": "T1",
         "plant.fault.time_s": DURATION / 2}
TIGHT = {"control.rate_limit.enabled": True, "control.rate_limit.force_rate": 20.0,
         "control.rate_limit.moment_rate": 1.0, "control.rate_limit.joint_rate": 2.0}


def _plant(params=None):
    p = models.run_params(params)
    nominal = models.UvmsModel.from_params(p)
    path = models.desired_trajectory(nominal, 30.0, float(p["simulation.plant_step"]))
    plant = Plant(nominal, np.random.default_rng(0))
    plant.reset(path.q[0])
    plant.update(0.0)
    return plant


def test_shipped_parameters_have_faults_and_rate_limits_off():
    p = models.run_params()
    assert p["plant.fault.enabled"] is False
    assert p["control.rate_limit.enabled"] is False
    assert Fault.from_params(p) is None
    assert Controller(models.UvmsModel.from_params(p), None, 1).rate is None  # type: ignore


def test_dead_thruster_produces_nothing():
    commands = np.array([10.0, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0])  # thruster 1 only
    plant = _plant({"plant.thruster_gain.enabled": False})
    plant.step(np.zeros(12), commands)
    assert np.abs(plant.applied[:6]).max() > 5.0
    plant = _plant({"plant.thruster_gain.enabled": False})
    plant.fail(Fault("T1", 0.0))
    plant.step(np.zeros(12), commands)
    np.testing.assert_allclose(plant.applied[:6], 0.0, atol=1e-12)
    # The other thrusters still push.
    plant.update(0.001)
    plant.step(np.zeros(12), np.array([0.0, 10.0, 0.0, 0.0, 0, 0, 0, 0]))
    assert np.abs(plant.applied[:6]).max() > 5.0


@pytest.mark.parametrize(("value", "index"), [(0.0, 7), (0.7, 10)])
def test_dead_or_stuck_joint_applies_its_value_whatever_the_command(value, index):
    plant = _plant()
    name = models.ACTUATOR_NAMES[index]
    plant.fail(Fault(name, 0.0, value))
    tau = np.full(12, 0.0)
    tau[index] = 3.0
    plant.step(tau)
    assert plant.joint_torque[index - 6] == value
    assert plant.joint_torque[0] == 0.0


def test_told_controller_bounds():
    model = models.UvmsModel.from_params(models.run_params())
    controller = Controller(model, None, 1)  # type: ignore[arg-type]
    assert controller.bounds() == (None, None)
    controller.fail(Fault("T2", 0.0))
    lower, upper = controller.bounds()
    box = ThrusterModel(model.params).wrench_box([True, False, True, True])
    np.testing.assert_allclose(lower[:6], box[0])
    np.testing.assert_allclose(upper[:6], box[1])
    assert upper[0] == pytest.approx(0.75 * allocation_bounds(model)[1][0])
    np.testing.assert_array_equal(controller.alive, [True, False, True, True])
    controller = Controller(model, None, 1)  # type: ignore[arg-type]
    controller.fail(Fault("C2", 0.0, -1.5))
    lower, upper = controller.bounds()
    assert lower[10] == upper[10] == -1.5
    np.testing.assert_array_equal(np.delete(lower, 10), np.delete(controller.actuators.lower, 10))


def test_rate_limited_bounds_keep_a_stuck_joint_held():
    model = models.UvmsModel.from_params(models.run_params(TIGHT))
    controller = Controller(model, None, 1)  # type: ignore[arg-type]
    controller.fail(Fault("W1", 0.0, 2.0))
    controller._previous_tau = np.zeros(12)
    lower, upper = controller.bounds()
    assert lower[6] == upper[6] == 2.0                     # the fault, not the slew limit
    assert upper[7] == pytest.approx(2.0 * 0.001) and lower[0] == pytest.approx(-0.02)
    expected = rate_limited_bounds(controller.actuators, np.zeros(12), controller.rate, 0.001)
    np.testing.assert_allclose(np.delete(upper, 6), np.delete(expected[1], 6))


def test_thruster_model_with_three_thrusters_realises_the_wrench():
    thrusters = ThrusterModel()
    wrench = np.array([12.0, -5.0, 3.0, 0.5, -0.4, 1.2])
    alive = [True, True, False, True]
    commands = thrusters.commands(wrench, alive)
    assert commands[2] == 0.0
    np.testing.assert_allclose(thrusters.wrench(commands), wrench, atol=1e-12)
    with pytest.raises(ValueError, match="alive"):
        thrusters.commands(wrench, [True, False])


@pytest.mark.parametrize("allocator", ["qp", "wls"])
def test_thruster_fault_told_completes_the_turn(allocator):
    result = models.simulate(allocator, duration=DURATION, turn_deg=TURN, params=FAULT)
    after = result.time >= DURATION / 2
    # The dead thruster is never commanded again; the others carry the vehicle's wrench
    # within their own box.
    assert np.all(result.thruster_commands[after[:-1].nonzero()[0], 0] == 0.0)
    assert np.all(np.abs(result.tau_applied[after][:-1, 0]) > 0.1)     # Fx still pushed
    _, upper = ThrusterModel().wrench_box([False, True, True, True])
    assert np.all(np.abs(result.tau[after, 0]) <= upper[0] + 1e-9)
    assert abs(result.summary["final_valve_error_deg"]) < 1.0
    assert result.summary["max_unmet"] < 1e-5


def test_thruster_fault_unknown_keeps_commanding_the_dead_thruster():
    told = models.simulate("qp", duration=DURATION, turn_deg=TURN, params=FAULT)
    unknown = models.simulate("qp", duration=DURATION, turn_deg=TURN,
                              params={**FAULT, "plant.fault.controller_told": False})
    after = np.flatnonzero(unknown.time[:-1] >= DURATION / 2)
    assert np.abs(unknown.thruster_commands[after, 0]).max() > 0.1
    before = np.flatnonzero(unknown.time[:-1] < DURATION / 2)
    np.testing.assert_array_equal(unknown.tau[before], told.tau[before])
    assert not np.array_equal(unknown.tau[after], told.tau[after])


def test_rate_limits_hold_the_slew_and_count_unmet_demand():
    result = models.simulate("wls", duration=DURATION, turn_deg=TURN, params=TIGHT)
    slew = np.abs(np.diff(result.tau[:-1], axis=0)) / 0.001
    rate = np.array([20.0] * 3 + [1.0] * 3 + [2.0] * 6)
    assert np.all(slew <= rate * (1 + 1e-6) + 1e-9)
    free = models.simulate("wls", duration=DURATION, turn_deg=TURN)
    assert (np.abs(np.diff(free.tau[:-1], axis=0)) / 0.001 > rate * 1.01).any()
    s = result.summary
    assert s["max_unmet"] > 1e-3 > free.summary["max_unmet"]
    assert s["unmet_integral"] > free.summary["unmet_integral"]
    assert s["max_unmet"] == pytest.approx(np.abs(result.unmet).max())
    assert s["failed_allocations"] == (s["status_counts"]["saturated"]
                                       + s["status_counts"]["infeasible"]
                                       + s["status_counts"]["failed"])
    assert s["status_counts"]["saturated"] > 0


def test_summary_unmet_is_zero_when_met():
    result = models.simulate("qp", duration=5.0, turn_deg=5.0)
    assert result.unmet.shape == (result.time.size, 4)
    assert result.summary["max_unmet"] < 1e-9
    assert result.summary["failed_allocations"] == 0


@pytest.mark.parametrize(("overrides", "match"), [
    ({**FAULT, "plant.fault.time_s": 99.0}, "outside the run"),
    ({**FAULT, "plant.fault.time_s": -1.0}, "outside the run"),
    ({**FAULT, "plant.fault.actuator": "T5"}, "unknown actuator 'T5'"),
    ({**FAULT, "plant.fault.actuator": "Fx"}, "unknown actuator 'Fx'"),
    ({**FAULT, "plant.fault.mode": "broken"}, "mode"),
    ({**FAULT, "plant.fault.mode": "stuck", "plant.fault.stuck_value": 3.0}, "thruster"),
    ({"control.rate_limit.enabled": True, "control.rate_limit.joint_rate": 0.0}, "joint_rate"),
    ({"control.rate_limit.enabled": True, "control.rate_limit.force_rate": -5.0},
     "force_rate"),
])
def test_bad_fault_or_rate_limit_raises_at_construction(overrides, match):
    with pytest.raises(ValueError, match=match):
        models.simulate("wpi", duration=DURATION, turn_deg=TURN, params=overrides)


def test_valve_bench_scenarios_and_their_checks():
    from benchmarks.options import scenario_overrides
    from benchmarks.valve_bench import check_fault, valve_tasks

    p = models.run_params(scenario_overrides("thruster_fault"))
    fault = Fault.from_params(p)
    assert fault is not None and fault.is_thruster and fault.controller_told
    assert fault.time == 30.0                               # mid-turn of the 60 s run
    unknown = Fault.from_params(models.run_params(scenario_overrides("thruster_fault_unknown")))
    assert unknown is not None and not unknown.controller_told
    assert models.run_params(scenario_overrides("rate_limited"))["control.rate_limit.enabled"]
    assert scenario_overrides("paper") == {}
    with pytest.raises(ValueError, match=r"scenario thruster_fault: fault time 30\.0 s"):
        valve_tasks(["qp"], ["thruster_fault"], [0], duration=25.0)
    with pytest.raises(ValueError, match="joint_rate"):
        check_fault(None, {"control.rate_limit.enabled": True,
                           "control.rate_limit.joint_rate": -1.0}, 60.0, "mine")
