"""What a run shows people: TensorBoard scalars, the RMSE table, the stdout summary.

Everything here consumes finished results (rollouts, metrics dictionaries, optimiser status
dicts); nothing is called from inside the simulation loop.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from .simulation import Rollout

CONTROLLER_TITLES = {
    "ctc": "CTC (eq. 32)",
    "pd": "PD (eq. 34)",
    "nnbc": "NNBC (random init)",
    "arnac": "ARNAC (ACROA init)",
    "grad": "grad (gradient init)",
}


class TensorBoardLog:
    """Thin wrapper over ``torch.utils.tensorboard.SummaryWriter`` with the run's tag scheme."""

    def __init__(self, log_dir: Path, every: int = 10) -> None:
        from torch.utils.tensorboard import SummaryWriter  # imported lazily: slow import

        self.writer = SummaryWriter(log_dir=str(log_dir))
        self.every = every

    def rollout(self, name: str, rollout: Rollout) -> None:
        """``rmse/<name>/joint<i>`` (batch mean), ``tracking_error``/``torque`` of element 0."""
        running = rollout.running_rmse()[:, :: self.every].mean(0).numpy()
        error = rollout.error[0, :: self.every].numpy()
        torque = rollout.tau[0, :: self.every].numpy()
        steps = np.arange(0, rollout.times.numel(), self.every)
        for row, step in enumerate(steps):
            for joint in range(2):
                tag = f"{name}/joint{joint + 1}"
                self.writer.add_scalar(f"rmse/{tag}", running[row, joint], int(step))
                self.writer.add_scalar(f"tracking_error/{tag}", error[row, joint], int(step))
                self.writer.add_scalar(f"torque/{tag}", torque[row, joint], int(step))

    def pretrain_callback(self, method: str, seed_index: int):
        """An optimiser callback logging ``pretrain/<method>/best_objective`` (+ median)."""
        prefix = f"pretrain/{method}" if seed_index == 0 else f"pretrain/{method}_run{seed_index}"

        def log(status: dict[str, Any]) -> None:
            step = int(status["iteration"])
            self.writer.add_scalar(f"{prefix}/best_objective", status["best_objective"], step)
            if method == "acroa" and "median_objective" in status:
                median = status["median_objective"]
                if math.isfinite(median):
                    self.writer.add_scalar(f"{prefix}/median_objective", median, step)

        return log

    def figures(self, paths: dict[str, Path]) -> None:
        from PIL import Image

        for key, path in paths.items():
            with Image.open(path) as image:
                array = np.asarray(image.convert("RGB"))
            self.writer.add_image(f"figures/{key}", array, dataformats="HWC")

    def hparams(self, hparams: dict[str, Any], final: dict[str, float]) -> None:
        clean = {k: v for k, v in hparams.items() if isinstance(v, (int, float, str, bool))}
        metrics = {f"hparam/{k}": v for k, v in final.items() if v is not None}
        self.writer.add_hparams(clean, metrics, run_name="hparams")

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()


def _fmt(mean: float | None, std: float | None = None) -> str:
    if mean is None:
        return "—"
    return f"{mean:.5f} ± {std:.5f}" if std is not None else f"{mean:.5f}"


def rmse_rows(metrics: dict[str, Any]) -> list[tuple[str, str, str, str]]:
    """(controller, joint 1, joint 2, note) for every controller in ``metrics``."""
    rows = []
    for name, entry in metrics["controllers"].items():
        rmse, std = entry.get("rmse"), entry.get("rmse_std")
        cells = [_fmt(rmse[j] if rmse else None, std[j] if std else None) for j in range(2)]
        seeds = entry.get("seeds")
        note = f"mean ± std over {len(seeds)} seeds" if seeds and len(seeds) > 1 else ""
        diverged = [t for t in entry.get("diverged_at", []) if t is not None]
        if diverged:
            note += f"; {len(diverged)} diverged (first at t = {min(diverged):.3f} s)"
        rows.append((CONTROLLER_TITLES.get(name, name), *cells, note.strip("; ")))
    return rows


def describe_scenario(scenario: dict[str, Any], horizon: float) -> str:
    """One line on the perturbations that actually act within ``horizon``."""
    parts = ["friction from 0 s" if scenario.get("friction", True) else "no friction"]
    t_mass, t_dist = scenario.get("mass_change_time"), scenario.get("disturbance_time")
    if t_mass is not None and t_mass < horizon:  # an event at T never starts a step
        parts.append(f"m2 → {scenario.get('m2_after')} kg at {t_mass} s")
    else:
        parts.append("no mass change")
    parts.append(
        f"disturbance from {t_dist} s"
        if t_dist is not None and t_dist < horizon
        else "no disturbance"
    )
    return ", ".join(parts)


def results_markdown(metrics: dict[str, Any], run_name: str) -> str:
    """The paper's Table 2 (which prints no numbers) plus the pretraining comparison."""
    sim = metrics["sim"]
    lines = [
        f"# Results — {run_name}",
        "",
        f"Full scenario: T = {sim['T']} s, dt = {sim['dt']} s, {sim['integrator']}, "
        f"{sim['dtype']}; {describe_scenario(metrics.get('scenario', {}), sim['T'])}.",
        "",
        "## RMSE (eq. 31, rad) — the paper's Table 2",
        "",
        "| controller | joint 1 | joint 2 | note |",
        "|---|---|---|---|",
    ]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rmse_rows(metrics)]
    if metrics.get("pretrain"):
        lines += [
            "",
            "## Pretraining (design model, SPEC §4)",
            "",
            "| method | best J | J over seeds | objective evaluations | wall seconds |",
            "|---|---|---|---|---|",
        ]
        for method, p in metrics["pretrain"].items():
            per_seed = ", ".join(f"{j:.3e}" for j in p.get("objective_per_seed", []))
            lines.append(
                f"| {method} | {p['best_objective']:.4e} | {per_seed} | {p['evaluations']} "
                f"| {p['seconds']:.1f} |"
            )
    return "\n".join(lines) + "\n"


def summary_table(metrics: dict[str, Any]) -> str:
    rows = [("controller", "RMSE joint 1", "RMSE joint 2", "note"), *rmse_rows(metrics)]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows)
