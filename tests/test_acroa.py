import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from arnac_torch.acroa import (
    AcroaResult,
    chaotic_map,
    clip_to_box,
    decomposition,
    displacement,
    minimize,
    redox1,
    redox2,
    synthesis,
)

D64 = torch.float64


def sphere(x):
    return (x**2).sum(dim=1)


def rastrigin(x):
    return 10.0 * x.shape[1] + (x**2 - 10.0 * torch.cos(2.0 * math.pi * x)).sum(dim=1)


def box(d, half):
    return torch.full((d,), -half, dtype=D64), torch.full((d,), half, dtype=D64)


def gen(seed):
    return torch.Generator().manual_seed(seed)


def random_points(k, lower, upper, seed):
    return lower + (upper - lower) * torch.rand(k, lower.numel(), generator=gen(seed), dtype=D64)


def random_search_best(objective, lower, upper, evaluations, seed):
    return objective(random_points(evaluations, lower, upper, seed)).min().item()


class CountingObjective:
    def __init__(self, objective):
        self.objective = objective
        self.batch_sizes = []

    def __call__(self, x):
        self.batch_sizes.append(x.shape[0])
        return self.objective(x)


# --- reactions ---------------------------------------------------------------------------------


def test_chaotic_map_stays_in_unit_interval():
    c = 0.7
    assert chaotic_map(c) == pytest.approx(2.3 * 0.49 * math.sin(0.7 * math.pi))
    for _ in range(10_000):
        c = chaotic_map(c)
        assert 0.0 < c < 1.0


def test_decomposition_two_mirrored_products():
    lower, upper = box(6, 2.0)
    x = random_points(5, lower, upper, 0)
    span = upper - lower
    x1, x2 = decomposition(x, span, gen(1), sigma=0.1)
    assert x1.shape == x2.shape == x.shape
    torch.testing.assert_close(x1 + x2, 2 * x)
    # Re-draw the same numbers: mask first, then the perturbation.
    g = gen(1)
    mask = torch.rand(x.shape, generator=g, dtype=D64) < 0.5
    delta = 0.1 * span * (-1.0 + 2.0 * torch.rand(x.shape, generator=g, dtype=D64))
    assert torch.equal(x1, x + mask * delta)
    assert torch.equal(x2, x - mask * delta)
    assert torch.equal(x1[~mask], x[~mask]) and torch.equal(x2[~mask], x[~mask])
    assert ((x1 - x).abs() <= 0.1 * span).all()


def test_redox1_resets_exactly_one_coordinate_inside_box():
    lower = torch.tensor([-1.0, 0.0, 10.0, -5.0], dtype=D64)
    upper = torch.tensor([1.0, 0.5, 20.0, 5.0], dtype=D64)
    x = random_points(64, lower, upper, 2)
    out = redox1(x, lower, upper, gen(3))
    assert out.shape == x.shape
    changed = out != x
    assert (changed.sum(dim=1) == 1).all()
    assert ((out >= lower) & (out <= upper)).all()
    index = torch.randint(0, 4, (64,), generator=gen(3))
    assert torch.equal(changed.float().argmax(dim=1), index)


def test_synthesis_one_product_exact_formula():
    lower, upper = box(3, 1.0)
    x, y = random_points(4, lower, upper, 4), random_points(4, lower, upper, 5)
    z = synthesis(x, y, gen(6))
    assert isinstance(z, torch.Tensor) and z.shape == x.shape
    lam = -0.25 + 1.5 * torch.rand(x.shape, generator=gen(6), dtype=D64)
    assert ((lam >= -0.25) & (lam <= 1.25)).all()
    assert torch.equal(z, x + lam * (y - x))
    assert torch.equal(synthesis(x, x, gen(7)), x)


def test_displacement_hand_computed():
    x = torch.tensor([[0.0, 4.0]], dtype=D64)
    y = torch.tensor([[4.0, 0.0]], dtype=D64)
    x2, y2 = displacement(x, y, 0.25)
    assert torch.equal(x2, torch.tensor([[3.0, 1.0]], dtype=D64))
    assert torch.equal(y2, torch.tensor([[1.0, 3.0]], dtype=D64))


def test_redox2_crossover_properties():
    lower, upper = box(7, 3.0)
    x, y = random_points(9, lower, upper, 8), random_points(9, lower, upper, 9)
    x2, y2 = redox2(x, y, gen(10))
    assert x2.shape == y2.shape == x.shape
    from_y = x2 == y
    assert ((x2 == x) | from_y).all()
    assert torch.equal(y2, torch.where(from_y, x, y))
    assert torch.equal(x2 + y2, x + y)
    mask = torch.rand(x.shape, generator=gen(10), dtype=D64) < 0.5
    assert torch.equal(x2, torch.where(mask, y, x))


