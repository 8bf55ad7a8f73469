"""The paper's figure set (Figs. 6–15) and three summary figures, from finished rollouts.

Everything here works on recorded data only (:class:`~arnac_torch.simulation.Rollout` objects
and plain dicts); nothing is drawn inside a simulation or training loop.

Figures are :class:`matplotlib.figure.Figure` objects rendered by ``FigureCanvasAgg``: this
module never touches pyplot's global state nor the user's backend (no ``matplotlib.use``), so it
is safe inside an interactive session and on a headless machine alike. Files are written
atomically (a reader never sees half a PNG).

Batched rollouts (e.g. ``nnbc`` over seeds): time histories show element 0 as the
representative, with the range (min–max) over all elements shaded where that is meaningful
(tracking error, running RMSE); titles say so. Samples of an element after its divergence time
are not drawn.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ._files import atomic_write_with
from .dynamics import TwoLinkArm
from .kinematics import end_effector_path, joint_positions
from .simulation import Rollout

DPI = 120
FIGURE_DIR = "figures"

#: Preferred order and display names; unknown controller names are drawn after these.
CONTROLLER_ORDER = ("ctc", "pd", "nnbc", "arnac", "grad")
DISPLAY_NAMES = {
    "ctc": "CTC",
    "pd": "PD",
    "nnbc": "NNBC",
    "arnac": "ARNAC",
    "grad": "grad-pretrained",
}
CONTROLLER_COLORS = {
    "ctc": "tab:red",
    "pd": "tab:orange",
    "nnbc": "tab:blue",
    "arnac": "tab:green",
    "grad": "tab:purple",
}
_EXTRA_COLORS = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
JOINT_COLORS = ("tab:blue", "tab:red")
ACTUAL_COLOR, ERROR_COLOR = "tab:blue", "tab:red"
#: Default labels of the positional ``event_times`` (paper: eq. 29 at 3 s, eq. 30 at 6 s).
EVENT_LABELS = ("mass change", "disturbance on")
_EVENT_COLORS = ("dimgray", "tab:brown", "tab:olive", "tab:cyan")
_PRETRAIN_NAMES = {"acroa": "ACROA", "grad": "gradient (Adam)"}
_PRETRAIN_COLORS = {"acroa": "tab:green", "grad": "tab:purple"}
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")

Events = list[tuple[float, str, str]]  # (time, label, colour)


# --------------------------------------------------------------------------- helpers


def _np(x: torch.Tensor | Sequence[float]) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().to("cpu", torch.float64).numpy()
    return np.asarray(x, dtype=np.float64)


def _display(name: str) -> str:
    return DISPLAY_NAMES.get(name, name)


def _ordered(names) -> list[str]:
    names = list(names)
    known = [n for n in CONTROLLER_ORDER if n in names]
    return known + [n for n in names if n not in CONTROLLER_ORDER]


def _color(name: str, names: Sequence[str]) -> str:
    if name in CONTROLLER_COLORS:
        return CONTROLLER_COLORS[name]
    extras = [n for n in names if n not in CONTROLLER_COLORS]
    return _EXTRA_COLORS[extras.index(name) % len(_EXTRA_COLORS)]


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    try:
        atomic_write_with(path, lambda handle: fig.savefig(handle, format="png", dpi=DPI))
    finally:
        fig.clear()
    return path


def _events(event_times: Mapping[str, float] | Sequence[float] | None) -> Events:
    if event_times is None:
        return []
    if isinstance(event_times, Mapping):
        items = [(float(t), str(label)) for label, t in event_times.items()]
    else:
        items = [
            (float(t), EVENT_LABELS[i] if i < len(EVENT_LABELS) else f"event {i + 1}")
            for i, t in enumerate(event_times)
        ]
    return [
        (t, f"{label} ({t:g} s)", _EVENT_COLORS[i % len(_EVENT_COLORS)])
        for i, (t, label) in enumerate(items)
    ]


def _draw_events(ax: Axes, events: Events, t0: float, t1: float) -> None:
    for t, label, color in events:
        if t0 <= t <= t1:
            ax.axvline(t, color=color, linestyle="--", linewidth=1.0, alpha=0.8, label=label)


def _figure_legend(fig: Figure, axes, events: Events = ()) -> None:
    """One legend for the whole figure, below the axes, each label once, events last."""
    handles: dict[str, Any] = {}
    for ax in np.ravel(axes):
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if not label.startswith("_"):
                handles.setdefault(label, handle)
    event_labels = {label for _, label, _ in events}
    labels = sorted(handles, key=lambda label: label in event_labels)  # stable
    if labels:
        fig.legend(
            [handles[label] for label in labels],
            labels,
            loc="outside lower center",
            ncol=len(labels) if len(labels) <= 6 else math.ceil(len(labels) / 2),
            fontsize="small",
            frameon=False,
        )


def _focus_after_transient(ax: Axes, times: np.ndarray, values: np.ndarray, unit: str) -> None:
    """Zoom the y axis past the initial transient when its peaks would flatten the rest.

    ``values [S, 2]``. The limits cover t >= 5 % of the horizon; the off-scale extremes of the
    first 5 % are written into the axes, so nothing is hidden silently.
    """
    t_cut = times[0] + 0.05 * (times[-1] - times[0])
    late = values[times >= t_cut]
    if not np.isfinite(late).any() or not np.isfinite(values).any():
        return
    lo, hi = np.nanmin(late), np.nanmax(late)
    full_lo, full_hi = np.nanmin(values), np.nanmax(values)
    span = max(hi - lo, 1e-12)
    if (full_hi - full_lo) <= 2.5 * span:
        return
    pad = 0.12 * span
    ax.set_ylim(lo - pad, hi + pad)
    notes = []
    for j in range(values.shape[1]):
        column = values[:, j]
        low, high = np.nanmin(column), np.nanmax(column)
        extremes = [v for v in (low, high) if v < lo - pad or v > hi + pad]
        notes += [f"joint {j + 1}: {v:.3g} {unit}" for v in extremes]
    if notes:
        ax.text(
            0.01,
            0.97,
            f"off scale for t < {t_cut:.2g} s (initial transient): " + ", ".join(notes),
            transform=ax.transAxes,
            ha="left",
            va="top",
            fontsize="x-small",
            bbox={"boxstyle": "round", "facecolor": "white", "edgecolor": "0.7", "alpha": 0.9},
        )


def _valid_mask(times: np.ndarray, diverged_at: float) -> np.ndarray:
    """Samples recorded before the element left the envelope (its state is zeroed after)."""
    return times < diverged_at if math.isfinite(diverged_at) else np.ones_like(times, bool)


def _masked(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``values [S, ...]`` with the invalid samples set to NaN (matplotlib leaves a gap)."""
    out = np.array(values, dtype=np.float64, copy=True)
    out[~valid] = np.nan
    return out


