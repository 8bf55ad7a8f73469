"""What a run shows people: TensorBoard scalars, the RMSE table, the stdout summary.

Everything here consumes finished results (rollouts, metrics dictionaries, optimiser status
dicts); nothing is called from inside the simulation loop. Any number of joints n: it is read
from the rollouts (``q [B, S, n]``) and from the ``rmse`` lists of ``metrics``.

TensorBoard layout (one run per experiment, no sub-runs):

* Scalars / Time Series: ``rmse/<controller>/joint<i>`` (running RMSE, eq. 31 over the samples
  so far, mean over the seeds still inside the envelope), ``tracking_error/<controller>/joint<i>``
  and ``torque/<controller>/joint<i>`` (one seed), ``pretrain/<method>/best_objective`` (and
  ``median_objective``) against the objective evaluations consumed.
* Custom Scalars: one chart per joint overlaying every controller's running RMSE, one chart
  overlaying every pretraining method's best J (TensorBoard overlays *runs*, not tags, so this
  layout is the only way to see the controllers on one set of axes).
* Images: a few key figures (:data:`TENSORBOARD_FIGURES`) under ``summary_figures/``; the full
  set is in the run's ``figures/*.png``.
* HParams: the run's settings, written into the run itself, whose metrics are the final points
  of the ``rmse`` tags (no ``hparams`` sub-run, no single-point ``hparam/*`` charts).
* Text: whatever markdown the caller logs (e.g. ``results.md``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import ablation
from .simulation import Rollout

CONTROLLER_TITLES = {
    "ctc": "CTC (eq. 32)",
    "pd": "PD (eq. 34)",
    "nnbc": "NNBC (random init)",
    "arnac": "ARNAC (ACROA init)",
    "grad": "grad (gradient init)",
    "pd_matched": "PD, K_p = KΛ, K_d = K",
    "linear": "linear Kδ",
    "robust": "Kδ + sgn term",
    "nnbc_frozen": "NNBC frozen (X = 0)",
    "arnac_frozen": "ARNAC frozen (X = 0)",
    "grad_frozen": "grad frozen (X = 0)",
}

#: Figures logged as TensorBoard images by default: the comparisons. The per-controller
#: figures stay in ``figures/*.png`` (they would bury the scalar groups under image cards).
TENSORBOARD_FIGURES = (
    "rmse_bars",
    "ablation",
    "pretrain_convergence",
    "approximation_error",
    "end_effector_path",
)
#: Tag group of those images. It sorts after ``pretrain`` and ``rmse``: TensorBoard's Time
#: Series page opens with its first two groups (in tag order) expanded, so the RMSE curves are
#: open on arrival and the image cards wait below them (``figures/`` would sort first).
FIGURE_TAG_GROUP = "summary_figures"
_TAG_PART = re.compile(r"^[A-Za-z0-9_.\-]+$")
STD_NOTE = (
    "± is the sample standard deviation (n − 1 in the denominator) over the seeds whose "
    "rollout did not diverge; the value before it is their mean."
)


class TensorBoardLog:
    """Thin wrapper over ``torch.utils.tensorboard.SummaryWriter`` with the run's tag scheme.

    ``every``: simulation steps between logged points (the last sample is always logged, so the
    last point of ``rmse/<controller>/joint<i>`` is the full-horizon RMSE of eq. 31).
    ``joint_names``: optional names of the n joints for the chart titles of the custom-scalars
    layout (tags always say ``joint<i>``, i = 1..n).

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
        from torch.utils.tensorboard import SummaryWriter  # imported lazily: slow import

        if not (isinstance(every, int) and every >= 1):
            raise ValueError(f"every must be a positive integer, got {every!r}")
        self.writer = SummaryWriter(log_dir=str(log_dir))
        self.every = every
        self.joint_names = None if joint_names is None else [str(n) for n in joint_names]
        self.joints: int | None = None
        self._layout_written = False
        self._rmse_tags: list[str] = []

    # ------------------------------------------------------------------ scalars

    def rollout(self, name: str, rollout: Rollout, *, element: int = 0) -> None:
        """Log ``rmse/<name>/joint<i>``, ``tracking_error/...`` and ``torque/...``, i = 1..n.

        ``rmse`` is the running RMSE averaged over the batch elements (seeds) still inside the
        envelope at that sample; a diverged element's samples after its divergence are not
        logged. ``tracking_error`` and ``torque`` are those of batch element ``element``.
        Steps are simulation steps (sample index k, t = k·dt).
        """
        _check_tag_part("controller name", name)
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
        count = np.arange(1, samples + 1, dtype=np.float64)
        running = np.sqrt(np.cumsum(error**2, axis=1) / count[None, :, None])
        running = np.where(valid[:, :, None], running, np.nan)
        alive = valid.sum(0)  # [S]
        with np.errstate(invalid="ignore"):
            mean_running = np.nansum(running, axis=0) / alive[:, None]  # NaN where none alive
        rows = list(range(0, samples, self.every))
        if rows[-1] != samples - 1:
            rows.append(samples - 1)
        for k in rows:
            for j in range(n):
                tag = f"{name}/joint{j + 1}"
                if alive[k]:
                    self.writer.add_scalar(f"rmse/{tag}", float(mean_running[k, j]), k)
                if valid[element, k]:
                    self.writer.add_scalar(f"tracking_error/{tag}", float(error[element, k, j]), k)
                    self.writer.add_scalar(f"torque/{tag}", float(tau[element, k, j]), k)
        for j in range(n):
            tag = f"rmse/{name}/joint{j + 1}"
            if tag not in self._rmse_tags:
                self._rmse_tags.append(tag)

    def pretrain_callback(self, method: str, seed_index: int):
        """An optimiser callback logging ``pretrain/<method>/best_objective`` (+ median).

        The step is ``status["evaluations"]`` (objective evaluations consumed so far by this
        seed) when the status has it, else ``status["iteration"]``. Seed index 0 logs under
        ``pretrain/<method>``, seed index k > 0 under ``pretrain/<method>_run<k>``.
        """
        _check_tag_part("method name", method)
        prefix = f"pretrain/{method}" if seed_index == 0 else f"pretrain/{method}_run{seed_index}"

        def log(status: Mapping[str, Any]) -> None:
            step = int(status["evaluations"] if "evaluations" in status else status["iteration"])
            best = float(status["best_objective"])
            if math.isfinite(best):  # +inf (every candidate diverged) has no point on a chart
                self.writer.add_scalar(f"{prefix}/best_objective", best, step)
            median = status.get("median_objective")
            if median is not None and math.isfinite(median):
                self.writer.add_scalar(f"{prefix}/median_objective", float(median), step)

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
            self._write_layout()
        elif n != self.joints:
            raise ValueError(f"rollouts of one run must share n: got {n} after {self.joints}")

    def _joint_title(self, j: int) -> str:
        name = f" ({self.joint_names[j]})" if self.joint_names else ""
        return f"joint {j + 1}{name}"

    def layout(self) -> dict[str, dict[str, list[str]]]:
        """The custom-scalars layout: ``{category: {chart title: [tag regex, ...]}}``."""
        n = self.joints or 0
        per_joint = {
            "RMSE per joint, all controllers (running RMSE, eq. 31) [rad]": (
                "rmse",
                "running RMSE [rad]",
            ),
            "tracking error per joint, all controllers (first seed) [rad]": (
                "tracking_error",
                "ε = q_d − q [rad]",
            ),
            "torque per joint, all controllers (first seed) [N·m]": ("torque", "τ [N·m]"),
        }
        layout: dict[str, dict[str, list[str]]] = {}
        for category, (group, what) in per_joint.items():
            if n:
                layout[category] = {
                    f"{self._joint_title(j)}: {what}": [rf"^{group}/[^/]+/joint{j + 1}$"]
                    for j in range(n)
                }
        layout["pretraining, all methods and seeds (x: objective evaluations)"] = {
            "best J so far": [r"^pretrain/[^/]+/best_objective$"],
            "median J of each evaluated population": [r"^pretrain/[^/]+/median_objective$"],
        }
        return layout

    def _write_layout(self) -> None:
        """Write the custom-scalars layout once (TensorBoard reads the first one of a run)."""
        if self._layout_written:
            return
        from tensorboard.compat.proto.summary_pb2 import Summary, SummaryMetadata
        from tensorboard.compat.proto.tensor_pb2 import TensorProto
        from tensorboard.compat.proto.tensor_shape_pb2 import TensorShapeProto
        from tensorboard.plugins.custom_scalar import layout_pb2, metadata

        # The RMSE and pretraining categories open, the per-seed signals folded away.
        categories = []
        for title, charts in self.layout().items():
            chart_protos = [
                layout_pb2.Chart(title=t, multiline=layout_pb2.MultilineChartContent(tag=tags))
                for t, tags in charts.items()
            ]
            closed = not (title.startswith("RMSE") or title.startswith("pretraining"))
            categories.append(layout_pb2.Category(title=title, chart=chart_protos, closed=closed))
        layout = layout_pb2.Layout(category=categories)
        summary_metadata = SummaryMetadata(
            plugin_data=SummaryMetadata.PluginData(plugin_name=metadata.PLUGIN_NAME)
        )
        tensor = TensorProto(
            dtype="DT_STRING",
            string_val=[layout.SerializeToString()],
            tensor_shape=TensorShapeProto(),
        )
        summary = Summary(
            value=[
                Summary.Value(
                    tag=metadata.CONFIG_SUMMARY_TAG, tensor=tensor, metadata=summary_metadata
                )
            ]
        )
        self.writer._get_file_writer().add_summary(summary)
        self._layout_written = True

    # ------------------------------------------------------------------ images, text, hparams

    def figures(
        self, paths: Mapping[str, str | Path], keys: Sequence[str] | None = TENSORBOARD_FIGURES
    ) -> list[str]:
        """Log the figures named in ``keys`` (default :data:`TENSORBOARD_FIGURES`; ``None``:
        all of ``paths``) as images ``summary_figures/<key>``; returns the keys logged.
        ``paths`` is what :func:`arnac_torch.plots.make_figures` returns; keys it lacks are
        skipped."""
        from PIL import Image

        chosen = list(paths) if keys is None else [k for k in keys if k in paths]
        for key in chosen:
            with Image.open(paths[key]) as image:
                array = np.asarray(image.convert("RGB"))
            self.writer.add_image(f"{FIGURE_TAG_GROUP}/{key}", array, dataformats="HWC")
        return chosen

    def text(self, tag: str, markdown: str) -> None:
        """Markdown shown on the Text tab (e.g. ``results_markdown(...)``)."""
        self.writer.add_text(tag, markdown)

    def hparams(
        self, hparams: Mapping[str, Any], final: Mapping[str, float | None] | None = None
    ) -> None:
        """The run's settings on the HParams tab, written into this run (no sub-run).

        The HParams metrics are the ``rmse/<controller>/joint<i>`` tags logged so far: their
        last points are the final RMSEs, so no extra scalars are written. Values that are not
        int/float/str/bool (e.g. a gain list of n entries) are shown as their ``str``.
        ``final`` (optional ``{name: value}``, e.g. the final RMSEs) is added to a markdown
        table of the settings on the Text tab (tag ``hparams``), not as scalars.
        """
        from torch.utils.tensorboard.summary import hparams as hparams_summaries

        clean = {
            str(k): v if isinstance(v, (bool, int, float, str)) else str(v)
            for k, v in hparams.items()
            if v is not None
        }
        metrics = {tag: 0.0 for tag in self._rmse_tags}  # only the names are used
        for summary in hparams_summaries(clean, metrics):
            self.writer._get_file_writer().add_summary(summary)
        lines = ["| setting | value |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in clean.items()]
        if final:
            lines += [f"| {k} | {_number(v)} |" for k, v in final.items()]
        self.text("hparams", "\n".join(lines))

    def close(self) -> None:
        if not self._layout_written:  # no rollout logged: the pretraining chart still helps
            self._write_layout()
        self.writer.flush()
        self.writer.close()

    def __enter__(self) -> TensorBoardLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_tag_part(what: str, name: str) -> None:
    if not _TAG_PART.match(name):
        raise ValueError(f"{what} {name!r} is not usable in a TensorBoard tag")


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):
        return x.detach().to("cpu").double().numpy()
    return np.asarray(x, dtype=np.float64)


