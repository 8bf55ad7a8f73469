"""The safety layer inside the exported ``step`` (arnac_torch.deploy.safety), run from the package.

- status 0 over a 2-s closed loop: τ and Ŵ_next bit-identical to the ``--safety off`` package;
- on the Panda (URDF efforts 87/12 N·m, declared ranges): the clip bit is set exactly where the
  eager law's |τ| passes a limit, and τ is then the limit;
- fault injection (NaN/inf readings, NaN reference, NaN Ŵ, an absurd velocity, a weight blow-up,
  an over-limit command, a joint beyond its range, a wrong input size): the torque stays finite
  and within the limits, the status of that very period says why, the fallback torque is
  G(q̃) − D q̃̇ of the robot's own model, Ŵ is not updated from bad input, a wrong size is one
  ValueError.
"""

from __future__ import annotations

import math
import os
import stat
import warnings

import pytest
import torch
from test_deploy import PANDA, TINY, closed_loop, deployed, experiment

from arnac_torch import load_controller, save_controller
from arnac_torch.deploy.checkpoint import DeployedPlant
from arnac_torch.deploy.export import ExportedPackage, StepFunction
from arnac_torch.deploy.safety import CLIPPED, FALLBACK, REFLEX, WEIGHT_BOUND

D64 = torch.float64
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def packages(tmp_path_factory):
    """two_link nnbc with and without the layer, the Panda's PD with it (exported in turn)."""
    from arnac_torch import export_controller

    folder = tmp_path_factory.mktemp("safety")
    made = {}
    caught = []
    for robot, name, safety in (
        ("two_link", "nnbc", True),
        ("two_link", "nnbc", False),
        ("panda", "pd", True),
    ):
        exp = experiment(TINY if robot == "two_link" else PANDA)
        checkpoint = folder / f"{robot}_{name}.pt"
        plant = DeployedPlant.of(exp.deploy_spec())
        save_controller(
            checkpoint, deployed(exp, name), name=name, dt=exp.spec.dt, robot=exp.robot,
            plant=plant,
        )  # fmt: skip
        package = folder / f"{robot}_{name}_{'on' if safety else 'off'}.pt2"
        umask = os.umask(0o022 if safety else 0o027)
        try:
            with warnings.catch_warnings(record=True) as seen:
                warnings.simplefilter("always")
                export_controller(checkpoint, package, safety=safety)
        finally:
            os.umask(umask)
        caught += [str(w.message) for w in seen if issubclass(w.category, FutureWarning)]
        made[robot, name, safety] = exp, ExportedPackage(package), checkpoint
    made["warnings"] = caught
    return made


def test_packages_follow_the_umask_and_no_torch_warning_shows(packages):
    modes = {key[2]: stat.S_IMODE(entry[1].path.stat().st_mode) for key, entry in packages.items()
             if key != "warnings" and key[0] == "two_link"}  # fmt: skip
    assert modes == {True: 0o644, False: 0o640}
    assert packages["warnings"] == []


def test_status_zero_means_bit_identical_to_the_package_without_the_layer(packages):
    exp, guarded, _ = packages["two_link", "nnbc", True]
    _, bare, _ = packages["two_link", "nnbc", False]
    statuses = []

    def step(*args):
        tau, weights, status = guarded.step(*args)
        statuses.append(status)
        return tau, weights

    weights = guarded.init(torch.tensor([exp.spec.q0], dtype=D64))
    tau, states = closed_loop(exp, step, weights, 2.0, D64)
    tau_off, states_off = closed_loop(exp, lambda *a: bare.step(*a)[:2], weights, 2.0, D64)
    assert torch.equal(torch.stack(statuses), torch.zeros(len(statuses), 1, dtype=torch.int32))
    assert torch.equal(tau, tau_off) and torch.equal(states, states_off)
    assert guarded.metadata["safety"]["torque_limit"] == [None, None]  # the paper's arm: none
    assert bare.metadata["safety"] is None


