"""Checkpoints that rebuild exactly the deployed controller: save, load, describe.

Format version 2 (``format: arnac_torch.controller``) is self-describing: one ``torch.save`` of
plain data and tensors, loaded weights-only (a checkpoint can never run code), holding

* ``controller``: its registry ``name``, its ``law`` (the class) and the law's ``settings``
  (the constructor arguments: Λ, K, X, k_σ, k_u; or K_p, K_d; or K_c, K_t);
* ``dt`` (the control period the law was deployed at) and ``dtype``;
* ``robot``: name, source (builtin name or URDF path), end and payload links, dof, joint names,
  gravity, the plant's friction, and the URDF text itself with its sha256 (so that the file
  loads on a machine without the URDF; CTC rebuilds its nominal model from it);
* ``plant``: the plant the controller was deployed on (:class:`DeployedPlant`: engine,
  friction model, torque limits, joint limits, integrator, substeps), so that
  :func:`rollout_spec` rebuilds the loop that ran (``None`` in files written before it was
  recorded: the run's config then says it);
* ``network``: the RBFNN's shapes, width floor and ``state_dict`` (``None`` for a memory-less law);
* ``metadata``: the method, seed, pretraining J and the run's resolved config.

Version 1 files (``format: arnac_torch.rbfnn``: a network and the run's config) still load:
:func:`load_controller` rebuilds their controller from the config's gains.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import math
import os
import pickle
import re
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import torch

from .._files import atomic_write_with
from .._version import __version__
from ..controllers import AdaptiveRBF, ComputedTorque, Controller, registry
from ..controllers.rbfnn import CHECKPOINT_FORMAT as LEGACY_FORMAT
from ..controllers.rbfnn import CHECKPOINT_VERSION as LEGACY_VERSION
from ..controllers.rbfnn import RBFNN
from ..pipeline.config import ConfigError, from_dict
from ..pipeline.experiment import Experiment, build_robot
from ..robots import RobotError, RobotModel, TwoLinkArm, load_robot
from ..robots.urdf import resolve_source
from ..sim.simulation import RolloutSpec

FORMAT = "arnac_torch.controller"
VERSION = 2
DTYPES = {"float64": torch.float64, "float32": torch.float32}


class CheckpointError(ValueError):
    """A file that is not a loadable checkpoint; the message names file and problem."""


def _first_line(exc: BaseException) -> str:
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _plain(value: Any, what: str) -> Any:
    try:  # JSON round trip: only plain data survives, so weights_only loading accepts it
        return json.loads(json.dumps(value))
    except TypeError as exc:
        raise ValueError(f"checkpoint {what} must be plain JSON-like data: {exc}") from None


@dataclasses.dataclass(frozen=True)
class DeployedPlant:
    """The plant a controller was deployed on, besides the robot (what ``plant`` records)."""

    engine: str  # torch (the package's model) or mujoco
    friction: str  # sgn (viscous + Coulomb sgn as a torque) or native (MuJoCo's own)
    torque_limits: tuple[float | None, ...] | None  # |τ| per joint (None: that joint unlimited)
    joint_limits: bool  # MuJoCo enforces the URDF ranges
    integrator: str
    substeps: int
    tolerance: float | None = None  # adaptive plant steps (sim.tolerance); None: fixed steps

    @classmethod
    def of(cls, spec: RolloutSpec) -> DeployedPlant:
        """The plant of a deployed rollout's spec (:meth:`Experiment.deploy_spec`)."""
        engine = spec.engine
        limits = spec.torque_limit
        return cls(
            engine="torch" if engine is None else "mujoco",
            friction="sgn" if engine is None else engine.friction,
            torque_limits=None
            if limits is None
            else tuple(None if math.isinf(v) else float(v) for v in limits),
            joint_limits=False if engine is None else bool(engine.joint_limits),
            integrator=spec.integrator,
            substeps=int(spec.substeps),
            tolerance=spec.tolerance,
        )

    def as_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["torque_limits"] = None if self.torque_limits is None else list(self.torque_limits)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DeployedPlant:
        limits = data["torque_limits"]
        return cls(**{**data, "torque_limits": None if limits is None else tuple(limits)})

    def apply(self, spec: RolloutSpec) -> RolloutSpec:
        """``spec`` on this plant (the engine rebuilt; limits, integrator, substeps and the
        adaptive steps' tolerance set)."""
        from ..plants import engine

        limits = self.torque_limits
        return spec.replace(
            engine=engine(self.engine, self.friction, self.joint_limits),
            torque_limit=None
            if limits is None
            else tuple(math.inf if v is None else v for v in limits),
            integrator=self.integrator,
            substeps=self.substeps,
            tolerance=self.tolerance,
        )


