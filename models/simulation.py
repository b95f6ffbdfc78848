"""The closed-loop valve turn (trajectory, controller, allocator, plant), and the
UVMS's allocation problem at one configuration.

>>> result = simulate("qp", duration=5.0, turn_deg=10.0)            # doctest: +SKIP
>>> result.summary["final_valve_error_deg"]                         # doctest: +SKIP
>>> point = operating_point(t=30.0)      # Gamma (12, 4), u (4,), problem  # doctest: +SKIP
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from time import perf_counter
from typing import Any

import numpy as np

from allocation import ActuatorSet, AllocationProblem, Allocator, Status, make_allocator

from . import kernels
from .controller import Controller
from .errors import ModelError, ParameterError
from .model import ACTUATOR_NAMES, JOINT_SLICE, UvmsModel
from .paper import PAPER_ALLOCATORS
from .params import Params, load_params
from .plant import Fault, Plant
from .thrusters import COMMAND_NAMES, ThrusterActuatorModel
from .trajectory import DesiredTrajectory, desired_trajectory


@dataclass(frozen=True)
class SimulationResult:
    """Time series of one run (``T`` samples, one per control step, both ends included).

    ``q_u``, ``q_u_desired``, ``qd_u``, ``q_all``, ``u``, ``tau``, ``tau_applied``,
    ``thruster_commands``, ``alloc_time``, ``residual``, ``bound_violation``,
    ``constraint_violation`` and ``unmet`` are views of one array, the run's record,
    which the compiled step fills (disjoint columns; copy one to keep it alone).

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
        Wall-clock seconds of each allocator call, timed around the call (the result's
        ``solve_time`` leaves out entering the call and building the result).
    searched : ndarray of bool, shape (T,)
        Steps that called ``allocate`` (a search) rather than ``reallocate``.
    residual : ndarray, shape (T,)
        ``max |A tau - b|`` of each allocation.
    bound_violation : ndarray, shape (T,)
        Largest excess of each allocation over its bounds (N, N m; 0 inside).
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
    bound_violation: np.ndarray
    constraint_violation: np.ndarray
    status_counts: dict[str, int]
    summary: dict[str, Any] = field(default_factory=dict)
    unmet: np.ndarray | None = None
    """``b - A tau`` (T, 4) of each allocation: the demand the allocation left unmet
    (:attr:`allocation.Allocation.unmet`, summed in the compiled step: equal to round-off)."""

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


ParamsLike = Params | Mapping[str, Any] | str | os.PathLike | None
"""What ``params=`` takes: see :func:`run_params`."""


def run_params(params: ParamsLike = None, overrides: Mapping[str, Any] | None = None,
               turn_deg: float | None = None) -> Params:
    """The parameter set of a run: :func:`models.load_params` of ``params`` (the shipped
    set, a TOML path, a whole tree, a :class:`Params`, or dotted overrides of the shipped
    set such as ``{"plant.current.enabled": False}``: the keys of ``uvms-bench --set``),
    then ``overrides``, then ``turn_deg`` as ``trajectory.turn_deg``.

    Raises
    ------
    ParameterError
        For a bad key or value; ``turn_deg`` not a finite number >= the angle the speed
        ramps cover (``trajectory.ramp_time * trajectory.speed_deg_per_s``).
    """
    p = load_params(params, overrides)
    if turn_deg is not None:
        ramp_angle = p["trajectory.ramp_time"] * p["trajectory.speed_deg_per_s"]
        if isinstance(turn_deg, bool) or not isinstance(turn_deg, int | float) \
                or not (math.isfinite(turn_deg) and turn_deg >= ramp_angle and turn_deg > 0):
            raise ParameterError(f"turn_deg must be a number of degrees >= {ramp_angle:g} (the "
                                 f"angle of the speed ramps), got {turn_deg!r}")
        p = p.with_overrides({"trajectory.turn_deg": float(turn_deg)})
    return p


def turn_time(params: Params) -> float:
    """Seconds the valve turn lasts with ``params``, ramps included: the shortest run."""
    return float(params["trajectory.turn_deg"] / params["trajectory.speed_deg_per_s"]
                 + params["trajectory.ramp_time"])