def _panda_inputs(exp, seed: int, spread: float):
    g = torch.Generator().manual_seed(seed)
    ranges = exp.robot.joint_limits.to(D64)
    middle = ranges.mean(-1)
    q = middle + spread * (torch.rand(8, 7, generator=g, dtype=D64) - 0.5)
    qd = torch.rand(8, 7, generator=g, dtype=D64) - 0.5
    return q, qd


def test_the_clip_bit_is_where_the_law_passes_the_urdf_efforts(packages):
    exp, package, checkpoint = packages["panda", "pd", True]
    law = StepFunction(load_controller(checkpoint), exp.spec.dt)
    limit = torch.tensor([87.0] * 4 + [12.0] * 3, dtype=D64)
    assert package.metadata["safety"]["torque_limit"] == limit.tolist()
    seen = set()
    weights = torch.zeros(1, 0, 7, dtype=D64)
    for k, error in enumerate((0.0, 0.05, 0.3, 1.0)):
        q, qd = _panda_inputs(exp, k, 0.5)
        for b in range(8):
            args = (q[b : b + 1], qd[b : b + 1], q[b : b + 1] + error, qd[b : b + 1] * 0, q[:1] * 0)
            tau, _, status = package.step(*args, weights)
            with torch.no_grad():
                tau_law, _ = law(*args, weights)
            over = bool((tau_law.abs() > limit).any())
            assert int(status) == (CLIPPED if over else 0)
            torch.testing.assert_close(tau, tau_law.clamp(-limit, limit), rtol=0, atol=1e-12)
            seen.add(over)
    assert seen == {True, False}


def _fallback(exp, package, q, qd, q_d):
    """G(q̃) − D q̃̇ from the robot's own model, q̃/q̃̇ as the safety layer's docstring says."""
    rules = package.metadata["safety"]
    q_safe = torch.where(torch.isfinite(q), q, torch.where(torch.isfinite(q_d), q_d, 0.0))
    bound = torch.tensor(rules["velocity_bound"], dtype=D64)
    qd_safe = torch.nan_to_num(qd, nan=0.0).clamp(-bound, bound)
    damping = torch.tensor(rules["damping"], dtype=D64)
    return exp.robot.without_friction().gravity(q_safe) - damping * qd_safe


NAN, INF = math.nan, math.inf


@pytest.mark.parametrize(
    ("fault", "expected"),
    [
        ("nan_q", FALLBACK),
        ("inf_qd", FALLBACK),
        ("nan_reference", FALLBACK),
        ("absurd_velocity", FALLBACK),
        ("nan_weights", FALLBACK),
        ("weight_blow_up", WEIGHT_BOUND),
    ],
)
def test_faults_on_the_two_link_arm(packages, fault, expected):
    exp, package, _ = packages["two_link", "nnbc", True]
    q = torch.tensor([[0.3, 0.6]], dtype=D64)
    qd = torch.tensor([[0.1, -0.2]], dtype=D64)
    q_d, qd_d, qdd_d = q + 0.01, qd * 0, qd * 0
    weights = package.init(q)
    bound = package.metadata["safety"]["weight_bound"]
    if fault == "nan_q":
        q = q.clone()
        q[0, 1] = NAN
    elif fault == "inf_qd":
        qd = torch.tensor([[INF, 0.0]], dtype=D64)
    elif fault == "nan_reference":
        qdd_d = torch.tensor([[0.0, NAN]], dtype=D64)
    elif fault == "absurd_velocity":
        qd = torch.tensor([[0.0, 1e3]], dtype=D64)
    elif fault == "nan_weights":
        weights = weights.clone()
        weights[0, 3, 1] = NAN
    elif fault == "weight_blow_up":
        weights = weights * 1e6
    tau, weights_next, status = package.step(q, qd, q_d, qd_d, qdd_d, weights)
    assert int(status) == expected
    assert torch.isfinite(tau).all() and torch.isfinite(weights_next).all()
    assert weights_next.norm() <= bound * (1 + 1e-12)
    if expected == FALLBACK:
        torch.testing.assert_close(tau, _fallback(exp, package, q, qd, q_d), rtol=1e-12, atol=0)
        reset = package.init(q[:, :0].new_zeros(1, 2))
        assert torch.equal(weights_next, reset if fault == "nan_weights" else weights)
    else:  # the law ran on the projected Ŵ: a torque of the size the bound allows
        assert tau.abs().max() < 1e5 and weights_next.norm() > 0.99 * bound


