"""Artificial Chemical Reaction Optimization Algorithm (ACROA, the paper's optimiser), ask/tell.

A box-constrained minimiser (SPEC §5). The first ``ask()`` is the ``reac_num`` initial reactants;
every later one is all products of one iteration. Each iteration fills ``reac_num`` reaction
slots; a slot is monomolecular with probability 0.5 (decomposition or redox1, uniformly) and
bimolecular otherwise (synthesis, displacement or redox2, uniformly). Slots are grouped by
reaction so every reaction function runs once per iteration on a batch of reactants, and all
products of an iteration are clipped to the box and evaluated in a single objective call
(50..100 rows at ``reac_num=50``: one or two products per slot). ``tell()`` replaces the
population by the ``reac_num`` lowest-objective molecules of population ∪ products (stable sort,
population first, so ties favour existing reactants).

Design choices where the spec was open:

* Masks (decomposition half-mask, redox2 crossover) are i.i.d. Bernoulli(0.5) per coordinate, so
  a decomposition may occasionally perturb no coordinate (its products then equal the reactant).
* The displacement coefficient is advanced by :func:`chaotic_map` at the start of every
  iteration, before its reactions: the first iteration uses ``chaotic_map(chaos_c0)``, not c0.
* Non-finite objective values (NaN, ±inf: a diverged candidate) are +inf, as for every method
  (:func:`~arnac_torch.optim.base.clean`): they rank last in the stable sort.

Options (:data:`~arnac_torch.optim.options.OPTIONS`; defaults = the paper and SPEC §5):
``reac_num=50``, ``init="uniform"`` (or ``"sobol"``), ``sigma=0.1``, ``chaos_c0=0.7``,
``patience=None`` (stop after that many iterations without a strict improvement of the best),
``iterations=None``. Without ``iterations`` the evaluation budget alone ends a run (the last
population may overshoot it by less than its size); with it, the run also stops after that many
iterations (the paper: 100).

The random stream is ``torch.Generator().manual_seed(seed)`` (drawn on the CPU, so a seed gives
the same run on every device), and the whole search state is plain tensors, numbers and that
generator: an :class:`ACROA` pickles mid-run and continues bit-identically
(:meth:`~arnac_torch.optim.base.Optimizer.dump`).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .base import Optimizer, register
from .sampling import in_box, uniform

# Reaction ids: 0-1 monomolecular, 2-4 bimolecular.
DECOMPOSITION, REDOX1, SYNTHESIS, DISPLACEMENT, REDOX2 = range(5)


def chaotic_map(c: float) -> float:
    """One step of the sinusoidal chaotic map c <- 2.3 c^2 sin(pi c); stays in (0, 1) from 0.7."""
    return 2.3 * c * c * math.sin(math.pi * c)


def decomposition(
    reactants: Tensor, span: Tensor, generator: torch.Generator, sigma: float = 0.1
) -> tuple[Tensor, Tensor]:
    """x -> x1 + x2: mirrored perturbation of a random half of the coordinates.

    reactants: [K, D], span: [D]; returns two products, each [K, D] (not clipped).
    """
    mask = uniform(reactants.shape, 0.0, 1.0, generator, reactants) < 0.5
    delta = sigma * span * uniform(reactants.shape, -1.0, 1.0, generator, reactants)
    step = mask * delta
    return reactants + step, reactants - step


def redox1(reactants: Tensor, lower: Tensor, upper: Tensor, generator: torch.Generator) -> Tensor:
    """x -> x': one random coordinate per reactant is re-drawn uniformly in its bounds.

    reactants: [K, D], lower/upper: [D]; returns one product [K, D].
    """
    k, d = reactants.shape
    index = torch.randint(0, d, (k,), generator=generator).to(reactants.device)
    fresh = in_box(k, lower, upper, generator)
    reset = torch.nn.functional.one_hot(index, d).bool()
    return torch.where(reset, fresh, reactants)


def synthesis(x: Tensor, y: Tensor, generator: torch.Generator) -> Tensor:
    """x + y -> z = x + lam * (y - x), lam ~ U(-0.25, 1.25) per coordinate.

    x, y: [K, D]; returns one product [K, D] (not clipped: lam may extrapolate past the segment).
    """
    lam = uniform(x.shape, -0.25, 1.25, generator, x)
    return x + lam * (y - x)


def displacement(x: Tensor, y: Tensor, c: float) -> tuple[Tensor, Tensor]:
    """x + y -> x', y': convex exchange with chaotic coefficient ``c``.

    x, y: [K, D]; returns x' = c x + (1 - c) y and y' = c y + (1 - c) x, each [K, D].
    """
    return c * x + (1.0 - c) * y, c * y + (1.0 - c) * x


def redox2(x: Tensor, y: Tensor, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """x + y -> x', y': electron exchange as a uniform crossover with a Bernoulli(0.5) mask.

    x, y: [K, D]; returns two products, each [K, D].
    """
    mask = uniform(x.shape, 0.0, 1.0, generator, x) < 0.5
    return torch.where(mask, y, x), torch.where(mask, x, y)


@register
class ACROA(Optimizer):
    name = "acroa"

    def __init__(self, lower, upper, *, seed: int, budget: int, **options):
        super().__init__(lower, upper, seed=seed, budget=budget, **options)
        o = self.options
        self.reac_num = int(o["reac_num"])
        self.sigma, self.init = float(o["sigma"]), o["init"]
        self.patience = None if o["patience"] is None else int(o["patience"])
        self.iterations = None if o["iterations"] is None else int(o["iterations"])
        self.generator = torch.Generator().manual_seed(self.seed)
        self.c = float(o["chaos_c0"])  # the displacement coefficient
        self.reactants: Tensor | None = None  # [N, D], sorted by objective
        self.objective: Tensor | None = None  # [N]
        self.completed = 0  # iterations told
        self.stall = 0  # iterations since the best last improved strictly

    def _ask(self) -> Tensor:
        return self._initial() if self.reactants is None else self._react()

    def _tell(self, X: Tensor, J: Tensor, grad: Tensor | None) -> None:
        if self.reactants is None:
            order = torch.argsort(J, stable=True)
            self.reactants, self.objective = X[order], J[order]
            return
        previous_best = self.objective[0]
        pool = torch.cat([self.reactants, X])
        pool_values = torch.cat([self.objective, J])
        keep = torch.argsort(pool_values, stable=True)[: self.reac_num]
        self.reactants, self.objective = pool[keep], pool_values[keep]
        self.completed += 1
        self.stall = 0 if self.objective[0] < previous_best else self.stall + 1

    @property
    def done(self) -> bool:
        return (self.iterations is not None and self.completed >= self.iterations) or (
            self.patience is not None and self.stall >= self.patience
        )

    def _initial(self) -> Tensor:
        n, lower, upper = self.reac_num, self.lower, self.upper
        if self.init == "sobol":
            seed = int(torch.randint(0, 2**31 - 1, (1,), generator=self.generator))
            engine = torch.quasirandom.SobolEngine(self.dimension, scramble=True, seed=seed)
            return lower + (upper - lower) * engine.draw(n, dtype=lower.dtype).to(lower.device)
        return in_box(n, lower, upper, self.generator)

    def _react(self) -> Tensor:
        """All products of one iteration ``[P, D]``, clipped to the box."""
        n, g, lower, upper = self.reac_num, self.generator, self.lower, self.upper
        self.c = chaotic_map(self.c)
        is_mono = torch.rand(n, generator=g) < 0.5
        reaction = torch.where(
            is_mono,
            torch.randint(0, 2, (n,), generator=g),
            2 + torch.randint(0, 3, (n,), generator=g),
        )
        first = torch.randint(0, n, (n,), generator=g)
        # Offset in [1, n) makes the second reactant uniform over the others, never the first.
        second = (first + torch.randint(1, n, (n,), generator=g)) % n
        products = []
        for kind in range(5):
            slots = torch.nonzero(reaction == kind).flatten()
            if slots.numel() == 0:
                continue
            x = self.reactants[first[slots].to(lower.device)]
            y = self.reactants[second[slots].to(lower.device)]
            if kind == DECOMPOSITION:
                products.extend(decomposition(x, upper - lower, g, self.sigma))
            elif kind == REDOX1:
                products.append(redox1(x, lower, upper, g))
            elif kind == SYNTHESIS:
                products.append(synthesis(x, y, g))
            elif kind == DISPLACEMENT:
                products.extend(displacement(x, y, self.c))
            else:
                products.extend(redox2(x, y, g))
        return torch.clamp(torch.cat(products), lower, upper)
