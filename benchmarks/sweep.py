"""Run a sweep's independent tasks in parallel: worker processes, or a Dask cluster.

A task is a picklable argument of a module-level function; every task carries its own
seed, so a task's result depends only on the task, never on which worker ran it or
when. Results come back in task order, hence identical whichever way they ran (wall
clock timings aside).

What keeps ``N`` workers busy (issue 10: a speed-up of at least 0.8 N):

* **longest first**: with a ``cost`` estimate per task, the ready tasks start in order of
  decreasing cost (a long task started last would run alone at the end);
* **finer tasks**: a task may return a :class:`Split`, parts that run as tasks of their
  own and whose results its ``join`` combines (in this process) into the task's result;
  parts join the queue as soon as their task is done;
* **no cold workers**: a ``warm`` function (loading compiled kernels, making the
  sweep's allocators) runs once in this process, outside the tasks' own times, and the
  worker processes are forked from it afterwards (a fork costs milliseconds; a
  forkserver worker started cold took about 2 s on the 2-core machine). When this
  process runs other threads (that a fork would copy in an undefined state), workers
  come from the forkserver instead, whose parent imported :data:`_PRELOAD` once, and
  each runs ``warm`` before its first task;
* **this process works too**: ``--workers N`` runs ``N - 1`` worker processes and one
  thread of this process.

:func:`run_sweep` returns the results and every call's own wall and CPU time and worker
(:class:`Unit`), from which the benchmarks print the speed-up and where the rest went.
"""

from __future__ import annotations

import contextlib
import contextvars
import heapq
import itertools
import math
import multiprocessing
import os
import sys
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import (
    FIRST_COMPLETED,
    Future,
    ProcessPoolExecutor,
    ThreadPoolExecutor,
    wait,
)
from dataclasses import dataclass, field
from time import perf_counter, process_time, thread_time
from typing import Any, TypeVar

from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")

# Modules the forkserver imports once, before it forks each worker, so that workers start
# warm instead of importing numpy, scipy and CasADi each; the last one also loads the
# compiled kernels every sweep uses (benchmarks/_preload.py).
_PRELOAD = ["numpy", "scipy.optimize", "allocation", "models.simulation", "taguchi",
            "benchmarks._preload"]

DEFAULT_CONNECT_TIMEOUT_S = 10.0
"""Seconds to wait for a Dask scheduler to answer (``--connect-timeout``)."""
_connect_timeout: contextvars.ContextVar[float | None] = contextvars.ContextVar(
    "connect_timeout", default=None)


@contextlib.contextmanager
def connect_timeout(seconds: float | None) -> Iterator[None]:
    """Within the block, :func:`run_tasks` waits ``seconds`` for a scheduler to answer
    unless told otherwise (``uvms-bench --connect-timeout``); None keeps the default."""
    token = _connect_timeout.set(seconds)
    try:
        yield
    finally:
        _connect_timeout.reset(token)


def default_workers() -> int:
    """The default ``--workers``: the number of CPUs."""
    return os.cpu_count() or 1


@dataclass(frozen=True)
class Split:
    """What a task returns when its remaining work is better run as tasks of its own.

    ``parts`` are ``(function, argument)`` pairs (module-level functions, picklable
    arguments), each run as a task (possibly by another worker, in any order); ``join``
    (picklable: a module-level function or a :func:`functools.partial` of one) is called
    in the sweep's process with the parts' results in ``parts`` order, and its return
    value is the task's result. ``costs`` (one per part) order the parts among the ready
    tasks, longest first. A part may return a :class:`Split` itself.
    """

    parts: tuple[tuple[Callable[[Any], Any], Any], ...]
    join: Callable[[list[Any]], Any]
    costs: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Unit:
    """One call that ran in a sweep: a task, or a part of a :class:`Split` task.

    ``start_s`` and ``end_s`` are ``time.perf_counter`` readings (one clock for every
    process of a machine on Linux; not comparable across the machines of a Dask
    cluster); ``wall_s`` and ``cpu_s`` the call's own wall and CPU time (CPU of its
    thread in this process's worker thread, of its process in a worker process).
    """

    task: int
    worker: str
    start_s: float
    end_s: float
    cpu_s: float

    @property
    def wall_s(self) -> float:
        return self.end_s - self.start_s


