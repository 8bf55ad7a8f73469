"""``python -m arnac_torch.sweep``: the sweep file, Ray cells, retries, resume, the reports.

Everything runs on a REAL local Ray (no mocks), started once for this module (2 CPUs, bound to
127.0.0.1) and shut down at its end; in-process sweeps reuse it. Only the driver-kill test and
the missing-Ray test run the CLI in a subprocess (a new session), and they kill what they
started by pid. The cells are tests/configs/tiny.yaml (T = 0.2 s) with figures and TensorBoard
off: a second or two each.

The worker-death tests swap the sweep's Ray task for one that kills its worker process
(``os._exit(1)``) once, right after the cell has written its config.yaml (fixture
``kill_once``); the production code has no hook for it.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

ray = pytest.importorskip("ray")

from metrics_factory import complete  # noqa: E402

from arnac_torch.pipeline import sweep  # noqa: E402  (after the importorskip)
from arnac_torch.pipeline.config import ConfigError, load_config  # noqa: E402
from arnac_torch.report import sweep_report as report  # noqa: E402
from arnac_torch.report.stats import stats, t_quantile  # noqa: E402
from arnac_torch.report.style import controller_title  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "tests" / "configs"
TINY = CONFIGS / "sweep_tiny.yaml"
BASE = CONFIGS / "tiny.yaml"
FAST = {"output.figures": False, "output.tensorboard": False}
FAST_GRID = "  output.figures: [false]\n  output.tensorboard: [false]\n"
ABLATION = {"baselines.controllers": ["ctc", "pd", "linear", "robust", "nnbc", "arnac_frozen"]}
TINY_CELLS = [
    {"seed": s, "scenario.disturbance_time": t, **FAST, **ABLATION}
    for s in (0, 1)
    for t in (0.1, None)
]


# -- helpers -----------------------------------------------------------------------------------
def run_main(argv: list) -> tuple[int, str, str]:
    """``sweep.main(argv)`` in this process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = sweep.main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def subprocess_env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)  # the sweep must bind to 127.0.0.1 itself
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


def session_pids(sid: int) -> list[int]:
    """The processes of session ``sid`` (what a subprocess started with start_new_session
    started: its Ray's GCS, raylet, agents and workers)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        with contextlib.suppress(OSError, IndexError, ValueError):
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            if int(fields[3]) == sid:  # fields after "pid (comm)": state ppid pgrp session
                pids.append(int(entry.name))
    return pids


def kill_session(sid: int) -> None:
    for pid in session_pids(sid):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)


def complete_cells(out: Path) -> list[str]:
    cells = out / "cells"
    if not cells.is_dir():
        return []
    return sorted(c.name for c in cells.iterdir() if report.is_complete(c))


def snapshot(cell_dir: Path) -> dict[str, tuple[int, bytes]]:
    return {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(cell_dir.iterdir())}


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def rows_of(out: Path, cell_id: str) -> int:
    """controllers × joints of one complete cell, read from its metrics.json."""
    metrics = json.loads((out / "cells" / cell_id / "metrics.json").read_text())
    joints = max(len(c["rmse"]) for c in metrics["controllers"].values() if c["rmse"])
    return len(metrics["controllers"]) * joints


def expected_rows(out: Path) -> int:
    """cells × controllers × joints."""
    return sum(rows_of(out, cell_id) for cell_id in json.loads((out / "cells.json").read_text()))


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def tiny_sweep(tmp_path: Path, body: str, name: str = "s.yaml") -> Path:
    """A sweep file in tmp_path on tests/configs/tiny.yaml."""
    return write(tmp_path / name, f"base: {BASE}\n{body}")


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module, bound to 127.0.0.1."""
    ray_module, started = sweep.init_ray(None, num_cpus=2)
    assert started
    assert ray_module.get_runtime_context().gcs_address.startswith("127.0.0.1:")
    try:
        yield ray_module
    finally:
        ray_module.shutdown()


