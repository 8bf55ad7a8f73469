"""The paper's figure set (Figs. 6–15) and summary figures, from finished rollouts, n joints.

Everything here works on recorded data only (:class:`~arnac_torch.simulation.Rollout` objects
with ``q, tau, error [B, S, n]``, ``reference [S, 3, n]``, and plain dicts); nothing is drawn
inside a simulation or training loop. The number of joints n is read from ``rollout.q``; every
per-joint figure has one panel (or one stacked pair of panels) per joint, in a grid of at most
:data:`MAX_COLUMNS` columns. Every panel carries a unique label (a), (b), ...

Figures are :class:`matplotlib.figure.Figure` objects rendered by ``FigureCanvasAgg``: this
module never touches pyplot's global state nor the user's backend (no ``matplotlib.use``), so it
is safe inside an interactive session and on a headless machine alike. Files are written
atomically (a reader never sees half a PNG).

Batched rollouts (e.g. ``nnbc`` over seeds): time histories show one seed — the one whose
checkpoint was saved when ``saved_seed`` names it, else the first seed that did not diverge —
labelled by its seed value when ``seeds`` gives them, with the min–max range over all seeds
shaded where that is meaningful (tracking error, running RMSE). A range too narrow to see is
not drawn; the figure says how narrow it was instead. Samples of a seed after its divergence
time are not drawn.
"""

from __future__ import annotations

import dataclasses
import math
import re
import string
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib import ticker
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from . import ablation
from ._files import atomic_write_with
from .simulation import Rollout

DPI = 120
FIGURE_DIR = "figures"
#: Per-joint figures put at most this many joints side by side, then wrap.
MAX_COLUMNS = 4

#: Preferred order and display names; unknown controller names are drawn after these.
CONTROLLER_ORDER = ("ctc", "pd", *ablation.ORDER)
DISPLAY_NAMES = {
    "ctc": "CTC",
    "pd": "PD",
    "nnbc": "NNBC",
    "arnac": "ARNAC",
    "grad": "grad-pretrained",
    "pd_matched": "PD, K_p = KΛ, K_d = K",
    "linear": "linear Kδ",
    "robust": "Kδ + sgn δ",
    "nnbc_frozen": "NNBC frozen",
    "arnac_frozen": "ARNAC frozen",
    "grad_frozen": "grad frozen",
}
CONTROLLER_COLORS = {
    "ctc": "tab:red",
    "pd": "tab:orange",
    "nnbc": "tab:blue",
    "arnac": "tab:green",
    "grad": "tab:purple",
    "pd_matched": "peru",
    "linear": "0.55",
    "robust": "0.35",
    # a frozen network has its adapted twin's colour, hatched (see _ablation_figure)
    "nnbc_frozen": "tab:blue",
    "arnac_frozen": "tab:green",
    "grad_frozen": "tab:purple",
}
_EXTRA_COLORS = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
ACTUAL_COLOR, ERROR_COLOR = "tab:blue", "tab:red"
#: Default labels of the positional ``event_times`` (paper: eq. 29 at 3 s, eq. 30 at 6 s).
EVENT_LABELS = ("mass change", "disturbance on")
_EVENT_COLORS = ("dimgray", "tab:brown", "tab:olive", "tab:cyan")
_PRETRAIN_NAMES = {"acroa": "ACROA", "grad": "gradient (Adam)"}
_PRETRAIN_COLORS = {"acroa": "tab:green", "grad": "tab:purple"}
#: The controller each pretraining method initialises (for ``seeds`` / ``saved_seed`` lookups).
_PRETRAIN_CONTROLLER = {"acroa": "arnac", "grad": "grad"}
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")
#: A seed range narrower than this fraction of its panel's data span is not drawn.
_BAND_MIN_FRACTION = 0.02
_COORDS = "xyz"

Events = list[tuple[float, str, str]]  # (time, label, colour)
EndPositions = Callable[[torch.Tensor], torch.Tensor]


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


def panel_label(index: int) -> str:
    """(a), (b), ..., (z), (aa), (ab), ...: the label of the ``index``-th panel of a figure."""
    letters = string.ascii_lowercase
    text = ""
    index += 1
    while index:
        index, rest = divmod(index - 1, 26)
        text = letters[rest] + text
    return f"({text})"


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


