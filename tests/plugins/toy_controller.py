"""A user's own controller, as a plugin module: one class, its registration and its look.

``plugins: [toy_controller]`` in a config (with this folder on sys.path) makes ``toy`` a valid
name in ``baselines.controllers``; the tests check that it reaches results.md, the figures,
TensorBoard and a loadable checkpoint.
"""

from arnac_torch import Controller, register_controller
from arnac_torch.controllers import Entry, LinearPart, gain, tracking_errors
from arnac_torch.report.style import register_look


class HalfPD(Controller):
    """τ = (K_p ε + K_d ε̇) / 2: a toy law."""

    gain_names = ("kp", "kd")

    def __init__(self, kp, kd):
        super().__init__()
        self.register_buffer("kp", gain("kp", kp))
        self.register_buffer("kd", gain("kd", kd))

    def step(self, state, q, qd, reference, dt):
        e, ed = tracking_errors(q, qd, reference)
        return 0.5 * (self.kp * e + self.kd * ed), state, None

    def settings(self):
        return {"kp": self.kp.tolist(), "kd": self.kd.tolist()}

    def linear_part(self, dof, nominal_mass=None):
        kp, kd = (0.5 * self.kp).expand(dof), (0.5 * self.kd).expand(dof)
        return LinearPart(kp.tolist(), kd.tolist(), "K_p / 2, K_d / 2")


register_controller(
    Entry("toy", lambda g, robot, net: HalfPD(g.kp, g.kd), gains=("kp", "kd")),
    replace_existing=True,
)
register_look("toy", "toy half-PD", colour="tab:cyan")