def _number(value: float | None) -> str:
    if value is None:
        return "—"
    return f"{value:.5g}" if math.isfinite(value) else str(value)


# ---------------------------------------------------------------------- tables


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _fmt(mean: float | None, std: float | None = None) -> str:
    if mean is None or not _is_number(mean):
        return "—"
    if not math.isfinite(mean):
        return "inf"
    if std is not None and _is_number(std) and math.isfinite(std):
        return f"{mean:.5f} ± {std:.5f}"
    return f"{mean:.5f}"


def joint_count(metrics: Mapping[str, Any]) -> int:
    """n: the length of the ``rmse`` lists (``robot.dof`` when every ``rmse`` is null)."""
    lengths = set()
    for name, entry in metrics.get("controllers", {}).items():
        for key in ("rmse", "rmse_std"):
            if entry.get(key) is not None:
                lengths.add(len(entry[key]))
        for per_seed in entry.get("rmse_per_seed") or []:
            if per_seed is not None:
                lengths.add(len(per_seed))
        if len(lengths) > 1:
            raise ValueError(f"controller {name!r}: rmse lists of different lengths {lengths}")
    if lengths:
        return lengths.pop()
    dof = metrics.get("robot", {}).get("dof")
    return int(dof) if dof is not None else 0


def joint_headers(metrics: Mapping[str, Any]) -> list[str]:
    """Column titles of the n joints: ``joint i``, with the URDF joint name when known."""
    n = joint_count(metrics)
    names = metrics.get("robot", {}).get("joint_names")
    if names is not None and len(names) == n:
        return [f"joint {j + 1}" + _name_suffix(j, names[j]) for j in range(n)]
    return [f"joint {j + 1}" for j in range(n)]


