"""A distribution of scenarios: ranges for the sim-to-real terms and the events, K draws per seed.

:class:`Ranges` holds a ``(low, high)`` range, or None (not randomised), per term: the model
error factors (one uniform draw per link / joint), the noise σ of q and q̇, the delay (a whole
number of periods, uniform over low..high), the payload mass and time and a factor on the
disturbance amplitude. :func:`draws` turns a seed into K :class:`Draw` s with a seeded
``numpy`` generator (one stream per (seed, draw index)), so a draw is reproducible and does not
depend on K; other seeds give held-out draws.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..robots.model_error import ModelError, with_model_error
from .scenario import Scenario
from .sensors import Noise

Range = tuple[float, float] | None
MODEL_TERMS = ("mass", "com", "inertia", "viscous", "coulomb")


@dataclass(frozen=True)
class Ranges:
    """What a draw randomises (None: kept as configured)."""

    mass: Range = None  # factor per link
    com: Range = None  # factor per link
    inertia: Range = None  # factor per link
    viscous: Range = None  # factor per joint
    coulomb: Range = None  # factor per joint
    noise_q: Range = None  # rad, σ (every joint)
    noise_qd: Range = None  # rad/s, σ (every joint)
    delay: Range = None  # periods, whole numbers low..high
    payload_mass: Range = None  # kg
    payload_time: Range = None  # s
    disturbance_amplitude: Range = None  # factor of the configured a_i

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is not None and not (len(value) == 2 and value[0] <= value[1]):
                raise ValueError(f"randomize.{f.name} must be [low, high] with low <= high")

    @property
    def empty(self) -> bool:
        return all(getattr(self, f.name) is None for f in dataclasses.fields(self))


@dataclass(frozen=True)
class Draw:
    """One drawn scenario and plant model error (factors on top of the configured plant)."""

    scenario: Scenario
    model_error: ModelError


def draw(ranges: Ranges, base: Scenario, dof: int, seed: int, index: int) -> Draw:
    """Draw ``index`` of ``seed``: a ``numpy`` stream of its own, terms in a fixed order."""
    rng = np.random.default_rng([int(seed), int(index)])

    def uniform(r: Range, size=None):
        return None if r is None else rng.uniform(r[0], r[1], size)

    factors = {k: uniform(getattr(ranges, k), dof) for k in MODEL_TERMS}
    error = ModelError(**{k: 1.0 if v is None else tuple(v.tolist()) for k, v in factors.items()})
    changes: dict = {}
    sigma_q, sigma_qd = uniform(ranges.noise_q), uniform(ranges.noise_qd)
    if sigma_q is not None or sigma_qd is not None:
        changes["noise"] = Noise(
            q=base.noise.q if sigma_q is None else float(sigma_q),
            qd=base.noise.qd if sigma_qd is None else float(sigma_qd),
            seed=int(rng.integers(2**31)),
        )
    if ranges.delay is not None:
        changes["delay"] = int(rng.integers(int(ranges.delay[0]), int(ranges.delay[1]) + 1))
    if (mass := uniform(ranges.payload_mass)) is not None:
        changes["payload_mass"] = float(mass)
    if (time := uniform(ranges.payload_time)) is not None:
        changes["payload_time"] = float(time)
    if (scale := uniform(ranges.disturbance_amplitude)) is not None:
        changes["disturbance_amplitude"] = tuple(float(scale) * a for a in base.amplitudes(dof))
    return Draw(dataclasses.replace(base, **changes), error)


def draws(ranges: Ranges, base: Scenario, dof: int, seed: int, count: int) -> list[Draw]:
    """K = ``count`` draws of ``seed``."""
    return [draw(ranges, base, dof, seed, k) for k in range(count)]


@dataclass(frozen=True)
class Risk:
    """How J over K draws becomes one number per candidate: ``mean``, or ``cvar`` (the mean
    of the worst ⌈α·K⌉ draws, α = ``alpha``)."""

    measure: str = "mean"
    alpha: float = 0.25

    def __post_init__(self) -> None:
        if self.measure not in ("mean", "cvar"):
            raise ValueError(f"risk measure must be mean or cvar, got {self.measure!r}")
        if not 0 < self.alpha <= 1:
            raise ValueError(f"cvar alpha must be in (0, 1], got {self.alpha}")

    def __call__(self, objective: Tensor) -> Tensor:
        """``objective [K, B]`` -> ``[B]`` (a diverged draw's inf stays inf)."""
        if self.measure == "mean":
            return objective.mean(0)
        worst = max(1, math.ceil(self.alpha * objective.shape[0]))
        return torch.sort(objective, 0, descending=True).values[:worst].mean(0)


def draw_specs(spec, ranges: Ranges, seed: int, count: int) -> tuple:
    """K = ``count`` rollout specs: ``spec`` (a RolloutSpec) with each draw's scenario and its
    model error applied to ``spec.robot``."""
    found = draws(ranges, spec.scenario, spec.robot.dof, seed, count)
    return tuple(
        spec.replace(scenario=d.scenario, robot=with_model_error(spec.robot, d.model_error))
        for d in found
    )
