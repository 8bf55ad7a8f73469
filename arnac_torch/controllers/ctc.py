"""Computed-torque control, eq. 32, with a nominal model of the robot."""

from __future__ import annotations

from ..robots import RobotModel, TwoLinkArm
from .base import Controller, Gain, gain, tracking_errors


class ComputedTorque(Controller):
    """CTC, eq. 32: τ = M̂(q̈_d + K_t ε̇ + K_c ε) + Ĉ q̇ + Ĝ with the *nominal* model.

    The nominal model knows neither friction, nor the payload change, nor the disturbance:
    ``model`` is the robot without them (its friction is never used: ``friction=False``).
    Paper gains K_c = diag(60, 80), K_t = diag(15, 35) (eq. 33).
    """

    gain_names = ("kc", "kt")

    def __init__(
        self,
        kc: Gain = (60.0, 80.0),
        kt: Gain = (15.0, 35.0),
        model: RobotModel | None = None,
    ) -> None:
        super().__init__()
        self.model = model if model is not None else TwoLinkArm()
        self.register_buffer("kc", gain("kc", kc))
        self.register_buffer("kt", gain("kt", kt))

    def step(self, state, q, qd, reference, dt):
        e, ed = tracking_errors(q, qd, reference)
        v = reference[..., 2, :] + self.kt * ed + self.kc * e
        tau = self.model.inverse_dynamics(q, qd, v, friction=False)
        return tau, state, None
