"""The result every allocator returns."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class Status(enum.Enum):
    """How an allocation ended.

    OPTIMAL
        Meets ``A tau = b`` and the bounds, and optimality is proven by the solver.
    SUBOPTIMAL
        Meets ``A tau = b`` but optimality is not proven (pseudoinverse methods, the
        Taguchi search). Bounds may be broken: see ``bound_violation``.
    INFEASIBLE
        The demand is unreachable within the bounds; ``tau`` is the best effort
        (least ``||A tau - b||`` within bounds, then least cost among those).
    FAILED
        The solver failed or raised; ``tau`` is the documented finite fallback
        (see :func:`allocation.base.fallback_tau`) and ``info["error"]`` says why.
    """

    OPTIMAL = "optimal"
    SUBOPTIMAL = "suboptimal"
    INFEASIBLE = "infeasible"
    FAILED = "failed"


@dataclass(frozen=True, slots=True)
class Allocation:
    """One allocation.

    Attributes
    ----------
    tau : ndarray, shape (n,)
        Actuator efforts, always finite.
    status : Status
    objective : float
        ``sum_i cost_i * tau_i**2``, unregularised, whatever tie-break the solver used.
    residual : float
        ``max |A tau - b|``.
    bound_violation : float
        Largest excess of ``tau`` over ``[lower, upper]``; 0 inside.
    solve_time : float
        Wall-clock seconds of the whole ``allocate`` call.
    info : dict
        Solver details: ``solver``, ``iterations``, ``weights``, ``fallback``, ``error``...
    """

    tau: np.ndarray
    status: Status
    objective: float
    residual: float
    bound_violation: float
    solve_time: float
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """True for OPTIMAL and SUBOPTIMAL: the demand is met."""
        return self.status in (Status.OPTIMAL, Status.SUBOPTIMAL)
