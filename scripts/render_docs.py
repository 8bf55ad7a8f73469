"""Render the documentation's generated parts from the committed result files.

Every number of a results page, of the performance page and of the README's table is written
by this script, never by hand. A page holds prose plus generated regions:

    <!-- generated: KEY -->
    ... written by this script ...
    <!-- end generated: KEY -->

KEY names a block (a function below) and its argument, e.g. ``rmse:paper`` is the RMSE table
of ``docs/results/paper/metrics.json``. ``python scripts/render_docs.py`` rewrites every region
of README.md and docs/**/*.md; ``--check`` writes nothing and exits 1 naming the pages that are
out of date (tests/test_docs_site.py does the same in memory).

Result files: ``docs/results/<name>/`` holds what one command wrote (``metrics.json``,
``results.md``, ``config.yaml``; a sweep's ``summary.md`` and ``results.csv``) and
``provenance.json`` (the command, the commit, the date, torch, the machine and its load).
``python scripts/render_docs.py collect NAME RUN_DIR --command "..."`` copies a run's files
there and writes its provenance. The bench JSON is ``docs/bench/*.json``.

The result tables read files only (standard library: JSON, CSV), so they move when a result
file does, not when the code does. One block lists the code's own registry of builtin robots
(``arnac_torch.robots.urdf.BUILTIN_ROBOTS``), so that the docs name no robot the code lacks.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import platform
import re
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
RESULTS = DOCS / "results"
BENCH = DOCS / "bench"

REGION = re.compile(
    r"(<!-- generated: (?P<key>[^ ]+?) -->\n)(?P<body>.*?)(<!-- end generated: (?P=key) -->)",
    re.S,
)

#: How each controller is named in the tables (presentation only).
LABELS = {
    "ctc": "CTC (eq. 32, nominal model)",
    "pd": "PD (eq. 34)",
    "pd_matched": "PD with K_p = KΛ, K_d = K",
    "linear": "linear Kδ",
    "robust": "Kδ + (k_σ + k_u) sgn δ",
    "nnbc": "NNBC (random init)",
    "nnbc_frozen": "NNBC frozen (X = 0)",
    "arnac": "ARNAC (ACROA init)",
    "arnac_frozen": "ARNAC frozen (X = 0)",
    "grad": "grad (gradient init)",
    "grad_frozen": "grad frozen (X = 0)",
    "cmaes": "CMA-ES init",
    "de": "differential-evolution init",
    "random": "random-search init",
}
METHODS = {
    "acroa": "ACROA",
    "cmaes": "CMA-ES (pycma)",
    "de": "differential evolution (scipy)",
    "random": "random search",
    "grad": "gradient (Adam, BPTT)",
}
#: The method whose networks a controller deploys (ACROA's is ARNAC).
METHOD_CONTROLLER = {"acroa": "arnac"}

#: The ablation's steps, in the order that tells the story (arnac_torch.pipeline.ablation).
ABLATION_STEPS = [
    ("1", "linear", "Kδ = K(ε̇ + Λε) alone: the linear feedback every RBF controller shares"),
    ("2", "robust", "+ the robust term (k_σ + k_u) sgn δ"),
    ("3", "pd_matched", "the same linear law written as PD (a check: equals step 1)"),
    ("4", "nnbc_frozen", "+ a random network Ŵᵀφ, never adapted"),
    ("5", "arnac_frozen", "+ the ACROA network, never adapted"),
    ("6", "nnbc", "random network + online adaptation (eq. 22): the paper's NNBC"),
    ("7", "arnac", "ACROA network + online adaptation: the full method"),
    ("8", "grad_frozen", "+ the gradient-pretrained network, never adapted"),
    ("9", "grad", "gradient-pretrained network + online adaptation"),
    ("ref.", "pd", "PD at the paper's gains"),
    ("ref.", "ctc", "CTC at the paper's gains"),
]


# -- reading -------------------------------------------------------------------------------------
def read_json(path: Path):
    return json.loads(path.read_text(encoding="utf-8"))


def metrics(name: str) -> dict:
    return read_json(RESULTS / name / "metrics.json")


def provenance(name: str) -> dict:
    return read_json(RESULTS / name / "provenance.json")


def rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


# -- formatting ----------------------------------------------------------------------------------
def num(x: float | None, digits: int = 5) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:.{digits}f}"


def sci(x: float | None, digits: int = 3) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    return f"{x:.{digits}e}"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def rmse_cell(entry: dict, j: int, digits: int = 5) -> str:
    """Mean RMSE of joint j, with ± the sample std over seeds when the controller has seeds."""
    value = entry["rmse"][j]
    std = entry.get("rmse_std")
    if std is not None and value is not None and len(entry.get("seeds", [])) > 1:
        return f"{num(value, digits)} ± {num(std[j], digits)}"
    return num(value, digits)


def seeds_note(entry: dict) -> str:
    seeds = entry.get("seeds") or []
    diverged = [
        s for s, t in zip(seeds, entry.get("diverged_at") or [], strict=False) if t is not None
    ]
    note = f"{len(seeds)} seeds" if len(seeds) > 1 else ""
    if diverged:
        note += f"; diverged: seeds {', '.join(map(str, diverged))}"
    return note


def rel_change(new: float, old: float) -> str:
    return f"{100 * (new - old) / old:+.1f} %"


def bold_min(cells: list[str], values: list[float | None], j: int, best: float) -> str:
    return f"**{cells[j]}**" if values[j] is not None and values[j] == best else cells[j]


# -- blocks --------------------------------------------------------------------------------------
def block_provenance(name: str, what: str = "Produced", base: str = "") -> str:
    """One paragraph: which command, commit, date, machine and load produced a result; links
    relative to a results page, or to ``base`` (a page elsewhere: ``../results/``)."""
    p = provenance(name)
    files = ", ".join(
        f"[`{f}`]({base}{name}/{f})" for f in p["files"] if (RESULTS / name / f).is_file()
    )
    wall = f"{p['wall_seconds']:.0f} s wall" if p.get("wall_seconds") is not None else ""
    return (
        f"{what} by `{p['command']}` at commit `{p['commit'][:10]}` on {p['date']} "
        f"(torch {p['torch']}; {p['machine']}; {wall}, {p['load']}). "
        f"Files: {files}.\n"
    )


def block_rmse(name: str, digits: str = "5", *only: str) -> str:
    """The RMSE table (eq. 31, rad) of a run: one row per controller, one column per joint
    (``rmse:NAME,DIGITS,ctrl,ctrl,...``: only those controllers, in that order)."""
    m = metrics(name)
    ctrls = m["controllers"]
    digits = int(digits)
    names = [c for c in (only or ctrls) if c in ctrls]
    joints = m["robot"]["dof"]
    header = ["controller"] + [f"joint {j + 1}" for j in range(joints)] + ["seeds"]
    rows = []
    for c in names:
        e = ctrls[c]
        rows.append(
            [LABELS.get(c, c)] + [rmse_cell(e, j, digits) for j in range(joints)] + [seeds_note(e)]
        )
    return table(header, rows) + (
        "\nRMSE in rad over the full scenario; ± is the sample standard deviation over the "
        "seeds (n − 1); “—”: every seed diverged.\n"
    )


def block_rmse_wide(name: str, digits: str = "4") -> str:
    """RMSE per joint of a many-joint robot, the lowest of each joint in bold."""
    m = metrics(name)
    digits = int(digits)
    ctrls = m["controllers"]
    n = m["robot"]["dof"]
    best = [min(e["rmse"][j] for e in ctrls.values() if e["rmse"][j] is not None) for j in range(n)]
    rows = []
    for c, e in ctrls.items():
        cells = [num(e["rmse"][j], digits) for j in range(n)]
        cells = [bold_min(cells, e["rmse"], j, best[j]) for j in range(n)]
        rows.append([LABELS.get(c, c)] + cells + [seeds_note(e)])
    header = ["controller"] + [f"j{j + 1}" for j in range(n)] + ["seeds"]
    return table(header, rows) + (
        f"\nRMSE in rad (mean over seeds), {m['robot']['name']} to `{m['robot']['end_link']}`; "
        "bold: the lowest of each joint.\n"
    )


def block_pretrain(name: str) -> str:
    """Each pretraining method: best J, evaluations, wall seconds, deployed RMSE."""
    m = metrics(name)
    rows = []
    for method, p in m["pretrain"].items():
        per_seed = p.get("objective_per_seed") or []
        finite = [j for j in per_seed if j is not None and math.isfinite(j)]
        mean = sum(finite) / len(finite) if finite else None
        std = (
            math.sqrt(sum((j - mean) ** 2 for j in finite) / (len(finite) - 1))
            if len(finite) > 1
            else None
        )
        ctrl = m["controllers"].get(METHOD_CONTROLLER.get(method, method), {})
        deployed = [num(v, 5) for v in ctrl.get("rmse", [])]
        evals = p.get("evaluations_per_seed") or []
        rows.append(
            [
                METHODS.get(method, method),
                sci(p["best_objective"]),
                f"{sci(mean)} ± {sci(std, 1)}" if std is not None else sci(mean),
                f"{min(evals)}–{max(evals)}"
                if evals and min(evals) != max(evals)
                else (str(evals[0]) if evals else "—"),
                f"{p['seconds']:.1f}",
                " / ".join(deployed),
            ]
        )
    header = [
        "method",
        "best J",
        "J over seeds (mean ± std)",
        "evaluations per seed",
        "wall s (all seeds)",
        "deployed RMSE (rad, per joint)",
    ]
    return table(header, rows) + (
        "\nJ = mean over the samples of ‖ε‖²/2 [rad²] on the design model over "
        "`pretrain.horizon` (no payload change, no disturbance). The wall seconds are those of "
        "the run above, on its machine and load (its provenance).\n"
    )


def block_paper_findings(name: str = "paper") -> str:
    """The paper's claim joint by joint, computed from the RMSE table."""
    c = metrics(name)["controllers"]
    lines = []
    for j in range(len(c["arnac"]["rmse"])):
        a = c["arnac"]["rmse"][j]
        beaten = [
            k for k in c if k != "arnac" and c[k]["rmse"][j] is not None and c[k]["rmse"][j] < a
        ]
        verdict = (
            "ARNAC has the lowest RMSE"
            if not beaten
            else f"ARNAC is beaten by {', '.join(LABELS.get(k, k) for k in beaten)}"
        )
        lines.append(
            f"- joint {j + 1}: {verdict}; against NNBC {rel_change(a, c['nnbc']['rmse'][j])}, "
            f"against PD {rel_change(a, c['pd']['rmse'][j])}, "
            f"against CTC {rel_change(a, c['ctc']['rmse'][j])}."
        )
    return "\n".join(lines) + "\n"


