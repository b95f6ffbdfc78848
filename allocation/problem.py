"""The allocation problem every allocator solves, split as a controller uses it.

    minimise    sum_i cost_i * tau_i**2
    subject to  A @ tau = b
                lower <= tau <= upper

* :class:`ActuatorSet`: what a controller sets once (names, ``cost``, box limits),
  validated once, read-only, with the scales every tolerance uses.
* :class:`AllocationProblem`: one control step: the actuator set plus ``A`` (``(m, n)``),
  ``b`` (``(m,)``) and, for faults and rate limits, per-step bounds (by default the
  set's). Making the next step's problem (:meth:`AllocationProblem.updated` or
  :meth:`ActuatorSet.problem`) validates only what changed.

``n`` actuators, ``m`` demanded generalized forces. In the UVMS ``A`` is the transposed
constraint Jacobian ``Gamma^T`` and ``b`` the controller's demand ``u``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from . import dense
from .settings import RESIDUAL_TOL, TIE_BREAK_WEIGHT

_FLOAT64 = np.dtype(np.float64)  # native float64 (an identity test: cheaper than ==)
_ndarray = np.ndarray


def _as_float_array(value, name: str, ndim: int) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype is _FLOAT64:
        array = value.copy()  # the per-step case: no conversion to check
    else:
        if np.iscomplexobj(value):
            raise ValueError(f"{name} must be real, got complex values")
        try:
            # C order always (as the copy above): compiled kernels take these arrays as
            # row-major without checking.
            array = np.array(value, dtype=float, order="C")
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be a numeric array: {exc}") from None
    if array.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-dimensional, got shape {array.shape}")
    array.setflags(write=False)
    return array


def _bound(value, name: str, n: int, default: float) -> np.ndarray:
    if value is None:
        array = np.full(n, default)
        array.setflags(write=False)
        return array
    array = _as_float_array(value, name, 1)
    if array.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {array.shape}")
    return array


def _validated_bounds(lower, upper, n: int) -> tuple[np.ndarray, np.ndarray]:
    lower = _bound(lower, "lower", n, -np.inf)
    upper = _bound(upper, "upper", n, np.inf)
    # One pass decides that all is well: upper - lower is NaN for a NaN bound and for
    # lower = upper = +-inf (+inf lower or -inf upper), negative where lower > upper, and
    # NaN fails the comparison. The search for *what* is wrong runs only after.
    if not (upper - lower).min() >= 0.0:
        for name, array in (("lower", lower), ("upper", upper)):
            if np.isnan(array).any():
                raise ValueError(f"{name} must not contain NaN (use +-inf for no bound)")
        if np.any(lower > upper):
            raise ValueError(f"lower must be <= upper, violated at {np.flatnonzero(lower > upper)}")
        raise ValueError("lower may not be +inf and upper may not be -inf")
    return lower, upper


def _bound_scale(lower: np.ndarray, upper: np.ndarray) -> float:
    bounds = np.abs(np.concatenate([lower, upper]))
    bounds = bounds[np.isfinite(bounds) & (bounds > 0)]
    return float(bounds.max()) if bounds.size else 1.0


class ActuatorSet:
    """The constants of an allocation: one entry per actuator, validated once.

    Parameters
    ----------
    cost : array_like, shape (n,)
        Non-negative, finite cost per actuator (``sum cost_i tau_i^2`` is minimised).
        Zeros are allowed (the paper gives the vehicle's components no cost): exact
        allocators then return, among the optima, the one of least squared zero-cost
        effort (:mod:`allocation.qp.formulation`).
    lower, upper : array_like, shape (n,), optional
        Box limits of ``tau`` (units of each actuator: N, N m, or a normalised
        command); ``-inf`` / ``+inf`` (the default) for none. ``lower == upper`` is a
        dead (fixed) actuator.
    names : sequence of str, optional
        Unique actuator names.

    Raises
    ------
    ValueError
        Naming the argument: wrong shape, NaN or inf where not allowed, negative cost,
        ``lower > upper``, duplicate or wrongly counted names.

    Attributes
    ----------
    n : int
    cost, lower, upper : ndarray, shape (n,), read-only
    names : tuple of str or None
    cost_scale : float
        ``max(cost)`` (0 when every cost is 0): the scale of the objective.
    bound_scale : float
        The largest finite non-zero ``|bound|`` (1 if there is none): the scale of the
        bound tolerance (no absolute floor, so that the tolerance means the same at
        every scale).
    has_bounds : bool
        Whether any bound is finite.
    fixed : ndarray of bool, shape (n,)
        Dead actuators, ``lower == upper``.
    any_fixed : bool
        Whether any actuator is dead.
    tie_break_cost : ndarray, shape (n,), read-only
        The strictly positive cost exact solvers minimise first: ``cost`` where it is
        positive, ``tie_break.relative_weight * max(cost)`` (1 if every cost is 0) where
        it is zero (:mod:`allocation.qp.formulation` says when a finer one is used).
    """

    __slots__ = ("any_fixed", "bound_scale", "cost", "cost_scale", "fixed", "has_bounds",
                 "lower", "n", "names", "tie_break_cost", "upper")

    def __init__(self, cost, lower=None, upper=None, names: Sequence[str] | None = None) -> None:
        cost = _as_float_array(cost, "cost", 1)
        n = cost.shape[0]
        if n == 0:
            raise ValueError("cost must have at least one entry (one per actuator)")
        if not math.isfinite(cost.sum()) and not np.isfinite(cost).all():
            raise ValueError("cost must be finite (found NaN or inf)")
        if cost.min() < 0:
            raise ValueError(f"cost must be >= 0, negative at indices {np.flatnonzero(cost < 0)}")
        lower, upper = _validated_bounds(lower, upper, n)
        if isinstance(names, str):
            raise ValueError(f"names must be a sequence of strings, got the string {names!r}")
        if names is not None:
            names = tuple(str(item) for item in names)
            if len(names) != n:
                raise ValueError(f"names must have {n} entries, got {len(names)}")
            if len(set(names)) != n:
                raise ValueError(f"names must be unique, got {names}")
        fixed = lower == upper
        fixed.setflags(write=False)
        top = float(cost.max())
        tie_break = np.where(cost > 0, cost, TIE_BREAK_WEIGHT * (top if top > 0 else 1.0))
        tie_break.setflags(write=False)
        for attribute, value in (("n", n), ("cost", cost), ("lower", lower), ("upper", upper),
                                 ("names", names), ("fixed", fixed),
                                 ("any_fixed", bool(fixed.any())),
                                 ("cost_scale", top), ("tie_break_cost", tie_break),
                                 ("bound_scale", _bound_scale(lower, upper)),
                                 ("has_bounds", bool(np.isfinite(lower).any()
                                                     or np.isfinite(upper).any()))):
            object.__setattr__(self, attribute, value)
        _load_kernels()  # here, with what a controller sets once: not in its first step

    def __setattr__(self, name, value):
        raise AttributeError(f"ActuatorSet is read-only (tried to set {name!r})")

    def __reduce__(self):
        # Read-only slots: pickle and copy rebuild through the constructor.
        return ActuatorSet, (self.cost, self.lower, self.upper, self.names)

    def problem(self, A, b, lower=None, upper=None, *,
                demand_policy: str = "least_residual",
                demand_weights=None) -> AllocationProblem:
        """The allocation problem of one step: these actuators, ``A`` ``(m, n)``, ``b``
        ``(m,)``, optional per-step bounds (default this set's) and what to give up
        when the demand is unreachable (see :class:`AllocationProblem`)."""
        return AllocationProblem(A, b, actuators=self, lower=lower, upper=upper,
                                 demand_policy=demand_policy, demand_weights=demand_weights)

    def __repr__(self) -> str:
        return f"ActuatorSet(n={self.n}, names={self.names})"


class AllocationProblem:
    """One allocation problem (one control step), validated on construction, read-only.

    Either ``AllocationProblem(A, b, cost, lower, upper, names)`` (a one-off problem:
    the actuator set is made from ``cost``, ``lower``, ``upper``, ``names``), or
    ``AllocationProblem(A, b, actuators=actuator_set, lower=..., upper=...)`` where
    ``lower`` / ``upper`` are per-step bounds (faults, rate limits; default the set's).

    Parameters
    ----------
    A : array_like, shape (m, n)
        Map from actuator efforts to the demanded generalized forces. Finite.
    b : array_like, shape (m,)
        Demand (units of the rows of ``A``). Finite.
    cost, lower, upper, names
        As :class:`ActuatorSet`; with ``actuators`` only ``lower`` and ``upper`` may be
        given (the step's bounds).
    actuators : ActuatorSet, optional
    demand_policy : {"least_residual", "direction"}
        What an exact allocator returns when the demand is unreachable within the bounds
        (status INFEASIBLE); a reachable demand is met either way.

        ``"least_residual"`` (default)
            Least ``||D (A tau - b)||_2`` within the bounds, ``D = diag(demand_weights)``
            (all ones by default), then least cost among those points: the weights say
            which demanded forces to keep first (QCAT's ``W_v``; e.g. the valve torque
            before the vehicle's position).
        ``"direction"``
            The demand's direction kept: ``A tau = alpha b`` with the largest ``alpha`` in
            ``[0, 1]`` that the bounds allow, then least cost among those points
            ("going slower in the right direction"). When not even ``alpha = 0`` is
            attainable (held actuators whose effort the others cannot cancel), the
            least residual instead.
    demand_weights : array_like, shape (m,), optional
        Positive finite weights of the demanded forces for ``"least_residual"``.

    Raises
    ------
    ValueError
        Naming the offending argument.
    """

    # Fields: A, b, actuators, lower, upper, demand_policy, demand_weights and the lazy
    # caches _bound_scale, _has_bounds, _demand_scale. In the instance's __dict__, not
    # __slots__: a controller's step (updated) copies its problem's dict in one C call,
    # 0.3 us against 0.9 for ten slot stores, and attribute reads cost the same.

    def __init__(self, A, b, cost=None, lower=None, upper=None,
                 names: Sequence[str] | None = None, *,
                 actuators: ActuatorSet | None = None,
                 demand_policy: str = "least_residual",
                 demand_weights=None) -> None:
        A = _as_float_array(A, "A", 2)
        m, n = A.shape
        if m == 0 or n == 0:
            raise ValueError(f"A must have at least one row and one column, got {A.shape}")
        if actuators is None:
            if cost is None:
                raise ValueError("cost is required (or give an ActuatorSet as actuators)")
            if np.shape(cost) != (n,) and np.ndim(cost) == 1:
                raise ValueError(f"cost must have shape ({n},) to match A {A.shape}, "
                                 f"got {np.shape(cost)}")
            actuators = ActuatorSet(cost, lower, upper, names)
            lower = upper = None
        elif not isinstance(actuators, ActuatorSet):
            raise ValueError(f"actuators must be an ActuatorSet, got {type(actuators).__name__}")
        elif cost is not None or names is not None:
            raise ValueError("with actuators, cost and names come from the ActuatorSet")
        if n != actuators.n:
            raise ValueError(f"A must have {actuators.n} columns (one per actuator), "
                             f"got shape {A.shape}")
        b = _as_float_array(b, "b", 1)
        if b.shape != (m,):
            raise ValueError(f"b must have shape ({m},) to match A {A.shape}, got {b.shape}")
        _check_finite(A, b)
        if demand_policy is _DEFAULT_POLICY and demand_weights is None:
            policy, weights = demand_policy, None  # the default: nothing to check
        else:
            policy, weights = _validated_policy(demand_policy, demand_weights, m)
        self._set(actuators, A, b, lower, upper, policy, weights)

    def _set(self, actuators: ActuatorSet, A: np.ndarray, b: np.ndarray, lower, upper,
             policy: str, weights: np.ndarray | None) -> None:
        if lower is None and upper is None:
            lower, upper = actuators.lower, actuators.upper
            bound_scale, has_bounds = actuators.bound_scale, actuators.has_bounds
        else:
            lower, upper = _validated_bounds(actuators.lower if lower is None else lower,
                                             actuators.upper if upper is None else upper,
                                             actuators.n)
            bound_scale = has_bounds = None
        self.__dict__.update(A=A, b=b, actuators=actuators, lower=lower, upper=upper,
                             demand_policy=policy, demand_weights=weights,
                             _bound_scale=bound_scale, _has_bounds=has_bounds,
                             _demand_scale=None)

    def __setattr__(self, name, value):
        raise AttributeError(f"AllocationProblem is read-only (tried to set {name!r})")

    def __reduce__(self):
        # Read-only slots: pickle and copy (a process pool's tasks) rebuild through the
        # constructor.
        return _rebuilt_problem, (self.actuators, self.A, self.b, self.lower, self.upper,
                                  self.demand_policy, self.demand_weights)

    # -- the actuator set's constants ----------------------------------------------------

    @property
    def cost(self) -> np.ndarray:
        """``(n,)`` cost per actuator (the actuator set's)."""
        return self.actuators.cost

    @property
    def names(self) -> tuple[str, ...] | None:
        """Actuator names (the actuator set's)."""
        return self.actuators.names

    @property
    def n(self) -> int:
        """Number of actuators (columns of ``A``)."""
        return self.A.shape[1]

    @property
    def m(self) -> int:
        """Number of demanded generalized forces (rows of ``A``)."""
        return self.A.shape[0]

    @property
    def has_bounds(self) -> bool:
        """Whether any component of ``tau`` has a finite bound this step."""
        if self._has_bounds is None:
            object.__setattr__(self, "_has_bounds", bool(np.isfinite(self.lower).any()
                                                         or np.isfinite(self.upper).any()))
        return self._has_bounds

    @property
    def any_fixed(self) -> bool:
        """Whether any actuator is held at one value this step."""
        if self.lower is self.actuators.lower and self.upper is self.actuators.upper:
            return self.actuators.any_fixed
        return bool(self.fixed.any())

    @property
    def fixed(self) -> np.ndarray:
        """``(n,)`` bool: actuators held at one value this step (``lower == upper``)."""
        if self.lower is self.actuators.lower and self.upper is self.actuators.upper:
            return self.actuators.fixed
        return self.lower == self.upper

    # -- measures of a tau ---------------------------------------------------------------

    def objective(self, tau: np.ndarray) -> float:
        """The unregularised cost ``sum_i cost_i * tau_i**2``."""
        return float(self.cost.dot(tau * tau))

    def residual(self, tau: np.ndarray) -> float:
        """``max |A tau - b|``, the equality residual."""
        return float(np.abs(self.A.dot(tau) - self.b).max())

    def weighted_residual(self, tau: np.ndarray) -> float:
        """``||D (A tau - b)||_2``, ``D = diag(demand_weights)`` (ones by default): what
        the ``least_residual`` policy minimises first."""
        miss = self.A.dot(tau) - self.b
        return float(np.linalg.norm(miss if self.demand_weights is None
                                    else self.demand_weights * miss))

    def bound_violation(self, tau: np.ndarray) -> float:
        """How far ``tau`` leaves ``[lower, upper]``: 0 inside, else the largest excess."""
        return max(0.0, float(np.maximum(self.lower - tau, tau - self.upper).max()))

    @property
    def demand_scale(self) -> float:
        """``max |b|``: with the efforts' own scale, the scale of the demand tolerance
        (:meth:`demand_tolerance`)."""
        if self._demand_scale is None:
            object.__setattr__(self, "_demand_scale", float(np.abs(self.b).max()))
        return self._demand_scale

    def demand_tolerance(self, tau: np.ndarray | None = None) -> float:
        """The residual ``max |A tau - b|`` up to which ``tau`` meets the demand.

        ``tolerance.residual`` (1e-8) times ``max(max |b|, max_p sum_i |A_pi tau_i|)``:
        relative to the demand and to the terms that sum to it (round-off grows with
        those), with no absolute floor, so that it means the same at every scale.
        """
        scale = self.demand_scale
        if tau is not None:
            scale = max(scale, float((np.abs(self.A) @ np.abs(tau)).max()))
        return RESIDUAL_TOL * scale

    @property
    def bound_scale(self) -> float:
        """The largest finite non-zero ``|bound|`` this step (1 if none): the scale of the
        bound tolerance."""
        if self._bound_scale is None:
            object.__setattr__(self, "_bound_scale", _bound_scale(self.lower, self.upper))
        return self._bound_scale

    # -- the next step -------------------------------------------------------------------

    def with_demand(self, b: Sequence[float] | np.ndarray) -> AllocationProblem:
        """The same problem with another demand ``b`` (shape ``(m,)``)."""
        return self.updated(b=b)

    def updated(self, A: np.ndarray | None = None,
                b: Sequence[float] | np.ndarray | None = None,
                lower: np.ndarray | None = None,
                upper: np.ndarray | None = None) -> AllocationProblem:
        """This problem with ``A``, ``b`` and/or this step's bounds replaced.

        The actuator set is shared (validated once); only the new ``A`` (same shape),
        ``b`` and bounds are checked, so this is several times cheaper than the
        constructor. Bounds not given are this problem's. Raises ValueError naming the
        argument, as the constructor does.
        """
        if (lower is None and upper is None and type(A) is _ndarray and type(b) is _ndarray
                and A.dtype is _FLOAT64 and b.dtype is _FLOAT64
                and A.shape == self.A.shape and b.shape == self.b.shape):
            # A controller's step, at Python's floor (about 2 us against 4 through the
            # general path below): fresh C-ordered read-only copies, the compiled
            # finiteness test, the fields copied in one call.
            A, b = A.copy(), b.copy()
            A.setflags(write=False)
            b.setflags(write=False)
            _check_finite(A, b)
            return self._with(A, b)
        new_A = self.A if A is None else _as_float_array(A, "A", 2)
        new_b = self.b if b is None else _as_float_array(b, "b", 1)
        if new_A.shape != self.A.shape:
            raise ValueError(f"A must keep shape {self.A.shape}, got {new_A.shape}")
        if new_b.shape != self.b.shape:
            raise ValueError(f"b must keep shape {self.b.shape}, got {new_b.shape}")
        if A is not None or b is not None:
            _check_finite(None if A is None else new_A, None if b is None else new_b)
        if lower is None and upper is None:
            # This problem's bounds, validated already, with what is known of them.
            return self._with(new_A, new_b)
        problem = _new(AllocationProblem)
        problem._set(self.actuators, new_A, new_b,
                         self.lower if lower is None else lower,
                         self.upper if upper is None else upper,
                         self.demand_policy, self.demand_weights)
        return problem

    def _with(self, A: np.ndarray, b: np.ndarray) -> AllocationProblem:
        """This problem with ``A`` and ``b`` (validated, read-only) in place of its own;
        the rest shared, and what is known of its bounds kept."""
        problem = _new(AllocationProblem)
        fields = problem.__dict__
        fields.update(self.__dict__)
        fields["A"], fields["b"], fields["_demand_scale"] = A, b, None
        return problem

    def with_policy(self, demand_policy: str = "least_residual",
                    demand_weights=None) -> AllocationProblem:
        """This problem with another demand policy (see the class docs)."""
        policy, weights = _validated_policy(demand_policy, demand_weights, self.m)
        problem = self.updated()
        object.__setattr__(problem, "demand_policy", policy)
        object.__setattr__(problem, "demand_weights", weights)
        return problem

    def __repr__(self) -> str:
        return f"AllocationProblem(m={self.m}, n={self.n})"


_new = object.__new__

#: What an unreachable demand gives up (see :class:`AllocationProblem`).
DEMAND_POLICIES = ("least_residual", "direction")
_DEFAULT_POLICY = DEMAND_POLICIES[0]


def _validated_policy(policy, weights, m: int) -> tuple[str, np.ndarray | None]:
    if policy not in DEMAND_POLICIES:
        raise ValueError(f"demand_policy must be one of {', '.join(DEMAND_POLICIES)}, "
                         f"got {policy!r}")
    if weights is None:
        return policy, None
    if policy != "least_residual":
        raise ValueError(f"demand_weights apply to demand_policy 'least_residual', "
                         f"not {policy!r}")
    weights = _as_float_array(weights, "demand_weights", 1)
    if weights.shape != (m,):
        raise ValueError(f"demand_weights must have shape ({m},), got {weights.shape}")
    if not np.all(np.isfinite(weights)):
        raise ValueError("demand_weights must be finite (found NaN or inf)")
    if np.any(weights <= 0):
        raise ValueError(f"demand_weights must be > 0, got {weights[weights <= 0][:3]}")
    return policy, weights


def all_finite(array: np.ndarray) -> bool:
    """Whether a float array has no NaN or inf, by one BLAS dot (cheaper than a
    reduction) with ``2^-600`` in every entry: finite entries of any size give a finite
    sum (each term at most ``2^424``: no overflow, no warning; products turn subnormal,
    and slow, only below ``2^-422``), a NaN or an inf does not (an inf stays inf; only
    ``inf`` beside ``-inf`` makes a NaN, with numpy's 'invalid' warning)."""
    return math.isfinite(_scaled_sum(array))


def _scaled_sum(array: np.ndarray) -> float:
    flat = array.ravel()
    scales = _TINY.get(flat.size)
    if scales is None:
        scales = _TINY.setdefault(flat.size, np.full(flat.size, 2.0 ** -600))
    return flat.dot(scales)


_TINY: dict[int, np.ndarray] = {}


_finite_pair = None  # dense.finite_pair, loaded: (A, b) of a step, C-ordered float64


def _load_kernels() -> None:
    global _finite_pair
    if _finite_pair is None:
        A, b = np.zeros((1, 1)), np.zeros(1)
        A.setflags(write=False)
        b.setflags(write=False)
        _finite_pair = dense.entry_point(dense.finite_pair, A, b)


def _check_finite(A: np.ndarray | None, b: np.ndarray | None) -> None:
    """Raise ValueError naming ``A`` or ``b`` if it holds a NaN or an inf. None: an array
    validated already (updated() checks only what it was given). Both given (C-ordered
    float64 of 2 and 1 dimensions, as _as_float_array and the copies of updated() make
    them): one compiled pass, 0.2 us; one alone: a scaled BLAS dot (all_finite)."""
    if A is not None and b is not None:
        if _finite_pair(A, b):
            return
    elif math.isfinite((0.0 if A is None else _scaled_sum(A))
                       + (0.0 if b is None else _scaled_sum(b))):
        return
    for name, array in (("A", A), ("b", b)):
        if array is not None and not all_finite(array):
            raise ValueError(f"{name} must be finite (found NaN or inf)")


def _rebuilt_problem(actuators: ActuatorSet, A, b, lower, upper, demand_policy,
                     demand_weights) -> AllocationProblem:
    """An :class:`AllocationProblem` from what its ``__reduce__`` keeps."""
    return actuators.problem(A, b, lower, upper, demand_policy=demand_policy,
                             demand_weights=demand_weights)
