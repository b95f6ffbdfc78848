"""Exact QP allocators: ``qp`` (native fast path) and ``qp:<backend>`` (qpsolvers)."""

from .formulation import row_reduced, tie_break_cost
from .native import FastQP
from .qpsolvers_backend import QpsolversAllocator, qpsolvers_backends

__all__ = ["FastQP", "QpsolversAllocator", "qpsolvers_backends", "row_reduced", "tie_break_cost"]
