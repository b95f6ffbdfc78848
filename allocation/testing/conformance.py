"""A conformance suite for allocator authors, in the manner of scikit-learn's
``check_estimator``.

    from allocation import make_allocator
    from allocation.testing.conformance import check_allocator

    check_allocator(lambda: make_allocator("qp"), count=26)   # raises if anything fails
    check_allocator(MyAllocator, count=1000, families=["mixed", "unreachable"])

:func:`check_allocator` runs every check below on problems of
:mod:`allocation.testing.families` (valid problems far from any one vehicle's, with
reachability known by construction) and raises one :class:`AssertionError` listing
what failed. Each check is public and raises AssertionError with a precise message
(family, case seed, sizes, numbers), so a failing one can be run alone and replayed
with :func:`replay`:

* :func:`check_interface`: ``name``, ``tags``, ``allocate`` / ``reallocate`` return an
  :class:`~allocation.result.Allocation` whose fields agree with its ``tau``;
* :func:`check_bad_input`: ``allocate(None)``, a ``warm_start`` of the wrong shape, NaN
  or inf raise ValueError;
* :func:`check_statuses`: finite outputs and truthful statuses on every case
  (:func:`result_violations` says what each status promises and how it is checked);
* :func:`check_warm_starts`: the same with warm starts (the optimum, zeros, another
  problem's ``tau``);
* :func:`check_reallocate`: the same from ``reallocate`` after ``allocate`` on another
  problem of the same ``n`` (a searching allocator's reuse);
* :func:`check_shape_changes`: one allocator object fed problems of different ``n``
  and ``m`` in any order answers as fresh objects do;
* :func:`check_repeatable`: the same problem twice gives the same ``tau``.

Optimality is proven independently of the package's solvers and certificate
(:mod:`allocation.testing.optimality`).

:func:`campaign` runs the status checks on many cases and counts instead of raising:
the figures the issue's targets are stated in.
"""

from __future__ import annotations

import math
import traceback
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.optimize import lsq_linear

from ..base import AllocatorTags
from ..problem import AllocationProblem
from ..result import Allocation, Status
from ..settings import BOUND_TOL
from .families import ALL_FAMILIES, Case, draw_case
from .optimality import allowance, demand_tolerance, prove_optimal

#: Relative and absolute slack of "least possible residual" for INFEASIBLE results.
LEAST_RESIDUAL_RTOL = 1e-6
#: The share of FAILED results a campaign (and :func:`check_allocator`) tolerates.
MAX_FAILED_SHARE = 1e-3
_SEED_STRIDE = 1_000_000


# -- cases ------------------------------------------------------------------------------


@dataclass(frozen=True)
class SeededCase:
    """A generated case and how to draw it again: ``replay(family, seed)``."""

    family: str
    seed: int
    case: Case

    @property
    def problem(self) -> AllocationProblem:
        return self.case.problem

    def __str__(self) -> str:
        p = self.case.problem
        return (f"{self.family} seed {self.seed} (m={p.m}, n={p.n}, "
                f"{'reachable' if self.case.reachable else 'unreachable'})")


def replay(family: str, seed: int) -> Case:
    """The case ``family``, ``seed`` of a report: ``draw_case(family, default_rng(seed))``."""
    return draw_case(family, np.random.default_rng(seed))


def seeded_cases(count: int, seed: int = 0,
                 families: Sequence[str] | None = None) -> list[SeededCase]:
    """``count`` cases cycling over ``families`` (default all, :data:`ALL_FAMILIES`
    of :mod:`~allocation.testing.families`), each drawn from its own
    seed ``seed * 1e6 + k`` so that any one can be replayed alone."""
    names = list(ALL_FAMILIES) if families is None else list(families)
    unknown = [name for name in names if name not in ALL_FAMILIES]
    if unknown:
        raise ValueError(f"unknown problem families {unknown}; known: "
                         f"{', '.join(ALL_FAMILIES)}")
    out = []
    for k in range(count):
        family = names[k % len(names)]
        case_seed = seed * _SEED_STRIDE + k
        out.append(SeededCase(family, case_seed, replay(family, case_seed)))
    return out


# -- tolerances of the contract -----------------------------------------------------------


def bound_tolerance(problem: AllocationProblem) -> float:
    """The contract's bound tolerance: ``tolerance.bound`` times the problem's bound scale."""
    return BOUND_TOL * problem.bound_scale


def _violation(problem: AllocationProblem, tau: np.ndarray) -> float:
    return max(0.0, float(np.max(np.maximum(problem.lower - tau, tau - problem.upper))))


def _residual(problem: AllocationProblem, tau: np.ndarray) -> float:
    return float(np.max(np.abs(problem.A @ tau - problem.b)))


