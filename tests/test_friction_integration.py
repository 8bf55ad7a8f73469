"""Adaptive plant steps for Coulomb friction (issue 35, item 5; ``sim.tolerance``): off by
default; step doubling against an independent NumPy loop of the two-link arm at a fine fixed
step, with a Coulomb term large against the inertia; the stuck arm against its closed form
(q = q0); the combinations that cannot work, one line each."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from test_sim2real import np_pd_loop  # the independent closed-form arm, NumPy, RK4

from arnac_torch import PD, simulate
from arnac_torch.pipeline.config import ConfigError
from arnac_torch.pipeline.experiment import Experiment, load
from arnac_torch.pipeline.margins import MarginProbe
from arnac_torch.robots import TwoLinkArm
from arnac_torch.sim.scenario import Scenario

TINY = Path(__file__).parent / "configs" / "tiny.yaml"
COULOMB = (8.0, 3.0)  # N·m, 20x and 30x the paper's: the sgn jumps move the answer
QUIET = Scenario(payload_time=None, disturbance_time=None)  # friction on, no events


def pd_run(robot, T=0.2, **changes):
    with torch.no_grad():
        return simulate(PD(), T=T, robot=robot, scenario=QUIET, compile=False, **changes)


def test_the_default_is_fixed_steps_and_a_loose_tolerance_is_two_half_steps_to_the_bit():
    exp = Experiment(load(TINY))
    assert exp.config.sim.tolerance is None and exp.deploy_spec().tolerance is None
    robot = TwoLinkArm().with_friction(coulomb=COULOMB)
    loose, halves = pd_run(robot, T=0.05, tolerance=1e3), pd_run(robot, T=0.05, substeps=2)
    assert torch.equal(loose.q, halves.q) and torch.equal(loose.qd, halves.qd)


def test_adaptive_steps_converge_on_a_numpy_loop_where_fixed_rk4_does_not():
    robot = TwoLinkArm().with_friction(coulomb=COULOMB)
    fixed = pd_run(robot)
    fine, _, _ = np_pd_loop(fixed.reference[0].numpy(), (0.6, 0.4), 1e-3, substeps=300, c=COULOMB)

    def error(run):  # the worst joint's RMS distance from the fine loop, rad
        return float(np.sqrt(((run.q[0].numpy() - fine) ** 2).mean(0)).max())

    coarse, tight = pd_run(robot, tolerance=1e-7), pd_run(robot, tolerance=1e-8)
    assert error(fixed) > 1e-5  # RK4 at 1 ms integrates through the jumps
    assert error(coarse) < 10 * 1e-7
    assert error(tight) < error(coarse) / 5 and error(tight) < error(fixed) / 100


def test_a_stuck_arm_terminates_at_the_depth_cap_and_stays_nearer_its_closed_form():
    # friction far above gravity and the PD torque: the exact motion is q(t) = q0
    robot = TwoLinkArm().with_friction(coulomb=(5e3, 5e3))
    q0 = torch.tensor([0.6, 0.4], dtype=torch.float64)
    fixed, adaptive = pd_run(robot, T=0.01), pd_run(robot, T=0.01, tolerance=1e-14)
    drift = [float((run.q[0] - q0).abs().max()) for run in (fixed, adaptive)]
    assert not adaptive.diverged.any()
    assert drift[1] < drift[0] / 20  # chatter of amplitude ~ h F_c / M at the finest step


def test_a_robots_adaptive_steps_do_not_depend_on_its_batch():
    robot = TwoLinkArm().with_friction(coulomb=COULOMB)
    q0 = torch.tensor([[0.6, 0.4], [0.1, -0.3]], dtype=torch.float64)
    with torch.no_grad():
        both = simulate(PD(), T=0.1, robot=robot, scenario=QUIET, compile=False, batch=2,
                        q0=q0, tolerance=1e-10)  # fmt: skip
        alone = simulate(PD(), T=0.1, robot=robot, scenario=QUIET, compile=False, q0=q0[0],
                         tolerance=1e-10)  # fmt: skip
    torch.testing.assert_close(both.q[0], alone.q[0], rtol=0, atol=1e-13)


def test_the_plant_step_is_the_same_for_pretraining_deployment_and_margins():
    exp = Experiment(load(TINY, ["sim.tolerance=1e-9", "margins.horizon=0.1"]))
    probe = MarginProbe(exp, exp.controller("pd"), 1)
    specs = (exp.problem.rollout, exp.deploy_spec(), probe.spec, exp.tune_problem("pd").rollout)
    assert {s.tolerance for s in specs} == {1e-9}


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["sim.tolerance=1e-9", "sim.compile=true"], "sim.tolerance': adaptive plant steps run"),
        (["sim.tolerance=0"], "sim.tolerance"),
        (["sim.tolerance=1e-9", "plant.engine=mujoco"], "adaptive plant steps need the torch"),
    ],
)
def test_combinations_that_cannot_work_are_one_line_errors(overrides, message):
    with pytest.raises(ConfigError, match=message) as found:
        Experiment(load(TINY, overrides))
    assert "\n" not in str(found.value)


def test_compile_true_refuses_adaptive_steps_in_one_line():
    with pytest.raises(ValueError, match="compile=True cannot run adaptive plant steps") as found:
        simulate(PD(), T=0.01, tolerance=1e-9, compile=True)
    assert "\n" not in str(found.value)


def test_the_discretisation_block_renders_each_controller_or_not_measured():
    from test_docs_site import _render_module

    render = _render_module()
    measured = {
        "reference_substeps": 40,
        "rmse_reference": [0.1, 0.2],
        "relative_error": [2e-6, 3e-5],
    }
    table = render.discretisation_table({"pd": {"discretisation": measured}, "ctc": {}})
    assert "| PD (eq. 34) | 40 | 3.00e-05 | 2.00e-06, 3.00e-05 |" in table
    assert "| CTC (eq. 32, nominal model) | not measured |" in table
    # the committed runs: paper.yaml's was rerun with sim.reference_substeps, the reduced
    # Panda study's was not
    assert "| CTC (eq. 32, nominal model) | 40 |" in render.render_block("discretisation:paper")
    assert "not measured" in render.render_block("discretisation:robust_panda_quick_k0")


def test_a_checkpoint_records_the_adaptive_steps_and_rollout_spec_rebuilds_them(tmp_path):
    """The loop a checkpoint records is the loop that ran (issue 34 item 5): its tolerance too."""
    from arnac_torch import rollout_spec, save_controller
    from arnac_torch.deploy.checkpoint import DeployedPlant

    exp = Experiment(load(TINY, ["sim.tolerance=1e-7"]))
    spec = exp.deploy_spec()
    metadata = {"config": exp.config.to_dict()}
    save_controller(tmp_path / "pd.pt", PD(), name="pd", dt=spec.dt, metadata=metadata,
                    plant=DeployedPlant.of(spec))  # fmt: skip
    assert rollout_spec(tmp_path / "pd.pt").tolerance == 1e-7


# -- the stick-slip step (sim.integrator: rk4_stick_slip) --------------------------------------
SPINNER = """<robot name="spinner">
  <link name="base"/>
  <link name="rotor">
    <inertial><origin xyz="0 0 0"/><mass value="2.0"/>
      <inertia ixx="0.3" iyy="0.3" izz="0.5" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="spin" type="continuous"><parent link="base"/><child link="rotor"/>
    <axis xyz="0 0 1"/><dynamics damping="0.0" friction="2.0"/></joint>
