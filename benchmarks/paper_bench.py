"""``uvms-bench`` (no subcommand, or ``uvms-bench paper``): the paper's scenario end to end.

The 60 s valve turn of the paper with ``fixed`` (W_fixed, its baseline), ``taguchi``
(its method), ``qp`` (the exact optimum of the same objective) and ``nlp:ipopt`` (the
optimum with the thrusters' nonlinear model, tracked from step to step), printing the
analogues of its Tables 7-11 and writing the figures of its Figs. 11-15 to ``out/``;
then a short snapshots table: every available allocator on allocation problems recorded
along the turn under several plant scenarios, with its gap to the optimum and its time
per call; then, from the same problems, the table of the real-time (non-exact) methods
against the optimum (:mod:`benchmarks.realtime_table`). All runs share one sweep's
workers: 10-16 s on two shared cores (the target: under 2 minutes)."""

from __future__ import annotations

import argparse
from typing import Any

from .options import (
    add_sweep_arguments,
    allocator_names,
    every_allocator,
    positive_float,
    positive_int,
    scenario_names,
    settings,
)
from .realtime_table import print_realtime
from .snapshots_bench import (
    print_snapshots,
    record_cost,
    snapshot_task,
    snapshot_tasks,
    snapshot_warm_names,
    snapshots_header,
    summarize_snapshots,
)
from .sweep import call, run_tasks
from .valve_bench import (
    print_valve,
    summarize_valve,
    valve_cost,
    valve_task,
    valve_tasks,
    valve_warm_plan,
    warm_up_runs,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the default scenario."""
    d, v = settings()["default"], settings()["valve"]
    parser.add_argument("--allocators", default=None,
                        help=f"valve-turn allocators (default {','.join(d['valve_allocators'])})")
    parser.add_argument("--snapshot-allocators", default=None,
                        help="snapshots allocators (default: every available one)")
    parser.add_argument("--seed", type=int, default=v["seeds"][0],
                        help=f"plant error seed (default {v['seeds'][0]})")
    parser.add_argument("--duration", type=positive_float, default=v["duration_s"],
                        help=f"valve-turn length, s (default {v['duration_s']:g})")
    parser.add_argument("--count", type=positive_int, default=d["snapshot_count"],
                        help="snapshot problems per scenario "
                             f"(default {d['snapshot_count']}, scenarios "
                             f"{','.join(d['snapshot_scenarios'])})")
    parser.add_argument("--plots", default=d["plots"], metavar="DIR",
                        help=f"directory of the PNG figures (default {d['plots']}/)")
    parser.add_argument("--no-plots", dest="plots", action="store_const", const=None,
                        help="write no figures")
    add_sweep_arguments(parser)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """The valve turn and the snapshots in one sweep; print both, return both."""
    d, s, budget = settings()["default"], settings()["snapshots"], settings()["budget"]
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    names = allocator_names(args.allocators, default=d["valve_allocators"])
    snapshot_names = allocator_names(args.snapshot_allocators, default=every_allocator(),
                                     option="--snapshot-allocators")
    scenarios = scenario_names(None, d["snapshot_scenarios"])
    valve = valve_tasks(names, ["paper"], [args.seed], duration=args.duration,
                        params=args.params, overrides=args.overrides)
    snapshots = snapshot_tasks(snapshot_names, scenarios, [args.seed], count=args.count,
                               repeat=s["repeat"], duration=None,
                               params=args.params, overrides=args.overrides)
    # Longest first; the warm-up (before the workers fork) makes every allocator of both
    # parts once and computes the valve runs' path, so that no task pays for them.
    valve_names, runs = valve_warm_plan(valve)
    warm_names = tuple(dict.fromkeys([*valve_names, *snapshot_warm_names(snapshot_names)]))
    results = run_tasks(call, [*((valve_task, t) for t in valve),
                               *((snapshot_task, t) for t in snapshots)],
                        workers=args.workers, scheduler=args.scheduler,
                        description="valve runs and snapshots", progress=args.progress,
                        cost=task_cost, warm=(warm_up_runs, (warm_names, runs)))
    valve_report, series = summarize_valve(valve, results[:len(valve)])
    snapshots_report = summarize_snapshots(snapshots, results[len(valve):],
                                           budget_s=budget["allocation_s"],
                                           search_budget_s=budget["search_s"],
                                           gap_floor=s["gap_floor"])
    if args.plots is not None:
        from .plots import valve_figures

        valve_report["plots"] = valve_figures(series, valve_report, args.plots)
    print_valve(valve_report)
    print()
    print_snapshots(snapshots_report, snapshots_header(snapshots_report, scenarios,
                                                       [args.seed]))
    print()
    realtime = print_realtime(snapshots_report)
    for path in valve_report.get("plots", []):
        print(f"wrote {path}")
    return {"valve": valve_report, "snapshots": snapshots_report, "realtime": realtime}


def task_cost(pair: tuple[Any, Any]) -> float:
    """A task's estimated CPU time (s), valve run or snapshot task (the sweep starts the
    longest first)."""
    function, task = pair
    return valve_cost(task) if function is valve_task else record_cost(task)
