"""``uvms-bench valve``: the paper's closed-loop valve turn, one run per allocator.

Every allocator turns the valve on the same seeded plant (per scenario and seed of
the sweep). The tables are the analogues of the paper's Tables 7-11: the valve-angle
error (largest over the run, and final) and its change against ``fixed``; the largest
torque of each joint and its change; the largest thrust (``Fx``, ``Fy``, ``Mz`` and
per thruster) and its change; the range of the weights. With ``--plots DIR``, PNG
figures like the paper's Figs. 11-15. Wall-time targets of a 60 s run: under 10 s
with ``fixed`` and under 30 s with ``taguchi``; every run's wall time is split into its
allocator calls and the rest (model, controller, plant, recording), and with ``qp`` the
whole run may take at most twice its allocator calls (issue 10).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from dataclasses import dataclass
from time import perf_counter, process_time
from typing import Any

import numpy as np

from .options import (
    FIXED,
    add_scenario_arguments,
    add_sweep_arguments,
    allocator_names,
    check_params,
    positive_float,
    scenario_names,
    scenario_overrides,
    settings,
)
from .report import STATUS_HEADERS, change_table, format_table, status_columns
from .sweep import Sweep, default_workers, run_sweep

TARGETS_S = {"fixed": 10.0, "taguchi": 30.0}
"""Wall-time targets of a 60 s run (s)."""
ALLOCATOR_SHARE_TARGETS = {"qp": 2.0}
"""Targets of a run's wall time over the sum of its allocator calls (same run)."""
RELATIVE_TARGETS = {"nlp:ipopt": ("qp", 5.0)}
"""Targets of a run's wall time over another allocator's in the same invocation (issue
10: the NLP reference in the closed loop at most 5x ``qp``'s run)."""
POOL_EFFICIENCY_TARGET = 0.8
"""Target of a sweep's speed-up per worker process (issue 10: >= 0.8 N on N workers)."""
STEP_COST_US = {"fixed": 28.0, "taguchi": 37.0, "qp": 16.0, "nlp:ipopt": 47.0, "cgi": 31.0,
                "fxp": 25.0, "wls": 20.0, "wpi": 28.0, "dir": 1500.0}
"""Rough CPU time of a closed-loop step per allocator (us: model, controller, plant and
the allocation; 60 s runs, ``--workers 1``, the 2-core machine): the estimates that
start a sweep's longest runs first (:func:`valve_cost`). Only the order in which a sweep
starts its tasks depends on these, never a result."""
DEFAULT_STEP_COST_US = 100.0
"""The estimate of an allocator missing from :data:`STEP_COST_US`."""
CALL_COST_US = {"fixed": 15.0, "wpi": 15.0, "taguchi": 90.0, "qp": 12.0, "cgi": 20.0,
                "wls": 10.0, "fxp": 15.0, "dir": 1500.0, "nlp:ipopt": 2200.0,
                "qp:daqp": 120.0, "qp:quadprog": 140.0, "qp:piqp": 150.0,
                "qp:proxqp": 200.0, "qp:osqp": 900.0, "qp:clarabel": 1000.0,
                "qp:highs": 1300.0}
"""Rough CPU time of one allocation of a recorded problem per allocator (us, medians of
``uvms-bench snapshots`` on the 2-core machine): the estimates of the snapshot sweep's
parts (:func:`benchmarks.snapshots_bench.allocator_groups`)."""
DEFAULT_CALL_COST_US = 500.0
"""The estimate of an allocator missing from :data:`CALL_COST_US`."""
JOINTS = ("W1", "W2", "W3", "C1", "C2", "C3")
VEHICLE = ("Fx", "Fy", "Mz")
WEIGHT_NAMES = ("w_x", "w_y", "w_z", "w_phi", "w_theta", "w_psi",
                "w_W1", "w_W2", "w_W3", "w_C1", "w_C2", "w_C3")


@dataclass(frozen=True)
class ValveTask:
    """One closed-loop run."""

    scenario: str
    seed: int
    allocator: str
    overrides: dict[str, Any]
    params: str | None
    duration: float
    search_period: float | None
    plot_every: int


def call_cost_us(name: str) -> float:
    """The rough cost of one allocation of ``name`` (:data:`CALL_COST_US`)."""
    return CALL_COST_US.get(name, DEFAULT_CALL_COST_US)


