"""The pretraining objective (SPEC §4) and the optimisers on it (``pretrain.pretrain``, SPEC §5–§6).

A problem is the design-model rollout (``PretrainProblem.rollout``, a RolloutSpec with the
pretraining horizon as T) plus the box; its sizes follow from the robot.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from arnac_torch import AdaptiveRBF, RolloutSpec, Scenario, TwoLinkArm, load_robot, simulate
from arnac_torch.controllers.rbfnn import RBFNN
from arnac_torch.pipeline.pretrain import PretrainProblem, PretrainResult, pretrain

D64 = torch.float64
TEST_ARM = Path(__file__).resolve().parent / "assets" / "test_arm.urdf"


def design(T: float, **changes) -> RolloutSpec:
    return RolloutSpec(scenario=Scenario.design_model(), T=T, **changes)


@pytest.fixture(scope="module")
def problem():
    return PretrainProblem(rollout=design(0.1))


def molecules(problem, batch, seed):
    lower, upper = problem.bounds()
    u = torch.rand(
        batch, problem.dimension, generator=torch.Generator().manual_seed(seed), dtype=D64
    )
    return lower + u * (upper - lower)


# -- the problem ----------------------------------------------------------------------------------
def test_dimension_is_the_papers_130(problem):
    assert (problem.inputs, problem.outputs, problem.hidden) == (10, 2, 10)
    assert problem.dimension == 130
    assert problem.dtype == D64 and torch.device(problem.device).type == "cpu"
    lower, upper = problem.bounds()
    assert lower.shape == upper.shape == (130,) and lower.dtype == D64
    b, z, w = RBFNN.split_vector(upper, 10, 10, 2)
    assert b.max() == 10 and z.max() == 1 and w.max() == 5
    b, z, w = RBFNN.split_vector(lower, 10, 10, 2)
    assert b.min() == -10 and z.min() == -1 and w.min() == -5


def test_default_problem_is_the_papers_design_model():
    p = PretrainProblem()
    assert isinstance(p.rollout.robot, TwoLinkArm) and p.rollout.T == 3.0
    s = p.rollout.scenario
    assert s.friction and s.payload_time is None and s.disturbance_time is None
    # SPEC §3 table, eq. 36: Λ = diag(10, 5), K = diag(55, 40), X = 20, k_σ = k_u = 0.5.
    g = p.gains
    assert (g.lam, g.k, g.adaptation_rate, g.k_sigma, g.k_u) == ((10, 5), (55, 40), 20, 0.5, 0.5)
    assert (p.width_range, p.centre_range, p.weight_range) == ((-10, 10), (-1, 1), (-5, 5))


def test_sizes_dtype_and_device_follow_the_robot():
    robot = load_robot(TEST_ARM, "tool")  # 4 joints
    p = PretrainProblem(rollout=design(0.01, robot=robot, dtype=torch.float32), hidden=3)
    assert (p.inputs, p.outputs) == (20, 4)  # ϑ has 5n entries, ŷ n
    assert p.dimension == 3 * (1 + 20 + 4)
    assert p.dtype == torch.float32 and p.bounds()[0].dtype == torch.float32
    net = p.network(p.sample(2, torch.Generator().manual_seed(0)))
    assert (net.inputs, net.hidden, net.outputs, net.population) == (20, 3, 4, 2)
    assert net.weights.dtype == torch.float32


def test_sample_is_uniform_in_the_box_and_a_function_of_the_generator(problem):
    a = problem.sample(64, torch.Generator().manual_seed(5))
    b = problem.sample(64, torch.Generator().manual_seed(5))
    assert a.shape == (64, 130) and torch.equal(a, b)
    lower, upper = problem.bounds()
    assert bool(((a >= lower) & (a <= upper)).all())
    assert not torch.equal(a, problem.sample(64, torch.Generator().manual_seed(6)))


# -- the objective --------------------------------------------------------------------------------
def test_batch_objective_equals_one_by_one(problem):
    x = molecules(problem, 5, seed=0)
    batched = problem(x)
    single = torch.cat([problem(x[i : i + 1]) for i in range(5)])
    assert batched.shape == (5,)
    torch.testing.assert_close(batched, single, rtol=1e-12, atol=0)


def test_objective_is_mean_half_squared_error(problem):
    x = molecules(problem, 2, seed=1)
    net = problem.network(x)
    with torch.no_grad():
        run = simulate(AdaptiveRBF.from_gains(problem.gains, net), problem.rollout, batch=2)
    assert run.times[-1].item() == pytest.approx(0.1)
    expected = 0.5 * run.error.square().sum(-1).mean(-1)
    torch.testing.assert_close(problem(x), expected, rtol=1e-12, atol=0)
    # the design model: friction on, no payload, no disturbance (the deployed plant differs)
    events = Scenario(payload_time=0.0, disturbance_time=0.0)
    with torch.no_grad():
        full = simulate(
            AdaptiveRBF.from_gains(problem.gains, net), problem.rollout, batch=2, scenario=events
        )
    assert not torch.equal(full.objective, run.objective)


def test_diverging_molecule_gets_inf_and_leaves_the_others_alone(problem):
    x = molecules(problem, 4, seed=2)
    absurd = x.clone()
    absurd[2, 10 * 11 :] = 1e12  # weights: an absurd torque from the first step
    absurd[2, :10] = 1e3  # wide kernels, so φ ≈ 1 and the weights act
    j_ref = problem(x)
    j = problem(absurd)
    assert math.isinf(j[2]) and j[2] > 0
    keep = [0, 1, 3]
    assert torch.equal(j[keep], j_ref[keep])


def test_wrong_molecule_shape_is_a_clear_error(problem):
    with pytest.raises(ValueError, match=r"molecules must be \[B, 130\]"):
        problem(torch.zeros(3, 129, dtype=D64))
    with pytest.raises(ValueError, match=r"molecules must be \[B, 130\]"):
        problem(torch.zeros(130, dtype=D64))


def test_objective_without_grad_builds_no_graph(problem):
    x = molecules(problem, 2, seed=7)
    assert not problem(x).requires_grad


def test_gradient_matches_finite_differences():
    """problem(X) is differentiable when X requires grad: dJ/dX by back-propagation through the
    rollout (the adaptive law included) against central differences of the plain objective."""
    problem = PretrainProblem(rollout=design(0.05))
    x = molecules(problem, 2, seed=3)
    leaf = x.clone().requires_grad_(True)
    j = problem(leaf)
    assert j.requires_grad
    torch.testing.assert_close(j.detach(), problem(x), rtol=1e-12, atol=0)
    (grad,) = torch.autograd.grad(j.sum(), leaf)
    # the same gradient through the network's parameters (rollout_objective)
    net = problem.network(x)
    j_net = problem.rollout_objective(net, differentiable=True)
    grads = torch.autograd.grad(j_net.sum(), (net.widths, net.centres, net.weights))
    by_parameters = torch.cat([g.reshape(2, -1) for g in grads], dim=1)
    torch.testing.assert_close(grad, by_parameters, rtol=1e-10, atol=1e-14)
    rng = torch.Generator().manual_seed(0)
    h = 1e-6
    for _ in range(3):
        row = int(torch.randint(2, (1,), generator=rng))
        hidden, joint = (int(torch.randint(n, (1,), generator=rng)) for n in (10, 2))
        for flat in (110 + hidden * 2 + joint, hidden):  # a weight, a width
            plus, minus = x.clone(), x.clone()
            plus[row, flat] += h
            minus[row, flat] -= h
            fd = (problem(plus) - problem(minus))[row] / (2 * h)
            assert grad[row, flat].item() == pytest.approx(fd.item(), rel=1e-5, abs=1e-10)
            other = 1 - row  # rows are independent molecules
            assert grad[other].abs().sum() > 0
            assert (problem(plus) - problem(minus))[other] == 0


def test_gradient_flows_through_the_adaptive_law():
    problem = PretrainProblem(rollout=design(0.05))
    net = problem.network(molecules(problem, 1, seed=4))
    j = problem.rollout_objective(net, differentiable=True)
    grads = torch.autograd.grad(j.sum(), (net.widths, net.centres, net.weights))
    assert all(torch.isfinite(g).all() and g.abs().sum() > 0 for g in grads)


# -- the optimisers on it -------------------------------------------------------------------------
def test_acroa_pretraining_is_reproducible_and_improves(problem):
    def run(seed):
        (result,) = pretrain(
            problem, "acroa", seeds=[seed], evaluations=1000, reac_num=6, iterations=3
        )
        return result

    a, b, c = run(0), run(0), run(1)
    assert isinstance(a, PretrainResult) and a.method == "acroa" and a.seed == 0
    assert torch.equal(a.x, b.x) and a.objective == b.objective
    for key in ("evaluations", "best"):  # (only the wall seconds differ)
        assert a.history[key] == b.history[key]
    assert not torch.equal(a.x, c.x)
    best = a.history["best"]
    assert len(best) == len(a.history["evaluations"]) == len(a.history["seconds"]) == 4
    assert best[-1] < best[0]  # three iterations improve on the best initial molecule
    assert a.history["evaluations"][-1] == a.evaluations and a.backward_passes == 0
    assert a.objective == best[-1]
    assert a.objective == pytest.approx(problem(a.x[None]).item(), rel=0, abs=0)
    lower, upper = problem.bounds()
    assert bool(((a.x >= lower) & (a.x <= upper)).all())
    net = a.network(problem)
    assert net.population is None and torch.equal(net.to_vector().detach(), a.x)


def test_gradient_pretraining_stays_in_box_and_reports_evaluations():
    problem = PretrainProblem(rollout=design(0.05), weight_range=(-0.5, 0.5))
    (result,) = pretrain(problem, "grad", seeds=[0], evaluations=12, starts=3, lr=1.0)
    lower, upper = problem.bounds()
    assert bool(((result.x >= lower) & (result.x <= upper)).all())
    assert result.evaluations == 12  # 4 forward + backward passes over 3 starts
    assert result.backward_passes == 4
    best = result.history["best"]
    assert len(best) == 4
    # The best molecule's recorded J is what the objective says about it.
    assert result.objective == pytest.approx(problem(result.x[None]).item(), rel=1e-12)


def test_pretraining_rejects_bad_arguments(problem):
    with pytest.raises(ValueError, match="unknown optimiser method 'lbfgs'"):
        pretrain(problem, "lbfgs", seeds=[0], evaluations=10)
    with pytest.raises(TypeError, match="unknown option.*'steps'.*'grad'"):
        pretrain(problem, "grad", seeds=[0], evaluations=10, steps=5)
    with pytest.raises(ValueError, match="starts must be an integer >= 1"):
        pretrain(problem, "grad", seeds=[0], evaluations=10, starts=0)
    with pytest.raises(ValueError, match="lr must be a positive number"):
        pretrain(problem, "grad", seeds=[0], evaluations=10, lr=0.0)
    with pytest.raises(ValueError, match="evaluations must be an integer >= 1"):
        pretrain(problem, "acroa", seeds=[0], evaluations=0)
    with pytest.raises(ValueError, match="need at least one seed"):
        pretrain(problem, "acroa", seeds=[], evaluations=10)


def test_lockstep_runs_equal_separate_runs(problem):
    options = {"evaluations": 1000, "reac_num": 5, "iterations": 2}
    together = pretrain(problem, "acroa", seeds=[3, 4], **options)
    alone = [pretrain(problem, "acroa", seeds=[s], **options)[0] for s in (3, 4)]
    for a, b in zip(together, alone, strict=True):
        assert a.seed == b.seed
        torch.testing.assert_close(a.x, b.x, rtol=0, atol=0)
        assert a.history["best"] == pytest.approx(b.history["best"], rel=1e-12)
        assert a.evaluations == b.evaluations


def test_gradient_seeds_are_independent():
    problem = PretrainProblem(rollout=design(0.03))
    together = pretrain(problem, "grad", seeds=[0, 1], evaluations=4, starts=2)
    alone = pretrain(problem, "grad", seeds=[1], evaluations=4, starts=2)[0]
    torch.testing.assert_close(together[1].x, alone.x, rtol=1e-10, atol=1e-12)
    assert together[1].objective == pytest.approx(alone.objective, rel=1e-10)
