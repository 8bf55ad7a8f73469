"""TensorBoard tags and layout for n joints, and the RMSE tables (results.md, stdout)."""

from __future__ import annotations

import math
import re

import pytest
import torch
from metrics_factory import complete
from test_plots import synthetic_rollout

from arnac_torch.report.tables import (
    STD_NOTE,
    describe_scenario,
    joint_count,
    joint_headers,
    results_markdown,
    rmse_rows,
    summary_table,
)
from arnac_torch.report.tensorboard import (
    FIGURE_TAG_GROUP,
    TB_DIR,
    TENSORBOARD_FIGURES,
    TensorBoardLog,
)

N = 7
CUSTOM_SCALARS_TAG = "custom_scalars__config__"


def _accumulator(log_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(log_dir), size_guidance={"scalars": 0, "tensors": 0, "images": 0})
    events.Reload()
    return events


def _layout(events):
    from tensorboard.plugins.custom_scalar import layout_pb2

    layout = layout_pb2.Layout()
    layout.ParseFromString(events.Tensors(CUSTOM_SCALARS_TAG)[0].tensor_proto.string_val[0])
    return layout


RUNS = {"ctc", "nnbc", "pretrain_acroa", "pretrain_acroa_run1", "pretrain_grad", "summary"}


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A run of 7 joints logged the way train.py does it, read back from the event files."""
    log_dir = tmp_path_factory.mktemp("tb")
    nnbc = synthetic_rollout(N, 3, seed=5)
    nnbc.diverged_at = torch.tensor([math.inf, 0.5, math.inf], dtype=torch.float64)
    nnbc.rmse[1] = math.inf
    rollouts = {"ctc": synthetic_rollout(N, seed=1), "nnbc": nnbc}
    tb = TensorBoardLog(log_dir, every=10, joint_names=[f"panda_joint{j + 1}" for j in range(N)])
    for name, rollout in rollouts.items():
        tb.rollout(name, rollout)
    for seed_index in range(2):
        log = tb.pretrain_callback("acroa", seed_index)
        for iteration in range(4):
            log(
                {
                    "iteration": iteration,
                    "evaluations": 50 * (iteration + 1),
                    "best_objective": 1.0 / (iteration + 1),
                    "median_objective": 2.0 / (iteration + 1),
                }
            )
    grad = tb.pretrain_callback("grad", 0)
    for step in range(3):
        grad({"iteration": step, "best_objective": 0.5, "median_objective": math.inf})
    from PIL import Image

    paths = {}
    for key in ("ctc_tracking", "rmse_bars", "pretrain_convergence"):
        paths[key] = log_dir.parent / f"{log_dir.name}_{key}.png"
        Image.new("RGB", (8, 6), "white").save(paths[key])
    logged_figures = tb.figures(paths)
    tb.text("results", "# Results\n| a | b |\n|---|---|\n| 1 | 2 |")
    tb.hparams({"seed": 0, "gains.k": [55.0] * N}, {"rmse_ctc_joint1": 0.1})
    tb.close()
    runs = {p.name: _accumulator(p) for p in (log_dir / TB_DIR).iterdir() if p.is_dir()}
    return {"dir": log_dir, "runs": runs, "rollouts": rollouts, "figures": logged_figures}


def test_one_tensorboard_run_per_controller_and_pretraining_seed(logged):
    assert set(logged["runs"]) == RUNS
    assert [p.name for p in logged["dir"].iterdir()] == [TB_DIR]  # nothing else at the top


def test_each_run_is_one_event_file(logged):
    # TensorBoard reads a run's files in name order: a second file (add_hparams opens one) can
    # sort first and put the final step before step 0.
    for run in (logged["dir"] / TB_DIR).iterdir():
        assert len(list(run.glob("events.out.tfevents.*"))) == 1, run.name


def test_every_controller_run_has_the_same_tags(logged):
    runs = logged["runs"]
    expected = {f"{g}/joint{j}" for g in ("rmse", "tracking_error", "torque") for j in range(1, 8)}
    for name in ("ctc", "nnbc"):
        assert set(runs[name].Tags()["scalars"]) == expected, name
    assert set(runs["pretrain_acroa"].Tags()["scalars"]) == {
        "pretrain/best_objective",
        "pretrain/median_objective",
    }
    # an infinite median is not logged
    assert set(runs["pretrain_grad"].Tags()["scalars"]) == {"pretrain/best_objective"}
    assert runs["summary"].Tags()["scalars"] == []


def test_steps_are_milliseconds_and_rmse_ends_at_the_final_rmse(logged):
    runs, rollouts = logged["runs"], logged["rollouts"]
    times = rollouts["ctc"].times  # dt = 10 ms, a point every 10 samples: every 100 ms
    ctc = runs["ctc"].Scalars("rmse/joint7")
    assert [s.step for s in ctc][:3] == [0, 100, 200]
    assert ctc[-1].step == round(1000 * float(times[-1]))  # the last sample is always logged
    assert ctc[-1].value == pytest.approx(float(rollouts["ctc"].rmse[0, 6]), rel=1e-6)
    nnbc = runs["nnbc"].Scalars("rmse/joint3")
    kept = rollouts["nnbc"].rmse[[0, 2], 2].mean()
    assert nnbc[-1].value == pytest.approx(float(kept), rel=1e-6)
    assert all(math.isfinite(s.value) for s in nnbc)


def test_pretraining_steps_are_objective_evaluations(logged):
    runs = logged["runs"]
    acroa = runs["pretrain_acroa"].Scalars("pretrain/best_objective")
    assert [s.step for s in acroa] == [50, 100, 150, 200]
    assert [s.value for s in acroa] == pytest.approx([1.0, 0.5, 1 / 3, 0.25])
    # Without "evaluations" in the status the step is the iteration.
    assert [s.step for s in runs["pretrain_grad"].Scalars("pretrain/best_objective")] == [0, 1, 2]


def test_custom_scalars_overlay_the_controllers_per_joint(logged):
    runs = logged["runs"]
    layout = _layout(runs["summary"])
    categories = {c.title: c for c in layout.category}
    rmse = next(c for title, c in categories.items() if title.startswith("running RMSE"))
    assert "simulated time [ms]" in rmse.title
    assert len(rmse.chart) == N
    for j, chart in enumerate(rmse.chart, start=1):
        assert chart.title.startswith(f"joint {j} (panda_joint{j})")
        (regex,) = chart.multiline.tag
        matched = {
            (run, t) for run, e in runs.items() for t in e.Tags()["scalars"] if re.search(regex, t)
        }
        assert matched == {("ctc", f"rmse/joint{j}"), ("nnbc", f"rmse/joint{j}")}, (j, matched)
    # joint1's regex must not catch joint10, joint11, ... of a bigger robot.
    assert not re.search(rmse.chart[0].multiline.tag[0], "rmse/joint10")
    pretrain = next(c for title, c in categories.items() if title.startswith("pretraining"))
    (best,) = pretrain.chart[0].multiline.tag
    matched = {
        run for run, e in runs.items() if any(re.search(best, t) for t in e.Tags()["scalars"])
    }
    assert matched == {"pretrain_acroa", "pretrain_acroa_run1", "pretrain_grad"}
    assert {c.title.split()[0] for c in layout.category} == {
        "running",
        "tracking",
        "torque",
        "pretraining,",
    }


def test_hparams_one_session_per_controller_text_and_few_images(logged):
    runs = logged["runs"]
    from tensorboard.plugins.hparams import plugin_data_pb2

    for name in ("ctc", "nnbc"):
        content = runs[name].PluginTagToContent("hparams")
        start = plugin_data_pb2.HParamsPluginData.FromString(
            content["_hparams_/session_start_info"]
        ).session_start_info
        assert start.hparams["controller"].string_value == name
        assert start.hparams["seed"].number_value == 0
        data = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"])
        assert {m.name.tag for m in data.experiment.metric_infos} == {
            f"rmse/joint{j}" for j in range(1, N + 1)
        }
    summary = runs["summary"]
    texts = set(summary.Tags()["tensors"])
    assert {"results/text_summary", "hparams/text_summary", "about/text_summary"} <= texts
    table = summary.Tensors("hparams/text_summary")[0].tensor_proto.string_val[0].decode()
    assert "| gains.k | [55.0," in table and "| rmse_ctc_joint1 | 0.1 |" in table
    images = set(summary.Tags()["images"])
    assert images == {"summary_figures/rmse_bars", "summary_figures/pretrain_convergence"}
    assert logged["figures"] == ["rmse_bars", "pretrain_convergence"]
    assert set(logged["figures"]) < set(TENSORBOARD_FIGURES)
    assert FIGURE_TAG_GROUP == "summary_figures"


def test_rollouts_of_one_run_must_share_n(tmp_path):
    with TensorBoardLog(tmp_path) as tb:
        tb.rollout("ctc", synthetic_rollout(2))
        with pytest.raises(ValueError, match="share n"):
            tb.rollout("pd", synthetic_rollout(3))
        with pytest.raises(ValueError, match="TensorBoard run name"):
            tb.rollout("a/b", synthetic_rollout(2))
        with pytest.raises(ValueError, match="reserved"):
            tb.rollout("summary", synthetic_rollout(2))


def _metrics(n: int, names=None, robot=True):
    names = names or [f"panda_joint{j + 1}" for j in range(n)]
    data = {
        "controllers": {
            "ctc": {"rmse": [0.1 + j for j in range(n)], "diverged_at": [None]},
            "nnbc": {
                "rmse": [0.01] * n,
                "rmse_std": [0.002] * n,
                "seeds": [0, 1, 2],
                "diverged_at": [None, 0.25, None],
                "rmse_per_seed": [[0.01] * n, None, [0.01] * n],
            },
            "arnac": {"rmse": None, "seeds": [1000, 1001], "diverged_at": [0.1, 0.2]},
        },
        "pretrain": {
            "acroa": {
                "best_objective": 1.5e-3,
                "evaluations": 500,
                "seconds": 2.0,
                "objective_per_seed": [1.5e-3, math.inf],
            }
        },
        "sim": {"T": 1.0, "dt": 0.001, "integrator": "rk4", "dtype": "float64"},
    }
    if robot:
        data["robot"] = {"name": "panda", "dof": n, "joint_names": names}
    return complete(data)


def _cells(line: str) -> list[str]:
    return [cell.strip() for cell in line.split("|")[1:-1]]


def test_results_markdown_has_n_joint_columns_and_explains_the_std():
    text = results_markdown(_metrics(N), "panda-test")
    table = [line for line in text.splitlines() if line.startswith("| ")]
    header = _cells(table[0])
    assert header == [
        "controller",
        *[f"joint {j} (panda_joint{j})" for j in range(1, N + 1)],
        "note",
    ]
    rows = {_cells(line)[0]: _cells(line) for line in table[1:4]}
    assert all(len(cells) == N + 2 for cells in rows.values())
    assert rows["CTC (eq. 32)"][7] == "6.10000"
    assert rows["NNBC (random init)"][1] == "0.01000 ± 0.00200"
    assert "mean ± sample std over 2 of 3 seeds" in rows["NNBC (random init)"][-1]
    assert "1 diverged (first at t = 0.250 s)" in rows["NNBC (random init)"][-1]
    assert rows["ARNAC (ACROA init)"][1:-1] == ["—"] * N  # every seed diverged: no RMSE
    assert "all 2 diverged" in rows["ARNAC (ACROA init)"][-1]
    assert "sample standard deviation" in text and STD_NOTE in text
    assert "inf (diverged)" in text  # the second ACROA seed's J
    assert "Robot: panda (7 joints)" in text


def test_summary_table_and_rows_for_two_joints():
    metrics = _metrics(2, robot=False)  # the paper's arm
    metrics.controllers["nnbc"].diverged_at = [None] * 3  # shorter notes: one table
    metrics.controllers["nnbc"].rmse_per_seed = [[0.01] * 2] * 3
    lines = summary_table(metrics).splitlines()
    assert lines[0].split() == ["controller", "RMSE", "joint", "1", "RMSE", "joint", "2", "note"]
    assert lines[2].endswith("mean ± sample std over 3 seeds")
    assert " ".join(lines[-2:]) == STD_NOTE  # wrapped to 100 columns
    rows = rmse_rows(metrics)
    assert [len(r) for r in rows] == [4, 4, 4]
    assert rows[0][1:3] == ("0.10000", "1.10000")


@pytest.mark.parametrize("n", [2, 7, 20])
def test_summary_table_fits_100_columns_for_any_number_of_joints(n):
    metrics = _metrics(n)
    text = summary_table(metrics)
    assert max(len(line) for line in text.splitlines()) <= 100
    for j in range(n):  # every joint's every value is there, once
        assert text.count(f"joint {j + 1} (panda_joint{j + 1})") == 1
        assert f"{0.1 + j:.5f}" in text
    assert text.count("0.01000 ± 0.00200") == n
    assert "NNBC (random init): mean ± sample std over 2 of 3 seeds; 1 diverged" in text
    assert "ARNAC (ACROA init): all 2 diverged" in text


def test_joint_count():
    assert joint_count(_metrics(7)) == 7
    everything_diverged = complete({"controllers": {"pd": {"rmse": None}}, "robot": {"dof": 6}})
    assert joint_count(everything_diverged) == 6
    with pytest.raises(ValueError, match="different lengths"):
        joint_count(complete({"controllers": {"pd": {"rmse": [1.0, 2.0], "rmse_std": [1.0]}}}))


def test_describe_scenario_reads_the_payload_event():
    payload = complete({"controllers": {}}).scenario
    assert describe_scenario(payload, 10.0) == (
        "friction from 0 s, +0.5 kg at the end link from 3.0 s, disturbance from 6.0 s"
    )
    assert "no payload change" in describe_scenario(payload, 3.0)  # an event at T never acts
    none = complete({"controllers": {}, "scenario": {"friction": False, "payload_time": None}})
    assert describe_scenario(none.scenario, 1.0) == "no friction, no payload change, no disturbance"


def test_joint_headers_skip_names_that_repeat_the_number():
    metrics = _metrics(2, names=["joint1", "elbow"])
    assert joint_headers(metrics) == ["joint 1", "joint 2 (elbow)"]
    header = summary_table(metrics).splitlines()[2]  # under the "RMSE (eq. 31) [rad]" title
    assert "joint 1 " in header and "(joint1)" not in header
    assert "joint 2 (elbow)" in header


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_atomic_writes_get_the_mode_of_an_ordinary_open(tmp_path, umask):
    import os
    import stat

    from arnac_torch._files import atomic_write_text, atomic_write_with

    old = os.umask(umask)
    try:
        atomic_write_text(tmp_path / "a.md", "text\n")
        atomic_write_with(tmp_path / "b.png", lambda handle: handle.write(b"\x89PNG"))
        with open(tmp_path / "plain.txt", "w") as handle:  # the reference
            handle.write("x")
    finally:
        os.umask(old)
    expected = 0o666 & ~umask
    assert stat.S_IMODE((tmp_path / "plain.txt").stat().st_mode) == expected
    for name in ("a.md", "b.png"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == expected, name
    assert (tmp_path / "a.md").read_text() == "text\n"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp left


def test_pretraining_table_drops_the_std_for_one_seed():
    from arnac_torch.report.tables import pretrain_markdown

    metrics = _metrics(2)
    assert "best J (mean ± std over seeds)" in "\n".join(pretrain_markdown(metrics))
    metrics.pretrain["acroa"].objective_per_seed = [1.5e-3]
    text = "\n".join(pretrain_markdown(metrics))
    assert "| method | best J | J per seed |" in text
    assert "±" not in text and STD_NOTE not in text


def test_results_markdown_explains_the_std_only_when_a_cell_has_one():
    metrics = _metrics(2)
    assert STD_NOTE in results_markdown(metrics, "x").split("## Pretraining")[0]
    metrics.controllers["nnbc"].rmse_std = None
    metrics.pretrain["acroa"].objective_per_seed = [1.5e-3]
    text = results_markdown(metrics, "x")
    assert STD_NOTE not in text and "A diverged seed has no RMSE" in text