def _status(rollout: Rollout) -> str:
    """'' or a note on divergence for a title."""
    diverged_at = _np(rollout.diverged_at).reshape(-1)
    bad = np.isfinite(diverged_at)
    if not bad.any():
        return ""
    if diverged_at.size == 1:
        return f" — DIVERGED at t = {diverged_at[0]:.3g} s"
    first = diverged_at[bad].min()
    return f" — {int(bad.sum())} of {diverged_at.size} DIVERGED (first at t = {first:.3g} s)"


def _batch_note(rollout: Rollout, shaded: str | None) -> str:
    batch = _np(rollout.diverged_at).reshape(-1).size
    if batch == 1:
        return ""
    note = f"element 0 of {batch} shown"
    return f" ({note}; {shaded})" if shaded else f" ({note})"


def _check_rollout(name: str, rollout: Rollout) -> None:
    if not _SAFE_NAME.match(name):
        raise ValueError(f"controller name {name!r} is not usable in a file name")
    if not isinstance(rollout, Rollout):
        raise TypeError(f"rollouts[{name!r}] must be a Rollout, got {type(rollout).__name__}")
    missing = [f for f in ("q", "tau", "error", "reference") if getattr(rollout, f) is None]
    if missing:
        raise ValueError(
            f"rollouts[{name!r}] has no recorded {', '.join(missing)}: simulate(..., record=True)"
        )
    q = rollout.q
    if q.dim() != 3 or q.shape[-1] != 2 or q.shape[1] != rollout.times.numel():
        raise ValueError(
            f"rollouts[{name!r}].q must be [B, S, 2] with S = len(times) = "
            f"{rollout.times.numel()}, got {tuple(q.shape)}"
        )


