"""arnac_torch: ACROA + RBF neural-network adaptive control of robot manipulators, in PyTorch.

The public surface is listed in ``__all__``; everything else is internal.
"""

__version__ = "0.2.0"

from .controllers import CONTROLLERS, PD, AdaptiveRBF, ComputedTorque, Controller, make_controller
from .rbfnn import RBFNN, CheckpointError, load_rbf
from .robots import RobotModel, TwoLinkArm, load_robot
from .scenario import Scenario
from .simulation import Rollout, RolloutSpec, rmse, simulate
from .trajectory import SineSum, auto_trajectory, paper_trajectory

__all__ = [
    "__version__",
    "load_robot",
    "RobotModel",
    "TwoLinkArm",
    "Scenario",
    "SineSum",
    "paper_trajectory",
    "auto_trajectory",
    "RBFNN",
    "load_rbf",
    "CheckpointError",
    "Controller",
    "ComputedTorque",
    "PD",
    "AdaptiveRBF",
    "CONTROLLERS",
    "make_controller",
    "RolloutSpec",
    "Rollout",
    "simulate",
    "rmse",
]
