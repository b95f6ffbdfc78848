"""The planar UVMS: constants (:class:`UvmsModel`) apart from per-step buffers (:class:`UvmsData`).

Coordinates (DESIGN section 4):

* ``q_u = [x, y, psi, qV]`` (4): vehicle position (world, m), heading (rad), valve angle (rad).
* ``q_all = [x, y, psi, qW1, qW2, qW3, qC1, qC2, qC3, qV]`` (10).
* Actuated efforts ``tau_r = [Fx Fy Fz Mx My Mz W1 W2 W3 C1 C2 C3]`` (12). The vehicle's
  forces and moments are in the body frame (where the thrusters act); at ``psi = 0`` the
  vehicle rows of ``Gamma`` are the unit rows for x, y, psi.

Closure: the working tool point sits on the valve handle at ``qV`` (position and angle),
the clamping tool point on the fixed pipe. Given ``q_u`` both arms follow by closed-form
3R inverse kinematics, so the constraints hold exactly by construction.

Constraint Jacobians, with the 3R Jacobian ``J`` of each arm in the body frame::

    q_all' = Lambda q_u'   (10 x 4)      tau on q_u = Gamma^T tau_r   (Gamma: 12 x 4)
    arm rows  G = J^-1 (t e4^T - A_tip T)

where ``T`` (3 x 4) maps ``q_u'`` to the body-frame vehicle twist, ``A_tip`` carries the
vehicle twist to the tool point and ``t`` is the tool target's velocity per unit ``qV'``.

Dynamics (Coriolis neglected, neutral buoyancy [paper]): every body's twist is linear in
``q_u'``, ``nu_b = K_b q_u'``, so ``M_u = sum_b K_b^T M_b K_b`` (the same as
``Lambda^T M_all Lambda``) and ``D_u = sum_b K_b^T D_b K_b`` with rigid-body plus added
mass and linear drag per body (vehicle, six links, valve).

The hot path (:func:`compute_kinematics`, :func:`compute_dynamics`) is compiled
(:mod:`models.kernels`, numba): one call each into the data's flat buffer. The same maths in
plain Python, :func:`reference_kinematics` and :func:`reference_dynamics`, is what the
kernels are tested against and what writes the error messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import kernels
from .errors import ConfigurationError, SingularityError, WorkspaceError
from .params import Params, load_params

ACTUATOR_NAMES: tuple[str, ...] = ("Fx", "Fy", "Fz", "Mx", "My", "Mz",
                                   "W1", "W2", "W3", "C1", "C2", "C3")
Q_ALL_NAMES: tuple[str, ...] = ("x", "y", "psi", "qW1", "qW2", "qW3", "qC1", "qC2", "qC3", "qV")
Q_U_NAMES: tuple[str, ...] = ("x", "y", "psi", "qV")
ARM_NAMES: tuple[str, str] = ("working", "clamping")
JOINT_SLICE = slice(6, 12)
"""Columns of the joints in ``tau_r``."""


@dataclass(frozen=True, eq=False)
class UvmsModel:
    """Constants of one UVMS (nominal, or a perturbed plant). Make with :meth:`from_params`.

    Attributes
    ----------
    params : Params
    link_lengths : tuple of two tuples of 3 floats
        Per arm (working, clamping), m.
    base : tuple of two (x, y) pairs
        Arm bases in the body frame, m.
    elbow : tuple of two floats
        Sign of ``sin q2`` per arm.
    valve_centre, grasp_radius, working_tool_offset
        The working tool target at valve angle ``qV``: position
        ``valve_centre + grasp_radius (cos qV, sin qV)`` (m), angle
        ``qV + working_tool_offset`` (rad).
    clamp_point, clamp_angle
        The clamping tool's fixed world pose (m, rad).
    singular_sin_min : float
        Smallest admissible ``|sin q2|``.
    com_distance : tuple of two tuples of 3 floats
        Distance of each link's centre of mass from its proximal joint, m.
    body_mass_sqrt, body_drag_sqrt : ndarray, shape (22,)
        Square roots of the generalized mass and drag of the 22 twist components
        (6 links x [vx, vy, omega], vehicle [u, v, r], valve), for ``K^T diag K``.
    valve_coulomb, valve_viscous, valve_stribeck : float
        Valve friction ``tau_c`` (N m), ``b_V`` (N m s/rad), ``v_s`` (rad/s).
    kernel_constants : ndarray, shape (73,), read-only
        All of the above packed for the compiled kernels (layout ``models.kernels.C_*``).
    """

    params: Params
    link_lengths: tuple[tuple[float, float, float], tuple[float, float, float]]
    base: tuple[tuple[float, float], tuple[float, float]]
    elbow: tuple[float, float]
    valve_centre: tuple[float, float]
    grasp_radius: float
    working_tool_offset: float
    clamp_point: tuple[float, float]
    clamp_angle: float
    singular_sin_min: float
    com_distance: tuple[tuple[float, float, float], tuple[float, float, float]]
    body_mass_sqrt: np.ndarray
    body_drag_sqrt: np.ndarray
    valve_coulomb: float
    valve_viscous: float
    valve_stribeck: float
    kernel_constants: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        k = np.zeros(kernels.C_SIZE)
        k[kernels.C_LENGTHS:kernels.C_LENGTHS + 6] = np.ravel(self.link_lengths)
        k[kernels.C_BASE:kernels.C_BASE + 4] = np.ravel(self.base)
        k[kernels.C_ELBOW:kernels.C_ELBOW + 2] = self.elbow
        k[kernels.C_VALVE_CENTRE:kernels.C_VALVE_CENTRE + 2] = self.valve_centre
        k[kernels.C_GRASP_RADIUS] = self.grasp_radius
        k[kernels.C_TOOL_OFFSET] = self.working_tool_offset
        k[kernels.C_CLAMP_POINT:kernels.C_CLAMP_POINT + 2] = self.clamp_point
        k[kernels.C_CLAMP_ANGLE] = self.clamp_angle
        k[kernels.C_SINGULAR] = self.singular_sin_min
        k[kernels.C_COM:kernels.C_COM + 6] = np.ravel(self.com_distance)
        k[kernels.C_MASS_SQRT:kernels.C_MASS_SQRT + 22] = self.body_mass_sqrt
        k[kernels.C_DRAG_SQRT:kernels.C_DRAG_SQRT + 22] = self.body_drag_sqrt
        k[kernels.C_VALVE_COULOMB] = self.valve_coulomb
        k[kernels.C_VALVE_VISCOUS] = self.valve_viscous
        k[kernels.C_VALVE_STRIBECK] = self.valve_stribeck
        k.setflags(write=False)
        object.__setattr__(self, "kernel_constants", k)
        # The kernels are compiled (or loaded from the disk cache) with the first model,
        # not on the first step of a run.
        kernels.load()

    @classmethod
    def from_params(cls, params: Params | None = None, *,
                    link_lengths: np.ndarray | None = None) -> UvmsModel:
        """Build the model from a parameter set.

        Parameters
        ----------
        params : Params, optional
            Default: the shipped parameters.
        link_lengths : array_like, shape (2, 3), optional
            Replace the arms' link lengths (m), e.g. a plant with link-length errors.
            Centres of mass keep their fraction of the length.
        """
        p = load_params(params)
        lengths = np.array([p["geometry.working_link_lengths"],
                            p["geometry.clamping_link_lengths"]], dtype=float)
        if link_lengths is not None:
            lengths = np.array(link_lengths, dtype=float).reshape(2, 3)
            if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
                raise ValueError(f"link_lengths must be finite and > 0, got {lengths.tolist()}")
        fraction = np.array(p["links.com_fraction"])
        mass = np.array(p["links.mass"])
        added = np.array(p["links.added_mass"])
        translational = mass + added
        drag = np.array(p["links.linear_drag"])
        body_mass = np.empty(22)
        body_drag = np.zeros(22)
        for arm in range(2):
            for k in range(3):
                row = 3 * (3 * arm + k)
                body_mass[row:row + 2] = translational[k]
                # Slender rod about its centre of mass, with the added mass moving along.
                body_mass[row + 2] = translational[k] * lengths[arm, k] ** 2 / 12.0
                body_drag[row:row + 2] = drag[k]
        body_mass[18:20] = p["vehicle.mass"] + np.array(p["vehicle.added_mass"])
        body_mass[20] = p["vehicle.inertia_z"] + p["vehicle.added_inertia_z"]
        body_mass[21] = p["valve.inertia"] + p["valve.added_inertia"]
        body_drag[18:21] = p["vehicle.linear_drag"]
        mass_sqrt, drag_sqrt = np.sqrt(body_mass), np.sqrt(body_drag)
        mass_sqrt.setflags(write=False)
        drag_sqrt.setflags(write=False)
        as_tuple = lambda a: tuple(tuple(float(v) for v in row) for row in a)  # noqa: E731
        return cls(
            params=p,
            link_lengths=as_tuple(lengths),
            base=as_tuple([p["geometry.working_base"], p["geometry.clamping_base"]]),
            elbow=(float(p["geometry.working_elbow"]), float(p["geometry.clamping_elbow"])),
            valve_centre=tuple(float(v) for v in p["geometry.valve_centre"]),
            grasp_radius=float(p["geometry.grasp_radius"]),
            working_tool_offset=math.radians(p["geometry.working_tool_offset_deg"]),
            clamp_point=tuple(float(v) for v in p["geometry.clamp_point"]),
            clamp_angle=math.radians(p["geometry.clamp_tool_angle_deg"]),
            singular_sin_min=float(p["geometry.singular_sin_min"]),
            com_distance=as_tuple(lengths * fraction),
            body_mass_sqrt=mass_sqrt,
            body_drag_sqrt=drag_sqrt,
            valve_coulomb=float(p["valve.coulomb_torque"]),
            valve_viscous=float(p["valve.viscous"]),
            valve_stribeck=float(p["valve.stribeck_velocity"]),
        )

    def create_data(self) -> UvmsData:
        """Fresh per-step buffers for this model."""
        return UvmsData()

    def tool_targets(self, qV: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """World tool targets at valve angle ``qV`` (rad).

        Returns
        -------
        working, clamping : tuple of 6 floats each
            ``(px, py, phi, dpx/dqV, dpy/dqV, dphi/dqV)``, m and rad.
        """
        cv, sv = math.cos(qV), math.sin(qV)
        r = self.grasp_radius
        working = (self.valve_centre[0] + r * cv, self.valve_centre[1] + r * sv,
                   qV + self.working_tool_offset, -r * sv, r * cv, 1.0)
        clamping = (self.clamp_point[0], self.clamp_point[1], self.clamp_angle, 0.0, 0.0, 0.0)
        return working, clamping


class UvmsData:
    """Per-step buffers (pinocchio style): filled by :func:`compute_kinematics` and
    :func:`compute_dynamics`, overwritten on every call. Copy what you keep.

    Attributes
    ----------
    q_all : ndarray, shape (10,)
    Gamma : ndarray, shape (12, 4)
        ``d q_r / d q_u`` (vehicle rows in the body frame).
    Lambda : ndarray, shape (10, 4)
        ``d q_all / d q_u``.
    M_u, D_u : ndarray, shape (4, 4)
        Reduced mass (kg, kg m, kg m^2) and linear drag matrices.
    K : ndarray, shape (22, 4)
        Twist of every body component per unit ``q_u'`` (see :class:`UvmsModel`).
    closure : float
        Position residual (m) of both tools' forward kinematics against their targets at
        the solved configuration (the tool angles close exactly by construction).
    """

    def __init__(self) -> None:
        # Every buffer is a view of one flat array (layout models.kernels.D_*), so that
        # a compiled kernel fills them all from one argument.
        k = kernels
        self.buffer = np.zeros(k.D_SIZE)
        self.q_all = self.buffer[k.D_Q_ALL:k.D_Q_ALL + 10]
        self.Gamma = self.buffer[k.D_GAMMA:k.D_GAMMA + 48].reshape(12, 4)
        self.Lambda = self.buffer[k.D_LAMBDA:k.D_LAMBDA + 40].reshape(10, 4)
        self.K = self.buffer[k.D_K:k.D_K + 88].reshape(22, 4)
        self.M_u = self.buffer[k.D_M:k.D_M + 16].reshape(4, 4)
        self.D_u = self.buffer[k.D_D:k.D_D + 16].reshape(4, 4)
        self.closure = 0.0
        # Entries that do not depend on the configuration, set once (the kernels write
        # only the others).
        self.Lambda[0:3, 0:3] = np.eye(3)
        self.Lambda[9, 3] = 1.0
        self.Gamma[5, 2] = 1.0
        self.K[20, 2] = 1.0
        self.K[21, 3] = 1.0


def _arm_solution(model: UvmsModel, arm: int, x: float, y: float, c: float, s: float,
                  psi: float, target: tuple[float, ...], time: float | None) -> tuple:
    """IK, constraint-Jacobian rows and link geometry of one arm (scalar, for speed).

    Returns ``(q (3), G rows (12, row-major), link QT values (18), P values (12),
    closure residual (m))``; the residual is the forward kinematics of the solution
    against the target, nearly free here since the joint origins are needed anyway.
    """
    cos, sin, atan2 = math.cos, math.sin, math.atan2
    px, py, phi, dpx, dpy, dphi = target
    l1, l2, l3 = model.link_lengths[arm]
    bx, by = model.base[arm]
    dx, dy = px - x, py - y
    pbx, pby = c * dx + s * dy, -s * dx + c * dy  # tool target, body frame
    phr = phi - psi
    c123, s123 = cos(phr), sin(phr)
    wx, wy = pbx - bx - l3 * c123, pby - by - l3 * s123  # wrist (joint 3) from the base
    c2 = (wx * wx + wy * wy - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not -1.0 <= c2 <= 1.0:  # also catches NaN
        when = "" if time is None else f" at t = {time:.4f} s"
        raise WorkspaceError(
            f"{ARM_NAMES[arm]} arm: tool target (x={px:.4f}, y={py:.4f}, phi={phi:.4f}) is outside "
            f"the workspace{when} (vehicle x={x:.4f}, y={y:.4f}, psi={psi:.4f}; wrist distance "
            f"{math.hypot(wx, wy):.4f} m, reach {l1 + l2:.4f} m)")
    s2 = model.elbow[arm] * math.sqrt(1.0 - c2 * c2)
    if abs(s2) < model.singular_sin_min:
        when = "" if time is None else f" at t = {time:.4f} s"
        raise SingularityError(
            f"{ARM_NAMES[arm]} arm is singular{when}: |sin q2| = {abs(s2):.4g} < "
            f"{model.singular_sin_min} (vehicle x={x:.4f}, y={y:.4f}, psi={psi:.4f}, "
            f"tool target x={px:.4f}, y={py:.4f})")
    q2 = atan2(s2, c2)
    q1 = atan2(wy, wx) - atan2(l2 * s2, l1 + l2 * c2)
    c1, s1 = cos(q1), sin(q1)
    c12, s12 = cos(q1 + q2), sin(q1 + q2)
    inv_det = 1.0 / (l1 * l2 * s2)
    a11, a12 = l2 * c12 * inv_det, l2 * s12 * inv_det
    a21, a22 = -(l1 * c1 + l2 * c12) * inv_det, -(l1 * s1 + l2 * s12) * inv_det
    e3x, e3y = l3 * s123, -l3 * c123
    # J^-1 by the wrist decomposition applied to the tool twists (body frame) of unit
    # x', y', psi', qV' (the columns of t e4^T - A_tip T): wrist velocity, then 2R.
    tvx, tvy = c * dpx + s * dpy, -s * dpx + c * dpy
    wx0, wy0 = -c, s
    wx1, wy1 = -s, -c
    wx2, wy2 = pby - e3x, -pbx - e3y
    wx3, wy3 = tvx + e3x * dphi, tvy + e3y * dphi
    r10, r11 = a11 * wx0 + a12 * wy0, a11 * wx1 + a12 * wy1
    r12, r13 = a11 * wx2 + a12 * wy2, a11 * wx3 + a12 * wy3
    r20, r21 = a21 * wx0 + a22 * wy0, a21 * wx1 + a22 * wy1
    r22, r23 = a21 * wx2 + a22 * wy2, a21 * wx3 + a22 * wy3
    g = (r10, r11, r12, r13, r20, r21, r22, r23,
         -r10 - r20, -r11 - r21, -1.0 - r12 - r22, dphi - r13 - r23)
    # Link centres of mass and joint origins (body frame, from the vehicle origin).
    a1, a2, a3 = model.com_distance[arm]
    o1x, o1y = bx + l1 * c1, by + l1 * s1
    o2x, o2y = o1x + l2 * c12, o1y + l2 * s12
    k1x, k1y = bx + a1 * c1, by + a1 * s1
    k2x, k2y = o1x + a2 * c12, o1y + a2 * s12
    k3x, k3y = o2x + a3 * c123, o2y + a3 * s123
    links = (c, s, -k1y, -s, c, k1x, c, s, -k2y, -s, c, k2x, c, s, -k3y, -s, c, k3x)
    lever = (by - k1y, k1x - bx,
             by - k2y, k2x - bx, o1y - k2y, k2x - o1x,
             by - k3y, k3x - bx, o1y - k3y, k3x - o1x, o2y - k3y, k3x - o2x)
    residual = max(abs(o2x + l3 * c123 - pbx), abs(o2y + l3 * s123 - pby))
    return (q1, q2, phr - q1 - q2), g, links, lever, residual


def compute_kinematics(model: UvmsModel, data: UvmsData, q_u, time: float | None = None) -> None:
    """Full configuration and constraint Jacobians at ``q_u``, into ``data``.

    Parameters
    ----------
    model : UvmsModel
    data : UvmsData
        Receives ``q_all``, ``Gamma``, ``Lambda``, ``K`` and ``closure``.
    q_u : sequence of 4 floats
        ``[x (m), y (m), psi (rad), qV (rad)]``.
    time : float, optional
        Simulation time (s), named in error messages.

    Raises
    ------
    WorkspaceError, SingularityError
        (``ValueError`` subclasses) naming the arm, the configuration and the time.
    """
    x, y, psi, qV = q_u.tolist() if isinstance(q_u, np.ndarray) else (float(v) for v in q_u)
    closure = kernels.kinematics(model.kernel_constants, data.buffer, x, y, psi, qV)
    if closure < 0.0:
        raise_configuration_error(model, (x, y, psi, qV), time)
    data.closure = closure


def compute_dynamics(model: UvmsModel, data: UvmsData) -> None:
    """Reduced mass and drag matrices ``M_u``, ``D_u`` (4 x 4) at the configuration of the
    last :func:`compute_kinematics` call, into ``data``."""
    kernels.dynamics(model.kernel_constants, data.buffer)


def raise_configuration_error(model: UvmsModel, q_u, time: float | None) -> None:
    """Raise the error the reference kinematics raises at ``q_u`` (a compiled kernel
    refused it): the message names the arm, the configuration and the time.

    Raises
    ------
    WorkspaceError, SingularityError
        Always (``ConfigurationError`` if the reference, against expectation, accepts it).
    """
    reference_kinematics(model, q_u, time)
    raise ConfigurationError(f"kinematics refused q_u = {list(q_u)} (compiled kernel) but "
                             "the reference accepted it")


def reference_kinematics(model: UvmsModel, q_u, time: float | None = None) -> dict[str, Any]:
    """:func:`compute_kinematics` in plain Python and numpy (the reference of the kernel).

    Returns
    -------
    dict
        ``q_all`` (10,), ``Gamma`` (12, 4), ``Lambda`` (10, 4), ``K`` (22, 4) and
        ``closure`` (m), fresh arrays.

    Raises
    ------
    WorkspaceError, SingularityError
        As :func:`compute_kinematics`.
    """
    x, y, psi, qV = (float(v) for v in q_u)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(psi) and math.isfinite(qV)):
        when = "" if time is None else f" at t = {time:.4f} s"
        raise WorkspaceError(f"non-finite configuration q_u = {[x, y, psi, qV]}{when}")
    c, s = math.cos(psi), math.sin(psi)
    q_all = np.zeros(10)
    Gamma, Lambda, K = np.zeros((12, 4)), np.zeros((10, 4)), np.zeros((22, 4))
    q_all[[0, 1, 2, 9]] = x, y, psi, qV
    Lambda[0:3, 0:3] = np.eye(3)
    Lambda[9, 3] = 1.0
    Gamma[0:2, 0:2] = [[c, s], [-s, c]]
    Gamma[5, 2] = 1.0
    K[18:20, 0:2] = [[c, s], [-s, c]]
    K[20, 2] = K[21, 3] = 1.0
    closure = 0.0
    for arm, target in enumerate(model.tool_targets(qV)):
        q, g, links, lever, residual = _arm_solution(model, arm, x, y, c, s, psi, target, time)
        closure = max(closure, residual)
        q_all[3 + 3 * arm:6 + 3 * arm] = q
        G = np.array(g).reshape(3, 4)
        Gamma[6 + 3 * arm:9 + 3 * arm] = Lambda[3 + 3 * arm:6 + 3 * arm] = G
        for k in range(3):
            row = 3 * (3 * arm + k)
            QT = np.zeros((3, 4))
            QT[0:2, 0:3] = np.reshape(links[6 * k:6 * k + 6], (2, 3))
            QT[2, 2] = 1.0
            P = np.zeros((3, 3))
            start = k * (k + 1)  # lever pairs of the links before this one
            for j in range(k + 1):
                P[0:2, j] = lever[start + 2 * j:start + 2 * j + 2]
                P[2, j] = 1.0
            K[row:row + 3] = QT + P @ G
    return {"q_all": q_all, "Gamma": Gamma, "Lambda": Lambda, "K": K, "closure": closure}


def reference_dynamics(model: UvmsModel, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(M_u, D_u)`` from the twist map ``K`` (22, 4) in numpy (the kernel's reference):
    ``K^T diag(m) K`` and ``K^T diag(b) K``."""
    weighted_mass = K * model.body_mass_sqrt[:, None]
    weighted_drag = K * model.body_drag_sqrt[:, None]
    return weighted_mass.T @ weighted_mass, weighted_drag.T @ weighted_drag


