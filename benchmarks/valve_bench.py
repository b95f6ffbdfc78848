"""The closed-loop valve turn (DESIGN section 4) per allocator: accuracy, torques, run time.

Each allocator runs the whole turn on the same seeded plant; the table gives the run's
summary (valve error, the paper's objective, maximum torques and thrust) and its wall
time. Targets here: a 60 s run under 10 s with ``fixed`` and under 30 s with ``taguchi``.
"""

from __future__ import annotations

import argparse
from time import perf_counter

from models import ACTUATOR_NAMES, load_params, simulate

from .report import check_writable, format_table, package_versions, write_json

DEFAULT_ALLOCATORS = "fixed,taguchi,qp"
TARGETS_S = {"fixed": 10.0, "taguchi": 30.0}
"""Wall-time targets of a 60 s run (s)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``uvms-bench valve``."""
    parser.add_argument("--allocators", default=DEFAULT_ALLOCATORS,
                        help=f"comma-separated allocator names (default {DEFAULT_ALLOCATORS}; "
                             "'fixed' is wpi with W_fixed)")
    parser.add_argument("--duration", type=float, default=60.0, help="run length, s (default 60)")
    parser.add_argument("--seed", type=int, default=0, help="plant error seed (default 0)")
    parser.add_argument("--search-period", type=float, default=None,
                        help="seconds between searches (default: the parameter file's, 0.05)")
    parser.add_argument("--params", default=None, help="parameter file (default: shipped)")
    parser.add_argument("--json", dest="json_path", default=None, help="write results here")


def run(args: argparse.Namespace) -> dict:
    """Run every allocator, print the tables and return the JSON-able results."""
    check_writable(args.json_path)
    names = [name.strip() for name in args.allocators.split(",") if name.strip()]
    if not names:
        raise ValueError("--allocators names no allocator")
    params = load_params(args.params)
    step = float(params["simulation.plant_step"])
    runs = {}
    for name in names:
        start = perf_counter()
        result = simulate(name, duration=args.duration, seed=args.seed, params=params,
                          search_period=args.search_period)
        wall = perf_counter() - start
        summary = dict(result.summary)
        summary["wall_time_s"] = wall
        summary["step_us"] = 1e6 * wall / result.time.size
        runs[name] = summary
        print(f"  {name}: {wall:.2f} s", flush=True)

    rows = []
    for name, s in runs.items():
        tau = s["max_abs_tau"]
        rows.append([name, s["wall_time_s"], s["step_us"], 1e6 * s["alloc_time_median_s"],
                     1e6 * s["alloc_time_search_median_s"], s["final_valve_error_deg"],
                     s["max_valve_error_deg"], s["joint_torque_sq_sum"], s["max_abs_joint_tau"],
                     tau["Fx"], tau["Fy"], tau["Mz"], s["max_abs_thrust_N"],
                     s["max_constraint_violation"], s["failed_allocations"]])
    print(f"valve turn, {args.duration:g} s at a {1e3 * step:g} ms plant step, seed {args.seed}")
    print(format_table(["allocator", "wall s", "us/step", "alloc med us", "search med us",
                        "final err deg", "max err deg", "sum tau_j^2 dt", "max |tau_j|",
                        "max|Fx|", "max|Fy|", "max|Mz|", "max thrust N", "closure",
                        "failed"], rows))
    print("max |tau| per actuator (N, N m)")
    print(format_table(["actuator", *runs],
                       [[actuator, *(runs[name]["max_abs_tau"][actuator] for name in runs)]
                        for actuator in ACTUATOR_NAMES]))
    if "fixed" in runs:
        base = runs["fixed"]
        for name, s in runs.items():
            if name == "fixed":
                continue
            changes = ", ".join(
                f"{a} {100 * (s['max_abs_tau'][a] / base['max_abs_tau'][a] - 1):+.0f}%"
                for a in ACTUATOR_NAMES if base["max_abs_tau"][a] > 0)
            print(f"{name} against fixed, max |tau|: {changes}; final |valve error| "
                  f"{abs(s['final_valve_error_deg']):.3f} vs "
                  f"{abs(base['final_valve_error_deg']):.3f} deg")
    targets = {}
    for name, limit in TARGETS_S.items():
        if name in runs:
            # The targets are for a 60 s run; scale a shorter or longer one to it.
            projected = runs[name]["wall_time_s"] * 60.0 / args.duration
            targets[name] = {"target_s": limit, "projected_60s_s": projected,
                             "met": projected < limit}
            print(f"target {name}: 60 s run under {limit:g} s: {projected:.2f} s "
                  f"({'met' if projected < limit else 'MISSED'})")
    report = {"benchmark": "valve", "duration_s": args.duration, "seed": args.seed,
              "plant_step_s": step, "runs": runs, "targets": targets}
    if args.json_path:
        write_json(args.json_path, {**report, "versions": package_versions()})
    return report


def main() -> None:  # pragma: no cover - manual use: python -m benchmarks.valve_bench
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    run(parser.parse_args())


if __name__ == "__main__":  # pragma: no cover
    main()
