"""Control laws of SPEC §3: CTC (eq. 32), PD (eq. 34), adaptive RBF (eqs. 20, 22).

Gains are a number (every joint) or a list of one entry per joint (``controllers.base.gain``);
a list's length is checked against the robot by ``Controller.check_dof`` (``simulate`` calls it).
"""

from __future__ import annotations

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
    TwoLinkArm,
    load_robot,
)
from arnac_torch.controllers import gain, network_input

D64 = torch.float64
DT = 1e-3


TEST_ARM = Path(__file__).resolve().parent / "assets" / "test_arm.urdf"


def rand(shape, seed, low=-1.0, high=1.0):
    g = torch.Generator().manual_seed(seed)
    return low + (high - low) * torch.rand(shape, generator=g, dtype=D64)


def random_states(batch, seed, n=2):
    """q, q̇ and a per-robot reference [B, 3, n] (q_d, q̇_d, q̈_d)."""
    return (
        rand((batch, n), seed, -2, 2),
        rand((batch, n), seed + 1, -3, 3),
        rand((batch, 3, n), seed + 2, -2, 2),
    )


def random_rbf(seed, **kwargs):
    return RBFNN.random(generator=torch.Generator().manual_seed(seed), **kwargs)


def hand_features(theta, centres, widths):
    """eq. 4 for one input ϑ [p] and one network: [r]."""
    return torch.stack(
        [
            torch.exp(-((theta - centres[j]) ** 2).sum() / (2 * widths[j] ** 2))
            for j in range(centres.shape[0])
        ]
    )


# -- CTC ------------------------------------------------------------------------------------------
def test_ctc_matches_eq32_by_hand():
    arm = TwoLinkArm()
    ctc = ComputedTorque(model=TwoLinkArm())
    q, qd, ref = random_states(6, 0)
    tau, state, y_hat = ctc.step((), q, qd, ref, DT)
    assert state == () and y_hat is None
    kc, kt = torch.tensor([60.0, 80.0], dtype=D64), torch.tensor([15.0, 35.0], dtype=D64)
    for i in range(6):
        e, ed = ref[i, 0] - q[i], ref[i, 1] - qd[i]
        v = ref[i, 2] + kt * ed + kc * e
        expected = arm.mass_matrix(q[i]) @ v + arm.coriolis(q[i], qd[i]) @ qd[i] + arm.gravity(q[i])
        torch.testing.assert_close(tau[i], expected, rtol=1e-13, atol=1e-12)


def test_ctc_uses_its_nominal_model_without_friction():
    q, qd, ref = random_states(4, 3)
    model = TwoLinkArm(m2=1.5)
    ctc = ComputedTorque(kc=(5.0, 6.0), kt=(7.0, 8.0), model=model)
    tau, _, _ = ctc.step((), q, qd, ref, DT)
    e, ed = ref[:, 0] - q, ref[:, 1] - qd
    v = ref[:, 2] + torch.tensor([7.0, 8.0], dtype=D64) * ed + torch.tensor([5.0, 6.0]) * e
    expected = model.inverse_dynamics(q, qd, v, friction=False)
    torch.testing.assert_close(tau, expected, rtol=1e-14, atol=1e-13)
    # a CTC with the Table 1 arm (m2 = 1) as its model computes other torques
    default = ComputedTorque(kc=(5.0, 6.0), kt=(7.0, 8.0), model=TwoLinkArm())
    assert (default.step((), q, qd, ref, DT)[0] - tau).abs().max() > 1e-3


# -- PD -------------------------------------------------------------------------------------------
def test_pd_matches_eq34_by_hand():
    pd = PD()
    q, qd, ref = random_states(7, 4)
    tau, state, y_hat = pd.step((), q, qd, ref, DT)
    assert state == () and y_hat is None
    for i in range(7):
        e, ed = ref[i, 0] - q[i], ref[i, 1] - qd[i]
        expected = [1400 * e[0] + 35 * ed[0], 800 * e[1] + 20 * ed[1]]
        torch.testing.assert_close(tau[i], torch.stack(expected), rtol=1e-15, atol=1e-12)
    # a shared reference [1, 3, 2] broadcasts over the batch
    tau1, _, _ = pd.step((), q, qd, ref[:1], DT)
    tau_rep, _, _ = pd.step((), q, qd, ref[:1].expand(7, 3, 2), DT)
    assert torch.equal(tau1, tau_rep)