def _check_duration(params: Params, duration: float) -> None:
    """A clear error, with the two ways out, when ``duration`` cannot hold the turn."""
    if isinstance(duration, bool) or not isinstance(duration, int | float):
        raise ModelError(f"duration must be a number of seconds, got {duration!r}")
    motion = turn_time(params)
    if math.isfinite(duration) and duration >= motion:
        return
    speed, ramp = params["trajectory.speed_deg_per_s"], params["trajectory.ramp_time"]
    hint = ""
    fits = math.floor((duration - ramp) * speed * 10.0) / 10.0 if math.isfinite(duration) else 0.0
    if fits >= ramp * speed and fits > 0:
        hint = f", or a smaller turn (turn_deg={fits:g} fits in {duration:g} s)"
    raise ModelError(f"duration {duration!r} s is shorter than the valve turn ({motion:.3f} s: "
                     f"{params['trajectory.turn_deg']:g} deg at {speed:g} deg/s plus {ramp:g} s "
                     f"of ramps): give duration >= {motion:.3f}{hint}")


_FLOAT64 = np.dtype(np.float64)  # native float64 (an identity test)
_TRAJECTORIES: dict[tuple, DesiredTrajectory] = {}
_TRAJECTORIES_KEPT = 4


def _desired_trajectory(model: UvmsModel, duration: float, dt: float) -> DesiredTrajectory:
    """:func:`models.desired_trajectory`, kept for the process (its last few, arrays made
    read-only): a sweep runs many allocators and seeds on one parameter set, and the path
    (about 12 ms for 60 s) depends only on the model's geometry, ``trajectory.*``, the
    duration and the step."""
    p = model.params
    key = (model.kernel_constants.tobytes(), duration, dt,
           *(p[f"trajectory.{name}"] for name in ("start_deg", "turn_deg", "speed_deg_per_s",
                                                 "ramp_time", "path_steps")))
    trajectory = _TRAJECTORIES.get(key)
    if trajectory is None:
        trajectory = desired_trajectory(model, duration, dt)
        for array in (trajectory.time, trajectory.q, trajectory.qd, trajectory.qdd):
            array.setflags(write=False)
        if len(_TRAJECTORIES) >= _TRAJECTORIES_KEPT:
            del _TRAJECTORIES[next(iter(_TRAJECTORIES))]
        _TRAJECTORIES[key] = trajectory
    return trajectory


def prepare_simulation(*, duration: float = 60.0, params: ParamsLike = None,
                       overrides: Mapping[str, Any] | None = None,
                       turn_deg: float | None = None) -> None:
    """Compute what :func:`simulate` would compute first for these arguments and keeps
    for the process: the desired path (about 12-20 ms for 60 s; runs that differ only in
    allocator and seed share it). A sweep's warm-up calls it, so that no run's wall time
    holds the whole sweep's path and every run's is its own. Raises as :func:`simulate`
    for bad parameters or a duration shorter than the turn."""
    p = run_params(params, overrides, turn_deg)
    _check_duration(p, duration)
    _desired_trajectory(UvmsModel.from_params(p), float(duration),
                        float(p["simulation.plant_step"]))


