"""The draws of ``uvms-bench study``: the range file, its checks, seeded draws of robots.

A range file (``data/study.toml`` by default) perturbs parameters of
``models/data/uvms.toml`` by dotted key, each element independently::

    value = nominal + (relative * |nominal| + absolute) * u,   u ~ Uniform(-1, 1)

:func:`load_ranges` validates a file against a base parameter set and every scenario
it will be drawn with (unknown keys, non-numeric parameters, ranges that leave a
parameter invalid: the extremes go through :func:`models.load_params`'s own checks),
one ``ValueError`` line naming ``--ranges``, before anything runs.

:func:`draw_robot` makes draw ``index`` of a study seeded ``seed`` from its own
``numpy.random.SeedSequence([seed, index])``: the same draw whatever the number of
runs, the order or the worker. A draw whose nominal path leaves an arm's workspace or
comes within the singularity margin (``models.desired_trajectory`` refuses it), whose
real (plant) arms cannot reach the start pose, or whose start seen through the
encoders is a configuration the controller's model refuses, is redrawn from the same
stream and counted.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

RANGE_FIELDS = ("relative", "absolute", "reason")
"""The keys of one ``[ranges."KEY"]`` entry."""
RANGE_SECTIONS = ("ranges", "held")
"""What a range file of the user's holds."""
SHIPPED_SECTIONS = ("study", "claims", "paper")
"""Sections of the shipped ``data/study.toml`` that a range file may carry (ignored there)."""
OPTION = "--ranges"


@cache
def shipped_text() -> str:
    """The shipped ``benchmarks/data/study.toml``."""
    return resources.files("benchmarks").joinpath("data/study.toml").read_text()


@cache
def study_settings() -> dict[str, Any]:
    """The parsed shipped ``data/study.toml`` (``[study]``, ``[claims]``, ``[paper]``, ...)."""
    return tomllib.loads(shipped_text())


@dataclass(frozen=True)
class Range:
    """The spread of one parameter: ``relative * |nominal| + absolute`` per element."""

    key: str
    relative: tuple[float, ...]
    absolute: tuple[float, ...]
    reason: str
    size: int | None
    """Elements of a list parameter, None for a number."""

    def spread(self, nominal: float | Sequence[float]) -> np.ndarray:
        """Half-width of the range around ``nominal`` (one per element)."""
        values = np.atleast_1d(np.asarray(nominal, dtype=float))
        return np.asarray(self.relative) * np.abs(values) + np.asarray(self.absolute)

    def value(self, nominal: float | Sequence[float], u: np.ndarray) -> float | list[float]:
        """``nominal + spread * u`` (``u`` in [-1, 1], one per element), as the parameter's kind."""
        values = np.atleast_1d(np.asarray(nominal, dtype=float))
        out = values + self.spread(nominal) * u
        return [float(v) for v in out] if self.size is not None else float(out[0])

    def to_dict(self) -> dict[str, Any]:
        return {"relative": list(self.relative), "absolute": list(self.absolute),
                "reason": self.reason}


@dataclass(frozen=True)
class Ranges:
    """A validated range file."""

    source: str
    ranges: dict[str, Range]
    held: dict[str, str] = field(default_factory=dict)

    def elements(self) -> int:
        """The number of drawn numbers per draw (list parameters count each element)."""
        return sum(r.size or 1 for r in self.ranges.values())


def _error(source: str, message: str) -> ValueError:
    return ValueError(f"{OPTION} {source}: {message}")


