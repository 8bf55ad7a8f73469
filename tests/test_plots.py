"""The figure set for any number of joints, on synthetic rollouts (no simulation needed).

Each test inspects the matplotlib Figure objects (``build_figures``) or the PNG files
(``make_figures``): panel counts per joint, unique panel labels, seed names in legends, the
clipped torque axis, the seed band, the convergence axes and the end-effector panels.
"""

from __future__ import annotations

import dataclasses
import io
import math
import multiprocessing
import re
import signal
import sys

import numpy as np
import pytest
import torch
from matplotlib.collections import PolyCollection
from metrics_factory import table as controllers_table

from arnac_torch.report._plot_base import panel_label
from arnac_torch.report.end_effector import planar_axes
from arnac_torch.report.figures import build_figures, make_figures
from arnac_torch.sim.simulation import Rollout

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
DT = 0.01
SAMPLES = 121  # t = 0 .. 1.2 s
EVENTS = (0.4, 0.8)  # inside the horizon, so the event markers are drawn
SPIKE = 500.0  # the torque at t = 0, far above the rest


def synthetic_rollout(
    n: int, batch: int = 1, *, spread: float = 0.05, adaptive: bool = False, seed: int = 0
) -> Rollout:
    """A recorded rollout of random but plausible data: ``q, tau, error [B, S, n]``."""
    g = torch.Generator().manual_seed(seed)
    times = torch.arange(SAMPLES, dtype=torch.float64) * DT
    phase = torch.arange(n, dtype=torch.float64)
    t = times[:, None]
    q_d = 0.5 * torch.sin(t + phase)
    reference = torch.stack((q_d, 0.5 * torch.cos(t + phase), -q_d), dim=1)[None]  # [1, S, 3, n]
    common = 0.1 * torch.exp(-3 * t) * torch.cos(5 * t + phase)  # the shared error shape
    noise = spread * torch.randn(batch, 1, n, generator=g, dtype=torch.float64)
    error = common[None] * (1 + noise) + 1e-3 * torch.randn(
        batch, SAMPLES, n, generator=g, dtype=torch.float64
    )
    q = reference[:, :, 0] - error
    tau = 20 * torch.sin(3 * t + phase)[None].repeat(batch, 1, 1)
    tau = tau + torch.randn(batch, SAMPLES, n, generator=g, dtype=torch.float64)
    tau[:, 0] = SPIKE
    rollout = Rollout(
        times=times,
        rmse=error.square().mean(1).sqrt(),
        objective=0.5 * error.square().sum(-1).mean(1),
        diverged_at=torch.full((batch,), math.inf, dtype=torch.float64),
        reference=reference.expand(batch, -1, -1, -1),
        q=q,
        qd=torch.zeros_like(q),
        tau=tau,
        error=error,
    )
    if adaptive:
        rollout.y_true = tau + 5.0
        rollout.y_hat = tau + 5.0 * torch.rand(batch, SAMPLES, n, generator=g, dtype=torch.float64)
    return rollout


def rollout_set(n: int) -> dict[str, Rollout]:
    return {
        "ctc": synthetic_rollout(n, seed=1),
        "pd": synthetic_rollout(n, seed=2),
        "nnbc": synthetic_rollout(n, 3, adaptive=True, seed=3),
        "arnac": synthetic_rollout(n, 3, adaptive=True, seed=4),
    }


SEEDS = {"nnbc": [0, 1, 2], "arnac": [1000, 1001, 1002]}
SAVED = {"arnac": 1001}


def pretrain_history():
    def seed_record(seed, scale):
        evaluations = [10 * (k + 1) for k in range(6)]
        best = [scale * 0.5**k for k in range(6)]
        return {
            "seed": seed,
            "evaluations": evaluations,
            "best": best,
            "seconds": [0.1 * k for k in range(6)],
        }

    return {
        "acroa": [seed_record(1000, 1.0), seed_record(1001, 0.8), seed_record(1002, 1.2)],
        "grad": {"evaluations": [4, 8, 12], "objective": [2.0, 3.0, 0.5], "seconds": [1, 2, 3]},
    }


