"""Reading a result: its status, what it met of the demand, which actuators saturate.

The ROV of `own_matrix.py` asked for more surge than its thrusters can give. The exact
`qp` proves the demand unreachable (`Status.INFEASIBLE`) and returns the closest it
can do within the limits; a controller then treats its loop as saturated (anti-windup)
on the rows of `result.unmet`. The bound-blind pseudoinverse `wpi` meets the demand by
breaking a limit and says so (`Status.BOUNDS_VIOLATED`).

Run:  python examples/saturation.py
"""

import numpy as np

from allocation import AllocationProblem, Status, make_allocator

c = np.cos(np.radians(45.0))
A = np.array([[c, c, -c, -c], [-c, c, -c, c], [0.2, -0.2, -0.2, 0.2]])
names = ["front_left", "front_right", "rear_left", "rear_right"]

# [readme:saturation]
problem = AllocationProblem(A, b=[160.0, 0.0, 5.0], cost=np.ones(4), lower=np.full(4, -40.0),
                            upper=np.full(4, 50.0), names=names)
result = make_allocator("qp").allocate(problem)
if result.status in (Status.INFEASIBLE, Status.SATURATED):   # the loop is saturated
    unmet = result.unmet                     # b - A tau per demanded row: hold those integrators
    windup = np.abs(unmet) > problem.demand_tolerance(result.tau)
    print(f"{result.status.value}: achieved {result.achieved.round(2)} of {problem.b}, "
          f"unmet {unmet.round(2)} (rows {np.flatnonzero(windup)})")
    labels = np.array(problem.names)
    print("at upper:", labels[result.at_upper].tolist(), "at lower:",
          labels[result.at_lower].tolist(), "largest:", result.info.get("least_residual"))
elif not result.success:
    print(result.status.value, result.info)  # BOUNDS_VIOLATED or FAILED
# [/readme:saturation]

wpi = make_allocator("wpi").allocate(problem.updated(b=[100.0, 0.0, 5.0]))
print(f"wpi: {wpi.status.value}, bound violation {wpi.bound_violation:.2f} N, "
      f"saturated {wpi.saturated.tolist()}")