</robot>"""


def _spin(tmp_path, integrator: str, torque: float, v0: float, steps: int, dt: float = 1e-3,
          ramp: float = 0.0):  # fmt: skip
    """A rotor about the vertical (I = 0.5, F_c = 2 N·m, no gravity torque) under a torque
    ``torque + ramp·t`` (the ramp as the disturbance u = −ramp·t) from q̇(0) = v0, stepped by
    the plant integrator alone."""
    from arnac_torch import load_robot
    from arnac_torch.sim.simulation import integrator as plant_integrator

    path = tmp_path / "spinner.urdf"
    path.write_text(SPINNER)
    robot, step = load_robot(str(path)), plant_integrator(integrator)
    q, qd = torch.zeros(1, 1, dtype=torch.float64), torch.full((1, 1), v0, dtype=torch.float64)
    tau = torch.full((1, 1), torque, dtype=torch.float64)
    stages = torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64)[:, None] * dt
    out = [float(q)]
    for k in range(steps):
        u = -ramp * (k * dt + stages)  # u at the step's start, middle and end
        q, qd = step(robot, q, qd, tau, None, u, dt, True)
        out.append(float(q))
    return np.array(out)


def _block(t, torque, v0, inertia=0.5, coulomb=2.0):
    """The sgn model's exact (Filippov) motion from q̇(0) = v0 < 0 under a torque > 0:
    decelerate at (τ + F_c)/I to rest at t*, then stick (τ ≤ F_c) or slide at (τ − F_c)/I."""
    a1 = (torque + coulomb) / inertia
    stop = -v0 / a1
    q_stop = v0 * stop + 0.5 * a1 * stop**2
    a2 = max(torque - coulomb, 0.0) / inertia
    after = q_stop + 0.5 * a2 * (t - stop) ** 2
    return np.where(t <= stop, v0 * t + 0.5 * a1 * t**2, after)


@pytest.mark.parametrize("torque", [4.0, 1.0], ids=["slides-back", "sticks"])
def test_the_stick_slip_step_is_the_closed_form_of_a_rotor_that_stops(tmp_path, torque):
    """Constant accelerations between the events and a velocity linear in time: the step's
    located crossing and held stick are exact, where fixed RK4 steps across the jump (and
    chatters while it sticks)."""
    t = np.arange(301) * 1e-3
    exact = _block(t, torque, v0=-1.2345)  # rests at t* = 0.1029 s or 0.2469 s, off the grid
    held = _spin(tmp_path, "rk4_stick_slip", torque, -1.2345, 300)
    plain = _spin(tmp_path, "rk4", torque, -1.2345, 300)
    assert np.abs(held - exact).max() < 1e-12
    assert np.abs(plain - exact).max() > 1e-7


def test_the_stick_slip_step_locates_a_breakaway_inside_a_step(tmp_path):
    """A rotor held at rest by friction under a torque growing as k·t breaks away at
    t_b = F_c / k (off the grid) and then turns as q = k (t − t_b)³ / 6I: the located breakaway
    gives it to 1e-12; released only at the next step's start, it would lag."""
    k, t = 23.0, np.arange(201) * 1e-3  # t_b = 2 / 23 = 0.087 s, q(0.2 s) ≈ 1.1e-2 rad
    exact = k * np.clip(t - 2.0 / k, 0.0, None) ** 3 / (6 * 0.5)
    held = _spin(tmp_path, "rk4_stick_slip", 0.0, 0.0, 200, ramp=k)
    assert np.abs(held - exact).max() < 1e-12