def planar_end(q: torch.Tensor) -> torch.Tensor:
    """A planar 'arm' in the x–z plane at y = 0.3 (like the two-link URDF arm)."""
    angle = q.cumsum(-1)
    x = torch.cos(angle).sum(-1)
    z = torch.sin(angle).sum(-1)
    return torch.stack((x, torch.full_like(x, 0.3), z), dim=-1)


def spatial_end(q: torch.Tensor) -> torch.Tensor:
    return torch.stack((q.sum(-1), torch.sin(q).sum(-1), torch.cos(q[..., 0]) * q[..., -1]), -1)


def axes_of(fig):
    return [ax for ax in fig.axes if ax.get_visible()]


def texts_of(fig) -> list[str]:
    """Every visible string of a figure: titles, suptitle, legends, annotations."""
    out = [t.get_text() for t in fig.texts]
    if fig._suptitle is not None:
        out.append(fig._suptitle.get_text())
    for legend in fig.legends:
        out += [t.get_text() for t in legend.get_texts()]
    for ax in fig.axes:
        out += [ax.get_title(), ax.get_xlabel(), ax.get_ylabel()]
        out += [t.get_text() for t in ax.texts]
        if ax.get_legend() is not None:
            out += [t.get_text() for t in ax.get_legend().get_texts()]
    return out


def legend_texts(fig) -> list[str]:
    out = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
    for ax in fig.axes:
        if ax.get_legend() is not None:
            out += [t.get_text() for t in ax.get_legend().get_texts()]
    return out


def panel_labels(fig) -> list[str]:
    labels = []
    for ax in axes_of(fig):
        match = re.match(r"^\(([a-z]+)\) ", ax.get_title())
        assert match, f"panel without a label: {ax.get_title()!r}"
        labels.append(match.group(1))
    return labels


def _assert_png(path):
    assert path.is_file(), path
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > 10_000, (path, len(data))


@pytest.mark.parametrize("n", [2, 7])
def test_full_figure_set_is_written(n, tmp_path):
    # Rendering is the slow part (about a second per 14-panel figure): one plain and one
    # adaptive controller cover every kind of figure for n = 2, the adaptive one for n = 7
    # (with the projected end-effector layout; the convergence plot does not depend on n).
    keep = ("pd", "arnac") if n == 2 else ("arnac",)
    rollouts = {name: r for name, r in rollout_set(n).items() if name in keep}
    paths = make_figures(
        rollouts,
        tmp_path / "run",
        pretrain_history=pretrain_history() if n == 2 else None,
        event_times=EVENTS,
        end_positions=planar_end if n == 2 else spatial_end,
        seeds=SEEDS,
        saved_seed=SAVED,
    )
    expected = {f"{m}_{kind}" for m in rollouts for kind in ("tracking", "torque_rmse")}
    expected |= {"approximation_error", "rmse_bars", "end_effector_path"}
    if n == 2:
        expected.add("pretrain_convergence")
    assert set(paths) == expected
    for key, path in paths.items():
        assert path == tmp_path / "run" / "figures" / f"{key}.png"
        _assert_png(path)
    # Atomic writes leave no temporary files behind.
    assert sorted(p.name for p in (tmp_path / "run" / "figures").iterdir()) == sorted(
        f"{k}.png" for k in expected
    )


@pytest.fixture
def forking(monkeypatch):
    """Fork even where figure_workers() would not (one CPU); Linux only."""
    from arnac_torch.report import figures

    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("no fork on this platform")
    monkeypatch.setattr(figures, "figure_workers", lambda: 2)
    return figures


def test_figures_drawn_in_processes_equal_those_drawn_here(tmp_path, forking):
    """Figures drawn in two forked processes: byte for byte the files of one process."""
    rollouts = {name: r for name, r in rollout_set(2).items() if name in ("pd", "arnac")}
    kwargs = dict(event_times=EVENTS, end_positions=planar_end, seeds=SEEDS, saved_seed=SAVED)
    here = make_figures(rollouts, tmp_path / "here", workers=1, **kwargs)
    job = forking.start_figures(rollouts, tmp_path / "forked", processes=2, **kwargs)
    assert job.pool is not None  # drawing elsewhere while this process goes on
    forked = job.result()
    assert list(forked) == list(here)  # the same keys, in the same order
    for key, path in here.items():
        assert forked[key].read_bytes() == path.read_bytes(), key
    assert make_figures(rollouts, tmp_path / "pool", workers=2, **kwargs).keys() == here.keys()


