"""One round of the Taguchi search compiled with numba: the ``numba`` engine.

The numpy engine (:meth:`taguchi.search.SearchPlan.determine`) spends most of a round
in the dispatch of a few dozen small numpy calls and of ``numpy.linalg.solve`` on 27
systems of size 4; this kernel does the same arithmetic in one compiled call per round:
per experiment the Gram matrix ``A W^-1 A^T``, its Cholesky factorisation and two
triangular solves, the efforts and ``y``; then the level sums of ``y^2`` and the update.
It is the same maths in another summation order, so its values agree with the numpy
engine's to round-off (the tests check traces and choices against both the numpy
engine and the plain looped reference), and the benchmark times both side by side.

Compiled on first use (a few seconds) and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def search_round(A: np.ndarray, b: np.ndarray, w: np.ndarray, d: np.ndarray,
                 signs: np.ndarray, choice_levels: np.ndarray, counted: np.ndarray,
                 step_sign: np.ndarray, d_factor: np.ndarray, tie_factor: float,
                 lower: np.ndarray, upper: np.ndarray, penalty: float, tau: np.ndarray,
                 y: np.ndarray,
                 means: np.ndarray, choice: np.ndarray, w_next: np.ndarray,
                 d_next: np.ndarray) -> bool:
    """One round in place; False if a Gram matrix is not positive definite.

    Parameters
    ----------
    A : (m, n); b : (m,); w, d : (n,) current weights and widths.
    signs : (runs, n) level sign of every run and variable (+1 I, 0 O, -1 D).
    choice_levels : (runs, n) int, the level of every run and variable as its position
        in the comparison order (0 = O, 1 = I, 2 = D: ties go to the first).
    counted : (n,) weights of ``y = counted @ tau**2``.
    step_sign, d_factor : (3,) per comparison position, the update of ``w`` and ``d``.
    tie_factor : a position beats an earlier one only if its sum is below this times the
        earlier one's (``1 - TIE_RTOL`` of :mod:`taguchi.search`).
    lower, upper : (n,) bounds, used only when ``penalty > 0``.
    tau : (runs, n), y : (runs,), means : (3, n), choice : (n,) int, w_next, d_next :
        (n,) outputs.
    """
    m, n = A.shape
    runs = signs.shape[0]
    inverse = np.empty(n)
    gram = np.empty((m, m))
    multipliers = np.empty(m)
    for r in range(runs):
        for i in range(n):
            inverse[i] = 1.0 / (w[i] + w[i] * d[i] * signs[r, i])
        for p in range(m):
            for q in range(p + 1):
                total = 0.0
                for i in range(n):
                    total += A[p, i] * A[q, i] * inverse[i]
                gram[p, q] = total
        for p in range(m):  # Cholesky, lower triangle in place
            total = gram[p, p]
            for k in range(p):
                total -= gram[p, k] * gram[p, k]
            if not total > 0.0:
                return False
            gram[p, p] = math.sqrt(total)
            for q in range(p + 1, m):
                total = gram[q, p]
                for k in range(p):
                    total -= gram[q, k] * gram[p, k]
                gram[q, p] = total / gram[p, p]
        for p in range(m):  # L z = b
            total = b[p]
            for k in range(p):
                total -= gram[p, k] * multipliers[k]
            multipliers[p] = total / gram[p, p]
        for p in range(m - 1, -1, -1):  # L^T lambda = z
            total = multipliers[p]
            for k in range(p + 1, m):
                total -= gram[k, p] * multipliers[k]
            multipliers[p] = total / gram[p, p]
        value = 0.0
        for i in range(n):
            total = 0.0
            for p in range(m):
                total += A[p, i] * multipliers[p]
            effort = inverse[i] * total
            tau[r, i] = effort
            value += counted[i] * effort * effort
            if penalty > 0.0:
                excess = max(effort - upper[i], lower[i] - effort, 0.0)
                value += penalty * excess * excess
        y[r] = value
    means[:, :] = 0.0
    for r in range(runs):
        square = y[r] * y[r]
        for i in range(n):
            means[choice_levels[r, i], i] += square
    for i in range(n):
        best = 0
        for level in range(1, 3):
            if means[level, i] < means[best, i] * tie_factor:
                best = level
        choice[i] = best
        w_next[i] = w[i] + w[i] * d[i] * step_sign[best]
        d_next[i] = d[i] * d_factor[best]
    return True


@njit(cache=True, error_model="numpy")
def search_rounds(A: np.ndarray, b: np.ndarray, signs: np.ndarray, choice_levels: np.ndarray,
                  counted: np.ndarray, step_sign: np.ndarray, d_factor: np.ndarray,
                  tie_factor: float, lower: np.ndarray, upper: np.ndarray, penalty: float,
                  weights: np.ndarray, widths: np.ndarray, choices: np.ndarray,
                  level_means: np.ndarray, best_y: np.ndarray, best_weights: np.ndarray,
                  best_tau: np.ndarray) -> bool:
    """Every round of a determination in one call (no deadline); False as
    :func:`search_round`.

    ``weights`` and ``widths`` (k + 1, n) hold the start in row 0 and receive the rest;
    ``choices`` (k, n), ``level_means`` (k, 3, n), ``best_y`` (k,); ``best_weights`` and
    ``best_tau`` (n,) receive the experiment of least ``y`` over all rounds.
    """
    n = weights.shape[1]
    runs = signs.shape[0]
    tau = np.empty((runs, n))
    y = np.empty(runs)
    best = np.inf
    for it in range(choices.shape[0]):
        w, d = weights[it], widths[it]
        if not search_round(A, b, w, d, signs, choice_levels, counted, step_sign, d_factor,
                            tie_factor, lower, upper, penalty, tau, y, level_means[it],
                            choices[it], weights[it + 1], widths[it + 1]):
            return False
        j = 0
        for r in range(1, runs):
            if y[r] < y[j]:
                j = r
        best_y[it] = y[j]
        if y[j] < best:
            best = y[j]
            for i in range(n):
                best_weights[i] = w[i] + w[i] * d[i] * signs[j, i]
                best_tau[i] = tau[j, i]
    return True
