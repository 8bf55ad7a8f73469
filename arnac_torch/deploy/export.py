"""A trained controller out of Python: one AOTInductor package a C++ 1 kHz loop can run.

``python -m arnac_torch.export CHECKPOINT --out FILE.pt2 [--dtype ...] [--batch B] [--safety
on|off] [--torque-limits ...] [--weight-bound W] [--mjcf F.xml] [--states F.txt] [--overwrite]``
(or :func:`export_controller`; ``--help`` explains each) writes one ``.pt2`` package of three
models, each loadable with ``torch._inductor.package.load_package(path, model_name)`` from Python or
``torch::inductor::AOTIModelPackageLoader(path, model_name)`` from C++:

* ``init``: ``(q [B, n]) -> W0 [B, r, n]``, the controller state at reset (Ŵ(0) of eq. 22);
* ``step``: ``(q, qd, q_d, qd_d, qdd_d [B, n] each, W [B, r, n]) -> (tau [B, n], W_next,
  status [B] int32)``, one control period of the law at the checkpoint's ``dt`` (eq. 20 and the
  Euler step of eq. 22 for the adaptive law) inside the safety layer
  (:mod:`arnac_torch.deploy.safety`: torque clip, fallback on bad input, ‖Ŵ‖ bound,
  joint-range reflex; ``status`` says which acted). ``--safety off`` leaves the layer out
  (``status`` is then always 0);
* ``reference``: ``(t [1] float64) -> (q_d, qd_d, qdd_d [1, n])``, the run's desired
  trajectory (a checkpoint that records its run's config; absent otherwise).

The metadata's ``scenario`` is the rest of the closed loop the run deployed the controller in
(friction coefficients, payload link/mass/time, disturbance amplitudes/frequency/time, q(0),
T, dt, integrator, torque limits): with ``--mjcf FILE.xml`` (the robot's MJCF by
:func:`arnac_torch.plants.mujoco.mjcf`, payload body included) it is everything
``examples/cpp``'s ``arnac_closed_loop`` needs to rerun that loop without Python.

Memory-less controllers (CTC, PD, linear, robust) carry an empty state: r = 0, so ``W`` is a
``[B, 0, n]`` tensor that ``step`` returns unchanged. CTC carries its nominal model inside the
graph. The graphs are traced from the very ``Controller.step`` the Python closed loop runs (no
second copy of a law); the package's metadata holds the controller name, gains, dt, dtype, joint
names, the torch and arnac_torch versions and the checkpoint's sha256.

Why over 500 lines: the export, its checks (one-line errors, exit 2, nothing written), the
``--states`` and ``--mjcf`` side files and the CLI are one user-facing command. Why not ONNX:
docs/decisions/2026-12-24-onnx-left-out.md.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import math
import os
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from .._files import _umask, atomic_write_text
from .._version import __version__
from ..controllers import Controller
from ..plants import torque_limits as resolve_torque_limits
from ..robots import RobotModel
from ..sim.scenario import EVENT_TOLERANCE
from ..sim.simulation import RolloutSpec
from .checkpoint import (
    DTYPES,
    CheckpointError,
    checkpoint_info,
    load_controller,
    robot_from_info,
    rollout_spec,
)
from .safety import STATUS_BITS, SafeStep, SafetyRules, default_rules

EXIT_USAGE = 2
MODELS = ("init", "step", "reference")
METADATA_PREFIX = "arnac_torch."


class ExportError(ValueError):
    """An export that cannot be done; the message is meant for the user."""


#: torch.export's own deprecation notice (pytree's LeafSpec), printed from inside torch on
#: every export: not the user's to act on.
_TORCH_NOISE = r"`isinstance\(treespec, LeafSpec\)` is deprecated"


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


class UnguardedStep(nn.Module):
    """``--safety off``: the law alone, with the status output of the guarded step (always 0)
    so that a C++ loop reads one interface."""

    def __init__(self, law: nn.Module) -> None:
        super().__init__()
        self.law = law

    def forward(self, q, qd, q_d, qd_d, qdd_d, weights):
        tau, next_weights = self.law(q, qd, q_d, qd_d, qdd_d, weights)
        return tau, next_weights, torch.zeros(q.shape[0], dtype=torch.int32, device=q.device)


class ReferenceFunction(nn.Module):
    """``(t [1] float64) -> (q_d, qd_d, qdd_d [1, n])`` in the package's dtype: the run's
    trajectory object itself, traced."""

    def __init__(self, trajectory, dtype: torch.dtype) -> None:
        super().__init__()
        self.trajectory = trajectory
        self.dtype = dtype

    def forward(self, t: Tensor):
        stack = self.trajectory(t).to(self.dtype)  # [1, 3, n]
        return tuple(stack[:, i].clone() for i in range(3))


def scenario_metadata(spec: RolloutSpec) -> dict[str, Any]:
    """The closed loop of ``spec`` besides the controller, the trajectory and the robot's
    rigid bodies, as plain numbers (a C++ loop reads them; inf written as null)."""
    robot, scenario, n = spec.robot, spec.scenario, spec.robot.dof
    limits = spec.torque_limit
    q0 = torch.as_tensor(spec.q0, dtype=torch.float64).reshape(-1, n)[0]
    qd0 = torch.zeros(n) if spec.qd0 is None else torch.as_tensor(spec.qd0).reshape(-1, n)[0]
    return {
        "dt": float(spec.dt),
        "T": float(spec.T),
        "steps": spec.steps,
        "q0": q0.double().tolist(),
        "qd0": qd0.double().tolist(),
        "integrator": spec.integrator,
        "substeps": spec.substeps,
        "engine": "torch" if spec.engine is None else "mujoco",
        "friction": bool(scenario.friction),
        "viscous": robot.viscous.double().cpu().tolist(),
        "coulomb": robot.coulomb.double().cpu().tolist(),
        "payload_link": robot.payload_link,
        "payload_mass": float(scenario.payload_mass),
        "payload_time": scenario.payload_time,
        "disturbance_amplitude": list(scenario.amplitudes(n)),
        "disturbance_frequency": float(scenario.disturbance_frequency),
        "disturbance_time": scenario.disturbance_time,
        "event_tolerance": EVENT_TOLERANCE,
        "torque_limit": None
        if limits is None
        else [None if math.isinf(v) else float(v) for v in limits],
        "divergence_limit": float(spec.divergence_limit),
    }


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


class ExportedPackage:
    """An exported package loaded in Python, its inputs checked against its metadata: a wrong
    shape or dtype is one clear ``ValueError`` (AOTInductor itself does not check: a wrong size
    reads past the buffers). ``init(q)``, ``step(q, qd, q_d, qd_d, qdd_d, W)`` as the models
    (module docstring)."""

    def __init__(self, path: str | os.PathLike) -> None:
        from torch._inductor.package import load_package

        self.path = Path(path)
        if not self.path.is_file():
            raise ExportError(f"{self.path}: package not found")
        self.metadata = read_metadata(self.path)
        self.dtype = DTYPES[self.metadata["dtype"]]
        self.batch, self.dof = self.metadata["batch"], self.metadata["dof"]
        self.state_rows = self.metadata["state_rows"]
        self._init = load_package(str(self.path), "init")
        self._step = load_package(str(self.path), "step")

    def _check(self, name: str, value: Tensor, shape: tuple[int, ...]) -> None:
        if not isinstance(value, Tensor):
            raise ValueError(f"{name} must be a torch tensor, got {type(value).__name__}")
        if tuple(value.shape) != shape or value.dtype != self.dtype:
            raise ValueError(
                f"{name} must be {list(shape)} {str(self.dtype)[6:]} for {self.path.name}, got "
                f"{list(value.shape)} {str(value.dtype)[6:]}"
            )

    def init(self, q: Tensor) -> Tensor:
        self._check("q", q, (self.batch, self.dof))
        return self._init(q)

    def step(self, q, qd, q_d, qd_d, qdd_d, weights) -> tuple[Tensor, Tensor, Tensor]:
        joints = (self.batch, self.dof)
        names = ("q", "qd", "q_d", "qd_d", "qdd_d")
        for name, value in zip(names, (q, qd, q_d, qd_d, qdd_d), strict=True):
            self._check(name, value, joints)
        self._check("W", weights, (self.batch, self.state_rows, self.dof))
        return tuple(self._step(q, qd, q_d, qd_d, qdd_d, weights))


#: the models of the export being compiled and their inductor options, read by the forked
#: workers (a fork inherits them; modules holding a trajectory's closures need not pickle)
_PENDING: tuple[list, dict[str, Any]] | None = None


def object_cache_compiler() -> str | None:
    """The compiler for inductor's ``cpp.cxx`` that reuses objects already built
    (:mod:`~arnac_torch.deploy.object_cache`), kept beside inductor's own cache; None where
    the wrapper cannot run (not POSIX)."""
    if os.name != "posix":
        return None
    from torch._inductor.cpp_builder import get_cpp_compiler
    from torch._inductor.runtime.cache_dir_utils import cache_dir

    from . import object_cache

    real = shutil.which(get_cpp_compiler()) or get_cpp_compiler()
    salt = f"{torch.__version__} {torch.version.git_version}"
    return object_cache.compiler(Path(cache_dir()) / "arnac_objects", real, salt)


def _compile_model(index: int) -> list[str]:
    """AOTInductor-compile ``_PENDING``'s model ``index``: its package files."""
    from torch._inductor import aot_compile

    assert _PENDING is not None
    models, common = _PENDING
    model, module, args = models[index]
    with torch.no_grad(), warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_TORCH_NOISE, category=FutureWarning)
        program = torch.export.export(module, args)
        # not aot_inductor.allow_stack_allocation: 177 -> 31 heap allocations per update
        # and 8 -> 3 µs (two-link arnac), but its outputs alias one buffer that the next
        # call overwrites (a kept τ changes; W_next fed back is read and written at once)
        options = {"aot_inductor.package": True, **common}
        if model != "step":  # off the control path: the wrapper's build is most of an export
            options["aot_inductor.compile_wrapper_opt_level"] = "O0"
        return aot_compile(program.module(), args, options=options)