def test_figures_started_early_and_drawn_later_make_the_whole_set(tmp_path, forking):
    """What train does: one controller's figures started in a background process as soon as it
    has run (start_figures), the rest at the end (make_figures(skip=...)): the same files as one
    make_figures of everything."""
    from arnac_torch.report.figures import controller_figures, start_figures

    rollouts = {name: r for name, r in rollout_set(2).items() if name in ("pd", "arnac")}
    kwargs = dict(event_times=EVENTS, end_positions=planar_end, seeds=SEEDS)
    whole = make_figures(rollouts, tmp_path / "whole", workers=1, saved_seed=SAVED, **kwargs)
    early = start_figures(
        {"pd": rollouts["pd"]},
        tmp_path / "split",
        processes=1,
        keys=controller_figures("pd"),
        **kwargs,
    )
    assert early.keys == controller_figures("pd")
    rest = make_figures(rollouts, tmp_path / "split", skip=early.keys, saved_seed=SAVED, **kwargs)
    split = {**early.result(), **rest}
    assert set(split) == set(whole)
    for key, path in whole.items():
        assert split[key].read_bytes() == path.read_bytes(), key


def test_a_figure_that_fails_in_a_worker_raises_its_own_error(tmp_path, monkeypatch, forking):
    def broken(*args):
        raise RuntimeError("cannot draw this one")

    monkeypatch.setattr(forking, "_rmse_bars_figure", broken)
    job = forking.start_figures(rollout_set(2), tmp_path, processes=2)
    for _ in range(2):  # and again on a second call, not a CancelledError
        with pytest.raises(RuntimeError, match="cannot draw this one"):
            job.result()
    assert job.pool is None


def test_no_fork_once_cuda_is_initialised(monkeypatch):
    """A forked child cannot use CUDA (and a rollout may live on the GPU): draw here."""
    from arnac_torch.report import figures

    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: True)
    assert figures.figure_workers() == 1


def test_a_figure_worker_leaves_ctrl_c_to_the_run_and_draws_on_one_thread():
    from arnac_torch.report import figures

    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    threads = torch.get_num_threads()
    try:
        figures._install_plan([("key", lambda: None)])
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
        assert torch.get_num_threads() == 1 and figures._PLAN[0][0] == "key"
    finally:
        signal.signal(signal.SIGINT, handlers[0])
        signal.signal(signal.SIGTERM, handlers[1])
        torch.set_num_threads(threads)
        figures._PLAN = []


@pytest.fixture(scope="module")
def figures_by_n():
    """Every figure (not rendered) for n = 2 and n = 7, built once for the tests below."""
    return {
        n: build_figures(
            rollout_set(n),
            pretrain_history=pretrain_history(),
            event_times=EVENTS,
            end_positions=spatial_end,
            seeds=SEEDS,
            saved_seed=SAVED,
        )
        for n in (2, 7)
    }


def test_one_panel_per_joint_for_seven_joints(figures_by_n):
    figures = figures_by_n[7]
    for name in ("ctc", "pd", "nnbc", "arnac"):
        assert len(axes_of(figures[f"{name}_tracking"])) == 2 * 7  # position + error per joint
        assert len(axes_of(figures[f"{name}_torque_rmse"])) == 2 * 7  # torque + RMSE per joint
    assert len(axes_of(figures["approximation_error"])) == 7
    titles = [ax.get_title() for ax in axes_of(figures["arnac_tracking"])]
    for j in range(1, 8):
        assert sum(f"joint {j}:" in t for t in titles) == 2, (j, titles)
    # At most 4 columns: 7 joints -> two rows of joint blocks.
    columns = {round(ax.get_position().x0, 3) for ax in axes_of(figures["ctc_tracking"])}
    assert len(columns) == 4
    bars = figures["rmse_bars"].axes[0]
    assert [t.get_text() for t in bars.get_xticklabels()] == [f"joint {j}" for j in range(1, 8)]
    assert len(bars.patches) == 4 * 7  # one bar per controller and joint


