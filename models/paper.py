"""The paper's allocation set-up for its UVMS (Moon et al. 2021, Section 3).

The generic packages know no vehicle (``allocation``'s ``wpi`` and ``taguchi`` derive
their defaults from the problem's cost). What the paper chose for this vehicle is data
in ``data/uvms.toml`` (``[paper]``, ``[paper.taguchi]``) and is built here, through the
allocator registry only:

* :func:`w_fixed`: the fixed weighting matrix diagonal ``W_fixed`` of the earlier study.
* :func:`counted_joints`: the actuators of the paper's objective (Eq. 30), the six joints.
* :func:`fixed_allocator`: the ``fixed`` baseline, ``wpi`` with ``W_fixed``.
* :func:`taguchi_allocator`: the paper's search: start ``W_fixed`` (reset every
  determination), ``y`` = sum of the squared joint torques, ``L27``, 8 rounds,
  ``d0 = s_scale = 0.5``.

:data:`PAPER_ALLOCATORS` maps the names ``"fixed"`` and ``"taguchi"`` to these
factories: :func:`models.simulate` and the benchmarks read those names as the paper's
set-up (:func:`make_paper_allocator`).

>>> float(w_fixed()[3])
614.0
>>> counted_joints().tolist()
[6, 7, 8, 9, 10, 11]
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from allocation import Allocator, make_allocator

from .params import Params, load_params

FIXED = "fixed"
"""The paper's baseline: ``wpi`` with ``W_fixed``."""
TAGUCHI = "taguchi"
"""The paper's method: the Taguchi search with the paper's set-up."""


def _read_only(values, dtype) -> np.ndarray:
    array = np.array(values, dtype=dtype)
    array.setflags(write=False)
    return array


_DEFAULTS = load_params()
_W_FIXED = _read_only(_DEFAULTS["paper.w_fixed"], float)
_COUNTED = _read_only(_DEFAULTS["paper.counted"], np.intp)


def w_fixed(params: Params | Mapping[str, Any] | None = None) -> np.ndarray:
    """The paper's ``W_fixed``, shape (12,), read-only.

    Order ``[Fx Fy Fz Mx My Mz tauW1 tauW2 tauW3 tauC1 tauC2 tauC3]``
    (:data:`models.ACTUATOR_NAMES`): ``diag(141, 141, 100, 614, 265, 187, 1140 x 6)``
    [paper]. ``params`` (key ``paper.w_fixed``): default the shipped parameters.
    """
    if params is None:
        return _W_FIXED
    return _read_only(load_params(params)["paper.w_fixed"], float)


def counted_joints(params: Params | Mapping[str, Any] | None = None) -> np.ndarray:
    """Indices of the actuators in the paper's objective ``y`` (Eq. 30), read-only:
    the six joints, ``[6, 7, 8, 9, 10, 11]`` (key ``paper.counted``)."""
    if params is None:
        return _COUNTED
    return _read_only(load_params(params)["paper.counted"], np.intp)


def fixed_allocator(params: Params | Mapping[str, Any] | None = None,
                    **options: Any) -> Allocator:
    """The paper's ``fixed`` baseline: ``make_allocator("wpi", weights=W_fixed)``.

    ``options`` go to ``wpi`` (``weights`` replaces ``W_fixed``).
    """
    options.setdefault("weights", w_fixed(params))
    return make_allocator("wpi", **options)


def taguchi_settings(params: Params | Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The options of :func:`taguchi_allocator` before overrides (a fresh dict)."""
    p = _DEFAULTS if params is None else load_params(params)
    return {"initial_weights": w_fixed(params), "counted": counted_joints(params).tolist(),
            "array": p["paper.taguchi.array"], "iterations": int(p["paper.taguchi.iterations"]),
            "d0": float(p["paper.taguchi.d0"]), "s_scale": float(p["paper.taguchi.s_scale"]),
            "reset": bool(p["paper.taguchi.reset"])}


def taguchi_allocator(params: Params | Mapping[str, Any] | None = None,
                      **options: Any) -> Allocator:
    """The paper's Taguchi search: ``make_allocator("taguchi", ...)`` with the paper's set-up.

    Start ``W_fixed`` and ``d0 = 0.5`` every determination (``reset``), ``y`` = sum of the
    squared joint torques (``counted`` = :func:`counted_joints`), array ``L27``, 8
    rounds, ``s_scale = 0.5`` (``[paper.taguchi]`` of ``data/uvms.toml``). ``options``
    override any of these or add others (``engine``, ``return_best``, ``objective``,
    ``deadline``, ...).
    """
    return make_allocator("taguchi", **(taguchi_settings(params) | options))


PAPER_ALLOCATORS: dict[str, Callable[..., Allocator]] = {
    FIXED: fixed_allocator,
    TAGUCHI: taguchi_allocator,
}
"""Names that mean the paper's set-up for this UVMS, and their factories
``factory(params=None, **options)``."""


def make_paper_allocator(name: str, params: Params | Mapping[str, Any] | None = None,
                         **options: Any) -> Allocator:
    """The allocator called ``name`` for this UVMS: the paper's set-up for the names of
    :data:`PAPER_ALLOCATORS` (``"fixed"``, ``"taguchi"``), else
    :func:`allocation.make_allocator` ``(name, **options)``.

    Raises
    ------
    ValueError
        For an unknown name or a bad option.
    """
    factory = PAPER_ALLOCATORS.get(name)
    if factory is not None:
        return factory(params, **options)
    return make_allocator(name, **options)
