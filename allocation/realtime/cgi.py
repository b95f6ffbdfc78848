"""``cgi``: the cascaded generalized inverse (the redistributed pseudoinverse).

With ``W = diag(w)``, ``w > 0`` (default the problem's ``tie_break_cost``, as ``wpi``)::

    round 1:  tau = W^-1 A^T (A W^-1 A^T)^-1 b                 (the weighted pseudoinverse)
    round k:  every actuator that left [lower, upper] is fixed at the bound it crossed;
              the free ones get the weighted pseudoinverse of the demand they are left,
              b - A_fixed tau_fixed, on their own columns

until a round leaves every free actuator within its bounds or none is free. An actuator
once fixed stays fixed, so there are at most ``n`` rounds (one pseudoinverse each).
Dead actuators (``lower == upper``) are held from the start. Round 1 is ``wpi``'s answer
with the same weights, so ``cgi`` is ``wpi`` bit for bit when no bound is hit. When the
free columns cannot produce what is left (they have lost rank), a round takes the
least-squares solution of least ``tau^T W tau`` (``wpi``'s unit-column forms), weighted
by the problem's ``demand_weights`` (QCAT's ``W_v``) when it has them.

The method of QCAT 1.2's ``cgi_alloc.m`` (Härkegård) with ``u_d = 0``, written here anew:
the rounds are :func:`redistribute` (vectorised numpy over the actuators, a loop over the
rounds; each round's closed form one compiled call, :func:`closed_form`), which ``wpi``
and ``taguchi`` reuse for their ``saturate="redistribute"`` option. It keeps the bounds
always; it meets the demand when the last round's free actuators can produce what is
left (status SUBOPTIMAL), otherwise it says SATURATED (it does not prove the demand
unreachable: a redistribution can fix an actuator that the optimum would have kept
free). Not exact: no optimality is claimed even when the demand is met.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .. import dense
from .. import wpi as _wpi  # wpi imports this module: its functions are read at call time
from ..base import Allocator, AllocatorTags, Outcome, norms
from ..dense import cholesky_in_place, cholesky_solve, measures, residual_and_scale
from ..problem import ActuatorSet, AllocationProblem
from ..result import Status
from ..settings import RESIDUAL_TOL

# The kernels here call allocation.dense's: recompiled when it changes (dense's docs).
_SOURCES = dense.fingerprint(dense)


@njit(cache=True)
def _built_with() -> int:
    return _SOURCES


freshness = dense.Freshness(__name__, _built_with, _SOURCES)


def bounded_outcome(problem: AllocationProblem, tau: np.ndarray, info: dict) -> Outcome:
    """The outcome of a bound-keeping method that may miss the demand: SUBOPTIMAL when
    ``tau`` meets it (to the demand tolerance), SATURATED otherwise (never OPTIMAL or
    INFEASIBLE: such methods prove neither); residual, tolerance, bound violation and
    objective (:func:`measures`) handed to the base class, which checks the status
    against them."""
    residual, scale, violation, objective = measures(problem.A, problem.b, problem.cost,
                                                     problem.lower, problem.upper, tau)
    tolerance = RESIDUAL_TOL * scale
    status = Status.SUBOPTIMAL if residual <= tolerance else Status.SATURATED
    return Outcome(tau, status, info, residual, violation, objective, tolerance)


@njit(cache=True, error_model="numpy")
def closed_form(A: np.ndarray, r: np.ndarray, inverse: np.ndarray,
                tolerance: float) -> tuple[np.ndarray, bool]:
    """``W^-1 A^T (A W^-1 A^T)^-1 r`` on the columns with ``inverse > 0`` (``inverse`` =
    ``1 / w`` there, 0 on the fixed actuators, whose entries come back 0), by one Cholesky
    factorisation of size ``m``; ``ok`` False when the Gram matrix is not positive
    definite or the result misses ``r`` by more than ``tolerance`` times ``max(max |r|,
    max_p sum_i |A_pi x_i|)`` (the demand tolerance's rule)."""
    m, n = A.shape
    x = np.zeros(n)
    G = np.empty((m, m))
    for k in range(m):
        for j in range(k + 1):
            s = 0.0
            for i in range(n):
                if inverse[i] > 0.0:
                    s += A[k, i] * inverse[i] * A[j, i]
            G[k, j] = s
    if not cholesky_in_place(G, m, 0.0):
        return x, False
    y = np.empty(m)
    cholesky_solve(G, r, y, m)
    for i in range(n):
        if inverse[i] > 0.0:
            s = 0.0
            for k in range(m):
                s += A[k, i] * y[k]
            x[i] = inverse[i] * s
    worst, scale = residual_and_scale(A, r, x)
    return x, worst <= tolerance * scale


def _free_solve(A: np.ndarray, r: np.ndarray, inverse: np.ndarray,
                demand_weights: np.ndarray | None) -> np.ndarray:
    """The weighted pseudoinverse of ``r`` on the free columns (``inverse > 0``): the
    closed form (:func:`closed_form`) when it reproduces ``r`` to the demand tolerance;
    otherwise (free columns of lower rank, or an ill-conditioned Gram matrix) ``wpi``'s
    robust forms on the free columns (:func:`_least_squares_rule`)."""
    if not freshness.done:
        freshness.ensure()
    x, ok = closed_form(A, r, inverse, RESIDUAL_TOL)
    if ok:
        return x
    return _least_squares_rule(A, r, inverse, demand_weights)


def _least_squares_rule(A: np.ndarray, r: np.ndarray, inverse: np.ndarray,
                        demand_weights: np.ndarray | None) -> np.ndarray:
    """The least ``tau^T W tau`` among the least-squares solutions of ``D A_f tau_f =
    D r`` on the free columns (``inverse > 0``; ``D`` the demand weights, ones when
    None), as ``wpi`` computes it when its closed form fails: on unit-norm columns, the
    least-squares form, then the null-space form if that misses what is reachable."""
    free = inverse > 0
    rows, rhs = (A, r) if demand_weights is None else \
        (A * demand_weights[:, None], r * demand_weights)
    sub = rows[:, free]
    scale = norms(sub)
    scale[scale == 0] = 1.0
    unit = sub / scale
    weights = (1.0 / inverse[free]) / (scale / scale.max()) ** 2
    x = np.zeros(A.shape[1])
    x[free] = _wpi.weighted_pseudoinverse_lstsq(unit, rhs, weights) / scale
    miss = float(np.abs(rows.dot(x) - rhs).max())
    if miss > RESIDUAL_TOL * max(float(np.abs(rhs).max()),
                                 float((np.abs(rows).dot(np.abs(x))).max())):
        other = np.zeros(A.shape[1])
        other[free] = _wpi.weighted_pseudoinverse_nullspace(unit, rhs, weights) / scale
        if float(np.abs(rows.dot(other) - rhs).max()) < miss:
            x = other
    return x


def redistribute(problem: AllocationProblem, weights: np.ndarray) -> tuple[np.ndarray, int]:
    """The cascaded generalized inverse's rounds (module docs) on ``problem`` with the
    diagonal weights ``weights`` (``(n,)``, positive).

    Round 1 is ``wpi``'s answer with these weights
    (:func:`~allocation.wpi.pseudoinverse_outcome`, dead actuators held) unless the
    problem has ``demand_weights``, which then weigh the least-squares rounds (a demand
    the free columns cannot produce) from the first.

    Parameters
    ----------
    problem : AllocationProblem
        Read only.
    weights : ndarray, shape (n,)
        Positive, finite (not checked here: the allocators validate them).

    Returns
    -------
    tau : ndarray, shape (n,)
        Within ``[lower, upper]`` exactly (clipped entries sit on their bound, dead ones
        at their value).
    rounds : int
        Pseudoinverse solves, ``1 <= rounds <= n`` (0 when every actuator is dead).
    """
    A, b, lower, upper = problem.A, problem.b, problem.lower, problem.upper
    inverse = 1.0 / weights
    free = np.ones(problem.n, dtype=bool)
    if problem.any_fixed:
        free = ~problem.fixed
        inverse[~free] = 0.0
        if not free.any():
            return lower.copy(), 0
    rounds = 1
    if problem.demand_weights is None:
        candidate = _wpi.pseudoinverse_outcome(problem, weights, {}).tau
    else:
        held = np.where(free, 0.0, lower)
        candidate = held + _free_solve(A, b - A.dot(held), inverse, problem.demand_weights)
    while True:
        tau = np.minimum(np.maximum(candidate, lower), upper)
        out = tau != candidate
        if not out.any():
            return tau, rounds
        free &= ~out
        if not free.any():
            return tau, rounds
        inverse[out] = 0.0
        rounds += 1
        held = np.where(free, 0.0, tau)
        candidate = held + _free_solve(A, b - A.dot(held), inverse, problem.demand_weights)


class CascadedGeneralizedInverse(Allocator):
    """``cgi``: the cascaded generalized inverse / redistributed pseudoinverse (module docs).

    Parameters
    ----------
    weights : array_like, shape (n,), optional
        Positive, finite diagonal of ``W``; they fix ``n`` (:meth:`allocate` on a problem
        of another size raises ValueError). Default, per problem: its actuator set's
        ``tie_break_cost`` (as ``wpi``: round 1 is then the unbounded optimum of the
        problem's own cost).

    Status: SUBOPTIMAL when the demand is met, SATURATED otherwise (bounds always kept);
    ``info``: ``solver``, ``weights``, ``rounds`` (pseudoinverse solves, at most ``n``).
    """

    name = "cgi"
    tags = AllocatorTags(exact=False, respects_bounds=True)

    def __init__(self, weights=None) -> None:
        self.weights = _wpi.fixed_weights(weights)

    def _warm_up_actuators(self) -> int:
        return 5 if self.weights is None else self.weights.size

    def weights_for(self, problem: AllocationProblem | ActuatorSet) -> np.ndarray:
        """The weights used on ``problem`` (ValueError if fixed ``weights`` do not fit)."""
        return _wpi.weights_for(self.weights, problem)

    def _validate(self, problem: AllocationProblem) -> None:
        self.weights_for(problem)

    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        weights = self.weights_for(problem)
        tau, rounds = redistribute(problem, weights)
        return bounded_outcome(problem, tau,
                                 {"solver": self.name, "weights": weights, "rounds": rounds})

