"""The gaps between simulation and a real arm (issue 35): sensor noise and quantisation,
actuation delay, plant model error. Each term is checked against an independent answer: a
NumPy per-step loop of the two-link arm in closed form (noise, quantisation, delay), the
closed-form masses and Pinocchio with scaled inertias (model error); the compiled loop against
the eager one; the defaults against the paper's table (test_golden.py)."""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from pathlib import Path

import numpy as np
import pytest
import torch

from arnac_torch import PD, simulate
from arnac_torch.pipeline.config import ConfigError
from arnac_torch.pipeline.experiment import Experiment, load
from arnac_torch.pipeline.margins import MarginProbe, largest_passing, last_before_failure, margins
from arnac_torch.robots import ModelError, TwoLinkArm, load_robot, with_model_error
from arnac_torch.sim.scenario import Scenario
from arnac_torch.sim.sensors import Noise, Quantisation, Sensors, measure, noise_series

D64 = torch.float64
ASSETS = Path(__file__).parent / "assets"
TINY = Path(__file__).parent / "configs" / "tiny.yaml"
QUIET = dict(payload_time=None, disturbance_time=None)  # friction on, no events


# -- an independent two-link arm: the paper's closed form (corrected G1), NumPy, RK4 ------------
def np_dynamics(q, qd, tau, m1=2.0, m2=1.0, l1=0.8, l2=1.0, g=9.81, v=(10.0, 3.0), c=(0.4, 0.1)):
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    m11 = (m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2
    m12 = m2 * l2**2 + m2 * l1 * l2 * c2
    mass = np.array([[m11, m12], [m12, m2 * l2**2]])
    h = m2 * l1 * l2 * s2
    coriolis = np.array([-h * qd[1] * (2 * qd[0] + qd[1]), h * qd[0] ** 2])
    c12 = math.cos(q[0] + q[1])
    gravity = np.array([(m1 + m2) * g * l1 * math.cos(q[0]) + m2 * g * l2 * c12, m2 * g * l2 * c12])
    friction = np.asarray(v) * qd + np.asarray(c) * np.sign(qd)
    return np.linalg.solve(mass, tau - coriolis - gravity - friction)


def np_rk4(q, qd, tau, dt, **model):
    k1v, k1a = qd, np_dynamics(q, qd, tau, **model)
    k2v, k2a = qd + dt / 2 * k1a, np_dynamics(q + dt / 2 * k1v, qd + dt / 2 * k1a, tau, **model)
    k3v, k3a = qd + dt / 2 * k2a, np_dynamics(q + dt / 2 * k2v, qd + dt / 2 * k2a, tau, **model)
    k4v, k4a = qd + dt * k3a, np_dynamics(q + dt * k3v, qd + dt * k3a, tau, **model)
    return (
        q + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v),
        qd + dt / 6 * (k1a + 2 * k2a + 2 * k3a + k4a),
    )


def np_pd_loop(
    reference, q0, dt, noise=None, resolution=0.0, delay=0, kp=(1400, 800), kd=(35, 20), substeps=1,
    **model,
):  # fmt: skip
    """PD (eq. 34) on the closed-form arm, one control period at a time: the law reads
    round((q + n_q)/res)·res and q̇ + n_q̇, its τ waits ``delay`` periods in a queue (zero
    torque before the first arrives). ``model``: np_dynamics' parameters (e.g. ``c``, the
    Coulomb terms). Returns the true q [S, 2], the applied τ [S, 2], RMSE."""
    q, qd = np.array(q0, dtype=float), np.zeros(2)
    queue = deque([np.zeros(2)] * delay)
    qs, taus = [], []
    for k in range(reference.shape[0]):
        q_seen, qd_seen = q.copy(), qd.copy()
        if noise is not None:
            q_seen, qd_seen = q + noise[k, 0], qd + noise[k, 1]
        if resolution:
            q_seen = np.round(q_seen / resolution) * resolution
        tau = np.asarray(kp) * (reference[k, 0] - q_seen) + np.asarray(kd) * (
            reference[k, 1] - qd_seen
        )
        queue.append(tau)
        applied = queue.popleft()
        qs.append(q.copy())
        taus.append(applied)
        for _ in range(substeps if k + 1 < reference.shape[0] else 0):
            q, qd = np_rk4(q, qd, applied, dt / substeps, **model)
    qs = np.array(qs)
    rmse = np.sqrt(np.mean((reference[:, 0] - qs) ** 2, axis=0))
    return qs, np.array(taus), rmse


def pd_rollout(scenario, batch=1, T=0.3, compile=False):
    with torch.no_grad():
        return simulate(PD(), T=T, batch=batch, scenario=scenario, compile=compile)


