"""Allocators by name: what is installed, and how to make one.

Built in: ``wpi``, ``qp`` (the fast exact default), the real-time allocators of
:mod:`allocation.realtime` (``cgi``, ``wls``, ``fxp``, ``dir``), ``qp:<backend>`` for every
backend that :mod:`qpsolvers` finds installed, ``nlp:ipopt`` when CasADi has IPOPT.
Other packages add allocators without this package importing them, through the
entry-point group ``uvms_allocation.allocators`` (name = factory) or at run time
with :func:`register_allocator`.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache, partial
from importlib.metadata import entry_points

from .base import Allocator

ENTRY_POINT_GROUP = "uvms_allocation.allocators"

_registered: dict[str, Callable[..., Allocator]] = {}


@cache
def _builtin() -> dict[str, Callable[..., Allocator]]:
    from .nlp import NlpAllocator, ipopt_available
    from .qp import FastQP, QpsolversAllocator, qpsolvers_backends
    from .realtime import realtime_factories
    from .wpi import WeightedPseudoinverse

    factories: dict[str, Callable[..., Allocator]] = {"wpi": WeightedPseudoinverse, "qp": FastQP}
    factories.update(realtime_factories())
    for backend in qpsolvers_backends():
        factories[f"qp:{backend}"] = partial(QpsolversAllocator, backend)
    if ipopt_available():
        factories["nlp:ipopt"] = NlpAllocator
    return factories


@cache
def _plugins() -> dict[str, Callable[..., Allocator]]:
    return {point.name: point for point in entry_points(group=ENTRY_POINT_GROUP)}


def register_allocator(name: str, factory: Callable[..., Allocator]) -> None:
    """Make ``make_allocator(name, **options)`` call ``factory(**options)``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"allocator name must be a non-empty string, got {name!r}")
    _registered[name] = factory


def available_allocators() -> list[str]:
    """Names of every allocator that can be made here (installed backends only), sorted."""
    return sorted({*_builtin(), *_plugins(), *_registered})


def make_allocator(name: str, **options) -> Allocator:
    """Make the allocator called ``name`` with its ``options``, warmed up
    (:meth:`~allocation.base.Allocator.warm_up`: compiled kernels and solver libraries
    loaded now, not in the first control step).

    Raises
    ------
    ValueError
        For an unknown name (the message lists the available ones) or a bad option.
    """
    if name in _registered:
        factory = _registered[name]
    elif name in _builtin():
        factory = _builtin()[name]
    elif name in _plugins():
        factory = _plugins()[name].load()
    else:
        raise ValueError(f"unknown allocator {name!r}; "
                         f"available: {', '.join(available_allocators())}")
    try:
        allocator = factory(**options)
    except TypeError as exc:  # an unknown keyword: a bad option, as any other
        raise ValueError(f"bad option for allocator {name!r}: {exc}") from None
    warm_up = getattr(allocator, "warm_up", None)
    if callable(warm_up):
        warm_up()  # the first allocate costs no more than the others
    return allocator
