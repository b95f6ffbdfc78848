"""The closed loop's compiled step (models.kernels.loop_step) against the loop it replaced.

`simulate` records each control step, advances the plant and computes the next demand in
one compiled call (issue 10). `reference_run` below is the loop of before, made of the
Python methods (Plant.update / measure / step / check, Controller.step): every series must
agree bit for bit (`unmet`, b - A tau, to round-off: its sum runs in another order), and
the errors must be the same.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import models
from allocation import Allocator, AllocatorTags, Status, make_allocator
from models import Controller, DivergenceError, Plant, UvmsModel, kernels, simulate
from models.plant import Fault
from models.simulation import make_run_allocator, run_params
from models.trajectory import desired_trajectory

QUICK = {"duration": 2.0, "turn_deg": 2.0, "overrides": {"trajectory.ramp_time": 0.1}}
SERIES = ("q_u", "qd_u", "q_all", "valve_measured_deg", "u", "tau", "tau_applied",
          "thruster_commands", "residual", "bound_violation", "constraint_violation",
          "searched", "q_u_desired", "time")


def reference_run(allocator, *, duration, turn_deg=None, overrides=None, seed=0,
                  before_step=None) -> dict:
    """The closed loop as `simulate` ran it before its compiled step (commit a7bb7c6)."""
    p = run_params(None, overrides, turn_deg)
    dt = float(p["simulation.plant_step"])
    nominal = UvmsModel.from_params(p)
    trajectory = desired_trajectory(nominal, float(duration), dt)
    alloc, _ = make_run_allocator(allocator, p, None)
    period = float(p["control.search_period"])
    controller = Controller(nominal, alloc, max(1, round(period / dt)))
    fault = Fault.from_params(p)
    T = trajectory.time.size
    fault_step = T if fault is None else int(np.searchsorted(trajectory.time,
                                                             fault.time - 0.5 * dt))
    plant = Plant(nominal, np.random.default_rng(seed))
    plant.reset(trajectory.q[0])
    thrusters = plant.thrusters
    limit_position = float(p["simulation.diverged_position"])
    limit_angle = math.radians(p["simulation.diverged_angle_deg"])
    out = {name: [] for name in ("q_u", "qd_u", "q_all", "valve_measured_deg", "u", "tau",
                                 "tau_applied", "thruster_commands", "residual",
                                 "bound_violation", "constraint_violation", "searched",
                                 "unmet", "status")}
    alive = None
    desired = trajectory.q
    for k in range(T):
        t = float(trajectory.time[k])
        if k == fault_step:
            plant.fail(fault)
            if fault.controller_told:
                controller.fail(fault)
                if fault.is_thruster:
                    alive = controller.alive
        plant.update(t)
        q_meas, qd_meas = plant.measure()
        allocation, u, searched = controller.step(k, q_meas, qd_meas, desired[k],
                                                  trajectory.qd[k], trajectory.qdd[k], t)
        tau, commands = allocation.tau, allocation.info.get("commands")
        for name, value in (("q_u", plant.q.copy()), ("qd_u", plant.qd.copy()),
                            ("q_all", plant.data.q_all.copy()),
                            ("valve_measured_deg", math.degrees(q_meas[3])), ("u", u),
                            ("tau", tau), ("residual", allocation.residual),
                            ("bound_violation", allocation.bound_violation),
                            ("constraint_violation", plant.data.closure),
                            ("searched", searched), ("unmet", allocation.unmet),
                            ("status", allocation.status)):
            out[name].append(value)
        if commands is None and alive is not None:
            commands = thrusters.commands(tau[:6], alive)
        if k + 1 < T:
            if before_step is not None:
                before_step(k, plant.data.buffer)
            out["thruster_commands"].append(
                plant.step(tau, None if commands is None else np.asarray(commands)))
            out["tau_applied"].append(plant.applied.copy())
            plant.check(desired[k + 1], float(trajectory.time[k + 1]), limit_position,
                        limit_angle)
        else:
            out["thruster_commands"].append(thrusters.commands(tau[:6]) if commands is None
                                            else np.asarray(commands))
            out["tau_applied"].append(np.zeros(12))
    result = {name: np.array(values) for name, values in out.items() if name != "status"}
    result["status"] = out["status"]
    result["q_u_desired"], result["time"] = desired, trajectory.time
    return result


def assert_same_run(result, reference) -> None:
    for name in SERIES:
        np.testing.assert_array_equal(getattr(result, name), reference[name], err_msg=name)
    scale = max(1.0, float(np.abs(reference["u"]).max()))
    np.testing.assert_allclose(result.unmet, reference["unmet"], rtol=0, atol=1e-13 * scale)
    counts = dict.fromkeys((s.value for s in Status), 0)
    for status in reference["status"]:
        counts[status.value] += 1
    assert result.status_counts == counts


FAULTS = {
    "plain": {},
    "told thruster fault": {"plant.fault.enabled": True, "plant.fault.actuator": "T3",
                            "plant.fault.time_s": 0.7},
    "untold thruster fault": {"plant.fault.enabled": True, "plant.fault.actuator": "T2",
                              "plant.fault.time_s": 0.7, "plant.fault.controller_told": False},
    "stuck joint": {"plant.fault.enabled": True, "plant.fault.actuator": "W2",
                    "plant.fault.time_s": 0.7, "plant.fault.mode": "stuck",
                    "plant.fault.stuck_value": 0.3},
    "rate limits": {"control.rate_limit.enabled": True},
    "no feed-forward, buoyancy": {"control.valve_friction_feedforward": False,
                                  "thrusters.buoyancy_offset": 20.0},
}


@pytest.mark.parametrize("case", list(FAULTS))
@pytest.mark.parametrize("name", ["qp", "fixed"])
def test_compiled_loop_is_the_python_loop_bit_for_bit(name, case):
    overrides = QUICK["overrides"] | FAULTS[case]
    result = simulate(name, duration=QUICK["duration"], turn_deg=QUICK["turn_deg"],
                      overrides=overrides, seed=2)
    reference = reference_run(name, duration=QUICK["duration"], turn_deg=QUICK["turn_deg"],
                              overrides=overrides, seed=2)
    assert_same_run(result, reference)


def test_compiled_loop_with_a_searching_allocator():
    result = simulate("taguchi", **QUICK)
    reference = reference_run("taguchi", **QUICK)
    assert_same_run(result, reference)
    assert result.weights is not None and np.isfinite(result.weights).all()


class _CommandingQP(Allocator):
    """qp whose result carries thruster commands (the least-norm ones, as a list) and,
    with ``dtype``, a tau of another dtype: what an allocator's own types look like."""

    name = "commanding-qp"
    tags = AllocatorTags(exact=True)

    def __init__(self, commands_size: int = 8, dtype=None) -> None:
        self._qp = make_allocator("qp")
        self._thrusters = models.ThrusterModel(models.load_params())
        self._size = commands_size
        self._dtype = dtype

    def _solve(self, problem, warm_start):
        return self._qp._solve(problem, warm_start)

    def allocate(self, problem, warm_start=None):
        allocation = self._qp.allocate(problem, warm_start)
        commands = self._thrusters.commands(allocation.tau[:6]).tolist()
        allocation.info["commands"] = (commands * 2)[:self._size]
        if self._dtype is not None:
            object.__setattr__(allocation, "tau", allocation.tau.astype(self._dtype))
        return allocation

    reallocate = allocate


