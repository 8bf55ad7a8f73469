"""How stiff a plant is: the fastest decay rate of its linearised unforced dynamics.

Linearised about a configuration q at rest with τ = G(q), the plant of eq. 1 with viscous
friction F = D q̇ (D = diag(viscous), the URDF's ``<dynamics damping>``) is
M(q) δq̈ + D δq̇ = 0 (gravity's stiffness ∂G/∂q adds rates of order sqrt(g/l) ~ 10 1/s, far
below the ones that matter here). Its velocity modes decay at the eigenvalues λ of M(q)⁻¹D;
an explicit integrator of step h is stable on them only while λh stays below its limit
(RK4: 2.785, Euler: 2). A vendor URDF that puts 10 N·m·s/rad of damping on a light wrist
makes λ ~ 1e4 1/s, and RK4 at 1 ms blows up in two steps.

:func:`damping_rate` takes the largest λ over a set of configurations across the joint
ranges (the middle and a fixed draw of others), with the joint that dominates its mode;
:func:`closed_loop_rate` is the same number for a linear feedback (K_p, K_d) on top.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .base import RobotModel

#: Configurations besides the middle of the ranges, drawn uniformly (seeded: the same set in
#: every process); continuous joints are drawn over [-π, π].
SAMPLES = 64


@dataclass(frozen=True)
class DampingRate:
    """The largest eigenvalue of M(q)⁻¹D over the configurations tried."""

    rate: float  # 1/s; 0 without damping
    joint: str | None  # the joint with the largest share of that mode (None when rate = 0)
    q: tuple[float, ...]  # the configuration where it was found

    def as_dict(self) -> dict:
        return {"rate": self.rate, "joint": self.joint, "q": list(self.q)}


def configurations(robot: RobotModel, samples: int = SAMPLES, seed: int = 0) -> Tensor:
    """The middle of the joint ranges (0 for a continuous joint), then ``samples`` uniform
    draws inside them: ``[1 + samples, n]`` float64."""
    limits = robot.joint_limits.detach().to(dtype=torch.float64, device="cpu")
    finite = torch.isfinite(limits)
    lo = torch.where(finite[:, 0], limits[:, 0], -math.pi)
    hi = torch.where(finite[:, 1], limits[:, 1], math.pi)
    middle = torch.where(finite.all(-1), 0.5 * (limits[:, 0] + limits[:, 1]), 0.0)
    u = torch.rand(
        samples, robot.dof, generator=torch.Generator().manual_seed(seed), dtype=torch.float64
    )
    return torch.cat([middle[None], lo + u * (hi - lo)])


def _mass(robot: RobotModel, q: Tensor) -> Tensor:
    return robot.mass_matrix(q.to(dtype=robot.dtype, device=robot.device)).detach().double().cpu()


def damping_rate(robot: RobotModel, q: Tensor | None = None) -> DampingRate:
    """max over ``q [K, n]`` (default :func:`configurations`) of the largest eigenvalue of
    M(q)⁻¹D, by the symmetric form L⁻¹ D L⁻ᵀ (M = L Lᵀ)."""
    q = configurations(robot) if q is None else q.to(torch.float64)
    damping = robot.viscous.detach().double().cpu()
    if not bool((damping > 0).any()):
        return DampingRate(0.0, None, tuple(q[0].tolist()))
    chol = torch.linalg.cholesky(_mass(robot, q))
    eye = torch.eye(robot.dof, dtype=torch.float64).expand_as(chol)
    inv = torch.linalg.solve_triangular(chol, eye, upper=False)  # L⁻¹
    sym = inv @ torch.diag(damping) @ inv.transpose(-1, -2)
    values, vectors = torch.linalg.eigh(sym)
    k = int(values[:, -1].argmax())
    # the mode in joint coordinates: v = L⁻ᵀ w
    mode = inv[k].transpose(-1, -2) @ vectors[k, :, -1]
    joint = robot.joint_names[int(mode.abs().argmax())]
    return DampingRate(float(values[k, -1]), joint, tuple(q[k].tolist()))


def closed_loop_rate(robot: RobotModel, kp: Tensor, kd: Tensor, q: Tensor | None = None) -> float:
    """The fastest |eigenvalue| of M δq̈ + (D + K_d) δq̇ + K_p δq = 0 at ``q [n]`` (default the
    middle of the ranges): the rate a linear feedback, sampled every dt, has to keep up with."""
    q = configurations(robot, 0)[0] if q is None else q.to(torch.float64)
    n = robot.dof
    mass = _mass(robot, q)
    kp = torch.as_tensor(kp, dtype=torch.float64).expand(n)
    damping = robot.viscous.detach().double().cpu() + torch.as_tensor(kd, dtype=torch.float64)
    stiff = torch.linalg.solve(mass, torch.diag(kp))
    damp = torch.linalg.solve(mass, torch.diag(damping.expand(n)))
    top = torch.cat([torch.zeros(n, n, dtype=torch.float64), torch.eye(n, dtype=torch.float64)], 1)
    system = torch.cat([top, torch.cat([-stiff, -damp], 1)])
    return float(torch.linalg.eigvals(system).abs().max())
