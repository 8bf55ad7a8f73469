"""MuJoCo as a second plant, and the robot's limits (torque, joint range) on both engines.

- MuJoCo's import of the same URDF: mass matrix, bias and forward dynamics equal the package's
  RobotModel at random states (two_link, Panda, UR5; payload included) to 1e-9 relative;
- the closed loop on MuJoCo (RK4, stage-wise u, sgn friction, payload at a time) equals the
  torch engine's for ctc, pd and nnbc (two_link and the Panda) to 1e-8 relative RMSE;
- torque limits: |τ| applied never exceeds them on either engine; limits far above the torques
  change nothing; the clip is in the loop, the adaptive law's update is the commanded step's;
  saturation and joint-range exits are exact on constructed cases; MuJoCo enforces the range;
- the plant section's bad inputs: one line, exit 2, nothing written (mujoco missing too).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from arnac_torch.pipeline.experiment import Experiment, load
from arnac_torch.plants import joint_limit_exits, saturation, urdf_efforts
from arnac_torch.robots import TwoLinkArm, load_robot
from arnac_torch.sim.simulation import simulate
from arnac_torch.sim.trajectory import SineSum

mujoco = pytest.importorskip("mujoco")

from arnac_torch.plants.mujoco import dynamics_terms, load_model  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "configs" / "tiny.yaml"
PAPER = ROOT / "configs" / "paper.yaml"
PANDA = ROOT / "configs" / "panda.yaml"


def _relative(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


# -- the model ------------------------------------------------------------------------------------
ROBOTS = {
    "two_link_closed_form": lambda: TwoLinkArm(),
    "two_link": lambda: load_robot("two_link"),
    "panda": lambda: load_robot("panda", "panda_link8"),
    "ur5": lambda: load_robot("ur5"),
}


@pytest.mark.parametrize("name", list(ROBOTS))
def test_mass_matrix_bias_and_forward_dynamics_equal_the_package(name):
    robot = ROBOTS[name]()
    mj = load_model(robot)
    rng = np.random.default_rng(3)
    data = mujoco.MjData(mj.model)
    for k in range(4):
        q, qd, tau = (rng.uniform(-2, 2, robot.dof) for _ in range(3))
        payload = (0.0, 0.8)[k % 2]
        mass, bias = dynamics_terms(mj, q, qd, payload)
        qt, qdt, taut = (torch.tensor(x)[None] for x in (q, qd, tau))
        assert _relative(mass, robot.mass_matrix(qt, payload)[0]) <= 1e-9
        assert _relative(bias, robot.bias_torque(qt, qdt, payload, friction=False)[0]) <= 1e-9
        data.qpos[:], data.qvel[:], data.qfrc_applied[:] = q, qd, tau
        mj.model.body_mass[mj.payload_body] = payload
        mujoco.mj_forward(mj.model, data)
        expected = robot.forward_dynamics(qt, qdt, taut, payload, friction=False)[0]
        assert _relative(data.qacc, expected) <= 1e-9


def test_the_loader_locks_the_same_joints_and_keeps_the_payload_link():
    robot = load_robot("panda", "panda_link8")
    model = load_model(robot).model
    # the fingers (mimic slide joints) are fixed: 7 dofs, no equality constraint
    assert model.nv == 7 and model.neq == 0 and model.ngeom == 0
    assert model.body("panda_link8").id >= 0
    assert list(model.dof_damping) == [0.0] * 7 and not model.jnt_limited.any()
    native = load_model(robot.with_friction(0.5, 0.2), friction="native", joint_limits=True).model
    assert np.all(native.dof_damping == 0.5) and np.all(native.dof_frictionloss == 0.2)
    assert native.jnt_limited.all()
    np.testing.assert_array_equal(native.jnt_range, robot.joint_limits.numpy())


@pytest.mark.parametrize("name", ["two_link", "panda"])
@pytest.mark.parametrize("joint_limits", [False, True])
def test_the_mjcf_text_compiles_the_loaders_model_exactly(name, joint_limits):
    """plants.mujoco.mjcf (what export --mjcf writes for a C program): loaded from the text and
    given the payload's point mass, the model equals load_model's, field for field, bit for
    bit (MjSpec.to_xml's 6 digits would move M by ~1e-7)."""
    from arnac_torch.plants.mujoco import PAYLOAD_BODY, mjcf

    robot = ROBOTS[name]()
    expected = load_model(robot, joint_limits=joint_limits, dt=2e-3, integrator="euler").model
    model = mujoco.MjModel.from_xml_string(
        mjcf(robot, joint_limits=joint_limits, dt=2e-3, integrator="euler")
    )
    payload = model.body(PAYLOAD_BODY).id
    assert payload == expected.body(PAYLOAD_BODY).id
    model.body_mass[payload], model.body_inertia[payload] = 0.0, 0.0
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos",
                  "body_quat", "body_parentid", "jnt_axis", "jnt_pos", "jnt_type", "jnt_range",
                  "jnt_limited", "dof_damping", "dof_frictionloss", "dof_armature"):  # fmt: skip
        np.testing.assert_array_equal(getattr(model, field), getattr(expected, field), field)
    assert model.opt.timestep == 2e-3 and model.opt.integrator == expected.opt.integrator
    np.testing.assert_array_equal(model.opt.gravity, expected.opt.gravity)
    assert bool(model.jnt_limited.any()) == (joint_limits and name == "panda")


