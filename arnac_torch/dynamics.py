"""Batched rigid-body dynamics of the planar two-link arm (paper §4, SPEC §1).

Every method works over arbitrary leading dimensions: ``q`` and ``qd`` are ``[..., 2]``.
The tip mass ``m2`` may be a float or a tensor broadcastable to ``q[..., 0]`` so that each
robot of a batch (or each time step) carries its own value; this is how the t >= 3 s mass
change of eq. 29 is applied.

The equation of motion is eq. 1: M(q) q̈ + C(q, q̇) q̇ + G(q) + F(q̇) + u = τ.
The gravity vector uses the corrected G1 = (m1+m2) g l1 cos q1 + m2 g l2 cos(q1+q2): the paper
prints cos q2 and G = [G1, G1], both typos (SPEC §1).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

Mass = float | Tensor

#: k·dt is not exact in binary; an event at 3 s must still start at the step k = 3000.
EVENT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class TwoLinkArm:
    """Two-link planar arm with point masses at the link tips (paper Table 1).

    Angles are measured from the horizontal; gravity acts in the plane of motion.
    ``viscous`` and ``coulomb`` are the friction coefficients of eq. 28 per joint.
    """

    m1: float = 2.0
    m2: float = 1.0
    l1: float = 0.8
    l2: float = 1.0
    g: float = 9.81
    viscous: tuple[float, float] = (10.0, 3.0)
    coulomb: tuple[float, float] = (0.4, 0.1)

    def __post_init__(self) -> None:
        for name in ("m1", "m2", "l1", "l2"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"TwoLinkArm.{name} must be > 0, got {value}")

    def _m2(self, m2: Mass | None) -> Mass:
        return self.m2 if m2 is None else m2

    def mass_matrix(self, q: Tensor, m2: Mass | None = None) -> Tensor:
        """M(q): ``q [..., 2] -> [..., 2, 2]``, symmetric positive definite (Property 1)."""
        m11, m12, m22 = self._mass_entries(q, self._m2(m2))
        row1 = torch.stack((m11, m12), dim=-1)
        row2 = torch.stack((m12, m22.expand_as(m12)), dim=-1)
        return torch.stack((row1, row2), dim=-2)

    def _mass_entries(self, q: Tensor, m2: Mass) -> tuple[Tensor, Tensor, Tensor]:
        c2 = torch.cos(q[..., 1])
        a = m2 * self.l2**2
        b = m2 * self.l1 * self.l2 * c2
        m11 = (self.m1 + m2) * self.l1**2 + a + 2 * b
        m22 = a + torch.zeros_like(c2)
        return m11, a + b, m22

    def coriolis(self, q: Tensor, qd: Tensor, m2: Mass | None = None) -> Tensor:
        """C(q, q̇) of eq. 1 as a matrix: ``[..., 2, 2]``; ``C @ q̇`` is the Coriolis torque."""
        h = self._m2(m2) * self.l1 * self.l2 * torch.sin(q[..., 1])
        c11 = -h * qd[..., 1]
        c12 = -h * (qd[..., 0] + qd[..., 1])
        c21 = h * qd[..., 0]
        row1 = torch.stack((c11, c12), dim=-1)
        row2 = torch.stack((c21, torch.zeros_like(c21)), dim=-1)
        return torch.stack((row1, row2), dim=-2)

    def coriolis_torque(self, q: Tensor, qd: Tensor, m2: Mass | None = None) -> Tensor:
        """C(q, q̇) q̇ without forming the matrix: ``[..., 2]``."""
        h = self._m2(m2) * self.l1 * self.l2 * torch.sin(q[..., 1])
        qd1, qd2 = qd[..., 0], qd[..., 1]
        return torch.stack((-h * qd2 * (2 * qd1 + qd2), h * qd1 * qd1), dim=-1)

    def gravity(self, q: Tensor, m2: Mass | None = None) -> Tensor:
        """G(q) with the corrected G1 (SPEC §1): ``[..., 2]``."""
        m2 = self._m2(m2)
        g2 = m2 * self.g * self.l2 * torch.cos(q[..., 0] + q[..., 1])
        g1 = (self.m1 + m2) * self.g * self.l1 * torch.cos(q[..., 0]) + g2
        return torch.stack((g1, g2), dim=-1)

    def friction(self, qd: Tensor) -> Tensor:
        """F(q̇) of eq. 28, viscous plus Coulomb: ``[..., 2]``."""
        viscous = qd.new_tensor(self.viscous)
        coulomb = qd.new_tensor(self.coulomb)
        return viscous * qd + coulomb * torch.sign(qd)

    def bias_torque(
        self, q: Tensor, qd: Tensor, m2: Mass | None = None, friction: bool = True
    ) -> Tensor:
        """C(q, q̇) q̇ + G(q) (+ F(q̇)): everything in eq. 1 that is not inertial."""
        bias = self.coriolis_torque(q, qd, m2) + self.gravity(q, m2)
        return bias + self.friction(qd) if friction else bias

    def forward_dynamics(
        self,
        q: Tensor,
        qd: Tensor,
        tau: Tensor,
        m2: Mass | None = None,
        disturbance: Tensor | None = None,
        friction: bool = True,
    ) -> Tensor:
        """Solve eq. 1 for q̈: ``[..., 2]``. ``disturbance`` is u of eq. 30 (``[..., 2]``)."""
        m11, m12, m22 = self._mass_entries(q, self._m2(m2))
        rhs = tau - self.bias_torque(q, qd, m2, friction)
        if disturbance is not None:
            rhs = rhs - disturbance
        # Closed-form 2x2 inverse: an order of magnitude cheaper than a batched solve.
        det = m11 * m22 - m12 * m12
        r1, r2 = rhs[..., 0], rhs[..., 1]
        return torch.stack((m22 * r1 - m12 * r2, m11 * r2 - m12 * r1), dim=-1) / det[..., None]

    def inverse_dynamics(
        self,
        q: Tensor,
        qd: Tensor,
        qdd: Tensor,
        m2: Mass | None = None,
        disturbance: Tensor | None = None,
        friction: bool = True,
    ) -> Tensor:
        """τ of eq. 1 that produces ``qdd``: ``[..., 2]``."""
        mass = self.mass_matrix(q, m2)
        tau = (mass @ qdd[..., None])[..., 0] + self.bias_torque(q, qd, m2, friction)
        return tau if disturbance is None else tau + disturbance

    def energy(self, q: Tensor, qd: Tensor, m2: Mass | None = None) -> Tensor:
        """Kinetic plus potential energy (zero height at the base): ``[...]``."""
        mass = self.mass_matrix(q, m2)
        kinetic = 0.5 * (qd[..., None, :] @ mass @ qd[..., :, None])[..., 0, 0]
        m2 = self._m2(m2)
        y1 = self.l1 * torch.sin(q[..., 0])
        y2 = y1 + self.l2 * torch.sin(q[..., 0] + q[..., 1])
        return kinetic + self.g * (self.m1 * y1 + m2 * y2)

    def tip_positions(self, q: Tensor) -> tuple[Tensor, Tensor]:
        """Cartesian positions of the elbow and the end effector: two ``[..., 2]``."""
        elbow = self.l1 * torch.stack((torch.cos(q[..., 0]), torch.sin(q[..., 0])), dim=-1)
        q12 = q[..., 0] + q[..., 1]
        tip = elbow + self.l2 * torch.stack((torch.cos(q12), torch.sin(q12)), dim=-1)
        return elbow, tip


@dataclass(frozen=True)
class Scenario:
    """The paper's perturbations (SPEC §1), each switchable.

    An event is on from the first control step whose start time t_k satisfies its condition
    (SPEC §2); ``None`` switches it off. Friction (eq. 28) acts from t = 0 when enabled.
    """

    friction: bool = True
    mass_change_time: float | None = 3.0  # eq. 29
    m2_after: float = 1.5
    disturbance_time: float | None = 6.0  # eq. 30
    disturbance_amplitude: tuple[float, float] = (2.0, 10.0)
    disturbance_frequency: float = 10.0

    @classmethod
    def design_model(cls, **overrides) -> Scenario:
        """What the designer knows in advance (SPEC §4): friction, no mass change, no u."""
        return cls(**{"mass_change_time": None, "disturbance_time": None, **overrides})

    @classmethod
    def nominal(cls) -> Scenario:
        """No friction and no events: the exact model the CTC law assumes."""
        return cls(friction=False, mass_change_time=None, disturbance_time=None)

    def tip_mass(self, arm: TwoLinkArm, t_k: Tensor) -> Tensor:
        """m2 in force during each step starting at ``t_k [...]``."""
        if self.mass_change_time is None:
            return torch.full_like(t_k, arm.m2)
        return torch.where(
            t_k >= self.mass_change_time - EVENT_TOLERANCE, self.m2_after, arm.m2
        ).to(t_k.dtype)

    def disturbance(self, t: Tensor, t_k: Tensor | None = None) -> Tensor:
        """u(t) of eq. 30 ``[..., 2]``; zero before the step ``t_k`` (default ``t``) turns it on."""
        a1, a2 = self.disturbance_amplitude
        w = self.disturbance_frequency
        u = torch.stack((a1 * torch.cos(w * t), a2 * torch.sin(w * t)), dim=-1)
        if self.disturbance_time is None:
            return torch.zeros_like(u)
        on = (t if t_k is None else t_k) >= self.disturbance_time - EVENT_TOLERANCE
        return u * on.unsqueeze(-1).to(u.dtype)
