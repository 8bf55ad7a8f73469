"""The CLI ``python -m arnac_torch.train`` end to end: bad input, the run directory of SPEC §7,
reproducibility, checkpoints in another process, Ctrl-C.

One completed run of tests/configs/tiny.yaml (figures on) is shared by the tests of the run
directory; a second, cheaper one (no figures, no TensorBoard) by the reproducibility tests.
In-process runs go through ``train.main``; a real process is used only where the test is about
one (exit code and stderr of the entry point, SIGINT, loading a checkpoint elsewhere).
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

import arnac_torch
from arnac_torch import RBFNN, load_rbf
from arnac_torch.controllers.registry import controller_name
from arnac_torch.deploy.checkpoint import load_checkpoint
from arnac_torch.pipeline import train
from arnac_torch.pipeline.config import from_dict, load_config
from arnac_torch.pipeline.experiment import Experiment
from arnac_torch.report import tensorboard as reporting

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "configs" / "tiny.yaml"
TEST_ARM = ROOT / "tests" / "assets" / "test_arm.urdf"
CONTROLLERS = ("ctc", "pd", "nnbc", "arnac", "grad")
NO_OUTPUTS = ["--set", "output.figures=false", "--set", "output.tensorboard=false"]
PRETRAINING_OFF = ["--set", "pretrain.methods=[]"]
TIMING_KEYS = {"seconds", "timings"}


def run_main(argv: list[str]) -> tuple[int, str, str]:
    """``train.main(argv)`` in this process: (exit code, stdout, stderr).

    ``main`` installs a SIGTERM handler for its run; put the test process's back afterwards.
    """
    out, err = io.StringIO(), io.StringIO()
    previous = signal.getsignal(signal.SIGTERM)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = train.main([str(a) for a in argv])
    finally:
        signal.signal(signal.SIGTERM, previous)
    return code, out.getvalue(), err.getvalue()


def entry_point(argv: list[str]) -> list[str]:
    return [sys.executable, "-m", "arnac_torch.train", *[str(a) for a in argv]]


def subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def without_timings(value):
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


def strict_json(path: Path) -> dict:
    def reject(name):
        raise AssertionError(f"{path} holds {name}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=reject)


def is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


# == 1. bad input: exit 2, one readable line, nothing written ====================================
# (case id, YAML text of the config or None for tiny.yaml, extra CLI arguments, expected parts)
BAD_INPUT = [
    ("missing-config-file", "MISSING", [], ["config file not found", "nope.yaml"]),
    (
        "yaml-syntax-error",
        "sim:\n  T: 0.2\n dt: 0.001\n",
        [],
        ["YAML syntax error", "bad.yaml", "line 3"],
    ),
    (
        "unknown-key",
        "pretrain:\n  evaluatons: 5\n",
        [],
        ["unknown config key 'pretrain.evaluatons'", "did you mean 'pretrain.evaluations'?"],
    ),
    (
        "unknown-key-set",
        None,
        ["--set", "pretrain.evaluatons=5"],
        ["unknown config key 'pretrain.evaluatons'", "did you mean 'pretrain.evaluations'?"],
    ),
    (
        "unknown-top-level-key",
        "pretrainn:\n  seeds: 5\n",
        [],
        ["unknown config key 'pretrainn'", "did you mean 'pretrain'?"],
    ),
    (
        "unknown-robot-key",
        "robot:\n  urdff: two_link\n",
        [],
        ["unknown config key 'robot.urdff'", "did you mean 'robot.urdf'?"],
    ),
    ("old-plant-section", "plant:\n  m2: 1.5\n", [], ["unknown config key 'plant.m2'"]),
    (
        "old-mass-change-key",
        "scenario:\n  mass_change_time: 3.0\n",
        [],
        ["unknown config key 'scenario.mass_change_time'", "payload_time"],
    ),
    ("old-acroa-section", None, ["--set", "acroa.iterations=5"], ["unknown config key 'acroa'"]),
    ("unknown-top-level-key-no-match", "optimizer: adam\n", [], ["unknown config key 'optimizer'"]),
    ("wrong-type-float", "sim:\n  dt: fast\n", [], ["'sim.dt'", "must be a number", "'fast'"]),
    (
        "wrong-type-int",
        "pretrain:\n  seeds: 2.5\n",
        [],
        ["'pretrain.seeds'", "must be an integer", "2.5"],
    ),
    (
        "wrong-type-per-joint",
        "gains:\n  k: fast\n",
        [],
        ["'gains.k'", "must be a number or a list of numbers", "'fast'"],
    ),
    (
        "wrong-type-per-joint-entry",
        "robot:\n  viscous: [1, x]\n",
        [],
        ["'robot.viscous[1]'", "must be a number"],
    ),
    ("wrong-type-triple", "robot:\n  gravity: [0, -9.81]\n", [], ["'robot.gravity'", "3 numbers"]),
    ("dt-zero", "sim:\n  dt: 0\n", [], ["'sim.dt'", "> 0"]),
    ("dt-negative", "sim:\n  dt: -0.001\n", [], ["'sim.dt'", "> 0", "-0.001"]),
    ("T-below-dt", "sim:\n  T: 0.0005\n", [], ["'sim.T'", ">= sim.dt", "0.0005"]),
    ("hidden-zero", "network:\n  hidden: 0\n", [], ["'network.hidden'", ">= 1"]),
    *[
        (f"gain-{name}", f"gains:\n  {name}: {value}\n", [], [f"'gains.{name}'", "positive"])
        for name, value in [
            ("k", "[0, 40]"),
            ("lam", "[-10, 5]"),
            ("kp", "[1400, -800]"),
            ("kd", "[0, 0]"),
            ("kc", "[-60, 80]"),
            ("kt", "[15, 0]"),
        ]
    ],
    (
        "adaptation-rate-negative",
        "gains:\n  adaptation_rate: -20\n",
        [],
        ["'gains.adaptation_rate'", ">= 0"],
    ),
    (
        "box-lower-above-upper",
        "network:\n  weight_range: [5, -5]\n",
        [],
        ["'network.weight_range'", "lower bound 5.0 must be < upper bound -5.0"],
    ),
    (
        "box-empty",
        "network:\n  width_range: [1, 1]\n",
        [],
        ["'network.width_range'", "lower bound 1.0 must be < upper bound 1.0"],
    ),
    ("seeds-zero", "pretrain:\n  seeds: 0\n", [], ["'pretrain.seeds'", ">= 1"]),
    ("evaluations-zero", "pretrain:\n  evaluations: 0\n", [], ["'pretrain.evaluations'", ">= 1"]),
    (
        "unknown-optimiser",
        "pretrain:\n  methods: [acroa, lbfgs]\n",
        [],
        ["'pretrain.methods'", "'lbfgs'", "acroa, cmaes, de, grad, random"],
    ),
    (
        "unknown-optimiser-option",
        "pretrain:\n  options:\n    acroa: {iteratons: 3}\n",
        [],
        ["'pretrain.options.acroa'", "'iteratons'", "iterations"],
    ),
    (
        "unknown-trajectory",
        "trajectory:\n  kind: circle\n",
        [],
        ["'trajectory.kind'", "'circle'", "paper, auto"],
    ),
    ("payload-negative", "scenario:\n  payload_mass: -1\n", [], ["'scenario.payload_mass'"]),
    (
        "unknown-controller",
        "baselines:\n  controllers: [ctc, pid]\n",
        [],
        ["'baselines.controllers'", "'pid'", "did you mean 'pd'?", "ctc, pd, linear"],
    ),
    (
        "unknown-integrator",
        "sim:\n  integrator: rk5\n",
        [],
        ["'sim.integrator'", "'rk5'", "rk4", "euler"],
    ),
    (
        "set-without-equals",
        None,
        ["--set", "pretrain.seeds"],
        ["--set expects key=value", "'pretrain.seeds'"],
    ),
    ("set-without-key", None, ["--set", "=5"], ["--set expects key=value", "'=5'"]),
    ("set-unparsable-value", None, ["--set", "pretrain.seeds=[1,"], ["cannot parse value"]),
    ("set-into-a-value", None, ["--set", "sim.T.x=1"], ["'T' is not a section"]),
    ("set-wrong-type", None, ["--set", "pretrain.seeds=many"], ["must be an integer"]),
    ("unknown-device", None, ["--device", "tpu"], ["unknown device 'tpu'"]),
    # Settings that are valid on their own but do not fit the robot: only building it tells.
    (
        "gain-list-of-the-wrong-length",
        "gains:\n  kp: [1400, 800, 100]\n",
        [],
        [
            "config key 'gains.kp' has 3 entries but robot 'two_link' has 2 joints: "
            "give a number or a list of 2"
        ],
    ),
    (
        "amplitude-list-of-the-wrong-length",
        "scenario:\n  disturbance_amplitude: [2]\n",
        [],
        ["'scenario.disturbance_amplitude' has 1 entries", "2 joints"],
    ),
    ("unknown-robot", "robot:\n  urdf: no_such_robot\n", [], ["no_such_robot", "not found"]),
    (
        "unknown-urdf-file",
        "robot:\n  urdf: missing.urdf\n",
        [],
        ["missing.urdf", "not found"],
    ),
    ("gravity-direction", "robot:\n  gravity: [0, -9.81, 0]\n", [], ["'robot.gravity'", "-z"]),
    pytest.param(
        "robot:\n  viscous: [1, 2, 3]\n",
        [],
        ["'robot.viscous' has 3 entries but robot 'two_link' has 2 joints"],
        id="friction-list-of-the-wrong-length",
    ),
    # Optimiser options with values the optimiser refuses.
    pytest.param(
        "pretrain:\n  options:\n    acroa: {reac_num: 1}\n",
        [],
        ["'pretrain.options.acroa'", "reac_num must be >= 2"],
        id="reac-num-below-2",
    ),
    pytest.param(
        "pretrain:\n  options:\n    grad: {lr: -1}\n",
        [],
        ["'pretrain.options.grad'", "lr must be a positive number"],
        id="lr-negative",
    ),
]


def _check_refused(code: int, stderr: str, parts: list[str]) -> None:
    assert code == train.EXIT_USAGE
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: ")
    for part in parts:
        assert part in lines[0], f"{part!r} not in {lines[0]!r}"


def _never_run(config, run_dir, *, quiet=False):
    """In place of ``train.run``: build what a run builds first (its errors are bad input
    too), but never start the experiment a wrongly accepted config would run (for hours)."""
    Experiment(config)
    raise AssertionError("the bad input was accepted and the experiment started")


@pytest.mark.parametrize(
    ("text", "extra", "parts"),
    [pytest.param(*c[1:], id=c[0]) if type(c) is tuple else c for c in BAD_INPUT],
)
def test_bad_input_is_refused_and_writes_nothing(tmp_path, monkeypatch, text, extra, parts):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(train, "run", _never_run)
    if text == "MISSING":
        config = tmp_path / "nope.yaml"
    elif text is None:
        config = TINY
    else:
        config = tmp_path / "bad.yaml"
        config.write_text(text)
    before = sorted(os.listdir(tmp_path))
    out = tmp_path / "out"
    code, stdout, stderr = run_main(["--config", config, "--out", out, "--quiet", *extra])
    _check_refused(code, stderr, parts)
    assert stdout == ""
    assert not out.exists()
    assert not (tmp_path / "runs").exists()
    assert sorted(os.listdir(tmp_path)) == before


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_requested_without_cuda_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, stderr = run_main(["--config", TINY, "--out", tmp_path / "out", "--device", "cuda"])
    _check_refused(code, stderr, ["'cuda'", "CUDA is not available"])
    assert list(tmp_path.iterdir()) == []


def test_existing_out_is_refused_and_left_untouched(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("earlier results\n")
    (out / "metrics.json").write_text("{}\n")
    code, stdout, stderr = run_main(["--config", TINY, "--out", out, "--quiet"])
    _check_refused(code, stderr, [str(out), "already exists", "--overwrite"])
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt", "metrics.json"]
    assert (out / "keep.txt").read_text() == "earlier results\n"
    assert (out / "metrics.json").read_text() == "{}\n"
    assert not (tmp_path / "runs").exists()


def test_bad_input_through_the_real_entry_point(tmp_path):
    config = tmp_path / "bad.yaml"
    config.write_text("pretrain:\n  evaluatons: 5\n")
    out = tmp_path / "out"
    proc = subprocess.run(
        entry_point(["--config", config, "--out", out]),
        cwd=tmp_path,
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    _check_refused(proc.returncode, proc.stderr, ["did you mean 'pretrain.evaluations'?"])
    assert sorted(os.listdir(tmp_path)) == ["bad.yaml"]


# == 3. one complete run ==========================================================================
@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """tiny.yaml with every output on; records the networks the run saved, as objects."""
    run_dir = tmp_path_factory.mktemp("e2e") / "run"
    networks: dict[str, RBFNN] = {}
    real_save = train.save_controller

    def spy(path, controller, **kwargs):
        if getattr(controller, "rbf", None) is not None and controller.rbf.population is None:
            networks[Path(path).name] = copy.deepcopy(controller.rbf)
        return real_save(path, controller, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(train, "save_controller", spy)
        code, stdout, stderr = run_main(["--config", TINY, "--out", run_dir, "--quiet"])
    assert code == 0, stderr
    return {"dir": run_dir, "networks": networks, "stdout": stdout, "stderr": stderr}


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory):
    """tiny.yaml without figures and TensorBoard: the reference of the reproducibility tests."""
    run_dir = tmp_path_factory.mktemp("plain") / "run"
    code, _, stderr = run_main(["--config", TINY, "--out", run_dir, "--quiet", *NO_OUTPUTS])
    assert code == 0, stderr
    return run_dir


def test_run_writes_the_section_7_files(full_run):
    d = full_run["dir"]
    for name in ("config.yaml", "metrics.json", "rbf_arnac.pt", "rbf_grad.pt", "results.md"):
        assert (d / name).is_file(), name
        assert (d / name).stat().st_size > 0, name
    assert list(d.glob("tb/*/events.out.tfevents.*")), "no TensorBoard event file"
    assert not (d / train.INCOMPLETE_MARKER).exists()
    assert not [p.name for p in d.rglob("*.tmp")], "temporary files left behind"
    assert f"results in {d}" in full_run["stdout"]


SPEC_FIGURES = [
    *[f"{name}_tracking.png" for name in CONTROLLERS],  # Figs. 6, 9, 11, 13
    *[f"{name}_torque_rmse.png" for name in CONTROLLERS],  # Figs. 7, 10, 12, 14
    "approximation_error.png",  # Fig. 15
    "rmse_bars.png",
    "pretrain_convergence.png",
    "end_effector_path.png",  # the tip's path from RobotModel.end_pose
]


def test_run_writes_figures(full_run):
    figures = full_run["dir"] / "figures"
    written = sorted(p.name for p in figures.glob("*.png"))
    for name in SPEC_FIGURES:
        assert name in written, name
    for name in written:
        assert (figures / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert not (figures / "figures").exists()
    # TensorBoard holds the comparison figures as images (the per-controller ones stay files)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(full_run["dir"] / "tb" / "summary"), size_guidance={"images": 1})
    events.Reload()
    images = set(events.Tags()["images"])
    for key in reporting.TENSORBOARD_FIGURES:
        if f"{key}.png" in written:
            assert f"{reporting.FIGURE_TAG_GROUP}/{key}" in images, key
    assert images, "no figure in TensorBoard"


def test_outputs_are_readable_by_others_under_the_usual_umask(full_run):
    """Every file of the run has the mode an ordinary open() gives it (0o666 & ~umask)."""
    import stat

    mask = os.umask(0o022)
    os.umask(mask)
    files = [p for p in full_run["dir"].rglob("*") if p.is_file()]
    assert any(p.suffix == ".pt" for p in files) and any(p.suffix == ".png" for p in files)
    modes = {
        p.relative_to(full_run["dir"]).as_posix(): stat.S_IMODE(p.stat().st_mode) for p in files
    }
    assert {k: oct(v) for k, v in modes.items() if v != 0o666 & ~mask} == {}


def test_config_yaml_is_the_resolved_config(full_run):
    assert load_config(full_run["dir"] / "config.yaml") == load_config(TINY)


def test_metrics_json_has_the_documented_keys(full_run):
    m = strict_json(full_run["dir"] / "metrics.json")
    assert set(m["controllers"]) == set(CONTROLLERS)
    for name in CONTROLLERS:
        rmse = m["controllers"][name]["rmse"]
        assert len(rmse) == 2 and all(is_number(r) and r >= 0 for r in rmse), (name, rmse)
    nnbc = m["controllers"]["nnbc"]
    assert nnbc["seeds"] == [0, 1]
    assert len(nnbc["rmse_std"]) == 2 and all(is_number(s) and s >= 0 for s in nnbc["rmse_std"])
    assert set(m["pretrain"]) == {"acroa", "grad"}
    for method, budget in (("acroa", 16), ("grad", 2)):  # tiny.yaml: evaluations, budgets
        p = m["pretrain"][method]
        assert is_number(p["best_objective"]) and p["best_objective"] >= 0
        assert isinstance(p["evaluations"], int) and p["evaluations"] >= 1
        assert is_number(p["seconds"]) and p["seconds"] >= 0
        assert p["seeds"] == [1000] and p["best_seed"] == 1000  # seed + 1000 + i, one run
        assert p["budget_per_seed"] == budget
        assert p["objective_per_seed"] == [p["best_objective"]]
        assert p["evaluations_per_seed"] == [p["evaluations"]]
    assert m["pretrain"]["grad"]["backward_passes_per_seed"] == [1]  # 2 starts, budget 2
    assert m["pretrain"]["acroa"]["backward_passes_per_seed"] == [0]
    assert m["sim"] == {"T": 0.2, "dt": 0.001, "integrator": "rk4", "dtype": "float64"}
    assert m["timings"] and all(is_number(v) for v in m["timings"].values())
    assert m["robot"] == {
        "name": "two_link",
        "urdf": "two_link",
        "end_link": "tip",
        "dof": 2,
        "joint_names": ["joint1", "joint2"],
    }
    assert m["scenario"] == {
        "friction": True,
        "payload_time": 3.0,
        "payload_mass": 0.5,
        "payload_link": None,
        "disturbance_time": 6.0,
        "disturbance_amplitude": [2.0, 10.0],
        "disturbance_frequency": 10.0,
    }
    assert m["versions"] == {"arnac_torch": arnac_torch.__version__, "torch": torch.__version__}


def test_results_md_has_the_rmse_table(full_run):
    m = strict_json(full_run["dir"] / "metrics.json")
    text = (full_run["dir"] / "results.md").read_text()
    assert "RMSE" in text
    table = [line for line in text.splitlines() if line.startswith("|")]
    for title in ("CTC", "PD", "NNBC", "ARNAC", "grad"):
        assert any(title in line for line in table), title
    ctc = m["controllers"]["ctc"]["rmse"]
    assert f"{ctc[0]:.5f}" in text and f"{ctc[1]:.5f}" in text


def test_results_md_describes_the_configured_scenario(tmp_path):
    out = tmp_path / "run"
    scenario = ["--set", "scenario.payload_time=0.1", "--set", "scenario.payload_mass=2.5"]
    scenario += ["--set", "scenario.disturbance_time=null"]
    argv = ["--config", TINY, "--out", out, "--quiet", *NO_OUTPUTS, *PRETRAINING_OFF, *scenario]
    code, _, stderr = run_main(argv)
    assert code == 0, stderr
    text = (out / "results.md").read_text()
    assert "disturbance from 6 s" not in text
    assert "at 3 s" not in text and "from 3.0 s" not in text
    assert "no payload change" not in text and "no mass change" not in text
    assert "2.5 kg" in text and "0.1 s" in text
    metrics = strict_json(out / "metrics.json")
    assert metrics["pretrain"] == {}
    assert set(metrics["controllers"]) == {"ctc", "pd", "nnbc"}


def test_tensorboard_has_rmse_and_pretraining_curves(full_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    def run(name):  # one TensorBoard run per controller and pretraining method
        events = EventAccumulator(str(full_run["dir"] / "tb" / name), size_guidance={"scalars": 0})
        events.Reload()
        return events

    m = strict_json(full_run["dir"] / "metrics.json")
    for name in CONTROLLERS:
        events = run(name)
        for joint in (1, 2):
            tag = f"rmse/joint{joint}"
            assert tag in events.Tags()["scalars"], (name, tag)
            series = events.Scalars(tag)
            assert series[0].step == 0 and len(series) >= 2
            assert all(math.isfinite(s.value) for s in series)
    # the last point of the running RMSE is the final RMSE (batch mean for nnbc); steps in ms
    last = run("ctc").Scalars("rmse/joint1")[-1]
    assert last.step == round(0.2 * 1000)
    assert last.value == pytest.approx(m["controllers"]["ctc"]["rmse"][0], rel=1e-6)
    for method, tags in (("acroa", ("best", "median")), ("grad", ("best",))):
        present = run(f"pretrain_{method}").Tags()["scalars"]
        for what in tags:
            assert f"pretrain/{what}_objective" in present, (method, what)
    best = [s.value for s in run("pretrain_acroa").Scalars("pretrain/best_objective")]
    assert all(b <= a * (1 + 1e-6) for a, b in zip(best, best[1:], strict=False)), best
    assert best[-1] == pytest.approx(m["pretrain"]["acroa"]["best_objective"], rel=1e-6)


def test_tensorboard_lists_the_controllers_first_in_deployment_order(full_run):
    """TensorBoard (core plugin, data/runs) orders runs by their first event's time, then name,
    and colours them in that order from a 7-colour palette: summary first, then the
    controllers together before the optimisers' runs, so up to 6 of them never share a colour
    with each other or with summary."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    root = full_run["dir"] / "tb"
    starts = {}
    for run_dir in root.iterdir():
        events = EventAccumulator(str(run_dir))
        events.Reload()
        starts[run_dir.name] = events.FirstEventTimestamp()
    order = sorted(starts, key=lambda run: (starts[run], run))
    assert order[: 1 + len(CONTROLLERS)] == ["summary", "ctc", "pd", "nnbc", "arnac", "grad"]