def test_allocator_commands_and_dtypes_go_through_as_before():
    for allocator in (_CommandingQP(), _CommandingQP(dtype=np.float32)):
        result = simulate(allocator, **QUICK)
        reference = reference_run(allocator, **QUICK)
        assert_same_run(result, reference)


def test_bad_commands_raise_the_plants_error():
    with pytest.raises(ValueError, match=r"commands shape \(8,\), got \(12,\) and \(7,\)"):
        simulate(_CommandingQP(commands_size=7), **QUICK)


def test_cholesky_fallback_in_the_loop(monkeypatch):
    # M_u made indefinite before the step at k = 300: the plant's step solves in general.
    def spoil(k, plant_data):
        if k == 300:
            plant_data[kernels.D_M:kernels.D_M + 16] = np.diag([-1.0, 2.0, 3.0, 4.0]).ravel()

    compiled = kernels.loop_step
    calls = []

    def loop_step(constants, d, state, dc, work, record, *rest):
        spoil(int(work[kernels.W_STEP]), d)
        code = compiled(constants, d, state, dc, work, record, *rest)
        calls.append(code)
        return code

    monkeypatch.setattr(kernels, "loop_step", loop_step)
    result = simulate("qp", **QUICK)
    monkeypatch.undo()
    assert kernels.LOOP_SOLVE_FALLBACK in calls
    reference = reference_run("qp", **QUICK, before_step=spoil)
    assert_same_run(result, reference)


def _error(call) -> tuple[type, str]:
    with pytest.raises(ValueError) as caught:
        call()
    return type(caught.value), str(caught.value)


@pytest.mark.parametrize("overrides", [
    {"control.kp": [1e7] * 4},                       # the divergence test refuses it
    {"simulation.diverged_position": 1e9, "simulation.diverged_angle_deg": 1e9,
     "control.kp": [1e7] * 4},                       # the kinematics refuse it
])
def test_diverging_runs_raise_what_the_python_loop_raised(overrides):
    overrides = QUICK["overrides"] | overrides
    arguments = {"duration": QUICK["duration"], "turn_deg": QUICK["turn_deg"],
                 "overrides": overrides}
    got = _error(lambda: simulate("fixed", **arguments))
    assert got == _error(lambda: reference_run("fixed", **arguments))
    assert got[0] is DivergenceError


@pytest.mark.parametrize("code", [kernels.LOOP_PLANT_REFUSED, kernels.LOOP_DEMAND_REFUSED])
def test_a_step_finished_in_python_continues_the_same_run(monkeypatch, code):
    # The codes after which Python finishes the step (its methods raise the errors): on a
    # step the kernel did finish, the Python path recomputes the same next demand.
    compiled = kernels.loop_step

    def loop_step(*arguments):
        step = int(arguments[4][kernels.W_STEP])
        result = compiled(*arguments)
        return code if result == 0.0 and step in (0, 17, 500) else result

    monkeypatch.setattr(kernels, "loop_step", loop_step)
    result = simulate("qp", **QUICK)
    monkeypatch.undo()
    assert_same_run(result, reference_run("qp", **QUICK))
