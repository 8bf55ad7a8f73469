"""Plant model error: the robot a controller runs on, with its inertias and friction off.

A model's data are immutable; :func:`with_model_error` returns a new model whose link masses,
centres of mass (their offset from the link frame), rotational inertias about the COM and
friction coefficients are the modelled ones times factors, one per link / joint of the chain
(1 = as modelled). A payload event adds its point mass on top of the scaled link.

The closed-form two-link arm has point masses at the link tips: its mass and friction factors
apply exactly (m_i · f_i); a centre-of-mass or inertia factor other than 1 needs the rigid-body
model of the same arm (``robot.dynamics: rigid_body``) and is refused with one line.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from .base import RobotModel
from .two_link import TwoLinkArm

Factors = float | Sequence[float]


@dataclass(frozen=True)
class ModelError:
    """Scale factors of the plant against the design model (1 = as modelled): ``mass``,
    ``com`` and ``inertia`` per link of the chain, ``viscous`` and ``coulomb`` per joint; a
    number applies to every link / joint."""

    mass: Factors = 1.0
    com: Factors = 1.0
    inertia: Factors = 1.0
    viscous: Factors = 1.0
    coulomb: Factors = 1.0

    def factors(self, name: str, n: int) -> np.ndarray:
        """The ``name`` factors as ``n`` numbers; ValueError, one line, for a wrong length or
        a factor <= 0 (a negative mass or inertia is no robot)."""
        value = getattr(self, name)
        arr = np.atleast_1d(np.asarray(value, dtype=float))
        if arr.ndim != 1 or arr.size not in (1, n):
            raise ValueError(
                f"model_error.{name} needs a number or {n} factors (one per link), got {value!r}"
            )
        if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ValueError(f"model_error.{name} factors must be finite and > 0, got {value!r}")
        return np.broadcast_to(arr, (n,)).astype(float)

    def is_identity(self, n: int) -> bool:
        return all(np.all(self.factors(f.name, n) == 1.0) for f in dataclasses.fields(self))


def with_model_error(robot: RobotModel, error: ModelError | None) -> RobotModel:
    """``robot`` with ``error`` applied (``robot`` itself when every factor is 1)."""
    n = robot.dof
    if error is None or error.is_identity(n):
        return robot
    if robot.batched:
        raise ValueError(
            f"model_error: {robot.name!r} is a batch of arms (per-robot links or masses); "
            "apply the error to each arm before stacking them"
        )
    mass, com, inertia = (error.factors(k, n) for k in ("mass", "com", "inertia"))
    viscous = (robot.viscous.detach().cpu().double().numpy() * error.factors("viscous", n)).tolist()
    coulomb = (robot.coulomb.detach().cpu().double().numpy() * error.factors("coulomb", n)).tolist()
    if isinstance(robot, TwoLinkArm):
        if np.any(com != 1.0) or np.any(inertia != 1.0):
            raise ValueError(
                "model_error.com/inertia: the closed-form two_link arm has point masses at the "
                "link tips (no COM offset nor inertia to scale); set robot.dynamics: rigid_body"
            )
        scaled = dataclasses.replace(robot, m1=robot.m1 * mass[0], m2=robot.m2 * mass[1])
        return scaled.with_friction(viscous, coulomb)
    chain = getattr(robot, "chain", None)
    if chain is None:
        raise ValueError(
            f"model_error: robot {robot.name!r} ({type(robot).__name__}) has no link data to "
            "scale (a RigidBodyRobot or the two_link arm)"
        )
    from .rigid_body import RigidBodyRobot

    scaled_chain = dataclasses.replace(
        chain,
        mass=chain.mass * mass,
        com=chain.com * com[:, None],
        inertia_com=chain.inertia_com * inertia[:, None, None],
    )
    return RigidBodyRobot(
        scaled_chain,
        gravity=robot.gravity_vector.detach().cpu().tolist(),
        dtype=robot.dtype,
        device=robot.device,
        viscous=viscous,
        coulomb=coulomb,
        algorithm=robot.algorithm,
        layout=robot.layout,
    )


def stack_robots(
    robots: Sequence[RobotModel], block: int, dtype=torch.float64, device=None
) -> RobotModel | None:
    """One plant for K blocks of ``block`` robots, block k on ``robots[k]`` (the K draws of a
    distribution as one batched rollout): the robot itself where all K are the same, the
    closed-form two-link arm with per-robot masses and friction where they differ in those
    only, a URDF arm with per-robot links and friction
    (:func:`~arnac_torch.robots.rigid_body.stack_arms`) where its geometry is shared, and None
    for any other mix (its K draws run one after another); its per-robot tensors in ``dtype``
    on ``device`` (the rollout's)."""
    first = robots[0]
    if all(r is first for r in robots):
        return first
    from .rigid_body import RigidBodyRobot, stack_arms

    if isinstance(first, RigidBodyRobot):
        stacked = stack_arms(robots, block)
        return None if stacked is None else stacked.to(dtype=dtype, device=device)
    if not all(isinstance(r, TwoLinkArm) and not r.batched for r in robots):
        return None
    if any((r.l1, r.l2, r.g) != (first.l1, first.l2, first.g) for r in robots):
        return None

    def per_robot(values) -> torch.Tensor:
        return torch.tensor(values, dtype=dtype, device=device).repeat_interleave(block, 0)

    return dataclasses.replace(
        first,
        m1=per_robot([r.m1 for r in robots]),
        m2=per_robot([r.m2 for r in robots]),
        viscous_coefficients=per_robot([r.viscous_coefficients for r in robots]),
        coulomb_coefficients=per_robot([r.coulomb_coefficients for r in robots]),
    )
