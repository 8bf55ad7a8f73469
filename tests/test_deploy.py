"""A trained controller leaves the package: the registry, v2 checkpoints, the AOTInductor export.

- the registry: every name maps to one builder and the law it names; frozen laws never change
  Ŵ; pd_matched has K_p = KΛ, K_d = K; a user's controller registers in one call;
- ``load_controller`` rebuilds every registered controller (two_link and the Panda) with the
  deployed torques; version-1 files still load;
- the ``.pt2`` package's ``step`` drives a 10-s closed loop of the package's plant equal to the
  eager law; the C++ example is bit-identical to the package loaded in Python;
- the export command's bad inputs, each one line and exit 2.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from test_ablation import random_states  # q, qd, reference [B, 3, n]

from arnac_torch import (
    GAINS,
    PD,
    AdaptiveRBF,
    ComputedTorque,
    Gains,
    TwoLinkArm,
    checkpoint_info,
    load_controller,
    load_rbf,
    make_controller,
    registry,
    save_controller,
)
from arnac_torch.deploy.checkpoint import CheckpointError
from arnac_torch.pipeline.experiment import Experiment, load
from arnac_torch.sim.simulation import rk4_step, time_series

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "configs" / "tiny.yaml"
PANDA = ROOT / "configs" / "panda.yaml"
D64 = torch.float64
METHODS = ("acroa", "grad")
LAWS = {
    "ctc": ComputedTorque,
    "pd": PD,
    "pd_matched": PD,
    **{n: AdaptiveRBF for n in ("linear", "robust", "nnbc", "nnbc_frozen")},
    **{n: AdaptiveRBF for n in ("arnac", "arnac_frozen", "grad", "grad_frozen")},
}


def experiment(config: Path, *overrides: str) -> Experiment:
    return Experiment(load(config, list(overrides)))


def deployed(exp: Experiment, name: str):
    """The controller ``name`` as a run deploys it (one random network for the adaptive ones)."""
    network = exp.random_networks([7]) if exp.entry(name).network else None
    if network is not None:
        network = exp.problem.network(network.to_vector()[0])  # one network, no population
    return exp.controller(name, network)


# -- the registry ---------------------------------------------------------------------------------
def test_every_name_maps_to_one_builder_and_its_law():
    names = registry.names(METHODS)
    assert len(names) == len(set(names))
    assert set(names) == set(LAWS)
    exp = experiment(TINY)
    for name in names:
        entry = registry.lookup(name, METHODS)
        assert entry.name == name
        assert type(deployed(exp, name)) is LAWS[name], name
    # any optimiser's controller and its frozen twin are valid when the method runs
    entry = registry.lookup("cmaes_frozen", ("cmaes",))
    assert entry.variant.frozen and entry.method == "cmaes" and entry.network == "pretrained"
    with pytest.raises(ValueError, match=r"unknown controller 'lqr'; valid: ctc, pd, linear"):
        registry.lookup("lqr", METHODS)
    with pytest.raises(ValueError, match=r"'grad_frozen' deploys the network of pretraining"):
        registry.lookup("grad_frozen", ("acroa",))


def test_frozen_controllers_never_change_the_weights():
    exp = experiment(TINY)
    frozen = [n for n in registry.names(METHODS) if registry.lookup(n, METHODS).variant.frozen]
    assert frozen == ["nnbc_frozen", "arnac_frozen", "grad_frozen"]
    for name in frozen:
        controller = deployed(exp, name)
        assert controller.adaptation_rate == 0.0
        state = controller.init_state(4, D64, "cpu")
        before = state[0].clone()
        for k in range(5):
            _, state, _ = controller.step(state, *random_states(4, 2, k), 1e-3)
        assert torch.equal(state[0], before), name
    adapted = deployed(exp, "nnbc")
    state = adapted.init_state(4, D64, "cpu")
    _, after, _ = adapted.step(state, *random_states(4, 2, 0), 1e-3)
    assert not torch.equal(after[0], state[0])


def test_pd_matched_has_the_adaptive_laws_linear_feedback():
    exp = experiment(TINY, "gains.lam=[3.0, 7.0]", "gains.k=[11.0, 13.0]")
    pd = exp.controller("pd_matched")
    assert pd.kp.tolist() == [33.0, 91.0] and pd.kd.tolist() == [11.0, 13.0]
    assert exp.linear_part("pd_matched")[:2] == exp.linear_part("linear")[:2]
    linear = exp.controller("linear")
    assert linear.k_sigma == 0.0 and linear.k_u == 0.0 and linear.rbf is None


def test_make_controller_is_the_registry():
    arm = TwoLinkArm()
    ctc = make_controller("ctc", robot=arm)
    assert isinstance(ctc, ComputedTorque) and ctc.kc.tolist() == list(GAINS.kc)
    pd = make_controller("pd", robot=arm, gains=Gains(kp=3.0, kd=1.0))
    assert pd.kp.item() == 3.0 and pd.kd.item() == 1.0
    with pytest.raises(ValueError, match="controller 'nnbc' needs a network"):
        make_controller("nnbc", robot=arm)


def test_a_registered_controller_is_one_call_and_refuses_a_twin():
    entry = registry.Entry("toy_pd", lambda g, robot, net: PD(g.kp, g.kd), gains=("kp", "kd"))
    registry.register(entry)
    try:
        assert registry.lookup("toy_pd").gains == ("kp", "kd")
        assert "toy_pd" in registry.names()
        with pytest.raises(ValueError, match="'toy_pd' is registered already"):
            registry.register(entry)
        config = load(TINY, ["baselines.controllers=[pd, toy_pd]"])
        assert config.baselines.controllers == ["pd", "toy_pd"]
    finally:
        registry.unregister("toy_pd")


# -- checkpoints ------------------------------------------------------------------------------
def _torques(controller, exp: Experiment, T: float):
    from arnac_torch import simulate

    return simulate(controller, exp.spec.replace(T=T), compile=False).tau


@pytest.mark.slow
@pytest.mark.parametrize(("config", "T"), [(TINY, 0.2), (PANDA, 0.02)], ids=["two_link", "panda"])
def test_load_controller_rebuilds_every_registered_controller(config, T, tmp_path):
    exp = experiment(config, f"sim.T={T}", f"pretrain.horizon={T}")
    for name in registry.names(METHODS):
        controller = deployed(exp, name)
        path = tmp_path / f"{name}.pt"
        save_controller(path, controller, name=name, dt=exp.spec.dt, robot=exp.robot)
        loaded = load_controller(path)
        assert type(loaded) is type(controller)
        assert loaded.settings() == controller.settings()
        expected, got = _torques(controller, exp, T), _torques(loaded, exp, T)
        assert (got - expected).abs().max().item() <= 1e-12 * max(1.0, expected.abs().max())
        info = checkpoint_info(path)
        assert info["controller"]["name"] == name and info["dt"] == exp.spec.dt
        assert info["robot"]["joint_names"] == list(exp.robot.joint_names)
        assert info["robot"]["dof"] == exp.robot.dof


def test_ctc_checkpoint_carries_its_urdf(tmp_path):
    """A URDF that moved away: the checkpoint's own copy of it rebuilds the nominal model."""
    urdf = tmp_path / "arm.urdf"
    shutil.copy(ROOT / "tests" / "assets" / "test_arm.urdf", urdf)
    exp = experiment(
        TINY,
        f"robot.urdf={urdf}",
        "robot.end_link=tool",
        "robot.q0=null",
        "gains.kc=50.0",
        "gains.kt=9.0",
        "gains.kp=9.0",
        "gains.kd=1.0",
        "gains.lam=1.0",
        "gains.k=1.0",
        "scenario.disturbance_amplitude=1.0",
    )
    ctc = exp.controller("ctc")
    save_controller(tmp_path / "ctc.pt", ctc, name="ctc", dt=1e-3, robot=exp.robot)
    urdf.unlink()
    loaded = load_controller(tmp_path / "ctc.pt")
    q, qd, ref = random_states(3, exp.robot.dof, 1)
    torch.testing.assert_close(
        loaded.step((), q, qd, ref, 1e-3)[0], ctc.step((), q, qd, ref, 1e-3)[0], rtol=0, atol=0
    )
    info = checkpoint_info(tmp_path / "ctc.pt")
    text = (ROOT / "tests" / "assets" / "test_arm.urdf").read_text()
    assert info["robot"]["urdf_text"] == text and len(info["robot"]["urdf_sha256"]) == 64


