"""``uvms-bench solvers``: every available allocator on a seeded problem set.

``--problems`` picks the set (:mod:`benchmarks.problems`): ``uvms`` (the default,
random UVMS-shaped problems), ``bluerov2_heavy`` (8 thrusters, 6 DOF), ``hexarotor``
(6 motors in [0, 1]) or ``families`` (generated problems of many hard shapes).

Per allocator: median and p99 microseconds per ``allocate`` call, the count of each
status (optimal, suboptimal, bounds violated, infeasible, failed), and the relative gap
``(f - f*) / max(f*, 1e-12)`` of its objective to the best objective ``f*`` any exact
allocator (``tags.exact``) reached with status OPTIMAL on the same problem (over the
problems that have one; a negative gap means a broken bound; on the ``families`` set,
whose objectives span many decades, an ``f*`` below the floor makes the gap the
difference over 1e-12, not a ratio). Baselines are timed in the same run, each right
beside its allocator (before or after it in turn): DAQP's Python API called directly
(the target of ``qp``) and the bare numpy closed form of the weighted pseudoinverse (the
target of ``wpi``), with the paper's ``W_fixed`` (:func:`models.paper.w_fixed`) on the
``uvms`` set and the weights ``wpi`` uses by default on the problem otherwise. The DAQP
baseline builds its arrays from the problem inside the timing, as any caller must; a
third baseline, ``daqp.solve`` on arrays prepared outside the timing (DAQP's own cost:
the target of issue 10), runs beside ``qp`` as well, and its ratio is printed over all
problems and apart over the reachable and the unreachable ones (``qp``'s INFEASIBLE:
there it is DAQP's own infeasibility verdict).

On the ``uvms`` set ``fixed`` and ``taguchi`` are the paper's set-up
(:func:`benchmarks.options.make_named_allocator`); on the others every name is the registry's
allocator with its defaults, and ``fixed`` (the UVMS's ``W_fixed``) does not apply.
Every allocator makes one untimed call on the first problem first (solvers are built,
compiled kernels loaded, native banners printed then, silenced).
"""

from __future__ import annotations

import argparse
from functools import partial
from time import perf_counter

import daqp
import numpy as np

from allocation import AllocationProblem, Allocator, Status, make_allocator
from allocation.qp import tie_break_cost

from .options import FIXED, add_problem_set_arguments, allocator_names, make_named_allocator
from .problems import DEFAULT_PROBLEM_SET, PROBLEM_SETS, problem_set
from .report import STATUS_HEADERS, format_table, percentile, status_columns, status_counts
from .snapshots_bench import _native_stdout_silenced, is_exact

DAQP_BASELINE = "daqp direct (baseline)"
DAQP_PREPARED = "daqp.solve, arrays prepared (baseline)"
NUMPY_BASELINE = "numpy closed form (baseline)"
BASELINES = (DAQP_BASELINE, DAQP_PREPARED, NUMPY_BASELINE)
PAIRS = {"qp": (DAQP_BASELINE, DAQP_PREPARED), "wpi": (NUMPY_BASELINE,)}  # allocator -> baselines
UVMS = "uvms"


def _time(call) -> float:
    start = perf_counter()
    call()
    return perf_counter() - start


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``uvms-bench solvers``."""
    add_problem_set_arguments(parser, 5, "calls per allocator")
    parser.add_argument("--problems", default=DEFAULT_PROBLEM_SET, metavar="NAME",
                        help=f"problem set: {', '.join(PROBLEM_SETS)} "
                             f"(default {DEFAULT_PROBLEM_SET})")
    parser.add_argument("--allocators", default=None,
                        help="comma-separated names (default: every available one)")


def daqp_arrays(problem, cost: np.ndarray) -> tuple[np.ndarray, ...]:
    """DAQP's arguments for ``problem`` (``H = 2 diag(cost)``, the bounds as simple bounds,
    the demand as equality rows), fresh and writable (DAQP writes into them)."""
    n, m = problem.n, problem.m
    sense = np.zeros(n + m, dtype=np.int32)
    sense[n:] = 5
    return (np.diag(2.0 * cost), np.zeros(n), np.array(problem.A),
            np.concatenate((problem.upper, problem.b)),
            np.concatenate((problem.lower, problem.b)), sense)


def _daqp_direct(problem, cost: np.ndarray) -> np.ndarray:
    """What a user calling DAQP directly writes: build its arrays from the problem, solve."""
    return daqp.solve(*daqp_arrays(problem, cost))[0]


def _time_prepared(problem, cost: np.ndarray) -> float:
    """The time of ``daqp.solve`` alone, its arrays built before the clock starts."""
    arrays = daqp_arrays(problem, cost)
    start = perf_counter()
    daqp.solve(*arrays)
    return perf_counter() - start


def numpy_closed_form(A: np.ndarray, b: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``W^-1 A^T (A W^-1 A^T)^-1 b`` in plain numpy; a singular ``A W^-1 A^T`` (dependent
    rows, in the ``families`` set) gives NaN, as a caller without a fallback would get."""
    inverse = 1.0 / weights
    try:
        return inverse * (A.T @ np.linalg.solve((A * inverse) @ A.T, b))
    except np.linalg.LinAlgError:
        return np.full(A.shape[1], np.nan)