def test_clip_to_box():
    lower = torch.tensor([0.0, -1.0], dtype=D64)
    upper = torch.tensor([1.0, 1.0], dtype=D64)
    x = torch.tensor([[-0.5, 2.0], [0.5, -3.0]], dtype=D64)
    assert torch.equal(
        clip_to_box(x, lower, upper), torch.tensor([[0.0, 1.0], [0.5, -1.0]]).double()
    )


@settings(max_examples=40, deadline=None)
@given(
    d=st.integers(1, 8),
    k=st.integers(1, 6),
    seed=st.integers(0, 2**31 - 1),
    centre=st.floats(-100, 100),
    width=st.floats(1e-3, 50),
    c=st.floats(0.01, 0.99),
)
def test_reactions_property(d, k, seed, centre, width, c):
    g = gen(seed)
    lower = centre - width * torch.rand(d, generator=g, dtype=D64) - 1e-3
    upper = centre + width * torch.rand(d, generator=g, dtype=D64) + 1e-3
    x, y = random_points(k, lower, upper, seed + 1), random_points(k, lower, upper, seed + 2)
    span = upper - lower

    def run(s):
        return [
            *decomposition(x, span, gen(s), 0.1),
            redox1(x, lower, upper, gen(s)),
            synthesis(x, y, gen(s)),
            *displacement(x, y, c),
            *redox2(x, y, gen(s)),
        ]

    first, again = run(seed), run(seed)
    assert len(first) == 8
    for product, repeat in zip(first, again, strict=True):
        assert product.shape == (k, d)
        assert torch.equal(product, repeat)
        clipped = clip_to_box(product, lower, upper)
        assert ((clipped >= lower) & (clipped <= upper)).all()


# --- minimize ----------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_sphere_beats_random_search(seed):
    lower, upper = box(30, 5.0)
    result = minimize(sphere, lower, upper, generator=gen(seed))
    baseline = random_search_best(sphere, lower, upper, result.evaluations, seed + 100)
    assert result.fun < 0.1 * baseline


@pytest.mark.parametrize("seed", [0, 1])
def test_rastrigin_beats_random_search(seed):
    lower, upper = box(10, 5.12)
    result = minimize(rastrigin, lower, upper, generator=gen(seed))
    baseline = random_search_best(rastrigin, lower, upper, result.evaluations, seed + 100)
    assert result.fun < 0.2 * baseline


def test_same_seed_identical_different_seed_differs():
    lower, upper = box(5, 2.0)
    a = minimize(rastrigin, lower, upper, reac_num=10, iterations=20, generator=gen(3))
    b = minimize(rastrigin, lower, upper, reac_num=10, iterations=20, generator=gen(3))
    c = minimize(rastrigin, lower, upper, reac_num=10, iterations=20, generator=gen(4))
    assert torch.equal(a.x, b.x) and torch.equal(a.population, b.population)
    assert a.history_best == b.history_best and a.history_median == b.history_median
    assert a.evaluations == b.evaluations
    assert a.history_median != c.history_median and not torch.equal(a.population, c.population)


def test_global_seed_makes_default_generator_deterministic():
    lower, upper = box(3, 1.0)
    torch.manual_seed(123)
    a = minimize(sphere, lower, upper, reac_num=6, iterations=5)
    torch.manual_seed(123)
    b = minimize(sphere, lower, upper, reac_num=6, iterations=5)
    assert torch.equal(a.population, b.population)


def test_result_consistency_and_batching():
    lower = torch.tensor([-1.0, 0.0, 2.0, -3.0], dtype=D64)
    upper = torch.tensor([1.0, 4.0, 3.0, 0.0], dtype=D64)

    def boxed_rastrigin(x):
        assert ((x >= lower) & (x <= upper)).all()
        return rastrigin(x)

    objective = CountingObjective(boxed_rastrigin)
    result = minimize(objective, lower, upper, reac_num=12, iterations=15, generator=gen(0))
    assert isinstance(result, AcroaResult)
    assert len(objective.batch_sizes) == 16 and objective.batch_sizes[0] == 12
    assert all(12 <= b <= 24 for b in objective.batch_sizes[1:])
    assert result.evaluations == sum(objective.batch_sizes)
    assert result.iterations == 15
    assert len(result.history_best) == len(result.history_median) == 16
    assert result.fun == rastrigin(result.x[None]).item() == result.history_best[-1]
    assert ((result.x >= lower) & (result.x <= upper)).all()
    assert result.x.shape == (4,) and result.x.dtype == D64
    assert result.population.shape == (12, 4) and result.population_objective.shape == (12,)
    torch.testing.assert_close(result.population_objective, rastrigin(result.population))
    assert all(a >= b for a, b in zip(result.history_best, result.history_best[1:], strict=False))
    assert all(m >= b for m, b in zip(result.history_median, result.history_best, strict=True))
    with pytest.raises(AttributeError):
        result.fun = 0.0


