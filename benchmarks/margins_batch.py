"""A deployed controller's margins (issue 35 item 3): every margin rollout one after another
(the delay margin by bisection) against one batched rollout of the controller tiled over them
(every delay from 0 to delay_max, the noise levels, the held-out draws), with wall times.

    PYTHONPATH=. python benchmarks/margins_batch.py --json docs/bench/margins_batch_panda.json

A study config's margins (configs/robust_panda.yaml: 33 delays, 5 noise levels, 16 held-out
draws of ±20 % link masses, encoder noise and 0-3 periods of delay on the Panda) for PD and for
NNBC's population of random networks (one per seed, as deployed), on a shortened horizon
(``--horizon``, margins.horizon). Each form is timed after a warm-up call (its compiles done),
the two alternated; the two forms' margins are compared number by number.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import torch
from _provenance import Run, relative

from arnac_torch.pipeline.experiment import Experiment, load
from arnac_torch.pipeline.margins import margins

ROOT = Path(__file__).resolve().parent.parent


def numbers(m) -> dict[int | str, float]:
    """A margin's numbers by key: each tried delay's worst RMSE, each noise level's and each
    held-out rollout's (inf where it diverged)."""
    out: dict[int | str, float] = dict(zip(m.delay.tried, m.delay.worst_rmse, strict=True))
    for i, rmse in enumerate(m.noise.rmse):
        out |= {f"noise {i} joint {j}": v for j, v in enumerate(rmse or [])}
    out |= {f"draw {i}": v for i, v in enumerate(m.failure.worst_rmse if m.failure else [])}
    return out


def largest_difference(a, b) -> float:
    """The largest relative difference over the numbers both forms have."""
    x, y = numbers(a), numbers(b)
    worst = 0.0
    for key in x.keys() & y.keys():
        if math.isfinite(x[key]) != math.isfinite(y[key]):
            return math.inf  # one form diverged where the other did not
        if math.isfinite(y[key]):
            worst = max(worst, abs(x[key] - y[key]) / max(abs(y[key]), 1e-300))
    return worst


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "configs/robust_panda.yaml")
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--horizon", type=float, default=0.5, help="margins.horizon (s)")
    parser.add_argument("--controllers", nargs="+", default=["pd", "nnbc"])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    config = load(args.config, [f"margins.horizon={args.horizon}"])
    exp = Experiment(config)
    seeds = list(range(config.baselines.nnbc_seeds))
    run = Run()
    rows = []
    for name in args.controllers:
        network = exp.random_networks(seeds) if exp.entry(name).network == "random" else None
        controller = exp.controller(name, network)
        batch = len(seeds) if network is not None else 1
        forms = {"one after another": False, "one batch": True}
        answers = {form: margins(exp, controller, batch, stack=s) for form, s in forms.items()}
        walls: dict[str, list[float]] = {form: [] for form in forms}
        for _ in range(args.repeats):
            for form, stack in forms.items():
                start = time.perf_counter()
                margins(exp, controller, batch, stack=stack)
                walls[form].append(time.perf_counter() - start)
        loop, batched = (statistics.median(walls[form]) for form in forms)
        one, all_ = answers["one after another"], answers["one batch"]
        same = one.delay.periods == all_.delay.periods and (
            one.failure is None or one.failure.failed == all_.failure.failed
        )
        rows.append({"controller": name, "seeds": batch, "horizon_s": args.horizon,
                     "rollouts_one_after_another": len(one.delay.tried) + len(one.noise.rmse)
                     + (one.failure.draws if one.failure else 0),
                     "blocks_one_batch": len(all_.delay.tried) + len(all_.noise.rmse)
                     + (all_.failure.draws if all_.failure else 0),
                     "wall_s": walls, "median_one_after_another_s": loop,
                     "median_one_batch_s": batched, "ratio": batched / loop,
                     "same_margin_and_failures": same,
                     "largest_relative_difference": largest_difference(all_, one)})  # fmt: skip
        print(f"{name}: one after another {loop:.1f} s, one batch {batched:.1f} s "
              f"(x{batched / loop:.2f}), same margins {same}, largest relative difference "
              f"{rows[-1]['largest_relative_difference']:.1e}", flush=True)  # fmt: skip
    result = {
        "what": "issue 35 item 3: a deployed controller's margins, each rollout one after "
        f"another against one batched rollout ({relative(args.config)}'s margins on robot "
        f"{exp.robot.name}, horizon {args.horizon:g} s)",
        **run.provenance(
            "benchmarks/margins_batch.py", argv, f"1 thread, compile {config.sim.compile}"
        ),
        "rows": rows,
    }
    run.save(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
