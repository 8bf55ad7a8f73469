"""The pretraining convergence figure: best J so far against evaluations and wall time."""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib import ticker
from matplotlib.figure import Figure

from ._plot_base import (
    _figure_legend,
    _new_figure,
    _np,
    _seed_span,
    panel_label,
)
from .style import (
    method_colour,
    method_controller,
    method_title,
)


@dataclass(frozen=True)
class _Curve:
    """One optimiser seed's best J so far against evaluations (and seconds)."""

    best: np.ndarray  # [K], best so far, inf -> nan
    evaluations: np.ndarray | None  # [K]
    seconds: np.ndarray | None  # [K]
    seed: int | None


def _as_record(value: Any) -> Any:
    """A history record as a mapping: a Mapping as is, an object with ``best`` or
    ``objective`` attributes (e.g. :class:`arnac_torch.optim.base.History`) by its fields."""
    if isinstance(value, Mapping):
        return value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    if hasattr(value, "best") or hasattr(value, "objective"):
        keys = ("best", "objective", "evaluations", "seconds", "seed")
        return {k: getattr(value, k) for k in keys if getattr(value, k, None) is not None}
    return value


def _curve(value: Any, where: str) -> _Curve:
    value = _as_record(value)
    if isinstance(value, Mapping):
        key = "best" if "best" in value else "objective"
        if key not in value:
            raise ValueError(f"pretrain_history{where} needs 'best' or 'objective'")
        y = _np(value[key]).reshape(-1)
        columns = {}
        for name in ("evaluations", "seconds"):
            column = value.get(name)
            columns[name] = None if column is None else _np(column).reshape(-1)
            if columns[name] is not None and columns[name].shape != y.shape:
                raise ValueError(
                    f"pretrain_history{where} {name!r} has {columns[name].size} entries, "
                    f"{key!r} {y.size}"
                )
        seed = value.get("seed")
        return _Curve(
            _best_so_far(y),
            columns["evaluations"],
            columns["seconds"],
            None if seed is None else int(seed),
        )
    return _Curve(_best_so_far(_np(value).reshape(-1)), None, None, None)


def _best_so_far(y: np.ndarray) -> np.ndarray:
    y = np.where(np.isnan(y), np.inf, y)
    best = np.minimum.accumulate(y) if y.size else y
    return np.where(np.isfinite(best), best, np.nan)


def _curves(method: str, value: Any) -> list[_Curve]:
    """A method's history: one seed (a sequence of J or a mapping) or a list of mappings."""
    value = _as_record(value)
    if (
        isinstance(value, Sequence)
        and value
        and all(isinstance(_as_record(v), Mapping) for v in value)
    ):
        curves = [_curve(v, f"[{method!r}][{i}]") for i, v in enumerate(value)]
    else:
        curves = [_curve(value, f"[{method!r}]")]
    return [c for c in curves if c.best.size]


def _on_grid(curves: list[_Curve], axis: str) -> tuple[np.ndarray, np.ndarray]:
    """Best-so-far of every seed as a step function on the union of their x values:
    ``(x [G], values [seeds, G])``; NaN before a seed's first point, its last value after."""
    xs = [getattr(c, axis) if axis != "index" else np.arange(1, c.best.size + 1.0) for c in curves]
    grid = np.unique(np.concatenate(xs))
    rows = []
    for x, c in zip(xs, curves, strict=True):
        order = np.argsort(x, kind="stable")
        x, best = x[order], np.fmin.accumulate(c.best[order])
        idx = np.searchsorted(x, grid, side="right") - 1
        rows.append(np.where(idx >= 0, best[np.clip(idx, 0, None)], np.nan))
    return grid, np.stack(rows)


def _method_seeds(method: str, curves, seeds, saved_seed) -> tuple[list[str], int | None]:
    """Labels of a method's seeds and the index of the saved checkpoint's seed (or None)."""
    values = [c.seed for c in curves]
    if any(v is None for v in values):
        for key in (method, method_controller(method)):
            if seeds is not None and key in seeds and len(seeds[key]) == len(curves):
                values = [int(s) for s in seeds[key]]
                break
    if any(v is None for v in values):
        labels = [f"run {i + 1}" for i in range(len(curves))]
        return labels, None
    saved = None
    for key in (method, method_controller(method)):
        if saved_seed is not None and key in saved_seed and int(saved_seed[key]) in values:
            saved = values.index(int(saved_seed[key]))
            break
    return [f"seed {v}" for v in values], saved