def least_residual(problem: AllocationProblem, bounded: bool = True) -> np.ndarray:
    """An independent ``argmin ||A tau - b||_2`` (over the bounds when ``bounded``; dead
    actuators, ``lower == upper``, held at their value either way: a failed actuator
    is not a limit a bound-blind method may ignore).

    In unit-column units (an exact change of variables): the best of
    :func:`scipy.optimize.lsq_linear` by BVLS and by TRF and of the least-squares QP
    ``min ||A x - b||^2`` over the box solved by Clarabel through
    :mod:`qpsolvers` (BVLS alone has stopped at residuals of 2e-6 on reachable
    demands with near-dependent rows). Unbounded: ``numpy.linalg.lstsq``.
    """
    A, b = problem.A, problem.b
    norms = np.sqrt(np.einsum("ij,ij->j", A, A))
    lower, upper = problem.lower, problem.upper
    dead = lower == upper
    if not bounded or not (np.isfinite(lower).any() or np.isfinite(upper).any()):
        tau = np.where(dead, lower, 0.0)
        live = ~dead
        if live.any():
            scale = np.where(norms[live] > 0, norms[live], 1.0)
            rest = b - A[:, dead] @ tau[dead]
            tau[live] = np.linalg.lstsq(A[:, live] / scale, rest, rcond=None)[0] / scale
        return tau
    tau = np.clip(np.zeros(problem.n), lower, upper)
    tau[dead] = lower[dead]
    free = ~dead & (norms > 0)
    if not free.any():
        return tau
    scale = norms[free]
    M = A[:, free] / scale
    rest = b - A[:, ~free] @ tau[~free]
    low, high = lower[free] * scale, upper[free] * scale
    candidates = []
    for method in ("bvls", "trf"):
        try:
            candidates.append(lsq_linear(M, rest, bounds=(low, high), method=method,
                                         tol=1e-15, lsq_solver="exact").x)
        except (ValueError, np.linalg.LinAlgError):
            pass
    candidates.append(_least_squares_qp(M, rest, low, high))
    best = None
    for x in candidates:
        if x is None or not np.all(np.isfinite(x)):
            continue
        x = np.clip(x, low, high)
        if best is None or np.linalg.norm(M @ x - rest) < np.linalg.norm(M @ best - rest):
            best = x
    tau[free] = best / scale
    return tau


def _least_squares_qp(M, rest, low, high):
    """``min ||M x - rest||^2`` over the box by Clarabel, as ``min ||r||^2`` s.t.
    ``M x - r = rest`` (better conditioned than the normal equations); or None."""
    import qpsolvers

    if "clarabel" not in qpsolvers.available_solvers:
        return None
    m, k = M.shape
    P = np.zeros((k + m, k + m))
    P[k:, k:] = 2.0 * np.eye(m)
    # Clarabel takes sparse matrices (qpsolvers warns when it converts dense ones).
    qp = qpsolvers.Problem(P=sparse.csc_matrix(P), q=np.zeros(k + m),
                           A=sparse.csc_matrix(np.hstack([M, -np.eye(m)])), b=rest,
                           lb=np.r_[low, np.full(m, -np.inf)], ub=np.r_[high, np.full(m, np.inf)])
    try:
        solution = qpsolvers.solve_problem(qp, solver="clarabel", tol_gap_abs=1e-14,
                                           tol_gap_rel=1e-12, tol_feas=1e-12, max_iter=500,
                                           verbose=False)
    except Exception:  # a reference that fails is not used
        return None
    return None if solution.x is None else solution.x[:k]


# -- one result ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Violation:
    """One broken promise: a category (campaign counters) and a precise message."""

    category: str
    message: str