def _read(path: str | None) -> tuple[str, dict[str, Any]]:
    if path is None:
        return "benchmarks/data/study.toml", tomllib.loads(shipped_text())
    try:
        return path, tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise _error(path, f"cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise _error(path, f"not TOML: {exc}") from None


def _spread_list(source: str, key: str, name: str, value: Any, size: int | None) -> tuple:
    count = size or 1
    items = value if isinstance(value, list) else [value] * count
    if size is None and isinstance(value, list):
        raise _error(source, f"{key}: {name} must be a number ({key} is a number), got {value!r}")
    if len(items) != count:
        raise _error(source, f"{key}: {name} must be a number or a list of {count}, got {value!r}")
    for item in items:
        if isinstance(item, bool) or not isinstance(item, int | float) \
                or not math.isfinite(item) or item < 0:
            raise _error(source, f"{key}: {name} must be finite numbers >= 0, got {value!r}")
    return tuple(float(item) for item in items)


def load_ranges(path: str | None, base, scenarios: Mapping[str, Mapping[str, Any]],
                duration: float | None = None) -> Ranges:
    """Read and check a range file.

    Parameters
    ----------
    path : str or None
        The range file; None for the shipped ``data/study.toml``.
    base : models.Params
        The study's base parameter set (``--params``, ``--set``).
    scenarios : mapping
        Scenario name -> its dotted overrides of ``base``: every nominal a draw starts from.
    duration : float, optional
        The run length (s): checked against the longest turn the ranges allow.

    Raises
    ------
    ValueError
        One line, starting ``--ranges FILE:``, for an unreadable file, an unknown section,
        parameter or entry key, a parameter that is not a number or list of numbers (or
        an integer setting), a spread that is negative or of the wrong length, a missing
        reason, a parameter both ranged and held, or a range whose extremes leave the
        parameter invalid (by :func:`models.load_params`'s checks: a mass or length
        reaching 0, ...); ``--duration`` when the longest drawn turn does not fit.
    """
    from models import ParameterError, load_params

    shipped = load_params()
    known = set(base)  # (a Params raises ParameterError, not KeyError, on a missing key)
    source, tree = _read(path)
    for section in tree:
        if section not in RANGE_SECTIONS + SHIPPED_SECTIONS:
            raise _error(source, f"unknown section [{section}] (a range file holds "
                                 f"[ranges] and [held])")
    table = tree.get("ranges")
    if not isinstance(table, dict) or not table:
        raise _error(source, "no [ranges.\"KEY\"] entries")
    ranges: dict[str, Range] = {}
    for key, entry in table.items():
        if key not in known:
            close = difflib.get_close_matches(key, sorted(known), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise _error(source, f"unknown parameter {key!r}{hint}")
        nominal = base[key]
        if isinstance(nominal, bool) or not isinstance(nominal, int | float | tuple):
            raise _error(source, f"{key} is not a number ({nominal!r}): it cannot be perturbed")
        kind = shipped[key]
        if isinstance(kind, int) or (isinstance(kind, tuple)
                                     and any(isinstance(v, int) for v in kind)):
            raise _error(source, f"{key} is an integer setting ({nominal!r}): it cannot be "
                                 "perturbed")
        if not isinstance(entry, dict):
            raise _error(source, f"{key}: expected a table with relative/absolute/reason, "
                                 f"got {entry!r}")
        unknown = [name for name in entry if name not in RANGE_FIELDS]
        if unknown:
            raise _error(source, f"{key}: unknown field {unknown[0]!r} (fields: "
                                 f"{', '.join(RANGE_FIELDS)})")
        reason = entry.get("reason")
        if not isinstance(reason, str) or not reason.strip():
            raise _error(source, f"{key}: a range needs its reason (reason = \"...\")")
        if "relative" not in entry and "absolute" not in entry:
            raise _error(source, f"{key}: give relative and/or absolute")
        size = len(nominal) if isinstance(nominal, tuple) else None
        ranges[key] = Range(key, _spread_list(source, key, "relative", entry.get("relative", 0.0),
                                              size),
                            _spread_list(source, key, "absolute", entry.get("absolute", 0.0),
                                         size),
                            reason.strip(), size)
    held = tree.get("held", {})
    if not isinstance(held, dict):
        raise _error(source, "[held] must map parameters to reasons")
    held = {key: reason for key, reason in held.items() if key in known}  # reasons only
    for key, reason in held.items():
        if key in ranges:
            raise _error(source, f"{key} is both ranged and held")
        if not isinstance(reason, str):
            raise _error(source, f"[held]: {key}: the reason must be a string")
    result = Ranges(source, ranges, dict(held))
    for name, overrides in scenarios.items():
        try:
            nominal_params = base.with_overrides(overrides)
        except ParameterError as exc:
            raise ValueError(f"--set: {exc}") from None
        _check_extremes(result, nominal_params, name, duration)
    return result


def _extreme(ranges: Ranges, nominal, side: float, keys=None) -> dict[str, Any]:
    chosen = ranges.ranges if keys is None else {key: ranges.ranges[key] for key in keys}
    return {key: r.value(nominal[key], np.full(r.size or 1, side)) for key, r in chosen.items()}


def _check_extremes(ranges: Ranges, nominal, scenario: str, duration: float | None) -> None:
    """Every parameter at the low end of its range, then at the high end: the model's
    checks are per key and monotone, so these two sets cover every draw; on a failure,
    the key is found alone."""
    from models import ParameterError

    for side in (-1.0, 1.0):
        try:
            extreme = nominal.with_overrides(_extreme(ranges, nominal, side))
        except ParameterError:
            for key in ranges.ranges:
                try:
                    nominal.with_overrides(_extreme(ranges, nominal, side, [key]))
                except ParameterError as exc:
                    low, high = (_extreme(ranges, nominal, s, [key])[key] for s in (-1.0, 1.0))
                    why = str(exc)
                    why = why[why.index("key '"):] if "key '" in why else why  # no source
                    raise _error(ranges.source,
                                 f"the range of {key} ({_show(low)} .. {_show(high)} in scenario "
                                 f"{scenario}) leaves it invalid: {why}") from None
            raise
        if duration is not None:
            _check_turn(ranges, nominal, extreme, duration)


def _check_turn(ranges: Ranges, nominal, extreme, duration: float) -> None:
    keys = ("trajectory.turn_deg", "trajectory.speed_deg_per_s", "trajectory.ramp_time")
    worst = {}
    for key, pick in zip(keys, (max, min, max), strict=True):
        r = ranges.ranges.get(key)
        worst[key] = (pick(r.value(nominal[key], np.array([-1.0])),
                           r.value(nominal[key], np.array([1.0]))) if r else extreme[key])
    motion = worst[keys[0]] / worst[keys[1]] + worst[keys[2]]
    if duration < motion:
        raise ValueError(f"--duration {duration:g} s is shorter than the longest valve turn "
                         f"the ranges allow ({motion:.3f} s)")


def _show(value) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(f"{v:.4g}" for v in value) + "]"
    return f"{value:.4g}"


@dataclass(frozen=True)
class Draw:
    """One drawn robot, plant and scenario, run by every allocator of the study.

    Attributes
    ----------
    index : int
    scenario : str
    plant_seed : int
        Seeds the plant's random errors (link lengths, thruster gains).
    values : dict
        Dotted key -> the drawn value of every ranged parameter.
    overrides : dict
        What a run applies to the base set: the scenario's overrides, then ``values``.
    redraws : int
        Rejected draws before this one.
    rejected : list of str
        Why each was rejected (the kinematics' message).
    realised : dict
        The plant's own draws from ``plant_seed``: ``thruster_gain`` (4 factors) and
        ``link_length_error`` (6, m: working then clamping arm).
    """

    index: int
    scenario: str
    plant_seed: int
    values: dict[str, Any]
    overrides: dict[str, Any]
    redraws: int
    rejected: list[str]
    realised: dict[str, list[float]]

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "scenario": self.scenario, "plant_seed": self.plant_seed,
                "redraws": self.redraws, "rejected": list(self.rejected),
                "values": dict(self.values), "realised": dict(self.realised)}


def draw_robot(index: int, seed: int, ranges: Ranges, base, scenarios: Sequence[str],
               scenario_map: Mapping[str, Mapping[str, Any]], duration: float,
               max_redraws: int) -> Draw:
    """Draw ``index`` of a study seeded ``seed`` (see the module docs).

    Raises
    ------
    ValueError
        ``--ranges`` when ``max_redraws`` draws in a row were rejected.
    """
    from models import (
        ConfigurationError,
        DivergenceError,
        Plant,
        UvmsModel,
        compute_kinematics,
        desired_trajectory,
    )

    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    nominals = {name: base.with_overrides(scenario_map[name]) for name in scenarios}
    rejected: list[str] = []
    while True:
        scenario = scenarios[int(rng.integers(len(scenarios)))]
        nominal = nominals[scenario]
        values = {key: r.value(nominal[key], rng.uniform(-1.0, 1.0, size=r.size or 1))
                  for key, r in ranges.ranges.items()}
        plant_seed = int(rng.integers(2**31 - 1))
        overrides = {**scenario_map[scenario], **values}
        params = base.with_overrides(overrides)
        try:
            model = UvmsModel.from_params(params)
            step = float(params["simulation.plant_step"])
            path = desired_trajectory(model, float(duration), step)
            plant = Plant(model, np.random.default_rng(plant_seed))
            plant.reset(path.q[0])
            plant.update(0.0)
            # What the controller sees at the start (the encoders through the nominal
            # geometry) must be a configuration its model can handle too.
            compute_kinematics(model, model.create_data(), plant.measure()[0], 0.0)
        except (ConfigurationError, DivergenceError) as exc:
            rejected.append(f"{type(exc).__name__}: {str(exc).splitlines()[0]}")
            if len(rejected) >= max_redraws:
                raise ValueError(f"{OPTION} {ranges.source}: {max_redraws} draws in a row for "
                                 f"draw {index} make the arm singular or the path unreachable "
                                 f"(last: {rejected[-1]}); narrow the ranges") from None
            continue
        realised = {"thruster_gain": list(plant.thruster_gain),
                    "link_length_error": (np.ravel(plant.model.link_lengths)
                                          - np.ravel(model.link_lengths)).tolist()}
        return Draw(index, scenario, plant_seed, values, overrides, len(rejected), rejected,
                    realised)


def features(draws: Sequence[Draw | Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """Every drawn number as a column over the draws (``key`` or ``key[i]``), the plant's
    realised errors too (``plant.thruster_gain[i]``, ``plant.link_length_error[i]``);
    columns that do not vary are left out. ``draws``: :class:`Draw` or their ``to_dict``."""
    columns: dict[str, list[float]] = {}
    for d in draws:
        record = d.to_dict() if isinstance(d, Draw) else d
        for key, value in record["values"].items():
            if isinstance(value, list):
                for i, v in enumerate(value):
                    columns.setdefault(f"{key}[{i}]", []).append(v)
            else:
                columns.setdefault(key, []).append(value)
        for name, values in record["realised"].items():
            for i, v in enumerate(values):
                columns.setdefault(f"plant.{name}[{i}]", []).append(v)
    out = {name: np.asarray(values, dtype=float) for name, values in columns.items()}
    return {name: v for name, v in out.items() if v.size and np.ptp(v) > 0}
