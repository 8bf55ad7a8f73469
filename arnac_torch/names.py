"""Every name a configuration may give and the simulation understands, written once.

Torch-free plain data: the configuration's schema (:mod:`arnac_torch.pipeline.config`) checks
against these tuples and the simulation (:mod:`arnac_torch.sim.simulation`,
:mod:`arnac_torch.plants`, :mod:`arnac_torch.sim.trajectory`, :mod:`arnac_torch.pipeline.tune`)
keys its implementations by them, so the two cannot drift apart.
"""

from __future__ import annotations

#: Plant integrators (``sim.integrator``): RK4, semi-implicit Euler, Euler implicit in the
#: joint damping, RK4 with Coulomb friction's stick-slip modes held over each step.
INTEGRATORS: tuple[str, ...] = ("rk4", "euler", "implicit_euler", "rk4_stick_slip")
#: The integrators the MuJoCo plant offers (MuJoCo's RK4 and semi-implicit Euler).
MUJOCO_INTEGRATORS: tuple[str, ...] = ("rk4", "euler")
#: Plant engines (``plant.engine``, ``plant.compare``): the package's batched model, MuJoCo.
ENGINES: tuple[str, ...] = ("torch", "mujoco")
#: Friction models (``plant.friction``): viscous + Coulomb sgn as a torque; MuJoCo's own.
FRICTIONS: tuple[str, ...] = ("sgn", "native")
#: Reference trajectories (``trajectory.kind``).
TRAJECTORIES: tuple[str, ...] = ("paper", "auto")
#: Dynamics classes (``robot.dynamics``): auto is the closed form for two_link.
DYNAMICS: tuple[str, ...] = ("auto", "rigid_body")
#: Rigid-body algorithms (``robot.algorithm``): the mass matrix (CRBA) or articulated bodies.
ALGORITHMS: tuple[str, ...] = ("crba", "aba")
#: Floating-point types (``dtype``).
DTYPES: tuple[str, ...] = ("float64", "float32")
#: Rules that compute gains from the loaded robot (``gains.rule.kind``).
GAIN_RULES: tuple[str, ...] = ("critically_damped",)
#: Named torque limits (``plant.torque_limits``) besides numbers.
TORQUE_LIMITS: tuple[str, ...] = ("none", "urdf")
#: The pretraining and tuning optimisers of :mod:`arnac_torch.optim` (plugins may add more).
METHODS: tuple[str, ...] = ("acroa", "cmaes", "de", "grad", "random")

#: Gains with one entry per joint (or one number for every joint): K_c, K_t (CTC), K_p, K_d
#: (PD), Λ, K (the adaptive law).
PER_JOINT_GAINS: tuple[str, ...] = ("kc", "kt", "kp", "kd", "lam", "k")
#: Gains that are one number: X (the adaptation rate), k_σ, k_u (the robust term).
SCALAR_GAINS: tuple[str, ...] = ("adaptation_rate", "k_sigma", "k_u")
#: Every gain, in the order of :class:`arnac_torch.paper.Gains`.
GAINS: tuple[str, ...] = PER_JOINT_GAINS + SCALAR_GAINS

#: The gains each built-in law reads (what ``tune`` may change): CTC, PD, the adaptive law and
#: its frozen form (X does nothing there).
CTC_GAINS: tuple[str, ...] = ("kc", "kt")
PD_GAINS: tuple[str, ...] = ("kp", "kd")
LINEAR_GAINS: tuple[str, ...] = ("lam", "k")
ADAPTIVE_GAINS: tuple[str, ...] = ("lam", "k", "adaptation_rate", "k_sigma", "k_u")
FROZEN_GAINS: tuple[str, ...] = ("lam", "k", "k_sigma", "k_u")

#: ``tune.box``'s default: each gain searched log-uniformly in [0.1, 10] x its config value.
TUNE_BOX: tuple[float, float] = (0.1, 10.0)