def block_ablation(name: str = "ablation") -> str:
    m = metrics(name)
    c = m["controllers"]
    rows = [
        [step, f"`{key}`", rmse_cell(c[key], 0), rmse_cell(c[key], 1), what]
        for step, key, what in ABLATION_STEPS
        if key in c
    ]
    return table(["step", "controller", "joint 1", "joint 2", "what it adds"], rows) + (
        "\nRMSE in rad; ± the sample standard deviation over seeds (nnbc: "
        f"{len(c['nnbc']['seeds'])}, the pretrained ones: {len(c['arnac']['seeds'])}).\n"
    )


def block_ablation_changes(name: str = "ablation") -> str:
    c = metrics(name)["controllers"]
    pairs = [
        ("robust", "linear", "the sgn term"),
        ("nnbc_frozen", "robust", "a random network, never adapted"),
        ("arnac_frozen", "robust", "the ACROA network, never adapted"),
        ("nnbc", "nnbc_frozen", "adapting the random network"),
        ("arnac", "arnac_frozen", "adapting the ACROA network"),
        ("arnac", "nnbc", "ACROA pretraining over a random start"),
        ("grad", "arnac", "gradient over ACROA pretraining"),
        ("pd_matched", "pd", "PD at the adaptive law's linear gains instead of the paper's"),
    ]
    lines = [
        f"- `{a}` vs `{b}` ({what}): joint 1 {rel_change(c[a]['rmse'][0], c[b]['rmse'][0])}, "
        f"joint 2 {rel_change(c[a]['rmse'][1], c[b]['rmse'][1])}."
        for a, b, what in pairs
        if a in c and b in c
    ]
    return "\n".join(lines) + "\n"