@pytest.mark.parametrize("n", [2, 7])
def test_panel_labels_are_unique_in_every_figure(n, figures_by_n):
    figures = figures_by_n[n]
    assert len(figures) == 4 * 2 + 4
    for key, fig in figures.items():
        if key == "rmse_bars":  # a single panel
            continue
        labels = panel_labels(fig)
        assert len(labels) == len(set(labels)) == len(axes_of(fig)), (key, labels)
        expected = [panel_label(i)[1:-1] for i in range(len(labels))]
        assert sorted(labels, key=lambda x: (len(x), x)) == expected, (key, labels)


def test_panel_label_sequence():
    assert [panel_label(i) for i in (0, 1, 25, 26, 27)] == ["(a)", "(b)", "(z)", "(aa)", "(ab)"]


def test_seeds_are_named_by_value_and_the_saved_one_is_shown(figures_by_n):
    figures = figures_by_n[2]
    tracking = figures["arnac_tracking"]
    legend = legend_texts(tracking)
    assert any("seed 1001" in t and "saved checkpoint" in t for t in legend), legend
    assert "seeds 1000–1002" in tracking._suptitle.get_text()
    assert "its checkpoint was saved" in tracking._suptitle.get_text()
    assert any("seed 0" in t for t in legend_texts(figures["nnbc_tracking"]))
    for fig in figures.values():
        assert not any("element" in t for t in texts_of(fig)), texts_of(fig)
    convergence = legend_texts(figures["pretrain_convergence"])
    assert any("seeds 1000–1002" in t for t in convergence), convergence
    assert any("seed 1001 (saved checkpoint)" in t for t in convergence), convergence
    # Without seed values the elements are runs, never "elements".
    unnamed = legend_texts(build_figures(rollout_set(2), keys=["nnbc_tracking"])["nnbc_tracking"])
    assert any("run 1 of 3" in t for t in unnamed), unnamed


def test_bad_seed_mappings_are_rejected(tmp_path):
    rollouts = rollout_set(2)
    with pytest.raises(ValueError, match="3 batch elements"):
        make_figures(rollouts, tmp_path, seeds={"nnbc": [0, 1]})
    with pytest.raises(ValueError, match="not one of"):
        make_figures(rollouts, tmp_path, seeds=SEEDS, saved_seed={"arnac": 7})
    assert not (tmp_path / "figures").exists() or not any((tmp_path / "figures").iterdir())


def test_torque_axis_is_not_stretched_by_the_initial_spike():
    fig = build_figures({"pd": synthetic_rollout(2)}, keys=["pd_torque_rmse"])["pd_torque_rmse"]
    torque_axes = [ax for ax in fig.axes if "control torque" in ax.get_title()]
    assert len(torque_axes) == 2
    for ax in torque_axes:
        bottom, top = ax.get_ylim()
        assert top < SPIKE / 5, (bottom, top)  # the rest (|τ| ≈ 20) fills the axes
        assert bottom < -15 and top > 15  # ... and is not cut
        notes = [t.get_text() for t in ax.texts]
        assert any("off scale" in t and f"{SPIKE:g}" in t and "t = 0 s" in t for t in notes)
    # Without a spike nothing is clipped and nothing is noted.
    calm = synthetic_rollout(2)
    calm.tau[:, 0] = calm.tau[:, 1]
    fig = build_figures({"pd": calm}, keys=["pd_torque_rmse"])["pd_torque_rmse"]
    assert not any("off scale" in t for t in texts_of(fig))


def test_the_torque_figure_draws_the_plants_limits():
    """±limit lines on each limited joint (plant.torque_limits, from metrics.json's ``plant``);
    a limit far above the joint's torques is said in the panel instead of squashing the axis."""
    rollout = synthetic_rollout(2)
    rollout.tau[:, 0] = rollout.tau[:, 1]  # no spike: |τ| ≈ 20 N·m on both joints
    table = controllers_table(
        {"pd": {"rmse": [0.1, 0.1], "plant": {"torque_limits": [25.0, None]}}}
    )
    fig = build_figures({"pd": rollout}, rmse_table=table, keys=["pd_torque_rmse"])
    first, second = [a for a in fig["pd_torque_rmse"].axes if "control torque" in a.get_title()]
    levels = sorted(line.get_ydata()[0] for line in first.lines if line.get_label() != "_child0")
    assert 25.0 in levels and -25.0 in levels
    assert not any(abs(line.get_ydata()[0]) == 25.0 for line in second.lines[1:])
    far = controllers_table({"pd": {"rmse": [0.1, 0.1], "plant": {"torque_limits": [1e4, 1e4]}}})
    fig = build_figures({"pd": rollout}, rmse_table=far, keys=["pd_torque_rmse"])
    assert any("limit ±10000 N·m (off the axis)" in t for t in texts_of(fig["pd_torque_rmse"]))


