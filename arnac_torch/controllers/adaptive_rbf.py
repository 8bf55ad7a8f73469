"""The RBFNN adaptive law of NNBC / ARNAC / grad: eq. 20 with the eq. 22 weight update."""

from __future__ import annotations

import torch
from torch import Tensor

from ..names import LINEAR_GAINS
from ..paper import GAINS
from .base import Controller, Gain, LinearPart, gain, scalar_gain, tracking_errors
from .rbfnn import RBFNN, rbf_features


def network_input(e: Tensor, ed: Tensor, reference: Tensor) -> Tensor:
    """ϑ = [ε, ε̇, q_d, q̇_d, q̈_d] of eq. 13: ``[B, 5n]``."""
    ref = reference.flatten(-2).expand(*e.shape[:-1], reference.shape[-1] * 3)
    return torch.cat((e, ed, ref), dim=-1)


class AdaptiveRBF(Controller):
    """RBFNN adaptive law (NNBC / ARNAC / grad): eq. 20 with the eq. 22 weight update.

    τ = Ŵᵀφ(ϑ) + Kδ + (k_σ + k_u) sgn δ, δ = ε̇ + Λε (eq. 10), and Ŵ ← Ŵ + dt·X φ δᵀ
    (explicit Euler of eq. 22). The centres and widths of ``rbf`` stay fixed; Ŵ is the
    controller state, initialised from ``rbf.weights``. ``rbf`` may hold one network shared by
    all robots or a population with one network per robot; for an n-joint robot it has 5n
    inputs (ϑ) and n outputs.

    The ablation controllers are this law with terms switched off, so that they share every
    line of it: ``rbf=None`` drops Ŵᵀφ (``linear``: τ = Kδ with k_σ = k_u = 0; ``robust``: Kδ
    plus the sgn term), and ``adaptation_rate=0`` keeps Ŵ at its initial value (``*_frozen``).

    Args:
        rbf: the network (b, Z, Ŵ(0)), or None for the law without a network (give ``dof``).
        lam: Λ of eq. 10, a number or one entry per joint (paper: diag(10, 5)).
        k: K of eq. 20 (paper: diag(55, 40)).
        adaptation_rate: X of eq. 22, a scalar (paper: 20; its 2x2 diag(20, 20) multiplies an
            r x n matrix, so it acts as a scalar); 0 freezes Ŵ.
        k_sigma, k_u: the robust gains of the sgn term (paper: 0.5 each).
        differentiable: keep the update in the autograd graph (the gradient pretraining
            back-propagates through the adaptation); otherwise it runs under ``no_grad``.
        dof: the number of joints n when ``rbf`` is None (else ``rbf.outputs``).
    """

    gain_names = LINEAR_GAINS  # the per-joint ones

    def __init__(
        self,
        rbf: RBFNN | None,
        lam: Gain = GAINS.lam,
        k: Gain = GAINS.k,
        adaptation_rate: float = GAINS.adaptation_rate,
        k_sigma: float = GAINS.k_sigma,
        k_u: float = GAINS.k_u,
        differentiable: bool = False,
        dof: int | None = None,
    ) -> None:
        """The adaptive law around ``rbf``; the arguments are described in the class docstring
        (``help(AdaptiveRBF)``): Λ, K, X, k_σ, k_u and whether the update is differentiable."""
        super().__init__()
        if rbf is None:
            if dof is None or isinstance(dof, bool) or int(dof) != dof or dof < 1:
                raise ValueError(f"the law without a network needs dof = n >= 1, got {dof!r}")
        elif dof is not None and dof != rbf.outputs:
            raise ValueError(f"dof={dof} but the network has {rbf.outputs} outputs")
        elif rbf.inputs != 5 * rbf.outputs:
            raise ValueError(
                "the adaptive law needs an RBFNN with 5n inputs (ϑ of eq. 13) and n outputs, "
                f"got inputs={rbf.inputs}, outputs={rbf.outputs}"
            )
        adaptation_rate = scalar_gain("adaptation_rate X", adaptation_rate)
        k_sigma, k_u = scalar_gain("k_sigma", k_sigma), scalar_gain("k_u", k_u)
        self.rbf = rbf
        self.dof = int(dof) if rbf is None else rbf.outputs
        self.register_buffer("lam", gain("lam", lam))
        self.register_buffer("k", gain("k", k))
        self.check_dof(self.dof)
        # X, k_σ, k_u: Python floats, or [B, 1] buffers for a population of gains (tuning)
        for name, value in (
            ("adaptation_rate", adaptation_rate),
            ("k_sigma", k_sigma),
            ("k_u", k_u),
            ("robust_gain", k_sigma + k_u),
        ):
            if isinstance(value, Tensor):
                self.register_buffer(name, value)
            else:
                setattr(self, name, value)
        #: X = 0 (the *_frozen ablation): Ŵ stays Ŵ(0) exactly, no update is computed
        self.frozen = isinstance(adaptation_rate, float) and adaptation_rate == 0
        self.differentiable = differentiable

    @classmethod
    def from_gains(
        cls,
        gains,
        rbf: RBFNN | None,
        *,
        frozen: bool = False,
        robust: bool = True,
        differentiable: bool = False,
        dof: int | None = None,
    ) -> AdaptiveRBF:
        """The law with a run's Λ, K, X, k_σ, k_u (any object with the fields of
        :class:`arnac_torch.paper.Gains`, e.g. the config's ``gains``); ``frozen``: X = 0 (Ŵ
        stays Ŵ(0)); ``robust=False``: k_σ = k_u = 0; ``rbf=None``: no network term (give
        ``dof``)."""
        return cls(
            rbf,
            lam=gains.lam,
            k=gains.k,
            adaptation_rate=0.0 if frozen else gains.adaptation_rate,
            k_sigma=gains.k_sigma if robust else 0.0,
            k_u=gains.k_u if robust else 0.0,
            differentiable=differentiable,
            dof=dof,
        )

    def settings(self):
        def plain(value):
            return value.tolist() if isinstance(value, Tensor) else value

        return {
            "lam": self.lam.tolist(),
            "k": self.k.tolist(),
            "adaptation_rate": plain(self.adaptation_rate),
            "k_sigma": plain(self.k_sigma),
            "k_u": plain(self.k_u),
            "dof": self.dof,
        }

    def linear_part(self, dof, nominal_mass=None):
        """KΛ and K of Kδ = K(ε̇ + Λε) (eqs. 10, 20): a PD with the same linear feedback has
        them as K_p and K_d."""
        lam, k = self.lam.double().cpu().expand(dof), self.k.double().cpu().expand(dof)
        return LinearPart((k * lam).tolist(), k.tolist(), "KΛ, K")

    def tiled(self, copies):
        out = super().tiled(copies)
        if out is not self and self.rbf is not None and self.rbf.population is not None:
            out.rbf = self.rbf.tiled(copies)  # else the copy's own network serves every block
        return out

    def init_state(self, batch, dtype, device):
        """``(Ŵ(0) [batch, r, n],)``: the network's weights, one copy per robot (a population
        network must have ``batch`` members); ``()`` for the law without a network."""
        if self.rbf is None:
            return ()
        weights = self.rbf.weights
        if self.rbf.population is not None and self.rbf.population != batch:
            raise ValueError(
                f"controller network population {self.rbf.population} != batch size {batch}"
            )
        weights = weights.expand(batch, *weights.shape[-2:])
        if not self.differentiable:
            weights = weights.detach()
        return (weights.to(dtype=dtype, device=device).clone(),)

    def _add_robust(self, tau: Tensor, delta: Tensor) -> Tensor:
        """τ + (k_σ + k_u) sgn δ, in place (eq. 20's robust term; one gain per robot for a
        population of gains)."""
        if isinstance(self.robust_gain, Tensor):
            return tau.addcmul_(torch.sign(delta), self.robust_gain)
        return tau.add_(torch.sign(delta), alpha=self.robust_gain)

    def filtered_error(self, e: Tensor, ed: Tensor) -> Tensor:
        """δ = ε̇ + Λε, eq. 10."""
        return ed + self.lam * e

    def step(self, state, q, qd, reference, dt):
        """τ of eq. 20 and the eq. 22 update of Ŵ by one explicit Euler step of ``dt``.

        ``state = (Ŵ [B, r, n],)``, ``q, qd [B, n]``, ``reference [B or 1, 3, n]`` (q_d, q̇_d,
        q̈_d). Returns ``(tau [B, n], (Ŵ_next,), y_hat [B, n])`` with ŷ = Ŵᵀφ(ϑ) (eq. 19);
        Ŵ_next is Ŵ itself when X = 0. Without a network: ``(tau, (), None)``.
        """
        e, ed = tracking_errors(q, qd, reference)
        delta = self.filtered_error(e, ed)
        if self.rbf is None:  # the ablation's linear / robust law: eq. 20 without Ŵᵀφ
            tau = self._add_robust(self.k * delta, delta)
            return tau, state, None
        (weights,) = state
        rbf = self.rbf
        centres, widths = rbf.centres, rbf.widths
        if not self.differentiable:  # b and Z are fixed online: no autograd graph through them
            centres, widths = centres.detach(), widths.detach()
        phi = rbf_features(network_input(e, ed, reference), centres, widths, rbf.width_floor)
        y_hat = (phi.unsqueeze(-1) * weights).sum(-2)  # Ŵᵀφ, eq. 19
        # eq. 20; fused forms (addcmul, add with alpha): fewer tiny kernels per control step.
        tau = self._add_robust(torch.addcmul(y_hat, self.k, delta), delta)
        if self.frozen:  # X = 0: Ŵ stays Ŵ(0) exactly
            return tau, state, y_hat
        # Eq. 22 by explicit Euler; outside pretraining no graph is recorded (weights are
        # detached by init_state, and the update never records one unless differentiable).
        step = ((dt * self.adaptation_rate) * phi).unsqueeze(-1)
        if self.differentiable or not torch.is_grad_enabled():
            weights = torch.addcmul(weights, step, delta.unsqueeze(-2))
        else:
            with torch.no_grad():
                weights = torch.addcmul(weights, step, delta.unsqueeze(-2))
        return tau, (weights,), y_hat
