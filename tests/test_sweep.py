"""benchmarks.sweep: task order, longest first, split tasks, warm-up, the idle split.

No timing is asserted: only which calls ran, where, in which order, with which result.
"""

from __future__ import annotations

import os
from functools import partial

import pytest

from benchmarks import sweep
from benchmarks.sweep import Split, Sweep, Unit, run_sweep, run_tasks
from benchmarks.valve_bench import idle_split, pool_figures

WARMED: list[str] = []


def square(x: int) -> int:
    return x * x


def pid_and_square(x: int) -> tuple[int, int]:
    return os.getpid(), x * x


def fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("three")
    return x


def warm(tag: str) -> None:
    WARMED.append(tag)


def broken_warm(tag: str) -> None:
    raise RuntimeError(tag)


def total(parts: list[int], *, offset: int) -> int:
    return offset + sum(parts)


def split_in_squares(x: int) -> Split:
    """x -> x + sum of squares of 0..x-1, as parts; x == 2 splits a part again."""
    parts = tuple((split_in_squares if (x == 2 and k == 1) else square, k) for k in range(x))
    return Split(parts, partial(total, offset=x), costs=tuple(float(k) for k in range(x)))


def expected(x: int) -> int:
    return x + sum(expected(k) if (x == 2 and k == 1) else k * k for k in range(x))


@pytest.mark.parametrize("workers", [1, 2])
def test_results_in_task_order_whatever_the_cost_order(workers):
    tasks = list(range(7))
    result = run_sweep(square, tasks, workers=workers, progress=False, cost=lambda x: x % 3)
    assert result.results == [x * x for x in tasks]
    assert sorted(unit.task for unit in result.units) == tasks
    assert result.workers == workers
    assert run_tasks(square, tasks, workers=workers, progress=False) == result.results


def test_longest_first_in_one_worker():
    tasks = [3.0, 1.0, 5.0, 2.0, 5.0]
    result = run_sweep(square, tasks, workers=1, progress=False, cost=lambda x: x)
    # Longest first; equal costs in task order.
    assert [unit.task for unit in result.units] == [2, 4, 0, 3, 1]
    assert all(unit.worker == "this process" for unit in result.units)


def test_two_workers_are_this_process_and_a_worker_process():
    result = run_sweep(pid_and_square, list(range(12)), workers=2, progress=False)
    assert [r[1] for r in result.results] == [x * x for x in range(12)]
    assert {unit.worker for unit in result.units} <= {"this process", *(
        f"pid {pid}" for pid, _ in result.results)}
    assert all(unit.start_s <= unit.end_s for unit in result.units)
    assert result.start_s <= min(u.start_s for u in result.units)
    assert result.end_s >= max(u.end_s for u in result.units)


@pytest.mark.parametrize("workers", [1, 2])
def test_split_tasks_join_in_part_order(workers):
    tasks = [0, 1, 2, 4, 3]
    result = run_sweep(split_in_squares, tasks, workers=workers, progress=False,
                       cost=float, splits=True)
    assert result.results == [expected(x) for x in tasks]
    # Every task and every part ran once (task 2's second part splits again, in one).
    assert len(result.units) == len(tasks) + sum(tasks) + 1


def test_split_uses_every_worker_for_one_task():
    result = run_sweep(split_in_squares, [4], workers=2, progress=False, splits=True)
    assert result.results == [expected(4)] and result.workers == 2
    assert run_sweep(split_in_squares, [4], workers=2, progress=False).workers == 1


def test_warm_runs_in_this_process_before_the_tasks_and_its_errors_are_ignored():
    WARMED.clear()
    result = run_sweep(square, [1, 2], workers=1, progress=False, warm=(warm, "w"))
    assert WARMED == ["w"] and result.results == [1, 4] and result.warm_s is not None
    assert run_sweep(square, [1, 2], workers=2, progress=False,
                     warm=(broken_warm, "x")).results == [1, 4]
    assert run_sweep(square, [1], workers=1, progress=False).warm_s is None


