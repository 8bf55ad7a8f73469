"""Finding the RBFNN's initial parameters (b, Z, Ŵ(0)) before deployment (paper §3.3).

A *molecule* is the parameter vector [b, vec(Z), vec(W)] (D = r(1 + 5n + n): 130 for the paper's
two joints and r = 10).
Its objective (SPEC §4) is one closed-loop run of the adaptive law (eqs. 20 + 22) started from
that network on the *design model* — the plant with friction but without the mass change and the
disturbance, which the designer cannot know in advance — over the pretraining horizon:
J = mean over samples of ‖ε‖²/2. A whole batch of molecules is one batched rollout, and a
diverging molecule gets J = +inf without touching the others.

Two optimisers use the same objective: ACROA (:func:`pretrain_acroa`, the paper's method) and
Adam with back-propagation through the rollout (:func:`pretrain_gradient`, the baseline).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from . import acroa
from .controllers import AdaptiveRBF
from .controllers.base import Gain
from .rbfnn import RBFNN, WIDTH_FLOOR
from .scenario import Scenario
from .simulation import RolloutSpec, simulate


@dataclass(frozen=True)
class AdaptiveGains:
    """The eq. 36 parameters shared by `nnbc`, `arnac` and `grad`."""

    lam: Gain = (10.0, 5.0)
    k: Gain = (55.0, 40.0)
    adaptation_rate: float = 20.0
    k_sigma: float = 0.5
    k_u: float = 0.5

    def controller(self, rbf: RBFNN, differentiable: bool = False) -> AdaptiveRBF:
        return AdaptiveRBF(
            rbf,
            lam=self.lam,
            k=self.k,
            adaptation_rate=self.adaptation_rate,
            k_sigma=self.k_sigma,
            k_u=self.k_u,
            differentiable=differentiable,
        )


@dataclass(frozen=True)
class PretrainProblem:
    """Everything a molecule's objective depends on: the design-model rollout and the box.

    ``rollout`` is the closed loop the molecules are scored on — the robot, the *design*
    scenario (friction, no payload change, no disturbance), the trajectory, the pretraining
    horizon as ``T``, the integrator and q(0).
    """

    rollout: RolloutSpec = field(
        default_factory=lambda: RolloutSpec(scenario=Scenario.design_model(), T=3.0)
    )
    gains: AdaptiveGains = field(default_factory=AdaptiveGains)
    hidden: int = 10
    width_floor: float = WIDTH_FLOOR
    width_range: tuple[float, float] = (-10.0, 10.0)
    centre_range: tuple[float, float] = (-1.0, 1.0)
    weight_range: tuple[float, float] = (-5.0, 5.0)

    @property
    def outputs(self) -> int:
        return self.rollout.robot.dof

    @property
    def inputs(self) -> int:
        return 5 * self.outputs  # ϑ of eq. 13

    @property
    def dtype(self) -> torch.dtype:
        return self.rollout.dtype

    @property
    def device(self):
        return self.rollout.device

    @property
    def dimension(self) -> int:
        return RBFNN.vector_size(self.inputs, self.hidden, self.outputs)

    def bounds(self) -> tuple[Tensor, Tensor]:
        lower, upper = RBFNN.bounds(
            self.inputs,
            self.hidden,
            self.outputs,
            width=self.width_range,
            centre=self.centre_range,
            weight=self.weight_range,
            dtype=self.dtype,
        )
        return lower.to(self.device), upper.to(self.device)

    def sample(self, count: int, generator: torch.Generator) -> Tensor:
        """``count`` molecules ``[count, D]`` uniform in the box (drawn on the CPU generator)."""
        lower, upper = self.bounds()
        u = torch.rand(count, lower.numel(), generator=generator, dtype=lower.dtype)
        return lower + u.to(lower.device) * (upper - lower)

    def network(self, molecules: Tensor) -> RBFNN:
        """Molecules ``[D]`` or ``[B, D]`` as an RBFNN (a population for ``[B, D]``)."""
        return RBFNN.from_vector(
            molecules.to(self.dtype),
            self.inputs,
            self.hidden,
            self.outputs,
            width_floor=self.width_floor,
        )

    def rollout_objective(self, rbf: RBFNN, differentiable: bool = False) -> Tensor:
        """J ``[B]`` of a population network, one batched rollout."""
        controller = self.gains.controller(rbf, differentiable)
        run = simulate(controller, self.rollout, batch=rbf.population, record=False)
        return run.objective

    def __call__(self, molecules: Tensor) -> Tensor:
        """The batched objective f(X [B, D]) -> J [B] the optimisers minimise.

        Differentiable (back-propagation through the rollout, adaptive law included) when
        ``molecules`` requires grad; otherwise evaluated without an autograd graph.
        """
        if molecules.dim() != 2 or molecules.shape[1] != self.dimension:
            raise ValueError(
                f"molecules must be [B, {self.dimension}], got {tuple(molecules.shape)}"
            )
        if molecules.requires_grad and torch.is_grad_enabled():
            return self.rollout_objective(self.network(molecules), differentiable=True)
        with torch.no_grad():
            return self.rollout_objective(self.network(molecules))


@dataclass
class PretrainResult:
    """Best molecule of a pretraining method, with its cost (SPEC §6 side-by-side report)."""

    method: str
    x: Tensor  # [D]
    objective: float
    evaluations: int
    seconds: float
    history: list[float]  # best J so far, per ACROA iteration / per gradient step

    def network(self, problem: PretrainProblem) -> RBFNN:
        return problem.network(self.x)


Callback = Callable[[int, dict], object]  # (run index, optimiser status) -> stop?


def _generators(seeds) -> list[torch.Generator]:
    seeds = list(seeds)
    if not seeds:
        raise ValueError("need at least one seed")
    return [torch.Generator().manual_seed(int(s)) for s in seeds]


def pretrain_acroa(
    problem: PretrainProblem,
    *,
    seeds=(0,),
    reac_num: int = 50,
    iterations: int = 100,
    callback: Callback | None = None,
    **options,
) -> list[PretrainResult]:
    """ARNAC's pretraining: ACROA over the paper's box (ReacNum = 50, 100 iterations).

    One independent run per seed; the runs advance in lockstep so that each round's products of
    all runs are one batched rollout (:func:`arnac_torch.acroa.minimize_many`). ``seconds`` is
    the wall time of all runs together, shared equally among them.
    """
    lower, upper = problem.bounds()
    generators = _generators(seeds)
    callbacks = [
        None if callback is None else (lambda status, i=i: callback(i, status))
        for i in range(len(generators))
    ]
    start = time.perf_counter()
    results = acroa.minimize_many(
        problem,
        lower,
        upper,
        generators=generators,
        callbacks=callbacks,
        reac_num=reac_num,
        iterations=iterations,
        **options,
    )
    seconds = (time.perf_counter() - start) / len(results)
    return [
        PretrainResult(
            method="acroa",
            x=r.x,
            objective=r.fun,
            evaluations=r.evaluations,
            seconds=seconds,
            history=list(r.history_best),
        )
        for r in results
    ]


def pretrain_gradient(
    problem: PretrainProblem,
    *,
    seeds=(0,),
    starts: int = 8,
    steps: int = 50,
    lr: float = 0.05,
    callback: Callback | None = None,
) -> list[PretrainResult]:
    """The baseline the paper lacks: Adam on J by back-propagation through the rollout.

    Per seed, ``starts`` molecules are drawn uniformly in the box like ACROA's initial
    reactants. All starts of all seeds are one population network: J.sum() separates into
    independent per-start gradients and Adam's moments are element-wise, so each start has its
    own optimiser state (a shared step count and learning rate aside). After each step the
    parameters are projected back onto the box. The adaptive law stays inside the graph
    (``AdaptiveRBF(differentiable=True)``): the gradient accounts for how Ŵ(0) shapes the whole
    adaptation. sgn has zero derivative almost everywhere; that is the law's true gradient and
    it is kept. A run's result is the best *evaluated* molecule among its starts.
    """
    if starts < 1 or steps < 1:
        raise ValueError(f"starts and steps must be >= 1, got starts={starts}, steps={steps}")
    if not lr > 0:
        raise ValueError(f"lr must be > 0, got {lr}")
    generators = _generators(seeds)
    runs = len(generators)
    lower, upper = problem.bounds()
    net = problem.network(torch.cat([problem.sample(starts, g) for g in generators]))
    lo_parts = RBFNN.split_vector(lower, problem.inputs, problem.hidden, problem.outputs)
    hi_parts = RBFNN.split_vector(upper, problem.inputs, problem.hidden, problem.outputs)
    params = (net.widths, net.centres, net.weights)
    optimiser = torch.optim.Adam(params, lr=lr)

    best_j = [math.inf] * runs
    best_x = [net.to_vector()[i * starts].detach().clone() for i in range(runs)]
    histories: list[list[float]] = [[] for _ in range(runs)]
    start = time.perf_counter()
    for step in range(1, steps + 1):
        optimiser.zero_grad(set_to_none=True)
        objective = problem.rollout_objective(net, differentiable=True)
        finite = torch.isfinite(objective)
        if finite.any():
            objective[finite].sum().backward()
        for p in params:  # a diverged start has no usable gradient; it must not poison Adam
            if p.grad is not None:
                torch.nan_to_num_(p.grad, nan=0.0, posinf=0.0, neginf=0.0)
        values = objective.detach().view(runs, starts)
        vectors = net.to_vector().detach().view(runs, starts, -1)
        stop = False
        for r in range(runs):  # best of the parameters evaluated, before this step moves them
            i = int(torch.argmin(values[r]))
            if values[r, i] < best_j[r]:
                best_j[r], best_x[r] = float(values[r, i]), vectors[r, i].clone()
            histories[r].append(best_j[r])
            if callback is not None:
                status = {
                    "iteration": step,
                    "best_objective": best_j[r],
                    "median_objective": float(values[r].median()),
                    "evaluations": step * starts,
                }
                stop = bool(callback(r, status)) or stop
        optimiser.step()
        with torch.no_grad():
            for p, lo, hi in zip(params, lo_parts, hi_parts, strict=True):
                p.copy_(torch.maximum(torch.minimum(p, hi), lo))
        if stop:
            break
    seconds = (time.perf_counter() - start) / runs
    return [
        PretrainResult(
            method="grad",
            x=best_x[r],
            objective=best_j[r],
            evaluations=len(histories[r]) * starts,
            seconds=seconds,
            history=histories[r],
        )
        for r in range(runs)
    ]