def simulate(allocator: str | Allocator, *, duration: float = 60.0, seed: int = 0,
             params: ParamsLike = None, overrides: Mapping[str, Any] | None = None,
             turn_deg: float | None = None, search_period: float | None = None,
             allocator_options: Mapping[str, Any] | None = None) -> SimulationResult:
    """Run the closed-loop valve turn.

    A short run is a smaller turn: ``simulate("qp", duration=5.0, turn_deg=10.0)``
    (10 deg at the paper's 3.75 deg/s, 3.2 s with the ramps, centred in 5 s).

    Parameters
    ----------
    allocator : str or Allocator
        Any name of :func:`allocation.available_allocators`, or ``"fixed"``; or an
        allocator object. ``"fixed"`` and ``"taguchi"`` run the paper's set-up
        (:mod:`models.paper`); see :func:`make_run_allocator`.
    duration : float
        Run length (s); the turn (24.5 s by default: 90 deg at 3.75 deg/s plus 0.5 s of
        ramps) is centred in it, so it must be at least that long (:func:`turn_time`).
    seed : int
        Seeds the plant's random errors (link lengths, thruster gains).
    params : Params, mapping, path or None
        Parameter set (see :func:`run_params`): default the shipped one; a mapping of
        dotted keys overrides it, the same keys as ``uvms-bench --set``:
        ``params={"plant.current.enabled": False}``.
    overrides : mapping of dotted key to value, optional
        Applied on top of ``params`` (e.g. ``params="my.toml", overrides={...}``).
    turn_deg : float, optional
        The valve turn's angle (deg), ``trajectory.turn_deg`` (90 by default): a smaller
        turn is a shorter run.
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
    ModelError
        (a ``ValueError``) when ``duration`` is shorter than the turn, naming both ways
        out (a longer run, a smaller ``turn_deg``).
    ParameterError, WorkspaceError, SingularityError
        For a bad parameter set or a desired path outside the workspace.
    """
    wall_start = perf_counter()
    p = run_params(params, overrides, turn_deg)
    _check_duration(p, duration)
    dt = float(p["simulation.plant_step"])
    period = float(p["control.search_period"] if search_period is None else search_period)
    if not (period > 0 and math.isfinite(period)):
        raise ValueError(f"search_period must be > 0 seconds, got {search_period!r}")
    nominal = UvmsModel.from_params(p)
    trajectory = _desired_trajectory(nominal, float(duration), dt)
    alloc, label = make_run_allocator(allocator, p, allocator_options)
    controller = Controller(nominal, alloc, max(1, round(period / dt)))
    fault = Fault.from_params(p)
    if fault is not None:
        fault.check_time(float(duration))
    fault_step = trajectory.time.size
    if fault is not None:
        fault_step = int(np.searchsorted(trajectory.time, fault.time - 0.5 * dt))
    plant = Plant(nominal, np.random.default_rng(seed))
    plant.reset(trajectory.q[0])
    thrusters = plant.thrusters
    limit_position = float(p["simulation.diverged_position"])
    limit_angle = math.radians(p["simulation.diverged_angle_deg"])

    T = trajectory.time.size
    desired, desired_v, desired_a = trajectory.q, trajectory.qd, trajectory.qdd
    time = trajectory.time
    # Per step, Python allocates and one compiled call (kernels.loop_step) does the rest:
    # it records the step into `record` (one row a step, columns kernels.R_*; the desired
    # path written beforehand), advances the plant, checks it, and computes the next
    # step's demand u and A = Gamma^T into `work` (kernels.W_*), whence the next problem
    # is made (problem.updated copies them).
    k_ = kernels
    record = np.zeros((T, k_.R_SIZE))
    record[:, k_.R_DESIRED:k_.R_DESIRED + 4] = desired
    record[:, k_.R_DESIRED + 4:k_.R_DESIRED + 8] = desired_v
    record[:, k_.R_DESIRED + 8:k_.R_DESIRED + 12] = desired_a
    work = np.zeros(k_.W_SIZE)
    work[k_.W_LIMIT_POSITION] = limit_position
    work[k_.W_LIMIT_ANGLE] = limit_angle
    work[k_.W_FEEDFORWARD] = 1.0 if controller.valve_friction_feedforward else 0.0
    work[k_.W_JOINT_FAULT] = -1.0
    work[k_.W_KP:k_.W_KP + 4] = controller.kp
    work[k_.W_KD:k_.W_KD + 4] = controller.kd
    u_next = work[k_.W_U:k_.W_U + 4]
    A_next = work[k_.W_A:k_.W_A + 48].reshape(4, 12)

    def constants() -> np.ndarray:
        """The loop's constants (kernels.L_*): made anew when a fault changes them."""
        packed = np.concatenate([plant.model.kernel_constants, nominal.kernel_constants,
                                 plant.kernel_parameters])
        packed.setflags(write=False)
        return packed

    def prepare(k: int) -> None:
        """Step ``k``'s demand through the Python methods (the first step, and after a
        step the compiled call left to Python): they raise the reference's errors."""
        t = float(time[k])
        plant.update(t)
        q_meas, qd_meas = plant.measure()
        u_next[:] = controller.demand(q_meas, qd_meas, desired[k], desired_v[k],
                                      desired_a[k], t)
        A_next[:] = controller.data.Gamma.T
        work[k_.W_CLOSURE] = plant.data.closure

    prepare(0)
    # The actuator set's problem, validated once; each step's is this one updated with
    # the step's A, b (and bounds, after a fault the controller was told of or with
    # slew limits), which checks only those.
    updated = controller.actuators.problem(A_next, u_next).updated
    # What a controller does before its loop: the allocator readies its first step
    # (nlp:ipopt with a model solves it, so that step 0 is tracked; no result changes).
    alloc.prepare_for(updated(A_next, u_next))
    bounded = controller.rate is not None
    allocate, reallocate, every = alloc.allocate, alloc.reallocate, controller.search_every
    # The compiled step without numba's per-call type dispatch: every argument below is
    # a float64 array of the signature's dimensions (an allocator's tau is converted to
    # one first), or a number.
    loop_step, loop_constants = k_.entry_point(k_.loop_step), constants()
    plant_data, state, demand_data = plant.data.buffer, plant.state, controller.data.buffer
    no_commands = np.zeros(0)
    weights_rec: np.ndarray | None = None
    statuses = dict.fromkeys((s.value for s in Status), 0)
    current, run = None, 0   # statuses are counted by runs (a run of one status is common)
    # With a dead thruster the controller was told of, its vehicle wrench goes to the
    # other three (their least-norm commands); otherwise the plant's own least-norm map.
    alive = None
    previous = None
    for k in range(T):
        if k == fault_step:
            plant.fail(fault)
            loop_constants = constants()
            if plant._joint_fault is not None:
                work[k_.W_JOINT_FAULT], work[k_.W_JOINT_VALUE] = plant._joint_fault
            if fault.controller_told:
                controller.fail(fault)
                bounded = True
                if fault.is_thruster:
                    alive = controller.alive
        if bounded:
            lower, upper = controller.bounds()
            problem = updated(A_next, u_next, lower, upper)
        else:
            problem = updated(A_next, u_next)
        # The call as the loop sees it (solve_time leaves out entering it and building
        # the result, about 1 us): what the allocator costs the controller.
        called = perf_counter()
        allocation = (allocate if k % every == 0 else reallocate)(problem, previous)
        called = perf_counter() - called
        tau = previous = allocation.tau
        if bounded:
            controller._previous_tau = tau
        status = allocation.status
        if status is current:
            run += 1
        else:
            if current is not None:
                statuses[current.value] += run
            current, run = status, 1
        info = allocation.info
        commands = info.get("commands")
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
        if commands is None:
            if alive is None:
                commands = no_commands
            else:
                commands = thrusters.commands(tau[:6], alive)
        else:  # the allocator's own commands (as Plant.step takes them)
            commands = np.asarray(commands, dtype=float).ravel()
            if commands.shape != (8,):
                _finish_step(k_.LOOP_BAD_SHAPE, k, plant, prepare, tau, commands, time,
                             desired, limit_position, limit_angle, work)
        if type(tau) is not np.ndarray or tau.dtype is not _FLOAT64 or tau.ndim != 1:
            tau = np.asarray(tau, dtype=float).ravel()  # an allocator's own types: convert
        code = loop_step(loop_constants, plant_data, state, demand_data, work, record, tau,
                         commands, called, allocation.residual,
                         allocation.bound_violation)
        if code != 0.0:
            if code == k_.LOOP_LAST:
                record[k, k_.R_COMMANDS:k_.R_COMMANDS + 8] = (
                    thrusters.commands(tau[:6]) if commands is no_commands else commands)
            else:
                _finish_step(code, k, plant, prepare, tau,
                             None if commands is no_commands else commands, time, desired,
                             limit_position, limit_angle, work)
    if current is not None:
        statuses[current.value] += run
    controller._previous_tau = previous

    def series(column: int, width: int | None = None) -> np.ndarray:
        # The result's series are views of the record (disjoint columns), not copies.
        if width is None:
            return record[:, column]
        return record[:, column:column + width]

    q_rec, qd_rec, q_all_rec = series(k_.R_Q, 4), series(k_.R_QD, 4), series(k_.R_Q_ALL, 10)
    measured_rec, u_rec = series(k_.R_MEASURED), series(k_.R_U, 4)
    tau_rec, applied_rec = series(k_.R_TAU, 12), series(k_.R_APPLIED, 12)
    cmd_rec, alloc_time = series(k_.R_COMMANDS, 8), series(k_.R_ALLOC_TIME)
    residual_rec, bound_rec = series(k_.R_RESIDUAL), series(k_.R_BOUND)
    unmet_rec, violation = series(k_.R_UNMET, 4), series(k_.R_CLOSURE)
    searched_rec = np.arange(T) % every == 0
    error = q_rec - desired
    result = SimulationResult(
        allocator=label, time=trajectory.time.copy(), q_u=q_rec,
        q_u_desired=series(k_.R_DESIRED, 4),
        q_u_error=error, qd_u=qd_rec, q_all=q_all_rec,
        valve_angle_deg=np.degrees(q_rec[:, 3]), valve_error_deg=np.degrees(error[:, 3]),
        valve_measured_deg=np.degrees(measured_rec), u=u_rec, tau=tau_rec,
        tau_applied=applied_rec, thruster_commands=cmd_rec, weights=weights_rec,
        alloc_time=alloc_time, searched=searched_rec, residual=residual_rec,
        bound_violation=bound_rec, constraint_violation=violation, status_counts=statuses,
        unmet=unmet_rec)
    result.summary.update(summarize(result, dt))
    result.summary["duration_s"] = float(duration)
    result.summary["seed"] = int(seed)
    result.summary["wall_time_s"] = perf_counter() - wall_start
    return result