# -- writing -----------------------------------------------------------------------------------
def network_payload(rbf: RBFNN) -> dict[str, Any]:
    """An RBFNN as checkpoint data (shapes, width floor, CPU state_dict)."""
    return {
        "shapes": {
            "inputs": rbf.inputs,
            "hidden": rbf.hidden,
            "outputs": rbf.outputs,
            "population": rbf.population,
        },
        "width_floor": rbf.width_floor,
        "state_dict": {k: v.detach().cpu() for k, v in rbf.state_dict().items()},
    }


def robot_info(robot: RobotModel) -> dict[str, Any]:
    """What a checkpoint records of the plant (see the module docstring)."""
    info: dict[str, Any] = {
        "name": robot.name,
        "source": robot.urdf,
        "end_link": robot.end_link,
        "payload_link": robot.payload_link,
        "dof": robot.dof,
        "joint_names": list(robot.joint_names),
        "closed_form": isinstance(robot, TwoLinkArm),
        "gravity": robot.gravity_vector.double().cpu().tolist(),
        "viscous": robot.viscous.double().cpu().tolist(),
        "coulomb": robot.coulomb.double().cpu().tolist(),
        "urdf_sha256": None,
        "urdf_text": None,
    }
    if not info["closed_form"] and robot.urdf is not None:
        _, data, _ = resolve_source(robot.urdf)
        info["urdf_sha256"] = hashlib.sha256(data).hexdigest()
        info["urdf_text"] = data.decode("utf-8")
    return info


def save_controller(
    path: str | os.PathLike,
    controller: Controller,
    *,
    name: str,
    dt: float,
    robot: RobotModel | None = None,
    dtype: torch.dtype = torch.float64,
    metadata: dict[str, Any] | None = None,
    plant: DeployedPlant | None = None,
) -> None:
    """Write ``controller`` (registered as ``name``, deployed at control period ``dt`` on
    ``robot`` and ``plant``) as a version-2 checkpoint, atomically. CTC needs ``robot`` (its
    nominal model is rebuilt from it); for the others it is recorded when given, as is the
    plant."""
    if isinstance(controller, ComputedTorque) and robot is None:
        raise ValueError("a CTC checkpoint needs the robot its nominal model comes from")
    law = type(controller)
    rbf = getattr(controller, "rbf", None)
    payload = {
        "format": FORMAT,
        "format_version": VERSION,
        "package_version": __version__,
        "controller": {
            "name": name,
            "law": f"{law.__module__}:{law.__qualname__}",
            "settings": _plain(controller.settings(), "settings"),
        },
        "dt": float(dt),
        "dtype": str(dtype).removeprefix("torch."),
        "robot": None if robot is None else robot_info(robot),
        "plant": None if plant is None else plant.as_dict(),
        "network": None if rbf is None else network_payload(rbf),
        "metadata": _plain(metadata or {}, "metadata"),
    }
    atomic_write_with(path, lambda handle: torch.save(payload, handle))


# -- reading -----------------------------------------------------------------------------------
def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """The raw checkpoint dictionary (version 1 or 2), loaded weights-only."""
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(
            f"{path}: is a directory, not a checkpoint file (e.g. {path}/rbf_arnac.pt)"
        )
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    if not zipfile.is_zipfile(path):
        raise CheckpointError(
            f"{path}: not a torch checkpoint: not a zip archive (truncated or corrupt?)"
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
        forbidden = re.search(r"Unsupported global: GLOBAL ([\w.]+)", text)
        what = f" (it references {forbidden.group(1)})" if forbidden else f": {_first_line(exc)}"
        raise CheckpointError(
            f"{path}: refused to load — the file holds objects other than tensors and plain "
            f"data, which weights-only loading never executes{what}"
        ) from None
    except Exception as exc:  # torch raises many types for a damaged archive
        raise CheckpointError(
            f"{path}: not a readable torch checkpoint (truncated or corrupt?): "
            f"{type(exc).__name__}: {_first_line(exc)}"
        ) from None
    formats = (FORMAT, LEGACY_FORMAT)
    if not isinstance(payload, dict) or payload.get("format") not in formats:
        raise CheckpointError(f"{path}: not an arnac_torch checkpoint")
    version = payload.get("format_version")
    expected = VERSION if payload["format"] == FORMAT else LEGACY_VERSION
    if version != expected:
        raise CheckpointError(
            f"{path}: checkpoint format version {version!r} is not supported "
            f"(this arnac_torch reads versions {LEGACY_VERSION} and {VERSION})"
        )
    return payload


def _network(path, data: dict[str, Any] | None) -> RBFNN | None:
    if data is None:
        return None
    try:
        shapes, state = data["shapes"], data["state_dict"]
        net = RBFNN(
            shapes["inputs"],
            shapes["hidden"],
            shapes["outputs"],
            population=shapes["population"],
            width_floor=data["width_floor"],
            dtype=state["weights"].dtype,
        )
        net.load_state_dict(state)
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        detail = " ".join(re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).split()) or repr(exc)
        raise CheckpointError(
            f"{path}: checkpoint contents do not match its declared shapes: {detail}"
        ) from None
    return net