def result_violations(case: Case, result: Allocation, tags: AllocatorTags) -> list[Violation]:
    """Every promise ``result`` (an answer to ``case.problem``) breaks, checked
    independently of the allocator.

    * always: an :class:`Allocation` with finite ``tau`` of shape ``(n,)``, a
      :class:`Status`, finite ``objective``, ``residual``, ``bound_violation`` that agree
      with ``tau``, a finite ``solve_time >= 0``, an ``info`` dict;
    * OPTIMAL: demand met, bounds kept, optimal within 1e-6 relative gap (absolute
      floor ``1e-12 max(cost) max(tau^2)``), proven by
      :func:`allocation.testing.optimality.prove_optimal`;
    * SUBOPTIMAL: demand met and bounds kept;
    * BOUNDS_VIOLATED: demand met and bounds broken; never from an allocator whose tags
      say ``respects_bounds``;
    * INFEASIBLE: if ``respects_bounds``, only on a case unreachable by construction,
      with ``tau`` inside the bounds and the least residual ``||A tau - b||_2`` within
      the bounds (against :func:`least_residual`, relative ``1e-6`` plus the demand
      tolerance); otherwise only when no ``tau`` with the dead actuators held meets
      the demand, with the least such residual. Besides, an allocator that respects bounds must not
      return INFEASIBLE when :func:`least_residual` meets the demand;
    * SATURATED: bounds kept and demand not met (one that meets it is SUBOPTIMAL);
      never from an exact allocator (its unreachable answer is INFEASIBLE);
    * INFEASIBLE, besides, from an exact allocator, by the problem's demand policy
      (:attr:`~allocation.problem.AllocationProblem.demand_policy`): with
      ``demand_weights`` the least residual is the least weighted one; with
      ``"direction"``, ``A tau = alpha b`` with ``alpha`` in ``[0, 1)`` and
      ``(alpha + 1e-6) b`` out of reach within the bounds (checked by
      :func:`least_residual`); from an exact allocator, ``tau`` is also the least-cost
      point of the demand it reaches (proven by
      :func:`~allocation.testing.optimality.prove_optimal` on ``A tau``);
    * FAILED: ``info["error"]`` says why; ``tau`` inside the bounds;
    * the typed fields, when the result carries its problem: ``achieved = A tau``,
      ``unmet = b - A tau``, ``at_lower`` / ``at_upper`` the actuators within the bound
      tolerance of that bound.
    """
    out: list[Violation] = []
    p = case.problem
    if not isinstance(result, Allocation):
        return [Violation("malformed", f"returned {type(result).__name__}, not Allocation")]
    tau = result.tau
    if not isinstance(tau, np.ndarray) or tau.shape != (p.n,):
        return [Violation("malformed", f"tau has shape {np.shape(tau)}, expected ({p.n},)")]
    if not np.all(np.isfinite(tau)):
        return [Violation("non_finite", f"tau is not finite: {tau}")]
    if not isinstance(result.status, Status):
        return [Violation("malformed", f"status {result.status!r} is not a Status")]
    fields = {"objective": result.objective, "residual": result.residual,
              "bound_violation": result.bound_violation, "solve_time": result.solve_time}
    for name, value in fields.items():
        if not isinstance(value, (float, int, np.floating)) or not math.isfinite(value):
            out.append(Violation("non_finite", f"{name} is {value!r}"))
    if out:
        return out
    if result.solve_time < 0:
        out.append(Violation("malformed", f"solve_time {result.solve_time} < 0"))
    if not isinstance(result.info, dict):
        out.append(Violation("malformed", f"info is {type(result.info).__name__}, not dict"))
    residual, violation = _residual(p, tau), _violation(p, tau)
    demand_tol, bound_tol = demand_tolerance(p, tau), bound_tolerance(p)
    objective = p.objective(tau)
    if abs(result.objective - objective) > 1e-9 * abs(objective) + 1e-3 * allowance(p, tau):
        out.append(Violation("malformed", f"reported objective {result.objective!r} but "
                             f"sum cost tau^2 = {objective!r}"))
    if abs(result.residual - residual) > 1e-6 * residual + 1e-3 * demand_tol:
        out.append(Violation("malformed", f"reported residual {result.residual!r} but "
                             f"max|A tau - b| = {residual!r}"))
    if abs(result.bound_violation - violation) > 1e-6 * violation + 1e-3 * bound_tol:
        out.append(Violation("malformed", f"reported bound_violation {result.bound_violation!r}"
                             f" but tau leaves the bounds by {violation!r}"))
    out.extend(_typed_field_violations(p, result, bound_tol))
    met, kept = residual <= demand_tol, violation <= bound_tol
    status = result.status
    broken = []
    if not met:
        broken.append(f"demand residual {residual:.3g} > tolerance {demand_tol:.3g}")
    if not kept:
        broken.append(f"bound violation {violation:.3g} > tolerance {bound_tol:.3g}")
    if status is Status.OPTIMAL:
        if broken:
            out.append(Violation("untrue_optimal", "OPTIMAL but " + "; ".join(broken)))
        else:
            verdict = prove_optimal(p, tau)
            if not verdict.proven:
                kind = "above the optimum (a feasible reference is cheaper)" \
                    if verdict.disproven else "not proven optimal"
                out.append(Violation("untrue_optimal", f"OPTIMAL {kind}: {verdict.describe()}"))
    elif status is Status.SUBOPTIMAL:
        if broken:
            out.append(Violation("untrue_suboptimal", "SUBOPTIMAL but " + "; ".join(broken)))
    elif status is Status.BOUNDS_VIOLATED:
        if not met:
            out.append(Violation("untrue_bounds_violated", "BOUNDS_VIOLATED but " + broken[0]))
        if kept:
            out.append(Violation("untrue_bounds_violated", f"BOUNDS_VIOLATED but tau keeps "
                                 f"the bounds (violation {violation:.3g})"))
        if tags.respects_bounds:
            out.append(Violation("tag_respects_bounds", f"tags say respects_bounds, but tau "
                                 f"leaves the bounds by {violation:.3g} (BOUNDS_VIOLATED); "
                                 f"a bound-blind method must declare respects_bounds=False"))
    elif status is Status.SATURATED:
        if not kept:
            out.append(Violation("untrue_saturated", "SATURATED but " + broken[-1]))
        if met:
            out.append(Violation("untrue_saturated", f"SATURATED but the demand is met "
                                 f"(residual {residual:.3g}): that is SUBOPTIMAL"))
        if tags.exact:
            out.append(Violation("untrue_saturated", "SATURATED from an exact allocator "
                                 "(an unreachable demand is INFEASIBLE, a reachable one met)"))
    elif status is Status.INFEASIBLE:
        out.extend(_infeasible_violations(case, tau, tags, kept, violation))
    elif status is Status.FAILED:
        error = result.info.get("error") if isinstance(result.info, dict) else None
        if not isinstance(error, str) or not error:
            out.append(Violation("failed_without_reason", f"FAILED with no info['error'] "
                                 f"(info: {result.info!r})"))
        if not kept:
            out.append(Violation("failed_outside_bounds", f"FAILED fallback leaves the bounds "
                                 f"by {violation:.3g}"))
    if case.reachable is False and result.success and tags.respects_bounds:
        best = least_residual(p)
        if _residual(p, best) > 10 * demand_tolerance(p, best):
            out.append(Violation(f"untrue_{status.value}", f"{status.name} on a demand "
                                 f"unreachable by construction (least bounded residual "
                                 f"{_residual(p, best):.3g})"))
    return out


