"""The few statistics the reports print: mean and sample standard deviation over seeds,
Student t intervals over sweep cells, and the distinct outcomes they are taken over."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)


def sample_std(values, axis: int = 0) -> np.ndarray | None:
    """Sample standard deviation (n − 1 in the denominator) of ``values [k, ...]`` along
    ``axis``; None for fewer than two samples (one seed has no spread to show)."""
    values = np.asarray(values, dtype=np.float64)
    if values.shape[axis] < 2:
        return None
    std = values.std(axis=axis, ddof=1)
    # equal values have no spread (not the rounding noise of their mean, ~1e-17)
    return np.where((values == values.take([0], axis=axis)).all(axis=axis), 0.0, std)


def mean_std(values: Sequence[float | None]) -> tuple[float | None, float | None]:
    """(mean, sample std) of the finite numbers in ``values``; std None under two of them,
    both None without any."""
    finite = [float(v) for v in values if _is_number(v) and math.isfinite(v)]
    if not finite:
        return None, None
    std = sample_std(finite)
    return math.fsum(finite) / len(finite), None if std is None else float(std)


def distinct(values: Sequence) -> list:
    """``values`` without repeats, in first-seen order (bit-identical outcomes count once:
    a deterministic controller gives the same result in every cell that differs only by the
    seed, and those cells are one outcome, not independent samples)."""
    seen: list = []
    for v in values:
        if v not in seen:
            seen.append(v)
    return seen


def t_quantile(p: float, df: int) -> float:
    """The ``p`` quantile of Student's t with ``df`` degrees of freedom."""
    from scipy.stats import t  # imported lazily: a slow import, needed only for summaries

    return float(t.ppf(p, df))


@dataclass
class Stats:
    n: int
    mean: float | None
    low: float | None  # two-sided t-interval at ``level``; None for n < 2
    high: float | None
    std: float | None
    minimum: float | None
    maximum: float | None


def stats(values: Sequence[float], level: float = 0.95) -> Stats:
    """Mean, sample std, min, max and the Student t interval mean ± t(½ + level/2, n − 1)·s/√n
    of ``values`` (taken as independent samples: pass distinct outcomes)."""
    values = [float(v) for v in values]
    n = len(values)
    if n == 0:
        return Stats(0, None, None, None, None, None, None)
    mean, std = mean_std(values)
    if std is None:
        return Stats(n, mean, None, None, None, min(values), max(values))
    half = t_quantile(0.5 + level / 2, n - 1) * std / math.sqrt(n)
    return Stats(n, mean, mean - half, mean + half, std, min(values), max(values))
