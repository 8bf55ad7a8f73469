"""Same config + same code + same machine => the same metrics.json to the bit.

The compile choice is the configuration's (``sim.compile``, and ``auto`` is a rule on the work
alone), so neither inductor's on-disk cache nor the machine's load can move a result: two
fresh processes run a compiled tiny configuration, the first with an empty
``TORCHINDUCTOR_CACHE_DIR`` on a quiet machine, the second with that cache warm while a CPU
burner (started here, killed by its pid) loads a core. Their metrics.json must be equal byte
for byte once the wall-clock fields (``timings``, ``seconds``) are taken out.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: compiled throughout (ACROA's loop and the recorded deployments), two controllers, no plots
ARGS = [
    "--config",
    str(ROOT / "tests" / "configs" / "tiny.yaml"),
    "--quiet",
    "--set",
    "sim.compile=true",
    "baselines.controllers=[pd]",
    "pretrain.methods=[acroa]",
    "output.figures=false",
    "output.tensorboard=false",
]


def _without_clock(value):
    """metrics.json minus what a clock measured."""
    if isinstance(value, dict):
        return {k: _without_clock(v) for k, v in value.items() if k not in ("timings", "seconds")}
    if isinstance(value, list):
        return [_without_clock(v) for v in value]
    return value


def _run(out: Path, cache: Path) -> str:
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(cache)}
    command = [sys.executable, "-m", "arnac_torch.train", *ARGS, "--out", str(out)]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    return json.dumps(_without_clock(metrics), sort_keys=True)


@pytest.mark.slow
def test_metrics_are_the_same_bits_with_an_empty_or_warm_cache_quiet_or_loaded(tmp_path):
    cache = tmp_path / "inductor"
    cold_quiet = _run(tmp_path / "cold", cache)
    assert any(cache.iterdir()), "the first run compiled nothing into the cache"
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        warm_loaded = _run(tmp_path / "warm", cache)
    finally:
        burner.kill()
        burner.wait()
    assert warm_loaded == cold_quiet
