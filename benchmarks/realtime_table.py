"""The main job's table "real-time methods against the optimum".

Read off the snapshots report (:func:`benchmarks.snapshots_bench.summarize_snapshots`):
for every allocator that is not exact (the paper's ``fixed`` and ``taguchi``, the
generic ``wpi``, the classic real-time allocators of :mod:`allocation.realtime`), its
median and p95 gap to the optimum, the share of its results outside the bounds
(status BOUNDS_VIOLATED: the demand met by breaking a bound), the share that missed the
demand (SATURATED: bounds kept, demand not met), and its median time per call as a
ratio to ``qp``'s median in the same run (the exact method it would replace).
"""

from __future__ import annotations

from typing import Any

from allocation import Status

from .report import format_table

REFERENCE = "qp"


def realtime_rows(report: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per non-exact allocator of a snapshots report, in its order.

    Returns
    -------
    list of dict
        ``allocator``, ``gap_median``, ``gap_p95``, ``outside_bounds_share``,
        ``unmet_share``, ``time_median_s`` and ``time_vs_qp`` (None without ``qp``).
    """
    allocators = report["allocators"]
    reference = allocators.get(REFERENCE)
    rows = []
    for name, entry in allocators.items():
        if entry["exact"]:
            continue
        counts = entry["status_counts"]
        total = sum(counts.values()) or 1
        rows.append({
            "allocator": name,
            "gap_median": entry["gap_median"], "gap_p95": entry["gap_p95"],
            "outside_bounds_share": counts.get(Status.BOUNDS_VIOLATED.value, 0) / total,
            "unmet_share": counts.get(Status.SATURATED.value, 0) / total,
            "time_median_s": entry["time_median_s"],
            "time_vs_qp": (entry["time_median_s"] / reference["time_median_s"]
                           if reference else None),
        })
    return rows


def print_realtime(report: dict[str, Any]) -> list[dict[str, Any]]:
    """Print the table (nothing when the report has no non-exact allocator); return its
    rows."""
    rows = realtime_rows(report)
    if not rows:
        return rows
    print(f"real-time methods against the optimum ({report['problems']} snapshot problems; "
          f"gap to the best exact allocator; time per call against {REFERENCE} in the "
          f"same run)")
    print(format_table(
        ["allocator", "gap med", "gap p95", "outside bounds %", "demand unmet %",
         "median us", f"x {REFERENCE}"],
        [[row["allocator"], row["gap_median"], row["gap_p95"],
          100.0 * row["outside_bounds_share"], 100.0 * row["unmet_share"],
          1e6 * row["time_median_s"],
          "-" if row["time_vs_qp"] is None else row["time_vs_qp"]] for row in rows]))
    return rows