def _name_suffix(j: int, name: str) -> str:
    """' (panda_joint3)', or '' when the name only repeats the number ('joint1', 'Joint 1')."""
    plain = re.sub(r"[\s_\-]", "", str(name)).lower()
    return "" if plain in (f"joint{j + 1}", str(j + 1)) else f" ({name})"


def rmse_rows(metrics: Mapping[str, Any]) -> list[tuple[str, ...]]:
    """(controller, joint 1, ..., joint n, note) for every controller in ``metrics``.

    A cell is ``mean ± sample std`` over the non-diverged seeds for a multi-seed controller,
    ``—`` where the controller has no RMSE (``rmse`` null: every seed diverged).
    """
    n = joint_count(metrics)
    rows = []
    for name, entry in metrics["controllers"].items():
        rmse, std = entry.get("rmse"), entry.get("rmse_std")
        cells = [_fmt(rmse[j] if rmse else None, std[j] if std else None) for j in range(n)]
        seeds = entry.get("seeds") or []
        diverged = [t for t in entry.get("diverged_at") or [] if t is not None]
        kept = len(seeds) - len(diverged)
        notes = []
        if len(seeds) > 1 and rmse is not None:
            of = f" of {len(seeds)}" if kept < len(seeds) else ""
            if kept > 1:
                notes.append(f"mean ± sample std over {kept}{of} seeds")
            else:
                notes.append(f"the 1{of} seed that did not diverge")
        elif len(seeds) == 1:
            notes.append(f"seed {seeds[0]}")
        if diverged:
            total = len(entry.get("diverged_at") or [])
            every = "all " if len(diverged) == total and total > 1 else ""
            notes.append(f"{every}{len(diverged)} diverged (first at t = {min(diverged):.3f} s)")
        rows.append((CONTROLLER_TITLES.get(name, name), *cells, "; ".join(notes)))
    return rows


