"""The planar UVMS of the paper: kinematics, dynamics, thrusters, trajectory, controller, plant.

>>> from models import simulate                                  # doctest: +SKIP
>>> simulate("fixed", duration=30.0).summary["max_abs_tau"]      # doctest: +SKIP
>>> simulate("qp", duration=5.0, turn_deg=10.0,                  # doctest: +SKIP
...          params={"plant.current.enabled": False}).summary["status_counts"]

The allocation problem at a configuration, in two lines:

>>> from models import operating_point                           # doctest: +SKIP
>>> point = operating_point(t=30.0)    # point.Gamma, point.u, point.problem  # doctest: +SKIP

Allocators are used only through :mod:`allocation`'s interface (by registry name, or an
:class:`allocation.Allocator`). The paper's allocation set-up for this vehicle (its
``W_fixed``, the joints of its objective, its Taguchi settings) is :mod:`models.paper`:
by name, ``"fixed"`` is ``wpi`` with ``W_fixed`` and ``"taguchi"`` the paper's search.

The names below are imported on first use (PEP 562), so that ``import models.params``
(what ``uvms-bench`` needs to check ``--set`` before any work) does not load the
dynamics, the allocators and their compiled kernels.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Public name -> the submodule that defines it.
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(("Controller", "allocation_bounds", "valve_friction"), "controller"),
    **dict.fromkeys(("ConfigurationError", "DivergenceError", "ModelError", "ParameterError",
                     "SingularityError", "WorkspaceError"), "errors"),
    **dict.fromkeys(("ACTUATOR_NAMES", "Q_ALL_NAMES", "Q_U_NAMES", "UvmsData", "UvmsModel",
                     "closure_residual", "compute_dynamics", "compute_kinematics",
                     "configuration", "constraint_jacobians", "reduced_dynamics", "tool_pose"),
                    "model"),
    **dict.fromkeys(("FIXED", "PAPER_ALLOCATORS", "TAGUCHI", "counted_joints",
                     "fixed_allocator", "make_paper_allocator", "taguchi_allocator", "w_fixed"),
                    "paper"),
    **dict.fromkeys(("Params", "default_params_dict", "load_params"), "params"),
    "Plant": "plant",
    **dict.fromkeys(("OperatingPoint", "SimulationResult", "actuator_set", "allocation_problem",
                     "make_run_allocator", "operating_point", "prepare_simulation",
                     "run_params", "simulate", "summarize", "turn_time"), "simulation"),
    **dict.fromkeys(("COMMAND_NAMES", "ThrusterActuatorModel", "ThrusterModel"), "thrusters"),
    **dict.fromkeys(("DesiredTrajectory", "desired_trajectory", "minimum_norm_path",
                     "valve_profile"), "trajectory"),
}

__all__ = [
    "ACTUATOR_NAMES",
    "COMMAND_NAMES",
    "FIXED",
    "PAPER_ALLOCATORS",
    "Q_ALL_NAMES",
    "Q_U_NAMES",
    "TAGUCHI",
    "ConfigurationError",
    "Controller",
    "DesiredTrajectory",
    "DivergenceError",
    "ModelError",
    "OperatingPoint",
    "ParameterError",
    "Params",
    "Plant",
    "SimulationResult",
    "SingularityError",
    "ThrusterActuatorModel",
    "ThrusterModel",
    "UvmsData",
    "UvmsModel",
    "WorkspaceError",
    "actuator_set",
    "allocation_bounds",
    "allocation_problem",
    "closure_residual",
    "compute_dynamics",
    "compute_kinematics",
    "configuration",
    "constraint_jacobians",
    "counted_joints",
    "default_params_dict",
    "desired_trajectory",
    "fixed_allocator",
    "load_params",
    "make_paper_allocator",
    "make_run_allocator",
    "minimum_norm_path",
    "operating_point",
    "prepare_simulation",
    "reduced_dynamics",
    "run_params",
    "simulate",
    "summarize",
    "taguchi_allocator",
    "tool_pose",
    "turn_time",
    "valve_friction",
    "valve_profile",
    "w_fixed",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'models' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


if TYPE_CHECKING:  # what type checkers and IDEs see
    from .controller import Controller, allocation_bounds, valve_friction
    from .errors import (
        ConfigurationError,
        DivergenceError,
        ModelError,
        ParameterError,
        SingularityError,
        WorkspaceError,
    )
    from .model import (
        ACTUATOR_NAMES,
        Q_ALL_NAMES,
        Q_U_NAMES,
        UvmsData,
        UvmsModel,
        closure_residual,
        compute_dynamics,
        compute_kinematics,
        configuration,
        constraint_jacobians,
        reduced_dynamics,
        tool_pose,
    )
    from .paper import (
        FIXED,
        PAPER_ALLOCATORS,
        TAGUCHI,
        counted_joints,
        fixed_allocator,
        make_paper_allocator,
        taguchi_allocator,
        w_fixed,
    )
    from .params import Params, default_params_dict, load_params
    from .plant import Plant
    from .simulation import (
        OperatingPoint,
        SimulationResult,
        actuator_set,
        allocation_problem,
        make_run_allocator,
        operating_point,
        prepare_simulation,
        run_params,
        simulate,
        summarize,
        turn_time,
    )
    from .thrusters import COMMAND_NAMES, ThrusterActuatorModel, ThrusterModel
    from .trajectory import DesiredTrajectory, desired_trajectory, minimum_norm_path, valve_profile
