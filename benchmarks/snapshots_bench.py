"""``uvms-bench snapshots``: every allocator on the real problems of the valve turn.

The problems are the ones the controller hands its allocator: a closed-loop ``fixed``
run per scenario (plant variants of ``data/bench.toml``: valve rust, water current)
and seed records the allocation problems of seeded, randomly chosen control steps.
Every allocator then solves every recorded problem, timed over ``--repeat`` calls.

Per allocator: the relative gap ``(f - f*) / max(f*, floor)`` of its objective
``f = sum_j tau_j^2`` to the reference ``f*`` of the same problem (median, p95, max,
min; over the problems that have a reference; a negative gap means the allocator broke
a bound to get below the bounded optimum). As in ``uvms-bench solvers``, ``f*`` is the
least objective any exact allocator of the run (``tags.exact``: ``qp``, ``qp:*``,
``nlp:*``) reached with status OPTIMAL, so an exact allocator that stops above the
others shows a positive gap, ``qp`` included. Only when the run compares no exact
allocator is ``qp`` run as well, untimed and unlisted, as the reference
(``REFERENCE``). The largest residual ``|A tau - b|`` and bound violation, the counts
per status (optimal, suboptimal, bounds violated, infeasible, failed), the time per call
(median, p99) and the share of calls over the control-period budget (one determination
for searching allocators, ``tags.searching``: ``taguchi``; one allocation for the
others). ``fixed`` and ``taguchi`` are the paper's set-up
(:func:`benchmarks.options.make_named_allocator`). Wall-clock times depend on the machine and
its load; everything else is a function of the seeds alone.
"""

from __future__ import annotations

import argparse
import os
import sys
import zlib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache, partial
from typing import Any

import numpy as np

from allocation import (
    Allocation,
    AllocationProblem,
    Allocator,
    AllocatorTags,
    Status,
    make_allocator,
)

from .options import (
    add_scenario_arguments,
    add_sweep_arguments,
    allocator_names,
    check_params,
    every_allocator,
    make_named_allocator,
    positive_float,
    positive_int,
    scenario_names,
    scenario_overrides,
    settings,
)
from .report import STATUS_HEADERS, format_table, percentile, status_columns, status_counts
from .sweep import Split, run_sweep
from .valve_bench import (
    call_cost_us,
    load_average,
    pool_figures,
    print_pool,
    step_cost_us,
    task_clock,
    task_times,
    warm_up,
)

REFERENCE = "qp"
"""The exact allocator run as the reference when the run compares no exact allocator."""


@cache
def allocator_tags(name: str) -> AllocatorTags:
    """The capability tags of the allocator called ``name`` (made once to read them:
    construction is cheap, solvers are built on the first ``allocate``)."""
    return make_named_allocator(name).tags


def is_exact(allocator: Allocator | str) -> bool:
    """Whether an allocator (or the one called so) claims certified optima: its
    ``tags.exact`` (``qp``, ``qp:*``, ``nlp:*`` here), never its name."""
    tags = allocator.tags if isinstance(allocator, Allocator) else allocator_tags(allocator)
    return tags.exact


def is_searching(allocator: Allocator | str) -> bool:
    """Whether ``allocate`` is a search (judged on the search budget): ``tags.searching``."""
    tags = allocator.tags if isinstance(allocator, Allocator) else allocator_tags(allocator)
    return tags.searching


def reference_names(names: Sequence[str]) -> list[str]:
    """The allocators whose best OPTIMAL objective is ``f*``: the exact ones among
    ``names``, or ``[REFERENCE]`` (run only as the reference) when there is none."""
    return [name for name in names if is_exact(name)] or [REFERENCE]


@dataclass(frozen=True)
class SnapshotTask:
    """One closed-loop recording run and the evaluation of its problems."""

    scenario: str
    seed: int
    overrides: dict[str, Any]
    params: str | None
    duration: float
    count: int
    repeat: int
    allocators: tuple[str, ...]


