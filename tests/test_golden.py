"""Golden values: the paper's table does not move by accident.

configs/paper.yaml, seed 0: ctc, pd and nnbc exactly as the README's results table (their rows do
not depend on the pretraining budget), arnac and grad on a reduced pretraining budget (the full
one takes minutes) with values of their own. Both were written by the code of the third landing
(commit 8824ddb) and reproduced by every change since; a change of these numbers must be a
decision, made by updating this file and the README together.

The comparison is ``==``: ``compile="auto"`` is a rule on the work alone (sim/compiled.py), so a
configuration takes the same path, and gives the same bits, in every run. The numbers moved once,
by round-off, when that rule replaced the timed tiering (issue 32; the compiled path now runs the
whole 10-s deployments, no eager probe first): docs/decisions/2026-12-24-compile-rule.md gives the
largest relative change per controller and joint and the command that compared them. The eager
loop agrees with these numbers to 1e-10 relative (a separate test), not bit for bit.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from arnac_torch.pipeline.train import main

ROOT = Path(__file__).resolve().parents[1]

#: The README's table (metrics.json of `python -m arnac_torch.train --config configs/paper.yaml`).
PAPER = {
    "ctc": [0.10901864560886605, 0.1428427004019244],
    "pd": [0.03004628920675118, 0.0223843872712782],
    "nnbc": [0.02845468108867518, 0.042787419584055894],
}
NNBC_STD = [0.0004560488481837364, 0.0012991765874358597]
#: The reduced pretraining below: one seed, ACROA 6 reactants x 9 iterations, 2 Adam steps of 2
#: starts, over a 0.5-s design-model horizon; deployed on the full 10-s scenario.
REDUCED = [
    "pretrain.horizon=0.5",
    "pretrain.seeds=1",
    "pretrain.evaluations=60",
    "pretrain.options={acroa: {reac_num: 6, iterations: 9}, grad: {starts: 2, lr: 0.05}}",
    "pretrain.budgets={grad: 4}",
    "output.figures=false",
    "output.tensorboard=false",
]
REDUCED_VALUES = {
    "arnac": [0.027833685022313592, 0.04075132807916211],
    "grad": [0.03253678025728956, 0.0473117298622578],
}


def _run(tmp_path, *extra) -> dict:
    out = tmp_path / "run"
    args = ["--config", str(ROOT / "configs" / "paper.yaml"), "--out", str(out), "--quiet"]
    assert main([*args, "--set", *REDUCED, *extra]) == 0
    return json.loads((out / "metrics.json").read_text())["controllers"]


@pytest.mark.slow
def test_the_paper_table_does_not_move(tmp_path):
    controllers = _run(tmp_path)
    for name, expected in {**PAPER, **REDUCED_VALUES}.items():
        assert controllers[name]["rmse"] == expected, name
    assert controllers["nnbc"]["rmse_std"] == NNBC_STD


@pytest.mark.slow
def test_the_eager_loop_agrees_with_the_table(tmp_path):
    """sim.compile=false: every rollout eager, the same table to 1e-10 relative."""
    controllers = _run(tmp_path, "sim.compile=false")
    for name, expected in {**PAPER, **REDUCED_VALUES}.items():
        assert controllers[name]["rmse"] == pytest.approx(expected, rel=1e-10, abs=0), name
