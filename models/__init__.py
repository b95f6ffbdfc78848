"""The planar UVMS of the paper: kinematics, dynamics, thrusters, trajectory, controller, plant.

>>> from models import simulate                                  # doctest: +SKIP
>>> simulate("fixed", duration=30.0).summary["max_abs_tau"]      # doctest: +SKIP

Allocators are used only through :mod:`allocation`'s interface (by registry name, or an
:class:`allocation.Allocator`); ``"fixed"`` is ``wpi`` with the paper's ``W_fixed``.
"""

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
from .params import Params, default_params_dict, load_params
from .plant import Plant
from .simulation import FIXED, SimulationResult, make_run_allocator, simulate, summarize
from .thrusters import COMMAND_NAMES, ThrusterActuatorModel, ThrusterModel
from .trajectory import DesiredTrajectory, desired_trajectory, minimum_norm_path, valve_profile

__all__ = [
    "ACTUATOR_NAMES",
    "COMMAND_NAMES",
    "FIXED",
    "Q_ALL_NAMES",
    "Q_U_NAMES",
    "ConfigurationError",
    "Controller",
    "DesiredTrajectory",
    "DivergenceError",
    "ModelError",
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
    "allocation_bounds",
    "closure_residual",
    "compute_dynamics",
    "compute_kinematics",
    "configuration",
    "constraint_jacobians",
    "default_params_dict",
    "desired_trajectory",
    "load_params",
    "make_run_allocator",
    "minimum_norm_path",
    "reduced_dynamics",
    "simulate",
    "summarize",
    "tool_pose",
    "valve_friction",
    "valve_profile",
]
