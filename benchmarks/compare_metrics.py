"""The largest relative change per controller and joint between two runs' metrics.json:
``python benchmarks/compare_metrics.py OLD/metrics.json NEW/metrics.json`` (rmse, and rmse_per_seed
where recorded). Prints one line per controller and a JSON object on the last line."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def changes(old: dict, new: dict) -> dict[str, list[float]]:
    """{controller: [max |new - old| / |old| over rmse and its seeds, per joint]}."""
    out = {}
    for name, before in old["controllers"].items():
        after = new["controllers"][name]
        rows = [(before["rmse"], after["rmse"])]
        seeds = (before.get("rmse_per_seed") or [], after.get("rmse_per_seed") or [])
        rows += zip(*seeds, strict=True)
        joints = len(before["rmse"])
        out[name] = [
            max(abs(b[j] - a[j]) / abs(a[j]) if a[j] else abs(b[j]) for a, b in rows)
            for j in range(joints)
        ]
    return out


if __name__ == "__main__":
    old, new = (json.loads(Path(path).read_text()) for path in sys.argv[1:3])
    found = changes(old, new)
    for name, per_joint in found.items():
        print(f"{name:8s} " + "  ".join(f"{v:.3g}" for v in per_joint))
    print(json.dumps(found))
