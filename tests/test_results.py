"""metrics.json's schema (arnac_torch/pipeline/results.py): the shipped JSON Schema is the one the
dataclasses generate, files written by the previous release load and re-serialise byte for
byte, every field is described with its unit, and a wrong file is refused in one line."""

from __future__ import annotations

import dataclasses
import json
import typing
from pathlib import Path

import jsonschema
import pytest

from arnac_torch.pipeline import results
from arnac_torch.pipeline.results import MetricsError, RunMetrics

DATA = Path(__file__).parent / "data"
#: metrics.json written by commit 7ccbc08 (arnac_torch 0.3.0, before the dataclasses): train
#: with tuning, plant.compare = [torch, mujoco], torque and joint limits; and evaluate.
RELEASED = sorted(DATA.glob("metrics-0.3.0-*.json"))


def shipped_validator() -> jsonschema.Draft202012Validator:
    schema = json.loads(results.SCHEMA_FILE.read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_the_shipped_schema_is_the_generated_one():
    """Regenerate with ``python -m arnac_torch.pipeline.results`` after changing a class."""
    assert results.SCHEMA_FILE.read_text(encoding="utf-8") == results.schema_text()
    schema = json.loads(results.SCHEMA_FILE.read_text(encoding="utf-8"))
    assert schema["$id"] == results.SCHEMA_ID and results.SCHEMA_VERSION in schema["$id"]
    assert schema["version"] == results.SCHEMA_VERSION


def test_the_schema_ships_with_the_package():
    """pyproject's package-data names it (tomllib: Python 3.11+)."""
    tomllib = pytest.importorskip("tomllib")
    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    data = pyproject["tool"]["setuptools"]["package-data"]["arnac_torch"]
    assert results.SCHEMA_FILE.relative_to(Path(results.__file__).parents[1]).as_posix() in data


@pytest.mark.parametrize("path", RELEASED, ids=lambda p: p.stem)
def test_a_released_metrics_json_loads_validates_and_round_trips(path):
    assert len(RELEASED) == 2
    text = path.read_text()
    shipped_validator().validate(json.loads(text))
    metrics = RunMetrics.from_json(path)
    assert metrics.to_json() == text  # the same keys, order and values: nothing lost or added
    assert RunMetrics.from_dict(json.loads(metrics.to_json())) == metrics


def test_released_values_read_as_typed_fields():
    train = RunMetrics.from_json(DATA / "metrics-0.3.0-train.json")
    nnbc = train.controllers["nnbc"]
    assert isinstance(nnbc, results.ControllerResult) and nnbc.seeds == [0, 1]
    assert nnbc.runs == 2 and nnbc.diverged_runs == 0 and len(nnbc.rmse) == train.joints == 2
    assert train.compare["mujoco"]["pd"].plant.joint_limits == "enforced"
    assert train.controllers["pd"].plant.torque_limits == [200.0, 100.0]
    assert train.controllers["pd"].linear_part.form == "K_p, K_d"
    assert train.compare["mujoco"]["pd"].linear_part is None  # not written on the other engine
    assert isinstance(train.pretrain["acroa"].history_per_seed[0], results.OptimiserHistory)
    assert train.tune["arnac"].gains["adaptation_rate"] == pytest.approx(166.74502597227618)
    assert train.stiffness.closed_loop_rate.pd > 0 and train.checkpoints is None
    evaluate = RunMetrics.from_json(DATA / "metrics-0.3.0-evaluate.json")
    assert evaluate.pretrain == {} and set(evaluate.checkpoints) == {"arnac", "pd"}
    assert evaluate.stiffness is None  # 0.3.0's evaluate did not write it; today's does


def _fields(cls) -> typing.Iterator[tuple[type, dataclasses.Field]]:
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        yield cls, f
        for inner in _dataclasses_in(hints[f.name]):
            yield from _fields(inner)


def _dataclasses_in(hint) -> list[type]:
    if dataclasses.is_dataclass(hint):
        return [hint]
    return [c for arg in typing.get_args(hint) for c in _dataclasses_in(arg)]


def test_every_field_has_a_description_in_the_schema():
    """The docs page renders the attribute docstrings; the schema carries them too."""
    schema = results.json_schema()
    defs = schema["$defs"]
    seen = set()
    for cls, f in _fields(RunMetrics):
        node = schema if cls is RunMetrics else defs[cls.__name__]
        description = node["properties"][f.name].get("description", "")
        assert description.strip(), f"{cls.__name__}.{f.name} has no description"
        seen.add((cls.__name__, f.name))
    assert len(seen) > 80
    text = json.dumps(schema, ensure_ascii=False)
    for unit in ("rad", "N·m", "1/s", "s;", "rad²", "kg"):
        assert unit in text, unit


def test_a_wrong_file_is_refused_in_one_line_naming_the_field(tmp_path):
    data = json.loads((DATA / "metrics-0.3.0-train.json").read_text())
    data["controllers"]["pd"]["rmse"] = "low"
    path = tmp_path / "metrics.json"
    path.write_text(json.dumps(data))
    with pytest.raises(MetricsError, match=r"controllers\.pd\.rmse") as caught:
        RunMetrics.from_json(tmp_path)  # a run directory reads its metrics.json
    assert "\n" not in str(caught.value)
    data["controllers"]["pd"]["rmse"] = [0.1, 0.1]
    data["controllers"]["pd"]["rmse_typo"] = [0.1, 0.1]  # a key the schema does not have
    with pytest.raises(MetricsError, match="rmse_typo"):
        RunMetrics.from_dict(data)
    with pytest.raises(jsonschema.ValidationError, match="rmse_typo"):
        shipped_validator().validate(data)


def test_non_finite_values_are_written_as_null():
    metrics = RunMetrics.from_json(DATA / "metrics-0.3.0-train.json")
    metrics.pretrain["acroa"].best_objective = float("inf")
    metrics.controllers["pd"].rmse = None
    data = json.loads(metrics.to_json())
    assert data["pretrain"]["acroa"]["best_objective"] is None
    assert data["controllers"]["pd"]["rmse"] is None
    shipped_validator().validate(data)