def test_faults_on_the_panda_stay_within_the_urdf_efforts(packages):
    exp, package, checkpoint = packages["panda", "pd", True]
    law = StepFunction(load_controller(checkpoint), exp.spec.dt)
    limit = torch.tensor([87.0] * 4 + [12.0] * 3, dtype=D64)
    lower, upper = exp.robot.joint_limits.to(D64).unbind(-1)
    q, qd = _panda_inputs(exp, 3, 0.2)
    q, qd = q[:1], qd[:1] * 0
    weights = torch.zeros(1, 0, 7, dtype=D64)
    zero = q * 0

    def run(q_, qd_, q_d):
        tau, _, status = package.step(q_, qd_, q_d, zero, zero, weights)
        assert torch.isfinite(tau).all() and (tau.abs() <= limit).all()
        return tau, int(status)

    # an over-limit command: a reference 2 rad away
    tau, status = run(q, qd, q + 2.0)
    assert status == CLIPPED and (tau.abs() == limit).any()
    # a NaN reading on joint 4: gravity compensation at q_d there, within the efforts
    bad = q.clone()
    bad[0, 3] = NAN
    tau, status = run(bad, qd, q)
    assert status & FALLBACK
    expected = _fallback(exp, package, bad, qd, q).clamp(-limit, limit)
    torch.testing.assert_close(tau, expected, rtol=1e-12, atol=0)
    # joint 6 past its upper bound, moving out: the reflex pushes back (negative torque)
    out = q.clone()
    out[0, 5] = upper[5] + 0.05
    moving = qd.clone()
    moving[0, 5] = 0.5
    tau, status = run(out, moving, out)
    assert status == REFLEX
    rules = package.metadata["safety"]
    push = torch.zeros(1, 7, dtype=D64)
    push[0, 5] = rules["reflex_stiffness"][5] * -0.05 - rules["damping"][5] * 0.5
    with torch.no_grad():
        tau_law, _ = law(out, moving, out, zero, zero, weights)
    torch.testing.assert_close(tau, (tau_law + push).clamp(-limit, limit), rtol=1e-12, atol=0)
    assert push[0, 5] < 0 and lower[5] < q[0, 5] < upper[5]


def test_outputs_are_fresh_tensors_a_later_call_leaves_alone(packages):
    """An output kept (a logged τ) or fed back (W_next as the next W) must not be a buffer the
    next call overwrites (AOTInductor's stack allocation makes it one)."""
    _, package, _ = packages["two_link", "nnbc", True]
    q = torch.tensor([[0.1, 0.2]], dtype=D64)
    zero = q * 0
    first = package.step(q, zero, q, zero, zero, package.init(q))
    kept = [x.clone() for x in first]
    second = package.step(q + 0.3, zero, q, zero, zero, first[1])
    assert all(torch.equal(a, b) for a, b in zip(first, kept, strict=True))
    assert not torch.equal(first[0], second[0]) and first[1].data_ptr() != second[1].data_ptr()


def test_a_wrong_input_size_is_one_clear_error(packages):
    _, package, _ = packages["two_link", "nnbc", True]
    q = torch.zeros(1, 3, dtype=D64)
    weights = torch.zeros(1, 10, 2, dtype=D64)
    with pytest.raises(ValueError, match=r"q must be \[1, 2\] float64 for two_link_nnbc_on.pt2"):
        package.step(q, q, q, q, q, weights)
    with pytest.raises(ValueError, match=r"qd must be \[1, 2\] float64 .* got \[1, 2\] float32"):
        package.step(q[:, :2], q[:, :2].float(), q[:, :2], q[:, :2], q[:, :2], weights)
    with pytest.raises(ValueError, match=r"W must be \[1, 10, 2\] float64"):
        package.step(*(q[:, :2],) * 5, weights[:, :3])
