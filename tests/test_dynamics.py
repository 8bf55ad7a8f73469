"""The closed-form plant (robots/two_link.py), the scenario events (scenario.py) and the desired
trajectories (trajectory.py).

Reference values are written out from the paper's formulas here, independently of the package.
The arm moves in the x–z plane, gravity along −z; ``payload`` is an extra point mass (kg) at the
tip, so the paper's m2: 1 → 1.5 kg is a payload of 0.5 kg.
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.func import jacrev

from arnac_torch import (
    RobotModel,
    Scenario,
    SineSum,
    TwoLinkArm,
    auto_trajectory,
    paper_trajectory,
)
from arnac_torch.sim.trajectory import CONTINUOUS_HALF_RANGE, TRAJECTORIES

D64 = torch.float64
EPS64 = torch.finfo(D64).eps
PROPERTY_SETTINGS = settings(max_examples=40, deadline=None)


def rand(shape, seed, low=-math.pi, high=math.pi, dtype=D64):
    g = torch.Generator().manual_seed(seed)
    return low + (high - low) * torch.rand(shape, generator=g, dtype=dtype)


def t64(values):
    return torch.tensor(values, dtype=D64)


# -- the paper's formulas, one sample at a time with plain floats; m2 is the whole tip mass ------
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


def elbow(arm, q):
    """The elbow point mass in the base frame (x–z plane), written out: ``[..., 3]``."""
    q1 = q[..., 0]
    return arm.l1 * torch.stack((q1.cos(), torch.zeros_like(q1), q1.sin()), -1)


def tip(arm, q):
    """The tip from the package's forward kinematics: ``end_pose(q)[..., :3, 3]``."""
    return arm.end_pose(q)[..., :3, 3]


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


# -- the RobotModel interface ----------------------------------------------------------------
def test_two_link_arm_implements_the_robot_model_interface():
    arm = TwoLinkArm()
    assert isinstance(arm, RobotModel)
    assert (arm.name, arm.urdf, arm.dof) == ("two_link", "two_link", 2)
    assert arm.joint_names == ("joint1", "joint2")
    assert arm.end_link == arm.payload_link == "tip"
    assert (arm.m1, arm.m2, arm.l1, arm.l2, arm.g) == (2.0, 1.0, 0.8, 1.0, 9.81)  # Table 1
    assert arm.dtype == D64 and arm.device == torch.device("cpu")
    assert arm.to(torch.float32) is arm  # float parameters follow their inputs
    limits = arm.joint_limits
    assert limits.shape == (2, 2) and bool(torch.isinf(limits).all())
    assert bool((limits[:, 0] < 0).all() and (limits[:, 1] > 0).all())  # continuous joints


def test_gravity_vector_is_along_minus_z():
    arm = TwoLinkArm(g=9.5)
    torch.testing.assert_close(arm.gravity_vector, t64([0.0, 0.0, -9.5]))


def test_friction_coefficients_are_tensors_and_with_friction_copies():
    arm = TwoLinkArm()
    assert arm.viscous_coefficients == (10.0, 3.0) and arm.coulomb_coefficients == (0.4, 0.1)
    assert isinstance(arm.viscous, torch.Tensor) and arm.viscous.dtype == D64
    assert torch.equal(arm.viscous, t64([10.0, 3.0]))
    assert torch.equal(arm.coulomb, t64([0.4, 0.1]))
    scalar = arm.with_friction(2.0)  # a number: every joint; None keeps the other law
    assert scalar.viscous_coefficients == (2.0, 2.0) and scalar.coulomb_coefficients == (0.4, 0.1)
    listed = arm.with_friction(coulomb=[0.7, 0.8])
    assert listed.viscous_coefficients == (10.0, 3.0) and listed.coulomb_coefficients == (0.7, 0.8)
    assert arm.viscous_coefficients == (10.0, 3.0)  # the original is untouched
    assert (listed.m1, listed.m2, listed.l1, listed.l2) == (arm.m1, arm.m2, arm.l1, arm.l2)
    qd = rand((6, 2), 41, -3, 3)
    assert bool((arm.without_friction().friction(qd) == 0).all())
    with pytest.raises(ValueError, match="friction"):
        arm.with_friction([1.0, 2.0, 3.0])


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
    """M = m1 J1ᵀJ1 + (m2 + payload) J2ᵀJ2, J the 3x2 Jacobians of the elbow and of the tip
    (the tip from ``end_pose``): the point masses of Table 1."""
    arm = TwoLinkArm()
    for q, payload in zip(rand((8, 2), 2), (0.0, 0.5, 1.25, 0.0, 0.5, 3.0, 0.1, 0.0), strict=True):
        j1 = jacrev(lambda x: elbow(arm, x))(q)
        j2 = jacrev(lambda x: tip(arm, x))(q)
        assert j1.shape == j2.shape == (3, 2)
        expected = arm.m1 * j1.T @ j1 + (arm.m2 + payload) * j2.T @ j2
        torch.testing.assert_close(arm.mass_matrix(q, payload), expected, rtol=1e-13, atol=1e-13)