def load_rbf(path: str | os.PathLike, map_location: str | torch.device | None = None) -> RBFNN:
    """The :class:`RBFNN` saved at ``path`` (e.g. a run's ``rbf_arnac.pt``, version 1 or 2).

    Loaded with ``torch.load(weights_only=True)``: a checkpoint cannot run code. ``map_location``
    (e.g. ``"cuda"``) moves the network; by default it stays on the CPU. Raises
    :class:`CheckpointError` (a ``ValueError``) naming the file and the problem for a missing,
    truncated, foreign, wrong-version or shape-mismatched file, or one without a network.
    :func:`load_controller` rebuilds the whole controller instead.
    """
    payload = load_checkpoint(path)
    data = payload if payload["format"] == LEGACY_FORMAT else payload.get("network")
    if data is None:
        name = payload["controller"]["name"]
        raise CheckpointError(f"{path}: controller {name!r} has no network (load_controller)")
    net = _network(path, data)
    return net.to(map_location) if map_location is not None else net


def checkpoint_info(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint's description without its tensors: format, controller (name, law,
    settings), dt, dtype, robot (the URDF text included: ``robot["urdf_text"]``), the deployed
    plant (``plant``: engine, friction, torque and joint limits, integrator, substeps; None in
    files written before it was recorded), network shapes and metadata."""
    payload = load_checkpoint(path)
    if payload["format"] == LEGACY_FORMAT:
        payload = _upgrade(path, payload)
    info = {k: v for k, v in payload.items() if k != "network"}
    network = payload.get("network")
    info["network"] = None if network is None else dict(network["shapes"])
    info.setdefault("plant", None)
    return info


def _upgrade(path, payload: dict[str, Any]) -> dict[str, Any]:
    """A version-1 file as version-2 data: the controller from its run's config."""
    metadata = payload.get("metadata") or {}
    try:
        config = from_dict(metadata["config"])
        name = registry.controller_name(metadata["method"])
    except (KeyError, ConfigError) as exc:
        raise CheckpointError(
            f"{path}: a version-1 checkpoint without its run's config cannot rebuild its "
            f"controller ({_first_line(exc)}); load_rbf still reads its network"
        ) from None
    net = _network(path, payload)
    controller = registry.build(name, config.gains, None, net, (metadata["method"],))
    return {
        **payload,
        "controller": {
            "name": name,
            "law": f"{AdaptiveRBF.__module__}:{AdaptiveRBF.__qualname__}",
            "settings": controller.settings(),
        },
        "dt": config.sim.dt,
        "dtype": config.dtype,
        "robot": _robot_of(config),
        "network": {k: payload[k] for k in ("shapes", "width_floor", "state_dict")},
    }


def _robot_of(config) -> dict[str, Any] | None:
    """The robot record of a version-1 file, from its config (None if the URDF is gone)."""
    try:
        return robot_info(build_robot(config))
    except (ConfigError, RobotError):
        return None


