"""Bad input to ``uvms-bench``, as a user meets it: the console script in a subprocess.

Every case must print one line on stderr that names the option (or lists the
commands), nothing on stdout, no traceback, exit with code 2, and do so within a
second, or on a machine whose third-party imports alone take longer within 0.5 s of
them (timed in the same run): the wall time, or when the machine is busy with other work the child's
own CPU time (user + sys, which the load does not inflate; either passes), best of up
to three runs. The children run with one BLAS thread: OpenBLAS's idle pool spins
and adds up to 0.4 s of CPU time, not of wall time. Every run must end within a few
seconds (no hang: a bad ``--scheduler`` used to hang 20 s in ``Client.__del__``). The
figures are printed (``pytest -s``).
"""

from __future__ import annotations

import math
import os
import resource
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmarks.cli import SUBCOMMANDS

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = shutil.which("uvms-bench", path=str(Path(sys.executable).parent))
COMMAND = [SCRIPT] if SCRIPT else [sys.executable, "-m", "benchmarks"]
LIMIT_S = 1.0       # "within a second"
WALL_LIMIT_S = 4.0  # no hang, with slack for a loaded 2-core machine
ATTEMPTS = 3
COMMANDS = ", ".join(SUBCOMMANDS)  # importing the CLI module imports no subcommand
FAST = ["--duration", "2", "--set", "trajectory.speed_deg_per_s=90", "--no-progress"]


