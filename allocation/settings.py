"""The package's defaults, read once from ``data/defaults.toml``."""

from __future__ import annotations

import tomllib
from functools import cache
from importlib import resources
from typing import Any


@cache
def defaults() -> dict[str, Any]:
    """The parsed ``allocation/data/defaults.toml``."""
    text = resources.files("allocation").joinpath("data/defaults.toml").read_text()
    return tomllib.loads(text)


def solver_settings(backend: str) -> dict[str, Any]:
    """Accuracy settings of one backend (a copy, safe to modify)."""
    return dict(defaults().get(backend, {}))


RESIDUAL_TOL: float = defaults()["tolerance"]["residual"]
BOUND_TOL: float = defaults()["tolerance"]["bound"]
TIE_BREAK_WEIGHT: float = defaults()["tie_break"]["relative_weight"]