# -- adaptive RBF law -----------------------------------------------------------------------------
def test_adaptive_zero_weights_zero_rate_reduces_to_robust_pd_exactly():
    rbf = random_rbf(5)
    with torch.no_grad():
        rbf.weights.zero_()
    ctrl = AdaptiveRBF(rbf, adaptation_rate=0.0)
    q, qd, ref = random_states(8, 6)
    q[0], qd[0] = ref[0, 0], ref[0, 1]  # δ = 0 exactly for robot 0: sgn 0 = 0
    state = ctrl.init_state(8, D64, "cpu")
    (w0,) = state
    assert w0.shape == (8, 10, 2) and bool((w0 == 0).all())
    lam, k = torch.tensor([10.0, 5.0], dtype=D64), torch.tensor([55.0, 40.0], dtype=D64)
    for _ in range(3):
        tau, state, y_hat = ctrl.step(state, q, qd, ref, DT)
        e, ed = ref[:, 0] - q, ref[:, 1] - qd
        delta = ed + lam * e
        assert torch.equal(tau, k * delta + (0.5 + 0.5) * torch.sign(delta))
        assert torch.equal(y_hat, torch.zeros_like(y_hat))
        assert torch.equal(state[0], w0)
    assert torch.equal(tau[0], torch.zeros(2, dtype=D64))


def test_adaptive_one_step_of_eq22_by_hand():
    rbf = random_rbf(7)
    rate = 20.0
    ctrl = AdaptiveRBF(rbf, adaptation_rate=rate)
    q, qd, ref = random_states(5, 8)
    state = ctrl.init_state(5, D64, "cpu")
    tau, (w1,), y_hat = ctrl.step(state, q, qd, ref, DT)
    lam, k = torch.tensor([10.0, 5.0], dtype=D64), torch.tensor([55.0, 40.0], dtype=D64)
    w0 = rbf.weights.detach()
    for i in range(5):
        e, ed = ref[i, 0] - q[i], ref[i, 1] - qd[i]
        theta = torch.cat((e, ed, ref[i, 0], ref[i, 1], ref[i, 2]))  # ϑ of eq. 13
        phi = hand_features(theta, rbf.centres.detach(), rbf.widths.detach())
        delta = ed + lam * e
        torch.testing.assert_close(y_hat[i].detach(), w0.T @ phi, rtol=1e-13, atol=1e-13)
        expected_tau = w0.T @ phi + k * delta + torch.sign(delta)
        torch.testing.assert_close(tau[i].detach(), expected_tau, rtol=1e-13, atol=1e-12)
        expected_w1 = w0 + DT * rate * torch.outer(phi, delta)  # Ŵ ← Ŵ + dt·X φ δᵀ
        torch.testing.assert_close(w1[i], expected_w1, rtol=1e-14, atol=1e-14)
    assert (w1 - w0).abs().max() > 0
    # the network's own weights are the initial state, never modified in place
    assert torch.equal(rbf.weights.detach(), w0)


def test_adaptive_population_uses_one_network_per_robot():
    pop = random_rbf(9, population=4)
    ctrl = AdaptiveRBF(pop)
    q, qd, ref = random_states(4, 10)
    tau, (w1,), y_hat = ctrl.step(ctrl.init_state(4, D64, "cpu"), q, qd, ref, DT)
    for i in range(4):
        single = AdaptiveRBF(RBFNN.from_vector(pop.to_vector()[i].detach()))
        s_tau, (s_w1,), s_y = single.step(
            single.init_state(1, D64, "cpu"), q[i : i + 1], qd[i : i + 1], ref[i : i + 1], DT
        )
        torch.testing.assert_close(tau[i], s_tau[0], rtol=1e-14, atol=1e-13)
        torch.testing.assert_close(y_hat[i], s_y[0], rtol=1e-14, atol=1e-13)
        torch.testing.assert_close(w1[i], s_w1[0], rtol=1e-14, atol=1e-14)
    with pytest.raises(ValueError, match="population 4 != batch size 3"):
        ctrl.init_state(3, D64, "cpu")


