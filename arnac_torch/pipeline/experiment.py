"""The experiment a config describes: the robot, scenario, trajectory, controllers, problem.

Built once from a :class:`~arnac_torch.pipeline.config.Config` by :class:`Experiment`; the builders
(:func:`build_robot`, :func:`build_trajectory`, :func:`initial_position`) also serve
:func:`check`, which raises :class:`~arnac_torch.pipeline.config.ConfigError` for everything a
config can
only get wrong against its robot (a gain list of the wrong length, an unknown link, ...), so
that ``train`` and ``sweep`` refuse such a config before they write anything.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
from pathlib import Path

import torch
from torch import Tensor

from .. import optim
from ..controllers import Controller, LinearPart, registry
from ..controllers.rbfnn import RBFNN
from ..names import MUJOCO_INTEGRATORS
from ..optim.options import check_options
from ..robots import ModelError, RobotError, RobotModel, TwoLinkArm, load_robot, with_model_error
from ..sim.randomize import Ranges, Risk, draw_specs
from ..sim.scenario import Scenario
from ..sim.sensors import Noise, Quantisation
from ..sim.simulation import Rollout, RolloutSpec, Stiffness, plant_stiffness, simulate
from ..sim.trajectory import Trajectory, auto_trajectory, paper_trajectory
from .config import Config, ConfigError, check_choice, check_dof, check_plant, load_config
from .pretrain import PretrainProblem
from .tune import GainSpace, TuneProblem

#: Optimiser runs use seeds seed + 1000 + i (nnbc uses seed + i), so that no optimiser's first
#: candidate is, by construction, one of the nnbc networks it is compared with. Every method
#: gets the same seeds (common random numbers: a fairer comparison of methods).
OPTIMISER_SEED_OFFSET = 1000


class Experiment:
    """The objects a config describes, built once: robot, scenario, trajectory, rollouts."""

    def __init__(self, config: Config) -> None:
        self.config = config
        self.dtype = getattr(torch, config.dtype)
        self.device = config.device
        self.robot = build_robot(config, self.dtype, self.device)
        self.trajectory = build_trajectory(config, self.robot)
        self.scenario = build_scenario(config)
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
            tolerance=sim.tolerance,
            q0=initial_position(config, self.trajectory, self.robot.dof),
            divergence_limit=sim.divergence_limit,
            dtype=self.dtype,
            device=self.device,
        )
        self.gains = config.gains
        n = config.network
        self.problem = PretrainProblem(
            rollout=self.spec.replace(
                scenario=self.scenario.without_events().perfect_loop(), T=config.pretrain.horizon
            ),
            gains=self.gains,
            hidden=n.hidden,
            width_floor=n.width_floor,
            width_range=n.width_range,
            centre_range=n.centre_range,
            weight_range=n.weight_range,
            compile=sim.compile,
            **robust_training(
                config,
                self.spec.replace(
                    scenario=self.scenario.without_events().perfect_loop(),
                    T=config.pretrain.horizon,
                ),
            ),
        )

    def deploy_spec(self, engine: str | None = None) -> RolloutSpec:
        """The full scenario on the config's ``plant`` (``engine``: another of plant.compare):
        the engine, the torque limits and the plant's model error. Pretraining keeps the
        package's unlimited design model, sensing and actuation perfect."""
        from ..plants import plant_spec

        spec = plant_spec(self.spec, self.config.plant, engine)
        return spec.replace(robot=self.plant_robot)

    @functools.cached_property
    def plant_robot(self) -> RobotModel:
        """The deployed plant: the design model with ``plant.model_error`` applied."""
        return plant_robot(self.config, self.robot)

    def deploy(
        self, controller: Controller, batch: int, progress=None, engine: str | None = None
    ) -> Rollout:
        """Run a controller on the full scenario and the config's plant, recording everything."""
        with torch.no_grad():
            spec = self.deploy_spec(engine)
            compile = self.config.sim.compile
            return simulate(controller, spec, batch=batch, progress=progress, compile=compile)

    def tune_problem(
        self, name: str, networks: RBFNN | None = None, default_network: Tensor | None = None
    ) -> TuneProblem:
        """The gain tuning of controller ``name`` (:mod:`arnac_torch.pipeline.tune`): the
        pretraining
        rollout (design model, pretraining horizon) under the plant's torque limits, the
        gains ``tune.gains`` names (default: all the law reads) in ``tune.box``; ``networks``:
        the fixed initial networks of an adaptive law; with ``tune.joint``, ``default_network``
        (a molecule [D]) starts the network part instead."""
        t = self.config.tune
        entry = self.entry(name)
        space = GainSpace.of(t.gains.get(name, entry.gains), self.gains, self.robot.dof, t.box)
        limits = self.deploy_spec("torch").torque_limit
        joint = t.joint and entry.network is not None
        return TuneProblem(
            entry=entry,
            space=space,
            rollout=self.problem.rollout.replace(torque_limit=limits),
            networks=None if joint else networks,
            network=self.problem if joint else None,
            default_network=default_network if joint else None,
            torque_rms_weight=t.torque_rms_weight,
            compile=self.config.sim.compile,
            draws=tuple(d.replace(torque_limit=limits) for d in self.problem.draws),
            risk=self.problem.risk,
        )

    def random_networks(self, seeds: list[int]) -> RBFNN:
        """One uniformly drawn network per seed (the nnbc initialisation), as a population."""
        draws = [self.problem.sample(1, torch.Generator().manual_seed(s)) for s in seeds]
        return self.problem.network(torch.cat(draws))

    def entry(self, name: str) -> registry.Entry:
        """The registry entry of a controller this run may deploy."""
        return registry.lookup(name, self.config.pretrain.methods)

    def controller(self, name: str, network: RBFNN | None = None) -> Controller:
        """The controller ``name`` as this run deploys it: the registry's builder with the
        config's gains on this robot (``network`` for the adaptive ones)."""
        return registry.build(name, self.gains, self.robot, network, self.config.pretrain.methods)

    def linear_part(
        self, name: str, network: RBFNN | None = None, controller: Controller | None = None
    ) -> LinearPart:
        """The stiffness and damping of a controller's linear feedback, per joint (the number
        that explains most of a PD comparison); CTC's gains act through M̂(q(0)). ``controller``:
        the one deployed (a tuned one has its own gains); default: ``name`` at the config's."""
        if controller is None:
            if self.entry(name).network is not None and network is None:
                network = self.problem.network(self.problem.sample(1, torch.Generator()))
            controller = self.controller(name, network)
        q0 = torch.tensor(self.spec.q0, dtype=self.dtype, device=self.device)
        nominal_mass = self.robot.without_friction().mass_matrix(q0)
        return controller.linear_part(self.robot.dof, nominal_mass)