def _typed_field_violations(p: AllocationProblem, result: Allocation,
                            bound_tol: float) -> list[Violation]:
    if result.problem is None:
        return []
    tau, produced = result.tau, p.A @ result.tau
    out = []
    if not np.allclose(result.achieved, produced, rtol=1e-12, atol=0.0):
        out.append(Violation("malformed", f"achieved {result.achieved} but A tau = {produced}"))
    if not np.allclose(result.unmet, p.b - produced, rtol=1e-12,
                       atol=1e-15 * float(np.abs(p.b).max(initial=0.0))):
        out.append(Violation("malformed", f"unmet {result.unmet} but b - A tau = "
                             f"{p.b - produced}"))
    for name, flags, expected in (("at_lower", result.at_lower, tau <= p.lower + bound_tol),
                                  ("at_upper", result.at_upper, tau >= p.upper - bound_tol)):
        if flags.shape != (p.n,) or flags.dtype != bool or np.any(flags != expected):
            out.append(Violation("malformed", f"{name} {flags} but the bounds give {expected}"))
    return out


def _row_weighted(p: AllocationProblem) -> AllocationProblem:
    """``p`` with rows and demand multiplied by its ``demand_weights`` (the same set of
    feasible points; least residual there = least weighted residual of ``p``)."""
    if p.demand_weights is None:
        return p
    return p.updated(A=p.A * p.demand_weights[:, None], b=p.b * p.demand_weights)


def _ray_attainable(p: AllocationProblem) -> bool:
    """Whether some ``alpha b``, ``alpha`` in ``[0, 1]``, is attainable within the bounds
    (else the direction policy falls back to the least residual): the least
    ``||A tau - alpha b||`` over the box and ``alpha`` (:func:`least_residual` of the
    problem with the column ``-b`` added and demand 0) meets the tolerance."""
    ray = AllocationProblem(np.column_stack([p.A, -p.b]), np.zeros(p.m), np.zeros(p.n + 1),
                            np.r_[p.lower, 0.0], np.r_[p.upper, 1.0])
    best = least_residual(ray)
    return _residual(ray, best) <= demand_tolerance(ray, best)


def _direction_violations(p: AllocationProblem, tau: np.ndarray) -> list[Violation]:
    """INFEASIBLE under ``demand_policy="direction"``: ``A tau = alpha b``, ``alpha`` in
    ``[0, 1)`` (the demand's direction kept) and no larger multiple reachable."""
    produced = p.A @ tau
    alpha = float(produced @ p.b) / float(p.b @ p.b)
    target = p.with_demand(alpha * p.b)
    out = []
    if not -1e-9 <= alpha < 1.0:
        out.append(Violation("untrue_infeasible", f"INFEASIBLE (direction) with A tau = "
                             f"{alpha:.6g} b: not a scaling in [0, 1)"))
    if _residual(target, tau) > 10 * demand_tolerance(target, tau):
        out.append(Violation("untrue_infeasible", f"INFEASIBLE (direction) but A tau is not "
                             f"parallel to b (off by {_residual(target, tau):.3g})"))
    larger = p.with_demand(min(1.0, max(alpha, 0.0) + 1e-6) * p.b)
    best = least_residual(larger)
    # Reachable means reached to round-off: where the ray leaves the attainable set at
    # a shallow angle, a multiple just past the edge misses by less than the demand
    # tolerance (seen: 4.6e-8 against 7.8e-8) without being reachable.
    if _residual(larger, best) <= 1e-3 * demand_tolerance(larger, best):
        out.append(Violation("untrue_infeasible", f"INFEASIBLE (direction) at scale "
                             f"{alpha:.9g}, but {min(1.0, alpha + 1e-6):.9g} b is reachable"))
    return out


def _infeasible_violations(case: Case, tau, tags, kept, violation) -> list[Violation]:
    p = case.problem
    out = []
    if tags.exact and kept:
        reached = p.with_policy().with_demand(p.A @ tau)
        verdict = prove_optimal(reached, tau)
        if not verdict.proven:
            out.append(Violation("untrue_infeasible", f"INFEASIBLE but tau is not the least "
                                 f"cost of the demand it reaches: {verdict.describe()}"))
    if p.demand_policy == "direction" and tags.exact and _ray_attainable(p):
        out.extend(_direction_violations(p, tau))
        if case.reachable:
            out.append(Violation("infeasible_on_reachable", "INFEASIBLE (direction) on a "
                                 "demand reachable by construction"))
        return out
    # The demand policy is the exact allocators' promise; a bound-blind method's
    # INFEASIBLE (b outside the range of A) is its plain least squares.
    weighted = _row_weighted(p) if tags.exact else p
    norm = float(np.linalg.norm(weighted.A @ tau - weighted.b))
    if tags.respects_bounds:
        best = least_residual(p)
        what = "bounded"
        if case.reachable:
            out.append(Violation("infeasible_on_reachable", f"INFEASIBLE (max residual "
                                 f"{_residual(p, tau):.3g}) on a demand reachable by "
                                 f"construction (the bounded least squares here reaches "
                                 f"{_residual(p, best):.3g}, tolerance "
                                 f"{demand_tolerance(p, best):.3g})"))
        if not kept:
            out.append(Violation("untrue_infeasible", f"INFEASIBLE but tau leaves the bounds by "
                                 f"{violation:.3g}"))
        if not case.reachable and _residual(p, best) <= demand_tolerance(p, best):
            out.append(Violation("infeasible_on_reachable", f"INFEASIBLE but the least "
                                 f"bounded residual meets the demand "
                                 f"({_residual(p, best):.3g})"))
    else:
        best = least_residual(p, bounded=False)
        what = "unbounded"
        if _residual(p, best) <= demand_tolerance(p, best):
            out.append(Violation("untrue_infeasible", f"INFEASIBLE but the {what} least "
                                 f"squares meets the demand (residual {_residual(p, best):.3g})"))
    if weighted is not p:
        best = least_residual(weighted, bounded=tags.respects_bounds)
        what += " weighted"
    least = float(np.linalg.norm(weighted.A @ best - weighted.b))
    if norm > least * (1 + LEAST_RESIDUAL_RTOL) + demand_tolerance(weighted, tau):
        out.append(Violation("untrue_infeasible", f"INFEASIBLE with ||A tau - b|| = {norm:.12g},"
                             f" not the least: the {what} least squares reaches {least:.12g}"))
    return out