@pytest.mark.parametrize("make", ["pd", "adaptive", "adaptive_gains", "ctc"])
def test_a_tiled_law_runs_block_c_row_b_as_the_law_runs_row_b(make):
    """tiled(3) of a population of 2 (gains [2, n] or a network per robot) on 6 rows: each
    block of 2 gives the untiled law's two rows, to the bit; the law itself is untouched."""
    kp = torch.tensor([[100.0, 40.0], [60.0, 30.0]], dtype=D64)
    laws = {
        "pd": lambda: PD(kp=kp, kd=kp.sqrt()),
        "adaptive": lambda: AdaptiveRBF(random_rbf(3, population=2), k=3.0, lam=2.0),
        "adaptive_gains": lambda: AdaptiveRBF(
            random_rbf(4, population=2), k=kp / 10, lam=2.0, adaptation_rate=[[5.0], [9.0]]
        ),
        "ctc": lambda: ComputedTorque(kc=kp, kt=kp.sqrt(), model=TwoLinkArm()),
    }
    law = laws[make]()
    before = {k: v.clone() for k, v in law.state_dict().items()}
    tiled = law.tiled(3)
    q, qd, ref = random_states(2, 20)
    tau, state, _ = law.step(law.init_state(2, D64, "cpu"), q, qd, ref, DT)
    rows = (q.repeat(3, 1), qd.repeat(3, 1), ref.repeat(3, 1, 1))
    tiled_tau, tiled_state, _ = tiled.step(tiled.init_state(6, D64, "cpu"), *rows, DT)
    assert torch.equal(tiled_tau, tau.repeat(3, 1))
    for mine, theirs in zip(tiled_state, state, strict=True):
        assert torch.equal(mine, theirs.repeat(3, *([1] * (theirs.dim() - 1))))
    assert all(torch.equal(v, before[k]) for k, v in law.state_dict().items())
    assert law.tiled(1) is law
    with pytest.raises(ValueError, match="copies must be a positive integer, got 0"):
        law.tiled(0)


def test_adaptive_init_state_is_a_private_copy():
    rbf = random_rbf(11)
    ctrl = AdaptiveRBF(rbf)
    (w,) = ctrl.init_state(3, D64, "cpu")
    assert w.shape == (3, 10, 2)
    assert torch.equal(w, rbf.weights.detach().expand(3, 10, 2))
    w.add_(1.0)
    assert not torch.equal(w[0], rbf.weights.detach())
    (w32,) = ctrl.init_state(2, torch.float32, "cpu")
    assert w32.dtype == torch.float32


def test_adaptive_update_without_grad_unless_differentiable():
    rbf = random_rbf(12)
    assert all(p.requires_grad for p in rbf.parameters())
    q, qd, ref = random_states(3, 13)

    plain = AdaptiveRBF(rbf)
    state = plain.init_state(3, D64, "cpu")
    assert state[0].grad_fn is None and not state[0].requires_grad
    _, state, _ = plain.step(state, q, qd, ref, DT)
    _, state, _ = plain.step(state, q, qd, ref, DT)
    assert state[0].grad_fn is None and not state[0].requires_grad

    diff = AdaptiveRBF(rbf, differentiable=True)
    state = diff.init_state(3, D64, "cpu")
    tau, (w1,), _ = diff.step(state, q, qd, ref, DT)
    assert w1.grad_fn is not None
    # τ = Ŵᵀφ + ...: ∂Σ_b τ_b,i / ∂Ŵ_ji = Σ_b φ_b,j
    (dtau,) = torch.autograd.grad(tau.sum(), rbf.weights, retain_graph=True)
    theta = torch.cat((ref[:, 0] - q, ref[:, 1] - qd, ref.flatten(1)), -1)
    phi = rbf.features(theta).detach()
    torch.testing.assert_close(dtau, phi.sum(0)[:, None].expand(10, 2))
    w1.sum().backward()
    # ∂ΣŴ1/∂Ŵ0 = 1 for each of the 3 robots sharing the network; φ depends on the centres.
    torch.testing.assert_close(rbf.weights.grad, torch.full_like(rbf.weights, 3.0))
    assert rbf.centres.grad is not None and rbf.centres.grad.abs().max() > 0
    assert rbf.widths.grad is not None and rbf.widths.grad.abs().max() > 0

    # the global no_grad context wins even for a differentiable controller
    with torch.no_grad():
        _, (w1,), _ = diff.step(diff.init_state(3, D64, "cpu"), q, qd, ref, DT)
    assert w1.grad_fn is None


