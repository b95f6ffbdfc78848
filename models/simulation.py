"""The closed-loop valve turn: trajectory, controller, allocator, plant.

>>> result = simulate("fixed", duration=30.0)                       # doctest: +SKIP
>>> result.summary["final_valve_error_deg"]                         # doctest: +SKIP
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from time import perf_counter
from typing import Any

import numpy as np

from allocation import Allocator, Status, make_allocator

from .controller import Controller
from .errors import DivergenceError
from .model import ACTUATOR_NAMES, JOINT_SLICE, UvmsModel
from .paper import PAPER_ALLOCATORS
from .params import Params, load_params
from .plant import Plant
from .thrusters import COMMAND_NAMES, ThrusterActuatorModel
from .trajectory import desired_trajectory


@dataclass(frozen=True)
class SimulationResult:
    """Time series of one run (``T`` samples, one per control step, both ends included).

    Attributes
    ----------
    allocator : str
    time : ndarray, shape (T,)
        s.
    q_u, q_u_desired, q_u_error : ndarray, shape (T, 4)
        True ``[x, y, psi, qV]`` (m, rad), desired, and ``q_u - q_u_desired``.
    qd_u : ndarray, shape (T, 4)
        True velocities.
    q_all : ndarray, shape (T, 10)
        True full configuration (plant geometry).
    valve_angle_deg, valve_error_deg, valve_measured_deg : ndarray, shape (T,)
        True valve angle, its error against the desired, and what the controller saw.
    u : ndarray, shape (T, 4)
        Controller demand.
    tau : ndarray, shape (T, 12)
        Allocated ``tau_r`` (order :data:`models.ACTUATOR_NAMES`; vehicle in the body frame).
    tau_applied : ndarray, shape (T, 12)
        What reached the plant (thrusters after limits and gain error, joints after
        friction); the last row is zero (no step follows it).
    thruster_commands : ndarray, shape (T, 8)
        ``[f1..f4 (N), alpha1..alpha4 (rad)]``: the NLP's own commands, or the least-norm
        commands of the allocated vehicle wrench.
    weights : ndarray, shape (T, 12) or None
        The weights each allocation applied, when the allocator reports them
        (``info["applied_weights"]``, else ``info["weights"]``, its last row if 2-D).
    alloc_time : ndarray, shape (T,)
        Wall-clock seconds of each allocator call.
    searched : ndarray of bool, shape (T,)
        Steps that called ``allocate`` (a search) rather than ``reallocate``.
    residual : ndarray, shape (T,)
        ``max |A tau - b|`` of each allocation.
    constraint_violation : ndarray, shape (T,)
        Closure residual of the true configuration: forward kinematics of both tools
        against their targets on the plant's geometry (m).
    status_counts : dict of str to int
    summary : dict
        See :func:`summarize`.
    """

    allocator: str
    time: np.ndarray
    q_u: np.ndarray
    q_u_desired: np.ndarray
    q_u_error: np.ndarray
    qd_u: np.ndarray
    q_all: np.ndarray
    valve_angle_deg: np.ndarray
    valve_error_deg: np.ndarray
    valve_measured_deg: np.ndarray
    u: np.ndarray
    tau: np.ndarray
    tau_applied: np.ndarray
    thruster_commands: np.ndarray
    weights: np.ndarray | None
    alloc_time: np.ndarray
    searched: np.ndarray
    residual: np.ndarray
    constraint_violation: np.ndarray
    status_counts: dict[str, int]
    summary: dict[str, Any] = field(default_factory=dict)

    actuator_names = ACTUATOR_NAMES
    command_names = COMMAND_NAMES


def make_run_allocator(allocator: str | Allocator, params: Params,
                       options: Mapping[str, Any] | None = None) -> tuple[Allocator, str]:
    """The allocator of a run and its label.

    ``"fixed"`` and ``"taguchi"`` are the paper's set-up for this UVMS
    (:data:`models.paper.PAPER_ALLOCATORS`: ``wpi`` with ``W_fixed``; the search from
    ``W_fixed`` on the joint torques with ``L27``), with ``options`` on top. Every other
    name goes to :func:`allocation.make_allocator` with ``options``; an allocator whose
    tags say it takes an actuator model (``takes_actuator_model``, e.g. ``nlp:ipopt``)
    also gets the thruster model (:class:`~models.thrusters.ThrusterActuatorModel`) and
    ``dt`` = the plant step unless ``options`` say otherwise.
    """
    options = dict(options or {})
    if isinstance(allocator, Allocator):
        if options:
            raise ValueError("allocator_options only apply to an allocator given by name")
        return allocator, allocator.name
    if not isinstance(allocator, str):
        raise ValueError(f"allocator must be a registry name or an Allocator, got {allocator!r}")
    factory = PAPER_ALLOCATORS.get(allocator)
    if factory is not None:
        return factory(params, **options), allocator
    made = make_allocator(allocator, **options)
    if made.tags.takes_actuator_model and "actuator_model" not in options:
        # Made once to read its tags; made again with the model (construction is cheap:
        # solvers are built on the first allocate).
        options["actuator_model"] = ThrusterActuatorModel(params)
        options.setdefault("dt", float(params["simulation.plant_step"]))
        made = make_allocator(allocator, **options)
    return made, allocator


def simulate(allocator: str | Allocator, *, duration: float = 60.0, seed: int = 0,
             params: Params | Mapping[str, Any] | str | os.PathLike | None = None,
             search_period: float | None = None,
             allocator_options: Mapping[str, Any] | None = None) -> SimulationResult:
    """Run the closed-loop valve turn.

    Parameters
    ----------
    allocator : str or Allocator
        Any name of :func:`allocation.available_allocators`, or ``"fixed"``; or an
        allocator object. ``"fixed"`` and ``"taguchi"`` run the paper's set-up
        (:mod:`models.paper`); see :func:`make_run_allocator`.
    duration : float
        Run length (s); the turn (24.5 s by default) is centred in it.
    seed : int
        Seeds the plant's random errors (link lengths, thruster gains).
    params : Params, mapping, path or None
        Parameter set (see :func:`models.load_params`); default the shipped one.
    search_period : float, optional
        Seconds between ``allocate`` calls (searches); ``reallocate`` in between.
        Default ``control.search_period`` (50 ms).
    allocator_options : mapping, optional
        Options of the allocator made by name.

    Returns
    -------
    SimulationResult

    Raises
    ------
    DivergenceError
        (a ``ValueError``) when the state stops being finite, an error exceeds the
        ``simulation.diverged_*`` limits or the plant leaves an arm's workspace,
        naming the time and the configuration.
    ParameterError, WorkspaceError, SingularityError
        For a bad parameter set or a desired path outside the workspace.
    """
    wall_start = perf_counter()
    p = load_params(params)
    dt = float(p["simulation.plant_step"])
    period = float(p["control.search_period"] if search_period is None else search_period)
    if not (period > 0 and math.isfinite(period)):
        raise ValueError(f"search_period must be > 0 seconds, got {search_period!r}")
    nominal = UvmsModel.from_params(p)
    trajectory = desired_trajectory(nominal, float(duration), dt)
    alloc, label = make_run_allocator(allocator, p, allocator_options)
    controller = Controller(nominal, alloc, max(1, round(period / dt)))
    plant = Plant(nominal, np.random.default_rng(seed))
    plant.reset(trajectory.q[0])
    thrusters = plant.thrusters
    limit_position = float(p["simulation.diverged_position"])
    limit_angle = math.radians(p["simulation.diverged_angle_deg"])

    T = trajectory.time.size
    q_rec, qd_rec, q_all_rec = np.zeros((T, 4)), np.zeros((T, 4)), np.zeros((T, 10))
    measured_rec, u_rec = np.zeros(T), np.zeros((T, 4))
    tau_rec, applied_rec, cmd_rec = np.zeros((T, 12)), np.zeros((T, 12)), np.zeros((T, 8))
    weights_rec: np.ndarray | None = None
    alloc_time, searched_rec, residual_rec = np.zeros(T), np.zeros(T, dtype=bool), np.zeros(T)
    violation = np.zeros(T)
    statuses = dict.fromkeys((s.value for s in Status), 0)

    desired, desired_v, desired_a = trajectory.q, trajectory.qd, trajectory.qdd
    for k in range(T):
        t = float(trajectory.time[k])
        plant.update(t)
        q_meas, qd_meas = plant.measure()
        allocation, u, searched = controller.step(k, q_meas, qd_meas, desired[k], desired_v[k],
                                                  desired_a[k], t)
        tau = allocation.tau
        info = allocation.info
        commands = info.get("commands")
        q_rec[k] = plant.q
        qd_rec[k] = plant.qd
        q_all_rec[k] = plant.data.q_all
        measured_rec[k] = q_meas[3]
        u_rec[k] = u
        tau_rec[k] = tau
        alloc_time[k] = allocation.solve_time
        searched_rec[k] = searched
        residual_rec[k] = allocation.residual
        statuses[allocation.status.value] += 1
        # The weights applied at this step: searching allocators report their trace in
        # "weights" and the applied row in "applied_weights".
        weights = info.get("applied_weights", info.get("weights"))
        if weights is not None:
            weights = np.asarray(weights)
            if weights.ndim == 2:
                weights = weights[-1]
            if weights_rec is None:
                weights_rec = np.full((T, 12), np.nan)
            weights_rec[k] = weights
        violation[k] = plant.data.closure
        if k + 1 < T:
            cmd_rec[k] = plant.step(tau, None if commands is None else np.asarray(commands))
            applied_rec[k] = plant.applied
            _check(plant, desired[k + 1], float(trajectory.time[k + 1]), limit_position,
                   limit_angle)
        else:
            cmd_rec[k] = (thrusters.commands(tau[:6]) if commands is None
                          else np.asarray(commands))

    error = q_rec - desired
    result = SimulationResult(
        allocator=label, time=trajectory.time, q_u=q_rec, q_u_desired=desired.copy(),
        q_u_error=error, qd_u=qd_rec, q_all=q_all_rec,
        valve_angle_deg=np.degrees(q_rec[:, 3]), valve_error_deg=np.degrees(error[:, 3]),
        valve_measured_deg=np.degrees(measured_rec), u=u_rec, tau=tau_rec,
        tau_applied=applied_rec, thruster_commands=cmd_rec, weights=weights_rec,
        alloc_time=alloc_time, searched=searched_rec, residual=residual_rec,
        constraint_violation=violation, status_counts=statuses)
    result.summary.update(summarize(result, dt))
    result.summary["duration_s"] = float(duration)
    result.summary["seed"] = int(seed)
    result.summary["wall_time_s"] = perf_counter() - wall_start
    return result


def _check(plant: Plant, desired: np.ndarray, time: float, limit_position: float,
           limit_angle: float) -> None:
    q, qd = plant.q.tolist(), plant.qd.tolist()
    if not all(map(math.isfinite, q + qd)):
        raise DivergenceError(f"run diverged at t = {time:.4f} s: non-finite state "
                              f"q_u = {q}, q_u' = {qd}")
    error = [abs(a - b) for a, b in zip(q, desired.tolist(), strict=True)]
    if max(error[0], error[1]) > limit_position:
        where = f"(q_u = {[round(v, 5) for v in q]})"
        raise DivergenceError(f"run diverged at t = {time:.4f} s: position error "
                              f"{max(error[0], error[1]):.4f} m > {limit_position} m {where}")
    if max(error[2], error[3]) > limit_angle:
        where = f"(q_u = {[round(v, 5) for v in q]})"
        worst = math.degrees(max(error[2], error[3]))
        raise DivergenceError(f"run diverged at t = {time:.4f} s: angle error {worst:.3f} deg "
                              f"> {math.degrees(limit_angle):.3f} deg {where}")


def summarize(result: SimulationResult, dt: float) -> dict[str, Any]:
    """The run's figures.

    Keys
    ----
    max_abs_tau : dict
        Actuator name -> ``max |tau|`` over the run (N, N m), allocated efforts.
    max_abs_joint_tau, max_abs_thrust_N : float
        Largest joint torque (N m); largest per-thruster command ``|f_i|`` (N).
    final_valve_error_deg, max_valve_error_deg : float
        Signed true valve error at the end; largest ``|error|`` over the run.
    final_valve_measured_error_deg : float
        The same seen through the encoders.
    rms_valve_error_deg : float
    max_constraint_violation : float
        Largest closure residual of the true configuration (m / rad).
    joint_torque_sq_sum : float
        ``sum_k sum_j tau_j^2 dt`` over the control steps: the time integral of the
        paper's objective (N^2 m^2 s).
    vehicle_force_sq_sum : float
        The same for ``Fx, Fy`` (N^2 s).
    alloc_time_median_s, alloc_time_search_median_s, alloc_time_max_s : float
    max_allocation_residual : float
    failed_allocations : int
        Status FAILED or INFEASIBLE.
    """
    tau = result.tau
    joints = tau[:, JOINT_SLICE]
    error = result.valve_error_deg
    searched = result.alloc_time[result.searched]
    measured_error = result.valve_measured_deg - np.degrees(result.q_u_desired[:, 3])
    return {
        "allocator": result.allocator,
        "max_abs_tau": {name: float(v) for name, v in zip(ACTUATOR_NAMES, np.abs(tau).max(axis=0),
                                                          strict=True)},
        "max_abs_joint_tau": float(np.abs(joints).max()),
        "max_abs_thrust_N": float(np.abs(result.thruster_commands[:, :4]).max()),
        "final_valve_error_deg": float(error[-1]),
        "final_valve_measured_error_deg": float(measured_error[-1]),
        "max_valve_error_deg": float(np.abs(error).max()),
        "rms_valve_error_deg": float(np.sqrt(np.mean(error**2))),
        "max_constraint_violation": float(result.constraint_violation.max()),
        "joint_torque_sq_sum": float(np.sum(joints**2) * dt),
        "vehicle_force_sq_sum": float(np.sum(tau[:, :2] ** 2) * dt),
        "alloc_time_median_s": float(np.median(result.alloc_time)),
        "alloc_time_search_median_s": float(np.median(searched)) if searched.size else 0.0,
        "alloc_time_max_s": float(result.alloc_time.max()),
        "max_allocation_residual": float(result.residual.max()),
        "failed_allocations": int(result.status_counts["failed"]
                                  + result.status_counts["infeasible"]),
        "n_steps": int(result.time.size),
    }
