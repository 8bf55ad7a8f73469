"""The figure set: every PNG is written, valid, and nothing leaks into pyplot's state."""

from __future__ import annotations

import dataclasses
import inspect
import math
import sys

import pytest
import torch

from arnac_torch import PD, RBFNN, AdaptiveRBF, ComputedTorque, simulate
from arnac_torch.plots import make_figures

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
T = 0.3
EVENTS = (0.1, 0.2)  # inside the short horizon, so the event markers are drawn


def _simulate(controller, **kwargs):
    if "compile" in inspect.signature(simulate).parameters:
        kwargs["compile"] = False
    return simulate(controller, T=T, **kwargs)


@pytest.fixture(scope="module")
def rollouts():
    nnbc = AdaptiveRBF(RBFNN.random(population=2, generator=torch.Generator().manual_seed(0)))
    adaptive = _simulate(nnbc, batch=2)
    return {
        "ctc": _simulate(ComputedTorque()),
        "pd": _simulate(PD()),
        "nnbc": adaptive,
        "arnac": adaptive,
    }


def _assert_png(path):
    assert path.is_file(), path
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > 10_000, (path, len(data))


def test_full_figure_set(rollouts, tmp_path):
    table = {
        "ctc": {"rmse": [0.02, 0.03]},
        "pd": {"rmse": [0.004, 0.002]},
        "nnbc": {"rmse": [1e-4, 2e-4], "rmse_std": [5e-5, 3e-4], "seeds": [0, 1, 2]},
        "arnac": {"rmse": [math.inf, 1e-4]},
    }
    history = {"acroa": [3.0, 2.0, 2.0, 0.5, 0.01], "grad": [4.0, 5.0, 1.0, 0.2]}
    paths = make_figures(
        rollouts,
        tmp_path / "run",
        pretrain_history=history,
        rmse_table=table,
        event_times=EVENTS,
    )
    expected = {f"{n}_{kind}" for n in rollouts for kind in ("tracking", "torque_rmse")}
    expected |= {"approximation_error", "rmse_bars", "pretrain_convergence", "end_effector_path"}
    assert set(paths) == expected
    for key, path in paths.items():
        assert path == tmp_path / "run" / "figures" / f"{key}.png"
        _assert_png(path)
    # Atomic writes leave no temporary files behind.
    assert sorted(p.name for p in (tmp_path / "run" / "figures").iterdir()) == sorted(
        f"{k}.png" for k in expected
    )


def test_approximation_figure_needs_estimates(rollouts, tmp_path):
    without = dataclasses.replace(rollouts["nnbc"], y_hat=None, y_true=None)
    subset = {"ctc": rollouts["ctc"], "nnbc": without, "arnac": rollouts["arnac"]}
    paths = make_figures(subset, tmp_path, event_times=None)
    assert "approximation_error" not in paths
    assert not (tmp_path / "figures" / "approximation_error.png").exists()
    # No table and no history: bars come from the rollouts, no convergence figure.
    assert "pretrain_convergence" not in paths
    _assert_png(paths["rmse_bars"])
    _assert_png(paths["end_effector_path"])


def test_diverged_rollout_is_drawn_and_flagged(rollouts, tmp_path):
    pd = rollouts["pd"]
    diverged = dataclasses.replace(
        pd,
        diverged_at=torch.tensor([0.15], dtype=pd.times.dtype),
        rmse=torch.full_like(pd.rmse, math.inf),
    )
    paths = make_figures({"pd": diverged}, tmp_path, event_times=EVENTS)
    for path in paths.values():
        _assert_png(path)


def test_no_pyplot_state_and_backend_untouched(rollouts, tmp_path):
    import matplotlib

    backend = matplotlib.rcParams._get_backend_or_none()
    make_figures({"ctc": rollouts["ctc"]}, tmp_path)
    assert matplotlib.rcParams._get_backend_or_none() == backend
    if "matplotlib.pyplot" in sys.modules:
        assert sys.modules["matplotlib.pyplot"].get_fignums() == []


def test_unrecorded_rollout_is_rejected(tmp_path):
    bare = simulate(PD(), T=0.01, record=False)
    with pytest.raises(ValueError, match="record=True"):
        make_figures({"pd": bare}, tmp_path)
    with pytest.raises(ValueError, match="file name"):
        make_figures({"../pd": bare}, tmp_path)


def test_summary_figures_without_rollouts(tmp_path):
    history = {
        "acroa": {"objective": [1.0, math.inf, 0.3, 0.1], "evaluations": [50, 100, 150, 200]},
        "grad": {"objective": [2.0, 0.5], "evaluations": [64, 128]},
    }
    table = {"ctc": {"rmse": [0.1, 0.2]}, "pd": {"rmse": [math.inf, math.inf]}}
    paths = make_figures({}, tmp_path, pretrain_history=history, rmse_table=table)
    assert set(paths) == {"pretrain_convergence", "rmse_bars"}
    for path in paths.values():
        _assert_png(path)
    with pytest.raises(ValueError, match="evaluations"):
        make_figures(
            {}, tmp_path, pretrain_history={"grad": {"objective": [1.0], "evaluations": []}}
        )
