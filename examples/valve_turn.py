"""The closed-loop valve turn with parameter overrides, and a plot.

`models.simulate` runs the paper's scenario (controller at the plant rate, the error
sources in the plant only). Parameters take the dotted keys of `uvms-bench --set`;
`turn_deg` makes a short run. Here: no water current and a rustier valve, the paper's
fixed weights against the exact QP; the figure goes to `valve_turn.png` (or the path
given as the first argument).

Run:  python examples/valve_turn.py [--quick] [figure.png]     (--quick: a 5 deg turn)
"""

# [readme:simulate]
import sys

import matplotlib.pyplot as plt

import models

quick = "--quick" in sys.argv
changes = {"plant.current.enabled": False, "plant.valve_rust.coulomb_scale": 2.0}
fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
for name in ("fixed", "qp"):
    result = models.simulate(name, duration=4.0 if quick else 30.0,
                             turn_deg=5.0 if quick else None, params=changes)
    s = result.summary
    print(f"{name}: final valve error {s['final_valve_error_deg']:+.3f} deg, largest joint "
          f"torque {s['max_abs_joint_tau']:.3f} N m, statuses {s['status_counts']}, bound "
          f"violation {s['max_bound_violation']:.2g}, allocator {s['allocator_time_s']:.2f} s "
          f"of {s['wall_time_s']:.2f} s")
    top.plot(result.time, result.valve_error_deg, label=name)
    bottom.plot(result.time, abs(result.tau[:, 6:]).max(axis=1), label=name)
top.set_ylabel("valve error (deg)")
bottom.set_ylabel("largest |joint torque| (N m)")
bottom.set_xlabel("time (s)")
top.legend()
path = next((arg for arg in sys.argv[1:] if not arg.startswith("-")), "valve_turn.png")
fig.savefig(path, dpi=80)
# [/readme:simulate]
print(f"wrote {path}")
