"""What a run writes in words: the RMSE table (results.md and the stdout summary), the
pretraining and ablation tables, and the paper's claims answered from them.

Any number of joints n, read from a run's :class:`~arnac_torch.pipeline.results.RunMetrics`
(what :mod:`arnac_torch.pipeline.train` writes as ``metrics.json``).

Why over 500 lines: every table a run prints or writes, and the paper's claims answered from
them, read from the typed results.
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
from collections.abc import Mapping, Sequence

from ..controllers.registry import Variant
from ..pipeline import ablation
from ..pipeline.results import (
    ControllerResult,
    OptimiserHistory,
    PlantInfo,
    RunMetrics,
    ScenarioInfo,
)
from .margins import margins_markdown
from .markdown import (
    _is_number,
    _linear_part_rows,
    _markdown_table,
    _number,
    joint_count,
    joint_headers,
)
from .stats import mean_std
from .style import controller_title, method_controller
from .tuning import tuning_markdown

STD_NOTE = (
    "± is the sample standard deviation (n − 1 in the denominator) over the seeds whose "
    "rollout did not diverge; the value before it is their mean."
)


def _fmt(mean: float | None, std: float | None = None) -> str:
    if mean is None or not _is_number(mean):
        return "—"
    if not math.isfinite(mean):
        return "inf"
    if std is not None and _is_number(std) and math.isfinite(std):
        return f"{mean:.5f} ± {std:.5f}"
    return f"{mean:.5f}"


def rmse_rows(metrics: RunMetrics) -> list[tuple[str, ...]]:
    """(controller, joint 1, ..., joint n, note) for every controller in ``metrics``.

    A cell is ``mean ± sample std`` over the non-diverged seeds for a multi-seed controller,
    ``—`` where the controller has no RMSE (``rmse`` null: every seed diverged).
    """
    n = joint_count(metrics)
    rows = []
    for name, entry in metrics.controllers.items():
        rmse, std = entry.rmse, entry.rmse_std
        cells = [_fmt(rmse[j] if rmse else None, std[j] if std else None) for j in range(n)]
        seeds = entry.seeds or []
        diverged = [t for t in entry.diverged_at if t is not None]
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
            total = entry.runs
            every = "all " if len(diverged) == total and total > 1 else ""
            notes.append(f"{every}{len(diverged)} diverged (first at t = {min(diverged):.3f} s)")
        rows.append((controller_title(name, long=True), *cells, "; ".join(notes)))
    return rows


def describe_scenario(scenario: ScenarioInfo, horizon: float) -> str:
    """One line on the perturbations that actually act within ``horizon``: the payload event
    (a point mass added at a link, eq. 29 generalised) and the disturbance."""
    parts = ["friction from 0 s" if scenario.friction else "no friction"]

    def active(t: float | None) -> bool:
        return t is not None and t < horizon  # an event at T never starts a step

    t_mass = scenario.payload_time
    link = scenario.payload_link or "the end link"
    if active(t_mass):
        parts.append(f"+{scenario.payload_mass} kg at {link} from {t_mass} s")
    else:
        parts.append("no payload change")
    t_dist = scenario.disturbance_time
    parts.append(f"disturbance from {t_dist} s" if active(t_dist) else "no disturbance")
    if scenario.noise is not None:
        parts.append(f"noise σ_q = {scenario.noise.q} rad, σ_q̇ = {scenario.noise.qd} rad/s")
    if scenario.quantisation is not None:
        parts.append(f"encoder resolution {scenario.quantisation.q} rad")
    if scenario.delay:
        parts.append(f"actuation delay {scenario.delay} period{'s' * (scenario.delay > 1)}")
    return ", ".join(parts)


def discretisation_lines(metrics: RunMetrics) -> list[str]:
    """The table's discretisation error, per controller (``sim.reference_substeps``)."""
    rows = {k: v.discretisation for k, v in metrics.controllers.items() if v.discretisation}
    if not rows:
        return []
    parts = []
    for name, d in rows.items():
        shown = "diverged" if d.relative_error is None else f"{max(d.relative_error):.2g}"
        parts.append(f"{controller_title(name)} {shown}")
    substeps = next(iter(rows.values())).reference_substeps
    return [
        "",
        f"Discretisation error of this table (the largest joint's |RMSE − RMSE_ref| / RMSE_ref "
        f"against a rerun at {substeps} plant substeps per period): " + ", ".join(parts) + ".",
    ]


