"""arnac_torch.robots: URDF serial arms against independent answers (SPEC §8).

- Pinocchio (the oracle): M (crba), G (computeGeneralizedGravity), C q̇ + G (nonLinearEffects),
  forward dynamics (aba) and inverse dynamics (rnea), energies and frame placements, on Panda
  (to panda_link8, fingers locked with buildReducedModel), UR5 and ``tests/assets/test_arm.urdf``
  (rotated origins, an unaligned continuous axis, a fixed joint mid-chain, an unaligned
  prismatic joint, rotated inertials with products of inertia, locked side branches);
- the paper's closed form for the shipped ``two_link`` asset (SPEC §1), to 1e-12;
- pytorch-kinematics' FK for ``end_pose``;
- properties: M SPD, Ṁ − 2C skew, power balance, batching, gradients;
- every error message.

Both layouts of the dynamics are checked (``route``: batch-major, the arithmetic of batches
eager and compiled; joint-major, a single robot's); eager against compiled is
``test_compiled_forward_dynamics_equals_eager`` (one real fullgraph compile; more are ``slow``).
"""

from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import arnac_torch.robots.rigid_body as rigid_body
from arnac_torch.robots import (
    BUILTIN_ROBOTS,
    RigidBodyRobot,
    RobotError,
    RobotModel,
    load_robot,
)
from arnac_torch.robots import urdf as urdf_module

ASSETS = Path(__file__).parent / "assets"
TEST_ARM = ASSETS / "test_arm.urdf"
F64 = torch.float64
TOL = 1e-10  # max relative error vs Pinocchio


def _has_example_robot_data() -> bool:
    try:
        urdf_module._example_robot_data_dir()
    except RobotError:
        return False
    return True


HAS_ERD = _has_example_robot_data()
needs_erd = pytest.mark.skipif(not HAS_ERD, reason="pip install example-robot-data")


def rel_err(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-300))


# -- robots ------------------------------------------------------------------------------------
ROBOT_ARGS = {
    "panda": ("panda", None),
    "ur5": ("ur5", None),
    "test_arm": (str(TEST_ARM), "flange"),
    "two_link": ("two_link", None),
}


@pytest.fixture(scope="module", params=list(ROBOT_ARGS))
def robot(request) -> RigidBodyRobot:
    source, end = ROBOT_ARGS[request.param]
    if source in ("panda", "ur5") and not HAS_ERD:
        pytest.skip("pip install example-robot-data")
    return load_robot(source, end)


@pytest.fixture(scope="module")
def mixed_arm() -> RigidBodyRobot:
    """tests/assets/test_arm.urdf: rotated origins, an oblique axis, a prismatic and a
    continuous joint, a fixed joint mid-chain and a locked side branch."""
    return load_robot(TEST_ARM, "flange")


@pytest.fixture(scope="module")
def two_link() -> RigidBodyRobot:
    return load_robot("two_link")


def random_state(robot: RobotModel, batch: int = 16, seed: int = 0):
    """q within the joint limits (continuous: [-π, π]), and random q̇, q̈, τ."""
    gen = torch.Generator().manual_seed(seed)
    lim = robot.joint_limits.clone()
    lim[:, 0] = torch.where(torch.isinf(lim[:, 0]), -math.pi, lim[:, 0])
    lim[:, 1] = torch.where(torch.isinf(lim[:, 1]), math.pi, lim[:, 1])
    n = robot.dof
    q = lim[:, 0] + (lim[:, 1] - lim[:, 0]) * torch.rand(batch, n, dtype=F64, generator=gen)
    qd = torch.randn(batch, n, dtype=F64, generator=gen)
    qdd = torch.randn(batch, n, dtype=F64, generator=gen)
    tau = 5.0 * torch.randn(batch, n, dtype=F64, generator=gen)
    return q, qd, qdd, tau


@pytest.fixture(params=["batch_major", "joint_major"])
def route(request):
    """Each layout of the dynamics, forced for every call: ``route(robot)`` is the copy."""

    def forced(robot: RigidBodyRobot) -> RigidBodyRobot:
        return robot.with_layout(request.param)

    forced.name = request.param
    return forced


# -- Pinocchio ---------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def pin():
    return pytest.importorskip("pinocchio")


def pin_model(pin, robot: RigidBodyRobot, payload: float = 0.0):
    """The same URDF in Pinocchio, reduced to the chain (off-chain joints locked at neutral)."""
    full = pin.buildModelFromUrdf(str(robot.chain.path))
    lock = [full.getJointId(name) for name in full.names[1:] if name not in robot.joint_names]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    assert tuple(model.names[1:]) == robot.joint_names
    model.gravity.linear = robot.gravity_vector.numpy().copy()
    if payload:
        frame = model.frames[model.getFrameId(robot.payload_link)]
        point = pin.Inertia(payload, frame.placement.translation.copy(), np.zeros((3, 3)))
        model.inertias[frame.parentJoint] = model.inertias[frame.parentJoint] + point
    return model


