"""Parameter sweeps on Ray: ``python -m arnac_torch.sweep --config configs/sweep_quick.yaml``.

A sweep file names a train config and the settings to vary::

    name: quick-seeds              # optional; default: the file's stem
    base: quick.yaml               # the train config every cell starts from (relative to this file)
    grid:                          # --set keys of the train CLI -> lists of values; the product
      seed: [0, 1]
      scenario.disturbance_time: [6.0, null]
    random:                        # optional: `count` draws, reproducible from `seed` (default 0)
      count: 3
      seed: 0
      ranges:
        gains.adaptation_rate: [10.0, 30.0]      # uniform in [lo, hi]
        gains.k: [30.0, 60.0]                    # base value is a list of 2: 2 independent draws
        gains.lam: [[5.0, 15.0], [2.0, 8.0]]     # or one [lo, hi] per element
    cell:                          # optional: Ray resources of one cell
      num_cpus: 1                  # CPUs per cell (torch.set_num_threads inside the cell)
      retries: 2                   # re-runs of a cell whose worker process died

The cells are the grid × the random draws (every grid point gets the same draws, so grid
points are compared on the same draws). Random draws: for each of the ``count`` draws, each key
of ``ranges`` in file order, element by element, from ``random.Random(seed)``; floats are
rounded to 6 significant digits; a key whose base value is an integer gets an integer uniform
on ``ceil(lo)..floor(hi)``; a key whose base value is a list of k numbers gets k independent
draws (from one shared range or from k per-element ranges). A key may not be both in ``grid``
and in ``ranges``.

Every cell's config is resolved and validated (``load_config(base, overrides)``) before any
cell runs; a bad sweep file or cell stops the sweep with exit status 2 and one line on stderr,
and nothing is written.

The sweep directory (``--out``; default ``runs/<name>-<timestamp>``)::

    cells.json        cell id -> overrides, in order (written first)
    sweep.yaml        the resolved sweep (base as an absolute path, grid, random, cell)
    cells/<id>/       one ordinary run directory per cell (config.yaml, metrics.json, ... as
                      ``python -m arnac_torch.train`` writes them; ``tensorboard --logdir
                      DIR/cells`` shows every cell)
    results.csv       tidy results, summary.md, summary.png: see
    :mod:`arnac_torch.report.sweep_report`

A cell id is the first 10 hex digits of the SHA-256 of the canonical JSON (sorted keys, no
spaces) of the cell's overrides as written, so it does not depend on the order of the grid or on
the other cells. A cell is complete when its directory has ``metrics.json`` and no
``INCOMPLETE`` marker. Each cell is one Ray task running :func:`run_cell`: what
``python -m arnac_torch.train --config BASE --set k=v ...`` does (``load_config``, the marker,
config.yaml, ``train.run`` with its atomic metrics.json), with ``torch.set_num_threads(num_cpus)``.
A cell whose run raises is marked failed (``failed: <error>`` in its marker; not retried); a task
whose worker process dies is retried (``cell.retries`` / ``--retries``), then marked failed;
neither stops the other cells.
Ctrl-C, SIGTERM or a killed driver leave every complete cell untouched; ``--resume`` re-runs only
the others (removing a half-written cell directory first). The reports are rebuilt from the cell
directories during the sweep (at most every few seconds) and at its end.

Without ``--address`` the sweep starts a private Ray instance bound to 127.0.0.1 (all CPUs of
this machine, no dashboard) and stops it at the end; ``--address auto|HOST:PORT`` joins a running
cluster instead, whose nodes must have arnac_torch installed and see the sweep directory at the
same path (a shared filesystem). As a library: :func:`load_sweep`, :func:`run_sweep` (with Ray
already initialised it uses that Ray and leaves it running) and
:func:`arnac_torch.report.sweep_report.write_reports` (rebuild the reports of a sweep directory).

Exit status: 0 all cells complete, 1 some cells failed (the others are complete), 2 bad input
(nothing written), 130 interrupted (finish with ``--resume``).

Why over 500 lines: the sweep file's schema, the Ray driver with retries and resume, and the
CLI are one feature; the reports are :mod:`arnac_torch.report.sweep_report`.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import difflib
import hashlib
import itertools
import json
import logging
import math
import os
import random
import shutil
import signal
import sys
import time
import traceback
from collections.abc import Sequence
from dataclasses import field
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import (
    BeforeValidator,
    ConfigDict,
    Field,
    PlainValidator,
    TypeAdapter,
    ValidationError,
    model_validator,
)
from pydantic.dataclasses import dataclass

from .._files import atomic_write_text
from .._version import __version__
from ..report import sweep_report as report
from . import train
from .config import Config, ConfigError, DuplicateKeyError, parse_override, read_yaml
from .experiment import load as load_config
from .rundir import new_run_dir

EXIT_OK, EXIT_FAILED_CELLS, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
RAY_MISSING = 'the sweep needs Ray: pip install "arnac-torch[ray]"'
REPORT_EVERY_S = 5.0
ID_LENGTH = 10


class SweepError(ValueError):
    """A sweep that cannot run; the message is one line meant for the user."""


# -- the sweep file's schema -------------------------------------------------------------------
class _Refused(ValueError):
    """A sweep file's value the schema refuses; the message follows the file's path."""


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def _set_key(what: str, key: Any) -> None:
    if not isinstance(key, str) or not key.strip():
        raise _Refused(f"{what} key {key!r} must be a --set key such as 'seed'")


def _grid(raw: Any) -> dict[str, list[Any]]:
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise _Refused("'grid' must be a mapping of --set keys to lists of values")
    for key, values in raw.items():
        _set_key("grid", key)
        if not isinstance(values, list):
            raise _Refused(f"grid key '{key}' must be a list of values, got {values!r}")
        if not values:
            raise _Refused(f"grid key '{key}' has an empty list of values")
        seen = set()
        for value in values:
            if _canonical(value) in seen:
                raise _Refused(
                    f"grid key '{key}' lists the value {report.format_value(value)} more than once"
                )
            seen.add(_canonical(value))
    return raw


def _range_pair(key: str, pair: Any) -> None:
    if not (
        isinstance(pair, list)
        and len(pair) == 2
        and all(_is_number(v) and math.isfinite(v) for v in pair)
    ):
        raise _Refused(
            f"random range of '{key}' must be [lo, hi] (two finite numbers) or a list of such "
            f"pairs, one per element, got {pair!r}"
        )
    lo, hi = pair
    if not lo < hi:
        raise _Refused(f"random range of '{key}': lower bound {lo} must be < {hi}")


def _ranges(raw: Any) -> dict[str, list]:
    if not isinstance(raw, dict) or not raw:
        raise _Refused("'random.ranges' must be a non-empty mapping of --set keys to [lo, hi]")
    for key, spec in raw.items():
        _set_key("random", key)
        per_element = isinstance(spec, list) and spec and all(isinstance(p, list) for p in spec)
        for pair in spec if per_element else [spec]:
            _range_pair(key, pair)
    return raw


def _whole(minimum: int | None, what: str):
    rule = "an integer" if minimum is None else f"an integer >= {minimum}"

    def check(value: Any) -> int:
        whole = isinstance(value, int) and not isinstance(value, bool)
        if not whole or (minimum is not None and value < minimum):
            raise _Refused(f"'{what}' must be {rule}, got {value!r}")
        return value

    return PlainValidator(check, json_schema_input_type=int)


def _positive_number(what: str):
    def check(value: Any) -> float:
        if not _is_number(value) or not value > 0:
            raise _Refused(f"'{what}' must be a number > 0, got {value!r}")
        return value

    return PlainValidator(check, json_schema_input_type=float)


def _sweep_name(value: Any) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip() or "/" in value or "\\" in value:
        raise _Refused(f"'name' must be a non-empty string without '/', got {value!r}")
    return value


def _base(value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise _Refused(f"'base' must be the path of a train config, got {value!r}")
    return value


_FILE = ConfigDict(extra="forbid")


@dataclass(config=_FILE, frozen=True)
class RandomDraws:
    """``random``: ``count`` draws of the ``ranges``, reproducible from ``seed``."""

    count: Annotated[int, _whole(1, "random.count"), Field(description="how many draws")]
    seed: Annotated[int, _whole(None, "random.seed"), Field(description="random.Random's seed")] = 0
    ranges: Annotated[
        dict[str, list],
        PlainValidator(_ranges, json_schema_input_type=dict[str, list]),
        Field(description="--set key -> [lo, hi], or one [lo, hi] per element"),
    ] = field(default_factory=dict)


@dataclass(config=_FILE, frozen=True)
class CellOptions:
    """``cell``: the Ray resources of one cell."""

    num_cpus: Annotated[
        float,
        _positive_number("cell.num_cpus"),
        Field(description="CPUs per cell (torch.set_num_threads inside the cell)"),
    ] = 1
    retries: Annotated[
        int,
        _whole(0, "cell.retries"),
        Field(description="re-runs of a cell whose worker process died"),
    ] = 2


@dataclass(config=_FILE, frozen=True)
class SweepFile:
    """A sweep file as written: the base config and the overrides every cell applies to it
    (each cell's overrides are then checked by the config's own schema)."""

    base: Annotated[
        str,
        PlainValidator(_base, json_schema_input_type=str),
        Field(description="the train config every cell starts from (relative to this file)"),
    ]
    name: Annotated[
        str | None,
        PlainValidator(_sweep_name, json_schema_input_type=str | None),
        Field(description="the sweep's name; default: the file's stem"),
    ] = None
    grid: Annotated[
        dict[str, list[Any]],
        PlainValidator(_grid, json_schema_input_type=dict[str, list] | None),
        Field(description="--set key -> its values; the cells are their product"),
    ] = field(default_factory=dict)
    random: Annotated[RandomDraws | None, Field(description="random draws on top of the grid")] = (
        None
    )
    cell: Annotated[
        CellOptions,
        BeforeValidator(lambda v: {} if v is None else v),
        Field(description="the Ray resources of one cell"),
    ] = field(default_factory=CellOptions)

    @model_validator(mode="after")
    def _cells(self) -> SweepFile:
        for key in self.random.ranges if self.random else ():
            if key in self.grid:
                raise _Refused(f"key '{key}' is in both 'grid' and 'random.ranges'")
        if not self.grid and self.random is None:
            raise _Refused("the sweep has no cells: give a 'grid' or a 'random' section")
        return self


_SWEEP_FILE = TypeAdapter(SweepFile)
_SECTIONS = {(): SweepFile, ("random",): RandomDraws, ("cell",): CellOptions}


def _unknown(key: Any, section: tuple) -> str:
    valid = tuple(_SECTIONS[section].__pydantic_fields__)
    if section == ():  # the file's keys in the order the module doc lists them
        valid = ("name", "base", "grid", "random", "cell")
    close = difflib.get_close_matches(str(key), valid, n=1)
    what = f"{section[0]} key" if section else "sweep key"
    hint = f"; did you mean '{close[0]}'?" if close else ""
    return f"unknown {what} '{key}'{hint} (valid keys: {', '.join(valid)})"


def _sweep_message(error: dict) -> str:
    loc, kind = tuple(error["loc"]), error["type"]
    cause = (error.get("ctx") or {}).get("error")
    if isinstance(cause, _Refused):
        return str(cause)
    if kind == "unexpected_keyword_argument":
        return _unknown(loc[-1], loc[:-1])
    if kind == "missing" and loc == ("base",):
        return "missing key 'base' (the train config every cell starts from)"
    if kind == "missing" and loc == ("random", "count"):
        return "'random.count' must be an integer >= 1, got None"
    if kind == "dataclass_type" and loc in _SECTIONS:
        keys = ", ".join(_SECTIONS[loc].__pydantic_fields__)
        return f"'{loc[0]}' must be a mapping with keys {keys}"
    return f"'{'.'.join(map(str, loc))}': {error['msg']}"  # a case this table lacks


def read_sweep_file(path: Path) -> SweepFile:
    """The sweep file at ``path``, checked by its schema (SweepError, one line)."""
    if not path.is_file():
        raise SweepError(f"sweep file not found: {path}")
    try:
        data = read_yaml(path)  # the train configs' reader: YAML 1.2 floats, no duplicate keys
    except DuplicateKeyError as dup:
        raise SweepError(f"{path}: duplicate key '{dup.key}' at line {dup.line}") from None
    except ConfigError as exc:
        raise SweepError(str(exc)) from None
    if not isinstance(data, dict):
        raise SweepError(
            f"{path}: a sweep file must be a mapping with keys name, base, grid, random, cell"
        )
    try:
        return _SWEEP_FILE.validate_python(data)
    except ValidationError as exc:
        raise SweepError(f"{path}: {_sweep_message(exc.errors()[0])}") from None


def sweep_schema() -> dict[str, Any]:
    """The sweep file as JSON Schema."""
    return _SWEEP_FILE.json_schema()


# -- the sweep file ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Cell:
    id: str
    overrides: dict[str, Any]
    config: Config

    @property
    def set_args(self) -> list[str]:
        """The overrides as the train CLI's ``--set key=value`` arguments."""
        return [f"{k}={report.yaml_flow(v)}" for k, v in self.overrides.items()]

    def describe(self) -> str:
        return f"{self.id} ({report.describe(self.overrides)})"