def test_differentiable_update_gradient_is_correct():
    """gradcheck of two adaptation steps with respect to the centres and widths."""
    rbf = RBFNN.random(10, 3, 2, generator=torch.Generator().manual_seed(14))
    q, qd, ref = random_states(2, 15)

    def two_steps(centres, widths):
        net = RBFNN(10, 3, 2, dtype=D64)
        ctrl = AdaptiveRBF(net, differentiable=True)
        for name, value in (("centres", centres), ("widths", widths), ("weights", rbf.weights)):
            delattr(net, name)  # plain tensors in place of the parameters
            setattr(net, name, value.detach() if name == "weights" else value)
        state = ctrl.init_state(2, D64, "cpu")
        _, state, _ = ctrl.step(state, q, qd, ref, DT)
        tau, state, _ = ctrl.step(state, q + 0.01, qd, ref, DT)
        return state[0], tau

    centres = rbf.centres.detach().clone().requires_grad_(True)
    widths = rbf.widths.detach().clone().requires_grad_(True)
    assert all(out.requires_grad for out in two_steps(centres, widths))  # gradcheck skips others
    assert torch.autograd.gradcheck(two_steps, (centres, widths))


# -- registry and validation ----------------------------------------------------------------------
def test_adaptive_law_without_network_needs_dof():
    with pytest.raises(ValueError, match=r"the law without a network needs dof = n >= 1, got None"):
        AdaptiveRBF(None)
    with pytest.raises(ValueError, match=r"dof=3 but the network has 2 outputs"):
        AdaptiveRBF(random_rbf(16), dof=3)


def test_ctc_has_no_default_model():
    with pytest.raises(TypeError, match="model"):
        ComputedTorque()
    with pytest.raises(TypeError, match="ComputedTorque needs its nominal model, a RobotModel"):
        ComputedTorque(model="two_link")


def test_calling_a_law_is_its_step_with_checked_inputs():
    pd = PD(kp=(2.0, 3.0), kd=(1.0, 1.0))
    q, qd, ref = random_states(3, 5)
    tau, state, y_hat = pd(pd.reset(3), q.numpy(), qd.tolist(), ref, DT)  # NumPy, lists: converted
    assert torch.equal(tau, pd.step((), q, qd, ref, DT)[0]) and state == () and y_hat is None
    with pytest.raises(TypeError, match=r"q is torch.float32 but the controller is torch.float64"):
        pd((), q.float(), qd, ref, DT)
    with pytest.raises(ValueError, match=r"reference must be \[B or 1, 3, n\] = \[3 or 1, 3, 2\]"):
        pd((), q, qd, ref.transpose(-1, -2), DT)
    with pytest.raises(ValueError, match=r"q and qd must be \[B, n\] of the same shape"):
        pd((), q, qd[:, :1], ref, DT)
    with pytest.raises(ValueError, match=r"gain kp has 2 entries but the robot has 3 joints"):
        pd(
            (),
            torch.zeros(3, 3, dtype=D64),
            torch.zeros(3, 3, dtype=D64),
            ref[..., :1].expand(3, 3, 3),
            DT,
        )
    net = AdaptiveRBF(random_rbf(1))
    with pytest.raises(ValueError, match=r"q has 3 joints but the controller has 2"):
        net(
            net.reset(1),
            torch.zeros(1, 3, dtype=D64),
            torch.zeros(1, 3, dtype=D64),
            ref[:1, :, :1].expand(1, 3, 3),
            DT,
        )


