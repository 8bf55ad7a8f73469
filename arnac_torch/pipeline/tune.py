"""Gain tuning: every controller's gains found by the same optimiser at the same budget.

The paper compares ARNAC, whose initial network was optimised, with CTC and PD at hand-picked
gains. :func:`tune` gives every controller the same treatment: its gains (the fields of the
run's :class:`~arnac_torch.paper.Gains` its law reads, ``Entry.gains`` in the registry) are
searched by one optimiser of :mod:`arnac_torch.optim` at one budget, on the objective that
pretrained the network:

    J(gains) = mean over the samples of ‖ε‖²/2 on the *design model* (friction, no payload
    change, no disturbance) over the pretraining horizon, with the plant's torque limits
    applied, + ``torque_rms_weight`` · RMS τ (over the samples and joints, N m).

A candidate is a vector x of log-factors: gain = config value · exp(x), each entry in
[log low, log high] of ``tune.box`` (default ×[0.1, 10]); per-joint gains have one entry per
joint, X, k_σ and k_u one. A population of candidates is one batched rollout (the controllers
take a ``[B, n]`` population of gains). An adaptive law keeps its network fixed at its
deployed initial value (the random draws of nnbc, a method's pretrained networks), and J is the
mean over those networks; ``joint`` appends the initial network's parameters to the vector
(ARNAC's molecule extended, one network per candidate).

The default gains (x = 0) are evaluated first, as one row of every seed's budget: a tuning
never ends worse than the default (in J), when the box contains it.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import torch
from torch import Tensor

from .. import optim
from ..controllers import AdaptiveRBF, Controller, registry
from ..controllers.rbfnn import RBFNN
from ..names import GAINS as GAIN_NAMES
from ..names import PER_JOINT_GAINS, TUNE_BOX
from ..optim.base import check_budget
from ..paper import Gains
from ..sim.randomize import Risk, stack_specs
from ..sim.simulation import RolloutSpec, simulate
from .pretrain import PretrainProblem

#: Tuning runs use seeds seed + 2000 + i (pretraining uses seed + 1000 + i).
TUNE_SEED_OFFSET = 2000
#: A tuned entry within this relative distance (in log-factor) of a bound "sits on the edge".
EDGE_TOLERANCE = 0.01


@dataclass(frozen=True)
class GainSpace:
    """The tuned gains of one controller as a box of log-factors around their config values."""

    names: tuple[str, ...]
    sizes: tuple[int, ...]  # entries per gain: n for a per-joint gain, 1 for X, k_σ, k_u
    #: the run's gains as plain :class:`arnac_torch.paper.Gains` (a population of tensors goes
    #: in where the config's validated numbers could not)
    default: Gains
    factors: tuple[tuple[float, float], ...]  # (low, high) per gain

    @classmethod
    def of(cls, names, default, dof: int, box=None) -> GainSpace:
        box = box or {}
        names = tuple(names)
        default = Gains(**{name: getattr(default, name) for name in GAIN_NAMES})
        sizes = tuple(dof if n in PER_JOINT_GAINS else 1 for n in names)
        factors = tuple(tuple(box.get(n, TUNE_BOX)) for n in names)
        return cls(names, sizes, default, factors)

    @property
    def dimension(self) -> int:
        return sum(self.sizes)

    def bounds(self) -> tuple[Tensor, Tensor]:
        pairs = zip(self.factors, self.sizes, strict=True)
        logs = [math.log(f) for (lo, hi), s in pairs for f in (lo, hi) * s]
        logs = torch.tensor(logs, dtype=torch.float64)
        return logs[0::2], logs[1::2]

    def contains_default(self) -> bool:
        return all(lo <= 1.0 <= hi for lo, hi in self.factors)

    def defaults(self) -> Tensor:
        """The config's values, one entry per coordinate ``[D]``."""
        values = []
        for name, size in zip(self.names, self.sizes, strict=True):
            value = torch.as_tensor(getattr(self.default, name), dtype=torch.float64)
            values.append(value.expand(size) if value.dim() == 0 else value)
        return torch.cat(values)

    def values(self, x: Tensor) -> dict[str, Tensor]:
        """Log-factors ``x [..., D]`` -> the gains ``{name: [..., size]}`` (value · exp(x))."""
        scaled = self.defaults().to(x) * torch.exp(x)
        return dict(zip(self.names, scaled.split(self.sizes, -1), strict=True))

    def gains(self, x: Tensor):
        """The run's gains with the tuned ones replaced by a population ``[B, size]``, each its
        own tensor (not a view of one: a compiled while loop refuses inputs that alias)."""
        values = {name: value.clone() for name, value in self.values(x).items()}
        return dataclasses.replace(self.default, **values)

    def plain(self, x: Tensor) -> dict[str, float | list[float]]:
        """One point ``x [D]`` as config values: a list per joint, a number for X, k_σ, k_u."""
        out = {}
        for name, value in self.values(x).items():
            out[name] = value.tolist() if name in PER_JOINT_GAINS else float(value[0])
        return out

    def point(self, x: Tensor):
        """The run's gains at one point ``x [D]`` (tuples and floats, as a config holds them)."""
        plain = {k: tuple(v) if isinstance(v, list) else v for k, v in self.plain(x).items()}
        return dataclasses.replace(self.default, **plain)

    def on_edge(self, x: Tensor) -> dict[str, list[bool]]:
        """Per gain and entry: does ``x [D]`` sit on a bound of the box (the box decided)?"""
        lower, upper = self.bounds()
        span = upper - lower
        edge = ((x - lower).abs() <= EDGE_TOLERANCE * span) | (
            (upper - x).abs() <= EDGE_TOLERANCE * span
        )
        return {n: e.tolist() for n, e in zip(self.names, edge.split(self.sizes), strict=True)}


