"""``nlp:ipopt``: the allocation problem as a CasADi NLP solved by IPOPT.

On the plain problem it is the QP of :mod:`allocation.qp` (same tie-break cost),
solved by an interior-point method: an independent check of the QP allocators. With
an :class:`~allocation.actuators.ActuatorModel` the components ``tau[indices]`` are no
longer variables but the model's nonlinear ``effort(v)`` of its commands ``v``, with
the model's command box and constraints (e.g. per-thruster magnitude, tilt-rate
limits): the exact reference for the thruster level.

The NLP is built once per problem shape ``(m, n)``: ``A``, the cost, the previous
commands and ``dt`` are parameters; ``b`` and the bounds enter as constraint bounds.
Unreachable demand: two stages (least ``||A tau - b||^2`` under all constraints, then
least cost with ``A tau = A tau_1``), status INFEASIBLE; without a model, stage 1 is
the bounded least squares of :mod:`allocation.qp.formulation`. With a model both stages
are local (the NLP is nonconvex): stage one runs from the last commands and, when that
misses the demand, again from the model's initial commands (a zero-thrust start can
stop at a local minimum), keeping the smaller residual; stage two starts from stage
one's point. When the demand turns out to be met, the status is OPTIMAL (SUBOPTIMAL if
stage two failed), never INFEASIBLE. A least-cost point IPOPT leaves just outside the
demand tolerance (relative, with no floor: at ``b = 0`` it is round-off) is polished by
the verified Newton step below.

With a model, successive calls (a controller's steps) *track* the last optimum
(``tracking=True``, the default): Newton's method on the KKT conditions of its active
set, from it, accepted only when the first- and second-order conditions of a strict
local minimum check out at the new point (:mod:`allocation.nlp_newton`); otherwise,
and on the first call, IPOPT solves the NLP. ``info["path"]`` says which ("newton" or
"ipopt").
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from . import nlp_newton
from .actuators import ActuatorModel
from .base import NUMERICAL_ERRORS, Allocator, AllocatorTags, Outcome
from .problem import AllocationProblem
from .qp.formulation import (
    is_feasible,
    optimal,
    polish,
    recover,
    row_reduced,
    tie_break_cost,
    within_bounds,
)
from .result import Status
from .settings import RESIDUAL_TOL, solver_settings

_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@cache
def ipopt_available() -> bool:
    """Whether this CasADi build has the IPOPT plugin."""
    return bool(ca.has_nlpsol("ipopt"))


@dataclass
class _Built:
    """The two NLP solvers of one problem shape and how to read their variables."""

    least_cost: ca.Function
    least_residual: ca.Function
    max_scale: ca.Function
    free: np.ndarray          # indices of tau that are NLP variables
    n_commands: int
    constraint_lower: np.ndarray   # bounds of the model's extra constraints
    constraint_upper: np.ndarray
    tau_of: ca.Function       # (x, p) -> tau
    kkt: ca.Function          # (x, p, lam_g) -> least_cost's KKT values (nlp_newton)


class _Tracker:
    """The last optimum of one NLP shape, and Newton's method from it
    (:mod:`allocation.nlp_newton`) on the next problem.

    ``x``, ``p`` and ``lam_g`` are the KKT evaluation's own input buffers and ``values``
    its output (``kkt.buffer()``: no copies per call); they are only written in place.
    """

    #: Newton steps per active set, and active-set changes per call, before giving up.
    MAX_STEPS, MAX_CHANGES = 8, 4
    #: A step this small (relative to ``1 + max |x|``) ends Newton's method: the next
    #: (quadratic convergence) would be below round-off.
    STEP_TOL = 1e-9
    PRIMAL_TOL, DUAL_TOL = 1e-10, 1e-9
    #: IPOPT's solution this close to a bound (relative) holds it (tol 1e-12 and a bound
    #: relaxation of 1e-12 leave active constraints much closer).
    CLOSENESS = 1e-8

    def __init__(self, built: _Built, solution) -> None:
        """From IPOPT's solution ``(x, p, lbx, ubx, lbg, ubg, lam_g)`` of ``least_cost``."""
        x, p, lbx, ubx, lbg, ubg, lam_g = solution
        nlp_newton.freshness.ensure()  # once a process: the kernels below call dense's
        nx, ng = x.size, lam_g.size
        self.built, self.nx, self.ng = built, nx, ng
        self.produced = np.setdiff1d(np.arange(built.tau_of.size1_out(0)), built.free)
        parts = nlp_newton.layout(nx, ng)
        self.store = np.zeros(4 * nx + 3 * ng)
        for name, value in (("x", x), ("lam_g", lam_g), ("lbx", lbx), ("ubx", ubx),
                            ("lbg", lbg), ("ubg", ubg)):
            self.store[parts[name]] = value
        self.x = self.store[parts["x"]]
        self.p = np.array(p, dtype=float)
        self.values = np.zeros(built.kkt.nnz_out(0))
        self.work = np.empty(nlp_newton.work_size(nx, ng))
        buffer, self.evaluate = built.kkt.buffer()
        for position, array in enumerate((self.x, self.p, self.store[parts["lam_g"]])):
            buffer.set_arg(position, memoryview(array))
        buffer.set_res(0, memoryview(self.values))
        self._buffer = buffer  # keeps the evaluation's memory alive
        self.evaluate()
        values = self.values
        # IPOPT's bound multipliers are not used: stationarity gives the held ones.
        jacobian = values[nx + ng:nx + ng + ng * nx].reshape(nx, ng)
        lam_x = -(values[:nx] + jacobian @ lam_g)
        self.states = np.concatenate([
            nlp_newton.states_from_solution(values[nx:nx + ng], lam_g, lbg, ubg,
                                            self.CLOSENESS),
            nlp_newton.states_from_solution(x, lam_x, lbx, ubx, self.CLOSENESS)])

    def step(self, problem: AllocationProblem, previous_commands: np.ndarray,
             dt: float) -> Outcome | None:
        """The tracked optimum of ``problem``, OPTIMAL; None if it does not verify."""
        nx, ng, free, produced = self.nx, self.ng, self.built.free, self.produced
        values, store, states, work = self.values, self.store, self.states, self.work
        nlp_newton.load_problem(problem.A, problem.b, problem.lower, problem.upper,
                                tie_break_cost(problem), previous_commands, dt, free,
                                produced, self.p, store, states, nx, ng)
        steps = 0
        for changes in range(self.MAX_CHANGES + 1):
            for _ in range(self.MAX_STEPS):
                self.evaluate()
                size = nlp_newton.newton_step(values, store, states, work, nx, ng)
                steps += 1
                if not size >= 0.0:
                    return None
                if size <= self.STEP_TOL:
                    break
            else:
                return None
            self.evaluate()
            verdict, index, side = nlp_newton.verify(values, store, states, work, nx, ng,
                                                     self.PRIMAL_TOL, self.DUAL_TOL)
            if verdict == nlp_newton.ACCEPT:
                break
            if verdict == nlp_newton.REJECT or changes == self.MAX_CHANGES:
                return None
            states[index] = side if verdict == nlp_newton.ADD else nlp_newton.INACTIVE
        tau = np.empty(problem.n)
        residual, scale, violation, objective = nlp_newton.efforts(
            problem.A, problem.b, problem.lower, problem.upper, problem.actuators.cost, values,
            store, free, produced, tau, nx)
        tolerance = RESIDUAL_TOL * scale
        if not (residual <= tolerance and within_bounds(problem, violation)):
            return None
        info = {"solver": NlpAllocator.name, "path": "newton", "iterations": steps,
                "active_set_changes": changes, "commands": self.x[free.size:].copy()}
        return Outcome(tau, Status.OPTIMAL, info, residual, violation, objective, tolerance,
                       proven=True)