# -- campaigns -------------------------------------------------------------------------------


@dataclass
class Finding:
    """One case on which an allocator broke a promise (or raised)."""

    case: SeededCase
    status: str
    violations: list[Violation]

    def __str__(self) -> str:
        return f"{self.case}: returned {self.status}: " + \
            "; ".join(f"[{v.category}] {v.message}" for v in self.violations)


@dataclass
class CampaignReport:
    """Counts of a :func:`campaign` (one allocator, many cases)."""

    allocator: str
    examples: int = 0
    statuses: Counter = field(default_factory=Counter)
    categories: Counter = field(default_factory=Counter)
    failed_reasons: Counter = field(default_factory=Counter)
    findings: list[Finding] = field(default_factory=list)
    seconds: float = 0.0
    #: Exact allocators' SUBOPTIMAL answers that are optimal all the same (proven by
    #: :func:`~allocation.testing.optimality.prove_optimal`): a certificate that missed.
    suboptimal_but_optimal: int = 0
    #: ... and those above the optimum by more than the allowance (a feasible reference
    #: is cheaper), with the largest relative excess among them.
    suboptimal_above_optimum: int = 0
    largest_excess: float = 0.0

    def count(self, category: str) -> int:
        return self.categories[category]

    @property
    def exceptions(self) -> int:
        return self.categories["exception"]

    @property
    def failed(self) -> int:
        return self.statuses[Status.FAILED.value]

    @property
    def failed_share(self) -> float:
        return self.failed / self.examples if self.examples else 0.0

    def success_outside_bounds(self) -> int:
        """Results reported OPTIMAL or SUBOPTIMAL whose ``tau`` breaks a bound."""
        return self.categories["success_outside_bounds"]

    def summary(self) -> str:
        statuses = ", ".join(f"{name} {count}" for name, count in sorted(self.statuses.items()))
        problems = ", ".join(f"{name} {count}" for name, count in sorted(self.categories.items()))
        missed = ""
        if self.suboptimal_but_optimal or self.suboptimal_above_optimum:
            missed = (f" (SUBOPTIMAL: {self.suboptimal_but_optimal} proven optimal here, "
                      f"{self.suboptimal_above_optimum} above the optimum, by up to "
                      f"{self.largest_excess:.3g} relative)")
        return (f"{self.allocator}: {self.examples} cases in {self.seconds:.1f} s; "
                f"statuses: {statuses}{missed}; broken promises: {problems or 'none'}")

    def describe(self, limit: int = 10) -> str:
        lines = [self.summary()]
        lines += [f"  {finding}" for finding in self.findings[:limit]]
        if len(self.findings) > limit:
            lines.append(f"  ... and {len(self.findings) - limit} more")
        return "\n".join(lines)


def _allocate(allocator, seeded: SeededCase, warm_start=None, reuse: bool = False):
    """``(result, None)`` or ``(None, Violation)`` if the call raised."""
    try:
        method = allocator.reallocate if reuse else allocator.allocate
        return method(seeded.problem, warm_start=warm_start), None
    except Exception as exc:  # counted: an allocator must not raise on a valid problem
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return None, Violation("exception", f"raised {type(exc).__name__}: {exc} "
                               f"(at {where.filename}:{where.lineno})")


def _record(report: CampaignReport, seeded: SeededCase, result, violations, tags) -> None:
    report.examples += 1
    status = "exception" if result is None else result.status.value
    if result is not None:
        report.statuses[status] += 1
        if result.status is Status.FAILED and isinstance(result.info, dict):
            report.failed_reasons[str(result.info.get("error", "?"))[:80]] += 1
        if result.status is Status.SUBOPTIMAL and tags.exact and not violations:
            verdict = prove_optimal(seeded.problem, result.tau)
            if verdict.proven:
                report.suboptimal_but_optimal += 1
            elif verdict.disproven:
                report.suboptimal_above_optimum += 1
                excess = (verdict.objective - verdict.reference) / max(verdict.reference, 1e-300)
                report.largest_excess = max(report.largest_excess, excess)
        if result.success and isinstance(result.tau, np.ndarray) and \
                result.tau.shape == (seeded.problem.n,) and np.all(np.isfinite(result.tau)) \
                and _violation(seeded.problem, result.tau) > bound_tolerance(seeded.problem):
            violations = [*violations, Violation("success_outside_bounds",
                                                 f"{result.status.name} with tau outside "
                                                 f"the bounds")]
    for category in {v.category for v in violations}:
        report.categories[category] += 1
    if violations:
        report.findings.append(Finding(seeded, status, violations))


