"""The safety layer of an exported ``step``: the rules between a learned law and the motors.

:class:`SafeStep` wraps the law's one control period (:class:`~arnac_torch.deploy.export.
StepFunction`, the controller's own ``step``) in tensor code with no data-dependent branch
(``torch.where`` only), so the very same graph is exported and runs in Python and in C++.
Per robot of the batch, in this order (the projection of rule 4 is applied to the incoming Ŵ
before the law runs, and to Ŵ_next after):

1. **bad input → fallback** (bit 2). The inputs are bad if any of q, q̇, q_d, q̇_d, q̈_d or Ŵ
   holds a NaN or ±inf, or some |q̇_i| exceeds its velocity bound; the law's output is bad if
   τ or Ŵ_next is not finite. Then τ is the fallback law
   ``τ = G(q̃) − D q̃̇`` (gravity compensation of the recorded model, no payload, plus joint
   damping) with q̃ = q where finite, else q_d where finite, else 0, and q̃̇ = q̇ clamped to
   ± the bound, NaN → 0; with no model carried, τ = 0. Ŵ is not updated: Ŵ_next = Ŵ, or
   Ŵ(0) when Ŵ itself is not finite (a state that can never recover is replaced by the reset).
2. **joint-range reflex** (bit 8), on joints whose URDF declares positions: outside [lo, hi],
   τ_i += K_r (bound_i − q_i) − D_i q̇_i⁺, where q̇_i⁺ is the velocity's outward part (zero
   once the joint moves back in): a spring-damper pushing back inside.
3. **torque clip** (bit 1): τ clamped to ± the torque limits (inf: none).
4. **weight bound** (bit 4): a Ŵ with ‖Ŵ‖_F > w_max is projected onto the ball (scaled by
   w_max / ‖Ŵ‖), both the Ŵ the law reads (so τ never comes from a runaway estimate) and the
   Ŵ_next it returns: the projection of adaptive control, which keeps Ŵ bounded and continuous,
   unlike a reset to Ŵ(0), which would throw away what the law learnt.

``status [B]`` (int32) ORs the bits; 0 means the law ran untouched, and then τ and Ŵ_next are
the law's own tensors, selected by ``where`` and clamped within bounds: bit-identical to the
package exported with ``--safety off`` (tested).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from ..robots import RobotModel

CLIPPED, FALLBACK, WEIGHT_BOUND, REFLEX = 1, 2, 4, 8
STATUS_BITS = {"clipped": CLIPPED, "fallback": FALLBACK, "weight_bound": WEIGHT_BOUND,
               "reflex": REFLEX}  # fmt: skip
#: The velocity bound where the URDF declares a joint's velocity limit: this many times it
#: (a reading beyond is a sensor fault, not motion); elsewhere DEFAULT_VELOCITY_BOUND rad/s.
VELOCITY_FACTOR = 5.0
DEFAULT_VELOCITY_BOUND = 50.0
#: The default ‖Ŵ‖ bound: this many times max(‖Ŵ(0)‖_F, 1) (adaptation over the paper's
#: 10-s runs grows ‖Ŵ‖ by well under this; measured in docs/guides/deploy-cpp.md).
WEIGHT_FACTOR = 100.0


@dataclass(frozen=True)
class SafetyRules:
    """The numbers of the safety layer, n per joint (inf: none); what the package's metadata
    records under ``safety``."""

    torque_limit: tuple[float, ...]
    velocity_bound: tuple[float, ...]
    position_lower: tuple[float, ...]
    position_upper: tuple[float, ...]
    damping: tuple[float, ...]  # D of the fallback and of the reflex, N·m·s/rad
    reflex_stiffness: tuple[float, ...]  # K_r, N·m/rad
    weight_bound: float  # ‖Ŵ‖_F bound (inf: none)
    gravity_model: bool  # whether the fallback has a model to compensate gravity with

    def as_dict(self) -> dict:
        def plain(values):
            if isinstance(values, tuple):
                return [None if math.isinf(v) else v for v in values]
            return None if math.isinf(values) else values

        return {k: plain(v) if not isinstance(v, bool) else v for k, v in asdict(self).items()}


def default_rules(
    robot: RobotModel | None,
    dof: int,
    *,
    torque_limit: Sequence[float] | None,
    stiffness: Sequence[float],
    damping: Sequence[float],
    initial_weights: Tensor,
    weight_bound: float | None = None,
) -> SafetyRules:
    """The rules for ``robot`` (None: a controller object without its robot: no positions, no
    velocity limits, no gravity model) with the law's own linear feedback as the reflex's
    stiffness and the fallback's damping."""
    inf = (math.inf,) * dof
    lower = upper = inf
    velocity = (DEFAULT_VELOCITY_BOUND,) * dof
    if robot is not None:
        limits = robot.joint_limits.detach().double().cpu()
        lower, upper = tuple(limits[:, 0].tolist()), tuple(limits[:, 1].tolist())
        vmax = getattr(robot, "velocity_limits", None)
        if vmax is not None:
            velocity = tuple(
                VELOCITY_FACTOR * v if math.isfinite(v) and v > 0 else DEFAULT_VELOCITY_BOUND
                for v in vmax.detach().double().cpu().tolist()
            )
    if weight_bound is None:
        if initial_weights.numel():
            largest = float(initial_weights.double().flatten(1).norm(dim=-1).max())
            weight_bound = WEIGHT_FACTOR * max(largest, 1.0)
        else:
            weight_bound = math.inf
    return SafetyRules(
        torque_limit=tuple(float(v) for v in torque_limit) if torque_limit is not None else inf,
        velocity_bound=velocity,
        position_lower=tuple(-math.inf if math.isnan(v) else v for v in lower),
        position_upper=tuple(math.inf if math.isnan(v) else v for v in upper),
        damping=tuple(float(v) for v in damping),
        reflex_stiffness=tuple(float(v) for v in stiffness),
        weight_bound=float(weight_bound),
        gravity_model=robot is not None,
    )


