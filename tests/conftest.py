"""Shared test helpers: random allocation problems and an independent KKT check."""

from __future__ import annotations

import os

import numpy as np
from hypothesis import settings
from hypothesis import strategies as st

from allocation import AllocationProblem, set_strict

# Strict mode: a programming error inside an allocator fails the test instead of
# becoming status FAILED (allocation.base).
set_strict(True)

# Every run replays the same examples (the README's test command and `.ci/run` alike), so
# that a red run means a change broke something. UVMS_HYPOTHESIS_EXPLORE=1 explores new
# random examples instead: how new hard cases are found (a random draw has found, e.g.,
# column_scales 1435497, on which no exact allocator certifies the optimum: an honest
# SUBOPTIMAL everywhere, which the property test then reports).
settings.register_profile("replay", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile("explore" if os.environ.get("UVMS_HYPOTHESIS_EXPLORE") else "replay")


@st.composite
def feasible_problems(draw, max_n: int = 12, zero_costs: bool = True,
                      rank_deficient: bool = True, bounded: bool = True) -> AllocationProblem:
    """Problems with a known feasible point: ``b = A tau0`` with ``tau0`` inside the bounds.

    Bounds are drawn close to ``tau0`` so that many optima have active bounds; costs may
    have zeros; ``A`` may repeat a combination of its rows (rank-deficient).
    """
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.integers(3, max_n))
    m = draw(st.integers(1, min(n - 1, 5)))
    A = rng.normal(size=(m, n))
    if rank_deficient and m >= 2 and draw(st.booleans()):
        A[-1] = A[0] - 0.5 * A[1]
    cost = rng.uniform(0.1, 3.0, size=n)
    if zero_costs:
        cost[rng.random(n) < 0.3] = 0.0
    tau0 = rng.normal(scale=2.0, size=n)
    if bounded:
        margin = rng.uniform(0.0, 1.0, size=(2, n)) * np.abs(tau0) + 0.05
        lower, upper = tau0 - margin[0], tau0 + margin[1]
        free = rng.random(n) < 0.2
        lower[free], upper[free] = -np.inf, np.inf
    else:
        lower = upper = None
    return AllocationProblem(A, A @ tau0, cost, lower, upper)


def kkt_violation(problem: AllocationProblem, tau: np.ndarray, active_tol: float = 1e-7) -> dict:
    """How far ``tau`` is from satisfying the KKT conditions of the *unregularised* QP.

    Stationarity ``2 C tau + A^T lam + mu_upper - mu_lower = 0`` with ``mu >= 0`` only
    on bounds that ``tau`` touches (complementarity): the multipliers are fitted by
    least squares here, independently of any solver's duals.
    """
    n = problem.n
    scale = max(1.0, float(np.max(np.abs(tau))))
    at_lower = np.flatnonzero(tau <= problem.lower + active_tol * scale)
    at_upper = np.flatnonzero(tau >= problem.upper - active_tol * scale)
    gradient = 2.0 * problem.cost * tau
    columns = [problem.A.T]
    if at_upper.size:
        columns.append(np.eye(n)[:, at_upper])
    if at_lower.size:
        columns.append(-np.eye(n)[:, at_lower])
    M = np.hstack(columns)
    multipliers = np.linalg.lstsq(M, -gradient, rcond=None)[0]
    bound_multipliers = multipliers[problem.m:]
    gradient_scale = max(1.0, float(np.max(np.abs(gradient))))
    return {
        "stationarity": float(np.max(np.abs(M @ multipliers + gradient))) / gradient_scale,
        "dual_sign": float(max(0.0, -bound_multipliers.min())) / gradient_scale
        if bound_multipliers.size else 0.0,
        "primal": max(problem.residual(tau) / problem.demand_scale,
                      problem.bound_violation(tau) / problem.bound_scale),
    }
