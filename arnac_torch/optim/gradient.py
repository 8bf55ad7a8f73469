"""Adam on a *differentiable* batched objective, multi-start, projected onto the box.

``starts`` points (default 8) are drawn uniformly in the box from
``torch.Generator().manual_seed(seed)``; they are one leaf tensor ``[starts, D]``. Each round
the loop evaluates them in one batched call with autograd, back-propagates the sum of the
finite J (J.sum() separates into independent per-start gradients, and Adam's moments are
element-wise, so each start has its own optimiser state, the step count aside), zeroes the
gradient of diverged starts (non-finite J) and any non-finite entry, takes one
``torch.optim.Adam(lr=0.05)`` step (torch's defaults otherwise) and clamps the starts back into
the box. The result is the best *evaluated* point (the points before a step moves them).

Budget, counted honestly: one forward+backward pass over the S starts counts S evaluations
(``Result.evaluations``), and ``Result.backward_passes`` says how many such passes were made.
The budget rule is the common one, so a run makes ``ceil(budget / starts)`` passes.

``lr`` is in the box's own units (as ``arnac_torch.pipeline.pretrain.pretrain_gradient``), not
scaled
by the span.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .base import Optimizer, register


@register
class Gradient(Optimizer):
    name = "grad"
    needs_gradient = True

    def __init__(self, lower, upper, *, seed: int, budget: int, **options):
        super().__init__(lower, upper, seed=seed, budget=budget, **options)
        self.starts, lr = int(self.options["starts"]), float(self.options["lr"])
        x = self.uniform(self.starts, torch.Generator().manual_seed(self.seed))
        self._x = x.requires_grad_(True)
        self._adam = torch.optim.Adam([self._x], lr=float(lr))

    def _ask(self) -> Tensor:
        return self._x.detach().clone()

    def _tell(self, X: Tensor, J: Tensor, grad: Tensor | None) -> None:
        if grad is None or grad.shape != X.shape:
            raise ValueError("the gradient method must be told dJ/dX of the asked points")
        self._x.grad = grad.to(self._x.dtype).clone()
        self._adam.step()
        with torch.no_grad():
            self._x.copy_(torch.clamp(self._x, self.lower, self.upper))
