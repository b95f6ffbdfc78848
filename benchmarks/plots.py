"""PNG figures of the valve turn, the analogues of the paper's Figs. 11-15.

matplotlib with the Agg backend (no display needed); one file per figure.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .options import settings

JOINTS = ("W1", "W2", "W3", "C1", "C2", "C3")
JOINT_COLUMNS = slice(6, 12)
VEHICLE_COLUMNS = {"Fx": 0, "Fy": 1, "Mz": 5}
WEIGHT_LABELS = ("x", "y", "z", "phi", "theta", "psi", "W1", "W2", "W3", "C1", "C2", "C3")


def valve_figures(series: dict[str, dict[str, Any]], report: dict[str, Any],
                  directory: str) -> list[str]:
    """Write the figures of one scenario and seed; return their paths.

    Parameters
    ----------
    series : dict
        Allocator name -> ``time``, ``valve_error_deg``, ``tau`` (T, 12), ``weights``
        ((T, 12) or None), as :func:`benchmarks.valve_bench.valve_task` returns them.
    report : dict
        The valve report (for the maximum torques and the title).
    directory : str
        Created if missing.

    Returns
    -------
    list of str
        ``valve_error.png`` (Fig. 11), ``torques_thrust.png`` (Fig. 12),
        ``max_joint_torque.png`` (Fig. 13), ``max_torque_per_joint.png`` (Fig. 14), and
        ``weights.png`` (Fig. 15) when an allocator's weights change over the run.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    dpi = settings()["valve"]["dpi"]
    title = f"scenario {report['scenario']}, seed {report['seed']}"
    written: list[str] = []

    def save(figure, name: str) -> None:
        figure.tight_layout()
        path = out / name
        figure.savefig(path, dpi=dpi)
        plt.close(figure)
        written.append(str(path))

    figure, axis = plt.subplots(figsize=(7, 3.5))
    for name, s in series.items():
        axis.plot(s["time"], s["valve_error_deg"], label=name, linewidth=1)
    axis.set(xlabel="time (s)", ylabel="valve-angle error (deg)",
             title=f"Valve-angle error ({title})")
    axis.legend()
    axis.grid(alpha=0.3)
    save(figure, "valve_error.png")

    figure, axes = plt.subplots(len(series), 2, figsize=(10, 2.4 * len(series)), squeeze=False,
                                sharex=True)
    for row, (name, s) in enumerate(series.items()):
        tau = np.asarray(s["tau"])
        for column, joint in zip(range(6, 12), JOINTS, strict=True):
            axes[row, 0].plot(s["time"], tau[:, column], label=joint, linewidth=0.8)
        for label, column in VEHICLE_COLUMNS.items():
            axes[row, 1].plot(s["time"], tau[:, column], label=label, linewidth=0.8)
        axes[row, 0].set_ylabel(f"{name}\njoint torque (N m)")
        axes[row, 1].set_ylabel("thrust (N, N m)")
        for axis in axes[row]:
            axis.grid(alpha=0.3)
    axes[0, 0].legend(ncol=3, fontsize="small")
    axes[0, 1].legend(ncol=3, fontsize="small")
    axes[0, 0].set_title("Joint torques")
    axes[0, 1].set_title("Vehicle thrust")
    for axis in axes[-1]:
        axis.set_xlabel("time (s)")
    save(figure, "torques_thrust.png")

    figure, axis = plt.subplots(figsize=(7, 3.5))
    for name, s in series.items():
        axis.plot(s["time"], np.abs(np.asarray(s["tau"])[:, JOINT_COLUMNS]).max(axis=1),
                  label=name, linewidth=1)
    axis.set(xlabel="time (s)", ylabel="max |joint torque| (N m)",
             title=f"Largest joint torque over time ({title})")
    axis.legend()
    axis.grid(alpha=0.3)
    save(figure, "max_joint_torque.png")

    figure, axis = plt.subplots(figsize=(7, 3.5))
    width = 0.8 / len(series)
    positions = np.arange(len(JOINTS))
    for index, name in enumerate(series):
        tau = report["allocators"][name]["summary"]["max_abs_tau"]
        axis.bar(positions + (index - (len(series) - 1) / 2) * width,
                 [tau[joint] for joint in JOINTS], width, label=name)
    axis.set_xticks(positions, JOINTS)
    axis.set(ylabel="max |torque| (N m)", title=f"Maximum torque per joint ({title})")
    axis.legend()
    axis.grid(alpha=0.3, axis="y")
    save(figure, "max_torque_per_joint.png")

    varying = {name: np.asarray(s["weights"]) for name, s in series.items()
               if s["weights"] is not None and np.ptp(np.asarray(s["weights"]), axis=0).any()}
    if varying:
        figure, axes = plt.subplots(len(varying), 1, figsize=(8, 3.5 * len(varying)),
                                    squeeze=False)
        for axis, (name, weights) in zip(axes[:, 0], varying.items(), strict=True):
            time = series[name]["time"]
            # Twelve lines: tab20's distinct colours, not the default cycle's ten.
            colours = plt.get_cmap("tab20")
            for column, label in enumerate(WEIGHT_LABELS):
                axis.semilogy(time, weights[:, column], label=label, linewidth=0.8,
                              color=colours(column))
            axis.set(xlabel="time (s)", ylabel="weight", title=f"{name} weights ({title})")
            axis.legend(ncol=6, fontsize="small")
            axis.grid(alpha=0.3, which="both")
        save(figure, "weights.png")
    return written
