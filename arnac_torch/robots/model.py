"""The immutable rigid-body model of a serial chain (Pinocchio's ``Model``): tensors built once
from a URDF's :class:`~arnac_torch.robots.urdf.ChainData`; the algorithms (``dynamics.py``,
``joint_major.py``) are functions over it and never change it.

Body i is the child link of moving joint i with all links rigidly attached to it; its parent is
body i − 1; the root link's frame is the world frame (gravity ``g`` in it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from .urdf import ChainData, RobotError


@dataclass(frozen=True, eq=False)
class RigidBodyModel:
    """Constants of the dynamics, in the model's dtype and device (``[n, ...]`` per joint)."""

    dof: int
    all_revolute: bool
    #: R_tree R_joint(q) = A + sin q B + cos q C (Rodrigues, folded at load): ``[3, n, 3, 3]``
    rodrigues: Tensor
    p_tree: Tensor  # [n, 3] joint i's origin in body i − 1
    d: Tensor  # [n, 3] prismatic: p_joint(q) = p_tree + q d
    axis: Tensor  # [n, 3] joint axes in the body frames
    revolute: Tensor  # [n] 1.0 revolute / continuous, 0.0 prismatic
    mass: Tensor  # [n]
    com: Tensor  # [n, 3] in the body frames
    inertia_com: Tensor  # [n, 3, 3] about the COM, body axes
    g: Tensor  # (3,) gravity in the root frame
    base_acc: Tensor  # (0, −g): the base accelerates at −g (RBDA §5.3)
    end_body: int
    end_offset: Tensor  # [3, 4] end_link in its body's frame
    payload_body: int
    payload_pos: Tensor  # (3,) payload_link's origin in its body's frame
    payload_onehot: Tensor  # [n]
    eye3: Tensor
    lower_mask: Tensor  # [n, n] bool, j ≤ i
    homogeneous_row: Tensor  # [1, 4] (0, 0, 0, 1)


def rodrigues_constants(chain: ChainData) -> tuple[np.ndarray, ...]:
    """Per joint A, B, C ``[n, 3, 3]`` and d ``[n, 3]`` (float64 NumPy): R_tree R_joint(q) =
    A + sin q B + cos q C; prismatic R = A = R_tree and p = p_tree + q d."""
    n = chain.dof
    a_const, b_const, c_const = np.zeros((n, 3, 3)), np.zeros((n, 3, 3)), np.zeros((n, 3, 3))
    d_const = np.zeros((n, 3))
    for i in range(n):
        rot, axis = chain.tree_rotations[i], chain.axes[i]
        skew = np.array(
            [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
        )
        if chain.joint_types[i] != "prismatic":
            a_const[i] = rot @ (np.eye(3) + skew @ skew)
            b_const[i] = rot @ skew
            c_const[i] = -rot @ skew @ skew
        else:
            a_const[i] = rot
            d_const[i] = rot @ axis
    return a_const, b_const, c_const, d_const


def check_gravity(where: str, gravity) -> np.ndarray:
    """``gravity`` as 3 finite floats, or a one-line RobotError."""
    try:
        if isinstance(gravity, Tensor):
            gravity = gravity.detach().cpu().tolist()
        g = np.asarray(gravity, dtype=float)
        ok = g.shape == (3,) and bool(np.all(np.isfinite(g)))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise RobotError(
            f"{where}: gravity must be 3 finite numbers (x, y, z) in the root frame, "
            f"got {gravity!r}"
        )
    return g


def build_model(
    chain: ChainData, gravity: np.ndarray, dtype: torch.dtype, device: torch.device
) -> RigidBodyModel:
    """The model of ``chain`` under ``gravity`` (3 floats, checked by :func:`check_gravity`)."""
    n = chain.dof

    def t(x) -> Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype, device=device)

    a_const, b_const, c_const, d_const = rodrigues_constants(chain)
    revolute = np.array([jt != "prismatic" for jt in chain.joint_types])
    end_body, end_pose = chain.frame(chain.end_link, role="end_link")
    payload_body, payload_pose = chain.frame(chain.payload_link, role="payload_link")
    return RigidBodyModel(
        dof=n,
        all_revolute=bool(revolute.all()),
        rodrigues=t(np.stack([a_const, b_const, c_const], axis=0)),
        p_tree=t(chain.tree_translations),
        d=t(d_const),
        axis=t(chain.axes),
        revolute=t(revolute.astype(float)),
        mass=t(chain.mass),
        com=t(chain.com),
        inertia_com=t(chain.inertia_com),
        g=t(gravity),
        base_acc=t(np.concatenate([np.zeros(3), -gravity])),
        end_body=end_body,
        end_offset=t(end_pose[:3]),
        payload_body=payload_body,
        payload_pos=t(payload_pose[:3, 3]),
        payload_onehot=t(np.eye(n)[payload_body]),
        eye3=t(np.eye(3)),
        lower_mask=torch.as_tensor(np.tril(np.ones((n, n), dtype=bool)), device=device),
        homogeneous_row=t([[0.0, 0.0, 0.0, 1.0]]),
    )


__all__ = ["RigidBodyModel", "build_model", "check_gravity", "rodrigues_constants"]
