"""The simulated UVMS (the "real robot"), with the paper's error sources in it only.

State ``q_u``, ``q_u'``; ``q_all`` follows by inverse kinematics on the plant's own
(perturbed) geometry, so the closure constraints hold at every step. One fixed step::

    (M_u + h D_lin) dv = h (Gamma^T tau_act - D_u (q_u' - current) - f_V - tau_joint_friction)
    q_u' += dv,  q_u += h q_u'

(semi-implicit Euler: ``D_lin`` adds the slopes of the friction laws, so the stiff
``tanh`` friction of the valve and joints stays stable at millisecond steps).
``M_u``, ``D_u`` and ``Gamma`` are the plant's.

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

import numpy as np
from scipy.linalg.lapack import dposv

from .controller import valve_friction
from .errors import ConfigurationError, DivergenceError
from .model import UvmsModel, compute_dynamics, compute_kinematics, tool_pose
from .thrusters import ThrusterModel


class Plant:
    """The simulated UVMS.

    Parameters
    ----------
    nominal : UvmsModel
        The nominal model (the controller's); the plant perturbs its own copy and uses
        the nominal geometry only inside its sensor model (encoder forward kinematics).
    rng : numpy.random.Generator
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
        self.thruster_gain = (1.0 + p["plant.thruster_gain.std"] * gain_noise
                              if p["plant.thruster_gain.enabled"] else np.ones(4))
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
        self._current = tuple(self.current.tolist())
        self._drag = tuple(self.vehicle_drag[:2].tolist())
        scale = p["plant.valve_rust.coulomb_scale"] if p["plant.valve_rust.enabled"] else 1.0
        self.valve_coulomb = self.model.valve_coulomb * scale
        self.step_size = float(p["simulation.plant_step"])
        self.q = np.zeros(4)
        self.qd = np.zeros(4)
        self.thruster_state = self.thrusters.commands(np.zeros(6)).tolist()
        self.thruster_gain = tuple(float(g) for g in self.thruster_gain)
        self.joint_torque = np.zeros(6)
        self.applied = np.zeros(12)

    def reset(self, q_u: np.ndarray, qd_u: np.ndarray | None = None) -> None:
        """Start from ``q_u`` (4,) at rest (or at ``qd_u``); thrusters at their hover commands."""
        self.q = np.array(q_u, dtype=float)
        self.qd = np.zeros(4) if qd_u is None else np.array(qd_u, dtype=float)
        self.thruster_state = self.thrusters.commands(np.zeros(6)).tolist()
        self.joint_torque = np.zeros(6)

    def update(self, time: float) -> None:
        """Configuration, Jacobians and dynamics of the current state into ``self.data``.

        Raises
        ------
        DivergenceError
            If the state left the arms' workspace (or is singular, or not finite).
        """
        try:
            compute_kinematics(self.model, self.data, self.q, time)
        except ConfigurationError as exc:
            raise DivergenceError(f"run diverged at t = {time:.4f} s: {exc}") from exc
        compute_dynamics(self.model, self.data)

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """What the controller sees: ``(q_u, q_u')``, each (4,).

        Vehicle pose and all velocities are exact; the valve angle comes from the working
        arm's encoders (link angle plus backlash) through the nominal forward kinematics,
        projected on the valve.
        """
        q_all = self.data.q_all.tolist()
        x, y, psi, qV = q_all[0], q_all[1], q_all[2], q_all[9]
        encoders = q_all[3:6]
        lead = self.backlash_half_gap
        if lead:
            scale = self.backlash_scale
            load = self.joint_torque.tolist()
            encoders = [encoders[j] + lead * math.tanh(load[j] / scale) for j in range(3)]
        px, py, _ = tool_pose(self.nominal, 0, x, y, psi, *encoders)
        cx, cy = self.nominal.valve_centre
        seen = math.atan2(py - cy, px - cx)
        measured = self.q.copy()
        measured[3] = qV + (seen - qV + math.pi) % (2.0 * math.pi) - math.pi
        return measured, self.qd.copy()

    def step(self, tau: np.ndarray, commands: np.ndarray | None = None) -> np.ndarray:
        """Advance one plant step under commanded ``tau`` (12,). Returns the thruster commands.

        Call :meth:`update` first (the step uses the current ``Gamma``, ``M_u``, ``D_u``).
        ``commands`` (8,) are the allocator's thruster commands if it has them; otherwise
        the least-norm commands of ``tau[:6]``. Limits, tilt rate and gain error follow.
        """
        data, h = self.data, self.step_size
        G = data.Lambda[3:9]
        speeds = (G @ self.qd).tolist()
        torques = tau[6:12].tolist()
        coulomb, per_load = self.friction_coulomb, self.friction_load
        inv_stribeck = 1.0 / self.friction_stribeck
        tanh = math.tanh
        delivered, slope = [0.0] * 6, [0.0] * 6
        for j in range(6):  # six scalars: plain floats beat numpy's per-call overhead
            load = coulomb + per_load * abs(torques[j])
            slip = tanh(speeds[j] * inv_stribeck)
            delivered[j] = torques[j] - load * slip
            slope[j] = load * (1.0 - slip * slip) * inv_stribeck
        commands, self.thruster_state, wrench = self.thrusters.realize(
            tau[:6].tolist(), None if commands is None else list(commands),
            self.thruster_state, h, self.thruster_gain)
        applied = self.applied
        applied[:] = wrench + delivered
        self.joint_torque = tau[6:12].copy()
        # Current: the vehicle's drag acts on its velocity relative to the water.
        psi, qdV = float(self.q[2]), float(self.qd[3])
        c, s = math.cos(psi), math.sin(psi)
        vx, vy = self._current
        du, dv = self._drag
        fx, fy = du * (c * vx + s * vy), dv * (-s * vx + c * vy)
        model = self.model
        valve = valve_friction(qdV, self.valve_coulomb, model.valve_viscous,
                               model.valve_stribeck)
        force = data.Gamma.T @ applied - data.D_u @ self.qd
        force += (c * fx - s * fy, s * fx + c * fy, 0.0, -valve)
        # Slopes of the friction laws for the semi-implicit step.
        stiff = data.D_u + (G.T * slope) @ G
        sech2 = 1.0 - tanh(qdV / model.valve_stribeck) ** 2
        stiff[3, 3] += self.valve_coulomb * sech2 / model.valve_stribeck + model.valve_viscous
        stiff *= h
        stiff += data.M_u
        force *= h
        # M_u + h D_lin is symmetric positive definite: Cholesky (LAPACK dposv) directly,
        # a fifth of numpy.linalg.solve's overhead at this size.
        _, change, info = dposv(stiff, force)
        if info != 0:
            change = np.linalg.solve(stiff, force)
        self.qd += change
        self.q += h * self.qd
        return commands
