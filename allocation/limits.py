"""Per-step bounds a controller derives from its actuator set: rate limits and faults.

Both return a step's ``(lower, upper)`` for :meth:`ActuatorSet.problem
<allocation.problem.ActuatorSet.problem>` or :meth:`AllocationProblem.updated
<allocation.problem.AllocationProblem.updated>`; the actuator set itself (names, cost,
box) is never changed, so every allocator sees a fault or a slew limit the same way: as
the bounds of that step (a dead actuator is ``lower == upper``, which every allocator
holds: the exact ones move it into the demand, the pseudoinverse methods fix its
column).

>>> import numpy as np
>>> from allocation import ActuatorSet
>>> actuators = ActuatorSet([1.0, 1.0, 0.0], -np.ones(3), np.ones(3), ["a", "b", "c"])
>>> lower, upper = rate_limited_bounds(actuators, previous=[0.9, 0.0, 0.0],
...                                    rate=[2.0, 2.0, 2.0], dt=0.1)
>>> lower.tolist(), upper.tolist()
([0.7, -0.2, -0.2], [1.0, 0.2, 0.2])
>>> lower, upper = fault_bounds(actuators, {"c": 0.0}, lower, upper)   # "c" dead at 0
>>> lower.tolist(), upper.tolist()
([0.7, -0.2, 0.0], [1.0, 0.2, 0.0])
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .problem import ActuatorSet


def _vector(value, n: int, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(n, float(array))
    if array.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},) or be a scalar, got {array.shape}")
    if np.isnan(array).any():
        raise ValueError(f"{name} must not contain NaN")
    return array


def rate_limited_bounds(actuators: ActuatorSet, previous, rate, dt: float,
                        lower=None, upper=None) -> tuple[np.ndarray, np.ndarray]:
    """The bounds of one step under slew-rate limits (QCAT's ``qp_sim`` rule).

    ``lower' = max(lower, previous - rate dt)``, ``upper' = min(upper, previous + rate dt)``.
    An actuator whose previous effort lies outside its box by more than ``rate dt`` (its
    box changed, e.g. a fault) cannot enter it this step: it is held at the box point
    nearest its previous effort, so the bounds always lie within the box.

    Parameters
    ----------
    actuators : ActuatorSet
        Its box (or ``lower``/``upper``, this step's bounds before the rate limit).
    previous : array_like, shape (n,)
        The efforts sent at the previous step (units of each actuator, e.g. N, N m).
    rate : array_like, shape (n,) or scalar
        Largest change per second, > 0 (N/s, N m/s); ``inf`` for no limit.
    dt : float
        Seconds since the previous step, > 0.
    lower, upper : array_like, shape (n,), optional
        Bounds to limit instead of the actuator set's box.

    Returns
    -------
    (lower, upper) : ndarrays of shape (n,)

    Raises
    ------
    ValueError
        For a non-positive or NaN rate or ``dt``, a non-finite previous effort, or a
        wrong shape (naming the argument).
    """
    n = actuators.n
    previous = _vector(previous, n, "previous")
    if not np.isfinite(previous).all():
        raise ValueError("previous must be finite")
    rate = _vector(rate, n, "rate")
    if np.any(rate <= 0):
        raise ValueError(f"rate must be > 0 (inf for no limit), got {rate[rate <= 0][:3]}")
    if not (isinstance(dt, int | float | np.floating) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    box_lower = actuators.lower if lower is None else _vector(lower, n, "lower")
    box_upper = actuators.upper if upper is None else _vector(upper, n, "upper")
    step = rate * dt
    new_lower = np.maximum(box_lower, previous - step)
    new_upper = np.minimum(box_upper, previous + step)
    stranded = new_lower > new_upper
    if stranded.any():
        held = np.clip(previous, box_lower, box_upper)
        new_lower = np.where(stranded, held, new_lower)
        new_upper = np.where(stranded, held, new_upper)
    return new_lower, new_upper


def fault_bounds(actuators: ActuatorSet, failed: Mapping[int | str, float],
                 lower=None, upper=None) -> tuple[np.ndarray, np.ndarray]:
    """The bounds of one step with some actuators failed: each held at one value.

    Parameters
    ----------
    actuators : ActuatorSet
    failed : mapping of actuator (index or name) to its effort
        ``0.0`` for a dead actuator, the value it is stuck at otherwise (within its box).
    lower, upper : array_like, shape (n,), optional
        This step's bounds before the faults (default the actuator set's box; e.g. the
        result of :func:`rate_limited_bounds`).

    Returns
    -------
    (lower, upper) : ndarrays of shape (n,), ``lower == upper`` on the failed actuators.

    Raises
    ------
    ValueError
        For an unknown actuator (index out of range or a name not in the set) or a
        stuck value that is not finite or lies outside the actuator's box.
    """
    n = actuators.n
    new_lower = (actuators.lower if lower is None else _vector(lower, n, "lower")).copy()
    new_upper = (actuators.upper if upper is None else _vector(upper, n, "upper")).copy()
    names = actuators.names or ()
    for key, value in failed.items():
        if isinstance(key, str):
            if key not in names:
                raise ValueError(f"unknown actuator {key!r} in failed; names: {list(names)}")
            index = names.index(key)
        elif isinstance(key, int | np.integer) and not isinstance(key, bool) and 0 <= key < n:
            index = int(key)
        else:
            raise ValueError(f"unknown actuator {key!r} in failed (indices 0..{n - 1})")
        value = float(value)
        box = (actuators.lower[index], actuators.upper[index])
        if not np.isfinite(value) or not box[0] <= value <= box[1]:
            raise ValueError(f"failed actuator {key!r}: effort {value!r} outside its box "
                             f"[{box[0]:g}, {box[1]:g}]")
        new_lower[index] = new_upper[index] = value
    return new_lower, new_upper