def describe_scenario(scenario: Mapping[str, Any], horizon: float) -> str:
    """One line on the perturbations that actually act within ``horizon``.

    Reads the payload event (``payload_time``, ``payload_mass``, ``payload_link``: a point mass
    added at a link, eq. 29 generalised) or the two-link form (``mass_change_time``,
    ``m2_after``), and ``disturbance_time``.
    """
    parts = ["friction from 0 s" if scenario.get("friction", True) else "no friction"]

    def active(t: float | None) -> bool:
        return t is not None and t < horizon  # an event at T never starts a step

    if "payload_time" in scenario:
        t_mass = scenario.get("payload_time")
        link = scenario.get("payload_link") or "the end link"
        if active(t_mass):
            parts.append(f"+{scenario.get('payload_mass')} kg at {link} from {t_mass} s")
        else:
            parts.append("no payload change")
    else:
        t_mass = scenario.get("mass_change_time")
        if active(t_mass):
            parts.append(f"m2 → {scenario.get('m2_after')} kg at {t_mass} s")
        else:
            parts.append("no mass change")
    t_dist = scenario.get("disturbance_time")
    parts.append(f"disturbance from {t_dist} s" if active(t_dist) else "no disturbance")
    return ", ".join(parts)


def _markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(row) + " |" for row in rows),
    ]


