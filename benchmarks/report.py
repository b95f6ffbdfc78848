"""Shared pieces of the benchmark reports: statistics, aligned tables, JSON output."""

from __future__ import annotations

import json
import platform
import sys
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path

import numpy as np

PACKAGES = ("uvms-allocation", "numpy", "scipy", "qpsolvers", "daqp", "osqp", "clarabel",
            "casadi", "proxsuite", "quadprog", "piqp", "highspy")


def package_versions() -> dict[str, str]:
    """Installed versions of the packages the figures depend on, plus Python's."""
    versions = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return versions


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile of ``values``, NaN when empty."""
    return float(np.percentile(values, q)) if len(values) else float("nan")


def format_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """An aligned text table: first column left-aligned, the others right-aligned."""
    cells = [[str(item) for item in headers]] + [[_cell(item) for item in row] for row in rows]
    widths = [max(len(row[column]) for row in cells) for column in range(len(headers))]

    def line(row: list[str]) -> str:
        return "  ".join(item.ljust(widths[0]) if column == 0 else item.rjust(widths[column])
                         for column, item in enumerate(row))

    rule = "  ".join("-" * width for width in widths)
    return "\n".join([line(cells[0]), rule, *map(line, cells[1:])])


def _cell(item: object) -> str:
    if isinstance(item, float):
        if item != item:  # NaN
            return "-"
        if item == 0.0 or 1e-3 <= abs(item) < 1e5:
            return f"{item:.3g}" if abs(item) < 10 else f"{item:.1f}"
        return f"{item:.2e}"
    return str(item)


def check_writable(path: str | None) -> None:
    """Raise ValueError, before any work, if ``path`` cannot be written."""
    if path is None:
        return
    target = Path(path)
    if target.is_dir():
        raise ValueError(f"output path {path} is a directory")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"output directory {parent} does not exist")
    try:
        with open(target, "a"):
            pass
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror}") from None


def write_json(path: str, payload: dict) -> None:
    """Write ``payload`` with the package versions and the command line to ``path``."""
    document = {"command": sys.argv, "versions": package_versions(), **payload}
    Path(path).write_text(json.dumps(document, indent=2, default=_jsonable) + "\n")


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
