"""A run's :class:`RunMetrics` from only the fields a report test is about: every other field
gets a plain value (the paper's arm, its scenario, an unlimited torch plant), then the whole
is validated by ``RunMetrics.from_dict`` as a metrics.json would be."""

from __future__ import annotations

import copy
import math
from typing import Any

from arnac_torch.pipeline.results import RunMetrics

PLANT = {
    "engine": "torch",
    "friction": "sgn",
    "integrator": "rk4",
    "torque_limits": None,
    "joint_limits": "off",
}
SCENARIO = {
    "friction": True,
    "payload_time": 3.0,
    "payload_mass": 0.5,
    "payload_link": None,
    "disturbance_time": 6.0,
    "disturbance_amplitude": [2.0, 10.0],
    "disturbance_frequency": 10.0,
}
SIM = {"T": 10.0, "dt": 0.001, "integrator": "rk4", "dtype": "float64"}


def _joints(data: dict) -> int:
    for entry in data.get("controllers", {}).values():
        if entry.get("rmse") is not None:
            return len(entry["rmse"])
    return data.get("robot", {}).get("dof", 2)


def controller_entry(entry: dict, n: int) -> dict:
    """One controllers row with the fields it does not name filled in."""
    runs = len(entry["seeds"]) if entry.get("seeds") is not None else 1
    out = {
        "diverged_at": [None] * runs,
        "rmse": [0.1] * n,
        "saturation": None,
        "peak_torque": [1.0] * n,
        **entry,
    }
    out["plant"] = {**PLANT, **entry.get("plant", {})}
    if out.get("seeds") is not None:
        out.setdefault("rmse_std", None)
        out.setdefault("rmse_per_seed", [out["rmse"]] * runs)
    if isinstance(out.get("linear_part"), dict):
        out["linear_part"] = {"form": "K_p, K_d", **out["linear_part"]}
    return out


def pretrain_entry(entry: dict) -> dict:
    best = entry.get("best_objective", 1e-3)
    per_seed = entry.get("objective_per_seed", [best])
    seeds = entry.get("seeds", [1000 + i for i in range(len(per_seed))])
    out = {
        "best_objective": best,
        "evaluations": 100 * len(per_seed),
        "seconds": 1.0,
        "objective_per_seed": per_seed,
        "evaluations_per_seed": [100] * len(per_seed),
        "backward_passes_per_seed": [0] * len(per_seed),
        "budget_per_seed": 100,
        "seeds": seeds,
        "best_seed": seeds[0],
        "history_per_seed": [],
        "checkpoint": None,
        **entry,
    }
    return out


def complete(data: dict[str, Any]) -> RunMetrics:
    """``data`` (any subset of metrics.json) as a whole, validated RunMetrics."""
    data = copy.deepcopy(data)
    n = _joints(data)
    names = [f"joint{j + 1}" for j in range(n)]
    robot = {"name": "two_link", "urdf": "two_link", "end_link": "tip", "dof": n}
    robot = {**robot, "joint_names": names, **data.get("robot", {})}
    out = {
        "controllers": {k: controller_entry(v, n) for k, v in data["controllers"].items()},
        "pretrain": {k: pretrain_entry(v) for k, v in data.get("pretrain", {}).items()},
        "timings": data.get("timings", {"total": 1.0}),
        "robot": robot,
        "scenario": {**SCENARIO, **data.get("scenario", {})},
        "sim": {**SIM, **data.get("sim", {})},
        "versions": {"arnac_torch": "0", "torch": "0"},
    }
    for key in ("stiffness", "tune", "checkpoints"):
        if key in data:
            out[key] = data[key]
    if "compare" in data:
        out["compare"] = {
            engine: {k: controller_entry(v, n) for k, v in rows.items()}
            for engine, rows in data["compare"].items()
        }
    return RunMetrics.from_dict(_finite(out))


def table(rows: dict[str, dict]) -> dict:
    """``{name: ControllerResult}`` from partial rows (a run's ``controllers``)."""
    return complete({"controllers": rows}).controllers


def _finite(value: Any) -> Any:
    """inf as None, as metrics.json has it."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value