def _objective(value: Any) -> str:
    if value is None or not _is_number(value):
        return "— (diverged)"
    return f"{value:.4e}" if math.isfinite(value) else "inf (diverged)"


def plant_markdown(metrics: Mapping[str, Any]) -> list[str]:
    """The plant's stiffness and substeps, and a warning for every controller that diverged
    (above the tables, so that a "—" in them is never the only sign)."""
    from .simulation import divergence_message

    lines = []
    st = metrics.get("stiffness")
    if st:
        rate = f"{st['rate']:.3g} 1/s (joint {st['joint']})" if st["rate"] else "0 (no damping)"
        step = st["stable_step"]
        finite = _is_number(step) and math.isfinite(step)  # null in metrics.json: no limit
        limit = f"< {step * 1e3:.3g} ms" if finite else "of any size"
        lines += [
            f"Plant stiffness: fastest damped mode {rate}; {st['integrator']} is stable on it for "
            f"plant steps {limit}; {st['substeps']} substep(s) of {st['plant_step'] * 1e3:.3g} ms "
            "per control period.",
            "",
        ]
    for name, entry in metrics.get("controllers", {}).items():
        warning = divergence_message(name, entry.get("diverged_at") or [])
        if warning:
            lines += [f"> **Warning:** {warning}.", ">"]
    return lines[:-1] + [""] if lines and lines[-1] == ">" else lines


def results_markdown(metrics: Mapping[str, Any], run_name: str) -> str:
    """The paper's Table 2 (which prints no numbers) for n joints, plus the pretraining table."""
    sim = metrics["sim"]
    robot = metrics.get("robot") or {}
    lines = [f"# Results — {run_name}", ""]
    if robot.get("name"):
        lines += [f"Robot: {robot['name']} ({joint_count(metrics)} joints).", ""]
    lines += plant_markdown(metrics)
    lines += [
        f"Full scenario: T = {sim['T']} s, dt = {sim['dt']} s, {sim['integrator']}, "
        f"{sim['dtype']}; {describe_scenario(metrics.get('scenario', {}), sim['T'])}.",
        "",
        "## RMSE (eq. 31, rad) — the paper's Table 2",
        "",
        *_markdown_table(["controller", *joint_headers(metrics), "note"], rmse_rows(metrics)),
        "",
        STD_NOTE + " A diverged seed has no RMSE (it is listed in the note); “—” means every "
        "seed of that controller diverged.",
    ]
    if metrics.get("pretrain"):
        lines += ["", *pretrain_markdown(metrics)]
    if ablation.is_ablation(metrics["controllers"]):
        lines += ["", *ablation_markdown(metrics)]
    lines += ["", *claims_markdown(metrics)]
    return "\n".join(lines) + "\n"


