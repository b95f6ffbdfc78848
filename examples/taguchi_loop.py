"""The paper's Taguchi search in a controller loop: a search every 50 ms, the same
weights in between.

The closed loop of `controller_loop.py` (the simulated vehicle with the paper's error
sources), without the fault, with the package's control law (`models.Controller`:
computed torque with the valve friction fed forward, what `models.simulate` runs). The
allocator is the paper's set-up for this UVMS (`models.taguchi_allocator()`: the
search from `W_fixed` on the six joint torques, L27); `make_allocator("taguchi")` is
the generic search, which starts from the problem's own cost. `allocate` runs one
determination (8 rounds of the orthogonal array), `reallocate` reuses its weights.

Run:  python examples/taguchi_loop.py [--quick]     (--quick: a 5 deg turn)
"""

import sys

import numpy as np

import models

turn = 5.0 if "--quick" in sys.argv else 30.0          # deg
params = models.run_params(turn_deg=turn)
duration, dt = models.turn_time(params) + 1.0, params["simulation.plant_step"]
model = models.UvmsModel.from_params(params)
path = models.desired_trajectory(model, duration, dt)
plant = models.Plant(model, np.random.default_rng(0))
plant.reset(path.q[0])

# [readme:taguchi]
taguchi = models.taguchi_allocator()      # the paper's set-up; make_allocator("taguchi"): generic
every = round(params["control.search_period"] / dt)    # 50 ms = 50 control steps
law = models.Controller(model, taguchi, every)          # computed torque on the nominal model
weights = []
for k, t in enumerate(path.time):
    plant.update(t)
    q, qd = plant.measure()
    u = law.demand(q, qd, path.q[k], path.qd[k], path.qdd[k])    # fills law.data.Gamma
    problem = law.actuators.problem(law.data.Gamma.T, u)
    if k % every == 0:
        result = taguchi.allocate(problem)              # one determination: 8 rounds
        weights.append(result.info["weights"][-1])      # traces, as the paper's Fig. 15
    else:
        result = taguchi.reallocate(problem)            # the same weights, no search
    if k + 1 < path.time.size:
        plant.step(np.clip(result.tau, problem.lower, problem.upper))
# [/readme:taguchi]

weights = np.array(weights)
final = np.degrees(plant.q[3] - path.q[-1, 3])
print(f"{len(weights)} searches over {path.time.size} steps; joint weights from "
      f"{weights[:, 6:].min():.4g} to {weights[:, 6:].max():.4g}; final valve error "
      f"{final:+.4f} deg")