@dataclasses.dataclass
class Sweep:
    path: Path
    name: str
    base: Path
    grid: dict[str, list[Any]]
    random: RandomDraws | None
    num_cpus: float
    retries: int
    cells: list[Cell]

    def cells_mapping(self) -> dict[str, dict[str, Any]]:
        return {c.id: c.overrides for c in self.cells}

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "base": str(self.base.resolve()),
            "grid": self.grid,
            "random": None if self.random is None else dataclasses.asdict(self.random),
            "cell": {"num_cpus": self.num_cpus, "retries": self.retries},
        }


def cell_id(overrides: dict[str, Any]) -> str:
    canonical = json.dumps(overrides, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(canonical.encode()).hexdigest()[:ID_LENGTH]


def _lookup(data: dict[str, Any], key: str) -> Any:
    node: Any = data
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _round(value: float) -> float:
    return float(f"{value:.6g}")


def draws(spec: RandomDraws, base: dict[str, Any]) -> list[dict[str, Any]]:
    """The ``count`` random draws of a sweep's ``random`` section (rules in the module doc)."""
    rng = random.Random(spec.seed)
    out = []
    for _ in range(spec.count):
        draw: dict[str, Any] = {}
        for key, ranges in spec.ranges.items():
            current = _lookup(base, key)
            per_element = all(isinstance(p, list) for p in ranges)
            if per_element:
                draw[key] = [_draw(rng, p, None) for p in ranges]
            elif isinstance(current, list) and current and all(map(_is_number, current)):
                draw[key] = [_draw(rng, ranges, v) for v in current]
            else:
                draw[key] = _draw(rng, ranges, current)
        out.append(draw)
    return out


def _draw(rng: random.Random, pair: list[float], current: Any) -> float | int:
    lo, hi = pair
    if isinstance(current, int) and not isinstance(current, bool):
        return rng.randint(math.ceil(lo), math.floor(hi))
    return _round(rng.uniform(lo, hi))


def parse_sets(sets: Sequence[str]) -> dict[str, Any]:
    """``--set key=value`` arguments as overrides (values parsed as train's ``--set``)."""
    try:
        return dict(parse_override(item) for item in sets)
    except ConfigError as exc:
        raise SweepError(str(exc)) from None


def load_sweep(path: str | Path, sets: Sequence[str] = ()) -> Sweep:
    """Read and check a sweep file and resolve + validate every cell; raise SweepError.
    ``sets``: ``key=value`` overrides every cell applies after its own (the CLI's ``--set``;
    they are part of each cell's overrides, so of its id and of results.csv)."""
    path = Path(path)
    fixed = parse_sets(sets)
    file = read_sweep_file(path)
    base = path.parent / file.base
    if not base.is_file():
        raise SweepError(f"{path}: base config not found: {base}")
    try:
        base_config = load_config(base, [])
    except ConfigError as exc:
        raise SweepError(f"{path}: base config {base}: {exc}") from None
    grid, spec = file.grid, file.random
    points = [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]
    random_draws = draws(spec, base_config.to_dict()) if spec else [{}]
    cells: list[Cell] = []
    seen: dict[str, dict[str, Any]] = {}
    for point in points:
        for draw in random_draws:
            overrides = {**point, **draw, **fixed}
            cid = cell_id(overrides)
            if cid in seen:
                raise SweepError(
                    f"{path}: two cells have the same overrides ({report.describe(overrides)})"
                )
            seen[cid] = overrides
            cell = Cell(cid, overrides, base_config)
            try:
                config = load_config(base, cell.set_args)
            except ConfigError as exc:
                raise SweepError(f"{path}: cell {cell.describe()}: {exc}") from None
            cells.append(dataclasses.replace(cell, config=config))
    name = file.name or path.stem
    return Sweep(path, name, base, grid, spec, file.cell.num_cpus, file.cell.retries, cells)


# -- one cell ----------------------------------------------------------------------------------
def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def run_cell(
    cell_dir: str | Path, base: str | Path, overrides: list[str], *, num_threads: int | None = None
) -> dict[str, Any]:
    """Run one cell into ``cell_dir`` as ``python -m arnac_torch.train --config base --set ...``
    does: ``load_config(base, overrides)``, the INCOMPLETE marker while it runs, config.yaml,
    ``train.run`` (which writes metrics.json atomically), then the marker removed; a failure
    leaves ``failed: ...`` in the marker. An earlier attempt's directory is removed first.
    Returns ``{"status": "ok" | "failed", ...}``."""
    import torch

    if num_threads:
        torch.set_num_threads(num_threads)
    run_dir = Path(cell_dir)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    marker = run_dir / train.INCOMPLETE_MARKER
    # The attempt's token in the marker: a stray earlier attempt (a worker of a killed driver
    # that has not exited yet) never marks this attempt's directory failed or complete.
    token = f"attempt {os.getpid()}-{time.time_ns()}"
    atomic_write_text(marker, f"run in progress ({token})\n")

    def mine() -> bool:
        try:
            return token in marker.read_text()
        except OSError:
            return False

    try:
        config = load_config(base, overrides)
        config_text = yaml.safe_dump(config.to_dict(), sort_keys=False)
        atomic_write_text(run_dir / "config.yaml", config_text)
        metrics = train.run(config, run_dir, quiet=True)
    except KeyboardInterrupt:
        if mine():
            atomic_write_text(marker, "interrupted: this run directory is incomplete\n")
        raise
    except Exception as exc:  # the cell failed; the sweep goes on
        error = _one_line(f"{type(exc).__name__}: {exc}")
        if mine():
            atomic_write_text(marker, f"failed: {error}\n")
        return {"status": "failed", "error": error, "traceback": traceback.format_exc()}
    if not mine():
        return {"status": "failed", "error": "superseded by a later attempt at this cell"}
    marker.unlink()
    return {"status": "ok", "seconds": metrics.timings.get("total")}


def _cell_task(cell_dir: str, base: str, overrides: list[str], num_threads: int) -> dict[str, Any]:
    """The Ray task (a module-level function: workers import it by name)."""
    return run_cell(cell_dir, base, overrides, num_threads=num_threads)


# -- Ray ---------------------------------------------------------------------------------------
class RayMissing(SweepError):
    def __init__(self) -> None:
        super().__init__(RAY_MISSING)


def import_ray(local: bool):
    """Import Ray; for a local instance first make Ray use the loopback address only."""
    if local:
        # Read when ray is imported: without it Ray binds to this machine's outward address.
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise RayMissing() from None
    if local:
        # Private on purpose: RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER is Ray's public switch (added for
        # ray-project/ray#30770 by #31166), but Ray reads it once, into ray._private.ray_constants,
        # when ray is first imported; a ray imported earlier in this process needs the constant
        # itself. Suppressed if a Ray release moves it: the GCS check in init_ray still guards.
        with contextlib.suppress(ImportError, AttributeError):
            from ray._private import ray_constants

            ray_constants.ENABLE_RAY_CLUSTER = False
    return ray


def local_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _loopback(address: str) -> bool:
    host = address.rsplit(":", 1)[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


def init_ray(address: str | None = None, *, num_cpus: int | None = None):
    """Start a private Ray bound to 127.0.0.1 (``address`` None) or join a cluster.

    For a local instance, or a cluster at a loopback address (127.x, localhost), this process
    gets ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (else Ray swaps 127.0.0.1 for this machine's
    outward address); every process gets ``RAY_USAGE_STATS_ENABLED=0`` unless set.

    Returns ``(ray, started)``; ``started`` is False when Ray was already initialised (then it
    is used as it is). Raises SweepError when Ray is missing or the cluster cannot be joined.
    """
    ray = import_ray(address is None or _loopback(address))
    if ray.is_initialized():
        return ray, False
    common = {"logging_level": logging.ERROR, "log_to_driver": False}
    if address is None:
        ray.init(
            address="local",
            num_cpus=num_cpus or local_cpus(),
            include_dashboard=False,
            # No public ray.init argument sets the node's own address (only the CLI's
            # `ray start --node-ip-address`); Ray's maintainers give this one as the workaround
            # (ray-project/ray#30770, #37314). Checked below: the GCS must be on 127.0.0.1.
            _node_ip_address="127.0.0.1",
            **common,
        )
        gcs = ray.get_runtime_context().gcs_address
        if not gcs.startswith("127.0.0.1:"):
            ray.shutdown()
            raise SweepError(f"the local Ray instance did not bind to 127.0.0.1 (GCS at {gcs})")
    else:
        try:
            ray.init(address=address, **common)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise SweepError(
                f"cannot join the Ray cluster at {address}: {_one_line(exc)}"
            ) from None
    return ray, True


# -- the sweep directory -----------------------------------------------------------------------
OWN_FILES = (
    report.CELLS_FILE,
    "sweep.yaml",
    report.RESULTS_CSV,
    report.SUMMARY_MD,
    report.SUMMARY_PNG,
)


def check_out(sweep: Sweep, out: Path, *, resume: bool, overwrite: bool) -> None:
    """Refuse a directory the sweep may not write into (raises SweepError; writes nothing)."""
    if resume and overwrite:
        raise SweepError("--resume and --overwrite exclude each other")
    if not out.exists():
        return
    if not out.is_dir():
        raise SweepError(f"{out} exists and is not a directory")
    if not (resume or overwrite):
        raise SweepError(
            f"sweep directory {out} already exists; pass --resume to finish it or --overwrite "
            "to start it over"
        )
    if resume:
        cells_file = out / report.CELLS_FILE
        if not cells_file.is_file():
            if any(out.iterdir()):
                raise SweepError(
                    f"{out} is not a sweep directory (no {report.CELLS_FILE}); use --overwrite "
                    "or another --out"
                )
            return
        try:
            previous = json.loads(cells_file.read_text())
        except ValueError:
            previous = None
        if previous != json.loads(json.dumps(sweep.cells_mapping())):
            raise SweepError(
                f"{out} holds another sweep: its {report.CELLS_FILE} differs from the cells of "
                f"{sweep.path}; use --overwrite or another --out"
            )


def prepare_out(sweep: Sweep, out: Path, *, overwrite: bool) -> list[Cell]:
    """Write cells.json and sweep.yaml; remove what must go; return the cells still to run."""
    if overwrite and out.is_dir():
        if (out / report.CELLS_DIR).is_dir():
            shutil.rmtree(out / report.CELLS_DIR)
        for name in OWN_FILES:
            with contextlib.suppress(FileNotFoundError):
                (out / name).unlink()
    (out / report.CELLS_DIR).mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / report.CELLS_FILE, json.dumps(sweep.cells_mapping(), indent=2) + "\n")
    resolved = {**sweep.to_dict(), "arnac_torch": __version__}
    atomic_write_text(out / "sweep.yaml", yaml.safe_dump(resolved, sort_keys=False))
    todo = []
    for cell in sweep.cells:
        cell_dir = out / report.CELLS_DIR / cell.id
        if report.is_complete(cell_dir):
            continue
        if cell_dir.exists():  # half-written, failed or interrupted: start it afresh
            shutil.rmtree(cell_dir)
        todo.append(cell)
    return todo


def _mark_failed(cell_dir: Path, error: str) -> None:
    cell_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(cell_dir / train.INCOMPLETE_MARKER, f"failed: {_one_line(error)}\n")


@dataclasses.dataclass
class Outcome:
    total: int
    done: int
    failed: int
    interrupted: bool
    seconds: float
    cells: list[report.CellResult]

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return EXIT_INTERRUPTED
        return EXIT_FAILED_CELLS if self.failed else EXIT_OK


def execute(
    ray,
    sweep: Sweep,
    out: Path,
    todo: list[Cell],
    *,
    retries: int,
    max_parallel: int | None = None,
    quiet: bool = False,
) -> Outcome:
    """Run ``todo`` as Ray tasks (at most ``max_parallel`` in flight; default: as many as the
    cluster's CPUs hold) and rebuild the reports; Ctrl-C/SIGTERM cancel the running cells."""
    from tqdm.auto import tqdm

    out = out.resolve()
    start = time.perf_counter()
    threads = max(1, int(sweep.num_cpus))
    base = str(sweep.base.resolve())
    task = ray.remote(_cell_task).options(
        num_cpus=sweep.num_cpus, max_retries=retries, retry_exceptions=False
    )
    if max_parallel is None:
        cpus = ray.cluster_resources().get("CPU", 1)
        max_parallel = max(1, int(cpus // sweep.num_cpus))
    queue = list(todo)
    in_flight: dict[Any, Cell] = {}
    done = len(sweep.cells) - len(todo)
    failed = 0
    interrupted = False
    last_report = time.monotonic()
    bar = tqdm(
        total=len(sweep.cells),
        initial=done,
        desc=f"sweep {sweep.name}",
        unit="cell",
        disable=quiet,
        dynamic_ncols=True,
    )
    previous_sigterm = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        while queue or in_flight:
            while queue and len(in_flight) < max_parallel:
                cell = queue.pop(0)
                cell_dir = out / report.CELLS_DIR / cell.id
                ref = task.remote(str(cell_dir), base, cell.set_args, threads)
                in_flight[ref] = cell
            bar.set_postfix(done=done, failed=failed, running=len(in_flight), refresh=False)
            bar.refresh()
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=1.0)
            for ref in ready:
                cell = in_flight.pop(ref)
                cell_dir = out / report.CELLS_DIR / cell.id
                try:
                    result = ray.get(ref)
                except Exception as exc:  # the worker died (after the retries) or Ray failed
                    result = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
                    if not report.is_complete(cell_dir):
                        _mark_failed(cell_dir, f"after {retries} retries: {result['error']}")
                if result["status"] == "ok" and not report.is_complete(cell_dir):
                    _mark_failed(
                        cell_dir,
                        "the cell finished but its directory is not complete here (with "
                        "--address the sweep directory must be on a filesystem shared by all "
                        "nodes, at the same path)",
                    )
                if report.is_complete(cell_dir):
                    done += 1
                else:
                    failed += 1
                bar.set_postfix(done=done, failed=failed, running=len(in_flight), refresh=False)
                bar.update(1)
            if ready and time.monotonic() - last_report > REPORT_EVERY_S:
                report.write_reports(out, sweep.name, figure=False)
                last_report = time.monotonic()
    except KeyboardInterrupt:
        interrupted = True
        for ref in in_flight:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
    finally:
        signal.signal(signal.SIGTERM, previous_sigterm)
        bar.set_postfix(done=done, failed=failed, running=0, refresh=False)
        bar.close()
    cells = report.write_reports(out, sweep.name, figure=True)
    return Outcome(
        total=len(sweep.cells),
        done=sum(c.status == report.OK for c in cells),
        failed=sum(c.status == report.FAILED for c in cells),
        interrupted=interrupted,
        seconds=time.perf_counter() - start,
        cells=cells,
    )


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    *,
    resume: bool = False,
    overwrite: bool = False,
    address: str | None = None,
    max_parallel: int | None = None,
    retries: int | None = None,
    quiet: bool = False,
) -> Outcome:
    """The whole sweep into ``out``: checks, Ray, cells.json, the cells, the reports."""
    out = Path(out)
    check_out(sweep, out, resume=resume, overwrite=overwrite)
    ray, started = init_ray(address)
    try:
        cpus = ray.cluster_resources().get("CPU", 0)
        if address is None and sweep.num_cpus > cpus:  # would wait forever (a cluster may grow)
            raise SweepError(
                f"cell.num_cpus = {sweep.num_cpus} is more than the {cpus:g} CPUs Ray has here"
            )
        todo = prepare_out(sweep, out, overwrite=overwrite)
        return execute(
            ray,
            sweep,
            out,
            todo,
            retries=sweep.retries if retries is None else retries,
            max_parallel=max_parallel,
            quiet=quiet,
        )
    finally:
        if started:
            ray.shutdown()


# -- CLI ---------------------------------------------------------------------------------------
def _count(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
    return value


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m arnac_torch.sweep",
        description="Run a grid (and optional random draws) of train configs as Ray tasks, one "
        "run directory per cell, and summarise them: results.csv, summary.md (means with 95 %% "
        "t-intervals, win rates of arnac, the paper's claim), summary.png.",
        epilog="example: python -m arnac_torch.sweep --config configs/sweep_quick.yaml "
        "--out runs/sweep-try",
    )
    parser.add_argument("--config", required=True, help="sweep YAML (see configs/sweep_*.yaml)")
    parser.add_argument("--out", help="sweep directory (default runs/<name>-<timestamp>)")
    parser.add_argument(
        "--address",
        help="join a running Ray cluster (auto or HOST:PORT) instead of starting a local one",
    )
    parser.add_argument(
        "--resume", action="store_true", help="finish the sweep in --out (complete cells are kept)"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="start the sweep in --out over (cells removed)"
    )
    parser.add_argument(
        "--max-parallel",
        type=lambda s: _count(s, 1),
        metavar="N",
        help="at most N cells at a time (default: as many as Ray's CPUs hold)",
    )
    parser.add_argument(
        "--retries",
        type=lambda s: _count(s, 0),
        metavar="N",
        help="re-runs of a cell whose worker process died (default: cell.retries, 2)",
    )
    parser.add_argument(
        "--set",
        dest="sets",
        action="extend",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="a config override every cell applies after its own, e.g. "
        "sim.reference_substeps=40 (pass the same ones with --resume)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        if args.resume and args.overwrite:
            raise SweepError("--resume and --overwrite exclude each other")
        if args.resume and not args.out:
            raise SweepError("--resume needs --out DIR (the sweep directory to finish)")
        sweep = load_sweep(args.config, args.sets)
        out = Path(args.out) if args.out else new_run_dir(sweep.name)
        outcome = run_sweep(
            sweep,
            out,
            resume=args.resume,
            overwrite=args.overwrite,
            address=args.address,
            max_parallel=args.max_parallel,
            retries=args.retries,
            quiet=args.quiet,
        )
    except SweepError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:  # before the cells started (Ray starting) or while reporting
        print("\ninterrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(
        f"sweep {sweep.name}: {report.plural(outcome.total, 'cell')}, {outcome.done} complete, "
        f"{outcome.failed} failed ({outcome.seconds:.1f} s); results in {out}"
    )
    print(report.claim_sentence(outcome.cells))
    if outcome.interrupted:
        print(
            f"interrupted; finish with: python -m arnac_torch.sweep --config {args.config} "
            f"--out {out} --resume" + "".join(f" --set {s}" for s in args.sets),
            file=sys.stderr,
        )
    return outcome.exit_code