def test_seed_band_is_drawn_when_visible_and_explained_when_not():
    wide = build_figures({"nnbc": synthetic_rollout(2, 3, spread=0.5)}, seeds={"nnbc": [0, 1, 2]})
    fig = wide["nnbc_tracking"]
    error_axes = [ax for ax in fig.axes if "tracking error" in ax.get_title()]
    assert all(any(isinstance(c, PolyCollection) for c in ax.collections) for ax in error_axes)
    assert any("range over seeds 0–2" in t for t in legend_texts(fig))

    narrow = synthetic_rollout(2, 3, spread=0.0)
    offsets = 1e-9 * torch.arange(3.0, dtype=torch.float64)[:, None, None]
    narrow.error = narrow.error[:1].expand_as(narrow.error) + offsets
    fig = build_figures({"nnbc": narrow}, seeds={"nnbc": [0, 1, 2]})["nnbc_tracking"]
    assert not any(isinstance(c, PolyCollection) for ax in fig.axes for c in ax.collections)
    assert not any("range" in t for t in legend_texts(fig))
    assert "too narrow to draw" in fig._suptitle.get_text()


def test_convergence_against_evaluations_and_seconds():
    fig = build_figures({}, pretrain_history=pretrain_history())["pretrain_convergence"]
    ax_eval, ax_time = fig.axes
    assert "objective evaluations" in ax_eval.get_xlabel()
    assert "seconds" in ax_time.get_xlabel()
    assert ax_eval.get_yscale() == "log"
    # The ACROA mean of best-so-far over 3 seeds, with a min–max band; x = evaluations.
    mean = next(line for line in ax_eval.lines if "ACROA: mean" in line.get_label())
    assert list(mean.get_xdata())[:2] == [10, 20]
    assert mean.get_ydata()[0] == pytest.approx((1.0 + 0.8 + 1.2) / 3)
    assert any(isinstance(c, PolyCollection) for c in ax_eval.collections)
    grad = next(line for line in ax_eval.lines if "gradient" in line.get_label())
    assert list(grad.get_ydata()) == [2.0, 2.0, 0.5]  # best so far, not the raw J
    # The old format (a plain list of J per iteration) still draws, against the record index.
    fig = build_figures({}, pretrain_history={"acroa": [3.0, 2.0, 0.5]})["pretrain_convergence"]
    assert len(fig.axes) == 1 and "record index" in fig.axes[0].get_xlabel()
    with pytest.raises(ValueError, match="'seconds' has 1 entries"):
        build_figures({}, pretrain_history={"grad": {"best": [1.0, 0.5], "seconds": [1.0]}})


def test_end_effector_figure_needs_the_callable_and_finds_the_plane(tmp_path):
    """One small path panel per controller on shared axes (no pile of overlapping curves),
    in the plane of a planar motion or, else, the widest projection; then the error."""
    rollouts = rollout_set(2)
    assert build_figures(rollouts, keys=["end_effector_path"]) == {}
    planar = build_figures(rollouts, end_positions=planar_end, keys=["end_effector_path"])
    planar = planar["end_effector_path"]
    *paths, error = planar.axes
    assert len(paths) == len(rollouts)  # one panel per controller
    titles = [ax.get_title() for ax in paths]
    for title, name in zip(titles, ("CTC", "PD", "NNBC", "ARNAC"), strict=True):
        assert name in title, (name, title)
    for ax in paths:  # the controller's own path and the desired one, nothing else
        drawn = [line for line in ax.lines if line.get_label() != "start"]
        assert [line.get_label() for line in drawn] == ["desired path", "_path"]
        assert ax.get_shared_x_axes().joined(ax, paths[0])
        assert "RMS ‖p − p_d‖" in ax.get_title()
    assert paths[0].get_ylabel() == "z [m]" and paths[-1].get_xlabel() == "x [m]"
    assert "y = 0.3 m" in planar._suptitle.get_text()
    assert "tracking error" in error.get_title()
    spatial = build_figures(rollouts, end_positions=spatial_end, keys=["end_effector_path"])
    spatial = spatial["end_effector_path"]
    assert len(spatial.axes) == len(rollouts) + 1
    assert "projected on" in spatial._suptitle.get_text()
    with pytest.raises(ValueError, match="must return"):
        make_figures(rollouts, tmp_path / "bad", end_positions=lambda q: q)
    assert not list((tmp_path / "bad").rglob("*.png"))


