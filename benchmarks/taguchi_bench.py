"""``uvms-bench taguchi``: the paper's Taguchi search against the exact optimum.

On the seeded UVMS-shaped problems of ``uvms-bench solvers``, per mode of the search
(the paper's set-up, :func:`models.paper.taguchi_allocator`)
and for ``W_fixed`` alone (``wpi``): microseconds per determination (one
``allocate``: the rounds plus applying the weights), the relative gap of its ``y``
(sum of squared joint torques) to the exact optimum of the same objective from
``qp`` (without bounds, as the paper's objective ignores them, and with bounds), and
the share of results that break a bound. In the same run, interleaved, the loop of
the determination's 216 single weighted-pseudoinverse calls in two forms, against the
batched determination: the plain numpy closed form ``W^-1 A^T (A W^-1 A^T)^-1 b`` with
``numpy.linalg.solve`` per call (DESIGN section 6's baseline: about 7.5 us a call,
1.7 ms a determination; target >= 8x), and the library's own fastest single call,
:func:`allocation.wpi.weighted_pseudoinverse` on one weight vector (LAPACK ``dposv``).
The loops time only their 216 calls; the batched side a whole ``allocate``. Last, how
far the weights of each variable moved, to tell which reading of the paper's
"8 iterations" its reported extremes support.
"""

from __future__ import annotations

import argparse
from time import perf_counter

import numpy as np

from allocation import AllocationProblem, make_allocator
from allocation.base import within_bounds
from allocation.wpi import weighted_pseudoinverse
from models.paper import fixed_allocator, taguchi_allocator, w_fixed
from taguchi import TaguchiAllocator

from .options import add_problem_set_arguments
from .problems import uvms_like_problems
from .report import STATUS_HEADERS, format_table, percentile, status_columns, status_counts
from .solvers_bench import numpy_closed_form