#: The titles the command line prints (arnac_torch.report), for the first-run block.
CONSOLE_LABELS = {
    "ctc": "CTC (eq. 32)",
    "pd": "PD (eq. 34)",
    "nnbc": "NNBC (random init)",
    "arnac": "ARNAC (ACROA init)",
    "grad": "grad (gradient init)",
}


def block_console(name: str = "quick") -> str:
    """The last lines a run prints (its RMSE table and pretraining lines), times as '…'."""
    m = metrics(name)
    n = m["robot"]["dof"]
    rows = [("controller", *(f"RMSE joint {j + 1}" for j in range(n)), "note")]
    for c, e in m["controllers"].items():
        seeds = e.get("seeds") or []
        note = (
            f"mean ± sample std over {len(seeds)} seeds"
            if len(seeds) > 1
            else f"seed {seeds[0]}"
            if seeds
            else ""
        )
        cells = [rmse_cell(e, j) for j in range(n)]
        rows.append((CONSOLE_LABELS.get(c, c), *cells, note))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    for method, p in m["pretrain"].items():
        lines.append(
            f"pretrain {method}: best J = {p['best_objective']:.4e}, "
            f"{p['evaluations']} evaluations, … s"
        )
    lines.append(f"total … s; results in runs/{name}-<timestamp>")
    return "```text\n" + "\n".join(lines) + "\n```\n"


def block_builtin_robots() -> str:
    """Every name ``load_robot`` and ``robot.urdf`` accept (the code's registry)."""
    sys.path.insert(0, str(ROOT))
    try:
        from arnac_torch.robots.urdf import BUILTIN_ROBOTS
    finally:
        sys.path.remove(str(ROOT))
    rows = [
        [f"`{name}`", f"`{b.end_link}`", b.package, b.description]
        for name, b in BUILTIN_ROBOTS.items()
    ]
    return table(["name", "default end link", "URDF from", "what"], rows)


def block_tuned(name: str = "tuned", digits: str = "4") -> str:
    """Default → tuned RMSE per controller and joint, and which tuned gains hit the box."""
    m = metrics(name)
    c, tune = m["controllers"], m.get("tune", {})
    n, digits = m["robot"]["dof"], int(digits)
    rows = []
    for base, t in tune.items():
        if base not in c or f"{base}_tuned" not in c:
            continue
        d, tuned = c[base]["rmse"], c[f"{base}_tuned"]["rmse"]
        edge = [
            g
            for g, flags in t.get("on_edge", {}).items()
            if (any(flags) if isinstance(flags, list) else flags)
        ]
        rows.append(
            [LABELS.get(base, base)]
            + [f"{num(d[j], digits)} → {num(tuned[j], digits)}" for j in range(n)]
            + [
                sci(t["default_objective"], 2) + " → " + sci(t["best_objective"], 2),
                ", ".join(edge) or "none",
            ]
        )
    first = next(iter(tune.values()), {})
    limits = first.get("torque_limits")
    return table(
        ["controller"]
        + [f"joint {j + 1}" for j in range(n)]
        + ["J default → tuned", "gains on the box edge"],
        rows,
    ) + (
        f"\nRMSE in rad, default gains → tuned (adaptive laws: mean over their networks, the same "
        f"networks as the default row). Tuned by `{first.get('method')}` at "
        f"{first.get('budget_per_seed')} evaluations per seed × {len(first.get('seeds', []))} "
        f"seeds on the design model over {first.get('horizon')} s; torque limits: "
        f"{limits if limits is not None else 'none'}.\n"
    )


def block_tuned_findings(name: str = "tuned") -> str:
    """Per joint: which tuned controller tracks best, and ARNAC's margin over the others."""
    m = metrics(name)
    c = m["controllers"]
    tuned = {k[: -len("_tuned")]: v for k, v in c.items() if k.endswith("_tuned")}
    lines = []
    for j in range(m["robot"]["dof"]):
        ranked = sorted(tuned, key=lambda k: tuned[k]["rmse"][j])
        best = ranked[0]
        a = tuned["arnac"]["rmse"][j] if "arnac" in tuned else None
        others = ", ".join(
            f"{k} {rel_change(tuned[k]['rmse'][j], a)}" for k in ranked if k != "arnac"
        )
        lines.append(
            f"- joint {j + 1}: the best tuned controller is `{best}` "
            f"({num(tuned[best]['rmse'][j], 4)} rad); the others relative to tuned ARNAC: "
            f"{others}."
        )
    return "\n".join(lines) + "\n"


