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
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from test_deploy import PANDA, ROOT, deployed, experiment

from arnac_torch import load_controller, rollout_spec, save_controller, simulate
from arnac_torch.deploy.checkpoint import DeployedPlant
from arnac_torch.deploy.safety import CLIPPED, FALLBACK, REFLEX, WEIGHT_BOUND
from arnac_torch.plants.mujoco import MujocoEngine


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


GUIDE = ROOT / "docs" / "guides" / "deploy-cpp.md"


def guide_commands() -> list[str]:
    """The shell lines of the guide's first ``bash`` block (continuations joined)."""
    block = GUIDE.read_text().split("```bash\n", 1)[1].split("```", 1)[0]
    return [line for line in block.replace("\\\n", " ").splitlines() if line.strip()]


def run_guide(folder: Path) -> None:
    """The guide's commands verbatim in a fresh folder holding what a clone has (examples/,
    tests/configs/), ``python`` the interpreter running the tests, this tree importable."""
    shutil.copytree(ROOT / "examples", folder / "examples")
    shutil.copytree(ROOT / "tests" / "configs", folder / "tests" / "configs")
    env = {**os.environ, "PYTHONPATH": str(ROOT),
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}  # fmt: skip
    for command in guide_commands():
        done = subprocess.run(["bash", "-c", command], cwd=folder, env=env, capture_output=True,
                              text=True)  # fmt: skip
        assert done.returncode == 0, f"{command}: {done.stderr[-2000:]}"


def run_loop(program: Path, package: Path, xml: Path, *args: str) -> dict:
    done = subprocess.run(
        [str(program), str(package), str(xml), *args], check=True, capture_output=True, text=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def loops(tmp_path_factory):
    """The program, per (robot, controller) (package, mjcf, checkpoint, Python RMSE), and the
    folder the guide's commands ran in."""
    from arnac_torch import export_controller

    folder = tmp_path_factory.mktemp("closed_loop")
    run_guide(folder)  # train tiny, export arnac with --mjcf/--states, build, run the programs
    program = folder / "build" / "cpp" / "arnac_closed_loop"
    run = folder / "runs" / "tiny"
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
    made = {("two_link", "arnac"): (folder / "arnac.pt2", folder / "arnac.xml")}  # the guide's
    for key, checkpoint in checkpoints.items():
        if key not in made:
            package = folder / f"{key[0]}_{key[1]}.pt2"
            export_controller(checkpoint, package, mjcf=package.with_suffix(".xml"))
            made[key] = package, package.with_suffix(".xml")
    made = {key: (*files, checkpoints[key], expected[key]) for key, files in made.items()}
    return program, made, folder


def test_the_guides_commands_ran_and_replay_the_runs_torques(loops):
    """The guide's block ran verbatim (the fixture): its trajectory.csv is the run's samples,
    and arnac_step's torques at the run's own states (export --states) are the run's τ."""
    _, made, folder = loops
    checkpoint = made["two_link", "arnac"][2]
    with torch.no_grad():
        rollout = simulate(load_controller(checkpoint), rollout_spec(checkpoint), compile=False)
    torques = np.loadtxt(folder / "torques.txt")
    assert torques.shape == (201, 2)
    np.testing.assert_allclose(torques, rollout.tau[0].numpy(), rtol=0, atol=1e-9)
    lines = (folder / "trajectory.csv").read_text().splitlines()
    assert lines[0] == "t,q1,q2,qd1,qd2,tau1,tau2,status" and len(lines) == 202
    step = folder / "build" / "cpp" / "arnac_step"
    missing = subprocess.run([str(step), str(folder / "arnac.pt2"), "states_x.txt", "o.txt"],
                             capture_output=True, text=True)  # fmt: skip
    assert missing.returncode == 2 and missing.stderr == "error: states_x.txt: not found\n"


@pytest.mark.parametrize("robot", ["two_link", "panda"])
def test_the_cpp_loop_reproduces_the_runs_rmse(loops, robot):
    program, made, _ = loops
    for name in CONTROLLERS:
        package, xml, checkpoint, python = made[robot, name]
        result = run_loop(program, package, xml)
        got, want = (torch.tensor(v, dtype=torch.float64) for v in (result["rmse"], python))
        assert ((got - want).abs() <= 1e-9 * want.abs()).all(), (name, got, want)
        # and the Python rollout on the package's MuJoCo plant (same modelling choices)
        spec = rollout_spec(checkpoint).replace(engine=MujocoEngine())
        with torch.no_grad():
            on_mujoco = simulate(load_controller(checkpoint), spec, compile=False).rmse[0]
        assert ((got - on_mujoco).abs() <= 1e-9 * on_mujoco.abs()).all(), (name, got, on_mujoco)
        assert result["steps"] == (200 if robot == "two_link" else 300)
        latency = result["latency_us"]
        assert 0 < latency["p50"] <= latency["p99"] <= latency["p999"] <= latency["max"]
        assert result["allocations_per_step"] >= 0 and result["deadline_misses"] >= 0
        assert sum(result["status_counts"].values()) == result["steps"] + 1
        assert set(result["status_counts"]) <= {"0", "1"}  # at most the clip, never a fault


def test_the_cpp_loop_through_the_payload_and_the_disturbance(loops, tmp_path):
    program, made, _ = loops
    package, xml, checkpoint, _ = made["two_link", "arnac"]
    spec = rollout_spec(checkpoint).replace(T=6.5)
    with torch.no_grad():
        python = simulate(load_controller(checkpoint), spec, compile=False).rmse[0]
    result = run_loop(program, package, xml, "--T", "6.5", "--out", str(tmp_path / "t.csv"))
    got = torch.tensor(result["rmse"], dtype=torch.float64)
    assert ((got - python).abs() <= 1e-9 * python.abs()).all(), (got, python)
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0] == "t,q1,q2,qd1,qd2,tau1,tau2,status" and len(lines) == 6502