@pytest.mark.parametrize(
    ("factory", "gain"),
    [
        (lambda: ComputedTorque(kc=(0.0, 80.0), model=TwoLinkArm()), "kc"),
        (lambda: ComputedTorque(kt=(15.0, -35.0), model=TwoLinkArm()), "kt"),
        (lambda: PD(kp=(-1.0, 800.0)), "kp"),
        (lambda: PD(kd=(35.0, 0.0)), "kd"),
        (lambda: AdaptiveRBF(random_rbf(0), lam=(0.0, 5.0)), "lam"),
        (lambda: AdaptiveRBF(random_rbf(0), k=(55.0, -40.0)), "k"),
        (lambda: AdaptiveRBF(random_rbf(0), adaptation_rate=-1.0), "adaptation_rate"),
        (lambda: AdaptiveRBF(random_rbf(0), k_sigma=-0.5), "k_sigma"),
        (lambda: AdaptiveRBF(random_rbf(0), k_u=-0.5), "k_u"),
        (lambda: ComputedTorque(kc=(math.nan, 1.0), model=TwoLinkArm()), "kc"),
        (lambda: PD(kp=0.0), "kp"),
        (lambda: PD(kd=-1.0), "kd"),
        (lambda: PD(kp=[[[1.0, 2.0]]]), "kp"),
        (lambda: PD(kp=[]), "kp"),
        (lambda: AdaptiveRBF(random_rbf(0), lam=math.inf), "lam"),
    ],
    ids=lambda v: v if isinstance(v, str) else "law",
)
def test_invalid_gain_raises_naming_the_gain(factory, gain):
    with pytest.raises(ValueError, match=rf"\b{gain}\b"):
        factory()


def test_adaptive_needs_5n_inputs_and_n_outputs():
    with pytest.raises(ValueError, match="5n inputs .* and n outputs, got inputs=8, outputs=2"):
        AdaptiveRBF(RBFNN(8, 10, 2))
    with pytest.raises(ValueError, match="5n inputs .* and n outputs, got inputs=10, outputs=3"):
        AdaptiveRBF(RBFNN(10, 10, 3), lam=1.0, k=1.0)
    three = AdaptiveRBF(RBFNN(15, 4, 3), lam=1.0, k=2.0)  # a 3-joint robot
    assert three.rbf.outputs == 3


def test_gains_are_buffers_that_follow_dtype():
    pd = PD().to(torch.float32)
    assert pd.kp.dtype == torch.float32
    assert set(dict(pd.named_buffers())) == {"kp", "kd"}
    ctrl = AdaptiveRBF(random_rbf(17)).to(torch.float32)
    assert ctrl.lam.dtype == torch.float32 and ctrl.rbf.weights.dtype == torch.float32
    q, qd, ref = (x.float() for x in random_states(2, 18))
    tau, (w,), _ = ctrl.step(ctrl.init_state(2, torch.float32, "cpu"), q, qd, ref, DT)
    assert tau.dtype == torch.float32 and w.dtype == torch.float32


def test_base_controller_is_memoryless_and_abstract():
    base = Controller()
    assert base.init_state(3, D64, "cpu") == ()
    with pytest.raises(NotImplementedError):
        base.step((), None, None, None, DT)


# -- gains: a number or one entry per joint -------------------------------------------------------
def test_gain_is_a_number_or_a_list():
    scalar = gain("kp", 5)
    assert scalar.dtype == D64 and scalar.dim() == 0 and scalar.item() == 5.0
    listed = gain("kp", [1, 2.5, 3])
    assert listed.dtype == D64 and listed.tolist() == [1.0, 2.5, 3.0]
    assert gain("x", 0.0, positive=False).item() == 0.0


POPULATION_HINT = "gain kp must be a number, a list of numbers or a population (one list per robot)"


@pytest.mark.parametrize(
    ("value", "options", "message"),
    [
        ((-1.0, 800.0), {}, "gain kp must be positive (the law needs it), got [-1.0, 800.0]"),
        (0.0, {}, "gain kp must be positive (the law needs it), got 0.0"),
        (-1, {"positive": False}, "gain kp must be >= 0, got -1.0"),
        ([math.nan, 1.0], {}, "gain kp must be finite, got [nan, 1.0]"),
        ([[[1.0, 2.0]]], {}, f"{POPULATION_HINT}, got [[[1.0, 2.0]]]"),
        ([], {}, f"{POPULATION_HINT}, got []"),
    ],
)
def test_gain_errors_are_readable(value, options, message):
    with pytest.raises(ValueError) as info:
        gain("kp", value, **options)
    assert str(info.value) == message


