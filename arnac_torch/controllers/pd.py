"""PD control, eq. 34: τ = K_p ε + K_d ε̇."""

from __future__ import annotations

from ..names import PD_GAINS
from ..paper import GAINS
from .base import Controller, Gain, LinearPart, gain, tracking_errors


class PD(Controller):
    """PD, eq. 34: τ = K_p ε + K_d ε̇; the paper's gains K_p = diag(1400, 800), K_d =
    diag(35, 20) (eq. 35). Memory-less: its state is ``()``."""

    gain_names = PD_GAINS

    def __init__(self, kp: Gain = GAINS.kp, kd: Gain = GAINS.kd) -> None:
        super().__init__()
        self.register_buffer("kp", gain("kp", kp))
        self.register_buffer("kd", gain("kd", kd))

    def step(self, state, q, qd, reference, dt):
        """τ = K_p ε + K_d ε̇ for ``q, qd [B, n]``, ``reference [B or 1, 3, n]``; see
        :meth:`Controller.step`. Returns ``(tau, state, None)``."""
        e, ed = tracking_errors(q, qd, reference)
        return self.kp * e + self.kd * ed, state, None

    def settings(self):
        return {"kp": self.kp.tolist(), "kd": self.kd.tolist()}

    def linear_part(self, dof, nominal_mass=None):
        return LinearPart(self.kp.expand(dof).tolist(), self.kd.expand(dof).tolist(), "K_p, K_d")