def test_end_pose_formula():
    """x = l1 cos q1 + l2 cos(q1+q2), y = 0, z = l1 sin q1 + l2 sin(q1+q2); the end frame is the
    base frame turned about −y by q1 + q2 (its x axis along the second link)."""
    arm = TwoLinkArm(l1=0.7, l2=1.3)
    q = rand((4, 5, 2), 3)
    pose = arm.end_pose(q)
    assert pose.shape == (4, 5, 4, 4) and pose.dtype == D64
    q1, q12 = q[..., 0], q.sum(-1)
    x = arm.l1 * q1.cos() + arm.l2 * q12.cos()
    z = arm.l1 * q1.sin() + arm.l2 * q12.sin()
    torch.testing.assert_close(pose[..., :3, 3], torch.stack((x, torch.zeros_like(x), z), -1))
    rot = pose[..., :3, :3]
    eye = torch.eye(3, dtype=D64).expand_as(rot)
    torch.testing.assert_close(rot.transpose(-1, -2) @ rot, eye, rtol=0, atol=1e-14)
    torch.testing.assert_close(torch.linalg.det(rot), torch.ones_like(x), rtol=0, atol=1e-14)
    c, s = q12.cos(), q12.sin()
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    expected_rot = torch.stack(
        [torch.stack(r, -1) for r in ((c, zero, -s), (zero, one, zero), (s, zero, c))], -2
    )
    torch.testing.assert_close(rot, expected_rot, rtol=0, atol=0)
    # the second link runs from the elbow along the end frame's x axis
    torch.testing.assert_close(pose[..., :3, 3] - elbow(arm, q), arm.l2 * rot[..., :, 0])
    torch.testing.assert_close(pose[..., 3, :], t64([0, 0, 0, 1]).expand(4, 5, 4))
    # stretched out along +x at q = 0; straight up at q1 = π/2
    torch.testing.assert_close(tip(arm, torch.zeros(2, dtype=D64)), t64([2.0, 0.0, 0.0]))
    up = tip(arm, t64([math.pi / 2, 0.0]))
    torch.testing.assert_close(up, t64([0.0, 0.0, 2.0]), rtol=0, atol=1e-15)
    assert arm.end_pose(q.float()).dtype == torch.float32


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


def test_closed_form_equals_the_generic_robot_model_derivations():
    """The closed-form C matrix, 2x2 solve and friction equal what robots/base.py derives for
    any robot (Christoffel symbols by jvp, Cholesky solve, the eq. 28 law on the tensors)."""
    arm = TwoLinkArm()
    q, qd = rand((3, 6, 2), 42), rand((3, 6, 2), 43, -5, 5)
    tau, u = rand((3, 6, 2), 44, -40, 40), rand((3, 6, 2), 45, -10, 10)
    payload = rand((3, 6), 46, 0.0, 1.0)
    torch.testing.assert_close(
        RobotModel.coriolis(arm, q, qd, payload), arm.coriolis(q, qd, payload), rtol=0, atol=1e-13
    )
    torch.testing.assert_close(
        RobotModel.forward_dynamics(arm, q, qd, tau, payload, u),
        arm.forward_dynamics(q, qd, tau, payload, u),
        rtol=1e-12,
        atol=1e-12,
    )
    torch.testing.assert_close(RobotModel.friction(arm, qd), arm.friction(qd), rtol=0, atol=0)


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
    for q, payload in zip(rand((16, 2), 14), [0.0, 0.5] * 8, strict=True):
        grad = jacrev(lambda x, p=payload: arm.energy(x, zero, p))(q)
        torch.testing.assert_close(grad, arm.gravity(q, payload), rtol=1e-13, atol=1e-13)