def test_version_1_checkpoints_still_load(tmp_path):
    exp = experiment(TINY, "gains.k=[30.0, 20.0]", "gains.adaptation_rate=7.0")
    network = exp.problem.network(exp.problem.sample(1, torch.Generator().manual_seed(3))[0])
    path = tmp_path / "rbf_arnac.pt"
    network.save(path, {"method": "acroa", "seed": 3, "config": exp.config.to_dict()})
    loaded = load_controller(path)
    expected = exp.controller("arnac", network)
    assert loaded.settings() == expected.settings()
    assert loaded.adaptation_rate == 7.0 and loaded.k.tolist() == [30.0, 20.0]
    assert torch.equal(loaded.rbf.to_vector(), network.to_vector())
    assert torch.equal(load_rbf(path).to_vector(), network.to_vector())
    assert checkpoint_info(path)["controller"]["name"] == "arnac"
    network.save(tmp_path / "bare.pt")  # a network without its run: no controller to rebuild
    with pytest.raises(CheckpointError, match="a version-1 checkpoint without its run's config"):
        load_controller(tmp_path / "bare.pt")


def test_load_rbf_refuses_a_checkpoint_without_network(tmp_path):
    save_controller(tmp_path / "pd.pt", PD(), name="pd", dt=1e-3)
    with pytest.raises(CheckpointError, match=r"controller 'pd' has no network \(load_controller"):
        load_rbf(tmp_path / "pd.pt")
    assert isinstance(load_controller(tmp_path / "pd.pt", dtype=torch.float32), PD)
    assert load_controller(tmp_path / "pd.pt", dtype=torch.float32).kp.dtype == torch.float32


