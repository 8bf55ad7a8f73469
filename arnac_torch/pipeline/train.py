"""The main job: ``python -m arnac_torch.train --config configs/paper.yaml``.

:func:`run` is a sequence of stages of a :class:`TrainingRun`, each returning its typed result
(:mod:`arnac_torch.pipeline.results`): the baselines (ctc, pd, nnbc over several seeds:
``ControllerResult`` per row), each pretraining method (ACROA → arnac, gradient → grad:
``PretrainResult``), the gain tuning (``TuneResult`` per controller), every controller
deployed on the full scenario; then the run directory of SPEC §7 (:func:`write_run`), whose
metrics.json is the ``RunMetrics`` they filled.

Why over 500 lines: the stages, their progress bars and the run directory's crash-safe
writing; the CLI is the thin :mod:`arnac_torch.train`.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import shutil
import signal
import sys
import time
from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
import yaml

from .._files import atomic_write_text
from .._version import __version__
from ..controllers import Controller
from ..controllers.registry import controller_name, tuned_name
from ..deploy.checkpoint import DeployedPlant, save_controller
from ..plants import describe, limit_metrics
from ..report.stats import sample_std
from ..report.tables import results_markdown, summary_table
from ..report.tensorboard import TensorBoardLog
from ..robots.stiffness import closed_loop_rate
from ..sim.simulation import Rollout, divergence_message
from . import results
from .config import Config, ConfigError
from .experiment import OPTIMISER_SEED_OFFSET, Experiment, load
from .margins import discretisation_error, margins
from .pretrain import pretrain
from .results import (
    ClosedLoopRates,
    ControllerResult,
    LinearPart,
    ModelErrorInfo,
    OptimiserHistory,
    PlantInfo,
    RobotInfo,
    RunMetrics,
    ScenarioInfo,
    SimInfo,
    StiffnessInfo,
    TuneResult,
    Versions,
)
from .rundir import new_run_dir
from .tune import TUNE_SEED_OFFSET, tune

if TYPE_CHECKING:
    from ..report.figures import FigureJob

INCOMPLETE_MARKER = "INCOMPLETE"
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def controller_result(
    exp: Experiment, rollout: Rollout, seeds: list[int] | None, engine: str | None = None
) -> ControllerResult:
    """One deployed controller's row of metrics.json: RMSE per joint (for several seeds the
    mean ± std over the seeds that did not diverge), its plant, ``saturation``,
    ``peak_torque`` (and ``joint_limit_exit`` with ``plant.joint_limits``)."""
    plant = exp.config.plant
    spec = exp.deploy_spec(engine)
    finite = ~rollout.diverged
    ok = rollout.rmse[finite]
    limits = limit_metrics(rollout, spec, plant.joint_limits)
    result = ControllerResult(
        diverged_at=[None if math.isinf(t) else round(t, 6) for t in rollout.diverged_at.tolist()],
        rmse=ok.mean(0).tolist() if len(ok) else None,
        plant=PlantInfo(**describe(spec, plant, engine)),
        saturation=limits["saturation"],
        peak_torque=limits["peak_torque"],
        joint_limit_exit=limits.get("joint_limit_exit"),
    )
    if seeds is not None:
        std = sample_std(ok.double().cpu().numpy())
        result.seeds = list(seeds)
        result.rmse_std = None if std is None else std.tolist()
        result.rmse_per_seed = [
            r if f else None for r, f in zip(rollout.rmse.tolist(), finite.tolist(), strict=True)
        ]
    return result


def stiffness_info(exp: Experiment) -> StiffnessInfo:
    """The plant's stiffness and, per linear feedback (PD's K_p, K_d; CTC's and the adaptive
    law's linear parts), the fastest |eigenvalue| of the linearised closed loop at the middle
    of the ranges, 1/s: what the controller, sampled every dt, has to keep up with (substeps
    do not help there)."""
    rates = {}
    for name in ("ctc", "pd", "linear"):
        part = exp.linear_part(name)
        gains = (torch.tensor(x, dtype=torch.float64) for x in (part.stiffness, part.damping))
        rates[name] = closed_loop_rate(exp.robot, *gains)
    return StiffnessInfo(**exp.stiffness.as_dict(), closed_loop_rate=ClosedLoopRates(**rates))


def other_engines(config: Config) -> list[str]:
    """The engines of ``plant.compare`` besides ``plant.engine``."""
    return [e for e in config.plant.compare if e != config.plant.engine]


def model_error_info(config: Config) -> ModelErrorInfo | None:
    """``plant.model_error`` for metrics.json; None where every factor is 1."""
    error = dataclasses.asdict(config.plant.model_error)
    flat = [
        v for value in error.values() for v in (value if isinstance(value, tuple) else (value,))
    ]
    return None if all(v == 1.0 for v in flat) else ModelErrorInfo(**error)


def new_metrics(config: Config, exp: Experiment) -> RunMetrics:
    """A run's metrics before its stages (train and evaluate): no controllers yet, the robot,
    the scenario, the plant's stiffness and the simulation settings."""
    return RunMetrics(
        controllers={},
        pretrain={},
        timings={},
        robot=RobotInfo(
            name=exp.robot.name,
            urdf=config.robot.urdf,
            end_link=exp.robot.end_link,
            dof=exp.robot.dof,
            joint_names=list(exp.robot.joint_names),
        ),
        scenario=ScenarioInfo.of(config.scenario),
        model_error=model_error_info(config),
        stiffness=stiffness_info(exp),
        compare={e: {} for e in other_engines(config)} or None,
        sim=SimInfo(
            T=config.sim.T,
            dt=config.sim.dt,
            integrator=config.sim.integrator,
            dtype=config.dtype,
            tolerance=config.sim.tolerance,
        ),
        versions=Versions(arnac_torch=__version__, torch=torch.__version__),
    )