def test_scalar_gains_equal_repeated_lists():
    q, qd, ref = random_states(5, 19)
    pairs = [
        (PD(kp=900.0, kd=30.0), PD(kp=(900.0, 900.0), kd=[30.0, 30.0])),
        (
            ComputedTorque(kc=50.0, kt=12.0, model=TwoLinkArm()),
            ComputedTorque(kc=(50.0, 50.0), kt=(12.0, 12.0), model=TwoLinkArm()),
        ),
        (
            AdaptiveRBF(random_rbf(20), lam=7.0, k=44.0),
            AdaptiveRBF(random_rbf(20), lam=(7.0, 7.0), k=(44.0, 44.0)),
        ),
    ]
    for scalar, listed in pairs:
        assert all(getattr(scalar, name).dim() == 0 for name in scalar.gain_names)
        a = scalar.step(scalar.init_state(5, D64, "cpu"), q, qd, ref, DT)
        b = listed.step(listed.init_state(5, D64, "cpu"), q, qd, ref, DT)
        torch.testing.assert_close(a[0], b[0], rtol=0, atol=0)
        for x, y in zip(a[1], b[1], strict=True):
            torch.testing.assert_close(x, y, rtol=0, atol=0)


def test_pd_with_seven_gains_by_hand():
    kp, kd = [float(10 * (i + 1)) for i in range(7)], [float(i + 1) for i in range(7)]
    pd = PD(kp=kp, kd=kd)
    pd.check_dof(7)
    q, qd, ref = random_states(4, 21, n=7)
    tau, _, _ = pd.step((), q, qd, ref, DT)
    assert tau.shape == (4, 7)
    for i in range(4):
        for j in range(7):
            e, ed = ref[i, 0, j] - q[i, j], ref[i, 1, j] - qd[i, j]
            assert tau[i, j].item() == pytest.approx((kp[j] * e + kd[j] * ed).item(), rel=1e-15)
    # a number fits any robot
    PD(kp=3.0, kd=1.0).check_dof(7)
    assert PD(kp=3.0, kd=1.0).step((), q, qd, ref, DT)[0].shape == (4, 7)


@pytest.mark.parametrize(
    ("make", "name", "entries"),
    [
        (lambda: PD(kp=(1.0, 2.0, 3.0)), "kp", 3),
        (lambda: PD(kd=[1.0]), "kd", 1),
        (lambda: ComputedTorque(kc=(1.0, 2.0, 3.0), model=TwoLinkArm()), "kc", 3),
        (lambda: ComputedTorque(kt=(1.0, 2.0, 3.0, 4.0), model=TwoLinkArm()), "kt", 4),
    ],
)
def test_gain_list_of_the_wrong_length_names_gain_and_robot(make, name, entries):
    controller = make()  # a list fits some robot: the length is checked against the robot
    assert controller.gain_names in (("kp", "kd"), ("kc", "kt"))
    with pytest.raises(ValueError) as info:
        controller.check_dof(2)
    assert str(info.value) == (
        f"gain {name} has {entries} entries but the robot has 2 joints "
        "(give a number or a list of 2)"
    )


def test_adaptive_gain_lists_must_fit_the_network():
    """The network fixes n (its outputs): a gain list of another length is refused at once."""
    assert AdaptiveRBF.gain_names == ("lam", "k")
    with pytest.raises(ValueError, match=r"gain lam has 3 entries but the robot has 2 joints"):
        AdaptiveRBF(random_rbf(22), lam=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match=r"gain k has 2 entries but the robot has 3 joints"):
        AdaptiveRBF(RBFNN(15, 4, 3), lam=1.0)  # the paper's k = (55, 40) is for two joints


def test_adaptive_three_joint_step_by_hand():
    """ϑ = [ε, ε̇, q_d, q̇_d, q̈_d] has 5n entries; scalar Λ and K act on every joint."""
    n, rate = 3, 5.0
    rbf = RBFNN.random(5 * n, 6, n, generator=torch.Generator().manual_seed(23))
    ctrl = AdaptiveRBF(rbf, lam=4.0, k=[30.0, 20.0, 10.0], adaptation_rate=rate, k_sigma=0.25)
    q, qd, ref = random_states(3, 24, n=n)
    tau, (w1,), y_hat = ctrl.step(ctrl.init_state(3, D64, "cpu"), q, qd, ref, DT)
    assert tau.shape == y_hat.shape == (3, n) and w1.shape == (3, 6, n)
    k = torch.tensor([30.0, 20.0, 10.0], dtype=D64)
    w0 = rbf.weights.detach()
    theta_all = network_input(ref[:, 0] - q, ref[:, 1] - qd, ref)
    assert theta_all.shape == (3, 5 * n)
    for i in range(3):
        e, ed = ref[i, 0] - q[i], ref[i, 1] - qd[i]
        theta = torch.cat((e, ed, ref[i, 0], ref[i, 1], ref[i, 2]))
        assert torch.equal(theta_all[i], theta)
        phi = hand_features(theta, rbf.centres.detach(), rbf.widths.detach())
        delta = ed + 4.0 * e
        expected = w0.T @ phi + k * delta + (0.25 + 0.5) * torch.sign(delta)
        torch.testing.assert_close(tau[i].detach(), expected, rtol=1e-13, atol=1e-12)
        torch.testing.assert_close(
            w1[i], w0 + DT * rate * torch.outer(phi, delta), rtol=1e-14, atol=1e-14
        )