def build_scenario(config: Config) -> Scenario:
    """The scenario section as the simulator's :class:`Scenario` (payload_link is the robot's)."""
    s = config.scenario
    fields = {f.name: getattr(s, f.name) for f in dataclasses.fields(Scenario)}
    fields["noise"] = Noise(**dataclasses.asdict(s.noise))
    fields["quantisation"] = Quantisation(**dataclasses.asdict(s.quantisation))
    return Scenario(**fields)


def plant_robot(config: Config, robot: RobotModel) -> RobotModel:
    """``robot`` with ``plant.model_error``; ConfigError, one line, where it cannot apply."""
    error = ModelError(**dataclasses.asdict(config.plant.model_error))
    try:
        return with_model_error(robot, error)
    except ValueError as exc:
        raise ConfigError(f"config key 'plant.{exc}") from None


def randomize_ranges(config: Config) -> Ranges:
    """``scenario.randomize``'s ranges (its settings left out)."""
    r = dataclasses.asdict(config.scenario.randomize)
    return Ranges(**{f.name: r[f.name] for f in dataclasses.fields(Ranges)})


def robust_training(config: Config, spec: RolloutSpec) -> dict:
    """The draws and the risk measure pretraining and tuning score on (``scenario.randomize``
    with ``draws`` > 0; its own seed): ``draws`` specs of the pretraining ``spec``."""
    r = config.scenario.randomize
    if r.draws == 0:
        return {}
    return {
        "draws": draw_specs(spec, randomize_ranges(config), r.seed, r.draws),
        "risk": Risk(r.objective, r.cvar_alpha),
    }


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
                algorithm=r.algorithm,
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
    (:class:`~arnac_torch.pipeline.config.GainsRule`): m_i = M_ii at the middle of the joint ranges
    (0 for a continuous joint: its limits are ±inf), ω² and 2ω scaled by m_i."""
    rule = config.gains.rule
    if rule is None:
        return
    from ..robots.stiffness import configurations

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
    """The trajectory the config names; ``kind: null`` is the paper's for the builtin
    ``two_link`` (whatever its dynamics class) and ``auto`` for every other robot."""
    t = config.trajectory
    kind = t.kind or ("paper" if config.robot.urdf == "two_link" else "auto")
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


def load(path: str | Path, overrides: list[str] = ()) -> Config:
    """A config file with ``key=value`` overrides, validated and :func:`check` ed: what
    ``train``, ``evaluate`` and ``sweep`` run. Raises ConfigError."""
    config = load_config(path, overrides)
    check(config)
    return config


def import_plugins(config: Config) -> None:
    """Import the config's ``plugins`` (modules that register controllers or optimisers)."""
    for module in config.plugins:
        try:
            importlib.import_module(module)
        except Exception as exc:
            raise ConfigError(
                f"config key 'plugins': cannot import {module!r}: {type(exc).__name__}: {exc}"
            ) from None