def test_sobol_init_and_dtype():
    lower = torch.tensor([-1.0, 0.0, 5.0], dtype=torch.float32)
    upper = torch.tensor([1.0, 2.0, 6.0], dtype=torch.float32)
    seen = []

    def objective(x):
        seen.append(x.clone())
        return sphere(x)

    result = minimize(
        objective, lower, upper, reac_num=8, iterations=3, init="sobol", generator=gen(5)
    )
    seed = int(torch.randint(0, 2**31 - 1, (1,), generator=gen(5)))
    unit = torch.quasirandom.SobolEngine(3, scramble=True, seed=seed).draw(8, dtype=torch.float32)
    assert torch.equal(seen[0], lower + (upper - lower) * unit)
    assert result.x.dtype == torch.float32 and result.population.dtype == torch.float32
    assert minimize(sphere, [-1, -1], [1, 1], reac_num=4, iterations=1).x.dtype == D64


def test_callback_called_with_status_and_can_stop():
    lower, upper = box(3, 1.0)
    statuses = []
    result = minimize(sphere, lower, upper, reac_num=5, iterations=7, callback=statuses.append)
    assert len(statuses) == 8 and [s["iteration"] for s in statuses] == list(range(8))
    keys = {"iteration", "best_objective", "median_objective", "evaluations", "best_x"}
    assert all(set(s) == keys for s in statuses)
    assert statuses[0]["evaluations"] == 5 and statuses[-1]["evaluations"] == result.evaluations
    assert [s["best_objective"] for s in statuses] == result.history_best
    assert torch.equal(statuses[-1]["best_x"], result.x)

    calls = []

    def stop_at_three(status):
        calls.append(status["iteration"])
        return status["iteration"] == 3

    stopped = minimize(sphere, lower, upper, reac_num=5, iterations=50, callback=stop_at_three)
    assert calls == [0, 1, 2, 3] and stopped.iterations == 3 and len(stopped.history_best) == 4


def test_patience_stops_early():
    lower, upper = box(2, 1.0)

    def flat(x):
        return torch.zeros(x.shape[0], dtype=x.dtype)

    result = minimize(flat, lower, upper, reac_num=4, iterations=100, patience=5, generator=gen(0))
    assert result.iterations == 5 and len(result.history_best) == 6
    full = minimize(sphere, lower, upper, reac_num=4, iterations=30, patience=30, generator=gen(0))
    assert full.iterations == 30


def test_inf_and_nan_never_win():
    lower, upper = box(4, 1.0)

    def diverging(x):
        j = sphere(x)
        j = torch.where(x[:, 0] > 0, torch.inf, j)
        return torch.where(x[:, 1] > 0, torch.nan, j)

    result = minimize(diverging, lower, upper, reac_num=10, iterations=30, generator=gen(2))
    assert math.isfinite(result.fun) and result.x[0] <= 0 and result.x[1] <= 0
    assert all(math.isfinite(v) for v in result.history_best)
    assert not torch.isnan(result.population_objective).any()

    def mostly_diverged(x):
        return torch.where(x[:, 0] > -0.9, torch.nan, sphere(x))

    result = minimize(mostly_diverged, lower, upper, reac_num=10, iterations=5, generator=gen(0))
    assert not any(math.isnan(v) for v in result.history_best + result.history_median)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lower": [0.0, 0.0], "upper": [1.0]}, r"same shape.*\[2\].*\[1\]"),
        ({"lower": [0.0, 2.0], "upper": [1.0, 2.0]}, r"index 1.*lower=2\.0.*upper=2\.0"),
        ({"lower": [[0.0]], "upper": [[1.0]]}, r"1-D"),
        ({"lower": [0.0], "upper": [math.inf]}, r"finite"),
        ({"reac_num": 1}, r"reac_num must be >= 2, got 1"),
        ({"iterations": 0}, r"iterations must be >= 1, got 0"),
        ({"sigma": 0.0}, r"sigma must be > 0, got 0\.0"),
        ({"sigma": -1.0}, r"sigma must be > 0, got -1\.0"),
        ({"init": "lhs"}, r"init must be one of \('uniform', 'sobol'\), got 'lhs'"),
        ({"patience": 0}, r"patience must be >= 1 or None, got 0"),
        ({"chaos_c0": 1.0}, r"chaos_c0 must be in \(0, 1\), got 1\.0"),
    ],
)
def test_invalid_arguments(kwargs, match):
    args = {"lower": [-1.0, -1.0], "upper": [1.0, 1.0], **kwargs}
    with pytest.raises(ValueError, match=match):
        minimize(sphere, **args)


def test_wrong_objective_shape():
    with pytest.raises(ValueError, match=r"expected shape \[B\] = \[6\], got \[6, 1\]"):
        minimize(lambda x: sphere(x)[:, None], [-1.0, -1.0], [1.0, 1.0], reac_num=6)
