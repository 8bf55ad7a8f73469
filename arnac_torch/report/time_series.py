"""Figures over time: per controller Figs. 6–14 (positions, tracking errors, torques, the
running RMSE of eq. 31) and Fig. 15 (the network's approximation error, adaptive controllers
overlaid)."""

from __future__ import annotations

import math
import textwrap
import warnings
from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from ..sim.simulation import Rollout
from ._plot_base import (
    ACTUAL_COLOR,
    ERROR_COLOR,
    Events,
    _figure_legend,
    _finish_time_axes,
    _grid_size,
    _joint_grid,
    _masked,
    _narrow_note,
    _new_figure,
    _note,
    _np,
    _robust_ylim,
    _Seeds,
    _spread,
    _status,
    _valid_mask,
    panel_label,
)
from .style import (
    controller_colour,
    controller_linestyle,
    controller_title,
    joint_label,
)


def _tracking_figure(
    name: str, rollout: Rollout, events: Events, info: _Seeds, joint_names
) -> Figure:
    """Figs. 6, 9, 11, 13: per joint, position vs desired and the tracking error."""
    times = _np(rollout.times)
    diverged_at = _np(rollout.diverged_at).reshape(-1)
    valid = np.stack([_valid_mask(times, d) for d in diverged_at])  # [B, S]
    b = info.shown
    q = _masked(_np(rollout.q[b]), valid[b])
    q_d = _np(rollout.reference[0, :, 0])
    errors = np.stack([_masked(_np(rollout.error[k]), valid[k]) for k in range(len(valid))])
    n = q.shape[-1]

    fig = _new_figure(*_grid_size(n, 2))
    cells = _joint_grid(fig, n, 2)
    shown = info.shown_label()
    narrow: dict[int, float] = {}
    for j, (ax_q, ax_e) in enumerate(cells):
        joint = joint_label(j, joint_names)
        ax_q.plot(
            times, q_d[:, j], color="black", linestyle="--", linewidth=1.4, label="desired $q_d$"
        )
        ax_q.plot(times, q[:, j], color=ACTUAL_COLOR, linewidth=1.2, label=f"actual $q${shown}")
        ax_q.set_ylabel(f"$q_{{{j + 1}}}$ [rad]")
        ax_q.set_title(f"{panel_label(2 * j)} {joint}: position", fontsize="medium")

        width = _spread(ax_e, times, errors[:, :, j], ERROR_COLOR, f"ε: {info.spread_label()}")
        if width is not None:
            narrow[j] = width
        ax_e.plot(
            times,
            errors[b, :, j],
            color=ERROR_COLOR,
            linewidth=1.0,
            label=rf"tracking error $\varepsilon = q_d - q${shown}",
        )
        ax_e.axhline(0.0, color="0.6", linewidth=0.6)
        ax_e.set_ylabel(rf"$\varepsilon_{{{j + 1}}}$ [rad]")
        ax_e.set_title(f"{panel_label(2 * j + 1)} {joint}: tracking error", fontsize="medium")
        for ax in (ax_q, ax_e):
            _finish_time_axes(ax, events, times)
    note = info.shown_note()
    fig.suptitle(
        f"{controller_title(name)}: joint positions and tracking errors"
        f"{f' — {note}' if note else ''}{_status(rollout, info)}"
        f"{_narrow_note(narrow, info, 'rad', 'the tracking errors')}"
    )
    _figure_legend(fig, cells, events)
    return fig


def _torque_rmse_figure(
    name: str, rollout: Rollout, events: Events, info: _Seeds, joint_names, limits=None
) -> Figure:
    """Figs. 7, 10, 12, 14: per joint, the control torque and the running RMSE of eq. 31;
    ``limits``: the plant's torque limit per joint (None entries: none), drawn as ±limit."""
    times = _np(rollout.times)
    diverged_at = _np(rollout.diverged_at).reshape(-1)
    valid = np.stack([_valid_mask(times, d) for d in diverged_at])
    b = info.shown
    tau = _masked(_np(rollout.tau[b]), valid[b])
    running = _np(rollout.running_rmse())
    running = np.stack([_masked(r, valid[k]) for k, r in enumerate(running)])  # [B, S, n]
    final = _np(rollout.rmse).reshape(len(valid), -1)[b]
    n = tau.shape[-1]

    fig = _new_figure(*_grid_size(n, 2))
    cells = _joint_grid(fig, n, 2)
    shown = info.shown_label()
    narrow: dict[int, float] = {}
    for j, (ax_tau, ax_rmse) in enumerate(cells):
        joint = joint_label(j, joint_names)
        ax_tau.plot(
            times, tau[:, j], color=ACTUAL_COLOR, linewidth=0.8, label=f"torque $\\tau${shown}"
        )
        ax_tau.set_ylabel(f"$\\tau_{{{j + 1}}}$ [N·m]")
        ax_tau.set_title(f"{panel_label(2 * j)} {joint}: control torque", fontsize="medium")
        width = _spread(
            ax_rmse, times, running[:, :, j], ERROR_COLOR, f"RMSE: {info.spread_label()}"
        )
        if width is not None:
            narrow[j] = width
        ax_rmse.plot(
            times, running[b, :, j], color=ERROR_COLOR, linewidth=1.4, label=f"running RMSE{shown}"
        )
        value = final[j]
        final_text = f"{value:.3g} rad" if math.isfinite(value) else "inf (diverged)"
        ax_rmse.set_ylabel(f"RMSE$_{{{j + 1}}}$ [rad]")
        ax_rmse.set_title(
            f"{panel_label(2 * j + 1)} {joint}: RMSE so far (final {final_text})",
            fontsize="medium",
        )
        for ax in (ax_tau, ax_rmse):
            _finish_time_axes(ax, events, times)
        ax_rmse.set_ylim(bottom=0.0)
        _robust_ylim(ax_tau, times, tau[:, j], "N·m")
        _draw_limit(ax_tau, limits[j] if limits else None)
    note = info.shown_note()
    fig.suptitle(
        f"{controller_title(name)}: control torques and running RMSE (eq. 31)"
        f"{f' — {note}' if note else ''}{_status(rollout, info)}"
        f"{_narrow_note(narrow, info, 'rad', 'the running RMSEs')}"
    )
    _figure_legend(fig, cells, events)
    return fig