@pytest.mark.parametrize("workers", [1, 2])
def test_a_task_error_reaches_the_caller(workers):
    with pytest.raises(ValueError, match="three"):
        run_tasks(fail_on_three, list(range(6)), workers=workers, progress=False)


def test_forkserver_when_threads_run(monkeypatch):
    """With another thread running, workers come from the forkserver (and warm up)."""
    monkeypatch.setattr(sweep.threading, "active_count", lambda: 2)
    result = run_sweep(pid_and_square, list(range(4)), workers=2, progress=False,
                       warm=(warm, "fs"))
    assert [r[1] for r in result.results] == [0, 1, 4, 9]


def _sweep(units, start=0.0, end=10.0, workers=2) -> Sweep:
    return Sweep(results=[], units=units, start_s=start, end_s=end, workers=workers)


def test_idle_split_per_worker():
    units = [Unit(0, "a", 1.0, 4.0, 3.0), Unit(1, "a", 5.0, 9.0, 4.0),
             Unit(2, "b", 2.0, 10.0, 8.0)]
    split = idle_split(_sweep(units))
    assert split["startup_s"] == pytest.approx((1.0 + 2.0) / 2)
    assert split["tail_s"] == pytest.approx((1.0 + 0.0) / 2)
    assert split["gaps_s"] == pytest.approx((1.0 + 0.0) / 2)
    # busy + idle = the workers' time
    busy = sum(u.wall_s for u in units)
    idle = split["startup_s"] + split["tail_s"] + split["gaps_s"]
    assert busy + 2 * idle == pytest.approx(2 * 10.0)
    assert split["by_worker"][0] == {"worker": "a", "calls": 2, "first_s": 1.0,
                                     "last_s": 9.0, "busy_s": 7.0, "cpu_s": 7.0}
    # A worker that ran nothing idles throughout; foreign clocks give no split.
    assert idle_split(_sweep(units[:2]))["startup_s"] == pytest.approx((1.0 + 10.0) / 2)
    assert idle_split(_sweep([Unit(0, "a", 11.0, 12.0, 1.0)]))["startup_s"] is None


def test_pool_figures_from_the_sweep_units():
    units = [Unit(0, "a", 1.0, 4.0, 3.0), Unit(1, "a", 5.0, 9.0, 2.0),
             Unit(2, "b", 2.0, 10.0, 8.0)]
    pool = pool_figures([{}] * 3, 99.0, 2, None, 0.5, _sweep(units))
    assert pool["sweep_wall_s"] == 10.0 and pool["tasks_cpu_s"] == 13.0
    assert pool["speedup"] == pytest.approx(1.3)
    assert pool["per_worker"] == pytest.approx(0.65)
    assert pool["per_worker"] == pytest.approx(pool["busy"] * pool["cpu_share"])
    assert pool["units"] == 3 and pool["met"] is False
    # On a Dask cluster the sweep knows its threads: N is defined.
    dask = Sweep(results=[], units=units, start_s=0.0, end_s=10.0, workers=4,
                 scheduler="tcp://x:1")
    assert pool_figures([{}] * 3, 10.0, None, "tcp://x:1", None, dask)["workers"] == 4


def test_snapshot_parts_change_no_result():
    """Every allocator makes the same calls whatever part it is in: the grouped parts
    give what one part with every allocator gives (timings aside)."""
    from benchmarks import snapshots_bench as sb

    names = ["qp", "taguchi", "fixed", "wls", "cgi"]
    task = sb.snapshot_tasks(names, ["rusty"], [0], count=5, repeat=2, duration=None,
                             params=None, overrides=[("trajectory.speed_deg_per_s", 90.0)])[0]
    split = sb.record_task(task)
    assert len(split.parts) > 1 and split.costs is not None
    grouped = split.join([function(part) for function, part in split.parts])
    whole = split.parts[0][1]
    one = sb.evaluate_part(sb.SnapshotPart(whole.problems, tuple(names), False, whole.repeat))

    def untimed(entry):
        return {key: value for key, value in entry.items() if key != "time_s"}

    assert list(grouped["allocators"]) == names
    for name in names:
        assert untimed(grouped["allocators"][name]) == untimed(one["allocators"][name])
        assert len(grouped["allocators"][name]["time_s"]) == 5 * 2
    assert grouped["reference"] is None and grouped["times"] == sb.snapshot_task(task)["times"]


