"""The desired valve turn and the minimum actuated-velocity-norm path [paper, Eq. 13-17].

The valve holds at ``start``, turns ``turn`` at ``speed`` (smooth velocity ramps of
``ramp_time`` at both ends, which keep the turned angle), holds again; the turn is centred
in the run. The other independent coordinates follow the valve so that the actuated
velocities have the least norm::

    q_u'_d = H^-1 e4 / (e4^T H^-1 e4) qV'_d,    H = Gamma^T Gamma

The direction depends on the configuration only, so the path is integrated once over the
valve angle (RK4, ``path_steps`` steps), splined, and sampled in time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernels
from .errors import ConfigurationError, ModelError
from .model import UvmsData, UvmsModel, compute_kinematics


def path_direction(model: UvmsModel, data: UvmsData, q_u: np.ndarray) -> np.ndarray:
    """``dq_u/dqV = H^-1 e4 / (e4^T H^-1 e4)`` at ``q_u``, shape (4,) (last entry 1)."""
    compute_kinematics(model, data, q_u)
    H = data.Gamma.T @ data.Gamma
    column = np.linalg.solve(H, np.array([0.0, 0.0, 0.0, 1.0]))
    return column / column[3]


def minimum_norm_path(model: UvmsModel, q_start: np.ndarray, turn: float,
                      steps: int) -> tuple[np.ndarray, np.ndarray]:
    """RK4 integration of the minimum-norm path over the valve angle (compiled:
    :func:`models.kernels.minimum_norm_path`; :func:`reference_minimum_norm_path` is the
    same in numpy and raises its errors).

    Parameters
    ----------
    model : UvmsModel
    q_start : ndarray, shape (4,)
        Start configuration ``[x, y, psi, qV]``.
    turn : float
        Valve angle to turn (rad).
    steps : int

    Returns
    -------
    valve, q : ndarray, shapes (steps + 1,) and (steps + 1, 4)

    Raises
    ------
    WorkspaceError, SingularityError
        Naming the valve angle where the path leaves the workspace.
    """
    steps = int(steps)
    q_start = np.array(q_start, dtype=float).ravel()
    if steps < 1 or q_start.shape != (4,):
        raise ValueError(f"minimum_norm_path needs steps >= 1 and q_start of shape (4,), got "
                         f"{steps} and {q_start.shape}")
    path = np.empty((steps + 1, 4))
    code = kernels.minimum_norm_path(model.kernel_constants, model.create_data().buffer,
                                     q_start, float(turn), path)
    if code != 0:  # the reference raises the error with its message
        return reference_minimum_norm_path(model, q_start, turn, steps)
    return path[:, 3].copy(), path


def reference_minimum_norm_path(model: UvmsModel, q_start: np.ndarray, turn: float,
                                steps: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`minimum_norm_path` in numpy, one :func:`path_direction` per RK4 stage."""
    data = model.create_data()
    h = turn / steps
    q = np.array(q_start, dtype=float)
    points = [q.copy()]
    for _ in range(steps):
        try:
            k1 = path_direction(model, data, q)
            k2 = path_direction(model, data, q + 0.5 * h * k1)
            k3 = path_direction(model, data, q + 0.5 * h * k2)
            k4 = path_direction(model, data, q + h * k3)
        except ConfigurationError as exc:
            raise type(exc)(f"desired path at qV = {math.degrees(q[3]):.3f} deg: {exc}") from exc
        q = q + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        points.append(q.copy())
    path = np.array(points)
    return path[:, 3].copy(), path


@dataclass(frozen=True)
class DesiredTrajectory:
    """Sampled desired trajectory.

    Attributes
    ----------
    time : ndarray, shape (T,)
        s.
    q, qd, qdd : ndarray, shape (T, 4)
        ``q_u`` and its first two derivatives (m, rad; /s; /s^2).
    turn_start, turn_end : float
        When the valve starts and stops moving (s).
    """

    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    turn_start: float
    turn_end: float


