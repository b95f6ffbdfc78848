"""The computed-torque PD controller and its allocation step [paper, Eq. 19; Cheng et al. 2003].

Each control step, on the controller's (nominal) model at the measured configuration::

    u = M_u (q_u''_d + K_D e' + K_P e) + D_u q_u' + f_V(qV') e4,     e = q_u,d - q_u

with ``f_V`` the nominal valve friction, a feed-forward of ours [chosen] that DESIGN
section 4's law does not have (off with ``control.valve_friction_feedforward = false``:
the valve friction is part of ``tau_ext`` in the dynamics and the nominal model knows
it), then ``tau_r`` from the allocation problem
``A = Gamma^T``, ``b = u``, cost 1 on the joints and 0 on the vehicle, box bounds from
the thrusters and the joint limits. The allocator's :meth:`allocate` (the search, for
searching allocators) runs every ``search_every`` steps and :meth:`reallocate` on the
others.
"""

from __future__ import annotations

import math

import numpy as np

from allocation import ActuatorSet, Allocation, Allocator, fault_bounds, rate_limited_bounds

from . import kernels
from .model import (
    ACTUATOR_NAMES,
    UvmsModel,
    compute_dynamics,
    compute_kinematics,
    raise_configuration_error,
)
from .thrusters import ThrusterModel


def allocation_bounds(model: UvmsModel) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds of ``tau_r`` (12,): the thrusters' outer wrench box, then the joint limits."""
    p = model.params
    lower, upper = ThrusterModel(p).wrench_box()
    joints = np.array(p["control.joint_torque_max"] * 2, dtype=float)
    return np.concatenate([lower, -joints]), np.concatenate([upper, joints])


def valve_friction(qdV: float, coulomb: float, viscous: float, stribeck: float) -> float:
    """``tau_c tanh(qV'/v_s) + b_V qV'`` (N m) at valve speed ``qdV`` (rad/s)."""
    return coulomb * math.tanh(qdV / stribeck) + viscous * qdV


