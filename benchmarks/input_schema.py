"""The input schema against an earlier commit: ``python benchmarks/input_schema.py [--ref REV]``.

Exports ``REV`` (default ``7ccbc08``, before the pydantic schema) with ``git archive`` into a
temporary folder and, alternating the two trees in fresh processes:

* prints every message of a corpus of bad ``--set`` items that differs between the two
  (``experiment.load(tests/configs/tiny.yaml, items)``, what ``train`` runs);
* times the import of ``arnac_torch.pipeline.config`` alone (a bare package: no torch) and one
  ``from_dict`` of configs/paper.yaml (median, min and max of 8 processes each).

The decision record docs/decisions/2026-12-24-input-schema.md quotes its output.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Bad settings, one ``--set`` group per entry (space-separated items).
CORPUS = (  # noqa: SIM905 - one readable block
    "pretrain.seeds=many|pretrain.seeds=true|pretrain.evaluations=2.5|sim.dt=fast|sim.T=true|"
    "gains.k=fast|gains.k=true|gains.k=[]|gains.k=[1, x]|gains.kp={a: 1}|robot.viscous=fast|"
    "scenario.disturbance_amplitude=[2, no]|robot.q0=0.5|robot.gravity=[0, 0]|robot.end_link=5|"
    "trajectory.frequencies=[1]|baselines.controllers=ctc|pretrain.methods=acroa|"
    "pretrain.budgets=5|pretrain.options.grad=5|output.figures=yes please|sim=fast|"
    "robot=two_link|trajectory.kind=circle|trajectory.amplitude=0|trajectory.margin=1|"
    "trajectory.frequencies=[0, 1]|robot.dynamics=fast|scenario.payload_mass=-1|gains.kp=0|"
    "gains.lam=[10, -5]|pretrain.methods=[lbfgs]|pretrain.methods=[acroa, acroa]|"
    "pretrain.seeds=0|pretrain.evaluations=0|pretrain.budgets={lbfgs: 3}|"
    "pretrain.budgets={grad: 0}|pretrain.options={acroa: {iteratons: 3}}|"
    "pretrain.options={acroa: {reac_num: 1}}|robot.urdff=x|robot.mass=1|plant.m2=1.5|"
    "acroa.iterations=5|trajectory.kinds=auto|sim.dt=0|sim.T=0.0005|sim.T=0.0105|"
    "sim.substeps=0|sim.substeps=many|sim.divergence_limit=0|sim.integrator=rk5|dtype=float16|"
    "device=tpu|gains.rule={kind: x}|gains.rule={omega: 0}|gains.rule={omga: 1}|"
    "gains.adaptation_rate=-1|network.hidden=0|network.width_floor=0|network.width_range=[2, 1]|"
    "baselines.controllers=[ctc, ctc]|baselines.controllers=[ctcc]|baselines.controllers=[arnac]|"
    "baselines.nnbc_seeds=0|pretrain.horizon=100|pretrain.horizon=0.0105|plant.engine=bullet|"
    "plant.friction=x|plant.compare=[torch, torch]|plant.compare=[bulet]|plant.friction=native|"
    "plant.torque_limits=maybe|plant.torque_limits=-1|plant.torque_limits=[1, 2, 3]|"
    "output.log_every=0|tune.controllers=[pd, pd]|tune.evaluations=0|tune.seeds=0|"
    "tune.box={kp: [2, 1]}|tune.torque_rms_weight=-1|tune.controllers=[pdd]|"
    "tune.controllers=[pd] tune.method=x|tune.controllers=[pd] tune.gains={pd: [lam]}|"
    "tune.controllers=[pd] tune.box={lam: [1, 2]}|robot.urdf=ur11|"
    "robot.urdf=panda robot.end_link=nope|gains.kp=[1, 2, 3]|seed=1.5|name=3|plugins=[no.such]|"
    "pretrain.options={cmaes: {sigma0: 0}}|tune.controllers=[nnbc] tune.joint=true "
    "tune.method=grad|sim.integrator=implicit_euler plant.engine=mujoco|tune.box={kp: [0, 1]}|"
    "scenario.payload_time=x|trajectory.q0_offset=[1]|robot.coulomb=[1, y]|"
    "tune.options={cmaes: {popsize: 1}}"
).split("|")

MESSAGES = """
import sys
from arnac_torch.pipeline.config import ConfigError
from arnac_torch.pipeline.experiment import load
for item in sys.argv[2:]:
    try:
        load(sys.argv[1], item.split(" "))
        print("OK")
    except ConfigError as exc:
        print(exc)
"""

TIMING = """
import sys, time, timeit, types
root = sys.argv[1]
start = time.perf_counter()
package = types.ModuleType("arnac_torch")
package.__path__ = [root + "/arnac_torch"]
sys.modules["arnac_torch"] = package
import arnac_torch.pipeline.config as config
imported = time.perf_counter()
import yaml
data = yaml.safe_load(open(root + "/configs/paper.yaml"))
per_call = timeit.timeit(lambda: config.from_dict(data), number=200) / 200
print((imported - start) * 1e3, per_call * 1e6)
"""


def run(tree: Path, code: str, *args: str) -> str:
    env = {"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, cwd=tree
    )
    if out.returncode:
        raise SystemExit(out.stderr)
    return out.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ref", default="7ccbc08", help="the earlier commit (default 7ccbc08)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        old = Path(folder)
        archive = subprocess.run(
            ["git", "archive", args.ref, "arnac_torch", "configs", "tests/configs"],
            cwd=ROOT,
            capture_output=True,
            check=True,
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
        trees = {args.ref: old, "this tree": ROOT}
        said = {
            name: run(tree, MESSAGES, str(tree / "tests/configs/tiny.yaml"), *CORPUS).splitlines()
            for name, tree in trees.items()
        }
        changed = 0
        for item, before, after in zip(CORPUS, *said.values(), strict=True):
            if before != after:
                changed += 1
                print(f"--set {item}\n  {args.ref}: {before}\n  this tree: {after}")
        print(f"{changed} of {len(CORPUS)} messages differ")
        times: dict[str, list[tuple[float, float]]] = {name: [] for name in trees}
        for rep in range(8):
            order = list(trees.items()) if rep % 2 == 0 else list(trees.items())[::-1]
            for name, tree in order:
                times[name].append(tuple(map(float, run(tree, TIMING, str(tree)).split())))
        for name, rows in times.items():
            parts = []
            for what, unit, values in (
                ("import", "ms", [r[0] for r in rows]),
                ("from_dict(paper.yaml)", "us", [r[1] for r in rows]),
            ):
                parts.append(
                    f"{what} {statistics.median(values):.1f} {unit} "
                    f"(min {min(values):.1f}, max {max(values):.1f})"
                )
            print(f"{name}: " + "; ".join(parts))


if __name__ == "__main__":
    main()