def _killing_task(real_task, record: str):
    """The sweep's Ray task, but the first cell to reach ``train.run`` exits its worker process
    (a crash, as an OOM kill would) after writing ``record`` (its cell directory). A nested
    function, so Ray's cloudpickle ships it by value: it runs in the worker."""

    def task(cell_dir, base, overrides, num_threads):
        import os

        from arnac_torch.pipeline import train

        real_run = train.run

        def run(config, run_dir, **kwargs):
            try:  # O_EXCL: only the first attempt of all cells dies, a retry runs through
                fd = os.open(record, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                return real_run(config, run_dir, **kwargs)
            os.write(fd, f"{run_dir}\n".encode())
            os.close(fd)
            os._exit(1)

        train.run = run  # in this worker only, for this task
        try:
            return real_task(cell_dir, base, overrides, num_threads)
        finally:
            train.run = real_run

    return task


@pytest.fixture
def kill_once(local_ray, tmp_path, monkeypatch):
    """Arms one worker death; the file it returns names the killed cell's directory after."""
    record = tmp_path / "killed"
    monkeypatch.setattr(sweep, "_cell_task", _killing_task(sweep._cell_task, str(record)))
    return record


@pytest.fixture(scope="module")
def finished(local_ray, tmp_path_factory):
    """One complete sweep of tests/configs/sweep_tiny.yaml: (dir, exit code, stdout, stderr)."""
    out = tmp_path_factory.mktemp("sweep") / "tiny"
    code, stdout, stderr = run_main(["--config", TINY, "--out", out, "--quiet"])
    return out, code, stdout, stderr


# -- (a) a sweep completes ---------------------------------------------------------------------
@pytest.mark.slow  # a local Ray (started once per module) and whole sweeps
def test_sweep_completes_with_every_output(finished):
    out, code, stdout, stderr = finished
    assert code == 0, stderr
    assert stderr == ""  # --quiet: no progress bar
    ids = [sweep.cell_id(c) for c in TINY_CELLS]
    assert json.loads((out / "cells.json").read_text()) == dict(zip(ids, TINY_CELLS, strict=True))
    assert complete_cells(out) == sorted(ids)
    rows = read_csv(out / "results.csv")
    assert len(rows) == expected_rows(out) >= 4 * 2 * 2
    assert list(rows[0]) == ["cell", *TINY_CELLS[0], *report.TRAILING_COLUMNS]
    assert {r["status"] for r in rows} == {"ok"}
    keys = [(r["cell"], r["controller"], r["joint"]) for r in rows]
    assert len(set(keys)) == len(keys)  # no duplicated cell × controller × joint
    assert {r["cell"] for r in rows} == set(ids)
    assert {r["scenario.disturbance_time"] for r in rows} == {"0.1", "null"}
    assert {r["output.figures"] for r in rows} == {"false"}
    # the ablation controllers of the grid are ordinary controllers of every cell
    ablation = {"linear", "robust", "arnac_frozen"}
    assert {r["controller"] for r in rows} == {"ctc", "pd", "nnbc", "arnac", "grad"} | ablation
    summary = (out / "summary.md").read_text()
    assert all(f"| {controller_title(name)} |" in summary for name in ablation)
    assert "4 cells: 4 complete, 0 failed, 0 pending." in summary
    assert "95 % Student t" in summary and "## Win rate of arnac" in summary
    assert report.claim_sentence(report.collect(out)) in summary
    assert report.claim_sentence(report.collect(out)) in stdout
    assert (out / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"results in {out}" in stdout


@pytest.mark.slow  # a local Ray (started once per module) and whole sweeps
def test_cell_dirs_are_train_run_dirs(finished):
    """Each cell is what ``python -m arnac_torch.train --config base --set ...`` writes."""
    out = finished[0]
    for overrides in TINY_CELLS:
        cell_dir = out / "cells" / sweep.cell_id(overrides)
        cell = sweep.Cell(sweep.cell_id(overrides), overrides, None)
        config = load_config(BASE, cell.set_args)
        assert yaml.safe_load((cell_dir / "config.yaml").read_text()) == config.to_dict()
        metrics = json.loads((cell_dir / "metrics.json").read_text())
        assert "arnac" in metrics["controllers"] and len(metrics["controllers"]) > 1
        assert not (cell_dir / "INCOMPLETE").exists()
        assert {"rbf_arnac.pt", "results.md"} <= {p.name for p in cell_dir.iterdir()}


def test_cell_ids_are_stable_hashes():
    overrides = {"seed": 0, "scenario.disturbance_time": None}
    canonical = '{"scenario.disturbance_time":null,"seed":0}'
    assert sweep.cell_id(overrides) == hashlib.sha256(canonical.encode()).hexdigest()[:10]
    assert sweep.cell_id(dict(reversed(overrides.items()))) == sweep.cell_id(overrides)


# -- (b) a worker killed mid-cell --------------------------------------------------------------
def two_cells(tmp_path: Path) -> tuple[Path, list[str]]:
    spec = tiny_sweep(tmp_path, "name: two\ngrid:\n  seed: [0, 1]\n" + FAST_GRID)
    return spec, [sweep.cell_id({"seed": s, **FAST}) for s in (0, 1)]


@pytest.mark.slow  # a local Ray (started once per module) and whole sweeps
def test_killed_worker_is_retried(kill_once, tmp_path):
    spec, ids = two_cells(tmp_path)
    out = tmp_path / "retried"
    code, _, stderr = run_main(["--config", spec, "--out", out, "--quiet"])
    assert code == 0, stderr
    killed = Path(kill_once.read_text().strip())  # the cell whose worker died
    assert killed.parent == out.resolve() / "cells" and killed.name in ids
    assert complete_cells(out) == sorted(ids)
    assert len(read_csv(out / "results.csv")) == expected_rows(out)


@pytest.mark.slow  # a local Ray (started once per module) and whole sweeps
def test_killed_worker_without_retries_fails_only_its_cell_then_resume(kill_once, tmp_path):
    spec, ids = two_cells(tmp_path)
    out = tmp_path / "failed"
    code, stdout, _ = run_main(["--config", spec, "--out", out, "--quiet", "--retries", "0"])
    assert code == 1
    killed = Path(kill_once.read_text().strip()).name
    (other,) = [i for i in ids if i != killed]
    assert complete_cells(out) == [other]  # the other cell went on
    assert "2 cells, 1 complete, 1 failed" in stdout
    rows = read_csv(out / "results.csv")
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(failed) == 1 and failed[0]["cell"] == killed
    assert failed[0]["controller"] == failed[0]["joint"] == failed[0]["rmse"] == ""
    assert len(rows) == 1 + rows_of(out, other)
    summary = (out / "summary.md").read_text()
    assert "## Failed cells" in summary and f"`{killed}`" in summary
    assert "WorkerCrashedError" in summary
    kept = snapshot(out / "cells" / other)

    code, stdout, _ = run_main(["--config", spec, "--out", out, "--quiet", "--resume"])
    assert code == 0
    assert complete_cells(out) == sorted(ids)
    assert snapshot(out / "cells" / other) == kept  # not re-run
    rows = read_csv(out / "results.csv")
    assert len(rows) == expected_rows(out) and {r["status"] for r in rows} == {"ok"}


def test_a_cell_that_raises_is_marked_failed(tmp_path):
    """An exception inside a cell (here: its base config vanished) is no worker death: the
    cell is marked failed, with the reason, and not retried."""
    cell_dir = tmp_path / "cells" / "0123456789"
    (cell_dir / "stale.txt").parent.mkdir(parents=True)
    (cell_dir / "stale.txt").write_text("an earlier attempt\n")
    result = sweep.run_cell(cell_dir, tmp_path / "gone.yaml", ["seed=1"])
    message = f"ConfigError: config file not found: {tmp_path / 'gone.yaml'}"
    assert result["status"] == "failed" and result["error"] == message
    assert report.cell_state(cell_dir) == ("failed", message)
    assert [p.name for p in cell_dir.iterdir()] == ["INCOMPLETE"]  # the stale attempt is gone


# -- (c) the driver killed, then --resume ------------------------------------------------------
@pytest.mark.slow  # a local Ray (started once per module) and whole sweeps
def test_killed_driver_then_resume_keeps_finished_cells(local_ray, tmp_path):
    """The driver joins this module's Ray (``--address``, which this also tests) and is
    SIGKILLed once two cells are complete; Ray ends that driver's workers itself."""
    out = tmp_path / "killed"
    # One cell at a time: one worker process to start (and warm up) per driver, not two.
    argv = ["--config", TINY, "--out", out, "--quiet", "--max-parallel", "1"]
    address = ray.get_runtime_context().gcs_address
    log = tmp_path / "driver.log"
    with log.open("wb") as sink:
        proc = subprocess.Popen(
            [sys.executable, "-m", "arnac_torch.sweep", *map(str, argv), "--address", address],
            env=subprocess_env(),
            cwd=ROOT,
            start_new_session=True,
            stdout=sink,
            stderr=subprocess.STDOUT,
        )
    try:
        deadline = time.monotonic() + 60
        while len(complete_cells(out)) < 2 and proc.poll() is None:
            assert time.monotonic() < deadline, "no two cells finished in 60 s"
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)  # the driver only, as a crash would
        proc.wait(timeout=30)
    finally:
        kill_session(proc.pid)  # anything that driver started itself, by pid
    assert proc.returncode == -signal.SIGKILL, log.read_text()
    done = complete_cells(out)
    ids = [sweep.cell_id(c) for c in TINY_CELLS]
    assert len(done) >= 2
    kept = {i: snapshot(out / "cells" / i) for i in done}
    rest = [i for i in ids if i not in done]
    # A half-written cell as a crash leaves one (the kill may also have hit one mid-run).
    if rest:
        half = out / "cells" / rest[0]
        half.mkdir(parents=True, exist_ok=True)
        (half / "INCOMPLETE").write_text("run in progress\n")
        (half / "metrics.json").write_text("{half")
    print(f"\nkilled the driver with {len(done)} of 4 cells complete: {done}; rerunning {rest}")

    code, stdout, stderr = run_main([*argv, "--resume"])
    assert code == 0, stderr
    print(stdout.strip())
    assert complete_cells(out) == sorted(ids)
    assert {i: snapshot(out / "cells" / i) for i in done} == kept  # untouched: mtimes, bytes
    rows = read_csv(out / "results.csv")
    assert len(rows) == expected_rows(out)
    for i in ids:  # every cell once: its controllers × joints
        assert sum(r["cell"] == i for r in rows) == rows_of(out, i)


# -- (d) bad sweep files -----------------------------------------------------------------------
def config_message(expected: str, *overrides: str) -> str:
    """What load_config says about the base config with these overrides (checked to contain
    ``expected``): the sweep must repeat it verbatim."""
    with pytest.raises(ConfigError) as info:
        load_config(BASE, list(overrides))
    message = str(info.value)
    assert expected in message
    return message


def bad_cases(tmp: Path) -> list[tuple[Path, str]]:
    """(sweep file, the exact stderr line)."""
    cases = []

    def case(name: str, text: str | None, message: str) -> None:
        path = tmp / f"{name}.yaml"
        if text is not None:
            path.write_text(text)
        cases.append((path, message.format(path=path)))

    grid = "grid:\n  seed: [0, 1]\n"
    case("missing", None, "error: sweep file not found: {path}")
    case(
        "yaml",
        f"base: {BASE}\ngrid:\n  seed: [0, 1\n",
        "error: YAML syntax error in {path} at line 4, column 1: expected ',' or ']', but got "
        "'<stream end>'",
    )
    case(
        "unknown",
        f"base: {BASE}\ngird:\n  seed: [0]\n",
        "error: {path}: unknown sweep key 'gird'; did you mean 'grid'? (valid keys: name, base, "
        "grid, random, cell)",
    )
    case(
        "empty",
        f"base: {BASE}\ngrid:\n  seed: []\n",
        "error: {path}: grid key 'seed' has an empty list of values",
    )
    case(
        "scalar",
        f"base: {BASE}\ngrid:\n  seed: 3\n",
        "error: {path}: grid key 'seed' must be a list of values, got 3",
    )
    case(
        "no_base",
        grid,
        "error: {path}: missing key 'base' (the train config every cell starts from)",
    )
    case(
        "base_missing",
        "base: nowhere.yaml\n" + grid,
        f"error: {{path}}: base config not found: {tmp / 'nowhere.yaml'}",
    )
    case(
        "bad_key",
        f"base: {BASE}\ngrid:\n  seed: [0]\n  sim.dtt: [1e-3, 2e-3]\n",
        "error: {path}: cell "
        + sweep.cell_id({"seed": 0, "sim.dtt": 0.001})
        + " (seed=0, sim.dtt=0.001): "
        + config_message("unknown config key 'sim.dtt'", "seed=0", "sim.dtt=0.001"),
    )
    case(
        "bad_value",
        f"base: {BASE}\ngrid:\n  seed: [0]\n  sim.dt: [1e-3, -1.0]\n",
        "error: {path}: cell "
        + sweep.cell_id({"seed": 0, "sim.dt": -1.0})
        + " (seed=0, sim.dt=-1.0): "
        + config_message("'sim.dt' must be > 0", "seed=0", "sim.dt=-1.0"),
    )
    case(
        "bad_type",
        f"base: {BASE}\ngrid:\n  output.log_every: [2, two]\n",
        "error: {path}: cell "
        + sweep.cell_id({"output.log_every": "two"})
        + " (output.log_every=two): "
        + config_message("'output.log_every' must be an integer", 'output.log_every="two"'),
    )
    case(
        "duplicate",
        f"base: {BASE}\ngrid:\n  seed: [0]\ngrid:\n  seed: [1]\n",
        "error: {path}: duplicate key 'grid' at line 4",
    )
    case(
        "repeated",
        f"base: {BASE}\ngrid:\n  seed: [0, 0]\n",
        "error: {path}: grid key 'seed' lists the value 0 more than once",
    )
    case(
        "cell_key",
        f"base: {BASE}\n{grid}cell:\n  cpus: 2\n",
        "error: {path}: unknown cell key 'cpus'; did you mean 'num_cpus'? (valid keys: num_cpus, "
        "retries)",
    )
    case(
        "num_cpus",
        f"base: {BASE}\n{grid}cell:\n  num_cpus: 0\n",
        "error: {path}: 'cell.num_cpus' must be a number > 0, got 0",
    )
    case(
        "range",
        f"base: {BASE}\nrandom:\n  count: 2\n  ranges:\n    gains.k_sigma: [1.0, 0.5]\n",
        "error: {path}: random range of 'gains.k_sigma': lower bound 1.0 must be < 0.5",
    )
    case(
        "both",
        f"base: {BASE}\n{grid}random:\n  count: 2\n  ranges:\n    seed: [0, 9]\n",
        "error: {path}: key 'seed' is in both 'grid' and 'random.ranges'",
    )
    case(
        "count",
        f"base: {BASE}\nrandom:\n  count: 0\n  ranges:\n    seed: [0, 9]\n",
        "error: {path}: 'random.count' must be an integer >= 1, got 0",
    )
    case(
        "no_cells",
        f"base: {BASE}\n",
        "error: {path}: the sweep has no cells: give a 'grid' or a 'random' section",
    )
    case(
        "not_mapping",
        "- base\n",
        "error: {path}: a sweep file must be a mapping with keys name, base, grid, random, cell",
    )
    return cases


def test_bad_sweep_files_exit_2_with_one_line_and_write_nothing(tmp_path, monkeypatch):
    files = tmp_path / "files"
    files.mkdir()
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)  # the default --out would be runs/... here
    for path, message in bad_cases(files):
        for extra in ([], ["--out", work / "out"]):
            code, stdout, stderr = run_main(["--config", path, *extra])
            assert (code, stderr, stdout) == (2, message + "\n", ""), path.name
            assert list(work.iterdir()) == [], path.name