def step_cost_us(name: str) -> float:
    """The rough cost of one closed-loop step with ``name`` (:data:`STEP_COST_US`)."""
    return STEP_COST_US.get(name, DEFAULT_STEP_COST_US)


def valve_cost(task: ValveTask) -> float:
    """A run's estimated CPU time (s): its 1 ms control steps at :func:`step_cost_us`
    (the sweep starts the longest first)."""
    return 1e-3 * task.duration * step_cost_us(task.allocator)


def warm_up(names: Sequence[str]) -> None:
    """A sweep worker's warm-up before its first task: the model's compiled kernels and
    every allocator of ``names`` made once (their kernels and solver libraries loaded,
    :func:`allocation.make_allocator`), so that no task pays for them. Errors are the
    tasks' to report."""
    from models import kernels

    from .options import make_named_allocator

    kernels.load()
    for name in names:
        try:
            make_named_allocator(name)
        except Exception:  # the task that makes it reports the error
            continue


def warm_up_runs(plan: tuple[Sequence[str], Sequence[tuple[str | None, dict[str, Any], float]]]
                 ) -> None:
    """The valve sweep's warm-up: :func:`warm_up` on the allocators of ``plan[0]``, then
    the desired path of every (parameter file, overrides, duration) of ``plan[1]``
    computed and kept (:func:`models.prepare_simulation`): the runs share it, and
    whichever ran first would otherwise pay for all. Errors are the tasks' to report."""
    from models import load_params, prepare_simulation

    names, runs = plan
    warm_up(names)
    for params, overrides, duration in runs:
        try:
            prepare_simulation(duration=duration, params=load_params(params, overrides))
        except Exception:  # the task that runs it reports the error
            continue


