"""RBFNN checkpoints (SPEC §7): round trip, weights-only loading, clear errors, atomic writes."""

from __future__ import annotations

import os
import pathlib
import random
import re

import pytest
import torch

import arnac_torch
from arnac_torch import RBFNN, CheckpointError, load_rbf
from arnac_torch.controllers.rbfnn import CHECKPOINT_FORMAT, CHECKPOINT_VERSION
from arnac_torch.deploy.checkpoint import load_checkpoint

D64 = torch.float64


def random_net(seed: int = 0, **kwargs) -> RBFNN:
    return RBFNN.random(generator=torch.Generator().manual_seed(seed), **kwargs)


def batch(shape, seed: int = 1, dtype=D64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return 2 * torch.rand(shape, generator=g, dtype=dtype) - 1


def outputs(net: RBFNN, x: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return net(x)


def names_file(path: os.PathLike) -> str:
    return re.escape(str(path))


def leftovers(directory: pathlib.Path) -> list[str]:
    """Temporary files an atomic write may have left behind."""
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


@pytest.fixture
def saved(tmp_path):
    """A real checkpoint on disk, its network and its path."""
    net = random_net(0)
    path = tmp_path / "net.pt"
    net.save(path, {"method": "test", "seed": 0})
    return net, path


def payload_of(path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def payload_of_new_checkpoint(tmp_path) -> dict:
    path = tmp_path / "base.pt"
    random_net(1).save(path)
    return payload_of(path)


# -- round trip -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"population": 3},
        {"inputs": 3, "hidden": 7, "outputs": 4},
        {"dtype": torch.float32},
        {"width_floor": 0.05},
    ],
    ids=["plain", "population", "shapes", "float32", "width_floor"],
)
def test_save_load_round_trip(tmp_path, kwargs):
    net = random_net(3, **kwargs)
    path = tmp_path / "net.pt"
    metadata = {"method": "acroa", "seed": 7, "objective": 0.125, "config": {"a": [1, 2.5, None]}}
    net.save(path, metadata)
    loaded = load_rbf(path)
    assert isinstance(loaded, RBFNN)
    assert (loaded.inputs, loaded.hidden, loaded.outputs, loaded.population) == (
        net.inputs,
        net.hidden,
        net.outputs,
        net.population,
    )
    assert loaded.width_floor == net.width_floor
    assert loaded.weights.dtype == net.weights.dtype
    for name, tensor in net.state_dict().items():
        assert torch.equal(loaded.state_dict()[name], tensor), name
    lead = (3,) if net.population else ()
    x = batch((*lead, 6, net.inputs), dtype=net.weights.dtype)
    assert torch.equal(outputs(loaded, x), outputs(net, x))
    payload = load_checkpoint(path)
    assert payload["metadata"] == metadata
    assert payload["format"] == CHECKPOINT_FORMAT
    assert payload["format_version"] == CHECKPOINT_VERSION
    assert payload["package_version"] == arnac_torch.__version__


def test_package_version_is_the_projects():
    """Checkpoints record ``arnac_torch.__version__``: the distribution takes its version from
    there (one source), and the installed metadata agrees."""
    pyproject = pathlib.Path(__file__).resolve().parents[1] / "pyproject.toml"
    text = pyproject.read_text()
    assert re.search(r'^dynamic = \["version"\]', text, re.MULTILINE)
    assert 'version = {attr = "arnac_torch._version.__version__"}' in text
    assert not re.search(r'^version = "', text, re.MULTILINE)


@pytest.mark.parametrize("joints", [2, 7])
def test_n_joint_network_round_trip(tmp_path, joints):
    """The adaptive law of an n-joint robot needs 5n inputs and n outputs; such networks are
    saved and loaded like the paper's (here a population of 3, one per seed)."""
    net = random_net(4, inputs=5 * joints, outputs=joints, population=3)
    path = tmp_path / "net.pt"
    net.save(path, {"method": "acroa", "robot": {"dof": joints}})
    loaded = load_rbf(path)
    assert (loaded.inputs, loaded.outputs, loaded.population) == (5 * joints, joints, 3)
    x = batch((3, 4, 5 * joints))
    assert torch.equal(outputs(loaded, x), outputs(net, x))
    assert load_checkpoint(path)["metadata"]["robot"] == {"dof": joints}
    assert arnac_torch.AdaptiveRBF(loaded, lam=1.0, k=1.0).rbf is loaded


def test_checkpoint_is_plain_weights_only_data(saved):
    """Loadable with plain ``torch.load(weights_only=True)``: nothing but tensors and plain data."""
    net, path = saved
    payload = payload_of(path)
    assert set(payload["state_dict"]) == {"centres", "widths", "weights"}
    assert payload["shapes"] == {"inputs": 10, "hidden": 10, "outputs": 2, "population": None}


def test_from_checkpoint_and_map_location(saved):
    net, path = saved
    loaded = load_rbf(path, map_location="cpu")
    assert loaded.weights.device.type == "cpu"
    x = batch((4, 10))
    assert torch.equal(outputs(loaded, x), outputs(net, x))


def test_metadata_is_json_round_tripped(tmp_path):
    path = tmp_path / "net.pt"
    random_net().save(path, {"pair": (1, 2)})
    assert load_checkpoint(path)["metadata"] == {"pair": [1, 2]}


def test_save_refuses_non_plain_metadata_and_writes_nothing(tmp_path):
    path = tmp_path / "net.pt"
    with pytest.raises(ValueError, match="metadata"):
        random_net().save(path, {"tensor": object()})
    assert list(tmp_path.iterdir()) == []


def test_save_accepts_str_path_and_no_metadata(tmp_path):
    path = tmp_path / "net.pt"
    random_net().save(str(path))
    assert load_checkpoint(path)["metadata"] == {}


# -- files that are not loadable checkpoints ------------------------------------------------------
def test_missing_file(tmp_path):
    path = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match=names_file(path) + ".*no such checkpoint file"):
        load_rbf(path)