def _finite_rows(x: Tensor) -> Tensor:
    """[B]: whether every entry of robot b's tensor is finite (True for an empty tensor)."""
    return torch.isfinite(x).flatten(1).all(-1)


class SafeStep(nn.Module):
    """``(q, qd, q_d, qd_d, qdd_d, W) -> (tau, W_next, status)``: ``law`` (a module of the
    first six returning ``(tau, W_next)``) under the rules of the module docstring."""

    def __init__(
        self,
        law: nn.Module,
        rules: SafetyRules,
        initial_weights: Tensor,
        model: RobotModel | None,
        dtype: torch.dtype,
    ) -> None:
        super().__init__()
        self.law = law
        self.rules = rules
        self.model = model.to(dtype=dtype) if model is not None and rules.gravity_model else None

        def buffer(name: str, values) -> None:
            self.register_buffer(name, torch.tensor(values, dtype=dtype), persistent=False)

        buffer("torque_limit", rules.torque_limit)
        buffer("velocity_bound", rules.velocity_bound)
        buffer("lower", rules.position_lower)
        buffer("upper", rules.position_upper)
        buffer("damping", rules.damping)
        buffer("reflex_stiffness", rules.reflex_stiffness)
        buffer("weight_bound", rules.weight_bound)
        # a copy: the example input itself would be traced as the same tensor as the input W
        self.register_buffer("initial_weights", initial_weights.to(dtype).clone(), persistent=False)
        self.has_weights = initial_weights.numel() > 0

    def fallback(self, q: Tensor, qd_safe: Tensor, q_d: Tensor) -> Tensor:
        """G(q̃) − D q̃̇ (module docstring), or zero torque without a model."""
        if self.model is None:
            return torch.zeros_like(q)
        q_safe = torch.where(
            torch.isfinite(q), q, torch.where(torch.isfinite(q_d), q_d, torch.zeros_like(q))
        )
        return self.model.gravity(q_safe) - self.damping * qd_safe

    def project(self, weights: Tensor) -> tuple[Tensor, Tensor]:
        """(Ŵ projected onto ‖Ŵ‖_F <= bound per robot, [B] whether it was beyond)."""
        norm = weights.flatten(1).norm(dim=-1)
        over = norm > self.weight_bound  # False for NaN: a non-finite Ŵ is the fallback's
        batch = (-1, *(1,) * (weights.dim() - 1))
        scaled = weights * (self.weight_bound / norm).reshape(batch)
        return torch.where(over.reshape(batch), scaled, weights), over

    def forward(self, q, qd, q_d, qd_d, qdd_d, weights):
        over_in = torch.zeros(q.shape[0], dtype=torch.bool, device=q.device)
        if self.has_weights:  # the law never runs on a Ŵ beyond the bound
            weights, over_in = self.project(weights)
        tau_law, weights_law = self.law(q, qd, q_d, qd_d, qdd_d, weights)
        velocity_ok = (qd.abs() <= self.velocity_bound).all(-1)  # NaN fails the comparison
        inputs_ok = velocity_ok
        for x in (q, qd, q_d, qd_d, qdd_d):
            inputs_ok = inputs_ok & _finite_rows(x)
        weights_ok = _finite_rows(weights)
        law_ok = inputs_ok & weights_ok & _finite_rows(tau_law) & _finite_rows(weights_law)
        # the reading's velocity, bounded, NaN as 0: what the damping terms see
        qd_safe = torch.nan_to_num(qd, nan=0.0).clamp(-self.velocity_bound, self.velocity_bound)
        tau = torch.where(law_ok[:, None], tau_law, self.fallback(q, qd_safe, q_d))

        below, above = q < self.lower, q > self.upper  # False for NaN and infinite bounds
        outward = torch.where(below, qd_safe.clamp(max=0.0), qd_safe.clamp(min=0.0))
        bound = torch.where(below, self.lower, self.upper)
        outside = below | above
        push = self.reflex_stiffness * (bound - q) - self.damping * outward
        tau = torch.where(outside, tau + push, tau)

        clipped = (tau.abs() > self.torque_limit).any(-1)
        tau = torch.clamp(tau, -self.torque_limit, self.torque_limit)

        status = clipped.to(torch.int32) * CLIPPED + (~law_ok).to(torch.int32) * FALLBACK
        status = status + outside.any(-1).to(torch.int32) * REFLEX
        if not self.has_weights:  # a memory-less law: its empty state passes through
            return tau, weights_law, status
        batch = (-1, *(1,) * (weights.dim() - 1))
        kept = torch.where(weights_ok.reshape(batch), weights, self.initial_weights)
        weights_next, over_out = self.project(torch.where(law_ok.reshape(batch), weights_law, kept))
        status = status + (over_in | over_out).to(torch.int32) * WEIGHT_BOUND
        return tau, weights_next, status