def pin_config(pin, model, q: np.ndarray) -> np.ndarray:
    """Pinocchio configuration of a velocity-sized angle vector (continuous: cos, sin)."""
    return pin.integrate(model, pin.neutral(model), q)


def pin_quantities(pin, model, q, qd, qdd, tau):
    data = model.createData()
    out = {"M": [], "g": [], "b": [], "fd": [], "id": [], "kin": [], "pot": []}
    for k in range(q.shape[0]):
        x = pin_config(pin, model, q[k])
        m = pin.crba(model, data, x).copy()
        out["M"].append(np.triu(m) + np.triu(m, 1).T)
        out["g"].append(pin.computeGeneralizedGravity(model, data, x).copy())
        out["b"].append(pin.nonLinearEffects(model, data, x, qd[k]).copy())
        out["fd"].append(pin.aba(model, data, x, qd[k], tau[k]).copy())
        out["id"].append(pin.rnea(model, data, x, qd[k], qdd[k]).copy())
        out["kin"].append(pin.computeKineticEnergy(model, data, x, qd[k]))
        out["pot"].append(pin.computePotentialEnergy(model, data, x))
    return {key: np.array(val) for key, val in out.items()}


def ours(robot, q, qd, qdd, tau, payload=None):
    return {
        "M": robot.mass_matrix(q, payload),
        "g": robot.gravity(q, payload),
        "b": robot.bias_torque(q, qd, payload, friction=False),
        "fd": robot.forward_dynamics(q, qd, tau, payload, friction=False),
        "id": robot.inverse_dynamics(q, qd, qdd, payload, friction=False),
        "energy": robot.energy(q, qd, payload),
    }


def test_matches_pinocchio(pin, robot, route):
    robot = route(robot)
    q, qd, qdd, tau = random_state(robot)
    ref = pin_quantities(pin, pin_model(pin, robot), *(x.numpy() for x in (q, qd, qdd, tau)))
    got = ours(robot, q, qd, qdd, tau)
    errors = {key: rel_err(got[key], ref[key]) for key in ("M", "g", "b", "fd", "id")}
    errors["energy"] = rel_err(got["energy"], ref["kin"] + ref["pot"])
    print(f"\n{robot.name} [{route.name}] max relative error vs Pinocchio: {errors}")
    assert max(errors.values()) <= TOL, errors


@pytest.mark.parametrize("name", [pytest.param("panda", marks=needs_erd), "test_arm"])
def test_payload_matches_pinocchio(pin, name, route):
    robot = route(load_robot(*ROBOT_ARGS[name]))
    q, qd, qdd, tau = random_state(robot, seed=1)
    ref = pin_quantities(
        pin, pin_model(pin, robot, payload=0.7), *(x.numpy() for x in (q, qd, qdd, tau))
    )
    got = ours(robot, q, qd, qdd, tau, payload=0.7)
    for key in ("M", "g", "b", "fd", "id"):
        assert rel_err(got[key], ref[key]) <= TOL, key
    assert rel_err(got["energy"], ref["kin"] + ref["pot"]) <= TOL
    # a per-sample payload tensor equals the per-sample floats, to round-off: the eager route's
    # constant maps are BLAS mm calls whose kernel (and order of summation) depends on the batch
    # size, ~1e-16 relative in M, amplified by cond M ≈ 1e3 in the solve
    masses = torch.linspace(0.0, 2.0, q.shape[0], dtype=F64)
    batched = robot.forward_dynamics(q, qd, tau, masses)
    looped = torch.stack(
        [robot.forward_dynamics(q[k], qd[k], tau[k], float(masses[k])) for k in range(len(q))]
    )
    torch.testing.assert_close(batched, looped, rtol=TOL, atol=TOL)


def test_custom_gravity_matches_pinocchio(pin):
    robot = load_robot(TEST_ARM, "flange", gravity=(1.0, -2.0, -9.0))
    assert torch.equal(robot.gravity_vector, torch.tensor([1.0, -2.0, -9.0], dtype=F64))
    q, qd, qdd, tau = random_state(robot, seed=2)
    ref = pin_quantities(pin, pin_model(pin, robot), *(x.numpy() for x in (q, qd, qdd, tau)))
    got = ours(robot, q, qd, qdd, tau)
    for key in ("g", "b", "fd", "id"):
        assert rel_err(got[key], ref[key]) <= TOL, key