def _legend_columns(fig: Figure, labels: Sequence[str]) -> int:
    """As many columns as fit the figure's width (about 13 "small" characters per inch), at
    most two rows' worth when that fits, so that no label runs off the page."""
    fit = max(1, int(fig.get_figwidth() * 13 // (max(len(label) for label in labels) + 6)))
    balanced = len(labels) if len(labels) <= 5 else math.ceil(len(labels) / 2)
    return max(1, min(fit, balanced))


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
            ncol=_legend_columns(fig, labels),
            fontsize="small",
            frameon=False,
        )


def _note(ax: Axes, text: str, y: float = 0.97, va: str = "top", right: bool = False) -> None:
    ax.text(
        0.99 if right else 0.01,
        y,
        text,
        transform=ax.transAxes,
        ha="right" if right else "left",
        va=va,
        fontsize="x-small",
        bbox={"boxstyle": "round", "facecolor": "white", "edgecolor": "0.7", "alpha": 0.85},
        zorder=10,
    )


def _robust_ylim(ax: Axes, times: np.ndarray, values: np.ndarray, unit: str) -> bool:
    """Limit the y axis to the bulk of ``values [S]`` when a few samples (typically the
    spike at t = 0) would stretch it; the clipped extremes are written into the axes.

    The bulk is the 1st–99th percentile range padded by 25 % on each side; the axis is clipped
    to it when a sample lies more than 10 % of that padded range beyond it. The note sits at
    the top right, inside the padding and away from a spike at t = 0. Returns whether it
    clipped.
    """
    finite = np.isfinite(values)
    if finite.sum() < 20:
        return False
    data = values[finite]
    lo, hi = np.percentile(data, [1.0, 99.0])
    span = hi - lo
    if span <= 0:
        span = max(abs(hi), 1e-12)
    bottom, top = lo - 0.25 * span, hi + 0.25 * span
    slack = 0.1 * (top - bottom)
    full_lo, full_hi = data.min(), data.max()
    if full_lo >= bottom - slack and full_hi <= top + slack:
        return False
    ax.set_ylim(bottom, top)
    t = times[finite]
    notes = []
    if full_lo < bottom:
        notes.append(f"min {full_lo:.3g} {unit} at t = {t[np.argmin(data)]:.3g} s")
    if full_hi > top:
        notes.append(f"max {full_hi:.3g} {unit} at t = {t[np.argmax(data)]:.3g} s")
    _note(ax, "axis clipped; off scale: " + ", ".join(notes), right=True)
    return True


def _valid_mask(times: np.ndarray, diverged_at: float) -> np.ndarray:
    """Samples recorded before the element left the envelope (its state is zeroed after)."""
    return times < diverged_at if math.isfinite(diverged_at) else np.ones_like(times, bool)


def _masked(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``values [S, ...]`` with the invalid samples set to NaN (matplotlib leaves a gap)."""
    out = np.array(values, dtype=np.float64, copy=True)
    out[~valid] = np.nan
    return out


def _seed_span(seeds: Sequence[int]) -> str:
    """'seeds 1000–1002', 'seeds 0, 5, 9' or '12 seeds'."""
    seeds = list(seeds)
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"seeds {seeds[0]}–{seeds[-1]}"
    if len(seeds) <= 4:
        return "seeds " + ", ".join(str(s) for s in seeds)
    return f"{len(seeds)} seeds"


@dataclass(frozen=True)
class _Seeds:
    """Who is who in a batched rollout: seed values (or None) and the element shown."""

    seeds: tuple[int, ...] | None
    batch: int
    shown: int
    saved: int | None  # element index of the saved checkpoint's seed

    def label(self, b: int) -> str:
        """'seed 1001', 'run 2 of 3', or '' (one unnamed element)."""
        if self.seeds is not None:
            return f"seed {self.seeds[b]}"
        return f"run {b + 1} of {self.batch}" if self.batch > 1 else ""

    def shown_label(self) -> str:
        """Legend suffix of the element drawn: ' (seed 1001, saved checkpoint)' or ''."""
        parts = [p for p in (self.label(self.shown),) if p]
        if self.saved is not None and self.saved == self.shown:
            parts.append("saved checkpoint")
        return f" ({', '.join(parts)})" if parts else ""

    def spread_label(self) -> str:
        if self.seeds is not None:
            return f"range over {_seed_span(self.seeds)}"
        return f"range over all {self.batch} runs"

    def shown_note(self) -> str:
        """For a title: what is drawn, e.g. 'seed 1001 shown (its checkpoint was saved)'."""
        if self.batch == 1:
            return self.label(0)
        note = self.label(self.shown)
        if self.seeds:
            note += f" of {_seed_span(self.seeds)}"
        note += " shown"
        if self.saved is not None:
            saved = self.label(self.saved)
            note += (
                " (its checkpoint was saved)"
                if self.saved == self.shown
                else f" (the saved checkpoint is {saved}'s)"
            )
        return note


def _seed_info(
    name: str,
    rollout: Rollout,
    seeds: Mapping[str, Sequence[int]] | None,
    saved_seed: Mapping[str, int] | None,
) -> _Seeds:
    diverged_at = _np(rollout.diverged_at).reshape(-1)
    batch = diverged_at.size
    values = None
    if seeds is not None and name in seeds:
        values = tuple(int(s) for s in seeds[name])
        if len(values) != batch:
            raise ValueError(
                f"seeds[{name!r}] has {len(values)} entries but the rollout has {batch} "
                "batch elements"
            )
    saved = None
    if saved_seed is not None and name in saved_seed:
        if values is None:
            raise ValueError(f"saved_seed[{name!r}] needs seeds[{name!r}] to find its element")
        if int(saved_seed[name]) not in values:
            raise ValueError(
                f"saved_seed[{name!r}] = {saved_seed[name]} is not one of seeds[{name!r}] = "
                f"{list(values)}"
            )
        saved = values.index(int(saved_seed[name]))
    if saved is not None:
        shown = saved
    else:
        alive = np.flatnonzero(~np.isfinite(diverged_at))
        shown = int(alive[0]) if alive.size else 0
    return _Seeds(values, batch, shown, saved)


def _status(rollout: Rollout, info: _Seeds) -> str:
    """'' or a note on divergence for a title."""
    diverged_at = _np(rollout.diverged_at).reshape(-1)
    bad = np.isfinite(diverged_at)
    if not bad.any():
        return ""
    if diverged_at.size == 1:
        return f" — DIVERGED at t = {diverged_at[0]:.3g} s"
    first = int(np.flatnonzero(bad)[np.argmin(diverged_at[bad])])
    return (
        f" — {int(bad.sum())} of {diverged_at.size} DIVERGED "
        f"(first: {info.label(first)} at t = {diverged_at[first]:.3g} s)"
    )


def _joint_name(j: int, joint_names: Sequence[str] | None) -> str:
    """'joint 3 (panda_joint3)'; the name is left out when it only repeats the number."""
    if not joint_names:
        return f"joint {j + 1}"
    plain = re.sub(r"[\s_\-]", "", str(joint_names[j])).lower()
    same = plain in (f"joint{j + 1}", str(j + 1))
    return f"joint {j + 1}" + ("" if same else f" ({joint_names[j]})")


def _check_rollout(name: str, rollout: Rollout) -> int:
    """Validate a recorded rollout; returns its number of joints n."""
    if not _SAFE_NAME.match(name):
        raise ValueError(f"controller name {name!r} is not usable in a file name")
    if not isinstance(rollout, Rollout):
        raise TypeError(f"rollouts[{name!r}] must be a Rollout, got {type(rollout).__name__}")
    missing = [f for f in ("q", "tau", "error", "reference") if getattr(rollout, f) is None]
    if missing:
        raise ValueError(
            f"rollouts[{name!r}] has no recorded {', '.join(missing)}: simulate(..., record=True)"
        )
    q, samples = rollout.q, rollout.times.numel()
    if q.dim() != 3 or q.shape[1] != samples or q.shape[-1] < 1:
        raise ValueError(
            f"rollouts[{name!r}].q must be [B, S, n] with S = len(times) = {samples}, "
            f"got {tuple(q.shape)}"
        )
    for field in ("tau", "error", "y_hat", "y_true"):
        value = getattr(rollout, field)
        if value is not None and tuple(value.shape) != tuple(q.shape):
            raise ValueError(
                f"rollouts[{name!r}].{field} must have q's shape {tuple(q.shape)}, "
                f"got {tuple(value.shape)}"
            )
    if tuple(rollout.reference.shape) != (samples, 3, q.shape[-1]):
        raise ValueError(
            f"rollouts[{name!r}].reference must be [S, 3, n] = {(samples, 3, q.shape[-1])}, "
            f"got {tuple(rollout.reference.shape)}"
        )
    return int(q.shape[-1])


def _spread(
    ax: Axes, times: np.ndarray, values: np.ndarray, color: str, label: str
) -> float | None:
    """Shade the min–max of ``values [B, S]`` over the batch (NaN-aware).

    Returns ``None`` when drawn (or nothing to draw), else the largest width of a range too
    narrow to see (under :data:`_BAND_MIN_FRACTION` of the data span): then nothing is drawn
    and nothing enters the legend, and the caller says so in words.
    """
    if values.shape[0] < 2:
        return None
    with warnings.catch_warnings():  # all-NaN columns (every element diverged) stay NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        lo, hi = np.nanmin(values, 0), np.nanmax(values, 0)
        width = np.nanmax(hi - lo) if np.isfinite(hi - lo).any() else math.nan
    if not math.isfinite(width):
        return None
    span = np.nanmax(hi) - np.nanmin(lo)
    if width <= _BAND_MIN_FRACTION * span or span == 0:
        return float(width)
    ax.fill_between(times, lo, hi, color=color, alpha=0.3, linewidth=0, label=label)
    for edge in (lo, hi):
        ax.plot(times, edge, color=color, linewidth=0.5, alpha=0.6, label="_edge")
    return None


def _joint_grid(fig: Figure, n: int, per_joint: int) -> list[list[Axes]]:
    """Axes for n joints in a grid of at most MAX_COLUMNS columns; ``per_joint`` stacked axes
    per joint sharing the time axis. Returns ``[n][per_joint]`` axes; unused cells removed."""
    ncols = min(n, MAX_COLUMNS)
    blocks = math.ceil(n / ncols)
    grid = fig.subplots(blocks * per_joint, ncols, squeeze=False)
    cells = []
    for j in range(blocks * ncols):
        r, c = divmod(j, ncols)
        axes = [grid[r * per_joint + k, c] for k in range(per_joint)]
        if j >= n:
            for ax in axes:
                ax.remove()
            continue
        for ax in axes[:-1]:
            ax.sharex(axes[-1])
            ax.tick_params(labelbottom=False)
        if j + ncols >= n:  # nothing below this joint in its column
            axes[-1].set_xlabel("time [s]")
        cells.append(axes)
    return cells


def _grid_size(n: int, per_joint: int) -> tuple[float, float]:
    ncols = min(n, MAX_COLUMNS)
    blocks = math.ceil(n / ncols)
    width = {1: 7.5, 2: 12.0, 3: 14.5}.get(ncols, 17.5)
    return width, blocks * per_joint * 2.5 + 1.6


def _finish_time_axes(ax: Axes, events: Events, times: np.ndarray) -> None:
    _draw_events(ax, events, times[0], times[-1])
    ax.grid(alpha=0.3)
    ax.set_xlim(times[0], times[-1])


def _running_rmse(error: np.ndarray) -> np.ndarray:
    """RMSE over the samples so far: ``error [B, S, n] -> [B, S, n]``."""
    count = np.arange(1, error.shape[1] + 1, dtype=np.float64)
    return np.sqrt(np.cumsum(error**2, axis=1) / count[None, :, None])


def _narrow_note(widths: dict[int, float], info: _Seeds, unit: str, what: str) -> str:
    """A suptitle line for the joints whose seed range was too narrow to draw."""
    if not widths:
        return ""
    joints = ", ".join(str(j + 1) for j in widths)
    return (
        f"\n{what} of the {info.batch} seeds differ by at most {max(widths.values()):.2g} "
        f"{unit} at joint{'s' if len(widths) > 1 else ''} {joints}: a range too narrow to draw"
    )


# --------------------------------------------------------------------------- per controller


def _tracking_figure(
    name: str, rollout: Rollout, events: Events, info: _Seeds, joint_names
) -> Figure:
    """Figs. 6, 9, 11, 13: per joint, position vs desired and the tracking error."""
    times = _np(rollout.times)
    diverged_at = _np(rollout.diverged_at).reshape(-1)
    valid = np.stack([_valid_mask(times, d) for d in diverged_at])  # [B, S]
    b = info.shown
    q = _masked(_np(rollout.q[b]), valid[b])
    q_d = _np(rollout.reference[:, 0])
    errors = np.stack([_masked(_np(rollout.error[k]), valid[k]) for k in range(len(valid))])
    n = q.shape[-1]

    fig = _new_figure(*_grid_size(n, 2))
    cells = _joint_grid(fig, n, 2)
    shown = info.shown_label()
    narrow: dict[int, float] = {}
    for j, (ax_q, ax_e) in enumerate(cells):
        joint = _joint_name(j, joint_names)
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
        f"{_display(name)}: joint positions and tracking errors"
        f"{f' — {note}' if note else ''}{_status(rollout, info)}"
        f"{_narrow_note(narrow, info, 'rad', 'the tracking errors')}"
    )
    _figure_legend(fig, cells, events)
    return fig


def _torque_rmse_figure(
    name: str, rollout: Rollout, events: Events, info: _Seeds, joint_names
) -> Figure:
    """Figs. 7, 10, 12, 14: per joint, the control torque and the running RMSE of eq. 31."""
    times = _np(rollout.times)
    diverged_at = _np(rollout.diverged_at).reshape(-1)
    valid = np.stack([_valid_mask(times, d) for d in diverged_at])
    b = info.shown
    tau = _masked(_np(rollout.tau[b]), valid[b])
    running = _running_rmse(_np(rollout.error))
    running = np.stack([_masked(r, valid[k]) for k, r in enumerate(running)])  # [B, S, n]
    final = _np(rollout.rmse).reshape(len(valid), -1)[b]
    n = tau.shape[-1]

    fig = _new_figure(*_grid_size(n, 2))
    cells = _joint_grid(fig, n, 2)
    shown = info.shown_label()
    narrow: dict[int, float] = {}
    for j, (ax_tau, ax_rmse) in enumerate(cells):
        joint = _joint_name(j, joint_names)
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
    note = info.shown_note()
    fig.suptitle(
        f"{_display(name)}: control torques and running RMSE (eq. 31)"
        f"{f' — {note}' if note else ''}{_status(rollout, info)}"
        f"{_narrow_note(narrow, info, 'rad', 'the running RMSEs')}"
    )
    _figure_legend(fig, cells, events)
    return fig


# --------------------------------------------------------------------------- comparisons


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
        order = sorted(names, key=lambda m: -np.nan_to_num(rms[m][j], nan=-1.0))
        for name in order:
            ax.plot(
                _np(rollouts[name].times),
                approx[name][:, j],
                color=_color(name, names),
                linewidth=0.8,
                alpha=0.85,
                label=f"{_display(name)}{infos[name].shown_label()}",
            )
        ax.axhline(0.0, color="0.6", linewidth=0.6)
        _finish_time_axes(ax, events, times)
        ax.set_ylabel(rf"$y_{{{j + 1}}} - \hat{{y}}_{{{j + 1}}}$ [N·m]")
        ax.set_title(f"{panel_label(j)} {_joint_name(j, joint_names)}", fontsize="medium")
        stacked = np.concatenate([approx[m][:, j] for m in names])
        clipped = _robust_ylim(ax, np.tile(times, len(names)), stacked, "N·m")
        rms_text = ", ".join(f"{_display(m)} {rms[m][j]:.3g}" for m in names)
        _note(  # top right, away from the transient at t = 0 (bottom right under a clip note)
            ax,
            f"RMS [N·m]: {rms_text}",
            y=0.03 if clipped else 0.97,
            va="bottom" if clipped else "top",
            right=True,
        )
    fig.suptitle(r"Approximation error $y(\vartheta) - \hat{y}$ of the RBF network (eqs. 12, 19)")
    _figure_legend(fig, cells, events)
    return fig


def _rmse_entries(
    rollouts: Mapping[str, Rollout], rmse_table: Mapping[str, Mapping] | None, joints: int | None
) -> dict[str, tuple[np.ndarray, np.ndarray | None, int | None]]:
    """{name: (rmse [n] (inf: diverged), sample std [n] or None, seed count or None)}."""
    entries: dict[str, tuple[np.ndarray, np.ndarray | None, int | None]] = {}
    if rmse_table is not None:
        n = joints
        for row in rmse_table.values():
            if row.get("rmse") is not None:
                n = len(row["rmse"])
        for name, row in rmse_table.items():
            if "rmse" not in row:
                raise ValueError(f"rmse_table[{name!r}] has no 'rmse' entry")
            if row["rmse"] is None:  # every seed diverged
                entries[name] = (np.full(n or 1, np.inf), None, None)
                continue
            value = _np([np.inf if v is None else v for v in row["rmse"]]).reshape(-1)
            if value.size != n:
                raise ValueError(
                    f"rmse_table[{name!r}]['rmse'] has {value.size} entries, another row {n}"
                )
            std = row.get("rmse_std")
            std = None if std is None else _np([np.nan if v is None else v for v in std])
            per_seed = row.get("rmse_per_seed")
            seeds = row.get("seeds")
            if per_seed is not None:
                count = sum(r is not None for r in per_seed)
            else:
                count = None if seeds is None else len(seeds)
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
            std = finite.std(0, ddof=1) if finite.shape[0] > 1 else None
            entries[name] = (finite.mean(0), std, finite.shape[0])
    return entries


def _rmse_bars_figure(entries: Mapping[str, tuple], joint_names) -> Figure:
    """RMSE per joint: one group of bars per joint, one bar per controller."""
    names = _ordered(entries)
    values = np.array([entries[m][0] for m in names], dtype=np.float64)  # [C, n]
    n = values.shape[1]
    positive = values[np.isfinite(values) & (values > 0)]
    log = positive.size > 0 and positive.max() / positive.min() > 100.0
    annotate = len(names) * n <= 16  # value labels only while the bars are wide enough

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
        label = _display(name) + (f" (mean ± sample std, {count} seeds)" if count else "")
        ax.bar(
            x + offset,
            np.nan_to_num(heights, nan=0.0),
            width,
            color=_color(name, names),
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
                if annotate:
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
                    "diverged" if np.isinf(raw) else "no value",
                    transform=ax.get_xaxis_transform(),  # x in data, y in axes fraction
                    ha="center",
                    va="bottom",
                    fontsize="x-small",
                    rotation=90,
                    color="tab:red",
                )
    ax.set_xticks(x, [_joint_name(j, joint_names) for j in range(n)])
    ax.set_ylabel("RMSE (eq. 31) [rad]")
    if log:
        ax.set_yscale("log")
        # Limits from the bars, not the whiskers: a lower whisker through zero (std >= mean)
        # runs off the bottom of the axes instead of stretching it over decades.
        ax.set_ylim(positive.min() / 5.0, positive.max() * 8.0)
    else:
        ax.set_ylim(0.0, (positive.max() if positive.size else 1.0) * 1.3)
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
    """The ablation (:mod:`arnac_torch.ablation`): per joint, one bar per step in order, top to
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
            color=[_color(m, names) for m in names],
            hatch=["//" if m.endswith("_frozen") else "" for m in names],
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
                label = f"{_display(ref)} at its own gains"
                ax.axvline(value, color=_color(ref, names), ls=style, lw=1.5, label=label)
                top = max(top, value)
        positive = values[finite & (values > 0)]
        if positive.size and positive.max() / positive.min() > 30.0:  # bars over decades
            ax.set_xscale("log")
            ax.set_xlim(positive.min() / 3.0, 4.0 * top)
            ax.set_xlabel("RMSE (eq. 31) [rad], log scale")
        else:
            ax.set_xlim(0.0, 1.25 * top if top > 0 else 1.0)
            ax.set_xlabel("RMSE (eq. 31) [rad]")
        ax.set_yticks(y, [f"{i + 1}. {_display(m)}" for i, m in enumerate(names)])
        ax.invert_yaxis()
        if j % MAX_COLUMNS:
            ax.tick_params(labelleft=False)
        ax.set_title(_joint_name(j, joint_names), fontsize="medium")
        ax.grid(axis="x", alpha=0.3, which="both")
    fig.suptitle(
        "Ablation of the adaptive law at ARNAC's gains: the terms added step by step "
        "(hatched: network not adapted; whiskers: sample std over seeds)"
    )
    _figure_legend(fig, [c[0] for c in cells])
    return fig


# --------------------------------------------------------------------------- pretraining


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
        for key in (method, _PRETRAIN_CONTROLLER.get(method)):
            if seeds is not None and key in seeds and len(seeds[key]) == len(curves):
                values = [int(s) for s in seeds[key]]
                break
    if any(v is None for v in values):
        labels = [f"run {i + 1}" for i in range(len(curves))]
        return labels, None
    saved = None
    for key in (method, _PRETRAIN_CONTROLLER.get(method)):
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
    for i, (method, curves) in enumerate(series.items()):
        color = _PRETRAIN_COLORS.get(method, _EXTRA_COLORS[i % len(_EXTRA_COLORS)])
        title = _PRETRAIN_NAMES.get(method, method)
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


# --------------------------------------------------------------------------- end effector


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
        desired[name] = _positions(end_positions, rollout.reference[:, 0], "reference[:, 0]")
        actual[name] = _masked(_positions(end_positions, rollout.q[b], f"{name}.q[{b}]"), valid)
    first = names[0]
    times = _np(rollouts[first].times)
    p_d = desired[first]
    everything = np.concatenate([p_d, *actual.values()])
    plane = planar_axes(everything)
    planes = [plane] if plane is not None else [(0, 1), (0, 2), (1, 2)]

    if plane is not None:
        fig = _new_figure(13.0, 5.8)
        axes = list(fig.subplots(1, 2, width_ratios=(1.0, 1.25)))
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
            color = _color(name, names)
            label = (
                _display(name)
                + infos[name].shown_label()
                + _status_short(rollouts[name], infos[name])
            )
            ax.plot(p[:, i], p[:, j], color=color, linewidth=1.1, label=label)
            ax.plot(p[0, i], p[0, j], "o", color=color, markersize=5, label="_start")
        ax.plot(0.0, 0.0, "ks", markersize=6, label="root frame origin")
        ax.set_aspect("equal", adjustable="datalim")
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
        ax.set_title(title + "; dots: start", fontsize="medium")
        ax.grid(alpha=0.3)
    for name in names:
        distance = np.linalg.norm(actual[name] - desired[name], axis=-1)
        ax_err.plot(
            _np(rollouts[name].times),
            distance,
            color=_color(name, names),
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


# --------------------------------------------------------------------------- public


def _figures(
    rollouts: Mapping[str, Rollout],
    *,
    pretrain_history: Mapping[str, Any] | None,
    rmse_table: Mapping[str, Mapping] | None,
    event_times,
    end_positions: EndPositions | None,
    seeds: Mapping[str, Sequence[int]] | None,
    saved_seed: Mapping[str, int] | None,
    joint_names: Sequence[str] | None,
) -> list[tuple[str, Callable[[], Figure | None]]]:
    """Validate every argument, then return ``[(key, build)]``: each ``build()`` draws one
    figure, so that a caller can draw (and free) one at a time, or only some."""
    joints = {name: _check_rollout(name, r) for name, r in rollouts.items()}
    if len(set(joints.values())) > 1:
        raise ValueError(f"rollouts have different numbers of joints: {joints}")
    n = next(iter(joints.values())) if joints else None
    if joint_names is not None:
        joint_names = [str(j) for j in joint_names]
        if n is not None and len(joint_names) != n:
            raise ValueError(f"joint_names has {len(joint_names)} entries, the rollouts {n} joints")
    if end_positions is not None:
        if not callable(end_positions):
            raise TypeError("end_positions must be a callable q [..., n] -> [..., 3]")
        for name, rollout in rollouts.items():  # fail before any file is written
            _positions(end_positions, rollout.reference[:2, 0], f"{name}.reference[:2, 0]")
            break
    infos = {name: _seed_info(name, r, seeds, saved_seed) for name, r in rollouts.items()}
    events = _events(event_times)
    names = _ordered(rollouts)
    entries = _rmse_entries(rollouts, rmse_table, n)
    history = {m: _curves(m, v) for m, v in (pretrain_history or {}).items()}  # validates

    plan: list[tuple[str, Callable[[], Figure | None]]] = []
    for name in names:
        args = (name, rollouts[name], events, infos[name], joint_names)
        plan.append((f"{name}_tracking", lambda args=args: _tracking_figure(*args)))
        plan.append((f"{name}_torque_rmse", lambda args=args: _torque_rmse_figure(*args)))
    adaptive = [
        m for m in names if rollouts[m].y_hat is not None and rollouts[m].y_true is not None
    ]
    if adaptive:
        plan.append(
            (
                "approximation_error",
                lambda: _approximation_figure(rollouts, adaptive, events, infos, joint_names),
            )
        )
    if entries:
        plan.append(("rmse_bars", lambda: _rmse_bars_figure(entries, joint_names)))
    if ablation.is_ablation(entries):
        plan.append(("ablation", lambda: _ablation_figure(entries, joint_names)))
    if any(history.values()):
        plan.append(
            ("pretrain_convergence", lambda: _pretrain_figure(pretrain_history, seeds, saved_seed))
        )
    if names and end_positions is not None:
        plan.append(
            (
                "end_effector_path",
                lambda: _end_effector_figure(rollouts, names, events, infos, end_positions),
            )
        )
    return plan


def build_figures(
    rollouts: Mapping[str, Rollout],
    *,
    pretrain_history: Mapping[str, Any] | None = None,
    rmse_table: Mapping[str, Mapping] | None = None,
    event_times: Mapping[str, float] | Sequence[float] | None = (3.0, 6.0),
    end_positions: EndPositions | None = None,
    seeds: Mapping[str, Sequence[int]] | None = None,
    saved_seed: Mapping[str, int] | None = None,
    joint_names: Sequence[str] | None = None,
    keys: Sequence[str] | None = None,
) -> dict[str, Figure]:
    """The figures of :func:`make_figures` as ``{key: Figure}``, not saved (for notebooks and
    tests); ``keys`` draws only those (a key that does not apply is skipped). The other
    arguments are those of :func:`make_figures`."""
    plan = _figures(
        rollouts,
        pretrain_history=pretrain_history,
        rmse_table=rmse_table,
        event_times=event_times,
        end_positions=end_positions,
        seeds=seeds,
        saved_seed=saved_seed,
        joint_names=joint_names,
    )
    figures = {}
    for key, build in plan:
        if keys is None or key in keys:
            fig = build()
            if fig is not None:
                figures[key] = fig
    return figures


def make_figures(
    rollouts: Mapping[str, Rollout],
    out_dir: str | Path,
    *,
    pretrain_history: Mapping[str, Any] | None = None,
    rmse_table: Mapping[str, Mapping] | None = None,
    event_times: Mapping[str, float] | Sequence[float] | None = (3.0, 6.0),
    end_positions: EndPositions | None = None,
    seeds: Mapping[str, Sequence[int]] | None = None,
    saved_seed: Mapping[str, int] | None = None,
    joint_names: Sequence[str] | None = None,
) -> dict[str, Path]:
    """Write the figure set into ``out_dir / "figures"`` and return ``{key: path}``.

    ``rollouts``: controller name → recorded :class:`Rollout` with n joints (the same n for
    all; any subset of ctc, pd, nnbc, arnac, grad; other names are drawn too). Keys written,
    in this order:

    * ``<name>_tracking`` — per joint, position vs desired and tracking error
      (Figs. 6, 9, 11, 13);
    * ``<name>_torque_rmse`` — per joint, control torque and running RMSE (Figs. 7, 10, 12,
      14); the torque axis is clipped to the bulk of the data when the t = 0 spike would
      flatten it (the off-scale extremes are written in the panel);
    * ``approximation_error`` — per joint, y − ŷ of every adaptive controller that recorded
      ``y_hat``/``y_true`` (Fig. 15);
    * ``rmse_bars`` — RMSE per joint and controller, from ``rmse_table`` =
      ``{name: {"rmse": [r_1..r_n] or None (all seeds diverged), "rmse_std": [...]
      (optional), "seeds": [...] / "rmse_per_seed": [...] (optional)}}`` (the
      ``metrics.json`` "controllers" block) or, without a table, from the rollouts (mean ±
      sample std over the non-diverged elements of a batch);
    * ``ablation`` — only when an ablation controller (:mod:`arnac_torch.ablation`) is among
      them: per joint, the RMSE of each ablation step in order, PD and CTC as references;
    * ``pretrain_convergence`` — best J so far against objective evaluations consumed and
      (if recorded) wall seconds, from ``pretrain_history = {method: history}`` where a
      history is one seed's ``{"evaluations": [...], "best": [...], "seconds": [...],
      "seed": s (optional)}`` (``"objective"`` may replace ``"best"``: the best so far is
      taken), a list of those (one per seed: mean with a min–max band), or a plain list of J
      per iteration (the x axis is then the record index);
    * ``end_effector_path`` — only with ``end_positions``, a callable ``q [..., n] ->
      [..., 3]`` (the end link's origin in the root frame, e.g. ``lambda q:
      robot.end_pose(q)[..., :3, 3]``): desired and actual paths in the plane of the motion
      when one root-frame coordinate stays constant (the two-link arm), else the x–y, x–z and
      y–z projections; plus the Cartesian error ‖p − p_d‖ over time.

    ``seeds``: ``{controller or method: [seed per batch element]}`` names the elements
    "seed 1000" etc. (without it: "run 2 of 3"); a length that is not the batch size is an
    error. ``saved_seed``: ``{controller: seed}`` (e.g. ``{"arnac": 1001}``), the seed whose
    checkpoint was saved: it is the one drawn and the legends say so (pretraining methods find
    theirs under their own name or their controller's: acroa → arnac).
    ``joint_names``: n names added to the panel titles ("joint 3 (panda_joint3)").
    ``event_times``: vertical dashed markers; a sequence is labelled (mass change, disturbance
    on, ...) by position, a mapping ``{label: time}`` labels itself; ``None``/``()`` for none.

    Everything is validated before the first file is written.
    """
    out = Path(out_dir) / FIGURE_DIR
    plan = _figures(
        rollouts,
        pretrain_history=pretrain_history,
        rmse_table=rmse_table,
        event_times=event_times,
        end_positions=end_positions,
        seeds=seeds,
        saved_seed=saved_seed,
        joint_names=joint_names,
    )
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    for key, build in plan:  # one figure in memory at a time
        fig = build()
        if fig is not None:
            written[key] = _save(fig, out / f"{key}.png")
    return written