def robust_note(metrics: RunMetrics) -> str:
    """What pretraining and tuning scored on, where it was a distribution (else nothing)."""
    r = metrics.scenario.randomize
    if r is None or r.draws == 0:
        return ""
    how = "mean" if r.objective == "mean" else f"CVaR at α = {r.cvar_alpha:g} (mean of the worst)"
    return (
        f" Robust training: each candidate's J is the {how} over K = {r.draws} draws of "
        f"scenario.randomize (seed {r.seed}) of that model; the margins' failure rate is over "
        "held-out draws (margins.seed)."
    )


def model_error_lines(metrics: RunMetrics) -> list[str]:
    """One line on the plant's model error (factors against the design model), if any."""
    error = metrics.model_error
    if error is None:
        return []
    named = {f.name: getattr(error, f.name) for f in dataclasses.fields(error)}
    off = [f"{k} ×{v}" for k, v in named.items() if v != 1.0]
    return [
        "Plant model error (factors against the design model that CTC and pretraining use): "
        + ", ".join(off)
        + ".",
        "",
    ]


def _objective(value: float | None) -> str:
    """A J; null in metrics.json (inf in the run): every candidate diverged."""
    if value is None or not math.isfinite(value):
        return "inf (diverged)"
    return f"{value:.4e}"


def plant_markdown(metrics: RunMetrics) -> list[str]:
    """The plant's stiffness and substeps, and a warning for every controller that diverged
    (above the tables, so that a "—" in them is never the only sign)."""
    from ..sim.simulation import divergence_message

    lines = []
    st = metrics.stiffness
    if st:
        rate = f"{st.rate:.3g} 1/s (joint {st.joint})" if st.rate else "0 (no damping)"
        step = st.stable_step
        finite = step is not None and math.isfinite(step)  # null in metrics.json: no limit
        limit = f"< {step * 1e3:.3g} ms" if finite else "of any size"
        lines += [
            f"Plant stiffness: fastest damped mode {rate}; {st.integrator} is stable on it for "
            f"plant steps {limit}; {st.substeps} substep(s) of {st.plant_step * 1e3:.3g} ms "
            "per control period.",
            "",
        ]
    for name, entry in metrics.controllers.items():
        warning = divergence_message(name, entry.diverged_at)
        if warning:
            lines += [f"> **Warning:** {warning}.", ">"]
    return lines[:-1] + [""] if lines and lines[-1] == ">" else lines


def results_markdown(metrics: RunMetrics, run_name: str) -> str:
    """The paper's Table 2 (which prints no numbers) for n joints, plus the pretraining table."""
    sim = metrics.sim
    rows = rmse_rows(metrics)
    lines = [f"# Results — {run_name}", ""]
    if metrics.robot.name:
        lines += [f"Robot: {metrics.robot.name} ({joint_count(metrics)} joints).", ""]
    lines += plant_markdown(metrics)
    lines += [
        f"Full scenario: T = {sim.T} s, dt = {sim.dt} s, {sim.integrator}, "
        f"{sim.dtype}; {describe_scenario(metrics.scenario, sim.T)}.",
        "",
        *model_error_lines(metrics),
        *plant_lines(metrics),
        "## RMSE (eq. 31, rad) — the paper's Table 2",
        "",
        *_markdown_table(["controller", *joint_headers(metrics), "note"], rows),
        "",
        (f"{STD_NOTE} " if any("±" in cell for row in rows for cell in row[1:-1]) else "")
        + "A diverged seed has no RMSE (it is listed in the note); “—” means every "
        "seed of that controller diverged.",
    ]
    lines += discretisation_lines(metrics)
    lines += limits_markdown(metrics) + compare_markdown(metrics)
    lines += margins_markdown(metrics.controllers)
    if metrics.pretrain:
        lines += ["", *pretrain_markdown(metrics)]
    if ablation.is_ablation(metrics.controllers):
        lines += ["", *ablation_markdown(metrics)]
    if metrics.tune:
        lines += ["", *tuning_markdown(metrics)]
    lines += ["", *claims_markdown(metrics)]
    return "\n".join(lines) + "\n"


