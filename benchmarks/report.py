"""Shared pieces of the benchmark reports: statistics, aligned tables, JSON and CSV output."""

from __future__ import annotations

import csv
import io
import json
import platform
import sys
from collections.abc import Iterable, Sequence
from importlib import metadata
from pathlib import Path

import numpy as np

from allocation import Status

PACKAGES = ("uvms-allocation", "numpy", "scipy", "qpsolvers", "daqp", "osqp", "clarabel",
            "casadi", "proxsuite", "quadprog", "piqp", "highspy", "matplotlib", "tqdm",
            "dask", "distributed")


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


STATUS_HEADERS = ("optimal", "subopt", "bounds viol", "saturated", "infeas", "failed")
"""Table headers of the status counts (:func:`status_columns`), one per :class:`Status`."""
_STATUS_ORDER = (Status.OPTIMAL, Status.SUBOPTIMAL, Status.BOUNDS_VIOLATED, Status.SATURATED,
                 Status.INFEASIBLE, Status.FAILED)


def status_counts(statuses: Iterable[Status | str]) -> dict[str, int]:
    """How many of each status (``Status`` or its value), by value, nonzero ones only, in
    the order of :data:`STATUS_HEADERS`."""
    values = [status.value if isinstance(status, Status) else str(status) for status in statuses]
    return {status.value: values.count(status.value) for status in _STATUS_ORDER
            if status.value in values}


def status_columns(counts: dict[str, int] | None) -> list[object]:
    """The table cells of :data:`STATUS_HEADERS` from :func:`status_counts` (0 for a status
    that did not occur); ``"-"`` each when ``counts`` is None (a row with no statuses)."""
    if counts is None:
        return ["-"] * len(_STATUS_ORDER)
    return [counts.get(status.value, 0) for status in _STATUS_ORDER]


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


def change_table(label: str, values: dict[str, dict[str, float]], baseline: str) -> str:
    """A table of quantities (rows) per allocator (columns), with each allocator's change
    against ``baseline``: absolute and in percent (the layout of the paper's Tables 7-10).

    Parameters
    ----------
    label : str
        Header of the first column (the quantities).
    values : dict
        Allocator name -> quantity name -> value; every allocator has the same quantities.
    baseline : str
        The allocator the changes are measured against (a key of ``values``).
    """
    others = [name for name in values if name != baseline]
    headers = [label, baseline, *(f"{name}{suffix}" for name in others
                                  for suffix in ("", " diff", " %"))]
    rows = []
    for quantity, base in values[baseline].items():
        row: list[object] = [quantity, base]
        for name in others:
            value = values[name][quantity]
            change = 100.0 * (value / base - 1.0) if base else float("nan")
            row += [value, value - base, change]
        rows.append(row)
    return format_table(headers, rows)


def check_writable(path: str | None) -> None:
    """Raise ValueError, before any work, if the file ``path`` cannot be written."""
    if path is None:
        return
    target = Path(path)
    if target.is_dir():
        raise ValueError(f"output path {path} is a directory")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"output directory {parent} does not exist")
    existed = target.exists()
    try:
        with open(target, "a"):
            pass
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror}") from None
    if not existed:
        target.unlink()  # leave no empty file behind if the run fails later


def check_directory(path: str | None) -> None:
    """Create the directory ``path`` (and its parents); ValueError if that or writing in it
    fails, before any work."""
    if path is None:
        return
    target = Path(path)
    try:
        target.mkdir(parents=True, exist_ok=True)
        probe = target / ".uvms-bench-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"cannot write in directory {path}: {exc.strerror}") from None


def document(payload: dict, config: dict) -> dict:
    """What the output files hold: the command line, package versions, the configuration
    (every option, seeds included) and the results."""
    return {"command": sys.argv, "versions": package_versions(), "config": config, **payload}


def write_json(path: str, payload: dict, config: dict) -> None:
    """Write ``payload`` with the configuration and package versions (:func:`document`)."""
    Path(path).write_text(json.dumps(_strict(document(payload, config)), indent=2,
                                     default=_jsonable, allow_nan=False) + "\n")


def table_rows(payload: dict, section: str = "") -> list[dict]:
    """The result tables of a report, flattened to one row per entry.

    A table is a dict whose values are all dicts (``allocators``, ``modes``): each of
    its entries becomes a row with ``section``, ``name`` and its values flattened to
    dotted column names (``status_counts.optimal``, ``summary.max_abs_tau.W1``);
    lists become ``;``-separated cells. Nested reports (the default scenario's
    ``valve`` and ``snapshots``) are searched too.
    """
    rows = []
    for key, value in payload.items():
        if not isinstance(value, dict) or key in ("config", "versions"):
            continue
        where = f"{section}.{key}" if section else key
        if value and all(isinstance(item, dict) for item in value.values()):
            rows += [{"section": where, "name": name, **_flatten(entry)}
                     for name, entry in value.items()]
        else:
            rows += table_rows(value, where)
    return rows


def write_csv(path: str, payload: dict, config: dict) -> None:
    """Write :func:`table_rows` of ``payload`` as CSV, preceded by ``#`` comment lines
    holding the configuration and package versions as JSON (``pandas.read_csv(path,
    comment="#")`` reads the table)."""
    rows = table_rows(payload)
    columns = list(dict.fromkeys(column for row in rows for column in row))
    buffer = io.StringIO()
    meta = document({}, config)
    for key in ("command", "versions", "config"):
        buffer.write(f"# {key}: {json.dumps(meta[key], default=_jsonable)}\n")
    writer = csv.DictWriter(buffer, fieldnames=columns, restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    Path(path).write_text(buffer.getvalue())


def _flatten(entry: dict, prefix: str = "") -> dict:
    flat: dict = {}
    for key, value in entry.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        elif isinstance(value, list | tuple | np.ndarray):
            if any(isinstance(item, dict) for item in value):
                continue  # nested records (a sweep's runs) have no single cell; see the JSON
            flat[name] = ";".join(str(_jsonable_scalar(item)) for item in value)
        else:
            flat[name] = _jsonable_scalar(value)
    return flat


def _strict(value):
    """``value`` with NaN and infinities as None (null), which strict JSON readers accept."""
    if isinstance(value, dict):
        return {key: _strict(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(item) for item in value]
    if isinstance(value, np.ndarray):
        return _strict(value.tolist())
    if isinstance(value, float | np.floating) and not np.isfinite(value):
        return None
    return value


def _jsonable_scalar(value):
    return value.item() if isinstance(value, np.generic) else value


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