def _bench(name: str) -> dict:
    return read_json(BENCH / f"{name}.json")


def _value(x: float | None, unit: str = "") -> str:
    return "—" if x is None else f"{x:.3g}"


def block_bench(name: str = "quick_pointwise") -> str:
    """Every row of one bench JSON: its variants' values, divergences, the NumPy ratio."""
    d = _bench(name)
    rows = []
    for r in d["rows"]:
        for variant, v in r.get("variants", {}).items():
            extra = []
            if v.get("vs_numpy") is not None:
                extra.append(f"{v['vs_numpy']:.0f}× the NumPy loop")
            if v.get("p99") is not None:
                extra.append(f"p99 {v['p99']:.3g}")
            if v.get("diverged"):
                extra.append(f"{v['diverged']} diverged")
            rows.append(
                [
                    f"`{r['row']}`",
                    r.get("what", ""),
                    variant,
                    f"{_value(v.get('value'), r.get('unit', ''))} {r.get('unit', '')}",
                    f"B = {r.get('batch')}, T = {r.get('T')} s",
                    "; ".join(extra),
                ]
            )
    load = d.get("load_average", {})
    start = ", ".join(f"{x:.2f}" for x in load.get("start", []))
    end = ", ".join(f"{x:.2f}" for x in load.get("end", []))
    return table(["row", "what", "variant", "value", "size", "notes"], rows) + (
        f"\nFrom [`docs/bench/{name}.json`](bench/{name}.json): torch {d.get('torch')}, "
        f"{d.get('threads')} threads, {'--quick' if d.get('quick') else 'full'}; load average "
        f"(1, 5, 15 min) {start} at the start and {end} at the end; "
        f"{d.get('wall_seconds', 0):.0f} s wall for the whole benchmark.\n"
    )


def block_bench_history(*rows: str) -> str:
    """Selected rows across the committed bench files, oldest first."""
    prov = read_json(BENCH / "provenance.json")
    files = [f["file"][: -len(".json")] for f in prov["files"]]
    values: dict[str, dict[str, str]] = {row: {} for row in rows}
    units: dict[str, str] = {}
    for f in files:
        d = _bench(f)
        if "rows" not in d:  # the older layout: the compiled two-link rollouts only
            for r in d.get("rollout", []):
                key = f"two_link_nnbc_b{r['batch']}"
                if key in values:
                    values[key][f] = f"{r['molecule_steps_per_s']:.3g}"
            continue
        for r in d["rows"]:
            if r["row"] in values:
                variant = next(iter(r["variants"].values()))
                values[r["row"]][f] = _value(variant.get("value"), r.get("unit", ""))
                units[r["row"]] = r.get("unit", "")
    body = [
        [f"`{row}`", units.get(row, "")] + [values[row].get(f, "—") for f in files] for row in rows
    ]
    return table(["row", "unit", *files], body) + (
        "\nEach column is one committed `--quick` run ([provenance](bench/provenance.json)); "
        "the first variant of each row (the compiled one where a row has several).\n"
    )


def block_wins(name: str) -> str:
    """How many joints each controller has the lowest RMSE on."""
    m = metrics(name)
    c, n = m["controllers"], m["robot"]["dof"]
    wins = {k: 0 for k in c}
    for j in range(n):
        finite = {k: e["rmse"][j] for k, e in c.items() if e["rmse"][j] is not None}
        wins[min(finite, key=finite.get)] += 1
    ranked = sorted((k for k in wins if wins[k]), key=lambda k: -wins[k])
    parts = [f"`{k}` on {wins[k]} of {n} joints" for k in ranked]
    return (
        f"**Lowest RMSE per joint** ({m['robot']['name']}, `{name}.yaml`): "
        + ", ".join(parts)
        + ".\n"
    )


def block_optimiser_ranking(name: str) -> str:
    """The methods ordered by mean best J, and by deployed RMSE (mean over the joints)."""
    m = metrics(name)
    pre, c = m["pretrain"], m["controllers"]

    def mean_j(method: str) -> float:
        js = [j for j in pre[method]["objective_per_seed"] if j is not None]
        return sum(js) / len(js) if js else math.inf

    def deployed(method: str) -> float:
        rmse = c.get(METHOD_CONTROLLER.get(method, method), {}).get("rmse") or []
        return sum(rmse) / len(rmse) if rmse and None not in rmse else math.inf

    by_j = sorted(pre, key=mean_j)
    by_rmse = sorted(pre, key=deployed)
    return (
        "- By mean best J (lower first): "
        + " < ".join(f"{METHODS.get(k, k)} ({sci(mean_j(k))})" for k in by_j)
        + ".\n- By deployed RMSE, mean over the joints: "
        + " < ".join(f"{METHODS.get(k, k)} ({num(deployed(k), 5)})" for k in by_rmse)
        + ".\n"
    )


def _engines(m: dict) -> dict[str, dict]:
    """The run's own engine (its ``controllers``) first, then each of ``compare``."""
    own = next(iter(m["controllers"].values()))["plant"]["engine"]
    return {own: m["controllers"], **m["compare"]}