def _finish_step(code: float, k: int, plant: Plant, prepare, tau, commands, time, desired,
                 limit_position: float, limit_angle: float, work: np.ndarray) -> None:
    """Step ``k`` in Python from where :func:`models.kernels.loop_step` left it (its
    ``code``): the plant's methods finish it and raise the reference's errors (a bad
    shape, a diverged or refused state, a measure the controller's model refuses)."""
    if code == kernels.LOOP_BAD_SHAPE:
        plant.step(tau, None if commands is None else np.asarray(commands))  # raises
        raise ValueError(f"the closed-loop step refused its arguments (tau of shape "
                         f"{np.shape(tau)}, commands {np.shape(commands)})")
    if code == kernels.LOOP_SOLVE_FALLBACK:
        plant._solve_fallback()
    else:
        plant._advanced(float(work[kernels.W_CLOSURE]))
    plant.check(desired[k + 1], float(time[k + 1]), limit_position, limit_angle)
    prepare(k + 1)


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
    allocator_time_s : float
        Sum of the allocator calls' wall clock (``alloc_time``) over the run (s):
        against ``wall_time_s`` (added by :func:`simulate`), the closed loop's time split.
    max_allocation_residual : float
    max_bound_violation : float
        Largest excess of an allocation over its bounds (N, N m): 0 for the
        bound-respecting allocators, the bound-blind ones' worst otherwise.
    status_counts : dict of str to int
        Allocations per status (every :class:`allocation.Status` value, zeros included).
    failed_allocations : int
        Allocations that did not meet the demand or failed: status FAILED, INFEASIBLE
        or SATURATED (SATURATED counted since the saturating allocators came: it
        promises the bounds kept and the demand not met, as INFEASIBLE does).
    max_unmet : float
        Largest ``|b - A tau|`` of any allocation over the run, any row (N, N m): the
        demand the allocator gave up (0 with every demand met, up to its tolerance).
    unmet_integral : float
        ``sum_k sum_rows |b - A tau| dt`` (N s and N m s summed over the four rows of
        ``u``: x, y, psi, qV), how much and how long the demand went unmet.
    """
    # Reductions without temporaries of the series' size where one will do (the series
    # are strided views of the run's record; a temporary of several MB costs page faults).
    tau = result.tau
    joints = tau[:, JOINT_SLICE]
    error = result.valve_error_deg
    searched = result.alloc_time[result.searched]
    measured_error = result.valve_measured_deg - np.degrees(result.q_u_desired[:, 3])
    unmet = result.unmet
    max_abs_tau = np.array([_max_abs(column) for column in tau.T])  # 1.4 ms, not 2.6-6.5
    return {
        "allocator": result.allocator,
        "max_abs_tau": {name: float(v) for name, v in zip(ACTUATOR_NAMES, max_abs_tau,
                                                          strict=True)},
        "max_abs_joint_tau": float(max_abs_tau[JOINT_SLICE].max()),
        "max_abs_thrust_N": float(_max_abs(result.thruster_commands[:, :4])),
        "final_valve_error_deg": float(error[-1]),
        "final_valve_measured_error_deg": float(measured_error[-1]),
        "max_valve_error_deg": float(_max_abs(error)),
        "rms_valve_error_deg": float(np.sqrt(error.dot(error) / error.size)),
        "max_constraint_violation": float(result.constraint_violation.max()),
        "joint_torque_sq_sum": float(_sum_of_squares(joints) * dt),
        "vehicle_force_sq_sum": float(_sum_of_squares(tau[:, :2]) * dt),
        "alloc_time_median_s": float(np.median(result.alloc_time)),
        "alloc_time_search_median_s": float(np.median(searched)) if searched.size else 0.0,
        "alloc_time_max_s": float(result.alloc_time.max()),
        "allocator_time_s": float(result.alloc_time.sum()),
        "max_allocation_residual": float(result.residual.max()),
        "max_bound_violation": float(result.bound_violation.max()),
        "status_counts": dict(result.status_counts),
        "failed_allocations": int(result.status_counts["failed"]
                                  + result.status_counts["infeasible"]
                                  + result.status_counts["saturated"]),
        "max_unmet": float(_max_abs(unmet)) if unmet is not None else float("nan"),
        "unmet_integral": (float(np.abs(unmet).sum() * dt) if unmet is not None
                           else float("nan")),
        "n_steps": int(result.time.size),
    }


def _max_abs(series: np.ndarray) -> float:
    # abs of both: a series of signed zeros gives 0.0, not -0.0; a NaN propagates.
    return max(abs(float(series.max())), abs(float(series.min())))


def _sum_of_squares(series: np.ndarray) -> float:
    return float(np.einsum("ij,ij->", series, series))


@dataclass(frozen=True, eq=False)
class OperatingPoint:
    """The UVMS's allocation problem at one configuration (:func:`operating_point`).

    Attributes
    ----------
    time : float or None
        Time on the nominal valve turn (s); None for a configuration given directly.
    q_u, qd_u, qdd_u : ndarray, shape (4,)
        ``[x, y, psi, qV]`` (m, rad) and its first two derivatives.
    Gamma : ndarray, shape (12, 4)
        ``d q_r / d q_u`` (vehicle rows in the body frame), so that ``Gamma^T tau``
        is the generalized force of the efforts ``tau``.
    u : ndarray, shape (4,)
        The controller's demand there: its computed-torque law (:class:`Controller`)
        on the desired path itself (no tracking error), i.e. ``M_u qdd_u + D_u qd_u``
        plus the nominal valve friction at ``qd_u[3]`` (N, N m).
    actuators : ActuatorSet
        The UVMS's actuator set: names, cost (0 on the vehicle, 1 on the joints), the
        thrusters' wrench box and the joint limits (:func:`actuator_set`).
    problem : AllocationProblem
        ``actuators.problem(Gamma.T, u)``: ``A = Gamma^T``, ``b = u``.
    model : UvmsModel
        The nominal model it was computed on.
    """

    time: float | None
    q_u: np.ndarray
    qd_u: np.ndarray
    qdd_u: np.ndarray
    Gamma: np.ndarray
    u: np.ndarray
    actuators: ActuatorSet
    problem: AllocationProblem
    model: UvmsModel


def actuator_set(model: UvmsModel | ParamsLike = None) -> ActuatorSet:
    """The UVMS's actuator set, what a controller sets once: names
    (:data:`models.ACTUATOR_NAMES`), cost (``control.vehicle_cost`` on the six vehicle
    efforts, ``control.joint_cost`` on the six joints) and box limits
    (:func:`models.allocation_bounds`): the one :class:`Controller` allocates with.

    ``model`` is a :class:`UvmsModel`, or anything :func:`run_params` takes.
    """
    if not isinstance(model, UvmsModel):
        model = UvmsModel.from_params(run_params(model))
    # The controller builds it (allocator unused): one definition of cost and limits.
    return Controller(model, None, 1).actuators  # type: ignore[arg-type]


def operating_point(t: float | None = None, *, params: ParamsLike = None,
                    overrides: Mapping[str, Any] | None = None, duration: float = 60.0,
                    turn_deg: float | None = None, q_u=None, qd_u=None,
                    qdd_u=None) -> OperatingPoint:
    """``Gamma``, the demand ``u`` and the allocation problem of the UVMS at a configuration.

    >>> point = operating_point(t=30.0)     # the nominal valve turn, 30 s into 60 s
    >>> point.Gamma.shape, point.u.shape, point.problem.A.shape
    ((12, 4), (4,), (4, 12))

    Parameters
    ----------
    t : float, optional
        Time on the nominal valve turn of a ``duration`` s run (:func:`simulate`'s
        desired path, the same parameters), snapped to the control step. Default: the
        middle of the run, the valve turning at full speed. Ignored with ``q_u``.
    params, overrides, turn_deg
        As :func:`simulate`.
    duration : float
        The run the turn is centred in (s).
    q_u, qd_u, qdd_u : array_like, shape (4,), optional
        A configuration of your own instead (``qd_u``, ``qdd_u`` default zero: at rest,
        where ``u`` is zero).

    Raises
    ------
    ModelError, ParameterError
        As :func:`simulate`; ``WorkspaceError`` / ``SingularityError`` for a
        configuration outside an arm's workspace.
    ValueError
        ``t`` outside ``[0, duration]``, or arrays of the wrong shape.
    """
    p = run_params(params, overrides, turn_deg)
    model = UvmsModel.from_params(p)
    time: float | None = None
    if q_u is not None:
        q, qd, qdd = (np.zeros(4) if value is None else np.array(value, dtype=float)
                      for value in (q_u, qd_u, qdd_u))
        for name, value in (("q_u", q), ("qd_u", qd), ("qdd_u", qdd)):
            if value.shape != (4,) or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be 4 finite numbers, got {value.tolist()!r}")
    else:
        _check_duration(p, duration)
        dt = float(p["simulation.plant_step"])
        when = 0.5 * duration if t is None else t
        if isinstance(when, bool) or not isinstance(when, int | float) \
                or not 0.0 <= when <= duration:
            raise ValueError(f"t must be a time in [0, duration = {duration:g}] s, got {t!r}")
        path = desired_trajectory(model, float(duration), dt)
        k = min(round(when / dt), path.time.size - 1)
        time, q, qd, qdd = float(path.time[k]), path.q[k], path.qd[k], path.qdd[k]
    law = Controller(model, None, 1)  # type: ignore[arg-type]  # its demand only
    u = law.demand(q, qd, q, qd, qdd)  # fills law.data (Gamma) at q
    Gamma = law.data.Gamma.copy()
    problem = law.actuators.problem(Gamma.T, u)
    return OperatingPoint(time, q.copy(), qd.copy(), qdd.copy(), Gamma, u, law.actuators,
                          problem, model)


def allocation_problem(t: float | None = None, **options: Any) -> AllocationProblem:
    """The UVMS's allocation problem at a configuration: :func:`operating_point`'s
    ``problem`` (``A = Gamma^T``, ``b = u``), with the same arguments.

    >>> allocation_problem(t=30.0).names[:3]
    ('Fx', 'Fy', 'Fz')
    """
    return operating_point(t, **options).problem
