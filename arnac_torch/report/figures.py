"""The paper's figure set (Figs. 6–15) and summary figures, from finished rollouts, n joints.

Everything here works on recorded data only (:class:`~arnac_torch.sim.simulation.Rollout` objects
with ``q, tau, error [B, S, n]``, ``reference [S, 3, n]``, and plain dicts); nothing is drawn
inside a simulation or training loop. The number of joints n is read from ``rollout.q``; every
per-joint figure has one panel (or one stacked pair of panels) per joint, in a grid of at most
:data:`MAX_COLUMNS` columns. Every panel carries a unique label (a), (b), ...

Figures are :class:`matplotlib.figure.Figure` objects rendered by ``FigureCanvasAgg``: this
module never touches pyplot's global state nor the user's backend (no ``matplotlib.use``), so it
is safe inside an interactive session and on a headless machine alike. Files are written
atomically (a reader never sees half a PNG).

Batched rollouts (e.g. ``nnbc`` over seeds): time histories show one seed — the one whose
checkpoint was saved when ``saved_seed`` names it, else the first seed that did not diverge —
labelled by its seed value when ``seeds`` gives them, with the min–max range over all seeds
shaded where that is meaningful (tracking error, running RMSE). A range too narrow to see is
not drawn; the figure says how narrow it was instead. Samples of a seed after its divergence
time are not drawn.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Collection, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from matplotlib.figure import Figure

from ..pipeline import ablation
from ..pipeline.results import ControllerResult
from ..sim.simulation import Rollout
from . import margins
from ._plot_base import (
    FIGURE_DIR,
    PAPER_EVENT_TIMES,
    EndPositions,
    _check_rollout,
    _events,
    _save,
    _seed_info,
)
from .bars import _ablation_figure, _rmse_bars_figure, _rmse_entries
from .end_effector import _end_effector_figure, _positions
from .pretraining import _curves, _pretrain_figure
from .style import (
    controller_order,
)
from .time_series import _approximation_figure, _torque_rmse_figure, _tracking_figure

#: :func:`make_figures` draws in at most this many forked processes. Agg's rendering holds the
#: GIL, so threads do not help (measured: 3.56 s against 3.53 s); processes do. Most of a figure's
#: time is matplotlib's text layout (constrained layout and ticks: ~0.5 s per figure on 2 cores).
MAX_FIGURE_WORKERS = 4

# --------------------------------------------------------------------------- public


def _figures(
    rollouts: Mapping[str, Rollout],
    *,
    pretrain_history: Mapping[str, Any] | None = None,
    rmse_table: Mapping[str, ControllerResult] | None = None,
    event_times=PAPER_EVENT_TIMES,
    end_positions: EndPositions | None = None,
    seeds: Mapping[str, Sequence[int]] | None = None,
    saved_seed: Mapping[str, int] | None = None,
    joint_names: Sequence[str] | None = None,
) -> list[tuple[str, Callable[[], Figure | None]]]:
    """Validate every argument, then return ``[(key, build)]``: each ``build()`` draws one
    figure, so that a caller can draw (and free) one at a time, or only some."""
    joints = {name: _check_rollout(name, r) for name, r in rollouts.items()}
    if len(set(joints.values())) > 1:
        raise ValueError(f"rollouts have different numbers of joints: {joints}")
    n = next(iter(joints.values())) if joints else None
    if joint_names is not None:
        joint_names = [str(j) for j in joint_names]
        if n is not None and len(joint_names) != n:
            raise ValueError(f"joint_names has {len(joint_names)} entries, the rollouts {n} joints")
    if end_positions is not None:
        if not callable(end_positions):
            raise TypeError("end_positions must be a callable q [..., n] -> [..., 3]")
        for name, rollout in rollouts.items():  # fail before any file is written
            _positions(end_positions, rollout.reference[0, :2, 0], f"{name}.reference[0, :2, 0]")
            break
    infos = {name: _seed_info(name, r, seeds, saved_seed) for name, r in rollouts.items()}
    events = _events(event_times)
    names = controller_order(rollouts)
    entries = _rmse_entries(rollouts, rmse_table, n)
    history = {m: _curves(m, v) for m, v in (pretrain_history or {}).items()}  # validates

    plan: list[tuple[str, Callable[[], Figure | None]]] = []
    for name in names:
        args = (name, rollouts[name], events, infos[name], joint_names)
        row = (rmse_table or {}).get(name)
        limits = row.plant.torque_limits if row is not None else None
        tracking, torque = controller_figures(name)
        plan.append((tracking, lambda args=args: _tracking_figure(*args)))
        plan.append((torque, lambda args=args, limits=limits: _torque_rmse_figure(*args, limits)))
    adaptive = [
        m for m in names if rollouts[m].y_hat is not None and rollouts[m].y_true is not None
    ]
    if adaptive:
        plan.append(
            (
                "approximation_error",
                lambda: _approximation_figure(rollouts, adaptive, events, infos, joint_names),
            )
        )
    if entries:
        plan.append(("rmse_bars", lambda: _rmse_bars_figure(entries, joint_names)))
    if margin_rows := margins.with_margins(rmse_table):
        for key, build in margins.BUILDERS.items():
            plan.append((key, lambda build=build: build(margin_rows)))
    if ablation.is_ablation(entries):
        plan.append(("ablation", lambda: _ablation_figure(entries, joint_names)))
    if any(history.values()):
        plan.append(
            ("pretrain_convergence", lambda: _pretrain_figure(pretrain_history, seeds, saved_seed))
        )
    if names and end_positions is not None:
        plan.append(
            (
                "end_effector_path",
                lambda: _end_effector_figure(rollouts, names, events, infos, end_positions),
            )
        )
    return plan


def controller_figures(name: str) -> tuple[str, str]:
    """The keys of the figures of one controller's rollout alone (tracking, torque and RMSE):
    what can be drawn as soon as that controller has run."""
    return f"{name}_tracking", f"{name}_torque_rmse"


def build_figures(
    rollouts: Mapping[str, Rollout],
    *,
    pretrain_history: Mapping[str, Any] | None = None,
    rmse_table: Mapping[str, ControllerResult] | None = None,
    event_times: Mapping[str, float] | Sequence[float] | None = PAPER_EVENT_TIMES,
    end_positions: EndPositions | None = None,
    seeds: Mapping[str, Sequence[int]] | None = None,
    saved_seed: Mapping[str, int] | None = None,
    joint_names: Sequence[str] | None = None,
    keys: Sequence[str] | None = None,
) -> dict[str, Figure]:
    """The figures of :func:`make_figures` as ``{key: Figure}``, not saved (for notebooks and
    tests); ``keys`` draws only those (a key that does not apply is skipped). The other
    arguments are those of :func:`make_figures`."""
    plan = _figures(
        rollouts,
        pretrain_history=pretrain_history,
        rmse_table=rmse_table,
        event_times=event_times,
        end_positions=end_positions,
        seeds=seeds,
        saved_seed=saved_seed,
        joint_names=joint_names,
    )
    figures = {}
    for key, build in plan:
        if keys is None or key in keys:
            fig = build()
            if fig is not None:
                figures[key] = fig
    return figures


def make_figures(
    rollouts: Mapping[str, Rollout],
    out_dir: str | Path,
    *,
    pretrain_history: Mapping[str, Any] | None = None,
    rmse_table: Mapping[str, ControllerResult] | None = None,
    event_times: Mapping[str, float] | Sequence[float] | None = PAPER_EVENT_TIMES,
    end_positions: EndPositions | None = None,
    seeds: Mapping[str, Sequence[int]] | None = None,
    saved_seed: Mapping[str, int] | None = None,
    joint_names: Sequence[str] | None = None,
    workers: int | None = None,
    keys: Collection[str] | None = None,
    skip: Collection[str] = (),
) -> dict[str, Path]:
    """Write the figure set into ``out_dir / "figures"`` and return ``{key: path}``.

    ``rollouts``: controller name → recorded :class:`Rollout` with n joints (the same n for
    all; any subset of ctc, pd, nnbc, arnac, grad; other names are drawn too). Keys written,
    in this order:

    * ``<name>_tracking`` — per joint, position vs desired and tracking error
      (Figs. 6, 9, 11, 13);
    * ``<name>_torque_rmse`` — per joint, control torque and running RMSE (Figs. 7, 10, 12,
      14); the torque axis is clipped to the bulk of the data when the t = 0 spike would
      flatten it (the off-scale extremes are written in the panel);
    * ``approximation_error`` — per joint, y − ŷ of every adaptive controller that recorded
      ``y_hat``/``y_true`` (Fig. 15);
    * ``rmse_bars`` — RMSE per joint and controller, from ``rmse_table`` =
      ``{name: ControllerResult}`` (:attr:`RunMetrics.controllers
      <arnac_torch.pipeline.results.RunMetrics.controllers>`) or, without a table, from the
      rollouts (mean ± sample std over the non-diverged elements of a batch);
    * ``delay_margin``, ``noise_sensitivity``, ``failure_rate`` — only when rows of
      ``rmse_table`` carry ``margins`` (:mod:`arnac_torch.report.margins`);
    * ``ablation`` — only when an ablation controller (:mod:`arnac_torch.pipeline.ablation`) is
    among
      them: per joint, the RMSE of each ablation step in order, PD and CTC as references;
    * ``pretrain_convergence`` — best J so far against objective evaluations consumed and
      (if recorded) wall seconds, from ``pretrain_history = {method: history}`` where a
      history is one seed's ``{"evaluations": [...], "best": [...], "seconds": [...],
      "seed": s (optional)}`` (``"objective"`` may replace ``"best"``: the best so far is
      taken), a list of those (one per seed: mean with a min–max band), or a plain list of J
      per iteration (the x axis is then the record index);
    * ``end_effector_path`` — only with ``end_positions``, a callable ``q [..., n] ->
      [..., 3]`` (the end link's origin in the root frame, e.g. ``lambda q:
      robot.end_pose(q)[..., :3, 3]``): desired and actual paths in the plane of the motion
      when one root-frame coordinate stays constant (the two-link arm), else the x–y, x–z and
      y–z projections; plus the Cartesian error ‖p − p_d‖ over time.

    ``seeds``: ``{controller or method: [seed per batch element]}`` names the elements
    "seed 1000" etc. (without it: "run 2 of 3"); a length that is not the batch size is an
    error. ``saved_seed``: ``{controller: seed}`` (e.g. ``{"arnac": 1001}``), the seed whose
    checkpoint was saved: it is the one drawn and the legends say so (pretraining methods find
    theirs under their own name or their controller's: acroa → arnac).
    ``joint_names``: n names added to the panel titles ("joint 3 (panda_joint3)").
    ``event_times``: vertical dashed markers; a sequence is labelled (mass change, disturbance
    on, ...) by position, a mapping ``{label: time}`` labels itself; ``None``/``()`` for none.

    ``workers``: processes to draw in (default :func:`figure_workers`; 1: in this process).
    The files are the same whichever number draws them. ``keys``: draw only these (a key that
    does not apply is skipped); ``skip``: not these (drawn already, e.g. by
    :func:`start_figures`).

    Everything is validated before the first file is written.
    """
    workers = figure_workers() if workers is None else int(workers)
    arguments = dict(
        pretrain_history=pretrain_history,
        rmse_table=rmse_table,
        event_times=event_times,
        end_positions=end_positions,
        seeds=seeds,
        saved_seed=saved_seed,
        joint_names=joint_names,
    )
    job = start_figures(rollouts, out_dir, processes=workers if workers > 1 else 0,
                        keys=keys, skip=skip, **arguments)  # fmt: skip
    return job.result()


@dataclass
class FigureJob:
    """Figures being drawn in forked processes (:func:`start_figures`); :meth:`result` waits
    for them."""

    keys: tuple[str, ...]  # what is being drawn (a figure that does not apply is not written)
    paths: tuple[Path, ...]
    futures: list[Future] = field(default_factory=list)
    pool: ProcessPoolExecutor | None = None
    drawn: list[bool] | None = None  # None: not finished
    error: BaseException | None = None

    def result(self) -> dict[str, Path]:
        """``{key: path}`` of the figures written, once all are; a figure that failed raises
        its own exception here (with the worker's traceback), on every call."""
        if self.error is not None:
            raise self.error
        if self.drawn is None:
            try:
                self.drawn = [future.result() for future in self.futures]
            except BaseException as exc:
                self.error = exc
                raise
            finally:
                self.close()
        return {k: p for k, p, done in zip(self.keys, self.paths, self.drawn, strict=True) if done}

    def close(self) -> None:
        """Stop: the figures not started are not drawn (a run that failed meanwhile)."""
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None


def start_figures(
    rollouts: Mapping[str, Rollout],
    out_dir: str | Path,
    *,
    processes: int = 1,
    keys: Collection[str] | None = None,
    skip: Collection[str] = (),
    **arguments,
) -> FigureJob:
    """:func:`make_figures` (its other arguments), drawn in ``processes`` forked processes while
    the caller goes on, e.g. a run's baseline figures while it pretrains (one core draws, the
    other pretrains). With ``processes=0``, or where :func:`figure_workers` is 1 (no ``fork``,
    CUDA in use, inside Ray), drawn here before it returns. Validated before it returns."""
    out = Path(out_dir) / FIGURE_DIR
    plan = _figures(rollouts, **arguments)
    plan = [(k, b) for k, b in plan if (keys is None or k in keys) and k not in skip]
    out.mkdir(parents=True, exist_ok=True)
    paths = tuple(out / f"{key}.png" for key, _ in plan)
    job = FigureJob(tuple(k for k, _ in plan), paths)
    processes = min(processes, len(plan)) if figure_workers() > 1 else 0
    if processes < 1:
        job.drawn = [
            _draw_and_save(build, path) for (_, build), path in zip(plan, paths, strict=True)
        ]
        return job
    return _start_in_processes(job, plan, processes)


def figure_workers() -> int:
    """How many processes :func:`make_figures` draws in by default: the CPUs this process may
    use, at most :data:`MAX_FIGURE_WORKERS`; 1 (in this process) where ``fork`` is not the
    safe default (macOS, Windows), once CUDA is initialised (a forked child cannot use it, and
    a rollout may live on the GPU) and inside a Ray task (a sweep's cells share the cores
    already, and a Ray worker's threads are not this module's to fork)."""
    if sys.platform != "linux" or "fork" not in multiprocessing.get_all_start_methods():
        return 1
    if torch.cuda.is_initialized():
        return 1
    ray = sys.modules.get("ray")
    if ray is not None and getattr(ray, "is_initialized", lambda: False)():
        return 1
    return max(1, min(MAX_FIGURE_WORKERS, len(os.sched_getaffinity(0))))


def _draw_and_save(build: Callable[[], Figure | None], path: Path) -> bool:
    fig = build()  # one figure in memory at a time
    if fig is None:
        return False
    _save(fig, path)
    return True


#: A worker's plan: set by :func:`_install_plan` in each forked worker (its entries are
#: closures over the rollouts: a fork-context process inherits its arguments, nothing is
#: pickled), so overlapping jobs, from any thread, each draw their own.
_PLAN: list[tuple[str, Callable[[], Figure | None]]] = []


def _install_plan(plan) -> None:
    global _PLAN
    _PLAN = plan
    # As torch's DataLoader workers do: one intra-op thread, since an OpenMP pool does not
    # survive a fork.
    torch.set_num_threads(1)
    # Ctrl-C and SIGTERM are the parent's to handle (it closes the job): a worker neither
    # turns them into a figure's error nor prints a traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _draw_planned(index: int, path: Path) -> bool:
    return _draw_and_save(_PLAN[index][1], path)


def _start_in_processes(job: FigureJob, plan, processes: int) -> FigureJob:
    """Submit every figure of ``plan`` to ``processes`` forked processes."""
    job.pool = ProcessPoolExecutor(
        processes,
        mp_context=multiprocessing.get_context("fork"),
        initializer=_install_plan,
        initargs=(plan,),
    )
    try:
        job.futures = [job.pool.submit(_draw_planned, i, path) for i, path in enumerate(job.paths)]
    except BaseException:
        job.close()
        raise
    return job