def test_potential_energy_uses_z_heights():
    """V = −Σ m gᵀp with g = (0, 0, −g): g (m1 z_elbow + (m2 + payload) z_tip)."""
    arm = TwoLinkArm()
    q = rand((20, 2), 47)
    payload = rand((20,), 48, 0.0, 2.0)
    zero = torch.zeros_like(q)
    expected = arm.g * (arm.m1 * elbow(arm, q)[:, 2] + (arm.m2 + payload) * tip(arm, q)[:, 2])
    torch.testing.assert_close(arm.energy(q, zero, payload), expected, rtol=1e-14, atol=1e-13)
    # lifting the stretched arm from horizontal to vertical costs g (m1 l1 + m2 (l1 + l2))
    lift = arm.energy(t64([math.pi / 2, 0.0]), zero[0]) - arm.energy(zero[0], zero[0])
    assert lift.item() == pytest.approx(arm.g * (arm.m1 * 0.8 + arm.m2 * 1.8), rel=1e-14)


def test_kinetic_energy_equals_point_mass_kinetic_energy():
    arm = TwoLinkArm()
    for q, qd in zip(rand((8, 2), 15), rand((8, 2), 16, -3, 3), strict=True):
        v1 = jacrev(lambda x: elbow(arm, x))(q) @ qd
        v2 = jacrev(lambda x: tip(arm, x))(q) @ qd
        for payload in (0.0, 0.5):
            kinetic = 0.5 * (arm.m1 * v1.square().sum() + (arm.m2 + payload) * v2.square().sum())
            potential = arm.energy(q, torch.zeros_like(qd), payload)
            torch.testing.assert_close(
                arm.energy(q, qd, payload) - potential, kinetic, rtol=1e-12, atol=1e-12
            )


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
    cg_payload = arm.coriolis_torque(q, qd, 0.5) + arm.gravity(q, 0.5)
    torch.testing.assert_close(arm.bias_torque(q, qd, 0.5, friction=False), cg_payload)


# -- Equation of motion ---------------------------------------------------------------------------
def test_forward_dynamics_solves_equation_of_motion():
    arm = TwoLinkArm()
    q, qd = rand((20, 2), 19), rand((20, 2), 20, -4, 4)
    tau, u = rand((20, 2), 21, -50, 50), rand((20, 2), 22, -10, 10)
    payload = rand((20,), 23, 0.0, 1.5)
    qdd = arm.forward_dynamics(q, qd, tau, payload=payload, disturbance=u)
    m2 = (arm.m2 + payload).tolist()  # the whole tip mass of each sample
    mass = t64([spec_mass(arm, *qi, m2=mi) for qi, mi in zip(q.tolist(), m2, strict=True)])
    c = t64(
        [
            spec_coriolis(arm, qi[1], *qdi, m2=mi)
            for qi, qdi, mi in zip(q.tolist(), qd.tolist(), m2, strict=True)
        ]
    )
    g = t64([spec_gravity(arm, *qi, m2=mi) for qi, mi in zip(q.tolist(), m2, strict=True)])
    lhs = (mass @ qdd[..., None] + c @ qd[..., None])[..., 0] + g + arm.friction(qd) + u
    torch.testing.assert_close(lhs, tau, rtol=1e-12, atol=1e-11)


def test_forward_inverse_round_trip_with_disturbance_and_friction_flags():
    arm = TwoLinkArm()
    q, qd = rand((30, 2), 24), rand((30, 2), 25, -5, 5)
    tau, u = rand((30, 2), 26, -80, 80), rand((30, 2), 27, -10, 10)
    payload = rand((30,), 28, 0.0, 1.0)
    for friction in (True, False):
        qdd = arm.forward_dynamics(q, qd, tau, payload=payload, disturbance=u, friction=friction)
        back = arm.inverse_dynamics(q, qd, qdd, payload=payload, disturbance=u, friction=friction)
        torch.testing.assert_close(back, tau, rtol=1e-12, atol=1e-11)
    # Friction and disturbance really enter: switching them changes q̈.
    a = arm.forward_dynamics(q, qd, tau, payload=payload, disturbance=u)
    assert (a - arm.forward_dynamics(q, qd, tau, payload=payload)).abs().min() > 0
    assert (
        a - arm.forward_dynamics(q, qd, tau, payload=payload, disturbance=u, friction=False)
    ).abs().max() > 1


