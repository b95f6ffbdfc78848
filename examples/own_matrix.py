"""One allocation on a matrix of your own: an ROV's four horizontal thrusters.

No UVMS here: `allocation` knows no vehicle. The matrix maps the four thrusts (N) to
surge, sway (N) and yaw (N m) of a vectored frame (thrusters at 45 deg, 0.2 m lever);
the demand is one control step's. The exact `qp` gives the least sum of squared
thrusts within the limits; the weighted pseudoinverse `wpi` the same when no limit is
in the way (it does not see them).

Run:  python examples/own_matrix.py
"""

# [readme:own_matrix]
import numpy as np

from allocation import AllocationProblem, make_allocator

c = np.cos(np.radians(45.0))
A = np.array([[c, c, -c, -c],                     # surge (N) per N of each thruster
              [-c, c, -c, c],                     # sway (N)
              [0.2, -0.2, -0.2, 0.2]])            # yaw (N m): 0.2 m lever
problem = AllocationProblem(A, b=[30.0, 10.0, 2.0], cost=np.ones(4),
                            lower=np.full(4, -40.0), upper=np.full(4, 50.0),
                            names=["front_left", "front_right", "rear_left", "rear_right"])
qp = make_allocator("qp")
result = qp.allocate(problem)
print(result.status.value, dict(zip(problem.names, result.tau.round(3).tolist(), strict=True)))
next_step = qp.allocate(problem.updated(b=[0.0, 40.0, -1.0]), warm_start=result.tau)
# [/readme:own_matrix]

print("next step:", next_step.status.value, next_step.tau.round(3))
pinv = make_allocator("wpi").allocate(problem)
print("wpi:", pinv.status.value, pinv.tau.round(3), "max |tau - qp|",
      float(np.abs(pinv.tau - result.tau).max()))
