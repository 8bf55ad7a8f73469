"""Desired joint trajectories with analytic derivatives.

A trajectory is any callable ``t [...] -> Tensor [..., 3, 2]`` returning the stack
(q_d, q̇_d, q̈_d). The simulator samples it once for the whole horizon, so anything with that
signature plugs in without touching the simulator.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

Trajectory = Callable[[Tensor], Tensor]


@dataclass(frozen=True)
class SineSum:
    """q_d,i(t) = Σ_k a_ki sin(ω_ki t + φ_ki), one column per joint.

    ``amplitude``, ``frequency`` and ``phase`` are ``K x n_joints`` nested sequences.
    """

    amplitude: tuple[tuple[float, ...], ...]
    frequency: tuple[tuple[float, ...], ...]
    phase: tuple[tuple[float, ...], ...]

    def __call__(self, t: Tensor) -> Tensor:
        a, w, phi = (t.new_tensor(v) for v in (self.amplitude, self.frequency, self.phase))
        angle = w * t[..., None, None] + phi  # [..., K, n]
        s, c = torch.sin(angle), torch.cos(angle)
        q = (a * s).sum(-2)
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


TRAJECTORIES: dict[str, Callable[[], Trajectory]] = {"paper": paper_trajectory}


def make_trajectory(name: str) -> Trajectory:
    """Build a registered trajectory by name."""
    try:
        return TRAJECTORIES[name]()
    except KeyError:
        raise ValueError(
            f"unknown trajectory {name!r}; valid names: {', '.join(sorted(TRAJECTORIES))}"
        ) from None
