"""Closed-chain kinematics, constraint Jacobians and reduced dynamics of the UVMS model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models import (
    SingularityError,
    UvmsModel,
    WorkspaceError,
    closure_residual,
    compute_kinematics,
    configuration,
    constraint_jacobians,
    desired_trajectory,
    load_params,
    reduced_dynamics,
)

MODEL = UvmsModel.from_params()
RNG = np.random.default_rng(1234)
# Configurations around the valve turn: small vehicle offsets, valve 45..135 deg.
SAMPLES = [np.array([RNG.uniform(-0.03, 0.03), RNG.uniform(-0.05, 0.0), RNG.uniform(-0.1, 0.3),
                     math.radians(RNG.uniform(45.0, 135.0))]) for _ in range(8)]


def _fk_reference(model: UvmsModel, q_all: np.ndarray) -> list[tuple[float, float, float]]:
    """Independent forward kinematics: world tool poses by chained homogeneous transforms."""
    def transform(angle, x, y):
        c, s = math.cos(angle), math.sin(angle)
        return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])

    poses = []
    vehicle = transform(q_all[2], q_all[0], q_all[1])
    for arm in range(2):
        frame = vehicle @ transform(0.0, *model.base[arm])
        angles = q_all[3 + 3 * arm:6 + 3 * arm]
        for angle, length in zip(angles, model.link_lengths[arm], strict=True):
            frame = frame @ transform(angle, 0.0, 0.0) @ transform(0.0, length, 0.0)
        poses.append((frame[0, 2], frame[1, 2], math.atan2(frame[1, 0], frame[0, 0])))
    return poses


@pytest.mark.parametrize("q_u", SAMPLES)
def test_inverse_kinematics_closes_both_chains(q_u):
    q_all = configuration(MODEL, q_u)
    working, clamping = MODEL.tool_targets(q_u[3])
    for pose, target in zip(_fk_reference(MODEL, q_all), (working, clamping), strict=True):
        assert pose[0] == pytest.approx(target[0], abs=1e-12)
        assert pose[1] == pytest.approx(target[1], abs=1e-12)
        assert math.remainder(pose[2] - target[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert closure_residual(MODEL, q_all) < 1e-12


@pytest.mark.parametrize("q_u", SAMPLES)
def test_elbow_signs_follow_the_parameter_file(q_u):
    q_all = configuration(MODEL, q_u)
    assert math.copysign(1.0, math.sin(q_all[4])) == MODEL.elbow[0] == 1.0
    assert math.copysign(1.0, math.sin(q_all[7])) == MODEL.elbow[1] == -1.0


@pytest.mark.parametrize("q_u", SAMPLES)
def test_jacobians_match_finite_differences(q_u):
    Gamma, Lambda = constraint_jacobians(MODEL, q_u)
    h = 1e-6
    numeric = np.empty((10, 4))
    for j in range(4):
        step = np.zeros(4)
        step[j] = h
        ahead, behind = configuration(MODEL, q_u + step), configuration(MODEL, q_u - step)
        numeric[:, j] = (ahead - behind) / (2 * h)
    np.testing.assert_allclose(Lambda, numeric, atol=1e-7)
    # The joint rows of Gamma are the joint rows of Lambda: dq_joint / dq_u.
    np.testing.assert_allclose(Gamma[6:12], numeric[3:9], atol=1e-7)
    # Vehicle rows: body-frame surge/sway (R^T of x, y), yaw; zero rows for z, roll, pitch.
    c, s = math.cos(q_u[2]), math.sin(q_u[2])
    np.testing.assert_allclose(Gamma[0:2, 0:2], [[c, s], [-s, c]], atol=1e-15)
    np.testing.assert_allclose(Gamma[5], [0, 0, 1, 0], atol=1e-15)
    np.testing.assert_array_equal(Gamma[2:5], 0.0)
    np.testing.assert_array_equal(Gamma[0:2, 2:], 0.0)


def test_vehicle_rows_are_unit_rows_at_zero_heading():
    Gamma, _ = constraint_jacobians(MODEL, np.array([0.0, 0.0, 0.0, math.radians(80)]))
    np.testing.assert_allclose(Gamma[[0, 1, 5]], np.eye(4)[:3], atol=1e-15)


def test_gamma_transpose_maps_virtual_work():
    # Power balance: tau_r . (Gamma q_u') equals (Gamma^T tau_r) . q_u' for any tau_r; the
    # joint part checked against joint speeds from differencing configurations in time.
    q_u = SAMPLES[0]
    qd_u = np.array([0.01, -0.02, 0.03, 0.06])
    Gamma, _ = constraint_jacobians(MODEL, q_u)
    h = 1e-6
    joint_speed = (configuration(MODEL, q_u + h * qd_u)[3:9]
                   - configuration(MODEL, q_u - h * qd_u)[3:9]) / (2 * h)
    tau = np.random.default_rng(5).normal(size=12)
    c, s = math.cos(q_u[2]), math.sin(q_u[2])
    body = np.array([c * qd_u[0] + s * qd_u[1], -s * qd_u[0] + c * qd_u[1]])
    power = tau[0:2] @ body + tau[5] * qd_u[2] + tau[6:12] @ joint_speed
    assert (Gamma.T @ tau) @ qd_u == pytest.approx(power, rel=1e-7)


def test_closure_holds_when_integrating_lambda_along_the_desired_path():
    # q_all from integrating Lambda q_u' must stay on the IK solution: the constraint
    # Jacobian is consistent with the closure constraints along the trajectory.
    trajectory = desired_trajectory(MODEL, 26.0, 0.01)
    data = MODEL.create_data()
    q_all = configuration(MODEL, trajectory.q[0])
    worst = 0.0
    for k in range(trajectory.time.size - 1):
        # Midpoint rule on the recorded desired path.
        q_mid = 0.5 * (trajectory.q[k] + trajectory.q[k + 1])
        compute_kinematics(MODEL, data, q_mid)
        q_all = q_all + data.Lambda @ (trajectory.q[k + 1] - trajectory.q[k])
        worst = max(worst, closure_residual(MODEL, q_all))
    assert worst < 1e-5
    np.testing.assert_allclose(q_all, configuration(MODEL, trajectory.q[-1]), atol=1e-5)


def _mass_reference(model: UvmsModel, q_u: np.ndarray) -> np.ndarray:
    """M_u from finite differences of every body's world pose (independent of K)."""
    p = model.params
    mass = np.array(p["links.mass"]) + np.array(p["links.added_mass"])

    def bodies(q):
        q_all = configuration(model, q)
        x, y, psi = q_all[:3]
        poses = []
        for arm in range(2):
            c, s = math.cos(psi), math.sin(psi)
            bx, by = model.base[arm]
            ox, oy = x + c * bx - s * by, y + s * bx + c * by
            angle = psi
            for k in range(3):
                angle += q_all[3 + 3 * arm + k]
                length = model.link_lengths[arm][k]
                com = model.com_distance[arm][k]
                poses.append((ox + com * math.cos(angle), oy + com * math.sin(angle), angle))
                ox, oy = ox + length * math.cos(angle), oy + length * math.sin(angle)
        return np.array(poses)

    h = 1e-6
    J = np.stack([(bodies(q_u + h * e) - bodies(q_u - h * e)) / (2 * h) for e in np.eye(4)],
                 axis=-1)  # (6 links, 3, 4)
    M = np.zeros((4, 4))
    for index in range(6):
        k = index % 3
        length = model.link_lengths[index // 3][k]
        inertia = mass[k] * length**2 / 12.0
        M += mass[k] * J[index, :2].T @ J[index, :2] + inertia * np.outer(J[index, 2], J[index, 2])
    c, s = math.cos(q_u[2]), math.sin(q_u[2])
    R = np.array([[c, -s], [s, c]])
    surge_sway = p["vehicle.mass"] + np.array(p["vehicle.added_mass"])
    M[:2, :2] += R @ np.diag(surge_sway) @ R.T
    M[2, 2] += p["vehicle.inertia_z"] + p["vehicle.added_inertia_z"]
    M[3, 3] += p["valve.inertia"] + p["valve.added_inertia"]
    return M


@pytest.mark.parametrize("q_u", SAMPLES[:4])
def test_reduced_mass_matches_finite_difference_energy(q_u):
    M_u, _ = reduced_dynamics(MODEL, q_u)
    np.testing.assert_allclose(M_u, _mass_reference(MODEL, q_u), rtol=1e-6, atol=1e-8)


def test_reduced_mass_symmetric_positive_definite_along_the_trajectory():
    trajectory = desired_trajectory(MODEL, 26.0, 0.05)
    smallest = np.inf
    for q in trajectory.q:
        M_u, D_u = reduced_dynamics(MODEL, q)
        np.testing.assert_allclose(M_u, M_u.T, atol=1e-12)
        np.testing.assert_allclose(D_u, D_u.T, atol=1e-12)
        eigenvalues = np.linalg.eigvalsh(M_u)
        smallest = min(smallest, eigenvalues.min())
        assert np.linalg.eigvalsh(D_u).min() > 0.0  # linear drag on every coordinate
    # The smallest eigenvalue is the valve's reduced inertia: small but clearly positive.
    assert smallest > MODEL.params["valve.inertia"]


def test_target_outside_workspace_names_arm_configuration_and_time():
    far = np.array([-1.0, 0.0, 0.0, math.radians(45)])
    message = r"working arm.*outside the workspace at t = 1\.2500 s"
    with pytest.raises(WorkspaceError, match=message):
        compute_kinematics(MODEL, MODEL.create_data(), far, time=1.25)
    assert issubclass(WorkspaceError, ValueError)


def test_singular_arm_is_refused():
    # Put the working wrist at full reach: q2 = 0 exactly, a singular 3R arm.
    l1, l2, l3 = MODEL.link_lengths[0]
    qV = math.radians(90)
    target = MODEL.tool_targets(qV)[0]
    wrist = np.array(target[:2]) - l3 * np.array([math.cos(target[2]), math.sin(target[2])])
    direction = np.array([1.0, 0.0])
    base_world = wrist - (l1 + l2) * direction
    x, y = base_world - np.array(MODEL.base[0])
    with pytest.raises(SingularityError, match=r"working arm is singular at t = 3\.0000 s"):
        compute_kinematics(MODEL, MODEL.create_data(), np.array([x, y, 0.0, qV]), time=3.0)


def test_singularity_threshold_comes_from_the_parameter_file():
    strict = UvmsModel.from_params(load_params(overrides={"geometry.singular_sin_min": 0.99}))
    with pytest.raises(SingularityError, match=r"(working|clamping) arm is singular"):
        configuration(strict, SAMPLES[0])
    configuration(MODEL, SAMPLES[0])  # the same configuration passes the default threshold


def test_nonfinite_configuration_is_refused():
    with pytest.raises(ValueError, match="non-finite"):
        configuration(MODEL, np.array([np.nan, 0.0, 0.0, 1.0]))
