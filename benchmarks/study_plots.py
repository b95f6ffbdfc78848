"""Figures of ``uvms-bench study``: each claim's distribution per allocator, the paper's
value marked (matplotlib, Agg backend; one PNG per table of the paper)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

FIGURES = (
    ("study_table9_joint_torque.png", "Table 9: maximum joint torque, change against fixed (%)",
     [f"table9.{j}" for j in ("W1", "W2", "W3", "C1", "C2", "C3")] + ["table9.all", "table9.all6"]),
    ("study_table10_vehicle.png", "Table 10: vehicle's maximum effort, change against fixed",
     ["table10.Fx", "table10.Fy", "table10.Mz"]),
    ("study_table7_8_valve_error.png", "Tables 7-8: valve-angle error, change against fixed (%)",
     ["table8.lower", "table7.worst"]),
    ("study_objective.png", "J = int sum tau_j^2 dt", ["objective.fixed", "objective.reached",
                                                       "objective.exact"]),
    ("study_table11_weights.png", "Table 11: the weights' range over each run",
     ["table11.min", "table11.max"]),
)


def _rows(report: Mapping[str, Any], key: str) -> list[dict[str, Any]]:
    return [row for row in report["claims"].values() if row["key"] == key]


def _finite(values: Sequence[float | None]) -> np.ndarray:
    return np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)


def study_figures(report: Mapping[str, Any], directory: str) -> list[str]:
    """Write the figures; return their paths (a figure without data is skipped)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    study = report["study"]
    subtitle = (f"{study['runs']} draws, seed {study['seed']}, {study['duration_s']:g} s runs, "
                f"{study['turn_deg']:g} deg turn")
    written = []
    for name, title, keys in FIGURES:
        panels = [(key, _rows(report, key)) for key in keys]
        panels = [(key, rows) for key, rows in panels if rows]
        if not panels:
            continue
        columns = min(len(panels), 4)
        lines = math.ceil(len(panels) / columns)
        figure, axes = plt.subplots(lines, columns, figsize=(3.6 * columns, 3.4 * lines),
                                    squeeze=False)
        for axis in axes.ravel()[len(panels):]:
            axis.set_visible(False)
        for axis, (key, rows) in zip(axes.ravel(), panels, strict=False):
            _panel(axis, key, rows)
        figure.suptitle(f"{title}\n{subtitle}", fontsize=10)
        figure.tight_layout()
        path = out / name
        figure.savefig(path, dpi=100)
        plt.close(figure)
        written.append(str(path))
    return written


def _panel(axis, key: str, rows: Sequence[dict[str, Any]]) -> None:
    first = rows[0]
    use_diff = first["plot"] == "diff"
    data = [_finite(row["diffs"] if use_diff else row["values"]) for row in rows]
    labels = [f"{row['allocator']}\n{100 * row['share']:.0f} % hold" if row["n"]
              else row["allocator"] for row in rows]
    keep = [i for i, values in enumerate(data) if values.size]
    if not keep:
        axis.set_title(first["claim"], fontsize=8)
        axis.text(0.5, 0.5, "no completed pairs", ha="center", transform=axis.transAxes)
        return
    data, labels = [data[i] for i in keep], [labels[i] for i in keep]
    axis.boxplot(data, whis=(5, 95), showfliers=False)
    rng = np.random.default_rng(0)  # jitter of the points only
    for position, values in enumerate(data, start=1):
        axis.plot(position + rng.uniform(-0.18, 0.18, values.size), values, ".", ms=2,
                  alpha=0.35, color="tab:blue")
    axis.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
    if first["measure"] == "value":
        axis.set_yscale("log")
    else:
        everything = np.concatenate(data)
        low, high = np.percentile(everything, [1, 99])
        if high - low > 0:
            pad = 0.1 * (high - low)
            reference = [first["paper_value"]] if first["paper_value"] is not None else []
            axis.set_ylim(min([low - pad, *reference]) - pad, max([high + pad, *reference]) + pad)
    if first["measure"] != "value":
        axis.axhline(0.0, color="0.6", lw=0.8)
    if first["paper_value"] is not None:
        axis.axhline(first["paper_value"], color="tab:red", ls="--", lw=1.2,
                     label=f"paper {first['paper']}" if first["paper"] != "-"
                     else "qp, the exact optimum")
        axis.legend(fontsize=7, loc="best")
    unit = first["diff_unit"] if use_diff else first["measure"]
    axis.set_ylabel(unit, fontsize=8)
    axis.set_title(first["claim"], fontsize=8)