def _args(name, q, qd, tau):
    return {
        "mass_matrix": (q,),
        "gravity": (q,),
        "forward_dynamics": (q, qd, tau),
        "inverse_dynamics": (q, qd, tau),
    }.get(name, (q, qd))


def test_payload_tensor_broadcasts_and_equals_a_heavier_tip():
    """A payload p at the tip is the arm with m2 + p: per element, per step, and for the
    paper's event (payload 0.5 kg on m2 = 1 kg is the old closed form with m2 = 1.5 kg)."""
    arm = TwoLinkArm()
    q, qd, tau = rand((5, 2), 29), rand((5, 2), 30, -3, 3), rand((5, 2), 31, -20, 20)
    payload = t64([0.0, 0.5, 1.0, 1.5, 3.0])
    calls = {
        "mass_matrix": lambda p, i: arm.mass_matrix(q[i], p),
        "coriolis": lambda p, i: arm.coriolis(q[i], qd[i], p),
        "coriolis_torque": lambda p, i: arm.coriolis_torque(q[i], qd[i], p),
        "gravity": lambda p, i: arm.gravity(q[i], p),
        "forward_dynamics": lambda p, i: arm.forward_dynamics(q[i], qd[i], tau[i], p),
        "inverse_dynamics": lambda p, i: arm.inverse_dynamics(q[i], qd[i], tau[i], p),
        "energy": lambda p, i: arm.energy(q[i], qd[i], p),
    }
    everything = slice(None)
    heavier = TwoLinkArm(m2=1.5)
    for name, call in calls.items():
        batched = call(payload, everything)
        looped = torch.stack([call(float(payload[i]), i) for i in range(5)])
        torch.testing.assert_close(batched, looped, rtol=1e-14, atol=1e-14, msg=name)
        # payload 0.5 == an arm built with m2 = 1.5 (both at once and per element)
        args = _args(name, q, qd, tau)
        torch.testing.assert_close(
            call(0.5, everything), getattr(heavier, name)(*args), rtol=1e-14, atol=1e-14, msg=name
        )
        # payload 0 (and None) is the arm itself
        torch.testing.assert_close(call(0.0, everything), getattr(arm, name)(*args), msg=name)
    # payload broadcasts over leading dims: one mass per time step of a [S, B, 2] batch.
    q3 = rand((4, 3, 2), 32)
    per_step = t64([0.0, 0.5, 1.0, 1.5])[:, None]
    torch.testing.assert_close(
        arm.mass_matrix(q3, per_step)[2], arm.mass_matrix(q3[2], 1.0), rtol=1e-15, atol=0
    )
    # and the closed form of the paper's changed arm, written out with m2 = 1.5
    expected = t64([spec_mass(arm, *qi, m2=1.5) for qi in q.tolist()])
    torch.testing.assert_close(arm.mass_matrix(q, 0.5), expected, rtol=1e-14, atol=1e-14)
    expected = t64([spec_gravity(arm, *qi, m2=1.5) for qi in q.tolist()])
    torch.testing.assert_close(arm.gravity(q, 0.5), expected, rtol=1e-14, atol=1e-13)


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


# -- Scenario events ---------------------------------------------------------------------------
def _time_grids():
    dt = 1e-3
    return (
        torch.arange(10001, dtype=D64) * dt,  # t_k = k·dt
        torch.linspace(0.0, 10.0, 10001, dtype=D64),
        torch.cat((torch.zeros(1, dtype=D64), torch.full((10000,), dt, dtype=D64).cumsum(0))),
    )


def test_payload_appears_exactly_at_step_3000():
    """Eq. 29: an extra 0.5 kg at the tip from the first step with t_k ≥ 3 s (k·dt is inexact
    in binary: every way of building the grid switches at k = 3000)."""
    scenario = Scenario()
    for times in _time_grids():
        payload = scenario.payload(times)
        assert payload.dtype == D64 and payload.shape == times.shape
        assert bool((payload[:3000] == 0.0).all()), "switched before t_k = 3.0"
        assert payload[2999] == 0.0
        assert payload[3000] == 0.5
        assert bool((payload[3000:] == 0.5).all())
    # other times and masses; float32 grids too
    later = Scenario(payload_time=0.25, payload_mass=2.0).payload(torch.arange(500) * 1e-3)
    assert later.dtype == torch.float32
    assert bool((later[:250] == 0).all()) and bool((later[250:] == 2.0).all())


