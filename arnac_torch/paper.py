"""The paper's experiment as plain data: every constant of paper §4 / SPEC §1–§4, written once.

Every layer takes its defaults from here — the controllers' constructors, the config's
sections, the pretraining problem, the benchmark — so that a number of the paper is changed in
one place or nowhere. Plain Python (no torch): the config schema imports it.

The two-link arm's own constants (masses, lengths, friction of eq. 28) live with its closed form
in :mod:`arnac_torch.robots.two_link`, the only place that uses them.
"""

from __future__ import annotations

from dataclasses import dataclass

#: q(0) of Table 1 (rad); q̇(0) = 0.
Q0 = (0.6, 0.4)

#: Duration and control period (SPEC §2).
T = 10.0
DT = 1e-3

#: Events (eqs. 29, 30): a point mass of PAYLOAD_MASS kg at PAYLOAD_TIME (m2: 1 -> 1.5 kg), then
#: u = [2 cos 10t, 10 sin 10t] from DISTURBANCE_TIME.
PAYLOAD_TIME = 3.0
PAYLOAD_MASS = 0.5
DISTURBANCE_TIME = 6.0
DISTURBANCE_AMPLITUDE = (2.0, 10.0)
DISTURBANCE_FREQUENCY = 10.0

#: The RBF network (eq. 36 text): r hidden units; the random-initialisation / search box of
#: b, Z and W; the floor of |b| before it divides in eq. 4 (SPEC §3).
HIDDEN = 10
WIDTH_RANGE = (-10.0, 10.0)
CENTRE_RANGE = (-1.0, 1.0)
WEIGHT_RANGE = (-5.0, 5.0)
WIDTH_FLOOR = 1e-3

#: Pretraining horizon on the design model (SPEC §4): the stage before the first change.
PRETRAIN_HORIZON = 3.0


@dataclass(frozen=True)
class Gains:
    """Every controller's gains (eqs. 33, 35, 36), each a number (every joint) or a list of n.

    CTC: K_c, K_t (eq. 33). PD: K_p, K_d (eq. 35). The RBF adaptive law (nnbc, arnac, grad and
    the ablation): Λ, K, X, k_σ, k_u (eq. 36; X acts as a scalar, SPEC §3).
    """

    kc: float | tuple[float, ...] = (60.0, 80.0)
    kt: float | tuple[float, ...] = (15.0, 35.0)
    kp: float | tuple[float, ...] = (1400.0, 800.0)
    kd: float | tuple[float, ...] = (35.0, 20.0)
    lam: float | tuple[float, ...] = (10.0, 5.0)
    k: float | tuple[float, ...] = (55.0, 40.0)
    adaptation_rate: float = 20.0
    k_sigma: float = 0.5
    k_u: float = 0.5


#: The paper's gains.
GAINS = Gains()