@dataclass(frozen=True)
class TuneProblem:
    """f(X [B, D]) -> J [B] for one controller's gains (and, with ``network``, its network)."""

    entry: registry.Entry
    space: GainSpace
    rollout: RolloutSpec  # the design model over the tuning horizon, with torque limits
    networks: RBFNN | None = None  # fixed initial networks, J averaged over them
    network: PretrainProblem | None = None  # joint: molecules of this problem follow the gains
    default_network: Tensor | None = None  # joint: the molecule of the default point
    torque_rms_weight: float = 0.0
    compile: bool | str = "auto"  # simulate's backend (config key sim.compile)
    #: robust tuning: K rollout specs (draws) in place of ``rollout``, J = ``risk`` over them
    draws: tuple[RolloutSpec, ...] = ()
    risk: Risk = field(default_factory=Risk)

    @property
    def dimension(self) -> int:
        extra = self.network.dimension if self.network is not None else 0
        return self.space.dimension + extra

    def bounds(self) -> tuple[Tensor, Tensor]:
        lower, upper = self.space.bounds()
        if self.network is not None:
            lo, hi = self.network.bounds()
            lower, upper = torch.cat((lower, lo.cpu())), torch.cat((upper, hi.cpu()))
        return lower, upper

    def default_point(self) -> Tensor | None:
        """x of the config's gains (and the deployed network), or None outside the box."""
        if not self.space.contains_default():
            return None
        x = torch.zeros(self.space.dimension, dtype=torch.float64)
        if self.network is not None:
            x = torch.cat((x, self.default_network.detach().double().cpu()))
        return x

    def controller(self, X: Tensor) -> tuple[Controller, int]:
        """The controller of a population of candidates ``X [B, D]`` and its batch size (its
        gains in the autograd graph of ``X`` when ``X`` requires grad)."""
        spec = self.rollout
        gains_x = X[:, : self.space.dimension].to(dtype=spec.dtype, device=spec.device)
        if self.network is not None:
            network = self.network.network(X[:, self.space.dimension :].to(spec.device))
            repeats = 1
        elif self.networks is not None:
            repeats = self.networks.population or 1
            vectors = self.networks.to_vector().detach().reshape(repeats, -1)
            network = RBFNN.from_vector(
                vectors.repeat(X.shape[0], 1),
                self.networks.inputs,
                self.networks.hidden,
                self.networks.outputs,
                width_floor=self.networks.width_floor,
            )
            gains_x = gains_x.repeat_interleave(repeats, 0)
        else:
            network, repeats = None, 1
        if network is not None:  # b, Z, Ŵ(0) are fixed here: no gradient towards them
            network.requires_grad_(False)
        gains = self.space.gains(gains_x)
        built = self.entry.build(gains, spec.robot, network)
        if X.requires_grad:  # the eq. 22 update in the graph too: the gradient sees Λ act on Ŵ
            for module in built.modules():
                if isinstance(module, AdaptiveRBF):
                    module.differentiable = True
        return built.to(dtype=spec.dtype, device=spec.device), X.shape[0] * repeats

    def __call__(self, X: Tensor) -> Tensor:
        """J ``[B]``; differentiable (back-propagation through the rollout) when ``X``
        requires grad (the ``grad`` method), otherwise evaluated without a graph."""
        if X.dim() != 2 or X.shape[1] != self.dimension:
            raise ValueError(f"candidates must be [B, {self.dimension}], got {tuple(X.shape)}")
        gradient = X.requires_grad and torch.is_grad_enabled()
        if gradient and self.network is not None:
            raise ValueError("tune.joint with the grad method is not supported")
        X = X if gradient else X.detach()
        # the K draws as one rollout where the plant allows: the candidates tiled K times
        block = X.shape[0] * self.robots_per_candidate
        spec = stack_specs(self.draws, block) if self.draws else None
        controller, batch = self.controller(X if spec is None else X.repeat(len(self.draws), 1))
        record = self.torque_rms_weight > 0
        with torch.enable_grad() if gradient else torch.no_grad():
            scores = []
            for rollout in (spec,) if spec is not None else self.draws or (self.rollout,):
                run = simulate(controller, rollout, batch=batch, record=record,
                               compile=self.compile)  # fmt: skip
                J = run.objective
                if record:
                    J = J + self.torque_rms_weight * run.tau.square().mean((-2, -1)).sqrt()
                # per draw and candidate: the mean over a candidate's networks
                scores.extend(J.reshape(-1, X.shape[0], self.robots_per_candidate).mean(2))
            J = self.risk(torch.stack(scores)) if self.draws else scores[0]
        return J.double() if gradient else J.double().cpu()

    @property
    def robots_per_candidate(self) -> int:
        """Robots one candidate runs: each of the fixed networks under its gains (``networks``'
        population), else one."""
        if self.network is not None or self.networks is None:  # as controller() reads them
            return 1
        return self.networks.population or 1


