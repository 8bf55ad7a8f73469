"""The end-effector path: desired and actual paths of the end link and the Cartesian error."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import torch
from matplotlib.figure import Figure

from ..sim.simulation import Rollout
from ._plot_base import (
    _COORDS,
    EndPositions,
    Events,
    _draw_events,
    _figure_legend,
    _masked,
    _new_figure,
    _np,
    _Seeds,
    _valid_mask,
    panel_label,
)
from .style import (
    controller_colour,
    controller_linestyle,
    controller_title,
)


def _positions(end_positions: EndPositions, q: torch.Tensor, what: str) -> np.ndarray:
    with torch.no_grad():
        p = end_positions(q)
    p = _np(p)
    if p.shape != (*q.shape[:-1], 3):
        raise ValueError(
            f"end_positions({what} of shape {tuple(q.shape)}) must return "
            f"{(*q.shape[:-1], 3)}, got {p.shape}"
        )
    return p


def planar_axes(points: np.ndarray, tolerance: float = 1e-6) -> tuple[int, int] | None:
    """The two coordinates spanning the motion of ``points [..., 3]`` when it stays in a plane
    normal to a root-frame axis (one coordinate constant to ``tolerance`` × extent), else None.
    """
    flat = points.reshape(-1, 3)
    flat = flat[np.isfinite(flat).all(1)]
    if flat.shape[0] == 0:
        return None
    ranges = flat.max(0) - flat.min(0)
    extent = max(float(ranges.max()), 1e-9)
    if (ranges <= tolerance * extent).any():
        keep = np.argsort(-ranges, kind="stable")[:2]
        return tuple(sorted(int(k) for k in keep))
    return None


#: Path panels per row (tall paths / wide paths): one small panel per controller, so that no
#: path hides another.
PANELS_PER_ROW = (6, 4)


def path_axes(points: np.ndarray) -> tuple[tuple[int, int], bool]:
    """The two coordinates the path panels show, and whether they hold the whole motion: the
    plane of a planar motion (:func:`planar_axes`), else the two of widest range (a
    projection)."""
    plane = planar_axes(points)
    if plane is not None:
        return plane, True
    flat = points.reshape(-1, 3)
    flat = flat[np.isfinite(flat).all(1)]
    ranges = np.ptp(flat, axis=0) if flat.size else np.ones(3)
    keep = np.argsort(-ranges, kind="stable")[:2]
    return tuple(sorted(int(k) for k in keep)), False


def _end_effector_figure(
    rollouts: Mapping[str, Rollout],
    names: list[str],
    events: Events,
    infos: Mapping[str, _Seeds],
    end_positions: EndPositions,
) -> Figure:
    """One small panel per controller (its path over the desired one, on shared axes: a
    controller's deviation is read against the same dashed path every time), then the
    Cartesian error of all of them over time."""
    desired: dict[str, np.ndarray] = {}
    actual: dict[str, np.ndarray] = {}
    for name in names:
        rollout, b = rollouts[name], infos[name].shown
        t = _np(rollout.times)
        valid = _valid_mask(t, float(_np(rollout.diverged_at).reshape(-1)[b]))
        desired[name] = _positions(end_positions, rollout.reference[0, :, 0], "reference[0, :, 0]")
        actual[name] = _masked(_positions(end_positions, rollout.q[b], f"{name}.q[{b}]"), valid)
    first = names[0]
    times = _np(rollouts[first].times)
    everything = np.concatenate([desired[first], *actual.values()])
    (i, j), planar = path_axes(everything)

    shown = everything[:, [i, j]]
    shown = shown[np.isfinite(shown).all(1)]
    extent = np.ptp(shown, axis=0) if shown.size else np.ones(2)
    aspect = float(np.clip(extent[0] / max(extent[1], 1e-9), 0.5, 2.0))  # width / height
    columns = min(len(names), PANELS_PER_ROW[0] if aspect < 0.8 else PANELS_PER_ROW[1])
    rows = math.ceil(len(names) / columns)
    panel_height = min(3.6, 13.0 / columns / aspect)
    fig = _new_figure(13.0, rows * panel_height + 4.2)
    grid = fig.add_gridspec(rows + 1, columns, height_ratios=[panel_height] * rows + [3.2])
    panels = []
    for k, name in enumerate(names):
        share = panels[0] if panels else None
        ax = fig.add_subplot(grid[k // columns, k % columns], sharex=share, sharey=share)
        panels.append(ax)
        p, p_d = actual[name], desired[name]
        color = controller_colour(name, names)
        ax.plot(
            p_d[:, i],
            p_d[:, j],
            color="black",
            linestyle="--",
            linewidth=1.0,
            label="desired path",
            zorder=3,
        )
        ax.plot(
            p[:, i],
            p[:, j],
            color=color,
            linestyle=controller_linestyle(name),
            linewidth=1.3,
            label="_path",
            zorder=4,
        )
        ax.plot(
            *p[0, [i, j]],
            "o",
            color="black",
            markerfacecolor="white",
            markersize=6,
            markeredgewidth=1.4,
            zorder=5,
            label="start",
        )
        error = np.linalg.norm(p - p_d, axis=-1)
        error = error[np.isfinite(error)]
        rms = f"RMS ‖p − p_d‖ = {1e3 * float(np.sqrt(np.mean(error**2))):.3g} mm"
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(
            f"{panel_label(k)} {controller_title(name)}{infos[name].shown_label()}"
            f"{_status_short(rollouts[name], infos[name])}\n{rms if error.size else ''}",
            fontsize="small",
        )
        if k % columns == 0:
            ax.set_ylabel(f"{_COORDS[j]} [m]")
        if k // columns == rows - 1 or k + columns >= len(names):
            ax.set_xlabel(f"{_COORDS[i]} [m]")
        ax.grid(alpha=0.3)
    ax_err = fig.add_subplot(grid[rows, :])
    for name in names:
        distance = np.linalg.norm(actual[name] - desired[name], axis=-1)
        ax_err.plot(
            _np(rollouts[name].times),
            distance,
            color=controller_colour(name, names),
            linestyle=controller_linestyle(name),
            linewidth=1.0,
            label=controller_title(name) + infos[name].shown_label(),
        )
    _draw_events(ax_err, events, times[0], times[-1])
    ax_err.set_ylim(bottom=0.0)
    ax_err.set_xlim(times[0], times[-1])
    ax_err.set_xlabel("time [s]")
    ax_err.set_ylabel(r"$\|p - p_d\|$ [m]")
    ax_err.set_title(
        f"{panel_label(len(names))} Cartesian tracking error of the end link", fontsize="medium"
    )
    ax_err.grid(alpha=0.3)
    if planar:
        other = ({0, 1, 2} - {i, j}).pop()
        where = (
            f"in the {_COORDS[i]}–{_COORDS[j]} plane of the motion "
            f"({_COORDS[other]} = {np.nanmean(everything[:, other]):.3g} m throughout)"
        )
    else:
        where = f"projected on {_COORDS[i]}–{_COORDS[j]} (its widest plane)"
    fig.suptitle(f"End-effector path (origin of the end link, root frame) {where}")
    _figure_legend(fig, [*panels, ax_err], events)
    return fig


def _status_short(rollout: Rollout, info: _Seeds) -> str:
    diverged_at = _np(rollout.diverged_at).reshape(-1)[info.shown]
    return f" (diverged at {diverged_at:.3g} s)" if math.isfinite(diverged_at) else ""