def compile_models(
    models: list, metadata: dict[str, str], cache: bool = True
) -> dict[str, list[str]]:
    """Each ``(name, module, example_args)`` of ``models`` AOTInductor-compiled: its package
    files, by name. g++ on each model's generated C++ is most of an export's time and the
    models are independent, so where the platform forks they compile at once, one forked
    process each (docs/decisions/2026-12-24-parallel-export.md); elsewhere one after another.
    ``cache``: g++ through :func:`object_cache_compiler`, which skips a compile it has done
    before (docs/decisions/2026-12-24-object-cache.md)."""
    global _PENDING
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    common: dict[str, Any] = {"aot_inductor.metadata": metadata}
    if cache and (cxx := object_cache_compiler()):
        common["cpp.cxx"] = (cxx,)
    _PENDING = (models, common)
    try:
        if len(models) == 1 or "fork" not in multiprocessing.get_all_start_methods():
            return {name: _compile_model(i) for i, (name, _, _) in enumerate(models)}
        context = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(len(models), mp_context=context) as pool:
            jobs = {name: pool.submit(_compile_model, i) for i, (name, _, _) in enumerate(models)}
            return {name: job.result() for name, job in jobs.items()}
    finally:
        _PENDING = None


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
    safety: bool = True,
    torque_limits: str | Sequence[float] = "checkpoint",
    weight_bound: float | None = None,
    robot: RobotModel | None = None,
    spec: RolloutSpec | None = None,
    mjcf: str | os.PathLike | None = None,
    states: str | os.PathLike | None = None,
    cache: bool = True,
) -> Path:
    """Export a controller (a checkpoint path, or a :class:`Controller`) to one AOTInductor
    package at ``path`` (``.pt2``) with the models ``init`` and ``step`` (module docstring).

    ``dt`` defaults to the checkpoint's control period (a controller object needs it);
    ``dtype`` is the dtype of every input and output; ``batch`` the number of robots B (a
    population network needs B equal to its population). ``safety``: the safety layer inside
    ``step`` (:mod:`~arnac_torch.deploy.safety`) with ``torque_limits`` ``"checkpoint"`` (the
    limits of the plant the checkpoint records; an older checkpoint: its URDF's efforts),
    ``"urdf"``, ``"none"`` or n numbers, and ``weight_bound`` on ‖Ŵ‖ (default
    :data:`~arnac_torch.deploy.safety.WEIGHT_FACTOR` · max(‖Ŵ(0)‖, 1)); ``robot``: the plant of
    a controller object (its gravity model, ranges and efforts), else the checkpoint's;
    ``spec``: the closed loop of a controller object (its trajectory becomes the ``reference``
    model, the rest the ``scenario`` metadata), else :func:`~arnac_torch.rollout_spec` of the
    checkpoint where it records its run. ``mjcf``: also write the robot's MJCF there;
    ``states``: also write the run's closed loop as ``arnac_step``'s input file
    (:func:`write_states`). ``cache``: reuse the objects g++ built for an earlier export of
    the same generated code (:mod:`~arnac_torch.deploy.object_cache`; the same code is built
    with the same flags either way). Writes
    atomically, with the mode ``0o666 & ~umask``: on any error the target is untouched. Raises
    :class:`ExportError` or :class:`~arnac_torch.CheckpointError` (both ``ValueError``) for bad
    input.
    """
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
        if robot is None and info.get("robot"):
            robot = robot_from_info(info["robot"])
        if spec is None and (info.get("metadata") or {}).get("config"):
            spec = rollout_spec(source)
    if not dt > 0:
        raise ExportError(f"dt must be > 0, got {dt}")
    if mjcf is not None:
        mjcf = _mjcf_target(Path(mjcf), overwrite, spec)
    if states is not None:
        states = _states_target(Path(states), overwrite, spec)
    controller = controller.to(dtype=dtype).eval()
    dof = getattr(controller, "dof", None) or len(joint_names or ()) or _gain_length(controller)
    if robot is not None and robot.dof != dof:
        raise ExportError(f"the controller has {dof} joints but the robot {robot.dof}")
    population = getattr(getattr(controller, "rbf", None), "population", None)
    if population is not None and population != batch:
        raise ExportError(
            f"the controller's network is a population of {population}: export it with "
            f"--batch {population}"
        )
    init_args, step_args = example_inputs(controller, dof, batch, dtype)
    law = StepFunction(controller, dt)
    rules = None
    if safety:
        weights0 = step_args[-1]
        rules = safety_rules(controller, robot, info, dof, torque_limits, weight_bound, weights0)
        step_module: nn.Module = SafeStep(law, rules, weights0, robot, dtype)
    else:
        step_module = UnguardedStep(law)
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
            "safety": None if rules is None else rules.as_dict(),
            "status_bits": STATUS_BITS,
            "scenario": None if spec is None else scenario_metadata(spec),
            "torch_version": torch.__version__,
            "version": __version__,
            "checkpoint_sha256": digest,
        }
    )
    models = [("init", InitFunction(controller), init_args), ("step", step_module, step_args)]
    if spec is not None:
        time_input = (torch.zeros(1, dtype=torch.float64),)
        models.append(("reference", ReferenceFunction(spec.trajectory, dtype), time_input))
    files = compile_models(models, metadata, cache=cache)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".pt2", dir=path.parent or ".")
    os.close(fd)
    try:
        package_aoti(tmp, files)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp made it 0o600
        if mjcf is not None:
            from ..plants.mujoco import mjcf as mjcf_text

            joint_limits = bool(getattr(spec.engine, "joint_limits", False))
            text = mjcf_text(spec.robot, joint_limits=joint_limits, dt=dt,
                             integrator=spec.integrator)  # fmt: skip
            atomic_write_text(mjcf, text)
        if states is not None:
            write_states(controller, spec, states, batch)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def write_states(
    controller: Controller, spec: RolloutSpec, path: str | os.PathLike, batch: int = 1
) -> None:
    """The closed loop of ``spec`` under ``controller`` (the package's own simulator) as the
    input file of ``examples/cpp``'s ``arnac_step``: a first line ``S B n`` (samples, robots,
    joints), then one line per sample t = 0, dt, …, T of 5·B·n numbers, q, qd, q_d, qd_d,
    qdd_d, each ``[B, n]`` row-major, written exactly (repr). ``arnac_step`` then writes the
    torques of the package's ``step`` at those states: the run's τ."""
    from ..sim.simulation import simulate

    with torch.no_grad():
        rollout = simulate(controller, spec, batch=batch, compile=False)
    reference = rollout.reference.to(torch.float64)  # [B, S, 3, n]
    samples, n = reference.shape[1], reference.shape[-1]
    columns = [rollout.q, rollout.qd] + [reference[:, :, i] for i in range(3)]
    rows = torch.stack([c.double() for c in columns], 1)  # [B, 5, S, n]
    rows = rows.permute(2, 1, 0, 3).reshape(samples, -1)  # per sample: q, qd, ... each [B, n]
    lines = [f"{samples} {batch} {n}"] + [" ".join(map(repr, r)) for r in rows.tolist()]
    atomic_write_text(path, "\n".join(lines) + "\n")


