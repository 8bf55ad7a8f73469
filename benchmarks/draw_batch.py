"""Robust pretraining's objective over K draws: the K rollouts one after another against one
batched rollout of the population × K robots (issue 35 item 2), with wall times.

    PYTHONPATH=. python benchmarks/draw_batch.py --json docs/bench/draw_batch.json
    PYTHONPATH=. python benchmarks/draw_batch.py --config configs/robust_panda_quick.yaml \
        --json docs/bench/draw_batch_panda.json

A study config's pretraining problem (configs/robust.yaml: the paper's arm, K = 4 draws of
±20 % link masses, encoder noise and 0-3 periods of delay; robust_panda_quick.yaml: the same
distribution on the Panda, whose scaled links are per-robot tensors of one URDF arm): the
ACROA-sized population's J (no gradient) and the gradient method's J and backward pass, each
form timed after a warm-up call (its compiles done), the two forms alternated. The batched J is
checked equal to the one-by-one J.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import torch
from _provenance import Run, relative

from arnac_torch.pipeline.experiment import Experiment, load

ROOT = Path(__file__).resolve().parent.parent
#: (label, population B, gradient)
CASES = (("J of a population", 50, False), ("J and its gradient", 8, True))


def one_by_one(problem):
    """The objective with the K draws run one after another (the form before the batch)."""
    alone = [dataclasses.replace(problem, draws=(), rollout=d) for d in problem.draws]
    return lambda x: problem.risk(torch.stack([p(x) for p in alone]))


def timed(objective, molecules, gradient: bool) -> tuple[float, torch.Tensor]:
    x = molecules.clone().requires_grad_(gradient)
    start = time.perf_counter()
    J = objective(x)
    if gradient:
        J.sum().backward()
    return time.perf_counter() - start, J.detach()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "configs/robust.yaml")
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--horizon", type=float, default=None, help="pretrain.horizon (s)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    overrides = [] if args.horizon is None else [f"pretrain.horizon={args.horizon}"]
    problem = Experiment(load(args.config, overrides)).problem
    run = Run()
    rows = []
    for label, population, gradient in CASES:
        molecules = problem.sample(population, torch.Generator().manual_seed(0))
        forms = {"one after another": one_by_one(problem), "one batch": problem}
        walls: dict[str, list[float]] = {name: [] for name in forms}
        answers = {name: timed(f, molecules, gradient)[1] for name, f in forms.items()}  # warm-up
        if not bool(torch.isfinite(answers["one batch"]).all()):  # a diverged robot is zeroed:
            raise RuntimeError(f"{label}: a draw diverged (J = inf); its time means nothing")
        for _ in range(args.repeats):
            for name, objective in forms.items():
                walls[name].append(timed(objective, molecules, gradient)[0])
        loop, batch = (statistics.median(walls[n]) for n in forms)
        equal = torch.equal(answers["one after another"], answers["one batch"])
        rows.append({"case": label, "population": population, "draws": len(problem.draws),
                     "gradient": gradient, "horizon_s": problem.rollout.T,
                     "wall_s": walls, "median_one_after_another_s": loop,
                     "median_one_batch_s": batch, "ratio": batch / loop,
                     "bit_identical": equal})  # fmt: skip
        print(f"{label}: one after another {loop:.2f} s, one batch {batch:.2f} s "
              f"(x{batch / loop:.2f}), bit-identical {equal}", flush=True)  # fmt: skip
    result = {
        "what": "issue 35 item 2: robust pretraining's J over K draws, the K rollouts one after "
        "another against one rollout of population x K robots "
        f"({relative(args.config)}'s problem, robot {problem.rollout.robot.name})",
        **run.provenance("benchmarks/draw_batch.py", argv, f"1 thread, compile {problem.compile}"),
        "rows": rows,
    }
    run.save(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