def _range_band(ax: Axes, times: np.ndarray, values: np.ndarray, color: str, label: str) -> None:
    """Shade min–max over the batch of ``values [B, S]`` (NaN-aware)."""
    if values.shape[0] < 2:
        return
    with warnings.catch_warnings():  # all-NaN columns (every element diverged) stay NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        lo, hi = np.nanmin(values, 0), np.nanmax(values, 0)
    ax.fill_between(times, lo, hi, color=color, alpha=0.2, linewidth=0, label=label)


# --------------------------------------------------------------------------- per controller


def _tracking_figure(name: str, rollout: Rollout, events: Events) -> Figure:
    """Figs. 6, 9, 11, 13: per joint, position vs desired and the tracking error."""
    times = _np(rollout.times)
    diverged_at = _np(rollout.diverged_at).reshape(-1)
    valid = np.stack([_valid_mask(times, d) for d in diverged_at])  # [B, S]
    q = _masked(_np(rollout.q[0]), valid[0])
    q_d = _np(rollout.reference[:, 0])
    errors = np.stack([_masked(_np(rollout.error[b]), valid[b]) for b in range(len(valid))])
    batch = len(valid)

    fig = _new_figure(12.0, 6.6)
    axes = fig.subplots(2, 2, sharex=True, squeeze=False)
    for j in range(2):
        ax_q, ax_e = axes[j]
        ax_q.plot(
            times, q_d[:, j], color="black", linestyle="--", linewidth=1.4, label="desired $q_d$"
        )
        ax_q.plot(times, q[:, j], color=ACTUAL_COLOR, linewidth=1.2, label="actual $q$")
        ax_q.set_ylabel(f"$q_{j + 1}$ [rad]")
        ax_q.set_title(f"({'ab'[j]}) link {j + 1}: joint position", fontsize="medium")

        _range_band(
            ax_e, times, errors[:, :, j], ERROR_COLOR, f"error range over all {batch} elements"
        )
        ax_e.plot(
            times,
            errors[0, :, j],
            color=ERROR_COLOR,
            linewidth=1.0,
            label=r"tracking error $\varepsilon = q_d - q$",
        )
        ax_e.axhline(0.0, color="0.6", linewidth=0.6)
        ax_e.set_ylabel(rf"$\varepsilon_{j + 1}$ [rad]")
        ax_e.set_title(f"({'ab'[j]}) link {j + 1}: tracking error", fontsize="medium")
        for ax in (ax_q, ax_e):
            _draw_events(ax, events, times[0], times[-1])
            ax.grid(alpha=0.3)
            ax.set_xlim(times[0], times[-1])
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(
        f"{_display(name)}: joint positions and tracking errors"
        f"{_batch_note(rollout, None)}{_status(rollout)}"
    )
    _figure_legend(fig, axes, events)
    return fig


