"""The run's closed loop in C++ without Python (examples/cpp: arnac::Controller, arnac_closed_loop
on MuJoCo's C API), against the package's own runs.

- RMSE equality: pd, ctc and arnac on the two-link arm (a real run's metrics.json, torch
  engine) and on the Panda under its URDF limits (the Python rollout of ``rollout_spec``): the
  C++ loop's RMSE within 1e-9 relative; once more over 6.5 s, through the payload (3 s) and the
  disturbance (6 s);
- faults through the C++ loop (NaN/inf/absurd readings, an over-limit command, a weight
  blow-up, a stalled 5-ms step, a wrong input size, a package and an MJCF of different
  robots): the torque stays finite and within the limits, the status of that period says why,
  the stall is a deadline miss, a wrong size is a clear error;
- the JSON line's latency, allocation and deadline fields are there and sane.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import torch
from test_deploy import PANDA, ROOT, TINY, deployed, experiment

from arnac_torch import load_controller, rollout_spec, save_controller, simulate
from arnac_torch.deploy.checkpoint import DeployedPlant
from arnac_torch.deploy.safety import CLIPPED, FALLBACK, WEIGHT_BOUND


def _missing() -> str | None:
    missing = [tool for tool in ("cmake", "c++") if shutil.which(tool) is None]
    if missing:
        return f"needs {' and '.join(missing)} to build examples/cpp"
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return "needs the mujoco wheel (its C headers and library) for arnac_closed_loop"
    return None


pytestmark = [pytest.mark.slow, pytest.mark.skipif(_missing() is not None, reason=str(_missing()))]
CONTROLLERS = ("pd", "ctc", "arnac")


def build(folder: Path) -> Path:
    import mujoco
    from torch.utils import cmake_prefix_path

    subprocess.run(
        ["cmake", "-S", str(ROOT / "examples" / "cpp"), "-B", str(folder),
         "-DCMAKE_BUILD_TYPE=Release", f"-DCMAKE_PREFIX_PATH={cmake_prefix_path}",
         f"-DMUJOCO_DIR={Path(mujoco.__file__).parent}"],
        check=True, capture_output=True,
    )  # fmt: skip
    subprocess.run(
        ["cmake", "--build", str(folder), "--target", "arnac_closed_loop"],
        check=True,
        capture_output=True,
    )
    return folder / "arnac_closed_loop"


def run_loop(program: Path, package: Path, xml: Path, *args: str) -> dict:
    done = subprocess.run(
        [str(program), str(package), str(xml), *args], check=True, capture_output=True, text=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def loops(tmp_path_factory):
    """The program, and per (robot, controller): (package, mjcf, checkpoint, Python RMSE)."""
    from arnac_torch import export_controller
    from arnac_torch.pipeline.train import main as train

    folder = tmp_path_factory.mktemp("closed_loop")
    program = build(folder / "build")
    run = folder / "run"
    assert train(["--config", str(TINY), "--out", str(run), "--quiet"]) == 0
    metrics = json.loads((run / "metrics.json").read_text())["controllers"]
    checkpoints = {("two_link", c): run / f"{'rbf' if c == 'arnac' else 'ctrl'}_{c}.pt"
                   for c in CONTROLLERS}  # fmt: skip
    expected = {("two_link", c): metrics[c]["rmse"] for c in CONTROLLERS}
    # the Panda's checkpoints as train writes them (a run of its own is minutes here)
    panda = experiment(PANDA, "sim.T=0.3", "pretrain.horizon=0.3")
    for name in CONTROLLERS:
        path = folder / f"panda_{name}.pt"
        save_controller(
            path, deployed(panda, name), name=name, dt=panda.spec.dt, robot=panda.robot,
            metadata={"config": panda.config.to_dict()},
            plant=DeployedPlant.of(panda.deploy_spec()),
        )  # fmt: skip
        checkpoints["panda", name] = path
        with torch.no_grad():
            rollout = simulate(load_controller(path), rollout_spec(path), compile=False)
        expected["panda", name] = rollout.rmse[0].tolist()
    made = {}
    for key, checkpoint in checkpoints.items():
        package = folder / f"{key[0]}_{key[1]}.pt2"
        xml = package.with_suffix(".xml")
        export_controller(checkpoint, package, mjcf=xml)
        made[key] = package, xml, checkpoint, expected[key]
    return program, made


@pytest.mark.parametrize("robot", ["two_link", "panda"])
def test_the_cpp_loop_reproduces_the_runs_rmse(loops, robot):
    program, made = loops
    for name in CONTROLLERS:
        package, xml, _, python = made[robot, name]
        result = run_loop(program, package, xml)
        torch.testing.assert_close(
            torch.tensor(result["rmse"]), torch.tensor(python), rtol=1e-9, atol=0, msg=name
        )
        assert result["steps"] == (200 if robot == "two_link" else 300)
        latency = result["latency_us"]
        assert 0 < latency["p50"] <= latency["p99"] <= latency["p999"] <= latency["max"]
        assert result["allocations_per_step"] >= 0 and result["deadline_misses"] >= 0
        assert sum(result["status_counts"].values()) == result["steps"] + 1
        assert set(result["status_counts"]) <= {"0", "1"}  # at most the clip, never a fault


def test_the_cpp_loop_through_the_payload_and_the_disturbance(loops, tmp_path):
    program, made = loops
    package, xml, checkpoint, _ = made["two_link", "arnac"]
    spec = rollout_spec(checkpoint).replace(T=6.5)
    with torch.no_grad():
        python = simulate(load_controller(checkpoint), spec, compile=False).rmse[0]
    result = run_loop(program, package, xml, "--T", "6.5", "--out", str(tmp_path / "t.csv"))
    torch.testing.assert_close(torch.tensor(result["rmse"]), python, rtol=1e-9, atol=0)
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0] == "t,q1,q2,qd1,qd2,tau1,tau2,status" and len(lines) == 6502


FAULTS = ("nan_q@0.05", "inf_qd@0.06", "absurd_qd@0.07", "offset_q@0.08", "weights@0.09",
          "stall@0.1", "wrong_size@0.11")  # fmt: skip


@pytest.mark.parametrize(("robot", "name"), [("two_link", "arnac"), ("panda", "pd")])
def test_faults_through_the_cpp_loop(loops, robot, name):
    program, made = loops
    package, xml, _, _ = made[robot, name]
    args = [a for fault in FAULTS for a in ("--fault", fault)]
    result = run_loop(program, package, xml, *args)
    faults = {f["kind"]: f for f in result["faults"]}
    assert set(faults) == {f.split("@")[0] for f in FAULTS}
    for fault in faults.values():
        assert fault["finite"] and fault["within_limits"], fault
    for kind in ("nan_q", "inf_qd", "absurd_qd"):
        assert faults[kind]["status"] & FALLBACK, kind
    # 2 rad off: beyond the Panda's efforts (clipped); the paper's arm has no limits
    assert faults["offset_q"]["status"] == (CLIPPED if robot == "panda" else 0)
    if name == "arnac":
        assert faults["weights"]["status"] & WEIGHT_BOUND
    assert result["deadline_misses"] >= 1
    dof = 2 if robot == "two_link" else 7
    message = f"q has {dof + 1} entries, the package's robot {dof} joints"
    assert message in faults["wrong_size"]["message"]
    assert all(v == v for v in result["rmse"])  # the run went on to the end, finite


def test_a_package_and_an_mjcf_of_different_robots_is_one_clear_error(loops):
    program, made = loops
    package = made["two_link", "pd"][0]
    xml = made["panda", "pd"][1]
    done = subprocess.run([str(program), str(package), str(xml)], capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr == f"error: {xml} has 7 joints but the package's controller 2\n"
    missing = subprocess.run(
        [str(program), str(package), "nope.xml"], capture_output=True, text=True
    )
    assert missing.returncode == 2 and missing.stderr == "error: nope.xml: not found\n"
