"""What every benchmark's JSON says about its run: the command, commit, date, machine, load
and wall time (benchmarks/friction_convergence.py, draw_batch.py)."""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent


def relative(path: Path) -> str:
    """``path`` from the repository root where it lies inside it (as a command names it)."""
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


class Run:
    """Started at construction; :meth:`provenance` when the rows are done."""

    def __init__(self) -> None:
        self.load_start, self.started = os.getloadavg(), time.perf_counter()

    def provenance(self, script: str, argv, how: str) -> dict:
        """``script``: the benchmark's path from the root; ``argv``: its arguments (None: this
        process's); ``how``: the threads and backend, for the machine line."""
        args = sys.argv[1:] if argv is None else argv
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                                capture_output=True, text=True).stdout.strip()  # fmt: skip
        return {
            "command": f"PYTHONPATH=. python {script} " + " ".join(args),
            "commit": commit,
            "date_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M"),
            "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores shared with other "
            f"sessions' jobs; torch {torch.__version__}, {how}",
            "load_average_start": [round(v, 2) for v in self.load_start],
            "load_average_end": [round(v, 2) for v in os.getloadavg()],
            "seconds": time.perf_counter() - self.started,
        }

    @staticmethod
    def save(path: Path | None, result: dict) -> None:
        """``result`` as indented JSON at ``path`` (None: not written)."""
        if path is not None:
            path.write_text(json.dumps(result, indent=1) + "\n")