def test_end_pose_matches_pinocchio(pin, robot):
    q, *_ = random_state(robot, seed=3)
    model = pin_model(pin, robot)
    data = model.createData()
    frame = model.getFrameId(robot.end_link)
    ref = []
    for k in range(q.shape[0]):
        pin.framesForwardKinematics(model, data, pin_config(pin, model, q[k].numpy()))
        ref.append(data.oMf[frame].homogeneous.copy())
    assert rel_err(robot.end_pose(q), np.array(ref)) <= TOL
    link = robot.chain.links[-1]  # any link, e.g. a locked finger / side-branch tip
    frame = model.getFrameId(link)
    pin.framesForwardKinematics(model, data, pin_config(pin, model, q[0].numpy()))
    assert rel_err(robot.link_pose(q[0], link), data.oMf[frame].homogeneous) <= TOL


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # pytorch-kinematics uses torch.jit
def test_end_pose_matches_pytorch_kinematics(robot):
    pk = pytest.importorskip("pytorch_kinematics")
    from pytorch_kinematics.urdf_parser_py.urdf import URDF

    data = Path(robot.chain.path).read_bytes()
    parsed = URDF.from_xml_string(data)
    tree = pk.build_chain_from_urdf(data)
    # the stock parser stores offsets in float32: rebuild them in float64
    for joint in parsed.joints:
        frame = tree.find_frame(joint.child)
        origin = joint.origin
        xyz = torch.tensor(origin.xyz if origin else [0.0] * 3, dtype=F64)
        rpy = torch.tensor(origin.rpy if origin else [0.0] * 3, dtype=F64)
        frame.joint.offset = pk.Transform3d(rot=pk.quaternion_from_euler(rpy, "sxyz"), pos=xyz)
        axis = torch.tensor(joint.axis or (1.0, 0.0, 0.0), dtype=F64)
        frame.joint.axis = axis / axis.norm()
    for link in parsed.links:
        tree.find_frame(link.name).link.offset = pk.Transform3d(dtype=F64)
    chain = pk.SerialChain(tree, robot.end_link, dtype=F64)
    assert tuple(chain.get_joint_parameter_names()) == robot.joint_names
    q, *_ = random_state(robot, seed=4)
    ref = chain.forward_kinematics(q).get_matrix()
    assert rel_err(robot.end_pose(q), ref) <= 1e-12


