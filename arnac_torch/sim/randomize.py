"""A distribution of scenarios: ranges for the sim-to-real terms and the events, K draws per seed.

:class:`Ranges` holds a ``(low, high)`` range, or None (not randomised), per term: the model
error factors (one uniform draw per link / joint), the noise σ of q and q̇, the delay (a whole
number of periods, uniform over low..high), the payload mass and time and a factor on the
disturbance amplitude. :func:`draws` turns a seed into K :class:`Draw` s with a seeded
``numpy`` generator (one stream per (seed, draw index)), so a draw is reproducible and does not
depend on K; other seeds give held-out draws.

:func:`stack_specs` makes the K draws one rollout of K blocks of robots (a population of B
candidates × K draws, draw-major), with :class:`ScenarioBatch` as its scenario and each
robot's own plant (:func:`~arnac_torch.robots.model_error.stack_robots`): pretraining and
tuning score a population on every draw in one batched rollout, each robot's numbers those of
its draw's own rollout.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..robots.model_error import ModelError, stack_robots, with_model_error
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


@dataclass(frozen=True)
class ScenarioBatch:
    """K scenarios as the scenario of one rollout: robots ``[k·block, (k+1)·block)`` live in
    ``draws[k]``. What a rollout reads of a scenario, per robot: the payload ``[S, K·block]``,
    the disturbance ``[..., K·block, n]``, each draw's noise stream for its robots and each
    robot's delay. Friction and quantisation are the draws' common ones (:func:`stack_specs`
    checks)."""

    draws: tuple[Scenario, ...]
    block: int

    friction = property(lambda self: self.draws[0].friction)
    quantisation = property(lambda self: self.draws[0].quantisation)
    sensing = property(lambda self: any(d.sensing for d in self.draws))
    delay = property(lambda self: max(d.delay for d in self.draws))

    def _per_robot(self, values: list[Tensor], dim: int) -> Tensor:
        return torch.stack(values, dim).repeat_interleave(self.block, dim)

    def payload(self, t_k: Tensor) -> Tensor:
        return self._per_robot([d.payload(t_k) for d in self.draws], -1)

    def disturbance(self, t: Tensor, dof: int, t_k: Tensor | None = None) -> Tensor:
        return self._per_robot([d.disturbance(t, dof, t_k) for d in self.draws], -2)

    def sensor_noise(self, batch: int, samples: int, dof: int, dtype, device) -> Tensor:
        self._check(batch)
        blocks = [
            d.sensor_noise(self.block, samples, dof, dtype, device).expand(-1, self.block, -1, -1)
            for d in self.draws
        ]
        return torch.cat(blocks, 1)

    def lags(self, batch: int, device) -> Tensor | None:
        self._check(batch)
        delays = [d.delay for d in self.draws]
        if len(set(delays)) == 1:
            return None
        return torch.tensor(delays, device=device).repeat_interleave(self.block)

    def _check(self, batch: int) -> None:
        if batch != self.block * len(self.draws):
            raise ValueError(
                f"a batch of {len(self.draws)} draws x {self.block} robots runs "
                f"{self.block * len(self.draws)} robots, not {batch}"
            )


def stack_specs(specs: Sequence, block: int):
    """The K rollout specs of :func:`draw_specs` as one spec of ``K·block`` robots, block k
    on ``specs[k]``; None where they cannot share a batch: another engine than the torch plant,
    adaptive steps, differing friction switches or quantisation, or plants that
    :func:`~arnac_torch.robots.model_error.stack_robots` cannot stack (other models or
    geometry). The caller then runs them one after another (the same numbers)."""
    first = specs[0]
    scenarios = [s.scenario for s in specs]
    shared = [f.name for f in dataclasses.fields(first) if f.name not in ("scenario", "robot")]

    def equal(a, b) -> bool:
        return a is b or (not isinstance(a, Tensor) and not isinstance(b, Tensor) and a == b)

    same = all(equal(getattr(s, k), getattr(first, k)) for s in specs for k in shared)
    if not same or first.engine is not None or first.tolerance is not None:
        return None
    if len({(s.friction, s.quantisation) for s in scenarios}) != 1:
        return None
    robot = stack_robots([s.robot for s in specs], block, first.dtype, first.device)
    if robot is None:
        return None
    return first.replace(scenario=ScenarioBatch(tuple(scenarios), block), robot=robot)