def test_planar_axes():
    t = torch.linspace(0, 1, 50, dtype=torch.float64)
    xz = torch.stack((t, torch.zeros_like(t) + 2.0, t**2), -1).numpy()
    assert planar_axes(xz) == (0, 2)
    assert planar_axes(torch.stack((t, t**2, t**3), -1).numpy()) is None


def test_rmse_bars_from_a_table_with_a_diverged_controller():
    table = {
        "ctc": {"rmse": [0.02] * 7},
        "nnbc": {"rmse": [1e-3] * 7, "rmse_std": [2e-4] * 7, "seeds": [0, 1, 2]},
        "arnac": {"rmse": None, "seeds": [1000, 1001]},  # every seed diverged
    }
    fig = build_figures({}, rmse_table=controllers_table(table))["rmse_bars"]
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.texts].count("diverged") == 7
    assert any("mean ± sample std over 3 seeds" in t for t in legend_texts(fig))
    with pytest.raises(ValueError, match="another row"):
        rows = controllers_table({"a": {"rmse": [1.0, 2.0]}, "b": {"rmse": [1.0]}})
        build_figures({}, rmse_table=rows)


@pytest.mark.parametrize("n", [2, 7])
def test_rmse_bars_say_1_seed_and_label_every_bar(n):
    table = {
        "ctc": {"rmse": [0.02 + 0.001 * j for j in range(n)]},
        "pd": {"rmse": [0.03] * n},
        "nnbc": {"rmse": [1e-2] * n, "rmse_std": [2e-4] * n, "seeds": [0, 1, 2]},
        "arnac": {"rmse": [9e-3] * n, "rmse_std": None, "seeds": [1000]},
        "grad": {"rmse": [8e-3] * n, "rmse_std": None, "rmse_per_seed": [[8e-3] * n]},
    }
    fig = build_figures({}, rmse_table=controllers_table(table))["rmse_bars"]
    legend = legend_texts(fig)
    assert "ARNAC (1 seed)" in legend and "grad-pretrained (1 seed)" in legend
    assert "NNBC (mean ± sample std over 3 seeds)" in legend and "CTC" in legend
    assert not any("1 seeds" in t or ("1 seed" in t and "±" in t) for t in texts_of(fig))
    labels = [t.get_text().split("\n")[0] for t in fig.axes[0].texts]
    assert len(labels) == 5 * n  # a value on every bar, for any number of joints
    assert labels.count("0.009") == n and f"{0.02 + 0.001 * (n - 1):.3g}" in labels
    # the labels stay inside the axes
    fig.canvas.draw()
    box = fig.axes[0].get_window_extent()
    renderer = fig.canvas.get_renderer()
    for text in fig.axes[0].texts:
        assert text.get_window_extent(renderer).y1 <= box.y1 + 1, text.get_text()


def test_diverged_seed_is_flagged_by_its_seed():
    rollout = synthetic_rollout(3, 3, adaptive=True)
    rollout = dataclasses.replace(
        rollout,
        diverged_at=torch.tensor([math.inf, 0.5, math.inf], dtype=torch.float64),
        rmse=torch.where(torch.tensor([False, True, False])[:, None], math.inf, rollout.rmse),
    )
    figures = build_figures({"nnbc": rollout}, seeds={"nnbc": [5, 6, 7]}, keys=["nnbc_tracking"])
    title = figures["nnbc_tracking"]._suptitle.get_text()
    assert "1 of 3 DIVERGED (first: seed 6 at t = 0.5 s)" in title
    assert "seed 5 of seeds 5–7 shown" in title  # the first seed that did not diverge
    # Shown on purpose, the diverged seed's samples from t = 0.5 s on are gaps (NaN).
    fig = build_figures(
        {"nnbc": rollout},
        seeds={"nnbc": [5, 6, 7]},
        saved_seed={"nnbc": 6},
        keys=["nnbc_tracking"],
    )
    actual = fig["nnbc_tracking"].axes[0].lines[1]
    assert "seed 6" in actual.get_label()
    after = rollout.times.numpy() >= 0.5
    assert np.isnan(actual.get_ydata()[after]).all()
    assert np.isfinite(actual.get_ydata()[~after]).all()
    fig["nnbc_tracking"].canvas.draw()  # renders with the gaps


