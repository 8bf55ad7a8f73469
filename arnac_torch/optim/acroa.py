"""ACROA (the paper's optimiser) as an :class:`~arnac_torch.optim.base.Optimizer`.

An adapter over the coroutine core of :mod:`arnac_torch.acroa` (``_search``, the same core that
``arnac_torch.acroa.minimize`` / ``minimize_many`` drive): each ``ask()`` is the batch the
coroutine yields (the initial reactants, then all products of one iteration), each ``tell()``
sends it its values. The random stream is ``torch.Generator().manual_seed(seed)``, so a run
with ``seed=s`` that stopped after ``k`` iterations is bit-identical (x, fun, best-so-far
history, evaluations) to ``arnac_torch.acroa.minimize(..., iterations=k,
generator=torch.Generator().manual_seed(s))`` with the same options. One exception: this
interface maps an objective value of -inf to +inf (diverged), ``arnac_torch.acroa`` keeps it.

Options (defaults = the paper and SPEC §5): ``reac_num=50``, ``init="uniform"`` (or
``"sobol"``), ``sigma=0.1``, ``chaos_c0=0.7``, ``patience=None``, ``iterations=None``.
Without ``iterations`` the number of iterations is set by the evaluation budget: a population
is 50..100 rows at ``reac_num=50`` (one or two products per reaction slot), and the last one
may overshoot the budget by less than its size; with it, the run also stops after that many
iterations (the paper: 100).
"""

from __future__ import annotations

import torch
from torch import Tensor

from .. import acroa as _acroa
from .base import Optimizer, register


@register
class ACROA(Optimizer):
    name = "acroa"
    defaults = {
        "reac_num": 50,
        "init": "uniform",
        "sigma": 0.1,
        "chaos_c0": 0.7,
        "patience": None,
        "iterations": None,
    }

    def __init__(self, lower, upper, *, seed: int, budget: int, **options):
        super().__init__(lower, upper, seed=seed, budget=budget, **options)
        # Every iteration evaluates >= reac_num >= 2 rows, so `budget` iterations can never be
        # reached before the budget stops the loop: without ``iterations`` the budget alone ends
        # a run. ``iterations`` (the paper's "100 iterations") stops it earlier, when it binds.
        options = dict(self.options)
        iterations = options.pop("iterations")
        if iterations is not None and (isinstance(iterations, bool) or int(iterations) < 1):
            raise ValueError(f"iterations must be an integer >= 1 or None, got {iterations!r}")
        self._run = _acroa._search(
            self.lower,
            self.upper,
            iterations=max(1, budget) if iterations is None else int(iterations),
            generator=torch.Generator().manual_seed(self.seed),
            **options,
        )
        self._request: Tensor | None = next(self._run)

    def _ask(self) -> Tensor:
        return self._request

    def _tell(self, X: Tensor, J: Tensor, grad: Tensor | None) -> None:
        try:
            self._request = self._run.send(J)
        except StopIteration:  # patience ran out
            self._request = None

    @property
    def done(self) -> bool:
        return self._request is None

    def close(self) -> None:
        self._run.close()
