"""The main job: ``python -m arnac_torch.train --config configs/paper.yaml``.

In order: the baselines (ctc, pd, nnbc over several seeds), ACROA pretraining → arnac, gradient
pretraining → grad, all deployed on the full scenario, then the run directory of SPEC §7.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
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
from .config import Config, ConfigError
from .experiment import OPTIMISER_SEED_OFFSET, Experiment, load
from .pretrain import pretrain
from .rundir import new_run_dir
from .tune import TUNE_SEED_OFFSET, tune

if TYPE_CHECKING:
    from ..report.figures import FigureJob

INCOMPLETE_MARKER = "INCOMPLETE"
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def controller_metrics(rollout: Rollout, seeds: list[int] | None = None) -> dict[str, Any]:
    """RMSE per joint; for several seeds the mean ± std over the seeds that did not diverge."""
    finite = ~rollout.diverged
    diverged_at = [None if math.isinf(t) else round(t, 6) for t in rollout.diverged_at.tolist()]
    entry: dict[str, Any] = {"diverged_at": diverged_at}
    ok = rollout.rmse[finite]
    entry["rmse"] = ok.mean(0).tolist() if len(ok) else None
    if seeds is not None:
        entry["seeds"] = seeds
        std = sample_std(ok.double().cpu().numpy())
        entry["rmse_std"] = None if std is None else std.tolist()
        entry["rmse_per_seed"] = [
            r if f else None for r, f in zip(rollout.rmse.tolist(), finite.tolist(), strict=True)
        ]
    return entry


def closed_loop_rates(exp: Experiment) -> dict[str, float]:
    """Per linear feedback (PD's K_p, K_d; CTC's and the adaptive law's linear parts) the
    fastest |eigenvalue| of the linearised closed loop at the middle of the ranges, 1/s: what
    the controller, sampled every dt, has to keep up with (substeps do not help there)."""
    rates = {}
    for name in ("ctc", "pd", "linear"):
        part = exp.linear_part(name)
        gains = (torch.tensor(x, dtype=torch.float64) for x in (part.stiffness, part.damping))
        rates[name] = closed_loop_rate(exp.robot, *gains)
    return rates


def other_engines(config: Config) -> list[str]:
    """The engines of ``plant.compare`` besides ``plant.engine``."""
    return [e for e in config.plant.compare if e != config.plant.engine]


def deploy_entry(
    exp: Experiment, controller, batch: int, seeds=None, bar=None, engine: str | None = None
) -> tuple[Rollout, dict[str, Any]]:
    """Deploy ``controller`` on the config's plant (or ``engine``) and its metrics.json entry:
    RMSE (:func:`controller_metrics`), ``plant``, ``saturation``, ``peak_torque`` (and
    ``joint_limit_exit`` with ``plant.joint_limits``)."""
    plant = exp.config.plant
    rollout = exp.deploy(controller, batch, progress=bar.update if bar else None, engine=engine)
    spec = exp.deploy_spec(engine)
    entry = controller_metrics(rollout, seeds)
    entry["plant"] = describe(spec, plant, engine)
    entry.update(limit_metrics(rollout, spec, plant.joint_limits))
    return rollout, entry


def deploy_row(
    exp: Experiment, name: str, controller, batch: int, seeds, bar, metrics: dict[str, Any]
) -> Rollout:
    """Deploy ``controller`` as row ``name`` of ``metrics`` (train and evaluate): on the
    config's plant (its rollout is returned) and on every engine of ``plant.compare``."""
    rollout, metrics["controllers"][name] = deploy_entry(exp, controller, batch, seeds, bar)
    for other in other_engines(exp.config):
        metrics["compare"][other][name] = deploy_entry(exp, controller, batch, seeds, None, other)[
            1
        ]
    return rollout


def json_safe(value: Any) -> Any:
    """Non-finite floats (a diverged J or RMSE) as null: JSON has no inf, and readers of
    metrics.json find the divergence in ``diverged_at``."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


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


def optimiser_callbacks(bar, logs: list) -> list:
    """One callback per seed of a lockstep optimiser run: its TensorBoard log (or None) and the
    shared progress bar, advanced by the rows each seed evaluated."""
    done = [0] * len(logs)

    def report(run_index: int, status: dict) -> None:
        if logs[run_index]:
            logs[run_index](status)
        if bar is not None:
            bar.update(status["evaluations"] - done[run_index])
        done[run_index] = status["evaluations"]

    return [lambda status, i=i: report(i, status) for i in range(len(logs))]


def run_metrics(config: Config, exp: Experiment) -> dict[str, Any]:
    """The head of a run's metrics.json (train and evaluate): empty controllers, pretrain and
    timings, the robot and the scenario."""
    return {
        "controllers": {},
        "pretrain": {},
        "timings": {},
        "robot": {
            "name": exp.robot.name,
            "urdf": config.robot.urdf,
            "end_link": exp.robot.end_link,
            "dof": exp.robot.dof,
            "joint_names": list(exp.robot.joint_names),
        },
        "scenario": dataclasses.asdict(config.scenario),
    }


def run(config: Config, run_dir: Path, *, quiet: bool = False) -> dict[str, Any]:
    """Run the experiment into an existing, empty ``run_dir`` and return ``metrics``."""
    exp = Experiment(config)
    progress = Progress(quiet)
    steps = round(config.sim.T / config.sim.dt) + 1
    tb = TensorBoardLog(run_dir, config.output.log_every) if config.output.tensorboard else None
    early = None  # the figures drawn while the run goes on (FigureJob)
    try:
        rollouts: dict[str, Rollout] = {}
        metrics = run_metrics(config, exp)
        metrics["stiffness"] = {
            **exp.stiffness.as_dict(),
            "closed_loop_rate": closed_loop_rates(exp),
        }
        if exp.stiffness.substeps > 1:
            st = exp.stiffness
            print(
                f"plant: joint {st.joint} damps at {st.rate:.3g} 1/s; {st.integrator} with "
                f"{st.substeps} substeps of {st.dt / st.substeps * 1e3:.3g} ms per control period",
                file=sys.stderr,
            )
        if other_engines(config):
            metrics["compare"] = {e: {} for e in other_engines(config)}
        timings = metrics["timings"]
        histories: dict[str, list[float]] = {}

        def deploy(name: str, controller: Controller, batch: int, seeds=None) -> None:
            with progress.bar(steps, f"simulate {name}", "step") as bar:
                rollout = rollouts[name] = deploy_row(
                    exp, name, controller, batch, seeds, bar, metrics
                )
            part = exp.linear_part(name, controller=controller)
            metrics["controllers"][name]["linear_part"] = part._asdict()
            warning = divergence_message(name, rollout.diverged_at.tolist())
            if warning:
                print(f"warning: {warning}", file=sys.stderr)
            if tb:
                tb.rollout(name, rollout)

        def save(name: str, controller: Controller, prefix: str, metadata: dict) -> None:
            """The deployed controller as a checkpoint that load_controller rebuilds."""
            save_controller(
                run_dir / f"{prefix}_{name}.pt",
                controller,
                name=name,
                dt=config.sim.dt,
                robot=exp.robot,
                dtype=exp.dtype,
                metadata={**metadata, "config": config.to_dict()},
                plant=DeployedPlant.of(exp.deploy_spec()),
            )

        t0 = time.perf_counter()
        base = config.baselines
        entries = [exp.entry(name) for name in base.controllers]
        for entry in entries:  # memory-less and user controllers: one robot
            if entry.network is None:
                controller = exp.controller(entry.name)
                deploy(entry.name, controller, 1)
                save(entry.name, exp.controller(entry.name), "ctrl", {})
        seeds = [config.seed + i for i in range(base.nnbc_seeds)]
        # drawn once: nnbc_frozen is the very networks of nnbc, X = 0 (and tuning keeps them)
        random_networks = exp.random_networks(seeds)
        #: per network source: (the deployed population, the network a checkpoint keeps, seeds)
        networks = {"random": (random_networks, random_networks, seeds)}
        for entry in entries:
            if entry.network == "random":
                deploy(entry.name, exp.controller(entry.name, random_networks), len(seeds), seeds)
                # the population of networks, one per seed: load_controller gives all of them
                save(
                    entry.name, exp.controller(entry.name, random_networks), "rbf", {"seeds": seeds}
                )
        timings["baselines"] = time.perf_counter() - t0
        # The baselines' own figures, drawn in a forked process on the other core while the
        # pretraining runs (it is single-threaded); the rest at the end, in write_outputs. Should
        # the run fail meanwhile, the figures not started are dropped (the except below).
        if config.output.figures and (config.pretrain.methods or config.tune.controllers):
            from ..report.figures import controller_figures, start_figures  # matplotlib: lazily

            early = start_figures(
                dict(rollouts),
                run_dir,
                processes=1,
                keys=[key for name in rollouts for key in controller_figures(name)],
                **figure_arguments(exp, metrics, histories),
            )

        pc = config.pretrain
        seeds = [config.seed + OPTIMISER_SEED_OFFSET + i for i in range(pc.seeds)]
        for method in pc.methods:
            t = time.perf_counter()
            budget = pc.budgets.get(method, pc.evaluations)
            logs = [tb.pretrain_callback(method, i) if tb else None for i in range(len(seeds))]
            with progress.bar(budget * len(seeds), f"pretrain {method}", "eval") as bar:
                results = pretrain(
                    exp.problem,
                    method,
                    seeds=seeds,
                    evaluations=budget,
                    callbacks=optimiser_callbacks(bar, logs),
                    **pc.options.get(method, {}),
                )
            # The checkpoint is chosen by pretraining J (what a designer knows), not by
            # deployed RMSE.
            best = min(results, key=lambda r: r.objective)
            histories[method] = [r.history for r in results]
            metrics["pretrain"][method] = {
                "best_objective": best.objective,
                "evaluations": sum(r.evaluations for r in results),
                "seconds": time.perf_counter() - t,
                "objective_per_seed": [r.objective for r in results],
                "evaluations_per_seed": [r.evaluations for r in results],
                "backward_passes_per_seed": [r.backward_passes for r in results],
                "budget_per_seed": budget,
                "seeds": seeds,
                "best_seed": best.seed,
                "history_per_seed": [r.history for r in results],
            }
            name = controller_name(method)
            population = exp.problem.network(torch.stack([r.x for r in results]))
            deploy(name, exp.controller(name, population), len(seeds), seeds)
            for entry in entries:  # the ablation: the same networks, X = 0
                if entry.network == "pretrained" and entry.method == method:
                    deploy(entry.name, exp.controller(entry.name, population), len(seeds), seeds)
            metadata = {"method": method, "seed": best.seed, "objective": best.objective}
            network = best.network(exp.problem)
            networks[method] = (population, network, seeds)
            finite = math.isfinite(best.objective)
            metrics["pretrain"][method]["checkpoint"] = f"rbf_{name}.pt" if finite else None
            if not finite:  # every candidate diverged: there is no network to keep
                print(
                    f"error: pretrain {method}: best J = {best.objective} (no candidate stayed "
                    f"finite); rbf_{name}.pt not written",
                    file=sys.stderr,
                )
            else:
                save(name, exp.controller(name, network), "rbf", metadata)
                for entry in entries:
                    if entry.network == "pretrained" and entry.method == method:
                        save(entry.name, exp.controller(entry.name, network), "rbf", metadata)
            timings[method] = time.perf_counter() - t

        if config.tune.controllers:
            t = time.perf_counter()
            metrics["tune"] = tune_controllers(exp, networks, deploy, save, progress, tb)
            timings["tune"] = time.perf_counter() - t

        # the numbers first: a failure in the figures must not lose them
        atomic_write_text(run_dir / "metrics.json", json.dumps(json_safe(metrics), indent=2) + "\n")
        write_outputs(config, exp, run_dir, metrics, rollouts, histories, tb, early)
        timings["total"] = time.perf_counter() - t0
        atomic_write_text(
            run_dir / "metrics.json",
            json.dumps(json_safe(metrics), indent=2, allow_nan=False) + "\n",
        )
        return metrics
    except BaseException:  # a failure or Ctrl-C: stop drawing, keep what was logged
        if early is not None:
            early.close()
        if tb is not None:
            tb.close()
        raise


def tune_controllers(exp: Experiment, networks: dict, deploy, save, progress, tb) -> dict:
    """The ``tune`` stage: each controller of ``tune.controllers`` tuned by ``tune.method`` at
    its budget (:mod:`arnac_torch.pipeline.tune`), deployed as ``<name>_tuned`` on the same networks
    and seeds as its default, and saved; returns metrics.json's ``tune`` section."""
    config = exp.config
    tc = config.tune
    seeds = [config.seed + TUNE_SEED_OFFSET + i for i in range(tc.seeds)]
    out: dict[str, Any] = {}
    for name in tc.controllers:
        start = time.perf_counter()
        entry = exp.entry(name)
        source = entry.method if entry.network == "pretrained" else entry.network
        deployed, kept, net_seeds = networks.get(source, (None, None, None))
        problem = exp.tune_problem(
            name, deployed, kept.to_vector().detach() if kept is not None else None
        )
        budget = tc.budgets.get(name, tc.evaluations)
        logs = [
            tb.pretrain_callback(name, i, stage="tune") if tb else None for i in range(len(seeds))
        ]
        with progress.bar(budget * len(seeds), f"tune {name}", "eval") as bar:
            results = tune(
                problem,
                tc.method,
                seeds=seeds,
                evaluations=budget,
                callbacks=optimiser_callbacks(bar, logs),
                **tc.options.get(tc.method, {}),
            )
        best = min(results, key=lambda r: r.objective)
        space = problem.space
        gains = space.point(best.x)
        out[name] = {
            "method": tc.method,
            "budget_per_seed": budget,
            "seeds": seeds,
            "evaluations_per_seed": [r.evaluations for r in results],
            "objective_per_seed": [r.objective for r in results],
            "default_objective": best.default_objective,
            "kept_default_per_seed": [r.kept_default for r in results],
            "best_seed": best.seed,
            "best_objective": best.objective,
            "gains": space.plain(best.x),
            "default_gains": space.plain(torch.zeros(space.dimension, dtype=torch.float64)),
            "box": {n: list(f) for n, f in zip(space.names, space.factors, strict=True)},
            "on_edge": space.on_edge(best.x[: space.dimension]),
            "torque_limits": problem.rollout.torque_limit,
            "torque_rms_weight": tc.torque_rms_weight,
            "horizon": problem.rollout.T,
            "joint": problem.network is not None,
            "history_per_seed": [r.history for r in results],
        }
        tuned = tuned_name(name)
        if not math.isfinite(best.objective):
            print(
                f"error: tune {name}: every candidate diverged (best J = inf); {tuned} is not "
                "deployed",
                file=sys.stderr,
            )
            out[name]["seconds"] = time.perf_counter() - start
            continue
        batch, run_seeds = 1, None
        if problem.network is not None:  # joint: the tuned molecule is the network
            kept = deployed = exp.problem.network(best.x[space.dimension :])
        elif deployed is not None:
            batch, run_seeds = deployed.population or 1, net_seeds
        deploy(tuned, entry.build(gains, exp.robot, deployed), batch, run_seeds)
        metadata = {
            "tuned_from": name,
            "method": tc.method,
            "seed": best.seed,
            "objective": best.objective,
            "gains": out[name]["gains"],
        }
        prefix = "ctrl" if entry.network is None else "rbf"
        save(tuned, entry.build(gains, exp.robot, kept), prefix, metadata)
        out[name]["checkpoint"] = f"{prefix}_{tuned}.pt"
        out[name]["seconds"] = time.perf_counter() - start
    return out


def write_outputs(
    config: Config,
    exp: Experiment,
    run_dir: Path,
    metrics: dict[str, Any],
    rollouts: dict[str, Rollout],
    histories: dict[str, list[float]],
    tb: TensorBoardLog | None,
    early: FigureJob | None = None,
) -> None:
    """sim/versions into ``metrics``, the figures, results.md and the TensorBoard summary
    (what ``train`` and ``evaluate`` write after their rollouts; metrics.json is the caller's).
    ``early``: figures started before (:func:`~arnac_torch.report.figures.start_figures`),
    waited for here; the others are drawn here."""
    t = time.perf_counter()
    metrics["sim"] = {
        "T": config.sim.T,
        "dt": config.sim.dt,
        "integrator": config.sim.integrator,
        "dtype": config.dtype,
    }
    metrics["versions"] = {"arnac_torch": __version__, "torch": torch.__version__}
    if config.output.figures:
        from ..report.figures import make_figures  # imported lazily: matplotlib

        drawn = early.keys if early else ()
        figures = make_figures(
            rollouts, run_dir, skip=drawn, **figure_arguments(exp, metrics, histories)
        )
        figures = {**(early.result() if early else {}), **figures}
        if tb:
            tb.figures(figures)
    results = results_markdown(metrics, run_dir.name)
    atomic_write_text(run_dir / "results.md", results)
    if tb:
        tb.text("results", results)
    if tb:
        final = {
            f"rmse_{k}_joint{j + 1}": v["rmse"][j]
            for k, v in metrics["controllers"].items()
            if v["rmse"]
            for j in range(len(v["rmse"]))
        }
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
    metrics["timings"]["outputs"] = time.perf_counter() - t


def figure_arguments(exp: Experiment, metrics: dict, histories: dict) -> dict[str, Any]:
    """What :func:`~arnac_torch.report.make_figures` needs of a run besides its rollouts."""
    sc = exp.config.scenario
    return dict(
        pretrain_history=histories,
        rmse_table=metrics["controllers"],
        event_times=tuple(t for t in (sc.payload_time, sc.disturbance_time) if t is not None),
        end_positions=lambda q: exp.robot.end_pose(q)[..., :3, 3],
        seeds={k: v["seeds"] for k, v in metrics["controllers"].items() if "seeds" in v},
        saved_seed={controller_name(m): p["best_seed"] for m, p in metrics["pretrain"].items()},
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


def execute(args: argparse.Namespace, job, check=None) -> tuple[int, Path | None, dict | None]:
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
    for method, p in metrics["pretrain"].items():
        print(
            f"pretrain {method}: best J = {p['best_objective']:.4e}, "
            f"{p['evaluations']} evaluations, {p['seconds']:.1f} s"
        )
    print(f"total {metrics['timings']['total']:.1f} s; results in {run_dir}")
    return 0

