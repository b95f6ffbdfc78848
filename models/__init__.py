"""The planar UVMS of the paper: kinematics, dynamics, thrusters, trajectory, controller, plant.

>>> from models import simulate                                  # doctest: +SKIP
>>> simulate("fixed", duration=30.0).summary["max_abs_tau"]      # doctest: +SKIP

Allocators are used only through :mod:`allocation`'s interface (by registry name, or an
:class:`allocation.Allocator`). The paper's allocation set-up for this vehicle (its
``W_fixed``, the joints of its objective, its Taguchi settings) is :mod:`models.paper`:
by name, ``"fixed"`` is ``wpi`` with ``W_fixed`` and ``"taguchi"`` the paper's search.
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
from .simulation import SimulationResult, make_run_allocator, simulate, summarize
from .thrusters import COMMAND_NAMES, ThrusterActuatorModel, ThrusterModel
from .trajectory import DesiredTrajectory, desired_trajectory, minimum_norm_path, valve_profile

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
    "counted_joints",
    "default_params_dict",
    "desired_trajectory",
    "fixed_allocator",
    "load_params",
    "make_paper_allocator",
    "make_run_allocator",
    "minimum_norm_path",
    "reduced_dynamics",
    "simulate",
    "summarize",
    "taguchi_allocator",
    "tool_pose",
    "valve_friction",
    "valve_profile",
    "w_fixed",
]
