"""The allocation problem every allocator solves.

    minimise    sum_i cost_i * tau_i**2
    subject to  A @ tau = b
                lower <= tau <= upper

``A`` is ``(m, n)`` (``m`` demanded generalized forces, ``n`` actuators), ``b`` is
``(m,)``, ``cost``, ``lower`` and ``upper`` are ``(n,)``. In the UVMS, ``A`` is the
transposed constraint Jacobian ``Gamma^T`` and ``b`` the controller's demand ``u``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


def _as_float_array(value, name: str, ndim: int) -> np.ndarray:
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be real, got complex values")
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array: {exc}") from None
    if array.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-dimensional, got shape {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class AllocationProblem:
    """One allocation problem, validated on construction and read-only afterwards.

    Parameters
    ----------
    A : array_like, shape (m, n)
        Map from actuator efforts to the demanded generalized forces. Finite.
    b : array_like, shape (m,)
        Demand (N, N m, mixed units as the rows of ``A``). Finite.
    cost : array_like, shape (n,)
        Non-negative, finite cost per actuator. Zeros are allowed (the paper gives
        the vehicle's components no cost); exact solvers then break ties as
        documented in :mod:`allocation.qp`.
    lower, upper : array_like, shape (n,), optional
        Bounds on ``tau``; ``-inf`` / ``+inf`` (the default) for none. NaN is refused.
    names : sequence of str, optional
        Unique actuator names, one per column of ``A``.

    Raises
    ------
    ValueError
        Naming the offending argument: wrong shape, NaN or inf where not allowed,
        negative cost, ``lower > upper``, duplicate or wrongly counted names.
    """

    A: np.ndarray
    b: np.ndarray
    cost: np.ndarray
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    names: tuple[str, ...] | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Built every control step: a few numpy reductions decide that all is well, and
        # the slower search for *what* is wrong runs only once one of them has failed.
        A = _as_float_array(self.A, "A", 2)
        m, n = A.shape
        if m == 0 or n == 0:
            raise ValueError(f"A must have at least one row and one column, got {A.shape}")
        b = _as_float_array(self.b, "b", 1)
        cost = _as_float_array(self.cost, "cost", 1)
        if b.shape != (m,):
            raise ValueError(f"b must have shape ({m},) to match A {A.shape}, got {b.shape}")
        if cost.shape != (n,):
            raise ValueError(f"cost must have shape ({n},) to match A {A.shape}, got {cost.shape}")
        # NaN and inf propagate into a sum (a finite sum that overflows only costs the
        # detailed check).
        if not math.isfinite(A.sum() + b.sum() + cost.sum()):
            for name, array in (("A", A), ("b", b), ("cost", cost)):
                if not np.isfinite(array).all():
                    raise ValueError(f"{name} must be finite (found NaN or inf)")
        if cost.min() < 0:
            raise ValueError(f"cost must be >= 0, negative at indices {np.flatnonzero(cost < 0)}")
        lower = self._bound(self.lower, "lower", n, -np.inf)
        upper = self._bound(self.upper, "upper", n, np.inf)
        # max/min return NaN if there is one, and NaN fails every comparison.
        if not (lower.max() < np.inf and upper.min() > -np.inf and (lower <= upper).all()):
            for name, array in (("lower", lower), ("upper", upper)):
                if np.isnan(array).any():
                    raise ValueError(f"{name} must not contain NaN (use +-inf for no bound)")
            if np.any(lower > upper):
                raise ValueError(
                    f"lower must be <= upper, violated at {np.flatnonzero(lower > upper)}")
            raise ValueError("lower may not be +inf and upper may not be -inf")
        names = self.names
        if isinstance(names, str):
            raise ValueError(f"names must be a sequence of strings, got the string {names!r}")
        if names is not None:
            names = tuple(str(item) for item in names)
            if len(names) != n:
                raise ValueError(f"names must have {n} entries, got {len(names)}")
            if len(set(names)) != n:
                raise ValueError(f"names must be unique, got {names}")
        for attribute, value in (("A", A), ("b", b), ("cost", cost), ("lower", lower),
                                 ("upper", upper), ("names", names)):
            object.__setattr__(self, attribute, value)

    @staticmethod
    def _bound(value, name: str, n: int, default: float) -> np.ndarray:
        if value is None:
            array = np.full(n, default)
            array.setflags(write=False)
            return array
        array = _as_float_array(value, name, 1)
        if array.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {array.shape}")
        return array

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
        """Whether any component of ``tau`` has a finite bound."""
        cached = self._cache.get("has_bounds")
        if cached is None:
            cached = bool(np.isfinite(self.lower).any() or np.isfinite(self.upper).any())
            self._cache["has_bounds"] = cached
        return cached

    def objective(self, tau: np.ndarray) -> float:
        """The unregularised cost ``sum_i cost_i * tau_i**2``."""
        return float(self.cost.dot(tau * tau))

    def residual(self, tau: np.ndarray) -> float:
        """``max |A tau - b|``, the equality residual."""
        return float(np.abs(self.A.dot(tau) - self.b).max())

    def bound_violation(self, tau: np.ndarray) -> float:
        """How far ``tau`` leaves ``[lower, upper]``: 0 inside, else the largest excess."""
        return max(0.0, float(np.maximum(self.lower - tau, tau - self.upper).max()))

    @property
    def demand_scale(self) -> float:
        """``max(1, max |b|)``: the scale of the demand tolerance."""
        cached = self._cache.get("demand_scale")
        if cached is None:
            cached = self._cache["demand_scale"] = max(1.0, float(np.abs(self.b).max()))
        return cached

    @property
    def bound_scale(self) -> float:
        """``max(1, largest finite |bound|)``: the scale of the bound tolerance."""
        cached = self._cache.get("bound_scale")
        if cached is None:
            bounds = np.concatenate([self.lower, self.upper])
            bounds = np.abs(bounds[np.isfinite(bounds)])
            cached = max(1.0, float(bounds.max())) if bounds.size else 1.0
            self._cache["bound_scale"] = cached
        return cached

    def with_demand(self, b: Sequence[float] | np.ndarray) -> AllocationProblem:
        """The same problem with another demand ``b`` (shape ``(m,)``)."""
        return self.updated(b=b)

    def updated(self, A: np.ndarray | None = None,
                b: Sequence[float] | np.ndarray | None = None) -> AllocationProblem:
        """This problem with ``A`` and/or ``b`` replaced, for the next control step.

        Cost, bounds and names are shared (they were validated once); only the new
        ``A`` (same shape) and ``b`` are checked, so this is several times cheaper than
        the constructor. Raises ValueError, naming the argument, as the constructor does.
        """
        new_A = self.A if A is None else _as_float_array(A, "A", 2)
        new_b = self.b if b is None else _as_float_array(b, "b", 1)
        if new_A.shape != self.A.shape:
            raise ValueError(f"A must keep shape {self.A.shape}, got {new_A.shape}")
        if new_b.shape != self.b.shape:
            raise ValueError(f"b must keep shape {self.b.shape}, got {new_b.shape}")
        if not math.isfinite(new_A.sum() + new_b.sum()):
            # A sum of finite entries can overflow: only a non-finite entry is an error.
            for name, array in (("A", new_A), ("b", new_b)):
                if not np.isfinite(array).all():
                    raise ValueError(f"{name} must be finite (found NaN or inf)")
        problem = object.__new__(AllocationProblem)
        for attribute, value in (("A", new_A), ("b", new_b), ("cost", self.cost),
                                 ("lower", self.lower), ("upper", self.upper),
                                 ("names", self.names), ("_cache", {})):
            object.__setattr__(problem, attribute, value)
        if "tie_break_cost" in self._cache:  # depends on the cost only
            problem._cache["tie_break_cost"] = self._cache["tie_break_cost"]
        if "bound_scale" in self._cache:
            problem._cache["bound_scale"] = self._cache["bound_scale"]
        return problem