# -- the paper's arm -----------------------------------------------------------------------------
def two_link_closed_form(q, qd, m2=1.0, m1=2.0, l1=0.8, l2=1.0, g=9.81):
    q1, q2 = q[..., 0], q[..., 1]
    c2 = torch.cos(q2)
    m11 = (m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2
    m12 = m2 * l2**2 + m2 * l1 * l2 * c2
    m22 = torch.full_like(c2, m2 * l2**2)
    mass = torch.stack((torch.stack((m11, m12), -1), torch.stack((m12, m22), -1)), -2)
    h = m2 * l1 * l2 * torch.sin(q2)
    cqd = torch.stack((-h * qd[..., 1] * (2 * qd[..., 0] + qd[..., 1]), h * qd[..., 0] ** 2), -1)
    g2 = m2 * g * l2 * torch.cos(q1 + q2)
    grav = torch.stack(((m1 + m2) * g * l1 * torch.cos(q1) + g2, g2), -1)
    fric = torch.tensor([10.0, 3.0], dtype=F64) * qd + torch.tensor(
        [0.4, 0.1], dtype=F64
    ) * torch.sign(qd)
    tip = torch.stack(
        (
            l1 * torch.cos(q1) + l2 * torch.cos(q1 + q2),
            l1 * torch.sin(q1) + l2 * torch.sin(q1 + q2),
        ),
        -1,
    )
    return mass, cqd, grav, fric, tip


@pytest.mark.parametrize("payload", [None, 0.5])
def test_two_link_asset_equals_closed_form(two_link, payload, route):
    two_link = route(two_link)
    assert two_link.joint_names == ("joint1", "joint2")
    assert two_link.end_link == two_link.payload_link == "tip"
    assert torch.equal(two_link.viscous, torch.tensor([10.0, 3.0], dtype=F64))
    assert torch.equal(two_link.coulomb, torch.tensor([0.4, 0.1], dtype=F64))
    assert torch.isinf(two_link.joint_limits).all()
    q, qd, _, tau = random_state(two_link, batch=32, seed=5)
    m2 = 1.0 + (payload or 0.0)
    mass, cqd, grav, fric, tip = two_link_closed_form(q, qd, m2=m2)
    tol = {"rtol": 1e-12, "atol": 1e-12}
    torch.testing.assert_close(two_link.mass_matrix(q, payload), mass, **tol)
    torch.testing.assert_close(two_link.coriolis_torque(q, qd, payload), cqd, **tol)
    torch.testing.assert_close(two_link.gravity(q, payload), grav, **tol)
    torch.testing.assert_close(two_link.friction(qd), fric, **tol)
    torch.testing.assert_close(two_link.bias_torque(q, qd, payload), cqd + grav + fric, **tol)
    qdd = torch.linalg.solve(mass, tau - cqd - grav - fric)
    torch.testing.assert_close(two_link.forward_dynamics(q, qd, tau, payload), qdd, **tol)
    pose = two_link.end_pose(q)
    torch.testing.assert_close(pose[..., [0, 2], 3], tip, **tol)
    # the paper's Coriolis matrix (SPEC §1) from the Christoffel symbols
    h = m2 * 0.8 * 1.0 * torch.sin(q[:, 1])
    c_paper = torch.stack(
        (
            torch.stack((-h * qd[:, 1], -h * (qd[:, 0] + qd[:, 1])), -1),
            torch.stack((h * qd[:, 0], torch.zeros_like(h)), -1),
        ),
        -2,
    )
    torch.testing.assert_close(two_link.coriolis(q, qd, payload), c_paper, **tol)


def test_two_link_matches_closed_form_class(two_link):
    TwoLinkArm = pytest.importorskip("arnac_torch.robots.two_link").TwoLinkArm
    arm = TwoLinkArm()
    q, qd, _, tau = random_state(two_link, seed=6)
    for payload in (None, 0.5):
        torch.testing.assert_close(
            two_link.forward_dynamics(q, qd, tau, payload),
            arm.forward_dynamics(q, qd, tau, payload),
            rtol=1e-12,
            atol=1e-12,
        )
        torch.testing.assert_close(
            two_link.energy(q, qd, payload), arm.energy(q, qd, payload), rtol=1e-12, atol=1e-12
        )


# -- properties ----------------------------------------------------------------------------------
def test_mass_matrix_spd(robot, route):
    robot = route(robot)
    q, *_ = random_state(robot, batch=64, seed=7)
    mass = robot.mass_matrix(q)
    torch.testing.assert_close(mass, mass.mT, rtol=0, atol=0)
    assert (torch.linalg.eigvalsh(mass) > 0).all()
    torch.linalg.cholesky(mass)  # raises if not SPD


def test_coriolis_matrix_skew_and_torque(robot):
    q, qd, *_ = random_state(robot, batch=8, seed=8)
    coriolis = robot.coriolis(q, qd, payload=0.3)
    torch.testing.assert_close(
        (coriolis @ qd.unsqueeze(-1)).squeeze(-1),
        robot.coriolis_torque(q, qd, payload=0.3),
        rtol=1e-10,
        atol=1e-10,
    )
    _, mdot = torch.func.jvp(lambda x: robot.mass_matrix(x, 0.3), (q,), (qd,))
    skew = mdot - 2 * coriolis
    torch.testing.assert_close(skew, -skew.mT, rtol=1e-10, atol=1e-10)


def test_power_balance(robot, route):
    """dE/dt = q̇ᵀ (τ − F − u) along the forward dynamics (at random states, by jvp)."""
    robot = route(robot)
    q, qd, _, tau = random_state(robot, batch=8, seed=9)
    u = torch.randn_like(tau)
    for friction in (False, True):
        qdd = robot.forward_dynamics(q, qd, tau, 0.4, disturbance=u, friction=friction)
        _, edot = torch.func.jvp(lambda a, b: robot.energy(a, b, 0.4), (q, qd), (qd, qdd))
        power = (qd * (tau - u - (robot.friction(qd) if friction else 0.0))).sum(-1)
        torch.testing.assert_close(edot, power, rtol=1e-9, atol=1e-9)


def test_energy_conserved_along_rk4(mixed_arm):
    robot = mixed_arm.without_friction()
    q, qd, *_ = random_state(robot, batch=4, seed=10)
    tau = torch.zeros_like(q)
    e0 = robot.energy(q, qd)
    h = 2e-3

    def f(x, v):
        return robot.forward_dynamics(x, v, tau)

    for _ in range(100):
        a1 = f(q, qd)
        a2 = f(q + 0.5 * h * qd, qd + 0.5 * h * a1)
        a3 = f(q + 0.5 * h * (qd + 0.5 * h * a1), qd + 0.5 * h * a2)
        a4 = f(q + h * (qd + 0.5 * h * a2), qd + h * a3)
        q, qd = q + h * qd + h * h / 6 * (a1 + a2 + a3), qd + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    torch.testing.assert_close(robot.energy(q, qd), e0, rtol=1e-8, atol=1e-8)


def test_inverse_of_forward(robot, route):
    robot = route(robot)
    q, qd, _, tau = random_state(robot, seed=11)
    u = torch.randn_like(tau)
    qdd = robot.forward_dynamics(q, qd, tau, 0.2, disturbance=u)
    back = robot.inverse_dynamics(q, qd, qdd, 0.2, disturbance=u)
    torch.testing.assert_close(back, tau, rtol=1e-9, atol=1e-9)
    # the generic (base-class) formulas agree with the specialised ones
    assert rel_err(RobotModel.inverse_dynamics(robot, q, qd, qdd, 0.2, u), tau) <= 1e-10
    generic = RobotModel.forward_dynamics(robot, q, qd, tau, 0.2, u)
    assert rel_err(generic, qdd) <= 1e-10


def test_friction_closed_form(mixed_arm):
    qd = torch.tensor([[0.5, -2.0, 0.0, 1.5]], dtype=F64)
    expected = torch.tensor([[0.5 * 0.5 + 0.2, 0.3 * -2.0 - 0.1, 0.0, 0.0]], dtype=F64)
    torch.testing.assert_close(mixed_arm.friction(qd), expected)
    q, _, _, tau = random_state(mixed_arm, batch=1, seed=12)
    with_f = mixed_arm.forward_dynamics(q, qd, tau)
    shifted = mixed_arm.forward_dynamics(q, qd, tau - expected, friction=False)
    torch.testing.assert_close(with_f, shifted, rtol=1e-12, atol=1e-12)
    custom = mixed_arm.with_friction(viscous=[1, 2, 3, 4], coulomb=0.5)
    torch.testing.assert_close(custom.viscous, torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=F64))
    torch.testing.assert_close(custom.coulomb, torch.full((4,), 0.5, dtype=F64))
    assert torch.equal(custom.friction(qd), torch.tensor([[0.5 + 0.5, -4 - 0.5, 0, 6 + 0.5]]))
    free = mixed_arm.without_friction()
    assert torch.equal(free.friction(qd), torch.zeros_like(qd))
    assert torch.equal(mixed_arm.viscous, torch.tensor([0.5, 0.3, 2.0, 0.0], dtype=F64))