def valve_task(task: ValveTask) -> dict[str, Any]:
    """Run one valve turn (a sweep task).

    Returns
    -------
    dict
        ``summary`` (:func:`models.summarize`'s, plus the run's ``wall_time_s`` and
        ``allocator_time_s``, the sum of its allocator calls' ``solve_time``),
        ``status_counts`` (allocations per status, nonzero ones),
        ``weights_min`` / ``weights_max`` (per weight, or None), ``max_abs_thruster_N``
        (per thruster) and ``series``: every ``plot_every``-th sample of ``time``,
        ``valve_error_deg``, ``tau`` (12 columns), ``weights`` (or None).
    """
    from models import load_params, simulate

    start = task_clock()
    params = load_params(task.params, task.overrides)
    result = simulate(task.allocator, duration=task.duration, seed=task.seed, params=params,
                      search_period=task.search_period)
    keep = slice(None, None, task.plot_every)
    summary = dict(result.summary)
    summary.setdefault("allocator_time_s", float(np.sum(result.alloc_time)))
    weights = result.weights
    has_weights = weights is not None and np.isfinite(weights).all()
    return {
        "summary": summary,
        "status_counts": {status: int(count) for status, count in result.status_counts.items()
                          if count},
        "weights_min": weights.min(axis=0).tolist() if has_weights else None,
        "weights_max": weights.max(axis=0).tolist() if has_weights else None,
        "max_abs_thruster_N": np.abs(result.thruster_commands[:, :4]).max(axis=0).tolist(),
        "series": {"time": result.time[keep], "valve_error_deg": result.valve_error_deg[keep],
                   # A copy: a view would keep the run's whole record (36 MB for 60 s).
                   "tau": result.tau[keep].copy(),
                   "weights": weights[keep] if has_weights else None},
        **task_times(start),
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``uvms-bench valve``."""
    v = settings()["valve"]
    parser.add_argument("--allocators", default=None,
                        help=f"comma-separated allocator names (default "
                             f"{','.join(v['allocators'])}; 'fixed' is wpi with W_fixed, the "
                             "baseline of the change columns; nlp:ipopt tracks its optimum, "
                             "about 35 us a step, 3 s for 60 s; dir about 1.5 ms a step)")
    add_scenario_arguments(parser, v, "plant error seeds")
    parser.add_argument("--duration", type=positive_float, default=v["duration_s"],
                        help=f"run length, s (default {v['duration_s']:g}; at least the "
                             "turn, 24.5 s with the shipped parameters)")
    parser.add_argument("--search-period", type=positive_float, default=None,
                        help="seconds between Taguchi searches (default: the parameter "
                             "file's, 0.05)")
    parser.add_argument("--plots", default=None, metavar="DIR",
                        help="write PNG figures (the paper's Figs. 11-15) to this directory")
    add_sweep_arguments(parser)


def valve_tasks(names: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int], *,
                duration: float, search_period: float | None = None, params: str | None = None,
                overrides: Sequence[tuple[str, Any]] = ()) -> list[ValveTask]:
    """The sweep: scenarios x seeds x allocators, in that order; checked up front."""
    plot_every = int(settings()["valve"]["plot_every"])
    tasks = []
    for scenario in scenarios:
        scenario_params = scenario_overrides(scenario, overrides)
        check_params(params, scenario_params, duration)
        check_fault(params, scenario_params, duration, scenario)
        tasks += [ValveTask(scenario, seed, name, scenario_params, params, duration,
                            search_period, plot_every) for seed in seeds for name in names]
    return tasks


def valve_warm_plan(tasks: Sequence[ValveTask]
                    ) -> tuple[tuple[str, ...], list[tuple[str | None, dict[str, Any], float]]]:
    """:func:`warm_up_runs`'s argument: the sweep's allocators, and its distinct
    (parameter file, overrides, duration), in task order."""
    names = tuple(dict.fromkeys(task.allocator for task in tasks))
    runs: list[tuple[str | None, dict[str, Any], float]] = []
    for task in tasks:
        run = (task.params, task.overrides, task.duration)
        if run not in runs:
            runs.append(run)
    return names, runs


def check_fault(params: str | None, overrides: dict[str, Any], duration: float,
                scenario: str) -> None:
    """A scenario's plant fault and rate limits checked up front (``ValueError`` naming
    the scenario: a fault outside the run, an unknown actuator or mode, a rate <= 0)."""
    from models import load_params
    from models.plant import Fault

    p = load_params(params, overrides)
    try:
        fault = Fault.from_params(p)
        if fault is not None:
            fault.check_time(float(duration))
        if p["control.rate_limit.enabled"]:
            for key in ("force_rate", "moment_rate", "joint_rate"):
                if not p[f"control.rate_limit.{key}"] > 0:
                    raise ValueError(f"control.rate_limit.{key} must be > 0, got "
                                     f"{p[f'control.rate_limit.{key}']!r}")
    except ValueError as exc:
        raise ValueError(f"scenario {scenario}: {exc}") from None


def summarize_valve(tasks: Sequence[ValveTask], results: Sequence[dict]) -> dict[str, Any]:
    """The JSON-able report and the series of the first scenario and seed.

    Returns
    -------
    report : dict
        ``allocators``: name -> ``summary`` (of the first scenario and seed, the paper's
        run), ``status_counts``, ``weights_min``, ``weights_max``, ``max_abs_thruster_N``,
        and ``runs``: every run's scenario, seed, summary and status counts. ``targets``:
        the wall-time targets; ``share_targets``: the targets of wall time over allocator
        time (:data:`ALLOCATOR_SHARE_TARGETS`), with the ratio measured;
        ``relative_targets``: a run against another allocator's (:data:`RELATIVE_TARGETS`).
    series : dict
        Allocator name -> time series of the first scenario and seed (for the plots).
    """
    first = (tasks[0].scenario, tasks[0].seed)
    allocators: dict[str, Any] = {}
    series: dict[str, Any] = {}
    for task, result in zip(tasks, results, strict=True):
        entry = allocators.setdefault(task.allocator, {"runs": []})
        entry["runs"].append({"scenario": task.scenario, "seed": task.seed,
                              "summary": result["summary"],
                              "status_counts": result["status_counts"]})
        if (task.scenario, task.seed) == first:
            entry.update(summary=result["summary"], status_counts=result["status_counts"],
                         weights_min=result["weights_min"],
                         weights_max=result["weights_max"],
                         max_abs_thruster_N=result["max_abs_thruster_N"])
            series[task.allocator] = result["series"]
    targets = {}
    for name, limit in TARGETS_S.items():
        # The targets are for a 60 s run; a much shorter one is dominated by start-up.
        if name in allocators and allocators[name]["summary"]["duration_s"] >= 30.0:
            # The targets are for a 60 s run; scale a shorter or longer one to it.
            wall = allocators[name]["summary"]["wall_time_s"]
            projected = wall * 60.0 / allocators[name]["summary"]["duration_s"]
            targets[name] = {"target_s": limit, "projected_60s_s": projected,
                             "met": projected < limit}
    share_targets = {}
    for name, limit in ALLOCATOR_SHARE_TARGETS.items():
        if name in allocators:
            summary = allocators[name]["summary"]
            allocator_s, _, _, ratio = time_split(summary)
            share_targets[name] = {"target": limit, "ratio": ratio, "allocator_s": allocator_s,
                                   "wall_s": summary["wall_time_s"], "met": ratio <= limit}
    relative_targets = {}
    for name, (baseline, limit) in RELATIVE_TARGETS.items():
        if name in allocators and baseline in allocators:
            wall = allocators[name]["summary"]["wall_time_s"]
            base_wall = allocators[baseline]["summary"]["wall_time_s"]
            ratio = wall / base_wall if base_wall > 0 else float("inf")
            relative_targets[name] = {"baseline": baseline, "target": limit, "ratio": ratio,
                                      "wall_s": wall, "baseline_wall_s": base_wall,
                                      "met": ratio <= limit}
    return {"scenario": first[0], "seed": first[1], "allocators": allocators,
            "targets": targets, "share_targets": share_targets,
            "relative_targets": relative_targets}, series


def time_split(summary: dict[str, Any]) -> tuple[float, float, float, float]:
    """``(allocator s, rest s, rest us per step, wall / allocator)`` of a run's summary:
    its allocator calls (``allocator_time_s``), everything else in its wall time (also
    per control step: a figure that does not move with the allocator's speed), and the
    ratio of the wall time to the allocator calls (NaN when none were recorded)."""
    wall = float(summary["wall_time_s"])
    allocator = float(summary.get("allocator_time_s", float("nan")))
    ratio = wall / allocator if allocator > 0 else float("nan")
    steps = summary.get("n_steps")
    per_step = 1e6 * (wall - allocator) / steps if steps else float("nan")
    return allocator, wall - allocator, per_step, ratio


def print_valve(report: dict[str, Any], targets: bool = True) -> None:
    """The paper's Tables 7-11, the unmet demand, the run times (and with ``targets``
    the wall-time targets), and the sweep when there is one."""
    runs = {name: entry["summary"] for name, entry in report["allocators"].items()}
    baseline = FIXED if FIXED in runs else next(iter(runs))
    some = next(iter(runs.values()))
    print(f"valve turn, scenario {report['scenario']}, seed {report['seed']}, "
          f"{some['duration_s']:g} s; changes against {baseline}")
    print("\nvalve-angle error, deg (paper's Tables 7-8)")
    print(change_table("", {name: {"max |error|": s["max_valve_error_deg"],
                                   "final |error|": abs(s["final_valve_error_deg"]),
                                   "rms error": s["rms_valve_error_deg"]}
                            for name, s in runs.items()}, baseline))
    print("\nmaximum joint torque, N m (paper's Table 9)")
    print(change_table("joint", {name: {j: s["max_abs_tau"][j] for j in JOINTS}
                                 for name, s in runs.items()}, baseline))
    print("\nmaximum thrust, N and N m (paper's Table 10)")
    thrust = {name: {**{a: s["max_abs_tau"][a] for a in VEHICLE},
                     **{f"thruster {i + 1}": f for i, f in
                        enumerate(report["allocators"][name]["max_abs_thruster_N"])}}
              for name, s in runs.items()}
    print(change_table("", thrust, baseline))
    weighted = {name: e for name, e in report["allocators"].items() if e["weights_min"]}
    if weighted:
        print("\nweights, min .. max over the run (paper's Table 11)")
        print(format_table(["weight", *(f"{name} {end}" for name in weighted
                                        for end in ("min", "max"))],
                           [[w, *(e[end][i] for e in weighted.values()
                                  for end in ("weights_min", "weights_max"))]
                            for i, w in enumerate(WEIGHT_NAMES)]))
    print("\nunmet demand |b - A tau| of the allocations (N, N m; integral over the run "
          "and the 4 rows of u, N s + N m s); not met = failed + infeasible + saturated")
    print(format_table(["allocator", "max unmet", "unmet integral", "not met"],
                       [[name, s.get("max_unmet", float("nan")),
                         s.get("unmet_integral", float("nan")), s["failed_allocations"]]
                        for name, s in runs.items()]))
    print("\nrun (wall time = allocator calls + rest: model, controller, plant, recording)")
    print(format_table(["allocator", "wall s", "alloc s", "rest s", "rest us/step", "wall/alloc",
                        "alloc med us", "search med us", "sum tau_j^2 dt", "closure",
                        *STATUS_HEADERS],
                       [[name, s["wall_time_s"], *time_split(s), 1e6 * s["alloc_time_median_s"],
                         1e6 * s["alloc_time_search_median_s"], s["joint_torque_sq_sum"],
                         s["max_constraint_violation"],
                         *status_columns(report["allocators"][name]["status_counts"])]
                        for name, s in runs.items()]))
    for name, target in (report["targets"] if targets else {}).items():
        print(f"target {name}: 60 s run under {target['target_s']:g} s: "
              f"{target['projected_60s_s']:.2f} s ({'met' if target['met'] else 'MISSED'}; "
              "measured with the sweep's other runs in parallel)")
    for name, target in (report.get("relative_targets", {}) if targets else {}).items():
        print(f"target {name}: run at most {target['target']:g}x {target['baseline']}'s: "
              f"{target['ratio']:.2f}x ({target['wall_s']:.2f} s against "
              f"{target['baseline_wall_s']:.2f} s; {'met' if target['met'] else 'MISSED'}; "
              f"same invocation)")
    for name, target in (report.get("share_targets", {}) if targets else {}).items():
        print(f"target {name}: wall time at most {target['target']:g}x its allocator calls: "
              f"{target['ratio']:.2f}x ({target['allocator_s']:.2f} s of {target['wall_s']:.2f} s; "
              f"{'met' if target['met'] else 'MISSED'}; ratio within the run)")
    if any(len(entry["runs"]) > 1 for entry in report["allocators"].values()):
        print("\nsweep, every scenario and seed")
        print(format_table(["allocator", "scenario", "seed", "max err deg", "final err deg",
                            "max |tau_j|", "sum tau_j^2 dt", "max thrust N", "max unmet",
                            "unmet int", "wall s",
                            "alloc s", "rest s", "rest us/step", "wall/alloc",
                            *STATUS_HEADERS],
                           [[name, run["scenario"], run["seed"],
                             run["summary"]["max_valve_error_deg"],
                             run["summary"]["final_valve_error_deg"],
                             run["summary"]["max_abs_joint_tau"],
                             run["summary"]["joint_torque_sq_sum"],
                             run["summary"]["max_abs_thrust_N"],
                             run["summary"].get("max_unmet", float("nan")),
                             run["summary"].get("unmet_integral", float("nan")),
                             run["summary"]["wall_time_s"], *time_split(run["summary"]),
                             *status_columns(run["status_counts"])]
                            for name, entry in report["allocators"].items()
                            for run in entry["runs"]]))
    if "pool" in report:
        print_pool(report["pool"], "runs")


def task_clock() -> tuple[float, float]:
    """``(wall, CPU)`` seconds now, for a task's own time (:func:`pool_figures`)."""
    return perf_counter(), process_time()