def best_at(history: OptimiserHistory, key: str, limit: float) -> float | None:
    """Best-so-far J of one run once ``history.<key>`` (evaluations or seconds) reached at most
    ``limit``; None if the run had evaluated nothing by then."""
    best = None
    for x, j in zip(getattr(history, key) or [], history.best, strict=False):
        if x is None or x > limit * (1 + 1e-9):
            break
        best = j
    return best


def pretrain_markdown(metrics: RunMetrics) -> list[str]:
    """The optimiser comparison: J over seeds at the budget and at equal wall time, with the
    deployed RMSE of each method's networks."""
    pretrain = metrics.pretrain
    n = joint_count(metrics)
    histories = {m: p.history_per_seed for m, p in pretrain.items()}
    # equal wall time: what every method had reached when the fastest run of all had finished
    ends = [h.seconds[-1] for hs in histories.values() for h in hs if h.seconds]
    t_equal = min(ends) if ends else None
    rows = []
    for method, p in pretrain.items():
        mean, std = mean_std(p.objective_per_seed)
        rmse = _rmse_of(metrics.controllers, method_controller(method), n)
        at_t = [best_at(h, "seconds", t_equal) for h in histories[method]] if t_equal else []
        mean_t, std_t = mean_std(at_t)
        evals = p.evaluations_per_seed
        seconds = p.seconds
        per_seed = ", ".join(_objective(j) for j in p.objective_per_seed)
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
    several = any(len(p.objective_per_seed) > 1 for p in pretrain.values())
    header = [
        "method",
        "best J (mean ± std over seeds)" if several else "best J",
        "J per seed",
        "evaluations per seed",
        "wall s (all seeds)",
        f"J at equal wall time ({t_equal:.1f} s)" if t_equal else "J at equal wall time",
        *(f"deployed RMSE {h}" for h in joint_headers(metrics)),
    ]
    r = metrics.scenario.randomize
    robust = r is not None and r.draws > 0
    on = f"K = {r.draws} draws of scenario.randomize" if robust else "design model"
    return [
        f"## Pretraining ({on})",
        "",
        *_markdown_table(header, rows),
        "",
        "J = mean over the samples of ‖ε‖²/2 [rad²] on the design model (no payload change, no "
        "disturbance)."
        + robust_note(metrics)
        + " Each method had the budget in objective evaluations shown (a forward + "
        "backward pass of the gradient method over S starts counts S); the seeds of one method "
        "run in lockstep, so their wall time is shared. “J at equal wall time”: the best J each "
        "run had reached when the fastest method's runs ended. The deployed RMSE is over the "
        "full scenario, mean over the seeds' networks." + (f" {STD_NOTE}" if several else ""),
    ]


def _rmse_of(controllers: Mapping[str, ControllerResult], name: str, n: int) -> list:
    """Controller ``name``'s RMSE per joint; n Nones when it is absent or every seed diverged."""
    entry = controllers.get(name)
    return list(entry.rmse) if entry is not None and entry.rmse else [None] * n


def _change(value: float | None, reference: float | None) -> str:
    """The relative RMSE change from ``reference`` to ``value`` (−: ``value`` tracks better)."""
    if not (_is_number(value) and _is_number(reference)) or not reference:
        return "—"
    return f"{100.0 * (value / reference - 1.0):+.1f} %"


