"""The paper's set-up lives in models: W_fixed, the counted joints, the fixed baseline and
the paper's Taguchi search; the generic packages know no vehicle."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

import models
from allocation import (
    AllocationProblem,
    Allocator,
    AllocatorTags,
    Outcome,
    Status,
    make_allocator,
    register_allocator,
)
from allocation import registry as allocation_registry
from allocation.wpi import weighted_pseudoinverse
from benchmarks.options import make_named_allocator
from benchmarks.problems import uvms_like_problems
from models import load_params, make_run_allocator, simulate
from models.paper import (
    PAPER_ALLOCATORS,
    counted_joints,
    fixed_allocator,
    taguchi_allocator,
    w_fixed,
)
from taguchi import TaguchiAllocator, determine_looped

W_FIXED = [141.0, 141.0, 100.0, 614.0, 265.0, 187.0] + [1140.0] * 6
DURATION = 30.0


@cache
def paper_run(name: str):
    """The 30 s closed-loop valve turn of seed 0 (shared with test_models_simulation)."""
    return simulate(name, duration=DURATION, seed=0)


# Summary numbers of 30 s runs, seed 0, measured on the code before the paper's set-up
# moved from allocation/ and taguchi/ to models/ (commit 0c96b49): the move must not
# change them beyond round-off.
PINNED = {
    "fixed": {
        "joint_torque_sq_sum": 52.008376689549905,
        "final_valve_error_deg": -0.2112834167517404,
        "max_abs_tau": {"Fx": 1.39837292102, "Fy": 1.5643437171, "Fz": 0.0, "Mx": 0.0,
                        "My": 0.0, "Mz": 1.7134320602, "W1": 0.517326180779,
                        "W2": 1.07632885942, "W3": 0.603782812099, "C1": 0.233775679362,
                        "C2": 0.69334402015, "C3": 0.761287864499},
    },
    "taguchi": {
        "joint_torque_sq_sum": 21.489383346977597,
        "final_valve_error_deg": -0.3923047869499146,
        "max_abs_tau": {"Fx": 10.4439102444, "Fy": 4.54728698302, "Fz": 0.0, "Mx": 0.0,
                        "My": 0.0, "Mz": 1.40103737638, "W1": 0.478265351926,
                        "W2": 0.99269744655, "W3": 0.178474285433, "C1": 0.123181414472,
                        "C2": 0.0537346324716, "C3": 0.108678157523},
    },
    "qp": {
        "joint_torque_sq_sum": 21.150138732083505,
        "final_valve_error_deg": -0.38871876496517627,
        "max_abs_tau": {"Fx": 10.7778491177, "Fy": 4.5624637298, "Fz": 0.0, "Mx": 0.0,
                        "My": 0.0, "Mz": 1.24228608896, "W1": 0.310673231122,
                        "W2": 0.982178850309, "W3": 0.142505059281, "C1": 9.96860739533e-09,
                        "C2": 4.97278824607e-08, "C3": 4.29175454154e-08},
    },
}


@pytest.mark.parametrize("name", ["fixed", "taguchi", "qp"])
def test_closed_loop_numbers_are_pinned(name):
    summary = paper_run(name).summary
    pinned = PINNED[name]
    assert summary["joint_torque_sq_sum"] == pytest.approx(pinned["joint_torque_sq_sum"],
                                                           rel=1e-7)
    assert summary["final_valve_error_deg"] == pytest.approx(pinned["final_valve_error_deg"],
                                                             rel=1e-6, abs=1e-9)
    for actuator, value in pinned["max_abs_tau"].items():
        # 12 significant digits recorded; the qp's joint maxima of 1e-8 are tie-break dust.
        assert summary["max_abs_tau"][actuator] == pytest.approx(value, rel=1e-7, abs=1e-7), \
            actuator
    assert summary["failed_allocations"] == 0


def test_paper_constants():
    assert w_fixed().tolist() == W_FIXED
    assert counted_joints().tolist() == [6, 7, 8, 9, 10, 11]
    assert [models.ACTUATOR_NAMES[i] for i in counted_joints()] == \
        ["W1", "W2", "W3", "C1", "C2", "C3"]
    assert not w_fixed().flags.writeable and not counted_joints().flags.writeable
    # The paper's example: experiment 7, variable 4 at level D, 614 -> 307.
    assert w_fixed()[3] * (1 - 0.5) == 307.0
    other = load_params(overrides={"paper.w_fixed": [2.0] * 12})
    assert w_fixed(other).tolist() == [2.0] * 12
    assert fixed_allocator(other).weights.tolist() == [2.0] * 12


def test_fixed_is_wpi_with_w_fixed():
    problem = uvms_like_problems(1, seed=4)[0]
    fixed = fixed_allocator()
    assert fixed.name == "wpi" and fixed.weights.tolist() == W_FIXED
    result = fixed.allocate(problem)
    np.testing.assert_allclose(result.tau, weighted_pseudoinverse(problem.A, problem.b,
                                                                  w_fixed()), rtol=1e-12)
    assert result.info["weights"].tolist() == W_FIXED


def test_paper_taguchi_is_the_paper_search():
    allocator = taguchi_allocator()
    assert isinstance(allocator, TaguchiAllocator)
    assert allocator.array == "L27" and allocator.iterations == 8 and allocator.reset is True
    assert allocator.d0 == 0.5 and allocator.s_scale == 0.5
    assert allocator.initial_weights.tolist() == W_FIXED
    assert allocator.counted.tolist() == [6, 7, 8, 9, 10, 11]
    for problem in uvms_like_problems(3, seed=5):
        result = allocator.allocate(problem)
        assert result.info["array"] == "L27"
        np.testing.assert_array_equal(result.info["weights"][0], w_fixed())
        reference = determine_looped(problem.A, problem.b, w_fixed(), np.full(12, 0.5), 8,
                                     range(6, 12))
        np.testing.assert_allclose(result.info["weights"], reference, rtol=1e-12)
        assert result.info["y"] == pytest.approx(float(np.sum(result.tau[6:] ** 2)))
    # Options override the paper's settings, the rest stays the paper's.
    seven = taguchi_allocator(iterations=7, engine="numpy")
    assert seven.iterations == 7 and seven.engine == "numpy"
    assert seven.initial_weights.tolist() == W_FIXED


def test_names_fixed_and_taguchi_mean_the_paper_setup_in_models_and_benchmarks():
    params = load_params()
    assert set(PAPER_ALLOCATORS) == {"fixed", "taguchi"}
    for make in (lambda name: make_run_allocator(name, params)[0], make_named_allocator):
        fixed, taguchi = make("fixed"), make("taguchi")
        assert fixed.weights.tolist() == W_FIXED
        assert taguchi.initial_weights.tolist() == W_FIXED and taguchi.array == "L27"
        # The registry names "wpi" and "qp" stay generic.
        assert make("wpi").weights is None
    assert make_run_allocator("fixed", params)[1] == "fixed"


def test_generic_defaults_know_no_vehicle():
    """Another 12-actuator vehicle gets the rule that 11 or 13 actuators get."""
    rng = np.random.default_rng(7)
    for n in (11, 12, 13):
        cost = rng.uniform(0.5, 2.0, size=n)
        cost[:3] = 0.0
        problem = AllocationProblem(rng.normal(size=(4, n)), rng.normal(size=4), cost)
        tie_break = problem.actuators.tie_break_cost
        np.testing.assert_array_equal(tie_break, np.where(cost > 0, cost, 1e-9 * cost.max()))
        wpi = make_allocator("wpi").allocate(problem)
        np.testing.assert_array_equal(wpi.info["weights"], tie_break)
        search = make_allocator("taguchi").allocate(problem)
        np.testing.assert_array_equal(search.info["weights"][0], tie_break)
        assert search.info["array"] == "L27"
        assert search.info["y"] == pytest.approx(search.objective)  # y = sum cost tau^2
        # The default wpi is the unbounded optimum of the problem's (tie-broken) cost.
        exact = make_allocator("qp").allocate(problem)
        assert exact.status is Status.OPTIMAL
        assert wpi.objective == pytest.approx(exact.objective, rel=1e-6, abs=1e-12)


class _ModelTaker(Allocator):
    """An allocator that says it takes an actuator model, under a name without 'nlp'."""

    name = "test:model-taker"
    tags = AllocatorTags(takes_actuator_model=True)

    def __init__(self, actuator_model=None, dt=None):
        self.actuator_model, self.dt = actuator_model, dt

    def _solve(self, problem, warm_start):  # pragma: no cover - never allocates here
        return Outcome(np.zeros(problem.n), Status.FAILED, {})


class _NlpNamed(_ModelTaker):
    tags = AllocatorTags()


def test_actuator_model_goes_by_tags_not_by_name():
    params = load_params()
    register_allocator("test:model-taker", _ModelTaker)
    register_allocator("nlp:not-a-model-taker", lambda: _NlpNamed())
    try:
        made, label = make_run_allocator("test:model-taker", params)
        assert label == "test:model-taker"
        assert isinstance(made.actuator_model, models.ThrusterActuatorModel)
        assert made.dt == params["simulation.plant_step"]
        kept, _ = make_run_allocator("test:model-taker", params,
                                     {"actuator_model": None, "dt": 0.5})
        assert kept.actuator_model is None and kept.dt == 0.5
        plain, _ = make_run_allocator("nlp:not-a-model-taker", params)
        assert plain.actuator_model is None
    finally:
        allocation_registry._registered.pop("test:model-taker")
        allocation_registry._registered.pop("nlp:not-a-model-taker")


def test_weights_that_do_not_fit_the_problem_raise_instead_of_failing():
    problem = AllocationProblem(np.eye(2, 4), [1.0, 1.0], np.ones(4))
    for allocator, message in ((make_allocator("wpi", weights=np.ones(3)),
                                "weights have 3 entries, problem has 4"),
                               (fixed_allocator(), "weights have 12 entries, problem has 4"),
                               (taguchi_allocator(), "initial_weights have 12 entries")):
        for call in (allocator.allocate, allocator.reallocate):
            with pytest.raises(ValueError, match=message):
                call(problem)
