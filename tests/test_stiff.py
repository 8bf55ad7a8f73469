"""Stiff plants (issue 23): the damping-rate estimate, plant substeps, implicit Euler, the
refusal of a plant unstable on its own, the divergence messages and the gains rule."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import scipy.linalg
import torch
import yaml
from test_cli import run_main  # train.main in this process, SIGTERM handler restored

from arnac_torch import PD, RolloutSpec, Scenario, TwoLinkArm, simulate
from arnac_torch.pipeline.config import ConfigError, from_dict
from arnac_torch.pipeline.experiment import Experiment
from arnac_torch.pipeline.experiment import load as load_config
from arnac_torch.robots import load_robot
from arnac_torch.robots.stiffness import closed_loop_rate, configurations, damping_rate
from arnac_torch.sim.simulation import (
    DAMPING_LIMITS,
    divergence_message,
    implicit_euler_step,
    plant_step,
    plant_stiffness,
    rk4_step,
    time_series,
)

D64 = torch.float64
ROOT = Path(__file__).resolve().parents[1]
MASS, IZZ, DAMPING = 2.0, 0.05, 200.0  # one joint: rate D/I = 4000 1/s

ONE_JOINT = """<robot name="damper">
  <link name="base"/>
  <joint name="hinge" type="revolute">
    <parent link="base"/><child link="arm"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="10" velocity="5"/>
    <dynamics damping="{damping}" friction="0"/>
  </joint>
  <link name="arm">
    <inertial><origin xyz="0 0 0"/><mass value="{mass}"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="{izz}"/></inertial>
  </link>