TINY = 1e-12
MODES = {
    "taguchi (paper)": {},
    "taguchi (paper, numpy engine)": {"engine": "numpy"},
    "taguchi return_best": {"return_best": True},
    "taguchi 7 iterations": {"iterations": 7},
    "taguchi limit_aware": {"objective": "limit_aware"},
    "taguchi limit_aware+best": {"objective": "limit_aware", "return_best": True},
}
FIXED = "wpi (W_fixed)"
LOOP_NUMPY = "loop: 216 numpy closed forms"
LOOP_LIBRARY = "loop: 216 library single calls"
LOOPS = (LOOP_NUMPY, LOOP_LIBRARY)
LOOP_TARGET = 8.0
"""Target of the plain loop's median time over the determination's."""
PAPER_EXTREMES = {"w_z min": 0.781, "joint max": 19477.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``uvms-bench taguchi``."""
    add_problem_set_arguments(parser, 20, "determinations per mode")


def _experiment_weights(allocator: TaguchiAllocator, info: dict) -> np.ndarray:
    """The (rounds * runs, n) weights of every experiment a determination evaluated."""
    signs = allocator.prepare(info["weights"].shape[1]).signs
    rounds = info["iterations"]
    return (info["weights"][:rounds, None, :]
            * (1.0 + info["d"][:rounds, None, :] * signs)).reshape(-1, signs.shape[1])


def _loop_numpy(A: np.ndarray, b: np.ndarray, experiments: np.ndarray) -> None:
    for weights in experiments:
        numpy_closed_form(A, b, weights)


def _loop_library(A: np.ndarray, b: np.ndarray, experiments: np.ndarray) -> None:
    for weights in experiments:
        weighted_pseudoinverse(A, b, weights)


def _gaps(values: list[float], optimum: list[float], indices: list[int]) -> list[float]:
    return [(values[i] - optimum[i]) / max(optimum[i], TINY) for i in indices]


def _extremes(traces: np.ndarray, types: np.ndarray) -> dict:
    """How far the weights moved: the 7-update against the 8-update reading."""
    start = traces[0, 0]
    rounds = types.shape[1]
    final, centre = traces[:, -1], traces[:, -2]
    one_way = {kind: float(((types == kind).all(axis=1)).any(axis=1).mean()) for kind in "LS"}
    then_m = {kind: float((((types[:, :-1] == kind).all(axis=1)) & (types[:, -1] == "M"))
                          .any(axis=1).mean()) for kind in "LS"}
    return {
        "rounds": rounds,
        "final_max": float(final[:, 6:].max()), "final_w_z_min": float(final[:, 2].min()),
        "last_centre_max": float(centre[:, 6:].max()),
        "last_centre_w_z_min": float(centre[:, 2].min()),
        "joint_bound_k": float(start[6] * 1.5**rounds),
        "joint_bound_k_minus_1": float(start[6] * 1.5 ** (rounds - 1)),
        "w_z_bound_k": float(start[2] * 0.5**rounds),
        "w_z_bound_k_minus_1": float(start[2] * 0.5 ** (rounds - 1)),
        "share_all_L_some_variable": one_way["L"], "share_all_S_some_variable": one_way["S"],
        "share_L_then_M_some_variable": then_m["L"], "share_S_then_M_some_variable": then_m["S"],
    }


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark, print its tables and return the JSON-able results."""
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    problems = uvms_like_problems(args.count, args.seed)
    exact = make_allocator("qp")
    free_optimum, bounded_optimum, bounded_ok = [], [], []
    for problem in problems:
        free = AllocationProblem(problem.A, problem.b, problem.cost)
        free_optimum.append(exact.allocate(free).objective)
        bounded = exact.allocate(problem)
        bounded_optimum.append(bounded.objective)
        bounded_ok.append(bounded.status.value == "optimal")
    reachable = [i for i, ok in enumerate(bounded_ok) if ok]
    everyone = list(range(len(problems)))

    # The paper's set-up (models.paper: start W_fixed, y = the joints, L27), per mode.
    allocators = {name: taguchi_allocator(**options) for name, options in MODES.items()}
    allocators[FIXED] = fixed_allocator()
    names = [*allocators, *LOOPS]
    loops = {LOOP_NUMPY: _loop_numpy, LOOP_LIBRARY: _loop_library}
    times: dict[str, list[float]] = {name: [] for name in names}
    results: dict[str, list] = {name: [] for name in allocators}
    paper = allocators["taguchi (paper)"]
    for problem in problems:
        A, b = np.array(problem.A), np.array(problem.b)
        experiments = None
        for repetition in range(args.repeat):
            for name, allocator in allocators.items():
                allocation = allocator.allocate(problem)
                times[name].append(allocation.solve_time)
                if repetition == 0:
                    results[name].append(allocation)
            if experiments is None:
                experiments = _experiment_weights(paper, results["taguchi (paper)"][-1].info)
            for name, loop in loops.items():
                start = perf_counter()
                loop(A, b, experiments)
                times[name].append(perf_counter() - start)

    rows, report = [], {"count": args.count, "seed": args.seed, "repeat": args.repeat,
                        "reachable": len(reachable), "modes": {}}
    for name in names:
        entry = {"time_median_us": float(np.median(times[name])) * 1e6,
                 "time_p99_us": percentile(times[name], 99) * 1e6,
                 "time_min_us": float(np.min(times[name])) * 1e6}
        if name in results:
            y = [result.objective for result in results[name]]
            free = _gaps(y, free_optimum, everyone)
            bounded = _gaps(y, bounded_optimum, reachable)
            broken = [not within_bounds(problem, result.bound_violation)
                      for problem, result in zip(problems, results[name], strict=True)]
            entry.update(
                gap_free_median=percentile(free, 50), gap_free_p95=percentile(free, 95),
                gap_free_max=float(np.max(free)),
                gap_bounded_median=percentile(bounded, 50),
                gap_bounded_p95=percentile(bounded, 95),
                gap_bounded_max=float(np.max(bounded)) if bounded else float("nan"),
                bounds_broken_share=float(np.mean(broken)),
                failures=sum(result.status.value == "failed" for result in results[name]),
                status_counts=status_counts(result.status for result in results[name]))
        report["modes"][name] = entry
        rows.append([name, entry["time_median_us"], entry["time_p99_us"], entry["time_min_us"],
                     *(entry.get(key, float("nan")) for key in (
                         "gap_free_median", "gap_free_p95", "gap_free_max",
                         "gap_bounded_median", "gap_bounded_p95", "gap_bounded_max",
                         "bounds_broken_share")),
                     *status_columns(entry.get("status_counts"))])
    batched = report["modes"]["taguchi (paper)"]["time_median_us"]
    batched_min = report["modes"]["taguchi (paper)"]["time_min_us"]
    report["loop_over_batched"] = {
        name: {"median": report["modes"][name]["time_median_us"] / batched,
               "min": report["modes"][name]["time_min_us"] / batched_min} for name in LOOPS}
    report["loop_target"] = LOOP_TARGET
    report["fixed_us"] = report["modes"][FIXED]["time_median_us"]
    paper_results = results["taguchi (paper)"]
    report["extremes"] = _extremes(np.array([r.info["weights"] for r in paper_results]),
                                   np.array([r.info["types"] for r in paper_results]))

    print(f"{args.count} UVMS-shaped problems (seed {args.seed}), {len(reachable)} reachable "
          f"within bounds, {args.repeat} timed determinations each; gaps (y - y*)/y* to the "
          "qp optimum of the same y without bounds ('free') and with them ('bounded')")
    print(format_table(["mode", "median us", "p99 us", "min us", "free med", "free p95", "free max",
                        "bnd med", "bnd p95", "bnd max", "breaks bounds", *STATUS_HEADERS],
                       rows))
    for name, ratio in report["loop_over_batched"].items():
        print(f"{name} / batched determination: {ratio['median']:.2f}x median, "
              f"{ratio['min']:.2f}x min (same run; the loop times only its 216 calls, the "
              "batched side a whole allocate)")
    plain = report["loop_over_batched"][LOOP_NUMPY]["median"]
    print(f"target: plain numpy loop >= {LOOP_TARGET:g}x slower than the determination: "
          f"{plain:.2f}x ({'met' if plain >= LOOP_TARGET else 'MISSED'})")
    extremes = report["extremes"]
    print(f"extremes over {args.count} paper-mode determinations ({extremes['rounds']} rounds): "
          f"joint max final {extremes['final_max']:.1f} (bound {extremes['joint_bound_k']:.1f}), "
          f"last centre {extremes['last_centre_max']:.1f} "
          f"(bound {extremes['joint_bound_k_minus_1']:.1f}); w_z min final "
          f"{extremes['final_w_z_min']:.3f}, last centre {extremes['last_centre_w_z_min']:.3f}; "
          f"paper: {PAPER_EXTREMES['joint max']} and {PAPER_EXTREMES['w_z min']}")
    print(f"  share of determinations with some variable moved the same way every round: "
          f"L {extremes['share_all_L_some_variable']:.3f}, "
          f"S {extremes['share_all_S_some_variable']:.3f}; "
          f"same way then M in the last round: L {extremes['share_L_then_M_some_variable']:.3f}, "
          f"S {extremes['share_S_then_M_some_variable']:.3f}")
    report["w_fixed"] = w_fixed()
    return report