def _states_target(path: Path, overwrite: bool, spec: RolloutSpec | None) -> Path:
    if spec is None:
        raise ExportError(f"--states {path}: the checkpoint records no run config to replay")
    if path.exists() and not overwrite:
        raise ExportError(f"--states {path} already exists; pass --overwrite to replace it")
    if not (path.parent if str(path.parent) else Path(".")).is_dir():
        raise ExportError(f"--states {path}: directory {path.parent} does not exist")
    return path


def _mjcf_target(path: Path, overwrite: bool, spec: RolloutSpec | None) -> Path:
    if spec is None:
        raise ExportError(
            f"--mjcf {path}: the checkpoint records no run config, so no closed loop to write "
            "a plant for"
        )
    if spec.integrator not in ("rk4", "euler") or spec.substeps != 1:
        raise ExportError(
            f"--mjcf {path}: MuJoCo's plant steps once per control period with rk4 or euler; "
            f"the run used {spec.integrator} with {spec.substeps} substeps"
        )
    if path.suffix != ".xml":
        raise ExportError(f"--mjcf {path}: the MJCF file name must end in .xml")
    if path.exists() and not overwrite:
        raise ExportError(f"--mjcf {path} already exists; pass --overwrite to replace it")
    if not (path.parent if str(path.parent) else Path(".")).is_dir():
        raise ExportError(f"--mjcf {path}: directory {path.parent} does not exist")
    return path