def test_payload_without_event_is_zero():
    times = torch.arange(5001, dtype=D64) * 1e-3
    payload = Scenario(payload_time=None).payload(times)
    assert payload.dtype == D64 and bool((payload == 0).all())


def test_disturbance_zero_before_6s_then_eq30():
    scenario = Scenario()
    t = torch.arange(10001, dtype=D64) * 1e-3
    u = scenario.disturbance(t, 2)
    assert u.shape == (10001, 2)
    assert bool((u[:6000] == 0).all())
    expected = torch.stack((2 * torch.cos(10 * t[6000:]), 10 * torch.sin(10 * t[6000:])), -1)
    torch.testing.assert_close(u[6000:], expected, rtol=0, atol=0)
    assert u[6000:].abs().max() > 9.9  # really on
    # Within a step the switch follows the step start t_k, not the stage time.
    t_k = t[5999:6001, None].expand(2, 3)
    stage = t_k + torch.tensor([0.0, 0.5, 1.0], dtype=D64) * 1e-3
    u_stage = scenario.disturbance(stage, 2, t_k)
    assert u_stage.shape == (2, 3, 2)
    assert bool((u_stage[0] == 0).all())  # step 5999: its end t = 6.0 is still off
    expected = torch.stack((2 * torch.cos(10 * stage[1]), 10 * torch.sin(10 * stage[1])), -1)
    torch.testing.assert_close(u_stage[1], expected, rtol=0, atol=0)


def test_disturbance_generalised_to_n_joints():
    """u_i = a_i cos(ω t) for joints 1, 3, 5, … and a_i sin(ω t) for joints 2, 4, …"""
    a = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
    scenario = Scenario(disturbance_time=0.0, disturbance_amplitude=a, disturbance_frequency=3.0)
    t = rand((11,), 49, 0.0, 5.0)
    u = scenario.disturbance(t, 7)
    assert u.shape == (11, 7)
    for i in range(7):
        wave = torch.cos(3 * t) if i % 2 == 0 else torch.sin(3 * t)  # i = 0 is joint 1
        torch.testing.assert_close(u[:, i], a[i] * wave, rtol=0, atol=1e-15)
    # a number is the amplitude of every joint
    same = Scenario(disturbance_time=0.0, disturbance_amplitude=2.5).disturbance(t, 3)
    expected = 2.5 * torch.stack((torch.cos(10 * t), torch.sin(10 * t), torch.cos(10 * t)), -1)
    torch.testing.assert_close(same, expected, rtol=0, atol=1e-15)
    assert scenario.amplitudes(7) == a
    assert Scenario(disturbance_amplitude=4).amplitudes(3) == (4.0, 4.0, 4.0)


@pytest.mark.parametrize("dof", [1, 3, 7])
def test_disturbance_amplitude_list_of_the_wrong_length_raises(dof):
    scenario = Scenario()  # (2, 10): the two-link arm's
    with pytest.raises(ValueError, match=f"has 2 entries but the robot has {dof} joints"):
        scenario.disturbance(torch.zeros(4, dtype=D64), dof)
    # switched off, it is zero for any robot (the config check refuses the setting itself)
    off = Scenario(disturbance_time=None).disturbance(torch.zeros(4, dtype=D64), dof)
    assert off.shape == (4, dof) and not off.any()


def test_design_model_has_friction_but_no_events():
    design = Scenario.design_model()
    assert design.friction is True
    assert design.payload_time is None and design.disturbance_time is None
    t = torch.arange(10001, dtype=D64) * 1e-3
    assert bool((design.payload(t) == 0).all())
    assert bool((design.disturbance(t, 2) == 0).all())
    assert Scenario.design_model(friction=False).friction is False
    nominal = Scenario.nominal()
    assert not nominal.friction
    assert nominal.payload_time is None and nominal.disturbance_time is None


