"""PD control, eq. 34: τ = K_p ε + K_d ε̇."""

from __future__ import annotations

from .base import Controller, Gain, gain, tracking_errors


class PD(Controller):
    """PD, eq. 34; the paper's gains K_p = diag(1400, 800), K_d = diag(35, 20) (eq. 35)."""

    gain_names = ("kp", "kd")

    def __init__(self, kp: Gain = (1400.0, 800.0), kd: Gain = (35.0, 20.0)) -> None:
        super().__init__()
        self.register_buffer("kp", gain("kp", kp))
        self.register_buffer("kd", gain("kd", kd))

    def step(self, state, q, qd, reference, dt):
        e, ed = tracking_errors(q, qd, reference)
        return self.kp * e + self.kd * ed, state, None