def run_cli(*argv: str, timeout: float = 60.0) -> tuple[subprocess.CompletedProcess, float,
                                                        float]:
    """The console script on ``argv``: the result, its wall time and its CPU time (s)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run([*COMMAND, *argv], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, env={**os.environ, "PYTHONWARNINGS": "default",
                                         "OPENBLAS_NUM_THREADS": "1"})
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return done, wall, cpu


def assert_one_line_error(done: subprocess.CompletedProcess, message: str) -> None:
    assert done.returncode == 2, (done.returncode, done.stderr)
    assert done.stdout == "", done.stdout
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert message in lines[0], lines[0]


#: The third-party libraries an error path may need before it can decide (numba,
#: scipy.linalg, CasADi, qpsolvers: 0.6-1.0 s of CPU on the shared 2-core machines),
#: timed in the same run as the errors: the floor the machine sets. An error may cost it
#: plus ERROR_WORK_S, the project's own imports (about 0.3 s) and the check itself; what
#: the project must not import at all is tested apart (scipy.optimize, below).
FLOOR_PROGRAM = "import numpy, numba, scipy.linalg, scipy.sparse, casadi, qpsolvers"
ERROR_WORK_S = 0.5


@pytest.fixture(scope="session")
def import_floor() -> float:
    """Best of three: the floor's CPU time (s) in a child like the CLI's."""
    best = math.inf
    for _ in range(ATTEMPTS):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run([sys.executable, "-c", FLOOR_PROGRAM], check=True, cwd=ROOT,
                       env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}, timeout=60)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        best = min(best, (after.ru_utime - before.ru_utime)
                   + (after.ru_stime - before.ru_stime))
    print(f"import floor: {best:.2f} s CPU")
    return best


def assert_at_once(argv: list[str], message: str, floor: float, extra: float = 0.0) -> None:
    """The one-line error of :func:`assert_one_line_error`, within ``LIMIT_S`` seconds or,
    on a machine whose third-party imports alone take longer, within ``floor`` (the
    :func:`import_floor`) plus ``ERROR_WORK_S`` (plus ``extra`` for an import of its
    own): the error comes before any work."""
    limit = max(LIMIT_S, floor + ERROR_WORK_S) + extra
    figures = []
    for _ in range(ATTEMPTS):
        done, wall, cpu = run_cli(*argv)
        figures.append(f"{wall:.2f} s wall / {cpu:.2f} s CPU")
        assert_one_line_error(done, message)
        assert wall < WALL_LIMIT_S, figures
        if min(wall, cpu) < limit:
            break
    print(f"{' '.join(argv)}: {', '.join(figures)} (limit {limit:.2f} s)")
    assert min(wall, cpu) < limit, figures


# Timed in a subprocess: the cases and one case of every path an error takes
# (unknown command, argparse's own check, an option type, a check in run, the outputs).
@pytest.mark.parametrize(("argv", "message"), [
    (["bogus"], f"uvms-bench: error: unknown command 'bogus'; commands: {COMMANDS}"),
    (["--plots", "out", "valve"], "the command goes first: uvms-bench valve"),
    (["valve", "--no-such-option"], "unrecognized arguments: --no-such-option"),
    (["snapshots", "--skip", "nosuch"], "--skip: unknown allocator(s) nosuch; available: all"),
    (["snapshots", "--allocators", "qp,nope"], "--allocators: unknown allocator(s) nope"),
    (["--snapshot-allocators", "nope"], "--snapshot-allocators: unknown allocator(s) nope"),
    (["solvers", "--problems", "hexarotor", "--allocators", "fixed"],
     "--allocators: fixed (wpi with the UVMS's W_fixed) applies only to --problems uvms"),
    (["solvers", "--problems", "mars"], "--problems: unknown problem set 'mars'"),
    (["valve", "--scheduler", "nonsense"], "argument --scheduler: expected [tcp://]HOST:PORT"),
    (["paper", "--scheduler", "foo://x:1"], "argument --scheduler: unknown scheme 'foo'"),
    (["snapshots", "--scheduler", "tcp://127.0.0.1:99999"], "argument --scheduler: expected"),
    (["valve", "--connect-timeout", "0"], "argument --connect-timeout: must be a finite number"),
    (["valve", "--set", "plant.curent.enabled=false"],
     "--set: unknown key 'plant.curent.enabled' in the overrides (did you mean "
     "'plant.current.enabled'?)"),
    (["valve", "--params", "/nonexistent/uvms.toml"], "--params: /nonexistent/uvms.toml"),
    (["valve", "--duration", "5"], "--duration 5 s is shorter than the valve turn"),
    (["valve", "--workers", "0"], "argument --workers"),
    (["snapshots", "--scenarios", "moon"], "--scenarios: unknown scenario(s) moon"),
    (["solvers", "--seed", "-1"], "--seed must be >= 0"),
    (["taguchi", "--count", "x"], "argument --count"),
    (["valve", "--json", "/nonexistent-dir/out.json"], "--json: output directory"),
    (["snapshots", "--csv", "/"], "--csv: output path / is a directory"),
    (["--plots", "/proc/no-such/figures"], "--plots: cannot write in directory"),
])
def test_bad_input_is_one_line_exit_2_at_once(argv, message, import_floor):
    assert_at_once(argv, message, import_floor)


# The same paths again, in this process (cheap): more options of each kind.
@pytest.mark.parametrize(("argv", "message"), [
    (["valve", "bogus"], "unrecognized arguments: bogus"),
    (["valve", "--allocators", ","], "--allocators: no allocator left to run"),
    (["valve", "--set", "plant.current.enabled=1"], "--set: "),
    (["valve", "--set", "novalue"], "argument --set: expected KEY=VALUE"),
    (["valve", "--set", "plant.current.enabled=yes"], "argument --set: plant.current.enabled"),
    (["valve", "--duration", "-1"], "argument --duration"),
    (["valve", "--search-period", "nan"], "argument --search-period"),
    (["valve", "--seeds", "0,x"], "argument --seeds"),
    (["snapshots", "--count", "-3"], "argument --count"),
    (["snapshots", "--budget-ms", "0"], "argument --budget-ms"),
    (["solvers", "--repeat", "0"], "argument --repeat"),
    (["paper", "--connect-timeout", "inf"], "argument --connect-timeout"),
    (["paper", "--seed", "-2"], "--seed must be >= 0"),
])
def test_more_bad_input_names_the_option(capsys, argv, message):
    from benchmarks.cli import main

    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1, err
    assert message in err and "Traceback" not in err, err


def test_the_error_paths_do_not_import_scipy_optimize():
    """``scipy.optimize`` (0.2-0.5 s with scipy 1.17: special, fft, spatial) is imported
    where an allocator uses it and by its warm-up, not by ``import allocation`` nor by
    the CLI before it has checked its arguments."""
    program = ("import sys; import allocation, models.simulation; "
               "from benchmarks.cli import build_parser; build_parser(); "
               "allocation.available_allocators(); "
               "print('scipy.optimize' in sys.modules, 'scipy.interpolate' in sys.modules); "
               "allocation.make_allocator('wpi'); print('scipy.optimize' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True,
                          cwd=ROOT, timeout=60, check=True)
    assert done.stdout.split() == ["False", "False", "True"], done.stdout


def test_version_and_help_are_immediate():
    from benchmarks.cli import version

    done, _, cpu = run_cli("--version")
    assert done.returncode == 0 and done.stdout == f"uvms-bench {version()}\n", done
    assert version().count(".") >= 2  # the installed package's, not "unknown"
    assert cpu < 0.5, f"{cpu:.2f} s CPU"  # no subcommand module imported
    done, _, cpu = run_cli("--help")
    assert done.returncode == 0 and all(name in done.stdout for name in COMMANDS.split(", "))
    assert cpu < 0.5, f"{cpu:.2f} s CPU"
    done, _, _ = run_cli("valve", "--help")
    assert done.returncode == 0 and "--connect-timeout SECONDS" in done.stdout


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.parametrize(("address", "message"), [
    ("tcp://no-such-host.invalid:8786", "--scheduler: bad address 'tcp://no-such-host.invalid:"),
    # A Client whose start fails used to print a Client.__del__ traceback after the line.
    ("tls://127.0.0.1:9", "--scheduler: cannot connect to tls://127.0.0.1:9: TypeError: TLS "),
    ("inproc://nowhere/1/1", "--scheduler: cannot connect to inproc://nowhere/1/1: ValueError"),
])
def test_unusable_scheduler_fails_at_once(address, message, import_floor):
    pytest.importorskip("dask.distributed")
    # Resolved before a Client is made; dask's own import (0.4 s) comes on top.
    assert_at_once(["valve", *FAST, "--allocators", "fixed", "--scheduler", address,
                    "--connect-timeout", "5"], message, import_floor, extra=0.5)


def test_silent_scheduler_waits_the_connect_timeout_only():
    pytest.importorskip("dask.distributed")
    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    done, wall, cpu = run_cli("valve", *FAST, "--allocators", "fixed", "--scheduler", address,
                              "--connect-timeout", "0.5")
    print(f"nothing listening, --connect-timeout 0.5: {wall:.2f} s wall, {cpu:.2f} s CPU")
    assert_one_line_error(done, f"--scheduler: cannot reach the Dask scheduler at {address} "
                                "within 0.5 s (--connect-timeout)")
    assert 0.5 <= wall < 0.5 + WALL_LIMIT_S, f"{wall:.2f} s wall"


def test_scheduler_address_parser():
    import argparse

    from benchmarks.options import scheduler_address

    for good in ("tcp://127.0.0.1:8786", "10.0.0.5:8786", "tls://head-node:8786",
                 "[::1]:8786", "tcp://[fe80::1]:1", "inproc://10.0.0.1/1234/1"):
        assert scheduler_address(good) == good
    for bad in ("nonsense", "tcp://h", "tcp://h:0", "h:65536", "udp://h:1", "tcp://:8786",
                "h:80x", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            scheduler_address(bad)


def test_connect_timeout_reaches_the_sweep(monkeypatch):
    from benchmarks import sweep

    seen = []
    monkeypatch.setattr(sweep, "_connect", lambda address, timeout: seen.append(timeout)
                        or (_ for _ in ()).throw(ValueError("stop")))
    with pytest.raises(ValueError, match="stop"):
        sweep.run_tasks(abs, [1], scheduler="tcp://h:1", progress=False)
    with sweep.connect_timeout(2.5), pytest.raises(ValueError, match="stop"):
        sweep.run_tasks(abs, [1], scheduler="tcp://h:1", progress=False)
    with sweep.connect_timeout(2.5), pytest.raises(ValueError, match="stop"):
        sweep.run_tasks(abs, [1], scheduler="tcp://h:1", connect_timeout=7.0, progress=False)
    assert seen == [sweep.DEFAULT_CONNECT_TIMEOUT_S, 2.5, 7.0]