def _minor_log_labels(every: bool, digits: int) -> ticker.Formatter:
    """Plain labels for the minor ticks of a log axis: all of them, or only 2·10^k and 5·10^k."""

    def label(value: float, _pos) -> str:
        mantissa = round(value / 10 ** math.floor(math.log10(value)), 6)
        return f"{value:.{digits}g}" if every or mantissa in (2.0, 5.0) else ""

    return ticker.FuncFormatter(label)


def _pretrain_figure(history: Mapping[str, Any], seeds, saved_seed) -> Figure | None:
    series = {m: _curves(m, v) for m, v in history.items()}
    series = {m: c for m, c in series.items() if c}
    if not series:
        return None
    all_curves = [c for curves in series.values() for c in curves]
    by_evaluations = all(c.evaluations is not None for c in all_curves)
    with_seconds = all(c.seconds is not None for c in all_curves)
    axes_spec = [("evaluations" if by_evaluations else "index")]
    if with_seconds:
        axes_spec.append("seconds")
    fig = _new_figure(7.0 * len(axes_spec) + 1.0, 5.2)
    axes = fig.subplots(1, len(axes_spec), squeeze=False, sharey=True)[0]
    finite_values = []
    for method, curves in series.items():
        color = method_colour(method, list(series))
        title = method_title(method)
        labels, saved = _method_seeds(method, curves, seeds, saved_seed)
        if len(curves) == 1:
            main_label = f"{title} ({labels[0]})"
        else:
            span = (
                _seed_span([int(s.split()[-1]) for s in labels])
                if labels[0].startswith("seed")
                else f"{len(curves)} runs"
            )
            main_label = f"{title}: mean over {span} (band: min–max)"
        for ax, axis in zip(axes, axes_spec, strict=True):
            grid, values = _on_grid(curves, axis)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                complete = ~np.isnan(values).any(0)  # every seed has a point
                mean = np.where(complete, np.nanmean(values, 0), np.nan)
                lo, hi = np.nanmin(values, 0), np.nanmax(values, 0)
            ax.plot(
                grid,
                mean,
                color=color,
                linewidth=1.8,
                drawstyle="steps-post",
                marker="o",  # a record is visible even alone (one Adam step)
                markersize=3,
                label=main_label,
            )
            if len(curves) > 1:
                ax.fill_between(grid, lo, hi, color=color, alpha=0.2, linewidth=0, step="post")
                if saved is not None:
                    ax.plot(
                        grid,
                        values[saved],
                        color=color,
                        linewidth=0.9,
                        linestyle=":",
                        drawstyle="steps-post",
                        label=f"{title} {labels[saved]} (saved checkpoint)",
                    )
            finite_values.append(values[np.isfinite(values)])
    flat = np.concatenate(finite_values) if finite_values else np.array([])
    xlabels = {
        "evaluations": "objective evaluations consumed (one rollout of the design model each;\n"
        "a gradient step's evaluations also run a backward pass)",
        "index": "record index (ACROA iteration / Adam step: their costs differ)",
        "seconds": "wall-clock seconds",
    }
    for k, (ax, axis) in enumerate(zip(axes, axes_spec, strict=True)):
        if flat.size and (flat > 0).all():
            ax.set_yscale("log")
            ratio = flat.max() / flat.min()
            if ratio < 100:  # within two decades: plain numbers, not 10^x
                # enough significant digits to tell neighbouring ticks apart
                digits = max(3, math.ceil(-math.log10(max(ratio - 1.0, 1e-12))) + 2)
                fmt = ticker.FuncFormatter(lambda v, _, d=digits: f"{v:.{d}g}")
                ax.yaxis.set_major_formatter(fmt)
                ax.yaxis.set_minor_formatter(_minor_log_labels(every=ratio < 10, digits=digits))
        ax.set_xlabel(xlabels[axis])
        ax.grid(alpha=0.3, which="both")
        against = {"evaluations": "evaluations", "index": "record", "seconds": "wall time"}[axis]
        ax.set_title(f"{panel_label(k)} best J so far against {against}", fontsize="medium")
    axes[0].set_ylabel(r"best $J$ = mean $\|\varepsilon\|^2/2$ [rad²]")
    fig.suptitle("Pretraining convergence on the design model")
    _figure_legend(fig, axes)
    return fig