class Controller:
    """Computed-torque PD on the nominal model, allocation through the interface only.

    Parameters
    ----------
    model : UvmsModel
        The controller's model (nominal parameters; never the plant's).
    allocator : Allocator
    search_every : int
        Call ``allocator.allocate`` every this many steps (the search period over the
        control step), ``reallocate`` otherwise.
    """

    def __init__(self, model: UvmsModel, allocator: Allocator, search_every: int) -> None:
        if search_every < 1:
            raise ValueError(f"search_every must be >= 1, got {search_every!r}")
        p = model.params
        self.model = model
        self.data = model.create_data()
        self.allocator = allocator
        self.search_every = int(search_every)
        self.kp = np.array(p["control.kp"], dtype=float)
        self.kd = np.array(p["control.kd"], dtype=float)
        self.kp.setflags(write=False)
        self.kd.setflags(write=False)
        self.valve_friction_feedforward = bool(p["control.valve_friction_feedforward"])
        cost = np.array([p["control.vehicle_cost"]] * 6 + [p["control.joint_cost"]] * 6,
                        dtype=float)
        lower, upper = allocation_bounds(model)
        # What is constant over the run (names, cost, box limits), validated once; each
        # step makes its problem from it with the step's A and b only.
        self.actuators = ActuatorSet(cost, lower, upper, ACTUATOR_NAMES)
        self._previous_tau: np.ndarray | None = None
        # A problem with the box bounds, whence each step's: problem.updated checks only
        # the step's A, b (and bounds), cheaper than a new problem (step()).
        self._box_problem = None
        # Per-step bounds: a fault the controller was told of (fail()), and slew limits
        # (control.rate_limit, off by default: then every step uses the box alone).
        self._fault_lower: np.ndarray | None = None
        self._fault_upper: np.ndarray | None = None
        self.alive = np.ones(4, dtype=bool)   # thrusters the controller believes work
        self.rate: np.ndarray | None = None
        self.dt = float(p["simulation.plant_step"])
        if p["control.rate_limit.enabled"]:
            rates = (p["control.rate_limit.force_rate"], p["control.rate_limit.moment_rate"],
                     p["control.rate_limit.joint_rate"])
            for name, value in zip(("force_rate", "moment_rate", "joint_rate"), rates,
                                   strict=True):
                if not value > 0:
                    raise ValueError(f"control.rate_limit.{name} must be > 0 (N/s, N m/s), "
                                     f"got {value!r}")
            self.rate = np.array([rates[0]] * 3 + [rates[1]] * 3 + [rates[2]] * 6, dtype=float)
            self.rate.setflags(write=False)

    def fail(self, fault) -> None:
        """The controller is told of ``fault`` (:class:`models.plant.Fault`): from the next
        step its bounds hold a failed joint at its value (:func:`allocation.fault_bounds`)
        or, for a dead thruster, the vehicle's box becomes the wrench box of the other
        three (:meth:`ThrusterModel.wrench_box`); :attr:`alive` marks it dead."""
        lower, upper = self.actuators.lower.copy(), self.actuators.upper.copy()
        if fault.is_thruster:
            alive = self.alive.copy()
            alive[fault.index] = False
            lower[:6], upper[:6] = ThrusterModel(self.model.params).wrench_box(alive)
            self.alive = alive
        else:
            lower, upper = fault_bounds(self.actuators, {fault.actuator: fault.value},
                                        lower, upper)
        self._fault_lower, self._fault_upper = lower, upper

    def bounds(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """This step's ``(lower, upper)``: the box, a told fault's bounds, then the slew
        limit around the previous command (:func:`allocation.rate_limited_bounds`; a
        failed joint stays held at its value); ``(None, None)`` for the box alone."""
        lower, upper = self._fault_lower, self._fault_upper
        if self.rate is not None and self._previous_tau is not None:
            lower, upper = rate_limited_bounds(self.actuators, self._previous_tau, self.rate,
                                               self.dt, lower, upper)
            if self._fault_lower is not None:
                held = self._fault_lower == self._fault_upper
                lower = np.where(held, self._fault_lower, lower)
                upper = np.where(held, self._fault_upper, upper)
        return lower, upper

    def demand(self, q: np.ndarray, qd: np.ndarray, q_d: np.ndarray, qd_d: np.ndarray,
               qdd_d: np.ndarray, time: float | None = None) -> np.ndarray:
        """The generalized force ``u`` (4,) at measured ``q``, ``qd``; fills ``self.data``.

        With ``control.valve_friction_feedforward`` (the default) ``u[3]`` includes the
        nominal valve friction :func:`valve_friction` at ``qd[3]``. Kinematics, dynamics
        and the law run in one compiled call (:func:`models.kernels.demand`);
        :func:`reference_demand` is the same in numpy.

        Parameters
        ----------
        q, qd : array_like, shape (4,)
            Measured ``q_u`` (m, rad) and ``q_u'``.
        q_d, qd_d, qdd_d : array_like, shape (4,)
            Desired ``q_u`` and its first two time derivatives.
        time : float, optional
            s, named in error messages.

        Raises
        ------
        WorkspaceError, SingularityError
            At a configuration the kinematics refuses.
        ValueError
            Inputs not of shape (4,).
        """
        model, data = self.model, self.data
        u = np.empty(4)
        try:
            closure = kernels.demand(model.kernel_constants, data.buffer, q, qd, q_d, qd_d,
                                     qdd_d, self.kp, self.kd, self.valve_friction_feedforward, u)
        except TypeError:  # not float64 arrays (lists, integers): convert once
            q, qd, q_d, qd_d, qdd_d = (np.asarray(a, dtype=float).ravel()
                                       for a in (q, qd, q_d, qd_d, qdd_d))
            closure = kernels.demand(model.kernel_constants, data.buffer, q, qd, q_d, qd_d,
                                     qdd_d, self.kp, self.kd, self.valve_friction_feedforward, u)
        if closure < 0.0:
            self._refuse(closure, [q, qd, q_d, qd_d, qdd_d], time)
        data.closure = closure
        return u

    def _refuse(self, code: float, arguments: list, time: float | None) -> None:
        """Raise the error of a kernel's refusal ``code`` (see :mod:`models.kernels`)."""
        if code == kernels.BAD_SHAPE:
            shapes = ", ".join(f"{name} {np.shape(a)}" for name, a in
                               zip(("q", "qd", "q_d", "qd_d", "qdd_d"), arguments, strict=True))
            raise ValueError(f"demand needs arrays of shape (4,), got {shapes}")
        raise_configuration_error(self.model, np.asarray(arguments[0], dtype=float).tolist(),
                                  time)

    def step(self, k: int, q: np.ndarray, qd: np.ndarray, q_d: np.ndarray, qd_d: np.ndarray,
             qdd_d: np.ndarray, time: float | None = None) -> tuple[Allocation, np.ndarray, bool]:
        """One control step ``k``: demand, problem, allocation.

        Returns
        -------
        allocation : Allocation
        u : ndarray, shape (4,)
        searched : bool
            Whether this step called ``allocate`` (a search) rather than ``reallocate``.
        """
        u = self.demand(q, qd, q_d, qd_d, qdd_d, time)
        A = self.data.Gamma.T
        if self._box_problem is None:  # validated once; each step's is this one updated
            self._box_problem = self.actuators.problem(A, u)
        if self._fault_lower is None and self.rate is None:
            problem = self._box_problem.updated(A, u)
        else:
            lower, upper = self.bounds()
            problem = self._box_problem.updated(A, u, lower, upper)
        searched = k % self.search_every == 0
        call = self.allocator.allocate if searched else self.allocator.reallocate
        allocation = call(problem, self._previous_tau)
        self._previous_tau = allocation.tau
        return allocation, u, searched


def reference_demand(controller: Controller, q: np.ndarray, qd: np.ndarray, q_d: np.ndarray,
                     qd_d: np.ndarray, qdd_d: np.ndarray) -> np.ndarray:
    """:meth:`Controller.demand` in numpy (the reference of ``kernels.demand``); fills
    ``controller.data`` likewise."""
    model, data = controller.model, controller.data
    compute_kinematics(model, data, q)
    compute_dynamics(model, data)
    acceleration = qdd_d + controller.kd * (qd_d - qd) + controller.kp * (q_d - q)
    u = data.M_u @ acceleration + data.D_u @ qd
    if controller.valve_friction_feedforward:
        u[3] += valve_friction(qd[3], model.valve_coulomb, model.valve_viscous,
                               model.valve_stribeck)
    return u