FAULTS = ("nan_q@0.05", "inf_qd@0.06", "absurd_qd@0.07", "offset_q@0.08", "weights@0.09",
          "stall@0.1", "wrong_size@0.11")  # fmt: skip


@pytest.mark.parametrize(("robot", "name"), [("two_link", "arnac"), ("panda", "pd")])
def test_faults_through_the_cpp_loop(loops, robot, name):
    program, made, _ = loops
    package, xml, _, _ = made[robot, name]
    args = [a for fault in FAULTS for a in ("--fault", fault)]
    result = run_loop(program, package, xml, *args)
    faults = {f["kind"]: f for f in result["faults"]}
    assert set(faults) == {f.split("@")[0] for f in FAULTS}
    for fault in faults.values():
        assert fault["finite"] and fault["within_limits"], fault
    for kind in ("nan_q", "inf_qd", "absurd_qd"):
        assert faults[kind]["status"] & FALLBACK, kind
    # the fallback engages in the faulty period and lets go in the next one
    counts = result["status_counts"]
    assert sum(n for status, n in counts.items() if int(status) & FALLBACK) == 3, counts
    # 2 rad off: beyond the Panda's efforts (clipped, and a joint read past its range: the
    # reflex too); the paper's arm has neither limits nor ranges
    offset = faults["offset_q"]["status"]
    assert offset == (CLIPPED | REFLEX if robot == "panda" else 0)
    if name == "arnac":
        assert faults["weights"]["status"] & WEIGHT_BOUND
    assert result["deadline_misses"] >= 1
    dof = 2 if robot == "two_link" else 7
    message = f"q has {dof + 1} entries, the package's robot {dof} joints"
    assert message in faults["wrong_size"]["message"]
    assert all(v == v for v in result["rmse"])  # the run went on to the end, finite


def test_a_package_and_an_mjcf_of_different_robots_is_one_clear_error(loops):
    program, made, _ = loops
    package = made["two_link", "pd"][0]
    xml = made["panda", "pd"][1]
    done = subprocess.run([str(program), str(package), str(xml)], capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr == f"error: {xml} has 7 joints but the package's controller 2\n"
    missing = subprocess.run(
        [str(program), str(package), "nope.xml"], capture_output=True, text=True
    )
    assert missing.returncode == 2 and missing.stderr == "error: nope.xml: not found\n"
