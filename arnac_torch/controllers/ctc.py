"""Computed-torque control, eq. 32, with a nominal model of the robot."""

from __future__ import annotations

from ..names import CTC_GAINS
from ..paper import GAINS
from ..robots import RobotModel
from .base import Controller, Gain, LinearPart, gain, tracking_errors


class ComputedTorque(Controller):
    """CTC, eq. 32: τ = M̂(q̈_d + K_t ε̇ + K_c ε) + Ĉ q̇ + Ĝ with the *nominal* model.

    The nominal model knows neither friction, nor the payload change, nor the disturbance:
    ``model`` is the robot without them (its friction is never used: ``friction=False``). There
    is no default model: CTC is only as good as the model it is given. Paper gains
    K_c = diag(60, 80), K_t = diag(15, 35) (eq. 33). Memory-less: its state is ``()``.
    """

    gain_names = CTC_GAINS

    def __init__(self, kc: Gain = GAINS.kc, kt: Gain = GAINS.kt, *, model: RobotModel) -> None:
        super().__init__()
        if not isinstance(model, RobotModel):
            raise TypeError(
                f"ComputedTorque needs its nominal model, a RobotModel, got {type(model).__name__}"
            )
        self.model = model
        self.register_buffer("kc", gain("kc", kc))
        self.register_buffer("kt", gain("kt", kt))

    def step(self, state, q, qd, reference, dt):
        """τ of eq. 32 for ``q, qd [B, n]``, ``reference [B or 1, 3, n]``; see
        :meth:`Controller.step`. Returns ``(tau, state, None)``."""
        e, ed = tracking_errors(q, qd, reference)
        v = reference[..., 2, :] + self.kt * ed + self.kc * e
        tau = self.model.inverse_dynamics(q, qd, v, friction=False)
        return tau, state, None

    def settings(self):
        return {"kc": self.kc.tolist(), "kt": self.kt.tolist()}

    def linear_part(self, dof, nominal_mass=None):
        """diag M̂(q(0))·K_c and diag M̂(q(0))·K_t: CTC's gains act through M̂(q)."""
        if nominal_mass is None:
            raise ValueError("CTC's linear part needs the nominal mass matrix M̂(q(0))")
        diag = nominal_mass.diagonal().double().cpu()
        return LinearPart(
            (diag * self.kc.cpu().expand(dof)).tolist(),
            (diag * self.kt.cpu().expand(dof)).tolist(),
            "diag M̂(q(0))·K_c, M̂(q(0))·K_t",
        )
