"""``uvms-bench coldstart``: what a controller's first control step costs, per allocator.

Every allocator runs in a fresh Python process (:data:`PROBE`), as a controller
starts: the import of ``allocation`` (s, before anything else is imported), the allocator
made (s: :func:`allocation.make_allocator`, which warms it up; ``fixed`` and
``taguchi`` are the paper's set-up), ``prepare_for`` the first problem (s: what a
controller calls before its loop, :meth:`allocation.Allocator.prepare_for`), then
``--count`` calls on the seeded UVMS-shaped problems of ``uvms-bench solvers``
(:func:`benchmarks.problems.uvms_like_problems`), each timed. The first call against the
median of the others is issue 10's target: at most 10x. A fresh install's first process
also compiles numba's kernels (its disk cache); run it twice to see the steady cold start.

``nlp:ipopt+thrusters`` is ``nlp:ipopt`` with the UVMS thruster model
(:class:`models.thrusters.ThrusterActuatorModel`, ``dt`` the control step) on
successive control steps of the nominal valve turn (:func:`models.operating_point`,
1 ms apart from 30 s): ``prepare_for`` builds the NLP and solves the first problem
with IPOPT, so that every timed call tracks that optimum (:mod:`allocation.nlp_newton`);
without it the first call would be that IPOPT solve.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from time import perf_counter

from .options import allocator_names, every_allocator, positive_int
from .report import format_table

NLP_WITH_THRUSTERS = "nlp:ipopt+thrusters"
TARGET = 10.0
_MARK = "coldstart-probe: "
#: The probe process's program: ``allocation``'s import timed before anything else.
PROBE = """import sys, time
start = time.perf_counter()
import allocation
imported = time.perf_counter() - start
from benchmarks.coldstart_bench import probe_main
sys.exit(probe_main(sys.argv[1:], imported))
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``uvms-bench coldstart``."""
    parser.add_argument("--allocators", default=None,
                        help="comma-separated names (default: fixed, every available one, "
                             f"and {NLP_WITH_THRUSTERS} when nlp:ipopt is available)")
    parser.add_argument("--count", type=positive_int, default=60,
                        help="calls per allocator, the first included (default 60)")
    parser.add_argument("--seed", type=int, default=0, help="problem seed (default 0)")
    parser.add_argument("--timeout", type=positive_int, default=300,
                        help="seconds a probe process may take (default 300)")


def _names(text: str | None) -> list[str]:
    if text is None:
        names = every_allocator()
        return [*names, NLP_WITH_THRUSTERS] if "nlp:ipopt" in names else names
    wanted = [name.strip() for name in text.split(",") if name.strip()]
    extra = [name for name in wanted if name == NLP_WITH_THRUSTERS]
    rest = [name for name in wanted if name != NLP_WITH_THRUSTERS]
    return [*(allocator_names(",".join(rest)) if rest else []), *extra]


def probe(name: str, count: int, seed: int, imported: float) -> dict:
    """In this (fresh) process, after ``allocation``'s import (``imported`` s): the
    construction and ``count`` timed calls."""
    start = perf_counter()
    if name == NLP_WITH_THRUSTERS:
        from models import load_params, operating_point
        from models.simulation import make_run_allocator

        params = load_params()
        allocator, _ = make_run_allocator("nlp:ipopt", params)
        made = perf_counter() - start
        step = float(params["simulation.plant_step"])
        problems = [operating_point(t=30.0 + k * step, params=params).problem
                    for k in range(count)]
    else:
        from .options import make_named_allocator
        from .problems import uvms_like_problems

        allocator = make_named_allocator(name)
        made = perf_counter() - start
        problems = uvms_like_problems(count, seed)
    start = perf_counter()
    allocator.prepare_for(problems[0])
    prepared = perf_counter() - start
    times, statuses, tau = [], {}, None
    for problem in problems:
        result = allocator.allocate(problem, tau if name == NLP_WITH_THRUSTERS else None)
        tau = result.tau
        times.append(result.solve_time)
        statuses[result.status.value] = statuses.get(result.status.value, 0) + 1
    return {"allocator": name, "import_s": imported, "make_s": made, "prepare_s": prepared,
            "times_s": times, "statuses": statuses}


def _run_probe(name: str, args: argparse.Namespace) -> dict:
    command = [sys.executable, "-c", PROBE, "--probe", name, "--count", str(args.count),
               "--seed", str(args.seed)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=args.timeout,
                              check=False)
    except subprocess.TimeoutExpired:
        return {"allocator": name, "error": f"no answer within {args.timeout} s"}
    lines = [line for line in done.stdout.splitlines() if line.startswith(_MARK)]
    if done.returncode != 0 or not lines:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return {"allocator": name, "error": f"exit {done.returncode}: {last}"}
    return json.loads(lines[-1][len(_MARK):])


def run(args: argparse.Namespace) -> dict:
    """Probe every allocator in its own process; print and return the table."""
    import numpy as np

    names = _names(args.allocators)
    if args.count < 2:
        raise ValueError("--count: at least 2 calls (the first, and one to compare)")
    rows, entries = [], []
    for name in names:
        entry = _run_probe(name, args)
        if "error" in entry:
            rows.append([name, "-", "-", "-", "-", "-", "-", entry["error"]])
            entries.append(entry)
            continue
        times = np.asarray(entry.pop("times_s"))
        first, median = float(times[0]), float(np.median(times[1:]))
        ratio = first / median if median > 0 else float("inf")
        entry.update(first_us=1e6 * first, median_us=1e6 * median, ratio=ratio,
                     target_met=bool(ratio <= TARGET))
        entries.append(entry)
        rows.append([name, entry["import_s"], entry["make_s"], entry["prepare_s"],
                     entry["first_us"],
                     entry["median_us"], ratio, "met" if ratio <= TARGET else "MISSED"])
    print(f"cold start: each allocator in a fresh process, {args.count} calls "
          f"(first against the median of the others; target <= {TARGET:g}x)")
    print(format_table(["allocator", "import s", "make s", "prepare s", "first us", "median us",
                        "first/median", f"<= {TARGET:g}x"], rows))
    return {"table": entries}


def probe_main(argv: list[str], imported: float) -> int:
    """The probe process (:data:`PROBE`): one line, :data:`_MARK` and the JSON."""
    parser = argparse.ArgumentParser(prog="coldstart probe")
    parser.add_argument("--probe", required=True)
    parser.add_argument("--count", type=int, required=True)
    parser.add_argument("--seed", type=int, required=True)
    args = parser.parse_args(argv)
    print(_MARK + json.dumps(probe(args.probe, args.count, args.seed, imported)), flush=True)
    return 0
