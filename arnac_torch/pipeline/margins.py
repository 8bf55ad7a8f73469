"""How close to failure a deployed controller runs: delay margin, noise sensitivity, failure rate.

Every margin is a set of rollouts of the controller on the run's deployed scenario and plant
(``margins.horizon`` long), each with one term changed; a rollout *passes* when every seed stays
finite with each joint's RMSE at most ``margins.rmse_bound``:

* the **delay margin** is the largest delay d (periods, ``scenario.delay`` replaced) that
  passes, by bisection over [0, ``delay_max``] (:func:`largest_passing`; it assumes that a delay
  that fails is followed by failing ones, which is what a loop's phase margin gives);
* the **noise sensitivity** is the RMSE per joint at each σ_q of ``margins.noise_q`` (σ_q̇ =
  ``noise_qd_per_q`` · σ_q, the configured noise seed);
* the **failure rate** is the fraction of rollouts (draws × seeds) over ``margins.draws``
  held-out draws of ``scenario.randomize`` (seed ``margins.seed``) that fail.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import torch

from ..robots import with_model_error
from ..sim.randomize import draws
from ..sim.scenario import Scenario
from ..sim.sensors import Noise
from ..sim.simulation import Rollout, simulate
from .results import DelayMargin, DiscretisationError, FailureRate, Margins, NoiseSensitivity


def largest_passing(passes: Callable[[int], bool], high: int) -> tuple[int | None, bool, list[int]]:
    """The largest d in [0, ``high``] with ``passes(d)``, by bisection (``passes`` monotone:
    true up to the answer, false after): (d, or None when 0 fails; censored: ``high``
    passes; the d's tried in order)."""
    tried: list[int] = []

    def ok(d: int) -> bool:
        tried.append(d)
        return passes(d)

    if not ok(0):
        return None, False, tried
    if ok(high):
        return high, True, tried
    low, fail = 0, high  # ok(low), not ok(fail)
    while fail - low > 1:
        middle = (low + fail) // 2
        low, fail = (middle, fail) if ok(middle) else (low, middle)
    return low, False, tried


def worst_rmse(rollout: Rollout) -> float:
    """The largest RMSE over joints and seeds; inf where a seed diverged."""
    return float(rollout.rmse.max())


class MarginProbe:
    """Rollouts of one controller on the deployed spec with one term changed."""

    def __init__(self, exp, controller, batch: int) -> None:
        config = exp.config
        self.settings = config.margins
        self.exp, self.controller, self.batch = exp, controller, batch
        horizon = self.settings.horizon or config.sim.T
        self.spec = exp.deploy_spec().replace(T=horizon)
        self.bound = self.settings.rmse_bound

    def rollout(self, scenario: Scenario, robot=None) -> Rollout:
        spec = self.spec.replace(scenario=scenario, robot=robot or self.spec.robot)
        with torch.no_grad():
            return simulate(
                self.controller, spec, batch=self.batch, record=False,
                compile=self.exp.config.sim.compile,
            )  # fmt: skip

    def passes(self, rollout: Rollout) -> bool:
        return worst_rmse(rollout) <= self.bound  # inf (diverged) and NaN fail

    def delay_margin(self) -> DelayMargin:
        worst: dict[int, float] = {}

        def passes(d: int) -> bool:
            run = self.rollout(dataclasses.replace(self.spec.scenario, delay=d))
            worst[d] = worst_rmse(run)
            return self.passes(run)

        periods, censored, tried = largest_passing(passes, self.settings.delay_max)
        return DelayMargin(
            periods=periods,
            seconds=None if periods is None else periods * self.spec.dt,
            censored=censored,
            tried=tried,
            worst_rmse=[worst[d] for d in tried],
        )

    def noise_sensitivity(self) -> NoiseSensitivity:
        s = self.settings
        base = self.spec.scenario
        rmse, diverged = [], []
        for sigma in s.noise_q:
            noise = Noise(q=sigma, qd=sigma * s.noise_qd_per_q, seed=base.noise.seed)
            run = self.rollout(dataclasses.replace(base, noise=noise))
            finite = ~run.diverged
            rmse.append(run.rmse[finite].mean(0).tolist() if finite.any() else None)
            diverged.append(float(run.diverged.double().mean()))
        return NoiseSensitivity(
            sigma_q=list(s.noise_q),
            sigma_qd=[v * s.noise_qd_per_q for v in s.noise_q],
            rmse=rmse,
            diverged=diverged,
        )

    def failure_rate(self) -> FailureRate | None:
        from .experiment import randomize_ranges

        s, ranges = self.settings, randomize_ranges(self.exp.config)
        if ranges.empty or s.draws == 0:
            return None
        failed = diverged = 0
        each: list[float] = []
        for d in draws(ranges, self.spec.scenario, self.spec.robot.dof, s.seed, s.draws):
            run = self.rollout(d.scenario, with_model_error(self.spec.robot, d.model_error))
            worst = run.rmse.amax(-1)
            each += worst.tolist()
            bad = ~(worst <= self.bound)  # inf and NaN fail
            failed += int(bad.sum())
            diverged += int(run.diverged.sum())
        rollouts = s.draws * self.batch
        return FailureRate(
            rate=failed / rollouts, failed=failed, diverged=diverged, rollouts=rollouts,
            draws=s.draws, seed=s.seed, worst_rmse=each,
        )  # fmt: skip

    def margins(self) -> Margins:
        t = time.perf_counter()
        delay, noise, failure = self.delay_margin(), self.noise_sensitivity(), self.failure_rate()
        return Margins(
            horizon=self.spec.T,
            rmse_bound=self.bound,
            delay=delay,
            noise=noise,
            failure=failure,
            seconds=time.perf_counter() - t,
        )


def margins(exp, controller, batch: int) -> Margins:
    """The margins of ``controller`` (``batch`` seeds) on ``exp``'s deployed plant."""
    return MarginProbe(exp, controller, batch).margins()


__all__ = ["MarginProbe", "largest_passing", "margins", "worst_rmse"]


def discretisation_error(exp, controller, batch: int, rollout: Rollout) -> DiscretisationError:
    """``rollout`` (the deployed one) against a rerun at ``sim.reference_substeps`` times its
    plant substeps, on the same plant, scenario and controller."""
    factor = exp.config.sim.reference_substeps
    spec = exp.deploy_spec()
    fine = spec.replace(substeps=spec.substeps * factor)
    with torch.no_grad():
        reference = simulate(
            controller, fine, batch=batch, record=False, compile=exp.config.sim.compile
        )

    def mean_rmse(run: Rollout):
        finite = ~run.diverged
        return run.rmse[finite].mean(0) if finite.any() else None

    ours, ref = mean_rmse(rollout), mean_rmse(reference)
    error = None if ours is None or ref is None else ((ours - ref).abs() / ref).tolist()
    return DiscretisationError(
        reference_substeps=fine.substeps,
        rmse_reference=None if ref is None else ref.tolist(),
        relative_error=error,
    )