def test_batched_equals_loop_and_leading_dims(mixed_arm, route):
    mixed_arm = route(mixed_arm)
    q, qd, _, tau = random_state(mixed_arm, batch=12, seed=13)
    payload = torch.linspace(0, 1, 12, dtype=F64)
    batched = mixed_arm.forward_dynamics(q, qd, tau, payload)
    looped = torch.stack(
        [mixed_arm.forward_dynamics(q[k], qd[k], tau[k], payload[k]) for k in range(12)]
    )
    torch.testing.assert_close(batched, looped, rtol=1e-12, atol=1e-12)
    shaped = [x.reshape(3, 4, -1) for x in (q, qd, tau)]
    out = mixed_arm.forward_dynamics(*shaped, payload.reshape(3, 4))
    assert out.shape == (3, 4, 4)
    torch.testing.assert_close(out.reshape(12, -1), batched, rtol=1e-12, atol=1e-12)
    assert mixed_arm.mass_matrix(shaped[0]).shape == (3, 4, 4, 4)
    assert mixed_arm.energy(shaped[0], shaped[1]).shape == (3, 4)
    assert mixed_arm.end_pose(shaped[0]).shape == (3, 4, 4, 4)
    assert mixed_arm.gravity(q[0]).shape == (4,)
    # q broadcast against a batch of velocities, payload a 0-d tensor
    out = mixed_arm.forward_dynamics(q[0], qd, tau, torch.tensor(0.5, dtype=F64))
    assert out.shape == (12, 4)


def test_gradcheck(mixed_arm, route):
    mixed_arm = route(mixed_arm)
    q, qd, _, tau = random_state(mixed_arm, batch=2, seed=14)
    payload = torch.tensor([0.3, 0.6], dtype=F64)
    inputs = tuple(x.clone().requires_grad_() for x in (q, qd, tau, payload))

    def fd(a, b, c, m):
        return mixed_arm.forward_dynamics(a, b, c, m, friction=False)

    assert torch.autograd.gradcheck(fd, inputs)
    assert torch.autograd.gradcheck(lambda a: mixed_arm.end_pose(a), inputs[:1])


def test_nonfinite_state_stays_per_sample(mixed_arm, route):
    """A diverged (NaN) sample gives NaN for itself only, and never raises."""
    mixed_arm = route(mixed_arm)
    q, qd, _, tau = random_state(mixed_arm, batch=3, seed=15)
    q[1, 0] = torch.nan
    out = mixed_arm.forward_dynamics(q, qd, tau)
    assert torch.isnan(out[1]).all() and torch.isfinite(out[[0, 2]]).all()


@needs_erd
def test_metadata_to_and_builtins():
    robot = load_robot("panda")
    assert robot.dof == 7 and robot.end_link == "panda_link8"
    assert robot.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert robot.chain.locked_joints == ("panda_finger_joint1", "panda_finger_joint2")
    assert robot.urdf == "panda" and robot.name == "panda"
    assert robot.joint_limits.shape == (7, 2)
    assert torch.allclose(robot.viscous, torch.full((7,), 0.003, dtype=F64))
    assert torch.equal(robot.coulomb, torch.zeros(7, dtype=F64))
    assert {"two_link", "panda", "ur5", "ur10", "xarm7"} <= set(BUILTIN_ROBOTS)
    ur5 = load_robot("ur5")
    assert ur5.dof == 6 and ur5.end_link == "tool0"
    f32 = load_robot(TEST_ARM, "flange").to(dtype=torch.float32)
    assert f32.dtype == torch.float32 and f32.viscous.dtype == torch.float32
    q = torch.zeros(2, 4)
    assert f32.forward_dynamics(q, q, q).dtype == torch.float32
    arm = load_robot(TEST_ARM, "l3", payload_link="l2b")
    assert arm.dof == 3 and arm.payload_link == "l2b" and arm.end_link == "l3"
    assert arm.joint_types == ("revolute", "continuous", "prismatic")
    assert "dof=3" in repr(arm)


