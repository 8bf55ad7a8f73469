"""Every optimiser's options, declared once: one pydantic dataclass per method.

This module imports neither torch nor any optimiser library, so a configuration can be checked
(:func:`check_options`) without building an optimiser. Each :class:`~.base.Optimizer` takes its
``defaults`` from :data:`OPTIONS` and checks its options with :func:`check_options` too, so the
two can never disagree. The configuration's schema (:mod:`arnac_torch.pipeline.config`) is
declared the same way.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from typing import Annotated, Any

from pydantic import ConfigDict, Field, PlainValidator, TypeAdapter, ValidationError
from pydantic.dataclasses import dataclass

from .. import names


class _Refused(ValueError):
    """An option's value outside its rule; the message is ``"<name> <rule>, got <value>"``."""

    def __init__(self, rule: str, value: Any) -> None:
        super().__init__(rule)
        self.rule, self.value = rule, value


def _real(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


def _within(value: float, low, high, open_low: bool, open_high: bool) -> bool:
    if low is not None and (value <= low if open_low else value < low):
        return False
    return high is None or (value < high if open_high else value <= high)


def _whole(value: Any) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, float):
        return value.is_integer()
    try:
        operator.index(value)  # ints, NumPy ints
    except TypeError:
        return False
    return True


def option(
    description: str,
    *,
    kind: type,
    rule: str,
    low: float | None = None,
    high: float | None = None,
    open_low: bool = False,
    open_high: bool = False,
    choices: tuple[str, ...] = (),
    optional: bool = False,
    pair: bool = False,
) -> Any:
    """An option's admissible values: ``kind`` int (an integral number, not a bool), float (a
    finite number, not a bool) or str (one of ``choices``); ``low``/``high`` bound it (exclusive
    where ``open_low``/``open_high``); ``optional``: None is accepted; ``pair``: a pair
    ``(min, max)`` of such numbers is accepted too. ``rule`` is the error text after the
    option's name (``"must be >= 2"`` gives ``"reac_num must be >= 2, got 1"``)."""

    def admits(value: Any) -> bool:
        if value is None:
            return optional
        if kind is str:
            return isinstance(value, str) and value in choices
        if pair and isinstance(value, (tuple, list)):
            return len(value) == 2 and all(in_range(v) for v in value)
        if kind is int:
            if not _whole(value):
                return False
            value = value if isinstance(value, float) else operator.index(value)
        return in_range(value)

    def in_range(value: Any) -> bool:
        return _real(value) and _within(value, low, high, open_low, open_high)

    def check(value: Any) -> Any:
        if not admits(value):
            raise _Refused(rule, value)
        return value

    schema: Any = kind if not pair else kind | tuple[float, float]
    if optional:
        schema = schema | None
    bounds = {"ge" if not open_low else "gt": low} if low is not None else {}
    if high is not None:
        bounds["le" if not open_high else "lt"] = high
    extra = {"enum": list(choices)} if choices else None
    return Annotated[
        Any,
        PlainValidator(check, json_schema_input_type=schema),
        Field(description=description, json_schema_extra=extra),
    ]


def _options(cls):
    return dataclass(config=ConfigDict(extra="forbid"), frozen=True)(cls)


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


@_options
class AcroaOptions:
    reac_num: option("ReacNum: molecules per population", kind=int, rule="must be >= 2", low=2) = 50
    init: option(
        "the first population: uniform or a scrambled Sobol sequence",
        kind=str,
        rule="must be one of ('uniform', 'sobol')",
        choices=("uniform", "sobol"),
    ) = "uniform"
    sigma: option(
        "the reactions' step, a fraction of the box",
        kind=float,
        rule="must be > 0",
        low=0,
        open_low=True,
    ) = 0.1
    chaos_c0: option(
        "c0 of the chaotic map",
        kind=float,
        rule="must be in (0, 1)",
        low=0,
        high=1,
        open_low=True,
        open_high=True,
    ) = 0.7
    patience: option(
        "stop after this many iterations without a strict improvement (None: never)",
        kind=int,
        rule="must be >= 1 or None",
        low=1,
        optional=True,
    ) = None
    iterations: option(
        "stop after this many iterations (None: the budget alone; the paper: 100)",
        kind=int,
        rule="must be an integer >= 1 or None",
        low=1,
        optional=True,
    ) = None


