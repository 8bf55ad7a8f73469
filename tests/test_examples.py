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
    return next(b for b in blocks if "load_controller(path)" in b)


def test_readme_shows_the_example_file():
    code = EXAMPLE.read_text()
    body = code[code.index("import sys") :]
    assert _readme_block().strip() == body.strip()


def _run_example(path: Path, cwd: Path) -> list[float]:
    out = subprocess.run(
        [sys.executable, str(EXAMPLE), str(path)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=cwd,
    )
    assert out.returncode == 0, out.stderr
    line = next(x for x in out.stdout.splitlines() if x.startswith("RMSE per joint"))
    return [float(v) for v in re.findall(r"[0-9.]+(?:e-?[0-9]+)?", line.split(":", 1)[1])]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("config", "name", "dof"),
    [("tests/configs/tiny.yaml", "arnac", 2), ("configs/panda.yaml", "ctc", 7)],
    ids=["two_link-arnac", "panda-ctc"],
)
def test_the_example_runs_unchanged_on_any_robots_checkpoint(tmp_path, config, name, dof):
    """The same file on a two-link network checkpoint and on a Panda's CTC: the checkpoint
    carries the robot, the gains and the run's closed loop."""
    from arnac_torch import save_controller
    from arnac_torch.pipeline.experiment import Experiment, load

    exp = Experiment(load(ROOT / config, ["sim.T=0.05", "pretrain.horizon=0.05"]))
    network = exp.problem.network(exp.problem.sample(1, torch.Generator().manual_seed(0))[0])
    controller = exp.controller(name, network if name == "arnac" else None)
    path = tmp_path / f"{name}.pt"
    metadata = {"config": exp.config.to_dict()}
    save_controller(path, controller, name=name, dt=1e-3, robot=exp.robot, metadata=metadata)
    rmse = _run_example(path, tmp_path)
    assert len(rmse) == dof and all(0 < v < 1 for v in rmse)


@pytest.mark.slow
def test_the_example_runs_on_a_version_1_checkpoint(tmp_path):
    from arnac_torch.pipeline.config import Config

    path = tmp_path / "rbf_arnac.pt"
    net = RBFNN.random(generator=torch.Generator().manual_seed(0))
    config = Config()
    config.sim.T, config.pretrain.horizon = 0.2, 0.2
    net.save(path, {"method": "acroa", "config": config.to_dict()})
    rmse = _run_example(path, tmp_path)
    assert len(rmse) == 2 and all(0 < v < 1 for v in rmse)


TRAIN_CONFIGS = sorted(p for p in (ROOT / "configs").glob("*.yaml") if "base:" not in p.read_text())


@pytest.mark.parametrize("path", TRAIN_CONFIGS, ids=lambda p: p.name)
def test_every_shipped_train_config_loads(path):
    """Every config in configs/ resolves and fits its robot (as train checks before writing)."""
    from arnac_torch.pipeline.config import load_config

    config = load_config(path)
    assert config.name == path.stem


@pytest.mark.parametrize(
    "path",
    sorted((ROOT / "configs").glob("sweep*.yaml"))
    + [ROOT / "configs" / "robustness.yaml", ROOT / "configs" / "robustness_tuned.yaml"],
)
def test_every_shipped_sweep_file_resolves(path):
    pytest.importorskip("ray")
    from arnac_torch.pipeline.sweep import load_sweep

    sweep = load_sweep(path)
    assert len(sweep.cells) >= 4
