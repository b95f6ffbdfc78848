"""Seeded problem sets of ``uvms-bench solvers`` (``--problems NAME``).

* ``uvms``: random problems shaped like the UVMS one. Twelve actuators, four
  equalities: ``A = Gamma^T`` with unit vehicle columns for ``Fx, Fy, Mz`` (x, y, psi),
  zero columns for ``Fz, Mx, My`` (held by the grasps) and dense arm columns; cost 1 on
  the six joints, 0 on the vehicle; symmetric bounds with derated joints
  (``data/problems.toml``).
* ``bluerov2_heavy``: the BlueROV2 Heavy, 8 thrusters and 6 DOF, ArduSub's published
  frame factors, asymmetric T200 bounds (``data/bluerov2_heavy.toml``).
* ``hexarotor``: a hexarotor in X configuration, roll, pitch, yaw torque and total
  thrust from 6 motor commands in ``[0, 1]``, PX4's published geometry
  (``data/hexarotor.toml``).
* ``families``: generated problems of many hard shapes
  (:func:`allocation.testing.families.cases`: costs over decades, scales, duplicate
  columns, dependent rows, dead actuators, one-sided bounds, edge and unreachable
  demands).

Every set is a function of ``(count, seed)`` alone, the same on every machine; the
vehicle sets draw a realistic mix of demands (most reachable, some with an active bound
at the optimum, a few unreachable: the shares are in each data file).
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np

from allocation import ActuatorSet, AllocationProblem


@cache
def _data(name: str) -> dict:
    """The parsed ``benchmarks/data/<name>.toml``."""
    return tomllib.loads(resources.files("benchmarks").joinpath(f"data/{name}.toml").read_text())


def problem_shape() -> dict:
    """The parsed ``benchmarks/data/problems.toml`` (the ``uvms`` set's shape)."""
    return _data("problems")


def uvms_like_problems(count: int, seed: int = 0) -> list[AllocationProblem]:
    """``count`` seeded problems, the same for the same ``seed`` on every machine."""
    shape = problem_shape()
    rng = np.random.default_rng(seed)
    base_upper = np.array(shape["upper"])
    problems = []
    for _ in range(count):
        A = np.zeros((4, 12))
        A[0, 0] = A[1, 1] = A[2, 5] = 1.0
        A[:, 6:] = rng.normal(scale=shape["arm_row_scale"], size=(4, 6))
        upper = base_upper.copy()
        upper[6:] *= rng.uniform(shape["joint_derate_min"], 1.0, size=6)
        b = np.empty(4)
        b[:3] = rng.normal(scale=shape["vehicle_demand_std"])
        valve_capacity = np.abs(A[3, 6:]) @ upper[6:]
        b[3] = rng.uniform(-1.0, 1.0) * shape["valve_load_max"] * valve_capacity
        problems.append(AllocationProblem(A, b, shape["cost"], -upper, upper, shape["names"]))
    return problems


def _actuator_set(data: dict) -> ActuatorSet:
    actuators, n = data["actuators"], len(data["names"])
    return ActuatorSet(actuators["cost"], np.full(n, float(actuators["lower"])),
                       np.full(n, float(actuators["upper"])), data["names"])


def axis_capacity(A: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Per row of ``A``: the largest ``|b_k|`` the box can give on that row alone, the
    smaller of the two signs (``min(max_k, -min_k)`` of ``A_k tau`` over the box)."""
    high = np.maximum(A * lower, A * upper).sum(axis=1)
    low = np.minimum(A * lower, A * upper).sum(axis=1)
    return np.minimum(high, -low)


# -- BlueROV2 Heavy ------------------------------------------------------------------------

BLUEROV2_AXES = ("surge", "sway", "heave", "roll", "pitch", "yaw")
"""Rows of the BlueROV2 Heavy's ``A`` (ArduSub's signs: forward, right, up, roll right,
pitch up, yaw right)."""
_ARDUSUB_COLUMN = {"surge": "forward", "sway": "lateral", "heave": "throttle",
                   "roll": "roll", "pitch": "pitch", "yaw": "yaw"}


def bluerov2_factors() -> np.ndarray:
    """ArduSub's SUB_FRAME_VECTORED_6DOF factors, ``(8, 6)``, columns in the order of
    :data:`BLUEROV2_AXES` (ArduSub's forward, lateral, throttle, roll, pitch, yaw)."""
    factors = _data("bluerov2_heavy")["factors"]
    table = np.array(factors["motors"], dtype=float)
    return table[:, [factors["columns"].index(_ARDUSUB_COLUMN[axis]) for axis in BLUEROV2_AXES]]


def bluerov2_axis_scales() -> np.ndarray:
    """Per axis, force or moment of one newton of a thruster whose factor is 1:
    ``cos``, ``sin`` of the horizontal angle, 1, the roll and pitch arms of the vertical
    thrusters and the yaw arm ``(x + y) sin(angle)`` of the horizontal ones."""
    g = _data("bluerov2_heavy")["geometry"]
    angle = np.radians(g["horizontal_angle_deg"])
    return np.array([np.cos(angle), np.sin(angle), 1.0, g["vertical_y"], g["vertical_x"],
                     (g["horizontal_x"] + g["horizontal_y"]) * np.sin(angle)])


def bluerov2_matrix() -> np.ndarray:
    """The BlueROV2 Heavy's allocation matrix ``(6, 8)``: ``diag(scales) @ factors.T``."""
    return bluerov2_axis_scales()[:, None] * bluerov2_factors().T


def bluerov2_heavy_problems(count: int, seed: int = 0) -> list[AllocationProblem]:
    """``count`` seeded wrench demands on the BlueROV2 Heavy (``data/bluerov2_heavy.toml``)."""
    data = _data("bluerov2_heavy")
    actuators = _actuator_set(data)
    A = bluerov2_matrix()
    A.setflags(write=False)
    std = np.array(data["demand"]["std_share"]) * axis_capacity(A, actuators.lower,
                                                                actuators.upper)
    rng = np.random.default_rng(seed)
    return [actuators.problem(A, rng.normal(scale=std)) for _ in range(count)]


# -- hexarotor -----------------------------------------------------------------------------

HEXAROTOR_ROWS = ("roll", "pitch", "yaw", "thrust")
"""Rows of the hexarotor's ``A``: roll, pitch, yaw torque and total thrust."""
_SPIN = {"CCW": 1.0, "CW": -1.0}


def hexarotor_matrix() -> np.ndarray:
    """The hexarotor's allocation matrix ``(4, 6)`` from PX4's hex_x geometry."""
    g = _data("hexarotor")["geometry"]
    position = np.array([rotor["position"] for rotor in g["rotors"]], dtype=float)
    spin = np.array([_SPIN[rotor["direction"]] for rotor in g["rotors"]])
    return np.vstack([-g["Ct"] * position[:, 1], g["Ct"] * position[:, 0], g["Cm"] * spin,
                      np.full(len(spin), g["Ct"])])


def hexarotor_problems(count: int, seed: int = 0) -> list[AllocationProblem]:
    """``count`` seeded torque and thrust demands on the hexarotor (``data/hexarotor.toml``)."""
    data = _data("hexarotor")
    actuators = _actuator_set(data)
    A = hexarotor_matrix()
    A.setflags(write=False)
    demand = data["demand"]
    rng = np.random.default_rng(seed)
    problems = []
    for _ in range(count):
        torque = rng.normal(scale=demand["torque_std"])
        thrust = A.shape[1] * rng.uniform(*demand["hover_range"])
        problems.append(actuators.problem(A, np.r_[torque, thrust]))
    return problems


# -- generated families --------------------------------------------------------------------

def family_problems(count: int, seed: int = 0) -> list[AllocationProblem]:
    """``count`` problems cycling over every family of :mod:`allocation.testing.families`."""
    from allocation.testing.families import cases

    return [case.problem for case in cases(count, seed)]


# -- the sets ------------------------------------------------------------------------------

@dataclass(frozen=True)
class ProblemSet:
    """A named, seeded problem set: ``generate(count, seed)`` and what it is, in words."""

    name: str
    description: str
    generate: Callable[[int, int], list[AllocationProblem]]


PROBLEM_SETS: dict[str, ProblemSet] = {
    "uvms": ProblemSet("uvms", "UVMS-shaped problems", uvms_like_problems),
    "bluerov2_heavy": ProblemSet("bluerov2_heavy",
                                 "BlueROV2 Heavy wrench demands (8 thrusters, 6 DOF)",
                                 bluerov2_heavy_problems),
    "hexarotor": ProblemSet("hexarotor",
                            "hexarotor torque and thrust demands (6 motors in [0, 1])",
                            hexarotor_problems),
    "families": ProblemSet("families", "generated problems of the hard families",
                           family_problems),
}
"""Every problem set by name; ``uvms`` is the default."""

DEFAULT_PROBLEM_SET = "uvms"


def problem_set(name: str, option: str = "--problems") -> ProblemSet:
    """The problem set called ``name``.

    Raises
    ------
    ValueError
        One line naming ``option`` and the available sets, for an unknown name.
    """
    try:
        return PROBLEM_SETS[name]
    except KeyError:
        raise ValueError(f"{option}: unknown problem set {name!r}; available: "
                         f"{', '.join(PROBLEM_SETS)}") from None