def task_times(start: tuple[float, float]) -> dict[str, float]:
    """A task's own ``task_wall_s`` and ``task_cpu_s`` since ``start`` (:func:`task_clock`)."""
    wall, cpu = task_clock()
    return {"task_wall_s": wall - start[0], "task_cpu_s": cpu - start[1]}


def pool_figures(results: Sequence[dict[str, Any]], sweep_wall: float, workers: int | None,
                 scheduler: str | None, load_before: float | None = None,
                 sweep: Sweep | None = None) -> dict[str, Any]:
    """The speed-up of a sweep, measured in the same run.

    ``speedup`` is the tasks' own CPU time summed (what one process on an idle core spends
    on them: a task that waits for a core, on a shared machine, does not count its wait)
    over the sweep's wall time (pool start-up, warm-up, imbalance and result transfer
    included); ``per_worker`` is that over the worker count ``N`` (None on a Dask cluster
    without ``sweep``). ``tasks_wall_s`` (their wall times summed) is larger than
    ``tasks_cpu_s`` when the machine was busy; ``per_worker`` is the product of ``busy``
    (the share of the sweep the workers spent in tasks: what the pool itself loses to
    start-up, warm-up, imbalance and transfer) and ``cpu_share`` (the share of the tasks'
    wall time the machine gave them a core). ``load_before`` is the load average when
    the sweep started (``os.getloadavg``).

    With ``sweep`` (:func:`benchmarks.sweep.run_sweep`'s), the times are its units' (every
    task and part, warm-up excluded: a worker's warm-up counts as its idle time, the
    serial run's included), ``N`` its workers (a Dask cluster's threads), and the idle
    worker time is split per worker (means, s): ``startup_s`` before its first task
    (pool start-up and warm-up), ``tail_s`` after its last one, ``gaps_s`` between.
    """
    tasks = len(results)
    if sweep is not None:
        n, sweep_wall = sweep.workers, sweep.wall_s
        cpu = float(sum(unit.cpu_s for unit in sweep.units))
        wall = float(sum(unit.wall_s for unit in sweep.units))
    else:
        n = None if scheduler is not None else min(default_workers() if workers is None
                                                    else workers, max(tasks, 1))
        cpu = float(sum(result["task_cpu_s"] for result in results))
        wall = float(sum(result["task_wall_s"] for result in results))
    speedup = cpu / sweep_wall if sweep_wall > 0 else float("nan")
    per_worker = speedup / n if n else None
    # per_worker = busy * cpu_share: how much of the sweep the workers spent in tasks
    # (the pool's own cost: start-up, imbalance, transfer) times how much of their time
    # in tasks the machine gave them a core.
    busy = wall / (n * sweep_wall) if n and sweep_wall > 0 else None
    cpu_share = cpu / wall if wall > 0 else float("nan")
    figures = {"tasks": tasks, "workers": n, "scheduler": scheduler, "sweep_wall_s": sweep_wall,
               "tasks_cpu_s": cpu, "tasks_wall_s": wall, "speedup": speedup,
               "per_worker": per_worker, "busy": busy, "cpu_share": cpu_share,
               "target_per_worker": POOL_EFFICIENCY_TARGET,
               "met": None if per_worker is None or n == 1
               else per_worker >= POOL_EFFICIENCY_TARGET,
               "load_before": load_before, "cpus": os.cpu_count()}
    if sweep is not None:
        figures.update(units=len(sweep.units), warm_s=sweep.warm_s, **idle_split(sweep))
    return figures


