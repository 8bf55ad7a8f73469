"""What the controller sees: the joint encoders' noise and quantisation.

The controller reads q̃ = quantise(q + n_q) and q̃̇ = q̇ + n_q̇ (the encoder counts the noisy
angle; the velocity, a filtered difference in a real drive, carries its own noise and is not
quantised); the RMSE, the divergence test and y(ϑ) stay on the true state. The noise is white,
Gaussian, σ per joint, drawn up front for the whole horizon with a seeded ``torch.Generator``
(one stream per robot, seeded by (seed, robot index)), so no random number is drawn inside the
loop — or inside a compiled graph — and a rollout is reproducible bit for bit. Quantisation is a
pointwise round to the resolution (0: none).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

PerJoint = float | Sequence[float]


def per_joint(value: PerJoint, dof: int, what: str) -> tuple[float, ...]:
    """``value`` as ``dof`` numbers >= 0; ValueError, one line, otherwise."""
    values = (float(value),) * dof if isinstance(value, (int, float)) else tuple(map(float, value))
    if len(values) != dof:
        raise ValueError(f"{what} has {len(values)} entries but the robot has {dof} joints")
    if not all(v >= 0 for v in values):
        raise ValueError(f"{what} must be >= 0, got {value!r}")
    return values


@dataclass(frozen=True)
class Noise:
    """White Gaussian measurement noise: σ of q (rad) and of q̇ (rad/s), a number or one per
    joint; ``seed`` seeds the series (robot b of a batch: the stream (seed, b))."""

    q: PerJoint = 0.0
    qd: PerJoint = 0.0
    seed: int = 0


@dataclass(frozen=True)
class Quantisation:
    """The encoder resolution of q (rad per count), a number or one per joint; 0: none."""

    q: PerJoint = 0.0


class Sensors(NamedTuple):
    """What :func:`measure` needs in the loop besides the noise sample (part of ClosedLoop)."""

    resolution: Tensor  # [n] rad per count, 0: not quantised


def active(noise: Noise, quantisation: Quantisation) -> bool:
    """Whether the controller's view differs from the true state at all."""
    values = [noise.q, noise.qd, quantisation.q]
    return any(np.any(np.asarray(v, dtype=float) != 0.0) for v in values)


def sensors(quantisation: Quantisation, dof: int, dtype, device) -> Sensors:
    resolution = per_joint(quantisation.q, dof, "scenario.quantisation.q")
    return Sensors(torch.tensor(resolution, dtype=dtype, device=device))


def noise_series(noise: Noise, batch: int, samples: int, dof: int, dtype, device) -> Tensor:
    """The noise of every sample, ``[samples, B, 2, n]`` (row 0: q, row 1: q̇). Robot b's
    series depends on (seed, b) only, not on the batch size."""
    rows = (per_joint(noise.q, dof, "scenario.noise.q"), per_joint(noise.qd, dof, "qd noise"))
    sigma = torch.tensor(rows, dtype=torch.float64)
    draws = []
    for b in range(batch):
        stream = np.random.SeedSequence([int(noise.seed), b]).generate_state(1, np.uint64)[0]
        generator = torch.Generator().manual_seed(int(stream))
        draws.append(torch.randn(samples, 2, dof, generator=generator, dtype=torch.float64))
    return (torch.stack(draws, 1) * sigma).to(dtype=dtype, device=device)


def measure(q: Tensor, qd: Tensor, noise: Tensor, sensors: Sensors) -> tuple[Tensor, Tensor]:
    """(q̃, q̃̇) from the true state ``[B, n]`` and this sample's noise ``[B, 2, n]``. The
    rounded value is exact in the forward pass and passes the gradient of q straight through
    (round's own derivative is zero almost everywhere)."""
    q_noisy = q + noise[..., 0, :]
    res = sensors.resolution
    step = torch.where(res > 0, res, 1.0)  # no 0/0 in the unused branch's gradient
    rounded = torch.round(q_noisy / step) * step
    q_seen = torch.where(res > 0, rounded.detach() + (q_noisy - q_noisy.detach()), q_noisy)
    return q_seen, qd + noise[..., 1, :]