def campaign(make: Callable[[], object], count: int = 1000, seed: int = 0,
             families: Sequence[str] | None = None, *, name: str | None = None,
             cases: Iterable[SeededCase] | None = None, progress: bool = False) -> CampaignReport:
    """Run one allocator (made once by ``make``) on ``count`` generated cases and count
    statuses and broken promises (:func:`result_violations`; ``exception`` when a call
    raised; ``success_outside_bounds`` for OPTIMAL / SUBOPTIMAL results outside the
    bounds) instead of raising."""
    from time import perf_counter

    allocator = make()
    report = CampaignReport(name or getattr(allocator, "name", repr(allocator)))
    start = perf_counter()
    source = seeded_cases(count, seed, families) if cases is None else cases
    for k, seeded in enumerate(source):
        result, error = _allocate(allocator, seeded)
        violations = [error] if error else result_violations(seeded.case, result,
                                                             allocator.tags)
        _record(report, seeded, result, violations, allocator.tags)
        if progress and (k + 1) % 500 == 0:
            print(f"  {report.allocator}: {k + 1} cases, {perf_counter() - start:.0f} s",
                  flush=True)
    report.seconds = perf_counter() - start
    return report


# -- the checks ----------------------------------------------------------------------------


def _fail(what: str, findings: list[Finding], limit: int = 8) -> None:
    if findings:
        lines = [f"{what}: {len(findings)} case(s)"] + [f"  {f}" for f in findings[:limit]]
        if len(findings) > limit:
            lines.append(f"  ... and {len(findings) - limit} more")
        raise AssertionError("\n".join(lines))


_FORM = ("malformed", "non_finite", "exception")


def check_interface(make: Callable[[], object], cases: Sequence[SeededCase] | None = None) -> None:
    """``name`` a non-empty string, ``tags`` an :class:`AllocatorTags`, and ``allocate`` /
    ``reallocate`` return a well-formed :class:`Allocation` (finite, fields that agree
    with ``tau``; whether the status is true is :func:`check_statuses`'s)."""
    allocator = make()
    name = getattr(allocator, "name", None)
    if not isinstance(name, str) or not name:
        raise AssertionError(f"allocator name must be a non-empty str, got {name!r}")
    tags = getattr(allocator, "tags", None)
    if not isinstance(tags, AllocatorTags):
        raise AssertionError(f"{name}: tags must be an AllocatorTags, got {tags!r}")
    for method in ("allocate", "reallocate"):
        if not callable(getattr(allocator, method, None)):
            raise AssertionError(f"{name}: has no {method}() method")
    cases = seeded_cases(3, 0, ["cost_decades", "unreachable", "fixed_actuators"]) \
        if cases is None else cases
    findings = []
    for seeded in cases:
        for reuse in (False, True):
            result, error = _allocate(allocator, seeded, reuse=reuse)
            violations = [error] if error else [
                v for v in result_violations(seeded.case, result, tags)
                if v.category in _FORM]
            if violations:
                label = "reallocate" if reuse else "allocate"
                findings.append(Finding(seeded, f"{label}: "
                                        f"{'exception' if result is None else result.status}",
                                        violations))
    _fail(f"{name}: interface", findings)


def check_bad_input(make: Callable[[], object], cases: Sequence[SeededCase] | None = None) -> None:
    """``allocate(None)``, a non-problem, and a ``warm_start`` of the wrong shape, with NaN
    or with inf raise ValueError (from ``allocate`` and ``reallocate``)."""
    allocator = make()
    name = getattr(allocator, "name", repr(allocator))
    seeded = (seeded_cases(1, 0, ["cost_decades"]) if cases is None else cases)[0]
    p = seeded.problem
    nan = np.zeros(p.n)
    nan[0] = np.nan
    inf = np.zeros(p.n)
    inf[-1] = np.inf
    calls = [("problem=None", None, None), ("problem='A'", "A", None),
             ("warm_start of shape (n+1,)", p, np.zeros(p.n + 1)),
             ("warm_start of shape (n-1,)" if p.n > 1 else "warm_start of shape ()", p,
              np.zeros(p.n - 1) if p.n > 1 else np.float64(0.0)),
             ("warm_start of shape (1, n)", p, np.zeros((1, p.n))),
             ("warm_start with NaN", p, nan), ("warm_start with inf", p, inf)]
    wrong = []
    for method in ("allocate", "reallocate"):
        for label, problem, warm in calls:
            try:
                getattr(allocator, method)(problem, warm_start=warm)
            except ValueError:
                continue
            except Exception as exc:
                wrong.append(f"{method}({label}) raised {type(exc).__name__}: {exc}")
                continue
            wrong.append(f"{method}({label}) did not raise ValueError")
    if wrong:
        raise AssertionError(f"{name}: bad input on {seeded}:\n  " + "\n  ".join(wrong))


