"""The result every allocator returns."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class Status(enum.Enum):
    """How an allocation ended: a promise a controller can act on.

    Every status is checked by :meth:`allocation.base.Allocator.allocate` against the
    result itself (the demand residual and the bound excess, to the tolerances of
    ``data/defaults.toml``; an OPTIMAL or INFEASIBLE claim the allocator did not prove
    itself by the certificate and the bounded least squares), whatever the solver said.

    OPTIMAL
        Meets ``A tau = b`` and the bounds, and no ``tau`` that does is cheaper by more
        than 1e-6 (relative objective gap, with a floor of 1e-13 of the objective's
        natural scale): proven here by a duality-gap certificate. Send ``tau``.
    SUBOPTIMAL
        Meets ``A tau = b`` and the bounds; optimality is not proven (pseudoinverse
        methods within bounds, the Taguchi search, an exact solver whose result could
        not be certified: ``info["uncertified"]`` says why). Send ``tau``.
    BOUNDS_VIOLATED
        Meets ``A tau = b`` but leaves ``[lower, upper]`` by more than the tolerance
        (bound-blind methods: ``wpi``, ``taguchi``). Do not send ``tau`` unchanged:
        the actuators will saturate and the demand will not be met; clip it (and
        expect the demand error) or use a bound-respecting allocator.
    INFEASIBLE
        The demand is unreachable within the bounds; ``tau`` is the best effort
        (least ``||A tau - b||`` within bounds, then least cost among those), inside
        the bounds. Send ``tau`` and treat the controller as saturated (anti-windup):
        ``info["least_residual"]`` is the demand error left.
    FAILED
        The solver failed; ``tau`` is the finite fallback named in
        ``info["fallback"]`` (within the bounds) and ``info["error"]`` says why. Send
        ``tau`` if nothing better is at hand, log the error.
    """

    OPTIMAL = "optimal"
    SUBOPTIMAL = "suboptimal"
    BOUNDS_VIOLATED = "bounds_violated"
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
        """True for OPTIMAL and SUBOPTIMAL: the demand is met within the bounds."""
        return self.status in (Status.OPTIMAL, Status.SUBOPTIMAL)