def test_directory_is_not_a_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match=names_file(tmp_path)):
        load_rbf(tmp_path)


@pytest.mark.parametrize("fraction", [0.5, 0.1, 0.9, 0.0])
def test_truncated_file(saved, fraction):
    _, path = saved
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(CheckpointError, match=names_file(path) + ".*truncated or corrupt"):
        load_rbf(path)


def test_text_file(tmp_path):
    path = tmp_path / "notes.pt"
    path.write_text("these are not the weights you are looking for\n" * 20)
    with pytest.raises(CheckpointError, match=names_file(path)):
        load_rbf(path)


def test_random_bytes(tmp_path):
    path = tmp_path / "random.pt"
    escaped = {}
    for seed in range(40):
        path.write_bytes(random.Random(seed).randbytes(4096))
        try:
            load_rbf(path)
        except CheckpointError as exc:
            assert str(path) in str(exc)
        except Exception as exc:  # collect what escaped, report all at once
            escaped[seed] = f"{type(exc).__name__}: {exc}"
        else:
            escaped[seed] = "loaded"
    assert escaped == {}


def test_random_bytes_first_seed(tmp_path):
    """The common case (most random byte strings) already gives a CheckpointError."""
    path = tmp_path / "random.pt"
    path.write_bytes(random.Random(0).randbytes(4096))
    with pytest.raises(CheckpointError, match=names_file(path)):
        load_rbf(path)


@pytest.mark.parametrize(
    "obj",
    [{"a": 1}, {"format": "something.else", "format_version": 1}, torch.zeros(3), [1, 2]],
    ids=["dict", "other-format", "tensor", "list"],
)
def test_valid_torch_file_that_is_not_a_checkpoint(tmp_path, obj):
    path = tmp_path / "other.pt"
    torch.save(obj, path)
    with pytest.raises(CheckpointError, match=names_file(path) + ".*not an arnac_torch"):
        load_rbf(path)


@pytest.mark.parametrize("version", [999, 0, None, "1"])
def test_wrong_format_version(saved, version):
    _, path = saved
    payload = payload_of(path)
    if version is None:
        del payload["format_version"]
    else:
        payload["format_version"] = version
    torch.save(payload, path)
    with pytest.raises(
        CheckpointError, match=names_file(path) + f".*format version {re.escape(repr(version))}"
    ):
        load_rbf(path)


def _mismatch(path, how: str) -> None:
    payload = payload_of(path)
    if how == "weights-shape":
        payload["state_dict"]["weights"] = torch.zeros(5, 2, dtype=D64)
    elif how == "declared-hidden":
        payload["shapes"]["hidden"] = 7
    elif how == "missing-tensor":
        del payload["state_dict"]["centres"]
    elif how == "missing-state-dict":
        del payload["state_dict"]
    elif how == "missing-shapes":
        del payload["shapes"]
    torch.save(payload, path)


