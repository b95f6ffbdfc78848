"""``uvms-bench solvers``: every available allocator on seeded UVMS-shaped problems.

Per allocator: median and p99 microseconds per ``allocate`` call, status counts,
failures, and the relative gap of its objective to the best objective any exact
allocator reached on the same problem (reachable problems only). Two baselines are
timed in the same run, each right beside its allocator (before or after it in turn):
DAQP's Python API called directly (the target of ``qp``) and the bare numpy closed form of
the weighted pseudoinverse with ``W_fixed`` (the target of ``wpi``). The DAQP baseline
builds its arrays from the problem inside the timing, as any caller must.
"""

from __future__ import annotations

import argparse
from functools import partial
from time import perf_counter

import daqp
import numpy as np

from allocation import Status, w_fixed
from allocation.qp import tie_break_cost

from .options import add_problem_set_arguments, allocator_names, make_named_allocator
from .problems import uvms_like_problems
from .report import format_table, percentile
from .snapshots_bench import is_exact

DAQP_BASELINE = "daqp direct (baseline)"
NUMPY_BASELINE = "numpy closed form (baseline)"
PAIRS = {"qp": DAQP_BASELINE, "wpi": NUMPY_BASELINE}  # allocator -> its baseline


def _time(call) -> float:
    start = perf_counter()
    call()
    return perf_counter() - start


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``uvms-bench solvers``."""
    add_problem_set_arguments(parser, 5, "calls per allocator")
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
    inverse = 1.0 / weights
    return inverse * (A.T @ np.linalg.solve((A * inverse) @ A.T, b))


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark, print its table and return the JSON-able results."""
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    names = allocator_names(args.allocators)
    allocators = {name: make_named_allocator(name) for name in names}
    problems = uvms_like_problems(args.count, args.seed)
    weights = w_fixed()
    times = {name: [] for name in [*names, DAQP_BASELINE, NUMPY_BASELINE]}
    results = {name: [] for name in names}
    for problem in problems:
        cost = np.array(tie_break_cost(problem))
        A, b = np.array(problem.A), np.array(problem.b)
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

    best = []
    for index in range(len(problems)):
        exact = [results[name][index].objective for name in names if is_exact(name)
                 and results[name][index].status is Status.OPTIMAL]
        best.append(min(exact) if exact else np.nan)
    reachable = [index for index, value in enumerate(best) if np.isfinite(value)]

    report: dict = {"count": args.count, "seed": args.seed, "repeat": args.repeat,
                    "reachable": len(reachable), "allocators": {}}
    rows = []
    for name in [*names, DAQP_BASELINE, NUMPY_BASELINE]:
        entry = {"time_median_s": float(np.median(times[name])),
                 "time_p99_s": percentile(times[name], 99)}
        if name in results:
            gaps = [(results[name][i].objective - best[i]) / max(best[i], 1e-12)
                    for i in reachable]
            statuses = [result.status.value for result in results[name]]
            entry.update(
                gap_median=percentile(gaps, 50), gap_max=float(np.max(gaps)) if gaps else np.nan,
                residual_max=max(result.residual for result in results[name]),
                bound_violation_max=max(result.bound_violation for result in results[name]),
                failures=statuses.count(Status.FAILED.value),
                status_counts={status: statuses.count(status) for status in sorted(set(statuses))})
        report["allocators"][name] = entry
        rows.append([name, entry["time_median_s"] * 1e6, entry["time_p99_s"] * 1e6,
                     entry.get("failures", "-"), entry.get("gap_median", np.nan),
                     entry.get("gap_max", np.nan), entry.get("residual_max", np.nan),
                     entry.get("bound_violation_max", np.nan)])
    median = {name: entry["time_median_s"] for name, entry in report["allocators"].items()}
    ratios = {}
    if "qp" in median:
        ratios["qp / daqp direct"] = median["qp"] / median[DAQP_BASELINE]
    if "wpi" in median:
        ratios["wpi / numpy closed form"] = median["wpi"] / median[NUMPY_BASELINE]
    report["ratios"] = ratios
    print(f"{args.count} UVMS-shaped problems (seed {args.seed}), {len(reachable)} reachable, "
          f"{args.repeat} timed calls each")
    print(format_table(["allocator", "median us", "p99 us", "failed", "gap median", "gap max",
                        "residual max", "bound viol max"], rows))
    for label, ratio in ratios.items():
        print(f"{label}: {ratio:.2f}x (median time ratio, same run)")
    return report
