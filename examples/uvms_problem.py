"""The UVMS's allocation problem at a configuration: Gamma, u and the problem, in two lines.

`models.operating_point` puts the nominal model on the paper's valve turn (or on a
configuration of yours: `q_u=`, `qd_u=`, `qdd_u=`) and returns the constraint
Jacobian `Gamma` (12 x 4), the controller's demand `u` there (computed torque on the
desired path) and the allocation problem `A = Gamma^T`, `b = u` with the UVMS's
actuator set (cost 0 on the vehicle, 1 on the joints; thruster and joint limits).

Run:  python examples/uvms_problem.py
"""

# [readme:operating_point]
import models
from allocation import make_allocator

point = models.operating_point(t=30.0)      # 30 s into the 60 s run: the valve turning
Gamma, u, problem = point.Gamma, point.u, point.problem    # (12, 4), (4,), A = Gamma^T, b = u
result = make_allocator("qp").allocate(problem)
# [/readme:operating_point]

print(f"q_u = {point.q_u.round(4)}, u = {u.round(4)}")
print(result.status.value, dict(zip(problem.names, result.tau.round(4).tolist(), strict=True)))
at_rest = models.allocation_problem(q_u=point.q_u)             # the same configuration at rest
print("at rest, u =", at_rest.b)
