"""Pretraining optimisers: one family behind one interface, knowing nothing about robots.

Each minimises a batched objective ``f(X [B, D]) -> J [B]`` (float64) inside a box
``[lower, upper]`` (``[D]``), with a budget of objective rows and one integer seed::

    from arnac_torch import optim
    result = optim.minimize(f, lower, upper, method="cmaes", evaluations=8000, seed=0)
    results = optim.minimize_many(f, lower, upper, method="acroa", evaluations=8000,
                                  seeds=[0, 1, 2])  # lockstep: one objective call per round

Methods (:func:`methods`): ``acroa`` (the paper's), ``cmaes`` (pycma), ``de`` (scipy),
``random`` (uniform, the floor), ``grad`` (Adam through a differentiable objective).

How the methods are set up, so that none is tuned more than another: every option's default is
the paper's (ACROA: ``reac_num=50``, SPEC §5) or the library's own (pycma's popsize and
termination criteria, scipy's DE strategy, mutation, recombination and tolerances, torch's
Adam), with three stated exceptions that follow one rule each for every problem: CMA-ES's
``sigma0`` is 0.3 of the span per coordinate and ``x0`` a uniform draw in the box; DE's and
random search's population is 50 rows (= ACROA's ``reac_num``) instead of scipy's 15·D; the
gradient method uses 8 starts and ``lr=0.05`` (as ``pretrain_gradient``). All start from
points drawn uniformly in the box (DE: a Latin hypercube, scipy's default kind), all are
given the same budget of objective rows, and every population is one batched call.

Common random numbers: with the same seed, ACROA's initial reactants, random search's first
population, the gradient method's starts and CMA-ES's ``x0`` are the same uniform draws
(``torch.rand`` from ``torch.Generator().manual_seed(seed)``), so methods compared at equal
seeds start from the same points. Offset the seeds per method if that is not wanted.
"""

from . import acroa, cmaes, de, gradient, random  # noqa: F401  (registers the methods)
from .base import (
    METHODS,
    History,
    Optimizer,
    Result,
    finite_penalty,
    methods,
    minimize,
    minimize_many,
    register,
)
from .options import OPTIONS, check_options

__all__ = [
    "METHODS",
    "OPTIONS",
    "History",
    "Optimizer",
    "Result",
    "check_options",
    "finite_penalty",
    "methods",
    "minimize",
    "minimize_many",
    "register",
]