@pytest.mark.parametrize(
    "how",
    ["weights-shape", "declared-hidden", "missing-tensor", "missing-state-dict", "missing-shapes"],
)
def test_shape_mismatch(saved, how):
    _, path = saved
    _mismatch(path, how)
    with pytest.raises(CheckpointError, match=names_file(path) + ".*do not match"):
        load_rbf(path)


def test_shape_mismatch_message_names_tensor_and_shapes(saved):
    _, path = saved
    _mismatch(path, "weights-shape")
    with pytest.raises(CheckpointError) as info:
        load_rbf(path)
    message = str(info.value)
    assert "weights" in message
    assert "5, 2" in message and "10, 2" in message  # found vs declared


# -- weights-only: a malicious pickle never runs ---------------------------------------------------
class _TouchOnUnpickle:
    """Unpickling this calls ``Path.touch(sentinel)``: arbitrary code in a checkpoint file."""

    def __init__(self, sentinel: pathlib.Path) -> None:
        self.sentinel = sentinel

    def __reduce__(self):
        return (pathlib.Path.touch, (self.sentinel,))


class _SystemOnUnpickle:
    def __init__(self, sentinel: pathlib.Path) -> None:
        self.sentinel = sentinel

    def __reduce__(self):
        return (os.system, (f"touch '{self.sentinel}'",))


@pytest.mark.parametrize("payload", [_TouchOnUnpickle, _SystemOnUnpickle], ids=["touch", "system"])
def test_malicious_pickle_is_refused_and_never_runs(tmp_path, payload):
    sentinel = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    good = payload_of_new_checkpoint(tmp_path)
    good["metadata"] = {"x": payload(sentinel)}  # otherwise a perfectly valid checkpoint
    torch.save(good, path)
    with pytest.raises(CheckpointError, match=names_file(path) + ".*refused"):
        load_rbf(path)
    with pytest.raises(CheckpointError, match="refused"):
        load_checkpoint(path)
    assert not sentinel.exists()
    # the file really is armed: unrestricted unpickling runs the payload
    torch.load(path, weights_only=False)
    assert sentinel.exists()


def test_malicious_pickle_message_is_readable(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"x": _TouchOnUnpickle(tmp_path / "pwned")}, path)
    with pytest.raises(CheckpointError) as info:
        load_rbf(path)
    message = str(info.value)
    assert "\x1b" not in message
    assert "getattr" in message or "touch" in message  # what was refused


# -- atomic writes --------------------------------------------------------------------------------
def test_save_leaves_no_temporary_files(tmp_path):
    path = tmp_path / "net.pt"
    random_net(0).save(path)
    random_net(1).save(path)  # over an existing file too
    assert sorted(p.name for p in tmp_path.iterdir()) == ["net.pt"]
    assert torch.equal(load_rbf(path).weights, random_net(1).weights)


@pytest.mark.parametrize("error", [OSError("disk full"), KeyboardInterrupt()], ids=repr)
def test_failing_writer_keeps_previous_checkpoint(saved, monkeypatch, error):
    old, path = saved
    before = path.read_bytes()
    real_save = torch.save

    def half_then_fail(obj, f, *args, **kwargs):
        f.write(b"PK\x03\x04 half a zip")  # some bytes reach the file, then the writer dies
        raise error

    monkeypatch.setattr(torch, "save", half_then_fail)
    with pytest.raises(type(error)):
        random_net(5).save(path)
    monkeypatch.setattr(torch, "save", real_save)
    assert path.read_bytes() == before
    x = batch((4, 10))
    assert torch.equal(outputs(load_rbf(path), x), outputs(old, x))
    assert leftovers(path.parent) == []
    assert sorted(p.name for p in path.parent.iterdir()) == ["net.pt"]


def test_failing_first_write_leaves_nothing(tmp_path, monkeypatch):
    def fail(obj, f, *args, **kwargs):
        f.write(b"junk")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", fail)
    with pytest.raises(OSError, match="disk full"):
        random_net().save(tmp_path / "net.pt")
    assert list(tmp_path.iterdir()) == []


