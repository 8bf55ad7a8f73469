"""Joint-torque controllers of paper §3–4 behind one small interface.

A controller is an ``nn.Module`` (gains are buffers, so ``.to(dtype/device)`` moves them) with

* ``init_state(batch, dtype, device) -> state`` — a tuple of tensors with leading dim ``batch``
  (empty for memory-less laws); this is the per-rollout "reset";
* ``step(state, q, qd, reference, dt) -> (tau, state, y_hat)`` — the torque for the current
  sample and the state for the next one. ``q, qd: [B, 2]``; ``reference: [B or 1, 3, 2]`` stacks
  (q_d, q̇_d, q̈_d); ``y_hat`` is the network estimate of eq. 19 (``None`` for non-adaptive laws).

Everything is batched: B robots, each with its own state, in one call.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .dynamics import TwoLinkArm
from .rbfnn import RBFNN, rbf_features

State = tuple[Tensor, ...]


def _diag(name: str, values: Sequence[float], positive: bool = True) -> Tensor:
    tensor = torch.as_tensor(values, dtype=torch.float64)
    if tensor.shape != (2,):
        raise ValueError(f"gain {name} must be 2 diagonal entries, got {list(values)!r}")
    if positive and not bool((tensor > 0).all()):
        raise ValueError(f"gain {name} must be positive (the law needs it), got {list(values)!r}")
    return tensor


def tracking_errors(q: Tensor, qd: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
    """ε = q_d − q (eq. 9) and ε̇: two ``[B, 2]``."""
    return reference.select(-2, 0) - q, reference.select(-2, 1) - qd


class Controller(nn.Module):
    """Base class: memory-less by default."""

    def init_state(self, batch: int, dtype: torch.dtype, device: torch.device | str) -> State:
        return ()

    def step(
        self, state: State, q: Tensor, qd: Tensor, reference: Tensor, dt: float
    ) -> tuple[Tensor, State, Tensor | None]:
        raise NotImplementedError


class ComputedTorque(Controller):
    """CTC, eq. 32: τ = M̂(q̈_d + K_t ε̇ + K_c ε) + Ĉ q̇ + Ĝ with the *nominal* model.

    The nominal model knows neither friction, nor the mass change, nor the disturbance.
    """

    def __init__(
        self,
        kc: Sequence[float] = (60.0, 80.0),
        kt: Sequence[float] = (15.0, 35.0),
        model: TwoLinkArm | None = None,
    ) -> None:
        super().__init__()
        self.model = model or TwoLinkArm()
        self.register_buffer("kc", _diag("kc", kc))
        self.register_buffer("kt", _diag("kt", kt))

    def step(self, state, q, qd, reference, dt):
        e, ed = tracking_errors(q, qd, reference)
        v = reference[..., 2, :] + self.kt * ed + self.kc * e
        tau = self.model.inverse_dynamics(q, qd, v, friction=False)
        return tau, state, None


class PD(Controller):
    """PD, eq. 34: τ = K_p ε + K_d ε̇."""

    def __init__(
        self, kp: Sequence[float] = (1400.0, 800.0), kd: Sequence[float] = (35.0, 20.0)
    ) -> None:
        super().__init__()
        self.register_buffer("kp", _diag("kp", kp))
        self.register_buffer("kd", _diag("kd", kd))

    def step(self, state, q, qd, reference, dt):
        e, ed = tracking_errors(q, qd, reference)
        return self.kp * e + self.kd * ed, state, None


def network_input(e: Tensor, ed: Tensor, reference: Tensor) -> Tensor:
    """ϑ = [ε, ε̇, q_d, q̇_d, q̈_d] of eq. 13: ``[B, 10]``."""
    ref = reference.flatten(-2).expand(*e.shape[:-1], 6)
    return torch.cat((e, ed, ref), dim=-1)


class AdaptiveRBF(Controller):
    """RBFNN adaptive law (NNBC / ARNAC / grad): eq. 20 with the eq. 22 weight update.

    τ = Ŵᵀφ(ϑ) + Kδ + (k_σ + k_u) sgn δ, δ = ε̇ + Λε (eq. 10), and Ŵ ← Ŵ + dt·X φ δᵀ
    (explicit Euler of eq. 22). The centres and widths of ``rbf`` stay fixed; Ŵ is the
    controller state, initialised from ``rbf.weights``. ``rbf`` may hold one network shared by
    all robots or a population with one network per robot.

    The update runs under ``torch.no_grad()`` unless ``differentiable=True`` (used by the
    gradient pretraining, which back-propagates through the adaptation itself).
    """

    def __init__(
        self,
        rbf: RBFNN,
        lam: Sequence[float] = (10.0, 5.0),
        k: Sequence[float] = (55.0, 40.0),
        adaptation_rate: float = 20.0,
        k_sigma: float = 0.5,
        k_u: float = 0.5,
        differentiable: bool = False,
    ) -> None:
        super().__init__()
        if rbf.inputs != 10 or rbf.outputs != 2:
            raise ValueError(
                f"the adaptive law needs an RBFNN with 10 inputs and 2 outputs (eq. 13), "
                f"got inputs={rbf.inputs}, outputs={rbf.outputs}"
            )
        if adaptation_rate < 0:
            raise ValueError(f"adaptation_rate X must be >= 0, got {adaptation_rate}")
        if k_sigma < 0 or k_u < 0:
            raise ValueError(f"k_sigma and k_u must be >= 0, got {k_sigma}, {k_u}")
        self.rbf = rbf
        self.register_buffer("lam", _diag("lam", lam))
        self.register_buffer("k", _diag("k", k))
        self.adaptation_rate = float(adaptation_rate)
        self.robust_gain = float(k_sigma + k_u)
        self.differentiable = differentiable

    def init_state(self, batch, dtype, device):
        weights = self.rbf.weights
        if self.rbf.population is not None and self.rbf.population != batch:
            raise ValueError(
                f"controller network population {self.rbf.population} != batch size {batch}"
            )
        weights = weights.expand(batch, *weights.shape[-2:])
        if not self.differentiable:
            weights = weights.detach()
        return (weights.to(dtype=dtype, device=device).clone(),)

    def filtered_error(self, e: Tensor, ed: Tensor) -> Tensor:
        """δ = ε̇ + Λε, eq. 10."""
        return ed + self.lam * e

    def step(self, state, q, qd, reference, dt):
        (weights,) = state
        rbf = self.rbf
        centres, widths = rbf.centres, rbf.widths
        if not self.differentiable:  # b and Z are fixed online: no autograd graph through them
            centres, widths = centres.detach(), widths.detach()
        e, ed = tracking_errors(q, qd, reference)
        delta = self.filtered_error(e, ed)
        phi = rbf_features(network_input(e, ed, reference), centres, widths, rbf.width_floor)
        y_hat = (phi.unsqueeze(-1) * weights).sum(-2)
        # Fused forms (addcmul, add with alpha): fewer tiny kernels in the 1-kHz control step.
        tau = torch.addcmul(y_hat, self.k, delta).add_(torch.sign(delta), alpha=self.robust_gain)
        # Eq. 22 by explicit Euler; outside pretraining no graph is recorded (weights are
        # detached by init_state, and the update never records one unless differentiable).
        step = ((dt * self.adaptation_rate) * phi).unsqueeze(-1)
        if self.differentiable or not torch.is_grad_enabled():
            weights = torch.addcmul(weights, step, delta.unsqueeze(-2))
        else:
            with torch.no_grad():
                weights = torch.addcmul(weights, step, delta.unsqueeze(-2))
        return tau, (weights,), y_hat


CONTROLLERS: dict[str, type[Controller]] = {
    "ctc": ComputedTorque,
    "pd": PD,
    "nnbc": AdaptiveRBF,
    "arnac": AdaptiveRBF,
    "grad": AdaptiveRBF,
}


def make_controller(name: str, **kwargs) -> Controller:
    """Build a registered controller; an unknown name lists the valid ones."""
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(
            f"unknown controller {name!r}; valid names: {', '.join(CONTROLLERS)}"
        ) from None
    return cls(**kwargs)
