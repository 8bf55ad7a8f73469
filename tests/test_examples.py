"""The README's closed-loop example is the file examples/closed_loop.py, and it runs."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from arnac_torch import RBFNN

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "closed_loop.py"


def _readme_block() -> str:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    return next(b for b in blocks if "load_rbf(sys.argv[1])" in b)


def test_readme_shows_the_example_file():
    code = EXAMPLE.read_text()
    body = code[code.index("import sys") :]
    assert _readme_block().strip() == body.strip()


@pytest.mark.slow
def test_the_example_runs_on_a_checkpoint(tmp_path):
    path = tmp_path / "rbf_arnac.pt"
    RBFNN.random(generator=torch.Generator().manual_seed(0)).save(path)
    out = subprocess.run(
        [sys.executable, str(EXAMPLE), str(path)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    line = next(x for x in out.stdout.splitlines() if x.startswith("RMSE per joint"))
    rmse = [float(v) for v in re.findall(r"[0-9.]+(?:e-?[0-9]+)?", line.split(":", 1)[1])]
    assert len(rmse) == 2 and all(0 < v < 1 for v in rmse)


TRAIN_CONFIGS = sorted(p for p in (ROOT / "configs").glob("*.yaml") if "base:" not in p.read_text())


@pytest.mark.parametrize("path", TRAIN_CONFIGS, ids=lambda p: p.name)
def test_every_shipped_train_config_loads(path):
    """Every config in configs/ resolves and fits its robot (as train checks before writing)."""
    from arnac_torch.config import load_config

    config = load_config(path)
    assert config.name == path.stem


@pytest.mark.parametrize(
    "path", sorted((ROOT / "configs").glob("sweep*.yaml")) + [ROOT / "configs" / "robustness.yaml"]
)
def test_every_shipped_sweep_file_resolves(path):
    pytest.importorskip("ray")
    from arnac_torch.sweep import load_sweep

    sweep = load_sweep(path)
    assert len(sweep.cells) >= 4