@dataclass
class Sweep:
    """The outcome of :func:`run_sweep`: ``results`` in task order, ``units`` (every
    call, in completion order), ``start_s`` / ``end_s`` (``perf_counter`` when the sweep
    began, connection and pool start-up included, and when its last result arrived),
    ``workers`` (processes and threads that ran tasks: ``N``; on a Dask cluster its
    threads), ``scheduler``, ``warm_s`` (wall time of the warm-up this process waited
    for: its own, or the Dask workers'; None without ``warm``)."""

    results: list[Any]
    units: list[Unit] = field(default_factory=list)
    start_s: float = 0.0
    end_s: float = 0.0
    workers: int | None = None
    scheduler: str | None = None
    warm_s: float | None = None

    @property
    def wall_s(self) -> float:
        return self.end_s - self.start_s


def run_tasks(function: Callable[[T], R], tasks: Sequence[T], **options: Any) -> list[R]:
    """``[function(task) for task in tasks]``, in parallel, in task order: the
    ``results`` of :func:`run_sweep` (same parameters)."""
    return run_sweep(function, tasks, **options).results


def run_sweep(function: Callable[[Any], Any], tasks: Sequence[Any], *,
              workers: int | None = None, scheduler: str | None = None,
              connect_timeout: float | None = None, description: str = "tasks",
              progress: bool = True, cost: Callable[[Any], float] | None = None,
              warm: tuple[Callable[[Any], Any], Any] | None = None,
              splits: bool = False) -> Sweep:
    """``[function(task) for task in tasks]``, in parallel, in task order, with every
    call's own times.

    Parameters
    ----------
    function : callable
        A module-level function (it is pickled by reference).
    tasks : sequence
        Picklable arguments, one call each.
    workers : int, optional
        Worker processes (default :func:`default_workers`); 1 runs in this process.
        Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``); the tasks then
        run on its cluster. Needs the ``dask`` extra.
    connect_timeout : float, optional
        Seconds to wait for the scheduler to answer: default the enclosing
        :func:`connect_timeout` block's, else :data:`DEFAULT_CONNECT_TIMEOUT_S`.
    description : str
        Label of the progress bar (tqdm, on stderr).
    progress : bool
        Show the progress bar.
    cost : callable, optional
        An estimate of a task's run time (any unit): tasks start longest first. Only
        the order changes, never a result.
    warm : (function, argument), optional
        ``function(argument)`` is run once by this process before the sweep's workers
        are forked from it (or by every worker that does not inherit it: forkserver and
        Dask workers), outside the tasks' own times but within the sweep's; an exception
        there is ignored (the task that needs what failed reports it).
    splits : bool
        Tasks may return a :class:`Split`: use all ``workers`` even for fewer tasks.

    Raises
    ------
    ValueError
        ``workers < 1``, dask not installed, a malformed scheduler address (at once), or
        a scheduler that does not answer within ``connect_timeout``.
    """
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    start = perf_counter()
    # Connect first, so that an unreachable scheduler fails before any progress bar.
    if connect_timeout is None:
        connect_timeout = _connect_timeout.get()
    if connect_timeout is None:
        connect_timeout = DEFAULT_CONNECT_TIMEOUT_S
    client = _connect(scheduler, connect_timeout) if scheduler is not None else None
    sweep = Sweep(results=[], start_s=start, scheduler=scheduler)
    n = workers if splits and tasks else min(workers, len(tasks))
    pool = None
    if client is None:
        sweep.workers = max(n, 1)
        # This process warms up first (the serial run's warm-up, and what forked workers
        # inherit); the worker processes start before any thread (a progress bar's).
        sweep.warm_s = _warm_here(warm)
        if n > 1:
            pool = _start_pool(n - 1, warm)
    bar = _Bar(total=len(tasks), desc=description, disable=not progress, leave=False,
               unit="task", dynamic_ncols=True)
    plan = _Plan(function, tasks, cost, bar)
    sweep.results = plan.results
    try:
        if client is not None:
            _run_dask(plan, client, warm, sweep)
        elif pool is None:
            _run_here(plan)
        else:
            with pool:
                _run_processes(plan, pool, n - 1)
    finally:
        bar.close()
    sweep.end_s = perf_counter()
    sweep.units = plan.units
    return sweep


class _Bar(tqdm):
    """The progress bar, without tqdm's monitor thread (this process stays single-threaded
    between sweeps, so that the next one may fork its workers)."""

    monitor_interval = 0


class _Node:
    """A task or a part of one whose result is pending: where the result goes."""

    __slots__ = ("join", "parent", "parts", "slot")

    def __init__(self, parent: _Node | None, slot: int) -> None:
        self.parent, self.slot = parent, slot
        self.join: Callable[[list[Any]], Any] | None = None
        self.parts: list[Any] = []


