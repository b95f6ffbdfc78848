"""``uvms-bench``: the benchmark command line.

Without a subcommand it runs the paper's scenario end to end (``uvms-bench paper``):
the 60 s valve turn with fixed, taguchi and qp (tables like the paper's Tables 7-11,
figures like its Figs. 11-15 in out/) and a short snapshots table of every allocator's
gap to the optimum and time per call; about 30 s on two cores.

Subcommands are modules with ``add_arguments(parser)`` and ``run(args) -> dict``; this
module adds ``--json`` and ``--csv`` to every one and writes the returned dict with the
configuration (every option, seeds included) and the package versions. Bad options,
names or output paths print one line and exit with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

from .report import check_directory, check_writable, write_csv, write_json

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
}
_NOT_CONFIG = ("run", "json_path", "csv_path")


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (no usage block), exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = _Parser(prog="uvms-bench", description=__doc__.split("\n\n")[1],
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        sub = commands.add_parser(name, help=help_text, description=module.__doc__,
                                  formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(sub)
        sub.add_argument("--json", dest="json_path", default=None, metavar="PATH",
                         help="write the results, configuration and versions as JSON")
        sub.add_argument("--csv", dest="csv_path", default=None, metavar="PATH",
                         help="write the result table as CSV ('#' lines: configuration "
                              "and versions)")
        sub.set_defaults(run=module.run)
    return parser


def _with_default_command(argv: list[str]) -> list[str]:
    """``argv`` with :data:`DEFAULT_COMMAND` in front when it names no subcommand."""
    if argv and (argv[0] in SUBCOMMANDS or argv[0] in ("-h", "--help")):
        return argv
    return [DEFAULT_COMMAND, *argv]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    argv = _with_default_command(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a bad option (already reported in one line)
        return exc.code if isinstance(exc.code, int) else 2
    prefix = f"uvms-bench {args.command}: error:"
    try:
        check_writable(args.json_path)
        check_writable(args.csv_path)
        check_directory(getattr(args, "plots", None))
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
