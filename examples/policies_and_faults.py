"""What to give up when the demand is unreachable, and faults and slew limits as a step's
bounds, on an ROV's four horizontal thrusters (the matrix of `own_matrix.py`).

* Demand policies: the same unreachable demand (more surge than the thrusters give)
  with the default least residual, with the yaw row weighted first, and with the
  direction kept.
* A short loop at 100 Hz: each thruster slews at most 200 N/s, and the front-left one
  dies half-way (the controller is told: its bounds hold it at 0 from then on).

Run:  python examples/policies_and_faults.py
"""

# [readme:policies]
import numpy as np

from allocation import AllocationProblem, fault_bounds, make_allocator, rate_limited_bounds

c = np.cos(np.radians(45.0))
A = np.array([[c, c, -c, -c], [-c, c, -c, c], [0.2, -0.2, -0.2, 0.2]])  # surge, sway, yaw
names = ["front_left", "front_right", "rear_left", "rear_right"]
qp = make_allocator("qp")
demand = [160.0, 20.0, 8.0]                          # more surge than four thrusters give
problem = AllocationProblem(A, demand, cost=np.ones(4), lower=np.full(4, -40.0),
                            upper=np.full(4, 50.0), names=names)
for label, step in [("least residual", problem),
                    ("yaw first", problem.with_policy(demand_weights=[1.0, 1.0, 100.0])),
                    ("direction kept", problem.with_policy("direction"))]:
    result = qp.allocate(step)
    print(f"{label:>14}: {result.status.value}, achieved {result.achieved.round(2)}, "
          f"scale {result.info.get('demand_scale', '-')}")
# [/readme:policies]

# [readme:limits]
actuators = problem.actuators                        # names, cost, box: set once
tau, dt = np.zeros(4), 0.01                          # s: a 100 Hz loop
for k in range(40):
    lower, upper = rate_limited_bounds(actuators, previous=tau, rate=200.0, dt=dt)
    if k >= 20:                                      # front_left dies: held at 0 N
        lower, upper = fault_bounds(actuators, {"front_left": 0.0}, lower, upper)
    result = qp.allocate(actuators.problem(A, [40.0, 0.0, 0.0], lower, upper))
    tau = result.tau
    if k in (0, 19, 20, 39):
        print(f"step {k:2d}: {result.status.value:>10}, tau {tau.round(1)}, "
              f"unmet {np.abs(result.unmet).max():.3g}")
# [/readme:limits]

assert result.status.value == "optimal" and tau[0] == 0.0