def block_compare(name: str) -> str:
    """RMSE per controller and joint on each engine of ``plant.compare``, and their relative
    difference (each other engine against the run's own)."""
    m = metrics(name)
    engines = _engines(m)
    first, *others = list(engines)
    n = m["robot"]["dof"]
    rows, worst = [], 0.0
    for c, e in engines[first].items():
        if not all(c in engines[o] for o in others):
            continue
        cells = [LABELS.get(c, c)]
        for j in range(n):
            a = e["rmse"][j]
            cells.append(num(a, 5))
            for other in others:
                b = engines[other][c]["rmse"][j]
                rel_diff = abs(b - a) / a if a and b is not None else math.inf
                worst = max(worst, rel_diff)
                cells += [num(b, 5), f"{rel_diff:.1e}"]
        rows.append(cells)
    header = ["controller"]
    for j in range(n):
        header.append(f"{first} j{j + 1}")
        for other in others:
            header += [f"{other} j{j + 1}", "relative difference"]
    return table(header, rows) + (
        f"\nRMSE in rad (mean over seeds); the largest relative difference between the engines "
        f"over every controller and joint: {worst:.1e}.\n"
    )


def block_include(path: str) -> str:
    """A committed result file's Markdown, without its title (e.g. a sweep's summary.md)."""
    text = (RESULTS / path).read_text(encoding="utf-8")
    lines = text.splitlines()
    if lines and lines[0].startswith("# "):
        lines = lines[1:]
    body = "\n".join(lines).strip()
    body = re.sub(r"^(#+) ", lambda h: "#" + h.group(1) + " ", body, flags=re.M)  # one level down
    return body + "\n"


def block_headline_tuned(name: str = "tuned") -> str:
    """One line: tuned ARNAC against the best other tuned controller, per joint."""
    c = metrics(name)["controllers"]
    tuned = {k[: -len("_tuned")]: v["rmse"] for k, v in c.items() if k.endswith("_tuned")}
    parts = []
    for j in range(len(tuned["arnac"])):
        rival = min((k for k in tuned if k != "arnac"), key=lambda k: tuned[k][j])
        parts.append(
            f"joint {j + 1} {rel_change(tuned['arnac'][j], tuned[rival][j])} against tuned "
            f"`{rival}`"
        )
    default = {k: c[k]["rmse"] for k in tuned}
    gaps = [
        rel_change(default["arnac"][j], default[k][j])
        for j in range(len(default["arnac"]))
        for k in ["pd"]
        if k in default
    ]
    return (
        f"**Tuned gains** (`{name}.yaml`): tuned ARNAC against the best other tuned "
        "controller: "
        + ", ".join(parts)
        + (f" (with the paper's gains, against PD: {', '.join(gaps)})" if gaps else "")
        + ".\n"
    )


def block_headline_compare(name: str = "sim2sim") -> str:
    """One line: the largest relative RMSE difference between the engines of a comparison."""
    m = metrics(name)
    engines = _engines(m)
    first, *others = list(engines)
    worst = max(
        abs(engines[o][c]["rmse"][j] - e["rmse"][j]) / e["rmse"][j]
        for o in others
        for c, e in engines[first].items()
        if c in engines[o]
        for j in range(len(e["rmse"]))
    )
    return (
        f"**Sim-to-sim** (`{name}.yaml`): the largest relative RMSE difference between {first} "
        f"and {', '.join(others)}, over every controller and joint: {worst:.1e}.\n"
    )


def _closed_loop() -> tuple[dict, dict]:
    return read_json(RESULTS / "closed_loop" / "measured.json"), provenance("closed_loop")


def _closed_loop_source(p: dict) -> str:
    return (
        f"From [`docs/results/closed_loop/measured.json`](../results/closed_loop/measured.json): "
        f"{p['command']}; commit `{p['commit'][:10]}`, {p['date']}, torch {p['torch']}, "
        f"{p['machine']}, {p['load']}.\n"
    )


def block_closed_loop_equality() -> str:
    """The C++ closed loop against the Python run: per controller, robot and engine."""
    d, p = _closed_loop()
    e = d["equality"]
    columns = ["two_link/torch", "two_link/mujoco", "panda/torch", "panda/mujoco"]
    rows = [[name, *(sci(r[c], 1) for c in columns)] for name, r in e["rows"].items()]
    header = ["controller", "two-link, torch", "two-link, MuJoCo", "Panda, torch", "Panda, MuJoCo"]
    return (
        table(header, rows)
        + f"\n{e['what']}; two-link: {e['two_link']}; Panda: {e['panda']}. "
        + _closed_loop_source(p)
    )


def block_closed_loop_latency() -> str:
    """The controller update's latency tails and allocations, with and without the layer."""
    d, p = _closed_loop()
    lat = d["latency"]
    keys = ["p50_us", "p99_us", "p999_us", "max_us", "allocations_per_step", "deadline_misses"]
    rows = [[f"safety {r['safety']}", *(f"{r[k]:.3g}" for k in keys)] for r in lat["runs"]]
    header = ["update", "median µs", "p99 µs", "p99.9 µs", "max µs", "allocations / update",
              "deadline misses (> dt) of 1e6"]  # fmt: skip
    return table(header, rows) + f"\n{lat['what']}. " + _closed_loop_source(p)


def block_compile_rule(name: str = "compile_rule") -> str:
    """Old against new code, alternated processes: end-to-end runs and bench rows."""
    d = _bench(name)
    rows = []
    for what, r in d["summary"].items():
        old, new = (", ".join(f"{x:.1f}" for x in r[k]) for k in ("old_s", "new_s"))
        rows.append([f"`{what}` (s)", old, new, f"{r['new_over_old']:.2f}"])
    for what, r in d["bench"].items():
        rows.append([f"`{what}` (B = {r['batch']}, {r['unit']})", f"{r['old_median']:.3g}",
                     f"{r['new_median']:.3g}", f"{r['median_pair_ratio']:.2f}"])  # fmt: skip
    header = ["run", f"old ({d['commit_old']})", f"new ({d['commit_new']})", "new / old"]
    return table(header, rows) + (
        f"\nFrom [`docs/bench/{name}.json`](bench/{name}.json), {d['date_utc']} UTC: "
        f"{d['machine']}; {d['load_note']}. End-to-end rows list every run (new / old: the "
        "medians, wall seconds, lower is better); bench rows their medians (new / old: the "
        "median of the per-pair ratios, higher is better).\n"
    )