def test_no_pyplot_state_and_backend_untouched():
    import matplotlib

    backend = matplotlib.rcParams._get_backend_or_none()
    fig = build_figures({"ctc": synthetic_rollout(2)}, keys=["ctc_tracking"])["ctc_tracking"]
    fig.savefig(io.BytesIO(), format="png")
    assert matplotlib.rcParams._get_backend_or_none() == backend
    if "matplotlib.pyplot" in sys.modules:
        assert sys.modules["matplotlib.pyplot"].get_fignums() == []


def test_bad_rollouts_are_rejected(tmp_path):
    bare = dataclasses.replace(synthetic_rollout(2), q=None)
    with pytest.raises(ValueError, match="record=True"):
        make_figures({"pd": bare}, tmp_path)
    with pytest.raises(ValueError, match="file name"):
        make_figures({"../pd": synthetic_rollout(2)}, tmp_path)
    with pytest.raises(ValueError, match="different numbers of joints"):
        make_figures({"pd": synthetic_rollout(2), "ctc": synthetic_rollout(3)}, tmp_path)
    with pytest.raises(ValueError, match="joint_names"):
        make_figures({"pd": synthetic_rollout(2)}, tmp_path, joint_names=["a"])


def test_joint_names_enter_the_titles():
    fig = build_figures(
        {"pd": synthetic_rollout(2)}, joint_names=["shoulder", "elbow"], keys=["pd_tracking"]
    )
    titles = [ax.get_title() for ax in fig["pd_tracking"].axes]
    assert titles[0] == "(a) joint 1 (shoulder): position"
    assert any("joint 2 (elbow)" in t for t in titles)


@dataclasses.dataclass
class _History:  # the shape of arnac_torch.optim's History: one object per optimiser seed
    evaluations: list
    best: list
    median: list
    seconds: list


def test_history_objects_per_seed_are_accepted():
    runs = [
        _History([8, 16, 24], [1.0, 0.5, 0.4], [2.0, 1.0, 0.9], [0.5, 1.0, 1.5]),
        _History([8, 16, 24], [0.9, 0.9, 0.2], [2.0, 1.0, 0.9], [0.4, 0.9, 1.4]),
    ]
    fig = build_figures({}, pretrain_history={"grad": runs}, seeds={"grad": [2000, 2001]})
    ax_eval, ax_time = fig["pretrain_convergence"].axes
    mean = next(line for line in ax_eval.lines if "mean over seeds 2000, 2001" in line.get_label())
    assert list(mean.get_xdata()) == [8, 16, 24]
    assert list(mean.get_ydata()) == pytest.approx([0.95, 0.7, 0.3])
    assert "seconds" in ax_time.get_xlabel()


def test_joint_names_that_repeat_the_number_are_not_repeated():
    fig = build_figures(
        {"pd": synthetic_rollout(2)}, joint_names=["joint1", "joint2"], keys=["pd_tracking"]
    )
    assert fig["pd_tracking"].axes[0].get_title() == "(a) joint 1: position"


def test_approximation_legend_in_controller_order_smallest_error_on_top():
    rollouts = {}
    for k, (name, scale) in enumerate((("grad", 1.0), ("nnbc", 5.0), ("arnac", 0.2))):
        r = synthetic_rollout(2, adaptive=True, seed=k)
        y_hat = r.y_true - scale * (r.y_true - r.y_hat)  # the error y - ŷ scaled
        rollouts[name] = dataclasses.replace(r, y_hat=y_hat)
    fig = build_figures(rollouts, keys=["approximation_error"])["approximation_error"]
    assert legend_texts(fig)[:3] == ["NNBC", "ARNAC", "grad-pretrained"]
    lines = {line.get_label(): line.get_zorder() for line in fig.axes[0].lines}
    assert lines["ARNAC"] > lines["grad-pretrained"] > lines["NNBC"]