def check_statuses(make: Callable[[], object], cases: Sequence[SeededCase], *,
                   max_failed_share: float = MAX_FAILED_SHARE) -> CampaignReport:
    """Finite outputs and truthful statuses on every case (:func:`result_violations`),
    no exception, and at most ``max_failed_share`` of FAILED results. Returns the
    campaign's report."""
    report = campaign(make, cases=cases)
    _fail(f"{report.allocator}: untrue or malformed results ({report.summary()})",
          report.findings)
    allowed = math.floor(max_failed_share * report.examples)
    if report.failed > allowed:
        raise AssertionError(f"{report.allocator}: {report.failed} FAILED of {report.examples} "
                             f"(at most {allowed} allowed): {dict(report.failed_reasons)}")
    return report


def check_warm_starts(make: Callable[[], object], cases: Sequence[SeededCase]) -> None:
    """Truthful statuses, and no FAILED, when warm-started from the problem's own answer,
    from zeros and from the answer to the previous problem of the same ``n`` (a
    controller's case), on the cases whose cold answer is truthful and not FAILED."""
    allocator = make()
    name = getattr(allocator, "name", repr(allocator))
    previous: dict[int, np.ndarray] = {}
    findings = []
    for seeded in cases:
        p = seeded.problem
        first, error = _allocate(allocator, seeded)
        if error or result_violations(seeded.case, first, allocator.tags) or _failed(first):
            continue  # check_statuses reports it: here only what the warm start breaks
        starts = {"own answer": first.tau, "zeros": np.zeros(p.n)}
        if p.n in previous:
            starts["previous problem's answer"] = previous[p.n]
        for label, warm in starts.items():
            result, error = _allocate(allocator, seeded, warm_start=np.array(warm))
            violations = [error] if error else result_violations(seeded.case, result,
                                                                 allocator.tags)
            violations += _failed(result)
            if violations:
                findings.append(Finding(seeded, f"warm start from {label}: "
                                        f"{'exception' if result is None else result.status}",
                                        violations))
        previous[p.n] = first.tau
    _fail(f"{name}: warm starts", findings)


def _failed(result) -> list[Violation]:
    """A FAILED result where the plain call succeeded (warm starts, reuse) is a finding."""
    if isinstance(result, Allocation) and result.status is Status.FAILED:
        error = result.info.get("error") if isinstance(result.info, dict) else None
        return [Violation("failed", f"FAILED: {error}")]
    return []


def check_reallocate(make: Callable[[], object], cases: Sequence[SeededCase]) -> None:
    """Truthful statuses, and no FAILED, from ``reallocate``, with ``cases`` taken in
    pairs of the same ``n``: ``reallocate`` on the first (before any ``allocate`` of
    that size, or after the previous pair's), ``allocate`` on it, then ``reallocate``
    on the second (a controller that searches every few steps and reuses what it
    found in between)."""
    allocator = make()
    name = getattr(allocator, "name", repr(allocator))
    findings = []
    for first, second in zip(cases[::2], cases[1::2], strict=False):
        for current, label in ((first, "before allocate"),
                               (second, f"after allocate on {first}")):
            if current is second:
                _allocate(allocator, first)
            result, error = _allocate(allocator, current, reuse=True)
            violations = [error] if error else result_violations(current.case, result,
                                                                 allocator.tags)
            violations += _failed(result)
            if violations:
                findings.append(Finding(current, f"reallocate {label}: "
                                        f"{'exception' if result is None else result.status}",
                                        violations))
    _fail(f"{name}: reallocate", findings)


def _same_answer(a: Allocation, b: Allocation, problem: AllocationProblem, rtol: float) -> str:
    """Empty if ``a`` and ``b`` are the same answer to ``problem`` (status and ``tau``
    within ``rtol`` of its largest entry), else what differs."""
    if a.status is not b.status:
        return f"status {a.status.name} against {b.status.name}"
    scale = max(float(np.max(np.abs(b.tau))), float(np.max(np.abs(a.tau))), 1e-300)
    difference = float(np.max(np.abs(a.tau - b.tau)))
    if difference > rtol * scale:
        return f"tau differs by {difference:.3g} (largest |tau| {scale:.3g})"
    return ""