@pytest.mark.slow
def test_torch_compile_fullgraph(mixed_arm):
    """The simulator's compile settings: fullgraph, static shapes, C++ wrapper, no SIMD."""
    if shutil.which("gcc") is None and shutil.which("c++") is None:
        pytest.skip("no C++ compiler")
    q, qd, qdd, tau = random_state(mixed_arm, batch=8, seed=16)
    payload = torch.full((8,), 0.25, dtype=F64)

    def step(q, qd, qdd, tau, payload):
        return (
            mixed_arm.forward_dynamics(q, qd, tau, payload),
            mixed_arm.inverse_dynamics(q, qd, qdd, payload),
            mixed_arm.mass_matrix(q, payload),
            mixed_arm.energy(q, qd, payload),
        )

    compiled = torch.compile(
        step,
        fullgraph=True,
        dynamic=False,
        options={"cpp_wrapper": True, "cpp.simdlen": 1},
    )
    got_all, want_all = compiled(q, qd, qdd, tau, payload), step(q, qd, qdd, tau, payload)
    for got, want in zip(got_all, want_all, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-11, atol=1e-11)


def test_compiled_forward_dynamics_equals_eager(mixed_arm):
    """One arithmetic: torch.compile (fullgraph, the batch dynamic as the simulator marks it)
    of the batch-major forward dynamics equals the eager call to 1e-10 relative."""
    q, qd, _, tau = random_state(mixed_arm, batch=6, seed=17)
    payload = torch.full((6,), 0.25, dtype=F64)
    torch._dynamo.maybe_mark_dynamic(q, 0)
    compiled = torch.compile(mixed_arm.forward_dynamics, fullgraph=True)
    got, want = compiled(q, qd, tau, payload), mixed_arm.forward_dynamics(q, qd, tau, payload)
    assert rel_err(got, want) <= 1e-10


def test_the_layout_rule():
    """layout="auto": one robot joint-major, a batch batch-major, whatever the backend; a
    forced layout holds for every call and is kept by copies."""
    from arnac_torch.robots.dynamics import BatchMajor
    from arnac_torch.robots.joint_major import JointMajor

    arm = load_robot(TEST_ARM, "flange")
    assert arm.layout == "auto"
    assert isinstance(arm.layout_of(1), JointMajor)
    assert isinstance(arm.layout_of(2), BatchMajor)
    forced = arm.with_layout("batch_major").with_algorithm("aba")
    assert forced.layout == "batch_major" and isinstance(forced.layout_of(1), BatchMajor)
    with pytest.raises(RobotError, match="layout must be one of auto, batch_major, joint_major"):
        arm.with_layout("row_major")


# -- forward dynamics algorithms: ABA (O(n)) against Pinocchio and CRBA -------
@pytest.mark.parametrize("payload", [0.0, 0.7])
def test_aba_matches_pinocchio(pin, robot, route, payload):
    """Featherstone's ABA (``algorithm="aba"``) equals Pinocchio's ``aba``."""
    robot = route(robot)
    aba = robot.with_algorithm("aba")
    assert aba.algorithm == "aba" and robot.algorithm == "crba"
    q, qd, qdd, tau = random_state(robot, seed=21)
    model = pin_model(pin, robot, payload=payload)
    ref = pin_quantities(pin, model, *(x.numpy() for x in (q, qd, qdd, tau)))["fd"]
    got = aba.forward_dynamics(q, qd, tau, payload, friction=False)
    assert rel_err(got, ref) <= TOL
    # leading batch dimensions, and a per-sample payload tensor equal to the floats
    got = aba.forward_dynamics(
        *(x.reshape(4, 4, -1) for x in (q, qd, tau)), payload, friction=False
    )
    assert got.shape == (4, 4, robot.dof) and rel_err(got.reshape(16, -1), ref) <= TOL


def test_aba_equals_crba_with_friction_disturbance_and_payload(robot, route):
    robot = route(robot)
    q, qd, _, tau = random_state(robot, batch=12, seed=22)
    friction = robot.with_friction(0.4, 0.3)
    u = torch.randn_like(tau)
    payload = torch.linspace(0.0, 1.5, 12, dtype=F64)
    want = friction.with_algorithm("crba").forward_dynamics(q, qd, tau, payload, u)
    got = friction.with_algorithm("aba").forward_dynamics(q, qd, tau, payload, u)
    assert rel_err(got, want) <= TOL
    for fric in (False, True):  # the flags as in the CRBA path
        args = (q[0], qd[0], tau[0], 0.2, u[0], fric)
        a = friction.with_algorithm("aba").forward_dynamics(*args)
        b = friction.with_algorithm("crba").forward_dynamics(*args)
        assert rel_err(a, b) <= TOL


def test_aba_gradcheck_and_nonfinite(mixed_arm, route):
    mixed_arm = route(mixed_arm)
    aba = mixed_arm.with_algorithm("aba")
    q, qd, _, tau = random_state(mixed_arm, batch=3, seed=23)
    inputs = tuple(x.clone().requires_grad_() for x in (q[:2], qd[:2], tau[:2]))
    assert torch.autograd.gradcheck(lambda a, b, c: aba.forward_dynamics(a, b, c, 0.3), inputs)
    q[1, 0] = torch.nan
    out = aba.forward_dynamics(q, qd, tau)
    assert torch.isnan(out[1]).all() and torch.isfinite(out[[0, 2]]).all()


