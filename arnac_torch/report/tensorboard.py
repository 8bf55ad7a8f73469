"""TensorBoard logs of a run: one TensorBoard *run* per controller and per pretraining method.

TensorBoard gives each run its own colour and legend entry and overlays runs that share a tag,
so a run directory gets (all under ``<run dir>/tb/``, :data:`TB_DIR`)::

    tb/<controller>/         rmse/joint<i>, tracking_error/joint<i>, torque/joint<i>, i = 1..n
    tb/pretrain_<method>/    pretrain/best_objective, pretrain/median_objective
    tb/pretrain_<method>_run<k>/   the same for the method's further optimiser seeds (k ≥ 1)
    tb/summary/              figures (Images), results.md (Text), the custom-scalars layout

``tensorboard --logdir <run dir>`` (or a folder of runs) then overlays the controllers on the
Scalars / Time Series pages with a legend, one card per tag. TensorBoard colours runs in the
order of their first event from a palette of 7, so ``summary`` and then the controllers'
runs are created first (:meth:`TensorBoardLog.reserve`): up to six controllers get six
distinct colours. Steps:

* controller tags: **milliseconds of simulated time** (step = round(1000·t)); ``rmse`` is the
  running RMSE (eq. 31 over the samples so far), mean over the seeds still inside the
  envelope, so its last point is the full-horizon RMSE; ``tracking_error`` and ``torque`` are
  one seed's (the first);
* pretraining tags: objective evaluations consumed by that seed.

Custom Scalars: one chart per joint and signal, titled with its units and the x axis, written
with :meth:`SummaryWriter.add_custom_scalars`. HParams: each controller run carries the run's
settings plus ``controller``, with the final ``rmse/joint<i>`` as metrics: the HParams table is
one row per controller.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..sim.simulation import Rollout
from .markdown import _number
from .style import joint_label

TB_DIR = "tb"
SUMMARY_RUN = "summary"
#: Figures logged as TensorBoard images by default: the comparisons. The per-controller
#: figures stay in ``figures/*.png`` (they would bury the scalar groups under image cards).
TENSORBOARD_FIGURES = (
    "rmse_bars",
    "ablation",
    "pretrain_convergence",
    "approximation_error",
    "end_effector_path",
    "delay_margin",  # the margins' figures (margins.enabled)
    "noise_sensitivity",
    "failure_rate",
)
#: Tag group of those images. It sorts after ``pretrain`` and ``rmse``: TensorBoard's Time
#: Series page opens with its first two groups (in tag order) expanded, so the RMSE curves are
#: open on arrival and the image cards wait below them (``figures/`` would sort first).
FIGURE_TAG_GROUP = "summary_figures"
_TAG_PART = re.compile(r"^[A-Za-z0-9_.\-]+$")
X_TIME = "x: simulated time [ms]"
X_EVALUATIONS = "x: objective evaluations"
ABOUT = """\
**How to read these logs.** One TensorBoard run per controller (`tb/<controller>`) and per
pretraining method and seed (`tb/pretrain_<method>`, `..._run<k>` for further seeds): the
legend and the colours are the runs.

- `rmse/joint<i>`: running RMSE of eq. 31 over the samples so far [rad], mean over the seeds
  that have not diverged; the last point is the table's RMSE.
- `tracking_error/joint<i>`: ε = q_d − q [rad] of the first seed; `torque/joint<i>`: τ [N·m].
- Steps of these tags are **milliseconds of simulated time**.
- `pretrain/best_objective`: best J so far (mean ‖ε‖²/2 [rad²] on the design model), against
  the objective evaluations consumed.

