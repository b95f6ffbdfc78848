"""The tilting-thruster model: wrench map, inverse, limits, CasADi actuator model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from allocation import AllocationProblem, available_allocators, make_allocator
from allocation.actuators import ActuatorModel
from models import (
    ThrusterActuatorModel,
    ThrusterModel,
    UvmsModel,
    allocation_bounds,
    constraint_jacobians,
    load_params,
)

THRUSTERS = ThrusterModel()


def _wrench_by_vectors(commands):
    """Reference: sum of r_i x F_i with explicit 3-D vectors."""
    force, moment = np.zeros(3), np.zeros(3)
    for i, beta in enumerate(THRUSTERS.arm_angles):
        r = THRUSTERS.radius * np.array([math.cos(beta), math.sin(beta), 0.0])
        t = np.array([-math.sin(beta), math.cos(beta), 0.0])
        f, alpha = commands[i], commands[4 + i]
        F = f * (math.cos(alpha) * t + math.sin(alpha) * np.array([0.0, 0.0, 1.0]))
        force += F
        moment += np.cross(r, F)
    return np.concatenate([force, moment])


def test_box_of_the_x_configuration_is_the_papers():
    lower, upper = THRUSTERS.wrench_box()
    assert upper[0] == pytest.approx(145.6, abs=0.1)
    assert upper[1] == pytest.approx(145.6, abs=0.1)
    np.testing.assert_allclose(lower, -upper)


def test_wrench_matches_vector_cross_products():
    rng = np.random.default_rng(0)
    for _ in range(10):
        commands = np.concatenate([rng.uniform(-50, 50, 4), rng.uniform(-1.5, 1.5, 4)])
        np.testing.assert_allclose(THRUSTERS.wrench(commands), _wrench_by_vectors(commands),
                                   atol=1e-12)


def test_inverse_is_least_norm_and_exact():
    rng = np.random.default_rng(1)
    for _ in range(10):
        wrench = rng.normal(scale=[20, 20, 10, 2, 2, 3])
        commands = THRUSTERS.commands(wrench)
        np.testing.assert_allclose(THRUSTERS.wrench(commands), wrench, atol=1e-10)
        assert np.all(np.abs(commands[4:]) <= math.pi / 2 + 1e-12)
        # Least norm of the (h, v) components: no other solution has smaller sum f^2.
        B = np.zeros((6, 8))
        B[[0, 1, 5], :4] = THRUSTERS.horizontal
        B[[2, 3, 4], 4:] = THRUSTERS.vertical
        hv = np.linalg.lstsq(B, wrench, rcond=None)[0]
        assert np.sum(commands[:4] ** 2) == pytest.approx(np.sum(hv**2), rel=1e-10)


def test_planar_wrench_needs_no_tilt():
    commands = THRUSTERS.commands(np.array([10.0, -5.0, 0.0, 0.0, 0.0, 1.0]))
    np.testing.assert_allclose(commands[4:], 0.0, atol=1e-15)


def test_buoyancy_offset_needs_vertical_thrust():
    heavy = ThrusterModel(load_params(overrides={"thrusters.buoyancy_offset": 20.0}))
    commands = heavy.commands(np.zeros(6))
    vertical = commands[:4] * np.sin(commands[4:])
    assert vertical.sum() == pytest.approx(20.0)
    np.testing.assert_allclose(heavy.wrench(commands), 0.0, atol=1e-12)


def test_scalar_plant_path_matches_numpy_and_applies_limits():
    wrench = [30.0, -20.0, 5.0, 0.5, -0.3, 2.0]
    previous = THRUSTERS.commands(np.zeros(6)).tolist()
    commanded, held, produced = THRUSTERS.realize(wrench, None, previous, 10.0, (1.0,) * 4)
    np.testing.assert_allclose(commanded, THRUSTERS.commands(np.array(wrench)), atol=1e-12)
    np.testing.assert_allclose(produced, wrench, atol=1e-10)
    # Saturation, tilt rate and gain error.
    big = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    commands = [80.0, -80.0, 10.0, 0.0, 1.0, -1.0, 0.0, 0.0]
    _, held, produced = THRUSTERS.realize(big, commands, [0.0] * 8, 0.01, (1.1, 1.0, 1.0, 1.0))
    assert held[0] == THRUSTERS.max_thrust and held[1] == -THRUSTERS.max_thrust
    step = THRUSTERS.max_tilt_rate * 0.01
    assert held[4] == pytest.approx(step) and held[5] == pytest.approx(-step)
    expected = THRUSTERS.wrench(np.array([51.5 * 1.1, -51.5, 10.0, 0.0, step, -step, 0, 0]))
    np.testing.assert_allclose(produced, expected, atol=1e-12)


def test_actuator_model_implements_the_protocol_and_matches_numpy():
    import casadi as ca

    model = ThrusterActuatorModel()
    assert isinstance(model, ActuatorModel)
    assert model.indices == (0, 1, 2, 3, 4, 5)
    v, v0, dt = ca.SX.sym("v", 8), ca.SX.sym("v0", 8), ca.SX.sym("dt")
    effort = ca.Function("effort", [v], [model.effort(v)])
    commands = np.array([10.0, -20.0, 5.0, 3.0, 0.2, -0.1, 0.0, 0.4])
    np.testing.assert_allclose(np.array(effort(commands)).ravel(), THRUSTERS.wrench(commands),
                               atol=1e-12)
    g, lower, upper = model.constraints(v, v0, dt)
    rate = ca.Function("rate", [v, v0, dt], [g])
    np.testing.assert_allclose(np.array(rate(commands, np.zeros(8), 0.5)).ravel(),
                               commands[4:] / 0.5)
    np.testing.assert_allclose(upper, THRUSTERS.max_tilt_rate)
    np.testing.assert_allclose(lower, -THRUSTERS.max_tilt_rate)
    np.testing.assert_allclose(model.command_upper[:4], 51.5)


@pytest.mark.skipif("nlp:ipopt" not in available_allocators(), reason="IPOPT not available")
def test_nlp_allocates_joints_and_thruster_commands_in_one_problem():
    uvms = UvmsModel.from_params()
    Gamma, _ = constraint_jacobians(uvms, np.array([0.0, -0.05, 0.1, math.radians(90)]))
    lower, upper = allocation_bounds(uvms)
    problem = AllocationProblem(Gamma.T, [8.0, -5.0, 1.0, 0.8], [0.0] * 6 + [1.0] * 6,
                                lower, upper)
    nlp = make_allocator("nlp:ipopt", actuator_model=ThrusterActuatorModel(), dt=0.001)
    result = nlp.allocate(problem)
    assert result.success
    commands = np.asarray(result.info["commands"])
    np.testing.assert_allclose(THRUSTERS.wrench(commands), result.tau[:6], atol=1e-6)
    assert result.residual < 1e-6
    # Independent check: the exact QP over the outer box has no larger joint cost, and
    # at this small demand the thruster set does not bind, so the two agree.
    qp = make_allocator("qp").allocate(problem)
    assert qp.objective <= result.objective + 1e-8
    assert result.objective == pytest.approx(qp.objective, rel=1e-5, abs=1e-9)
