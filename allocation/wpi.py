"""The weighted pseudoinverse, the paper's allocation rule.

With ``W = diag(w)``, ``w > 0``::

    tau = W^-1 A^T (A W^-1 A^T)^-1 b

is the minimiser of ``tau^T W tau`` subject to ``A tau = b`` (paper, Eq. 19). A larger
``w_i`` gives a smaller ``|tau_i|``; only ratios of weights matter. Bounds are ignored:
a result outside them is reported as ``Status.BOUNDS_VIOLATED``, never as a success.

Option ``saturate`` (``wpi`` and ``taguchi``; :func:`saturated_outcome`): None keeps the
rule bound-blind (the paper's); ``"clip"`` clips its ``tau`` to the bounds (PX4's
pseudoinverse with clipping); ``"redistribute"`` runs the cascaded generalized
inverse's rounds (:func:`allocation.realtime.cgi.redistribute`) with the same weights.
Both keep the bounds and report SATURATED when the demand is then missed.

Default weights (no vehicle is known here): the actuator set's
:attr:`~allocation.problem.ActuatorSet.tie_break_cost`, i.e. ``cost`` where it is
positive, ``1e-9 * max(cost)`` where it is zero, 1 everywhere if every cost is zero.
With ``W = diag(tie_break_cost)`` the rule is the unbounded minimiser of the problem's
own (tie-broken) cost. The paper's fixed matrix ``W_fixed`` of the UVMS is
:func:`models.paper.w_fixed` (the ``fixed`` baseline there).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from .base import Allocator, AllocatorTags, Outcome, demand_met, norms
from .problem import ActuatorSet, AllocationProblem
from .realtime.cgi import bounded_outcome, redistribute
from .result import Status


def validate_weights(weights, n: int, name: str = "weights") -> np.ndarray:
    """Return ``weights`` as a float array of shape ``(n,)`` or ``(k, n)``.

    Raises
    ------
    ValueError
        If the last axis is not ``n`` long, or an entry is not finite or not > 0.
    """
    array = np.asarray(weights, dtype=float)
    if array.ndim not in (1, 2) or array.shape[-1] != n:
        raise ValueError(f"{name} must have shape ({n},) or (k, {n}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    if np.any(array <= 0):
        raise ValueError(f"{name} must be > 0, got {array[array <= 0][:3]}")
    return array


#: The values of the ``saturate`` option of ``wpi`` and ``taguchi``.
SATURATE_MODES = (None, "clip", "redistribute")


def validate_saturate(saturate) -> str | None:
    """``saturate`` if it is one of :data:`SATURATE_MODES`, else ValueError naming it."""
    if saturate is not None and not (isinstance(saturate, str)
                                     and saturate in SATURATE_MODES):
        raise ValueError(f"saturate must be None, 'clip' or 'redistribute', got {saturate!r}")
    return saturate


def fixed_weights(weights) -> np.ndarray | None:
    """An allocator's ``weights`` option: None (the problem's own, :func:`weights_for`) or
    a positive finite ``(n,)`` array (:func:`validate_weights`). ValueError otherwise."""
    if weights is None:
        return None
    array = validate_weights(weights, np.size(weights))
    if array.ndim != 1:
        raise ValueError(f"weights must be one-dimensional, got shape {array.shape}")
    return array


def weights_for(weights: np.ndarray | None,
                problem: AllocationProblem | ActuatorSet) -> np.ndarray:
    """The diagonal weights used on ``problem``: the fixed ``weights`` (ValueError when
    their length is not the problem's ``n``), else its actuator set's ``tie_break_cost``."""
    actuators = problem.actuators if isinstance(problem, AllocationProblem) else problem
    if weights is not None:
        if weights.shape != (actuators.n,):
            raise ValueError(f"weights have {weights.size} entries, problem has "
                             f"{actuators.n} actuators")
        return weights
    return actuators.tie_break_cost


def weighted_pseudoinverse(A: np.ndarray, b: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Closed-form weighted pseudoinverse solution, batched over weight vectors.

    Parameters
    ----------
    A : ndarray, shape (m, n), full row rank
    b : ndarray, shape (m,)
    weights : ndarray, shape (n,) or (k, n), positive

    Returns
    -------
    ndarray, shape (n,) or (k, n)
        ``W^-1 A^T (A W^-1 A^T)^-1 b`` for each weight vector; one batched
        ``numpy.linalg.solve`` of ``k`` systems of size ``m`` (one LAPACK ``dposv``
        when ``k`` is absent).

    Raises
    ------
    numpy.linalg.LinAlgError
        If ``A W^-1 A^T`` is singular (rank-deficient ``A``); see
        :func:`weighted_pseudoinverse_lstsq` for that case.
    """
    if np.ndim(weights) == 1:
        # One system: LAPACK's Cholesky solve directly (the Gram matrix is symmetric
        # positive definite for full-row-rank A), a fifth of numpy.linalg.solve's overhead.
        inverse = 1.0 / weights
        _, multipliers, status = lapack.dposv((A * inverse).dot(A.T), b)
        if status != 0:
            raise np.linalg.LinAlgError(f"A W^-1 A^T is not positive definite (dposv {status})")
        return inverse * multipliers.dot(A)
    return PseudoinverseBatch(A, b)(weights)


class PseudoinverseBatch:
    """Weighted pseudoinverse solutions of one ``(A, b)`` for many weight vectors.

    The Gram matrices ``A W^-1 A^T = sum_i w_i^-1 a_i a_i^T`` of ``k`` weight vectors
    are one ``(k, n) @ (n, m*m)`` product with the columns' outer products, which are
    computed once here; then one batched ``numpy.linalg.solve``. Built once per
    ``(A, b)`` (a Taguchi determination evaluates 8 x 27 weight vectors on one).

    Parameters
    ----------
    A : ndarray, shape (m, n), full row rank
    b : ndarray, shape (m,)
    """

    def __init__(self, A: np.ndarray, b: np.ndarray) -> None:
        m, n = A.shape
        self.A = A
        self.b = b
        self._outer = (A[:, None, :] * A[None, :, :]).reshape(m * m, n).T.copy()
        self._rhs: dict[int, np.ndarray] = {}

    def __call__(self, weights: np.ndarray) -> np.ndarray:
        """``W^-1 A^T (A W^-1 A^T)^-1 b`` per row of ``weights`` (k, n) -> (k, n).

        Raises numpy.linalg.LinAlgError if a Gram matrix is singular.
        """
        inverse = 1.0 / weights
        return inverse * self.multipliers(inverse).dot(self.A)

    def multipliers(self, inverse: np.ndarray) -> np.ndarray:
        """``(A W^-1 A^T)^-1 b`` per row of the inverse weights ``inverse`` (k, n) -> (k, m)."""
        k = inverse.shape[0]
        m = self.b.shape[0]
        rhs = self._rhs.get(k)
        if rhs is None:
            rhs = self._rhs[k] = np.ascontiguousarray(np.broadcast_to(self.b[:, None], (k, m, 1)))
        gram = inverse.dot(self._outer).reshape(k, m, m)
        return np.linalg.solve(gram, rhs)[..., 0]


def weighted_pseudoinverse_lstsq(A: np.ndarray, b: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The same rule for any ``A``: ``W^-1/2 pinv(A W^-1/2) b``, for one ``(n,)`` weight.

    Equals :func:`weighted_pseudoinverse` for full-row-rank ``A``; otherwise the
    least-``tau^T W tau`` among the least-squares solutions of ``A tau = b``.
    """
    root = 1.0 / np.sqrt(weights)
    return root * np.linalg.lstsq(A * root, b, rcond=None)[0]


class WeightedPseudoinverse(Allocator):
    """``wpi``: the weighted pseudoinverse with a fixed diagonal weight.

    Parameters
    ----------
    weights : array_like, shape (n,), optional
        Positive, finite weights; they fix ``n``: :meth:`allocate` on a problem of
        another size raises ValueError. Default, per problem: its actuator set's
        ``tie_break_cost`` (``cost`` where positive, ``1e-9 * max(cost)`` where zero, 1
        if every cost is zero), so that the default rule is the unbounded optimum of the
        problem's own cost, whatever its size.

    saturate : {None, "clip", "redistribute"}, default None
        None: the rule as it is, bound-blind (the paper's). ``"clip"``: its ``tau``
        clipped to the bounds (PX4's pseudoinverse with clipping). ``"redistribute"``:
        the cascaded generalized inverse's rounds with these weights (the actuators
        that leave their bounds fixed there, the rest re-solved; ``cgi``). With either,
        the instance's ``tags.respects_bounds`` is True.

    Status: SUBOPTIMAL when the demand is met within the bounds (the rule proves no
    optimality under bounds); BOUNDS_VIOLATED when the demand is met but ``tau`` leaves
    the bounds (the rule does not see them; assigned by the base class); INFEASIBLE when
    ``b`` is outside the range of ``A`` (``tau`` is then the weighted least-squares
    solution, which may also leave the bounds). With ``saturate``: SUBOPTIMAL when the
    saturated ``tau`` still meets the demand, SATURATED otherwise (never INFEASIBLE:
    neither mode proves a demand unreachable); ``info`` adds ``saturate`` and
    ``rounds`` (pseudoinverse solves: 1 for ``"clip"``).

    Raises
    ------
    ValueError
        At construction, naming ``weights`` or ``saturate`` when not valid.
    """

    name = "wpi"
    tags = AllocatorTags(respects_bounds=False)

    def __init__(self, weights=None, saturate: str | None = None) -> None:
        self.weights = fixed_weights(weights)
        self.saturate = validate_saturate(saturate)
        if self.saturate is not None:  # per instance: this one keeps the bounds
            self.tags = AllocatorTags(respects_bounds=True)

    def _warm_up_actuators(self) -> int:
        return 5 if self.weights is None else self.weights.size

    def weights_for(self, problem: AllocationProblem | ActuatorSet) -> np.ndarray:
        """The weights used on ``problem`` (or on any problem of this actuator set).

        Raises
        ------
        ValueError
            If fixed ``weights`` were given with another length than the problem's ``n``.
        """
        return weights_for(self.weights, problem)

    def _validate(self, problem: AllocationProblem) -> None:
        self.weights_for(problem)

    def _solve(self, problem: AllocationProblem, warm_start: np.ndarray | None) -> Outcome:
        weights = self.weights_for(problem)
        info = {"solver": self.name, "weights": weights}
        if self.saturate is None:
            return pseudoinverse_outcome(problem, weights, info)
        return saturated_outcome(problem, weights, info, self.saturate)


def saturated_outcome(problem: AllocationProblem, weights: np.ndarray, info: dict,
                      saturate: str, tau: np.ndarray | None = None) -> Outcome:
    """The weighted pseudoinverse of ``weights`` kept within the bounds by ``saturate``:
    ``"clip"`` clips the rule's answer (:func:`pseudoinverse_outcome`'s; ``tau`` when the
    caller computed it), ``"redistribute"`` runs the cascaded generalized inverse's
    rounds (:func:`allocation.realtime.cgi.redistribute`). SUBOPTIMAL when the result
    meets the demand, SATURATED otherwise; ``info`` gains ``saturate`` and ``rounds``."""
    if saturate == "clip":
        tau = np.minimum(np.maximum(pseudoinverse_outcome(problem, weights, {}, tau).tau,
                                    problem.lower), problem.upper)
        rounds = 1
    else:
        tau, rounds = redistribute(problem, weights)
    info["saturate"] = saturate
    info["rounds"] = rounds
    return bounded_outcome(problem, tau, info)


def weighted_pseudoinverse_nullspace(A: np.ndarray, b: np.ndarray,
                                     weights: np.ndarray) -> np.ndarray:
    """The same rule by the null-space method, for one ``(n,)`` weight: robust to an
    ill-conditioned ``A`` and to weights many decades apart.

    ``tau = tau_0 + N z``: ``tau_0`` the minimum-norm least-squares solution of
    ``A tau = b`` and ``N`` an orthonormal basis of the null space of ``A`` (both from
    one SVD), ``z`` the minimiser of ``tau^T W tau``. ``A tau = A tau_0`` holds whatever
    the accuracy of ``z``, so the demand is met whenever ``b`` is in the range of ``A``,
    however the weights condition ``A W^-1 A^T``.
    """
    U, s, Vt = np.linalg.svd(A)
    rank = int(np.sum(s > s[0] * max(A.shape) * np.finfo(float).eps)) if s.size else 0
    tau = Vt[:rank].T @ ((U[:, :rank].T @ b) / s[:rank])
    null = Vt[rank:].T
    if null.shape[1]:
        weighted = null * weights[:, None]
        z = np.linalg.lstsq(null.T @ weighted, -(weighted.T @ tau), rcond=None)[0]
        tau = tau + null @ z
    return tau


def dead_held(problem: AllocationProblem) -> AllocationProblem:
    """``problem`` with its dead actuators (``lower == upper``) held: their columns of
    ``A`` zeroed and their effort moved into ``b``, so that the pseudoinverse rules
    (which would move them like any other) leave them at 0; :func:`restore_dead` puts
    their values back. ``problem`` itself when none is dead."""
    if not problem.any_fixed:
        return problem
    fixed = problem.fixed
    A = problem.A.copy()
    A[:, fixed] = 0.0
    return problem.updated(A, problem.b - problem.A[:, fixed] @ problem.lower[fixed])


def restore_dead(problem: AllocationProblem, tau: np.ndarray) -> np.ndarray:
    """``tau`` (from :func:`dead_held`'s problem) with the dead actuators at their value."""
    if problem.any_fixed:
        fixed = problem.fixed
        tau = tau.copy()
        tau[fixed] = problem.lower[fixed]
    return tau


def pseudoinverse_outcome(problem: AllocationProblem, weights: np.ndarray, info: dict,
                          tau: np.ndarray | None = None) -> Outcome:
    """The weighted pseudoinverse's answer to ``problem`` as an allocator outcome.

    Dead actuators are held at their value (:func:`dead_held`). The closed form (or
    ``tau``, when the caller already computed it) if it meets the demand; otherwise (a
    singular or ill-conditioned ``A W^-1 A^T``) the least-squares form, then, if that
    does not meet the demand either, the null-space form
    (:func:`weighted_pseudoinverse_nullspace`), which also tells whether the demand is
    reachable at all. Status SUBOPTIMAL when the demand is met (the base class turns it
    into BOUNDS_VIOLATED when ``tau`` leaves the bounds), INFEASIBLE when it is outside
    the range of ``A``.
    """
    live = dead_held(problem)
    # Relative to the demand only (the base class, given it, does not recompute it with
    # the efforts' scale: one matrix product less per step).
    tolerance = problem.demand_tolerance()
    try:
        if tau is None:
            tau = restore_dead(problem, weighted_pseudoinverse(live.A, live.b, weights))
        residual = problem.residual(tau)
        if residual > tolerance:  # then with the efforts' scale (ill-conditioned A)
            tolerance = problem.demand_tolerance(tau)
        if residual <= tolerance:
            return Outcome(tau, Status.SUBOPTIMAL, info, residual, demand_tolerance=tolerance)
    except np.linalg.LinAlgError:
        pass
    # The fallbacks on unit-norm columns (tau = x / |A_i|, weights w / |A_i|^2: the same
    # rule exactly), so that column scales many decades apart do not pass for rank loss.
    scale = norms(live.A)
    scale[scale == 0] = 1.0
    # Only ratios of weights matter: relative to the largest column, so that squares of
    # extreme column norms do not overflow.
    A_unit, w_unit = live.A / scale, weights / (scale / scale.max()) ** 2
    tau = restore_dead(problem, weighted_pseudoinverse_lstsq(A_unit, live.b, w_unit) / scale)
    residual = problem.residual(tau)
    if not demand_met(problem, residual, tau):
        other = restore_dead(
            problem, weighted_pseudoinverse_nullspace(A_unit, live.b, w_unit) / scale)
        other_residual = problem.residual(other)
        if other_residual < residual:
            tau, residual = other, other_residual
    status = Status.SUBOPTIMAL if demand_met(problem, residual, tau) else Status.INFEASIBLE
    return Outcome(tau, status, info, residual)