def test_default_scenario_matches_the_paper():
    s = Scenario()
    assert s.friction and s.payload_time == 3.0 and s.payload_mass == 0.5
    assert s.disturbance_time == 6.0
    assert tuple(s.disturbance_amplitude) == (2.0, 10.0) and s.disturbance_frequency == 10.0


# -- Desired trajectory ---------------------------------------------------------------------------
def closed_form(t):
    return [
        [0.3 * math.cos(t) + 0.7 * math.sin(2 * t), 0.3 * math.sin(t) + 0.7 * math.cos(2 * t)],
        [-0.3 * math.sin(t) + 1.4 * math.cos(2 * t), 0.3 * math.cos(t) - 1.4 * math.sin(2 * t)],
        [-0.3 * math.cos(t) - 2.8 * math.sin(2 * t), -0.3 * math.sin(t) - 2.8 * math.cos(2 * t)],
    ]


def test_paper_trajectory_closed_form_at_zero_and_random_times():
    traj = paper_trajectory()
    assert traj.dof == 2 and traj.centre is None
    at0 = traj(torch.zeros((), dtype=D64))
    assert at0.shape == (3, 2)
    torch.testing.assert_close(at0, t64([[0.3, 0.7], [1.4, 0.3], [-0.3, -2.8]]), rtol=0, atol=1e-15)
    t = rand((17,), 39, 0.0, 10.0)
    out = traj(t)
    assert out.shape == (17, 3, 2) and out.dtype == D64
    torch.testing.assert_close(out, t64([closed_form(ti) for ti in t.tolist()]))
    assert traj(t.float()).dtype == torch.float32


def assert_analytic_derivatives(traj, t):
    """q̇_d = d/dt q_d and q̈_d = d/dt q̇_d: by autograd and by central differences."""
    t = t.detach().clone().requires_grad_(True)
    out = traj(t)
    n = out.shape[-1]
    for order in (0, 1):
        for joint in range(n):
            (grad,) = torch.autograd.grad(out[:, order, joint].sum(), t, retain_graph=True)
            torch.testing.assert_close(grad, out[:, order + 1, joint].detach())
    h = 1e-5
    td = t.detach()
    fd = (traj(td + h) - traj(td - h)) / (2 * h)
    scale = out.detach().abs().max().item()
    torch.testing.assert_close(fd[:, :2], out.detach()[:, 1:], rtol=0, atol=1e-8 * scale)


def test_paper_trajectory_derivatives_match_autograd_and_finite_differences():
    assert_analytic_derivatives(paper_trajectory(), rand((25,), 40, 0.0, 10.0))


def test_sine_sum_centre_shifts_the_position_only():
    base = SineSum(amplitude=((0.5, 0.2, 1.0),), frequency=((1.0, 3.0, 0.5),), phase=((0, 1, 2),))
    shifted = SineSum(base.amplitude, base.frequency, base.phase, centre=(1.0, -2.0, 0.25))
    assert shifted.dof == 3
    t = rand((9,), 50, 0.0, 10.0)
    a, b = base(t), shifted(t)
    torch.testing.assert_close(b[:, 0] - a[:, 0], t64([1.0, -2.0, 0.25]).expand(9, 3))
    assert torch.equal(a[:, 1:], b[:, 1:])
    assert_analytic_derivatives(shifted, t)


def test_trajectory_names():
    assert TRAJECTORIES == ("paper", "auto")


def random_limits(n, seed):
    """Joint ranges [lower, upper] and velocity limits of a random n-joint arm: some ranges
    narrow, some velocity limits small enough to cap the amplitude, one joint continuous."""
    lower = rand((n,), seed, -3.0, -0.1)
    upper = lower + rand((n,), seed + 1, 0.2, 4.0)
    limits = torch.stack((lower, upper), -1)
    limits[3] = t64([-math.inf, math.inf])
    velocity = rand((n,), seed + 2, 0.05, 3.0)
    velocity[5] = math.inf  # no velocity limit
    return limits, velocity