# -- the closed loop ------------------------------------------------------------------------------
def _both(config, T, *overrides, names=("ctc", "pd", "nnbc")):
    exp = Experiment(load(config, [f"sim.T={T}", f"pretrain.horizon={T}", *overrides]))
    for name in names:
        network = exp.random_networks([0, 1]) if name == "nnbc" else None
        batch = 2 if network is not None else 1
        controller = exp.controller(name, network)
        yield (
            name,
            simulate(controller, exp.deploy_spec("torch"), batch=batch, compile=False),
            simulate(controller, exp.deploy_spec("mujoco"), batch=batch),
        )


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_closed_loop_on_mujoco_equals_the_torch_engine_two_link(integrator):
    """MuJoCo's Euler is semi-implicit like the package's (q̇ first, then q with the new q̇)."""
    events = ("scenario.payload_time=0.1", "scenario.disturbance_time=0.15")
    for name, torch_run, mujoco_run in _both(PAPER, 0.25, *events, f"sim.integrator={integrator}"):
        assert _relative(mujoco_run.rmse, torch_run.rmse) <= 1e-8, name
        assert torch.isfinite(torch_run.rmse).all()


@pytest.mark.slow
def test_closed_loop_on_mujoco_equals_the_torch_engine_panda():
    events = (
        "scenario.payload_time=0.02",
        "scenario.disturbance_time=0.03",
        "plant.torque_limits=none",
    )
    for name, torch_run, mujoco_run in _both(PANDA, 0.05, *events):
        assert _relative(mujoco_run.rmse, torch_run.rmse) <= 1e-8, name


# -- limits ---------------------------------------------------------------------------------------
def test_torque_limits_bound_the_applied_torque_on_both_engines():
    limits = "plant.torque_limits=[30.0, 20.0]"
    for name, torch_run, mujoco_run in _both(TINY, 0.1, limits, names=("pd", "nnbc")):
        for run in (torch_run, mujoco_run):
            assert (run.tau.abs() <= torch.tensor([30.0, 20.0], dtype=run.tau.dtype)).all()
            assert (run.tau.abs() == 30.0).any(), name  # the PD spike at t = 0 saturates
        assert _relative(mujoco_run.rmse, torch_run.rmse) <= 1e-8, name


def test_limits_far_above_the_torques_change_nothing():
    exp = Experiment(load(TINY, ["sim.T=0.1", "plant.torque_limits=1e9"]))
    controller = exp.controller("pd")
    free = simulate(controller, exp.spec, compile=False)
    limited = simulate(controller, exp.deploy_spec(), compile=False)
    assert exp.deploy_spec().torque_limit == (1e9, 1e9)
    assert torch.equal(free.q, limited.q) and torch.equal(free.tau, limited.tau)