def _torque_rmse_figure(name: str, rollout: Rollout, events: Events) -> Figure:
    """Figs. 7, 10, 12, 14: control torques and the running RMSE of eq. 31."""
    times = _np(rollout.times)
    diverged_at = _np(rollout.diverged_at).reshape(-1)
    valid = np.stack([_valid_mask(times, d) for d in diverged_at])
    tau = _masked(_np(rollout.tau[0]), valid[0])
    running = np.stack(
        [_masked(_np(r), valid[b]) for b, r in enumerate(rollout.running_rmse())]
    )  # [B, S, 2]
    batch = len(valid)

    fig = _new_figure(12.0, 6.6)
    ax_tau, ax_rmse = fig.subplots(2, 1, sharex=True)
    for j in range(2):
        ax_tau.plot(times, tau[:, j], color=JOINT_COLORS[j], linewidth=0.8, label=f"joint {j + 1}")
        _range_band(
            ax_rmse,
            times,
            running[:, :, j],
            JOINT_COLORS[j],
            f"joint {j + 1}: range over {batch} elements",
        )
        ax_rmse.plot(
            times, running[0, :, j], color=JOINT_COLORS[j], linewidth=1.4, label=f"joint {j + 1}"
        )
    final = ", ".join(f"joint {j + 1} {_np(rollout.rmse)[0, j]:.3g} rad" for j in range(2))
    if batch > 1:
        final = f"element 0: {final}"
    ax_tau.set_ylabel(r"torque $\tau$ [N·m]")
    ax_tau.set_title("(a) control input torque", fontsize="medium")
    ax_rmse.set_ylabel("running RMSE [rad]")
    ax_rmse.set_title(f"(b) RMSE over the samples so far (final: {final})", fontsize="medium")
    ax_rmse.set_xlabel("time [s]")
    ax_rmse.set_ylim(bottom=0.0)
    for ax in (ax_tau, ax_rmse):
        _draw_events(ax, events, times[0], times[-1])
        ax.grid(alpha=0.3)
        ax.set_xlim(times[0], times[-1])
    _focus_after_transient(ax_tau, times, tau, "N·m")
    fig.suptitle(
        f"{_display(name)}: control torques and RMSE{_batch_note(rollout, None)}{_status(rollout)}"
    )
    _figure_legend(fig, [ax_tau, ax_rmse], events)
    return fig


# --------------------------------------------------------------------------- comparisons


def _approximation_figure(
    rollouts: Mapping[str, Rollout], names: list[str], events: Events
) -> Figure:
    """Fig. 15: approximation error y − ŷ of the network, per joint and controller."""
    fig = _new_figure(5.2 * len(names) + 1.0, 6.2)
    axes = fig.subplots(2, len(names), sharex=True, sharey="row", squeeze=False)
    for c, name in enumerate(names):
        rollout = rollouts[name]
        times = _np(rollout.times)
        valid = _valid_mask(times, float(_np(rollout.diverged_at).reshape(-1)[0]))
        approx = _masked(_np(rollout.y_true[0] - rollout.y_hat[0]), valid)
        for j in range(2):
            ax = axes[j, c]
            ax.plot(
                times,
                approx[:, j],
                color=_color(name, names),
                linewidth=0.8,
                label="_approximation error",
            )
            ax.axhline(0.0, color="0.6", linewidth=0.6)
            _draw_events(ax, events, times[0], times[-1])
            ax.grid(alpha=0.3)
            ax.set_xlim(times[0], times[-1])
            rms = float(np.sqrt(np.nanmean(approx[:, j] ** 2)))
            ax.set_title(
                f"({'abcdefgh'[c]}) {_display(name)}, joint {j + 1}: RMS {rms:.3g} N·m",
                fontsize="medium",
            )
            if c == 0:
                ax.set_ylabel(rf"$y_{j + 1} - \hat{{y}}_{j + 1}$ [N·m]")
        axes[-1, c].set_xlabel("time [s]")
    batched = [n for n in names if _np(rollouts[n].diverged_at).size > 1]
    note = f" (element 0 shown for {', '.join(map(_display, batched))})" if batched else ""
    fig.suptitle(r"Approximation error $y(\vartheta) - \hat{y}$ of the RBF network (eq. 12)" + note)
    _figure_legend(fig, axes, events)
    return fig


def _rmse_entries(
    rollouts: Mapping[str, Rollout], rmse_table: Mapping[str, Mapping] | None
) -> dict[str, tuple[np.ndarray, np.ndarray | None, int | None]]:
    """{name: (rmse [2], std [2] or None, count or None)} from the table or the rollouts."""
    entries: dict[str, tuple[np.ndarray, np.ndarray | None, int | None]] = {}
    if rmse_table is not None:
        for name, row in rmse_table.items():
            if "rmse" not in row:
                raise ValueError(f"rmse_table[{name!r}] has no 'rmse' entry")
            value = _np(row["rmse"]).reshape(-1)
            std = row.get("rmse_std")
            std = None if std is None else _np(std).reshape(-1)
            seeds = row.get("seeds")
            entries[name] = (value, std, None if seeds is None else len(seeds))
        return entries
    for name, rollout in rollouts.items():
        per = _np(rollout.rmse).reshape(-1, 2)
        finite = per[np.isfinite(per).all(1)]
        if per.shape[0] == 1 or finite.shape[0] == 0:
            entries[name] = (per[0] if per.shape[0] == 1 else np.full(2, np.inf), None, None)
        else:
            std = finite.std(0, ddof=1) if finite.shape[0] > 1 else None
            entries[name] = (finite.mean(0), std, finite.shape[0])
    return entries


