"""Torque allocation: one problem type, one result type, one allocator interface.

>>> from allocation import AllocationProblem, make_allocator
>>> problem = AllocationProblem(A=[[1.0, 1.0]], b=[2.0], cost=[1.0, 1.0])
>>> make_allocator("qp").allocate(problem).tau.round(6).tolist()
[1.0, 1.0]
"""

from .base import (
    Allocator,
    AllocatorTags,
    Outcome,
    SolverFailure,
    bounded_least_squares,
    fallback_tau,
    set_strict,
    strict_mode,
)
from .limits import fault_bounds, rate_limited_bounds
from .problem import ActuatorSet, AllocationProblem
from .registry import available_allocators, make_allocator, register_allocator
from .result import Allocation, Status
from .wpi import WeightedPseudoinverse, validate_weights, weighted_pseudoinverse

__all__ = [
    "ActuatorSet",
    "Allocation",
    "AllocationProblem",
    "Allocator",
    "AllocatorTags",
    "Outcome",
    "SolverFailure",
    "Status",
    "WeightedPseudoinverse",
    "available_allocators",
    "bounded_least_squares",
    "fallback_tau",
    "fault_bounds",
    "make_allocator",
    "rate_limited_bounds",
    "register_allocator",
    "set_strict",
    "strict_mode",
    "validate_weights",
    "weighted_pseudoinverse",
]
