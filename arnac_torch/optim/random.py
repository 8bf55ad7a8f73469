"""Uniform random search in the box: the floor every other method must beat.

Populations of ``popsize`` rows (default 50, = ACROA's ``reac_num``), each drawn uniformly in
the box from ``torch.Generator().manual_seed(seed)``; the result is the best row evaluated.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .base import Optimizer, register


@register
class RandomSearch(Optimizer):
    name = "random"

    def __init__(self, lower, upper, *, seed: int, budget: int, **options):
        super().__init__(lower, upper, seed=seed, budget=budget, **options)
        self.popsize = int(self.options["popsize"])
        self._generator = torch.Generator().manual_seed(self.seed)

    def _ask(self) -> Tensor:
        return self.uniform(self.popsize, self._generator)

    def _tell(self, X: Tensor, J: Tensor, grad: Tensor | None) -> None:
        pass
