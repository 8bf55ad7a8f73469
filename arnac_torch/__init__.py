"""arnac_torch: ACROA + RBF neural-network adaptive control of robot manipulators, in PyTorch.

The public surface is listed in ``__all__``; everything else is internal.
"""

__version__ = "0.3.0"

from . import optim
from .checkpoint import (
    CheckpointError,
    checkpoint_info,
    load_controller,
    load_plant,
    load_rbf,
    save_controller,
)
from .config import ConfigError
from .controllers import PD, AdaptiveRBF, ComputedTorque, Controller, make_controller, registry
from .controllers.registry import register as register_controller
from .export import export_controller
from .paper import GAINS, Gains
from .pretrain import PretrainProblem, pretrain
from .rbfnn import RBFNN
from .robots import RigidBodyRobot, RobotError, RobotModel, TwoLinkArm, load_robot
from .scenario import Scenario
from .simulation import Rollout, RolloutSpec, rmse, simulate
from .trajectory import SineSum, auto_trajectory, paper_trajectory

__all__ = [
    "__version__",
    "load_robot",
    "RobotModel",
    "RigidBodyRobot",
    "RobotError",
    "TwoLinkArm",
    "Scenario",
    "SineSum",
    "paper_trajectory",
    "auto_trajectory",
    "RBFNN",
    "load_rbf",
    "CheckpointError",
    "ConfigError",
    "Controller",
    "ComputedTorque",
    "PD",
    "AdaptiveRBF",
    "Gains",
    "GAINS",
    "registry",
    "register_controller",
    "make_controller",
    "save_controller",
    "load_controller",
    "load_plant",
    "checkpoint_info",
    "export_controller",
    "PretrainProblem",
    "pretrain",
    "optim",
    "RolloutSpec",
    "Rollout",
    "simulate",
    "rmse",
]