def test_the_loop_clips_the_torque_and_the_adaptive_update_is_the_commanded_steps():
    """Choice: the adaptive law (eq. 22) updates Ŵ from the tracking errors alone, so it sees
    the clipping only through the state it causes; no anti-windup term."""
    from arnac_torch.sim.simulation import closed_loop_step, integrator, time_series

    exp = Experiment(load(TINY, ["sim.T=0.1"]))
    network = exp.random_networks([0, 1])
    controller = exp.controller("nnbc", network)
    spec = exp.spec.replace(torque_limit=(1.0, 1.0))
    _, inputs = time_series(spec)
    now = inputs.at(0)
    from arnac_torch.sim.simulation import LoopState

    q = torch.tensor([spec.q0] * 2, dtype=torch.float64)
    state = LoopState(
        q,
        torch.zeros_like(q),
        controller.init_state(2, torch.float64, "cpu"),
        torch.ones(2, dtype=torch.bool),
        torch.full((2,), math.inf, dtype=torch.float64),
        torch.zeros_like(q),
    )
    rk4 = integrator("rk4")
    after, tau, _ = closed_loop_step(controller, spec.robot, rk4, True, 1e3, spec.dt, state, now)
    commanded, ctrl, _ = controller.step(state.controller, q, state.qd, now.reference, spec.dt)
    assert commanded.abs().max() > 1.0
    assert torch.equal(tau, commanded.clamp(-1.0, 1.0))
    assert all(torch.equal(a, b) for a, b in zip(after.controller, ctrl, strict=True))
    q_next, _ = rk4(spec.robot, q, state.qd, tau, now.payload, now.disturbance, spec.dt, True)
    assert torch.equal(after.q, q_next)


def test_saturation_and_joint_exits_are_exact_on_constructed_cases():
    tau = torch.tensor([[[1.0, 0.0], [-2.0, 5.0], [2.0, -5.0], [0.5, 4.999]]])  # [1, 4, 2]
    assert saturation(tau, [2.0, 5.0]) == [0.5, 0.5]
    assert saturation(tau, [math.inf, 5.0]) == [0.0, 0.5]
    times = torch.tensor([0.0, 0.1, 0.2, 0.3])
    q = torch.tensor([[[0.0, 0.0], [0.0, 1.5], [0.0, 0.0], [-1.2, 0.0]]])
    limits = torch.tensor([[-1.0, 1.0], [-1.0, 1.0]])
    assert joint_limit_exits(q, times, limits) == [0.3, 0.1]
    assert joint_limit_exits(q, times, limits * 2) == [None, None]


def test_urdf_efforts_are_the_panda_limits():
    assert urdf_efforts(load_robot("panda", "panda_link8")) == (87.0,) * 4 + (12.0,) * 3
    assert urdf_efforts(TwoLinkArm()) == (math.inf, math.inf)


@pytest.mark.slow
def test_mujoco_enforces_the_joint_range_the_torch_engine_only_reports_it():
    """Panda, PD towards q_d beyond joint 1's upper limit (2.8973): MuJoCo stops the joint at
    its range (a soft constraint: a little past it), the torch engine passes it."""
    exp = Experiment(load(PANDA, ["sim.T=0.3", "pretrain.horizon=0.3", "plant.joint_limits=true"]))
    centre = [2.8973 + 0.3, 0.0, 0.0, -1.5, 0.0, 1.8, 0.0]
    target = SineSum(((0.0,) * 7,), ((1.0,) * 7,), ((0.0,) * 7,), tuple(centre))
    q0 = [2.8, 0.0, 0.0, -1.5, 0.0, 1.8, 0.0]
    controller = exp.controller("pd")
    runs = {}
    for engine in ("torch", "mujoco"):
        spec = exp.deploy_spec(engine).replace(trajectory=target, q0=q0, scenario=exp.scenario)
        runs[engine] = simulate(controller, spec, compile=False)
    upper = 2.8973
    assert runs["torch"].q[0, -1, 0] > upper + 0.1
    # MuJoCo's default limit softness (solref 0.02 s) lets the PD push 0.025 rad past it
    assert runs["mujoco"].q[0, :, 0].max() < upper + 0.05
    assert runs["mujoco"].q[0, -1, 0] < runs["torch"].q[0, -1, 0] - 0.05
    exits = joint_limit_exits(runs["torch"].q, runs["torch"].times, exp.robot.joint_limits)
    assert exits[0] is not None and all(e is None for e in exits[1:])


