"""The UVMS parameters: the shipped ``data/uvms.toml``, validated, with overrides.

Every number the model uses comes from a :class:`Params`. A parameter set is valid
when it has exactly the keys of the shipped file (none missing, none unknown), each
with the same kind of value (bool, number, list of numbers of the same length, or
string).

>>> p = load_params()
>>> p["geometry.grasp_radius"]
0.1
>>> load_params(overrides={"plant.backlash.enabled": False})["plant.backlash.enabled"]
False
>>> load_params({"plant.backlash.enabled": False})["plant.backlash.enabled"]  # the same
False
"""

from __future__ import annotations

import copy
import difflib
import math
import os
import tomllib
from collections.abc import Iterator, Mapping
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import ParameterError

_WITH_OVERRIDES = " with overrides"


@cache
def _default_text() -> str:
    return resources.files("models").joinpath("data/uvms.toml").read_text()


def default_params_dict() -> dict[str, Any]:
    """A fresh (mutable) nested dict of the shipped parameters."""
    return tomllib.loads(_default_text())


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _kind(value: Any) -> tuple[str, int]:
    if isinstance(value, bool):
        return ("bool", 0)
    if isinstance(value, int | float):
        return ("number", 0)
    if isinstance(value, list):
        return ("list", len(value))
    return (type(value).__name__, 0)


def _validate(tree: Mapping[str, Any], source: str) -> dict[str, Any]:
    reference = _flatten(default_params_dict())
    flat = _flatten(tree)
    # Sections given where a value is expected (or the reverse) show up as missing and
    # unknown keys at once; report the missing one first, it is usually the typo's target.
    for name in reference:
        if name not in flat:
            raise ParameterError(f"{source}: missing key {name!r}")
    for name in flat:
        if name not in reference:
            raise ParameterError(f"{source}: unknown key {name!r}")
    for name, value in flat.items():
        expected, got = _kind(reference[name]), _kind(value)
        if expected != got:
            what = (f"a list of {expected[1]} numbers" if expected[0] == "list"
                    else f"a {expected[0]}")
            raise ParameterError(f"{source}: key {name!r} must be {what}, got {value!r}")
        items = value if isinstance(value, list) else [value]
        if expected[0] in ("number", "list"):
            for item in items:
                if isinstance(item, bool) or not isinstance(item, int | float):
                    raise ParameterError(f"{source}: key {name!r} must be numeric, got {value!r}")
                if not math.isfinite(item):
                    raise ParameterError(f"{source}: key {name!r} must be finite, got {value!r}")
    _check_ranges(flat, source)
    return flat


# Keys whose every entry must be > 0 (lengths, masses, steps) or >= 0 (drag, errors).
_POSITIVE = (
    "geometry.working_link_lengths", "geometry.clamping_link_lengths", "geometry.grasp_radius",
    "geometry.singular_sin_min", "vehicle.mass", "vehicle.inertia_z", "links.mass",
    "valve.inertia", "valve.stribeck_velocity", "trajectory.speed_deg_per_s",
    "trajectory.path_steps", "thrusters.radius", "thrusters.max_thrust",
    "thrusters.max_tilt_deg", "thrusters.max_tilt_rate_deg_per_s", "control.kp", "control.kd",
    "control.joint_torque_max", "control.search_period", "simulation.plant_step",
    "simulation.diverged_position", "simulation.diverged_angle_deg",
    "plant.joint_friction.stribeck_velocity", "plant.backlash.load_scale", "paper.w_fixed",
    "paper.taguchi.iterations", "paper.taguchi.d0", "paper.taguchi.s_scale",
)
_NON_NEGATIVE = (
    "vehicle.added_mass", "vehicle.added_inertia_z", "vehicle.linear_drag", "links.added_mass",
    "links.linear_drag", "links.com_fraction", "valve.added_inertia", "valve.coulomb_torque",
    "valve.viscous", "trajectory.ramp_time", "thrusters.command_cost", "control.joint_cost",
    "control.vehicle_cost", "plant.joint_friction.coulomb", "plant.joint_friction.load_coefficient",
    "plant.backlash.gap_deg", "plant.thruster_gain.std", "plant.link_length.std",
    "plant.valve_rust.coulomb_scale",
)


def _check_ranges(flat: Mapping[str, Any], source: str) -> None:
    for names, ok, what in ((_POSITIVE, lambda v: v > 0, "> 0"),
                            (_NON_NEGATIVE, lambda v: v >= 0, ">= 0")):
        for name in names:
            value = flat[name]
            for item in value if isinstance(value, list) else [value]:
                if not ok(item):
                    raise ParameterError(f"{source}: key {name!r} must be {what}, got {value!r}")
    for name in ("geometry.working_elbow", "geometry.clamping_elbow"):
        if flat[name] not in (1, -1):
            raise ParameterError(f"{source}: key {name!r} must be +1 or -1, got {flat[name]!r}")
    ramp_angle = flat["trajectory.ramp_time"] * flat["trajectory.speed_deg_per_s"]
    if ramp_angle > flat["trajectory.turn_deg"]:
        raise ParameterError(f"{source}: key 'trajectory.ramp_time' is too long for the turn")
    counted = flat["paper.counted"]
    if any(isinstance(i, float) or not 0 <= i < 12 for i in counted) \
            or len(set(counted)) != len(counted):
        raise ParameterError(f"{source}: key 'paper.counted' must hold distinct integer "
                             f"actuator indices in 0..11, got {counted!r}")
    for name in ("paper.taguchi.d0", "paper.taguchi.s_scale"):
        if not flat[name] < 1:
            raise ParameterError(f"{source}: key {name!r} must be in (0, 1), got {flat[name]!r}")
    if isinstance(flat["paper.taguchi.iterations"], float):
        raise ParameterError(f"{source}: key 'paper.taguchi.iterations' must be an integer, "
                             f"got {flat['paper.taguchi.iterations']!r}")


