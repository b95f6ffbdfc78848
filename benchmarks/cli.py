"""``uvms-bench``: the benchmark command line.

Subcommands are modules with ``add_arguments(parser)`` and ``run(args) -> dict``.
Bad options or names print one line and exit with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

SUBCOMMANDS = {
    "solvers": ("benchmarks.solvers_bench", "every allocator's runtime and gap to the optimum"),
    "taguchi": ("benchmarks.taguchi_bench", "the paper's Taguchi search against the optimum"),
    "valve": ("benchmarks.valve_bench", "the closed-loop valve turn per allocator"),
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every installed subcommand."""
    parser = argparse.ArgumentParser(prog="uvms-bench", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue
        sub = commands.add_parser(name, help=help_text, description=module.__doc__)
        module.add_arguments(sub)
        sub.set_defaults(run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        args.run(args)
    except ValueError as exc:
        print(f"uvms-bench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
