"""``uvms-bench``: the benchmark command line.

Without a subcommand it runs the paper's scenario end to end (``uvms-bench paper``):
the 60 s valve turn with fixed, taguchi, qp and nlp:ipopt (tables like the paper's Tables 7-11,
figures like its Figs. 11-15 in out/) and a short snapshots table of every allocator's
gap to the optimum and time per call; about 10 s on two cores.

Subcommands are modules with ``add_arguments(parser)`` and ``run(args) -> dict``; this
module adds ``--json`` and ``--csv`` to every one and writes the returned dict with the
configuration (every option, seeds included) and the package versions. Bad options,
names or output paths print one line naming the option and exit with code 2; only the
named subcommand's module is imported before its options are checked, so that bad input
is reported within the time of that import.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Iterable, Sequence
from importlib import metadata
from typing import NoReturn

DEFAULT_COMMAND = "paper"
SUBCOMMANDS = {
    "paper": ("benchmarks.paper_bench",
              "the paper's scenario end to end (the default without a subcommand)"),
    "snapshots": ("benchmarks.snapshots_bench",
                  "every allocator on problems recorded along the valve turn: gap, runtime"),
    "valve": ("benchmarks.valve_bench",
              "the closed-loop valve turn per allocator: the paper's Tables 7-11, Figs. 11-15"),
    "solvers": ("benchmarks.solvers_bench",
                "every allocator's runtime, statuses and gap on a seeded problem set "
                "(--problems: uvms, bluerov2_heavy, hexarotor, families)"),
    "taguchi": ("benchmarks.taguchi_bench", "the paper's Taguchi search against the optimum"),
    "coldstart": ("benchmarks.coldstart_bench",
                  "what the first allocate costs in a fresh process, per allocator"),
    "study": ("benchmarks.study_bench",
              "how robust the paper's claims are: a seeded Monte Carlo study over plausible "
              "robots, plant errors and scenarios"),
}
_NOT_CONFIG = ("run", "json_path", "csv_path")
# Output options checked before the run, and the option each error names.
_OUTPUTS = (("json_path", "--json"), ("csv_path", "--csv"), ("plots", "--plots"))


def version() -> str:
    """The installed package's version (``uvms-bench --version``)."""
    try:
        return metadata.version("uvms-allocation")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (no usage block), exit code 2."""

    def error(self, message: str) -> NoReturn:
        if message.startswith("unrecognized arguments"):
            commands = [word for word in message.split(":", 1)[1].split() if word in SUBCOMMANDS]
            if commands:
                message += (f" (the command goes first: uvms-bench {commands[0]} [options])")
        self.exit(2, f"{self.prog}: error: {message}\n")


def _unknown_command(name: str) -> str:
    return (f"uvms-bench: error: unknown command {name!r}; commands: "
            f"{', '.join(SUBCOMMANDS)} (none: {DEFAULT_COMMAND}); see uvms-bench --help")


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser; ``commands``: the subcommands whose options it knows (their
    modules imported), default every one. The others are listed, without options."""
    wanted = set(SUBCOMMANDS if commands is None else commands)
    parser = _Parser(prog="uvms-bench", description=__doc__.split("\n\n")[1],
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"uvms-bench {version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        if name not in wanted:
            subparsers.add_parser(name, help=help_text)
            continue
        module = importlib.import_module(module_name)
        sub = subparsers.add_parser(name, help=help_text, description=module.__doc__,
                                    formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(sub)
        sub.add_argument("--json", dest="json_path", default=None, metavar="PATH",
                         help="write the results, configuration and versions as JSON")
        sub.add_argument("--csv", dest="csv_path", default=None, metavar="PATH",
                         help="write the result table as CSV ('#' lines: configuration "
                              "and versions)")
        sub.set_defaults(run=module.run)
    return parser


_TOP_LEVEL = ("-h", "--help", "--version")


def _with_default_command(argv: list[str]) -> list[str]:
    """``argv`` with :data:`DEFAULT_COMMAND` in front when it names no subcommand (it
    starts with an option other than ``--help`` and ``--version``, or is empty)."""
    if argv and (argv[0] in SUBCOMMANDS or argv[0] in _TOP_LEVEL):
        return argv
    return [DEFAULT_COMMAND, *argv]


def _check_outputs(args: argparse.Namespace) -> None:
    """The output options, checked before any work; errors name the option."""
    from .report import check_directory, check_writable

    for attribute, option in _OUTPUTS:
        path = getattr(args, attribute, None)
        try:
            (check_directory if attribute == "plots" else check_writable)(path)
        except ValueError as exc:
            raise ValueError(f"{option}: {exc}") from None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and not argv[0].startswith("-") and argv[0] not in SUBCOMMANDS:
        print(_unknown_command(argv[0]), file=sys.stderr)
        return 2
    argv = _with_default_command(argv)
    parser = build_parser([argv[0]] if argv[0] in SUBCOMMANDS else ())
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a bad option (already reported in one line)
        return exc.code if isinstance(exc.code, int) else 2
    from .report import write_csv, write_json
    from .sweep import connect_timeout

    prefix = f"uvms-bench {args.command}: error:"
    try:
        _check_outputs(args)
        with connect_timeout(getattr(args, "connect_timeout", None)):
            report = args.run(args)
        config = {key: value for key, value in vars(args).items() if key not in _NOT_CONFIG}
        if args.json_path:
            write_json(args.json_path, report, config)
        if args.csv_path:
            write_csv(args.csv_path, report, config)
    except ValueError as exc:
        print(f"{prefix} {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}",
              file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{prefix} {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"uvms-bench {args.command}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
