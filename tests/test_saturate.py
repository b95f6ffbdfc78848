"""``saturate`` of ``wpi`` and ``taguchi``: None (bound-blind, unchanged), ``"clip"``
(PX4's pseudoinverse then clipping) and ``"redistribute"`` (the cascaded generalized
inverse's rounds on the same weights)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from allocation import AllocationProblem, AllocatorTags, Status, make_allocator
from allocation.realtime.cgi import redistribute
from allocation.testing.conformance import check_allocator
from allocation.testing.families import ALL_FAMILIES, draw_case
from allocation.testing.strategies import any_cases
from allocation.wpi import WeightedPseudoinverse
from benchmarks.problems import uvms_like_problems
from models.paper import fixed_allocator, taguchi_allocator, w_fixed
from taguchi import TaguchiAllocator

MODES = ("clip", "redistribute")
SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def _cases(seeds=range(6)):
    return [draw_case(family, np.random.default_rng(seed)).problem
            for family in ALL_FAMILIES for seed in seeds]


@pytest.mark.parametrize("name", ["wpi", "taguchi"])
def test_tags_are_per_instance(name):
    plain = make_allocator(name)
    assert not plain.tags.respects_bounds
    for mode in MODES:
        saturating = make_allocator(name, saturate=mode)
        assert saturating.tags.respects_bounds and saturating.saturate == mode
        assert saturating.tags.searching == plain.tags.searching
    # the class and a default instance stay bound-blind
    assert WeightedPseudoinverse.tags == AllocatorTags(respects_bounds=False)
    assert TaguchiAllocator.tags == AllocatorTags(searching=True, respects_bounds=False)
    assert not make_allocator(name, saturate=None).tags.respects_bounds


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", ["wpi", "taguchi"])
def test_saturating_modes_keep_the_bounds(name, mode):
    allocator = make_allocator(name, saturate=mode)
    statuses = set()
    for problem in _cases():
        for method in (allocator.allocate, allocator.reallocate):
            result = method(problem)
            statuses.add(result.status)
            assert problem.bound_violation(result.tau) == 0.0
            assert result.status in (Status.SUBOPTIMAL, Status.SATURATED)
            assert result.info["saturate"] == mode
    assert statuses == {Status.SUBOPTIMAL, Status.SATURATED}


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", ["wpi", "taguchi"])
def test_saturating_modes_conform(name, mode):
    check_allocator(lambda: make_allocator(name, saturate=mode), count=34, repeat_rtol=1e-9)


@given(any_cases())
@SETTINGS
def test_clip_is_the_bound_blind_answer_clipped(drawn):
    problem = drawn.case.problem
    blind = make_allocator("wpi").allocate(problem)
    clipped = make_allocator("wpi", saturate="clip").allocate(problem)
    assert np.array_equal(clipped.tau, np.clip(blind.tau, problem.lower, problem.upper))
    assert clipped.info["rounds"] == 1


@given(any_cases())
@SETTINGS
def test_redistribute_is_cgi_with_the_same_weights(drawn):
    problem = drawn.case.problem
    weights = np.random.default_rng(drawn.seed).uniform(0.5, 5.0, size=problem.n)
    ours = make_allocator("wpi", weights=weights, saturate="redistribute").allocate(problem)
    cgi = make_allocator("cgi", weights=weights).allocate(problem)
    assert np.array_equal(ours.tau, cgi.tau)
    assert ours.info["rounds"] == cgi.info["rounds"] and ours.status is cgi.status


def test_redistribute_meets_what_clip_misses():
    # One actuator of two saturates: clipping loses its excess, redistribution moves it.
    problem = AllocationProblem([[1.0, 1.0]], [3.0], [1.0, 4.0], [-2.0, -2.0], [2.0, 2.0])
    blind = make_allocator("wpi").allocate(problem)
    assert blind.status is Status.BOUNDS_VIOLATED and np.allclose(blind.tau, [2.4, 0.6])
    clipped = make_allocator("wpi", saturate="clip").allocate(problem)
    assert clipped.status is Status.SATURATED and np.allclose(clipped.tau, [2.0, 0.6])
    assert np.allclose(clipped.unmet, [0.4])
    moved = make_allocator("wpi", saturate="redistribute").allocate(problem)
    assert moved.status is Status.SUBOPTIMAL and np.allclose(moved.tau, [2.0, 1.0])
    assert moved.info["rounds"] == 2


def test_saturate_none_is_unchanged():
    # The default and saturate=None give the bound-blind rule bit for bit, info included.
    uvms = uvms_like_problems(20)
    pairs = [(make_allocator("wpi"), make_allocator("wpi", saturate=None), problem)
             for problem in _cases(range(3)) + uvms]
    pairs += [(fixed_allocator(), fixed_allocator(saturate=None), problem) for problem in uvms]
    for default, explicit, problem in pairs:
        first, second = default.allocate(problem), explicit.allocate(problem)
        assert np.array_equal(first.tau, second.tau)
        assert first.status is second.status
        assert "saturate" not in second.info and "rounds" not in second.info
    for problem in uvms_like_problems(10):
        blind = taguchi_allocator().allocate(problem)
        again = taguchi_allocator(saturate=None).allocate(problem)
        assert np.array_equal(blind.tau, again.tau)
        assert np.array_equal(blind.info["weights"], again.info["weights"])


def test_taguchi_saturates_its_determined_weights_in_allocate_and_reallocate():
    problems = uvms_like_problems(12, seed=3)
    for mode in MODES:
        blind = taguchi_allocator()
        saturating = taguchi_allocator(saturate=mode)
        assert saturating.tags.respects_bounds
        saw_a_difference = False
        for problem, following in zip(problems[::2], problems[1::2], strict=True):
            free = blind.allocate(problem)
            result = saturating.allocate(problem)
            # the search is the same: the same weights, then saturated
            weights = result.info["applied_weights"]
            assert np.array_equal(weights, free.info["applied_weights"])
            if mode == "clip":
                expected = np.clip(free.tau, problem.lower, problem.upper)
            else:
                expected = redistribute(problem, weights)[0]
            assert np.array_equal(result.tau, expected)
            saw_a_difference |= not np.array_equal(result.tau, free.tau)
            assert np.isclose(result.info["y"], result.tau[6:] @ result.tau[6:], rtol=1e-12)
            # reallocate reuses those weights on the next problem, saturated the same way
            reused = saturating.reallocate(following)
            assert reused.info["applied"] == "reused" and reused.info["saturate"] == mode
            blind_reuse = blind.reallocate(following)
            expected = np.clip(blind_reuse.tau, following.lower, following.upper) \
                if mode == "clip" else redistribute(following, weights)[0]
            assert np.array_equal(reused.tau, expected)
            assert following.bound_violation(reused.tau) == 0.0
        assert saw_a_difference  # these problems do push the paper's search out of bounds


def test_paper_allocators_forward_the_option():
    problem = uvms_like_problems(1, seed=5)[0]
    fixed = fixed_allocator(saturate="redistribute")
    assert fixed.tags.respects_bounds
    assert np.array_equal(fixed.allocate(problem).tau, redistribute(problem, w_fixed())[0])
    assert taguchi_allocator(saturate="clip").tags.respects_bounds


@pytest.mark.parametrize("bad", ["clamp", "CLIP", "", 1, True, ("clip",)])
@pytest.mark.parametrize("name", ["wpi", "taguchi", "fixed"])
def test_bad_saturate_raises_naming_the_option(name, bad):
    with pytest.raises(ValueError, match="saturate must be None, 'clip' or 'redistribute'"):
        if name == "fixed":
            fixed_allocator(saturate=bad)
        else:
            make_allocator(name, saturate=bad)