def _mean_std(values: Sequence[float | None]) -> tuple[float | None, float | None]:
    finite = [v for v in values if _is_number(v) and math.isfinite(v)]
    if not finite:
        return None, None
    mean = sum(finite) / len(finite)
    if len(finite) < 2:
        return mean, None
    return mean, math.sqrt(sum((v - mean) ** 2 for v in finite) / (len(finite) - 1))


def best_at(history: Mapping[str, Sequence[float]], key: str, limit: float) -> float | None:
    """Best-so-far J of one run once ``history[key]`` (evaluations or seconds) reached at most
    ``limit``; None if the run had evaluated nothing by then."""
    best = None
    for x, j in zip(history.get(key, []), history.get("best", []), strict=False):
        if x is None or x > limit * (1 + 1e-9):
            break
        best = j
    return best


def pretrain_markdown(metrics: Mapping[str, Any]) -> list[str]:
    """The optimiser comparison: J over seeds at the budget and at equal wall time, with the
    deployed RMSE of each method's networks."""
    pretrain = metrics["pretrain"]
    n = joint_count(metrics)
    histories = {m: p.get("history_per_seed") or [] for m, p in pretrain.items()}
    # equal wall time: what every method had reached when the fastest run of all had finished
    ends = [h["seconds"][-1] for hs in histories.values() for h in hs if h.get("seconds")]
    t_equal = min(ends) if ends else None
    rows = []
    for method, p in pretrain.items():
        mean, std = _mean_std(p.get("objective_per_seed", []))
        controller = "arnac" if method == "acroa" else method
        rmse = (metrics.get("controllers", {}).get(controller) or {}).get("rmse") or [None] * n
        at_t = [best_at(h, "seconds", t_equal) for h in histories[method]] if t_equal else []
        mean_t, std_t = _mean_std(at_t)
        evals = p.get("evaluations_per_seed") or []
        seconds = p.get("seconds")
        per_seed = ", ".join(_objective(j) for j in p.get("objective_per_seed", []))
        rows.append(
            (
                method,
                _objective_pm(mean, std),
                per_seed or "—",
                ", ".join(str(e) for e in evals) or "—",
                f"{seconds:.1f}" if _is_number(seconds) else "—",
                _objective_pm(mean_t, std_t) if at_t else "—",
                *(_number(r) for r in rmse),
            )
        )
    header = [
        "method",
        "best J (mean ± std over seeds)",
        "J per seed",
        "evaluations per seed",
        "wall s (all seeds)",
        f"J at equal wall time ({t_equal:.1f} s)" if t_equal else "J at equal wall time",
        *(f"deployed RMSE {h}" for h in joint_headers(metrics)),
    ]
    return [
        "## Pretraining (design model)",
        "",
        *_markdown_table(header, rows),
        "",
        "J = mean over the samples of ‖ε‖²/2 [rad²] on the design model (no payload change, no "
        "disturbance). Each method had the budget in objective evaluations shown (a forward + "
        "backward pass of the gradient method over S starts counts S); the seeds of one method "
        "run in lockstep, so their wall time is shared. “J at equal wall time”: the best J each "
        "run had reached when the fastest method's runs ended. The deployed RMSE is over the "
        "full scenario, mean over the seeds' networks. " + STD_NOTE,
    ]