# -- the run directory and bad input --------------------------------------------------------------
def test_train_metrics_and_results_carry_the_plant(tmp_path):
    from arnac_torch.pipeline import train

    out = tmp_path / "run"
    code = train.main(
        [
            "--config",
            str(TINY),
            "--set",
            "sim.T=0.05",
            "pretrain.methods=[acroa]",
            "baselines.controllers=[pd]",
            "plant.compare=[torch, mujoco]",
            "plant.torque_limits=[40, 30]",
            "plant.joint_limits=true",
            "output.figures=false",
            "output.tensorboard=false",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    pd = metrics["controllers"]["pd"]
    assert pd["plant"]["engine"] == "torch" and pd["plant"]["torque_limits"] == [40.0, 30.0]
    assert len(pd["saturation"]) == 2 and max(pd["peak_torque"]) <= 40.0
    assert pd["joint_limit_exit"] == [None, None]  # two_link: continuous joints
    assert metrics["compare"]["mujoco"]["pd"]["plant"]["engine"] == "mujoco"
    text = (out / "results.md").read_text()
    assert "Plant: this package's model" in text and "RMSE on two plants: torch and mujoco" in text


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("plant.engine=bullet", "config key 'plant.engine': unknown name 'bullet'"),
        ("plant.friction=native", "config key 'plant.friction': native"),
        ("plant.torque_limits=[1, 2, 3]", "config key 'plant.torque_limits' has 3 entries"),
        ("plant.torque_limits=[1, -2]", "config key 'plant.torque_limits' must be >= 0"),
        ("plant.torque_limits=urdff", "config key 'plant.torque_limits': unknown name 'urdff'"),
    ],
)
def test_bad_plant_settings_are_one_line_exit_2_nothing_written(setting, message, tmp_path, capsys):
    from arnac_torch.pipeline import train

    out = tmp_path / "run"
    assert train.main(["--config", str(TINY), "--set", setting, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err and not out.exists()


def test_mujoco_missing_names_the_install_command(tmp_path, capsys, monkeypatch):
    from arnac_torch.pipeline import train

    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco raises ImportError
    out = tmp_path / "run"
    assert (
        train.main(["--config", str(TINY), "--set", "plant.engine=mujoco", "--out", str(out)]) == 2
    )
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and 'pip install "arnac-torch[mujoco]"' in err
    assert not out.exists()


def test_evaluate_deploys_saved_controllers_on_mujoco(tmp_path):
    from arnac_torch import save_controller
    from arnac_torch.pipeline import evaluate

    exp = Experiment(load(TINY))
    paths = []
    for name, network in (("pd", None), ("nnbc", exp.random_networks([0, 1]))):
        path = tmp_path / f"{name}.pt"
        meta = {"seeds": [0, 1]} if network is not None else {}
        controller = exp.controller(name, network)
        save_controller(path, controller, name=name, dt=1e-3, robot=exp.robot, metadata=meta)
        paths.append(str(path))
    out = tmp_path / "eval"
    args = ["--config", str(TINY), "--checkpoint", *paths, "--out", str(out), "--quiet"]
    settings = ["--set", "sim.T=0.05", "plant.engine=mujoco", "output.tensorboard=false"]
    assert evaluate.main([*args, *settings]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["controllers"]) == {"pd", "nnbc"}
    assert metrics["controllers"]["nnbc"]["seeds"] == [0, 1]
    assert metrics["controllers"]["pd"]["plant"]["engine"] == "mujoco"
    assert "Plant: MuJoCo" in (out / "results.md").read_text()
    # the same controller on the torch engine: the same RMSE to 1e-8
    direct = simulate(exp.controller("pd"), exp.spec.replace(T=0.05), compile=False)
    assert _relative(metrics["controllers"]["pd"]["rmse"], direct.rmse[0]) <= 1e-8


def test_evaluate_refuses_a_missing_checkpoint(tmp_path, capsys):
    from arnac_torch.pipeline import evaluate

    out = tmp_path / "eval"
    args = ["--config", str(TINY), "--checkpoint", str(tmp_path / "nope.pt"), "--out", str(out)]
    assert evaluate.main(args) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0 and not out.exists()