class _Recorder(Allocator):
    """Wraps the run's allocator and keeps a copy of the problems of chosen steps.

    The controller calls ``allocate`` or ``reallocate`` exactly once per control step,
    so the call count is the step index.
    """

    def __init__(self, inner: Allocator, steps: Sequence[int]) -> None:
        self.inner = inner
        self.name = inner.name
        self.tags = inner.tags
        self.steps = set(int(step) for step in steps)
        self.calls = 0
        self.problems: list[AllocationProblem] = []

    def _record(self, problem: AllocationProblem) -> None:
        if self.calls in self.steps:
            self.problems.append(AllocationProblem(
                np.array(problem.A), np.array(problem.b), np.array(problem.cost),
                np.array(problem.lower), np.array(problem.upper), problem.names))
        self.calls += 1

    def allocate(self, problem: AllocationProblem, warm_start=None) -> Allocation:
        self._record(problem)
        return self.inner.allocate(problem, warm_start)

    def reallocate(self, problem: AllocationProblem, warm_start=None) -> Allocation:
        self._record(problem)
        return self.inner.reallocate(problem, warm_start)

    def _solve(self, problem, warm_start):  # pragma: no cover - allocate is overridden
        raise NotImplementedError


@contextmanager
def _native_stdout_silenced() -> Iterator[None]:
    """Point file descriptor 1 at /dev/null for a while (native libraries bypass
    ``sys.stdout``)."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no usable descriptor 1: nothing to silence
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def task_seed(task: SnapshotTask) -> int:
    """The sampling seed of a task: its seed and scenario, stable across machines."""
    return int(np.random.SeedSequence([task.seed, zlib.crc32(task.scenario.encode())])
               .generate_state(1)[0])


def record_problems(task: SnapshotTask) -> tuple[list[AllocationProblem], list[float]]:
    """Run the closed loop with ``fixed`` and return the sampled problems and their times."""
    from models import load_params, simulate
    from models.paper import fixed_allocator

    params = load_params(task.params, task.overrides)
    dt = float(params["simulation.plant_step"])
    steps_total = round(task.duration / dt) + 1
    rng = np.random.default_rng(task_seed(task))
    steps = np.sort(rng.choice(steps_total, size=min(task.count, steps_total), replace=False))
    recorder = _Recorder(fixed_allocator(params), steps)
    result = simulate(recorder, duration=task.duration, seed=task.seed, params=params)
    return recorder.problems, result.time[steps].tolist()


def snapshot_task(task: SnapshotTask) -> dict[str, Any]:
    """Record a task's problems and solve them with every allocator, in this process
    (:func:`record_task`, its parts and their join).

    Returns
    -------
    dict
        ``times`` (s into the run), ``reference`` (objective and status of ``qp`` per
        problem when no allocator of the task is exact, else None), and per allocator
        lists over the problems: ``objective``, ``residual``, ``bound_violation``,
        ``status``, ``time_s`` (``repeat`` per problem); ``task_wall_s``, ``task_cpu_s`` (the
        whole task's wall and CPU time: recording and every part).
    """
    split = record_task(task)
    return split.join([function(part) for function, part in split.parts])


@dataclass(frozen=True)
class SnapshotPart:
    """Some allocators of a task on its recorded problems (a sweep task of its own).

    ``problems`` holds each problem's ``(A, b, cost, lower, upper, names)``;
    ``reference``: this part also runs ``qp`` as the reference (:data:`REFERENCE`).
    """

    problems: tuple[tuple[Any, ...], ...]
    allocators: tuple[str, ...]
    reference: bool
    repeat: int


def record_task(task: SnapshotTask) -> Split:
    """Record a task's problems (a sweep task); its allocators then run as parts
    (:func:`evaluate_part`), grouped by :func:`allocator_groups`, and
    :func:`join_parts` puts their results together as :func:`snapshot_task`'s.

    Every allocator makes the same calls in the same order whatever its part (one
    untimed call on the first problem, then ``repeat`` calls per problem), so the parts
    change no result: only when each allocator is timed (within a part the allocators
    are interleaved per call, as a change of machine load should hit them alike).
    """
    start = task_clock()
    problems, times = record_problems(task)
    fallback = not any(is_exact(name) for name in task.allocators)
    data = tuple((p.A, p.b, p.cost, p.lower, p.upper, p.names) for p in problems)
    items = [*([None] if fallback else []), *task.allocators]
    groups = allocator_groups(items, len(problems) * task.repeat)
    parts = tuple((evaluate_part, SnapshotPart(data, tuple(n for n in group if n is not None),
                                               None in group, task.repeat))
                  for group, _ in groups)
    join = partial(join_parts, times=times, allocators=task.allocators, fallback=fallback,
                   recording=task_times(start))
    return Split(parts, join, tuple(cost for _, cost in groups))


def snapshot_warm_names(names: Sequence[str]) -> tuple[str, ...]:
    """The allocators a snapshot sweep makes: ``fixed`` (it records the problems),
    ``names``, and the reference of the gaps."""
    return tuple(dict.fromkeys(("fixed", *names, REFERENCE)))


def record_cost(task: SnapshotTask) -> float:
    """A recording run's estimated CPU time, s (the sweep starts the longest first)."""
    return 1e-3 * task.duration * step_cost_us("fixed")


def allocator_groups(names: Sequence[str | None], calls: int) -> list[tuple[list, float]]:
    """The allocators of a task's parts (None: the reference) with their estimated CPU
    time (s): ``calls`` calls each at :func:`benchmarks.valve_bench.call_cost_us`, packed
    first-fit by decreasing cost into parts of at most a quarter of the total or the
    costliest allocator, whichever is more (so that the sweep's last parts are short)."""
    costs = {name: 1e-6 * calls * call_cost_us(REFERENCE if name is None else name)
             for name in names}
    if not costs:
        return []
    capacity = max(max(costs.values()), 0.25 * sum(costs.values()))
    groups: list[tuple[list, float]] = []
    for name in sorted(costs, key=lambda n: -costs[n]):
        for index, (group, total) in enumerate(groups):
            if total + costs[name] <= capacity:
                groups[index] = ([*group, name], total + costs[name])
                break
        else:
            groups.append(([name], costs[name]))
    return groups


def evaluate_part(part: SnapshotPart) -> dict[str, Any]:
    """Solve a task's problems with a part's allocators (and the reference).

    Returns
    -------
    dict
        ``reference`` (objective and status lists, or None), ``allocators`` (name ->
        the lists of :func:`snapshot_task`), ``task_wall_s``, ``task_cpu_s``.
    """
    start = task_clock()
    problems = [AllocationProblem(*problem) for problem in part.problems]
    # nlp:* gets no thruster model here (unlike in the closed loop): every allocator
    # solves the same generalized problem, so that their objectives compare.
    allocators = {name: make_named_allocator(name) for name in part.allocators}
    reference = make_allocator(REFERENCE) if part.reference else None
    out: dict[str, Any] = {"reference": {"objective": [], "status": []} if reference else None,
                           "allocators": {name: {"objective": [], "residual": [],
                                                 "bound_violation": [], "status": [],
                                                 "time_s": []} for name in allocators}}
    if problems:
        # One untimed call each first: first calls build solvers (IPOPT's NLP) and print
        # banners from native code (HiGHS, on stdout, once per process).
        with _native_stdout_silenced():
            for allocator in [*([reference] if reference else []), *allocators.values()]:
                allocator.allocate(problems[0])
    for problem in problems:
        if reference is not None:
            exact = reference.allocate(problem)
            out["reference"]["objective"].append(exact.objective)
            out["reference"]["status"].append(exact.status.value)
        for repetition in range(part.repeat):
            # Interleaved, so that a change of machine load hits every allocator alike.
            for name, allocator in allocators.items():
                allocation = allocator.allocate(problem)
                entry = out["allocators"][name]
                entry["time_s"].append(allocation.solve_time)
                if repetition == 0:
                    entry["objective"].append(allocation.objective)
                    entry["residual"].append(allocation.residual)
                    entry["bound_violation"].append(allocation.bound_violation)
                    entry["status"].append(allocation.status.value)
    out.update(task_times(start))
    return out


def join_parts(parts: Sequence[dict[str, Any]], *, times: list[float],
               allocators: Sequence[str], fallback: bool,
               recording: dict[str, float]) -> dict[str, Any]:
    """A task's result (:func:`snapshot_task`'s) from its parts' (:func:`evaluate_part`),
    allocators in the task's order; the task's times are its recording's plus its
    parts'."""
    found = {name: entry for part in parts for name, entry in part["allocators"].items()}
    reference = next((part["reference"] for part in parts if part["reference"] is not None),
                     None)
    out: dict[str, Any] = {"times": times,
                           "reference": ({"objective": [], "status": []} if fallback and
                                         reference is None else reference),
                           "allocators": {name: found[name] for name in allocators}}
    for key in ("task_wall_s", "task_cpu_s"):
        out[key] = recording[key] + sum(part[key] for part in parts)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``uvms-bench snapshots``."""
    s, budget = settings()["snapshots"], settings()["budget"]
    parser.add_argument("--allocators", default=None,
                        help="comma-separated names (default: fixed and every available "
                             "allocator; 'fixed' is wpi with W_fixed, 'taguchi' the paper's "
                             "search)")
    parser.add_argument("--skip", default=None, metavar="NAMES",
                        help="comma-separated allocators to leave out, e.g. the slow "
                             "nlp:ipopt,qp:clarabel")
    add_scenario_arguments(parser, s, "plant and sampling seeds")
    parser.add_argument("--count", type=positive_int, default=s["count"],
                        help=f"problems sampled per scenario and seed (default {s['count']})")
    parser.add_argument("--repeat", type=positive_int, default=s["repeat"],
                        help=f"timed calls per problem and allocator (default {s['repeat']})")
    parser.add_argument("--duration", type=positive_float, default=None,
                        help=f"length of each recording run, s (default: the turn plus "
                             f"{s['hold_s']:g} s of holds, 26 s with the shipped parameters)")
    parser.add_argument("--budget-ms", type=positive_float, default=1e3 * budget["allocation_s"],
                        help="budget of one allocation, ms (default "
                             f"{1e3 * budget['allocation_s']:g})")
    parser.add_argument("--search-budget-ms", type=positive_float,
                        default=1e3 * budget["search_s"],
                        help="budget of one determination of a searching allocator "
                             "(tags.searching: taguchi), ms "
                             f"(default {1e3 * budget['search_s']:g})")
    add_sweep_arguments(parser)


def snapshot_tasks(names: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int], *,
                   count: int, repeat: int, duration: float | None, params: str | None,
                   overrides: Sequence[tuple[str, Any]]) -> list[SnapshotTask]:
    """The sweep: one task per scenario and seed, in that order; checked up front.

    ``duration`` None: the turn plus ``hold_s`` of ``data/bench.toml``.
    """
    tasks = []
    for scenario in scenarios:
        scenario_params = scenario_overrides(scenario, overrides)
        turn = check_params(params, scenario_params, duration)
        length = turn + settings()["snapshots"]["hold_s"] if duration is None else duration
        tasks += [SnapshotTask(scenario, seed, scenario_params, params, length, count,
                               repeat, tuple(names)) for seed in seeds]
    return tasks


def summarize_snapshots(tasks: Sequence[SnapshotTask], results: Sequence[dict], *,
                        budget_s: float, search_budget_s: float,
                        gap_floor: float) -> dict[str, Any]:
    """Pool the tasks' problems and compute every allocator's figures.

    The reference ``f*`` of a problem is the least objective of the allocators of
    :func:`reference_names` whose status is OPTIMAL (none: the problem has no reference
    and counts in no gap).

    Returns
    -------
    dict
        ``problems``, ``reference`` (the allocators ``f*`` is the best of),
        ``reference_run`` (True when ``qp`` was run only as the reference, no allocator
        compared being exact), ``reference_optimal`` (how many problems have a
        reference), ``gap_floor``, and ``allocators``: name -> ``gap_median``,
        ``gap_p95``, ``gap_max``, ``gap_min``, ``residual_max``, ``bound_violation_max``,
        ``status_counts``, ``time_median_s``, ``time_p99_s``, ``budget_s``,
        ``over_budget_share``, ``exact``.
    """
    names = tasks[0].allocators
    pooled_all = {name: {key: np.concatenate([r["allocators"][name][key] for r in results])
                         for key in ("objective", "residual", "bound_violation", "status",
                                     "time_s")}
                  for name in names}
    exact_names = reference_names(names)
    reference_run = not any(is_exact(name) for name in names)
    if reference_run:
        candidates = [(np.concatenate([r["reference"]["objective"] for r in results]),
                       np.concatenate([r["reference"]["status"] for r in results]))]
    else:
        candidates = [(pooled_all[name]["objective"], pooled_all[name]["status"])
                      for name in exact_names]
    count = sum(len(r["times"]) for r in results)
    reference = np.full(count, np.inf)
    for objective, status in candidates:
        reference = np.where(status == Status.OPTIMAL.value,
                             np.minimum(reference, objective), reference)
    optimal = np.isfinite(reference)
    allocators = {}
    for name in names:
        pooled = pooled_all[name]
        gaps = ((pooled["objective"][optimal] - reference[optimal])
                / np.maximum(reference[optimal], gap_floor))
        budget = search_budget_s if is_searching(name) else budget_s
        times = pooled["time_s"]
        allocators[name] = {
            "exact": is_exact(name),
            "gap_median": percentile(gaps, 50), "gap_p95": percentile(gaps, 95),
            "gap_max": float(gaps.max()) if gaps.size else float("nan"),
            "gap_min": float(gaps.min()) if gaps.size else float("nan"),
            "residual_max": float(pooled["residual"].max()),
            "bound_violation_max": float(pooled["bound_violation"].max()),
            "status_counts": status_counts(pooled["status"].tolist()),
            "time_median_s": float(np.median(times)), "time_p99_s": percentile(times, 99),
            "budget_s": budget, "over_budget_share": float(np.mean(times > budget)),
        }
    return {"problems": count, "reference": exact_names, "reference_run": reference_run,
            "reference_optimal": int(optimal.sum()), "gap_floor": gap_floor,
            "allocators": allocators}


def print_snapshots(report: dict[str, Any], header: str) -> None:
    """The snapshots table."""
    print(header)
    rows = []
    for name, e in report["allocators"].items():
        counts = e["status_counts"]
        rows.append([name, e["gap_median"], e["gap_p95"], e["gap_max"], e["residual_max"],
                     e["bound_violation_max"], *status_columns(counts),
                     1e6 * e["time_median_s"], 1e6 * e["time_p99_s"],
                     1e3 * e["budget_s"], 100.0 * e["over_budget_share"]])
    print(format_table(["allocator", "gap med", "gap p95", "gap max", "residual max",
                        "bound viol max", *STATUS_HEADERS, "median us", "p99 us", "budget ms",
                        "over budget %"], rows))


def run_snapshots(names: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int], *,
                  count: int, repeat: int, duration: float | None = None,
                  params: str | None = None,
                  overrides: Sequence[tuple[str, Any]] = (), budget_s: float,
                  search_budget_s: float, workers: int | None = None,
                  scheduler: str | None = None, progress: bool = True) -> dict[str, Any]:
    """Record, solve and summarise (see :func:`summarize_snapshots`; plus ``pool``, the
    sweep's speed-up: :func:`benchmarks.valve_bench.pool_figures`)."""
    tasks = snapshot_tasks(names, scenarios, seeds, count=count, repeat=repeat,
                           duration=duration, params=params, overrides=overrides)
    load = load_average()
    # Every task records its problems, then its allocators run as parts, longest first.
    sweep = run_sweep(record_task, tasks, workers=workers, scheduler=scheduler,
                      description="snapshots", progress=progress, cost=record_cost,
                      warm=(warm_up, snapshot_warm_names(names)), splits=True)
    results = sweep.results
    report = summarize_snapshots(tasks, results, budget_s=budget_s,
                                 search_budget_s=search_budget_s,
                                 gap_floor=settings()["snapshots"]["gap_floor"])
    report["pool"] = pool_figures(results, sweep.wall_s, workers, scheduler, load, sweep)
    return report


def snapshots_header(report: dict[str, Any], scenarios: Sequence[str],
                     seeds: Sequence[int]) -> str:
    """The line above the table: where the problems came from, what the gap is."""
    if report["reference_run"]:
        source = (f"f* the objective of {', '.join(report['reference'])} where its status is "
                  f"optimal (run only as the reference: no allocator compared is exact)")
    else:
        source = (f"f* the least objective with status optimal of the exact "
                  f"{', '.join(report['reference'])}")
    return (f"{report['problems']} allocation problems from closed-loop 'fixed' valve turns "
            f"(scenarios {', '.join(scenarios)}; seeds {', '.join(map(str, seeds))}); "
            f"gap (f - f*)/max(f*, {report['gap_floor']:g}), {source}; "
            f"{report['reference_optimal']} problems with an f*")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """``uvms-bench snapshots``: print the table, return the JSON-able results."""
    names = allocator_names(args.allocators, default=every_allocator(), skip=args.skip)
    scenarios = scenario_names(args.scenarios, settings()["snapshots"]["scenarios"])
    report = run_snapshots(names, scenarios, args.seeds, count=args.count, repeat=args.repeat,
                           duration=args.duration, params=args.params, overrides=args.overrides,
                           budget_s=1e-3 * args.budget_ms,
                           search_budget_s=1e-3 * args.search_budget_ms, workers=args.workers,
                           scheduler=args.scheduler, progress=args.progress)
    print_snapshots(report, snapshots_header(report, scenarios, args.seeds))
    print_pool(report["pool"], "tasks")
    return report