@_options
class CmaesOptions:
    popsize: option(
        "rows per generation (None: pycma's default)",
        kind=int,
        rule="must be an integer >= 2 or None",
        low=2,
        optional=True,
    ) = None
    sigma0: option(
        "the initial step, a fraction of the box's span",
        kind=float,
        rule="must be a positive number (a fraction of the span)",
        low=0,
        open_low=True,
    ) = 0.3


@_options
class DeOptions:
    popsize: option(
        "rows per generation", kind=int, rule="(rows) must be an integer >= 5", low=5
    ) = 50
    strategy: option(
        "scipy's differential_evolution strategy",
        kind=str,
        rule=f"must be one of {', '.join(_STRATEGIES)}",
        choices=_STRATEGIES,
    ) = "best1bin"
    mutation: option(
        "the differential weight, or (min, max) for dithering",
        kind=float,
        rule="must be a number or a pair (min, max) in [0, 2)",
        low=0,
        high=2,
        open_high=True,
        pair=True,
    ) = (0.5, 1)
    recombination: option(
        "the crossover probability", kind=float, rule="must be a number in [0, 1]", low=0, high=1
    ) = 0.7
    tol: option("scipy's relative tolerance", kind=float, rule="must be a number >= 0", low=0) = (
        0.01
    )
    atol: option("scipy's absolute tolerance", kind=float, rule="must be a number >= 0", low=0) = (
        0.0
    )


@_options
class GradOptions:
    starts: option(
        "independent Adam runs from random starts", kind=int, rule="must be an integer >= 1", low=1
    ) = 8
    lr: option(
        "Adam's learning rate", kind=float, rule="must be a positive number", low=0, open_low=True
    ) = 0.05


@_options
class RandomOptions:
    popsize: option("rows per batch", kind=int, rule="must be an integer >= 1", low=1) = 50


#: Method name -> the dataclass of its options.
OPTIONS: dict[str, type] = dict(
    zip(
        names.METHODS,
        (AcroaOptions, CmaesOptions, DeOptions, GradOptions, RandomOptions),
        strict=True,
    )
)
_ADAPTERS = {method: TypeAdapter(cls) for method, cls in OPTIONS.items()}


def method_names() -> tuple[str, ...]:
    """The optimiser names, sorted: ``("acroa", "cmaes", "de", "grad", "random")``."""
    return tuple(sorted(OPTIONS))


def defaults(method: str) -> dict[str, Any]:
    """Every option of ``method`` with its default."""
    return {f.name: f.default for f in dataclasses.fields(_spec(method))}


def check_options(method: str, options: dict) -> None:
    """Raise if ``options`` are not valid for ``method``; builds nothing.

    An unknown method raises ValueError naming the valid ones, an unknown option TypeError
    naming the valid ones (as a wrong keyword argument would), a bad value ValueError
    (``"reac_num must be >= 2, got 1"``).
    """
    valid = list(defaults(method))
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise TypeError(
            f"unknown option(s) {', '.join(map(repr, unknown))} for method {method!r}; "
            f"valid options: {', '.join(valid) or 'none'}"
        )
    try:
        _ADAPTERS[method].validate_python(options)
    except ValidationError as exc:
        error = exc.errors()[0]
        refused = error["ctx"]["error"]
        raise ValueError(f"{error['loc'][0]} {refused.rule}, got {refused.value!r}") from None


def _spec(method: str) -> type:
    try:
        return OPTIONS[method]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown optimiser method {method!r}; valid methods: {', '.join(method_names())}"
        ) from None