def _change(value: float | None, reference: float | None) -> str:
    """The relative RMSE change from ``reference`` to ``value`` (−: ``value`` tracks better)."""
    if not (_is_number(value) and _is_number(reference)) or not reference:
        return "—"
    return f"{100.0 * (value / reference - 1.0):+.1f} %"


def _linear_part_rows(metrics: Mapping[str, Any]) -> list[tuple[str, ...]]:
    n = joint_count(metrics)
    rows = []
    for name, entry in metrics["controllers"].items():
        part = entry.get("linear_part")
        if not part:
            continue
        rows.append(
            (
                CONTROLLER_TITLES.get(name, name),
                *(f"{v:.4g}" for v in part["stiffness"][:n]),
                *(f"{v:.4g}" for v in part["damping"][:n]),
                part.get("form", ""),
            )
        )
    return rows


def ablation_markdown(metrics: Mapping[str, Any]) -> list[str]:
    """The ablation (:mod:`arnac_torch.ablation`): RMSE per step, what each step changes,
    every controller's linear feedback side by side, and the PD comparison in those terms."""
    controllers = metrics["controllers"]
    headers = joint_headers(metrics)
    n = len(headers)

    def rmse(name: str) -> list[float | None]:
        values = (controllers.get(name) or {}).get("rmse")
        return list(values) if values else [None] * n

    rows = []
    steps = ablation.steps_present(controllers)
    for i, step in enumerate(steps, 1):
        entry = controllers[step.name]
        std = entry.get("rmse_std")
        cells = [_fmt(rmse(step.name)[j], std[j] if std else None) for j in range(n)]
        rows.append((str(i), CONTROLLER_TITLES.get(step.name, step.name), *cells, step.adds))
    for name in ("pd", "ctc"):
        if name in controllers:
            cells = [_fmt(v) for v in rmse(name)]
            rows.append(("ref.", CONTROLLER_TITLES[name], *cells, "the config's own gains"))
    lines = [
        "## Ablation — where the adaptive controller's tracking comes from",
        "",
        "Every step is eq. 20 (with the eq. 22 update) at the same gains as ARNAC, with terms "
        "switched off (`arnac_torch.ablation`); the reference rows use their own gains.",
        "",
        *_markdown_table(["step", "controller", *headers, "what it adds"], rows),
        "",
        STD_NOTE,
        "",
        "What each step changes (relative RMSE change from the controller compared with; "
        "negative: the step tracks better):",
        "",
    ]
    for step in steps:
        for other, measures in step.against:
            if other not in controllers:
                continue
            changes = ", ".join(
                f"{h} {_change(a, b)}"
                for h, a, b in zip(headers, rmse(step.name), rmse(other), strict=True)
            )
            lines.append(f"- {step.name} vs {other} ({measures}): {changes}.")
    parts = _linear_part_rows(metrics)
    if parts:
        lines += [
            "",
            "The linear feedback of every controller (torque per rad of error, per rad/s of "
            "error rate; CTC's gains act through the nominal M̂(q), shown at q(0)):",
            "",
            *_markdown_table(
                [
                    "controller",
                    *(f"stiffness {h}" for h in headers),
                    *(f"damping {h}" for h in headers),
                    "form",
                ],
                parts,
            ),
        ]
    lines += _pd_comparison(metrics, headers, rmse)
    return lines


