"""Options shared by the subcommands: validated types, allocator and scenario lists,
sweep options, and the parameter set of a scenario.

The defaults come from ``data/bench.toml`` (:func:`settings`). Every check raises
``ValueError`` (or ``argparse.ArgumentTypeError`` inside argparse) with one line that
names the option, so that the command line can print it and exit with code 2.
"""

from __future__ import annotations

import argparse
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from functools import cache
from importlib import resources
from typing import TYPE_CHECKING, Any

from .sweep import DEFAULT_CONNECT_TIMEOUT_S, default_workers

if TYPE_CHECKING:
    from allocation import Allocator

FIXED = "fixed"
"""The paper's baseline allocator: ``wpi`` with ``W_fixed`` (:mod:`models.paper`)."""
ALL = "all"
"""In an allocator list: every available (registered) allocator."""

# Dask's address schemes (distributed.comm); an address without one is tcp.
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")
_HOST_PORT = re.compile(r"^(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>\d+)$")


@cache
def settings() -> dict[str, Any]:
    """The parsed ``benchmarks/data/bench.toml``."""
    return tomllib.loads(resources.files("benchmarks").joinpath("data/bench.toml").read_text())


def make_named_allocator(name: str, **options: Any) -> Allocator:
    """The allocator called ``name`` on the UVMS: ``fixed`` and ``taguchi`` are the
    paper's set-up (:func:`models.paper.make_paper_allocator`: ``wpi`` with ``W_fixed``;
    the search from ``W_fixed`` on the joint torques with ``L27``), every other name
    :func:`allocation.make_allocator`'s, with ``options``."""
    from models.paper import make_paper_allocator

    return make_paper_allocator(name, **options)


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def seed_list(text: str) -> list[int]:
    """argparse type: comma-separated non-negative integer seeds, e.g. ``0,1,2``."""
    try:
        seeds = [int(item) for item in text.split(",") if item.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") \
            from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"expected seeds >= 0, got {text!r}")
    return seeds


def override(text: str) -> tuple[str, Any]:
    """argparse type: ``KEY=VALUE`` with a dotted parameter key and a TOML value."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        parsed = tomllib.loads(f"value = {value.strip()}")["value"]
    except tomllib.TOMLDecodeError:
        raise argparse.ArgumentTypeError(f"{key}: {value!r} is not a TOML value "
                                         "(a number, true/false or [a, b])") from None
    return key.strip(), parsed


def scheduler_address(text: str) -> str:
    """argparse type: a Dask scheduler address, ``[SCHEME://]HOST:PORT`` (``tcp://10.0.0.5:8786``,
    ``[::1]:8786``), checked here, before dask is imported or anything runs."""
    address = text.strip()
    scheme, sep, rest = address.rpartition("://")
    if sep and scheme not in SCHEDULER_SCHEMES:
        raise argparse.ArgumentTypeError(f"unknown scheme {scheme!r} in {text!r} (known: "
                                         f"{', '.join(SCHEDULER_SCHEMES)})")
    if scheme == "inproc" and rest:
        return address
    match = _HOST_PORT.match(rest if sep else address)
    if match is None or not 0 < int(match["port"]) < 65536:
        raise argparse.ArgumentTypeError(f"expected [tcp://]HOST:PORT with a port in 1..65535 "
                                         f"(e.g. tcp://127.0.0.1:8786), got {text!r}")
    return address


def split_names(text: str | Sequence[str] | None) -> list[str]:
    """Names from a comma-separated option (or a list), stripped, empty ones dropped."""
    if text is None:
        return []
    items = text.split(",") if isinstance(text, str) else list(text)
    return [item.strip() for item in items if item.strip()]


def every_allocator() -> list[str]:
    """``fixed`` (the paper's baseline on the UVMS) and every available allocator."""
    from allocation import available_allocators

    return [FIXED, *available_allocators()]


def allocator_names(text: str | Sequence[str] | None, *, default: Sequence[str] | None = None,
                    skip: str | Sequence[str] | None = None,
                    option: str = "--allocators", skip_option: str = "--skip") -> list[str]:
    """Validated allocator names: registry names plus ``fixed``; ``all`` stands for every
    available (registered) allocator (``all,fixed`` adds the paper's baseline).

    ``default`` (None: every available allocator) when ``text`` is None; names in
    ``skip`` are removed afterwards.

    Raises
    ------
    ValueError
        Unknown names, named by their option (``option`` or ``skip_option``; the message
        lists the available ones), or nothing left.
    """
    from allocation import available_allocators

    registered = available_allocators()
    known = [FIXED, *registered]
    names = split_names(text) if text is not None else list(default or registered)
    names = [name for item in names for name in (registered if item == ALL else [item])]
    skipped = split_names(skip)
    for given, flag in ((names, option), (skipped, skip_option)):
        unknown = [name for name in given if name not in known]
        if unknown:
            raise ValueError(f"{flag}: unknown allocator(s) {', '.join(unknown)}; "
                             f"available: {ALL}, {', '.join(known)}")
    names = [name for name in dict.fromkeys(names) if name not in skipped]
    if not names:
        raise ValueError(f"{option}: no allocator left to run")
    return names


def scenario_names(text: str | None, default: Sequence[str]) -> list[str]:
    """Validated scenario names of ``data/bench.toml``'s ``[scenarios]``."""
    known = settings()["scenarios"]
    names = split_names(text) if text is not None else list(default)
    unknown = [name for name in names if name not in known]
    if unknown:
        raise ValueError(f"--scenarios: unknown scenario(s) {', '.join(unknown)}; "
                         f"available: {', '.join(known)}")
    if not names:
        raise ValueError("--scenarios: no scenario given")
    return list(dict.fromkeys(names))


def scenario_overrides(name: str, extra: Sequence[tuple[str, Any]] = ()) -> dict[str, Any]:
    """The dotted parameter overrides of scenario ``name``, then ``extra`` (``--set``)."""
    return {**settings()["scenarios"][name], **dict(extra)}


def add_problem_set_arguments(parser: argparse.ArgumentParser, repeat: int, what: str) -> None:
    """``--count``, ``--seed`` and ``--repeat`` of the benchmarks on seeded problem sets
    (``uvms-bench solvers``, whose ``--problems`` picks the set, and ``taguchi``, on the
    UVMS-shaped one)."""
    parser.add_argument("--count", type=positive_int, default=200,
                        help="problems (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="problem seed (default 0)")
    parser.add_argument("--repeat", type=positive_int, default=repeat,
                        help=f"timed {what} per problem (default {repeat})")


def add_scenario_arguments(parser: argparse.ArgumentParser, defaults: Mapping[str, Any],
                           seeds_are: str) -> None:
    """``--scenarios`` and ``--seeds`` of a sweep, with the defaults of its ``bench.toml``
    section (``scenarios``, ``seeds``)."""
    parser.add_argument("--scenarios", default=None,
                        help=f"comma-separated plant scenarios (default "
                             f"{','.join(defaults['scenarios'])}; see benchmarks/data/bench.toml)")
    parser.add_argument("--seeds", type=seed_list, default=defaults["seeds"],
                        help=f"comma-separated {seeds_are} (default "
                             f"{','.join(map(str, defaults['seeds']))})")


def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    """``--workers``, ``--scheduler``, ``--connect-timeout``, ``--no-progress``,
    ``--params`` and ``--set``."""
    parser.add_argument("--workers", type=positive_int, default=default_workers(),
                        help="workers of the sweep: this process and N-1 worker processes "
                             f"(default: the CPU count, {default_workers()} here; 1 runs "
                             "in this process alone)")
    parser.add_argument("--scheduler", type=scheduler_address, default=None, metavar="ADDRESS",
                        help="run the sweep on this Dask distributed scheduler instead "
                             "(tcp://host:8786; needs the 'dask' extra)")
    parser.add_argument("--connect-timeout", type=positive_float,
                        default=DEFAULT_CONNECT_TIMEOUT_S, metavar="SECONDS",
                        help="how long to wait for the --scheduler to answer (default "
                             f"{DEFAULT_CONNECT_TIMEOUT_S:g} s)")
    parser.add_argument("--no-progress", dest="progress", action="store_false",
                        help="no progress bar on stderr")
    parser.add_argument("--params", default=None, metavar="TOML",
                        help="UVMS parameter file (default: the shipped models/data/uvms.toml)")
    parser.add_argument("--set", dest="overrides", type=override, action="append", default=[],
                        metavar="KEY=VALUE",
                        help="override a parameter of every scenario, e.g. "
                             "--set plant.current.enabled=false (repeatable)")


def check_params(params: str | None, overrides: Mapping[str, Any],
                 duration: float | None = None) -> float:
    """Load the parameter set and check the run length once, up front, so that a bad
    file, key or ``--duration`` fails before any work rather than inside a worker.

    Returns
    -------
    float
        The valve turn's length with these parameters (s), ramps included.
    """
    from models import ParameterError, load_params

    try:
        p = load_params(params)
    except ParameterError as exc:
        raise ValueError(f"--params: {exc}") from None
    try:
        p = p.with_overrides(overrides)
    except ParameterError as exc:
        raise ValueError(f"--set: {exc}") from None
    motion = p["trajectory.turn_deg"] / p["trajectory.speed_deg_per_s"] + p["trajectory.ramp_time"]
    if duration is not None and duration < motion:
        raise ValueError(f"--duration {duration:g} s is shorter than the valve turn "
                         f"({motion:g} s with these parameters)")
    return float(motion)
