"""The paper's planar two-link arm in closed form (paper §4, Table 1).

The same arm is shipped as ``robots/assets/two_link.urdf`` and loads through
:func:`arnac_torch.load_robot`; the two agree to round-off (``tests/test_robots.py``). This module
keeps the closed form because it is what the paper prints and it is an order of magnitude
cheaper per call (a 2x2 solve instead of RNEA + CRBA + Cholesky).

Every method works over arbitrary leading dimensions: ``q`` and ``qd`` are ``[..., 2]``.
``payload`` is an extra point mass (kg) at the tip, a float or a tensor broadcastable to
``q[..., 0]``: the paper's mass change m2: 1 → 1.5 kg (eq. 29) is a payload of 0.5 kg.

The equation of motion is eq. 1: M(q) q̈ + C(q, q̇) q̇ + G(q) + F(q̇) + u = τ. The gravity
vector uses the corrected G1 = (m1+m2) g l1 cos q1 + m2 g l2 cos(q1+q2): the paper prints cos q2
and G = [G1, G1], both typos (what a rigid-body library computes for this arm).

Geometry, as in the URDF: the arm moves in the x–z plane of the base, gravity along −z, joint
angles from the horizontal +x axis, both joint axes along −y (a positive angle lifts the link).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor

from .base import RobotModel, net_torque

Mass = float | Tensor


@dataclass(frozen=True, eq=False)
class TwoLinkArm(RobotModel):
    """Two-link planar arm with point masses at the link tips (paper Table 1).

    ``viscous`` and ``coulomb`` are the friction coefficients of eq. 28 per joint. A batch of
    arms that differ in their masses and friction (the K draws of a distribution as one
    rollout, :func:`~arnac_torch.robots.model_error.stack_robots`) has ``m1``, ``m2`` as
    tensors ``[B]`` and the coefficients as ``[B, 2]``: robot b of a batch is arm b.
    """

    m1: Mass = 2.0
    m2: Mass = 1.0
    l1: float = 0.8
    l2: float = 1.0
    g: float = 9.81
    viscous_coefficients: tuple[float, float] | Tensor = (10.0, 3.0)
    coulomb_coefficients: tuple[float, float] | Tensor = (0.4, 0.1)

    name = "two_link"
    urdf = "two_link"
    dof = 2
    joint_names = ("joint1", "joint2")
    end_link = "tip"
    payload_link = "tip"

    def __post_init__(self) -> None:
        for name in ("m1", "m2", "l1", "l2"):
            value = getattr(self, name)
            if not bool(torch.all(torch.as_tensor(value) > 0)):
                raise ValueError(f"TwoLinkArm.{name} must be > 0, got {value}")

    def per_robot_tensors(self) -> tuple[Tensor, ...]:
        """The masses and friction coefficients that are per robot of a batch (tensors)."""
        values = (self.m1, self.m2, self.viscous_coefficients, self.coulomb_coefficients)
        return tuple(v for v in values if isinstance(v, Tensor))

    # -- the RobotModel data ---------------------------------------------------------------
    @property
    def viscous(self) -> Tensor:
        return torch.as_tensor(self.viscous_coefficients, dtype=torch.float64)

    @property
    def coulomb(self) -> Tensor:
        return torch.as_tensor(self.coulomb_coefficients, dtype=torch.float64)

    @property
    def gravity_vector(self) -> Tensor:
        return torch.tensor([0.0, 0.0, -self.g], dtype=torch.float64)

    @property
    def joint_limits(self) -> Tensor:
        return torch.tensor([[-torch.inf, torch.inf]] * 2, dtype=torch.float64)

    def with_friction(self, viscous=None, coulomb=None) -> TwoLinkArm:
        def pair(value, default):
            if value is None:
                return default
            values = [float(value)] * 2 if isinstance(value, (int, float)) else list(value)
            if len(values) != 2:
                raise ValueError(f"friction needs a number or 2 coefficients, got {value!r}")
            return tuple(float(v) for v in values)

        return dataclasses.replace(
            self,
            viscous_coefficients=pair(viscous, self.viscous_coefficients),
            coulomb_coefficients=pair(coulomb, self.coulomb_coefficients),
        )

    def _m1(self, q: Tensor) -> Mass:
        return _like(self.m1, q)

    def _m2(self, payload: Mass | None, q: Tensor) -> Mass:
        m2 = _like(self.m2, q)
        return m2 if payload is None else m2 + payload

    # -- dynamics --------------------------------------------------------------------------
    def _mass_entries(self, q: Tensor, m2: Mass) -> tuple[Tensor, Tensor, Tensor]:
        c2 = torch.cos(q[..., 1])
        a = m2 * self.l2**2
        b = m2 * self.l1 * self.l2 * c2
        m11 = (self._m1(q) + m2) * self.l1**2 + a + 2 * b
        m22 = a + torch.zeros_like(c2)
        return m11, a + b, m22

    def mass_matrix(self, q: Tensor, payload: Mass | None = None) -> Tensor:
        """M(q): ``q [..., 2] -> [..., 2, 2]``, symmetric positive definite (Property 1)."""
        m11, m12, m22 = self._mass_entries(q, self._m2(payload, q))
        row1 = torch.stack((m11, m12), dim=-1)
        row2 = torch.stack((m12, m22.expand_as(m12)), dim=-1)
        return torch.stack((row1, row2), dim=-2)

    def coriolis(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """C(q, q̇) of eq. 1 as a matrix: ``[..., 2, 2]``; ``C @ q̇`` is the Coriolis torque."""
        h = self._m2(payload, q) * self.l1 * self.l2 * torch.sin(q[..., 1])
        c11 = -h * qd[..., 1]
        c12 = -h * (qd[..., 0] + qd[..., 1])
        c21 = h * qd[..., 0]
        row1 = torch.stack((c11, c12), dim=-1)
        row2 = torch.stack((c21, torch.zeros_like(c21)), dim=-1)
        return torch.stack((row1, row2), dim=-2)

    def coriolis_torque(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """C(q, q̇) q̇ without forming the matrix: ``[..., 2]``."""
        h = self._m2(payload, q) * self.l1 * self.l2 * torch.sin(q[..., 1])
        qd1, qd2 = qd[..., 0], qd[..., 1]
        return torch.stack((-h * qd2 * (2 * qd1 + qd2), h * qd1 * qd1), dim=-1)

    def gravity(self, q: Tensor, payload: Mass | None = None) -> Tensor:
        """G(q) with the corrected G1: ``[..., 2]``."""
        m2 = self._m2(payload, q)
        g2 = m2 * self.g * self.l2 * torch.cos(q[..., 0] + q[..., 1])
        g1 = (self._m1(q) + m2) * self.g * self.l1 * torch.cos(q[..., 0]) + g2
        return torch.stack((g1, g2), dim=-1)

    def friction(self, qd: Tensor) -> Tensor:
        """F(q̇) of eq. 28, viscous plus Coulomb: ``[..., 2]``."""
        viscous = _like(self.viscous_coefficients, qd, per_joint=True)
        coulomb = _like(self.coulomb_coefficients, qd, per_joint=True)
        return viscous * qd + coulomb * torch.sign(qd)

    def forward_dynamics(
        self,
        q: Tensor,
        qd: Tensor,
        tau: Tensor,
        payload: Mass | None = None,
        disturbance: Tensor | None = None,
        friction: bool = True,
    ) -> Tensor:
        """Solve eq. 1 for q̈: ``[..., 2]``. ``disturbance`` is u of eq. 30 (``[..., 2]``)."""
        m11, m12, m22 = self._mass_entries(q, self._m2(payload, q))
        rhs = net_torque(tau, self.bias_torque(q, qd, payload, friction), disturbance)
        # Closed-form 2x2 inverse: an order of magnitude cheaper than a batched solve.
        det = m11 * m22 - m12 * m12
        r1, r2 = rhs[..., 0], rhs[..., 1]
        return torch.stack((m22 * r1 - m12 * r2, m11 * r2 - m12 * r1), dim=-1) / det[..., None]

    def energy(self, q: Tensor, qd: Tensor, payload: Mass | None = None) -> Tensor:
        """Kinetic plus potential energy (zero height at the base): ``[...]``."""
        mass = self.mass_matrix(q, payload)
        kinetic = 0.5 * (qd[..., None, :] @ mass @ qd[..., :, None])[..., 0, 0]
        z1 = self.l1 * torch.sin(q[..., 0])
        z2 = z1 + self.l2 * torch.sin(q[..., 0] + q[..., 1])
        return kinetic + self.g * (self._m1(q) * z1 + self._m2(payload, q) * z2)

    def end_pose(self, q: Tensor) -> Tensor:
        """Pose of the tip in the base frame: ``[..., 4, 4]`` (rotation about −y by q1 + q2)."""
        q12 = q[..., 0] + q[..., 1]
        c, s = torch.cos(q12), torch.sin(q12)
        x = self.l1 * torch.cos(q[..., 0]) + self.l2 * c
        z = self.l1 * torch.sin(q[..., 0]) + self.l2 * s
        zero, one = torch.zeros_like(c), torch.ones_like(c)
        rows = (
            (c, zero, -s, x),
            (zero, one, zero, zero),
            (s, zero, c, z),
            (zero, zero, zero, one),
        )
        return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def _like(value, x: Tensor, per_joint: bool = False):
    """A parameter as ``x`` (``q`` or ``qd``, ``[B, ..., 2]``) uses it: a float stays one, a
    tuple becomes a tensor in ``x``'s dtype and device; a batch's values (``[B]`` masses,
    ``[B, 2]`` coefficients) get robot b on ``x``'s leading dimension."""
    if isinstance(value, tuple | list):
        return x.new_tensor(value)
    if not isinstance(value, Tensor):  # a number (which dynamo may trace as a 0-d tensor)
        return value
    value = value.to(dtype=x.dtype, device=x.device)
    if value.dim() != 1 + per_joint:
        return value
    rank = x.dim() - (0 if per_joint else 1)  # of qd, or of q[..., 0]
    return value.reshape(value.shape[0], *(1,) * (rank - value.dim()), *value.shape[1:])