def test_every_metrics_json_validates_against_the_shipped_schema(full_run, tmp_path):
    """train's and evaluate's metrics.json against arnac_torch/pipeline/metrics.schema.json
    (jsonschema, not the dataclasses that generated it); evaluate writes train's stiffness."""
    import jsonschema

    from arnac_torch.pipeline import evaluate
    from arnac_torch.pipeline.results import SCHEMA_FILE, RunMetrics

    validator = jsonschema.Draft202012Validator(json.loads(SCHEMA_FILE.read_text("utf-8")))
    trained = strict_json(full_run["dir"] / "metrics.json")
    validator.validate(trained)
    out = tmp_path / "eval"
    checkpoints = [full_run["dir"] / name for name in ("rbf_arnac.pt", "ctrl_pd.pt")]
    args = ["--config", TINY, "--checkpoint", *checkpoints, "--out", out, "--quiet", *NO_OUTPUTS]
    with contextlib.redirect_stdout(io.StringIO()):
        assert evaluate.main([str(a) for a in args]) == 0
    evaluated = strict_json(out / "metrics.json")
    validator.validate(evaluated)
    assert evaluated["stiffness"] == trained["stiffness"]  # the same config: the same plant
    assert evaluated["controllers"]["pd"]["rmse"] == trained["controllers"]["pd"]["rmse"]
    for path in (full_run["dir"], out):  # what the reports read is the file, whole
        assert RunMetrics.from_json(path).to_json() == (path / "metrics.json").read_text()


