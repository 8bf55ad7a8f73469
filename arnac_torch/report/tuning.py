"""The gain tuning in words (results.md): default vs tuned per controller and joint, the ranking
before and after, the gains tuning chose and whether the box decided them.

Reads a run's :class:`~arnac_torch.pipeline.results.RunMetrics`: its ``tune`` results
(:meth:`arnac_torch.pipeline.train.TrainingRun.tune`) and the controllers ``<name>`` and
``<name>_tuned``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from ..controllers.registry import tuned_name
from ..pipeline.results import ControllerResult, RunMetrics
from .markdown import _linear_part_rows, _markdown_table, _number, joint_headers
from .style import controller_title


def _mean(values: Sequence[float | None] | None) -> float | None:
    if not values or any(v is None or not math.isfinite(v) for v in values):
        return None
    return sum(values) / len(values)


def _change(new: float | None, old: float | None) -> str:
    if new is None or old is None or not old:
        return "—"
    return f"{100.0 * (new / old - 1.0):+.0f} %"


def _rmse(controllers: Mapping[str, ControllerResult], name: str) -> list[float] | None:
    entry = controllers.get(name)
    return entry.rmse if entry is not None else None


def _ranking(
    controllers: Mapping[str, ControllerResult], names: Sequence[str]
) -> list[tuple[str, float]]:
    """``names`` by their mean RMSE over the joints (diverged ones left out), best first."""
    scored = [(n, _mean(_rmse(controllers, n))) for n in names]
    return sorted(((n, s) for n, s in scored if s is not None), key=lambda p: p[1])


def _gain_text(value) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(f"{v:.4g}" for v in value) + "]"
    return f"{value:.4g}"


def _limits_phrase(limits) -> str:
    if limits is None or all(v is None or math.isinf(v) for v in limits):
        return "**off** (no torque limit: nothing but the box bounds a gain)"
    shown = ", ".join("∞" if v is None or math.isinf(v) else f"{v:g}" for v in limits)
    return f"**on**, |τ| ≤ [{shown}] N·m"


def tuning_markdown(metrics: RunMetrics) -> list[str]:
    """The ``## Gain tuning`` section of results.md (empty without a ``tune`` section)."""
    tune = metrics.tune or {}
    if not tune:
        return []
    controllers = metrics.controllers
    headers = joint_headers(metrics)
    first = next(iter(tune.values()))
    weight = first.torque_rms_weight
    objective = "J = mean ‖ε‖²/2 on the design model" + (f" + {weight:g} · RMS τ" if weight else "")
    randomize = metrics.scenario.randomize
    if randomize is not None and randomize.draws:  # robust tuning: the same K draws
        objective += f" ({randomize.objective} over K = {randomize.draws} draws)"
    lines = [
        "## Gain tuning — every controller by the same optimiser at the same budget",
        "",
        f"Each controller's gains were searched by **{first.method}** with "
        f"{first.budget_per_seed} objective evaluations per seed (the default gains are the "
        f"first of them) over {len(first.seeds)} seeds, on {objective} over "
        f"{first.horizon:g} s (the pretraining objective). Torque limits during tuning "
        f"and deployment: {_limits_phrase(first.torque_limits)}. The search box is a "
        "factor per gain around its config value, log-uniform; an adaptive law keeps its "
        "deployed initial networks"
        + (
            " (tune.joint: its network was tuned with the gains, in one vector)"
            if first.joint
            else ""
        )
        + ". The tuned row is deployed on the full scenario like its default "
        "(same networks and seeds).",
        "",
    ]
    rows = []
    for name, t in tune.items():
        default = _rmse(controllers, name)
        tuned = _rmse(controllers, tuned_name(name))
        cells = []
        for j in range(len(headers)):
            old = default[j] if default else None
            new = tuned[j] if tuned else None
            cells.append(f"{_number(old)} → {_number(new)} ({_change(new, old)})")
        rows.append(
            (
                controller_title(name, long=True),
                _number(t.default_objective),
                _number(t.best_objective),
                ", ".join(_number(j) for j in t.objective_per_seed),
                *cells,
            )
        )
    lines += _markdown_table(
        ["controller", "J default", "J tuned", "J per seed", *(f"RMSE {h}" for h in headers)],
        rows,
    )
    lines += [
        "",
        "RMSE (eq. 31, rad) on the full scenario, default → tuned (change); J on the design "
        "model (rad²). The tuned gains are the best seed's (by J, what a designer knows).",
        "",
    ]
    before = _ranking(controllers, list(tune))
    after = _ranking(controllers, [tuned_name(n) for n in tune])

    def ranked(pairs) -> str:
        return " < ".join(f"{controller_title(n)} ({s:.4g})" for n, s in pairs) or "—"

    lines += [
        f"Ranking by the mean RMSE over the joints (rad), before tuning: {ranked(before)}.",
        f"After tuning: {ranked(after)}.",
    ]
    for j, header in enumerate(headers):
        best = [(n, _rmse(controllers, tuned_name(n))) for n in tune]
        best = [(n, r[j]) for n, r in best if r and r[j] is not None]
        if best:
            winner, value = min(best, key=lambda p: p[1])
            lines.append(f"- best tuned on {header}: {controller_title(winner)} ({value:.4g} rad)")
    names = [n for t in tune for n in (t, tuned_name(t))]
    parts = _linear_part_rows(metrics, names)
    if parts:
        lines += [
            "",
            "Linear feedback of each default and tuned law (stiffness, damping per joint):",
            "",
        ]
        lines += _markdown_table(
            [
                "controller",
                *(f"stiffness {h}" for h in headers),
                *(f"damping {h}" for h in headers),
                "from",
            ],
            parts,
        )
    lines += [
        "",
        "Gains chosen (the best seed; × = factor of the config value; ⟂ = on the box edge):",
        "",
    ]
    rows = []
    edges = []
    for name, t in tune.items():
        for gain, value in t.gains.items():
            default = t.default_gains[gain]
            values = value if isinstance(value, list) else [value]
            defaults = default if isinstance(default, list) else [default]
            edge = t.on_edge[gain]
            factors = ", ".join(
                f"×{v / d:.3g}" + (" ⟂" if e else "")
                for v, d, e in zip(values, defaults, edge, strict=True)
            )
            if any(edge):
                edges.append(f"{controller_title(name)} {gain}")
            low, high = t.box[gain]
            rows.append(
                (
                    controller_title(name),
                    gain,
                    _gain_text(default),
                    _gain_text(value),
                    factors,
                    f"×[{low:g}, {high:g}]",
                )
            )
    lines += _markdown_table(["controller", "gain", "default", "tuned", "factor", "box"], rows)
    lines += [""]
    if edges:
        lines.append(
            "**The box decided** for " + ", ".join(edges) + ": the optimum lies at or beyond "
            "the box's edge, so these gains (and the ranking that rests on them) are the box's "
            "choice, not the objective's; widen tune.box to see where J turns."
        )
    else:
        lines.append("No tuned gain sits on the box edge: the objective, not the box, chose them.")
    kept = [n for n, t in tune.items() if all(t.kept_default_per_seed or [False])]
    if kept:
        lines.append(
            "No seed found better gains than the default for: "
            + ", ".join(controller_title(n) for n in kept)
            + " (their tuned row is the default)."
        )
    return lines
