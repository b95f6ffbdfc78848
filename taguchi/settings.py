"""The search's parameters, read once from ``data/taguchi.toml``."""

from __future__ import annotations

import tomllib
from functools import cache
from importlib import resources
from typing import Any


@cache
def parameters() -> dict[str, Any]:
    """The parsed ``taguchi/data/taguchi.toml`` (do not modify the returned dict)."""
    text = resources.files("taguchi").joinpath("data/taguchi.toml").read_text()
    return tomllib.loads(text)
