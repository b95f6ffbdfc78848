"""Run a sweep's independent tasks in parallel: worker processes, or a Dask cluster.

A task is a picklable argument of a module-level function; every task carries its own
seed, so a task's result depends only on the task, never on which worker ran it or
when. Results come back in task order, hence identical whichever way they ran (wall
clock timings aside).
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import multiprocessing
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")

# Modules a forkserver worker imports once, before forking each worker, so that workers
# start warm instead of importing numpy, scipy and CasADi each.
_PRELOAD = ["numpy", "scipy.optimize", "allocation", "models.simulation", "taguchi"]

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


def run_tasks(function: Callable[[T], R], tasks: Sequence[T], *, workers: int | None = None,
              scheduler: str | None = None, connect_timeout: float | None = None,
              description: str = "tasks", progress: bool = True) -> list[R]:
    """``[function(task) for task in tasks]``, in parallel, in task order.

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

    Raises
    ------
    ValueError
        ``workers < 1``, dask not installed, a malformed scheduler address (at once), or
        a scheduler that does not answer within ``connect_timeout``.
    """
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    # Connect first, so that an unreachable scheduler fails before any progress bar.
    if connect_timeout is None:
        connect_timeout = _connect_timeout.get()
    if connect_timeout is None:
        connect_timeout = DEFAULT_CONNECT_TIMEOUT_S
    client = _connect(scheduler, connect_timeout) if scheduler is not None else None
    bar = tqdm(total=len(tasks), desc=description, disable=not progress, leave=False,
               unit="task", dynamic_ncols=True)
    try:
        if client is not None:
            return _run_dask(function, tasks, client, bar)
        if workers == 1 or len(tasks) <= 1:
            results = []
            for task in tasks:
                results.append(function(task))
                bar.update()
            return results
        return _run_processes(function, tasks, min(workers, len(tasks)), bar)
    finally:
        bar.close()


def _run_processes(function: Callable[[Any], Any], tasks: Sequence[Any], workers: int,
                   bar: tqdm) -> list[Any]:
    # forkserver, not fork: the parent may hold threads (tqdm's monitor, a Dask client)
    # that a plain fork would copy in an undefined state.
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(_PRELOAD)
    results: list[Any] = [None] * len(tasks)
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(function, task): index for index, task in enumerate(tasks)}
        for future in as_completed(futures):
            results[futures[future]] = future.result()
            bar.update()
    return results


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


def _run_dask(function: Callable[[Any], Any], tasks: Sequence[Any], client,
              bar: tqdm) -> list[Any]:
    from dask.distributed import as_completed as dask_completed

    try:
        # pure=False: equal tasks are still separate calls (no result sharing by key).
        futures = client.map(function, list(tasks), pure=False)
        index = {future.key: position for position, future in enumerate(futures)}
        results: list[Any] = [None] * len(tasks)
        for future, result in dask_completed(futures, with_results=True, loop=client.loop):
            results[index[future.key]] = result
            bar.update()
        return results
    finally:
        client.close()


def call(pair: tuple[Callable[[Any], Any], Any]) -> Any:
    """``function(task)`` of a ``(function, task)`` pair: runs tasks of several kinds in
    one sweep (one pool keeps both cores busy to the end)."""
    function, task = pair
    return function(task)
