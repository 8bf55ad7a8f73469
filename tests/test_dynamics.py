"""Plant (SPEC §1), scenario events (SPEC §1-§2) and desired trajectories.

Reference values are written out from the SPEC formulas here, independently of the package.
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.func import jacrev

from arnac_torch import Scenario, TwoLinkArm, make_trajectory, paper_trajectory

D64 = torch.float64
EPS64 = torch.finfo(D64).eps
PROPERTY_SETTINGS = settings(max_examples=40, deadline=None)


def rand(shape, seed, low=-math.pi, high=math.pi, dtype=D64):
    g = torch.Generator().manual_seed(seed)
    return low + (high - low) * torch.rand(shape, generator=g, dtype=dtype)


# -- SPEC §1 formulas, one sample at a time with plain floats ----------------------------------
def spec_mass(arm, q1, q2, m2=None):
    m1, l1, l2 = arm.m1, arm.l1, arm.l2
    m2 = arm.m2 if m2 is None else m2
    m11 = (m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * math.cos(q2)
    m12 = m2 * l2**2 + m2 * l1 * l2 * math.cos(q2)
    return [[m11, m12], [m12, m2 * l2**2]]


def spec_coriolis(arm, q2, qd1, qd2, m2=None):
    m2 = arm.m2 if m2 is None else m2
    h = m2 * arm.l1 * arm.l2 * math.sin(q2)
    return [[-h * qd2, -h * (qd1 + qd2)], [h * qd1, 0.0]]


def spec_gravity(arm, q1, q2, m2=None):
    m1, l1, l2, g = arm.m1, arm.l1, arm.l2, arm.g
    m2 = arm.m2 if m2 is None else m2
    g2 = m2 * g * l2 * math.cos(q1 + q2)
    return [(m1 + m2) * g * l1 * math.cos(q1) + g2, g2]


def mdot_minus_2c(arm, q, qd):
    """Ṁ − 2C for one sample, Ṁ = (∂M/∂q) q̇ by autograd."""
    dm = jacrev(arm.mass_matrix)(q)  # [2, 2, 2]: dm[i, j, k] = ∂M_ij / ∂q_k
    return dm @ qd - 2 * arm.coriolis(q, qd)


arms = st.builds(
    TwoLinkArm,
    m1=st.floats(0.1, 5.0),
    m2=st.floats(0.1, 5.0),
    l1=st.floats(0.1, 2.0),
    l2=st.floats(0.1, 2.0),
)
angles = st.tuples(st.floats(-2 * math.pi, 2 * math.pi), st.floats(-2 * math.pi, 2 * math.pi))
rates = st.tuples(st.floats(-10.0, 10.0), st.floats(-10.0, 10.0))


def t64(values):
    return torch.tensor(values, dtype=D64)


# -- Property 1: M(q) ---------------------------------------------------------------------------
def test_mass_matrix_entries_match_spec():
    arm = TwoLinkArm()
    q = rand((64, 2), 0)
    mass = arm.mass_matrix(q)
    assert mass.shape == (64, 2, 2) and mass.dtype == D64
    expected = t64([spec_mass(arm, *qi.tolist()) for qi in q])
    torch.testing.assert_close(mass, expected, rtol=1e-14, atol=1e-14)


def test_mass_matrix_symmetric_positive_definite_batched():
    arm = TwoLinkArm()
    mass = arm.mass_matrix(rand((4, 50, 2), 1, -10, 10))
    assert torch.equal(mass, mass.transpose(-1, -2))
    eig = torch.linalg.eigvalsh(mass)
    assert bool((eig > 0).all())
    # det M = m2 l1² l2² (m1 + m2 sin² q2) > 0 bounds the smallest eigenvalue away from 0
    # (Property 1, ρ1 > 0).
    rho1 = eig[..., 0].min().item()
    lower = arm.m2 * arm.l1**2 * arm.l2**2 * arm.m1 / eig[..., 1].max().item()
    assert rho1 >= lower * (1 - 1e-12)


def test_mass_matrix_from_point_mass_kinematics():
    """M = m1 J1ᵀJ1 + m2 J2ᵀJ2 with J the Jacobians of the elbow and tip (point masses)."""
    arm = TwoLinkArm()
    for q in rand((8, 2), 2):
        j1 = jacrev(lambda x: arm.tip_positions(x)[0])(q)
        j2 = jacrev(lambda x: arm.tip_positions(x)[1])(q)
        expected = arm.m1 * j1.T @ j1 + arm.m2 * j2.T @ j2
        torch.testing.assert_close(arm.mass_matrix(q), expected, rtol=1e-13, atol=1e-13)


def test_tip_positions_formula():
    arm = TwoLinkArm()
    q = rand((10, 2), 3)
    elbow, tip = arm.tip_positions(q)
    q1, q12 = q[:, 0], q.sum(-1)
    torch.testing.assert_close(elbow, arm.l1 * torch.stack((q1.cos(), q1.sin()), -1))
    expected_tip = elbow + arm.l2 * torch.stack((q12.cos(), q12.sin()), -1)
    torch.testing.assert_close(tip, expected_tip)


# -- C(q, q̇) and Property 2 --------------------------------------------------------------------
def test_coriolis_entries_match_spec():
    arm = TwoLinkArm()
    q, qd = rand((32, 2), 4), rand((32, 2), 5, -5, 5)
    c = arm.coriolis(q, qd)
    expected = t64(
        [spec_coriolis(arm, qi[1], *qdi) for qi, qdi in zip(q.tolist(), qd.tolist(), strict=True)]
    )
    torch.testing.assert_close(c, expected, rtol=1e-14, atol=1e-14)


def test_coriolis_matrix_times_qd_equals_coriolis_torque():
    arm = TwoLinkArm()
    q, qd = rand((3, 7, 2), 6), rand((3, 7, 2), 7, -5, 5)
    torque = arm.coriolis_torque(q, qd)
    assert torque.shape == (3, 7, 2)
    torch.testing.assert_close(
        (arm.coriolis(q, qd) @ qd[..., None])[..., 0], torque, rtol=1e-13, atol=1e-13
    )


def test_coriolis_torque_from_christoffel_symbols():
    """(C q̇)_i = Σ_jk Γ_ijk q̇_j q̇_k, Γ_ijk = ½(∂_k M_ij + ∂_j M_ik − ∂_i M_jk): Lagrange."""
    arm = TwoLinkArm()
    for q, qd in zip(rand((8, 2), 8), rand((8, 2), 9, -5, 5), strict=True):
        dm = jacrev(arm.mass_matrix)(q)
        gamma = 0.5 * (dm + dm.permute(0, 2, 1) - dm.permute(2, 0, 1))
        expected = torch.einsum("ijk,j,k->i", gamma, qd, qd)
        torch.testing.assert_close(arm.coriolis_torque(q, qd), expected, rtol=1e-12, atol=1e-12)


def test_mdot_minus_2c_skew_symmetric_autograd_and_central_differences():
    arm = TwoLinkArm()
    mu = rand((2,), 10, -1, 1)
    for q, qd in zip(rand((16, 2), 11), rand((16, 2), 12, -5, 5), strict=True):
        n = mdot_minus_2c(arm, q, qd)
        torch.testing.assert_close(n, -n.T, rtol=0, atol=1e-12)
        assert abs((mu @ n @ mu).item()) < 1e-12
        # Ṁ by central differences along the motion q(t) = q + t q̇.
        h = 1e-6
        mdot_fd = (arm.mass_matrix(q + h * qd) - arm.mass_matrix(q - h * qd)) / (2 * h)
        n_fd = mdot_fd - 2 * arm.coriolis(q, qd)
        torch.testing.assert_close(n_fd, -n_fd.T, rtol=0, atol=1e-7)
    # A non-trivial check: Ṁ itself is not zero, only the symmetric part of Ṁ − 2C is.
    assert n.abs().max() > 1e-3


# -- G(q): the corrected gravity ----------------------------------------------------------------
def test_gravity_matches_corrected_spec_formula():
    arm = TwoLinkArm()
    q = rand((32, 2), 13)
    expected = t64([spec_gravity(arm, *qi) for qi in q.tolist()])
    torch.testing.assert_close(arm.gravity(q), expected, rtol=1e-14, atol=1e-13)
    # The paper's typo G1 = ... cos q2, G = [G1, G1] is not what is implemented.
    typo_g1 = (arm.m1 + arm.m2) * arm.g * arm.l1 * q[:, 1].cos()
    assert (arm.gravity(q)[:, 0] - typo_g1).abs().max() > 1.0


def test_gravity_is_gradient_of_potential_energy():
    arm = TwoLinkArm()
    zero = torch.zeros(2, dtype=D64)
    for q in rand((16, 2), 14):
        grad = jacrev(lambda x: arm.energy(x, zero))(q)
        torch.testing.assert_close(grad, arm.gravity(q), rtol=1e-13, atol=1e-13)


def test_kinetic_energy_equals_point_mass_kinetic_energy():
    arm = TwoLinkArm()
    for q, qd in zip(rand((8, 2), 15), rand((8, 2), 16, -3, 3), strict=True):
        v1 = jacrev(lambda x: arm.tip_positions(x)[0])(q) @ qd
        v2 = jacrev(lambda x: arm.tip_positions(x)[1])(q) @ qd
        kinetic = 0.5 * (arm.m1 * v1.square().sum() + arm.m2 * v2.square().sum())
        potential = arm.energy(q, torch.zeros_like(qd))
        torch.testing.assert_close(arm.energy(q, qd) - potential, kinetic, rtol=1e-12, atol=1e-12)


# -- F(q̇) ---------------------------------------------------------------------------------------
def test_friction_formula_eq28():
    arm = TwoLinkArm()
    qd = t64([[0.5, -2.0], [-0.1, 0.3], [0.0, 0.0], [0.0, -1e-9]])
    expected = t64(
        [
            [10 * 0.5 + 0.4, 3 * -2.0 - 0.1],
            [10 * -0.1 - 0.4, 3 * 0.3 + 0.1],
            [0.0, 0.0],  # sgn 0 = 0
            [0.0, 3 * -1e-9 - 0.1],
        ]
    )
    torch.testing.assert_close(arm.friction(qd), expected, rtol=1e-15, atol=0)


def test_bias_torque_is_c_plus_g_plus_optional_friction():
    arm = TwoLinkArm()
    q, qd = rand((9, 2), 17), rand((9, 2), 18, -4, 4)
    cg = arm.coriolis_torque(q, qd) + arm.gravity(q)
    torch.testing.assert_close(arm.bias_torque(q, qd, friction=False), cg)
    torch.testing.assert_close(arm.bias_torque(q, qd), cg + arm.friction(qd))


# -- Equation of motion ---------------------------------------------------------------------------
def test_forward_dynamics_solves_equation_of_motion():
    arm = TwoLinkArm()
    q, qd = rand((20, 2), 19), rand((20, 2), 20, -4, 4)
    tau, u = rand((20, 2), 21, -50, 50), rand((20, 2), 22, -10, 10)
    m2 = rand((20,), 23, 0.5, 2.0)
    qdd = arm.forward_dynamics(q, qd, tau, m2=m2, disturbance=u)
    mass = t64([spec_mass(arm, *qi, m2=mi) for qi, mi in zip(q.tolist(), m2.tolist(), strict=True)])
    c = t64(
        [
            spec_coriolis(arm, qi[1], *qdi, m2=mi)
            for qi, qdi, mi in zip(q.tolist(), qd.tolist(), m2.tolist(), strict=True)
        ]
    )
    g = t64([spec_gravity(arm, *qi, m2=mi) for qi, mi in zip(q.tolist(), m2.tolist(), strict=True)])
    lhs = (mass @ qdd[..., None] + c @ qd[..., None])[..., 0] + g + arm.friction(qd) + u
    torch.testing.assert_close(lhs, tau, rtol=1e-12, atol=1e-11)


def test_forward_inverse_round_trip_with_disturbance_and_friction_flags():
    arm = TwoLinkArm()
    q, qd = rand((30, 2), 24), rand((30, 2), 25, -5, 5)
    tau, u = rand((30, 2), 26, -80, 80), rand((30, 2), 27, -10, 10)
    m2 = rand((30,), 28, 0.5, 2.0)
    for friction in (True, False):
        qdd = arm.forward_dynamics(q, qd, tau, m2=m2, disturbance=u, friction=friction)
        back = arm.inverse_dynamics(q, qd, qdd, m2=m2, disturbance=u, friction=friction)
        torch.testing.assert_close(back, tau, rtol=1e-12, atol=1e-11)
    # Friction and disturbance really enter: switching them changes q̈.
    a = arm.forward_dynamics(q, qd, tau, m2=m2, disturbance=u)
    assert (a - arm.forward_dynamics(q, qd, tau, m2=m2)).abs().min() > 0
    assert (
        a - arm.forward_dynamics(q, qd, tau, m2=m2, disturbance=u, friction=False)
    ).abs().max() > 1


def test_m2_tensor_broadcasts_and_equals_per_element_scalar_calls():
    arm = TwoLinkArm()
    q, qd, tau = rand((5, 2), 29), rand((5, 2), 30, -3, 3), rand((5, 2), 31, -20, 20)
    m2 = t64([0.5, 1.0, 1.5, 2.0, 3.0])
    calls = {
        "mass_matrix": lambda m, i: arm.mass_matrix(q[i], m),
        "coriolis": lambda m, i: arm.coriolis(q[i], qd[i], m),
        "coriolis_torque": lambda m, i: arm.coriolis_torque(q[i], qd[i], m),
        "gravity": lambda m, i: arm.gravity(q[i], m),
        "forward_dynamics": lambda m, i: arm.forward_dynamics(q[i], qd[i], tau[i], m),
        "inverse_dynamics": lambda m, i: arm.inverse_dynamics(q[i], qd[i], tau[i], m),
        "energy": lambda m, i: arm.energy(q[i], qd[i], m),
    }
    everything = slice(None)
    for name, call in calls.items():
        batched = call(m2, everything)
        looped = torch.stack([call(float(m2[i]), i) for i in range(5)])
        torch.testing.assert_close(batched, looped, rtol=1e-14, atol=1e-14, msg=name)
        # the override equals an arm constructed with that mass
        other = TwoLinkArm(m2=2.0)
        torch.testing.assert_close(
            call(2.0, 1), getattr(other, name)(*_args(name, q[1], qd[1], tau[1])), msg=name
        )
    # m2 broadcasts over leading dims: one mass per time step of a [S, B, 2] batch.
    q3 = rand((4, 3, 2), 32)
    per_step = t64([1.0, 1.5, 2.0, 2.5])[:, None]
    torch.testing.assert_close(
        arm.mass_matrix(q3, per_step)[2], arm.mass_matrix(q3[2], 2.0), rtol=1e-15, atol=0
    )


def _args(name, q, qd, tau):
    return {
        "mass_matrix": (q,),
        "gravity": (q,),
        "forward_dynamics": (q, qd, tau),
        "inverse_dynamics": (q, qd, tau),
    }.get(name, (q, qd))


def test_batched_equals_per_sample_loop():
    arm = TwoLinkArm()
    q, qd, tau = rand((3, 4, 2), 33), rand((3, 4, 2), 34, -3, 3), rand((3, 4, 2), 35, -30, 30)
    batched = arm.forward_dynamics(q, qd, tau)
    assert batched.shape == (3, 4, 2)
    for i in range(3):
        for j in range(4):
            single = arm.forward_dynamics(q[i, j], qd[i, j], tau[i, j])
            torch.testing.assert_close(batched[i, j], single, rtol=1e-14, atol=1e-14)
            torch.testing.assert_close(
                arm.energy(q, qd)[i, j], arm.energy(q[i, j], qd[i, j]), rtol=1e-14, atol=1e-14
            )


def test_float32_close_to_float64():
    arm = TwoLinkArm()
    q, qd, tau = rand((50, 2), 36), rand((50, 2), 37, -3, 3), rand((50, 2), 38, -30, 30)
    a64 = arm.forward_dynamics(q, qd, tau)
    a32 = arm.forward_dynamics(q.float(), qd.float(), tau.float())
    assert a32.dtype == torch.float32
    # float32 rounding (6e-8) amplified by cond(M) ≤ ~50 for this arm: 1e-5 relative is ample.
    cond = torch.linalg.cond(arm.mass_matrix(q)).max().item()
    assert cond < 50
    scale = a64.abs().max().item()
    torch.testing.assert_close(a32.double(), a64, rtol=0, atol=1e-5 * scale)
    torch.testing.assert_close(arm.mass_matrix(q.float()).double(), arm.mass_matrix(q))


def test_invalid_arm_parameters_raise():
    for name in ("m1", "m2", "l1", "l2"):
        with pytest.raises(ValueError, match=name):
            TwoLinkArm(**{name: 0.0})
        with pytest.raises(ValueError, match=name):
            TwoLinkArm(**{name: -1.0})


# -- hypothesis properties ------------------------------------------------------------------------
@PROPERTY_SETTINGS
@given(arm=arms, q=angles)
def test_property_mass_matrix_spd(arm, q):
    mass = arm.mass_matrix(t64(q))
    assert torch.equal(mass, mass.T)
    eig = torch.linalg.eigvalsh(mass)
    assert eig[0] > 0
    # the closed form of the determinant: m2 l1² l2² (m1 + m2 sin² q2)
    det = arm.m2 * arm.l1**2 * arm.l2**2 * (arm.m1 + arm.m2 * math.sin(q[1]) ** 2)
    assert math.isclose(eig.prod().item(), det, rel_tol=1e-9)


@PROPERTY_SETTINGS
@given(arm=arms, q=angles, qd=rates)
def test_property_skew_symmetry(arm, q, qd):
    n = mdot_minus_2c(arm, t64(q), t64(qd))
    scale = arm.m2 * arm.l1 * arm.l2 * (abs(qd[0]) + abs(qd[1]) + 1.0)
    torch.testing.assert_close(n + n.T, torch.zeros_like(n), rtol=0, atol=1e-13 * scale)


@PROPERTY_SETTINGS
@given(arm=arms, q=angles, qd=rates, qdd=rates)
def test_property_inverse_forward_round_trip(arm, q, qd, qdd):
    q, qd, qdd = t64(q), t64(qd), t64(qdd)
    tau = arm.inverse_dynamics(q, qd, qdd)
    back = arm.forward_dynamics(q, qd, tau)
    # closed-form 2x2 solve: error ≲ eps · cond(M) · (|q̈| + |M⁻¹ (τ − bias)|) with margin.
    mass = arm.mass_matrix(q)
    cond = torch.linalg.cond(mass).item()
    rhs = torch.linalg.solve(mass, tau - arm.bias_torque(q, qd))
    tol = 1e3 * EPS64 * cond * (qdd.abs().max() + rhs.abs().max() + 1).item()
    torch.testing.assert_close(back, qdd, rtol=0, atol=tol)
    again = arm.inverse_dynamics(q, qd, back)
    torch.testing.assert_close(again, tau, rtol=0, atol=tol * mass.abs().max().item() + 1e-12)


# -- Scenario events (SPEC §1-§2) -----------------------------------------------------------------
def test_tip_mass_switches_exactly_at_step_3000():
    arm, scenario = TwoLinkArm(), Scenario()
    dt = 1e-3
    for times in (
        torch.arange(10001, dtype=D64) * dt,  # t_k = k·dt
        torch.linspace(0.0, 10.0, 10001, dtype=D64),
        torch.cat((torch.zeros(1, dtype=D64), torch.full((10000,), dt, dtype=D64).cumsum(0))),
    ):
        m2 = scenario.tip_mass(arm, times)
        assert m2.dtype == D64 and m2.shape == times.shape
        assert bool((m2[:3000] == 1.0).all()), "switched before t_k = 3.0"
        assert m2[2999] == 1.0
        assert m2[3000] == 1.5
        assert bool((m2[3000:] == 1.5).all())


def test_tip_mass_without_event_is_constant():
    times = torch.arange(5001, dtype=D64) * 1e-3
    arm = TwoLinkArm(m2=1.25)
    m2 = Scenario(mass_change_time=None).tip_mass(arm, times)
    assert bool((m2 == 1.25).all())


def test_disturbance_zero_before_6s_then_eq30():
    scenario = Scenario()
    t = torch.arange(10001, dtype=D64) * 1e-3
    u = scenario.disturbance(t)
    assert u.shape == (10001, 2)
    assert bool((u[:6000] == 0).all())
    expected = torch.stack((2 * torch.cos(10 * t[6000:]), 10 * torch.sin(10 * t[6000:])), -1)
    torch.testing.assert_close(u[6000:], expected, rtol=0, atol=0)
    assert u[6000:].abs().max() > 9.9  # really on
    # Within a step the switch follows the step start t_k, not the stage time.
    t_k = t[5999:6001, None].expand(2, 3)
    stage = t_k + torch.tensor([0.0, 0.5, 1.0], dtype=D64) * 1e-3
    u_stage = scenario.disturbance(stage, t_k)
    assert bool((u_stage[0] == 0).all())  # step 5999: its end t = 6.0 is still off
    expected = torch.stack((2 * torch.cos(10 * stage[1]), 10 * torch.sin(10 * stage[1])), -1)
    torch.testing.assert_close(u_stage[1], expected, rtol=0, atol=0)


def test_design_model_has_friction_but_no_events():
    arm = TwoLinkArm()
    design = Scenario.design_model()
    assert design.friction is True
    assert design.mass_change_time is None and design.disturbance_time is None
    t = torch.arange(10001, dtype=D64) * 1e-3
    assert bool((design.tip_mass(arm, t) == arm.m2).all())
    assert bool((design.disturbance(t) == 0).all())
    assert Scenario.design_model(friction=False).friction is False
    nominal = Scenario.nominal()
    assert not nominal.friction
    assert nominal.mass_change_time is None and nominal.disturbance_time is None


def test_default_scenario_matches_spec():
    s = Scenario()
    assert s.friction and s.mass_change_time == 3.0 and s.m2_after == 1.5
    assert s.disturbance_time == 6.0
    assert s.disturbance_amplitude == (2.0, 10.0) and s.disturbance_frequency == 10.0


# -- Desired trajectory ---------------------------------------------------------------------------
def closed_form(t):
    return [
        [0.3 * math.cos(t) + 0.7 * math.sin(2 * t), 0.3 * math.sin(t) + 0.7 * math.cos(2 * t)],
        [-0.3 * math.sin(t) + 1.4 * math.cos(2 * t), 0.3 * math.cos(t) - 1.4 * math.sin(2 * t)],
        [-0.3 * math.cos(t) - 2.8 * math.sin(2 * t), -0.3 * math.sin(t) - 2.8 * math.cos(2 * t)],
    ]


def test_paper_trajectory_closed_form_at_zero_and_random_times():
    traj = paper_trajectory()
    at0 = traj(torch.zeros((), dtype=D64))
    assert at0.shape == (3, 2)
    torch.testing.assert_close(at0, t64([[0.3, 0.7], [1.4, 0.3], [-0.3, -2.8]]), rtol=0, atol=1e-15)
    t = rand((17,), 39, 0.0, 10.0)
    out = traj(t)
    assert out.shape == (17, 3, 2) and out.dtype == D64
    torch.testing.assert_close(out, t64([closed_form(ti) for ti in t.tolist()]))
    assert traj(t.float()).dtype == torch.float32


def test_paper_trajectory_derivatives_match_autograd_and_finite_differences():
    traj = paper_trajectory()
    t = rand((25,), 40, 0.0, 10.0).requires_grad_(True)
    out = traj(t)
    for order in (0, 1):  # d/dt of q_d is q̇_d, d/dt of q̇_d is q̈_d
        for joint in (0, 1):
            (grad,) = torch.autograd.grad(out[:, order, joint].sum(), t, retain_graph=True)
            torch.testing.assert_close(grad, out[:, order + 1, joint].detach())
    h = 1e-5
    td = t.detach()
    fd = (traj(td + h) - traj(td - h)) / (2 * h)
    torch.testing.assert_close(fd[:, :2], out.detach()[:, 1:], rtol=0, atol=1e-8)


def test_make_trajectory():
    traj = make_trajectory("paper")
    t = torch.linspace(0, 3, 7, dtype=D64)
    torch.testing.assert_close(traj(t), paper_trajectory()(t), rtol=0, atol=0)
    with pytest.raises(ValueError, match="valid names: paper") as info:
        make_trajectory("circle")
    assert "'circle'" in str(info.value)