class Progress:
    """tqdm bars, or nothing under ``--quiet``. While the fast path compiles (seconds to a
    minute in which the bar does not move) the bar's postfix says "compiling…"."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet

    def bar(self, total: int, desc: str, unit: str):
        if self.quiet:
            return nullcontext(None)
        from contextlib import contextmanager

        from tqdm.auto import tqdm

        from ..sim.compiled import on_compile

        @contextmanager
        def opened():
            with tqdm(total=total, desc=desc, unit=unit, leave=False, dynamic_ncols=True) as bar:

                def compiling(started: bool) -> None:
                    bar.set_postfix_str("compiling…" if started else "", refresh=True)

                with on_compile(compiling):
                    yield bar

        return opened()


def optimiser_callbacks(bar, logs: list, budget: int) -> list:
    """One callback per seed of a lockstep optimiser run: its TensorBoard log (or None) and the
    shared progress bar, advanced by the rows each seed evaluated. The bar's total is
    ``budget`` per seed; an optimiser evaluates whole populations, so its last one may pass
    the budget (arnac_torch.optim's budget rule): the total then grows to the count and the
    bar says so, instead of ending past its total."""
    done = [0] * len(logs)

    def report(run_index: int, status: dict) -> None:
        if logs[run_index]:
            logs[run_index](status)
        if bar is not None:
            bar.update(status["evaluations"] - done[run_index])
            if bar.n > bar.total:
                bar.total = bar.n
                bar.set_postfix_str(
                    f"budget {budget}/seed; whole populations: the last one passes it",
                    refresh=False,
                )
        done[run_index] = status["evaluations"]

    return [lambda status, i=i: report(i, status) for i in range(len(logs))]


class TrainingRun:
    """What the stages of one ``train`` run share: the experiment, the run directory, its
    metrics so far, the recorded rollouts and the progress and TensorBoard outputs.

    :func:`run` calls the stages in order; each returns its typed result and records it in
    :attr:`metrics`: :meth:`baselines` (the controllers that need no pretraining),
    :meth:`pretrain` (one method, with the controllers on its networks), :meth:`tune`, then
    :func:`write_run` (metrics.json, figures, results.md, TensorBoard summary)."""

    def __init__(self, config: Config, run_dir: Path, *, quiet: bool = False) -> None:
        self.config = config
        self.run_dir = run_dir
        self.exp = Experiment(config)
        self.progress = Progress(quiet)
        self.steps = round(config.sim.T / config.sim.dt) + 1
        self.tb = (
            TensorBoardLog(run_dir, config.output.log_every) if config.output.tensorboard else None
        )
        self.metrics = new_metrics(config, self.exp)
        self.rollouts: dict[str, Rollout] = {}
        self.histories: dict[str, list] = {}  # per method, each seed's OptimiserHistory
        #: per network source ("random" or a method): (the deployed population, the network a
        #: checkpoint keeps, its seeds)
        self.networks: dict[str, tuple] = {}
        self.entries = [self.exp.entry(name) for name in config.baselines.controllers]
        self.early: FigureJob | None = None  # the figures drawn while the run goes on

    # -- deploying and saving one controller
    def deploy(self, name: str, controller: Controller, batch: int, seeds=None) -> ControllerResult:
        """Deploy ``controller`` as row ``name``: on the config's plant (its rollout is kept
        for the figures) and on every engine of ``plant.compare``."""
        exp = self.exp
        with self.progress.bar(self.steps, f"simulate {name}", "step") as bar:
            rollout = exp.deploy(controller, batch, progress=bar.update if bar else None)
        self.rollouts[name] = rollout
        result = controller_result(exp, rollout, seeds)
        result.linear_part = LinearPart(**exp.linear_part(name, controller=controller)._asdict())
        if self.config.margins.enabled:
            result.margins = margins(exp, controller, batch)
        if self.config.sim.reference_substeps:
            result.discretisation = discretisation_error(exp, controller, batch, rollout)
        self.metrics.controllers[name] = result
        for other in other_engines(self.config):
            deployed = exp.deploy(controller, batch, engine=other)
            self.metrics.compare[other][name] = controller_result(exp, deployed, seeds, other)
        warning = divergence_message(name, rollout.diverged_at.tolist())
        if warning:
            print(f"warning: {warning}", file=sys.stderr)
        if self.tb:
            self.tb.rollout(name, rollout)
        return result

    def save(self, name: str, controller: Controller, prefix: str, metadata: dict) -> str:
        """The deployed controller as a checkpoint that load_controller rebuilds; its file
        name."""
        path = self.run_dir / f"{prefix}_{name}.pt"
        save_controller(
            path,
            controller,
            name=name,
            dt=self.config.sim.dt,
            robot=self.exp.robot,
            dtype=self.exp.dtype,
            metadata={**metadata, "config": self.config.to_dict()},
            plant=DeployedPlant.of(self.exp.deploy_spec()),
        )
        return path.name

    # -- the stages
    def baselines(self) -> dict[str, ControllerResult]:
        """The memory-less and user controllers (one robot) and those on random networks (one
        per seed: nnbc, and nnbc_frozen on the very same networks)."""
        exp, config = self.exp, self.config
        t0 = time.perf_counter()
        out = {}
        for entry in self.entries:
            if entry.network is None:
                out[entry.name] = self.deploy(entry.name, exp.controller(entry.name), 1)
                self.save(entry.name, exp.controller(entry.name), "ctrl", {})
        seeds = [config.seed + i for i in range(config.baselines.nnbc_seeds)]
        # drawn once: nnbc_frozen is the very networks of nnbc, X = 0 (and tuning keeps them)
        random_networks = exp.random_networks(seeds)
        self.networks["random"] = (random_networks, random_networks, seeds)
        for entry in self.entries:
            if entry.network == "random":
                controller = exp.controller(entry.name, random_networks)
                out[entry.name] = self.deploy(entry.name, controller, len(seeds), seeds)
                # the population of networks, one per seed: load_controller gives all of them
                self.save(
                    entry.name, exp.controller(entry.name, random_networks), "rbf", {"seeds": seeds}
                )
        self.metrics.timings["baselines"] = time.perf_counter() - t0
        return out

    def start_figures(self) -> None:
        """The baselines' own figures, drawn in a forked process on the other core while the
        pretraining runs (it is single-threaded); the rest at the end, in write_outputs. Should
        the run fail meanwhile, the figures not started are dropped (:func:`run`)."""
        config = self.config
        if config.output.figures and (config.pretrain.methods or config.tune.controllers):
            from ..report.figures import controller_figures, start_figures  # matplotlib: lazily

            self.early = start_figures(
                dict(self.rollouts),
                self.run_dir,
                processes=1,
                keys=[key for name in self.rollouts for key in controller_figures(name)],
                **figure_arguments(self.exp, self.metrics, self.histories),
            )

    def pretrain(self, method: str) -> results.PretrainResult:
        """One pretraining method over its seeds, the controllers on its networks deployed
        (``arnac`` for ACROA, the ablation's rows on the same networks) and saved."""
        exp, config, tb = self.exp, self.config, self.tb
        pc = config.pretrain
        t = time.perf_counter()
        seeds = [config.seed + OPTIMISER_SEED_OFFSET + i for i in range(pc.seeds)]
        budget = pc.budgets.get(method, pc.evaluations)
        logs = [tb.pretrain_callback(method, i) if tb else None for i in range(len(seeds))]
        with self.progress.bar(budget * len(seeds), f"pretrain {method}", "eval") as bar:
            runs = pretrain(
                exp.problem,
                method,
                seeds=seeds,
                evaluations=budget,
                callbacks=optimiser_callbacks(bar, logs, budget),
                **pc.options.get(method, {}),
            )
        # The checkpoint is chosen by pretraining J (what a designer knows), not by
        # deployed RMSE.
        best = min(runs, key=lambda r: r.objective)
        histories = [OptimiserHistory(**r.history) for r in runs]
        self.histories[method] = histories
        result = results.PretrainResult(
            best_objective=best.objective,
            evaluations=sum(r.evaluations for r in runs),
            seconds=time.perf_counter() - t,
            objective_per_seed=[r.objective for r in runs],
            evaluations_per_seed=[r.evaluations for r in runs],
            backward_passes_per_seed=[r.backward_passes for r in runs],
            budget_per_seed=budget,
            seeds=seeds,
            best_seed=best.seed,
            history_per_seed=histories,
        )
        self.metrics.pretrain[method] = result
        name = controller_name(method)
        population = exp.problem.network(torch.stack([r.x for r in runs]))
        on_these = [e for e in self.entries if e.network == "pretrained" and e.method == method]
        self.deploy(name, exp.controller(name, population), len(seeds), seeds)
        for entry in on_these:  # the ablation: the same networks, X = 0
            self.deploy(entry.name, exp.controller(entry.name, population), len(seeds), seeds)
        metadata = {"method": method, "seed": best.seed, "objective": best.objective}
        network = best.network(exp.problem)
        self.networks[method] = (population, network, seeds)
        if not math.isfinite(best.objective):  # every candidate diverged: no network to keep
            print(
                f"error: pretrain {method}: best J = {best.objective} (no candidate stayed "
                f"finite); rbf_{name}.pt not written",
                file=sys.stderr,
            )
        else:
            result.checkpoint = self.save(name, exp.controller(name, network), "rbf", metadata)
            for entry in on_these:
                self.save(entry.name, exp.controller(entry.name, network), "rbf", metadata)
        self.metrics.timings[method] = time.perf_counter() - t
        return result

    def tune(self) -> dict[str, TuneResult]:
        """Each controller of ``tune.controllers`` tuned by ``tune.method`` at its budget
        (:mod:`arnac_torch.pipeline.tune`), deployed as ``<name>_tuned`` on the same networks
        and seeds as its default, and saved."""
        t = time.perf_counter()
        self.metrics.tune = {}
        for name in self.config.tune.controllers:
            self.metrics.tune[name] = self.tune_one(name)
        self.metrics.timings["tune"] = time.perf_counter() - t
        return self.metrics.tune

    def tune_one(self, name: str) -> TuneResult:
        exp, config, tb = self.exp, self.config, self.tb
        tc = config.tune
        seeds = [config.seed + TUNE_SEED_OFFSET + i for i in range(tc.seeds)]
        start = time.perf_counter()
        entry = exp.entry(name)
        source = entry.method if entry.network == "pretrained" else entry.network
        deployed, kept, net_seeds = self.networks.get(source, (None, None, None))
        problem = exp.tune_problem(
            name, deployed, kept.to_vector().detach() if kept is not None else None
        )
        budget = tc.budgets.get(name, tc.evaluations)
        logs = [
            tb.pretrain_callback(name, i, stage="tune") if tb else None for i in range(len(seeds))
        ]
        with self.progress.bar(budget * len(seeds), f"tune {name}", "eval") as bar:
            runs = tune(
                problem,
                tc.method,
                seeds=seeds,
                evaluations=budget,
                callbacks=optimiser_callbacks(bar, logs, budget),
                **tc.options.get(tc.method, {}),
            )
        best = min(runs, key=lambda r: r.objective)
        space = problem.space
        gains = space.point(best.x)
        result = TuneResult(
            method=tc.method,
            budget_per_seed=budget,
            seeds=seeds,
            evaluations_per_seed=[r.evaluations for r in runs],
            objective_per_seed=[r.objective for r in runs],
            default_objective=best.default_objective,
            kept_default_per_seed=[r.kept_default for r in runs],
            best_seed=best.seed,
            best_objective=best.objective,
            gains=space.plain(best.x),
            default_gains=space.plain(torch.zeros(space.dimension, dtype=torch.float64)),
            box={n: list(f) for n, f in zip(space.names, space.factors, strict=True)},
            on_edge=space.on_edge(best.x[: space.dimension]),
            torque_limits=problem.rollout.torque_limit,
            torque_rms_weight=tc.torque_rms_weight,
            horizon=problem.rollout.T,
            joint=problem.network is not None,
            history_per_seed=[OptimiserHistory(**r.history) for r in runs],
            seconds=math.nan,
        )
        tuned = tuned_name(name)
        if not math.isfinite(best.objective):
            print(
                f"error: tune {name}: every candidate diverged (best J = inf); {tuned} is not "
                "deployed",
                file=sys.stderr,
            )
            result.seconds = time.perf_counter() - start
            return result
        batch, run_seeds = 1, None
        if problem.network is not None:  # joint: the tuned molecule is the network
            kept = deployed = exp.problem.network(best.x[space.dimension :])
        elif deployed is not None:
            batch, run_seeds = deployed.population or 1, net_seeds
        self.deploy(tuned, entry.build(gains, exp.robot, deployed), batch, run_seeds)
        metadata = {
            "tuned_from": name,
            "method": tc.method,
            "seed": best.seed,
            "objective": best.objective,
            "gains": result.gains,
        }
        prefix = "ctrl" if entry.network is None else "rbf"
        result.checkpoint = self.save(tuned, entry.build(gains, exp.robot, kept), prefix, metadata)
        result.seconds = time.perf_counter() - start
        return result

    def planned_rows(self) -> list[str]:
        """The rows the stages will deploy, in their order."""
        config, entries = self.config, self.entries
        names = [e.name for e in entries if e.network is None]
        names += [e.name for e in entries if e.network == "random"]
        for method in config.pretrain.methods:
            names.append(controller_name(method))
            names += [e.name for e in entries if e.network == "pretrained" and e.method == method]
        names += [tuned_name(name) for name in config.tune.controllers]
        return list(dict.fromkeys(names))

    def close(self) -> None:
        """After a failure or Ctrl-C: stop drawing, keep what was logged."""
        if self.early is not None:
            self.early.close()
        if self.tb is not None:
            self.tb.close()


def run(config: Config, run_dir: Path, *, quiet: bool = False) -> RunMetrics:
    """Run the experiment into an existing, empty ``run_dir`` and return its metrics: the
    stages baselines → pretrain (each method) → tune → write."""
    stages = TrainingRun(config, run_dir, quiet=quiet)
    st = stages.exp.stiffness
    if st.substeps > 1:
        print(
            f"plant: joint {st.joint} damps at {st.rate:.3g} 1/s; {st.integrator} with "
            f"{st.substeps} substeps of {st.dt / st.substeps * 1e3:.3g} ms per control period",
            file=sys.stderr,
        )
    try:
        t0 = time.perf_counter()
        if stages.tb:  # TensorBoard colours runs by creation: the controllers' come first
            stages.tb.reserve(stages.planned_rows())
        stages.baselines()
        stages.start_figures()
        for method in config.pretrain.methods:
            stages.pretrain(method)
        if config.tune.controllers:
            stages.tune()
        write_run(stages, t0)
        return stages.metrics
    except BaseException:
        stages.close()
        raise


def write_run(stages: TrainingRun, t0: float) -> None:
    """The last stage: metrics.json first (a failure in the figures must not lose the
    numbers), then the figures, results.md and the TensorBoard summary, then metrics.json
    again with the outputs' and the total time."""
    metrics, run_dir = stages.metrics, stages.run_dir
    atomic_write_text(run_dir / "metrics.json", metrics.to_json())
    write_outputs(
        stages.config,
        stages.exp,
        run_dir,
        metrics,
        stages.rollouts,
        stages.histories,
        stages.tb,
        stages.early,
    )
    metrics.timings["total"] = time.perf_counter() - t0
    atomic_write_text(run_dir / "metrics.json", metrics.to_json())


def write_outputs(
    config: Config,
    exp: Experiment,
    run_dir: Path,
    metrics: RunMetrics,
    rollouts: dict[str, Rollout],
    histories: dict[str, list],
    tb: TensorBoardLog | None,
    early: FigureJob | None = None,
) -> None:
    """The figures, results.md and the TensorBoard summary (what ``train`` and ``evaluate``
    write after their rollouts; metrics.json is the caller's). ``early``: figures started
    before (:func:`~arnac_torch.report.figures.start_figures`), waited for here; the others
    are drawn here."""
    t = time.perf_counter()
    timings = metrics.timings
    # the reports read what metrics.json holds (inf as null), as a later reader of the file does
    metrics = RunMetrics.from_dict(metrics.to_dict())
    if config.output.figures:
        from ..report.figures import make_figures  # imported lazily: matplotlib

        drawn = early.keys if early else ()
        figures = make_figures(
            rollouts, run_dir, skip=drawn, **figure_arguments(exp, metrics, histories)
        )
        figures = {**(early.result() if early else {}), **figures}
        if tb:
            tb.figures(figures)
    text = results_markdown(metrics, run_dir.name)
    atomic_write_text(run_dir / "results.md", text)
    if tb:
        tb.text("results", text)
        final = {
            f"rmse_{k}_joint{j + 1}": v.rmse[j]
            for k, v in metrics.controllers.items()
            if v.rmse
            for j in range(len(v.rmse))
        }
        final.update(margin_scalars(metrics))
        hparams = {
            "seed": config.seed,
            "T": config.sim.T,
            "dt": config.sim.dt,
            "hidden": config.network.hidden,
            "robot": exp.robot.name,
            "methods": ",".join(config.pretrain.methods),
            "evaluations": config.pretrain.evaluations,
        }
        tb.hparams(hparams, final)
        tb.close()
    timings["outputs"] = time.perf_counter() - t


def margin_scalars(metrics: RunMetrics) -> dict[str, float | None]:
    """Each controller's delay margin (periods; None: fails at 0) and failure rate, for
    TensorBoard's summary table."""
    out: dict[str, float | None] = {}
    for name, row in metrics.controllers.items():
        if row.margins is None:
            continue
        out[f"delay_margin_{name}"] = row.margins.delay.periods
        if row.margins.failure is not None:
            out[f"failure_rate_{name}"] = row.margins.failure.rate
    return out


def figure_arguments(exp: Experiment, metrics: RunMetrics, histories: dict) -> dict[str, Any]:
    """What :func:`~arnac_torch.report.make_figures` needs of a run besides its rollouts."""
    sc = exp.config.scenario
    return dict(
        pretrain_history=histories,
        rmse_table=metrics.controllers,
        event_times=tuple(t for t in (sc.payload_time, sc.disturbance_time) if t is not None),
        end_positions=lambda q: exp.robot.end_pose(q)[..., :3, 3],
        seeds={k: v.seeds for k, v in metrics.controllers.items() if v.seeds is not None},
        saved_seed={controller_name(m): p.best_seed for m, p in metrics.pretrain.items()},
        joint_names=list(exp.robot.joint_names),
    )


OUTPUT_PATTERNS = (
    "config.yaml",
    "metrics.json",
    "results.md",
    "rbf_*.pt",
    "ctrl_*.pt",
    "events.out.tfevents.*",
    INCOMPLETE_MARKER,
)


def remove_outputs(run_dir: Path) -> None:
    """Before ``--overwrite``: remove an earlier run's outputs (only files this tool writes), so
    that no stale checkpoint or figure survives into the new run."""
    if not run_dir.is_dir():
        return
    for pattern in OUTPUT_PATTERNS:
        for path in run_dir.glob(pattern):
            path.unlink()
    for folder in ("figures", "hparams", "tb"):
        if (run_dir / folder).is_dir():
            shutil.rmtree(run_dir / folder)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m arnac_torch.train",
        description="Run the ARNAC experiment: CTC, PD, NNBC and the RBF adaptive controller "
        "with initial networks from each pretraining method (ACROA -> ARNAC, gradient, CMA-ES, "
        "...) on the paper's two-link arm or a URDF robot, with TensorBoard logs, figures, an "
        "RMSE table and reusable RBF checkpoints.",
        epilog="example: python -m arnac_torch.train --config configs/quick.yaml "
        "--set pretrain.seeds=1 sim.T=5 --out runs/try",
    )
    parser.add_argument("--config", required=True, help="YAML config (see configs/)")
    add_run_arguments(parser, "--set sim.T=2 pretrain.seeds=1")
    return parser.parse_args(argv)