def test_snapshot_reference_runs_in_one_part_when_no_allocator_is_exact():
    from benchmarks import snapshots_bench as sb

    task = sb.snapshot_tasks(["fixed", "wls"], ["paper"], [1], count=4, repeat=1,
                             duration=None, params=None,
                             overrides=[("trajectory.speed_deg_per_s", 90.0)])[0]
    split = sb.record_task(task)
    assert sum(part.reference for _, part in split.parts) == 1
    result = split.join([function(part) for function, part in split.parts])
    assert len(result["reference"]["objective"]) == len(result["times"]) == 4
    assert list(result["allocators"]) == ["fixed", "wls"]


def test_the_valve_warm_up_computes_each_runs_path_once_and_no_run_recomputes_it(
        monkeypatch):
    """A sweep's runs share their desired path: the warm-up computes it (once per
    parameter set and duration), so that no run's wall time holds it."""
    import models
    from benchmarks.valve_bench import valve_task, valve_tasks, valve_warm_plan, warm_up_runs
    from models import simulation

    tasks = valve_tasks(["fixed", "wpi"], ["paper", "clean"], [0, 1], duration=5.0,
                        overrides=[("trajectory.turn_deg", 10.0)])
    names, runs = valve_warm_plan(tasks)
    assert names == ("fixed", "wpi") and len(runs) == 2  # two scenarios, one duration
    computed = []
    original = simulation.desired_trajectory
    monkeypatch.setattr(simulation, "_TRAJECTORIES", {})
    monkeypatch.setattr(simulation, "desired_trajectory",
                        lambda *args: computed.append(args) or original(*args))
    warm_up_runs((names, runs))
    assert len(computed) == 1  # "clean" changes the plant, not the geometry or the path
    for task in tasks:
        valve_task(task)
    assert len(computed) == 1  # every run found its path computed
    with pytest.raises(models.ModelError, match="shorter than the valve turn"):
        models.prepare_simulation(duration=1.0)
    warm_up_runs((names, [(None, {}, 1.0)]))  # a bad run: the task reports it, not the warm-up


def test_the_main_job_warms_up_every_allocator_and_the_path_and_starts_the_longest_first(
        monkeypatch):
    """``uvms-bench``'s one sweep (valve runs and snapshots): a warm-up that makes every
    allocator of both parts and computes the valve path (before it, the first run of
    each allocator paid for loading it: 0.2 s of qp's 60 s run), tasks costed."""
    import argparse

    from benchmarks import paper_bench
    from benchmarks.snapshots_bench import record_cost
    from benchmarks.valve_bench import valve_cost, valve_task

    seen = {}

    class CapturedError(Exception):
        pass

    def capture(function, tasks, **options):
        seen.update(tasks=tasks, **options)
        raise CapturedError

    monkeypatch.setattr(paper_bench, "run_tasks", capture)
    parser = argparse.ArgumentParser()
    paper_bench.add_arguments(parser)
    args = parser.parse_args(["--allocators", "fixed,qp", "--snapshot-allocators", "wpi,cgi"])
    with pytest.raises(CapturedError):
        paper_bench.run(args)
    warm, (names, runs) = seen["warm"]
    assert warm.__name__ == "warm_up_runs"
    assert set(names) == {"fixed", "qp", "wpi", "cgi"} and len(runs) == 1
    assert runs[0][2] == args.duration
    costs = [seen["cost"](pair) for pair in seen["tasks"]]
    for pair, cost in zip(seen["tasks"], costs, strict=True):
        function, task = pair
        assert cost == (valve_cost(task) if function is valve_task else record_cost(task))
    assert min(costs[:2]) > max(costs[2:])  # the 60 s runs first