def check_names(config: Config) -> None:
    """The names plugins may add, which the schema cannot list: optimisers and their options,
    and controllers (against the registry, after the plugins are imported)."""
    import_plugins(config)
    p = config.pretrain
    valid = optim.methods()
    for name in p.methods:
        check_choice("pretrain.methods", name, valid)
    for group, entries in (("budgets", p.budgets), ("options", p.options)):
        for name in entries:
            check_choice(f"pretrain.{group}", name, valid)
    for name, options in p.options.items():
        try:  # names and values, from the options each optimiser declares (nothing is built)
            check_options(name, options)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"config key 'pretrain.options.{name}': {exc}") from None
    # A method's own controller is deployed by pretraining; its _frozen twin may be listed.
    own = {registry.controller_name(m) for m in p.methods}
    choices = [n for n in registry.names(p.methods) if n not in own]
    for name in config.baselines.controllers:
        if name in choices:
            continue
        key = "config key 'baselines.controllers'"
        if name in own:
            raise ConfigError(
                f"{key}: {name!r} is deployed by pretrain.methods already (its method "
                f"{registry.method_of(name)!r}); list only other controllers here"
            )
        method = registry.method_of(name)
        if registry.Variant.parse(name).frozen and method in valid:
            raise ConfigError(
                f"{key}: {name!r} deploys the network of pretraining method {method!r}, which "
                f"is not in pretrain.methods {p.methods}"
            )
        check_choice("baselines.controllers", name, choices)
    check_tune(config)


