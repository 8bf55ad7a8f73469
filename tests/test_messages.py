"""Messages for common mistakes say what is actually wrong (one line, exit 2, nothing written)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from arnac_torch import CheckpointError, load_rbf

ROOT = Path(__file__).resolve().parent.parent
TINY = ROOT / "tests" / "configs" / "tiny.yaml"


def _train(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "arnac_torch.train", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_a_directory_as_config(tmp_path):
    out = _train("--config", str(ROOT / "configs"), "--out", "run", cwd=tmp_path)
    assert out.returncode == 2
    assert (
        out.stderr.strip() == f"error: config file is a directory, not a YAML file: {ROOT}/configs"
    )
    assert not (tmp_path / "run").exists()


def test_a_file_as_out(tmp_path):
    (tmp_path / "taken").write_text("x")
    out = _train("--config", str(TINY), "--out", "taken", cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.strip() == "error: --out taken is a file, not a directory"


def test_several_pairs_after_one_set(tmp_path):
    out = _train(
        "--config",
        str(TINY),
        "--set",
        "sim.T=0.1",
        "gains.kp=[1, 2, 3]",
        "--out",
        "r",
        cwd=tmp_path,
    )
    assert out.returncode == 2  # the second pair was read (and is wrong for two joints)
    assert "config key 'gains.kp' has 3 entries" in out.stderr
    assert not (tmp_path / "r").exists()


def test_a_directory_to_load_rbf(tmp_path):
    with pytest.raises(CheckpointError, match="is a directory, not a checkpoint file"):
        load_rbf(tmp_path)