def test_ctc_with_a_urdf_model_of_any_size():
    """CTC needs only the RobotModel interface: the rigid-body two_link equals the closed form,
    and a 4-joint URDF arm takes scalar gains."""
    q, qd, ref = random_states(5, 25)
    closed = ComputedTorque(model=TwoLinkArm()).step((), q, qd, ref, DT)[0]
    urdf = ComputedTorque(model=load_robot("two_link")).step((), q, qd, ref, DT)[0]
    torch.testing.assert_close(urdf, closed, rtol=1e-10, atol=1e-10)
    arm = load_robot(TEST_ARM, "tool")
    ctc = ComputedTorque(kc=100.0, kt=20.0, model=arm)
    ctc.check_dof(arm.dof)
    q, qd, ref = random_states(3, 26, n=arm.dof)
    tau, _, _ = ctc.step((), q, qd, ref, DT)
    e, ed = ref[:, 0] - q, ref[:, 1] - qd
    expected = arm.inverse_dynamics(q, qd, ref[:, 2] + 20.0 * ed + 100.0 * e, friction=False)
    torch.testing.assert_close(tau, expected, rtol=1e-13, atol=1e-12)


# -- the registry builds; names, colours and the ablation live elsewhere ---------------------------
@pytest.mark.parametrize(
    ("name", "base", "frozen", "tuned", "method"),
    [
        ("pd", "pd", False, False, "pd"),
        ("pd_tuned", "pd", False, True, "pd"),
        ("arnac_frozen", "arnac", True, False, "acroa"),
        ("arnac_frozen_tuned", "arnac", True, True, "acroa"),
        ("cmaes", "cmaes", False, False, "cmaes"),
        ("pd_matched", "pd_matched", False, False, "pd_matched"),
        ("_tuned", "_tuned", False, False, "_tuned"),
    ],
)
def test_a_name_is_parsed_once_into_its_variant(name, base, frozen, tuned, method):
    from arnac_torch.controllers.registry import Variant

    variant = Variant.parse(name)
    assert (variant.base, variant.frozen, variant.tuned, variant.method) == (
        base,
        frozen,
        tuned,
        method,
    )
    assert variant.name == name


def test_an_entry_is_a_builder_a_network_source_and_gains():
    import dataclasses

    from arnac_torch.controllers import registry
    from arnac_torch.report import style

    fields = [f.name for f in dataclasses.fields(registry.Entry)]
    assert fields == ["name", "build", "network", "method", "gains"]
    tuned = registry.lookup("arnac_frozen_tuned", ("acroa",))
    frozen = registry.lookup("arnac_frozen", ("acroa",))
    assert (tuned.build, tuned.network, tuned.method, tuned.gains) == (
        frozen.build,
        frozen.network,
        frozen.method,
        frozen.gains,
    )
    # how each appears: its own look, or its law's for a variant of any pretraining method
    assert style.controller_title("pd_tuned", long=True) == "PD (eq. 34), tuned gains"
    assert style.controller_title("cmaes_frozen") == "cmaes frozen"
    assert style.controller_title("cmaes", long=True) == "cmaes (cmaes init)"
    assert style.controller_title("my_law", long=True) == "my_law"  # a name as it is
    assert style.controller_colour("arnac_tuned") == style.controller_colour("arnac")
    names = ["grad", "pd_tuned", "my_law", "arnac", "ctc", "linear", "pd"]
    assert style.controller_order(names) == [
        "ctc",
        "pd",
        "pd_tuned",
        "linear",
        "arnac",
        "grad",
        "my_law",
    ]
