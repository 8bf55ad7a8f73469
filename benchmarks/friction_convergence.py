"""Coulomb friction's discretisation error: fixed RK4 at dt, 10 fixed substeps, adaptive plant
steps (``sim.tolerance``) and the stick-slip step (``sim.integrator: rk4_stick_slip``) against
converged references, CTC and PD, with wall times.

    PYTHONPATH=. python benchmarks/friction_convergence.py \
        --json docs/bench/friction_convergence.json

Robots: the paper's two-link arm at its own friction (configs/paper.yaml's defaults) and the
Panda (configs/panda.yaml's robot) with a Coulomb term of PANDA_COULOMB N·m on every joint. The
reference is fixed RK4 at CASES' reference substeps per period (not a power of two, so not a
grid the adaptive steps take); the row at half as many steps estimates its own error. The
second reference is the stick-slip step at as many substeps (Filippov's solution of the same
sgn model, which fixed RK4 approaches only at first order in its step). Every
rollout is one robot, eager, in this process, one after the other
(docs/decisions/2026-12-24-friction-integration.md).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from _provenance import Run

from arnac_torch import simulate
from arnac_torch.pipeline.experiment import Experiment, load

ROOT = Path(__file__).resolve().parent.parent
PANDA_COULOMB = 0.5  # N·m per joint, of the order identified for the Panda's joints
#: (robot, config, T in s, reference substeps, tolerances in rad)
CASES = (
    ("two_link", "configs/paper.yaml", 0.5, 300, (1e-7, 1e-9, 1e-11)),
    ("panda", "configs/panda.yaml", 0.2, 200, (1e-6, 1e-8)),
)
CONTROLLERS = ("ctc", "pd")


def experiment(config: str, T: float, robot: str) -> Experiment:
    overrides = [f"sim.T={T}", f"pretrain.horizon={T}", "sim.compile=false"]
    if robot == "panda":
        overrides.append(f"robot.coulomb={PANDA_COULOMB}")
    return Experiment(load(ROOT / config, overrides))


def timed(controller, spec):
    start = time.perf_counter()
    with torch.no_grad():
        run = simulate(controller, spec, compile=False)
    wall = time.perf_counter() - start
    if bool(run.diverged.any()):  # a diverged robot is zeroed: its error and time mean nothing
        raise RuntimeError(f"a {type(controller).__name__} rollout diverged ({spec.substeps} "
                           f"substeps, tolerance {spec.tolerance})")  # fmt: skip
    return run, wall


def relative(run, reference) -> list[float]:
    """|RMSE − RMSE_ref| / RMSE_ref per joint (what results.DiscretisationError reports)."""
    return ((run.rmse[0] - reference.rmse[0]).abs() / reference.rmse[0]).tolist()


def case_rows(robot: str, config: str, T: float, ref_substeps: int, tolerances) -> list[dict]:
    exp = experiment(config, T, robot)
    spec = exp.deploy_spec()
    rows = []
    for name in CONTROLLERS:
        controller = exp.controller(name)
        reference, ref_wall = timed(controller, spec.replace(substeps=ref_substeps))
        held = spec.replace(substeps=ref_substeps, integrator="rk4_stick_slip")
        held_reference, held_wall = timed(controller, held)
        fixed, fixed_wall = timed(controller, spec)
        methods = [("fixed dt", {}), ("fixed substeps 10", {"substeps": 10})]
        methods += [(f"fixed substeps {ref_substeps // 2}", {"substeps": ref_substeps // 2})]
        methods += [(f"adaptive tol {t:g}", {"tolerance": t}) for t in tolerances]
        methods += [(f"stick-slip substeps {k}", {"integrator": "rk4_stick_slip", "substeps": k})
                    for k in (1, 10)]  # fmt: skip
        for label, change in methods:
            if change:
                run, wall = timed(controller, spec.replace(**change))
            else:
                run, wall = fixed, fixed_wall
            error, held_error = relative(run, reference), relative(run, held_reference)
            rows.append(
                {
                    "robot": robot,
                    "controller": name,
                    "method": label,
                    "T": T,
                    "relative_error": error,
                    "joint1": error[0],
                    "worst": max(error),
                    "q_distance": float((run.q[0] - reference.q[0]).square().mean(0).sqrt().max()),
                    "wall_s": wall,
                    "wall_ratio": wall / fixed_wall,
                    "reference_substeps": ref_substeps,
                    "reference_wall_s": ref_wall,
                    "reference_wall_ratio": ref_wall / fixed_wall,
                    "worst_vs_stick_slip": max(held_error),
                    "q_distance_vs_stick_slip": float(
                        (run.q[0] - held_reference.q[0]).square().mean(0).sqrt().max()
                    ),
                    "stick_slip_reference_wall_ratio": held_wall / fixed_wall,
                }
            )
            print(
                f"{robot:8s} {name:4s} {label:22s} joint1 {error[0]:.2e} worst {max(error):.2e} "
                f"(stick-slip ref {max(held_error):.2e}) x{wall / fixed_wall:6.1f} time",
                flush=True,
            )
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    run = Run()
    rows = [row for case in CASES for row in case_rows(*case)]
    result = {
        "what": "issue 35 item 5: CTC and PD RMSE against converged references (fixed RK4 at "
        "reference_substeps per period; the fixed substeps reference_substeps/2 row: its own "
        "error; and the stick-slip step at as many), fixed dt, fixed substeps 10, adaptive "
        "plant steps (sim.tolerance) and the stick-slip step (sim.integrator: rk4_stick_slip)",
        **run.provenance("benchmarks/friction_convergence.py", argv, "1 thread, eager"),
        "panda_coulomb": PANDA_COULOMB,
        "rows": rows,
    }
    run.save(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
