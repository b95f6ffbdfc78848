"""The desired valve turn and its minimum actuated-velocity-norm path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models import ModelError, UvmsModel, constraint_jacobians, desired_trajectory, valve_profile

MODEL = UvmsModel.from_params()
SPEED = math.pi / 48


def test_valve_profile_turns_90_degrees_at_pi_over_48_with_holds():
    time = np.linspace(0.0, 60.0, 60001)
    ramp = 0.5
    angle, velocity, acceleration = valve_profile(time, math.radians(45), math.pi / 2, SPEED,
                                                  ramp, 17.75)
    assert math.degrees(angle[0]) == pytest.approx(45.0)
    assert math.degrees(angle[-1]) == pytest.approx(135.0)
    assert velocity.max() == pytest.approx(SPEED)
    assert np.all(velocity >= 0.0)
    moving = velocity > 0
    assert time[moving][0] == pytest.approx(17.75, abs=1.5e-3)
    assert time[moving][-1] == pytest.approx(17.75 + 24.0 + ramp, abs=1.5e-3)
    # The three series are derivatives of one another (central differences).
    np.testing.assert_allclose(np.gradient(angle, time), velocity, atol=1e-6)
    np.testing.assert_allclose(np.gradient(velocity, time)[1:-1], acceleration[1:-1], atol=2e-3)


def test_desired_path_has_least_actuated_velocity_norm():
    trajectory = desired_trajectory(MODEL, 30.0, 0.01)
    for k in range(500, 2700, 300):
        q, qd = trajectory.q[k], trajectory.qd[k]
        assert qd[3] > 0
        Gamma, _ = constraint_jacobians(MODEL, q)
        # Independent: least squares over the vehicle velocities for the same valve speed.
        vehicle = -np.linalg.lstsq(Gamma[:, :3], Gamma[:, 3], rcond=None)[0] * qd[3]
        np.testing.assert_allclose(qd[:3], vehicle, rtol=1e-4, atol=1e-8)
        best = np.linalg.norm(Gamma @ qd)
        for delta in np.eye(3) * 1e-3 * qd[3]:
            worse = qd.copy()
            worse[:3] += delta
            assert np.linalg.norm(Gamma @ worse) > best


def test_desired_trajectory_is_consistent_in_time():
    trajectory = desired_trajectory(MODEL, 30.0, 0.001)
    t = trajectory.time
    np.testing.assert_allclose(np.gradient(trajectory.q, t, axis=0), trajectory.qd, atol=1e-6)
    inner = slice(1, -1)
    np.testing.assert_allclose(np.gradient(trajectory.qd, t, axis=0)[inner],
                               trajectory.qdd[inner], atol=5e-4)
    np.testing.assert_allclose(trajectory.q[0], [0.0, 0.0, 0.0, math.radians(45)])
    assert math.degrees(trajectory.q[-1, 3]) == pytest.approx(135.0)
    assert trajectory.turn_start == pytest.approx(0.5 * (30.0 - 24.5))


def test_duration_shorter_than_the_turn_is_refused():
    with pytest.raises(ModelError, match="shorter than the valve turn"):
        desired_trajectory(MODEL, 20.0, 0.001)