def test_the_stick_slip_step_converges_on_the_numpy_loop_where_fixed_rk4_does_not():
    """The paper's arm with Coulomb terms large against its inertia, PD: at one plant step per
    period the stick-slip step is over 20x nearer the independent NumPy loop at 300 substeps
    than fixed RK4; at 4 it sits within that loop's own resolution (its 300 against 150
    substeps), which fixed RK4 at dt misses by far."""
    robot = TwoLinkArm().with_friction(coulomb=COULOMB)
    fixed = pd_run(robot, T=0.5)
    reference = fixed.reference[0].numpy()
    fine, _, _ = np_pd_loop(reference, (0.6, 0.4), 1e-3, substeps=300, c=COULOMB)
    half, _, _ = np_pd_loop(reference, (0.6, 0.4), 1e-3, substeps=150, c=COULOMB)
    resolution = float(np.abs(half - fine).max())

    def error(run) -> float:
        return float(np.abs(run.q[0].numpy() - fine).max())

    held = pd_run(robot, T=0.5, integrator="rk4_stick_slip")
    finer = pd_run(robot, T=0.5, integrator="rk4_stick_slip", substeps=4)
    assert error(held) < error(fixed) / 20
    assert error(finer) < 2 * resolution < error(fixed) / 50


def test_a_joint_without_coulomb_friction_reverses_freely_beside_a_stuck_one():
    """Joint 1 held by a huge Coulomb term, joint 2 with none swinging back through q̇ = 0 in
    the step: joint 2 is no event (its q̇ is not zeroed) and one step is its 100-substep
    answer; with no Coulomb term at all the step is rk4's, to round-off."""
    from arnac_torch import load_robot
    from arnac_torch.sim.simulation import rk4_step, rk4_stick_slip_step

    q = torch.tensor([[1.0, 0.5]], dtype=torch.float64)
    qd = torch.tensor([[0.0, 4e-4]], dtype=torch.float64)  # joint 2 falls back at ~0.7 rad/s²
    tau, u = torch.zeros_like(q), torch.zeros(3, 1, 2, dtype=torch.float64)
    arm = load_robot("two_link").with_friction(viscous=0.1, coulomb=(1e3, 0.0))
    one = rk4_stick_slip_step(arm, q, qd, tau, None, u, 1e-3, True)
    fine = (q, qd)
    for _ in range(100):
        fine = rk4_stick_slip_step(arm, *fine, tau, None, u, 1e-5, True)
    assert one[1][0, 0] == 0.0 and one[1][0, 1] < -1e-4  # joint 1 held, joint 2 swung back
    torch.testing.assert_close(one[1], fine[1], rtol=0, atol=1e-12)
    free = arm.with_friction(coulomb=0.0)  # no event: RK4 of the same dynamics
    for got, want in zip(rk4_stick_slip_step(free, q, qd, tau, None, u, 1e-3, True),
                         rk4_step(free, q, qd, tau, None, u, 1e-3, True), strict=True):  # fmt: skip
        torch.testing.assert_close(got, want, rtol=1e-13, atol=1e-16)