def valve_profile(time: np.ndarray, start: float, turn: float, speed: float, ramp: float,
                  t0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Valve angle, speed and acceleration at ``time`` (rad, rad/s, rad/s^2).

    The speed ramps from 0 to ``speed`` over ``ramp`` seconds with the smoothstep
    ``S(s) = 3 s^2 - 2 s^3`` (area ``ramp / 2``) and back at the end, so the turn starts
    at ``t0`` and lasts ``turn / speed + ramp``; ``ramp * speed <= turn`` keeps the two
    ramps apart.
    """
    duration = turn / speed + ramp
    tau = np.clip(np.asarray(time, dtype=float) - t0, 0.0, duration)
    if ramp == 0.0:
        moving = (tau > 0.0) & (tau < duration)
        return start + speed * tau, np.where(moving, speed, 0.0), np.zeros_like(tau)
    s_up = np.clip(tau / ramp, 0.0, 1.0)
    s_down = np.clip((duration - tau) / ramp, 0.0, 1.0)

    def area(s: np.ndarray) -> np.ndarray:  # integral of S over [0, s], in units of ramp
        return s**3 - 0.5 * s**4

    # Plateau line, corrected inside each ramp by the ramp's deficit.
    angle = start + speed * (tau - 0.5 * ramp)
    angle = np.where(tau < ramp, start + speed * ramp * area(s_up), angle)
    angle = np.where(tau > duration - ramp, start + turn - speed * ramp * area(s_down), angle)
    velocity = speed * (3 * s_up**2 - 2 * s_up**3) * (3 * s_down**2 - 2 * s_down**3)
    rising = np.where(tau < ramp, 6 * s_up * (1 - s_up), 0.0)
    falling = np.where(tau > duration - ramp, 6 * s_down * (1 - s_down), 0.0)
    acceleration = speed / ramp * (rising - falling)
    return angle, velocity, acceleration


def desired_trajectory(model: UvmsModel, duration: float, dt: float) -> DesiredTrajectory:
    """The desired ``q_u`` of a run sampled at ``dt``.

    Parameters
    ----------
    model : UvmsModel
        The controller's (nominal) model.
    duration : float
        Run length (s); at least the turn's ``turn / speed + ramp_time``.
    dt : float
        Sample step (s), the control step.

    Raises
    ------
    ModelError
        If ``duration`` is too short for the turn. ``WorkspaceError`` /
        ``SingularityError`` if the path leaves an arm's workspace.
    """
    p = model.params
    start = math.radians(p["trajectory.start_deg"])
    turn = math.radians(p["trajectory.turn_deg"])
    speed = math.radians(p["trajectory.speed_deg_per_s"])
    ramp = float(p["trajectory.ramp_time"])
    motion = turn / speed + ramp
    if not (duration >= motion and math.isfinite(duration)):
        raise ModelError(f"duration {duration!r} s is shorter than the valve turn ({motion:.3f} s)")
    steps = round(duration / dt)
    time = np.arange(steps + 1) * dt
    t0 = 0.5 * (duration - motion)
    valve, path = minimum_norm_path(model, np.array([0.0, 0.0, 0.0, start]), turn,
                                    int(p["trajectory.path_steps"]))
    from scipy.interpolate import CubicSpline  # here: the CLI's error paths never need it

    spline = CubicSpline(valve, path[:, :3], axis=0)
    angle, velocity, acceleration = valve_profile(time, start, turn, speed, ramp, t0)
    angle = np.clip(angle, valve[0], valve[-1])
    shape = spline(angle)
    slope = spline(angle, 1)
    curvature = spline(angle, 2)
    q = np.column_stack([shape, angle])
    qd = np.column_stack([slope * velocity[:, None], velocity])
    qdd = np.column_stack([curvature * velocity[:, None] ** 2 + slope * acceleration[:, None],
                           acceleration])
    return DesiredTrajectory(time, q, qd, qdd, t0, t0 + motion)
