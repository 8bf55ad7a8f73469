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


def _end_effector_figure(
    rollouts: Mapping[str, Rollout],
    names: list[str],
    events: Events,
    infos: Mapping[str, _Seeds],
    end_positions: EndPositions,
) -> Figure:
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
    p_d = desired[first]
    everything = np.concatenate([p_d, *actual.values()])
    plane = planar_axes(everything)
    planes = [plane] if plane is not None else [(0, 1), (0, 2), (1, 2)]

    if plane is not None:
        # The path panel as wide as the path (with the root origin) is, for its height: an
        # equal-aspect panel much wider than the data would draw the path small in white space.
        shown = np.concatenate([everything[:, list(plane)], np.zeros((1, 2))])
        shown = shown[np.isfinite(shown).all(1)]
        extent = np.ptp(shown, axis=0) if shown.size else np.ones(2)
        aspect = float(extent[0] / max(extent[1], 1e-9))
        fig = _new_figure(13.0, 5.8)
        axes = list(fig.subplots(1, 2, width_ratios=(min(max(aspect, 0.45), 1.6) * 1.3, 1.25)))
    else:
        fig = _new_figure(13.0, 10.5)
        axes = list(fig.subplots(2, 2).ravel())
    path_axes, ax_err = axes[: len(planes)], axes[-1]
    for k, (ax, (i, j)) in enumerate(zip(path_axes, planes, strict=True)):
        ax.plot(
            p_d[:, i],
            p_d[:, j],
            color="black",
            linestyle="--",
            linewidth=1.6,
            label="desired path",
            zorder=5,
        )
        for name in names:
            p = actual[name]
            color = controller_colour(name, names)
            label = (
                controller_title(name)
                + infos[name].shown_label()
                + _status_short(rollouts[name], infos[name])
            )
            style = controller_linestyle(name)
            ax.plot(p[:, i], p[:, j], color=color, linestyle=style, linewidth=1.1, label=label)
        starts = np.array([actual[name][0, [i, j]] for name in names])
        single = np.allclose(starts, starts[0], atol=1e-6 * max(np.ptp(everything), 1e-9))
        if single:
            # every controller starts at q(0): one marker, above every path
            ax.plot(
                *starts[0],
                "o",
                color="black",
                markerfacecolor="white",
                markersize=8,
                markeredgewidth=1.8,
                zorder=7,
                label="start (every controller)",
            )
        else:
            for name, start in zip(names, starts, strict=True):  # above every path
                ax.plot(
                    *start,
                    "o",
                    color=controller_colour(name, names),
                    markersize=7,
                    markeredgecolor="white",
                    zorder=7,
                    label="_start",
                )
        ax.plot(0.0, 0.0, "ks", markersize=6, label="root frame origin")
        ax.set_aspect("equal", adjustable="box" if plane is not None else "datalim")
        ax.set_xlabel(f"{_COORDS[i]} [m]")
        ax.set_ylabel(f"{_COORDS[j]} [m]")
        title = f"{panel_label(k)} {_COORDS[i]}–{_COORDS[j]} "
        if plane is not None:
            other = ({0, 1, 2} - {i, j}).pop()
            title += (
                f"plane of the motion ({_COORDS[other]} = {np.nanmean(everything[:, other]):.3g} m"
                " throughout)"
            )
        else:
            title += "projection"
        ax.set_title(title + ("" if single else "; dots: start"), fontsize="medium")
        ax.grid(alpha=0.3)
    for name in names:
        distance = np.linalg.norm(actual[name] - desired[name], axis=-1)
        ax_err.plot(
            _np(rollouts[name].times),
            distance,
            color=controller_colour(name, names),
            linestyle=controller_linestyle(name),
            linewidth=1.0,
            label=f"_{name}",
        )
    _draw_events(ax_err, events, times[0], times[-1])
    ax_err.set_ylim(bottom=0.0)
    ax_err.set_xlim(times[0], times[-1])
    ax_err.set_xlabel("time [s]")
    ax_err.set_ylabel(r"$\|p - p_d\|$ [m]")
    ax_err.set_title(
        f"{panel_label(len(planes))} Cartesian tracking error of the end link", fontsize="medium"
    )
    ax_err.grid(alpha=0.3)
    fig.suptitle("End-effector path: origin of the end link in the root frame")
    _figure_legend(fig, axes, events)
    return fig


def _status_short(rollout: Rollout, info: _Seeds) -> str:
    diverged_at = _np(rollout.diverged_at).reshape(-1)[info.shown]
    return f" (diverged at {diverged_at:.3g} s)" if math.isfinite(diverged_at) else ""