@dataclass
class TuneResult:
    """One tuning run (one seed): the best point, its J, and the default's J."""

    controller: str
    seed: int
    x: Tensor  # [D]
    objective: float
    default_objective: float | None  # J of the config's gains (None: outside the box)
    kept_default: bool  # no candidate beat the default
    evaluations: int  # rows of this seed's budget spent, the default's row included
    seconds: float
    history: dict[str, list[float]]


def tune(
    problem: TuneProblem,
    method: str,
    *,
    seeds,
    evaluations: int,
    callbacks=None,
    **options,
) -> list[TuneResult]:
    """Minimise ``problem`` with an :mod:`arnac_torch.optim` method, one run per seed, in
    lockstep (each round one batched rollout). The default point is evaluated once first and
    counts one row of every seed's ``evaluations``; the optimiser gets the rest."""
    budget = check_budget(evaluations)
    seeds = [int(s) for s in seeds]
    start = time.perf_counter()
    default = problem.default_point()
    default_J = None
    if default is not None:
        default_J = float(problem(default[None])[0])
        budget -= 1
    results = []
    if budget >= 1:
        lower, upper = problem.bounds()
        runs = optim.minimize_many(
            problem,
            lower,
            upper,
            method=method,
            evaluations=budget,
            seeds=seeds,
            callbacks=callbacks,
            **options,
        )
    else:
        runs = [None] * len(seeds)
    seconds = (time.perf_counter() - start) / len(seeds)
    spent = 0 if default is None else 1
    for seed, run in zip(seeds, runs, strict=True):
        x, J = (None, math.inf) if run is None else (run.x, run.fun)
        history = {"evaluations": [], "best": []}
        if run is not None:
            history = {"evaluations": list(run.history.evaluations), "best": list(run.history.best)}
        keep = default_J is not None and (x is None or not default_J > J)
        if keep:
            x, J = default, default_J
        if x is None:  # every candidate diverged and no default: report the box centre
            lower, upper = problem.bounds()
            x = 0.5 * (lower + upper)
        results.append(
            TuneResult(
                controller=problem.entry.name,
                seed=seed,
                x=x.detach().double().cpu(),
                objective=J,
                default_objective=default_J,
                kept_default=keep,
                evaluations=spent + (run.evaluations if run is not None else 0),
                seconds=seconds,
                history={
                    "evaluations": [spent + e for e in history["evaluations"]],
                    "best": [
                        min(b, default_J) if default_J is not None else b for b in history["best"]
                    ],
                },
            )
        )
    return results
