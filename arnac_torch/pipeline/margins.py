"""How close to failure a deployed controller runs: delay margin, noise sensitivity, failure rate.

Every margin is a set of rollouts of the controller on the run's deployed scenario and plant
(``margins.horizon`` long), each with one term changed; a rollout *passes* when every seed stays
finite with each joint's RMSE at most ``margins.rmse_bound``:

* the **delay margin** is the largest delay d (periods, ``scenario.delay`` replaced) below
  which every delay passes: on the torch plant at fixed steps every d in [0, ``delay_max``] is
  rolled out (one block each of the one batched rollout below); elsewhere a bisection over
  [0, ``delay_max``] (:func:`largest_passing`) assumes that a delay that fails is followed by
  failing ones, which is what a loop's phase margin gives;
* the **noise sensitivity** is the RMSE per joint at each σ_q of ``margins.noise_q`` (σ_q̇ =
  ``noise_qd_per_q`` · σ_q, the configured noise seed);
* the **failure rate** is the fraction of rollouts (draws × seeds) over ``margins.draws``
  held-out draws of ``scenario.randomize`` (seed ``margins.seed``) that fail.

Where the plant lets them share a batch (the torch plant at fixed steps), all of these rollouts
are blocks of one batched rollout of the controller tiled over the blocks
(:meth:`Controller.tiled`); the numbers are those of one rollout each (tests/test_sim2real.py),
at a fraction of the time (benchmarks/margins_batch.py).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from ..robots import with_model_error
from ..sim.randomize import draws, stack_specs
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


@dataclass(frozen=True)
class Outcome:
    """What a margin reads of one rollout of ``B`` seeds: RMSE ``[B, n]`` (inf where a seed
    diverged) and diverged ``[B]``."""

    rmse: Tensor
    diverged: Tensor


def last_before_failure(passed: list[bool]) -> int | None:
    """The largest d with ``passed[0..d]`` all true (None when ``passed[0]`` is false)."""
    for d, ok in enumerate(passed):
        if not ok:
            return d - 1 if d else None
    return len(passed) - 1


class MarginProbe:
    """Rollouts of one controller on the deployed spec, each with one term changed.

    Where the plant lets their specs share a batch (:func:`~arnac_torch.sim.randomize.stack_specs`:
    the torch plant), every rollout of the margins is one block of a single batched rollout of
    the controller tiled over the blocks (:meth:`Controller.tiled`): the delay margin then
    rolls out every d in [0, ``delay_max``] and is the last d before the first failure (no
    monotonicity assumed). Where the whole set cannot, each margin's own cases still share one
    where they can (the delays and noise levels keep the deployed arm; the held-out draws may
    be arms that do not stack). Otherwise (``stack=False``, MuJoCo, adaptive steps) they run
    one after another and the delay margin is found by bisection (:func:`largest_passing`).
    Both give the same margin where failure, once reached, persists."""

    def __init__(self, exp, controller, batch: int, *, stack: bool = True) -> None:
        config = exp.config
        self.settings = config.margins
        self.exp, self.controller, self.batch, self.stack = exp, controller, batch, stack
        horizon = self.settings.horizon or config.sim.T
        self.spec = exp.deploy_spec().replace(T=horizon)
        self.bound = self.settings.rmse_bound

    def _spec(self, scenario: Scenario, robot=None):
        return self.spec.replace(scenario=scenario, robot=robot or self.spec.robot)

    def _simulate(self, controller, spec, batch: int) -> Rollout:
        with torch.no_grad():
            return simulate(
                controller, spec, batch=batch, record=False, compile=self.exp.config.sim.compile
            )

    def outcomes(self, cases: list[tuple[Scenario, object]]) -> list[Outcome] | None:
        """The rollouts of ``cases`` ((scenario, robot or None) each) as one batched rollout,
        one block of ``batch`` seeds per case; None where they cannot share a batch."""
        specs = [self._spec(scenario, robot) for scenario, robot in cases]
        stacked = stack_specs(specs, self.batch) if self.stack else None
        if stacked is None:
            return None
        run = self._simulate(self.controller.tiled(len(specs)), stacked, self.batch * len(specs))
        rmse = run.rmse.reshape(len(specs), self.batch, -1)
        diverged = run.diverged.reshape(len(specs), self.batch)
        return [Outcome(r, d) for r, d in zip(rmse, diverged, strict=True)]

    def one(self, scenario: Scenario, robot=None) -> Outcome:
        """The outcome of one case, rolled out alone."""
        run = self._simulate(self.controller, self._spec(scenario, robot), self.batch)
        return Outcome(run.rmse, run.diverged)

    def passes(self, outcome: Outcome) -> bool:
        return float(outcome.rmse.max()) <= self.bound  # inf (diverged) and NaN fail

    # -- the three margins, from outcomes ---------------------------------------------------
    def delay_cases(self) -> list[tuple[Scenario, None]]:
        base = self.spec.scenario
        grid = range(self.settings.delay_max + 1)
        return [(dataclasses.replace(base, delay=d), None) for d in grid]

    def noise_cases(self) -> list[tuple[Scenario, None]]:
        s, base = self.settings, self.spec.scenario
        levels = [Noise(q=v, qd=v * s.noise_qd_per_q, seed=base.noise.seed) for v in s.noise_q]
        return [(dataclasses.replace(base, noise=noise), None) for noise in levels]

    def failure_cases(self) -> list[tuple[Scenario, object]]:
        from .experiment import randomize_ranges

        s, ranges = self.settings, randomize_ranges(self.exp.config)
        if ranges.empty or s.draws == 0:
            return []
        found = draws(ranges, self.spec.scenario, self.spec.robot.dof, s.seed, s.draws)
        return [(d.scenario, with_model_error(self.spec.robot, d.model_error)) for d in found]

    def run(self, cases: list[tuple[Scenario, object]]) -> list[Outcome]:
        """The outcomes of ``cases``: one batched rollout where they can share one, else one
        rollout each."""
        if not cases:
            return []
        stacked = self.outcomes(cases) if len(cases) > 1 else None
        return stacked if stacked is not None else [self.one(*case) for case in cases]

    def delay_margin(self, grid: list[Outcome] | None = None) -> DelayMargin:
        """From ``grid`` (an outcome per d in [0, delay_max]; rolled out as one batch where
        the plant allows), else by bisection, one rollout per d tried."""
        cases = self.delay_cases()
        grid = grid if grid is not None else self.outcomes(cases)
        worst: dict[int, float] = {}
        if grid is not None:
            for d, outcome in enumerate(grid):
                worst[d] = float(outcome.rmse.max())
            periods = last_before_failure([self.passes(o) for o in grid])
            tried, censored = list(worst), periods == self.settings.delay_max
        else:

            def passes(d: int) -> bool:
                outcome = self.one(*cases[d])
                worst[d] = float(outcome.rmse.max())
                return self.passes(outcome)

            periods, censored, tried = largest_passing(passes, self.settings.delay_max)
        return DelayMargin(
            periods=periods,
            seconds=None if periods is None else periods * self.spec.dt,
            censored=censored,
            tried=tried,
            worst_rmse=[worst[d] for d in tried],
        )

    def noise_sensitivity(self, outcomes: list[Outcome] | None = None) -> NoiseSensitivity:
        """From ``outcomes`` (one per σ of ``noise_q``), else from their rollouts."""
        s = self.settings
        outcomes = outcomes if outcomes is not None else self.run(self.noise_cases())
        rmse, diverged = [], []
        for outcome in outcomes:
            finite = ~outcome.diverged
            rmse.append(outcome.rmse[finite].mean(0).tolist() if finite.any() else None)
            diverged.append(float(outcome.diverged.double().mean()))
        return NoiseSensitivity(
            sigma_q=list(s.noise_q),
            sigma_qd=[v * s.noise_qd_per_q for v in s.noise_q],
            rmse=rmse,
            diverged=diverged,
        )

    def failure_rate(self, outcomes: list[Outcome] | None = None) -> FailureRate | None:
        """From ``outcomes`` (one per held-out draw), else from their rollouts; None without
        draws."""
        s = self.settings
        outcomes = outcomes if outcomes is not None else self.run(self.failure_cases())
        if not outcomes:
            return None
        failed = diverged = 0
        each: list[float] = []
        for outcome in outcomes:
            worst = outcome.rmse.amax(-1)
            each += worst.tolist()
            failed += int((~(worst <= self.bound)).sum())  # inf and NaN fail
            diverged += int(outcome.diverged.sum())
        rollouts = s.draws * self.batch
        return FailureRate(
            rate=failed / rollouts, failed=failed, diverged=diverged, rollouts=rollouts,
            draws=s.draws, seed=s.seed, worst_rmse=each,
        )  # fmt: skip

    def margins(self) -> Margins:
        t = time.perf_counter()
        delays, noise, failure = self.delay_cases(), self.noise_cases(), self.failure_cases()
        every = self.outcomes(delays + noise + failure)  # one rollout where the plant allows
        if every is None:
            grid = noise_outcomes = failure_outcomes = None
        else:
            grid, rest = every[: len(delays)], every[len(delays) :]
            noise_outcomes, failure_outcomes = rest[: len(noise)], rest[len(noise) :]
        return Margins(
            horizon=self.spec.T,
            rmse_bound=self.bound,
            delay=self.delay_margin(grid),
            noise=self.noise_sensitivity(noise_outcomes),
            failure=self.failure_rate(failure_outcomes),
            seconds=time.perf_counter() - t,
        )


def margins(exp, controller, batch: int, *, stack: bool = True) -> Margins:
    """The margins of ``controller`` (``batch`` seeds) on ``exp``'s deployed plant (``stack``:
    in one batched rollout where the plant allows, see :class:`MarginProbe`)."""
    return MarginProbe(exp, controller, batch, stack=stack).margins()


__all__ = [
    "MarginProbe",
    "Outcome",
    "last_before_failure",
    "largest_passing",
    "margins",
]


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
