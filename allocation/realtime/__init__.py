"""The classic real-time allocators, one small module each, behind the one interface.

Written from the published algorithms (Härkegård's QCAT 1.2 implements most of them):
the cascaded generalized inverse (``cgi``), the weighted least-squares active-set
solver (``wls``), the fixed-point method (``fxp``) and direct allocation (``dir``).
They keep the bounds but may miss the demand (status SATURATED, see
:class:`allocation.Status`); none is exact.
"""

from __future__ import annotations

from collections.abc import Callable


def realtime_factories() -> dict[str, Callable]:
    """The real-time allocators by registry name (see :mod:`allocation.registry`)."""
    factories: dict[str, Callable] = {}
    from .cgi import CascadedGeneralizedInverse
    from .fxp import FixedPoint
    from .wls import WeightedLeastSquares

    factories.update(cgi=CascadedGeneralizedInverse, wls=WeightedLeastSquares, fxp=FixedPoint)
    from .direct import DirectAllocator

    factories["dir"] = DirectAllocator
    return factories