def tool_pose(model: UvmsModel, arm: int, x: float, y: float, psi: float,
              q1: float, q2: float, q3: float) -> tuple[float, float, float]:
    """Forward kinematics: world pose ``(px, py, phi)`` (m, rad) of an arm's tool point."""
    l1, l2, l3 = model.link_lengths[arm]
    bx, by = model.base[arm]
    t1, t12, t123 = q1, q1 + q2, q1 + q2 + q3
    bodyx = bx + l1 * math.cos(t1) + l2 * math.cos(t12) + l3 * math.cos(t123)
    bodyy = by + l1 * math.sin(t1) + l2 * math.sin(t12) + l3 * math.sin(t123)
    c, s = math.cos(psi), math.sin(psi)
    return x + c * bodyx - s * bodyy, y + s * bodyx + c * bodyy, psi + t123


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def closure_residual(model: UvmsModel, q_all) -> float:
    """Largest violation of the six closure constraints at ``q_all`` (10,).

    Forward kinematics of both tools against their targets: position error (m) and
    wrapped angle error (rad), maximum over both arms.
    """
    q = q_all.tolist() if isinstance(q_all, np.ndarray) else [float(v) for v in q_all]
    x, y, psi = q[0], q[1], q[2]
    targets = model.tool_targets(q[9])
    worst = 0.0
    for arm in range(2):
        px, py, phi = tool_pose(model, arm, x, y, psi, *q[3 + 3 * arm:6 + 3 * arm])
        tx, ty, tphi = targets[arm][:3]
        worst = max(worst, abs(px - tx), abs(py - ty), abs(_wrap(phi - tphi)))
    return worst


def configuration(model: UvmsModel, q_u, time: float | None = None) -> np.ndarray:
    """``q_all`` (10,) at ``q_u`` (a copy); raises like :func:`compute_kinematics`."""
    data = model.create_data()
    compute_kinematics(model, data, q_u, time)
    return data.q_all.copy()


def constraint_jacobians(model: UvmsModel, q_u) -> tuple[np.ndarray, np.ndarray]:
    """``(Gamma, Lambda)`` at ``q_u``, shapes (12, 4) and (10, 4) (copies)."""
    data = model.create_data()
    compute_kinematics(model, data, q_u)
    return data.Gamma.copy(), data.Lambda.copy()


def reduced_dynamics(model: UvmsModel, q_u) -> tuple[np.ndarray, np.ndarray]:
    """``(M_u, D_u)`` at ``q_u``, each (4, 4) (copies)."""
    data = model.create_data()
    compute_kinematics(model, data, q_u)
    compute_dynamics(model, data)
    return data.M_u.copy(), data.D_u.copy()