class NlpAllocator(Allocator):
    """The allocation problem solved by IPOPT through CasADi.

    Parameters
    ----------
    actuator_model : ActuatorModel, optional
        Nonlinear model producing ``tau[actuator_model.indices]`` from its commands.
    dt : float, optional
        Seconds between calls, for the model's rate limits; None disables them.
    tracking : bool
        With a model, track the last optimum by a verified Newton step before IPOPT
        (module docs). False: IPOPT at every call.
    verbose : bool
        Let CasADi print (its WARNING lines, e.g. "NLP is overconstrained" when dead
        actuators and equality rows outnumber the variables). By default what it
        prints during a solve is kept in ``info["casadi_output"]`` instead (the
        process's ``sys.stdout`` and ``sys.stderr`` are swapped during the solve: other
        threads' prints meanwhile land there too).
    **ipopt_options
        IPOPT options overriding ``[ipopt]`` of ``data/defaults.toml``.

    The last commands are kept between calls (``previous_commands``, reset by
    :meth:`reset`) and reported in ``info["commands"]``.
    """

    name = "nlp:ipopt"
    tags = AllocatorTags(exact=True, takes_actuator_model=True)

    def __init__(self, actuator_model: ActuatorModel | None = None, dt: float | None = None,
                 tracking: bool = True, verbose: bool = False, **ipopt_options) -> None:
        if actuator_model is not None and not isinstance(actuator_model, ActuatorModel):
            raise ValueError("actuator_model must implement allocation.actuators.ActuatorModel")
        if dt is not None and not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.actuator_model = actuator_model
        self.dt = dt
        self.verbose = bool(verbose)
        self.tracking = bool(tracking)
        self.ipopt_options = solver_settings("ipopt") | ipopt_options
        self._built: dict[tuple[int, int], _Built] = {}
        # The last least-cost solve's (x, p, bounds, lam_g), set by _run: what the
        # polish and tracking start from.
        self._solution: tuple | None = None
        self.reset()
        if ipopt_options:
            self._probe(ipopt_options)

    def _probe(self, options: dict) -> None:
        """Refuse, now rather than at every allocation, options IPOPT rejects."""
        x = ca.SX.sym("x")
        try:
            solver = ca.nlpsol("probe", "ipopt", {"x": x, "f": x * x},
                               {"ipopt": self.ipopt_options, "print_time": False})
            solver(x0=1.0)
            status = solver.stats()["return_status"]
        except Exception as exc:
            raise ValueError(f"nlp:ipopt: bad option(s) {sorted(options)}: {exc}") from None
        if status == "Invalid_Option":
            raise ValueError(f"nlp:ipopt: IPOPT refuses option(s) {sorted(options)}")

    def prepare_for(self, problem: AllocationProblem) -> None:
        """Build the NLP of ``problem``'s shape and, with a model and ``tracking``, solve
        ``problem`` with IPOPT and keep its optimum to track: the next :meth:`allocate`
        of a nearby problem is then a Newton step (:mod:`allocation.nlp_newton`). The
        previous commands (rate limits) stay as they were."""
        self._check_preparable(problem)  # no rehearsal: each would be an IPOPT solve
        self._built_for(problem)
        if self.actuator_model is None or not self.tracking:
            return
        previous = self.previous_commands.copy()
        try:
            self._solve(problem, None)
        except (ValueError, *NUMERICAL_ERRORS):
            self._tracked = None  # left for the real calls to report
        self.previous_commands = previous

    def _warm_up_actuators(self) -> int:
        model = self.actuator_model
        return 5 if model is None or not model.indices else max(model.indices) + 1

    def warm_up(self) -> None:
        """The base class's warm-up, and with a model the tracking kernels
        (:func:`allocation.nlp_newton.compile_kernels`): the NLP itself is built on the
        first call of each problem shape, which IPOPT solves."""
        super().warm_up()
        if self.actuator_model is not None and self.tracking:
            nlp_newton.compile_kernels()

    def reset(self) -> None:
        """Forget the previous commands (rate limits start from the model's initial ones)."""
        model = self.actuator_model
        self.previous_commands = (np.zeros(0) if model is None
                                  else np.asarray(model.initial_commands(), dtype=float))
        self._tracked: _Tracker | None = None

    def _build(self, m: int, n: int) -> _Built:
        model = self.actuator_model
        produced = np.array(model.indices if model else (), dtype=int)
        if produced.size and (produced.min() < 0 or produced.max() >= n):
            raise ValueError(f"actuator_model.indices {produced.tolist()} out of range for n={n}")
        free = np.setdiff1d(np.arange(n), produced)
        k = len(model.command_names) if model else 0
        tau_free, commands = ca.SX.sym("tau", free.size), ca.SX.sym("v", k)
        A, cost = ca.SX.sym("A", m, n), ca.SX.sym("cost", n)
        previous, dt, demand = ca.SX.sym("v_prev", k), ca.SX.sym("dt"), ca.SX.sym("b", m)
        parts = [None] * n
        for position, index in enumerate(free):
            parts[index] = tau_free[position]
        extra, command_cost = ca.SX(0, 1), ca.SX(0)
        extra_lower = extra_upper = np.zeros(0)
        if model:
            effort = model.effort(commands)
            for position, index in enumerate(produced):
                parts[index] = effort[position]
            extra, extra_lower, extra_upper = model.constraints(commands, previous, dt)
            command_cost = model.command_cost(commands)
        tau = ca.vertcat(*parts)
        x = ca.vertcat(tau_free, commands)
        p = ca.vertcat(ca.vec(A), cost, previous, dt, demand)
        options = {"ipopt": self.ipopt_options, "print_time": False}
        produced_tau = tau[produced.tolist()] if produced.size else ca.SX(0, 1)
        least_cost = ca.nlpsol("least_cost", "ipopt", {
            "x": x, "p": p, "f": ca.sumsqr(ca.sqrt(cost) * tau) + command_cost,
            "g": ca.vertcat(A @ tau, produced_tau, extra)}, options)
        least_residual = ca.nlpsol("least_residual", "ipopt", {
            "x": x, "p": p, "f": ca.sumsqr(A @ tau - demand),
            "g": ca.vertcat(produced_tau, extra)}, options)
        # The direction policy's stage 1: the largest alpha with alpha b attainable.
        alpha = ca.SX.sym("alpha")
        max_scale = ca.nlpsol("max_scale", "ipopt", {
            "x": ca.vertcat(x, alpha), "p": p, "f": -alpha,
            "g": ca.vertcat(A @ tau - alpha * demand, produced_tau, extra)}, options)
        f = ca.sumsqr(ca.sqrt(cost) * tau) + command_cost
        g = ca.vertcat(A @ tau, produced_tau, extra)
        multipliers = ca.SX.sym("lam_g", g.numel())
        hessian = ca.hessian(f + ca.dot(multipliers, g), x)[0]
        kkt = ca.Function("kkt", [x, p, multipliers], [ca.vertcat(
            ca.gradient(f, x), g, ca.vec(ca.densify(ca.jacobian(g, x))),
            ca.vec(ca.densify(hessian)))])
        return _Built(least_cost, least_residual, max_scale, free, k,
                      np.asarray(extra_lower, dtype=float).ravel(),
                      np.asarray(extra_upper, dtype=float).ravel(),
                      ca.Function("tau_of", [x, p], [tau]), kkt)

    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        built = self._built_for(problem)
        tracked = self._tracked
        if tracked is not None:
            self._tracked = None  # kept only if this call ends at a tracked optimum again
            if tracked.built is built:
                outcome = tracked.step(problem, self.previous_commands, self._dt())
                if outcome is not None:
                    self._tracked = tracked
                    return self._done(outcome)

        def solve(target: AllocationProblem, start: np.ndarray | None = None):
            # A row-reduced target has fewer rows: it needs its own NLP.
            return self._run(self._built_for(target), target,
                             warm_start if start is None else start, "least_cost")

        # Dependent equality rows leave IPOPT a rank-deficient constraint Jacobian, from
        # which it has reported non-optimal points as optimal: solve an equivalent
        # full-row-rank problem (when b is consistent; otherwise recovery sorts it out).
        reduced = row_reduced(problem)
        tau, info = solve(problem if reduced is None else reduced)
        y = info.pop("y", None)
        if self.actuator_model is None:
            outcome = optimal(problem, tau, info, None if reduced is not None else y)
        else:
            # The thruster-level NLP is not the QP the duality certificate is written
            # for: OPTIMAL is IPOPT's KKT point (tol 1e-12) that meets the demand and
            # the bounds, a local optimum of the nonlinear model (documented).
            # (A least-cost solve that stalls, e.g. from a degenerate start, goes to the
            # two stages: stage one retries from the model's initial commands, and stage
            # two is OPTIMAL when it meets the demand after all.)
            outcome = None
            if reduced is None:
                outcome = self._least_cost_outcome(built, problem, tau, info)
            elif is_feasible(problem, tau):
                outcome = Outcome(tau, Status.OPTIMAL, info, proven=True)
        if outcome is not None:
            return self._done(outcome)
        if self.actuator_model is None:
            return self._done(recover(problem, solve, info,
                                      tau if is_feasible(problem, tau) else None))
        tau_1 = None
        if problem.demand_policy == "direction":
            tau_1, info_1 = self._run(built, problem, warm_start, stage="max_scale")
            target = None if tau_1 is None else info_1["demand_scale"] * problem.b
        if tau_1 is None:  # least residual (also when no multiple of b is attainable)
            tau_1, info_1 = self._least_residual(built, problem, warm_start)
            target = None if tau_1 is None else problem.A @ tau_1
        if tau_1 is None:
            raise RuntimeError(f"IPOPT failed on both stages: {info_1.get('return_status')}")
        commands_1 = info_1["commands"]
        reachable = problem.with_policy().with_demand(target)
        # From stage one's point: it reaches the target (a degenerate start can stall).
        tau_2, info_2 = self._run(built, reachable, tau_1, "least_cost", commands_1)
        stage_two = (self._least_cost_outcome(built, reachable, tau_2, info_2)
                     if reachable.m == problem.m else None)
        if stage_two is not None:
            # Stage two is the least-cost NLP of the demand reached (the next step tracks
            # from its optimum, when tracking).
            tau_2, info_2 = stage_two.tau, stage_two.info
        if stage_two is not None or is_feasible(reachable, tau_2):
            info_2.update(stage="two-stage", least_residual=problem.residual(tau_1))
            if "demand_scale" in info_1:
                info_2["demand_scale"] = info_1["demand_scale"]
            # The least residual can meet the demand after all (the first solve had
            # stopped short): then stage two is a KKT point of the demand itself.
            status = Status.OPTIMAL if is_feasible(problem, tau_2) else Status.INFEASIBLE
            return self._done(Outcome(tau_2, status, info_2, proven=True))
        info_1.update(stage="two-stage", stage_two="failed, least residual kept",
                      commands=commands_1, least_residual=problem.residual(tau_1))
        # A point that meets the demand is no proof that it cannot be met: not INFEASIBLE.
        status = Status.SUBOPTIMAL if is_feasible(problem, tau_1) else Status.INFEASIBLE
        return self._done(Outcome(tau_1, status, info_1, proven=status is Status.INFEASIBLE))

    def _least_cost_outcome(self, built: _Built, target: AllocationProblem,
                            tau: np.ndarray | None, info: dict) -> Outcome | None:
        """IPOPT's least-cost point of ``target`` as an OPTIMAL outcome: as it is when it
        meets the demand and the bounds, else polished by Newton's method from it (the
        tracking step, verified: IPOPT stops within its tolerances, and a relative
        demand tolerance with no floor, as at ``b = 0``, can be tighter); None when
        neither checks out. Starts tracking from it (with ``tracking``)."""
        solution = self._solution
        if solution is None or tau is None:
            return None
        tracker = None
        if is_feasible(target, tau):
            outcome = Outcome(tau, Status.OPTIMAL, info, proven=True)
            if self.tracking:
                tracker = _Tracker(built, solution)
        else:
            tracker = _Tracker(built, solution)
            outcome = tracker.step(target, self.previous_commands, self._dt())
            if outcome is None:
                return None
            outcome.info.update({key: value for key, value in info.items()
                                 if key not in outcome.info}, path="ipopt, newton polish")
        if self.tracking:
            self._tracked = tracker
        return outcome

    def _least_residual(self, built: _Built, problem: AllocationProblem, warm_start):
        """Stage one: IPOPT's least residual, and once more from the model's initial
        commands when the first does not meet the demand (the NLP is nonconvex: a
        degenerate start can stop at a local minimum); the smaller residual."""
        tau_1, info_1 = self._run(built, problem, warm_start, stage="least_residual")
        if tau_1 is not None and is_feasible(problem, tau_1):
            return tau_1, info_1
        retry, info_retry = self._run(built, problem, None, "least_residual",
                                      self._initial_commands())
        if retry is not None and (tau_1 is None or problem.weighted_residual(retry)
                                  < problem.weighted_residual(tau_1)):
            return retry, info_retry
        return tau_1, info_1

    def _initial_commands(self) -> np.ndarray:
        return np.asarray(self.actuator_model.initial_commands(), dtype=float)

    def _built_for(self, problem: AllocationProblem) -> _Built:
        key = (problem.m, problem.n)
        if key not in self._built:
            self._built[key] = self._build(*key)
        return self._built[key]

    def _done(self, outcome: Outcome) -> Outcome:
        if "commands" in outcome.info:
            self.previous_commands = np.asarray(outcome.info["commands"], dtype=float)
        return outcome

    def _dt(self) -> float:
        return self.dt if self.dt is not None else np.inf

    def _run(self, built: _Built, problem: AllocationProblem, warm_start, stage: str,
             start_commands: np.ndarray | None = None):
        model = self.actuator_model
        free = built.free
        dt = self._dt()
        A, b = problem.A, problem.b
        if stage == "least_residual" and problem.demand_weights is not None:
            # The weighted residual ||D (A tau - b)||: the same NLP with D A and D b.
            A, b = A * problem.demand_weights[:, None], b * problem.demand_weights
        p = np.concatenate([A.ravel(order="F"), tie_break_cost(problem),
                            self.previous_commands, [dt], b])
        start_tau = (np.clip(np.zeros(problem.n), problem.lower, problem.upper)
                     if warm_start is None else np.asarray(warm_start, dtype=float))
        x0 = np.concatenate([start_tau[free], self.previous_commands
                             if start_commands is None else start_commands])
        lbx = np.concatenate([problem.lower[free],
                              model.command_lower if model else np.zeros(0)])
        ubx = np.concatenate([problem.upper[free],
                              model.command_upper if model else np.zeros(0)])
        produced = np.setdiff1d(np.arange(problem.n), free)
        bounds_lower = np.concatenate([problem.lower[produced], built.constraint_lower])
        bounds_upper = np.concatenate([problem.upper[produced], built.constraint_upper])
        if stage == "least_cost":
            solver = built.least_cost
            lbg = np.concatenate([problem.b, bounds_lower])
            ubg = np.concatenate([problem.b, bounds_upper])
        elif stage == "max_scale":
            solver = built.max_scale
            x0, lbx, ubx = np.r_[x0, 0.0], np.r_[lbx, 0.0], np.r_[ubx, 1.0]
            lbg = np.concatenate([np.zeros(problem.m), bounds_lower])
            ubg = np.concatenate([np.zeros(problem.m), bounds_upper])
        else:
            solver = built.least_residual
            lbg, ubg = bounds_lower, bounds_upper
        if self.verbose:
            result = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
            printed = ""
        else:
            # CasADi prints its messages through Python's sys.stdout and sys.stderr.
            output = io.StringIO()
            with contextlib.redirect_stdout(output), contextlib.redirect_stderr(output):
                result = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
            printed = output.getvalue().strip()
        stats = solver.stats()
        x = np.asarray(result["x"], dtype=float).ravel()
        info = {"solver": self.name, "return_status": stats["return_status"],
                "iterations": int(stats["iter_count"])}
        if printed:
            info["casadi_output"] = printed
        if stage == "max_scale":
            info["demand_scale"] = float(np.clip(x[-1], 0.0, 1.0))
            x = x[:-1]
        if model:
            info["commands"] = x[free.size:]
            if stage == "least_cost":
                info["path"] = "ipopt"
                # What tracking starts from, if this ends OPTIMAL (_Tracker.start).
                self._solution = (x, p, lbx, ubx, lbg, ubg,
                                  np.asarray(result["lam_g"], dtype=float).ravel())
        tau = np.asarray(built.tau_of(x, p), dtype=float).ravel()
        if model is None and stage == "least_cost":
            info["y"] = np.asarray(result["lam_g"], dtype=float).ravel()[:problem.m]
            # IPOPT stops inside the relaxed bounds; the active-set polish makes the
            # result exact (and works from an early stop as well).
            polished = polish(problem, tau)
            info["polished"] = polished is not None
            if polished is not None:
                return polished, info
        if stats["return_status"] not in _SUCCESS or not np.all(np.isfinite(x)):
            return None, info
        return tau, info
