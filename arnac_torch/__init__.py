"""arnac_torch: ACROA + RBF neural-network adaptive control of robot manipulators, in PyTorch.

The public surface is listed in ``__all__``; everything else is internal.
"""

from . import optim
from ._version import __version__
from .controllers import PD, AdaptiveRBF, ComputedTorque, Controller, make_controller, registry
from .controllers.rbfnn import RBFNN
from .controllers.registry import register as register_controller
from .deploy.checkpoint import (
    CheckpointError,
    checkpoint_info,
    load_controller,
    load_rbf,
    rollout_spec,
    save_controller,
)
from .paper import GAINS, Gains
from .pipeline.config import ConfigError
from .pipeline.pretrain import PretrainProblem, pretrain
from .robots import RigidBodyRobot, RobotError, RobotModel, TwoLinkArm, load_robot
from .sim.scenario import Scenario
from .sim.simulation import Rollout, RolloutSpec, rmse, simulate
from .sim.trajectory import SineSum, auto_trajectory, paper_trajectory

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
    "rollout_spec",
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


def __getattr__(name: str):
    # The exporter pulls in torch._inductor: imported on first use, not with the package (and
    # not before ``python -m arnac_torch.export`` runs it as __main__).
    if name == "export_controller":
        from .deploy.export import export_controller

        return export_controller
    raise AttributeError(f"module 'arnac_torch' has no attribute {name!r}")
