"""The pretraining objective (SPEC §4) and the two optimisers on it (SPEC §5–§6)."""

import math

import pytest
import torch

from arnac_torch.pretrain import PretrainProblem, pretrain_acroa, pretrain_gradient
from arnac_torch.rbfnn import RBFNN


@pytest.fixture(scope="module")
def problem():
    return PretrainProblem(horizon=0.1)


def molecules(problem, batch, seed):
    lower, upper = problem.bounds()
    u = torch.rand(
        batch, problem.dimension, generator=torch.Generator().manual_seed(seed), dtype=torch.float64
    )
    return lower + u * (upper - lower)


def test_dimension_is_the_papers_130(problem):
    assert problem.dimension == 130
    lower, upper = problem.bounds()
    b, z, w = RBFNN.split_vector(upper, 10, 10, 2)
    assert b.max() == 10 and z.max() == 1 and w.max() == 5


def test_batch_objective_equals_one_by_one(problem):
    x = molecules(problem, 5, seed=0)
    batched = problem(x)
    single = torch.cat([problem(x[i : i + 1]) for i in range(5)])
    assert batched.shape == (5,)
    torch.testing.assert_close(batched, single, rtol=1e-12, atol=0)


def test_objective_is_mean_half_squared_error(problem):
    from arnac_torch.simulation import simulate

    x = molecules(problem, 2, seed=1)
    net = problem.network(x)
    with torch.no_grad():
        run = simulate(
            problem.gains.controller(net), scenario=problem.scenario, T=problem.horizon, batch=2
        )
    expected = 0.5 * run.error.square().sum(-1).mean(-1)
    torch.testing.assert_close(problem(x), expected, rtol=1e-12, atol=0)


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
        problem(torch.zeros(3, 129, dtype=torch.float64))


def test_gradient_matches_finite_differences():
    problem = PretrainProblem(horizon=0.05)
    x = molecules(problem, 1, seed=3)
    net = problem.network(x)
    j = problem.rollout_objective(net, differentiable=True)
    (grad_w,) = torch.autograd.grad(j.sum(), net.weights)
    rng = torch.Generator().manual_seed(0)
    for _ in range(3):
        idx = (
            0,
            int(torch.randint(10, (1,), generator=rng)),
            int(torch.randint(2, (1,), generator=rng)),
        )
        h = 1e-6
        plus, minus = x.clone(), x.clone()
        flat = 10 + 100 + idx[1] * 2 + idx[2]
        plus[0, flat] += h
        minus[0, flat] -= h
        fd = (problem(plus) - problem(minus)) / (2 * h)
        assert grad_w[idx].item() == pytest.approx(fd.item(), rel=1e-5, abs=1e-10)


def test_gradient_flows_through_the_adaptive_law():
    problem = PretrainProblem(horizon=0.05)
    net = problem.network(molecules(problem, 1, seed=4))
    j = problem.rollout_objective(net, differentiable=True)
    grads = torch.autograd.grad(j.sum(), (net.widths, net.centres, net.weights))
    assert all(torch.isfinite(g).all() and g.abs().sum() > 0 for g in grads)


def test_acroa_pretraining_is_reproducible_and_improves(problem):
    def run(seed):
        (result,) = pretrain_acroa(problem, seeds=[seed], reac_num=6, iterations=3)
        return result

    a, b, c = run(0), run(0), run(1)
    assert torch.equal(a.x, b.x) and a.history == b.history
    assert not torch.equal(a.x, c.x)
    assert a.history[-1] <= a.history[0]
    assert a.objective == pytest.approx(problem(a.x[None]).item(), rel=0, abs=0)
    lower, upper = problem.bounds()
    assert bool(((a.x >= lower) & (a.x <= upper)).all())


def test_gradient_pretraining_stays_in_box_and_reports_evaluations():
    problem = PretrainProblem(horizon=0.05, weight_range=(-0.5, 0.5))
    (result,) = pretrain_gradient(problem, seeds=[0], starts=3, steps=4, lr=1.0)
    lower, upper = problem.bounds()
    assert bool(((result.x >= lower) & (result.x <= upper)).all())
    assert result.evaluations == 12
    assert len(result.history) == 4
    assert all(b <= a for a, b in zip(result.history, result.history[1:], strict=False))
    # The best molecule's recorded J is what the objective says about it.
    assert result.objective == pytest.approx(problem(result.x[None]).item(), rel=1e-12)


def test_gradient_pretraining_rejects_bad_arguments(problem):
    with pytest.raises(ValueError, match="starts and steps must be >= 1"):
        pretrain_gradient(problem, starts=0)
    with pytest.raises(ValueError, match="lr must be > 0"):
        pretrain_gradient(problem, lr=0.0)


def test_lockstep_runs_equal_separate_runs(problem):
    together = pretrain_acroa(problem, seeds=[3, 4], reac_num=5, iterations=2)
    alone = [pretrain_acroa(problem, seeds=[s], reac_num=5, iterations=2)[0] for s in (3, 4)]
    for a, b in zip(together, alone, strict=True):
        torch.testing.assert_close(a.x, b.x, rtol=0, atol=0)
        assert a.history == pytest.approx(b.history, rel=1e-12)


def test_gradient_seeds_are_independent():
    problem = PretrainProblem(horizon=0.03)
    together = pretrain_gradient(problem, seeds=[0, 1], starts=2, steps=2)
    alone = pretrain_gradient(problem, seeds=[1], starts=2, steps=2)[0]
    torch.testing.assert_close(together[1].x, alone.x, rtol=1e-10, atol=1e-12)
    assert together[1].objective == pytest.approx(alone.objective, rel=1e-10)
