"""The paper's Taguchi search for the weighting matrix, vectorised (paper, Section 3).

One *determination* runs ``iterations`` rounds from a start ``w`` (the paper's
``W_fixed`` for its UVMS; the allocator's default is the problem's tie-break cost) and
widths ``d`` (the paper's 0.5 each). Each round:

1. Experiments: row ``N`` of the orthogonal array sets every variable ``i`` to a level
   of the current ``w_i`` (paper, Eq. 28). Symbols (0-based) 0 = I (``w(1+d)``),
   1 = O (``w``), 2 = D (``w(1-d)``); the paper's 1-based coding 1 = I, 2 = O, 3 = D is
   derived from its example (experiment 7, variable 4, level D: 614 -> 307).
2. ``tau_N = WPI(W_N) b`` for all runs at once: one
   :class:`allocation.wpi.PseudoinverseBatch` call (one Gram product, one batched solve).
3. ``y_N = sum_i c_i tau_N,i^2`` with a per-actuator vector ``c`` (the paper's Eq. 30:
   1 on its six joints, 0 elsewhere; the allocator's default: the problem's cost),
   optionally plus a penalty on bound excess (``limit_aware``, ours).
4. Sensitivity of level ``lv`` of variable ``i``, smaller-the-better S/N (Eq. 31-32):
   ``S = -10 log10(mean of y^2 over the runs at that level)``, the mean floored at the
   smallest normal float so that ``y = 0`` gives a finite S. The level sums of
   ``y^2`` of all variables come from one matrix product with a constant indicator
   matrix.
5. Best level I: ``w_i *= 1 + d_i`` (type L); D: ``w_i *= 1 - d_i`` (type S); O:
   ``d_i *= s_scale`` (type M), ``w_i`` kept. Ties go to O, then I, then D: a tie
   carries no evidence for moving. A tie is equal S within round-off: a level beats the
   one before it only if its mean ``y^2`` is below that one's by more than the relative
   :data:`TIE_RTOL` (1e-12). That covers every ``y`` being 0, and problems on which the
   weights cannot change ``tau`` (one actuator, or square ``A``), where the experiments'
   ``y`` differ only by round-off and the two engines would otherwise move on noise.
   Weights many decades apart (the allocator's default start when some costs are zero:
   1e-9 of the others) make ``A W^-1 A^T`` ill-conditioned; ``y`` is then accurate to
   about its condition number times 1e-16, and a near-tie below that may be settled
   differently by the two engines (their objectives still agree to that accuracy).

Because ``log10`` is monotonic, the choice in step 5 is the level of least mean
``y^2``; S itself is computed once per determination, for the trace.

**How many updates, 7 or 8.** Round 1 experiments around the start itself, so after
``k`` rounds the weights have had ``k`` updates and lie in
``w0 (1 - d0)^k .. w0 (1 + d0)^k``; the centre weights of round ``k`` have had only
``k - 1``. The paper states 8 rounds and reports extremes 0.781 = 100 * 0.5^7 and
19477 = 1140 * 1.5^7, which are 7-update values. Two readings fit: (a) what it
reports is the centre of its 8th round, i.e. the 8th round's update is not applied
(equivalently ``iterations=7`` here), or (b) all 8 updates are applied and the
extremes come from 7 moves one way followed by a type M. The traces support (a):
on the benchmark's 200 seeded problems (``uvms-bench taguchi``, seed 0) the paper mode
moves some joint weight up in all 8 rounds in 25 % of the determinations, reaching
1140 * 1.5^8 = 29217 (which the paper, over 1200 determinations, never reports),
while "7 moves up, then M" happens in 3 %; the largest 7-update joint weight there
is 19478, the paper's figure. The default here stays
the paper's stated 8 rounds with all 8 updates applied (``iterations=7`` gives
reading (a)'s weights).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from time import perf_counter

import numpy as np

from allocation.wpi import PseudoinverseBatch, weighted_pseudoinverse

from .arrays import basic_factors, three_level_array

#: Level multiplier sign per 0-based symbol: 0 = I (+d), 1 = O (0), 2 = D (-d).
SYMBOL_SIGN = np.array([1.0, 0.0, -1.0])
#: Update type per 0-based symbol of the best level.
SYMBOL_TYPE = np.array(["L", "M", "S"])
#: Order in which levels are compared, so that ties go to O, then I, then D.
_CHOICE_SYMBOL = np.array([1, 0, 2], dtype=np.int8)
_CHOICE_SIGN = SYMBOL_SIGN[_CHOICE_SYMBOL]
#: Relative tolerance of the level comparison: a level wins over an earlier one (order O,
#: I, D) only if its mean ``y^2`` is below ``(1 - TIE_RTOL)`` times that one's [chosen:
#: a thousand times double round-off, far below any difference the search acts on].
TIE_RTOL = 1e-12
_TIE_FACTOR = 1.0 - TIE_RTOL
#: The same tolerance on S (dB), for the plain reference: ``-10 log10(1 - TIE_RTOL)``.
SN_TIE_DB = -10.0 * math.log10(_TIE_FACTOR)
_TINY = np.finfo(float).tiny


@dataclass(frozen=True)
class Trace:
    """What one determination did, round by round (``k`` rounds, ``n`` variables).

    Attributes
    ----------
    weights : ndarray, shape (k + 1, n)
        Row 0 the start, row ``r`` the weights after ``r`` updates; row ``k`` is the
        determined weighting matrix diagonal (dimensionless, only ratios matter).
    d : ndarray, shape (k + 1, n)
        Search-range widths, same rows.
    levels : ndarray of int8, shape (k, n)
        Best level (0-based symbol: 0 = I, 1 = O, 2 = D) of every variable per round.
    sn : ndarray, shape (k, n, 3)
        Sensitivity S (dB) of every level, symbol order [I, O, D] on the last axis.
    best_y : ndarray, shape (k,)
        Least ``y`` among the round's experiments (the objective's unit, e.g. (N m)^2).
    best_weights : ndarray, shape (n,)
        Weights of the experiment of least ``y`` over all rounds.
    best_tau : ndarray, shape (n,)
        Its efforts ``WPI(best_weights) b``.
    """

    weights: np.ndarray
    d: np.ndarray
    levels: np.ndarray
    sn: np.ndarray
    best_y: np.ndarray
    best_weights: np.ndarray
    best_tau: np.ndarray

    @property
    def iterations(self) -> int:
        """Rounds completed."""
        return self.levels.shape[0]

    @property
    def types(self) -> np.ndarray:
        """Update type ``"L"``, ``"S"`` or ``"M"`` per round and variable, shape (k, n)."""
        return SYMBOL_TYPE[self.levels]


class SearchPlan:
    """The constants of the search for ``n`` variables on one orthogonal array.

    Built once (an allocator caches one per ``n``), so a determination does only the
    per-round arithmetic.

    Parameters
    ----------
    n : int
        Number of variables (actuators), at most the array's column count.
    array : str
        Orthogonal array name, e.g. ``"L27"``.
    s_scale : float
        Factor on ``d`` for type M, in (0, 1).

    Raises
    ------
    ValueError
        Naming ``array`` if it is unknown or has fewer than ``n`` columns.
    """

    def __init__(self, n: int, array: str = "L27", s_scale: float = 0.5) -> None:
        k = basic_factors(array)
        columns = (3**k - 1) // 2
        if not 1 <= n <= columns:
            raise ValueError(f"array {array} has {columns} columns, too few for {n} variables "
                             "(one per actuator); choose a larger array or array='auto'")
        self.n = n
        self.array_name = array
        self.s_scale = float(s_scale)
        self.array = three_level_array(k, n)
        runs = self.array.shape[0]
        #: (runs, n) level sign: experiment weights are ``w * (1 + d * signs)``.
        self.signs = SYMBOL_SIGN[self.array]
        # indicator[N, c * n + i] = 1 when run N has variable i at the level compared c-th
        # (order O, I, D), so ``(y**2) @ indicator`` is every level sum in one product.
        choice_of_symbol = np.argsort(_CHOICE_SYMBOL)
        onehot = np.zeros((runs, 3, n))
        onehot[np.arange(runs)[:, None], choice_of_symbol[self.array], np.arange(n)[None, :]] = 1.0
        self.indicator = onehot.reshape(runs, 3 * n)
        #: (runs, n) comparison position (0 = O, 1 = I, 2 = D) of every run's level.
        self.choice_levels = np.ascontiguousarray(choice_of_symbol[self.array], dtype=np.intp)
        self.runs_per_level = runs // 3
        self.step_sign = _CHOICE_SIGN
        self.d_factor = np.array([self.s_scale, 1.0, 1.0])

    def determine(self, A: np.ndarray, b: np.ndarray, w0: np.ndarray, d0: np.ndarray,
                  iterations: int, counted: np.ndarray, *,
                  lower: np.ndarray | None = None, upper: np.ndarray | None = None,
                  penalty: float = 0.0, deadline: float | None = None,
                  engine: str = "numpy") -> Trace:
        """Run one determination.

        Parameters
        ----------
        A : ndarray, shape (m, n), full row rank
        b : ndarray, shape (m,)
        w0 : ndarray, shape (n,)
            Start weights, positive.
        d0 : ndarray, shape (n,)
            Start widths, in (0, 1).
        iterations : int
            Rounds, at least 1.
        counted : ndarray, shape (n,)
            ``y = counted @ tau**2``: 1 on the counted actuators, 0 elsewhere (or costs).
        lower, upper : ndarray, shape (n,), optional
            Bounds for the penalty; used only when ``penalty > 0``.
        penalty : float
            ``y += penalty * sum(excess**2)``, excess = how far ``tau`` leaves
            ``[lower, upper]``; 0 is the paper's objective.
        deadline : float, optional
            Seconds after the call's start past which no further round starts; at
            least one round always runs.
        engine : {"numpy", "numba"}
            ``"numpy"``: the vectorised rounds below. ``"numba"``: each round one call
            of the compiled :func:`taguchi.kernel.search_round` (the same maths).

        Returns
        -------
        Trace

        Raises
        ------
        numpy.linalg.LinAlgError
            If ``A`` is rank deficient (singular ``A W^-1 A^T``).
        """
        start = perf_counter()
        if engine not in ("numpy", "numba"):
            raise ValueError(f"engine must be 'numpy' or 'numba', got {engine!r}")
        if engine == "numba":
            return self._determine_compiled(A, b, w0, d0, iterations, counted, lower, upper,
                                            penalty, deadline, start)
        n = self.n
        signs, indicator = self.signs, self.indicator
        step_sign, d_factor = self.step_sign, self.d_factor
        # Python lists, stacked once at the end: an append costs a tenth of a numpy
        # row assignment, and the loop body is a few dozen small numpy calls.
        weights, widths, choices, level_means, best_y = [w0], [d0], [], [], []
        w, d = w0, d0
        best = math.inf
        best_weights = best_tau = None
        penalised = penalty > 0.0
        batch = PseudoinverseBatch(A, b)  # the columns' outer products, once per determination
        for _ in range(iterations):
            # w + (w d) s rather than w (1 + d s): one (runs, n) operation fewer.
            step = w * d
            experiments = w + step * signs
            tau = batch(experiments)
            y = np.square(tau).dot(counted)
            if penalised:
                excess = np.maximum(tau - upper, lower - tau)
                np.maximum(excess, 0.0, out=excess)
                y += penalty * np.einsum("ij,ij->i", excess, excess)
            j = y.argmin()
            y_best = y[j]
            best_y.append(y_best)
            if y_best < best:
                best, best_weights, best_tau = y_best, experiments[j], tau[j]
            means = np.square(y).dot(indicator)
            level_means.append(means)
            choice = _choose(means.reshape(3, n))
            choices.append(choice)
            w = w + step * step_sign[choice]
            d = d * d_factor[choice]
            weights.append(w)
            widths.append(d)
            if deadline is not None and perf_counter() - start > deadline:
                break
        return self._trace(weights, widths, choices, level_means, best_y, best_weights,
                           best_tau)

    def _trace(self, weights, widths, choices, level_means, best_y, best_weights,
               best_tau) -> Trace:
        """A determination's :class:`Trace` from its per-round lists or arrays.

        Raises FloatingPointError if no experiment gave a finite ``y`` (overflow).
        """
        n = self.n
        done = len(choices)
        if best_weights is None or not np.isfinite(best_y).any():
            raise FloatingPointError("no experiment of the search gave a finite objective")
        weights, widths = np.asarray(weights), np.asarray(widths)
        choices, level_means = np.asarray(choices), np.asarray(level_means)
        best_y = np.asarray(best_y)
        # S/N of every level, floored against y = 0, back to symbol order [I, O, D].
        means = np.maximum(level_means / self.runs_per_level, _TINY).reshape(done, 3, n)
        sn = -10.0 * np.log10(means)[:, np.argsort(_CHOICE_SYMBOL)].transpose(0, 2, 1)
        return Trace(weights, widths, _CHOICE_SYMBOL[choices], sn, best_y,
                     best_weights.copy(), best_tau.copy())

    def _determine_compiled(self, A, b, w0, d0, iterations, counted, lower, upper, penalty,
                            deadline, start) -> Trace:
        from .kernel import search_round, search_rounds  # numba compiles on first use

        n, runs = self.n, self.signs.shape[0]
        A, b = np.ascontiguousarray(A, dtype=float), np.ascontiguousarray(b, dtype=float)
        counted = np.ascontiguousarray(counted, dtype=float)
        if penalty > 0.0:
            lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        else:
            lower = upper = np.zeros(n)
        weights, widths = np.empty((iterations + 1, n)), np.empty((iterations + 1, n))
        weights[0], widths[0] = w0, d0
        choices = np.empty((iterations, n), dtype=np.intp)
        level_means, best_y = np.empty((iterations, 3, n)), np.empty(iterations)
        best_weights, best_tau = np.empty(n), np.empty(n)
        constants = (self.signs, self.choice_levels, counted, self.step_sign, self.d_factor,
                     _TIE_FACTOR, lower, upper, float(penalty))
        done = iterations
        if deadline is None:  # every round in one compiled call
            ok = search_rounds(A, b, *constants, weights, widths, choices, level_means,
                               best_y, best_weights, best_tau)
        else:  # a call per round, so that the clock can be read between rounds
            tau, y, best, ok = np.empty((runs, n)), np.empty(runs), math.inf, True
            for it in range(iterations):
                w, d = weights[it], widths[it]
                ok = search_round(A, b, w, d, *constants, tau, y, level_means[it],
                                  choices[it], weights[it + 1], widths[it + 1])
                if not ok:
                    break
                j = int(y.argmin())
                best_y[it] = y[j]
                if y[j] < best:
                    best, best_weights[:], best_tau[:] = y[j], w + w * d * self.signs[j], tau[j]
                if perf_counter() - start > deadline:
                    done = it + 1
                    break
        if not ok:
            raise np.linalg.LinAlgError("A W^-1 A^T is not positive definite")
        return self._trace(weights[:done + 1], widths[:done + 1], choices[:done],
                           level_means[:done].reshape(done, -1), best_y[:done], best_weights,
                           best_tau)


def _choose(level_sums: np.ndarray) -> np.ndarray:
    """Best comparison position (0 = O, 1 = I, 2 = D) per variable from the (3, n) level
    sums of ``y^2``, ties within :data:`TIE_RTOL` to the earlier position."""
    best = level_sums[0]
    choice = np.zeros(best.shape[0], dtype=np.intp)
    for position in (1, 2):
        candidate = level_sums[position]
        better = candidate < best * _TIE_FACTOR
        choice[better] = position
        best = np.where(better, candidate, best)
    return choice


def determine_looped(A: np.ndarray, b: np.ndarray, w0, d0, iterations: int, counted,
                     array: str = "L27", s_scale: float = 0.5) -> np.ndarray:
    """The same search written plainly: one pseudoinverse call per experiment.

    The reference for tests and the benchmark's "216 single calls" side: Python loops
    over rounds, experiments, variables and levels, the S/N computed with ``log10`` as
    the paper writes it. Paper objective only, no deadline.

    Parameters
    ----------
    A : ndarray, shape (m, n)
    b : ndarray, shape (m,)
    w0, d0 : sequence of float, length n
        Start weights and widths.
    iterations : int
    counted : sequence of int
        Indices of the actuators whose squared efforts sum to ``y``.
    array : str
    s_scale : float

    Returns
    -------
    ndarray, shape (iterations + 1, n)
        The weights trace, as :attr:`Trace.weights`.
    """
    n = len(w0)
    table = three_level_array(basic_factors(array), n).tolist()
    w, d = [float(x) for x in w0], [float(x) for x in d0]
    trace = [list(w)]
    for _ in range(iterations):
        y = []
        for row in table:
            weights = np.array([w[i] * (1.0 + d[i] * float(SYMBOL_SIGN[row[i]]))
                                for i in range(n)])
            tau = weighted_pseudoinverse(A, b, weights)
            y.append(sum(float(tau[i]) ** 2 for i in counted))
        for i in range(n):
            best, best_sn = None, -math.inf
            for symbol in (1, 0, 2):  # O, I, D: ties (within SN_TIE_DB) keep the earlier
                squares = [y[r] ** 2 for r, row in enumerate(table) if row[i] == symbol]
                sn = -10.0 * math.log10(max(sum(squares) / len(squares), _TINY))
                if best is None or sn > best_sn + SN_TIE_DB:
                    best, best_sn = symbol, sn
            if best == 0:
                w[i] *= 1.0 + d[i]
            elif best == 2:
                w[i] *= 1.0 - d[i]
            else:
                d[i] *= s_scale
        trace.append(list(w))
    return np.array(trace)