# -- measurement noise and quantisation --------------------------------------------------------
def test_noise_and_quantisation_match_a_numpy_loop_and_the_rmse_is_on_the_true_state():
    scenario = Scenario(
        **QUIET, noise=Noise(q=2e-3, qd=(0.05, 0.02), seed=7), quantisation=Quantisation(q=1e-3)
    )
    run = pd_rollout(scenario, batch=2)
    reference = run.reference[0].numpy()
    for b in range(2):
        draws = noise_series(scenario.noise, 2, reference.shape[0], 2, D64, "cpu")[:, b].numpy()
        qs, taus, rmse = np_pd_loop(reference, (0.6, 0.4), 1e-3, draws, resolution=1e-3)
        np.testing.assert_allclose(run.q[b].numpy(), qs, rtol=0, atol=1e-11)
        np.testing.assert_allclose(run.tau[b].numpy(), taus, rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(run.rmse[b].numpy(), rmse, rtol=1e-10)
        # the recorded measurement is what the law read: on the encoder's grid, q + n off grid
        counts = run.q_measured[b] / 1e-3
        torch.testing.assert_close(counts, counts.round(), rtol=0, atol=1e-9)
        offset = run.q_measured[b] - run.q[b]  # noise plus at most half a count
        assert offset.abs().max() <= 1e-3 / 2 + 6 * 2e-3
        torch.testing.assert_close(run.qd_measured[b] - run.qd[b], torch.as_tensor(draws[:, 1]))
    clean = pd_rollout(Scenario(**QUIET))
    assert clean.q_measured is None and not torch.equal(clean.rmse[0], run.rmse[0])


def test_quantisation_is_exact_forward_and_passes_the_gradient_through():
    q = torch.tensor([[0.12345, -0.6789]], dtype=D64, requires_grad=True)
    noise = torch.zeros(1, 2, 2, dtype=D64)
    seen, _ = measure(q, torch.zeros_like(q), noise, Sensors(torch.tensor([1e-2, 0.0], dtype=D64)))
    assert seen[0, 0].item() == round(0.12345 / 1e-2) * 1e-2 and seen[0, 1].item() == -0.6789
    seen.sum().backward()
    assert q.grad.tolist() == [[1.0, 1.0]]


def test_noise_is_seeded_and_a_robots_series_does_not_depend_on_the_batch():
    noise = Noise(q=1e-3, qd=1e-2, seed=11)
    three = noise_series(noise, 3, 50, 2, D64, "cpu")
    one = noise_series(noise, 1, 50, 2, D64, "cpu")
    assert torch.equal(three[:, :1], one) and not torch.equal(three[:, 0], three[:, 1])
    assert not torch.equal(noise_series(Noise(q=1e-3, seed=12), 1, 50, 2, D64, "cpu"), one)
    per_joint = noise_series(Noise(q=(0.0, 1.0)), 1, 4000, 2, D64, "cpu")
    assert torch.all(per_joint[:, 0, 0, 0] == 0) and 0.95 < per_joint[:, 0, 0, 1].std() < 1.05
    scenario = Scenario(**QUIET, noise=noise)
    assert torch.equal(pd_rollout(scenario, T=0.05).q, pd_rollout(scenario, T=0.05).q)


# -- actuation delay ---------------------------------------------------------------------------
@pytest.mark.parametrize("delay", [1, 3])
def test_delay_matches_a_numpy_queue_and_the_first_torques_are_zero(delay):
    run = pd_rollout(Scenario(**QUIET, delay=delay))
    qs, taus, rmse = np_pd_loop(run.reference[0].numpy(), (0.6, 0.4), 1e-3, delay=delay)
    np.testing.assert_allclose(run.q[0].numpy(), qs, rtol=0, atol=1e-11)
    np.testing.assert_allclose(run.tau[0].numpy(), taus, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(run.rmse[0].numpy(), rmse, rtol=1e-10)
    assert torch.all(run.tau[0, :delay] == 0) and torch.all(run.tau[0, delay] != 0)


def test_no_delay_and_no_noise_is_the_perfect_loop_bit_for_bit():
    plain = pd_rollout(Scenario(**QUIET), T=0.1)
    zero = pd_rollout(Scenario(**QUIET, delay=0, noise=Noise(q=0.0)), T=0.1)
    assert torch.equal(plain.q, zero.q) and torch.equal(plain.tau, zero.tau)
    with pytest.raises(ValueError, match="scenario.delay must be a whole number"):
        Scenario(delay=-1)


@pytest.mark.slow
def test_the_compiled_loop_equals_the_eager_one_with_noise_quantisation_and_delay():
    scenario = Scenario(
        noise=Noise(q=1e-3, qd=1e-2, seed=3), quantisation=Quantisation(1e-3), delay=2
    )
    for record in (True, False):
        with torch.no_grad():
            eager = simulate(PD(), T=0.2, batch=3, scenario=scenario, compile=False, record=record)
            fast = simulate(PD(), T=0.2, batch=3, scenario=scenario, compile=True, record=record)
        assert fast.backend == "compiled"
        torch.testing.assert_close(fast.rmse, eager.rmse, rtol=0, atol=1e-10)
        if record:
            torch.testing.assert_close(fast.q, eager.q, rtol=0, atol=1e-10)
            torch.testing.assert_close(fast.q_measured, eager.q_measured, rtol=0, atol=1e-10)


# -- plant model error -------------------------------------------------------------------------
def test_two_link_model_error_is_the_closed_form_with_scaled_masses_and_friction():
    error = ModelError(mass=(1.2, 0.8), viscous=0.5, coulomb=(2.0, 1.0))
    plant = with_model_error(TwoLinkArm(), error)
    gen = torch.Generator().manual_seed(0)
    q, qd, tau = (torch.randn(5, 2, dtype=D64, generator=gen) for _ in range(3))
    for payload in (0.0, 0.5):  # the payload adds on top of the scaled tip mass
        got = plant.forward_dynamics(q, qd, tau, payload)
        for k in range(5):
            want = np_dynamics(
                q[k].numpy(), qd[k].numpy(), tau[k].numpy(), m1=2.4, m2=0.8 + payload,
                v=(5.0, 1.5), c=(0.8, 0.1),
            )  # fmt: skip
            np.testing.assert_allclose(got[k].numpy(), want, rtol=1e-12)
    arm = TwoLinkArm()
    assert with_model_error(arm, ModelError()) is arm  # every factor 1: the model itself
    with pytest.raises(ValueError, match="closed-form two_link arm has point masses"):
        with_model_error(TwoLinkArm(), ModelError(inertia=1.1))
    with pytest.raises(ValueError, match=r"model_error.mass needs a number or 2 factors"):
        with_model_error(TwoLinkArm(), ModelError(mass=(1.0, 1.0, 1.0)))
    with pytest.raises(ValueError, match="must be finite and > 0"):
        with_model_error(TwoLinkArm(), ModelError(mass=0.0))


def test_rigid_body_model_error_matches_pinocchio_with_scaled_inertias():
    pin = pytest.importorskip("pinocchio")
    robot = load_robot(str(ASSETS / "test_arm.urdf"), "flange")
    n = robot.dof
    mass, com, inertia = (np.linspace(0.7, 1.3, n) + 0.01 * i for i in range(3))
    error = ModelError(mass=mass.tolist(), com=com.tolist(), inertia=inertia.tolist(), viscous=2.0)
    plant = with_model_error(robot, error)
    full = pin.buildModelFromUrdf(str(robot.chain.path))  # off-chain joints locked, as ours
    lock = [full.getJointId(name) for name in full.names[1:] if name not in robot.joint_names]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    assert tuple(model.names[1:]) == robot.joint_names
    model.gravity.linear = robot.gravity_vector.numpy().copy()
    for i in range(n):
        body = model.inertias[i + 1]
        model.inertias[i + 1] = pin.Inertia(
            body.mass * mass[i], body.lever * com[i], body.inertia * inertia[i]
        )
    data = model.createData()
    gen = torch.Generator().manual_seed(1)
    q, qd, tau = (torch.randn(4, n, dtype=D64, generator=gen) for _ in range(3))
    got_m = plant.mass_matrix(q)
    got_fd = plant.forward_dynamics(q, qd, tau, friction=False)
    for k in range(4):
        x, v, t = (a[k].numpy() for a in (q, qd, tau))
        x = pin.integrate(model, pin.neutral(model), x)  # a continuous joint is (cos, sin)
        m = pin.crba(model, data, x)
        np.testing.assert_allclose(
            got_m[k].numpy(), np.triu(m) + np.triu(m, 1).T, rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(
            got_fd[k].numpy(), pin.aba(model, data, x, v, t), rtol=1e-10, atol=1e-10
        )
    torch.testing.assert_close(plant.viscous, 2.0 * robot.viscous)
    assert not torch.allclose(robot.mass_matrix(q), got_m)  # the design model is untouched


def test_the_config_deploys_on_the_erred_plant_and_keeps_the_design_model():
    config = load(
        TINY, ["plant.model_error.mass=[1.3, 0.7]", "scenario.delay=1", "scenario.noise.q=1e-3"]
    )
    exp = Experiment(config)
    assert exp.plant_robot.m1 == pytest.approx(2.6) and exp.plant_robot.m2 == pytest.approx(0.7)
    assert exp.robot.m1 == 2.0 and exp.problem.rollout.robot.m1 == 2.0  # design and pretraining
    assert exp.deploy_spec().robot is exp.plant_robot
    assert exp.problem.rollout.scenario.delay == 0 and not exp.problem.rollout.scenario.sensing
    assert exp.spec.scenario.delay == 1 and exp.spec.scenario.noise.q == 1e-3
    with pytest.raises(ConfigError, match=r"'plant.model_error.mass' has 3 entries"):
        load(TINY, ["plant.model_error.mass=[1, 1, 1]"])
    with pytest.raises(ConfigError, match=r"plant.model_error.com"):
        load(TINY, ["plant.model_error.com=1.1"])
    with pytest.raises(ConfigError, match=r"scenario.noise.q"):
        load(TINY, ["scenario.noise.q=-1"])


# -- margins -----------------------------------------------------------------------------------
@pytest.mark.parametrize("answer", [None, 0, 1, 6, 7, 12, 20])
def test_bisection_finds_the_largest_passing_delay_of_a_monotone_test(answer):
    def passes(d):
        return answer is not None and d <= answer

    found, censored, tried = largest_passing(passes, 20)
    assert found == answer and censored == (answer == 20)
    assert len(tried) <= 2 + math.ceil(math.log2(20))


def test_the_delay_margin_is_the_largest_delay_a_scan_finds_passing():
    """A linear scan over every d (the brute-force answer) against the bisection's."""
    margins = ["margins.rmse_bound=0.15", "margins.delay_max=20", "margins.horizon=0.3"]
    exp = Experiment(load(TINY, ["sim.T=0.3", *margins]))
    probe = MarginProbe(exp, exp.controller("pd"), 1)
    scan = []
    for d in range(21):
        with torch.no_grad():
            spec = exp.deploy_spec().replace(T=0.3, scenario=Scenario(**QUIET, delay=d))
            scan.append(float(simulate(PD(), spec, compile=False).rmse.max()))
    passing = [d for d, worst in enumerate(scan) if worst <= 0.15]
    assert passing == list(range(len(passing)))  # the monotone case the bisection assumes
    bisected = MarginProbe(exp, exp.controller("pd"), 1, stack=False).delay_margin()
    scanned = probe.delay_margin()  # every d as one block of one batched rollout
    assert scanned.tried == list(range(21)) and len(bisected.tried) < 10
    for margin in (bisected, scanned):
        assert margin.periods == passing[-1] and 0 < margin.periods < 20 and not margin.censored
        assert margin.seconds == pytest.approx(margin.periods * 1e-3)
        assert margin.worst_rmse == pytest.approx([scan[d] for d in margin.tried], rel=1e-12)


def test_the_scanned_delay_margin_stops_at_the_first_failure():
    """No monotonicity assumed: a pass after a failure does not extend the margin."""
    assert last_before_failure([True, True, False, True]) == 1
    assert last_before_failure([False, True]) is None
    assert last_before_failure([True, True, True]) == 2


def test_margins_in_one_batch_are_those_of_one_rollout_each():
    """Every margin of a population (NNBC's two random networks, as deployed) from one batched
    rollout of the tiled controller against the same margins rolled out one after another."""
    settings = ["margins.noise_q=[0, 0.002]", "margins.draws=3", "margins.rmse_bound=0.3"]
    ranges = ["scenario.randomize.mass=[0.5, 1.5]", "scenario.randomize.delay=[0, 30]"]
    extra = ["margins.delay_max=24", "margins.horizon=0.3", "scenario.randomize.noise_q=[0, 0.002]"]
    exp = Experiment(load(TINY, ["sim.T=0.3", *settings, *ranges, *extra]))
    controller = exp.controller("nnbc", exp.random_networks([0, 1]))
    one_by_one = margins(exp, controller, 2, stack=False)
    batched = margins(exp, controller, 2)
    assert batched.delay.tried == list(range(25)) and one_by_one.delay.tried[:2] == [0, 24]
    assert batched.delay.periods == one_by_one.delay.periods
    assert 0 < batched.delay.periods < 24 and not batched.delay.censored  # a failure inside
    alone = MarginProbe(exp, controller, 2, stack=False)
    for d, case in enumerate(alone.delay_cases()):  # every block against its own rollout
        worst = float(alone.one(*case).rmse.max())
        assert batched.delay.worst_rmse[d] == pytest.approx(worst, rel=1e-12)
    assert np.allclose(batched.noise.rmse, one_by_one.noise.rmse, rtol=1e-12, atol=0)
    assert batched.noise.diverged == one_by_one.noise.diverged
    a, b = batched.failure, one_by_one.failure
    assert a.worst_rmse == pytest.approx(b.worst_rmse, rel=1e-12) and len(a.worst_rmse) == 6
    assert (a.failed, a.diverged, a.rollouts) == (b.failed, b.diverged, b.rollouts)


def test_noise_sensitivity_and_failure_rate_are_their_rollouts():
    settings = ["margins.noise_q=[0, 0.002]", "margins.draws=3", "margins.rmse_bound=0.2"]
    ranges = ["scenario.randomize.mass=[0.5, 1.5]", "scenario.randomize.delay=[0, 30]"]
    exp = Experiment(load(TINY, ["sim.T=0.3", *settings, *ranges]))
    probe = MarginProbe(exp, exp.controller("pd"), 1, stack=False)  # bit for bit: one each
    curve = probe.noise_sensitivity()
    with torch.no_grad():
        nominal = simulate(PD(), exp.deploy_spec(), compile=False, record=False)
        noisy_spec = exp.deploy_spec().replace(
            scenario=Scenario(**QUIET, noise=Noise(q=0.002, qd=0.02))
        )
        noisy = simulate(PD(), noisy_spec, compile=False, record=False)
    assert curve.rmse[0] == nominal.rmse[0].tolist()  # σ = 0: the deployed rollout itself
    assert curve.rmse[1] == pytest.approx(noisy.rmse[0].tolist(), rel=1e-12)
    assert curve.sigma_qd == pytest.approx([0.0, 0.02]) and curve.diverged == [0.0, 0.0]
    rate = probe.failure_rate()
    failed = 0
    assert len(rate.worst_rmse) == 3
    for k in range(3):  # each held-out draw by hand: its numpy stream (seed 1000, k)
        rng = np.random.default_rng([1000, k])
        mass = rng.uniform(0.5, 1.5, 2)
        delay = int(rng.integers(0, 31))
        plant = with_model_error(TwoLinkArm(), ModelError(mass=tuple(mass.tolist())))
        spec = exp.deploy_spec().replace(robot=plant, scenario=Scenario(**QUIET, delay=delay))
        with torch.no_grad():
            worst = float(simulate(PD(), spec, compile=False, record=False).rmse.max())
        failed += not worst <= 0.2
        assert rate.worst_rmse[k] == pytest.approx(worst, rel=1e-12)
    assert (rate.failed, rate.rollouts, rate.draws, rate.seed) == (failed, 3, 3, 1000)
    assert rate.rate == failed / 3
    exp = Experiment(load(TINY, ["sim.T=0.3", *settings]))  # no ranges: no failure rate
    assert MarginProbe(exp, exp.controller("pd"), 1).failure_rate() is None


# -- the terms as sweep grid axes, on a real local Ray -----------------------------------------
@pytest.mark.slow  # a local Ray and two tiny cells
def test_the_terms_are_sweep_axes_and_each_cell_runs_its_own(tmp_path):
    pytest.importorskip("ray")
    import contextlib
    import io
    import json

    from arnac_torch.pipeline import sweep

    spec = tmp_path / "s.yaml"
    spec.write_text(
        f"base: {TINY}\ngrid:\n  scenario.delay: [0, 3]\n"
        "  plant.model_error.mass: [[1.3, 0.7]]\n  scenario.noise.q: [0.001]\n"
        "  output.figures: [false]\n  output.tensorboard: [false]\n"
        "  baselines.controllers: [[pd]]\n  pretrain.methods: [[acroa]]\ncell:\n  num_cpus: 1\n"
    )
    out = tmp_path / "out"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = sweep.main(["--config", str(spec), "--out", str(out), "--quiet"])
    assert code == 0
    cells = json.loads((out / "cells.json").read_text())
    assert sorted(c["scenario.delay"] for c in cells.values()) == [0, 3]
    rmse = {}
    for cell_id, overrides in cells.items():
        metrics = json.loads((out / "cells" / cell_id / "metrics.json").read_text())
        delay = overrides["scenario.delay"]
        assert metrics["scenario"].get("delay", 0) == delay
        assert metrics["scenario"]["noise"]["q"] == 0.001
        assert metrics["model_error"]["mass"] == [1.3, 0.7]
        rmse[delay] = metrics["controllers"]["pd"]["rmse"]
        # the same cell, deployed here without Ray: the same numbers
        sets = [
            f"scenario.delay={delay}",
            "plant.model_error.mass=[1.3, 0.7]",
            "scenario.noise.q=1e-3",
        ]
        exp = Experiment(load(TINY, sets))
        direct = exp.deploy(exp.controller("pd"), 1)
        assert rmse[delay] == direct.rmse[0].tolist()
    assert rmse[0] != rmse[3]


# -- robust pretraining and tuning over K draws --------------------------------------------------
def test_robust_pretraining_scores_the_mean_or_cvar_of_j_over_hand_built_draws():
    ranges = ["scenario.randomize.mass=[0.6, 1.4]", "scenario.randomize.delay=[0, 2]"]
    exp = Experiment(load(TINY, [*ranges, "scenario.randomize.draws=3"]))
    problem = exp.problem
    molecules = problem.sample(4, torch.Generator().manual_seed(5))
    per_draw = []
    for k in range(3):  # draw k of seed 0 by hand: its numpy stream, the terms in order
        rng = np.random.default_rng([0, k])
        mass = rng.uniform(0.6, 1.4, 2)
        delay = int(rng.integers(0, 3))
        plant = TwoLinkArm(m1=2.0 * mass[0], m2=1.0 * mass[1])
        scenario = dataclasses.replace(problem.rollout.scenario, delay=delay)
        nominal = dataclasses.replace(problem, draws=(), rollout=problem.rollout.replace(
            robot=plant, scenario=scenario))  # fmt: skip
        per_draw.append(nominal(molecules))
    per_draw = torch.stack(per_draw)
    torch.testing.assert_close(problem(molecules), per_draw.mean(0), rtol=1e-12, atol=0)
    cvar = Experiment(
        load(TINY, [*ranges, "scenario.randomize.draws=3", "scenario.randomize.objective=cvar",
                    "scenario.randomize.cvar_alpha=0.5"])
    ).problem  # fmt: skip
    worst_two = per_draw.sort(0, descending=True).values[:2].mean(0)
    torch.testing.assert_close(cvar(molecules), worst_two, rtol=1e-12, atol=0)
    # the nominal problem is untouched without draws, and tuning scores the same draws
    assert Experiment(load(TINY, ranges)).problem.draws == ()
    tune = exp.tune_problem("pd")
    assert len(tune.draws) == 3 and tune.draws[1].robot.m1 == problem.draws[1].robot.m1
    with pytest.raises(ConfigError, match="randomize.draws': there is nothing to draw"):
        load(TINY, ["scenario.randomize.draws=3"])


def _all_terms_draws(count: int, T: float = 0.3, robot=None):
    """``count`` draws of every randomised term at once, on a scenario with both events."""
    from arnac_torch.sim.randomize import Ranges, draw_specs
    from arnac_torch.sim.simulation import RolloutSpec

    ranges = Ranges(mass=(0.8, 1.2), viscous=(0.8, 1.2), coulomb=(0.5, 1.5),
                    noise_q=(0.0, 1e-4), noise_qd=(0.0, 0.02), delay=(0, 3),
                    payload_mass=(0.2, 0.8), payload_time=(0.05, 0.2),
                    disturbance_amplitude=(0.5, 1.5))  # fmt: skip
    base = RolloutSpec(T=T, scenario=Scenario(payload_time=0.1, disturbance_time=0.15))
    if robot is not None:
        base = base.replace(robot=robot)
    return draw_specs(base, ranges, seed=3, count=count)


def _population(count: int, batch_tiles: int = 1):
    from arnac_torch import GAINS, AdaptiveRBF
    from arnac_torch.controllers.rbfnn import RBFNN

    vectors = RBFNN.random(10, 8, 2, population=count, generator=torch.Generator().manual_seed(0))
    vectors = vectors.to_vector().repeat(batch_tiles, 1)
    return AdaptiveRBF.from_gains(GAINS, RBFNN.from_vector(vectors, 10, 8, 2))


@pytest.mark.parametrize("compile", [False, True], ids=["eager", "compiled"])
def test_k_draws_in_one_batch_are_each_draws_own_rollout_bit_for_bit(compile):
    """Masses, friction, noise, delays (0-3 periods, differing), payload and disturbance all
    drawn: the K blocks of one batched rollout equal the K rollouts one after another."""
    from arnac_torch.sim.randomize import stack_specs

    specs = list(_all_terms_draws(4))
    assert len({s.scenario.delay for s in specs}) > 1  # the per-robot delay is exercised
    # one draw reads its encoders perfectly: its block is measured with zero noise in the batch
    specs[1] = specs[1].replace(scenario=dataclasses.replace(specs[1].scenario, noise=Noise()))
    spec = stack_specs(specs, 3)
    assert spec is not None and spec.robot.batched
    one = [simulate(_population(3), s, batch=3, compile=compile) for s in specs]
    batched = simulate(_population(3, 4), spec, batch=12, compile=compile)
    assert batched.backend == ("compiled" if compile else "eager")
    assert torch.equal(batched.rmse, torch.cat([r.rmse for r in one]))
    assert torch.equal(batched.objective, torch.cat([r.objective for r in one]))
    if not compile:  # the recorded series too: the true and measured state, τ, y(ϑ)
        one = [simulate(_population(3), s, batch=3, record=True) for s in specs]
        batched = simulate(_population(3, 4), spec, batch=12, record=True)
        for field in ("q", "tau", "y_hat", "y_true"):
            assert torch.equal(getattr(batched, field),
                               torch.cat([getattr(r, field) for r in one])), field  # fmt: skip
        # the perfect draw's own rollout records no measured series: the batch records its truth
        measured = [(r.q, r.qd) if r.q_measured is None else (r.q_measured, r.qd_measured)
                    for r in one]  # fmt: skip
        assert one[1].q_measured is None
        assert torch.equal(batched.q_measured, torch.cat([m[0] for m in measured]))
        assert torch.equal(batched.qd_measured, torch.cat([m[1] for m in measured]))


@pytest.mark.parametrize("compile", [False, True], ids=["eager", "compiled"])
def test_urdf_arms_with_scaled_links_share_one_batch_bit_for_bit(compile):
    """A URDF arm's draws of every link term (mass, COM, inertia, both frictions) and of the
    scenario terms: each block of the one batched rollout (per-robot links, stack_arms) is its
    draw's own rollout on its own scaled arm, to the bit, and records the same y(ϑ)."""
    from arnac_torch.sim.randomize import Ranges, draw_specs, stack_specs
    from arnac_torch.sim.simulation import RolloutSpec

    ranges = Ranges(mass=(0.8, 1.2), com=(0.9, 1.1), inertia=(0.7, 1.3), viscous=(0.8, 1.2),
                    coulomb=(0.5, 1.5), noise_q=(0.0, 1e-4), delay=(0, 2),
                    payload_mass=(0.2, 0.8))  # fmt: skip
    robot = load_robot(str(ASSETS / "test_arm.urdf"), "flange")
    from arnac_torch.sim.trajectory import auto_trajectory

    events = Scenario(payload_time=0.1, disturbance_time=0.15, disturbance_amplitude=1.0)
    trajectory = auto_trajectory(robot.joint_limits, robot.velocity_limits)
    q0 = trajectory(torch.zeros((), dtype=torch.float64))[0] + 0.05
    base = RolloutSpec(T=0.2, robot=robot, scenario=events, trajectory=trajectory, q0=q0)
    specs = draw_specs(base, ranges, seed=5, count=3)
    spec = stack_specs(specs, 2)
    assert spec is not None and spec.robot.batched and spec.robot.per_robot.robots == 6
    law = PD(kp=60.0, kd=12.0)  # a number: any chain
    one = [simulate(law, s, batch=2, compile=compile, record=not compile) for s in specs]
    batched = simulate(law, spec, batch=6, compile=compile, record=not compile)
    assert batched.backend == ("compiled" if compile else "eager")
    for field in ("rmse", "objective") if compile else ("rmse", "q", "qd", "tau"):
        assert torch.equal(getattr(batched, field), torch.cat([getattr(r, field) for r in one]))
    if not compile:  # y(ϑ) of the true plant, recorded [B, S, n]: each robot on its own links
        from arnac_torch.sim.simulation import true_nonlinearity

        lam = torch.full((robot.dof,), 5.0, dtype=torch.float64)
        payload = torch.tensor(0.3, dtype=torch.float64)
        got = true_nonlinearity(spec.robot, specs[0].scenario, lam, batched.q, batched.qd,
                                batched.reference, payload)  # fmt: skip
        want = torch.cat([true_nonlinearity(s.robot, s.scenario, lam, r.q, r.qd, r.reference,
                                            payload)
                          for s, r in zip(specs, one, strict=True)])  # fmt: skip
        torch.testing.assert_close(got, want, rtol=1e-13, atol=1e-13)


def test_a_batch_of_arms_takes_each_arms_dynamics_and_refuses_other_shapes():
    """stack_arms: each robot's M, bias and friction are its own arm's (batch-major, the
    layout of any batch); inputs whose leading dimension is not the arms' raise one line; arms
    of other geometry do not stack."""
    from arnac_torch.robots.rigid_body import stack_arms

    robot = load_robot(str(ASSETS / "test_arm.urdf"), "flange")
    arms = [with_model_error(robot, ModelError(mass=f, com=1.1, inertia=(f, 1.0, 2.0 - f, 1.1),
                                               coulomb=f)) for f in (0.8, 1.3)]  # fmt: skip
    stacked = stack_arms(arms, 2)
    assert stacked is not None and stacked.per_robot.robots == 4
    n = robot.dof
    q = torch.randn(4, 5, n, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    qd = torch.randn_like(q)
    for name, args in (("mass_matrix", (q,)), ("bias_torque", (q, qd)), ("friction", (qd,)),
                       ("energy", (q, qd))):  # fmt: skip
        got = getattr(stacked, name)(*args)
        want = torch.cat([getattr(a.with_layout("batch_major"), name)(*(x[2 * k : 2 * k + 2]
                          for x in args)) for k, a in enumerate(arms)])  # fmt: skip
        assert torch.equal(got, want), name
    with pytest.raises(ValueError, match=rf"a batch of 4 arms takes \[4, \.\.\., {n}\] inputs, got "
                       r"a batch of \(5, 4\)"):  # fmt: skip
        stacked.mass_matrix(q.transpose(0, 1))
    with pytest.raises(ValueError, match="a batch of arms .* takes the batch-major layout"):
        stacked.with_layout("joint_major")
    assert stack_arms([robot, load_robot("two_link")], 2) is None
    with pytest.raises(ValueError, match="is a batch of arms .* before stacking them"):
        with_model_error(stacked, ModelError(mass=1.1))
    twin = load_robot(str(ASSETS / "test_arm.urdf"), "flange")  # loaded anew: equal, not same
    assert stack_arms([robot, twin], 1).per_robot.robots == 2
    assert stack_arms([robot, robot.with_layout("joint_major")], 2) is None


def test_draws_share_a_batch_only_where_the_plant_can():
    """The closed-form arm refuses its URDF twin in one batch (another model: stack_specs
    None, the draws run one after another); with its links as modelled, a URDF robot's draws of
    the scenario terms share one batch on the robot itself."""
    from arnac_torch.robots.model_error import stack_robots
    from arnac_torch.sim.randomize import Ranges, draw_specs, stack_specs
    from arnac_torch.sim.simulation import RolloutSpec

    urdf = load_robot("two_link")
    assert stack_robots([TwoLinkArm(), urdf], 2) is None
    base = RolloutSpec(T=0.2, robot=urdf, scenario=Scenario(**QUIET))
    specs = draw_specs(base, Ranges(delay=(0, 3), noise_q=(0.0, 1e-4)), seed=1, count=3)
    spec = stack_specs(specs, 2)
    assert spec is not None and spec.robot is urdf
    one = torch.cat([simulate(PD(), s, batch=2).rmse for s in specs])
    assert torch.equal(simulate(PD(), spec, batch=6).rmse, one)
    with pytest.raises(ValueError, match="3 draws x 2 robots runs 6 robots, not 4"):
        simulate(PD(), spec, batch=4)


def test_robust_tuning_and_gradient_pretraining_score_the_batch_as_the_draws_one_by_one():
    """TuneProblem over K draws (networks fixed: several robots per candidate) equals the mean
    of its K nominal problems; the differentiable pretraining objective's gradient too."""
    ranges = ["scenario.randomize.mass=[0.6, 1.4]", "scenario.randomize.delay=[0, 2]",
              "scenario.randomize.noise_qd=[0, 0.02]", "scenario.randomize.draws=3"]  # fmt: skip
    exp = Experiment(load(TINY, ranges))
    from arnac_torch.controllers.rbfnn import RBFNN

    networks = RBFNN.random(10, 8, 2, population=2, generator=torch.Generator().manual_seed(1))
    tune = exp.tune_problem("nnbc", networks=networks)
    assert tune.robots_per_candidate == 2
    X = tune.space.defaults().repeat(3, 1) * torch.tensor([[1.0], [0.8], [1.2]], dtype=D64)
    alone = [dataclasses.replace(tune, draws=(), rollout=d)(X) for d in tune.draws]
    torch.testing.assert_close(tune(X), torch.stack(alone).mean(0), rtol=1e-12, atol=0)

    problem = exp.problem
    molecules = problem.sample(3, torch.Generator().manual_seed(2)).requires_grad_(True)
    problem(molecules).sum().backward()
    batched = molecules.grad.clone()
    molecules.grad = None
    one_by_one = [dataclasses.replace(problem, draws=(), rollout=d) for d in problem.draws]
    torch.stack([p(molecules) for p in one_by_one]).mean(0).sum().backward()
    torch.testing.assert_close(batched, molecules.grad, rtol=1e-10, atol=1e-14)


# -- the table's discretisation error ------------------------------------------------------------
def test_the_discretisation_error_is_the_rmse_against_a_finer_numpy_loop():
    from arnac_torch.pipeline.margins import discretisation_error

    exp = Experiment(load(TINY, ["sim.T=0.3", "sim.reference_substeps=10"]))
    with torch.no_grad():
        deployed = exp.deploy(exp.controller("pd"), 1)
    found = discretisation_error(exp, exp.controller("pd"), 1, deployed)
    reference = deployed.reference[0].numpy()
    _, _, coarse = np_pd_loop(reference, (0.6, 0.4), 1e-3)
    _, _, fine = np_pd_loop(reference, (0.6, 0.4), 1e-3, substeps=10)
    assert found.reference_substeps == 10
    np.testing.assert_allclose(found.rmse_reference, fine, rtol=1e-10)
    np.testing.assert_allclose(found.relative_error, np.abs(coarse - fine) / fine, rtol=1e-3)
    assert 0 < max(found.relative_error) < 1e-4  # the paper's arm: RK4 at 1 ms is close


def test_evaluate_reports_the_discretisation_error_and_margins_as_train_does(tmp_path):
    """The same checkpoints, config, sim.reference_substeps and margins: evaluate's
    metrics.json carries train's discretisation error and margins, field for field (a table
    rerun from a run's checkpoints); another margins.seed draws other held-out plants."""
    import contextlib
    import io
    import json

    from arnac_torch.pipeline import evaluate, train

    settings = ["sim.T=0.2", "sim.reference_substeps=4", "output.figures=false",
                "output.tensorboard=false", "margins.enabled=true", "margins.delay_max=4",
                "margins.draws=2", "margins.rmse_bound=0.3", "scenario.randomize.mass=[0.7,1.3]",
                "scenario.randomize.delay=[0,6]"]  # fmt: skip
    sets = [a for s in settings for a in ("--set", s)]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert train.main(["--config", str(TINY), "--out", str(tmp_path / "t"), "--quiet",
                           *sets]) == 0  # fmt: skip
        checkpoints = [str(tmp_path / "t" / n) for n in ("rbf_arnac.pt", "ctrl_pd.pt")]
        assert evaluate.main(["--config", str(TINY), "--checkpoint", *checkpoints, "--out",
                              str(tmp_path / "e"), "--quiet", *sets]) == 0  # fmt: skip
    trained, evaluated = (json.loads((tmp_path / d / "metrics.json").read_text())["controllers"]
                          for d in ("t", "e"))  # fmt: skip
    for name in ("arnac", "pd"):
        assert evaluated[name]["discretisation"] == trained[name]["discretisation"]
        assert evaluated[name]["discretisation"]["reference_substeps"] == 4
        mine, theirs = (dict(r[name]["margins"], seconds=None) for r in (evaluated, trained))
        assert mine == theirs and mine["delay"]["tried"] == [0, 1, 2, 3, 4]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert evaluate.main(["--config", str(TINY), "--checkpoint", checkpoints[1], "--out",
                              str(tmp_path / "s"), "--quiet", *sets,
                              "--set", "margins.seed=2000"]) == 0  # fmt: skip
    other = json.loads((tmp_path / "s" / "metrics.json").read_text())["controllers"]["pd"]
    before = trained["pd"]["margins"]
    assert other["margins"]["failure"]["seed"] == 2000
    assert other["margins"]["failure"]["worst_rmse"] != before["failure"]["worst_rmse"]
    assert other["margins"]["delay"] == before["delay"]  # the same plant, other draws only