class _Plan:
    """The sweep's bookkeeping: the ready calls (longest first), the results in task
    order, the units that ran. Only the sweep's own thread touches it."""

    def __init__(self, function: Callable[[Any], Any], tasks: Sequence[Any],
                 cost: Callable[[Any], float] | None, bar: tqdm) -> None:
        self.results: list[Any] = [None] * len(tasks)
        self.units: list[Unit] = []
        self.bar = bar
        self._ready: list[tuple[float, int, int, _Node, Callable[[Any], Any], Any]] = []
        self._order = itertools.count()
        self._waiting: dict[int, int] = {}  # id of a Split node -> parts still to come
        for index, task in enumerate(tasks):
            self._push(index, _Node(None, index), function, task,
                       0.0 if cost is None else float(cost(task)))

    def _push(self, index: int, node: _Node, function: Callable[[Any], Any], argument: Any,
              estimate: float) -> None:
        # heapq pops the smallest: the largest cost first, then submission order.
        heapq.heappush(self._ready, (-estimate, next(self._order), index, node, function,
                                     argument))

    def __bool__(self) -> bool:
        return bool(self._ready)

    def pop(self) -> tuple[int, _Node, Callable[[Any], Any], Any, float]:
        """The next call: task index, node, function, argument and cost estimate."""
        negative, _, index, node, function, argument = heapq.heappop(self._ready)
        return index, node, function, argument, -negative

    def done(self, index: int, node: _Node, outcome: tuple[Any, Unit]) -> None:
        """Record a call's outcome: queue a Split's parts, or deliver the result."""
        value, unit = outcome
        self.units.append(unit)
        self._resolve(index, node, value)

    def _resolve(self, index: int, node: _Node, value: Any) -> None:
        if isinstance(value, Split):
            node.join, node.parts = value.join, [None] * len(value.parts)
            if not value.parts:
                self._deliver(node, value.join([]))
                return
            self._waiting[id(node)] = len(value.parts)
            costs = value.costs or (0.0,) * len(value.parts)
            for slot, ((function, argument), estimate) in enumerate(
                    zip(value.parts, costs, strict=True)):
                self._push(index, _Node(node, slot), function, argument, float(estimate))
            return
        self._deliver(node, value)

    def _deliver(self, node: _Node, value: Any) -> None:
        parent = node.parent
        if parent is None:
            self.results[node.slot] = value
            self.bar.update()
            return
        parent.parts[node.slot] = value
        self._waiting[id(parent)] -= 1
        if self._waiting[id(parent)] == 0:
            del self._waiting[id(parent)]
            self._deliver(parent, parent.join(parent.parts))


def _timed_call(function: Callable[[Any], Any], argument: Any, index: int,
                where: str | None = None) -> tuple[Any, Unit]:
    """``function(argument)`` and its :class:`Unit` (run by the worker). ``where``
    None: a worker process (its CPU time); else this process's thread of that name (the
    thread's CPU time: the process's also counts the sweep's own bookkeeping)."""
    clock = process_time if where is None else thread_time
    worker = (f"pid {os.getpid()}" if where is None else
              f"pid {os.getpid()} {threading.current_thread().name}" if where == "dask"
              else where)
    start, cpu = perf_counter(), clock()
    value = function(argument)
    return value, Unit(index, worker, start, perf_counter(), clock() - cpu)


def _warm_safely(warm: tuple[Callable[[Any], Any], Any] | None) -> None:
    if warm is None:
        return
    function, argument = warm
    with contextlib.suppress(Exception):
        function(argument)


def _warm_here(warm: tuple[Callable[[Any], Any], Any] | None) -> float | None:
    if warm is None:
        return None
    start = perf_counter()
    _warm_safely(warm)
    return perf_counter() - start


def _run_here(plan: _Plan) -> None:
    while plan:
        index, node, function, argument, _ = plan.pop()
        plan.done(index, node, _timed_call(function, argument, index, "this process"))


def _start_pool(workers: int, warm: tuple[Callable[[Any], Any], Any] | None
                ) -> ProcessPoolExecutor:
    """``workers`` worker processes, started now.

    Forked from this process (already warm: nothing to import or load) when it runs no
    other thread, so that no lock another thread holds is copied, on Linux (macOS's
    system libraries are not safe to fork); else from the
    forkserver, whose parent imported :data:`_PRELOAD` once, each worker then running
    ``warm``. Not a plain fork with threads: the parent may hold threads (tqdm's monitor,
    a Dask client) that a fork would copy in an undefined state.
    """
    if threading.active_count() == 1 and sys.platform.startswith("linux"):
        context = multiprocessing.get_context("fork")
        initializer = None
    else:
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(_PRELOAD)
        initializer = _warm_safely
    for stream in (sys.stdout, sys.stderr):  # no buffered output copied into the workers
        with contextlib.suppress(Exception):
            stream.flush()
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context,
                               initializer=initializer, initargs=(warm,))
    # Start the processes now (a fork context starts them all at the first submit), before
    # this process starts a thread.
    pool.submit(os.getpid).result()
    return pool


