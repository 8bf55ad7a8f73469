"""Standard test functions and the method × function study (issue 11, part 4).

``python -m arnac_torch.optim.benchmarks`` runs every registered method on sphere-30 (box
[-5, 5]), Rosenbrock-10 ([-5, 10]) and Rastrigin-10 ([-5.12, 5.12]) with 5 seeds at 8 000
evaluations each and prints a markdown table: the best J found, mean ± sample standard deviation
(ddof = 1) over the seeds, the rows actually evaluated (mean) and the wall seconds per run (mean;
each seed is a separate :func:`~arnac_torch.optim.minimize` run, so seconds are per run).
"""

from __future__ import annotations

import argparse
import math
import statistics
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from .base import DTYPE, methods, minimize


def sphere(x: Tensor) -> Tensor:
    """sum x_i^2; minimum 0 at 0."""
    return (x**2).sum(dim=1)


def rosenbrock(x: Tensor) -> Tensor:
    """sum 100 (x_{i+1} - x_i^2)^2 + (1 - x_i)^2; minimum 0 at (1, ..., 1)."""
    return (100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1.0 - x[:, :-1]) ** 2).sum(dim=1)


def rastrigin(x: Tensor) -> Tensor:
    """10 D + sum x_i^2 - 10 cos(2 pi x_i); minimum 0 at 0, a grid of local minima."""
    return 10.0 * x.shape[1] + (x**2 - 10.0 * torch.cos(2.0 * math.pi * x)).sum(dim=1)


@dataclass(frozen=True)
class Problem:
    name: str
    objective: Callable[[Tensor], Tensor]
    dimension: int
    low: float
    high: float

    def bounds(self) -> tuple[Tensor, Tensor]:
        return (
            torch.full((self.dimension,), self.low, dtype=DTYPE),
            torch.full((self.dimension,), self.high, dtype=DTYPE),
        )


PROBLEMS = (
    Problem("sphere-30", sphere, 30, -5.0, 5.0),
    Problem("rosenbrock-10", rosenbrock, 10, -5.0, 10.0),
    Problem("rastrigin-10", rastrigin, 10, -5.12, 5.12),
)


def standard_study(
    seeds: int = 5,
    evaluations: int = 8000,
    method_names: tuple[str, ...] | None = None,
    problems: tuple[Problem, ...] = PROBLEMS,
) -> list[dict]:
    """Every method × function × seeds ``0..seeds-1`` at ``evaluations``, default options.

    One row per (function, method): ``function``, ``method``, ``mean`` and ``std`` (sample,
    ddof = 1; 0 for one seed) of the best J over the seeds, ``best`` and ``worst`` seed,
    ``evaluations`` (mean rows evaluated), ``seconds`` (mean wall seconds per run) and
    ``stopped_early`` (how many seeds the method itself stopped before the budget).
    """
    rows = []
    for problem in problems:
        lower, upper = problem.bounds()
        for method in method_names or methods():
            results = [
                minimize(
                    problem.objective,
                    lower,
                    upper,
                    method=method,
                    evaluations=evaluations,
                    seed=seed,
                )
                for seed in range(seeds)
            ]
            funs = [r.fun for r in results]
            rows.append(
                {
                    "function": problem.name,
                    "method": method,
                    "mean": statistics.fmean(funs),
                    "std": statistics.stdev(funs) if len(funs) > 1 else 0.0,
                    "best": min(funs),
                    "worst": max(funs),
                    "evaluations": statistics.fmean(r.evaluations for r in results),
                    "seconds": statistics.fmean(r.seconds for r in results),
                    "stopped_early": sum(r.stop_reason == "converged" for r in results),
                }
            )
    return rows


def markdown(rows: list[dict], seeds: int, evaluations: int) -> str:
    lines = [
        f"Best J over {seeds} seeds at a budget of {evaluations} evaluations "
        "(mean ± sample std; evaluations and seconds: mean per run).",
        "",
        "| function | method | best J (mean ± std) | best seed | worst seed | evaluations "
        "| seconds | stopped early |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['function']} | {r['method']} | {r['mean']:.3g} ± {r['std']:.2g} "
            f"| {r['best']:.3g} | {r['worst']:.3g} | {r['evaluations']:.0f} "
            f"| {r['seconds']:.2f} | {r['stopped_early']}/{seeds} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--evaluations", type=int, default=8000)
    parser.add_argument("--methods", nargs="*", default=None)
    args = parser.parse_args(argv)
    rows = standard_study(args.seeds, args.evaluations, tuple(args.methods or ()) or None)
    print(markdown(rows, args.seeds, args.evaluations))


if __name__ == "__main__":
    from .._cli import exit_program

    exit_program(main())