</robot>
"""


@pytest.fixture(scope="module")
def damper(tmp_path_factory) -> Path:
    """A single joint about the vertical (no gravity torque): a pure damper I q̈ = τ − D q̇."""
    path = tmp_path_factory.mktemp("urdf") / "damper.urdf"
    path.write_text(ONE_JOINT.format(damping=DAMPING, mass=MASS, izz=IZZ))
    return path


# -- the estimate ------------------------------------------------------------------------------
def test_damping_rate_of_a_single_joint_is_d_over_i(damper):
    found = damping_rate(load_robot(damper))
    assert found.rate == pytest.approx(DAMPING / IZZ, rel=1e-12)
    assert found.joint == "hinge"


def test_damping_rate_is_the_largest_generalised_eigenvalue_over_the_configurations():
    arm = TwoLinkArm().with_friction(viscous=(40.0, 3.0))
    q = configurations(arm)
    expected = max(
        scipy.linalg.eigh(torch.diag(arm.viscous).numpy(), m.numpy(), eigvals_only=True).max()
        for m in arm.mass_matrix(q)
    )
    assert damping_rate(arm).rate == pytest.approx(expected, rel=1e-10)
    assert damping_rate(arm.with_friction(viscous=0.0)).rate == 0.0


def test_closed_loop_rate_of_a_single_joint(damper):
    """I s² + (D + K_d) s + K_p = 0: overdamped, the fast root is the larger magnitude."""
    kp, kd = 1e3, 10.0
    b, c = (DAMPING + kd) / IZZ, kp / IZZ
    fast = (b + math.sqrt(b * b - 4 * c)) / 2
    rate = closed_loop_rate(load_robot(damper), torch.tensor([kp]), torch.tensor([kd]))
    assert rate == pytest.approx(fast, rel=1e-10)


# -- implicit Euler ----------------------------------------------------------------------------
def _integrate(step, robot, q, qd, h, n):
    zero = torch.zeros(3, robot.dof, dtype=D64)
    tau = torch.zeros_like(q)
    for _ in range(n):
        q, qd = step(robot, q, qd, tau, None, zero, h, True)
    return q, qd


def test_implicit_euler_is_first_order_on_a_smooth_problem():
    arm = TwoLinkArm().with_friction(viscous=(10.0, 3.0), coulomb=0.0)
    q0, qd0 = torch.tensor([[0.6, 0.4]], dtype=D64), torch.tensor([[0.5, -0.3]], dtype=D64)
    T = 0.4
    ref, _ = _integrate(rk4_step, arm, q0, qd0, T / 800, 800)
    errors = [
        float((_integrate(implicit_euler_step, arm, q0, qd0, T / n, n)[0] - ref).abs().max())
        for n in (100, 200, 400)
    ]
    orders = [math.log2(a / b) for a, b in zip(errors, errors[1:], strict=False)]
    assert all(0.9 < p < 1.1 for p in orders), (errors, orders)


@pytest.mark.parametrize("h", [1e-4, 1e-2, 1.0, 1e3, 1e6])
def test_implicit_euler_is_finite_for_any_step_on_a_pure_damper(damper, h):
    robot = load_robot(damper)
    q0, qd0 = torch.tensor([[0.1]], dtype=D64), torch.tensor([[2.0]], dtype=D64)
    q, qd = _integrate(implicit_euler_step, robot, q0, qd0, h, 3)
    expected = 2.0 / (1 + h * DAMPING / IZZ) ** 3  # q̇' = q̇ / (1 + h D / I)
    # to round-off of q̇(0) (the update is q̇ + h (M + hD)⁻¹ M q̈, nearly −q̇ for a huge h)
    torch.testing.assert_close(qd, torch.tensor([[expected]], dtype=D64), rtol=1e-12, atol=1e-15)
    assert bool(torch.isfinite(q).all()) and abs(float(q) - 0.1) < 2.0 * IZZ / DAMPING * (1 + 1e-6)
    # explicit RK4 on the same step blows up beyond its limit
    if h * DAMPING / IZZ > DAMPING_LIMITS["rk4"]:
        _, fast = _integrate(rk4_step, robot, q0, qd0, h, 3)
        assert float(fast.abs().max()) > 2.0


# -- substeps ----------------------------------------------------------------------------------
STIFF = TwoLinkArm().with_friction(viscous=(4000.0, 1200.0))  # 6.8e3 1/s: RK4 needs h < 0.41 ms


def test_one_substep_is_the_integrator_and_the_time_series_of_today():
    assert plant_step("rk4", 1) is rk4_step
    spec = RolloutSpec(T=0.01, scenario=Scenario(disturbance_time=0.0))
    _, inputs = time_series(spec)
    starts = torch.arange(11, dtype=D64)[:, None] * spec.dt
    stage = starts + torch.tensor([0.0, 0.5, 1.0], dtype=D64) * spec.dt  # the old construction
    assert torch.equal(inputs.disturbance, spec.scenario.disturbance(stage, 2, starts))
    # the paper's arm: auto is one substep
    paper = Experiment(load_config(ROOT / "configs" / "paper.yaml"))
    assert paper.spec.substeps == 1 and paper.stiffness.rate == pytest.approx(17.03, rel=1e-3)


def test_substeps_are_n_plant_steps_with_tau_held():
    spec = RolloutSpec(robot=STIFF, T=0.004, substeps=3, scenario=Scenario(disturbance_time=0.0))
    _, inputs = time_series(spec)
    assert inputs.disturbance.shape == (5, 7, 2)
    q, qd = torch.tensor([[0.6, 0.4]], dtype=D64), torch.zeros(1, 2, dtype=D64)
    tau = torch.tensor([[3.0, -1.0]], dtype=D64)
    u, h = inputs.disturbance[1], spec.dt / 3
    a, b = q, qd
    for j in range(3):
        a, b = rk4_step(STIFF, a, b, tau, 0.0, u[2 * j : 2 * j + 3], h, True)
    got = plant_step("rk4", 3)(STIFF, q, qd, tau, 0.0, u, spec.dt, True)
    assert torch.equal(got[0], a) and torch.equal(got[1], b)


def test_the_stage_loop_is_the_unrolled_plant_step():
    """plant_step(..., loop_stages=True): traced, the 4·N RK4 stages are one while loop (the
    form compiled for 7-joint arms) with the numbers of N unrolled steps; eagerly it is them.
    Several N in one process: dynamo then makes N and h symbolic, which the loop's body must
    not capture as numbers."""
    graphs = []

    def backend(gm, example_inputs):  # keep the traced graph, run it as traced
        graphs.append(gm)
        return gm.forward

    gen = torch.Generator().manual_seed(4)
    for n, dt in ((1, 1e-3), (3, 1e-3), (4, 7e-4)):
        q, qd, tau = (torch.randn(3, 2, generator=gen, dtype=D64) for _ in range(3))
        u = torch.randn(2 * n + 1, 2, generator=gen, dtype=D64)
        args = (STIFF, q, qd, tau, 0.0, u, dt, True)
        unrolled = plant_step("rk4", n)(*args)
        looped = plant_step("rk4", n, loop_stages=True)
        traced = torch.compile(looped, backend=backend, fullgraph=True)(*args)
        for eager, got, want in zip(looped(*args), traced, unrolled, strict=True):
            assert torch.equal(eager, want) and torch.equal(got, want)
        loops = [n for n in graphs[-1].graph.nodes if n.target is torch.ops.higher_order.while_loop]
        assert len(loops) == 1
    assert plant_step("euler", 2, loop_stages=True).__name__ == "semi_implicit_euler_step_x2"


def test_a_stiff_arm_diverges_at_one_substep_and_converges_with_more():
    spec = RolloutSpec(robot=STIFF, T=0.05)
    auto = plant_stiffness(STIFF, spec.dt, "rk4").substeps
    assert auto == math.ceil(spec.dt * damping_rate(STIFF).rate / (0.5 * DAMPING_LIMITS["rk4"]))
    assert bool(simulate(PD(), spec, compile=False).diverged.all())
    runs = {n: simulate(PD(), spec.replace(substeps=n), compile=False) for n in (auto, 2 * auto)}
    fine = simulate(PD(), spec.replace(substeps=8 * auto), compile=False)
    errors = [float((runs[n].q - fine.q).abs().max()) for n in runs]
    assert not any(bool(r.diverged.any()) for r in runs.values())
    assert errors[1] < errors[0] / 8  # RK4 in the plant step: ~16x per halving
    assert errors[1] < 1e-8


def test_the_gradient_flows_through_substeps():
    spec = RolloutSpec(robot=STIFF, T=0.02, substeps=3)
    q0 = torch.tensor([0.6, 0.4], dtype=D64, requires_grad=True)
    (grad,) = torch.autograd.grad(simulate(PD(), spec, q0=q0, compile=False).objective.sum(), q0)
    eps = 1e-6
    for i in range(2):
        step = torch.zeros(2, dtype=D64)
        step[i] = eps
        with torch.no_grad():
            up = simulate(PD(), spec, q0=q0 + step, compile=False).objective
            down = simulate(PD(), spec, q0=q0 - step, compile=False).objective
        assert float(grad[i]) == pytest.approx(float((up - down) / (2 * eps)), rel=1e-6)


@pytest.mark.slow
def test_compiled_equals_eager_with_substeps():
    spec = RolloutSpec(robot=STIFF, T=0.03, substeps=2, scenario=Scenario(disturbance_time=0.01))
    with torch.no_grad():
        eager = simulate(PD(), spec, compile=False)
        fast = simulate(PD(), spec, compile=True)
    assert fast.backend == "compiled"
    torch.testing.assert_close(fast.q, eager.q, rtol=0, atol=1e-10)
    torch.testing.assert_close(fast.rmse, eager.rmse, rtol=0, atol=1e-10)


# -- messages and the CLI ----------------------------------------------------------------------
def test_divergence_message_verbatim():
    assert divergence_message("pd", [None]) is None
    assert divergence_message("pd", [0.002]) == "controller pd diverged at t = 0.002 s (1 of 1 run)"
    assert (
        divergence_message("nnbc", [0.004, None, 0.001])
        == "controller nnbc diverged at t = 0.001 s (2 of 3 seeds)"
    )


def _config(tmp_path, damper, **sections) -> Path:
    data = {
        "name": "damper",
        "robot": {"urdf": str(damper), "q0": None},
        "sim": {"T": 0.01},
        "scenario": {"disturbance_amplitude": 0.1},
        "gains": {"rule": {"kind": "critically_damped", "omega": 10}},
        "baselines": {"controllers": ["ctc", "pd"]},
        "pretrain": {"methods": [], "horizon": 0.01},
        "output": {"figures": False, "tensorboard": False},
    }
    for key, value in sections.items():
        data[key] = {**data.get(key, {}), **value}
    path = tmp_path / "damper.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_an_unstable_plant_is_refused_before_the_run(tmp_path, damper):
    config = _config(tmp_path, damper, sim={"substeps": 1})
    out = tmp_path / "run"
    code, stdout, stderr = run_main(["--config", config, "--out", out, "--quiet"])
    assert code == 2 and stdout == "" and not out.exists()
    assert stderr == (
        "error: robot 'damper' is unstable even without a controller: joint 'hinge' damps at "
        "4e+03 1/s, rk4 needs a plant step < 0.696 ms but sim.dt / sim.substeps = 1 ms / 1; "
        "set sim.substeps: auto (= 3) or use sim.integrator: implicit_euler\n"
    )
    # the integrator that handles it, or enough substeps, are accepted
    load_config(config, ["sim.integrator=implicit_euler"])
    load_config(config, ["sim.substeps=2"])


def test_auto_substeps_run_says_so_and_reports_the_stiffness(tmp_path, damper):
    out = tmp_path / "run"
    code, _, stderr = run_main(["--config", _config(tmp_path, damper), "--out", out, "--quiet"])
    assert code == 0, stderr
    assert stderr == (
        "plant: joint hinge damps at 4e+03 1/s; rk4 with 3 substeps of 0.333 ms per control "
        "period\n"
    )
    m = json.loads((out / "metrics.json").read_text())
    st = m["stiffness"]
    assert st["substeps"] == 3 and st["plant_step"] == pytest.approx(1e-3 / 3)
    # PD's closed loop I s² + (D + K_d) s + K_p with the rule's K_p = 100 I, K_d = 20 I
    b, c = (DAMPING + 20 * IZZ) / IZZ, 100.0
    assert st["closed_loop_rate"]["pd"] == pytest.approx((b + math.sqrt(b * b - 4 * c)) / 2)
    assert st["rate"] == pytest.approx(DAMPING / IZZ) and st["joint"] == "hinge"
    assert st["stable_step"] == pytest.approx(DAMPING_LIMITS["rk4"] * IZZ / DAMPING)
    assert m["controllers"]["pd"]["diverged_at"] == [None]
    results = (out / "results.md").read_text()
    assert (
        "Plant stiffness: fastest damped mode 4e+03 1/s (joint hinge); rk4 is stable on it for "
        "plant steps < 0.696 ms; 3 substep(s) of 0.333 ms per control period." in results
    )
    # the resolved config holds the rule's gains: K_p = I ω², K_d = 2 I ω
    resolved = yaml.safe_load((out / "config.yaml").read_text())["gains"]
    assert resolved["kp"] == [pytest.approx(IZZ * 100)] and resolved["kt"] == 20.0


def test_a_diverging_controller_and_a_non_finite_pretraining_say_so(tmp_path, damper):
    config = _config(
        tmp_path,
        damper,
        gains={"rule": None, "kp": 1e9, "kd": 1.0, "kc": 1.0, "kt": 1.0, "k": 1.0, "lam": 1.0},
        plant={"torque_limits": "none"},  # the URDF's 10 N·m effort would tame PD's 1e9
        baselines={"controllers": ["pd"]},
        pretrain={
            "methods": ["acroa"],
            "seeds": 1,
            "evaluations": 8,
            "options": {"acroa": {"reac_num": 4, "iterations": 2}},
        },
        network={"weight_range": [1e9, 2e9], "width_range": [100, 200]},
    )
    out = tmp_path / "run"
    code, _, stderr = run_main(["--config", config, "--out", out, "--quiet"])
    assert code == 0, stderr
    m = json.loads((out / "metrics.json").read_text())
    (t_pd,) = m["controllers"]["pd"]["diverged_at"]
    t_arnac = min(m["controllers"]["arnac"]["diverged_at"])
    assert stderr.splitlines()[1:] == [
        f"warning: controller pd diverged at t = {t_pd:g} s (1 of 1 run)",
        f"warning: controller arnac diverged at t = {t_arnac:g} s (1 of 1 run)",
        "error: pretrain acroa: best J = inf (no candidate stayed finite); rbf_arnac.pt not "
        "written",
    ]
    assert not (out / "rbf_arnac.pt").exists()
    assert m["pretrain"]["acroa"]["checkpoint"] is None
    results = (out / "results.md").read_text()
    head = results.split("## RMSE")[0]
    assert f"> **Warning:** controller pd diverged at t = {t_pd:g} s (1 of 1 run)." in head


# -- the gains rule ----------------------------------------------------------------------------
def test_gains_rule_reproduces_the_panda_numbers_and_fits_any_arm():
    panda = load_config(ROOT / "configs" / "panda.yaml")
    old_kp = (145.5, 279.1, 141.8, 100.0, 3.58, 5.30, 0.668)  # panda.yaml's hand-computed rule
    assert panda.gains.kp == pytest.approx(old_kp, rel=2e-3)
    assert (panda.gains.kc, panda.gains.kt, panda.gains.lam) == (100.0, 20.0, 5.0)
    ur5 = load_config(ROOT / "configs" / "panda.yaml", ["robot.urdf=ur5", "robot.end_link=null"])
    assert len(ur5.gains.kp) == 6 and ur5.gains.k == ur5.gains.kd
    robot = load_robot("ur5")
    m = robot.mass_matrix(configurations(robot, 0)[0]).diagonal()
    assert ur5.gains.kp == pytest.approx((m * 100).tolist(), rel=1e-12)


def test_gains_rule_on_continuous_joints_is_finite():
    """The two-link arm's joints are continuous (±inf limits): q_mid = 0 there."""
    c = from_dict({"gains": {"rule": {"omega": 4.0}}})
    Experiment(c)
    m = TwoLinkArm().mass_matrix(torch.zeros(2, dtype=D64)).diagonal()
    assert c.gains.kd == pytest.approx((8.0 * m).tolist(), rel=1e-12)
    assert all(math.isfinite(v) for v in c.gains.kp)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("sim: {substeps: 0}", "config key 'sim.substeps' must be auto or a whole number >= 1"),
        ("sim: {substeps: often}", "config key 'sim.substeps' must be auto or a whole number"),
        ("gains: {rule: {omega: -1}}", "config key 'gains.rule.omega' must be > 0, got -1.0"),
        ("gains: {rule: {kind: stiff}}", "config key 'gains.rule.kind': unknown name 'stiff'"),
    ],
)
def test_bad_stiffness_settings_are_refused(text, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        from_dict(yaml.safe_load(text))
