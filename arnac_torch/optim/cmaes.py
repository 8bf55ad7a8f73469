"""CMA-ES (pycma's ``cma.CMAEvolutionStrategy``, ask/tell) as an :class:`Optimizer`.

Rule (the same for every problem, nothing tuned per problem):

* ``x0``: one point drawn uniformly in the box from ``torch.Generator().manual_seed(seed)``
  (not the box centre: the centre is the optimum of most symmetric test functions, which would
  flatter CMA-ES; a uniform draw is how every other method starts).
* ``sigma0 = 0.3`` with ``CMA_stds = upper - lower``: the initial step size is 0.3·span per
  coordinate.
* ``bounds = [lower, upper]`` (pycma's default boundary handling, ``BoundTransform``: every
  asked point is inside the box).
* ``popsize``: pycma's default ``4 + floor(3 ln D)`` unless given.
* All of pycma's termination criteria stay at their defaults (``tolfun``, ``tolx``,
  ``tolflatfitness``, ...); when one fires the run ends early (``stop_reason="converged"``).
  pycma's own ``maxfevals`` is not used: the loop's budget rule ends the run.

Randomness: pycma draws its normal samples through the ``randn`` option; it gets a private
``numpy.random.Generator(PCG64(seed))`` so runs never touch NumPy's global state and several
seeds can interleave (lockstep) without changing each other's streams.

pycma needs finite fitness values: a non-finite J is told as :func:`finite_penalty` of the
largest finite J seen so far (strictly worse than every finite value seen); the run's own
record (``Result.fun``, history) keeps +inf.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from .base import DTYPE, Optimizer, penalise, register


class _StandardNormal:
    """pycma's ``randn(*shape)`` from a private generator (a class, not a lambda: it pickles)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def __call__(self, *shape):
        return self.rng.standard_normal(shape)


@register
class CMAES(Optimizer):
    name = "cmaes"

    def __init__(self, lower, upper, *, seed: int, budget: int, **options):
        super().__init__(lower, upper, seed=seed, budget=budget, **options)
        import cma  # deferred: only this method needs pycma

        if self.dimension < 2:  # pycma 4.6 fails in 1-D with bounds (DiagonalDecoding)
            raise ValueError(f"cmaes needs a box of dimension D >= 2, got D = {self.dimension}")
        popsize, sigma0 = self.options["popsize"], self.options["sigma0"]
        x0 = self.uniform(1, torch.Generator().manual_seed(self.seed))[0]
        lo = self.lower.cpu().numpy()
        hi = self.upper.cpu().numpy()
        opts = {
            "bounds": [lo.tolist(), hi.tolist()],
            "randn": _StandardNormal(np.random.default_rng(self.seed)),
            "seed": float("nan"),  # never reseed NumPy's global generator
            "verbose": -9,
            "verb_disp": 0,
            "verb_log": 0,
        }
        if popsize is not None:
            opts["popsize"] = int(popsize)
        opts["CMA_stds"] = (hi - lo).tolist()
        self.es = cma.CMAEvolutionStrategy(x0.cpu().numpy().tolist(), float(sigma0), opts)
        self.popsize = int(self.es.popsize)
        self.options["popsize"] = self.popsize  # the value in effect (pycma's default if None)
        self._solutions: list | None = None
        self._worst_finite = -math.inf

    def _ask(self) -> Tensor:
        self._solutions = self.es.ask()
        X = torch.as_tensor(np.array(self._solutions), dtype=DTYPE)
        # pycma's boundary transform keeps points in the box; the clamp only absorbs rounding.
        return torch.clamp(X.to(self.lower.device), self.lower, self.upper)

    def _tell(self, X: Tensor, J: Tensor, grad: Tensor | None) -> None:
        values, self._worst_finite = penalise(J, self._worst_finite)
        self.es.tell(self._solutions, values.cpu().tolist())
        self._solutions = None

    @property
    def done(self) -> bool:
        return bool(self.es.stop())
