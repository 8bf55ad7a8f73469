"""The default directory of a run or a sweep: ``runs/<name>-<YYYYmmdd-HHMMSS>[-k]``."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path


def new_run_dir(name: str, root: Path | str = "runs") -> Path:
    """``root/<name>-<local time stamp>``, with ``-2``, ``-3``, ... appended while that exists
    (two runs started in the same second get distinct directories). Creates nothing."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    out = Path(root) / f"{name}-{stamp}"
    suffix = 1
    while out.exists():
        suffix += 1
        out = Path(root) / f"{name}-{stamp}-{suffix}"
    return out