def idle_split(sweep: Sweep) -> dict[str, float | None]:
    """Where the workers' idle time of a sweep went, per worker (means, s): before its
    first call (``startup_s``), after its last (``tail_s``), between (``gaps_s``); a
    worker that ran nothing counts as idle throughout in ``startup_s``. ``by_worker``:
    per worker (a list, in order of first call), its name, calls, first start and last
    end (s into the sweep), time in calls and their CPU time. All None when the units'
    clocks are not this machine's (a remote Dask cluster)."""
    none = {"startup_s": None, "tail_s": None, "gaps_s": None, "by_worker": None}
    n = sweep.workers
    units = sweep.units
    if not n or not units or any(unit.start_s < sweep.start_s or unit.end_s > sweep.end_s
                                 for unit in units):
        return none
    by_worker: dict[str, list[Any]] = {}
    for unit in units:
        by_worker.setdefault(unit.worker, []).append(unit)
    if len(by_worker) > n:
        return none
    startup = tail = gaps = 0.0
    per_worker = []
    for worker, worker_units in by_worker.items():
        first = min(unit.start_s for unit in worker_units)
        last = max(unit.end_s for unit in worker_units)
        busy = sum(unit.wall_s for unit in worker_units)
        startup += first - sweep.start_s
        tail += sweep.end_s - last
        gaps += (last - first) - busy
        per_worker.append({"worker": worker, "calls": len(worker_units),
                           "first_s": first - sweep.start_s, "last_s": last - sweep.start_s,
                           "busy_s": busy, "cpu_s": sum(unit.cpu_s for unit in worker_units)})
    startup += (n - len(by_worker)) * sweep.wall_s  # workers that ran nothing
    return {"startup_s": startup / n, "tail_s": tail / n, "gaps_s": gaps / n,
            "by_worker": sorted(per_worker, key=lambda entry: entry["first_s"])}


