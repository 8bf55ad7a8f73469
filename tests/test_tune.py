"""Gain tuning (arnac_torch.pipeline.tune): the box, the budget, lockstep seeds, never worse than
the
default, population gains == separate robots, the tuned checkpoint, and the CLI's refusals."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest
import torch

from arnac_torch import PD, AdaptiveRBF, load_controller, simulate
from arnac_torch.controllers.rbfnn import RBFNN
from arnac_torch.paper import GAINS
from arnac_torch.pipeline.experiment import Experiment, load
from arnac_torch.pipeline.train import main
from arnac_torch.pipeline.tune import GainSpace, tune
from arnac_torch.sim.simulation import RolloutSpec

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "configs" / "tiny.yaml"
#: a tuning problem small enough for the suite: 50 ms of the design model
TUNE = ["pretrain.horizon=0.05", "tune.controllers=[pd, nnbc]", "tune.evaluations=12"]


def experiment(*overrides: str) -> Experiment:
    return Experiment(load(TINY, [*TUNE, *overrides]))


class Counting:
    """A tuning problem that counts the objective rows it evaluates."""

    def __init__(self, problem) -> None:
        self.problem, self.rows = problem, 0

    def __getattr__(self, name):
        return getattr(self.problem, name)

    def __call__(self, X):
        self.rows += X.shape[0]
        return self.problem(X)


# -- the search space ------------------------------------------------------------------------
def test_gain_space_is_log_factors_around_the_config_values():
    space = GainSpace.of(["kp", "k_u"], GAINS, 2, {"k_u": (0.5, 2.0)})
    lower, upper = space.bounds()
    assert lower.tolist() == pytest.approx([math.log(0.1)] * 2 + [math.log(0.5)])
    assert upper.tolist() == pytest.approx([math.log(10.0)] * 2 + [math.log(2.0)])
    zero = torch.zeros(space.dimension, dtype=torch.float64)
    assert space.plain(zero) == {"kp": [1400.0, 800.0], "k_u": 0.5}  # x = 0: the default, exact
    x = torch.tensor([math.log(2.0), 0.0, math.log(0.5)], dtype=torch.float64)
    plain = space.plain(x)
    assert plain["kp"] == pytest.approx([2800.0, 800.0]) and plain["k_u"] == pytest.approx(0.25)
    assert space.on_edge(x) == {"kp": [False, False], "k_u": [True]}
    population = space.gains(torch.stack((zero, x)))
    assert population.kp.shape == (2, 2) and population.k_u.shape == (2, 1)


@pytest.mark.parametrize("law", ["pd", "adaptive"])
def test_a_population_of_gains_equals_one_robot_per_gain(law):
    """Gains [B, n] (and X, k_σ, k_u [B, 1]) in one batch == each robot with its own gains."""
    spec = RolloutSpec(T=0.05)
    kp = torch.tensor([[1400.0, 800.0], [500.0, 2000.0]], dtype=torch.float64)
    rates = torch.tensor([[20.0], [3.0]], dtype=torch.float64)
    net = RBFNN.random(population=2, generator=torch.Generator().manual_seed(0))

    def build(rows, network):
        if law == "pd":
            return PD(kp[rows], GAINS.kd)
        return AdaptiveRBF(
            network, lam=kp[rows] / 100, adaptation_rate=rates[rows], k_sigma=rates[rows] / 10
        )

    with torch.no_grad():
        together = simulate(build(slice(None), net), spec, batch=2, compile=False)
        for i in range(2):
            single = RBFNN.from_vector(net.to_vector()[i : i + 1])
            alone = simulate(build(slice(i, i + 1), single), spec, batch=1, compile=False)
            assert torch.equal(together.q[i], alone.q[0])
            assert torch.equal(together.tau[i], alone.tau[0])


# -- the optimiser run -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def pd_problem():
    return experiment().tune_problem("pd")


def test_tuned_gains_lie_in_the_box_and_every_row_counts(pd_problem):
    counting = Counting(pd_problem)
    results = tune(counting, "cmaes", seeds=[1, 2], evaluations=12)
    lower, upper = pd_problem.bounds()
    popsize = 4 + math.floor(3 * math.log(pd_problem.dimension))
    for r in results:
        assert bool(((r.x >= lower) & (r.x <= upper)).all())
        gains = pd_problem.space.plain(r.x)
        for value, default in zip(gains["kp"], GAINS.kp, strict=True):
            assert 0.1 * default * (1 - 1e-12) <= value <= 10 * default * (1 + 1e-12)
        # the default's row is one of each seed's budget; the loop may overshoot by P - 1
        assert 12 <= r.evaluations <= 12 + popsize - 1
    # the default is evaluated once for all seeds: every other row is one seed's
    assert counting.rows == 1 + sum(r.evaluations - 1 for r in results)


def test_lockstep_seeds_equal_separate_runs(pd_problem):
    together = tune(pd_problem, "cmaes", seeds=[3, 4], evaluations=12)
    for r in together:
        (alone,) = tune(pd_problem, "cmaes", seeds=[r.seed], evaluations=12)
        assert torch.equal(alone.x, r.x) and alone.objective == r.objective
        assert alone.evaluations == r.evaluations


@pytest.mark.parametrize("name", ["pd", "nnbc"])
def test_the_gradient_through_the_rollout_matches_finite_differences(name):
    """tune.method: grad back-propagates J through the closed loop to the log-factors (the
    eq. 22 update included for the adaptive law)."""
    exp = experiment()
    problem = exp.tune_problem(name, exp.random_networks([0, 1]) if name == "nnbc" else None)
    generator = torch.Generator().manual_seed(0)
    x = 0.1 * torch.randn(2, problem.dimension, dtype=torch.float64, generator=generator)
    (grad,) = torch.autograd.grad(problem(x.requires_grad_(True)).sum(), x)
    h = 1e-6
    # a per-joint gain of each joint and the last entry (k_u for the adaptive law, K_d of PD)
    for i in (0, 1, problem.dimension - 1):
        step = torch.zeros_like(x)
        step[:, i] = h
        central = (problem(x.detach() + step) - problem(x.detach() - step)) / (2 * h)
        assert torch.allclose(grad[:, i], central, rtol=1e-5, atol=1e-10)


def test_joint_tuning_extends_the_molecule():
    """tune.joint: the vector is (log-factors, b, Z, Ŵ(0)); its default point is the config's
    gains with the deployed network, scored as pretraining scores that network."""
    exp = experiment("tune.joint=true", "tune.controllers=[arnac]")
    molecule = exp.problem.sample(1, torch.Generator().manual_seed(3))[0]
    problem = exp.tune_problem("arnac", None, molecule)
    assert problem.dimension == problem.space.dimension + exp.problem.dimension
    default = problem.default_point()
    assert torch.equal(default[problem.space.dimension :], molecule)
    assert float(problem(default[None])[0]) == float(exp.problem(molecule[None])[0])
    lower, upper = problem.bounds()
    for r in tune(problem, "cmaes", seeds=[0], evaluations=20):
        assert bool(((r.x >= lower) & (r.x <= upper)).all()) and r.objective <= r.default_objective


@pytest.mark.parametrize("method", ["cmaes", "random", "acroa", "de", "grad"])
def test_tuning_never_ends_worse_than_the_default(pd_problem, method):
    options = {"starts": 2} if method == "grad" else {}
    results = tune(pd_problem, method, seeds=[0, 1, 2], evaluations=3, **options)
    default = float(pd_problem(torch.zeros(1, pd_problem.dimension, dtype=torch.float64))[0])
    for r in results:
        assert r.default_objective == default
        assert r.objective <= default
        # the reported J is the J of the reported point
        assert float(pd_problem(r.x[None])[0]) == r.objective


def test_a_budget_of_one_is_the_default(pd_problem):
    (r,) = tune(pd_problem, "cmaes", seeds=[0], evaluations=1)
    assert r.kept_default and r.evaluations == 1 and not r.x.any()


def test_the_objective_sees_the_torque_limits():
    """A limit that binds raises J (the PD cannot apply what its gains ask for)."""
    free = experiment().tune_problem("pd")
    limited = experiment("plant.torque_limits=[2, 1]").tune_problem("pd")
    assert limited.rollout.torque_limit == (2.0, 1.0)
    x = torch.zeros(1, free.dimension, dtype=torch.float64)
    assert float(limited(x)[0]) > float(free(x)[0])


def test_an_adaptive_law_is_scored_on_its_deployed_networks():
    exp = experiment()
    networks = exp.random_networks([0, 1])
    problem = exp.tune_problem("nnbc", networks)
    x = torch.zeros(1, problem.dimension, dtype=torch.float64)
    with torch.no_grad():
        run = simulate(exp.controller("nnbc", networks), problem.rollout, batch=2, record=False)
    assert float(problem(x)[0]) == pytest.approx(float(run.objective.mean()), rel=1e-12)


# -- the run: rows, checkpoint, report ---------------------------------------------------------
@pytest.fixture(scope="module")
def tuned_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tuned") / "run"
    overrides = [*TUNE, "tune.seeds=2", "pretrain.methods=[acroa]", "output.figures=false"]
    assert main(["--config", str(TINY), "--out", str(out), "--quiet", "--set", *overrides]) == 0
    return out


def test_tuned_rows_reach_metrics_results_and_tensorboard(tuned_run):
    metrics = json.loads((tuned_run / "metrics.json").read_text())
    for name in ("pd", "nnbc"):
        assert f"{name}_tuned" in metrics["controllers"]
        t = metrics["tune"][name]
        assert t["best_objective"] <= t["default_objective"]
        assert len(t["objective_per_seed"]) == 2
    # nnbc_tuned runs on the very networks (seeds) of nnbc
    assert metrics["controllers"]["nnbc_tuned"]["seeds"] == metrics["controllers"]["nnbc"]["seeds"]
    part = metrics["controllers"]["pd_tuned"]["linear_part"]
    assert part["stiffness"] == metrics["tune"]["pd"]["gains"]["kp"]
    results = (tuned_run / "results.md").read_text()
    assert "## Gain tuning" in results and "PD tuned" in results
    assert (tuned_run / "tb" / "pd_tuned").is_dir() and (tuned_run / "tb" / "tune_pd").is_dir()


def test_a_tuned_checkpoint_rebuilds_the_same_torques(tuned_run):
    """load_controller gives the tuned law: the torques of the law rebuilt from the gains that
    metrics.json reports (and the nnbc networks the run drew)."""
    metrics = json.loads((tuned_run / "metrics.json").read_text())
    exp = Experiment(load(tuned_run / "config.yaml"))
    generator = torch.Generator().manual_seed(0)
    q, qd = (torch.randn(2, 2, dtype=torch.float64, generator=generator) for _ in range(2))
    ref = torch.randn(2, 3, 2, dtype=torch.float64, generator=generator)
    for name, path in (("pd", "ctrl_pd_tuned.pt"), ("nnbc", "rbf_nnbc_tuned.pt")):
        loaded = load_controller(tuned_run / path)
        gains = {
            k: tuple(v) if isinstance(v, list) else v
            for k, v in metrics["tune"][name]["gains"].items()
        }
        network = (
            exp.random_networks(metrics["controllers"][name]["seeds"]) if name == "nnbc" else None
        )
        expected = exp.entry(name).build(
            dataclasses.replace(exp.gains, **gains), exp.robot, network
        )
        state = loaded.reset(2)
        tau, next_state, _ = loaded.step(state, q, qd, ref, 1e-3)
        tau_expected, expected_state, _ = expected.step(expected.reset(2), q, qd, ref, 1e-3)
        assert torch.equal(tau, tau_expected)
        for a, b in zip(next_state, expected_state, strict=True):
            assert torch.equal(a, b)


# -- bad input: one line, exit 2, nothing written ---------------------------------------------
@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["tune.controllers=[pdd]"], "unknown controller 'pdd'; did you mean 'pd'?"),
        (["tune.method=nope"], "config key 'tune.method'"),
        (["tune.box={kp: [2, 2]}"], "an empty or inverted box"),
        (["tune.box={kp: [10, 0.1]}"], "an empty or inverted box"),
        (["tune.evaluations=0"], "config key 'tune.evaluations' must be >= 1, got 0"),
        (["tune.budgets={pd: 0}"], "config key 'tune.budgets.pd' must be >= 1"),
        (["tune.gains={pd: [lam]}"], "controller 'pd' has no gain 'lam' (its gains: kp, kd)"),
        (["tune.box={kc: [0.5, 2]}"], "no controller of tune.controllers tunes 'kc'"),
        (["tune.controllers=[linear]"], "'linear' is not deployed by this run"),
        (["gains.k_u=0"], "config key 'gains.k_u' is 0.0: tuning searches factors"),
        (["tune.joint=true", "tune.method=grad"], "joint tuning needs a derivative-free"),
    ],
)
def test_bad_tuning_input_is_one_line_exit_2_and_writes_nothing(
    tmp_path, capsys, overrides, message
):
    out = tmp_path / "run"
    argv = ["--config", str(TINY), "--out", str(out), "--set", *TUNE, *overrides]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_a_sweep_judges_the_tuned_arnac_among_the_tuned_rows():
    """summary.md: arnac against the defaults, arnac_tuned against the other tuned rows."""
    from metrics_factory import table

    from arnac_torch.report.sweep_report import OK, CellResult, summary_markdown

    def cell(i: int, rmse: dict[str, list[float]]) -> CellResult:
        rows = table({k: {"rmse": v} for k, v in rmse.items()})
        return CellResult(f"c{i}", {"seed": i}, OK, rows)

    cells = [
        cell(0, {"pd": [2, 2], "arnac": [1, 3], "pd_tuned": [0.5, 0.5], "arnac_tuned": [0.4, 0.6]}),
        cell(1, {"pd": [2, 2], "arnac": [1, 1], "pd_tuned": [0.5, 0.5], "arnac_tuned": [0.4, 0.4]}),
    ]
    text = summary_markdown(cells, "t")
    assert '"ARNAC beats every other controller": on joint 1 in 2 of 2 cells' in text
    assert "on joint 2 in 1 of 2 cells" in text
    assert '"arnac_tuned beats every other tuned controller": on joint 1 in 2 of 2 cells' in text
    assert "## Win rate of arnac_tuned" in text
    # the defaults' claim does not count the tuned rows (pd_tuned beats arnac everywhere)
    assert "- `c0` (seed=0): pd on joint 2\n" in text
    assert "- `c0` (seed=0): pd_tuned on joint 2\n" in text
