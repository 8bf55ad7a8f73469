"""Golden values: the paper's table does not move by accident.

configs/paper.yaml, seed 0: ctc, pd and nnbc exactly as the README's results table (their rows do
not depend on the pretraining budget), arnac and grad on a reduced pretraining budget (the full
one takes minutes) with values of their own. Both were written by the code of the third landing
(commit 8824ddb) and reproduced by every change since; a change of these numbers must be a
decision, made by updating this file and the README together.

The tolerance is 1e-12 relative, not 0: ``compile="auto"`` picks the eager or the compiled path by
timing, and the two agree to round-off (1 ulp in an RMSE has been seen), not bit for bit.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from arnac_torch.pipeline.train import main

ROOT = Path(__file__).resolve().parents[1]

#: The README's table (metrics.json of `python -m arnac_torch.train --config configs/paper.yaml`).
PAPER = {
    "ctc": [0.10901864560886604, 0.1428427004019244],
    "pd": [0.03004628920675118, 0.022384387271278214],
    "nnbc": [0.02845468108867518, 0.042787419584055894],
}
NNBC_STD = [0.000456048848183734, 0.0012991765874358573]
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
    "arnac": [0.027833685022313596, 0.04075132807916212],
    "grad": [0.03253678025728956, 0.04731172986225781],
}


@pytest.mark.slow
def test_the_paper_table_does_not_move(tmp_path):
    out = tmp_path / "run"
    args = ["--config", str(ROOT / "configs" / "paper.yaml"), "--out", str(out), "--quiet"]
    assert main([*args, "--set", *REDUCED]) == 0
    controllers = json.loads((out / "metrics.json").read_text())["controllers"]
    for name, expected in {**PAPER, **REDUCED_VALUES}.items():
        assert controllers[name]["rmse"] == pytest.approx(expected, rel=1e-12, abs=0), name
    assert controllers["nnbc"]["rmse_std"] == pytest.approx(NNBC_STD, rel=1e-9, abs=0)