def load_average() -> float | None:
    """The 1-minute load average (None where the platform has none)."""
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return None


def print_pool(pool: dict[str, Any], what: str) -> None:
    """One line: the sweep's wall time, its tasks' own CPU time, the speed-up per worker."""
    processes = (pool["workers"] or 1) - 1
    where = (f"the Dask cluster at {pool['scheduler']}" if pool["scheduler"] is not None
             else "this process" if not processes
             else f"{pool['workers']} workers (this process and {processes} worker "
                  f"process{'es' if processes > 1 else ''})")
    load = ("" if pool["load_before"] is None else
            f"; load average {pool['load_before']:.2f} on {pool['cpus']} CPUs before")
    line = (f"\nsweep: {pool['tasks']} {what} on {where}: {pool['sweep_wall_s']:.2f} s wall; the "
            f"{what}' own CPU time {pool['tasks_cpu_s']:.2f} s (wall {pool['tasks_wall_s']:.2f} s"
            f"{load}): speed-up {pool['speedup']:.2f}")
    if pool["per_worker"] is not None and pool["workers"] > 1:
        line += (f" = {pool['per_worker']:.2f} N (target >= {pool['target_per_worker']:g} N: "
                 f"{'met' if pool['met'] else 'MISSED'}) = workers busy "
                 f"{100 * pool['busy']:.0f} % of the sweep x a core for "
                 f"{100 * pool['cpu_share']:.0f} % of their task time")
    if pool.get("startup_s") is not None:
        line += (f"\nworkers idle (mean per worker): {pool['startup_s']:.2f} s before their "
                 f"first task (pool start-up, warm-up), {pool['gaps_s']:.2f} s between "
                 f"tasks, {pool['tail_s']:.2f} s after their last; {pool['units']} calls")
    print(line)