class Params(Mapping[str, Any]):
    """A validated, read-only parameter set, indexed by dotted key (``"valve.viscous"``).

    Use :func:`load_params` to make one. Lists come back as tuples.
    """

    __slots__ = ("_flat", "_source", "_tree")

    def __init__(self, tree: Mapping[str, Any], source: str = "parameters") -> None:
        flat = _validate(tree, source)
        self._flat = {k: tuple(v) if isinstance(v, list) else v for k, v in flat.items()}
        self._tree = copy.deepcopy(dict(tree))
        self._source = source

    def __getitem__(self, key: str) -> Any:
        try:
            return self._flat[key]
        except KeyError:
            raise ParameterError(f"{self._source}: unknown key {key!r}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._flat)

    def __len__(self) -> int:
        return len(self._flat)

    @property
    def source(self) -> str:
        """Where the parameters came from (file name or description)."""
        return self._source

    def to_dict(self) -> dict[str, Any]:
        """A fresh nested dict (TOML layout) of these parameters."""
        return copy.deepcopy(self._tree)

    def with_overrides(self, overrides: Mapping[str, Any]) -> Params:
        """A copy with dotted keys replaced, e.g. ``{"plant.current.enabled": False}``.

        Raises
        ------
        ParameterError
            For an unknown key or a value of the wrong kind.
        """
        tree = self.to_dict()
        for key, value in overrides.items():
            if key not in self._flat:
                close = difflib.get_close_matches(str(key), self._flat, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ParameterError(f"unknown key {key!r} in the overrides{hint}")
            node = tree
            *sections, leaf = key.split(".")
            for section in sections:
                node = node[section]
            node[leaf] = list(value) if isinstance(value, tuple) else value
        # Overrides of overrides: the source is still "<file> with overrides", once.
        source = self._source if self._source.endswith(_WITH_OVERRIDES) \
            else self._source + _WITH_OVERRIDES
        return Params(tree, source)

    def __repr__(self) -> str:
        return f"Params(source={self._source!r}, {len(self)} keys)"


def load_params(source: Params | Mapping[str, Any] | str | os.PathLike | None = None,
                overrides: Mapping[str, Any] | None = None) -> Params:
    """Load and validate a parameter set.

    Parameters
    ----------
    source : Params, mapping, path or None
        ``None`` for the shipped ``models/data/uvms.toml``; a path to a TOML file with
        the same layout; a nested mapping of the same layout (every key a section:
        ``{"geometry": {...}, ...}``, all of them); a mapping of dotted keys, which
        overrides the shipped set like ``overrides`` (``{"plant.current.enabled":
        False}``, the keys of ``uvms-bench --set``; ``{}`` is the shipped set); or a
        :class:`Params`.
    overrides : mapping of dotted key to value, optional
        Applied after loading, e.g. ``{"plant.backlash.enabled": False}``.

    Raises
    ------
    ParameterError
        (a :class:`ValueError`) naming the first missing, unknown or invalid key, or a
        mapping that mixes dotted keys with sections.
    """
    if source is None:
        params = _default_params()
    elif isinstance(source, Params):
        params = source
    elif isinstance(source, Mapping) and _dotted(source):
        params = _default_params().with_overrides(source)
    elif isinstance(source, Mapping):
        params = Params(source, "parameters")
    else:
        path = Path(source)
        try:
            tree = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ParameterError(f"{path}: cannot read parameter file: {exc}") from None
        params = Params(tree, str(path))
    return params.with_overrides(overrides) if overrides else params


def _dotted(source: Mapping[str, Any]) -> bool:
    """Whether ``source`` holds dotted overrides (every key dotted, or none given) rather
    than a whole parameter tree (every key a section name)."""
    dotted = [isinstance(key, str) and "." in key for key in source]
    if any(dotted) and not all(dotted):
        plain = next(key for key, is_dotted in zip(source, dotted, strict=True) if not is_dotted)
        example = next(key for key, is_dotted in zip(source, dotted, strict=True) if is_dotted)
        raise ParameterError(f"parameters: {example!r} is a dotted override but {plain!r} is "
                             "not; give either dotted keys (overrides of the shipped set) or "
                             "a whole parameter tree of sections")
    return all(dotted)


@cache
def _default_params() -> Params:
    return Params(default_params_dict(), "models/data/uvms.toml")
