"""Robots: the interface (:class:`RobotModel`) and URDF serial arms (:class:`RigidBodyRobot`).

``load_robot(source, end_link=None, *, gravity=(0, 0, -9.81), dtype=torch.float64,
device="cpu", payload_link=None)`` reads a URDF path or a builtin name (``BUILTIN_ROBOTS``:
``two_link``, ``panda``, ``ur5``) into batched, float64, autograd-friendly rigid-body dynamics
(RNEA, CRBA, Cholesky forward dynamics), equal to Pinocchio to round-off. See SPEC §8.

Layers: ``urdf.py`` (file → ChainData) → ``model.py`` (the immutable RigidBodyModel) →
``dynamics.py`` (the algorithms, written once; the batch-major layout) and ``joint_major.py``
(a single robot's layout) → ``rigid_body.py`` (RigidBodyRobot, the RobotModel over them).
"""

from .base import Mass, RobotModel
from .model import RigidBodyModel
from .model_error import ModelError, with_model_error
from .rigid_body import RigidBodyRobot, load_robot
from .two_link import TwoLinkArm
from .urdf import BUILTIN_ROBOTS, BuiltinRobot, ChainData, RobotError, parse_chain

__all__ = [
    "BUILTIN_ROBOTS",
    "BuiltinRobot",
    "ChainData",
    "Mass",
    "ModelError",
    "RigidBodyModel",
    "RigidBodyRobot",
    "RobotError",
    "RobotModel",
    "TwoLinkArm",
    "load_robot",
    "parse_chain",
    "with_model_error",
]
