"""The result every allocator returns."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from .settings import BOUND_TOL

if TYPE_CHECKING:
    from .problem import AllocationProblem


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
    SATURATED
        Keeps the bounds but does not meet ``A tau = b``: the answer of a method that
        saturates (clipping, redistribution of saturated actuators, a relaxed demand
        as weighted least squares, a capped iteration count) without proving that the
        demand is unreachable or that its residual is the least. Send ``tau`` and
        treat the controller as saturated (anti-windup) on :attr:`Allocation.unmet`;
        :attr:`Allocation.at_lower` / :attr:`Allocation.at_upper` say which
        actuators limit it.
    INFEASIBLE
        The demand is unreachable within the bounds (proven); ``tau`` is the best
        effort of the problem's demand policy
        (:attr:`~allocation.problem.AllocationProblem.demand_policy`), inside the
        bounds: by default least ``||A tau - b||``, then least cost among those. Send
        ``tau`` and treat the controller as saturated (anti-windup):
        :attr:`Allocation.unmet` is the demand left, ``info["least_residual"]`` its
        largest entry.
    FAILED
        The solver failed; ``tau`` is the finite fallback named in
        ``info["fallback"]`` (within the bounds) and ``info["error"]`` says why. Send
        ``tau`` if nothing better is at hand, log the error.
    """

    OPTIMAL = "optimal"
    SUBOPTIMAL = "suboptimal"
    BOUNDS_VIOLATED = "bounds_violated"
    SATURATED = "saturated"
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
    problem : AllocationProblem or None
        The problem this allocates (read-only, shared, not copied): what
        :attr:`achieved`, :attr:`unmet`, :attr:`at_lower` and :attr:`at_upper` are
        computed from, on access, so that the control step pays for them only when it
        reads them.
    """

    tau: np.ndarray
    status: Status
    objective: float
    residual: float
    bound_violation: float
    solve_time: float
    info: dict[str, Any] = field(default_factory=dict)
    problem: AllocationProblem | None = field(default=None, repr=False, compare=False)

    def _problem(self) -> AllocationProblem:
        if self.problem is None:
            raise ValueError("this Allocation was made without its problem")
        return self.problem

    @property
    def achieved(self) -> np.ndarray:
        """``(m,)`` the demand produced, ``A tau`` (units of the rows of ``A``)."""
        return self._problem().A @ self.tau

    @property
    def unmet(self) -> np.ndarray:
        """``(m,)`` the demand left, ``b - A tau``: for anti-windup, the part of the
        controller's demand the actuators did not produce (about 0 on success)."""
        problem = self._problem()
        return problem.b - problem.A @ self.tau

    @property
    def at_lower(self) -> np.ndarray:
        """``(n,)`` bool: actuators on their lower bound (within the bound tolerance,
        ``1e-9`` of the largest finite bound); dead actuators are on both bounds."""
        problem = self._problem()
        return self.tau <= problem.lower + BOUND_TOL * problem.bound_scale

    @property
    def at_upper(self) -> np.ndarray:
        """``(n,)`` bool: actuators on their upper bound (as :attr:`at_lower`)."""
        problem = self._problem()
        return self.tau >= problem.upper - BOUND_TOL * problem.bound_scale

    @property
    def saturated(self) -> np.ndarray:
        """``(n,)`` bool: actuators on a bound, either side (:attr:`at_lower` or
        :attr:`at_upper`)."""
        return self.at_lower | self.at_upper

    @property
    def success(self) -> bool:
        """True for OPTIMAL and SUBOPTIMAL: the demand is met within the bounds."""
        return self.status in (Status.OPTIMAL, Status.SUBOPTIMAL)


def _slot_setters():
    setters = tuple(Allocation.__dict__[name].__set__ for name in Allocation.__slots__)
    order = tuple(field.name for field in fields(Allocation))
    if tuple(Allocation.__slots__) != order:  # the fast constructor relies on this order
        raise AssertionError(f"Allocation's slots {Allocation.__slots__} != fields {order}")
    return setters


(_set_tau, _set_status, _set_objective, _set_residual, _set_violation, _set_time,
 _set_info, _set_problem) = _slot_setters()
_new = object.__new__


def make_allocation(tau: np.ndarray, status: Status, objective: float, residual: float,
                    bound_violation: float, solve_time: float, info: dict[str, Any],
                    problem: AllocationProblem | None) -> Allocation:
    """``Allocation(tau, status, objective, residual, bound_violation, solve_time, info,
    problem)``, the same object, made twice as fast (the slots set directly rather than
    through the frozen dataclass's ``object.__setattr__`` per field): what
    :meth:`allocation.base.Allocator.allocate` returns every control step."""
    allocation = _new(Allocation)
    _set_tau(allocation, tau)
    _set_status(allocation, status)
    _set_objective(allocation, objective)
    _set_residual(allocation, residual)
    _set_violation(allocation, bound_violation)
    _set_time(allocation, solve_time)
    _set_info(allocation, info)
    _set_problem(allocation, problem)
    return allocation
