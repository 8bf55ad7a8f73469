"""Artificial Chemical Reaction Optimization Algorithm (ACROA), batched in PyTorch.

A generic box-constrained minimiser. Each iteration fills ``reac_num`` reaction slots; a slot is
monomolecular with probability 0.5 (decomposition or redox1, uniformly) and bimolecular otherwise
(synthesis, displacement or redox2, uniformly). Slots are grouped by reaction so every reaction
function runs once per iteration on a batch of reactants, and all products of an iteration are
clipped to the box and evaluated in a single objective call. The population is then replaced by
the ``reac_num`` lowest-objective molecules of population ∪ products (stable sort, population
first, so ties favour existing reactants).

Design choices where the spec was open:

* Masks (decomposition half-mask, redox2 crossover) are i.i.d. Bernoulli(0.5) per coordinate, so
  a decomposition may occasionally perturb no coordinate (its products then equal the reactant).
* The displacement coefficient is advanced by :func:`chaotic_map` at the start of every
  iteration, before its reactions: the first iteration uses ``chaotic_map(chaos_c0)``, not c0.
* The median is :func:`torch.median` (the lower of the two middle values for even ``reac_num``).
* A NaN objective value is treated as +inf; -inf is kept as returned.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator
from dataclasses import dataclass

import torch
from torch import Tensor

INIT_METHODS = ("uniform", "sobol")
# Reaction ids: 0-1 monomolecular, 2-4 bimolecular.
DECOMPOSITION, REDOX1, SYNTHESIS, DISPLACEMENT, REDOX2 = range(5)


@dataclass(frozen=True)
class AcroaResult:
    x: Tensor  # [D] best point found, inside the box
    fun: float  # objective value of x
    evaluations: int  # total objective rows evaluated
    iterations: int  # iterations completed
    history_best: list[float]  # best-so-far J after init and after each iteration
    history_median: list[float]  # median J of the kept population, same length
    population: Tensor  # [N, D] final reactants, sorted by objective
    population_objective: Tensor  # [N]


def uniform(shape: tuple[int, ...], low, high, generator: torch.Generator, like: Tensor) -> Tensor:
    """U(low, high) of ``shape``, drawn on CPU from ``generator`` then moved to ``like``'s device.

    ``low``/``high`` are floats or tensors broadcastable to ``shape`` (e.g. bounds ``[D]``).
    """
    # Drawing on CPU keeps results bit-identical for a seed regardless of the search device.
    u = torch.rand(shape, generator=generator, dtype=like.dtype).to(like.device)
    return low + (high - low) * u


def clip_to_box(x: Tensor, lower: Tensor, upper: Tensor) -> Tensor:
    """Clamp points ``x: [K, D]`` into the box ``[lower, upper]`` (each ``[D]``)."""
    return torch.clamp(x, lower, upper)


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
    fresh = uniform((k, d), lower, upper, generator, reactants)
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


def _evaluate(objective: Callable[[Tensor], Tensor], points: Tensor) -> Tensor:
    values = torch.as_tensor(objective(points)).detach()
    if values.shape != (points.shape[0],):
        raise ValueError(
            f"objective returned the wrong shape: expected shape [B] = [{points.shape[0]}], "
            f"got {list(values.shape)}"
        )
    values = values.to(device=points.device, dtype=points.dtype)
    # Diverged candidates may come back as NaN; +inf keeps them last in the stable sort.
    return torch.where(torch.isnan(values), torch.inf, values)


def _as_bounds(lower, upper) -> tuple[Tensor, Tensor]:
    lower = torch.as_tensor(lower, dtype=None if isinstance(lower, Tensor) else torch.float64)
    if not lower.is_floating_point():
        lower = lower.to(torch.float64)
    upper = torch.as_tensor(upper, dtype=lower.dtype, device=lower.device)
    if lower.ndim != 1 or lower.shape != upper.shape or lower.numel() == 0:
        raise ValueError(
            f"lower and upper must be non-empty 1-D tensors of the same shape [D], "
            f"got lower {list(lower.shape)} and upper {list(upper.shape)}"
        )
    if not (torch.isfinite(lower).all() and torch.isfinite(upper).all()):
        raise ValueError(f"lower and upper must be finite, got {lower.tolist()}, {upper.tolist()}")
    bad = torch.nonzero(lower >= upper).flatten()
    if bad.numel() > 0:
        i = int(bad[0])
        raise ValueError(
            f"lower must be < upper everywhere, but at index {i}: "
            f"lower={lower[i].item()} >= upper={upper[i].item()}"
        )
    return lower, upper


def _search(
    lower,
    upper,
    *,
    reac_num: int = 50,
    iterations: int = 100,
    generator: torch.Generator | None = None,
    callback: Callable[[dict], bool | None] | None = None,
    patience: int | None = None,
    init: str = "uniform",
    sigma: float = 0.1,
    chaos_c0: float = 0.7,
) -> Generator[Tensor, Tensor, AcroaResult]:
    """One ACROA run as a coroutine: it yields the points it needs evaluated ``[B, D]``, is sent
    their objective values ``[B]``, and returns the :class:`AcroaResult`."""
    lower, upper = _as_bounds(lower, upper)
    if reac_num < 2:
        raise ValueError(f"reac_num must be >= 2, got {reac_num}")
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    if init not in INIT_METHODS:
        raise ValueError(f"init must be one of {INIT_METHODS}, got {init!r}")
    if patience is not None and patience < 1:
        raise ValueError(f"patience must be >= 1 or None, got {patience}")
    if not 0.0 < chaos_c0 < 1.0:
        raise ValueError(f"chaos_c0 must be in (0, 1), got {chaos_c0}")
    if generator is None:
        # Seeded from the global RNG so torch.manual_seed still makes runs reproducible.
        generator = torch.Generator().manual_seed(int(torch.randint(0, 2**62, (1,))))
    elif generator.device.type != "cpu":
        raise ValueError(f"generator must be a CPU torch.Generator, got device {generator.device}")

    n, d = reac_num, lower.numel()
    span = upper - lower
    if init == "sobol":
        seed = int(torch.randint(0, 2**31 - 1, (1,), generator=generator))
        unit = torch.quasirandom.SobolEngine(d, scramble=True, seed=seed).draw(n, dtype=lower.dtype)
        reactants = lower + span * unit.to(lower.device)
    else:
        reactants = uniform((n, d), lower, upper, generator, lower)
    objective_values = yield reactants
    order = torch.argsort(objective_values, stable=True)
    reactants, objective_values = reactants[order], objective_values[order]
    evaluations, c, stall, done = n, chaos_c0, 0, 0
    history_best, history_median = [], []

    def record(iteration: int) -> bool:
        history_best.append(float(objective_values[0]))
        history_median.append(float(torch.median(objective_values)))
        status = {
            "iteration": iteration,
            "best_objective": history_best[-1],
            "median_objective": history_median[-1],
            "evaluations": evaluations,
            "best_x": reactants[0].clone(),
        }
        return callback is not None and bool(callback(status))

    stop = record(0)
    while not stop and done < iterations:
        c = chaotic_map(c)
        is_mono = torch.rand(n, generator=generator) < 0.5
        reaction = torch.where(
            is_mono,
            torch.randint(0, 2, (n,), generator=generator),
            2 + torch.randint(0, 3, (n,), generator=generator),
        )
        first = torch.randint(0, n, (n,), generator=generator)
        # Offset in [1, n) makes the second reactant uniform over the others, never the first.
        second = (first + torch.randint(1, n, (n,), generator=generator)) % n
        products = []
        for kind in range(5):
            slots = torch.nonzero(reaction == kind).flatten()
            if slots.numel() == 0:
                continue
            x = reactants[first[slots].to(lower.device)]
            y = reactants[second[slots].to(lower.device)]
            if kind == DECOMPOSITION:
                products.extend(decomposition(x, span, generator, sigma))
            elif kind == REDOX1:
                products.append(redox1(x, lower, upper, generator))
            elif kind == SYNTHESIS:
                products.append(synthesis(x, y, generator))
            elif kind == DISPLACEMENT:
                products.extend(displacement(x, y, c))
            else:
                products.extend(redox2(x, y, generator))
        products = clip_to_box(torch.cat(products), lower, upper)
        product_values = yield products
        evaluations += products.shape[0]
        done += 1

        previous_best = objective_values[0]
        pool = torch.cat([reactants, products])
        pool_values = torch.cat([objective_values, product_values])
        keep = torch.argsort(pool_values, stable=True)[:n]
        reactants, objective_values = pool[keep], pool_values[keep]
        stall = 0 if objective_values[0] < previous_best else stall + 1
        stop = record(done) or (patience is not None and stall >= patience)

    return AcroaResult(
        x=reactants[0].clone(),
        fun=float(objective_values[0]),
        evaluations=evaluations,
        iterations=done,
        history_best=history_best,
        history_median=history_median,
        population=reactants,
        population_objective=objective_values,
    )


def minimize(
    objective: Callable[[Tensor], Tensor],
    lower,
    upper,
    *,
    generator: torch.Generator | None = None,
    callback: Callable[[dict], bool | None] | None = None,
    **options,
) -> AcroaResult:
    """Minimise ``objective(X: [B, D]) -> [B]`` over the box ``[lower, upper]`` with ACROA.

    Options: ``reac_num=50``, ``iterations=100``, ``patience=None``, ``init="uniform"``
    (or ``"sobol"``), ``sigma=0.1``, ``chaos_c0=0.7``. ``callback(status)`` receives
    ``{"iteration", "best_objective", "median_objective", "evaluations", "best_x"}`` after the
    initial evaluation (iteration 0) and after every iteration; returning a truthy value stops
    early. ``patience`` stops after that many consecutive iterations without a strict
    improvement of the best objective.
    """
    (result,) = minimize_many(
        objective, lower, upper, generators=[generator], callbacks=[callback], **options
    )
    return result


def minimize_many(
    objective: Callable[[Tensor], Tensor],
    lower,
    upper,
    *,
    generators: list[torch.Generator | None],
    callbacks: list[Callable[[dict], bool | None] | None] | None = None,
    **options,
) -> list[AcroaResult]:
    """Independent ACROA runs, one per generator, advanced in lockstep.

    Each round, the points every live run asks for are concatenated into ONE objective call, so
    several seeds cost little more than one when the objective is overhead-bound (a batched
    rollout is). Each run sees exactly the values of its own rows; with an objective whose rows
    are independent, every run is the run :func:`minimize` would make with that generator.
    """
    callbacks = callbacks or [None] * len(generators)
    if len(callbacks) != len(generators):
        raise ValueError(f"got {len(generators)} generators but {len(callbacks)} callbacks")
    runs = [
        _search(lower, upper, generator=g, callback=cb, **options)
        for g, cb in zip(generators, callbacks, strict=True)
    ]
    requests = {i: next(run) for i, run in enumerate(runs)}
    results: list[AcroaResult | None] = [None] * len(runs)
    while requests:
        live = list(requests)
        points = torch.cat([requests[i] for i in live])
        values = _evaluate(objective, points).split([requests[i].shape[0] for i in live])
        for i, value in zip(live, values, strict=True):
            try:
                requests[i] = runs[i].send(value)
            except StopIteration as finished:
                results[i] = finished.value
                del requests[i]
    return results
