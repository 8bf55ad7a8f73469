"""arnac_torch.optim: one interface over ACROA, CMA-ES, DE, random search and Adam."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from arnac_torch import optim
from arnac_torch.optim import (
    METHODS,
    OPTIONS,
    Result,
    check_options,
    methods,
    minimize,
    minimize_many,
)
from arnac_torch.optim.base import finite_penalty
from arnac_torch.optim.benchmarks import rastrigin, rosenbrock, sphere
from arnac_torch.optim.options import defaults

D64 = torch.float64
ALL = ("acroa", "cmaes", "de", "grad", "random")


def box(d, lo, hi):
    return torch.full((d,), float(lo), dtype=D64), torch.full((d,), float(hi), dtype=D64)


SPHERE30 = (sphere, *box(30, -5.0, 5.0))
ROSENBROCK10 = (rosenbrock, *box(10, -5.0, 10.0))
RASTRIGIN10 = (rastrigin, *box(10, -5.12, 5.12))


class Counting:
    def __init__(self, objective):
        self.objective = objective
        self.rows: list[int] = []
        self.values: list[float] = []  # every J returned, in order

    def __call__(self, x):
        self.rows.append(x.shape[0])
        j = self.objective(x)
        self.values.extend(j.detach().tolist())
        return j


def same(a: Result, b: Result):
    assert torch.equal(a.x, b.x)
    assert a.fun == b.fun
    assert a.history.best == b.history.best
    assert a.history.median == b.history.median
    assert a.history.evaluations == b.history.evaluations
    assert (a.evaluations, a.populations, a.backward_passes, a.stop_reason) == (
        b.evaluations,
        b.populations,
        b.backward_passes,
        b.stop_reason,
    )


# --- interface -----------------------------------------------------------------------------------


def test_registry_names():
    assert set(methods()) == set(ALL)


def test_unknown_method_lists_valid_names():
    with pytest.raises(ValueError, match="unknown optimiser method 'pso'") as error:
        minimize(sphere, *box(2, -1, 1), method="pso", evaluations=10, seed=0)
    for name in ALL:
        assert name in str(error.value)


@pytest.mark.parametrize("method", ALL)
def test_unknown_option_is_named(method):
    with pytest.raises(TypeError, match="'popsiz'"):
        minimize(sphere, *box(2, -1, 1), method=method, evaluations=10, seed=0, popsiz=4)
    with pytest.raises(TypeError, match="'popsiz'"):
        minimize_many(sphere, *box(2, -1, 1), method=method, evaluations=10, seeds=[0], popsiz=4)


@pytest.mark.parametrize(
    ("method", "options"),
    [
        ("acroa", {"reac_num": 1}),
        ("cmaes", {"popsize": 1}),
        ("cmaes", {"sigma0": 0.0}),
        ("de", {"popsize": 4}),
        ("de", {"strategy": "nope"}),
        ("random", {"popsize": 0}),
        ("grad", {"starts": 0}),
        ("grad", {"lr": -1.0}),
    ],
)
def test_bad_option_values(method, options):
    with pytest.raises(ValueError):
        minimize(sphere, *box(3, -1, 1), method=method, evaluations=100, seed=0, **options)


@pytest.mark.parametrize(
    ("method", "options", "message"),
    [
        ("acroa", {"reac_num": 1}, "reac_num must be >= 2, got 1"),
        ("acroa", {"reac_num": 2.5}, "reac_num must be >= 2, got 2.5"),
        ("acroa", {"sigma": True}, "sigma must be > 0, got True"),
        ("acroa", {"iterations": "100"}, "iterations must be an integer >= 1 or None, got '100'"),
        ("cmaes", {"sigma0": math.inf}, "sigma0 must be a positive number"),
        ("de", {"popsize": 4}, "popsize (rows) must be an integer >= 5, got 4"),
        ("de", {"mutation": (0.5, 2.0)}, "mutation must be a number or a pair (min, max)"),
        ("de", {"recombination": 1.5}, "recombination must be a number in [0, 1], got 1.5"),
        ("grad", {"lr": 0}, "lr must be a positive number, got 0"),
        ("random", {"popsize": None}, "popsize must be an integer >= 1, got None"),
    ],
)
def test_check_options_names_the_value(method, options, message):
    with pytest.raises(ValueError) as error:
        check_options(method, options)
    assert str(error.value).startswith(message)


def test_check_options_builds_nothing_and_agrees_with_the_optimisers():
    # Every registered method declares its options, and its defaults are those declarations.
    assert set(OPTIONS) == set(methods())
    for name, cls in METHODS.items():
        assert cls.defaults == defaults(name)
        check_options(name, cls.defaults)
        check_options(name, {})
    check_options("acroa", {"reac_num": 50.0, "patience": None, "init": "sobol"})
    check_options("de", {"mutation": [0.5, 1], "tol": 0})
    with pytest.raises(TypeError, match="unknown option.*'popsiz'.*valid options: popsize"):
        check_options("random", {"popsiz": 3})
    with pytest.raises(ValueError, match="unknown optimiser method 'pso'.*acroa, cmaes, de"):
        check_options("pso", {})
    # The declarations import neither torch nor an optimiser library (a config check is cheap).
    # (arnac_torch/__init__ and optim/__init__ import torch: the packages are bare here)
    package = Path(optim.__file__).parents[1]
    code = (
        "import sys, types\n"
        "for name, path in (('arnac_torch', ''), ('arnac_torch.optim', '/optim')):\n"
        "    sys.modules[name] = types.ModuleType(name)\n"
        f"    sys.modules[name].__path__ = [{str(package)!r} + path]\n"
        "import arnac_torch.optim.options\n"
        "print(sorted({'torch', 'numpy', 'scipy', 'cma'} & set(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_bad_arguments():
    lo, hi = box(3, -1, 1)
    with pytest.raises(ValueError, match="lower must be < upper"):
        minimize(sphere, hi, lo, method="random", evaluations=10, seed=0)
    with pytest.raises(ValueError, match="same shape"):
        minimize(sphere, lo, hi[:2], method="random", evaluations=10, seed=0)
    with pytest.raises(ValueError, match="evaluations"):
        minimize(sphere, lo, hi, method="random", evaluations=0, seed=0)
    with pytest.raises(TypeError, match="seed"):
        minimize(sphere, lo, hi, method="random", evaluations=10, seed=1.5)
    with pytest.raises(ValueError, match="wrong shape"):
        minimize(lambda x: x, lo, hi, method="random", evaluations=10, seed=0)
    with pytest.raises(ValueError, match="at least one seed"):
        minimize_many(sphere, lo, hi, method="random", evaluations=10, seeds=[])


def test_grad_needs_a_differentiable_objective():
    with pytest.raises(ValueError, match="differentiable"):
        minimize(
            lambda x: sphere(x).detach(), *box(3, -1, 1), method="grad", evaluations=16, seed=0
        )


@pytest.mark.parametrize("method", ALL)
@pytest.mark.parametrize("budget", [1, 37, 600])
def test_budget_rule_and_history(method, budget):
    f = Counting(sphere)
    r = minimize(f, *box(4, -3, 3), method=method, evaluations=budget, seed=1)
    h = r.history
    # One batched call per population, and every row is counted.
    assert len(f.rows) == r.populations == len(h.best) == len(h.seconds) == len(h.evaluations)
    assert sum(f.rows) == r.evaluations == h.evaluations[-1]
    # The rule: a population is evaluated only while evaluations < budget.
    assert r.evaluations - f.rows[-1] < budget
    assert r.evaluations < budget + f.rows[-1]
    assert r.evaluations >= budget or r.stop_reason == "converged"
    if r.stop_reason == "budget":
        assert r.evaluations >= budget
    # The history is the running minimum of what the objective returned, population by population.
    assert h.best == [min(f.values[:n]) for n in h.evaluations]
    assert h.best[-1] == r.fun == float(sphere(r.x[None])[0])
    assert all(t1 <= t2 for t1, t2 in zip(h.seconds, h.seconds[1:], strict=False))
    assert r.x.shape == (4,) and r.x.dtype == D64
    assert ((r.x >= -3) & (r.x <= 3)).all()
    assert r.method == method and r.seed == 1
    assert r.backward_passes == (r.populations if method == "grad" else 0)


@pytest.mark.parametrize("method", ALL)
def test_one_dimension(method):
    if method == "cmaes":
        with pytest.raises(ValueError, match="D >= 2"):
            minimize(sphere, *box(1, -1.0, 2.0), method=method, evaluations=400, seed=0)
        return
    r = minimize(sphere, *box(1, -1.0, 2.0), method=method, evaluations=400, seed=0)
    assert r.x.shape == (1,) and r.fun < 1e-2


def test_grad_counts_every_start_of_every_pass():
    r = minimize(sphere, *box(5, -2, 2), method="grad", evaluations=100, seed=0, starts=8)
    assert r.populations == r.backward_passes == math.ceil(100 / 8)
    assert r.evaluations == 8 * r.backward_passes


@pytest.mark.parametrize("method", ALL)
def test_callback_status_and_stop(method):
    seen = []

    def callback(status):
        seen.append(status)
        return len(seen) == 3

    r = minimize(
        sphere, *box(3, -1, 1), method=method, evaluations=10_000, seed=0, callback=callback
    )
    assert r.stop_reason == "callback" and r.populations == 3 and len(seen) == 3
    assert {"evaluations", "best_objective", "median_objective", "seconds"} <= set(seen[-1])
    assert seen[-1]["evaluations"] == r.evaluations
    assert seen[-1]["best_objective"] == r.fun


# --- reproducibility and lockstep ----------------------------------------------------------------


@pytest.mark.parametrize("method", ALL)
def test_same_seed_same_result(method):
    f, lo, hi = ROSENBROCK10
    a = minimize(f, lo, hi, method=method, evaluations=1500, seed=3)
    b = minimize(f, lo, hi, method=method, evaluations=1500, seed=3)
    c = minimize(f, lo, hi, method=method, evaluations=1500, seed=4)
    same(a, b)
    assert not torch.equal(a.x, c.x)


@pytest.mark.parametrize("method", ALL)
def test_lockstep_equals_separate_runs(method):
    f, lo, hi = RASTRIGIN10
    seeds = [5, 0, 9]
    counting = Counting(f)
    together = minimize_many(counting, lo, hi, method=method, evaluations=1200, seeds=seeds)
    # One objective call per round for all seeds.
    assert len(counting.rows) == max(r.populations for r in together)
    assert sum(counting.rows) == sum(r.evaluations for r in together)
    for seed, r in zip(seeds, together, strict=True):
        same(r, minimize(f, lo, hi, method=method, evaluations=1200, seed=seed))


def test_acroa_patience_stops_as_converged():
    r = minimize(
        lambda x: torch.zeros(x.shape[0], dtype=D64),
        *box(3, -1, 1),
        method="acroa",
        evaluations=10_000,
        seed=0,
        patience=2,
    )
    assert r.stop_reason == "converged" and r.populations == 3


@pytest.mark.parametrize("method", ["cmaes", "de"])
def test_library_methods_leave_numpy_global_rng_alone(method):
    state = np.random.get_state()
    minimize(sphere, *box(3, -1, 1), method=method, evaluations=300, seed=0)
    after = np.random.get_state()
    assert all(np.array_equal(a, b) for a, b in zip(state, after, strict=True))


def test_de_worker_threads_end():
    before = threading.active_count()
    minimize_many(sphere, *box(3, -1, 1), method="de", evaluations=200, seeds=[0, 1])

    def boom(x):
        if boom.calls == 2:
            raise RuntimeError("objective failed")
        boom.calls += 1
        return sphere(x)

    boom.calls = 0
    with pytest.raises(RuntimeError, match="objective failed"):
        minimize(boom, *box(3, -1, 1), method="de", evaluations=500, seed=0)
    assert threading.active_count() == before


# --- diverged candidates -------------------------------------------------------------------------


def diverging(x):
    """Sphere around 0.5, but +inf for x0 > 0.6 and NaN for x1 < -0.6 (a diverged rollout)."""
    j = sphere(x - 0.5)
    j = torch.where(x[:, 0] > 0.6, torch.inf, j)
    return torch.where(x[:, 1] < -0.6, torch.nan, j)


@pytest.mark.parametrize("method", ALL)
def test_non_finite_objective_values_rank_last(method):
    r = minimize(diverging, *box(4, -1, 1), method=method, evaluations=800, seed=2)
    assert math.isfinite(r.fun) and r.x[0] <= 0.6 and r.x[1] >= -0.6
    assert all(math.isfinite(m) or m == math.inf for m in r.history.median)


@pytest.mark.parametrize("method", ALL)
def test_everything_diverges(method):
    def nowhere(x):
        return torch.full((x.shape[0],), torch.nan, dtype=D64) + 0.0 * x.sum(dim=1)

    r = minimize(nowhere, *box(3, -1, 1), method=method, evaluations=300, seed=0)
    assert r.fun == math.inf and r.x.shape == (3,)


def test_finite_penalty():
    assert finite_penalty(-math.inf) == 1.0
    assert finite_penalty(5.0) == 10.0
    assert finite_penalty(-5.0) == 0.0
    assert finite_penalty(0.25) == 1.25
    assert finite_penalty(1e308) == torch.finfo(D64).max


# --- the standard-function study (issue 11 part 4) ---------------------------------------------


@pytest.fixture(scope="module")
def study():
    budget = 8000
    results = {}
    for name, problem in (("sphere30", SPHERE30), ("rosenbrock10", ROSENBROCK10)):
        f, lo, hi = problem
        for method in ALL:
            results[name, method] = minimize(f, lo, hi, method=method, evaluations=budget, seed=0)
    return budget, results


@pytest.mark.slow
def test_cmaes_solves_sphere30(study):
    _, results = study
    assert results["sphere30", "cmaes"].fun <= 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("function", ["sphere30", "rosenbrock10"])
@pytest.mark.parametrize("method", [m for m in ALL if m != "random"])
def test_every_method_beats_random(study, function, method):
    budget, results = study
    r = results[function, method]
    assert r.evaluations <= budget + 2 * 50  # ACROA's largest population is 2·reac_num rows
    assert r.fun < results[function, "random"].fun


def test_standard_study_rows_and_table():
    from arnac_torch.optim.benchmarks import PROBLEMS, markdown, standard_study

    rows = standard_study(
        seeds=2, evaluations=150, method_names=("random", "cmaes"), problems=PROBLEMS[1:2]
    )
    assert [(r["function"], r["method"]) for r in rows] == [
        ("rosenbrock-10", "random"),
        ("rosenbrock-10", "cmaes"),
    ]
    assert all(r["evaluations"] >= 150 and r["std"] >= 0 and r["seconds"] > 0 for r in rows)
    table = markdown(rows, 2, 150)
    assert table.count("\n| rosenbrock-10 |") == 2


# --- a run's state pickles (nevergrad's dump/load habit) -----------------------------------------


@pytest.mark.parametrize("method", ["acroa", "cmaes", "grad", "random"])
def test_dump_load_continues_bit_identically(method, tmp_path):
    f, lo, hi = ROSENBROCK10

    def drive(opt, rounds):
        for _ in range(rounds):
            X = opt.ask()
            if opt.needs_gradient:
                X.requires_grad_(True)
                J = f(X)
                (G,) = torch.autograd.grad(J.sum(), X)
                opt.tell(X.detach(), J.detach(), G)
            else:
                opt.tell(X, f(X))
        return opt

    cls = METHODS[method]
    straight = drive(cls(lo, hi, seed=2, budget=10_000), 6)
    first = drive(cls(lo, hi, seed=2, budget=10_000), 2)
    first.dump(tmp_path / "run.pkl")
    resumed = drive(cls.load(tmp_path / "run.pkl"), 4)
    assert torch.equal(resumed.best[0], straight.best[0]) and resumed.best[1] == straight.best[1]
    assert torch.equal(resumed.ask(), straight.ask())


def test_de_state_does_not_pickle(tmp_path):
    opt = METHODS["de"](*box(3, -1, 1), seed=0, budget=100)
    try:
        with pytest.raises(TypeError):  # its scipy solver runs on a worker thread
            opt.dump(tmp_path / "de.pkl")
    finally:
        opt.close()