def test_results_md_is_rendered_from_metrics_json_alone(full_run):
    """The report a run writes is the one its metrics.json gives to any later reader."""
    from arnac_torch.pipeline.results import RunMetrics
    from arnac_torch.report.tables import results_markdown

    d = full_run["dir"]
    assert results_markdown(RunMetrics.from_json(d), d.name) == (d / "results.md").read_text()


# the other process loads the checkpoints and writes its outputs on the given batch
_LOAD_ELSEWHERE = """
import sys, torch, arnac_torch
x = torch.load(sys.argv[1], weights_only=True)
out = {}
for path in sys.argv[3:]:
    net = arnac_torch.load_rbf(path)
    assert isinstance(net, arnac_torch.RBFNN)
    with torch.no_grad():
        out[path] = net(x)
torch.save(out, sys.argv[2])
"""


def test_checkpoints_load_in_another_process_with_same_outputs(full_run, tmp_path):
    d, networks = full_run["dir"], full_run["networks"]
    assert set(networks) == {"rbf_arnac.pt", "rbf_grad.pt"}  # rbf_nnbc.pt: a population
    x = torch.rand(7, 10, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    x = 4 * x - 2
    torch.save(x, tmp_path / "x.pt")
    paths = [str(d / name) for name in sorted(networks)]
    script = tmp_path / "load.py"
    script.write_text(_LOAD_ELSEWHERE)
    proc = subprocess.run(
        [sys.executable, script, tmp_path / "x.pt", tmp_path / "y.pt", *paths],
        cwd=tmp_path,
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    elsewhere = torch.load(tmp_path / "y.pt", weights_only=True)
    for name, path in zip(sorted(networks), paths, strict=True):
        with torch.no_grad():
            here = networks[name](x)
        assert elsewhere[path].dtype == here.dtype == torch.float64
        assert torch.equal(elsewhere[path], here), name


def test_checkpoint_metadata_matches_the_run(full_run):
    d = full_run["dir"]
    m = strict_json(d / "metrics.json")
    for name, method in (("rbf_arnac.pt", "acroa"), ("rbf_grad.pt", "grad")):
        meta = load_checkpoint(d / name)["metadata"]
        assert meta["method"] == method
        assert meta["objective"] == m["pretrain"][method]["best_objective"]
        assert meta["seed"] in m["pretrain"][method]["seeds"]
        assert meta["seed"] == m["pretrain"][method]["best_seed"]
        assert meta["config"] == load_config(TINY).to_dict()
        assert load_checkpoint(d / name)["controller"]["name"] == controller_name(method)
        net = load_rbf(d / name)
        assert (net.inputs, net.hidden, net.outputs) == (10, 10, 2)


def test_every_row_of_a_run_loads_as_its_controller(full_run):
    """Each deployed controller has a checkpoint that load_controller rebuilds: the torques of
    its closed loop give the RMSE of metrics.json."""
    d = full_run["dir"]
    m = strict_json(d / "metrics.json")
    spec = arnac_torch.rollout_spec(d / "ctrl_ctc.pt")
    for name, row in m["controllers"].items():
        path = d / (f"ctrl_{name}.pt" if name in ("ctc", "pd") else f"rbf_{name}.pt")
        controller = arnac_torch.load_controller(path)
        network = arnac_torch.checkpoint_info(path)["network"]
        batch = (network["population"] or 1) if network else 1
        with torch.no_grad():
            rollout = arnac_torch.simulate(controller, spec, batch=batch, compile=False)
        if name in ("arnac", "grad"):  # the saved network is the best seed's
            i = row["seeds"].index(load_checkpoint(path)["metadata"]["seed"])
            expected = row["rmse_per_seed"][i]
        else:
            expected = row["rmse"]
        # the run may have taken the compiled path (equal to eager to ~1e-10), this one is eager
        assert rollout.rmse.mean(0).tolist() == pytest.approx(expected, rel=1e-9), name


def test_same_config_and_seed_give_identical_metrics(plain_run, tmp_path):
    again = tmp_path / "again"
    code, _, stderr = run_main(["--config", TINY, "--out", again, "--quiet", *NO_OUTPUTS])
    assert code == 0, stderr
    first = without_timings(strict_json(plain_run / "metrics.json"))
    second = without_timings(strict_json(again / "metrics.json"))
    assert first == second
    assert (plain_run / "config.yaml").read_text() == (again / "config.yaml").read_text()
    for name in ("rbf_arnac.pt", "rbf_grad.pt"):
        a, b = load_rbf(plain_run / name), load_rbf(again / name)
        assert torch.equal(a.to_vector(), b.to_vector()), name


def test_seed_changes_nnbc_and_default_run_dir(plain_run, tmp_path, monkeypatch):
    """--seed 1 draws nnbc seeds [1, 2]; without --out the run goes to runs/<name>-<stamp>."""
    monkeypatch.chdir(tmp_path)
    code, _, stderr = run_main(
        ["--config", TINY, "--seed", "1", "--quiet", *NO_OUTPUTS, *PRETRAINING_OFF]
    )
    assert code == 0, stderr
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert run_dir.name.startswith("tiny-")
    assert load_config(run_dir / "config.yaml").seed == 1
    base = strict_json(plain_run / "metrics.json")["controllers"]
    other = strict_json(run_dir / "metrics.json")["controllers"]
    assert base["nnbc"]["seeds"] == [0, 1]
    assert other["nnbc"]["seeds"] == [1, 2]
    assert other["nnbc"]["rmse"] != base["nnbc"]["rmse"]
    assert other["nnbc"]["rmse_std"] != base["nnbc"]["rmse_std"]
    # a draw depends on its seed only: seed 1 is the same network in both runs
    assert other["nnbc"]["rmse_per_seed"][0] == pytest.approx(
        base["nnbc"]["rmse_per_seed"][1], rel=1e-9
    )
    # the deterministic baselines do not depend on the seed
    assert other["ctc"]["rmse"] == base["ctc"]["rmse"]
    assert other["pd"]["rmse"] == base["pd"]["rmse"]
    assert set(other) == {"ctc", "pd", "nnbc"}


#: A 4-joint URDF arm (revolute, continuous, prismatic, revolute) whose per-joint settings are
#: numbers, q(0) = q_d(0) + offset, a tiny pretraining budget.
FOUR_JOINTS = {
    "name": "arm",
    "sim": {"T": 0.02},
    "robot": {"urdf": str(TEST_ARM), "end_link": "tool", "q0": None},
    "scenario": {"payload_time": 0.01, "disturbance_time": 0.015, "disturbance_amplitude": 0.5},
    "gains": {"kc": 100, "kt": 20, "kp": 50, "kd": 5, "lam": 5, "k": 5},
    "baselines": {"nnbc_seeds": 2},
    "pretrain": {
        "horizon": 0.02,
        "seeds": 1,
        "evaluations": 8,
        "budgets": {"grad": 2},
        "options": {"acroa": {"reac_num": 4, "iterations": 1}, "grad": {"starts": 2}},
    },
}


@pytest.mark.slow  # ~10 s on a loaded 2-core machine: eager rigid-body rollouts
def test_a_urdf_robot_runs_end_to_end(tmp_path):
    """Nothing in the deployment pipeline assumes two joints."""
    config = tmp_path / "arm.yaml"
    config.write_text(yaml.safe_dump(FOUR_JOINTS))
    out = tmp_path / "run"
    argv = ["--config", config, "--out", out, "--quiet", *NO_OUTPUTS, *PRETRAINING_OFF]
    code, stdout, stderr = run_main(argv)
    assert code == 0, stderr
    m = strict_json(out / "metrics.json")
    assert m["robot"] == {
        "name": "test_arm",
        "urdf": str(TEST_ARM),
        "end_link": "tool",
        "dof": 4,
        "joint_names": ["j1", "j2", "j3", "j4"],
    }
    assert set(m["controllers"]) == {"ctc", "pd", "nnbc"}
    for name in ("ctc", "pd"):
        assert m["controllers"][name]["diverged_at"] == [None]
    for name, entry in m["controllers"].items():
        if entry["rmse"] is not None:
            assert len(entry["rmse"]) == 4, name
    assert "joint 4" in (out / "results.md").read_text()
    assert f"results in {out}" in stdout


def test_a_urdf_robot_is_pretrained():
    exp = Experiment(from_dict(FOUR_JOINTS))
    assert (exp.problem.inputs, exp.problem.outputs) == (20, 4)  # ϑ has 5n entries
    x = exp.problem.sample(2, torch.Generator().manual_seed(0))
    j = exp.problem(x)
    assert j.shape == (2,) and bool(torch.isfinite(j).all())


# == 4. Ctrl-C ====================================================================================
def _default_sigint():
    # a background shell may start children with SIGINT ignored; then Python installs no
    # KeyboardInterrupt handler. Restore the default so the test sees what a terminal user sees.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_marks_the_run_incomplete(tmp_path):
    out = tmp_path / "run"
    argv = ["--config", TINY, "--out", out, "--quiet"]
    # long enough to be interrupted, and on the eager loop (T < 2 s: "auto" compiles nothing)
    argv += ["--set", "sim.T=1.9", "--set", "pretrain.evaluations=100000"]
    argv += ["--set", "pretrain.options={acroa: {reac_num: 4}, grad: {starts: 2}}"]
    proc = subprocess.Popen(
        entry_point(argv),
        cwd=tmp_path,
        env=subprocess_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
    )
    try:
        marker = out / train.INCOMPLETE_MARKER
        deadline = time.monotonic() + 90
        # started means: marker written and the experiment running (its TensorBoard file open)
        while not (marker.exists() and list(out.glob("tb/*/events.out.tfevents.*"))):
            assert proc.poll() is None, f"exited early ({proc.returncode}): {proc.stderr.read()}"
            assert time.monotonic() < deadline, "the run never started"
            time.sleep(0.05)
        assert "progress" in marker.read_text()
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        sent = time.monotonic()
        stdout, stderr = proc.communicate(timeout=30)
        assert time.monotonic() - sent < 30
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == train.EXIT_INTERRUPTED, stderr
    assert "Traceback" not in stderr
    assert "interrupted" in stderr and str(out) in stderr
    assert marker.exists()
    assert "interrupted" in marker.read_text()
    assert not (out / "metrics.json").exists()  # an interrupted run never looks complete
    assert (out / "config.yaml").is_file()
    for checkpoint in out.glob("rbf_*.pt"):
        load_rbf(checkpoint)  # any checkpoint that exists is whole
    assert not [p.name for p in out.rglob("*.tmp")], "temporary files left behind"
    assert not [p.name for p in out.glob(".rbf_*")]


def test_diverging_deployed_controllers_are_reported_not_nan(tmp_path):
    """Absurd networks diverge at once: metrics.json says when, no NaN/inf, the summary says so."""
    out = tmp_path / "div"
    code, stdout, stderr = run_main(
        [
            "--config",
            TINY,
            "--out",
            out,
            "--quiet",
            "--set",
            "output.figures=false",
            "--set",
            "output.tensorboard=false",
            "--set",
            "network.weight_range=[1e9, 2e9]",
            "--set",
            "network.width_range=[100, 200]",
        ]
    )
    assert code == 0, stderr
    metrics = json.loads((out / "metrics.json").read_text())  # strict JSON: no Infinity
    for name in ("nnbc", "arnac", "grad"):
        entry = metrics["controllers"][name]
        assert entry["rmse"] is None
        assert all(t is not None and 0 < t <= 0.2 for t in entry["diverged_at"])
    assert metrics["controllers"]["pd"]["diverged_at"] == [None]
    assert metrics["pretrain"]["acroa"]["best_objective"] is None  # J = +inf
    assert "diverged (first at t = " in stdout
    assert "nan" not in stdout.lower()
    assert "diverged" in (out / "results.md").read_text()


def test_a_tool_exits_with_its_code_after_its_exit_handlers_and_output():
    """_cli.exit_program (every ``python -m arnac_torch.<tool>``): the code, the atexit handlers
    (the JIT's compile report) and buffered output survive skipping the last collection."""
    script = (
        "import atexit, sys\n"
        "from arnac_torch._cli import exit_program\n"
        "atexit.register(lambda: print('handler ran', file=sys.stderr))\n"
        "sys.stdout.write('buffered')\n"
        "exit_program(3)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert (done.returncode, done.stdout, done.stderr.strip()) == (3, "buffered", "handler ran")


def test_the_optimiser_bar_ends_at_its_total_and_says_why_it_passed_the_budget():
    """quick.yaml's ACROA (budget 60, reac_num 10) evaluates whole populations of 10–20 rows:
    the last one starts below 60 and ends past it. The bar's total follows the count, and
    its postfix names the budget and the reason, instead of "72/60"."""
    from tqdm import tqdm

    from arnac_torch import optim

    budget, seeds = 60, [1000, 1001]
    box = (-torch.ones(3, dtype=torch.float64), torch.ones(3, dtype=torch.float64))
    with tqdm(total=budget * len(seeds), file=io.StringIO(), unit="eval") as bar:
        runs = optim.minimize_many(
            lambda x: (x**2).sum(1),
            *box,
            method="acroa",
            evaluations=budget,
            seeds=seeds,
            callbacks=train.optimiser_callbacks(bar, [None, None], budget),
            reac_num=10,
        )
        evaluated = sum(r.evaluations for r in runs)
        assert evaluated > budget * len(seeds)  # the case of the report: the budget passed
        assert bar.n == bar.total == evaluated
        assert "budget 60/seed" in bar.postfix and "whole populations" in bar.postfix
