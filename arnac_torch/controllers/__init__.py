"""Joint-torque controllers of paper §3–4 behind one interface (:mod:`.base`).

To add a law: one file with a :class:`Controller` subclass, plus one line in
:data:`CONTROLLERS`.
"""

from __future__ import annotations

from .adaptive_rbf import AdaptiveRBF, network_input
from .base import Controller, State, gain, tracking_errors
from .ctc import ComputedTorque
from .pd import PD

CONTROLLERS: dict[str, type[Controller]] = {
    "ctc": ComputedTorque,
    "pd": PD,
    "nnbc": AdaptiveRBF,  # random initial network
    "arnac": AdaptiveRBF,  # initial network from ACROA
    "grad": AdaptiveRBF,  # initial network from gradient pretraining
    # the ablation (issue 14): the same laws and gains with terms switched off
    "pd_matched": PD,  # K_p = KΛ, K_d = K: PD with the adaptive law's linear feedback
    "linear": AdaptiveRBF,  # rbf=None, k_σ = k_u = 0: τ = Kδ
    "robust": AdaptiveRBF,  # rbf=None: τ = Kδ + (k_σ + k_u) sgn δ
    "nnbc_frozen": AdaptiveRBF,  # adaptation_rate=0: a network, never adapted
    "arnac_frozen": AdaptiveRBF,
    "grad_frozen": AdaptiveRBF,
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


__all__ = [
    "CONTROLLERS",
    "PD",
    "AdaptiveRBF",
    "ComputedTorque",
    "Controller",
    "State",
    "gain",
    "make_controller",
    "network_input",
    "tracking_errors",
]
