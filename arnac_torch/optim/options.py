"""Every optimiser's options as plain data: name, default, type and range.

This module imports neither torch nor any optimiser library, so a configuration can be checked
(:func:`check_options`) without building an optimiser. Each :class:`~.base.Optimizer` takes its
``defaults`` from :data:`OPTIONS` and checks its options with :func:`check_options` too, so the
two can never disagree.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Any

INT, REAL, CHOICE, REAL_OR_PAIR = "int", "real", "choice", "real or pair"


@dataclass(frozen=True)
class Option:
    """One option: its default, its kind and its admissible range.

    ``kind``: ``"int"`` (an integral number, not a bool), ``"real"`` (a finite number, not a
    bool), ``"choice"`` (one of ``choices``), ``"real or pair"`` (a real, or a pair ``(min, max)``
    of reals, each in the range). ``low``/``high`` bound the value (``None``: unbounded),
    exclusive where ``open_low``/``open_high``. ``optional``: ``None`` is accepted. ``rule`` is
    the error text after the option's name (``"must be >= 2"`` gives
    ``"reac_num must be >= 2, got 1"``).
    """

    default: Any
    kind: str
    rule: str
    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    choices: tuple = ()
    optional: bool = False

    def admits(self, value) -> bool:
        if value is None:
            return self.optional
        if self.kind == CHOICE:
            return isinstance(value, str) and value in self.choices
        if self.kind == REAL_OR_PAIR and isinstance(value, (tuple, list)):
            return len(value) == 2 and all(self._in_range(v) for v in value)
        if self.kind == INT and not isinstance(value, bool):
            if isinstance(value, float):
                if not value.is_integer():
                    return False
            else:
                try:
                    value = operator.index(value)  # ints, NumPy ints
                except TypeError:
                    return False
        return self._in_range(value)

    def _in_range(self, value) -> bool:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if not math.isfinite(value):
            return False
        if self.low is not None and (value <= self.low if self.open_low else value < self.low):
            return False
        return self.high is None or (value < self.high if self.open_high else value <= self.high)


# Defaults: the paper's (ACROA, SPEC §5) or the library's own; the optim package docstring says
# why DE's and random search's population is 50 rows and how CMA-ES starts.
_STRATEGIES = (
    "best1bin",
    "best1exp",
    "rand1bin",
    "rand1exp",
    "rand2bin",
    "rand2exp",
    "randtobest1bin",
    "randtobest1exp",
    "currenttobest1bin",
    "currenttobest1exp",
    "best2exp",
    "best2bin",
)

OPTIONS: dict[str, dict[str, Option]] = {
    "acroa": {
        "reac_num": Option(50, INT, "must be >= 2", low=2),
        "init": Option(
            "uniform", CHOICE, "must be one of ('uniform', 'sobol')", choices=("uniform", "sobol")
        ),
        "sigma": Option(0.1, REAL, "must be > 0", low=0, open_low=True),
        "chaos_c0": Option(
            0.7, REAL, "must be in (0, 1)", low=0, high=1, open_low=True, open_high=True
        ),
        "patience": Option(None, INT, "must be >= 1 or None", low=1, optional=True),
        "iterations": Option(None, INT, "must be an integer >= 1 or None", low=1, optional=True),
    },
    "cmaes": {
        "popsize": Option(None, INT, "must be an integer >= 2 or None", low=2, optional=True),
        "sigma0": Option(
            0.3, REAL, "must be a positive number (a fraction of the span)", low=0, open_low=True
        ),
    },
    "de": {
        "popsize": Option(50, INT, "(rows) must be an integer >= 5", low=5),
        "strategy": Option(
            "best1bin", CHOICE, f"must be one of {', '.join(_STRATEGIES)}", choices=_STRATEGIES
        ),
        "mutation": Option(
            (0.5, 1),
            REAL_OR_PAIR,
            "must be a number or a pair (min, max) in [0, 2)",
            low=0,
            high=2,
            open_high=True,
        ),
        "recombination": Option(0.7, REAL, "must be a number in [0, 1]", low=0, high=1),
        "tol": Option(0.01, REAL, "must be a number >= 0", low=0),
        "atol": Option(0.0, REAL, "must be a number >= 0", low=0),
    },
    "grad": {
        "starts": Option(8, INT, "must be an integer >= 1", low=1),
        "lr": Option(0.05, REAL, "must be a positive number", low=0, open_low=True),
    },
    "random": {
        "popsize": Option(50, INT, "must be an integer >= 1", low=1),
    },
}


def method_names() -> tuple[str, ...]:
    """The optimiser names, sorted: ``("acroa", "cmaes", "de", "grad", "random")``."""
    return tuple(sorted(OPTIONS))


def defaults(method: str) -> dict[str, Any]:
    """Every option of ``method`` with its default."""
    return {name: option.default for name, option in _spec(method).items()}


def check_options(method: str, options: dict) -> None:
    """Raise if ``options`` are not valid for ``method``; builds nothing.

    An unknown method raises ValueError naming the valid ones, an unknown option TypeError
    naming the valid ones (as a wrong keyword argument would), a bad value ValueError
    (``"reac_num must be >= 2, got 1"``).
    """
    spec = _spec(method)
    unknown = sorted(set(options) - set(spec))
    if unknown:
        raise TypeError(
            f"unknown option(s) {', '.join(map(repr, unknown))} for method {method!r}; "
            f"valid options: {', '.join(spec) or 'none'}"
        )
    for name, value in options.items():
        if not spec[name].admits(value):
            raise ValueError(f"{name} {spec[name].rule}, got {value!r}")


def _spec(method: str) -> dict[str, Option]:
    try:
        return OPTIONS[method]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown optimiser method {method!r}; valid methods: {', '.join(method_names())}"
        ) from None
