"""The perturbations of the paper's experiment (eqs. 28–30), for any number of joints.

An event is on from the first control step whose start time t_k satisfies its condition;
``None`` switches it off. Friction (eq. 28) acts from t = 0 when enabled.

* Payload (eq. 29 generalised): a point mass of ``payload_mass`` kg appears at the robot's
  payload link at ``payload_time``. For the paper's arm the payload link is the tip and
  0.5 kg turns m2 = 1 into 1.5 kg.
* Disturbance (eq. 30 generalised): u_i = a_i cos(ω t) for joints 1, 3, 5, … and
  a_i sin(ω t) for joints 2, 4, …; the paper's u = [2 cos 10t, 10 sin 10t].

The gaps between a simulation and a real arm, each off by default (docs/guides/sim-to-real.md):

* ``noise``, ``quantisation`` (:mod:`arnac_torch.sim.sensors`): the controller reads noisy,
  quantised encoders; the RMSE is on the true state.
* ``delay``: τ computed at t_k acts over [t_{k+d}, t_{k+d+1}); zero torque before the first.
* The plant's model error is a property of the plant's robot, not of the scenario
  (:func:`arnac_torch.robots.with_model_error`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

from .. import paper
from .sensors import Noise, Quantisation, active, noise_series

#: k·dt is not exact in binary; an event at 3 s must still start at the step k = 3000.
EVENT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Scenario:
    """Which perturbations act on the plant, and when."""

    friction: bool = True
    payload_time: float | None = paper.PAYLOAD_TIME  # eq. 29
    payload_mass: float = paper.PAYLOAD_MASS
    disturbance_time: float | None = paper.DISTURBANCE_TIME  # eq. 30
    disturbance_amplitude: float | Sequence[float] = paper.DISTURBANCE_AMPLITUDE
    disturbance_frequency: float = paper.DISTURBANCE_FREQUENCY
    noise: Noise = field(default_factory=Noise)  # measurement noise on q, q̇
    quantisation: Quantisation = field(default_factory=Quantisation)  # encoder resolution
    delay: int = 0  # control periods between reading the state and applying its τ

    def __post_init__(self) -> None:
        if isinstance(self.delay, bool) or not isinstance(self.delay, int) or self.delay < 0:
            raise ValueError(
                f"scenario.delay must be a whole number of periods >= 0, got {self.delay!r}"
            )

    @property
    def sensing(self) -> bool:
        """Whether the controller reads anything but the true state (noise or quantisation)."""
        return active(self.noise, self.quantisation)

    def sensor_noise(self, batch: int, samples: int, dof: int, dtype, device) -> Tensor:
        """The measurement noise of every sample, ``[samples, batch, 2, n]`` (drawn here,
        seeded); one row of zeros for every robot, ``[samples, 1, 2, n]``, while the sensing
        is perfect."""
        if self.sensing:
            return noise_series(self.noise, batch, samples, dof, dtype, device)
        return torch.zeros(samples, 1, 2, dof, dtype=dtype, device=device)

    def lags(self, batch: int, device) -> Tensor | None:
        """Each robot's delay in periods where robots differ in it (a batch of draws); None:
        every robot's is :attr:`delay`."""
        return None

    def perfect_loop(self) -> Scenario:
        """This scenario with exact, instant sensing and actuation (no noise, no quantisation,
        no delay): what the nominal design assumes."""
        return dataclasses.replace(self, noise=Noise(), quantisation=Quantisation(), delay=0)

    @classmethod
    def design_model(cls, **overrides) -> Scenario:
        """What the designer knows in advance: friction, no payload change, no u."""
        return cls(**{"payload_time": None, "disturbance_time": None, **overrides})

    def without_events(self) -> Scenario:
        """This scenario as the designer knows it in advance (no payload change, no u)."""
        return dataclasses.replace(self, payload_time=None, disturbance_time=None)

    @classmethod
    def nominal(cls) -> Scenario:
        """No friction and no events: the exact model the CTC law assumes."""
        return cls(friction=False, payload_time=None, disturbance_time=None)

    def payload(self, t_k: Tensor) -> Tensor:
        """Extra mass (kg) at the payload link during each step starting at ``t_k [...]``."""
        if self.payload_time is None:
            return torch.zeros_like(t_k)
        on = t_k >= self.payload_time - EVENT_TOLERANCE
        return torch.where(on, self.payload_mass, 0.0).to(t_k.dtype)

    def amplitudes(self, dof: int) -> tuple[float, ...]:
        """a_i of the disturbance, one per joint; a list must have one entry per joint."""
        a = self.disturbance_amplitude
        if isinstance(a, (int, float)):
            return (float(a),) * dof
        if len(a) != dof:
            raise ValueError(
                f"disturbance amplitude has {len(a)} entries but the robot has {dof} joints"
            )
        return tuple(float(v) for v in a)

    def disturbance(self, t: Tensor, dof: int, t_k: Tensor | None = None) -> Tensor:
        """u(t) of eq. 30 ``[..., n]``; zero before the step ``t_k`` (default ``t``) turns it on."""
        if self.disturbance_time is None:
            return t.new_zeros(*t.shape, dof)
        a = t.new_tensor(self.amplitudes(dof))
        odd = torch.arange(dof, device=t.device) % 2 == 0  # joints 1, 3, … (1-based): cos
        wt = (self.disturbance_frequency * t).unsqueeze(-1)
        u = a * torch.where(odd, torch.cos(wt), torch.sin(wt))
        on = (t if t_k is None else t_k) >= self.disturbance_time - EVENT_TOLERANCE
        return u * on.unsqueeze(-1).to(u.dtype)
