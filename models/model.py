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

The hot path (:func:`compute_kinematics`, :func:`compute_dynamics`) is scalar ``math`` for
the trigonometry and one scatter into preallocated buffers, then three small matmuls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import SingularityError, WorkspaceError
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

    @property
    def _body_sqrt(self) -> np.ndarray:
        cached = self.__dict__.get("_body_sqrt_cache")
        if cached is None:
            cached = np.stack([self.body_mass_sqrt, self.body_drag_sqrt])[:, :, None]
            object.__setattr__(self, "_body_sqrt_cache", cached)
        return cached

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
        # One flat scratch array holds every buffer that the kinematics fills, so one
        # fancy-indexed assignment per step writes them all.
        sizes = {"q_all": 10, "Gamma": 48, "Lambda": 40, "QT": 72, "P": 54, "K": 88}
        offsets, total = {}, 0
        for name, size in sizes.items():
            offsets[name] = total
            total += size
        self._scratch = np.zeros(total)
        def view(name: str, shape: tuple[int, ...]) -> np.ndarray:
            start = offsets[name]
            return self._scratch[start:start + sizes[name]].reshape(shape)

        self.q_all = view("q_all", (10,))
        self.Gamma = view("Gamma", (12, 4))
        self.Lambda = view("Lambda", (10, 4))
        self._QT = view("QT", (6, 3, 4))
        self._P = view("P", (2, 9, 3))
        self.K = view("K", (22, 4))
        self._Kv = self.K[18:22]
        self._K_links = self.K[:18].reshape(2, 9, 4)
        self._QT_arms = self._QT.reshape(2, 9, 4)
        self._G = self.Gamma[6:12].reshape(2, 3, 4)
        self._PG = np.zeros((2, 9, 4))
        self._weighted = np.zeros((2, 22, 4))
        self._weighted_T = self._weighted.transpose(0, 2, 1)
        self.closure = 0.0
        # M_u and D_u are the two halves of one array so that one batched product fills both.
        self._MD = np.zeros((2, 4, 4))
        self.M_u = self._MD[0]
        self.D_u = self._MD[1]
        self.Lambda[0:3, 0:3] = np.eye(3)
        self.Lambda[9, 3] = 1.0
        self.Gamma[5, 2] = 1.0
        self._QT[:, 2, 2] = 1.0
        self._Kv[2, 2] = 1.0
        self._Kv[3, 3] = 1.0
        P = self._P.reshape(2, 3, 3, 3)  # arm, link k, twist row, joint j
        for k in range(3):
            P[:, k, 2, :k + 1] = 1.0
        self._index = self._scatter_index(offsets)

    @staticmethod
    def _scatter_index(offsets: dict[str, int]) -> np.ndarray:
        """Flat scratch positions of the values :func:`compute_kinematics` lists, in order."""
        index: list[int] = []
        index += [offsets["q_all"] + i for i in range(10)]
        g, lam = offsets["Gamma"], offsets["Lambda"]
        for arm in range(2):
            for row in range(3):
                for col in range(4):
                    index.append(g + (6 + 3 * arm + row) * 4 + col)
        for arm in range(2):
            for row in range(3):
                for col in range(4):
                    index.append(lam + (3 + 3 * arm + row) * 4 + col)
        # Vehicle rows: Gamma rows 0, 1 and the vehicle block of K: (c, s, -s, c).
        for base, stride in ((g, 4), (offsets["K"] + 18 * 4, 4)):
            index += [base + 0, base + 1, base + stride + 0, base + stride + 1]
        qt = offsets["QT"]
        for link in range(6):
            row0, row1 = qt + link * 12, qt + link * 12 + 4
            index += [row0, row0 + 1, row0 + 2, row1, row1 + 1, row1 + 2]
        p = offsets["P"]
        for arm in range(2):
            for k in range(3):
                for j in range(k + 1):
                    index.append(p + ((arm * 3 + k) * 3 + 0) * 3 + j)
                    index.append(p + ((arm * 3 + k) * 3 + 1) * 3 + j)
        return np.array(index, dtype=np.intp)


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
        Receives ``q_all``, ``Gamma``, ``Lambda`` and the twist geometry for
        :func:`compute_dynamics`.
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
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(psi) and math.isfinite(qV)):
        when = "" if time is None else f" at t = {time:.4f} s"
        raise WorkspaceError(f"non-finite configuration q_u = {[x, y, psi, qV]}{when}")
    c, s = math.cos(psi), math.sin(psi)
    working, clamping = model.tool_targets(qV)
    qw, gw, lw, pw, rw = _arm_solution(model, 0, x, y, c, s, psi, working, time)
    qc, gc, lc, pc, rc = _arm_solution(model, 1, x, y, c, s, psi, clamping, time)
    data.closure = max(rw, rc)
    data._scratch[data._index] = (x, y, psi, *qw, *qc, qV, *gw, *gc, *gw, *gc,
                                  c, s, -s, c, c, s, -s, c, *lw, *lc, *pw, *pc)


def compute_dynamics(model: UvmsModel, data: UvmsData) -> None:
    """Reduced mass and drag matrices ``M_u``, ``D_u`` (4 x 4) at the configuration of the
    last :func:`compute_kinematics` call, into ``data``."""
    # Link twists K_link = Q T + P G (G: the arm's rows of Gamma); the vehicle rows of K
    # (T) and the valve row (e4) are already in place. Then M_u and D_u in one batched
    # product of the rows scaled by sqrt(mass) and sqrt(drag). Four numpy calls.
    np.matmul(data._P, data._G, out=data._PG)
    np.add(data._QT_arms, data._PG, out=data._K_links)
    np.multiply(data.K, model._body_sqrt, out=data._weighted)
    np.matmul(data._weighted_T, data._weighted, out=data._MD)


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