def _held_out(entry: dict) -> tuple[int, int, float | None]:
    """(failed, rollouts, median of the worst joint's RMSE; None if any diverged) of one row."""
    fail = (entry.get("margins") or {}).get("failure") or {}
    worst = fail.get("worst_rmse", [])
    median = statistics.median(worst) if worst and None not in worst else None
    return fail.get("failed", 0), fail.get("rollouts", 0), median


def block_robust_study(nominal: str = "robust_quick_k0", robust: str = "robust_quick_k4") -> str:
    """The tuned rows of a design-model run against a distribution-trained one, each evaluated
    on the same held-out draws: design-plant RMSE, failures, worst RMSE, delay margin."""

    def cells(entry: dict) -> list[str]:
        delay = (entry.get("margins") or {}).get("delay") or {}
        failed, rollouts, median = _held_out(entry)
        rmse = entry.get("rmse") or []
        periods = delay.get("periods")
        return [
            num(max(rmse), 4) if rmse and None not in rmse else "—",
            f"{failed}/{rollouts}",  # failed counts the diverged
            num(median, 4) if median is not None else "diverged",
            "fails at 0" if periods is None else str(periods) + ("+" * bool(delay.get("censored"))),
        ]

    a, b = metrics(nominal)["controllers"], metrics(robust)["controllers"]
    rows = [[LABELS.get(n.removesuffix("_tuned"), n), *cells(a[n]), *cells(b[n])]
            for n in a if n.endswith("_tuned") and n in b]  # fmt: skip
    sides = ("nominal-tuned", "robust-tuned")
    header = ["tuned controller"] + [
        f"{side}: {what}" for side in sides
        for what in ("RMSE, design plant", "failed", "held-out median worst RMSE", "delay margin")
    ]  # fmt: skip
    return table(header, rows) + (
        "\n(RMSE: the largest joint's, rad, on the deployed plant without delay or noise; "
        "failed: held-out rollouts diverged or above the bound; delay margin in control periods.) "
        + block_provenance(nominal, "Nominal", "../results/")
        + block_provenance(robust, "Robust", "../results/")
    )


def discretisation_table(controllers: dict) -> str:
    """Each controller's discretisation error (its ``discretisation`` in metrics.json, from
    ``sim.reference_substeps``) as a table; "not measured" where a run has none."""
    found = {n: e["discretisation"] for n, e in controllers.items() if e.get("discretisation")}
    if not found:
        return "Discretisation error: not measured (the run set no `sim.reference_substeps`).\n"
    rows = []
    for name, entry in controllers.items():
        d = entry.get("discretisation")
        base = name.removesuffix("_tuned")
        label = LABELS.get(name) or f"{LABELS.get(base, base)}{', tuned' if base != name else ''}"
        if not d:
            rows.append([label, "not measured", "—", "—"])
            continue
        error = d.get("relative_error")
        worst = "diverged" if error is None else sci(max(error), 2)
        each = "—" if error is None else ", ".join(sci(v, 2) for v in error)
        rows.append([label, str(d["reference_substeps"]), worst, each])
    header = ["controller", "reference substeps", "largest joint", "per joint"]
    return table(header, rows) + (
        "\n(|RMSE − RMSE_ref| / RMSE_ref: the deployed RMSE against a rerun at the reference's "
        "plant substeps per control period, same plant, scenario and controller.)\n"
    )


def block_discretisation(name: str) -> str:
    """The per-controller discretisation error of ``docs/results/NAME/metrics.json``."""
    return discretisation_table(metrics(name)["controllers"])


def block_friction_convergence(name: str = "friction_convergence") -> str:
    """Fixed RK4, fixed substeps and adaptive plant steps against a converged reference."""
    d = _bench(name)
    held = "worst_vs_stick_slip" in d["rows"][0]  # runs before the stick-slip step lack it
    rows = [
        [r["robot"], LABELS.get(r["controller"], r["controller"]), r["method"],
         sci(r["joint1"], 2), sci(r["worst"], 2), sci(r["q_distance"], 2)]
        + ([sci(r["worst_vs_stick_slip"], 2), sci(r["q_distance_vs_stick_slip"], 2)]
           if held else [])
        + [f"{r['wall_ratio']:.1f}"]
        for r in d["rows"]
    ]  # fmt: skip
    header = ["robot", "controller", "plant steps", "joint 1", "largest joint", "q distance (rad)"]
    header += ["largest joint, stick-slip ref", "q distance, stick-slip ref"] if held else []
    header += ["time / fixed dt"]  # fmt: skip
    cost = ", ".join(sorted({f"{r['robot']} {r['reference_wall_ratio']:.0f}x" for r in d["rows"]
                             if r["controller"] == d["rows"][0]["controller"]}))  # fmt: skip
    horizons = ", ".join(sorted({f"{r['robot']} T = {r['T']:g} s" for r in d["rows"]}))
    substeps = ", ".join(sorted({f"{r['robot']} {r['reference_substeps']}" for r in d["rows"]}))
    return table(header, rows) + (
        f"\nFrom [`docs/bench/{name}.json`](../bench/{name}.json), {d['date_utc']} UTC, commit "
        f"{d['commit']}: {d['machine']}; load average {d['load_average_start'][0]:.1f} at the "
        f"start, {d['load_average_end'][0]:.1f} at the end; {horizons}; the Panda with "
        f"{d['panda_coulomb']:g} N·m Coulomb friction on every joint. Joint 1 and largest joint: "
        "|RMSE − RMSE_ref| / RMSE_ref; q distance: the worst joint's RMS distance of q(t) from "
        f"the reference's. The reference is fixed RK4 at ({substeps}) steps per period (time / "
        f"fixed dt: {cost}); the fixed row at half its steps is its own error's estimate: "
        "differences below it are not resolved."
        + (" The stick-slip columns measure the same against the stick-slip step at as many "
           f"steps per period (time / fixed dt: {_held_cost(d)}).\n" if held else "\n")
    )  # fmt: skip