# -- the deployed plant (version 2) ---------------------------------------------------------------
@pytest.mark.slow
def test_rollout_spec_rebuilds_the_panda_loop_under_its_urdf_limits(tmp_path):
    """A Panda run that deployed under the URDF's 87/12 N·m: its checkpoint's rollout_spec has
    those limits, the engine, integrator and substeps, and reruns the loop where they bind."""
    from arnac_torch import load_controller, rollout_spec, save_controller, simulate
    from arnac_torch.deploy.checkpoint import DeployedPlant
    from arnac_torch.pipeline.experiment import Experiment, load

    root = pathlib.Path(__file__).resolve().parents[1]
    # 0.8 rad off at t = 0: PD passes 87 N·m
    overrides = ["sim.T=0.03", "pretrain.horizon=0.03", "trajectory.q0_offset=0.8"]
    exp = Experiment(load(root / "configs" / "panda.yaml", overrides))
    pd = exp.controller("pd")
    path = tmp_path / "ctrl_pd.pt"
    arnac_torch.save_controller(
        path, pd, name="pd", dt=exp.spec.dt, robot=exp.robot,
        metadata={"config": exp.config.to_dict()}, plant=DeployedPlant.of(exp.deploy_spec()),
    )  # fmt: skip
    spec = rollout_spec(path)
    assert spec.torque_limit == (87.0,) * 4 + (12.0,) * 3
    assert spec.engine is None and spec.integrator == "rk4" and spec.substeps == 1
    plant = arnac_torch.checkpoint_info(path)["plant"]
    assert plant == {"engine": "torch", "friction": "sgn", "torque_limits": [87.0] * 4 + [12.0] * 3,
                     "joint_limits": False, "integrator": "rk4", "substeps": 1,
                     "tolerance": None}  # fmt: skip
    with torch.no_grad():
        deployed = exp.deploy(pd, 1)
        again = simulate(load_controller(path), spec, compile=False)
        unlimited = simulate(load_controller(path), spec.replace(torque_limit=None), compile=False)
    limit = torch.tensor(spec.torque_limit, dtype=D64)
    assert (deployed.tau.abs() == limit).any()  # the limits bind
    torch.testing.assert_close(again.rmse, deployed.rmse, rtol=1e-12, atol=0)
    assert not torch.allclose(unlimited.rmse, deployed.rmse, rtol=1e-6, atol=0)
    # a MuJoCo plant's record: its engine, friction model and joint limits come back
    mujoco = DeployedPlant("mujoco", "native", (87.0, None), True, "euler", 1)
    path2 = tmp_path / "ctrl_pd2.pt"
    save_controller(path2, pd, name="pd", dt=1e-3, metadata={"config": exp.config.to_dict()},
                    plant=mujoco)  # fmt: skip
    assert DeployedPlant.from_dict(arnac_torch.checkpoint_info(path2)["plant"]) == mujoco
    spec2 = rollout_spec(path2)
    assert spec2.engine.describe() == {"engine": "mujoco", "friction": "native",
                                       "joint_limits": True}  # fmt: skip
    assert spec2.torque_limit == (87.0, float("inf")) and spec2.integrator == "euler"


def test_a_checkpoint_without_a_plant_record_takes_its_configs_plant(tmp_path):
    """Files written before the plant was recorded: rollout_spec reads the config's plant
    section (there, torque limits urdf for a URDF robot), not an unlimited loop."""
    from arnac_torch import PD, rollout_spec, save_controller
    from arnac_torch.pipeline.config import from_dict

    root = pathlib.Path(__file__).resolve().parents[1]
    config = from_dict({"robot": {"urdf": str(root / "tests" / "assets" / "test_arm.urdf"),
                                  "end_link": "tool", "q0": None},
                        "gains": {"kc": 50.0, "kt": 9.0, "kp": 9.0, "kd": 1.0, "lam": 1.0,
                                  "k": 1.0},
                        "scenario": {"disturbance_amplitude": 1.0},
                        "plant": {"torque_limits": [5.0, 6.0, 7.0, 8.0]}})  # fmt: skip
    save_controller(tmp_path / "pd.pt", PD(), name="pd", dt=1e-3,
                    metadata={"config": config.to_dict()})  # fmt: skip
    assert arnac_torch.checkpoint_info(tmp_path / "pd.pt")["plant"] is None
    assert rollout_spec(tmp_path / "pd.pt").torque_limit == (5.0, 6.0, 7.0, 8.0)
