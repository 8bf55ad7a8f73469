"""Desired joint trajectories with analytic derivatives.

A trajectory is any callable ``t [...] -> Tensor [..., 3, n]`` returning the stack
(q_d, q̇_d, q̈_d). The simulator samples it once for the whole horizon, so anything with that
signature plugs in without touching the simulator.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from .. import names

Trajectory = Callable[[Tensor], Tensor]


@dataclass(frozen=True)
class SineSum:
    """q_d,i(t) = c_i + Σ_k a_ki sin(ω_ki t + φ_ki), one column per joint.

    ``amplitude``, ``frequency`` and ``phase`` are ``K x n`` nested sequences; ``centre`` has n
    entries (default 0).
    """

    amplitude: tuple[tuple[float, ...], ...]
    frequency: tuple[tuple[float, ...], ...]
    phase: tuple[tuple[float, ...], ...]
    centre: tuple[float, ...] | None = None

    @property
    def dof(self) -> int:
        return len(self.amplitude[0])

    def __call__(self, t: Tensor | float) -> Tensor:
        """(q_d, q̇_d, q̈_d) at times ``t [...]`` (a tensor, or a number: float64):
        ``[..., 3, n]``.

        >>> paper_trajectory()(0.0)  # q_d1 = 0.3 cos t + 0.7 sin 2t, q_d2 = 0.3 sin t + 0.7 cos 2t
        tensor([[ 0.3000,  0.7000],
                [ 1.4000,  0.3000],
                [-0.3000, -2.8000]], dtype=torch.float64)
        """
        if not isinstance(t, Tensor):
            t = torch.as_tensor(t, dtype=torch.float64)
        a, w, phi = (t.new_tensor(v) for v in (self.amplitude, self.frequency, self.phase))
        angle = w * t[..., None, None] + phi  # [..., K, n]
        s, c = torch.sin(angle), torch.cos(angle)
        q = (a * s).sum(-2)
        if self.centre is not None:
            q = q + t.new_tensor(self.centre)
        qd = (a * w * c).sum(-2)
        qdd = -(a * w * w * s).sum(-2)
        return torch.stack((q, qd, qdd), dim=-2)


def paper_trajectory() -> SineSum:
    """q_d1 = 0.3 cos t + 0.7 sin 2t, q_d2 = 0.3 sin t + 0.7 cos 2t (paper §4)."""
    half_pi = math.pi / 2
    return SineSum(
        amplitude=((0.3, 0.3), (0.7, 0.7)),
        frequency=((1.0, 1.0), (2.0, 2.0)),
        phase=((half_pi, 0.0), (0.0, half_pi)),
    )


#: A continuous joint has no range; ``auto`` treats it as a half-range of this many radians.
CONTINUOUS_HALF_RANGE = 1.0


def auto_trajectory(
    joint_limits: Tensor,
    velocity_limits: Tensor | None = None,
    *,
    amplitude: float = 0.5,
    frequencies: Sequence[float] = (1.0, 2.0),
    margin: float = 0.1,
) -> SineSum:
    """The paper's two-sine pattern for any robot, kept inside its limits.

    Per joint i: q_d,i = c_i + A_i (0.3 · cos|sin(ω1 t) + 0.7 · sin|cos(ω2 t)) (the paper's
    weights; odd joints start as the paper's joint 1, even ones as its joint 2), around the
    middle c_i of the joint's range. A_i = ``amplitude`` × the half-range, capped so that
    |q_d − c| ≤ (1 − margin) × half-range and |q̇_d| ≤ (1 − margin) × the velocity limit
    (where one is given). A continuous joint counts as centred at 0 with a half-range of
    :data:`CONTINUOUS_HALF_RANGE` rad.
    """
    if not 0 < amplitude <= 1:
        raise ValueError(f"trajectory amplitude must be in (0, 1], got {amplitude}")
    if not 0 <= margin < 1:
        raise ValueError(f"trajectory margin must be in [0, 1), got {margin}")
    w1, w2 = (float(w) for w in frequencies)
    if not (w1 > 0 and w2 > 0):
        raise ValueError(f"trajectory frequencies must be positive, got {list(frequencies)}")
    lower, upper = joint_limits.to(torch.float64).unbind(-1)
    bounded = torch.isfinite(lower) & torch.isfinite(upper)
    centre = torch.where(bounded, (lower + upper) / 2, 0.0)
    half = torch.where(bounded, (upper - lower) / 2, CONTINUOUS_HALF_RANGE)
    size = torch.minimum(amplitude * half, (1 - margin) * half)
    if velocity_limits is not None:
        vmax = velocity_limits.to(torch.float64)
        peak_speed = 0.3 * w1 + 0.7 * w2  # per unit of A
        cap = torch.where(torch.isfinite(vmax) & (vmax > 0), (1 - margin) * vmax / peak_speed, 1e9)
        size = torch.minimum(size, cap)
    half_pi = math.pi / 2
    n = len(size)
    first = tuple(half_pi if i % 2 == 0 else 0.0 for i in range(n))  # cos for odd joints
    second = tuple(0.0 if i % 2 == 0 else half_pi for i in range(n))
    a = size.tolist()
    return SineSum(
        amplitude=(tuple(0.3 * v for v in a), tuple(0.7 * v for v in a)),
        frequency=((w1,) * n, (w2,) * n),
        phase=(first, second),
        centre=tuple(centre.tolist()),
    )


TRAJECTORIES: tuple[str, ...] = names.TRAJECTORIES