def _pd_comparison(metrics, headers, rmse) -> list[str]:
    """The paper's PD comparison read through the matched-gain PD, joint by joint."""
    controllers = metrics["controllers"]
    if not all(name in controllers for name in ("pd", "pd_matched", "arnac")):
        return []
    pd_part = controllers["pd"].get("linear_part") or {}
    arnac_part = controllers["arnac"].get("linear_part") or {}
    lines = ["", "The PD comparison, joint by joint:", ""]
    for j, header in enumerate(headers):
        pd, matched, arnac = rmse("pd")[j], rmse("pd_matched")[j], rmse("arnac")[j]
        if not all(_is_number(v) for v in (pd, matched, arnac)):
            lines.append(f"- {header}: a controller diverged; no comparison.")
            continue
        ratio = ""
        if pd_part.get("stiffness") and arnac_part.get("stiffness"):
            k_pd, k_arnac = pd_part["stiffness"][j], arnac_part["stiffness"][j]
            d_pd, d_arnac = pd_part["damping"][j], arnac_part["damping"][j]
            ratio = (
                f" PD's stiffness is {k_pd / k_arnac:.3g}× and its damping {d_pd / d_arnac:.3g}× "
                "those of ARNAC's linear part."
            )
        if pd < arnac <= matched:
            verdict = (
                f"PD ({pd:.5f}) beats ARNAC ({arnac:.5f}) only with its own gains: with ARNAC's "
                f"linear gains it has {matched:.5f}, {matched / arnac:.3g}× ARNAC's RMSE."
            )
        elif pd < arnac:
            verdict = (
                f"PD beats ARNAC ({arnac:.5f}) with its own gains ({pd:.5f}) and with ARNAC's "
                f"linear gains ({matched:.5f})."
            )
        else:
            verdict = (
                f"ARNAC ({arnac:.5f}) beats PD with its own gains ({pd:.5f}) and with ARNAC's "
                f"linear gains ({matched:.5f})."
            )
        lines.append(f"- {header}: {verdict}{ratio}")
    return lines


def _objective_pm(mean: float | None, std: float | None) -> str:
    if mean is None:
        return "—"
    return f"{mean:.4e}" + (f" ± {std:.1e}" if std is not None else "")


def claims_markdown(metrics: Mapping[str, Any]) -> list[str]:
    """The paper's claims, answered in words from the tables above (whatever the answer)."""
    controllers = metrics.get("controllers", {})
    arnac = (controllers.get("arnac") or {}).get("rmse")
    lines = ["## What the tables say", ""]
    if arnac:
        for j, header in enumerate(joint_headers(metrics)):
            beaten, not_beaten = [], []
            for name, entry in controllers.items():
                other = entry.get("rmse")
                if name == "arnac":
                    continue
                if not other or other[j] is None:
                    beaten.append(f"{name} (diverged)")
                elif arnac[j] < other[j]:
                    beaten.append(f"{name} ({other[j]:.5f})")
                else:
                    not_beaten.append(f"{name} ({other[j]:.5f})")
            verdict = "beats every other controller" if not not_beaten else "does not beat all"
            text = f"- {header}: ARNAC ({arnac[j]:.5f}) {verdict}"
            if beaten:
                text += f"; lower RMSE than {', '.join(beaten)}"
            if not_beaten:
                text += f"; higher than {', '.join(not_beaten)}"
            lines.append(text + ".")
    else:
        lines.append("- No ARNAC row (ACROA not run, or every seed diverged).")
    pretrain = metrics.get("pretrain", {})
    if len(pretrain) > 1 and "acroa" in pretrain:
        means = {m: _mean_std(p.get("objective_per_seed", []))[0] for m, p in pretrain.items()}
        ranked = sorted((v, m) for m, v in means.items() if v is not None)
        if ranked:
            order = " < ".join(f"{m} ({v:.3e})" for v, m in ranked)
            best = ranked[0][1]
            answer = "yes" if best == "acroa" else f"no: {best} reaches a lower mean J"
            lines.append(
                f"- Does ACROA find the best initial network at these budgets? {answer} "
                f"(mean best J: {order})."
            )
    return lines


def summary_table(metrics: Mapping[str, Any]) -> str:
    """The RMSE table as aligned plain text (stdout), one column per joint."""
    header = ("controller", *(f"RMSE {h}" for h in joint_headers(metrics)), "note")
    rows = [header, *rmse_rows(metrics)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    if any("±" in cell for row in rows[1:] for cell in row):
        lines.append(STD_NOTE)
    return "\n".join(lines)
