"""The experiment a config describes: the robot, scenario, trajectory, controllers, problem.

Built once from a :class:`~arnac_torch.config.Config` by :class:`Experiment`; the builders
(:func:`build_robot`, :func:`build_trajectory`, :func:`initial_position`) also serve
:func:`check`, which raises :class:`~arnac_torch.config.ConfigError` for everything a config can
only get wrong against its robot (a gain list of the wrong length, an unknown link, ...), so
that ``train`` and ``sweep`` refuse such a config before they write anything.
"""

from __future__ import annotations

import dataclasses

import torch

from .config import Config, ConfigError, check_dof
from .controllers import PD, ComputedTorque, Controller, gain
from .pretrain import AdaptiveGains, PretrainProblem
from .rbfnn import RBFNN
from .robots import RobotError, RobotModel, TwoLinkArm, load_robot
from .scenario import Scenario
from .simulation import Rollout, RolloutSpec, Stiffness, plant_stiffness, simulate
from .trajectory import Trajectory, auto_trajectory, paper_trajectory

#: Optimiser runs use seeds seed + 1000 + i (nnbc uses seed + i), so that no optimiser's first
#: candidate is, by construction, one of the nnbc networks it is compared with. Every method
#: gets the same seeds (common random numbers: a fairer comparison of methods).
OPTIMISER_SEED_OFFSET = 1000


def controller_name(method: str) -> str:
    """The deployed controller of a pretraining method: ``arnac`` for ACROA (the paper's
    name), the method's own name otherwise (``grad``, ``cmaes``, ...)."""
    return "arnac" if method == "acroa" else method


def method_of(controller: str) -> str:
    """The pretraining method behind a deployed controller (inverse of :func:`controller_name`)."""
    return "acroa" if controller == "arnac" else controller


class Experiment:
    """The objects a config describes, built once: robot, scenario, trajectory, rollouts."""

    def __init__(self, config: Config) -> None:
        self.config = config
        self.dtype = getattr(torch, config.dtype)
        self.device = config.device
        self.robot = build_robot(config, self.dtype, self.device)
        self.trajectory = build_trajectory(config, self.robot)
        # the scenario section minus payload_link (a property of the robot's model)
        events = {f.name: getattr(config.scenario, f.name) for f in dataclasses.fields(Scenario)}
        self.scenario = Scenario(**events)
        sim = config.sim
        #: the plant's stiffness and the substeps it runs with (robot-dependent settings)
        self.stiffness = fit_to_robot(config, self.robot)
        #: the full scenario every controller is deployed on
        self.spec = RolloutSpec(
            robot=self.robot,
            scenario=self.scenario,
            trajectory=self.trajectory,
            T=sim.T,
            dt=sim.dt,
            integrator=sim.integrator,
            substeps=self.stiffness.substeps,
            q0=initial_position(config, self.trajectory, self.robot.dof),
            divergence_limit=sim.divergence_limit,
            dtype=self.dtype,
            device=self.device,
        )
        g = config.gains
        self.gains = AdaptiveGains(g.lam, g.k, g.adaptation_rate, g.k_sigma, g.k_u)
        n = config.network
        self.problem = PretrainProblem(
            rollout=self.spec.replace(
                scenario=self.scenario.without_events(), T=config.pretrain.horizon
            ),
            gains=self.gains,
            hidden=n.hidden,
            width_floor=n.width_floor,
            width_range=n.width_range,
            centre_range=n.centre_range,
            weight_range=n.weight_range,
        )

    def deploy(self, controller: Controller, batch: int, progress=None) -> Rollout:
        """Run a controller on the full scenario, recording everything."""
        with torch.no_grad():
            return simulate(controller, self.spec, batch=batch, progress=progress)

    def random_networks(self, seeds: list[int]) -> RBFNN:
        """One uniformly drawn network per seed (the nnbc initialisation), as a population."""
        draws = [self.problem.sample(1, torch.Generator().manual_seed(s)) for s in seeds]
        return self.problem.network(torch.cat(draws))

    def controller(self, name: str, network: RBFNN | None = None) -> Controller:
        """A deployed controller with the config's gains (``network`` for the adaptive ones).

        The ablation controllers (``pd_matched``, ``linear``, ``robust``, ``<name>_frozen``)
        are the same laws with the same gains: PD with K_p = KΛ, K_d = K; eq. 20 without Ŵᵀφ
        (and without the sgn term for ``linear``); eq. 20 with X = 0.
        """
        g = self.config.gains
        if name == "ctc":  # the nominal model: no friction, no payload, no disturbance
            return ComputedTorque(g.kc, g.kt, model=self.robot.without_friction())
        if name == "pd":
            return PD(g.kp, g.kd)
        if name == "pd_matched":
            return PD(*self.gains.linear_part(self.robot.dof))
        if name in ("linear", "robust"):
            return self.gains.controller(None, robust=name == "robust", dof=self.robot.dof)
        if network is None:
            raise ValueError(f"controller {name!r} needs a network")
        return self.gains.controller(network, frozen=name.endswith("_frozen"))

    def linear_part(self, name: str) -> dict:
        """The stiffness and damping of a controller's linear feedback, per joint (the number
        that explains most of a PD comparison): K_p, K_d for PD; KΛ, K for every law built on
        Kδ; M̂(q(0))·K_c and M̂(q(0))·K_t (diagonal) for CTC, whose gains act through M̂(q)."""
        g = self.config.gains
        n = self.robot.dof
        if name == "ctc":
            q0 = torch.tensor(self.spec.q0, dtype=self.dtype, device=self.device)
            diag = self.robot.without_friction().mass_matrix(q0).diagonal().double().cpu()
            return {
                "stiffness": (diag * gain("kc", g.kc).expand(n)).tolist(),
                "damping": (diag * gain("kt", g.kt).expand(n)).tolist(),
                "form": "diag M̂(q(0))·K_c, M̂(q(0))·K_t",
            }
        if name == "pd":
            return {
                "stiffness": gain("kp", g.kp).expand(n).tolist(),
                "damping": gain("kd", g.kd).expand(n).tolist(),
                "form": "K_p, K_d",
            }
        stiffness, damping = self.gains.linear_part(n)
        return {"stiffness": stiffness, "damping": damping, "form": "KΛ, K"}