def check_shape_changes(make: Callable[[], object], cases: Sequence[SeededCase], *,
                        rtol: float = 1e-6, shapes: int = 6) -> None:
    """One allocator object fed problems of different ``n`` and ``m``, forwards, backwards
    and interleaved, answers each as a fresh object does (same status; ``tau`` within
    ``rtol`` of its largest entry), truthfully. Uses the first ``shapes`` cases of
    distinct ``(m, n)``."""
    distinct: dict[tuple[int, int], SeededCase] = {}
    for seeded in cases:
        distinct.setdefault((seeded.problem.m, seeded.problem.n), seeded)
    chosen = list(distinct.values())[:shapes]
    if len(chosen) < 2:
        return
    fresh = {}
    for seeded in chosen:
        maker = make()
        result, error = _allocate(maker, seeded)
        # Only cases with a truthful fresh answer: check_statuses reports the others.
        if result is not None and not result_violations(seeded.case, result, maker.tags):
            fresh[id(seeded)] = result
    chosen = [seeded for seeded in chosen if id(seeded) in fresh]
    if len(chosen) < 2:
        return
    order = chosen + chosen[::-1] + chosen[::2] + chosen[1::2]
    allocator = make()
    name = getattr(allocator, "name", repr(allocator))
    findings = []
    for step, seeded in enumerate(order):
        result, error = _allocate(allocator, seeded)
        violations = [error] if error else result_violations(seeded.case, result,
                                                             allocator.tags)
        reference = fresh.get(id(seeded))
        if result is not None and reference is not None and not violations:
            difference = _same_answer(result, reference, seeded.problem, rtol)
            if difference:
                violations.append(Violation("shape_change", f"call {step} of the sequence "
                                            f"{[s.problem.A.shape for s in order]}: "
                                            f"{difference} from a fresh allocator"))
        if violations:
            findings.append(Finding(seeded, "exception" if result is None
                                    else result.status.name, violations))
    _fail(f"{name}: shape changes", findings)


def check_repeatable(make: Callable[[], object], cases: Sequence[SeededCase], *,
                     rtol: float = 0.0) -> None:
    """The same problem allocated twice in a row by one object gives the same status and
    ``tau`` (bit for bit by default; within ``rtol`` of its largest entry otherwise)."""
    allocator = make()
    name = getattr(allocator, "name", repr(allocator))
    findings = []
    for seeded in cases:
        first, _ = _allocate(allocator, seeded)
        second, _ = _allocate(allocator, seeded)
        if first is None or second is None:
            continue  # check_statuses reports it
        difference = _same_answer(second, first, seeded.problem, rtol)
        if difference:
            findings.append(Finding(seeded, second.status.name,
                                    [Violation("repeatable", f"second call: {difference}")]))
    _fail(f"{name}: repeatability", findings)


def _pairs_of_same_n(cases: Sequence[SeededCase], limit: int = 8) -> list[SeededCase]:
    """Up to ``limit`` pairs of cases with the same ``n``, each pair in a row."""
    by_n: dict[int, list[SeededCase]] = {}
    for seeded in cases:
        by_n.setdefault(seeded.problem.n, []).append(seeded)
    out: list[SeededCase] = []
    for group in by_n.values():
        for first, second in zip(group[::2], group[1::2], strict=False):
            if len(out) < 2 * limit:
                out += [first, second]
    return out


@dataclass
class ConformanceReport:
    """What :func:`check_allocator` ran: the status campaign's report and the checks."""

    statuses: CampaignReport
    checks: list[str]

    @property
    def examples(self) -> int:
        return self.statuses.examples


CHECKS = ("interface", "bad_input", "statuses", "warm_starts", "reallocate", "shape_changes",
          "repeatable")


def check_allocator(make: Callable[[], object], *, count: int = 26, seed: int = 0,
                    families: Sequence[str] | None = None,
                    max_failed_share: float = MAX_FAILED_SHARE,
                    skip: Sequence[str] = (), repeat_rtol: float = 0.0) -> ConformanceReport:
    """Run every conformance check on the allocator ``make()`` makes (a fresh one per
    check) over ``count`` cases of ``families`` (default all, cycled), seeded by
    ``seed``. Raises one AssertionError naming every failed check and its cases.

    Parameters
    ----------
    make : callable
        No arguments, returns a new allocator (e.g. ``lambda: make_allocator("qp")``).
    count : int
        Cases of the status check; the warm-start and repeatability checks use the
        first quarter of them (at least 2), the shape check up to 6 of distinct shapes.
    seed : int
    families : list of str, optional
        Keys of :data:`allocation.testing.families.ALL_FAMILIES`.
    max_failed_share : float
        FAILED results allowed, as a share of ``count`` (rounded down).
    skip : names of :data:`CHECKS` not to run.
    repeat_rtol : float
        :func:`check_repeatable`'s tolerance (0: bit for bit). A solver that keeps a
        workspace between calls (``qp``'s ``daqp.Model``) repeats to round-off only.
    """
    unknown = set(skip) - set(CHECKS)
    if unknown:
        raise ValueError(f"unknown checks {sorted(unknown)}; known: {CHECKS}")
    cases = seeded_cases(count, seed, families)
    subset = cases[:max(2, count // 4)]
    errors = []
    report = CampaignReport("?")
    ran = []
    for check in CHECKS:
        if check in skip:
            continue
        ran.append(check)
        try:
            if check == "interface":
                check_interface(make, cases[:3])
            elif check == "bad_input":
                check_bad_input(make, cases)
            elif check == "statuses":
                report = check_statuses(make, cases, max_failed_share=max_failed_share)
            elif check == "warm_starts":
                check_warm_starts(make, subset)
            elif check == "reallocate":
                check_reallocate(make, _pairs_of_same_n(cases))
            elif check == "shape_changes":
                check_shape_changes(make, cases)
            elif check == "repeatable":
                check_repeatable(make, subset, rtol=repeat_rtol)
        except AssertionError as exc:
            errors.append(f"check_{check} failed:\n{exc}")
    if errors:
        raise AssertionError("\n\n".join(errors))
    return ConformanceReport(report, ran)
