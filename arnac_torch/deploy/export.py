"""A trained controller out of Python: one AOTInductor package a C++ 1 kHz loop can run.

``python -m arnac_torch.export CHECKPOINT --out FILE.pt2 [--dtype float64|float32] [--batch B]
[--overwrite]`` (or :func:`export_controller`) writes one ``.pt2`` package holding two models,
each loadable with ``torch._inductor.package.load_package(path, model_name)`` from Python or
``torch::inductor::AOTIModelPackageLoader(path, model_name)`` from C++:

* ``init``: ``(q [B, n]) -> W0 [B, r, n]``, the controller state at reset (Ŵ(0) of eq. 22);
* ``step``: ``(q, qd, q_d, qd_d, qdd_d [B, n] each, W [B, r, n]) -> (tau [B, n], W_next)``,
  one control period of the law at the checkpoint's ``dt`` (eq. 20 and the Euler step of eq. 22
  for the adaptive law).

Memory-less controllers (CTC, PD, linear, robust) carry an empty state: r = 0, so ``W`` is a
``[B, 0, n]`` tensor that ``step`` returns unchanged. CTC carries its nominal model inside the
graph. The graphs are traced from the very ``Controller.step`` the Python closed loop runs (no
second copy of a law); the package's metadata holds the controller name, gains, dt, dtype, joint
names, the torch and arnac_torch versions and the checkpoint's sha256.

ONNX is not offered: the dynamo exporter stores the law's Python-float scalars (dt·X, the robust
gain, the width floor) as float32 constants in a float64 graph (1.6e-7 N·m off after 10 s,
measured), and the laws keep those scalars as Python floats so that the compiled closed loop
stays one source; an ONNX path that is exact would need them as float64 buffers everywhere.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from .._version import __version__
from ..controllers import Controller
from .checkpoint import DTYPES, CheckpointError, checkpoint_info, load_controller

EXIT_USAGE = 2
MODELS = ("init", "step")
METADATA_PREFIX = "arnac_torch."


class ExportError(ValueError):
    """An export that cannot be done; the message is meant for the user."""


class InitFunction(nn.Module):
    """``(q [B, n]) -> W0 [B, r, n]``: the controller's state at reset (r = 0 if it has none)."""

    def __init__(self, controller: Controller) -> None:
        super().__init__()
        self.controller = controller

    def forward(self, q: Tensor) -> Tensor:
        state = self.controller.init_state(q.shape[0], q.dtype, q.device)
        if not state:
            return q.new_zeros(q.shape[0], 0, q.shape[-1])
        (weights,) = state
        # Ŵ(0) is a function of the model's constants alone, and AOTInductor then returns the
        # constant's own storage: every call the same buffer, freed with the loaded model (seen
        # as garbage weights once the loader object was gone). A term in q makes it a fresh
        # output each call; w + 0·q is w exactly for any finite q.
        return weights + 0.0 * q[:, :1, None]


class StepFunction(nn.Module):
    """One control period as a pure function of tensors: ``(q, qd, q_d, qd_d, qdd_d, W) ->
    (tau, W_next)``, calling the controller's own :meth:`~Controller.step` at period ``dt``."""

    def __init__(self, controller: Controller, dt: float) -> None:
        super().__init__()
        self.controller = controller
        self.dt = float(dt)

    def forward(self, q, qd, q_d, qd_d, qdd_d, weights):
        reference = torch.stack((q_d, qd_d, qdd_d), dim=-2)
        state = (weights,) if weights.shape[-2] > 0 else ()
        tau, state, _ = self.controller.step(state, q, qd, reference, self.dt)
        # an output must not alias an input: a law that keeps its state returns a copy
        next_weights = state[0] if state else weights
        return tau, next_weights.clone() if next_weights is weights else next_weights


def example_inputs(controller: Controller, dof: int, batch: int, dtype: torch.dtype):
    """Inputs of the right shapes for tracing ``init`` and ``step`` (values do not matter)."""
    q = torch.linspace(-0.5, 0.5, batch * dof, dtype=dtype).reshape(batch, dof)
    with torch.no_grad():
        weights = InitFunction(controller)(q)
    return (q,), (q, 0.5 * q, q + 0.1, -q, 0.2 * q, weights)


def _metadata(values: dict[str, Any]) -> dict[str, str]:
    """Package metadata is a str -> str map: every value as JSON (strings as they are)."""
    return {
        METADATA_PREFIX + k: v if isinstance(v, str) else json.dumps(v) for k, v in values.items()
    }


def read_metadata(path: str | os.PathLike, model: str = "step") -> dict[str, Any]:
    """The arnac_torch metadata of an exported package, JSON values decoded."""
    from torch._inductor.package import load_package

    raw = load_package(str(path), model).get_metadata()
    out = {}
    for key, value in raw.items():
        if key.startswith(METADATA_PREFIX):
            with contextlib.suppress(json.JSONDecodeError):
                value = json.loads(value)
            out[key.removeprefix(METADATA_PREFIX)] = value
    return out