def _held_cost(d: dict) -> str:
    first = d["rows"][0]["controller"]
    return ", ".join(sorted({f"{r['robot']} {r['stick_slip_reference_wall_ratio']:.0f}x"
                             for r in d["rows"] if r["controller"] == first}))  # fmt: skip


def _bench_source(name: str, d: dict) -> str:
    """Where a benchmark table comes from: its JSON, command, date, commit, machine and load."""
    return (
        f"\nFrom [`docs/bench/{name}.json`](../bench/{name}.json) by `{d['command']}`, "
        f"{d['date_utc']} UTC, commit {d['commit']}: {d['machine']}; load average "
        f"{d['load_average_start'][0]:.1f} at the start, {d['load_average_end'][0]:.1f} at the "
        "end."
    )


def block_draw_batch(name: str = "draw_batch") -> str:
    """Robust pretraining's J over K draws: one after another against one batch."""
    d = _bench(name)
    rows = [
        [r["case"], str(r["population"]), str(r["draws"]), f"{r['horizon_s']:g}",
         f"{r['median_one_after_another_s']:.2f}", f"{r['median_one_batch_s']:.2f}",
         f"{r['ratio']:.2f}", "yes" if r["bit_identical"] else "no"]
        for r in d["rows"]
    ]  # fmt: skip
    header = ["objective", "population B", "draws K", "horizon (s)", "one after another (s)",
              "one batch (s)", "ratio", "same bits"]  # fmt: skip
    repeats = len(next(iter(d["rows"][0]["wall_s"].values())))
    return table(header, rows) + (
        _bench_source(name, d)
        + f" Medians of {repeats} calls of each form, alternated, after a warm-up call of "
        "each (its compiles done); the gradient rows include the backward pass.\n"
    )


def block_margins_batch(name: str = "margins_batch_panda") -> str:
    """A controller's margins: every rollout one after another against one batched rollout."""
    d = _bench(name)
    rows = [
        [r["controller"], str(r["seeds"]), f"{r['horizon_s']:g}",
         str(r["rollouts_one_after_another"]), str(r["blocks_one_batch"]),
         f"{r['median_one_after_another_s']:.1f}", f"{r['median_one_batch_s']:.1f}",
         f"{r['ratio']:.2f}", "yes" if r["same_margin_and_failures"] else "no",
         sci(r["largest_relative_difference"], 1) if r["largest_relative_difference"]
         else "0 (same bits)"]
        for r in d["rows"]
    ]  # fmt: skip
    header = ["controller", "seeds", "horizon (s)", "rollouts, one after another",
              "blocks, one batch", "one after another (s)", "one batch (s)", "ratio",
              "same margin and failures", "largest relative difference"]  # fmt: skip
    repeats = len(next(iter(d["rows"][0]["wall_s"].values())))
    median = " (the median)" if repeats > 1 else ""
    return table(header, rows) + (
        _bench_source(name, d)
        + f" {repeats} timed call{'s' * (repeats > 1)} of each form{median}, alternated, "
        "after a warm-up call of each (its compiles done). One after another, the delay margin "
        "is a bisection (fewer delays than the batch's scan); the difference is over the "
        "numbers both forms have.\n"
    )


def block_delay_curve(nominal: str, robust: str) -> str:
    """Each tuned row's worst RMSE against the delay, from the margins' scan (every d kept in
    metrics.json), nominal- and robust-tuned: where the error grows, whatever the bound."""
    a, b = metrics(nominal)["controllers"], metrics(robust)["controllers"]
    tuned = [n for n in a if n.endswith("_tuned") and n in b]

    def curve(entry: dict) -> dict[int, float | None]:
        delay = (entry.get("margins") or {}).get("delay") or {}
        return dict(zip(delay.get("tried", []), delay.get("worst_rmse", []), strict=True))

    curves = {(side, n): curve(runs[n]) for side, runs in (("nominal", a), ("robust", b))
              for n in tuned}  # fmt: skip
    common = sorted(set.intersection(*(set(c) for c in curves.values())))
    shown = [d for d in common if d <= 4 or d & (d - 1) == 0 or d == common[-1]]
    rows = []
    for (side, name), c in curves.items():
        label = LABELS.get(name.removesuffix("_tuned"), name).split(" (")[0]
        cells = [num(c[d], 4) if c[d] is not None else "diverged" for d in shown]
        rows.append([f"{label}, {side}-tuned", *cells])
    bound = next(iter(a.values()))["margins"]["rmse_bound"]
    return table(["tuned controller"] + [f"d = {d}" for d in shown], rows) + (
        f"\n(The largest joint's RMSE over the seeds, rad, on the deployed scenario at each "
        f"actuation delay d, control periods; the margins' bound is {bound:g} rad.)\n"
    )


