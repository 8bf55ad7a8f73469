"""Markdown primitives of the reports: numbers, tables, the joints' column titles."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from .style import controller_title, joint_label

if TYPE_CHECKING:
    from ..pipeline.results import RunMetrics


def _number(value: float | None) -> str:
    if value is None:
        return "—"
    return f"{value:.5g}" if math.isfinite(value) else str(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def joint_count(metrics: RunMetrics) -> int:
    """n: the length of the per-joint lists (``robot.dof`` when every ``rmse`` is null)."""
    return metrics.joints


def joint_headers(metrics: RunMetrics) -> list[str]:
    """Column titles of the n joints: ``joint i``, with the URDF joint name when known."""
    n = metrics.joints
    names = metrics.robot.joint_names
    return [joint_label(j, names if len(names) == n else None) for j in range(n)]


def _markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(row) + " |" for row in rows),
    ]


def _linear_part_rows(
    metrics: RunMetrics, names: Sequence[str] | None = None
) -> list[tuple[str, ...]]:
    """Per controller (``names``: these only), its linear feedback's stiffness and damping
    per joint and the form they were read from."""
    n = metrics.joints
    rows = []
    for name, entry in metrics.controllers.items():
        part = entry.linear_part
        if (names is not None and name not in names) or part is None:
            continue
        rows.append(
            (
                controller_title(name, long=True),
                *(f"{v:.4g}" for v in part.stiffness[:n]),
                *(f"{v:.4g}" for v in part.damping[:n]),
                part.form,
            )
        )
    return rows
