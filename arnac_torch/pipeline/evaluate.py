"""Evaluate saved controllers without retraining: ``python -m arnac_torch.evaluate``.

    python -m arnac_torch.evaluate --config configs/panda_limits.yaml \\
        --checkpoint runs/panda-<stamp>/rbf_arnac.pt runs/panda-<stamp>/ctrl_ctc.pt \\
        --set plant.engine=mujoco

Every checkpoint (a run's ``rbf_*.pt`` / ``ctrl_*.pt``, or any ``save_controller`` file) is
rebuilt by :func:`~arnac_torch.deploy.checkpoint.load_controller` and deployed on the config's full
scenario and plant (``plant`` section: engine, friction, limits, compare), into a run directory
with the same config.yaml, metrics.json, results.md, figures and TensorBoard logs as ``train``
(the same functions write them). A population checkpoint (``rbf_nnbc.pt``: one network per
seed) runs all its networks. Nothing is trained: the adaptive law adapts online as deployed.
With ``margins.enabled`` the margins are measured as train measures them, e.g. on other
held-out draws (``--set margins.seed=2000``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from .._files import atomic_write_text
from ..deploy.checkpoint import CheckpointError, checkpoint_info, load_controller
from ..report.tables import summary_table
from ..report.tensorboard import TensorBoardLog
from .config import Config, ConfigError
from .experiment import Experiment
from .margins import discretisation_error, margins
from .results import CheckpointSource, RunMetrics
from .train import (
    Progress,
    add_run_arguments,
    controller_result,
    execute,
    new_metrics,
    other_engines,
    write_outputs,
)


def _name(info: dict[str, Any], taken: dict) -> str:
    name = info["controller"]["name"]
    i = 2
    unique = name
    while unique in taken:
        unique, i = f"{name}_{i}", i + 1
    return unique


def run(
    config: Config, run_dir: Path, checkpoints: list[Path], *, quiet: bool = False
) -> RunMetrics:
    """Deploy each checkpoint's controller on ``config``'s scenario and plant into ``run_dir``."""
    exp = Experiment(config)
    progress = Progress(quiet)
    steps = round(config.sim.T / config.sim.dt) + 1
    tb = TensorBoardLog(run_dir, config.output.log_every) if config.output.tensorboard else None
    if tb:  # TensorBoard colours runs by creation: summary first, then each controller's
        tb.reserve()
    metrics = new_metrics(config, exp)
    metrics.checkpoints = {}
    rollouts = {}
    t0 = time.perf_counter()
    for path in checkpoints:
        info = checkpoint_info(path)
        name = _name(info, metrics.controllers)
        controller = load_controller(path, dtype=exp.dtype, device=exp.device)
        population = getattr(getattr(controller, "rbf", None), "population", None)
        meta = info.get("metadata") or {}
        seeds = meta.get("seeds") if population else None
        if seeds is None and "seed" in meta:
            seeds = [meta["seed"]]
        batch = population or 1
        if seeds is not None and len(seeds) != batch:
            seeds = None
        with progress.bar(steps, f"simulate {name}", "step") as bar:
            rollout = exp.deploy(controller, batch, progress=bar.update if bar else None)
        rollouts[name] = rollout
        metrics.controllers[name] = controller_result(exp, rollout, seeds)
        if config.margins.enabled:  # as train measures them, e.g. on other held-out draws
            metrics.controllers[name].margins = margins(exp, controller, batch)
        if config.sim.reference_substeps:  # as train reports it: the same rerun, finer steps
            metrics.controllers[name].discretisation = discretisation_error(
                exp, controller, batch, rollout
            )
        for other in other_engines(config):
            deployed = exp.deploy(controller, batch, engine=other)
            metrics.compare[other][name] = controller_result(exp, deployed, seeds, other)
        metrics.checkpoints[name] = CheckpointSource(path=str(path), dt=info.get("dt"))
        if tb:
            tb.rollout(name, rollout)
    metrics.timings["deploy"] = time.perf_counter() - t0
    write_outputs(config, exp, run_dir, metrics, rollouts, {}, tb)
    metrics.timings["total"] = time.perf_counter() - t0
    atomic_write_text(run_dir / "metrics.json", metrics.to_json())
    return metrics


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m arnac_torch.evaluate",
        description="Deploy saved controllers (rbf_*.pt, ctrl_*.pt) on a config's scenario and "
        "plant (torch or MuJoCo, with torque and joint limits) without retraining.",
        epilog="example: python -m arnac_torch.evaluate --config configs/sim2sim.yaml "
        "--checkpoint runs/paper-<stamp>/rbf_arnac.pt --set plant.engine=mujoco",
    )
    parser.add_argument("--config", required=True, help="YAML config (see configs/)")
    parser.add_argument(
        "--checkpoint",
        dest="checkpoints",
        required=True,
        action="extend",
        nargs="+",
        metavar="PATH",
        help="controller checkpoint(s) to evaluate (repeatable)",
    )
    add_run_arguments(parser, "--set plant.engine=mujoco sim.T=5")
    return parser.parse_args(argv)


def check_checkpoints(paths: list[Path], config: Config) -> None:
    """Every checkpoint loads and fits the config's robot, before anything is written."""
    exp = None
    for path in paths:
        try:
            controller = load_controller(path)
        except (CheckpointError, OSError) as exc:
            raise ConfigError(f"--checkpoint {path}: {exc}") from None
        exp = exp or Experiment(config)
        try:
            controller.check_dof(exp.robot.dof)
        except ValueError as exc:
            raise ConfigError(
                f"--checkpoint {path}: does not fit robot {exp.robot.name!r}: {exc}"
            ) from None


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    paths = [Path(p) for p in args.checkpoints]
    code, run_dir, metrics = execute(
        args,
        lambda config, run_dir, quiet: run(config, run_dir, paths, quiet=quiet),
        lambda config: check_checkpoints(paths, config),
    )
    if code:
        return code
    print(summary_table(metrics))
    print(f"total {metrics.timings['total']:.1f} s; results in {run_dir}")
    return 0
