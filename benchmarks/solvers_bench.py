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
difference over 1e-12, not a ratio). Two baselines are timed in the same run, each right
beside its allocator (before or after it in turn): DAQP's Python API called directly
(the target of ``qp``) and the bare numpy closed form of the weighted pseudoinverse (the
target of ``wpi``), with the paper's ``W_fixed`` (:func:`models.paper.w_fixed`) on the
``uvms`` set and the weights ``wpi`` uses by default on the problem otherwise. The DAQP
baseline builds its arrays from the problem inside the timing, as any caller must.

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
NUMPY_BASELINE = "numpy closed form (baseline)"
PAIRS = {"qp": DAQP_BASELINE, "wpi": NUMPY_BASELINE}  # allocator -> its baseline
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


def _daqp_direct(problem, cost: np.ndarray) -> np.ndarray:
    """What a user calling DAQP directly writes: build its arrays from the problem, solve."""
    n, m = problem.n, problem.m
    sense = np.zeros(n + m, dtype=np.int32)
    sense[n:] = 5
    return daqp.solve(np.diag(2.0 * cost), np.zeros(n), np.array(problem.A),
                      np.concatenate((problem.upper, problem.b)),
                      np.concatenate((problem.lower, problem.b)), sense)[0]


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
    times = {name: [] for name in [*names, DAQP_BASELINE, NUMPY_BASELINE]}
    results = {name: [] for name in names}
    with _native_stdout_silenced():
        for allocator in allocators.values():
            allocator.allocate(problems[0])
    for problem in problems:
        cost = np.array(tie_break_cost(problem))
        A, b = np.array(problem.A), np.array(problem.b)
        weights = baseline_weights(chosen.name, problem, default_wpi)
        baselines = {DAQP_BASELINE: partial(_daqp_direct, problem, cost),
                     NUMPY_BASELINE: partial(numpy_closed_form, A, b, weights)}
        for repetition in range(args.repeat):
            # Each baseline runs right beside its allocator, first or second in turn, so
            # that neither inherits the caches a heavy solver (IPOPT, HiGHS) just evicted
            # more often than the other.
            for name in [*PAIRS, *(name for name in allocators if name not in PAIRS)]:
                baseline = PAIRS.get(name)
                if name not in allocators:
                    continue
                if baseline and repetition % 2:
                    times[baseline].append(_time(baselines[baseline]))
                allocation = allocators[name].allocate(problem)
                times[name].append(allocation.solve_time)
                if baseline and not repetition % 2:
                    times[baseline].append(_time(baselines[baseline]))
                if repetition == 0:
                    results[name].append(allocation)
    for baseline in (DAQP_BASELINE, NUMPY_BASELINE):
        if times[baseline]:
            continue
        for problem in problems:  # its allocator was not compared: timed on its own
            if baseline == DAQP_BASELINE:
                call = partial(_daqp_direct, problem, np.array(tie_break_cost(problem)))
            else:
                call = partial(numpy_closed_form, np.array(problem.A), np.array(problem.b),
                               baseline_weights(chosen.name, problem, default_wpi))
            times[baseline] += [_time(call) for _ in range(args.repeat)]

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
    for name in [*names, DAQP_BASELINE, NUMPY_BASELINE]:
        entry = {"time_median_s": float(np.median(times[name])),
                 "time_p99_s": percentile(times[name], 99)}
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