def test_the_algorithm_is_the_models_choice():
    """robot.algorithm: "crba" by default, "aba" on request, kept by copies; never chosen by
    the batch size or the backend (both run what the model says)."""
    arm = load_robot(TEST_ARM, "flange", algorithm="aba")
    assert arm.algorithm == "aba" and load_robot(TEST_ARM, "flange").algorithm == "crba"
    assert arm.with_friction(0.1).algorithm == "aba"  # copies keep it
    assert arm.to(dtype=torch.float32).algorithm == "aba"
    with pytest.raises(RobotError, match="algorithm must be one of crba, aba"):
        load_robot(TEST_ARM, "flange", algorithm="lu")


@pytest.mark.slow
@needs_erd
def test_aba_compiled_rollout_equals_eager():
    """simulate(compile=True) with ABA (fullgraph) equals the eager loop, and CRBA."""
    from arnac_torch import PD, RolloutSpec, Scenario, simulate
    from arnac_torch.sim.trajectory import auto_trajectory

    robot = load_robot("panda", algorithm="aba")
    trajectory = auto_trajectory(robot.joint_limits, robot.velocity_limits)
    q0 = trajectory(torch.zeros((), dtype=F64))[0] + 0.1
    scenario = Scenario(payload_time=0.01, disturbance_time=0.015, disturbance_amplitude=2.0)
    spec = RolloutSpec(robot=robot, scenario=scenario, trajectory=trajectory, q0=q0, T=0.03)
    kp = torch.tensor([145.5, 279.1, 141.8, 100.0, 3.58, 5.30, 0.668], dtype=F64)
    with torch.no_grad():
        runs = [simulate(PD(kp, kp / 5), spec, batch=2, compile=c) for c in (False, True)]
        crba = simulate(
            PD(kp, kp / 5),
            spec.replace(robot=robot.with_algorithm("crba")),
            batch=2,
            compile=False,
        )
    assert [r.backend for r in runs] == ["eager", "compiled"]
    assert not runs[0].diverged.any()
    for other in (runs[1], crba):
        torch.testing.assert_close(other.q, runs[0].q, rtol=0, atol=1e-10)
        torch.testing.assert_close(other.qd, runs[0].qd, rtol=0, atol=1e-10)


# -- errors --------------------------------------------------------------------------------------
ARM_TEMPLATE = """<?xml version="1.0"?>
<robot name="bad">
  <link name="base"/>
  <joint name="j1" type="{jtype}">
    <parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>{mimic}
  </joint>
  <link name="l1">
    <inertial>
      <mass value="{mass}"/>
      <inertia ixx="{ixx}" ixy="{ixy}" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/>
    </inertial>
  </link>
</robot>
"""


def write(tmp_path: Path, text: str, name: str = "robot.urdf") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def arm_text(jtype="revolute", mass=1.0, ixx=0.1, ixy=0.0, iyy=0.1, izz=0.1, mimic=""):
    return ARM_TEMPLATE.format(
        jtype=jtype, mass=mass, ixx=ixx, ixy=ixy, iyy=iyy, izz=izz, mimic=mimic
    )


def raises(fragment: str, *args, **kwargs) -> str:
    with pytest.raises(RobotError) as info:
        load_robot(*args, **kwargs)
    message = str(info.value)
    assert fragment in message, message
    assert "\n" not in message
    return message


def test_error_missing_file(tmp_path):
    message = raises("URDF file not found", tmp_path / "nope.urdf")
    assert str(tmp_path / "nope.urdf") in message
    raises("builtin robots: two_link, panda, ur3, ur5, ur10, xarm7", "pandaa")


def test_error_not_xml(tmp_path):
    raises("not valid XML (line 1, column 0: syntax error)", write(tmp_path, "not xml at all"))
    truncated = write(tmp_path, arm_text()[:200])
    message = raises("not valid XML (line 6", truncated)
    assert str(truncated) in message


def test_error_not_a_robot(tmp_path):
    path = write(tmp_path, '<?xml version="1.0"?><sdf version="1.6"><model name="m"/></sdf>')
    raises("not a URDF: the root element is <sdf>, expected <robot>", path)


def test_error_xml_bomb_refused_unexpanded(tmp_path):
    lols = "".join(f'<!ENTITY lol{i} "{f"&lol{i - 1};" * 10}">' for i in range(1, 10))
    bomb = (
        f'<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol0 "lol">{lols}]>'
        '<robot name="x"><link name="&lol9;"/></robot>'
    )
    raises("refused: the XML declares an entity 'lol0'", write(tmp_path, bomb))
    raises("XML bomb", write(tmp_path, bomb))