def _rmse_bars_figure(entries: Mapping[str, tuple]) -> Figure:
    names = _ordered(entries)
    values = np.array([entries[n][0] for n in names], dtype=np.float64)  # [C, 2]
    positive = values[np.isfinite(values) & (values > 0)]
    log = positive.size > 0 and positive.max() / positive.min() > 100.0

    fig = _new_figure(max(6.0, 1.5 * len(names) + 2.5), 4.8)
    ax = fig.subplots()
    width = 0.38
    x = np.arange(len(names))
    for j in range(2):
        offset = (j - 0.5) * width
        heights = np.where(np.isfinite(values[:, j]), values[:, j], np.nan)
        stds = np.array([entries[n][1][j] if entries[n][1] is not None else np.nan for n in names])
        ax.bar(
            x + offset,
            np.nan_to_num(heights, nan=0.0),
            width,
            color=JOINT_COLORS[j],
            alpha=0.85,
            label=f"joint {j + 1}",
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
                capsize=4,
            )
        for xi, raw, h, s in zip(x + offset, values[:, j], heights, stds, strict=True):
            if np.isfinite(h):
                text = f"{h:.3g}" + (f"\n±{s:.2g}" if np.isfinite(s) else "")
                top = h + (s if np.isfinite(s) else 0.0)
                ax.annotate(
                    text,
                    (xi, top),
                    xytext=(0, 3),
                    textcoords="offset points",
                    ha="center",
                    va="bottom",
                    fontsize="x-small",
                )
            else:
                ax.text(
                    xi,
                    0.03,
                    "diverged (RMSE = inf)" if np.isinf(raw) else "no value",
                    transform=ax.get_xaxis_transform(),  # x in data, y in axes fraction
                    ha="center",
                    va="bottom",
                    fontsize="x-small",
                    rotation=90,
                    color="tab:red",
                )
    labels = []
    for n in names:
        count = entries[n][2]
        labels.append(_display(n) + (f"\n(mean ± std, n={count})" if count else ""))
    ax.set_xticks(x, labels)
    ax.set_ylabel("RMSE (eq. 31) [rad]")
    if log:
        ax.set_yscale("log")
        # Limits from the bars, not the whiskers: a lower whisker through zero (std >= mean)
        # runs off the bottom of the axes instead of stretching it over decades.
        ax.set_ylim(positive.min() / 5.0, positive.max() * 8.0)
    else:
        ax.set_ylim(0.0, (positive.max() if positive.size else 1.0) * 1.3)
    ax.grid(axis="y", alpha=0.3, which="both" if log else "major")
    ax.legend(fontsize="small")
    ax.set_title("Tracking RMSE per joint" + (" (log scale)" if log else ""))
    return fig


def _history(value) -> tuple[np.ndarray, np.ndarray | None]:
    """A history entry: a sequence of J, or {"objective"/"best": [...], "evaluations": [...]}."""
    if isinstance(value, Mapping):
        key = "best" if "best" in value else "objective"
        if key not in value:
            raise ValueError("a pretrain_history mapping needs 'best' or 'objective'")
        y = _np(value[key]).reshape(-1)
        evaluations = value.get("evaluations")
        x = None if evaluations is None else _np(evaluations).reshape(-1)
        if x is not None and x.shape != y.shape:
            raise ValueError("pretrain_history 'evaluations' must match the objective's length")
        return y, x
    return _np(value).reshape(-1), None


