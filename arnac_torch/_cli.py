"""How every ``python -m arnac_torch.<tool>`` ends."""

from __future__ import annotations

import gc
import sys


def exit_program(code: int | None) -> None:
    """Leave the program with ``code``, sparing the interpreter's last garbage collection over
    what torch.compile leaves in memory (FX graphs, guards, the compiler's caches): it took
    1.3-1.5 s of every warm ``configs/quick.yaml`` run after its last output was written
    (measured: 1.51 s from the end of ``main`` to the process's end, 0.22 s with ``gc.freeze()``).
    Frozen objects are still torn down with their modules; only their cycle collection, which
    an exiting process does not need, is skipped: the atexit handlers run and buffered output
    is flushed, and the tools close their files before they return (files are written
    atomically; ``train`` closes its TensorBoard log on a failure too)."""
    gc.freeze()
    sys.exit(code)
