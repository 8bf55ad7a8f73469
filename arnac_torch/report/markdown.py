"""Markdown primitives of the reports: numbers, tables, the joints' column titles."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from .style import controller_title, joint_label


def _number(value: float | None) -> str:
    if value is None:
        return "—"
    return f"{value:.5g}" if math.isfinite(value) else str(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def joint_count(metrics: Mapping[str, Any]) -> int:
    """n: the length of the ``rmse`` lists (``robot.dof`` when every ``rmse`` is null)."""
    lengths = set()
    for name, entry in metrics.get("controllers", {}).items():
        for key in ("rmse", "rmse_std"):
            if entry.get(key) is not None:
                lengths.add(len(entry[key]))
        for per_seed in entry.get("rmse_per_seed") or []:
            if per_seed is not None:
                lengths.add(len(per_seed))
        if len(lengths) > 1:
            raise ValueError(f"controller {name!r}: rmse lists of different lengths {lengths}")
    if lengths:
        return lengths.pop()
    dof = metrics.get("robot", {}).get("dof")
    return int(dof) if dof is not None else 0


def joint_headers(metrics: Mapping[str, Any]) -> list[str]:
    """Column titles of the n joints: ``joint i``, with the URDF joint name when known."""
    n = joint_count(metrics)
    names = metrics.get("robot", {}).get("joint_names")
    names = names if names is not None and len(names) == n else None
    return [joint_label(j, names) for j in range(n)]


def _markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(row) + " |" for row in rows),
    ]


def _linear_part_rows(
    metrics: Mapping[str, Any], names: Sequence[str] | None = None
) -> list[tuple[str, ...]]:
    """Per controller (``names``: these only), its linear feedback's stiffness and damping
    per joint and the form they were read from."""
    n = joint_count(metrics)
    rows = []
    for name, entry in metrics["controllers"].items():
        if names is not None and name not in names:
            continue
        part = entry.get("linear_part")
        if not part:
            continue
        rows.append(
            (
                controller_title(name, long=True),
                *(f"{v:.4g}" for v in part["stiffness"][:n]),
                *(f"{v:.4g}" for v in part["damping"][:n]),
                part.get("form", ""),
            )
        )
    return rows