def _pretrain_figure(history: Mapping[str, Any]) -> Figure | None:
    series = {name: _history(value) for name, value in history.items()}
    series = {name: s for name, s in series.items() if s[0].size}
    if not series:
        return None
    by_evaluations = all(x is not None for _, x in series.values())
    fig = _new_figure(8.0, 4.8)
    ax = fig.subplots()
    all_best = []
    for i, (name, (y, x)) in enumerate(series.items()):
        y = np.where(np.isfinite(y), y, np.nan)
        with np.errstate(all="ignore"):
            best = np.fmin.accumulate(y)
        steps = x if by_evaluations else np.arange(1, y.size + 1)
        color = _PRETRAIN_COLORS.get(name, _EXTRA_COLORS[i % len(_EXTRA_COLORS)])
        label = _PRETRAIN_NAMES.get(name, name)
        if not np.allclose(best, y, equal_nan=True):
            ax.plot(
                steps,
                y,
                linestyle="none",
                marker=".",
                markersize=3,
                color=color,
                alpha=0.4,
                label=f"{label}: recorded J",
            )
        ax.plot(
            steps,
            best,
            color=color,
            linewidth=1.8,
            drawstyle="steps-post",
            label=f"{label}: best J so far",
        )
        all_best.append(best[np.isfinite(best)])
    values = np.concatenate(all_best) if all_best else np.array([])
    if values.size and (values > 0).all():
        ax.set_yscale("log")
    ax.set_xlabel(
        "objective evaluations"
        if by_evaluations
        else "iteration (ACROA: one population of evaluations) / step (gradient: one Adam step)"
    )
    ax.set_ylabel(r"$J$ = mean $\|\varepsilon\|^2/2$ [rad²]")
    ax.set_title("Pretraining convergence on the design model")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize="small")
    return fig


