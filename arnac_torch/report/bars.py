"""Bar figures of the final RMSE: per joint and controller (``rmse_bars``) and the ablation
steps (``ablation``)."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from ..pipeline import ablation
from ..pipeline.results import ControllerResult
from ..sim.simulation import Rollout
from ._plot_base import (
    MAX_COLUMNS,
    _figure_legend,
    _grid_size,
    _joint_grid,
    _new_figure,
    _np,
)
from .stats import sample_std
from .style import (
    controller_colour,
    controller_hatch,
    controller_order,
    controller_title,
    joint_label,
)


def _rmse_entries(
    rollouts: Mapping[str, Rollout],
    rmse_table: Mapping[str, ControllerResult] | None,
    joints: int | None,
) -> dict[str, tuple[np.ndarray, np.ndarray | None, int | None]]:
    """{name: (rmse [n] (inf: diverged), sample std [n] or None, seed count or None)}."""
    entries: dict[str, tuple[np.ndarray, np.ndarray | None, int | None]] = {}
    if rmse_table is not None:
        n = joints
        for row in rmse_table.values():
            if row.rmse is not None:
                n = len(row.rmse)
        for name, row in rmse_table.items():
            if row.rmse is None:  # every seed diverged
                entries[name] = (np.full(n or 1, np.inf), None, None)
                continue
            value = _np([np.inf if v is None else v for v in row.rmse]).reshape(-1)
            if value.size != n:
                raise ValueError(
                    f"rmse_table[{name!r}].rmse has {value.size} entries, another row {n}"
                )
            std = row.rmse_std
            std = None if std is None else _np([np.nan if v is None else v for v in std])
            if row.rmse_per_seed is not None:
                count = sum(r is not None for r in row.rmse_per_seed)
            else:
                count = None if row.seeds is None else len(row.seeds)
            entries[name] = (value, std, count)
        return entries
    for name, rollout in rollouts.items():
        per = _np(rollout.rmse)
        per = per.reshape(per.shape[0], -1)
        finite = per[np.isfinite(per).all(1)]
        if per.shape[0] == 1 or finite.shape[0] == 0:
            entries[name] = (
                per[0] if per.shape[0] == 1 else np.full(per.shape[1], np.inf),
                None,
                None,
            )
        else:
            std = sample_std(finite)
            entries[name] = (finite.mean(0), std, finite.shape[0])
    return entries


def _seed_note(count: int | None, has_std: bool) -> str:
    """Legend suffix: ' (mean ± sample std over 3 seeds)', ' (1 seed)' or '' (no seeds)."""
    if not count:
        return ""
    if count == 1 or not has_std:
        return f" ({count} seed{'s' if count > 1 else ''})"
    return f" (mean ± sample std over {count} seeds)"


def _rmse_bars_figure(entries: Mapping[str, tuple], joint_names) -> Figure:
    """RMSE per joint: one group of bars per joint, one bar per controller."""
    names = controller_order(entries)
    values = np.array([entries[m][0] for m in names], dtype=np.float64)  # [C, n]
    n = values.shape[1]
    positive = values[np.isfinite(values) & (values > 0)]
    log = positive.size > 0 and positive.max() / positive.min() > 100.0
    # Every bar carries its value: beside the whisker while the bars are wide enough, else
    # upright above the bar (the value alone).
    upright = len(names) * n > 16

    fig = _new_figure(min(18.0, max(7.0, 0.75 * len(names) * n + 2.5)), 5.4)
    ax = fig.subplots()
    width = 0.8 / len(names)
    x = np.arange(n)
    for c, name in enumerate(names):
        offset = (c - (len(names) - 1) / 2) * width
        heights = np.where(np.isfinite(values[c]), values[c], np.nan)
        std = entries[name][1]
        stds = np.full(n, np.nan) if std is None else np.asarray(std, dtype=np.float64)
        count = entries[name][2]
        label = controller_title(name) + _seed_note(count, std is not None)
        ax.bar(
            x + offset,
            np.nan_to_num(heights, nan=0.0),
            width,
            color=controller_colour(name, names),
            alpha=0.85,
            label=label,
        )
        has_std = np.isfinite(stds) & np.isfinite(heights)
        if has_std.any():
            upper = stds[has_std]
            # A log axis cannot show a band through zero: the lower whisker then stops just
            # above 0 and runs off the bottom of the axes.
            lower = np.minimum(upper, 0.999 * heights[has_std]) if log else upper
            ax.errorbar(
                (x + offset)[has_std],
                heights[has_std],
                yerr=np.stack([lower, upper]),
                fmt="none",
                ecolor="black",
                elinewidth=1.0,
                capsize=3,
            )
        for xi, raw, h, s in zip(x + offset, values[c], heights, stds, strict=True):
            if np.isfinite(h):
                spread = np.isfinite(s) and not upright
                text = f"{h:.3g}" + (f"\n±{s:.2g}" if spread else "")
                top = h + (s if np.isfinite(s) else 0.0)
                ax.annotate(
                    text,
                    (xi, top),
                    xytext=(0, 3),
                    textcoords="offset points",
                    ha="center",
                    va="bottom",
                    fontsize="xx-small" if upright else "x-small",
                    rotation=90 if upright else 0,
                )
            else:
                ax.text(
                    xi,
                    0.03,
                    "diverged" if np.isinf(raw) else "no value",
                    transform=ax.get_xaxis_transform(),  # x in data, y in axes fraction
                    ha="center",
                    va="bottom",
                    fontsize="x-small",
                    rotation=90,
                    color="tab:red",
                )
    ax.set_xticks(x, [joint_label(j, joint_names) for j in range(n)])
    ax.set_ylabel("RMSE (eq. 31) [rad]")
    if log:
        ax.set_yscale("log")
        # Limits from the bars, not the whiskers: a lower whisker through zero (std >= mean)
        # runs off the bottom of the axes instead of stretching it over decades.
        ax.set_ylim(positive.min() / 5.0, positive.max() * (20.0 if upright else 8.0))
    else:
        spreads = np.array(
            [np.full(n, np.nan) if entries[m][1] is None else entries[m][1] for m in names],
            dtype=np.float64,
        )
        tops = values + np.nan_to_num(spreads)  # the whiskers and their labels stay inside
        top = float(np.max(tops[np.isfinite(tops)], initial=0.0))
        ax.set_ylim(0.0, (top if top > 0 else 1.0) * (1.4 if upright else 1.3))
    ax.grid(axis="y", alpha=0.3, which="both" if log else "major")
    _figure_legend(fig, [ax])
    ax.set_title(
        "Tracking RMSE per joint and controller"
        + (" (log scale)" if log else "")
        + (
            "; whiskers: sample std over seeds"
            if any(e[1] is not None for e in entries.values())
            else ""
        )
    )
    return fig


def _ablation_figure(entries: Mapping[str, tuple], joint_names) -> Figure:
    """The ablation (:mod:`arnac_torch.pipeline.ablation`): per joint, one bar per step in order,
    top to
    bottom, with PD and CTC at their own gains as dashed reference lines."""
    steps = ablation.steps_present(entries)
    names = [step.name for step in steps]
    n = len(next(iter(entries.values()))[0])
    width, _ = _grid_size(n, 1)
    fig = _new_figure(max(width, 9.0), 1.4 + math.ceil(n / MAX_COLUMNS) * (0.42 * len(names) + 1))
    cells = _joint_grid(fig, n, 1)
    y = np.arange(len(names))
    for j, (ax,) in enumerate(cells):
        values = np.array([entries[m][0][j] for m in names], dtype=np.float64)
        stds = np.array(
            [np.nan if entries[m][1] is None else entries[m][1][j] for m in names],
            dtype=np.float64,
        )
        finite = np.isfinite(values)
        ax.barh(
            y,
            np.where(finite, values, 0.0),
            xerr=np.where(np.isfinite(stds) & finite, stds, 0.0),
            color=[controller_colour(m, names) for m in names],
            hatch=[controller_hatch(m) for m in names],
            edgecolor="white",
            alpha=0.85,
            error_kw={"elinewidth": 1.0, "capsize": 2},
        )
        top = np.nanmax(np.where(finite, values + np.nan_to_num(stds), np.nan), initial=0.0)
        for yi, v, sd in zip(y, values, stds, strict=True):
            text = f"{v:.4g}" if np.isfinite(v) else "diverged"
            at = v + (sd if np.isfinite(sd) else 0.0) if np.isfinite(v) else 0.0
            ax.text(at, yi, f" {text}", va="center", fontsize="x-small")
        for ref, style in (("pd", "--"), ("ctc", ":")):
            if ref in entries and np.isfinite(entries[ref][0][j]):
                value = entries[ref][0][j]
                label = f"{controller_title(ref)} at its own gains"
                ax.axvline(
                    value, color=controller_colour(ref, names), ls=style, lw=1.5, label=label
                )
                top = max(top, value)
        positive = values[finite & (values > 0)]
        if positive.size and positive.max() / positive.min() > 30.0:  # bars over decades
            ax.set_xscale("log")
            ax.set_xlim(positive.min() / 3.0, 4.0 * top)
            ax.set_xlabel("RMSE (eq. 31) [rad], log scale")
        else:
            ax.set_xlim(0.0, 1.25 * top if top > 0 else 1.0)
            ax.set_xlabel("RMSE (eq. 31) [rad]")
        ax.set_yticks(y, [f"{i + 1}. {controller_title(m)}" for i, m in enumerate(names)])
        ax.invert_yaxis()
        if j % MAX_COLUMNS:
            ax.tick_params(labelleft=False)
        ax.set_title(joint_label(j, joint_names), fontsize="medium")
        ax.grid(axis="x", alpha=0.3, which="both")
    fig.suptitle(
        "Ablation of the adaptive law at ARNAC's gains: the terms added step by step "
        "(hatched: network not adapted"
        + (
            "; whiskers: sample std over seeds)"
            if any(entries[m][1] is not None for m in names)
            else ")"
        )
    )
    _figure_legend(fig, [c[0] for c in cells])
    return fig