def block_robust_findings(nominal: str = "robust_quick_k0", robust: str = "robust_quick_k4") -> str:
    """What the study's tables say, in sentences: held-out failures per tuned controller from
    nominal- to robust-tuned, and the most reliable tuned controller of each side."""
    a, b = metrics(nominal)["controllers"], metrics(robust)["controllers"]
    tuned = [n for n in a if n.endswith("_tuned") and n in b]

    def label(name: str) -> str:
        return LABELS.get(name.removesuffix("_tuned"), name).split(" (")[0]

    def best(side: dict) -> str:
        def key(n):
            failed, total, median = _held_out(side[n])
            return failed / max(total, 1), math.inf if median is None else median

        name = min(tuned, key=key)
        failed, total, median = _held_out(side[name])
        return f"{label(name)} ({failed}/{total} failed, median worst RMSE {num(median, 4)} rad)"

    changes = []
    for name in tuned:
        (fa, ta, _), (fb, tb, _) = _held_out(a[name]), _held_out(b[name])
        changes.append(f"{label(name)} {fa}/{ta} → {fb}/{tb}")
    return (
        "- held-out failures, nominal-tuned → robust-tuned: " + ", ".join(changes) + ".\n"
        f"- the most reliable tuned controller on the held-out draws (fewest failures, then the "
        f"lowest median worst-joint RMSE): nominal-tuned {best(a)}; robust-tuned {best(b)}.\n"
    )


# -- the registry of blocks ----------------------------------------------------------------------
BLOCKS = {
    "robust_study": block_robust_study,
    "robust_findings": block_robust_findings,
    "delay_curve": block_delay_curve,
    "discretisation": block_discretisation,
    "friction_convergence": block_friction_convergence,
    "draw_batch": block_draw_batch,
    "margins_batch": block_margins_batch,
    "compile_rule": block_compile_rule,
    "closed_loop_equality": block_closed_loop_equality,
    "closed_loop_latency": block_closed_loop_latency,
    "provenance": block_provenance,
    "console": block_console,
    "builtin_robots": block_builtin_robots,
    "tuned": block_tuned,
    "headline_tuned": block_headline_tuned,
    "headline_compare": block_headline_compare,
    "compare": block_compare,
    "include": block_include,
    "wins": block_wins,
    "optimiser_ranking": block_optimiser_ranking,
    "bench": block_bench,
    "bench_history": block_bench_history,
    "tuned_findings": block_tuned_findings,
    "rmse": block_rmse,
    "rmse_wide": block_rmse_wide,
    "pretrain": block_pretrain,
    "paper_findings": block_paper_findings,
    "ablation": block_ablation,
    "ablation_changes": block_ablation_changes,
}


def render_block(key: str) -> str:
    name, _, arg = key.partition(":")
    if name not in BLOCKS:
        raise KeyError(f"unknown generated block {key!r} (known: {', '.join(sorted(BLOCKS))})")
    return BLOCKS[name](*arg.split(",")) if arg else BLOCKS[name]()


def render_text(text: str) -> str:
    """``text`` with every generated region rewritten."""
    return REGION.sub(lambda m: m.group(1) + render_block(m.group("key")) + m.group(4), text)


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]


def render() -> dict[Path, str]:
    """Every page with generated regions -> its text as rendered now (in memory)."""
    out = {}
    for path in pages():
        text = path.read_text(encoding="utf-8")
        if "<!-- generated: " in text:
            out[path] = render_text(text)
    return out


def stale() -> list[Path]:
    return [p for p, text in render().items() if p.read_text(encoding="utf-8") != text]


# -- collecting a run ----------------------------------------------------------------------------
RUN_FILES = [  # what a train / evaluate run or a sweep writes that the pages read
    "metrics.json",
    "results.md",
    "config.yaml",
    "sweep.yaml",
    "summary.md",
    "results.csv",
    "summary.png",
]


def collect(args: argparse.Namespace) -> None:
    """Copy a run's result files into docs/results/NAME and write its provenance.json."""
    src, dst = Path(args.run_dir), RESULTS / args.name
    dst.mkdir(parents=True, exist_ok=True)
    files = [f for f in RUN_FILES if (src / f).is_file()]
    if not files:
        sys.exit(f"error: {src} holds none of {', '.join(RUN_FILES)}")
    for f in files:
        shutil.copyfile(src / f, dst / f)
    commit = (
        args.commit
        or subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
    )
    torch_version = args.torch
    if torch_version is None and (src / "metrics.json").is_file():
        torch_version = read_json(src / "metrics.json").get("versions", {}).get("torch")
    record = {
        "command": args.command,
        "commit": commit,
        "date": args.date or datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
        "torch": torch_version,
        "machine": args.machine or f"{platform.machine()} CPU",
        "load": args.load or "load not recorded",
        "wall_seconds": args.wall_seconds,
        "files": files + ["provenance.json"],
    }
    (dst / "provenance.json").write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    print(f"{rel(dst)}: {', '.join(record['files'])}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="action")
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if stale")
    c = sub.add_parser("collect", help="copy a run's result files into docs/results/NAME")
    c.add_argument("name")
    c.add_argument("run_dir")
    c.add_argument("--command", required=True, help="the command that produced the run")
    c.add_argument("--commit", help="default: git rev-parse HEAD")
    c.add_argument("--date")
    c.add_argument("--torch")
    c.add_argument("--machine")
    c.add_argument("--load")
    c.add_argument("--wall-seconds", type=float)
    args = parser.parse_args(argv)
    if args.action == "collect":
        collect(args)
        return 0
    if args.check:
        out = stale()
        for p in out:
            print(f"{rel(p)} is out of date: run python scripts/render_docs.py", file=sys.stderr)
        return 1 if out else 0
    for path, text in render().items():
        if path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")
            print(f"rendered {rel(path)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