def _run_processes(plan: _Plan, pool: ProcessPoolExecutor, processes: int) -> None:
    """The pool's worker processes and one thread of this process, each given a new call
    as soon as it is free (so that the longest ready call always starts next)."""
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="sweep") as here:
        free = {pool: processes, here: 1}
        running: dict[Future, tuple[Any, int, _Node]] = {}

        def feed() -> None:
            for executor in (pool, here):
                while free[executor] and plan:
                    index, node, function, argument, _ = plan.pop()
                    where = "this process" if executor is here else None
                    future = executor.submit(_timed_call, function, argument, index, where)
                    running[future] = (executor, index, node)
                    free[executor] -= 1

        feed()
        while running:
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                executor, index, node = running.pop(future)
                free[executor] += 1
                plan.done(index, node, future.result())
            feed()


def _connect(scheduler: str, timeout: float):
    if not (isinstance(timeout, int | float) and math.isfinite(timeout) and timeout > 0):
        raise ValueError(f"--connect-timeout must be a number of seconds > 0, got {timeout!r}")
    try:
        from dask.distributed import Client
        from distributed.comm import resolve_address
    except ImportError:
        raise ValueError("--scheduler needs dask.distributed: "
                         "pip install 'uvms-allocation[dask]'") from None
    # Parse and resolve the address before making a Client (an unknown scheme or host
    # fails here at once); dask warns before it raises on a removed scheme (ucx).
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            resolve_address(scheduler)
    except Exception as exc:
        raise ValueError(f"--scheduler: bad address {scheduler!r}: {_first_line(exc)}") from None
    client = Client.__new__(Client)
    try:
        client.__init__(scheduler, timeout=f"{timeout}s", set_as_default=False)
    except Exception as exc:
        _abandon(client)
        if isinstance(exc, OSError | TimeoutError):
            raise ValueError(f"--scheduler: cannot reach the Dask scheduler at {scheduler} "
                             f"within {timeout:g} s (--connect-timeout): {exc}") from None
        raise ValueError(f"--scheduler: cannot connect to {scheduler}: "
                         f"{_first_line(exc)}") from None
    return client


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__


def _abandon(client) -> None:
    """Stop a Client whose start failed, without its ``close``: that waits twice the
    connect timeout for a scheduler that never answered and, run by ``__del__``, prints
    a traceback at exit (distributed 2026.11)."""
    with contextlib.suppress(Exception):
        client.status = "closed"
        client._loop_runner.stop()


def _run_dask(plan: _Plan, client, warm: tuple[Callable[[Any], Any], Any] | None,
              sweep: Sweep) -> None:
    """Every ready call submitted at once, with its cost as its priority (Dask runs
    higher priorities first); a Split's parts as soon as their task is done."""
    from dask.distributed import as_completed as dask_completed

    try:
        sweep.workers = sum(client.nthreads().values()) or None
        if warm is not None:
            start = perf_counter()
            client.run(_warm_safely, warm)
            sweep.warm_s = perf_counter() - start
        pending: dict[str, tuple[int, _Node]] = {}
        order = itertools.count()
        # pure=False: equal tasks are still separate calls (no result sharing by key).
        completed = dask_completed([], with_results=True, loop=client.loop)

        def feed() -> None:
            while plan:
                index, node, function, argument, estimate = plan.pop()
                future = client.submit(_timed_call, function, argument, index, "dask",
                                       pure=False, priority=_priority(estimate, next(order)))
                pending[future.key] = (index, node)
                completed.add(future)

        feed()
        for future, outcome in completed:
            index, node = pending.pop(future.key)
            plan.done(index, node, outcome)
            feed()
    finally:
        client.close()


def _priority(estimate: float, order: int) -> float:
    """A Dask priority: the larger the cost, the higher; ties in submission order."""
    return estimate - 1e-9 * order


def call(pair: tuple[Callable[[Any], Any], Any]) -> Any:
    """``function(task)`` of a ``(function, task)`` pair: runs tasks of several kinds in
    one sweep (one pool keeps both cores busy to the end)."""
    function, task = pair
    return function(task)
