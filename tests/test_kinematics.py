"""The packaged URDF and its pytorch-kinematics FK against the analytic two-link model."""

from __future__ import annotations

import pytest
import torch

from arnac_torch import TwoLinkArm
from arnac_torch.kinematics import (
    END_EFFECTOR_LINK,
    JOINT_NAMES,
    arm_chain,
    arm_urdf,
    end_effector_path,
    joint_positions,
    packaged_urdf,
)


def _random_q(*shape: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(*shape, 2, generator=g, dtype=torch.float64) * 2 - 1) * 4.0


def test_packaged_urdf_is_the_generated_paper_arm():
    assert packaged_urdf() == arm_urdf(TwoLinkArm())


def test_packaged_urdf_parses_into_the_expected_chain():
    pytorch_kinematics = pytest.importorskip("pytorch_kinematics")
    chain = pytorch_kinematics.build_serial_chain_from_urdf(packaged_urdf(), END_EFFECTOR_LINK)
    assert chain.get_joint_parameter_names() == list(JOINT_NAMES)
    ours = arm_chain()
    assert ours.get_joint_parameter_names() == list(JOINT_NAMES)
    assert ours.dtype == torch.float64


def test_urdf_masses_and_lengths_match_the_arm():
    from pytorch_kinematics.urdf_parser_py.urdf import URDF

    arm = TwoLinkArm(m1=2.5, m2=0.7, l1=0.6, l2=1.3)
    robot = URDF.from_xml_string(arm_urdf(arm))
    links = robot.link_map
    assert links["elbow_mass"].inertial.mass == 2.5
    assert links[END_EFFECTOR_LINK].inertial.mass == 0.7
    assert sum(link.inertial.mass for link in robot.links if link.inertial) == pytest.approx(3.2)
    joints = {j.name: j for j in robot.joints}
    assert joints["joint2"].origin.xyz == [0.6, 0.0, 0.0]
    assert joints["end_effector_joint"].origin.xyz == [1.3, 0.0, 0.0]
    for name in JOINT_NAMES:
        assert joints[name].axis == [0.0, 0.0, 1.0]
        assert joints[name].dynamics.damping == arm.viscous[JOINT_NAMES.index(name)]
    assert "GRAVITY ACTS ALONG -y" in arm_urdf(arm)


@pytest.mark.parametrize("shape", [(7,), (3, 5), (2, 3, 4)])
def test_fk_matches_analytic_tip_positions(shape):
    arm = TwoLinkArm()
    q = _random_q(*shape)
    elbow, tip = joint_positions(q)
    elbow_ref, tip_ref = arm.tip_positions(q)
    assert elbow.shape == tip.shape == (*shape, 2)
    assert tip.dtype == torch.float64
    torch.testing.assert_close(elbow, elbow_ref, atol=1e-10, rtol=0)
    torch.testing.assert_close(tip, tip_ref, atol=1e-10, rtol=0)
    torch.testing.assert_close(end_effector_path(q), tip_ref, atol=1e-10, rtol=0)


def test_fk_for_other_arm_lengths():
    arm = TwoLinkArm(l1=0.55, l2=1.7)
    q = _random_q(11, seed=3)
    torch.testing.assert_close(
        end_effector_path(q, arm), arm.tip_positions(q)[1], atol=1e-10, rtol=0
    )
    # The paper's chain does not silently stand in for another arm.
    assert not torch.allclose(end_effector_path(q), arm.tip_positions(q)[1])


def test_shapes_dtypes_and_special_cases():
    tip = end_effector_path(torch.zeros(2, dtype=torch.float64))
    torch.testing.assert_close(tip, torch.tensor([1.8, 0.0], dtype=torch.float64))
    assert end_effector_path(torch.zeros(0, 2, dtype=torch.float64)).shape == (0, 2)
    q32 = _random_q(4).float()
    tip32 = end_effector_path(q32)
    assert tip32.dtype == torch.float32
    torch.testing.assert_close(tip32, TwoLinkArm().tip_positions(q32)[1], atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match=r"\[\.\.\., 2\]"):
        end_effector_path(torch.zeros(3, 3, dtype=torch.float64))


def test_fk_gradient_matches_analytic():
    q = _random_q(6, seed=5).requires_grad_(True)
    end_effector_path(q).sum().backward()
    q_ref = q.detach().clone().requires_grad_(True)
    TwoLinkArm().tip_positions(q_ref)[1].sum().backward()
    torch.testing.assert_close(q.grad, q_ref.grad, atol=1e-10, rtol=0)


def test_arm_chain_returns_independent_chains():
    a, b = arm_chain(), arm_chain()
    assert a is not b
    a.to(dtype=torch.float32)
    assert b.dtype == torch.float64