def _end_effector_figure(
    rollouts: Mapping[str, Rollout], names: list[str], events: Events, arm: TwoLinkArm | None
) -> Figure:
    first = rollouts[names[0]]
    times = _np(first.times)
    q_d = first.reference[:, 0].detach().to("cpu", torch.float64)
    p_d = _np(end_effector_path(q_d, arm))

    fig = _new_figure(13.0, 5.6)
    ax_xy, ax_err = fig.subplots(1, 2, width_ratios=(1.0, 1.25))
    ax_xy.plot(
        p_d[:, 0],
        p_d[:, 1],
        color="black",
        linestyle="--",
        linewidth=1.6,
        label="desired path",
        zorder=5,
    )
    for name in names:
        rollout = rollouts[name]
        color = _color(name, names)
        t = _np(rollout.times)
        valid = _valid_mask(t, float(_np(rollout.diverged_at).reshape(-1)[0]))
        q = rollout.q[0].detach().to("cpu", torch.float64)
        p = _masked(_np(end_effector_path(q, arm)), valid)
        ref = _np(end_effector_path(rollout.reference[:, 0].detach().to("cpu", torch.float64), arm))
        label = _display(name) + _status_short(rollout)
        ax_xy.plot(p[:, 0], p[:, 1], color=color, linewidth=1.1, label=label)
        ax_xy.plot(p[0, 0], p[0, 1], "o", color=color, markersize=5)
        distance = np.linalg.norm(p - ref, axis=-1)
        ax_err.plot(t, distance, color=color, linewidth=1.0, label=label)
    # The arm at t = 0 (the first controller's start; all start from the same q0).
    q0 = first.q[0, 0].detach().to("cpu", torch.float64)
    elbow, tip = (_np(v) for v in joint_positions(q0, arm))
    ax_xy.plot(
        [0.0, elbow[0], tip[0]],
        [0.0, elbow[1], tip[1]],
        "-o",
        color="0.55",
        linewidth=3,
        markersize=5,
        label="arm at t = 0",
        zorder=1,
    )
    ax_xy.plot(0.0, 0.0, "ks", markersize=7, label="base (gravity −y)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("x [m]")
    ax_xy.set_ylabel("y [m]")
    ax_xy.set_title("(a) end-effector path in the plane (dots: start)", fontsize="medium")
    ax_xy.grid(alpha=0.3)
    ax_xy.legend(fontsize="small", loc="lower left")

    _draw_events(ax_err, events, times[0], times[-1])
    ax_err.set_ylim(bottom=0.0)
    ax_err.set_xlim(times[0], times[-1])
    ax_err.set_xlabel("time [s]")
    ax_err.set_ylabel(r"$\|p - p_d\|$ [m]")
    ax_err.set_title("(b) Cartesian tracking error of the end effector", fontsize="medium")
    ax_err.grid(alpha=0.3)
    ax_err.legend(fontsize="small", loc="best")
    batched = [n for n in names if _np(rollouts[n].diverged_at).size > 1]
    note = f" (element 0 shown for {', '.join(map(_display, batched))})" if batched else ""
    fig.suptitle(f"End-effector path (forward kinematics of the URDF model){note}")
    return fig


def _status_short(rollout: Rollout) -> str:
    diverged_at = _np(rollout.diverged_at).reshape(-1)
    return f" (diverged at {diverged_at[0]:.3g} s)" if math.isfinite(diverged_at[0]) else ""


# --------------------------------------------------------------------------- public


def make_figures(
    rollouts: Mapping[str, Rollout],
    out_dir: str | Path,
    *,
    pretrain_history: Mapping[str, Any] | None = None,
    rmse_table: Mapping[str, Mapping] | None = None,
    event_times: Mapping[str, float] | Sequence[float] | None = (3.0, 6.0),
    arm: TwoLinkArm | None = None,
) -> dict[str, Path]:
    """Write the figure set into ``out_dir / "figures"`` and return ``{key: path}``.

    ``rollouts``: controller name → recorded :class:`Rollout` (any subset of ctc, pd, nnbc,
    arnac, grad; other names are drawn too). Keys written, in this order:

    * ``<name>_tracking`` — joint positions vs desired and tracking errors (Figs. 6, 9, 11, 13);
    * ``<name>_torque_rmse`` — control torques and running RMSE (Figs. 7, 10, 12, 14);
    * ``approximation_error`` — y − ŷ of ``nnbc`` vs ``arnac`` (+ ``grad`` if recorded)
      (Fig. 15); only when both ``nnbc`` and ``arnac`` recorded ``y_hat``/``y_true``;
    * ``rmse_bars`` — RMSE per joint and controller, from ``rmse_table`` =
      ``{name: {"rmse": [r1, r2], "rmse_std": [s1, s2] (optional), "seeds": [...] (optional)}}``
      (the ``metrics.json`` "controllers" block) or, without a table, from the rollouts
      (mean ± sample std over the non-diverged elements of a batch);
    * ``pretrain_convergence`` — best J so far per ACROA iteration / gradient step, from
      ``pretrain_history = {"acroa": [J, ...], "grad": [J, ...]}`` (a value may also be
      ``{"objective": [...], "evaluations": [...]}``: then the x axis is evaluations);
    * ``end_effector_path`` — tip path in the plane for each controller vs the desired path,
      by pytorch-kinematics FK of the packaged URDF (paper arm lengths; pass ``arm`` for
      another :class:`TwoLinkArm`), plus the Cartesian error ‖p − p_d‖ over time.

    ``event_times``: vertical dashed markers; a sequence is labelled (mass change, disturbance
    on, ...) by position, a mapping ``{label: time}`` labels itself; ``None``/``()`` for none.
    """
    out = Path(out_dir) / FIGURE_DIR
    for name, rollout in rollouts.items():
        _check_rollout(name, rollout)
    out.mkdir(parents=True, exist_ok=True)
    events = _events(event_times)
    names = _ordered(rollouts)
    written: dict[str, Path] = {}

    def emit(key: str, fig: Figure | None) -> None:
        if fig is not None:
            written[key] = _save(fig, out / f"{key}.png")

    for name in names:
        emit(f"{name}_tracking", _tracking_figure(name, rollouts[name], events))
        emit(f"{name}_torque_rmse", _torque_rmse_figure(name, rollouts[name], events))

    adaptive = [
        n
        for n in ("nnbc", "arnac", "grad")
        if n in rollouts and rollouts[n].y_hat is not None and rollouts[n].y_true is not None
    ]
    if "nnbc" in adaptive and "arnac" in adaptive:
        emit("approximation_error", _approximation_figure(rollouts, adaptive, events))

    entries = _rmse_entries(rollouts, rmse_table)
    if entries:
        emit("rmse_bars", _rmse_bars_figure(entries))
    if pretrain_history:
        emit("pretrain_convergence", _pretrain_figure(pretrain_history))
    if names:
        emit("end_effector_path", _end_effector_figure(rollouts, names, events, arm))
    return written