TensorBoard smooths lines by default (0.6): set *Smoothing* to 0 in the settings to see the raw
tracking errors and torques.
"""


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):
        return x.detach().to("cpu").double().numpy()
    return np.asarray(x, dtype=np.float64)


def _check_tag_part(what: str, name: str) -> None:
    if not _TAG_PART.match(name):
        raise ValueError(f"{what} {name!r} is not usable in a TensorBoard run name")


class TensorBoardLog:
    """The run's TensorBoard logs under ``log_dir / "tb"``: one writer per controller and
    pretraining seed, created on first use.

    ``every``: simulation samples between logged points (the last sample is always logged, so
    the last point of ``rmse/joint<i>`` is the full-horizon RMSE of eq. 31).
    ``joint_names``: optional names of the n joints for the custom-scalars chart titles (tags
    always say ``joint<i>``, i = 1..n).

    Call :meth:`rollout` per controller, :meth:`pretrain_callback` per optimiser seed, then
    optionally :meth:`figures`, :meth:`text`, :meth:`hparams`, and finally :meth:`close`.
    """

    def __init__(
        self,
        log_dir: str | Path,
        every: int = 10,
        *,
        joint_names: Sequence[str] | None = None,
    ) -> None:
        if not (isinstance(every, int) and every >= 1):
            raise ValueError(f"every must be a positive integer, got {every!r}")
        self.root = Path(log_dir) / TB_DIR
        self.every = every
        self.joint_names = None if joint_names is None else [str(n) for n in joint_names]
        self.joints: int | None = None
        self._writers: dict[str, Any] = {}
        self._closed = False
        self._final: dict[str, tuple[int, list[float | None]]] = {}  # run: (last step, RMSE)
        self.stages: set[str] = set()  # optimiser stages logged: "pretrain", "tune"

    def writer(self, run: str):
        """The ``SummaryWriter`` of run ``run`` (``tb/<run>``), created on first use."""
        if run not in self._writers:
            from torch.utils.tensorboard import SummaryWriter  # imported lazily: slow import

            self._writers[run] = SummaryWriter(log_dir=str(self.root / run))
        return self._writers[run]

    def reserve(self, names: Sequence[str] = ()) -> None:
        """Create run ``summary``, then the runs of controllers ``names``, now and in this
        order. TensorBoard lists runs by the time of their first event (then by name) and
        colours them in that order from a palette of 7: created first, ``summary`` (no
        curves) takes the first colour and the controllers the next six, all distinct, ahead
        of the optimisers' runs (one per seed, on charts of their own)."""
        self.writer(SUMMARY_RUN)
        for name in names:
            self._check_controller(name)
            self.writer(name)

    def _check_controller(self, name: str) -> None:
        _check_tag_part("controller name", name)
        if name == SUMMARY_RUN or name.startswith(("pretrain_", "tune_")):
            raise ValueError(f"controller name {name!r} is reserved for another TensorBoard run")

    # ------------------------------------------------------------------ scalars

    def rollout(self, name: str, rollout: Rollout, *, element: int = 0) -> None:
        """Log run ``name``: ``rmse/joint<i>``, ``tracking_error/joint<i>``, ``torque/joint<i>``.

        ``rmse`` is the running RMSE averaged over the batch elements (seeds) still inside the
        envelope at that sample; a diverged element's samples after its divergence are not
        logged. ``tracking_error`` and ``torque`` are those of batch element ``element``.
        Steps are milliseconds of simulated time (samples closer than 1 ms: the first of each
        millisecond is logged).
        """
        self._check_controller(name)
        if rollout.error is None or rollout.tau is None:
            raise ValueError(f"rollout {name!r} has no recorded error/tau: simulate(record=True)")
        error = _np(rollout.error)  # [B, S, n]
        tau = _np(rollout.tau)
        if error.ndim != 3:
            raise ValueError(f"rollout {name!r}: error must be [B, S, n], got {error.shape}")
        batch, samples, n = error.shape
        if not 0 <= element < batch:
            raise ValueError(f"element {element} out of range for {name!r} (batch {batch})")
        self._set_joints(n)
        times = _np(rollout.times).reshape(-1)
        diverged_at = _np(rollout.diverged_at).reshape(-1)
        valid = times[None, :] < diverged_at[:, None]  # [B, S]; inf: always valid
        running = np.where(valid[:, :, None], _np(rollout.running_rmse()), np.nan)
        alive = valid.sum(0)  # [S]
        with np.errstate(invalid="ignore"):
            mean_running = np.nansum(running, axis=0) / alive[:, None]  # NaN where none alive
        rows = list(range(0, samples, self.every))
        if rows[-1] != samples - 1:
            rows.append(samples - 1)
        writer = self.writer(name)
        steps: dict[int, int] = {}  # ms step -> sample: one point per step
        for k in rows:
            steps.setdefault(round(1000.0 * times[k]), k)
        steps[round(1000.0 * times[-1])] = samples - 1  # the last point is the final RMSE
        for step, k in steps.items():
            for j in range(n):
                if alive[k]:
                    writer.add_scalar(f"rmse/joint{j + 1}", float(mean_running[k, j]), step)
                if valid[element, k]:
                    writer.add_scalar(
                        f"tracking_error/joint{j + 1}", float(error[element, k, j]), step
                    )
                    writer.add_scalar(f"torque/joint{j + 1}", float(tau[element, k, j]), step)
        last = max(steps)
        final = [float(v) if alive[-1] and math.isfinite(v) else None for v in mean_running[-1]]
        self._final[name] = (last, final)

    def pretrain_callback(self, method: str, seed_index: int, *, stage: str = "pretrain"):
        """An optimiser callback logging ``pretrain/best_objective`` (and ``median_objective``)
        in run ``pretrain_<method>`` (seed index 0) or ``pretrain_<method>_run<k>`` (k > 0).
        ``stage="tune"``: the gain tuning of controller ``method``, as ``tune/...`` in runs
        ``tune_<controller>[_run<k>]``.

        The step is ``status["evaluations"]`` (objective evaluations consumed so far by this
        seed) when the status has it, else ``status["iteration"]``.
        """
        _check_tag_part("method name", method)
        self.stages.add(stage)
        run = f"{stage}_{method}" if seed_index == 0 else f"{stage}_{method}_run{seed_index}"

        def log(status: Mapping[str, Any]) -> None:
            writer = self.writer(run)
            step = int(status["evaluations"] if "evaluations" in status else status["iteration"])
            best = float(status["best_objective"])
            if math.isfinite(best):  # +inf (every candidate diverged) has no point on a chart
                writer.add_scalar(f"{stage}/best_objective", best, step)
            median = status.get("median_objective")
            if median is not None and math.isfinite(median):
                writer.add_scalar(f"{stage}/median_objective", float(median), step)

        return log

    # ------------------------------------------------------------------ layout

    def _set_joints(self, n: int) -> None:
        if self.joints is None:
            if self.joint_names is not None and len(self.joint_names) != n:
                raise ValueError(
                    f"joint_names has {len(self.joint_names)} entries but the rollouts have "
                    f"{n} joints"
                )
            self.joints = n
        elif n != self.joints:
            raise ValueError(f"rollouts of one run must share n: got {n} after {self.joints}")

    def layout(self) -> dict[str, dict[str, list[str]]]:
        """The custom-scalars layout: ``{category: {chart title: [tag regex, ...]}}``; each
        chart overlays the runs (controllers, methods) that have its tag."""
        n = self.joints or 0
        per_joint = {
            f"running RMSE per joint (eq. 31), all controllers; {X_TIME}": (
                "rmse",
                "running RMSE [rad]",
            ),
            f"tracking error per joint, all controllers (first seed); {X_TIME}": (
                "tracking_error",
                "ε = q_d − q [rad]",
            ),
            f"torque per joint, all controllers (first seed); {X_TIME}": ("torque", "τ [N·m]"),
        }
        layout: dict[str, dict[str, list[str]]] = {}
        for category, (group, what) in per_joint.items():
            if n:
                layout[category] = {
                    f"{joint_label(j, self.joint_names)}: {what}": [rf"^{group}/joint{j + 1}$"]
                    for j in range(n)
                }
        layout[f"pretraining, all methods and seeds; {X_EVALUATIONS}"] = {
            "best J so far [rad²]": [r"^pretrain/best_objective$"],
            "median J of each evaluated population [rad²]": [r"^pretrain/median_objective$"],
        }
        if "tune" in self.stages:
            layout[f"gain tuning, all controllers and seeds; {X_EVALUATIONS}"] = {
                "best J so far [rad²]": [r"^tune/best_objective$"],
                "median J of each evaluated population [rad²]": [r"^tune/median_objective$"],
            }
        return layout

    # ------------------------------------------------------------------ images, text, hparams

    def figures(
        self, paths: Mapping[str, str | Path], keys: Sequence[str] | None = TENSORBOARD_FIGURES
    ) -> list[str]:
        """Log the figures named in ``keys`` (default :data:`TENSORBOARD_FIGURES`; ``None``:
        all of ``paths``) as images ``summary_figures/<key>`` of run ``summary``; returns the
        keys logged. ``paths`` is what :func:`arnac_torch.report.make_figures` returns; keys
        it lacks are skipped."""
        from PIL import Image

        chosen = list(paths) if keys is None else [k for k in keys if k in paths]
        for key in chosen:
            with Image.open(paths[key]) as image:
                array = np.asarray(image.convert("RGB"))
            self.writer(SUMMARY_RUN).add_image(
                f"{FIGURE_TAG_GROUP}/{key}", array, dataformats="HWC"
            )
        return chosen

    def text(self, tag: str, markdown: str) -> None:
        """Markdown shown on the Text tab, run ``summary`` (e.g. ``results_markdown(...)``)."""
        self.writer(SUMMARY_RUN).add_text(tag, markdown)

    def hparams(
        self, hparams: Mapping[str, Any], final: Mapping[str, float | None] | None = None
    ) -> None:
        """The run's settings on the HParams tab: one session per controller run logged so
        far, its hyperparameters ``hparams`` plus ``controller``, its metrics the final
        ``rmse/joint<i>``. Values that are not int/float/str/bool (e.g. a gain list of n
        entries) are shown as their ``str``. ``final`` (optional ``{name: value}``, e.g. the
        final RMSEs) is added to a markdown table of the settings on the Text tab (tag
        ``hparams``), not as scalars.
        """
        clean = {
            str(k): v if isinstance(v, (bool, int, float, str)) else str(v)
            for k, v in hparams.items()
            if v is not None
        }
        from torch.utils.tensorboard.summary import hparams as hparams_summaries

        for name, (step, rmse) in self._final.items():
            metrics = {f"rmse/joint{j + 1}": v for j, v in enumerate(rmse) if v is not None}
            # The session goes into the controller's own event file: SummaryWriter.add_hparams
            # opens a second file in the run, whose name can sort before the first and then
            # shows TensorBoard the final step before step 0. The metrics are the run's own
            # rmse tags, whose last point is at ``step``.
            file_writer = self.writer(name).file_writer
            for summary in hparams_summaries({**clean, "controller": name}, metrics):
                file_writer.add_summary(summary, step)
        lines = ["| setting | value |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in clean.items()]
        if final:
            lines += [f"| {k} | {_number(v)} |" for k, v in final.items()]
        self.text("hparams", "\n".join(lines))

    def close(self) -> None:
        """Write the custom-scalars layout (run ``summary``), flush and close every writer
        (once: a later call does nothing)."""
        if self._closed:
            return
        self._closed = True
        self.writer(SUMMARY_RUN).add_custom_scalars(
            {
                category: {title: ["Multiline", tags] for title, tags in charts.items()}
                for category, charts in self.layout().items()
            }
        )
        self.text("about", ABOUT)
        for writer in self._writers.values():
            writer.flush()
            writer.close()

    def __enter__(self) -> TensorBoardLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