def run_valve(names: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int], *,
              duration: float, search_period: float | None = None, params: str | None = None,
              overrides: Sequence[tuple[str, Any]] = (), plots: str | None = None,
              workers: int | None = None, scheduler: str | None = None,
              progress: bool = True) -> dict[str, Any]:
    """Run the sweep, write the figures, return the report (see :func:`summarize_valve`;
    plus ``pool``, :func:`pool_figures`)."""
    tasks = valve_tasks(names, scenarios, seeds, duration=duration,
                        search_period=search_period, params=params, overrides=overrides)
    load = load_average()
    sweep = run_sweep(valve_task, tasks, workers=workers, scheduler=scheduler,
                      description="valve runs", progress=progress, cost=valve_cost,
                      warm=(warm_up_runs, valve_warm_plan(tasks)))
    results = sweep.results
    report, series = summarize_valve(tasks, results)
    # Every further scenario's tables (first seed) as the first one's: the fault and
    # rate-limit scenarios are read apart, not only in the sweep's one-line rows.
    first_seed = tasks[0].seed
    for scenario in dict.fromkeys(task.scenario for task in tasks):
        if scenario == report["scenario"]:
            continue
        chosen = [i for i, task in enumerate(tasks)
                  if task.scenario == scenario and task.seed == first_seed]
        report.setdefault("scenarios", {})[scenario] = summarize_valve(
            [tasks[i] for i in chosen], [results[i] for i in chosen])[0]
    report["pool"] = pool_figures(results, sweep.wall_s, workers, scheduler, load, sweep)
    if plots is not None:
        from .plots import valve_figures

        report["plots"] = valve_figures(series, report, plots)
    return report


def run(args: argparse.Namespace) -> dict[str, Any]:
    """``uvms-bench valve``: print the tables, return the JSON-able results."""
    v = settings()["valve"]
    names = allocator_names(args.allocators, default=v["allocators"])
    scenarios = scenario_names(args.scenarios, v["scenarios"])
    report = run_valve(names, scenarios, args.seeds, duration=args.duration,
                       search_period=args.search_period, params=args.params,
                       overrides=args.overrides, plots=args.plots, workers=args.workers,
                       scheduler=args.scheduler, progress=args.progress)
    print_valve(report)
    for scenario_report in report.get("scenarios", {}).values():
        print()
        print_valve(scenario_report, targets=False)
    for path in report.get("plots", []):
        print(f"wrote {path}")
    return report
