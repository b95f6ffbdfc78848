"""Rate limits and faults as per-step bounds (issue 9, items 4-5): the helpers, and every
registered allocator holding a failed actuator and keeping a slew limit."""

from __future__ import annotations

import doctest

import numpy as np
import pytest

import allocation.limits
from allocation import (
    ActuatorSet,
    Status,
    available_allocators,
    fault_bounds,
    make_allocator,
    rate_limited_bounds,
)


def test_doctests():
    assert doctest.testmod(allocation.limits).failed == 0


def test_rate_limit_intersects_the_box_and_holds_stranded_actuators():
    actuators = ActuatorSet(np.ones(4), [-1.0, -1.0, 0.0, -np.inf], [1.0, 1.0, 0.5, np.inf])
    previous = np.array([0.95, -0.5, 2.0, 100.0])  # the third lies outside its box
    lower, upper = rate_limited_bounds(actuators, previous, rate=[1.0, 10.0, 1.0, 5.0], dt=0.1)
    np.testing.assert_allclose(lower, [0.85, -1.0, 0.5, 99.5])
    np.testing.assert_allclose(upper, [1.0, 0.5, 0.5, 100.5])
    assert np.all(lower >= actuators.lower) and np.all(upper <= actuators.upper)
    unlimited = rate_limited_bounds(actuators, previous, rate=np.inf, dt=0.1)
    np.testing.assert_array_equal(unlimited[0], [-1.0, -1.0, 0.0, -np.inf])


@pytest.mark.parametrize("bad, match", [
    ({"rate": 0.0}, "rate"), ({"rate": [1.0, -1.0]}, "rate"), ({"dt": 0.0}, "dt"),
    ({"dt": float("nan")}, "dt"), ({"previous": [0.0, np.inf]}, "previous"),
    ({"previous": [0.0]}, "previous"),
])
def test_rate_limit_bad_input(bad, match):
    actuators = ActuatorSet([1.0, 1.0], -np.ones(2), np.ones(2))
    arguments = {"previous": [0.0, 0.0], "rate": 1.0, "dt": 0.1} | bad
    with pytest.raises(ValueError, match=match):
        rate_limited_bounds(actuators, **arguments)


@pytest.mark.parametrize("failed, match", [
    ({"nosuch": 0.0}, "unknown actuator"), ({5: 0.0}, "unknown actuator"),
    ({True: 0.0}, "unknown actuator"), ({"a": 3.0}, "outside its box"),
    ({"a": float("nan")}, "outside its box"),
])
def test_fault_bad_input(failed, match):
    actuators = ActuatorSet([1.0, 1.0], -np.ones(2), np.ones(2), names=["a", "b"])
    with pytest.raises(ValueError, match=match):
        fault_bounds(actuators, failed)


@pytest.mark.parametrize("name", [n for n in available_allocators()])
def test_every_allocator_holds_a_failed_actuator_and_keeps_a_slew_limit(name):
    rng = np.random.default_rng(4)
    A = rng.normal(size=(3, 7))
    actuators = ActuatorSet(np.r_[0.0, 0.0, np.ones(5)], -2 * np.ones(7), 2 * np.ones(7),
                            names=[f"u{i}" for i in range(7)])
    previous = rng.uniform(-1.0, 1.0, size=7)
    lower, upper = rate_limited_bounds(actuators, previous, rate=5.0, dt=0.1)
    lower, upper = fault_bounds(actuators, {"u0": 0.0, 3: 0.4}, lower, upper)
    inside = lower + rng.random(7) * (upper - lower)
    problem = actuators.problem(A, A @ inside, lower, upper)
    allocator = make_allocator(name)
    result = allocator.allocate(problem)
    if allocator.tags.respects_bounds or result.success:
        assert result.tau[0] == 0.0 and result.tau[3] == pytest.approx(0.4, abs=1e-12)
        assert np.all(result.tau >= lower - 1e-9) and np.all(result.tau <= upper + 1e-9)
    if allocator.tags.exact:
        assert result.status is Status.OPTIMAL, result.info
    assert result.status is not Status.FAILED, result.info
