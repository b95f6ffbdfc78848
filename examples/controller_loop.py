"""A controller loop on the UVMS model with the exact allocator `qp`, and anti-windup.

Your own control law (computed torque with integral action, on the nominal model) runs
at the plant rate against the simulated vehicle (`models.Plant`, the paper's error
sources on). Each step it asks the allocator for the split `tau` of its demand `u`.
Half-way through the turn a fault limits the working arm's joints to 0.25 N m for a
second (per-step bounds): the valve's demand is then unreachable, the allocator says
so (`Status.INFEASIBLE`) and the controller holds its integrator on the rows the
actuators could not produce (`result.unmet`), so that it does not wind up.

Run:  python examples/controller_loop.py [--quick]     (--quick: a 5 deg turn)
"""

# [readme:controller]
import sys

import numpy as np

import models
from allocation import Status, make_allocator

turn = 5.0 if "--quick" in sys.argv else 30.0          # deg (--quick: a short test run)
params = models.run_params(turn_deg=turn)  # also: run_params({"plant.current.enabled": False})
duration, dt = models.turn_time(params) + 1.0, params["simulation.plant_step"]
model = models.UvmsModel.from_params(params)            # the controller's nominal model
path = models.desired_trajectory(model, duration, dt)   # q_u, q_u', q_u'' to follow
plant = models.Plant(model, np.random.default_rng(0))   # the "real" vehicle, seeded errors
plant.reset(path.q[0])
fault = (0.5 * duration - 0.5, 0.5 * duration + 0.5)    # s: the working arm is limited
KP, KD, KI = 100.0, 20.0, 250.0                         # gains on [x, y, psi, qV]

allocator = make_allocator("qp")          # or "wpi", "taguchi", "qp:osqp", "nlp:ipopt", ...
actuators = models.actuator_set(model)    # names, cost, limits: set once, validated once
data = model.create_data()                # per-step buffers: Gamma, M_u, D_u
integral, previous, held_steps = np.zeros(4), None, 0
for k, t in enumerate(path.time):
    plant.update(t)
    q, qd = plant.measure()
    models.compute_kinematics(model, data, q)
    models.compute_dynamics(model, data)
    error, error_rate = path.q[k] - q, path.qd[k] - qd
    u = data.M_u @ (path.qdd[k] + KD * error_rate + KP * error + KI * integral) + data.D_u @ qd
    lower, upper = actuators.lower.copy(), actuators.upper.copy()
    if fault[0] <= t < fault[1]:                          # per-step bounds: a fault
        lower[6:9], upper[6:9] = -0.25, 0.25
    problem = actuators.problem(data.Gamma.T, u, lower=lower, upper=upper)
    result = allocator.allocate(problem, warm_start=previous)
    held = np.zeros(4, dtype=bool)
    if result.status in (Status.INFEASIBLE, Status.SATURATED):   # anti-windup
        held = np.abs(result.unmet) > problem.demand_tolerance(result.tau)
        held_steps += 1
    elif not result.success:                              # BOUNDS_VIOLATED or FAILED
        print(f"t = {t:.3f} s: {result.status.value}: {result.info.get('error', '')}")
    integral += np.where(held, 0.0, error) * dt           # hold the unmet rows
    previous = result.tau
    if k + 1 < path.time.size:
        plant.step(np.clip(result.tau, problem.lower, problem.upper))
# [/readme:controller]

final = np.degrees(plant.q[3] - path.q[-1, 3])
print(f"{path.time.size} steps of {dt * 1e3:g} ms; integrator held on {held_steps} steps "
      f"(the fault lasts {round((fault[1] - fault[0]) / dt)}); final valve error {final:+.4f} deg")