def check_tune(config: Config) -> None:
    """The ``tune`` section's names: the method and its options, the controllers (registered,
    deployed by this run, with gains), the gains each tunes and the box's keys."""
    t = config.tune
    if not t.controllers:
        return
    check_choice("tune.method", t.method, optim.methods())
    if t.joint and t.method == "grad":
        raise ConfigError(
            "config key 'tune.joint': joint tuning needs a derivative-free method (acroa, "
            "cmaes, de, random); the network part of the vector has no gradient here"
        )
    for group, names in (("budgets", t.budgets), ("gains", t.gains)):
        for name in names:
            check_choice(f"tune.{group}", name, t.controllers)
    for name, options in t.options.items():
        check_choice("tune.options", name, optim.methods())
        try:
            check_options(name, options)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"config key 'tune.options.{name}': {exc}") from None
    methods = config.pretrain.methods
    deployed = [*config.baselines.controllers, *(registry.controller_name(m) for m in methods)]
    tuned: set[str] = set()
    for name in t.controllers:
        key = "config key 'tune.controllers'"
        try:
            entry = registry.lookup(name, methods, optimisers=optim.methods())
        except ValueError as exc:
            raise ConfigError(f"{key}: {exc}") from None
        if name not in deployed:
            raise ConfigError(
                f"{key}: {name!r} is not deployed by this run, so its default has no row to "
                f"compare with: add it to baselines.controllers (deployed: {', '.join(deployed)})"
            )
        if not entry.gains:
            raise ConfigError(
                f"{key}: controller {name!r} declares no gains to tune (its registry Entry "
                "has gains=())"
            )
        chosen = t.gains.get(name, list(entry.gains))
        for gain_name in chosen:
            if gain_name not in entry.gains:
                raise ConfigError(
                    f"config key 'tune.gains.{name}': controller {name!r} has no gain "
                    f"{gain_name!r} (its gains: {', '.join(entry.gains)})"
                )
        if not chosen:
            raise ConfigError(f"config key 'tune.gains.{name}' is empty")
        tuned.update(chosen)
    for gain_name in t.box:
        if gain_name not in tuned:
            raise ConfigError(
                f"config key 'tune.box.{gain_name}': no controller of tune.controllers tunes "
                f"{gain_name!r} (tuned gains: {', '.join(sorted(tuned))})"
            )
    for gain_name in sorted(tuned):
        value = getattr(config.gains, gain_name)
        if min(value if isinstance(value, tuple) else (value,)) <= 0:
            raise ConfigError(
                f"config key 'gains.{gain_name}' is {value}: tuning searches factors of the "
                f"config's value, which cannot move 0 (set it > 0 or leave {gain_name} out of "
                "tune.gains)"
            )


def check(config: Config) -> None:
    """Raise ConfigError if ``config`` names something unknown or does not fit its robot
    (imports its plugins and loads the URDF, nothing else)."""
    check_names(config)
    robot = build_robot(config)
    fit_to_robot(config, robot)
    trajectory = build_trajectory(config, robot)
    initial_position(config, trajectory, robot.dof)
    try:
        Scenario(disturbance_amplitude=config.scenario.disturbance_amplitude).amplitudes(robot.dof)
    except ValueError as exc:
        raise ConfigError(f"config key 'scenario.disturbance_amplitude': {exc}") from None
    check_plant_section(config, robot)
    engines = (config.plant.engine, *config.plant.compare)
    if plant_robot(config, robot) is not robot and "mujoco" in engines:
        raise ConfigError(
            "config key 'plant.model_error': the mujoco engine steps the URDF as written; "
            "model error applies to the torch plant only (plant.engine: torch, no compare)"
        )


def check_plant_section(config: Config, robot: RobotModel) -> None:
    """The ``plant`` section against the robot and the installed packages."""
    from ..plants import mujoco_missing, torque_limits

    p = config.plant
    check_plant(p, robot.dof, robot.name)
    if "mujoco" in (p.engine, *p.compare):
        missing = mujoco_missing()
        if missing:
            raise ConfigError(missing)
        check_choice(
            "sim.integrator (plant.engine: mujoco)", config.sim.integrator, MUJOCO_INTEGRATORS
        )
        if config.sim.tolerance is not None:
            raise ConfigError(
                "config key 'sim.tolerance': adaptive plant steps need the torch plant; the "
                "MuJoCo plant runs its own step (plant.engine: torch, no mujoco in compare)"
            )
        if config.sim.substeps not in ("auto", 1):
            raise ConfigError(
                "config key 'sim.substeps': the MuJoCo plant runs one step per control period; "
                f"got {config.sim.substeps!r} (use 1 or auto)"
            )
    try:
        torque_limits(robot, p.torque_limits)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"config key 'plant.torque_limits': {exc}") from None