def ablation_markdown(metrics: RunMetrics) -> list[str]:
    """The ablation (:mod:`arnac_torch.pipeline.ablation`): RMSE per step, what each step changes,
    every controller's linear feedback side by side, and the PD comparison in those terms."""
    controllers = metrics.controllers
    headers = joint_headers(metrics)
    n = len(headers)

    def rmse(name: str) -> list[float | None]:
        return _rmse_of(controllers, name, n)

    rows = []
    steps = ablation.steps_present(controllers)
    for i, step in enumerate(steps, 1):
        entry = controllers[step.name]
        std = entry.rmse_std
        cells = [_fmt(rmse(step.name)[j], std[j] if std else None) for j in range(n)]
        rows.append((str(i), controller_title(step.name, long=True), *cells, step.adds))
    for name in ("pd", "ctc"):
        if name in controllers:
            cells = [_fmt(v) for v in rmse(name)]
            rows.append(
                ("ref.", controller_title(name, long=True), *cells, "the config's own gains")
            )
    lines = [
        "## Ablation — where the adaptive controller's tracking comes from",
        "",
        "Every step is eq. 20 (with the eq. 22 update) at the same gains as ARNAC, with terms "
        "switched off (`arnac_torch.pipeline.ablation`); the reference rows use their own gains.",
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
    controllers = metrics.controllers
    if not all(name in controllers for name in ("pd", "pd_matched", "arnac")):
        return []
    pd_part = controllers["pd"].linear_part
    arnac_part = controllers["arnac"].linear_part
    lines = ["", "The PD comparison, joint by joint:", ""]
    for j, header in enumerate(headers):
        pd, matched, arnac = rmse("pd")[j], rmse("pd_matched")[j], rmse("arnac")[j]
        if not all(_is_number(v) for v in (pd, matched, arnac)):
            lines.append(f"- {header}: a controller diverged; no comparison.")
            continue
        ratio = ""
        if pd_part is not None and arnac_part is not None:
            k_pd, k_arnac = pd_part.stiffness[j], arnac_part.stiffness[j]
            d_pd, d_arnac = pd_part.damping[j], arnac_part.damping[j]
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


def claims_markdown(metrics: RunMetrics) -> list[str]:
    """The paper's claims, answered in words from the tables above (whatever the answer)."""
    everything = metrics.controllers
    lines = ["## What the tables say", ""]
    lines += _beats(everything, "arnac", "ARNAC", tuned=False, headers=joint_headers(metrics))
    if "arnac_tuned" in everything:
        lines += _beats(
            everything, "arnac_tuned", "ARNAC tuned", tuned=True, headers=joint_headers(metrics)
        )
    pretrain = metrics.pretrain
    if len(pretrain) > 1 and "acroa" in pretrain:
        means = {m: mean_std(p.objective_per_seed)[0] for m, p in pretrain.items()}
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


def _beats(
    everything: Mapping[str, ControllerResult],
    name: str,
    shown: str,
    *,
    tuned: bool,
    headers: list[str],
) -> list[str]:
    """Per joint, which controllers ``name`` tracks better than: the defaults (``tuned``
    False) or the other tuned rows (every controller's gains tuned at the same budget)."""
    controllers = {k: v for k, v in everything.items() if Variant.parse(k).tuned == tuned}
    rmse = controllers[name].rmse if name in controllers else None
    if not rmse:
        return [f"- No {shown} row (not run, or every seed diverged)."]
    lines = []
    against = " (every controller's gains tuned at one budget)" if tuned else ""
    for j, header in enumerate(headers):
        beaten, not_beaten = [], []
        for other_name, entry in controllers.items():
            other = entry.rmse
            if other_name == name:
                continue
            if not other or other[j] is None:
                beaten.append(f"{other_name} (diverged)")
            elif rmse[j] < other[j]:
                beaten.append(f"{other_name} ({other[j]:.5f})")
            else:
                not_beaten.append(f"{other_name} ({other[j]:.5f})")
        verdict = "beats every other controller" if not not_beaten else "does not beat all"
        text = f"- {header}: {shown} ({rmse[j]:.5f}) {verdict}{against}"
        if beaten:
            text += f"; lower RMSE than {', '.join(beaten)}"
        if not_beaten:
            text += f"; higher than {', '.join(not_beaten)}"
        lines.append(text + ".")
    return lines


def _aligned(rows: Sequence[Sequence[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]


def summary_table(metrics: RunMetrics, width: int = 100) -> str:
    """The RMSE table as aligned plain text (stdout) in at most ``width`` columns, whatever
    the number of joints: one column per joint with the notes beside them when that fits,
    else the joints in blocks of columns that fit and the notes listed below."""
    headers = joint_headers(metrics)
    rows = rmse_rows(metrics)
    wide = _aligned([("controller", *(f"RMSE {h}" for h in headers), "note"), *rows])
    if max(len(line) for line in wide) <= width:
        lines = wide
    else:
        lines = ["RMSE (eq. 31) [rad]"]
        first = max(len(r[0]) for r in [("controller",), *rows])
        columns = [max(len(h), *(len(r[1 + j]) for r in rows)) for j, h in enumerate(headers)]
        block: list[int] = []
        blocks = []
        for j in range(len(columns)):
            if block and first + sum(columns[k] + 2 for k in [*block, j]) > width:
                blocks.append(block)
                block = []
            block.append(j)
        blocks.append(block)
        for block in blocks:
            lines += [
                "",
                *_aligned(
                    [
                        ("controller", *(headers[j] for j in block)),
                        *((r[0], *(r[1 + j] for j in block)) for r in rows),
                    ]
                ),
            ]
        notes = [(r[0], r[-1]) for r in rows if r[-1]]
        if notes:
            lines += ["", "notes:"]
            for name, note in notes:
                lines += textwrap.wrap(
                    f"{name}: {note}", width, initial_indent="  ", subsequent_indent="    "
                )
    if any("±" in cell for row in rows for cell in row[1:-1]):
        lines += textwrap.wrap(STD_NOTE, width)
    return "\n".join(lines)


# -- the plant (plant section of the config) ---------------------------------------------------
def describe_plant(plant: PlantInfo) -> str:
    """One phrase on a plant entry of metrics.json (engine, friction, limits)."""
    engine = {"torch": "this package's model", "mujoco": "MuJoCo"}.get(plant.engine, "?")
    limits = plant.torque_limits
    torque = (
        "no torque limits"
        if limits is None
        else "|τ| ≤ " + ", ".join("∞" if v is None else f"{v:g}" for v in limits) + " N·m"
    )
    return (
        f"{engine} ({plant.engine}, {plant.integrator}), "
        f"{plant.friction} friction, {torque}, joint limits {plant.joint_limits}"
    )


def plant_lines(metrics: RunMetrics) -> list[str]:
    """``Plant: ...`` (the first controller's; every controller of a run has the same)."""
    plants = [e.plant for e in metrics.controllers.values()]
    return [f"Plant: {describe_plant(plants[0])}.", ""] if plants else []


def limits_markdown(metrics: RunMetrics) -> list[str]:
    """Peak |τ| and saturation per controller and joint (when the plant has torque limits),
    and the first joint-range exits (when plant.joint_limits is on)."""
    entries = {k: v for k, v in metrics.controllers.items() if v.peak_torque}
    if not entries:
        return []
    headers = joint_headers(metrics)
    limited = any(v.saturation is not None for v in entries.values())
    lines = ["", "## Torques" + (" and saturation" if limited else ""), ""]
    rows = []
    for name, v in entries.items():
        sat = v.saturation
        cells = [
            f"{peak:.4g}" + (f" ({100 * sat[j]:.3g} %)" if sat is not None else "")
            for j, peak in enumerate(v.peak_torque)
        ]
        rows.append((controller_title(name, long=True), *cells))
    lines += _markdown_table(["controller", *headers], rows)
    lines += [
        "",
        "Peak |τ| applied (N·m) over every sample and seed"
        + (", with the fraction of samples at the torque limit." if limited else "."),
    ]
    exits = {k: v.joint_limit_exit for k, v in entries.items() if v.joint_limit_exit is not None}
    if exits:
        rows = [
            (controller_title(k, long=True), *("—" if t is None else f"{t:g} s" for t in ts))
            for k, ts in exits.items()
        ]
        lines += ["", "First sample outside the joint range (— : never):", ""]
        lines += _markdown_table(["controller", *headers], rows)
    return lines


def compare_markdown(metrics: RunMetrics) -> list[str]:
    """plant.compare: each controller's RMSE per joint on the run's engine and on every other
    engine, side by side, with the relative difference (other − this) / this."""
    compare = metrics.compare or {}
    if not compare:
        return []
    main = metrics.engine()
    headers = joint_headers(metrics)
    lines = []
    for engine, entries in compare.items():
        rows = []
        for name, entry in metrics.controllers.items():
            other = entries.get(name)
            a, b = entry.rmse, other.rmse if other is not None else None
            for j, header in enumerate(headers):
                x = a[j] if a else None
                y = b[j] if b else None
                rel = "—" if x is None or y is None or x == 0 else f"{(y - x) / x:+.2e}"
                rows.append((controller_title(name, long=True), header, _fmt(x), _fmt(y), rel))
        lines += [
            "",
            f"## RMSE on two plants: {main} and {engine}",
            "",
            *_markdown_table(["controller", "joint", main, engine, "relative difference"], rows),
            "",
            f"{main}: {describe_plant(_first_plant(metrics.controllers))}; "
            f"{engine}: {describe_plant(_first_plant(entries))}. The relative difference is "
            f"({engine} − {main}) / {main} of the (seed-mean) RMSE.",
        ]
    return lines


def _first_plant(entries: Mapping[str, ControllerResult]) -> PlantInfo:
    return next(iter(entries.values())).plant
