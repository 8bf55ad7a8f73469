"""arnac_torch: ACROA + RBF neural-network adaptive control of robot manipulators, in PyTorch.

The public surface is listed in ``__all__``; everything else is internal.
"""

__version__ = "0.1.0"

from .controllers import CONTROLLERS, PD, AdaptiveRBF, ComputedTorque, Controller, make_controller
from .dynamics import Scenario, TwoLinkArm
from .rbfnn import RBFNN, CheckpointError, load_rbf
from .simulation import Rollout, rmse, simulate
from .trajectory import SineSum, make_trajectory, paper_trajectory

__all__ = [
    "__version__",
    "TwoLinkArm",
    "Scenario",
    "SineSum",
    "paper_trajectory",
    "make_trajectory",
    "RBFNN",
    "load_rbf",
    "CheckpointError",
    "Controller",
    "ComputedTorque",
    "PD",
    "AdaptiveRBF",
    "CONTROLLERS",
    "make_controller",
    "Rollout",
    "simulate",
    "rmse",
]
