"""Plants a rollout can run on besides the package's own batched model, and the robot's limits.

* :mod:`arnac_torch.plants.mujoco`: the same URDF imported by MuJoCo, stepped by MuJoCo's own
  integrator (``mujoco`` is an extra: ``pip install "arnac-torch[mujoco]"``).
* :func:`urdf_efforts`, :func:`torque_limits`: the torque limit per joint a ``plant`` section
  asks for (``none``, ``urdf``, or numbers).
* :func:`saturation`, :func:`joint_limit_exits`, :func:`peak_torque`: what a recorded rollout
  says about the limits (metrics.json).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import torch
from torch import Tensor

from .. import names
from ..robots import RobotModel
from ..robots.urdf import _check_xml, resolve_source

INSTALL_HINT = 'pip install "arnac-torch[mujoco]"'


def mujoco_missing() -> str | None:
    """None if ``mujoco`` imports; else the one line that names the install command."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return f"plant.engine: mujoco needs the mujoco package (not installed): {INSTALL_HINT}"
    return None


def urdf_efforts(robot: RobotModel) -> tuple[float, ...]:
    """The URDF ``<limit effort>`` of each moving joint, in q order (inf where none is given).

    Read from the same file :func:`~arnac_torch.robots.load_robot` read (checked by the same
    hardened XML pass first)."""
    if robot.urdf is None:
        return (math.inf,) * robot.dof
    where, data, _ = resolve_source(robot.urdf)
    _check_xml(data, where)
    efforts = {}
    for joint in ET.fromstring(data).findall("joint"):  # noqa: S314 - checked by _check_xml
        limit = joint.find("limit")
        effort = None if limit is None else limit.get("effort")
        if effort is not None and float(effort) > 0:
            efforts[joint.get("name")] = float(effort)
    return tuple(efforts.get(name, math.inf) for name in robot.joint_names)


def torque_limits(robot: RobotModel, setting) -> tuple[float, ...] | None:
    """``plant.torque_limits`` resolved to n numbers (inf: unlimited), or None for ``none``.

    ``urdf``: the URDF's efforts; a number: every joint; a list: one per joint (checked by
    the config)."""
    if setting is None or setting == "none":
        return None
    if setting == "urdf":
        return urdf_efforts(robot)
    if isinstance(setting, (int, float)):
        return (float(setting),) * robot.dof
    return tuple(float(v) for v in setting)


def saturation(tau: Tensor, limit, tol: float = 1e-12) -> list[float]:
    """Fraction of the samples ``tau [..., S, n]`` at the limit (|τ| >= limit·(1 − tol)), per
    joint; zero for unlimited joints."""
    lim = torch.as_tensor(limit, dtype=tau.dtype, device=tau.device)
    at = tau.abs() >= lim * (1 - tol)
    return at.reshape(-1, tau.shape[-1]).to(torch.float64).mean(0).tolist()


def peak_torque(tau: Tensor) -> list[float]:
    """max |τ| over every sample and robot, per joint."""
    return tau.abs().reshape(-1, tau.shape[-1]).amax(0).tolist()


def joint_limit_exits(q: Tensor, times: Tensor, limits: Tensor) -> list[float | None]:
    """Time of the first sample of ``q [B, S, n]`` outside ``limits [n, 2]``, per joint (the
    earliest over the batch); None where every sample stays inside."""
    lim = limits.to(dtype=q.dtype, device=q.device)
    outside = ((q < lim[:, 0]) | (q > lim[:, 1])).reshape(-1, q.shape[-2], q.shape[-1]).any(0)
    out: list[float | None] = []
    for j in range(q.shape[-1]):
        hits = torch.nonzero(outside[:, j])
        out.append(None if hits.numel() == 0 else round(float(times[hits[0, 0]]), 6))
    return out


def default_torque_limits(robot: RobotModel) -> str:
    """``plant.torque_limits: null``: none for the paper's two-link arm (its numbers stay the
    paper's), urdf for a URDF robot that declares efforts."""
    if robot.urdf in (None, "two_link"):
        return "none"
    return "urdf" if any(math.isfinite(e) for e in urdf_efforts(robot)) else "none"


def engine(name: str, friction: str = "sgn", joint_limits: bool = False):
    """The ``RolloutSpec.engine`` of ``plant.engine``: None for torch, a MujocoEngine for
    mujoco (the torch engine has sgn friction only; its joint limits are only reported)."""
    if name == "torch":
        return None
    if name == "mujoco":
        from .mujoco import MujocoEngine

        return MujocoEngine(friction, joint_limits)
    raise ValueError(f"unknown plant engine {name!r}; valid: {', '.join(names.ENGINES)}")


def plant_spec(spec, plant, engine_name: str | None = None):
    """``spec`` on the plant of a config's ``plant`` section (``engine_name`` overrides
    ``plant.engine``, as ``plant.compare`` does): the engine and the torque limits."""
    name = engine_name or plant.engine
    setting = plant.torque_limits
    if setting is None:
        setting = default_torque_limits(spec.robot)
    limits = torque_limits(spec.robot, setting)
    return spec.replace(
        torque_limit=limits, engine=engine(name, plant.friction, plant.joint_limits)
    )


def describe(spec, plant, engine_name: str | None = None) -> dict:
    """What metrics.json records as a controller's ``plant``."""
    name = engine_name or plant.engine
    limits = spec.torque_limit
    return {
        "engine": name,
        "friction": plant.friction if name == "mujoco" else "sgn",
        "integrator": spec.integrator,
        "torque_limits": None if limits is None else [None if math.isinf(v) else v for v in limits],
        "joint_limits": "enforced"
        if plant.joint_limits and name == "mujoco"
        else ("reported" if plant.joint_limits else "off"),
    }


def limit_metrics(rollout, spec, joint_limits: bool) -> dict:
    """metrics.json's limit fields of one recorded rollout: ``saturation`` (fraction of the
    samples at the torque limit, per joint; None without limits), ``peak_torque`` (max |τ|
    applied, per joint) and, with ``plant.joint_limits``, ``joint_limit_exit`` (time of the
    first sample outside the URDF range per joint, None if never: on the torch engine the range
    is not simulated, only flagged; on MuJoCo it is a soft constraint, so small excursions
    show here too)."""
    out: dict = {
        "saturation": None
        if spec.torque_limit is None
        else saturation(rollout.tau, spec.torque_limit),
        "peak_torque": peak_torque(rollout.tau),
    }
    if joint_limits:
        out["joint_limit_exit"] = joint_limit_exits(
            rollout.q, rollout.times, spec.robot.joint_limits
        )
    return out