def _draw_limit(ax, limit: float | None) -> None:
    """The plant's torque limit as ±limit lines (the applied τ is clipped there), or, when it
    lies far outside the torques drawn, a note (a line there would squash the axis)."""
    if limit is None:
        return
    low, high = ax.get_ylim()
    if limit > 2.0 * max(abs(low), abs(high)):  # more than twice the torques' range
        ax.text(0.99, 0.97, f"limit ±{limit:g} N·m (off the axis)", ha="right", va="top",
                transform=ax.transAxes, fontsize="small", color="0.3")  # fmt: skip
        return
    for sign in (1.0, -1.0):
        label = "torque limit" if sign > 0 else None
        ax.axhline(sign * limit, color="0.3", linestyle=":", linewidth=1.0, label=label)
    ax.set_ylim(min(low, -1.05 * limit), max(high, 1.05 * limit))


def _approximation_figure(
    rollouts: Mapping[str, Rollout],
    names: list[str],
    events: Events,
    infos: Mapping[str, _Seeds],
    joint_names,
) -> Figure:
    """Fig. 15: approximation error y − ŷ of the network, one panel per joint, the adaptive
    controllers overlaid (the largest error drawn first, so the smallest stays visible)."""
    approx: dict[str, np.ndarray] = {}
    for name in names:
        rollout, b = rollouts[name], infos[name].shown
        times = _np(rollout.times)
        valid = _valid_mask(times, float(_np(rollout.diverged_at).reshape(-1)[b]))
        approx[name] = _masked(_np(rollout.y_true[b] - rollout.y_hat[b]), valid)
    times = _np(rollouts[names[0]].times)
    n = next(iter(approx.values())).shape[-1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        rms = {name: np.sqrt(np.nanmean(a**2, axis=0)) for name, a in approx.items()}  # [n]

    fig = _new_figure(*_grid_size(n, 1))
    cells = _joint_grid(fig, n, 1)
    for j, (ax,) in enumerate(cells):
        # drawn in the controllers' order (the legend's), stacked by error: the largest
        # lowest, so that the smallest stays visible
        order = sorted(names, key=lambda m: -np.nan_to_num(rms[m][j], nan=-1.0))
        for name in names:
            ax.plot(
                _np(rollouts[name].times),
                approx[name][:, j],
                color=controller_colour(name, names),
                linestyle=controller_linestyle(name),
                linewidth=0.8,
                alpha=0.85,
                zorder=2 + order.index(name) / len(order),
                label=f"{controller_title(name)}{infos[name].shown_label()}",
            )
        ax.axhline(0.0, color="0.6", linewidth=0.6)
        _finish_time_axes(ax, events, times)
        ax.set_ylabel(rf"$y_{{{j + 1}}} - \hat{{y}}_{{{j + 1}}}$ [N·m]")
        ax.set_title(f"{panel_label(j)} {joint_label(j, joint_names)}", fontsize="medium")
        stacked = np.concatenate([approx[m][:, j] for m in names])
        clipped = _robust_ylim(ax, np.tile(times, len(names)), stacked, "N·m")
        # no break inside an entry (a no-break space between name and value)
        rms_text = ", ".join(f"{controller_title(m)}\u00a0{rms[m][j]:.3g}" for m in names)
        _note(  # top right, away from the transient at t = 0 (bottom right under a clip note)
            ax,
            "\n".join(textwrap.wrap(f"RMS [N·m]: {rms_text}", 48, break_on_hyphens=False)),
            y=0.03 if clipped else 0.97,
            va="bottom" if clipped else "top",
            right=True,
        )
    fig.suptitle(r"Approximation error $y(\vartheta) - \hat{y}$ of the RBF network (eqs. 12, 19)")
    _figure_legend(fig, cells, events)
    return fig