def test_error_external_entity_refused(tmp_path):
    xxe = (
        '<?xml version="1.0"?><!DOCTYPE robot [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>'
        '<robot name="x"><link name="&xxe;"/></robot>'
    )
    raises("refused: the XML declares an external entity 'xxe'", write(tmp_path, xxe))
    dtd = (
        '<?xml version="1.0"?><!DOCTYPE robot SYSTEM "http://example.com/r.dtd">'
        '<robot name="x"><link name="a"/></robot>'
    )
    raises(
        "refused: the XML references an external DTD (http://example.com/r.dtd)",
        write(tmp_path, dtd),
    )
    plain = '<?xml version="1.0"?><!DOCTYPE robot><robot name="x"><link name="a"/></robot>'
    raises("refused: the XML has a DOCTYPE declaration", write(tmp_path, plain))


def test_error_unknown_end_link():
    message = raises("unknown end_link 'flang'; did you mean 'flange'?", TEST_ARM, "flang")
    assert "(links: base_link, l1, side_link" in message
    raises("unknown payload_link 'tipp'; did you mean 'tip'?", "two_link", payload_link="tipp")


@needs_erd
def test_error_unknown_end_link_builtin():
    raises("unknown end_link 'panda_link9'; did you mean 'panda_link8'?", "panda", "panda_link9")
    raises("payload_link 'base' is fixed to the base", "ur5", payload_link="base")


def test_error_branching_tree_needs_end_link():
    raises(
        "the kinematic tree branches; pass end_link= one of the leaf links: side_tip, tool, finger",
        TEST_ARM,
    )
    # a single chain with fixed side links resolves to its tip
    asset = Path(rigid_body.__file__).parent / "assets" / "two_link.urdf"
    assert load_robot(asset).end_link == "tip"


def test_error_bad_inertia(tmp_path):
    raises("link 'l1' has a negative mass (-1 kg)", write(tmp_path, arm_text(mass=-1)))
    raises(
        "link 'l1' has an inertia tensor that is not positive semi-definite",
        write(tmp_path, arm_text(ixx=0.1, ixy=0.5, iyy=0.1)),
    )
    raises(
        "link 'l1' has an inertia tensor that violates the triangle inequality",
        write(tmp_path, arm_text(ixx=0.1, iyy=0.1, izz=0.5)),
    )
    # a point mass (zero inertia) is fine
    robot = load_robot(write(tmp_path, arm_text(ixx=0, iyy=0, izz=0)))
    assert robot.dof == 1


def test_error_gravity():
    raises(
        "gravity must be 3 finite numbers (x, y, z) in the root frame, got (0, 1)",
        "two_link",
        gravity=(0, 1),
    )
    raises("gravity must be 3 finite numbers", "two_link", gravity="down")
    raises("gravity must be 3 finite numbers", "two_link", gravity=(0, 0, math.inf))


def test_error_joint_types(tmp_path):
    raises(
        "joint 'j1' has unsupported type 'floating' "
        "(supported: revolute, continuous, prismatic, fixed)",
        write(tmp_path, arm_text(jtype="floating")),
    )
    raises("joint 'j1' has unsupported type 'ball'", write(tmp_path, arm_text(jtype="ball")))
    mimic = '<mimic joint="j0"/>'
    raises(
        "joint 'j1' on the chain mimics 'j0'; mimic joints are only supported off the chain",
        write(tmp_path, arm_text(mimic=mimic)),
    )
    fixed_only = arm_text(jtype="fixed")
    raises("no moving joint between the root 'base' and end_link 'l1'", write(tmp_path, fixed_only))


def test_error_friction_lengths(mixed_arm):
    with pytest.raises(RobotError, match=r"viscous needs 1 or 4 values \(one per joint\), got 3"):
        mixed_arm.with_friction(viscous=[1, 2, 3])
    with pytest.raises(RobotError, match="coulomb needs 1 or 4 values"):
        mixed_arm.with_friction(coulomb=[[1, 2], [3, 4]])


def test_error_example_robot_data_missing(monkeypatch, tmp_path):
    def missing(name):
        raise urdf_module.importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(urdf_module.importlib.metadata, "distribution", missing)
    monkeypatch.setattr(urdf_module.sys, "prefix", str(tmp_path))
    monkeypatch.setitem(sys.modules, "example_robot_data", None)
    monkeypatch.delenv("EXAMPLE_ROBOT_DATA_MODEL_DIR", raising=False)
    raises("pip install example-robot-data", "panda")


def test_velocity_limits_are_read_and_bound_the_auto_trajectory():
    from arnac_torch.sim.trajectory import auto_trajectory

    try:
        robot = load_robot("panda", "panda_link8")
    except RobotError as exc:
        pytest.skip(str(exc))
    vmax = robot.velocity_limits
    assert vmax.shape == (7,) and bool(torch.isfinite(vmax).all()) and bool((vmax > 0).all())
    # amplitude 1 would ask for more than the limits allow: the cap must bind
    trajectory = auto_trajectory(robot.joint_limits, vmax, amplitude=1.0, margin=0.1)
    t = torch.linspace(0, 20, 20001, dtype=torch.float64)
    qd = trajectory(t)[:, 1].abs().amax(0)
    assert bool((qd <= 0.9 * vmax + 1e-9).all())
    assert bool((qd >= 0.9 * vmax - 1e-3).any())  # reached where it binds