def build_robot(config: Config, dtype=torch.float64, device="cpu") -> RobotModel:
    """The plant of ``config.robot`` (the closed-form arm for two_link unless asked otherwise)."""
    r = config.robot
    payload_link = config.scenario.payload_link
    if r.urdf == "two_link" and r.dynamics == "auto":
        gx, gy, gz = r.gravity
        if gx or gy or gz >= 0:
            raise ConfigError(
                "config key 'robot.gravity': the closed-form two_link model needs gravity along "
                "-z (set robot.dynamics: rigid_body for another direction)"
            )
        if payload_link not in (None, TwoLinkArm.payload_link):
            raise ConfigError(
                f"config key 'scenario.payload_link': the closed-form two_link model carries a "
                f"payload at 'tip' only, got {payload_link!r} (set robot.dynamics: rigid_body)"
            )
        robot: RobotModel = TwoLinkArm(g=-gz)
        gains_rule(config, robot)
    else:
        try:
            robot = load_robot(
                r.urdf,
                r.end_link,
                gravity=r.gravity,
                dtype=dtype,
                device=device,
                payload_link=payload_link,
            )
        except RobotError as exc:
            raise ConfigError(str(exc)) from None
        gains_rule(config, robot)
    check_dof(config, robot.dof, robot.name)
    if r.viscous is not None or r.coulomb is not None:
        robot = robot.with_friction(r.viscous, r.coulomb)
    return robot


def gains_rule(config: Config, robot: RobotModel) -> None:
    """Fill ``config.gains`` (kc, kt, kp, kd, lam, k) from ``gains.rule`` on the loaded robot,
    in place, so that the run's config.yaml holds the numbers (none: leave them). The rule
    (:class:`~arnac_torch.config.GainsRule`): m_i = M_ii at the middle of the joint ranges
    (0 for a continuous joint: its limits are ±inf), ω² and 2ω scaled by m_i."""
    rule = config.gains.rule
    if rule is None:
        return
    from .robots.stiffness import configurations

    q_mid = configurations(robot, 0)[0].to(dtype=robot.dtype, device=robot.device)
    m = robot.mass_matrix(q_mid).diagonal().detach().double().cpu()
    w = rule.omega
    stiffness = tuple((m * w * w).tolist())
    damping = tuple((2 * w * m).tolist())
    config.gains = dataclasses.replace(
        config.gains, kp=stiffness, kd=damping, k=damping, kc=w * w, kt=2 * w, lam=w / 2
    )


def fit_to_robot(config: Config, robot: RobotModel) -> Stiffness:
    """The plant's stiffness and ``sim.substeps`` settled for ``robot`` (``auto``: the fewest
    plant steps per control period stable with margin); ConfigError, one line, for a plant
    unstable under τ = G(q) with the integrator and step it would run with."""
    s = config.sim
    try:
        return plant_stiffness(robot, s.dt, s.integrator, s.substeps, config.scenario.friction)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def build_trajectory(config: Config, robot: RobotModel) -> Trajectory:
    t = config.trajectory
    kind = t.kind or ("paper" if isinstance(robot, TwoLinkArm) else "auto")
    if kind == "paper":
        if robot.dof != 2:
            raise ConfigError(
                f"config key 'trajectory.kind': the paper trajectory is for 2 joints, robot "
                f"{robot.name!r} has {robot.dof} (use auto)"
            )
        return paper_trajectory()
    return auto_trajectory(
        robot.joint_limits,
        getattr(robot, "velocity_limits", None),
        amplitude=t.amplitude,
        frequencies=t.frequencies,
        margin=t.margin,
    )


def initial_position(config: Config, trajectory: Trajectory, dof: int) -> tuple[float, ...]:
    """q(0): ``robot.q0``, or q_d(0) + ``trajectory.q0_offset`` (default +0.3, −0.3, … as the
    paper's q(0) − q_d(0))."""
    if config.robot.q0 is not None:
        return config.robot.q0
    offset = config.trajectory.q0_offset
    if offset is None:
        offset = tuple(0.3 if i % 2 == 0 else -0.3 for i in range(dof))
    elif not isinstance(offset, tuple):
        offset = (offset,) * dof
    q_d0 = trajectory(torch.zeros((), dtype=torch.float64))[0]
    return tuple(float(v) for v in q_d0 + torch.tensor(offset, dtype=torch.float64))


def check(config: Config) -> None:
    """Raise ConfigError if ``config`` does not fit its robot (loads the URDF, nothing else)."""
    robot = build_robot(config)
    fit_to_robot(config, robot)
    trajectory = build_trajectory(config, robot)
    initial_position(config, trajectory, robot.dof)
    try:
        Scenario(disturbance_amplitude=config.scenario.disturbance_amplitude).amplitudes(robot.dof)
    except ValueError as exc:
        raise ConfigError(f"config key 'scenario.disturbance_amplitude': {exc}") from None
