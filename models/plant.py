"""The simulated UVMS (the "real robot"), with the paper's error sources in it only.

State ``q_u``, ``q_u'``; ``q_all`` follows by inverse kinematics on the plant's own
(perturbed) geometry, so the closure constraints hold at every step. One fixed step::

    (M_u + h D_lin) dv = h (Gamma^T tau_act - D_u (q_u' - current) - f_V - tau_joint_friction)
    q_u' += dv,  q_u += h q_u'

(semi-implicit Euler: ``D_lin`` adds the slopes of the friction laws, so the stiff
``tanh`` friction of the valve and joints stays stable at millisecond steps).
``M_u``, ``D_u`` and ``Gamma`` are the plant's. The step, the kinematics and the
measurement run compiled (:mod:`models.kernels`: ``plant_update``, ``plant_advance``,
``plant_measure``); :func:`reference_step` is the same step in Python and numpy, which
the kernels are tested against.

Error sources, each with an off switch in ``[plant.*]``:

* joint friction that grows with load: ``(c + mu |tau|) tanh(q'/v_s)`` per joint;
* backlash: encoders (motor side) lead the links by ``gap/2 tanh(tau/tau_b)``; the
  controller's valve angle comes from the working arm's encoders through the nominal
  forward kinematics;
* thruster gain error: thruster ``i`` produces ``(1 + g_i)`` times its command;
* link-length error: the real arms' links are off by ``N(0, std)``;
* a steady current dragging on the vehicle;
* valve rust: the real valve's Coulomb friction is a multiple of the nominal.

All randomness comes from the ``numpy.random.Generator`` handed in (seeded by the caller),
drawn in a fixed order whatever is switched off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernels
from .controller import valve_friction
from .errors import ConfigurationError, DivergenceError
from .model import UvmsModel, raise_configuration_error, tool_pose
from .thrusters import ThrusterModel

THRUSTER_NAMES: tuple[str, ...] = ("T1", "T2", "T3", "T4")
"""The four tilting thrusters, in ``thrusters.arm_angles_deg`` order (fault names)."""
JOINT_NAMES: tuple[str, ...] = ("W1", "W2", "W3", "C1", "C2", "C3")


@dataclass(frozen=True)
class Fault:
    """One actuator failing at ``time`` (s): ``[plant.fault]`` (:meth:`from_params`).

    Attributes
    ----------
    actuator : str
        ``"T1".."T4"`` (a thruster, :data:`THRUSTER_NAMES`) or ``"W1".."C3"`` (a joint).
    time : float
        s from the start of the run.
    value : float
        What the actuator delivers from then on: 0 (dead), or the stuck joint torque (N m).
    controller_told : bool
        Whether the controller's per-step bounds change at ``time``.
    """

    actuator: str
    time: float
    value: float = 0.0
    controller_told: bool = True

    def __post_init__(self) -> None:
        if self.actuator not in THRUSTER_NAMES + JOINT_NAMES:
            raise ValueError(f"unknown actuator {self.actuator!r} in the fault; thrusters "
                             f"{list(THRUSTER_NAMES)}, joints {list(JOINT_NAMES)}")
        if isinstance(self.time, bool) or not isinstance(self.time, int | float) \
                or not math.isfinite(self.time):
            raise ValueError(f"fault time must be a number of seconds, got {self.time!r}")
        if not math.isfinite(self.value):
            raise ValueError(f"fault value must be finite, got {self.value!r}")
        if self.is_thruster and self.value != 0.0:
            raise ValueError(f"a thruster fault can only be dead (value 0), got "
                             f"{self.value!r} for {self.actuator}")

    @property
    def is_thruster(self) -> bool:
        return self.actuator in THRUSTER_NAMES

    @property
    def index(self) -> int:
        """The thruster's index (0..3), or the joint's index in ``tau_r`` (6..11)."""
        if self.is_thruster:
            return THRUSTER_NAMES.index(self.actuator)
        return 6 + JOINT_NAMES.index(self.actuator)

    def check_time(self, duration: float) -> None:
        """Raise ``ValueError`` unless the fault time lies within the run ``[0, duration]``."""
        if not 0.0 <= self.time <= duration:
            raise ValueError(f"fault time {self.time!r} s of {self.actuator} outside the run "
                             f"[0, {duration:g}] s (plant.fault.time_s)")

    @classmethod
    def from_params(cls, params) -> Fault | None:
        """The ``[plant.fault]`` section's fault, None when ``enabled`` is false.

        Raises
        ------
        ValueError
            An unknown actuator or mode, a stuck thruster, a non-finite value.
        """
        if not params["plant.fault.enabled"]:
            return None
        mode = params["plant.fault.mode"]
        if mode not in ("dead", "stuck"):
            raise ValueError(f"plant.fault.mode must be 'dead' or 'stuck', got {mode!r}")
        value = 0.0 if mode == "dead" else float(params["plant.fault.stuck_value"])
        return cls(str(params["plant.fault.actuator"]), float(params["plant.fault.time_s"]),
                   value, bool(params["plant.fault.controller_told"]))


class Plant:
    """The simulated UVMS.

    Parameters
    ----------
    nominal : UvmsModel
        The nominal model (the controller's); the plant perturbs its own copy and uses
        the nominal geometry only inside its sensor model (encoder forward kinematics).
    rng : numpy.random.Generator

    Attributes
    ----------
    q, qd : ndarray, shape (4,)
        State ``q_u`` (m, rad) and ``q_u'``; views of :attr:`state`, advanced in place.
    thruster_state : ndarray, shape (8,)
        Thruster commands held after the last step (limits, tilt rate).
    joint_torque : ndarray, shape (6,)
        Joint torques commanded at the last step (the backlash's load).
    applied : ndarray, shape (12,)
        What reached the plant at the last step: thruster wrench (body frame, with the
        gain error) and the joint torques after friction.
    state : ndarray
        One flat buffer holding all of the above for the compiled step
        (layout ``models.kernels.S_*``).
    kernel_parameters : ndarray, read-only
        The error sources, current, step and thruster constants packed for the kernels
        (layout ``models.kernels.P_*``).
    """

    def __init__(self, nominal: UvmsModel, rng: np.random.Generator) -> None:
        p = nominal.params
        length_noise = rng.normal(0.0, 1.0, size=(2, 3))
        gain_noise = rng.normal(0.0, 1.0, size=4)
        lengths = np.array(nominal.link_lengths)
        if p["plant.link_length.enabled"]:
            lengths = lengths + p["plant.link_length.std"] * length_noise
        self.model = UvmsModel.from_params(p, link_lengths=lengths)
        self.data = self.model.create_data()
        self.nominal = nominal
        self.thrusters = ThrusterModel(p)
        gain = (1.0 + p["plant.thruster_gain.std"] * gain_noise
                if p["plant.thruster_gain.enabled"] else np.ones(4))
        self.thruster_gain = tuple(float(g) for g in gain)
        on = p["plant.joint_friction.enabled"]
        self.friction_coulomb = p["plant.joint_friction.coulomb"] if on else 0.0
        self.friction_load = p["plant.joint_friction.load_coefficient"] if on else 0.0
        self.friction_stribeck = p["plant.joint_friction.stribeck_velocity"]
        on = p["plant.backlash.enabled"]
        self.backlash_half_gap = 0.5 * math.radians(p["plant.backlash.gap_deg"]) if on else 0.0
        self.backlash_scale = p["plant.backlash.load_scale"]
        self.current = (np.array(p["plant.current.velocity"], dtype=float)
                        if p["plant.current.enabled"] else np.zeros(2))
        self.vehicle_drag = np.array(p["vehicle.linear_drag"], dtype=float)
        scale = p["plant.valve_rust.coulomb_scale"] if p["plant.valve_rust.enabled"] else 1.0
        self.valve_coulomb = self.model.valve_coulomb * scale
        self.step_size = float(p["simulation.plant_step"])

        k = kernels
        params = np.zeros(k.P_SIZE)
        params[k.P_FRICTION_COULOMB] = self.friction_coulomb
        params[k.P_FRICTION_LOAD] = self.friction_load
        params[k.P_FRICTION_STRIBECK] = self.friction_stribeck
        params[k.P_BACKLASH_LEAD] = self.backlash_half_gap
        params[k.P_BACKLASH_SCALE] = self.backlash_scale
        params[k.P_CURRENT:k.P_CURRENT + 2] = self.current
        params[k.P_DRAG:k.P_DRAG + 2] = self.vehicle_drag[:2]
        params[k.P_VALVE_COULOMB] = self.valve_coulomb
        params[k.P_STEP] = self.step_size
        params[k.P_GAIN:k.P_GAIN + 4] = self.thruster_gain
        params[k.T_OFFSET:] = self.thrusters.kernel_constants
        params.setflags(write=False)
        self.kernel_parameters = params
        self.state = np.zeros(k.S_SIZE)
        self._q = self.state[k.S_Q:k.S_Q + 4]
        self._qd = self.state[k.S_QD:k.S_QD + 4]
        self.thruster_state = self.state[k.S_HELD:k.S_HELD + 8]
        self.joint_torque = self.state[k.S_JOINT:k.S_JOINT + 6]
        self.applied = self.state[k.S_APPLIED:k.S_APPLIED + 12]
        self._commands = self.state[k.S_COMMANDS:k.S_COMMANDS + 8]
        self._measured = self.state[k.S_MEASURED:k.S_MEASURED + 4]
        self._stiff = self.state[k.S_STIFF:k.S_STIFF + 16].reshape(4, 4)
        self._force = self.state[k.S_FORCE:k.S_FORCE + 4]
        self._no_commands = np.zeros(8)  # the kernel's commands argument when there are none
        self.thruster_state[:] = self.thrusters.commands(np.zeros(6))
        self._measured_fresh = False
        # After a step: its compiled call's outcome for the new state (see update), or None.
        self._prefetched: float | None = None
        # A failed joint: (index in tau, value it delivers), see fail().
        self._joint_fault: tuple[int, float] | None = None
        self.fault: Fault | None = None

    def fail(self, fault: Fault) -> None:
        """From now on the actuator of ``fault`` fails: a dead thruster produces nothing
        (its gain is zero: whatever it is commanded, its thrust is lost), a dead or stuck
        joint applies 0 or its stuck value whatever the command."""
        self.fault = fault
        if fault.is_thruster:
            params = self.kernel_parameters.copy()
            params[kernels.P_GAIN + fault.index] = 0.0
            params.setflags(write=False)
            self.kernel_parameters = params
            gain = list(self.thruster_gain)
            gain[fault.index] = 0.0
            self.thruster_gain = tuple(gain)
        else:
            self._joint_fault = (fault.index, float(fault.value))

    @property
    def q(self) -> np.ndarray:
        """``q_u`` (4,), a view of the state (assigning copies into it)."""
        return self._q

    @q.setter
    def q(self, value) -> None:
        self._q[:] = value
        self._measured_fresh = False
        self._prefetched = None

    @property
    def qd(self) -> np.ndarray:
        """``q_u'`` (4,), a view of the state (assigning copies into it)."""
        return self._qd

    @qd.setter
    def qd(self, value) -> None:
        self._qd[:] = value
        self._measured_fresh = False
        self._prefetched = None

    def reset(self, q_u: np.ndarray, qd_u: np.ndarray | None = None) -> None:
        """Start from ``q_u`` (4,) at rest (or at ``qd_u``); thrusters at their hover commands."""
        self._q[:] = np.asarray(q_u, dtype=float)
        self._qd[:] = 0.0 if qd_u is None else np.asarray(qd_u, dtype=float)
        self.thruster_state[:] = self.thrusters.commands(np.zeros(6))
        self.joint_torque[:] = 0.0
        self._measured_fresh = False
        self._prefetched = None

    def update(self, time: float) -> None:
        """Configuration, Jacobians and dynamics of the current state into ``self.data``.

        After a :meth:`step` this is already done (the step's compiled call goes on to the
        new state's kinematics, dynamics and measurement): then only its outcome is
        taken, and a configuration the kinematics refused is raised here, with ``time``.

        Raises
        ------
        DivergenceError
            If the state left the arms' workspace (or is singular, or not finite).
        """
        closure = self._prefetched
        if closure is None:
            closure = kernels.plant_update(self.model.kernel_constants,
                                           self.nominal.kernel_constants,
                                           self.kernel_parameters, self.data.buffer, self.state)
        else:
            self._prefetched = None
        # The measurement came with it; a step, a reset or a new state makes it stale.
        self._measured_fresh = closure >= 0.0
        if closure < 0.0:
            try:
                raise_configuration_error(self.model, self._q.tolist(), time)
            except ConfigurationError as exc:
                raise DivergenceError(f"run diverged at t = {time:.4f} s: {exc}") from exc
        self.data.closure = closure

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """What the controller sees: ``(q_u, q_u')``, each (4,), fresh arrays.

        Vehicle pose and all velocities are exact; the valve angle comes from the working
        arm's encoders (link angle plus backlash) through the nominal forward kinematics,
        projected on the valve. Uses ``q_all`` of the last :meth:`update` (computed
        there, with the step's kinematics, unless the state changed since).
        """
        if not self._measured_fresh:
            kernels.plant_measure(self.nominal.kernel_constants, self.kernel_parameters,
                                  self.data.buffer, self.state)
        return self._measured.copy(), self._qd.copy()

    def step(self, tau: np.ndarray, commands: np.ndarray | None = None) -> np.ndarray:
        """Advance one plant step under commanded ``tau`` (12,). Returns the thruster commands.

        Call :meth:`update` first (the step uses the current ``Gamma``, ``M_u``, ``D_u``).
        ``commands`` (8,) are the allocator's thruster commands if it has them; otherwise
        the least-norm commands of ``tau[:6]``. Limits, tilt rate and gain error follow.
        ``self.data`` then already holds the new state's kinematics (the next
        :meth:`update` takes them; modify the state through ``q``, ``qd`` or
        :meth:`reset`, which discard them).

        Returns
        -------
        ndarray, shape (8,)
            The commands before limits (a fresh array).

        Raises
        ------
        ValueError
            ``tau`` not of shape (12,) or ``commands`` not of shape (8,).
        """
        has_commands = commands is not None
        if self._joint_fault is not None:
            index, value = self._joint_fault
            tau = np.array(tau, dtype=float)
            tau[index] = value
        self._measured_fresh = False
        self._prefetched = None
        try:
            result = kernels.plant_advance(self.model.kernel_constants,
                                           self.nominal.kernel_constants, self.kernel_parameters,
                                           self.data.buffer, self.state, tau,
                                           commands if has_commands else self._no_commands,
                                           has_commands)
        except TypeError:  # not float64 arrays: convert once, the kernel checks shapes
            tau = np.asarray(tau, dtype=float).ravel()
            commands = (np.asarray(commands, dtype=float).ravel() if has_commands
                        else self._no_commands)
            result = kernels.plant_advance(self.model.kernel_constants,
                                           self.nominal.kernel_constants, self.kernel_parameters,
                                           self.data.buffer, self.state, tau, commands,
                                           has_commands)
        if result == kernels.STEP_BAD_SHAPE:
            raise ValueError(f"tau must have shape (12,) and commands shape (8,), got "
                             f"{np.shape(tau)} and {np.shape(commands)}")
        if result == kernels.STEP_SOLVE_FALLBACK:
            self._solve_fallback()
        else:
            # The new state's kinematics (or the code of their refusal) for update().
            self._prefetched = result
        return self._commands.copy()

    def _solve_fallback(self) -> None:
        """Finish a step whose ``M_u + h D_lin`` lost positive definiteness (the kernel's
        Cholesky refused it; matrix and right-hand side are in the state): a general
        solve, as the reference does; :meth:`update` then works afresh."""
        self._qd += np.linalg.solve(self._stiff, self._force)
        self._q += self.step_size * self._qd
        self._measured_fresh = False
        self._prefetched = None

    def _advanced(self, closure: float | None) -> None:
        """The state and ``self.data`` were advanced by a compiled call other than
        :meth:`step` (the closed loop's :func:`models.kernels.loop_step`): ``closure`` is
        the new state's kinematics outcome (or code), which the next :meth:`update` takes
        as it takes a step's; None when they were not computed."""
        self._measured_fresh = False
        self._prefetched = closure

    def check(self, desired: np.ndarray, time: float, limit_position: float,
              limit_angle: float) -> None:
        """Raise if the state diverged from ``desired`` (4,) after a step (compiled test,
        Python message: :func:`reference_check`).

        Parameters
        ----------
        desired : ndarray, shape (4,)
            The desired ``q_u`` at ``time``.
        time : float
            s, named in the message.
        limit_position, limit_angle : float
            Largest admissible error of ``x, y`` (m) and of ``psi, qV`` (rad).

        Raises
        ------
        DivergenceError
            A non-finite state, or an error beyond a limit.
        """
        try:
            code = kernels.plant_check(self.state, desired, limit_position, limit_angle)
        except TypeError:
            desired = np.asarray(desired, dtype=float).ravel()
            code = kernels.plant_check(self.state, desired, float(limit_position),
                                       float(limit_angle))
        if code != 0:
            if code < 0:
                raise ValueError(f"desired must have shape (4,), got {np.shape(desired)}")
            reference_check(self, desired, time, limit_position, limit_angle)
            raise DivergenceError(f"run diverged at t = {time:.4f} s (compiled check: code "
                                  f"{code}, which the reference check did not confirm)")


def reference_measure(plant: Plant) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Plant.measure` in plain Python (the reference of ``kernels.plant_measure``)."""
    q_all = plant.data.q_all.tolist()
    x, y, psi, qV = q_all[0], q_all[1], q_all[2], q_all[9]
    encoders = q_all[3:6]
    lead = plant.backlash_half_gap
    if lead:
        scale = plant.backlash_scale
        load = plant.joint_torque.tolist()
        encoders = [encoders[j] + lead * math.tanh(load[j] / scale) for j in range(3)]
    px, py, _ = tool_pose(plant.nominal, 0, x, y, psi, *encoders)
    cx, cy = plant.nominal.valve_centre
    seen = math.atan2(py - cy, px - cx)
    measured = plant.q.copy()
    measured[3] = qV + (seen - qV + math.pi) % (2.0 * math.pi) - math.pi
    return measured, plant.qd.copy()


def reference_step(plant: Plant, tau: np.ndarray, commands: np.ndarray | None = None
                   ) -> np.ndarray:
    """:meth:`Plant.step` in Python and numpy (the reference of ``kernels.plant_advance``'s step):
    advances ``plant`` the same way and returns the commands (8,)."""
    data, h = plant.data, plant.step_size
    G = data.Lambda[3:9]
    speeds = (G @ plant.qd).tolist()
    torques = tau[6:12].tolist()
    coulomb, per_load = plant.friction_coulomb, plant.friction_load
    inv_stribeck = 1.0 / plant.friction_stribeck
    tanh = math.tanh
    delivered, slope = [0.0] * 6, [0.0] * 6
    for j in range(6):
        load = coulomb + per_load * abs(torques[j])
        slip = tanh(speeds[j] * inv_stribeck)
        delivered[j] = torques[j] - load * slip
        slope[j] = load * (1.0 - slip * slip) * inv_stribeck
    commands, held, wrench = plant.thrusters.realize(
        tau[:6].tolist(), None if commands is None else list(commands),
        plant.thruster_state.tolist(), h, plant.thruster_gain)
    plant.thruster_state[:] = held
    plant.applied[:] = wrench + delivered
    plant.joint_torque[:] = tau[6:12]
    # Current: the vehicle's drag acts on its velocity relative to the water.
    psi, qdV = float(plant.q[2]), float(plant.qd[3])
    c, s = math.cos(psi), math.sin(psi)
    vx, vy = plant.current.tolist()
    du, dv = plant.vehicle_drag[:2].tolist()
    fx, fy = du * (c * vx + s * vy), dv * (-s * vx + c * vy)
    model = plant.model
    valve = valve_friction(qdV, plant.valve_coulomb, model.valve_viscous, model.valve_stribeck)
    force = data.Gamma.T @ plant.applied - data.D_u @ plant.qd
    force += (c * fx - s * fy, s * fx + c * fy, 0.0, -valve)
    # Slopes of the friction laws for the semi-implicit step.
    stiff = data.D_u + (G.T * slope) @ G
    sech2 = 1.0 - tanh(qdV / model.valve_stribeck) ** 2
    stiff[3, 3] += plant.valve_coulomb * sech2 / model.valve_stribeck + model.valve_viscous
    stiff *= h
    stiff += data.M_u
    force *= h
    plant.qd += np.linalg.solve(stiff, force)
    plant.q += h * plant.qd
    return np.array(commands)


def reference_check(plant: Plant, desired: np.ndarray, time: float, limit_position: float,
                    limit_angle: float) -> None:
    """:meth:`Plant.check` in plain Python: raises :class:`DivergenceError` naming the time,
    the error and the state."""
    q, qd = plant.q.tolist(), plant.qd.tolist()
    if not all(map(math.isfinite, q + qd)):
        raise DivergenceError(f"run diverged at t = {time:.4f} s: non-finite state "
                              f"q_u = {q}, q_u' = {qd}")
    error = [abs(a - b) for a, b in zip(q, np.asarray(desired).tolist(), strict=True)]
    if max(error[0], error[1]) > limit_position:
        where = f"(q_u = {[round(v, 5) for v in q]})"
        raise DivergenceError(f"run diverged at t = {time:.4f} s: position error "
                              f"{max(error[0], error[1]):.4f} m > {limit_position} m {where}")
    if max(error[2], error[3]) > limit_angle:
        where = f"(q_u = {[round(v, 5) for v in q]})"
        worst = math.degrees(max(error[2], error[3]))
        raise DivergenceError(f"run diverged at t = {time:.4f} s: angle error {worst:.3f} deg "
                              f"> {math.degrees(limit_angle):.3f} deg {where}")
