"""Uniform draws in a box, the one statement every sampler of the package uses.

Numbers are drawn on the CPU from a ``torch.Generator`` and then moved to the target device, so
a seed gives the same bits on every device (CUDA generators draw different streams).
"""

from __future__ import annotations

import torch
from torch import Tensor


def uniform(shape, low, high, generator: torch.Generator | None, like: Tensor) -> Tensor:
    """U(low, high) of ``shape`` with ``like``'s dtype and device.

    ``low``/``high`` are numbers or tensors broadcastable to ``shape`` (e.g. bounds ``[D]``).
    """
    u = torch.rand(shape, generator=generator, dtype=like.dtype).to(like.device)
    return low + (high - low) * u


def in_box(count: int | None, lower: Tensor, upper: Tensor, generator: torch.Generator | None):
    """``count`` points ``[count, D]`` uniform in the box ``[lower, upper]`` (``[D]`` each);
    one point ``[D]`` for ``count=None``."""
    shape = lower.shape if count is None else (count, *lower.shape)
    return uniform(shape, lower, upper, generator, lower)
