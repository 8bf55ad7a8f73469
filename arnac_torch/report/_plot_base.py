"""What every figure of :mod:`arnac_torch.report` shares: the canvas, atomic saving, event
markers, legends, notes, clipped axes, divergence masks, seed bookkeeping, the joint grid."""

from __future__ import annotations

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
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .. import paper
from .._files import atomic_write_with
from ..sim.simulation import Rollout

DPI = 120
FIGURE_DIR = "figures"
#: Per-joint figures put at most this many joints side by side, then wrap.
MAX_COLUMNS = 4

ACTUAL_COLOR, ERROR_COLOR = "tab:blue", "tab:red"
#: Default labels of the positional ``event_times`` (paper: eq. 29 at 3 s, eq. 30 at 6 s).
EVENT_LABELS = ("mass change", "disturbance on")
#: The figures' default ``event_times``: the paper's events, in EVENT_LABELS' order.
PAPER_EVENT_TIMES = (paper.PAYLOAD_TIME, paper.DISTURBANCE_TIME)
#: Event markers: colour and line style each, unlike each other and every controller colour.
_EVENT_STYLES = (("black", "--"), ("deeppink", "-."), ("tab:olive", ":"), ("tab:cyan", "--"))
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")
#: A seed range narrower than this fraction of its panel's data span is not drawn.
_BAND_MIN_FRACTION = 0.02
_COORDS = "xyz"

Events = list[tuple[float, str, tuple[str, str]]]  # (time, label, (colour, line style))
EndPositions = Callable[[torch.Tensor], torch.Tensor]


# --------------------------------------------------------------------------- helpers


def _np(x: torch.Tensor | Sequence[float]) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().to("cpu", torch.float64).numpy()
    return np.asarray(x, dtype=np.float64)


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
        (t, f"{label} ({t:g} s)", _EVENT_STYLES[i % len(_EVENT_STYLES)])
        for i, (t, label) in enumerate(items)
    ]


def _draw_events(ax: Axes, events: Events, t0: float, t1: float) -> None:
    for t, label, (color, style) in events:
        if t0 <= t <= t1:
            ax.axvline(t, color=color, linestyle=style, linewidth=1.1, alpha=0.75, label=label)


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
    # one extreme per line: a single line runs past the left edge of a narrow panel
    _note(ax, "\n".join(["axis clipped; off scale:", *notes]), right=True)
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
    """'seeds 1000–1002', 'seeds 0, 5, 9', '12 seeds' or 'seed 7'."""
    seeds = list(seeds)
    if len(seeds) == 1:
        return f"seed {seeds[0]}"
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
    want = (q.shape[0], samples, 3, q.shape[-1])
    if tuple(rollout.reference.shape) != want:
        raise ValueError(
            f"rollouts[{name!r}].reference must be [B, S, 3, n] = {want}, "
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


def _narrow_note(widths: dict[int, float], info: _Seeds, unit: str, what: str) -> str:
    """A suptitle line for the joints whose seed range was too narrow to draw."""
    if not widths:
        return ""
    joints = ", ".join(str(j + 1) for j in widths)
    return (
        f"\n{what} of the {info.batch} seeds differ by at most {max(widths.values()):.2g} "
        f"{unit} at joint{'s' if len(widths) > 1 else ''} {joints}: a range too narrow to draw"
    )
