"""The margins of each controller (``margins`` section): a results.md table and three figures,
``delay_margin``, ``noise_sensitivity`` and ``failure_rate``, drawn from metrics.json's rows."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from ..pipeline.results import ControllerResult
from ._plot_base import _new_figure
from .markdown import _markdown_table
from .style import controller_colour, controller_order, controller_title

MARGIN_FIGURES = ("delay_margin", "noise_sensitivity", "failure_rate")


def with_margins(table: Mapping[str, ControllerResult] | None) -> dict[str, ControllerResult]:
    """The rows that carry margins, in the figures' controller order."""
    rows = {k: v for k, v in (table or {}).items() if v.margins is not None}
    return {k: rows[k] for k in controller_order(rows)}


def _delay_cell(row: ControllerResult) -> str:
    d = row.margins.delay
    if d.periods is None:
        return "fails at 0"
    return f"{'≥ ' if d.censored else ''}{d.periods} ({d.seconds * 1e3:g} ms)"


def _median(values: list[float | None]) -> str:
    """The median of held-out RMSEs, a diverged one (null) counting as +inf."""
    value = float(np.median([np.inf if v is None else v for v in values]))
    return "diverged" if not np.isfinite(value) else f"{value:.4g}"


def margins_markdown(table: Mapping[str, ControllerResult]) -> list[str]:
    """The margins table of results.md (nothing without margins)."""
    rows = with_margins(table)
    if not rows:
        return []
    first = next(iter(rows.values())).margins
    sigmas = first.noise.sigma_q
    header = ["controller", "delay margin (periods)", "failure rate", "held-out max RMSE (median)"]
    header += [f"max RMSE at σ_q = {s:g}" for s in sigmas]
    body = []
    for name, row in rows.items():
        m = row.margins
        f = m.failure
        rate = "—" if f is None else f"{f.rate:.0%} ({f.failed}/{f.rollouts})"
        median = "—" if f is None else _median(f.worst_rmse)
        curve = ["—" if r is None else f"{max(r):.4g}" for r in m.noise.rmse]
        body.append((controller_title(name, long=True), _delay_cell(row), rate, median, *curve))
    failure = first.failure
    held_out = (
        f" The failure rate is over {failure.draws} held-out draws (seed {failure.seed}) of "
        "scenario.randomize."
        if failure is not None
        else ""
    )
    ratio = first.noise.sigma_qd[-1] / sigmas[-1] if sigmas[-1] else 0
    delay = first.delay
    scanned = delay.tried == list(range(len(delay.tried)))
    how = (
        f"every delay 0-{delay.tried[-1]} rolled out"
        if scanned and len(delay.tried) > 1
        else "bisection"
    )
    return [
        "",
        "## Margins",
        "",
        f"A rollout of {first.horizon:g} s fails where it diverges or a joint's RMSE exceeds "
        f"{first.rmse_bound:g} rad. Delay margin: the largest actuation delay d such that every "
        f"delay up to d passes ({how}); σ_q̇ = {ratio:g}·σ_q." + held_out,
        "",
        *_markdown_table(header, body),
    ]


def _names_axis(ax, names) -> None:
    ax.set_xticks(range(len(names)), [controller_title(n) for n in names], rotation=20)


def delay_margin_figure(rows: Mapping[str, ControllerResult]) -> Figure:
    """Bars: each controller's delay margin in periods (hatched: censored at delay_max)."""
    fig = _new_figure(6.4, 3.6)
    ax = fig.add_subplot()
    names = list(rows)
    for i, name in enumerate(names):
        d = rows[name].margins.delay
        value = 0 if d.periods is None else d.periods
        ax.bar(i, value, color=controller_colour(name), hatch="//" if d.censored else None)
        ax.annotate(_delay_cell(rows[name]), (i, value), ha="center", va="bottom", fontsize=8)
    _names_axis(ax, names)
    ax.set_ylabel("delay margin [control periods]")
    bound = next(iter(rows.values())).margins.rmse_bound
    ax.set_title(f"largest actuation delay with every joint's RMSE ≤ {bound:g} rad")
    return fig


def noise_sensitivity_figure(rows: Mapping[str, ControllerResult]) -> Figure:
    """Curves: the largest joint RMSE against σ_q, one per controller (log-log where > 0)."""
    fig = _new_figure(6.4, 3.8)
    ax = fig.add_subplot()
    for name, row in rows.items():
        n = row.margins.noise
        worst = [np.nan if r is None else max(r) for r in n.rmse]
        ax.plot(n.sigma_q, worst, "o-", color=controller_colour(name), label=controller_title(name))
    sigmas = next(iter(rows.values())).margins.noise.sigma_q
    if min(sigmas) > 0:
        ax.set_xscale("log")
    else:
        ax.set_xscale("symlog", linthresh=min([s for s in sigmas if s > 0] or [1e-6]))
    ax.set_xlabel("σ of the q noise [rad]")
    ax.set_ylabel("largest joint RMSE [rad]")
    ax.set_title("noise sensitivity (RMSE on the true state)")
    ax.legend(fontsize=8)
    return fig


def failure_rate_figure(rows: Mapping[str, ControllerResult]) -> Figure | None:
    """Bars: each controller's failure rate over the held-out draws (None: no rates)."""
    rated = {k: v for k, v in rows.items() if v.margins.failure is not None}
    if not rated:
        return None
    fig = _new_figure(6.4, 3.6)
    ax = fig.add_subplot()
    names = list(rated)
    for i, name in enumerate(names):
        f = rated[name].margins.failure
        ax.bar(i, f.rate, color=controller_colour(name))
        ax.annotate(f"{f.failed}/{f.rollouts}", (i, f.rate), ha="center", va="bottom", fontsize=8)
    _names_axis(ax, names)
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("failure rate")
    first = next(iter(rated.values())).margins
    ax.set_title(
        f"diverged or RMSE > {first.rmse_bound:g} rad over {first.failure.draws} held-out draws"
    )
    return fig


BUILDERS = dict(
    zip(
        MARGIN_FIGURES,
        (delay_margin_figure, noise_sensitivity_figure, failure_rate_figure),
        strict=True,
    )
)