def safety_rules(
    controller: Controller,
    robot: RobotModel | None,
    info: dict[str, Any],
    dof: int,
    torque_limits: str | Sequence[float],
    weight_bound: float | None,
    initial_weights: Tensor,
) -> SafetyRules:
    """The safety layer's numbers for this export (:func:`~arnac_torch.deploy.safety.
    default_rules`), the torque limits resolved as :func:`export_controller` says."""
    if isinstance(torque_limits, str) and torque_limits == "checkpoint":
        plant = info.get("plant")
        if plant is not None:
            recorded = plant["torque_limits"]
            limits = None if recorded is None else [math.inf if v is None else v for v in recorded]
        else:
            limits = resolve_torque_limits(robot, "urdf") if robot is not None else None
    elif isinstance(torque_limits, str) and torque_limits in ("urdf", "none"):
        if torque_limits == "urdf" and robot is None:
            raise ExportError("--torque-limits urdf needs a checkpoint that records its robot")
        limits = resolve_torque_limits(robot, torque_limits) if robot is not None else None
    else:
        limits = [float(v) for v in torque_limits]
        if len(limits) != dof or not all(v > 0 for v in limits):
            raise ExportError(
                f"--torque-limits needs {dof} numbers > 0 (one per joint), got {torque_limits!r}"
            )
    nominal_mass = None
    if robot is not None:
        ranges = robot.joint_limits.to(torch.float64)
        middle = torch.where(torch.isfinite(ranges).all(-1), ranges.mean(-1), 0.0)
        nominal_mass = robot.without_friction().mass_matrix(middle)
    part = controller.linear_part(dof, nominal_mass)
    if weight_bound is not None and not weight_bound > 0:
        raise ExportError(f"--weight-bound must be > 0, got {weight_bound!r}")
    return default_rules(
        robot,
        dof,
        torque_limit=limits,
        stiffness=part.stiffness,
        damping=part.damping,
        initial_weights=initial_weights,
        weight_bound=weight_bound,
    )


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
        "one AOTInductor package with the models 'init', 'step' and 'reference', for a C++ "
        "control loop (see examples/cpp/).",
        epilog="example: python -m arnac_torch.export runs/paper-<stamp>/rbf_arnac.pt "
        "--out arnac.pt2",
    )
    parser.add_argument("checkpoint", help="a controller checkpoint of a run")
    parser.add_argument("--out", required=True, help="the package to write (FILE.pt2)")
    parser.add_argument("--dtype", default="float64", help="float64 (default) or float32")
    parser.add_argument("--batch", default="1", help="robots per call B (default 1)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.add_argument(
        "--mjcf",
        default=None,
        help="also write the robot's MJCF (FILE.xml, payload body included) for "
        "examples/cpp's arnac_closed_loop",
    )
    parser.add_argument(
        "--states",
        default=None,
        help="also write the run's closed loop (q, qd, q_d, qd_d, qdd_d per sample) as "
        "examples/cpp's arnac_step input file (FILE.txt)",
    )
    parser.add_argument(
        "--safety",
        default="on",
        choices=("on", "off"),
        help="the safety layer inside step (default on): torque clip, fallback on bad input, "
        "weight bound, joint-range reflex; off: the law alone",
    )
    parser.add_argument(
        "--torque-limits",
        default="checkpoint",
        help="the safety layer's |tau| limits: checkpoint (default: the recorded plant's), "
        "urdf (the URDF's efforts), none, or v1,v2,... (N m, one per joint)",
    )
    parser.add_argument(
        "--weight-bound",
        default=None,
        help="bound on ||W|| (Frobenius; default 100 max(||W(0)||, 1)); beyond it W is "
        "projected back onto the bound",
    )
    parser.add_argument(
        "--no-cache",
        action="store_true",
        help="run g++ on every generated file, not reusing the objects of an earlier export "
        "of the same code (kept in inductor's cache folder, arnac_objects/)",
    )
    return parser.parse_args(argv)


def _torque_limits_arg(text: str) -> str | list[float]:
    if text in ("checkpoint", "urdf", "none"):
        return text
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise ExportError(
            f"--torque-limits must be checkpoint, urdf, none or numbers v1,v2,..., got {text!r}"
        ) from None


def _weight_bound_arg(text: str | None) -> float | None:
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        raise ExportError(f"--weight-bound must be a number > 0, got {text!r}") from None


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
            safety=args.safety == "on",
            torque_limits=_torque_limits_arg(args.torque_limits),
            weight_bound=_weight_bound_arg(args.weight_bound),
            mjcf=args.mjcf,
            states=args.states,
            cache=not args.no_cache,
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