def test_bad_cli_combinations(tmp_path):
    cases = [
        (
            ["--resume", "--overwrite", "--out", tmp_path / "x"],
            "error: --resume and --overwrite exclude each other",
        ),
        (["--resume"], "error: --resume needs --out DIR (the sweep directory to finish)"),
    ]
    for extra, message in cases:
        code, _, stderr = run_main(["--config", TINY, *extra])
        assert (code, stderr) == (2, message + "\n")
    assert not (tmp_path / "x").exists()


# -- (e) an existing directory -----------------------------------------------------------------
def test_existing_dir_needs_resume_or_overwrite(tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine\n")
    code, _, stderr = run_main(["--config", TINY, "--out", out])
    assert code == 2
    assert stderr == (
        f"error: sweep directory {out} already exists; pass --resume to finish it or "
        "--overwrite to start it over\n"
    )
    code, _, stderr = run_main(["--config", TINY, "--out", out, "--resume"])
    assert (code, stderr) == (
        2,
        f"error: {out} is not a sweep directory (no cells.json); use --overwrite or another "
        "--out\n",
    )
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


@pytest.mark.slow  # a local Ray (started once per module) and whole sweeps
def test_resume_refuses_another_sweep(finished, tmp_path):
    out = finished[0]
    before = (out / "cells.json").read_bytes()
    other = tiny_sweep(tmp_path, "grid:\n  seed: [5]\n")
    code, _, stderr = run_main(["--config", other, "--out", out, "--resume"])
    assert code == 2
    assert stderr == (
        f"error: {out} holds another sweep: its cells.json differs from the cells of {other}; "
        "use --overwrite or another --out\n"
    )
    assert (out / "cells.json").read_bytes() == before


@pytest.mark.slow  # a local Ray (started once per module) and whole sweeps
def test_resume_of_a_complete_sweep_reruns_nothing(finished):
    out = finished[0]
    ids = complete_cells(out)
    kept = {i: snapshot(out / "cells" / i) for i in ids}
    code, stdout, _ = run_main(["--config", TINY, "--out", out, "--quiet", "--resume"])
    assert code == 0 and "4 complete" in stdout
    assert {i: snapshot(out / "cells" / i) for i in ids} == kept


@pytest.mark.slow  # a local Ray (started once per module) and whole sweeps
def test_overwrite_starts_over(local_ray, tmp_path):
    spec = tiny_sweep(tmp_path, "name: one\ngrid:\n  seed: [3]\n" + FAST_GRID)
    out = tmp_path / "over"
    (out / "cells" / "stale00000").mkdir(parents=True)
    (out / "summary.md").write_text("old\n")
    (out / "notes.txt").write_text("not the sweep's\n")
    code, _, stderr = run_main(["--config", spec, "--out", out, "--quiet", "--overwrite"])
    assert code == 0, stderr
    assert complete_cells(out) == [sweep.cell_id({"seed": 3, **FAST})]
    assert not (out / "cells" / "stale00000").exists()
    assert (out / "notes.txt").exists()
    assert "# Sweep one" in (out / "summary.md").read_text()


# -- Ray missing -------------------------------------------------------------------------------
def test_without_ray_one_line_and_exit_2(tmp_path):
    out = tmp_path / "out"
    code = (
        "import runpy, sys; sys.modules['ray'] = None; "
        f"sys.argv = ['sweep', '--config', {str(TINY)!r}, '--out', {str(out)!r}]; "
        "runpy.run_module('arnac_torch.sweep', run_name='__main__', alter_sys=True)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr == 'error: the sweep needs Ray: pip install "arnac-torch[ray]"\n'
    assert not out.exists()


# -- the sweep file: random draws, grid × random -----------------------------------------------
def test_random_draws_are_reproducible_and_follow_the_base_shapes(tmp_path):
    body = (
        "grid:\n  seed: [0, 1]\n"
        "random:\n  count: 3\n  seed: 7\n  ranges:\n"
        "    gains.adaptation_rate: [10.0, 30.0]\n"  # float
        "    gains.k: [30.0, 60.0]\n"  # a list of 2 in the base: 2 draws
        "    gains.lam: [[5.0, 15.0], [2.0, 8.0]]\n"  # per element
        "    baselines.nnbc_seeds: [1, 3]\n"  # an integer in the base
    )
    spec = tiny_sweep(tmp_path, body)
    first, again = sweep.load_sweep(spec), sweep.load_sweep(spec)
    assert [c.overrides for c in first.cells] == [c.overrides for c in again.cells]
    assert len(first.cells) == 2 * 3
    draws = [c.overrides for c in first.cells[:3]]
    assert [{k: v for k, v in d.items() if k != "seed"} for d in draws] == [
        {k: v for k, v in c.overrides.items() if k != "seed"} for c in first.cells[3:]
    ]  # every grid point gets the same draws
    for d in draws:
        assert 10.0 <= d["gains.adaptation_rate"] <= 30.0
        assert len(d["gains.k"]) == 2 and all(30.0 <= v <= 60.0 for v in d["gains.k"])
        assert 5.0 <= d["gains.lam"][0] <= 15.0 and 2.0 <= d["gains.lam"][1] <= 8.0
        assert isinstance(d["baselines.nnbc_seeds"], int) and 1 <= d["baselines.nnbc_seeds"] <= 3
        assert float(f"{d['gains.adaptation_rate']:.6g}") == d["gains.adaptation_rate"]
    assert len({json.dumps(d, sort_keys=True) for d in draws}) == 3
    config = first.cells[0].config
    assert list(config.gains.k) == draws[0]["gains.k"]
    assert config.baselines.nnbc_seeds == draws[0]["baselines.nnbc_seeds"]
    changed = tiny_sweep(tmp_path, body.replace("seed: 7", "seed: 8"), "t.yaml")
    assert [c.overrides for c in sweep.load_sweep(changed).cells] != [
        c.overrides for c in first.cells
    ]


def test_values_reach_the_config_as_written(tmp_path):
    spec = tiny_sweep(
        tmp_path,
        "grid:\n  sim.dt: [1e-3]\n  sim.integrator: [rk4]\n  gains.k: [[50.0, 30.0]]\n"
        "  scenario.disturbance_time: [null]\n",
    )
    (cell,) = sweep.load_sweep(spec).cells
    assert cell.overrides["sim.dt"] == 0.001
    assert cell.config.sim.dt == 0.001 and cell.config.sim.integrator == "rk4"
    assert list(cell.config.gains.k) == [50.0, 30.0]
    assert cell.config.scenario.disturbance_time is None
    assert cell.set_args == [
        "sim.dt=0.001",
        'sim.integrator="rk4"',
        "gains.k=[50.0, 30.0]",
        "scenario.disturbance_time=null",
    ]


def test_a_set_reaches_every_cell_after_its_own_overrides(tmp_path, capsys):
    spec = tiny_sweep(tmp_path, "grid:\n  seed: [0, 1]\n  sim.T: [0.2]\n")
    cells = sweep.load_sweep(spec, ["sim.reference_substeps=40", "sim.T=0.3"]).cells
    assert [c.overrides for c in cells] == [
        {"seed": s, "sim.T": 0.3, "sim.reference_substeps": 40} for s in (0, 1)
    ]  # the --set wins over the grid's sim.T, and is part of the cells' ids
    assert all(c.config.sim.reference_substeps == 40 for c in cells)
    assert {c.id for c in cells}.isdisjoint(c.id for c in sweep.load_sweep(spec).cells)
    assert sweep.main(["--config", str(spec), "--out", str(tmp_path / "o"), "--set", "sim.T"]) == 2
    assert capsys.readouterr().err.strip() == "error: --set expects key=value, got 'sim.T'"


# -- the reports, on synthetic cells (n joints, divergence, failures) ---------------------------
def fake_sweep(out: Path, cells: dict[str, tuple[dict, dict | str | None]]) -> None:
    """cells: id -> (overrides, controllers dict for metrics.json | 'failed' | None pending)."""
    (out / "cells").mkdir(parents=True)
    (out / "cells.json").write_text(json.dumps({k: v[0] for k, v in cells.items()}))
    for cell_id, (_, state) in cells.items():
        cell_dir = out / "cells" / cell_id
        cell_dir.mkdir()
        if state == "failed":
            (cell_dir / "INCOMPLETE").write_text("failed: RuntimeError: boom\n")
        elif state is None:
            (cell_dir / "INCOMPLETE").write_text("run in progress\n")
        else:
            metrics = complete({"controllers": state, "timings": {"total": 1.0}})
            (cell_dir / "metrics.json").write_text(metrics.to_json())


def entry(rmse, diverged=(None,)):
    return {"rmse": rmse, "diverged_at": list(diverged)}


def test_reports_on_three_joints_with_divergence_and_failures(tmp_path):
    out = tmp_path / "fake"
    fake_sweep(
        out,
        {
            "aaaaaaaaaa": (
                {"seed": 0},
                {
                    "pd": entry([0.3, 0.3, 0.3]),
                    "arnac": entry([0.1, 0.2, 0.4]),
                    "new": entry(None, [0.5, 0.7]),
                },
            ),
            "bbbbbbbbbb": (
                {"seed": 1},
                {
                    "pd": entry(None, [0.2]),
                    "arnac": entry([0.2, 0.1, 0.1]),
                    "new": entry([0.5, 0.5, 0.5], [None, 0.4]),
                },
            ),
            "cccccccccc": ({"seed": 2}, "failed"),
            "dddddddddd": ({"seed": 3}, None),
        },
    )
    cells = report.write_reports(out, "fake")
    rows = read_csv(out / "results.csv")
    assert len(rows) == 2 * 3 * 3 + 2
    by = {(r["cell"], r["controller"], r["joint"]): r for r in rows}
    assert by[("aaaaaaaaaa", "new", "2")]["rmse"] == ""
    assert by[("aaaaaaaaaa", "new", "2")]["diverged"] == "true"
    assert by[("aaaaaaaaaa", "new", "2")]["diverged_runs"] == "2"
    assert by[("bbbbbbbbbb", "new", "3")]["diverged"] == "false"
    assert by[("bbbbbbbbbb", "new", "3")]["diverged_runs"] == "1"
    assert by[("cccccccccc", "", "")]["status"] == "failed"
    assert by[("dddddddddd", "", "")]["status"] == "pending"
    result = report.claim(cells)
    # cell a: joint 1 and 2 beat pd (0.3) and new (diverged); joint 3 loses to pd.
    # cell b: pd diverged, new 0.5: arnac wins everywhere.
    assert result.per_joint == [["aaaaaaaaaa", "bbbbbbbbbb"]] * 2 + [["bbbbbbbbbb"]]
    assert result.all_joints == ["bbbbbbbbbb"]
    sentence = report.claim_sentence(cells)
    assert "on joint 3 in 1 of 2 cells (50 %)" in sentence
    assert "on every joint at once in 1 of 2 cells (50 %): it does not hold in every cell" in (
        sentence
    )
    summary = (out / "summary.md").read_text()
    assert "4 cells: 2 complete, 1 failed, 1 pending." in summary
    assert "| `cccccccccc` | seed=2 | RuntimeError: boom |" in summary
    assert "- `aaaaaaaaaa` (seed=0): pd on joint 3" in summary
    assert "| PD | 2/2 (100 %) | 2/2 (100 %) | 1/2 (50 %) |" in summary
    assert "| new | 2/2 (100 %) | 2/2 (100 %) | 2/2 (100 %) |" in summary
    # pd on joint 1: one value (0.3) and one diverged cell: no interval for n = 1.
    assert "| PD | 1 | 1 | 1 | 0.3 | – | – | 0.3 | 0.3 | 1 |" in summary
    assert (out / "summary.png").read_bytes()[:4] == b"\x89PNG"


def test_t_interval():
    assert t_quantile(0.975, 1) == pytest.approx(12.7062047, rel=1e-7)
    assert t_quantile(0.975, 3) == pytest.approx(3.1824463, rel=1e-7)
    assert t_quantile(0.975, 10) == pytest.approx(2.2281389, rel=1e-7)
    assert t_quantile(0.975, 10**6) == pytest.approx(1.9599658, rel=1e-6)
    s = stats([1.0, 2.0, 3.0, 4.0])
    half = 3.1824463 * math.sqrt(5 / 3) / 2
    assert (s.mean, s.low, s.high) == pytest.approx((2.5, 2.5 - half, 2.5 + half))


def test_intervals_count_distinct_outcomes_not_cells(tmp_path):
    """A deterministic controller gives bit-identical results in cells that differ only by the
    seed: those cells are one outcome (no interval), not independent samples."""
    out = tmp_path / "fake"
    fake_sweep(
        out,
        {
            f"cell{seed}{dist}": (
                {"seed": seed, "scenario.disturbance_time": dist},
                {
                    "ctc": entry([0.25, 0.5] if dist is None else [0.5, 1.0]),  # seed-free
                    "nnbc": entry([0.1 + 0.01 * seed, 0.2]),  # seed 0/1 differ on joint 1
                },
            )
            for seed in (0, 1, 2)
            for dist in (None, 6.0)
        },
    )
    report.write_reports(out, "fake", figure=False)
    summary = (out / "summary.md").read_text()
    # ctc: 6 cells, 2 distinct outcomes (with and without the disturbance)
    assert "| CTC | 1 | 6 | 2 | 0.375 | [-1.2133, 1.9633] | 0.17678 | 0.25 | 0.5 | 0 |" in summary
    # nnbc: the same values in both disturbance settings: 3 outcomes (the seeds); joint 2
    # is one value in all of them: the outcome vectors still differ, the spread is 0
    assert "| NNBC | 1 | 6 | 3 | 0.11 | [0.085159, 0.13484] | 0.01 | 0.1 | 0.12 | 0 |" in summary
    assert "| NNBC | 2 | 6 | 3 | 0.2 | [0.2, 0.2] | 0 | 0.2 | 0.2 | 0 |" in summary
    report.write_reports(out, "fake")  # the figure draws one outcome as a line, not a box
    assert (out / "summary.png").read_bytes()[:4] == b"\x89PNG"


def test_one_outcome_has_no_interval(tmp_path):
    out = tmp_path / "fake"
    fake_sweep(out, {f"c{s}": ({"seed": s}, {"pd": entry([0.3, 0.4])}) for s in range(4)})
    report.write_reports(out, "fake", figure=False)
    assert "| PD | 1 | 4 | 1 | 0.3 | – | – | 0.3 | 0.3 | 0 |" in (out / "summary.md").read_text()


def test_the_discretisation_error_is_a_column_and_its_largest_value_a_table(tmp_path):
    def measured(rmse, relative):
        found = {"reference_substeps": 40, "rmse_reference": rmse, "relative_error": relative}
        return {**entry(rmse), "discretisation": found}

    out = tmp_path / "fake"
    fake_sweep(out, {
        "aaaaaaaaaa": ({"seed": 0}, {"pd": measured([0.3, 0.2], [1e-6, 3e-6])}),
        "bbbbbbbbbb": ({"seed": 1}, {"pd": measured([0.3, 0.2], [2e-6, 1e-7])}),
    })  # fmt: skip
    report.write_reports(out, "fake", figure=False)
    rows = {(r["cell"], r["joint"]): r for r in read_csv(out / "results.csv")}
    assert float(rows[("bbbbbbbbbb", "1")]["discretisation"]) == 2e-6
    summary = (out / "summary.md").read_text()
    assert "| PD | 2 | 2.00e-06 | 3.00e-06 |" in summary
    assert "at 40 times the plant substeps" in summary
    plain = tmp_path / "plain"  # without the measurement: no column, no section
    fake_sweep(plain, {"aaaaaaaaaa": ({"seed": 0}, {"pd": entry([0.3, 0.2])})})
    report.write_reports(plain, "plain", figure=False)
    assert "discretisation" not in (plain / "results.csv").read_text()
    assert "Discretisation" not in (plain / "summary.md").read_text()
