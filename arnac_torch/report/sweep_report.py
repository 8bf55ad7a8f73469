"""The reports of a sweep directory, rebuilt from its cell directories alone.

A sweep directory (see :mod:`arnac_torch.pipeline.sweep`) holds ``cells.json`` (cell id →
overrides) and
one run directory per cell under ``cells/<id>/``. Everything here reads only those, so the
reports can be rebuilt at any time, by any process, after any interruption:

``results.csv``
    Tidy: one row per cell × controller × joint, columns ``cell``, one column per override key,
    ``controller``, ``joint`` (1-based), ``rmse`` (empty when every run of the controller
    diverged), ``diverged`` (``true`` exactly then), ``status``, ``runs`` and ``diverged_runs``
    (how many of the controller's runs — its seeds — diverged; a multi-seed controller's
    ``rmse`` is the mean over the others, as in ``metrics.json``); where a cell measured it
    (``sim.reference_substeps``), ``discretisation``: the joint's |RMSE − RMSE_ref| / RMSE_ref.
    A cell that is not complete has ONE row, with empty controller … diverged_runs and
    ``status`` ``failed`` (its run failed, even after the retries) or ``pending`` (not run yet,
    running, or interrupted).
    Every cell of ``cells.json`` appears, in its order, exactly once in that sense.
``summary.md``
    Per controller and joint the mean RMSE over its distinct outcomes with a 95 % two-sided
    Student t confidence interval (mean ± t₀.₉₇₅,ₙ₋₁ · s/√n over the n distinct outcomes of the
    cells where it did not diverge: cells in which the controller's RMSE is bit-identical —
    a deterministic controller in cells that differ only by the seed — are one outcome, not
    independent samples; one outcome has no interval);
    the largest discretisation error over the cells, where measured;
    the win rate of ``arnac`` against each other controller per joint (lower RMSE wins, a
    diverged controller loses, two diverged controllers are no win); the paper's claim
    "ARNAC beats every other controller" counted over cells per joint and on all joints at once;
    the failed and pending cells.
``summary.png``
    Box plots of each controller's RMSE over its distinct outcomes, the cells as points, one
    panel per joint, in the controllers' colours of the run figures.

Files are written atomically. Controller names and the number of joints are read from the
cells' ``metrics.json``, never assumed.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._files import atomic_write_text, atomic_write_with
from ..controllers.registry import Variant, tuned_name
from ..pipeline.results import ControllerResult, RunMetrics
from ..pipeline.train import INCOMPLETE_MARKER
from .stats import distinct, stats
from .style import controller_colour, controller_order, controller_title

CELLS_FILE = "cells.json"
CELLS_DIR = "cells"
RESULTS_CSV = "results.csv"
SUMMARY_MD = "summary.md"
SUMMARY_PNG = "summary.png"
OK, FAILED, PENDING = "ok", "failed", "pending"
REFERENCE = "arnac"
TUNED_REFERENCE = tuned_name(REFERENCE)  # with a tune section: judged among the tuned rows
LIST_AT_MOST = 50  # cells listed where the claim does not hold
TRAILING_COLUMNS = ("controller", "joint", "rmse", "diverged", "status", "runs", "diverged_runs")


# -- values ------------------------------------------------------------------------------------
def format_value(value: Any) -> str:
    """An override value as text: strings as they are, everything else in YAML flow style
    (``null``, ``true``, ``6.0``, ``[1.0, 2.0]``), which ``--set`` parses back to the value."""
    if isinstance(value, str):
        return value
    return yaml_flow(value)


def yaml_flow(value: Any) -> str:
    """``value`` as a YAML flow literal (JSON where JSON can, YAML's ``.inf``/``.nan``)."""
    if isinstance(value, float) and not math.isfinite(value):
        return ".nan" if math.isnan(value) else (".inf" if value > 0 else "-.inf")
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(yaml_flow(v) for v in value) + "]"
    if isinstance(value, dict):
        return (
            "{" + ", ".join(f"{json.dumps(str(k))}: {yaml_flow(v)}" for k, v in value.items()) + "}"
        )
    return json.dumps(value)


def describe(overrides: dict[str, Any]) -> str:
    """``seed=0, scenario.disturbance_time=null`` (or ``base config`` for no overrides)."""
    if not overrides:
        return "base config"
    return ", ".join(f"{k}={format_value(v)}" for k, v in overrides.items())


# -- reading the cells -------------------------------------------------------------------------
@dataclass
class CellResult:
    id: str
    overrides: dict[str, Any]
    status: str  # OK, FAILED or PENDING
    #: the cell's controllers as its metrics.json has them (rmse, runs, diverged_runs, ...)
    controllers: dict[str, ControllerResult] = field(default_factory=dict)
    error: str | None = None  # why a failed cell failed
    seconds: float | None = None  # the run's own total time (metrics.json timings.total)

    @property
    def joints(self) -> int:
        return max((len(c.rmse) for c in self.controllers.values() if c.rmse), default=0)


def cell_state(cell_dir: Path) -> tuple[str, str | None]:
    """(status, error) of one cell directory.

    Complete (``ok``) means ``metrics.json`` and no INCOMPLETE marker; a marker that starts
    with ``failed`` means the run failed; anything else (no directory, a run in progress, an
    interrupted or killed one) is ``pending``.
    """
    marker = cell_dir / INCOMPLETE_MARKER
    if marker.is_file():
        try:
            text = marker.read_text().strip()
        except OSError:
            text = ""
        if text.startswith("failed"):
            return FAILED, text.partition(":")[2].strip() or "failed"
        return PENDING, None
    if (cell_dir / "metrics.json").is_file():
        return OK, None
    return PENDING, None


def is_complete(cell_dir: Path) -> bool:
    return cell_state(cell_dir)[0] == OK


def read_cells_file(out_dir: Path) -> dict[str, dict[str, Any]]:
    return json.loads((Path(out_dir) / CELLS_FILE).read_text())


def collect(out_dir: Path, cells: dict[str, dict[str, Any]] | None = None) -> list[CellResult]:
    """Every cell of ``cells.json`` (or ``cells``), in order, with its state and results."""
    out_dir = Path(out_dir)
    if cells is None:
        cells = read_cells_file(out_dir)
    results = []
    for cell_id, overrides in cells.items():
        cell_dir = out_dir / CELLS_DIR / cell_id
        status, error = cell_state(cell_dir)
        result = CellResult(cell_id, dict(overrides), status, error=error)
        if status == OK:
            try:
                metrics = RunMetrics.from_json(cell_dir / "metrics.json")
                result.controllers = dict(metrics.controllers)
                result.seconds = metrics.timings.get("total")
            except (OSError, ValueError) as exc:  # MetricsError is a ValueError
                result.status, result.error = FAILED, f"unreadable metrics.json: {exc}"
                result.controllers = {}
        results.append(result)
    return results


def _joints(cells: list[CellResult]) -> int:
    return max((c.joints for c in cells), default=0)


def _controller_names(cells: list[CellResult]) -> list[str]:
    names: list[str] = []
    for cell in cells:
        names += [n for n in cell.controllers if n not in names]
    return names


def _rmse(cell: CellResult, name: str, joint: int) -> float | None:
    entry = cell.controllers.get(name)
    if entry is None or entry.rmse is None:
        return None
    return entry.rmse[joint]


def outcomes(cells: list[CellResult], name: str) -> list[tuple[float, ...]]:
    """The distinct RMSE vectors (all joints) of controller ``name`` over the complete
    ``cells`` where it did not diverge: bit-identical results count once."""
    return distinct(
        [
            tuple(entry.rmse)
            for c in cells
            if (entry := c.controllers.get(name)) is not None and entry.rmse is not None
        ]
    )


# -- results.csv -------------------------------------------------------------------------------
def _discretised(cells: list[CellResult]) -> bool:
    """Whether any complete cell measured its discretisation error (sim.reference_substeps)."""
    return any(e.discretisation for c in _ok_cells(cells) for e in c.controllers.values())


def _discretisation(entry: ControllerResult, joint: int) -> float | None:
    found = entry.discretisation
    return None if found is None or found.relative_error is None else found.relative_error[joint]


def results_rows(cells: list[CellResult]) -> tuple[list[str], list[list[str]]]:
    keys: list[str] = []
    for cell in cells:
        keys += [k for k in cell.overrides if k not in keys]
    extra = _discretised(cells)  # then a trailing column: |RMSE − RMSE_ref| / RMSE_ref
    header = ["cell", *keys, *TRAILING_COLUMNS, *(["discretisation"] if extra else [])]
    fallback = _joints(cells) or 1
    rows = []
    for cell in cells:
        prefix = [cell.id] + [
            format_value(cell.overrides[k]) if k in cell.overrides else "" for k in keys
        ]
        if cell.status != OK:
            rows.append(prefix + ["", "", "", "", cell.status, "", ""] + [""] * extra)
            continue
        for name, entry in cell.controllers.items():
            for joint in range(cell.joints or fallback):
                value = entry.rmse[joint] if entry.rmse is not None else None
                rows.append(
                    prefix
                    + [
                        name,
                        str(joint + 1),
                        "" if value is None else repr(float(value)),
                        "true" if entry.rmse is None else "false",
                        OK,
                        str(entry.runs),
                        str(entry.diverged_runs),
                    ]
                    + ([_g(_discretisation(entry, joint))] if extra else [])
                )
    return header, rows


def write_results_csv(out_dir: Path, cells: list[CellResult]) -> None:
    header, rows = results_rows(cells)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    atomic_write_text(Path(out_dir) / RESULTS_CSV, buffer.getvalue())


# -- statistics (report.stats) ------------------------------------------------------------
def beats(cell: CellResult, name: str, other: str, joint: int) -> bool:
    """Whether ``name`` beats ``other`` on ``joint`` in ``cell``: lower RMSE wins and a
    controller whose every run diverged loses (two diverged ones: no win)."""
    mine, theirs = _rmse(cell, name, joint), _rmse(cell, other, joint)
    if mine is None:
        return False
    return theirs is None or mine < theirs


def _ok_cells(cells: list[CellResult]) -> list[CellResult]:
    return [c for c in cells if c.status == OK]


@dataclass
class Claim:
    """Where "ARNAC beats every other controller" holds, over the complete cells that have
    arnac and at least one other controller."""

    cells: list[str]  # the ids the claim is judged on
    per_joint: list[list[str]]  # ids where it holds, per joint
    all_joints: list[str]  # ids where it holds on every joint


def rivals(names, reference: str = REFERENCE) -> list[str]:
    """The controllers ``reference`` is judged against: the defaults for a default, the other
    tuned rows for a ``*_tuned`` one (every controller's gains tuned at one budget)."""
    tuned = Variant.parse(reference).tuned
    return [n for n in names if n != reference and Variant.parse(n).tuned == tuned]


def claim(cells: list[CellResult], reference: str = REFERENCE) -> Claim | None:
    judged = [
        c
        for c in _ok_cells(cells)
        if reference in c.controllers and rivals(c.controllers, reference)
    ]
    joints = _joints(judged)
    if not judged or not joints:
        return None
    per_joint = []
    for j in range(joints):
        per_joint.append(
            [
                c.id
                for c in judged
                if all(beats(c, reference, o, j) for o in rivals(c.controllers, reference))
            ]
        )
    holds_all = [c.id for c in judged if all(c.id in ids for ids in per_joint)]
    return Claim([c.id for c in judged], per_joint, holds_all)


def _count(part: int, whole: int) -> str:
    if not whole:
        return "no cells"
    return f"{part} of {plural(whole, 'cell')} ({100 * part / whole:.0f} %)"


def plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def claim_sentence(cells: list[CellResult], reference: str = REFERENCE) -> str:
    """The paper's claim answered in words, one line (also printed by the CLI)."""
    result = claim(cells, reference)
    if result is None:
        return (
            f'"ARNAC beats every other controller": not judged (no complete cell with '
            f"{reference} and another controller)."
        )
    n = len(result.cells)
    parts = [f"on joint {j + 1} in {_count(len(ids), n)}" for j, ids in enumerate(result.per_joint)]
    everywhere = len(result.all_joints)
    verdict = (
        "it holds in every cell"
        if everywhere == n
        else ("it holds in no cell" if everywhere == 0 else "it does not hold in every cell")
    )
    claim_text = (
        '"ARNAC beats every other controller"'
        if reference == REFERENCE
        else f'"{reference} beats every other tuned controller"'
    )
    return (
        f"{claim_text}: {'; '.join(parts)}; on every joint at once in "
        f"{_count(everywhere, n)}: {verdict}."
    )


# -- summary.md --------------------------------------------------------------------------------
def _f(value: float | None) -> str:
    return "–" if value is None else f"{value:.5g}"


def _g(value: float | None) -> str:
    return "" if value is None else repr(float(value))


def _discretisation_section(ok: list[CellResult], names: list[str], joints: int) -> list[str]:
    """The largest discretisation error over the cells, per controller and joint."""
    if not _discretised(ok):
        return []
    substeps = sorted({e.discretisation.reference_substeps for c in ok
                       for e in c.controllers.values() if e.discretisation})  # fmt: skip
    lines = [
        "## Discretisation error",
        "",
        "Per controller and joint, over the complete cells that measured it: the largest "
        "|RMSE − RMSE_ref| / RMSE_ref, RMSE_ref a rerun of the cell's deployed controller on the "
        f"same plant and scenario at {', '.join(map(str, substeps))} times the plant substeps "
        "(sim.reference_substeps): what the plant step alone moves the table's RMSE.",
        "",
        "| controller | cells | " + " | ".join(f"joint {j + 1}" for j in range(joints)) + " |",
        "|---|---|" + "---|" * joints,
    ]
    for name in names:
        entries = [c.controllers[name] for c in ok if name in c.controllers]
        per_joint = [[v for e in entries if (v := _discretisation(e, j)) is not None]
                     for j in range(joints)]  # fmt: skip
        cells = len([e for e in entries if e.discretisation])
        worst = [f"{max(v):.2e}" if v else "–" for v in per_joint]
        lines.append(f"| {controller_title(name)} | {cells} | " + " | ".join(worst) + " |")
    return [*lines, ""]


def summary_markdown(cells: list[CellResult], title: str = "sweep") -> str:
    ok = _ok_cells(cells)
    failed = [c for c in cells if c.status == FAILED]
    pending = [c for c in cells if c.status == PENDING]
    names = _controller_names(ok)
    joints = _joints(ok)
    lines = [
        f"# Sweep {title}",
        "",
        f"{plural(len(cells), 'cell')}: {len(ok)} complete, {len(failed)} failed, "
        f"{len(pending)} pending.",
    ]
    seconds = [c.seconds for c in ok if c.seconds is not None]
    if seconds:
        lines.append(
            f"Run time per cell {math.fsum(seconds) / len(seconds):.1f} s on average "
            f"({math.fsum(seconds):.1f} s in all, as measured inside each run)."
        )
    lines += ["", "## RMSE over cells", ""]
    if not ok:
        lines += ["No complete cell yet.", ""]
    else:
        lines += [
            "Per controller and joint: over the complete cells where it did not diverge "
            "('cells'), its distinct outcomes (n: cells with a bit-identical RMSE — a "
            "deterministic controller in cells that differ only by the seed — count once, "
            "they are not independent samples); the mean over them with a two-sided 95 % "
            "Student t confidence interval, mean ± t(0.975, n−1)·s/√n (– for n < 2), their "
            "sample std, min and max. RMSE of eq. 31 [rad]. 'diverged' counts the cells in "
            "which every run of the controller diverged.",
            "",
            "| controller | joint | cells | n | mean | 95 % CI | std | min | max | diverged |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name in names:
            present = [c for c in ok if name in c.controllers]
            distinct_outcomes = outcomes(present, name)
            finished = sum(c.controllers[name].rmse is not None for c in present)
            for j in range(joints):
                s = stats([v[j] for v in distinct_outcomes if v[j] is not None])
                interval = "–" if s.low is None else f"[{_f(s.low)}, {_f(s.high)}]"
                lines.append(
                    f"| {controller_title(name)} | {j + 1} | {finished} | {s.n} | {_f(s.mean)} | "
                    f"{interval} | {_f(s.std)} | {_f(s.minimum)} | {_f(s.maximum)} | "
                    f"{len(present) - finished} |"
                )
        lines.append("")
        lines += _discretisation_section(ok, names, joints)
        lines += _wins_section(ok, names, joints)
        if TUNED_REFERENCE in names:
            lines += _wins_section(ok, names, joints, TUNED_REFERENCE)
    lines += ["## The paper's claim", ""]
    for reference in (REFERENCE, TUNED_REFERENCE):
        if reference == TUNED_REFERENCE and reference not in names:
            continue
        lines += [claim_sentence(cells, reference), ""]
        lines += _losing_cells(ok, claim(cells, reference), reference)
    if failed:
        lines += ["## Failed cells", "", "| cell | overrides | error |", "|---|---|---|"]
        for c in failed:
            error = (c.error or "").replace("|", "\\|").replace("\n", " ")
            lines.append(f"| `{c.id}` | {describe(c.overrides)} | {error} |")
        lines.append("")
    if pending:
        lines += ["## Pending cells", "", "Not run, still running or interrupted:", ""]
        lines += [f"- `{c.id}` ({describe(c.overrides)})" for c in pending]
        lines.append("")
    lines += ["## Cells", "", "| cell | overrides | status |", "|---|---|---|"]
    lines += [f"| `{c.id}` | {describe(c.overrides)} | {c.status} |" for c in cells]
    return "\n".join(lines) + "\n"


def _losing_cells(ok: list[CellResult], result: Claim | None, reference: str) -> list[str]:
    """The cells where ``reference`` does not beat all its rivals, and who beats or ties it."""
    if result is None or len(result.all_joints) == len(result.cells):
        return []
    lines = [f"Cells where it does not hold (who beats or ties {reference}):", ""]
    by_id = {c.id: c for c in ok}
    losing = [i for i in result.cells if i not in result.all_joints]
    for cell_id in losing[:LIST_AT_MOST]:
        cell = by_id[cell_id]
        rivals_ = []
        for j in range(cell.joints):
            rivals_ += [
                f"{o} on joint {j + 1}"
                for o in rivals(cell.controllers, reference)
                if not beats(cell, reference, o, j)
            ]
        lines.append(f"- `{cell_id}` ({describe(cell.overrides)}): {', '.join(rivals_)}")
    if len(losing) > LIST_AT_MOST:
        lines.append(f"- … and {len(losing) - LIST_AT_MOST} more (see results.csv)")
    return [*lines, ""]


def _wins_section(
    ok: list[CellResult], names: list[str], joints: int, reference: str = REFERENCE
) -> list[str]:
    others = rivals(names, reference)
    if reference not in names or not others:
        return []
    lines = [
        f"## Win rate of {reference}",
        "",
        f"Share of the complete cells with both controllers in which {reference} has the lower "
        "RMSE on the joint (a controller whose every run diverged loses; two diverged ones are "
        f"no win for {reference})"
        + (": against the other tuned rows." if reference != REFERENCE else "."),
        "",
        "| against | " + " | ".join(f"joint {j + 1}" for j in range(joints)) + " |",
        "|---|" + "---|" * joints,
    ]
    for other in others:
        both = [c for c in ok if reference in c.controllers and other in c.controllers]
        row = []
        for j in range(joints):
            wins = sum(beats(c, reference, other, j) for c in both)
            row.append(f"{wins}/{len(both)} ({100 * wins / len(both):.0f} %)" if both else "–")
        lines.append(f"| {controller_title(other)} | " + " | ".join(row) + " |")
    return [*lines, ""]


def write_summary_md(out_dir: Path, cells: list[CellResult], title: str = "sweep") -> None:
    atomic_write_text(Path(out_dir) / SUMMARY_MD, summary_markdown(cells, title))


# -- summary.png -------------------------------------------------------------------------------
def summary_figure(cells: list[CellResult], title: str = "sweep"):
    """Box plots of each controller's RMSE over its distinct outcomes (the cells as points),
    one panel per joint, each controller in its colour of the run figures."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ok = _ok_cells(cells)
    names = controller_order(_controller_names(ok))
    joints = max(_joints(ok), 1)
    width = 0.9 * max(len(names), 3)
    fig = Figure(figsize=(1.0 + width * min(joints, 4), 1.0 + 3.6 * -(-joints // 4)))
    fig.set_layout_engine("constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(-(-joints // 4), min(joints, 4), squeeze=False).ravel()
    for ax in axes[joints:]:
        ax.remove()
    for j, ax in enumerate(axes[:joints]):
        ax.set_title(f"joint {j + 1}")
        if not names:
            ax.text(0.5, 0.5, "no complete cell", ha="center", va="center", transform=ax.transAxes)
            ax.set_xticks([])
            continue
        labels = []
        for p, name in enumerate(names, start=1):
            present = [c for c in ok if name in c.controllers]
            values = [v for c in present if (v := _rmse(c, name, j)) is not None]
            unique = [v[j] for v in outcomes(present, name) if v[j] is not None]
            diverged = len(present) - len(values)
            colour = controller_colour(name, names)
            note = f"n = {len(unique)}" + (f", {diverged} div." if diverged else "")
            labels.append(f"{controller_title(name)}\n({note})")
            if len(unique) > 1:
                ax.boxplot(
                    [unique],
                    positions=[p],
                    widths=0.6,
                    patch_artist=True,
                    boxprops={"facecolor": colour, "alpha": 0.35},
                    medianprops={"color": "black"},
                )
            elif unique:  # one outcome: a line, no box
                ax.hlines(unique, p - 0.3, p + 0.3, colors=colour, linewidth=2.0)
            offsets = [((i * 0.618034) % 1 - 0.5) * 0.3 for i in range(len(values))]
            ax.scatter([p + o for o in offsets], values, s=12, color=colour, alpha=0.8, zorder=3)
        finite = [v for c in ok for n in names if (v := _rmse(c, n, j)) is not None and v > 0]
        if finite and max(finite) / min(finite) > 100:
            ax.set_yscale("log")
        ax.set_xticks(range(1, len(names) + 1), labels, fontsize="small")
        ax.set_xlim(0.4, len(names) + 0.6)
        ax.set_ylabel("RMSE over the run (eq. 31) [rad]")
        ax.grid(True, axis="y", alpha=0.3, which="both")
    fig.suptitle(
        f"{title}: RMSE per cell ({len(ok)} of {len(cells)} cells complete)\nboxes over each "
        "controller's n distinct outcomes, points: cells"
    )
    return fig


def write_summary_png(out_dir: Path, cells: list[CellResult], title: str = "sweep") -> None:
    fig = summary_figure(cells, title)
    atomic_write_with(Path(out_dir) / SUMMARY_PNG, lambda h: fig.savefig(h, format="png", dpi=110))


def write_reports(out_dir: Path, title: str = "sweep", *, figure: bool = True) -> list[CellResult]:
    """Rebuild results.csv and summary.md (and summary.png) from the cell directories."""
    cells = collect(out_dir)
    write_results_csv(out_dir, cells)
    write_summary_md(out_dir, cells, title)
    if figure:
        write_summary_png(out_dir, cells, title)
    return cells
