"""ACROA (SPEC §5) through the public path, ``arnac_torch.optim``: the reactions by their
invariants, the search by its behaviour (bounds, population sizes, elitism, improvement)."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from arnac_torch import optim
from arnac_torch.optim.acroa import (
    ACROA,
    chaotic_map,
    decomposition,
    displacement,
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


def minimize(objective, lower, upper, *, seed=0, evaluations=100_000, **options):
    return optim.minimize(
        objective, lower, upper, method="acroa", evaluations=evaluations, seed=seed, **options
    )


class Recording:
    """The objective, keeping every batch it is asked for and every value it returns."""

    def __init__(self, objective):
        self.objective = objective
        self.points: list[torch.Tensor] = []
        self.values: list[torch.Tensor] = []

    def __call__(self, x):
        j = self.objective(x)
        self.points.append(x.clone())
        self.values.append(j.clone())
        return j


# --- reactions ---------------------------------------------------------------------------------


def test_chaotic_map_stays_in_unit_interval():
    c = 0.7
    assert chaotic_map(c) == pytest.approx(2.3 * 0.49 * math.sin(0.7 * math.pi))
    for _ in range(10_000):
        c = chaotic_map(c)
        assert 0.0 < c < 1.0


def test_decomposition_mirrors_a_random_half_within_sigma_span():
    lower, upper = box(6, 2.0)
    x = random_points(2000, lower, upper, 0)
    span = upper - lower
    x1, x2 = decomposition(x, span, gen(1), sigma=0.1)
    assert x1.shape == x2.shape == x.shape
    torch.testing.assert_close(x1 + x2, 2 * x)  # mirrored about the reactant
    assert ((x1 - x).abs() <= 0.1 * span).all()
    moved = x1 != x
    assert torch.equal(moved, x2 != x)  # the same coordinates move in both products
    # Bernoulli(0.5) mask per coordinate: about half move (12 000 coordinates, ±5 sigma).
    assert abs(moved.double().mean().item() - 0.5) < 0.025
    # The step is spread over [-sigma span, sigma span], both signs.
    step = ((x1 - x) / (0.1 * span))[moved]
    assert step.min() < -0.9 and step.max() > 0.9


def test_redox1_redraws_one_coordinate_anywhere_in_its_bounds():
    lower = torch.tensor([-1.0, 0.0, 10.0, -5.0], dtype=D64)
    upper = torch.tensor([1.0, 0.5, 20.0, 5.0], dtype=D64)
    x = random_points(400, lower, upper, 2)
    out = redox1(x, lower, upper, gen(3))
    assert out.shape == x.shape
    changed = out != x
    assert (changed.sum(dim=1) == 1).all()
    assert ((out >= lower) & (out <= upper)).all()
    # Every coordinate gets re-drawn by some reactant, and the fresh values cover the bounds.
    assert (changed.sum(dim=0) > 50).all()
    fresh = (out - lower) / (upper - lower)
    for j in range(4):
        assert fresh[changed[:, j], j].min() < 0.1 and fresh[changed[:, j], j].max() > 0.9


def test_synthesis_steps_along_the_line_with_lambda_in_range():
    lower, upper = box(3, 1.0)
    x, y = random_points(2000, lower, upper, 4), random_points(2000, lower, upper, 5)
    z = synthesis(x, y, gen(6))
    assert isinstance(z, torch.Tensor) and z.shape == x.shape
    lam = (z - x) / (y - x)  # per coordinate: z = x + lam (y - x)
    assert ((lam >= -0.25 - 1e-9) & (lam <= 1.25 + 1e-9)).all()
    assert lam.min() < -0.2 and lam.max() > 1.2  # extrapolates past both ends
    assert torch.equal(synthesis(x, x, gen(7)), x)


def test_displacement_hand_computed():
    x = torch.tensor([[0.0, 4.0]], dtype=D64)
    y = torch.tensor([[4.0, 0.0]], dtype=D64)
    x2, y2 = displacement(x, y, 0.25)
    assert torch.equal(x2, torch.tensor([[3.0, 1.0]], dtype=D64))
    assert torch.equal(y2, torch.tensor([[1.0, 3.0]], dtype=D64))


def test_redox2_is_a_uniform_crossover():
    lower, upper = box(7, 3.0)
    x, y = random_points(1000, lower, upper, 8), random_points(1000, lower, upper, 9)
    x2, y2 = redox2(x, y, gen(10))
    assert x2.shape == y2.shape == x.shape
    from_y = x2 == y
    assert ((x2 == x) | from_y).all()
    assert torch.equal(y2, torch.where(from_y, x, y))  # the complementary child
    assert abs(from_y.double().mean().item() - 0.5) < 0.03  # Bernoulli(0.5) per coordinate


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


# --- the search --------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_sphere_beats_random_search(seed):
    lower, upper = box(30, 5.0)
    result = minimize(sphere, lower, upper, seed=seed, iterations=100)
    baseline = optim.minimize(
        sphere, lower, upper, method="random", evaluations=result.evaluations, seed=seed + 100
    )
    assert result.fun < 0.1 * baseline.fun


@pytest.mark.parametrize("seed", [0, 1])
def test_rastrigin_beats_random_search(seed):
    lower, upper = box(10, 5.12)
    result = minimize(rastrigin, lower, upper, seed=seed, iterations=100)
    baseline = optim.minimize(
        rastrigin, lower, upper, method="random", evaluations=result.evaluations, seed=seed + 100
    )
    assert result.fun < 0.2 * baseline.fun


def test_converges_on_a_convex_problem():
    # An off-centre quadratic bowl: the best of the initial reactants is far from the optimum;
    # 100 iterations bring the best within 1e-3 of it (J = squared distance).
    lower, upper = box(5, 2.0)
    centre = torch.tensor([0.3, -1.1, 0.7, 1.5, -0.2], dtype=D64)
    result = minimize(lambda x: sphere(x - centre), lower, upper, reac_num=20, iterations=100)
    assert result.history.best[0] > 0.1
    assert result.fun < 1e-3 * result.history.best[0]
    assert (result.x - centre).abs().max() < 0.05


def test_populations_sizes_bounds_and_elitism():
    """Every ask: the initial N reactants, then N..2N products of N slots, inside the box; after
    every tell the population is the N best of population ∪ products, sorted."""
    lower = torch.tensor([-1.0, 0.0, 2.0, -3.0], dtype=D64)
    upper = torch.tensor([1.0, 4.0, 3.0, 0.0], dtype=D64)
    n = 12
    opt = ACROA(lower, upper, seed=0, budget=10_000, reac_num=n, iterations=15)
    kept = None
    rounds = 0
    while not opt.done:
        X = opt.ask()
        assert ((lower <= X) & (upper >= X)).all() and X.dtype == D64
        assert X.shape[0] == n if kept is None else n <= X.shape[0] <= 2 * n
        J = rastrigin(X)
        opt.tell(X, J)
        pool = J if kept is None else torch.cat([kept, J])
        kept = torch.sort(pool).values[:n]
        assert opt.reactants.shape == (n, 4)
        torch.testing.assert_close(opt.objective, kept, rtol=0, atol=0)
        torch.testing.assert_close(rastrigin(opt.reactants), opt.objective, rtol=0, atol=0)
        rounds += 1
    assert rounds == 16 and opt.completed == 15


def test_history_is_the_best_and_median_of_what_was_evaluated():
    lower, upper = box(4, 1.0)
    f = Recording(rastrigin)
    r = minimize(f, lower, upper, reac_num=10, iterations=20, seed=3)
    assert r.populations == len(f.values) == 21 and r.stop_reason == "converged"
    seen = torch.cat(f.values)
    assert r.evaluations == seen.numel() == r.history.evaluations[-1]
    for k, values in enumerate(f.values):
        assert r.history.best[k] == torch.cat(f.values[: k + 1]).min().item()
        assert r.history.median[k] == values.median().item()
    i = int(torch.argmin(seen))
    assert torch.equal(r.x, torch.cat(f.points)[i]) and r.fun == seen[i].item()


def test_same_seed_identical_different_seed_differs():
    lower, upper = box(5, 2.0)
    a = minimize(rastrigin, lower, upper, reac_num=10, iterations=20, seed=3)
    b = minimize(rastrigin, lower, upper, reac_num=10, iterations=20, seed=3)
    c = minimize(rastrigin, lower, upper, reac_num=10, iterations=20, seed=4)
    assert torch.equal(a.x, b.x) and a.history.best == b.history.best
    assert a.history.median == b.history.median and a.evaluations == b.evaluations
    assert a.history.median != c.history.median


def test_sobol_init_is_a_stratified_net():
    # Scrambled Sobol' points keep the (t, m, s)-net property: 8 points in 3-D put exactly one
    # point in each of the 8 equal bins of every coordinate (a uniform draw rarely does).
    lower = torch.tensor([-1.0, 0.0, 5.0], dtype=D64)
    upper = torch.tensor([1.0, 2.0, 6.0], dtype=D64)
    f = Recording(sphere)
    minimize(f, lower, upper, reac_num=8, iterations=1, init="sobol", seed=5)
    first = f.points[0]
    assert first.shape == (8, 3) and ((first >= lower) & (first <= upper)).all()
    bins = ((first - lower) / (upper - lower) * 8).floor().long()
    for j in range(3):
        assert sorted(bins[:, j].tolist()) == list(range(8))


def test_patience_stops_early():
    lower, upper = box(2, 1.0)

    def flat(x):
        return torch.zeros(x.shape[0], dtype=x.dtype)

    result = minimize(flat, lower, upper, reac_num=4, iterations=100, patience=5)
    assert result.stop_reason == "converged" and result.populations == 6
    full = minimize(sphere, lower, upper, reac_num=4, iterations=30, patience=30)
    assert full.populations == 31


def test_non_finite_values_never_win():
    lower, upper = box(4, 1.0)

    def diverging(x):
        j = sphere(x)
        j = torch.where(x[:, 0] > 0, torch.inf, j)
        j = torch.where(x[:, 2] > 0.5, -torch.inf, j)  # -inf is a diverged row too (+inf)
        return torch.where(x[:, 1] > 0, torch.nan, j)

    result = minimize(diverging, lower, upper, reac_num=10, iterations=30, seed=2)
    assert math.isfinite(result.fun) and result.x[0] <= 0 and result.x[1] <= 0
    assert result.x[2] <= 0.5
    assert all(math.isfinite(v) for v in result.history.best)

    def mostly_diverged(x):
        return torch.where(x[:, 0] > -0.9, torch.nan, sphere(x))

    result = minimize(mostly_diverged, lower, upper, reac_num=10, iterations=5)
    assert not any(math.isnan(v) for v in result.history.best + result.history.median)


def test_dump_and_load_continue_bit_identically(tmp_path):
    lower, upper = box(3, 2.0)

    def drive(opt, rounds):
        for _ in range(rounds):
            X = opt.ask()
            opt.tell(X, rastrigin(X))
        return opt

    straight = drive(ACROA(lower, upper, seed=4, budget=10_000, reac_num=6), 8)
    half = drive(ACROA(lower, upper, seed=4, budget=10_000, reac_num=6), 3)
    half.dump(tmp_path / "acroa.pkl")
    resumed = drive(ACROA.load(tmp_path / "acroa.pkl"), 5)
    assert torch.equal(resumed.reactants, straight.reactants)
    assert resumed.best[1] == straight.best[1] and resumed.c == straight.c


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lower": [0.0, 0.0], "upper": [1.0]}, r"same shape.*\[2\].*\[1\]"),
        ({"lower": [0.0, 2.0], "upper": [1.0, 2.0]}, r"index 1.*lower=2\.0.*upper=2\.0"),
        ({"lower": [[0.0]], "upper": [[1.0]]}, r"1-D"),
        ({"lower": [0.0], "upper": [math.inf]}, r"finite"),
        ({"reac_num": 1}, r"reac_num must be >= 2, got 1"),
        ({"iterations": 0}, r"iterations must be an integer >= 1 or None, got 0"),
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