def expected_auto(limits, velocity, amplitude, frequencies, margin, t):
    """The pattern of trajectory.auto_trajectory, written out per joint: ``[..., n]``."""
    w1, w2 = frequencies
    out = []
    for i, ((lo, hi), v) in enumerate(zip(limits.tolist(), velocity.tolist(), strict=True)):
        bounded = math.isfinite(lo) and math.isfinite(hi)
        centre = (lo + hi) / 2 if bounded else 0.0
        half = (hi - lo) / 2 if bounded else CONTINUOUS_HALF_RANGE
        size = min(amplitude, 1 - margin) * half
        if math.isfinite(v):
            size = min(size, (1 - margin) * v / (0.3 * w1 + 0.7 * w2))
        if i % 2 == 0:  # joints 1, 3, …: the paper's joint 1
            pattern = 0.3 * torch.cos(w1 * t) + 0.7 * torch.sin(w2 * t)
        else:
            pattern = 0.3 * torch.sin(w1 * t) + 0.7 * torch.cos(w2 * t)
        out.append(centre + size * pattern)
    return torch.stack(out, -1)


@pytest.mark.parametrize(
    ("amplitude", "frequencies", "margin"),
    [(0.5, (1.0, 2.0), 0.1), (1.0, (1.0, 2.0), 0.1), (0.8, (1.3, 2.9), 0.25), (1.0, (2.0, 0.5), 0)],
)
def test_auto_trajectory_stays_inside_joint_and_velocity_limits(amplitude, frequencies, margin):
    n = 7
    limits, velocity = random_limits(n, 51)
    traj = auto_trajectory(
        limits, velocity, amplitude=amplitude, frequencies=frequencies, margin=margin
    )
    assert isinstance(traj, SineSum) and traj.dof == n
    t = torch.linspace(0.0, 40.0, 40001, dtype=D64)
    out = traj(t)
    assert out.shape == (40001, 3, n) and out.dtype == D64
    torch.testing.assert_close(
        out[:, 0], expected_auto(limits, velocity, amplitude, frequencies, margin, t)
    )
    bounded = torch.isfinite(limits).all(-1)
    centre = torch.where(bounded, limits.mean(-1), 0.0)
    half = torch.where(bounded, (limits[:, 1] - limits[:, 0]) / 2, CONTINUOUS_HALF_RANGE)
    tol = 1e-12
    # |q_d − c| ≤ (1 − margin) × half-range: inside the joint limits with the margin kept free
    assert bool(((out[:, 0] - centre).abs() <= (1 - margin) * half + tol).all())
    lower, upper = limits[bounded].unbind(-1)
    assert bool((out[:, 0, bounded] >= lower + margin * half[bounded] - tol).all())
    assert bool((out[:, 0, bounded] <= upper - margin * half[bounded] + tol).all())
    # |q̇_d| ≤ (1 − margin) × the velocity limit
    assert bool((out[:, 1].abs() <= (1 - margin) * velocity + tol).all())
    # the caps are really exercised: some joint reaches (nearly) its velocity cap, and with
    # amplitude 1 some joint nearly its position cap (the sines peak together only nearly)
    speed_use = out[:, 1].abs().amax(0) / ((1 - margin) * velocity)
    assert speed_use.max() > 0.9
    if amplitude == 1.0:
        position_use = (out[:, 0] - centre).abs().amax(0) / ((1 - margin) * half)
        assert position_use.max() > 0.9
    assert_analytic_derivatives(traj, rand((30,), 52, 0.0, 20.0))


def test_auto_trajectory_without_velocity_limits_and_continuous_joints():
    """Two continuous joints, full amplitude, no margin: exactly the paper's trajectory."""
    arm = TwoLinkArm()
    traj = auto_trajectory(arm.joint_limits, amplitude=1.0, margin=0.0)
    t = rand((21,), 53, 0.0, 10.0)
    torch.testing.assert_close(traj(t), paper_trajectory()(t), rtol=0, atol=1e-15)
    half = auto_trajectory(arm.joint_limits)  # the defaults: amplitude 0.5, margin 0.1
    torch.testing.assert_close(half(t), 0.5 * paper_trajectory()(t), rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"amplitude": 0.0}, "amplitude"),
        ({"amplitude": 1.5}, "amplitude"),
        ({"margin": 1.0}, "margin"),
        ({"margin": -0.1}, "margin"),
        ({"frequencies": (0.0, 2.0)}, "frequencies"),
        ({"frequencies": (1.0, -2.0)}, "frequencies"),
    ],
)
def test_auto_trajectory_rejects_bad_options(options, match):
    with pytest.raises(ValueError, match=match):
        auto_trajectory(TwoLinkArm().joint_limits, **options)