def add_run_arguments(parser: argparse.ArgumentParser, set_example: str) -> None:
    """The options every command that writes a run directory takes (train, evaluate):
    --out, --seed, --device, --set, --overwrite, --quiet."""
    parser.add_argument("--out", help="run directory (default runs/<config-name>-<timestamp>)")
    parser.add_argument("--seed", type=int, help="base seed (overrides the config's seed)")
    parser.add_argument("--device", help="cpu, cuda or cuda:N (overrides the config)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="extend",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help=f"override config values, e.g. {set_example} (repeatable)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="allow writing into an existing --out directory (replacing its files)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def resolve(args: argparse.Namespace) -> tuple[Config, Path]:
    """Config and run directory from the command line; raises ConfigError for bad input."""
    overrides = list(args.overrides)
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    if args.device is not None:
        overrides.append(f"device={args.device}")
    config = load(args.config, overrides)
    if config.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device {config.device!r} requested but CUDA is not available here")
    if args.out:
        run_dir = Path(args.out)
        if run_dir.exists() and not run_dir.is_dir():
            raise ConfigError(f"--out {run_dir} is a file, not a directory")
        if run_dir.exists() and not args.overwrite:
            raise ConfigError(
                f"run directory {run_dir} already exists; pass --overwrite to reuse it"
            )
    else:
        run_dir = new_run_dir(config.name)
    return config, run_dir


def execute(
    args: argparse.Namespace, job, check=None
) -> tuple[int, Path | None, RunMetrics | None]:
    """The command-line frame of ``train`` and ``evaluate``: the config and run directory from
    ``args`` (and ``check(config)``, which may raise ConfigError) before anything is written,
    then ``job(config, run_dir, quiet=...)`` inside the INCOMPLETE marker. Returns (exit code,
    run directory, metrics)."""
    try:
        config, run_dir = resolve(args)
        if check is not None:
            check(config)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE, None, None
    if args.overwrite:
        remove_outputs(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    marker = run_dir / INCOMPLETE_MARKER
    previous_sigterm = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        marker.write_text("run in progress\n")
        config_text = yaml.safe_dump(config.to_dict(), sort_keys=False)
        atomic_write_text(run_dir / "config.yaml", config_text)
        metrics = job(config, run_dir, quiet=args.quiet)
    except KeyboardInterrupt:
        marker.write_text("interrupted: this run directory is incomplete\n")
        print(f"\ninterrupted; {run_dir} is marked incomplete", file=sys.stderr)
        return EXIT_INTERRUPTED, run_dir, None
    except ValueError as exc:  # bad settings only the running experiment can detect
        marker.write_text(f"failed: {exc}\n")
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE, run_dir, None
    except BaseException as exc:  # a bug: keep the traceback, but never leave the dir unmarked
        marker.write_text(f"failed: {type(exc).__name__}: {exc}\n")
        raise
    finally:
        signal.signal(signal.SIGTERM, previous_sigterm)
    marker.unlink()
    return 0, run_dir, metrics


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    code, run_dir, metrics = execute(args, run)
    if code:
        return code
    print(summary_table(metrics))
    for method, p in metrics.pretrain.items():
        best = math.inf if p.best_objective is None else p.best_objective
        print(
            f"pretrain {method}: best J = {best:.4e}, {p.evaluations} evaluations, "
            f"{p.seconds:.1f} s"
        )
    print(f"total {metrics.timings['total']:.1f} s; results in {run_dir}")
    return 0