def _check_target(path: Path, overwrite: bool) -> None:
    if path.suffix != ".pt2":
        raise ExportError(f"--out {path}: the package file name must end in .pt2")
    if path.is_dir():
        raise ExportError(f"--out {path} is a directory, not a .pt2 file")
    if path.exists() and not overwrite:
        raise ExportError(f"--out {path} already exists; pass --overwrite to replace it")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ExportError(f"--out {path}: directory {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise ExportError(f"--out {path}: directory {folder} is not writable")


def export_controller(
    source: str | os.PathLike | Controller,
    path: str | os.PathLike,
    *,
    dt: float | None = None,
    dtype: torch.dtype = torch.float64,
    batch: int = 1,
    overwrite: bool = False,
    name: str | None = None,
    joint_names: list[str] | None = None,
) -> Path:
    """Export a controller (a checkpoint path, or a :class:`Controller`) to one AOTInductor
    package at ``path`` (``.pt2``) with the models ``init`` and ``step`` (module docstring).

    ``dt`` defaults to the checkpoint's control period (a controller object needs it);
    ``dtype`` is the dtype of every input and output; ``batch`` the number of robots B (a
    population network needs B equal to its population). Writes atomically: on any error the
    target is untouched. Raises :class:`ExportError` or
    :class:`~arnac_torch.CheckpointError` (both ``ValueError``) for bad input.
    """
    from torch._inductor import aot_compile
    from torch._inductor.package import package_aoti

    path = Path(path)
    _check_target(path, overwrite)
    if dtype not in DTYPES.values():
        raise ExportError(f"unknown dtype {dtype}; valid: {', '.join(DTYPES)}")
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ExportError(f"--batch must be a positive integer, got {batch!r}")
    info: dict[str, Any] = {}
    if isinstance(source, Controller):
        if dt is None:
            raise ExportError("exporting a controller object needs its control period dt")
        controller, digest = source, None
    else:
        info = checkpoint_info(source)
        controller = load_controller(source, dtype=dtype)
        digest = hashlib.sha256(Path(source).read_bytes()).hexdigest()
        name = name or info["controller"]["name"]
        joint_names = joint_names or (info.get("robot") or {}).get("joint_names")
        dt = info["dt"] if dt is None else dt
    if not dt > 0:
        raise ExportError(f"dt must be > 0, got {dt}")
    controller = controller.to(dtype=dtype).eval()
    dof = getattr(controller, "dof", None) or len(joint_names or ()) or _gain_length(controller)
    population = getattr(getattr(controller, "rbf", None), "population", None)
    if population is not None and population != batch:
        raise ExportError(
            f"the controller's network is a population of {population}: export it with "
            f"--batch {population}"
        )
    init_args, step_args = example_inputs(controller, dof, batch, dtype)
    metadata = _metadata(
        {
            "controller": name or type(controller).__name__,
            "law": type(controller).__name__,
            "settings": controller.settings(),
            "dt": float(dt),
            "dtype": str(dtype).removeprefix("torch."),
            "batch": batch,
            "dof": dof,
            "state_rows": int(step_args[-1].shape[-2]),
            "joint_names": list(joint_names) if joint_names else None,
            "torch_version": torch.__version__,
            "version": __version__,
            "checkpoint_sha256": digest,
        }
    )
    files: dict[str, list] = {}
    with torch.no_grad():
        for model, module, args in (
            ("init", InitFunction(controller), init_args),
            ("step", StepFunction(controller, dt), step_args),
        ):
            program = torch.export.export(module, args)
            files[model] = aot_compile(
                program.module(),
                args,
                options={"aot_inductor.package": True, "aot_inductor.metadata": metadata},
            )
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".pt2", dir=path.parent or ".")
    os.close(fd)
    try:
        package_aoti(tmp, files)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def _gain_length(controller: Controller) -> int:
    for gain_name in controller.gain_names:
        value = getattr(controller, gain_name)
        if value.dim() == 1:
            return value.numel()
    raise ExportError(
        "cannot tell the number of joints of a controller whose gains are all scalars: "
        "pass joint_names"
    )


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m arnac_torch.export",
        description="Export a saved controller (rbf_<name>.pt or ctrl_<name>.pt of a run) to "
        "one AOTInductor package with the models 'init' and 'step', for a C++ control loop "
        "(see examples/cpp/).",
        epilog="example: python -m arnac_torch.export runs/paper-<stamp>/rbf_arnac.pt "
        "--out arnac.pt2",
    )
    parser.add_argument("checkpoint", help="a controller checkpoint of a run")
    parser.add_argument("--out", required=True, help="the package to write (FILE.pt2)")
    parser.add_argument("--dtype", default="float64", help="float64 (default) or float32")
    parser.add_argument("--batch", default="1", help="robots per call B (default 1)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        if args.dtype not in DTYPES:
            raise ExportError(f"--dtype: unknown dtype {args.dtype!r}; valid: {', '.join(DTYPES)}")
        try:
            batch = int(args.batch)
        except ValueError:
            raise ExportError(f"--batch must be a positive integer, got {args.batch!r}") from None
        start = time.perf_counter()
        path = export_controller(
            args.checkpoint,
            args.out,
            dtype=DTYPES[args.dtype],
            batch=batch,
            overwrite=args.overwrite,
        )
    except (ExportError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"error: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    meta = read_metadata(path)
    print(
        f"exported {meta['controller']} ({meta['law']}, {meta['dtype']}, batch {meta['batch']}, "
        f"dt {meta['dt']:g} s) to {path} in {time.perf_counter() - start:.1f} s"
    )
    return 0