def make_allocators(names: list[str], problems: str) -> dict[str, Allocator]:
    """The allocators of a run on the problem set ``problems``: the paper's set-up for
    ``fixed`` and ``taguchi`` on ``uvms``, the registry's defaults otherwise.

    Raises
    ------
    ValueError
        ``fixed`` on a set other than ``uvms`` (its ``W_fixed`` is the UVMS's).
    """
    if problems == UVMS:
        return {name: make_named_allocator(name) for name in names}
    if FIXED in names:
        raise ValueError(f"--allocators: {FIXED} (wpi with the UVMS's W_fixed) applies only "
                         f"to --problems {UVMS}; use wpi")
    return {name: make_allocator(name) for name in names}


def baseline_weights(problems: str, problem: AllocationProblem, wpi) -> np.ndarray:
    """The weights of the numpy baseline: ``W_fixed`` on ``uvms``, else ``wpi``'s default
    weights on ``problem``."""
    if problems == UVMS:
        from models.paper import w_fixed

        return np.array(w_fixed())
    return np.array(wpi.weights_for(problem))


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark, print its table and return the JSON-able results."""
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    chosen = problem_set(args.problems)
    names = allocator_names(args.allocators)
    allocators = make_allocators(names, chosen.name)
    problems = chosen.generate(args.count, args.seed)
    default_wpi = make_allocator("wpi")
    # Per name, per problem: the timed calls (so that ratios can be taken on subsets).
    times = {name: [[] for _ in problems] for name in [*names, *BASELINES]}
    results = {name: [] for name in names}
    with _native_stdout_silenced():
        for allocator in allocators.values():
            allocator.allocate(problems[0])
    for index, problem in enumerate(problems):
        cost = np.array(tie_break_cost(problem))
        A, b = np.array(problem.A), np.array(problem.b)
        weights = baseline_weights(chosen.name, problem, default_wpi)
        baselines = {DAQP_BASELINE: partial(_time, partial(_daqp_direct, problem, cost)),
                     DAQP_PREPARED: partial(_time_prepared, problem, cost),
                     NUMPY_BASELINE: partial(_time, partial(numpy_closed_form, A, b, weights))}
        for repetition in range(args.repeat):
            # Each baseline runs right beside its allocator, first or second in turn, so
            # that neither inherits the caches a heavy solver (IPOPT, HiGHS) just evicted
            # more often than the other. qp's two DAQP baselines take turns (one per
            # repetition, prepared arrays first): the one run second would find DAQP's
            # code and data in the caches the first just filled.
            for name in [*PAIRS, *(name for name in allocators if name not in PAIRS)]:
                if name not in allocators:
                    continue
                paired = PAIRS.get(name, ())
                if len(paired) > 1:
                    paired = (paired[::-1][repetition % 2],)
                    first = (repetition // 2 + index) % 2  # before or after, half each
                else:
                    first = repetition % 2
                if first:
                    for baseline in paired:
                        times[baseline][index].append(baselines[baseline]())
                allocation = allocators[name].allocate(problem)
                times[name][index].append(allocation.solve_time)
                if not first:
                    for baseline in paired:
                        times[baseline][index].append(baselines[baseline]())
                if repetition == 0:
                    results[name].append(allocation)
    for baseline in BASELINES:
        if any(times[baseline]):
            continue
        for index, problem in enumerate(problems):  # its allocator was not compared
            cost = np.array(tie_break_cost(problem))
            if baseline == DAQP_BASELINE:
                call = partial(_time, partial(_daqp_direct, problem, cost))
            elif baseline == DAQP_PREPARED:
                call = partial(_time_prepared, problem, cost)
            else:
                call = partial(_time, partial(
                    numpy_closed_form, np.array(problem.A), np.array(problem.b),
                    baseline_weights(chosen.name, problem, default_wpi)))
            times[baseline][index] += [call() for _ in range(args.repeat)]

    exact = [name for name, allocator in allocators.items() if is_exact(allocator)]
    best = []
    for index in range(len(problems)):
        values = [results[name][index].objective for name in exact
                  if results[name][index].status is Status.OPTIMAL]
        best.append(min(values) if values else np.nan)
    reachable = [index for index, value in enumerate(best) if np.isfinite(value)]

    report: dict = {"problems": chosen.name, "description": chosen.description,
                    "count": args.count, "seed": args.seed,
                    "repeat": args.repeat, "reachable": len(reachable), "exact": exact,
                    "allocators": {}}
    rows = []
    flat = {name: [t for per in per_problem for t in per] for name, per_problem in times.items()}
    for name in [*names, *BASELINES]:
        entry = {"time_median_s": float(np.median(flat[name])),
                 "time_p99_s": percentile(flat[name], 99)}
        counts: dict[str, int] = {}
        if name in results:
            gaps = [(results[name][i].objective - best[i]) / max(best[i], 1e-12)
                    for i in reachable]
            counts = status_counts(result.status for result in results[name])
            entry.update(
                exact=name in exact,
                gap_median=percentile(gaps, 50), gap_max=float(np.max(gaps)) if gaps else np.nan,
                residual_max=max(result.residual for result in results[name]),
                bound_violation_max=max(result.bound_violation for result in results[name]),
                failures=counts.get(Status.FAILED.value, 0), status_counts=counts)
        report["allocators"][name] = entry
        rows.append([name, entry["time_median_s"] * 1e6, entry["time_p99_s"] * 1e6,
                     *status_columns(counts if name in results else None),
                     entry.get("gap_median", np.nan), entry.get("gap_max", np.nan),
                     entry.get("residual_max", np.nan),
                     entry.get("bound_violation_max", np.nan)])
    median = {name: entry["time_median_s"] for name, entry in report["allocators"].items()}
    ratios = {}
    if "qp" in median:
        ratios["qp / daqp direct"] = median["qp"] / median[DAQP_BASELINE]
        ratios["qp / daqp.solve on prepared arrays"] = median["qp"] / median[DAQP_PREPARED]
        unreachable = [result.status is Status.INFEASIBLE for result in results["qp"]]
        for label, subset in (("reachable", False), ("unreachable", True)):
            chosen_indices = [i for i, flag in enumerate(unreachable) if flag is subset]
            if chosen_indices and len(chosen_indices) < len(problems):
                qp_times = [t for i in chosen_indices for t in times["qp"][i]]
                daqp_times = [t for i in chosen_indices for t in times[DAQP_PREPARED][i]]
                ratios[f"qp / daqp.solve on prepared arrays, {label} "
                       f"({len(chosen_indices)})"] = float(np.median(qp_times)
                                                           / np.median(daqp_times))
    if "wpi" in median:
        ratios["wpi / numpy closed form"] = median["wpi"] / median[NUMPY_BASELINE]
    report["ratios"] = ratios
    print(f"{args.count} {chosen.description} (--problems {chosen.name}, seed {args.seed}), "
          f"{len(reachable)} with an optimum certified by an exact allocator (the gaps' f*), "
          f"{args.repeat} timed calls each")
    print(format_table(["allocator", "median us", "p99 us", *STATUS_HEADERS, "gap median",
                        "gap max", "residual max", "bound viol max"], rows))
    for label, ratio in ratios.items():
        print(f"{label}: {ratio:.2f}x (median time ratio, same run)")
    return report