def test_a_stuck_arm_stays_exactly_at_rest_under_the_stick_slip_step():
    robot = TwoLinkArm().with_friction(coulomb=(5e3, 5e3))
    q0 = torch.tensor([0.6, 0.4], dtype=torch.float64)
    run = pd_run(robot, T=0.01, integrator="rk4_stick_slip")
    assert torch.equal(run.q[0], q0.expand_as(run.q[0]))


@pytest.mark.slow  # ~80 s: tracing the step's 7 held RK4 parts (cache warm or cold)
def test_a_robots_stick_slip_steps_do_not_depend_on_its_batch_and_compiled_equals_eager():
    """Per robot: its own mode, its own located crossing (the batch redoes a step where any
    robot needs it, the others keep their answer), to the bit; compiled as eager."""
    robot = TwoLinkArm().with_friction(coulomb=COULOMB)
    q0 = torch.tensor([[0.6, 0.4], [0.1, -0.3]], dtype=torch.float64)
    with torch.no_grad():
        both = simulate(PD(), T=0.1, robot=robot, scenario=QUIET, compile=False, batch=2,
                        q0=q0, integrator="rk4_stick_slip")  # fmt: skip
        alone = simulate(PD(), T=0.1, robot=robot, scenario=QUIET, compile=False, q0=q0[1],
                         integrator="rk4_stick_slip")  # fmt: skip
        fast = simulate(PD(), T=0.1, robot=robot, scenario=QUIET, compile=True, batch=2,
                        q0=q0, integrator="rk4_stick_slip", record=False)  # fmt: skip
    assert torch.equal(both.q[1], alone.q[0])
    assert fast.backend == "compiled"
    torch.testing.assert_close(fast.rmse, both.rmse, rtol=1e-12, atol=0)


def test_the_stick_slip_step_is_a_config_integrator_and_mujoco_refuses_it():
    exp = Experiment(load(TINY, ["sim.integrator=rk4_stick_slip"]))
    assert exp.deploy_spec().integrator == "rk4_stick_slip"
    with pytest.raises(ConfigError, match="sim.integrator") as found:
        Experiment(load(TINY, ["sim.integrator=rk4_stick_slip", "plant.engine=mujoco"]))
    assert "\n" not in str(found.value)
