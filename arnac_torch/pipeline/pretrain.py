"""Finding the RBFNN's initial parameters (b, Z, Ŵ(0)) before deployment (paper §3.3).

A *molecule* is the parameter vector [b, vec(Z), vec(W)] (D = r(1 + 5n + n): 130 for the paper's
two joints and r = 10).
Its objective (SPEC §4) is one closed-loop run of the adaptive law (eqs. 20 + 22) started from
that network on the *design model* — the plant with friction but without the mass change and the
disturbance, which the designer cannot know in advance — over the pretraining horizon:
J = mean over samples of ‖ε‖²/2. A whole batch of molecules is one batched rollout, and a
diverging molecule gets J = +inf without touching the others.

Every optimiser of :mod:`arnac_torch.optim` minimises the same objective (:func:`pretrain`):
ACROA (the paper's method), CMA-ES, differential evolution, random search, and Adam with
back-propagation through the rollout (the baseline the paper lacks).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from .. import optim, paper
from ..controllers import AdaptiveRBF
from ..controllers.rbfnn import RBFNN
from ..optim.sampling import in_box
from ..paper import Gains
from ..sim.randomize import Risk, stack_specs
from ..sim.scenario import Scenario
from ..sim.simulation import RolloutSpec, simulate


@dataclass(frozen=True)
class PretrainProblem:
    """Everything a molecule's objective depends on: the design-model rollout and the box.

    ``rollout`` is the closed loop the molecules are scored on — the robot, the *design*
    scenario (friction, no payload change, no disturbance), the trajectory, the pretraining
    horizon as ``T``, the integrator and q(0).
    """

    rollout: RolloutSpec = field(
        default_factory=lambda: RolloutSpec(
            scenario=Scenario.design_model(), T=paper.PRETRAIN_HORIZON
        )
    )
    #: Λ, K, X, k_σ, k_u of the adaptive law (the other fields of :class:`Gains` are unused)
    gains: Gains = paper.GAINS
    hidden: int = paper.HIDDEN
    width_floor: float = paper.WIDTH_FLOOR
    width_range: tuple[float, float] = paper.WIDTH_RANGE
    centre_range: tuple[float, float] = paper.CENTRE_RANGE
    weight_range: tuple[float, float] = paper.WEIGHT_RANGE
    #: the rollouts' backend (:func:`~arnac_torch.sim.simulation.simulate`'s ``compile``)
    compile: bool | str = "auto"
    #: robust pretraining: K rollout specs (draws of ``scenario.randomize``) in place of
    #: ``rollout``, J = ``risk`` over them; empty: the nominal design model alone
    draws: tuple[RolloutSpec, ...] = ()
    risk: Risk = field(default_factory=Risk)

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
        return in_box(count, *self.bounds(), generator)

    def network(self, molecules: Tensor) -> RBFNN:
        """Molecules ``[D]`` or ``[B, D]`` as an RBFNN (a population for ``[B, D]``)."""
        return RBFNN.from_vector(
            molecules.to(self.dtype),
            self.inputs,
            self.hidden,
            self.outputs,
            width_floor=self.width_floor,
        )

    def rollout_objective(
        self, rbf: RBFNN, differentiable: bool = False, spec: RolloutSpec | None = None
    ) -> Tensor:
        """J ``[B]`` of a population network: on ``spec`` (one rollout), else :meth:`scored`."""
        controller = AdaptiveRBF.from_gains(self.gains, rbf, differentiable=differentiable)
        return self.scored(controller, rbf.population, spec)

    def scored(self, controller, batch: int, spec: RolloutSpec | None = None) -> Tensor:
        """J ``[B]`` of ``controller``: on ``spec`` where given (a batch of draws: J of each
        robot, unreduced), else on ``rollout``, or ``risk`` over the draws' J one draw after
        another."""
        specs = (spec,) if spec is not None else self.draws or (self.rollout,)
        runs = [
            simulate(controller, s, batch=batch, record=False, compile=self.compile).objective
            for s in specs
        ]
        return self.risk(torch.stack(runs)) if self.draws and spec is None else runs[0]

    def draw_batch(self, block: int) -> RolloutSpec | None:
        """The K draws as one rollout of K blocks of ``block`` robots
        (:func:`~arnac_torch.sim.randomize.stack_specs`), or None (no draws, or a plant whose
        draws run one after another)."""
        return stack_specs(self.draws, block) if self.draws else None

    def __call__(self, molecules: Tensor) -> Tensor:
        """The batched objective f(X [B, D]) -> J [B] the optimisers minimise.

        Differentiable (back-propagation through the rollout, adaptive law included) when
        ``molecules`` requires grad; otherwise evaluated without an autograd graph. With
        draws, the population is scored on all K of them in one rollout of K·B robots where
        the plant allows (:meth:`draw_batch`)."""
        if molecules.dim() != 2 or molecules.shape[1] != self.dimension:
            raise ValueError(
                f"molecules must be [B, {self.dimension}], got {tuple(molecules.shape)}"
            )
        spec = self.draw_batch(molecules.shape[0])
        tiled = molecules if spec is None else molecules.repeat(len(self.draws), 1)
        if molecules.requires_grad and torch.is_grad_enabled():
            J = differentiable_objective(self, tiled, spec)
        else:
            with torch.no_grad():
                J = self.rollout_objective(self.network(tiled), spec=spec)
        return J if spec is None else self.risk(J.reshape(len(self.draws), -1))


class _Rollout(nn.Module):
    """The objective as a module, so that :func:`torch.func.functional_call` can put the
    molecules' own tensors in place of the network's parameters (gradients reach them)."""

    def __init__(self, problem: PretrainProblem, rbf: RBFNN, spec: RolloutSpec | None) -> None:
        super().__init__()
        self.problem, self.spec = problem, spec
        self.controller = AdaptiveRBF.from_gains(problem.gains, rbf, differentiable=True)

    def forward(self) -> Tensor:
        return self.problem.scored(self.controller, self.controller.rbf.population, self.spec)


def differentiable_objective(
    problem: PretrainProblem, molecules: Tensor, spec: RolloutSpec | None = None
) -> Tensor:
    """J ``[B]`` with autograd back to ``molecules [B, D]`` (through the adaptive law too);
    ``spec`` as in :meth:`PretrainProblem.scored`."""
    rbf = problem.network(molecules.detach())
    widths, centres, weights = RBFNN.split_vector(
        molecules.to(problem.dtype), problem.inputs, problem.hidden, problem.outputs
    )
    params = {
        "controller.rbf.widths": widths,
        "controller.rbf.centres": centres,
        "controller.rbf.weights": weights,
    }
    return torch.func.functional_call(_Rollout(problem, rbf, spec), params, ())


@dataclass
class PretrainResult:
    """Best molecule of one optimiser run, with its cost and its convergence history."""

    method: str
    seed: int
    x: Tensor  # [D]
    objective: float
    evaluations: int
    seconds: float  # wall seconds of the run (lockstep runs share theirs equally)
    history: dict[str, list[float]]  # "evaluations", "best", "seconds": one entry per population
    backward_passes: int = 0

    def network(self, problem: PretrainProblem) -> RBFNN:
        return problem.network(self.x)


def pretrain(
    problem: PretrainProblem,
    method: str,
    *,
    seeds,
    evaluations: int,
    callbacks=None,
    **options,
) -> list[PretrainResult]:
    """Minimise J over the box with an :mod:`arnac_torch.optim` method, one run per seed.

    The runs advance in lockstep: each round, the populations of all seeds are one batched
    rollout. ``evaluations`` is the budget per seed in objective rows (a forward + backward
    pass over S gradient starts counts S). ``callbacks``: one per seed (or None), called with
    the optimiser's status dict after every population.
    """
    lower, upper = problem.bounds()
    seeds = [int(s) for s in seeds]
    results = optim.minimize_many(
        problem,
        lower,
        upper,
        method=method,
        evaluations=evaluations,
        seeds=seeds,
        callbacks=callbacks,
        **options,
    )
    return [
        PretrainResult(
            method=method,
            seed=r.seed,
            x=r.x,
            objective=r.fun,
            evaluations=r.evaluations,
            seconds=r.seconds / len(results),
            history={
                "evaluations": list(r.history.evaluations),
                "best": list(r.history.best),
                "seconds": list(r.history.seconds),
            },
            backward_passes=r.backward_passes,
        )
        for r in results
    ]