def _law(path, law: str, plugins: list[str]) -> type[Controller]:
    module, _, qualname = law.partition(":")
    if not (module.startswith("arnac_torch.") or module in plugins):
        raise CheckpointError(
            f"{path}: controller law {law!r} is not part of arnac_torch nor of the run's "
            "plugins; import its module and register it first"
        )
    try:
        cls = getattr(importlib.import_module(module), qualname)
    except (ImportError, AttributeError) as exc:
        raise CheckpointError(f"{path}: cannot import controller law {law!r}: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise CheckpointError(f"{path}: {law!r} is not a Controller")
    return cls


def _same_urdf(info: dict[str, Any]) -> bool:
    """Whether the recorded URDF source is here with the recorded contents."""
    try:
        _, data, _ = resolve_source(info["source"])
    except RobotError:
        return False
    return hashlib.sha256(data).hexdigest() == info["urdf_sha256"]


def robot_from_info(
    info: dict[str, Any], dtype: torch.dtype = torch.float64, device: str | torch.device = "cpu"
) -> RobotModel:
    """The plant a checkpoint records (friction included): from its URDF when the file is
    there with the same sha256, else from the URDF text the checkpoint carries."""
    if info["closed_form"]:
        robot: RobotModel = TwoLinkArm(g=-info["gravity"][2])
    else:
        kwargs = dict(
            gravity=info["gravity"], payload_link=info["payload_link"], dtype=dtype, device=device
        )
        if _same_urdf(info):
            robot = load_robot(info["source"], info["end_link"], **kwargs)
        else:
            with tempfile.TemporaryDirectory() as folder:
                urdf = Path(folder) / f"{info['name']}.urdf"
                urdf.write_text(info["urdf_text"])
                robot = load_robot(urdf, info["end_link"], **kwargs)
    return robot.with_friction(info["viscous"], info["coulomb"]).to(dtype=dtype, device=device)


def load_controller(
    path: str | os.PathLike,
    *,
    dtype: torch.dtype = torch.float64,
    device: str | torch.device = "cpu",
) -> Controller:
    """Rebuild exactly the controller a run deployed and saved at ``path``.

    ``rbf_<name>.pt`` (the adaptive controllers, version 1 or 2) and ``ctrl_<name>.pt`` (the
    memory-less ones) of a run directory, or any :func:`save_controller` file. The controller
    comes back on ``device`` in ``dtype``, with the gains, X, k_σ, k_u (or K_p/K_d, K_c/K_t) it
    was deployed with; CTC gets its nominal model (the recorded robot without friction).
    ``checkpoint_info(path)`` says what else was recorded (dt, robot, method, config).

    >>> import arnac_torch  # doctest: +SKIP
    >>> ctrl = arnac_torch.load_controller("runs/paper-<stamp>/rbf_arnac.pt")  # doctest: +SKIP
    """
    payload = load_checkpoint(path)
    if payload["format"] == LEGACY_FORMAT:
        payload = _upgrade(path, payload)
    entry = payload["controller"]
    plugins = ((payload.get("metadata") or {}).get("config") or {}).get("plugins") or []
    cls = _law(path, entry["law"], plugins)
    kwargs = dict(entry["settings"])
    if issubclass(cls, AdaptiveRBF):
        kwargs["rbf"] = _network(path, payload.get("network"))
        if kwargs["rbf"] is not None:
            kwargs.pop("dof", None)
    if issubclass(cls, ComputedTorque):
        if payload.get("robot") is None:
            raise CheckpointError(f"{path}: a CTC checkpoint without its robot")
        kwargs["model"] = robot_from_info(payload["robot"], dtype, device).without_friction()
    try:
        controller = cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: cannot rebuild {entry['name']!r}: {exc}") from None
    return controller.to(dtype=dtype, device=device)


def rollout_spec(
    path: str | os.PathLike,
    *,
    dtype: torch.dtype = torch.float64,
    device: str | torch.device = "cpu",
) -> RolloutSpec:
    """The closed loop the controller at ``path`` was deployed in: the run's robot (with its
    friction), scenario, trajectory, T, dt and q(0), from the config the checkpoint carries (a
    moved URDF is taken from the checkpoint's own copy), on the recorded plant (engine,
    friction model, torque limits, joint limits, integrator, substeps; a file without that
    record: the config's ``plant`` section)."""
    payload = load_checkpoint(path)
    data = (payload.get("metadata") or {}).get("config")
    if not data:
        raise CheckpointError(f"{path}: the checkpoint records no run config")
    config = from_dict(data)
    with tempfile.TemporaryDirectory() as folder:
        info = payload.get("robot")
        if info is not None and not info["closed_form"] and not _same_urdf(info):
            urdf = Path(folder) / f"{info['name']}.urdf"
            urdf.write_text(info["urdf_text"])
            config = dataclasses.replace(
                config, robot=dataclasses.replace(config.robot, urdf=str(urdf))
            )
        config = dataclasses.replace(config, dtype=str(dtype).removeprefix("torch."))
        config.device = str(device)
        exp = Experiment(config)
        plant = payload.get("plant")
        if plant is None:
            return exp.deploy_spec()
        return DeployedPlant.from_dict(plant).apply(exp.spec)


__all__ = [
    "CheckpointError",
    "DeployedPlant",
    "checkpoint_info",
    "load_checkpoint",
    "load_controller",
    "rollout_spec",
    "load_rbf",
    "robot_from_info",
    "robot_info",
    "save_controller",
]