# -- the exported package --------------------------------------------------------------------
def closed_loop(exp: Experiment, step, weights, T: float, dtype):
    """The package's plant (RK4 with τ held, the full scenario) driven by ``step(q, qd, q_d,
    qd_d, qdd_d, W) -> (tau, W)``: the torques and states of every control period."""
    spec = exp.spec.replace(T=T, dtype=dtype)
    robot = exp.robot.to(dtype=dtype)
    _, series = time_series(spec)
    q = torch.tensor([spec.q0], dtype=dtype)
    qd = torch.zeros_like(q)
    taus, states = [], []
    for k in range(spec.steps):
        ref = series.reference[k]
        tau, weights = step(q, qd, ref[:, 0], ref[:, 1], ref[:, 2], weights)[:2]
        taus.append(tau)
        states.append(weights)
        q, qd = rk4_step(robot, q, qd, tau, series.payload[k], series.disturbance[k], spec.dt, True)
    return torch.stack(taus), torch.stack(states)


def eager_step(controller, dt):
    from arnac_torch.deploy.export import StepFunction

    module = StepFunction(controller, dt)

    def step(*args):
        with torch.no_grad():
            return module(*args)

    return step


#: One package per kind of graph (PD's is robust's without the sgn term and the filtered error;
#: pd_matched, arnac and grad differ from these only in their constants): CTC with its model
#: inside (the closed form and a URDF's RNEA), a memory-less law, the adaptive law (float64 and
#: float32) and a frozen network.
EXPORTS = [
    ("two_link", "ctc", torch.float64),
    ("two_link", "robust", torch.float64),
    ("two_link", "nnbc", torch.float64),
    ("two_link", "arnac_frozen", torch.float64),
    ("two_link", "nnbc", torch.float32),
    ("panda", "ctc", torch.float64),
]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Each exported once, in turn (two AOTInductor builds at once can race on the shared
    compile cache: a truncated .so was seen): ``{(robot, name, dtype): (experiment, package,
    checkpoint)}``."""
    from arnac_torch import export_controller

    folder = tmp_path_factory.mktemp("export")
    made = {}
    for robot, name, dtype in EXPORTS:
        exp = experiment(TINY if robot == "two_link" else PANDA)
        checkpoint = folder / f"{robot}_{name}.pt"
        save_controller(checkpoint, deployed(exp, name), name=name, dt=exp.spec.dt, robot=exp.robot)
        package = folder / f"{robot}_{name}_{str(dtype)[6:]}.pt2"
        export_controller(checkpoint, package, dtype=dtype)
        made[robot, name, dtype] = exp, package, checkpoint
    return made


@pytest.mark.slow
@pytest.mark.parametrize(("robot", "name", "dtype"), EXPORTS, ids=lambda v: str(v))
def test_package_step_equals_the_eager_law_in_a_closed_loop(exported, robot, name, dtype):
    from torch._inductor.package import load_package

    from arnac_torch.deploy.export import read_metadata

    exp, package, checkpoint = exported[robot, name, dtype]
    # 10 s for the laws with a state or a model (nnbc, ctc); 2 s for the other graphs and for
    # float32 (its bound is 1e-3 N·m); the Panda's eager plant is slow
    long = dtype == torch.float64 and name in ("nnbc", "ctc")
    T = 0.2 if robot == "panda" else 10.0 if long else 2.0
    controller = load_controller(checkpoint, dtype=dtype)
    q0 = torch.tensor([exp.spec.q0], dtype=dtype)
    weights = load_package(str(package), "init")(q0)  # the loader object is gone at once ...
    torch.randn(1000, 1000)  # ... and its memory reused: the state must be a copy of its own
    again = load_package(str(package), "init")(q0)
    reference_state = controller.init_state(1, dtype, "cpu")
    assert torch.equal(weights, reference_state[0] if reference_state else again)
    assert torch.equal(weights, again) and (
        weights.numel() == 0 or weights.data_ptr() != again.data_ptr()
    )
    tau, states = closed_loop(exp, load_package(str(package), "step"), weights, T, dtype)
    tau_eager, states_eager = closed_loop(
        exp, eager_step(controller, exp.spec.dt), weights, T, dtype
    )
    assert torch.isfinite(tau).all() and tau.abs().max() > 0
    if dtype == torch.float64:
        assert (tau - tau_eager).abs().max().item() <= 1e-9
        assert (states - states_eager).abs().max().item() <= 1e-10 if states.numel() else True
    else:
        assert (tau - tau_eager).abs().max().item() <= 1e-3
    meta = read_metadata(package)
    assert meta["controller"] == name and meta["dt"] == exp.spec.dt
    assert meta["dtype"] == str(dtype)[6:] and meta["joint_names"] == list(exp.robot.joint_names)
    assert meta["settings"] == load_controller(checkpoint).settings()
    assert meta["torch_version"] == torch.__version__ and len(meta["checkpoint_sha256"]) == 64
    if name in ("ctc", "pd", "robust"):  # memory-less: the state has r = 0 rows
        assert weights.shape == (1, 0, exp.robot.dof)


def _cmake_missing() -> str | None:
    missing = [tool for tool in ("cmake", "c++") if shutil.which(tool) is None]
    return f"needs {' and '.join(missing)} to build examples/cpp" if missing else None


@pytest.mark.slow
@pytest.mark.skipif(_cmake_missing() is not None, reason=str(_cmake_missing()))
def test_cpp_example_is_bit_identical_to_the_package_in_python(exported, tmp_path):
    from torch._inductor.package import load_package
    from torch.utils import cmake_prefix_path

    build = tmp_path / "build"
    subprocess.run(
        ["cmake", "-S", str(ROOT / "examples" / "cpp"), "-B", str(build),
         "-DCMAKE_BUILD_TYPE=Release", f"-DCMAKE_PREFIX_PATH={cmake_prefix_path}"],
        check=True, capture_output=True,
    )  # fmt: skip
    subprocess.run(
        ["cmake", "--build", str(build), "--target", "arnac_step"], check=True, capture_output=True
    )
    for key in (("two_link", "nnbc", torch.float64), ("panda", "ctc", torch.float64)):
        exp, package, _ = exported[key]
        n, S = exp.robot.dof, 300
        g = torch.Generator().manual_seed(0)
        rows = torch.rand(S, 5, 1, n, generator=g, dtype=D64) - 0.5
        inputs = tmp_path / "in.txt"
        lines = [f"{S} 1 {n}"] + [" ".join(repr(v) for v in r.flatten().tolist()) for r in rows]
        inputs.write_text("\n".join(lines) + "\n")
        out = tmp_path / "out.txt"
        run = subprocess.run(
            [str(build / "arnac_step"), str(package), str(inputs), str(out)],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
        assert "median" in run.stderr
        init, step = load_package(str(package), "init"), load_package(str(package), "step")
        weights, python = init(rows[0, 0]), []
        for k in range(S):
            tau, weights, _ = step(*rows[k].unbind(0), weights)
            python.append(tau.flatten().numpy())
        assert np.array_equal(np.loadtxt(out).reshape(S, n), np.stack(python))


# -- the export command's bad inputs ---------------------------------------------------------
@pytest.fixture
def pd_checkpoint(tmp_path):
    path = tmp_path / "ctrl_pd.pt"
    save_controller(path, PD(), name="pd", dt=1e-3)
    return path


@pytest.mark.parametrize(
    ("make_args", "message"),
    [
        (lambda d, c: [str(d / "nope.pt"), "--out", str(d / "x.pt2")], "nope.pt: no such checkpoint file"),  # noqa: E501
        (lambda d, c: [_truncated(d, c), "--out", str(d / "x.pt2")], "truncated or corrupt"),
        (lambda d, c: [_foreign(d), "--out", str(d / "x.pt2")], "not an arnac_torch checkpoint"),
        (lambda d, c: [str(c), "--out", str(d / "x.pt2"), "--dtype", "half"], "--dtype: unknown dtype 'half'; valid: float64, float32"),  # noqa: E501
        (lambda d, c: [str(c), "--out", str(_existing(d))], "already exists; pass --overwrite to replace it"),  # noqa: E501
        (lambda d, c: [str(c), "--out", str(d / "no" / "x.pt2")], "does not exist"),
        (lambda d, c: [str(c), "--out", str(d / "x.onnx")], "must end in .pt2"),
        (lambda d, c: [str(c), "--out", str(d / "x.pt2"), "--batch", "0"], "--batch must be a positive integer, got 0"),  # noqa: E501
    ],
    ids=["missing", "truncated", "foreign", "dtype", "exists", "no-folder", "suffix", "batch"],
)  # fmt: skip
def test_export_refuses_bad_input_in_one_line(tmp_path, pd_checkpoint, capsys, make_args, message):
    from arnac_torch.deploy.export import main

    args = make_args(tmp_path, pd_checkpoint)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and message in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_export_refuses_an_unwritable_directory(tmp_path, pd_checkpoint, capsys):
    from arnac_torch.deploy.export import main

    folder = tmp_path / "ro"
    folder.mkdir(mode=0o500)
    assert main([str(pd_checkpoint), "--out", str(folder / "x.pt2")]) == 2
    assert "is not writable" in capsys.readouterr().err


def _truncated(folder: Path, checkpoint: Path) -> str:
    path = folder / "truncated.pt"
    path.write_bytes(checkpoint.read_bytes()[:200])
    return str(path)


def _foreign(folder: Path) -> str:
    path = folder / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, path)
    return str(path)


def _existing(folder: Path) -> Path:
    path = folder / "old.pt2"
    path.write_text("keep me")
    return path


# -- a user's controller, end to end --------------------------------------------------------------
@pytest.mark.slow
def test_a_plugin_controller_reaches_every_output(tmp_path, monkeypatch):
    """One file plus one registration: the CLI accepts it, results.md, the figures and
    TensorBoard show it, and its checkpoint loads."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from arnac_torch.pipeline.train import main

    monkeypatch.syspath_prepend(str(ROOT / "tests" / "plugins"))
    out = tmp_path / "run"
    overrides = ["plugins=[toy_controller]", "baselines.controllers=[pd, toy]"]
    overrides += ["pretrain.methods=[acroa]"]
    assert main(["--config", str(TINY), "--out", str(out), "--quiet", "--set", *overrides]) == 0
    assert "toy half-PD" in (out / "results.md").read_text()
    assert (out / "figures" / "toy_tracking.png").is_file()
    metrics = (out / "metrics.json").read_text()
    assert '"toy"' in metrics and "K_p / 2, K_d / 2" in metrics
    events = EventAccumulator(str(out / "tb" / "toy")).Reload()  # one TensorBoard run each
    assert "rmse/joint1" in events.Tags()["scalars"]
    pd, toy = load_controller(out / "ctrl_pd.pt"), load_controller(out / "ctrl_toy.pt")
    q, qd, ref = random_states(2, 2, 0)
    assert torch.equal(toy.step((), q, qd, ref, 1e-3)[0], 0.5 * pd.step((), q, qd, ref, 1e-3)[0])
    # without the plugin the name is unknown, one line
    with pytest.raises(Exception, match="unknown name 'toy'"):
        registry.unregister("toy")
        load(TINY, ["baselines.controllers=[toy]"])
