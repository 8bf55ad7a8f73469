"""Closed-loop rollout (ZOH + RK4 / semi-implicit Euler), RMSE (eq. 31), objective (SPEC §4).

Every rollout here is short (T ≤ 2 s) and runs the eager reference loop (the ``sim`` fixture:
``simulate(..., compile=False)``); test_fast_path.py compares the compiled path with it.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import pytest
import torch

from arnac_torch import (
    PD,
    RBFNN,
    AdaptiveRBF,
    ComputedTorque,
    Controller,
    RolloutSpec,
    Scenario,
    SineSum,
    TwoLinkArm,
    auto_trajectory,
    load_robot,
    paper_trajectory,
    rmse,
    simulate,
)
from arnac_torch.sim.simulation import (
    INTEGRATORS,
    ClosedLoop,
    LoopState,
    StepInput,
    closed_loop_step,
    implicit_euler_step,
    rk4_step,
    rk4_stick_slip_step,
    run_steps,
    semi_implicit_euler_step,
    time_series,
)

D64 = torch.float64
TEST_ARM = Path(__file__).resolve().parent / "assets" / "test_arm.urdf"
EPS32 = torch.finfo(torch.float32).eps


def population(seed, size):
    return RBFNN.random(population=size, generator=torch.Generator().manual_seed(seed))


def trapezoid_bound(samples, dt, T):
    """|∫p − trapezoid(p)| ≤ T dt²/12 · max|p''|, p'' from second differences of the samples."""
    p2 = (samples[2:] - 2 * samples[1:-1] + samples[:-2]) / dt**2
    return T * dt**2 / 12 * p2.abs().max().item()


class BlowUp(Controller):
    """PD, except robot ``index`` gets 1e9 N·m from ``start`` steps on."""

    def __init__(self, index, start=0):
        super().__init__()
        self.pd, self.index, self.start = PD(), index, start

    def init_state(self, batch, dtype, device):
        return (torch.zeros(batch, dtype=dtype, device=device),)  # a step counter per robot

    def step(self, state, q, qd, reference, dt):
        tau, _, _ = self.pd.step((), q, qd, reference, dt)
        (count,) = state
        bad = (torch.arange(q.shape[0]) == self.index) & (count >= self.start)
        return torch.where(bad[:, None], 1e9, tau), (count + 1,), None


# -- RMSE and the recorded rollout ----------------------------------------------------------------
def test_rmse_hand_computed():
    error = torch.tensor([[[1.0, 2.0], [3.0, -2.0], [-1.0, 0.0], [1.0, 0.0]]], dtype=D64)
    # joint 1: sqrt((1 + 9 + 1 + 1) / 4) = sqrt 3; joint 2: sqrt((4 + 4 + 0 + 0) / 4) = sqrt 2
    torch.testing.assert_close(rmse(error), torch.tensor([[math.sqrt(3), math.sqrt(2)]], dtype=D64))
    torch.testing.assert_close(
        rmse(error[0], dim=0), torch.tensor([math.sqrt(3), math.sqrt(2)], dtype=D64)
    )


def test_rollout_shapes_metrics_and_recording(sim):
    T, dt, B = 0.05, 1e-3, 3
    q0 = torch.tensor([[0.6, 0.4], [0.0, 0.0], [-0.5, 1.0]], dtype=D64)
    qd0 = torch.tensor([[0.0, 0.0], [1.0, -1.0], [0.2, 0.3]], dtype=D64)
    calls = []
    pd = PD()
    r = sim(pd, T=T, dt=dt, batch=B, q0=q0, qd0=qd0, progress=calls.append, progress_every=20)
    S = 51  # T/dt + 1 samples
    for name in ("q", "qd", "tau", "error"):
        assert getattr(r, name).shape == (B, S, 2), name
        assert getattr(r, name).dtype == D64
    assert r.rmse.shape == (B, 2) and r.objective.shape == (B,) and r.diverged_at.shape == (B,)
    assert r.y_hat is None and r.y_true is None
    torch.testing.assert_close(r.times, torch.arange(S, dtype=D64) * dt, rtol=0, atol=1e-15)
    assert r.reference.shape == (B, S, 3, 2)  # [B, S, ...] as every recorded series
    for b in range(B):
        torch.testing.assert_close(r.reference[b], paper_trajectory()(r.times), rtol=0, atol=0)
    assert torch.equal(r.q[:, 0], q0) and torch.equal(r.qd[:, 0], qd0)
    assert torch.equal(r.error, r.reference[..., 0, :] - r.q)
    assert not r.diverged.any() and bool(torch.isinf(r.diverged_at).all())
    # eq. 31 over the recorded error and the SPEC §4 objective
    torch.testing.assert_close(r.rmse, rmse(r.error), rtol=1e-13, atol=0)
    torch.testing.assert_close(
        r.objective, (0.5 * r.error.square().sum(-1)).mean(-1), rtol=1e-13, atol=0
    )
    torch.testing.assert_close(r.running_rmse()[:, -1], r.rmse, rtol=1e-13, atol=0)
    # the recorded torque is the law at the recorded sample (ZOH input of that step)
    for k in (0, 17, S - 1):
        tau_k, _, _ = pd.step((), r.q[:, k], r.qd[:, k], r.reference[:, k], dt)
        assert torch.equal(r.tau[:, k], tau_k)
    assert sum(calls) == S and calls[0] == 20
    # record=False keeps the accumulators, bit for bit
    lean = sim(pd, T=T, dt=dt, batch=B, q0=q0, qd0=qd0, record=False)
    assert lean.q is None and lean.error is None
    assert torch.equal(lean.rmse, r.rmse) and torch.equal(lean.objective, r.objective)


def test_adaptive_rollout_records_estimate_and_true_nonlinearity(sim):
    arm, scenario = TwoLinkArm(), Scenario()
    ctrl = AdaptiveRBF(population(0, 2))
    r = sim(ctrl, T=0.02, batch=2, scenario=scenario)
    assert r.y_hat.shape == r.y_true.shape == (2, 21, 2)
    # y(ϑ) of eq. 12 at one sample, written out: M(q̈_d + Λε̇) + C(q̇_d + Λε) + G + F
    k = 11
    q, qd, ref = r.q[:, k], r.qd[:, k], r.reference[0, k]
    lam = torch.tensor([10.0, 5.0], dtype=D64)
    e, ed = ref[0] - q, ref[1] - qd
    expected = (
        (arm.mass_matrix(q) @ (ref[2] + lam * ed)[..., None])[..., 0]
        + (arm.coriolis(q, qd) @ (ref[1] + lam * e)[..., None])[..., 0]
        + arm.gravity(q)
        + arm.friction(qd)
    )
    torch.testing.assert_close(r.y_true[:, k].detach(), expected.detach(), rtol=1e-12, atol=1e-12)


# -- CTC on the exact model -----------------------------------------------------------------------
def linear_error(times, e0, ed0, kc, kt):
    """Solution of ë + K_t ė + K_c e = 0 per joint (exact feedback linearisation): [S, 2]."""
    out = []
    for i in range(2):
        a = torch.tensor([[0.0, 1.0], [-kc[i], -kt[i]]], dtype=D64)
        x0 = torch.stack((e0[i], ed0[i]))
        out.append((torch.linalg.matrix_exp(a * times[:, None, None]) @ x0)[:, 0])
    return torch.stack(out, -1)


def test_ctc_on_exact_model_follows_the_linear_error_dynamics(sim):
    """With M̂, Ĉ, Ĝ equal to the plant, ε obeys ë + K_t ė + K_c ε = 0 up to the zero-order hold.

    The ZOH holds τ_k over a step, so the residual is first order in dt: halving dt halves it.
    (It is ~1e-4 at dt = 1 ms even from an on-trajectory start, and the slow pole of joint 2 at
    s ≈ −2.46 leaves ~1e-3 of the initial error at t = 2 s, so a "< 1e-6 after 2 s" target is
    not reachable with these gains and this dt.)
    """
    ref0 = paper_trajectory()(torch.zeros((), dtype=D64))
    q0 = torch.tensor([0.6, 0.4], dtype=D64)
    kc, kt = (60.0, 80.0), (15.0, 35.0)
    residual = {}
    for dt in (2e-3, 1e-3):
        r = sim(
            ComputedTorque(model=TwoLinkArm()), scenario=Scenario.nominal(), T=1.0, dt=dt, q0=q0
        )
        expected = linear_error(r.times, ref0[0] - q0, ref0[1], kc, kt)
        residual[dt] = (r.error[0] - expected).abs().max().item()
        assert r.error[0, 0].abs().max() > 0.29  # the initial error really is there
    assert residual[1e-3] < 1e-3
    assert 1.8 < residual[2e-3] / residual[1e-3] < 2.2
    # A wrong nominal model (plant m2 = 1.5) does not linearise: its residual is far larger.
    nominal = ComputedTorque(model=TwoLinkArm())
    wrong = sim(nominal, robot=TwoLinkArm(m2=1.5), scenario=Scenario.nominal(), T=1.0)
    expected = linear_error(wrong.times, ref0[0] - q0, ref0[1], kc, kt)
    assert (wrong.error[0] - expected).abs().max().item() > 10 * residual[1e-3]


def test_ctc_on_exact_model_regulates_to_below_1e_6(sim):
    """Feedback linearisation is exact: at a set point (where the zero-order hold costs nothing)
    the error decays as the linear law says, to < 1e-6 once the transient has passed.

    Stiffer gains than the paper's (double pole at s = -20) keep the transient short; the
    claim under test is the exactness of the linearisation, not the paper's tuning.
    """
    half_pi = math.pi / 2
    setpoint = SineSum(
        amplitude=((0.2, -0.3),), frequency=((0.0, 0.0),), phase=((half_pi, half_pi),)
    )
    ctc = ComputedTorque(kc=(400.0, 400.0), kt=(40.0, 40.0), model=TwoLinkArm())
    r = sim(ctc, scenario=Scenario.nominal(), trajectory=setpoint, T=1.5)
    assert r.error[0, 0].abs().min() > 0.3  # starts far from the set point
    after = r.times > 1.0
    assert r.error[0, after].abs().max() < 1e-6
    # The wrong model (plant m2 = 1.5) leaves a steady gravity error far above that.
    wrong = sim(
        ctc, robot=TwoLinkArm(m2=1.5), scenario=Scenario.nominal(), trajectory=setpoint, T=1.5
    )
    assert wrong.error[0, after].abs().max() > 1e-3


# -- energy ---------------------------------------------------------------------------------------
def test_energy_conserved_by_rk4_and_not_by_semi_implicit_euler(sim, zero_torque):
    """No friction, τ = 0, no events: E(t) is constant; RK4 at 1 ms keeps it to < 1e-6."""
    arm = TwoLinkArm()
    drift = {}
    for integrator in ("rk4", "euler"):
        r = sim(zero_torque, scenario=Scenario.nominal(), T=2.0, integrator=integrator)
        energy = arm.energy(r.q[0], r.qd[0])
        drift[integrator] = ((energy - energy[0]).abs().max() / energy[0].abs()).item()
        assert r.qd.abs().max() > 5  # the arm really swings
    assert drift["rk4"] < 1e-6
    # semi-implicit Euler is first order: its energy error is O(dt), orders of magnitude worse
    assert drift["euler"] > 1e-4
    assert drift["euler"] > 1e3 * drift["rk4"]


def test_energy_lost_equals_friction_work(sim, zero_torque):
    """τ = 0, friction on: E(0) − E(T) = ∫ q̇ᵀF(q̇) dt (a wrong sign would miss by 2∫)."""
    arm, T = TwoLinkArm(), 0.5
    mismatch = {}
    for dt in (1e-3, 5e-4):
        r = sim(zero_torque, scenario=Scenario.design_model(), T=T, dt=dt)
        energy = arm.energy(r.q[0], r.qd[0])
        power = (r.qd[0] * arm.friction(r.qd[0])).sum(-1)
        work = torch.trapezoid(power, dx=dt).item()
        assert work > 1.0 and bool((power >= 0).all())  # friction only dissipates
        lost = (energy[0] - energy[-1]).item()
        mismatch[dt] = abs(lost - work)
        assert mismatch[dt] <= trapezoid_bound(power, dt, T), (dt, lost, work)
    # the mismatch is the quadrature error of the trapezoid rule: c·dt² + O(dt³), ratio 4
    assert 3.5 < mismatch[1e-3] / mismatch[5e-4] < 4.5


def test_energy_balance_with_control_friction_and_disturbance(sim):
    """E(T) − E(0) = Σ_k τ_kᵀ(q_{k+1} − q_k) − ∫ q̇ᵀ(F + u) dt.

    τ is held over each step, so its work is exactly τ_kᵀΔq_k; the rest is the trapezoid rule,
    whose error is second order in dt (RK4's is fourth order).
    """
    arm, T = TwoLinkArm(), 0.5
    scenario = Scenario(payload_time=None, disturbance_time=0.0)
    mismatch = {}
    for dt in (1e-3, 5e-4):
        r = sim(PD(), scenario=scenario, T=T, dt=dt)
        energy = arm.energy(r.q[0], r.qd[0])
        control_work = (r.tau[0, :-1] * r.q[0].diff(dim=0)).sum().item()
        power = (r.qd[0] * (arm.friction(r.qd[0]) + scenario.disturbance(r.times, 2))).sum(-1)
        other_work = torch.trapezoid(power, dx=dt).item()
        gained = (energy[-1] - energy[0]).item()
        assert abs(control_work) > 10 and abs(other_work) > 10
        mismatch[dt] = abs(gained - (control_work - other_work))
        assert mismatch[dt] <= trapezoid_bound(power, dt, T)
    assert 3.5 < mismatch[1e-3] / mismatch[5e-4] < 4.5  # c·dt² + O(dt³): ratio 4


# -- events inside the rollout --------------------------------------------------------------------
@pytest.mark.parametrize(
    "changed",
    [
        {"payload_time": 0.03, "disturbance_time": None},
        {"payload_time": None, "disturbance_time": 0.03},
    ],
)
def test_event_acts_from_the_step_starting_at_its_time(sim, changed):
    base = Scenario(friction=False, payload_time=None, disturbance_time=None)
    event = Scenario(friction=False, **changed)
    a = sim(PD(), scenario=base, T=0.05)
    b = sim(PD(), scenario=event, T=0.05)
    # step k = 30 starts at t = 0.03: samples 0..30 are untouched, sample 31 is not
    assert torch.equal(a.q[:, :31], b.q[:, :31]) and torch.equal(a.qd[:, :31], b.qd[:, :31])
    assert not torch.equal(a.qd[:, 31], b.qd[:, 31])


# -- batching, reproducibility, dtype -------------------------------------------------------------
def test_population_rollout_equals_separate_single_network_runs(sim):
    pop = population(1, 3)
    vectors = pop.to_vector().detach()
    batched = sim(AdaptiveRBF(pop), T=0.2, batch=3)
    assert not batched.diverged.any()
    for i in range(3):
        single = sim(AdaptiveRBF(RBFNN.from_vector(vectors[i])), T=0.2)
        for name in ("q", "qd", "tau", "y_hat", "y_true"):
            torch.testing.assert_close(
                getattr(batched, name)[i], getattr(single, name)[0], rtol=0, atol=1e-12, msg=name
            )
        torch.testing.assert_close(batched.objective[i], single.objective[0], rtol=1e-12, atol=0)
        torch.testing.assert_close(batched.rmse[i], single.rmse[0], rtol=1e-12, atol=0)


def test_shared_network_batch_equals_single_runs_per_initial_state(sim):
    q0 = torch.tensor([[0.6, 0.4], [0.3, 0.7]], dtype=D64)
    rbf = RBFNN.random(generator=torch.Generator().manual_seed(2))
    batched = sim(AdaptiveRBF(rbf), T=0.1, batch=2, q0=q0)
    for i in range(2):
        single = sim(AdaptiveRBF(rbf), T=0.1, q0=q0[i])
        torch.testing.assert_close(batched.q[i], single.q[0], rtol=0, atol=1e-12)


def test_same_seed_gives_bit_identical_rollouts(sim):
    a = sim(AdaptiveRBF(population(3, 2)), T=0.1, batch=2)
    b = sim(AdaptiveRBF(population(3, 2)), T=0.1, batch=2)
    c = sim(AdaptiveRBF(population(4, 2)), T=0.1, batch=2)
    for name in ("q", "qd", "tau", "y_hat", "objective", "rmse"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert not torch.equal(a.q, c.q)


@pytest.mark.parametrize(
    "controller", [PD, functools.partial(ComputedTorque, model=TwoLinkArm())], ids=["PD", "CTC"]
)
def test_float32_rollout_close_to_float64(sim, controller):
    """float32 rounds each step to 2⁻²³ relative; the closed loop is exponentially stable, so the
    rounding of S steps cannot add up to more than S · eps32 · max|q| (worst case, no damping)."""
    T, scenario = 0.5, Scenario()
    r64 = sim(controller(), scenario=scenario, T=T)
    r32 = sim(controller(), scenario=scenario, T=T, dtype=torch.float32)
    assert r32.q.dtype == torch.float32 and r32.rmse.dtype == torch.float32
    steps = round(T / 1e-3)
    tol = steps * EPS32 * r64.q.abs().max().item()
    assert (r32.q.double() - r64.q).abs().max().item() < tol
    assert (r32.rmse.double() - r64.rmse).abs().max().item() < tol
    assert (r32.q.double() - r64.q).abs().max().item() > 0  # it really ran in float32


# -- divergence -----------------------------------------------------------------------------------
def test_diverging_molecule_is_flagged_and_does_not_poison_the_batch(sim):
    vectors = population(5, 3).to_vector().detach()
    wild = vectors.clone()
    wild[1, 110:] *= 1e6  # Ŵ(0) of molecule 1 times 1e6
    good = sim(AdaptiveRBF(RBFNN.from_vector(vectors)), T=0.1, batch=3)
    bad = sim(AdaptiveRBF(RBFNN.from_vector(wild)), T=0.1, batch=3)
    assert not good.diverged.any()
    assert bad.diverged.tolist() == [False, True, False]
    assert 0 < bad.diverged_at[1].item() <= 0.1
    assert bad.objective[1].item() == math.inf and bool(torch.isinf(bad.rmse[1]).all())
    for i in (0, 2):
        for name in ("q", "qd", "tau", "y_hat"):
            assert torch.equal(getattr(bad, name)[i], getattr(good, name)[i]), name
        assert torch.equal(bad.objective[i], good.objective[i])
        assert torch.equal(bad.rmse[i], good.rmse[i])
    assert bool(torch.isfinite(bad.objective[[0, 2]]).all())
    # and the same as a batch that never held it
    without = sim(AdaptiveRBF(RBFNN.from_vector(vectors[[0, 2]])), T=0.1, batch=2)
    torch.testing.assert_close(bad.q[[0, 2]], without.q, rtol=0, atol=1e-12)
    torch.testing.assert_close(bad.objective[[0, 2]], without.objective, rtol=1e-12, atol=0)


def test_huge_torque_element_flagged_at_its_step_and_zeroed(sim):
    T, dt, start = 0.05, 1e-3, 20
    reference = sim(PD(), T=T, batch=3)
    r = sim(BlowUp(index=2, start=start), T=T, batch=3)
    assert r.diverged.tolist() == [False, False, True]
    # τ = 1e9 from the step starting at t = 0.02: the state leaves the envelope after that step
    at = r.diverged_at[2].item()
    assert start * dt < at <= T + 1e-12
    assert math.isclose(at / dt, round(at / dt), abs_tol=1e-9)
    assert r.objective[2].item() == math.inf
    assert torch.equal(r.q[:2], reference.q[:2]) and torch.equal(
        r.objective[:2], reference.objective[:2]
    )
    assert torch.equal(r.q[2, : start + 1], reference.q[2, : start + 1])
    after = round(at / dt) + 1
    assert bool((r.q[2, after:] == 0).all()) and bool(torch.isfinite(r.q).all())


# -- integrators and arguments --------------------------------------------------------------------
def test_semi_implicit_euler_close_to_rk4_first_order(sim):
    gap = {}
    for dt in (2e-3, 1e-3):
        rk4 = sim(PD(), scenario=Scenario.nominal(), T=0.3, dt=dt)
        euler = sim(PD(), scenario=Scenario.nominal(), T=0.3, dt=dt, integrator="euler")
        assert not euler.diverged.any()
        gap[dt] = (rk4.q - euler.q).abs().max().item()
    assert gap[1e-3] < 1e-2
    assert 1.8 < gap[2e-3] / gap[1e-3] < 2.2  # Euler's global error is O(dt)


def test_rk4_is_fourth_order_with_time_varying_disturbance(sim, zero_torque):
    """Open loop (τ = 0, no friction, u(t) of eq. 30 from t = 0): RK4's stages see u at t,
    t + dt/2 and t + dt, so the end state converges as dt⁴ (successive gaps shrink 16x)."""
    scenario = Scenario(friction=False, payload_time=None, disturbance_time=0.0)
    end = {}
    for dt in (4e-3, 2e-3, 1e-3):
        r = sim(zero_torque, scenario=scenario, T=0.4, dt=dt)
        end[dt] = torch.cat((r.q[0, -1], r.qd[0, -1]))
    coarse = (end[4e-3] - end[2e-3]).abs().max().item()
    fine = (end[2e-3] - end[1e-3]).abs().max().item()
    assert fine < 1e-8
    assert 12 < coarse / fine < 20


def test_invalid_arguments_raise(sim):
    with pytest.raises(ValueError, match="valid names: rk4, euler") as info:
        sim(PD(), T=0.01, integrator="rk45")
    assert "'rk45'" in str(info.value)
    for dt in (0.0, -1e-3, math.nan):
        with pytest.raises(ValueError, match="dt"):
            sim(PD(), T=0.01, dt=dt)
    with pytest.raises(ValueError, match="T"):
        sim(PD(), T=5e-4, dt=1e-3)
    with pytest.raises(ValueError, match="whole number of steps"):
        sim(PD(), T=0.0105, dt=1e-3)
    with pytest.raises(ValueError, match="batch"):
        sim(PD(), T=0.01, batch=0)


def test_non_differentiable_adaptive_rollout_builds_no_graph(sim):
    rbf = population(6, 2)
    assert all(p.requires_grad for p in rbf.parameters())
    r = sim(AdaptiveRBF(rbf), T=0.01, batch=2)
    assert not r.q.requires_grad
    assert not r.objective.requires_grad
    assert not r.tau.requires_grad


# -- the rollout description (RolloutSpec) and the backend choice ---------------------------------
def test_rollout_spec_and_keyword_changes_describe_the_same_rollout(sim):
    spec = RolloutSpec(scenario=Scenario.nominal(), T=0.02, q0=(0.5, -0.2))
    assert spec.steps == 20 and spec.robot.dof == 2
    a = sim(PD(), spec)
    b = sim(PD(), scenario=Scenario.nominal(), T=0.02, q0=(0.5, -0.2))
    for name in ("q", "qd", "tau", "rmse", "objective"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    # keyword changes replace fields of the given spec, which itself is left alone
    shorter = sim(PD(), spec, T=0.01, batch=2)
    assert shorter.q.shape == (2, 11, 2) and spec.T == 0.02
    assert torch.equal(shorter.q[0], a.q[0, :11])
    other = spec.replace(T=0.01, integrator="euler")
    assert (other.T, other.integrator, other.steps) == (0.01, "euler", 10)
    assert other.robot is spec.robot and other.scenario == spec.scenario and other.q0 == spec.q0
    # the default spec is the paper's experiment
    default = RolloutSpec()
    assert (default.T, default.dt, default.integrator, tuple(default.q0)) == (
        10.0,
        1e-3,
        "rk4",
        (0.6, 0.4),
    )
    assert isinstance(default.robot, TwoLinkArm) and default.scenario == Scenario()
    assert default.qd0 is None and default.dtype == D64 and default.divergence_limit == 1e3


class Silent(Controller):
    """τ = 0, a class of its own: no other test can have compiled its configuration."""

    def step(self, state, q, qd, reference, dt):
        return torch.zeros_like(q), state, None


def test_backends_and_removed_keywords():
    # "auto" runs a short rollout of a configuration never compiled on the eager loop
    r = simulate(Silent(), T=0.01, batch=5)
    assert r.backend == "eager"
    assert simulate(Silent(), T=0.01, batch=5, compile=False).backend == "eager"
    for old in ("native", "inductor", "eager", None):
        with pytest.raises(ValueError, match="compile must be True, False or 'auto'"):
            simulate(Silent(), T=0.01, compile=old)
    # the keywords of the old API are refused, not silently ignored
    with pytest.raises(TypeError, match="arm"):
        simulate(Silent(), T=0.01, arm=TwoLinkArm())
    with pytest.raises(TypeError, match="chunk"):
        simulate(Silent(), T=0.01, chunk=4)


def test_payload_and_disturbance_in_the_time_series():
    """What the loop consumes: payload 0.5 kg during the steps with t_k ≥ 3 s, u from t_k ≥ 6 s
    at the three RK4 stage times of each step."""
    spec = RolloutSpec()  # T = 10 s, dt = 1 ms
    times, inputs = time_series(spec)
    assert times.shape == (10001,) and inputs.payload.shape == (10001,)
    assert inputs.reference.shape == (10001, 1, 3, 2) and inputs.disturbance.shape == (10001, 3, 2)
    assert bool((inputs.payload[:3000] == 0).all()) and bool((inputs.payload[3000:] == 0.5).all())
    assert bool((inputs.disturbance[:6000] == 0).all())
    stage = times[6000] + torch.tensor([0.0, 0.5, 1.0], dtype=D64) * spec.dt
    torch.testing.assert_close(
        inputs.disturbance[6000], Scenario().disturbance(stage, 2, torch.full_like(stage, 6.0))
    )
    torch.testing.assert_close(inputs.reference[:, 0], paper_trajectory()(times), rtol=0, atol=0)
    assert torch.equal(inputs.time, times)
    at = inputs.at(3000)
    assert isinstance(at, StepInput) and at.payload == 0.5 and at.time == times[3000]


def test_payload_is_the_heavier_tip_in_closed_loop(sim):
    """A payload of 0.5 kg from t = 0 on the Table 1 arm is the arm with m2 = 1.5 kg."""
    events_off = Scenario(payload_time=None, disturbance_time=None)
    loaded = sim(PD(), scenario=Scenario(payload_time=0.0, disturbance_time=None), T=0.2)
    heavier = sim(PD(), robot=TwoLinkArm(m2=1.5), scenario=events_off, T=0.2)
    plain = sim(PD(), scenario=events_off, T=0.2)
    torch.testing.assert_close(loaded.q, heavier.q, rtol=0, atol=1e-12)
    torch.testing.assert_close(loaded.tau, heavier.tau, rtol=0, atol=1e-9)
    assert (loaded.q - plain.q).abs().max() > 1e-3  # and the payload does matter


# -- the pieces of the loop -----------------------------------------------------------------------
class LinearPlant:
    """q̈ = τ − u − k q (unit masses, no coupling); records what the integrator passes on."""

    def __init__(self, k):
        self.k, self.calls = k, []

    def forward_dynamics(self, q, qd, tau, payload, u, friction):
        self.calls.append((payload, friction))
        return tau - u - self.k * q


def test_rk4_step_is_classic_rk4():
    h = 0.05
    q0, qd0 = torch.rand(4, 3, dtype=D64), torch.rand(4, 3, dtype=D64)
    zero = torch.zeros(3, 3, dtype=D64)
    plant = LinearPlant(1.0)
    # the unit oscillator: RK4 is the exponential's Taylor polynomial of order 4
    q1, qd1 = rk4_step(plant, q0, qd0, torch.zeros_like(q0), 0.5, zero, h, True)
    c, s = 1 - h**2 / 2 + h**4 / 24, h - h**3 / 6
    torch.testing.assert_close(q1, c * q0 + s * qd0, rtol=0, atol=1e-15)
    torch.testing.assert_close(qd1, c * qd0 - s * q0, rtol=0, atol=1e-15)
    assert plant.calls == [(0.5, True)] * 4  # four stages, payload and friction passed on
    # forcing alone: u at t, t + h/2, t + h enters with Simpson's weights
    tau, u = torch.rand(4, 3, dtype=D64), torch.rand(3, 3, dtype=D64)
    free = LinearPlant(0.0)
    q1, qd1 = rk4_step(free, q0, qd0, tau, None, u, h, False)
    torch.testing.assert_close(qd1, qd0 + h * tau - h / 6 * (u[0] + 4 * u[1] + u[2]))
    torch.testing.assert_close(q1, q0 + h * qd0 + h**2 / 2 * tau - h**2 / 6 * (u[0] + 2 * u[1]))
    assert free.calls == [(None, False)] * 4
    # semi-implicit Euler: the velocity first (u at t), then the position with it
    q1, qd1 = semi_implicit_euler_step(free, q0, qd0, tau, None, u, h, True)
    torch.testing.assert_close(qd1, qd0 + h * (tau - u[0]))
    torch.testing.assert_close(q1, q0 + h * qd1)
    assert dict(INTEGRATORS) == {
        "rk4": rk4_step,
        "euler": semi_implicit_euler_step,
        "implicit_euler": implicit_euler_step,
        "rk4_stick_slip": rk4_stick_slip_step,
    }


def test_closed_loop_step_and_run_steps_are_the_rollout(sim):
    spec = RolloutSpec(T=0.01, scenario=Scenario(payload_time=0.002, disturbance_time=0.004))
    ctrl = AdaptiveRBF(population(7, 2))
    r = sim(ctrl, spec, batch=2)
    _, inputs = time_series(spec)

    def initial():
        return LoopState(
            q=torch.tensor([[0.6, 0.4]] * 2, dtype=D64),
            qd=torch.zeros(2, 2, dtype=D64),
            controller=ctrl.init_state(2, D64, "cpu"),
            alive=torch.ones(2, dtype=torch.bool),
            diverged_at=torch.full((2,), math.inf, dtype=D64),
            squared_error=torch.zeros(2, 2, dtype=D64),
        )

    args = (ctrl, spec.robot, rk4_step, True, spec.divergence_limit, spec.dt)
    loop = ClosedLoop(*args)
    state = initial()
    for k in range(spec.steps):
        state, tau, y_hat = closed_loop_step(*args, state, inputs.at(k))
        assert torch.equal(state.q, r.q[:, k + 1]) and torch.equal(state.qd, r.qd[:, k + 1])
        assert torch.equal(tau, r.tau[:, k]) and torch.equal(y_hat, r.y_hat[:, k])
    torch.testing.assert_close(
        state.squared_error, r.error[:, :-1].square().sum(1), rtol=1e-14, atol=0
    )
    # run_steps: the same periods in a row, with the trace of the samples they start from
    first = StepInput(*(x[:6] for x in inputs))
    end, trace = run_steps(loop, initial(), first, True)
    assert torch.equal(end.q, r.q[:, 6])
    assert torch.equal(trace.q, r.q[:, :6]) and torch.equal(trace.tau, r.tau[:, :6])
    assert torch.equal(trace.y_hat, r.y_hat[:, :6])
    lean_end, no_trace = run_steps(loop, initial(), first, False)
    assert no_trace is None and torch.equal(lean_end.q, end.q)
    # periods per call do not matter: calls of 7 periods (and a short last one) end where
    # the rollout (calls of compiled.EAGER_CHUNK) ends, bit for bit
    state = initial()
    for start in range(0, spec.steps, 7):
        chunk = StepInput(*(x[start : min(start + 7, spec.steps)] for x in inputs))
        state, _ = run_steps(loop, state, chunk, False)
    assert torch.equal(state.q, r.q[:, -1]) and torch.equal(state.qd, r.qd[:, -1])


# -- gains and robots of other sizes --------------------------------------------------------------
def test_gain_list_of_the_wrong_length_is_refused_before_the_rollout(sim):
    message = r"gain kp has 3 entries but the robot has 2 joints \(give a number or a list of 2\)"
    with pytest.raises(ValueError, match=message):
        sim(PD(kp=(1.0, 2.0, 3.0)), T=0.01)
    with pytest.raises(ValueError, match="gain kt has 1 entries but the robot has 2 joints"):
        sim(ComputedTorque(kt=[15.0], model=TwoLinkArm()), T=0.01)
    with pytest.raises(ValueError, match=r"q0 must have 2 entries"):
        sim(PD(), T=0.01, q0=(0.1, 0.2, 0.3))


def test_scalar_gains_equal_repeated_lists_in_closed_loop(sim):
    a = sim(PD(kp=900.0, kd=30.0), T=0.05)
    b = sim(PD(kp=(900.0, 900.0), kd=[30.0, 30.0]), T=0.05)
    assert torch.equal(a.q, b.q) and torch.equal(a.tau, b.tau)


@pytest.fixture(scope="module")
def four_joints():
    """A 4-joint URDF arm (revolute, continuous, prismatic, revolute) and its auto trajectory."""
    robot = load_robot(TEST_ARM, "tool")
    trajectory = auto_trajectory(robot.joint_limits)
    q0 = trajectory(torch.zeros((), dtype=D64))[0]
    return robot, trajectory, q0


def test_n_joint_robot_with_scalar_gains_batched_equals_loop(sim, four_joints):
    robot, trajectory, q0 = four_joints
    assert robot.dof == 4
    scenario = Scenario(payload_time=0.004, disturbance_time=0.0, disturbance_amplitude=0.5)
    spec = RolloutSpec(robot=robot, scenario=scenario, trajectory=trajectory, T=0.01)
    starts = torch.stack((q0, q0 + 0.05))
    batched = sim(PD(kp=200.0, kd=20.0), spec, batch=2, q0=starts)
    assert batched.q.shape == (2, 11, 4) and batched.rmse.shape == (2, 4)
    assert not batched.diverged.any()
    for i in range(2):
        single = sim(PD(kp=200.0, kd=20.0), spec, q0=starts[i])
        torch.testing.assert_close(batched.q[i], single.q[0], rtol=0, atol=1e-12)
    # the paper's two-entry settings do not fit four joints: refused, with the numbers
    with pytest.raises(ValueError, match="gain kp has 2 entries but the robot has 4 joints"):
        sim(PD(), spec, q0=q0)
    with pytest.raises(ValueError, match="disturbance amplitude has 2 entries .* 4 joints"):
        sim(PD(kp=1.0, kd=1.0), spec, q0=q0, scenario=Scenario())


def test_a_rollout_runs_single_threaded_and_restores_torchs_setting():
    """simulation.ROLLOUT_THREADS: one intra-op thread inside the loop (tiny tensors), the
    caller's setting afterwards, also when the rollout raises."""
    from arnac_torch.controllers import Controller

    seen = []

    class Probe(Controller):
        def step(self, state, q, qd, reference, dt):
            seen.append(torch.get_num_threads())
            return torch.zeros_like(q), state, None

    class Broken(Probe):
        def step(self, state, q, qd, reference, dt):
            raise RuntimeError("boom")

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        simulate(Probe(), T=0.01, compile=False)
        assert set(seen) == {1} and torch.get_num_threads() == 2
        with pytest.raises(RuntimeError, match="boom"):
            simulate(Broken(), T=0.01, compile=False)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


class _ModeProbe(Controller):
    """PD that notes whether each step ran under inference mode."""

    def __init__(self, seen, **gains):
        super().__init__()
        self.pd, self.seen = PD(**gains), seen

    def step(self, state, q, qd, reference, dt):
        self.seen.append(torch.is_inference_mode_enabled())
        return self.pd.step(state, q, qd, reference, dt)


def test_eager_steps_without_autograd_run_in_inference_mode_with_the_same_numbers(monkeypatch):
    """simulation.INFERENCE_MODE: the eager steps of a rollout under no_grad run in inference
    mode (cheaper per operation), bit for bit the numbers of the normal mode, and what the
    rollout returns is normal tensors (usable by autograd and in place afterwards)."""
    import arnac_torch.sim.simulation as simulation

    runs = {}
    for mode in (False, True):
        monkeypatch.setattr(simulation, "INFERENCE_MODE", mode)
        seen = []
        with torch.no_grad():
            runs[mode] = simulate(_ModeProbe(seen), T=0.05, batch=3, compile=False)
        assert len(seen) == 51 and set(seen[:-1]) == {mode}  # the last: t = T, measured only
    for name in ("q", "qd", "tau", "error", "rmse", "objective", "diverged_at"):
        fast, plain = getattr(runs[True], name), getattr(runs[False], name)
        assert torch.equal(fast, plain), name
        assert not fast.is_inference(), name
    runs[True].q.add_(1.0)  # a normal tensor: in place outside inference mode is allowed
    weight = torch.ones((), dtype=D64, requires_grad=True)
    (weight * runs[True].tau).sum().backward()  # and autograd may save it
    assert weight.grad is not None


def test_steps_that_autograd_differentiates_do_not_run_in_inference_mode():
    seen = []
    rbf = population(3, 2)
    r = simulate(AdaptiveRBF(rbf, differentiable=True), T=0.01, batch=2, compile=False)
    r.objective.sum().backward()
    assert rbf.weights.grad is not None and rbf.weights.grad.abs().sum() > 0
    q0 = torch.zeros(2, dtype=D64, requires_grad=True)
    simulate(_ModeProbe(seen), T=0.01, compile=False, q0=q0).objective.backward()
    assert set(seen) == {False} and q0.grad is not None
    seen.clear()
    simulate(_ModeProbe(seen), T=0.01, compile=False)  # grad enabled, nothing requires it
    assert set(seen[:-1]) == {True}


def test_urdf_index_cache_built_in_inference_mode_serves_autograd_later(four_joints):
    """The rigid-body robot caches index tensors per batch size at its first eager call; one made
    in an inference-mode deployment must still serve a differentiated rollout after it."""
    robot, trajectory, start = four_joints
    spec = RolloutSpec(robot=robot, trajectory=trajectory, scenario=Scenario.nominal(), T=0.01)
    pd = PD(kp=20.0, kd=5.0)
    with torch.no_grad():
        simulate(pd, spec.replace(q0=tuple(start.tolist())), batch=2, compile=False)
    q0 = start.clone().requires_grad_(True)
    r = simulate(pd, spec.replace(q0=q0), batch=2, compile=False)
    r.objective.sum().backward()
    assert q0.grad is not None and torch.isfinite(q0.grad).all() and q0.grad.abs().sum() > 0


def test_the_compile_choice_and_the_algorithm_are_config_keys():
    """sim.compile (auto | true | false) reaches every rollout of a run; robot.algorithm
    (crba | aba) the rigid-body model; other values are refused with one line."""
    from arnac_torch.pipeline.config import ConfigError, load_config
    from arnac_torch.pipeline.experiment import Experiment, build_robot

    tiny = Path(__file__).resolve().parent / "configs" / "tiny.yaml"
    config = load_config(tiny, ["sim.compile=false", "robot.dynamics=rigid_body"])
    assert config.sim.compile is False and config.robot.algorithm == "crba"
    exp = Experiment(config)
    assert exp.problem.compile is False and exp.tune_problem("pd").compile is False
    aba = build_robot(load_config(tiny, ["robot.dynamics=rigid_body", "robot.algorithm=aba"]))
    assert aba.algorithm == "aba"
    with pytest.raises(ConfigError, match="config key 'sim.compile' must be auto, true or false"):
        load_config(tiny, ["sim.compile=sometimes"])
    with pytest.raises(ConfigError, match="robot.algorithm"):
        load_config(tiny, ["robot.algorithm=lu"])
