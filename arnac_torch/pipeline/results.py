"""What a run's ``metrics.json`` holds, as typed results: the schema of that file.

``train`` and ``evaluate`` build a :class:`RunMetrics` and write it with
:meth:`RunMetrics.to_json`; ``report/`` and the sweep read it back with
:meth:`RunMetrics.from_json`. The JSON Schema shipped in the package
(``arnac_torch/pipeline/metrics.schema.json``, :data:`SCHEMA_ID`) is generated from these classes
by :func:`json_schema` (``python -m arnac_torch.pipeline.results`` rewrites it); every field's
description is its attribute docstring below, unit included.

Conventions of the file: per-joint lists have n entries in the robot's joint order; a value
that is not finite in the run (a diverged J or RMSE, a step limit of "any size") is written as
``null`` (JSON has no inf); times are seconds of simulated time unless a field says wall
seconds. A key that only some runs have (``seeds``, ``joint_limit_exit``, ``linear_part``,
``tune``, ``compare``, ``checkpoints``, ``stiffness``) is absent where it does not apply, as
SPEC §7 has it.

Why over 500 lines: it is the whole output schema, every metrics.json field with its unit.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import ConfigDict, TypeAdapter, ValidationError, with_config

#: The version of the metrics.json layout; bump it when a field changes meaning or goes.
SCHEMA_VERSION = "1.0.0"
#: The schema's ``$id`` (a name, not a page to fetch).
SCHEMA_ID = f"urn:arnac-torch:metrics-json:{SCHEMA_VERSION}"
#: The generated schema, shipped in the package (pyproject package-data).
SCHEMA_FILE = Path(__file__).with_name("metrics.schema.json")


class MetricsError(ValueError):
    """A metrics.json that does not fit :class:`RunMetrics`: one line, the first wrong field."""


def _one_line(exc: ValidationError, where: str) -> MetricsError:
    errors = exc.errors()
    first = errors[0]
    place = ".".join(str(p) for p in first["loc"]) or "(top level)"
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return MetricsError(f"{where}: {place}: {first['msg']}{more}")


_CONFIG = ConfigDict(use_attribute_docstrings=True, extra="forbid")


def _plain(value: Any) -> Any:
    """``value`` as JSON data: dataclasses as objects without the keys they omit, and every
    non-finite float as None (a diverged run's J or RMSE; readers find why in ``diverged_at``)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        skip = value.omitted() if hasattr(value, "omitted") else set()
        return {
            f.name: _plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if f.name not in skip
        }
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _none_fields(obj: Any, names: tuple[str, ...]) -> set[str]:
    return {n for n in names if getattr(obj, n) is None}


# -- a deployed controller ----------------------------------------------------------------------
@with_config(_CONFIG)
@dataclass(kw_only=True)
class PlantInfo:
    """The plant one controller was deployed on."""

    engine: str
    """The simulator: ``torch`` (this package's batched model) or ``mujoco``."""
    friction: str
    """``sgn`` (viscous + Coulomb sgn(q̇) applied as a torque) or ``native`` (MuJoCo's own)."""
    integrator: str
    """The plant's integrator (``rk4``, ``euler``, ``implicit_euler``, ...)."""
    torque_limits: list[float | None] | None
    """|τ| bound per joint, N·m (null entry: that joint unbounded); null: no limits."""
    joint_limits: Literal["off", "reported", "enforced"]
    """The URDF position ranges: ``off``; ``reported`` (torch: only the first exit is timed);
    ``enforced`` (MuJoCo: a soft constraint)."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class LinearPart:
    """The stiffness and damping of a law's linear feedback, per joint: what explains most of a
    comparison with PD."""

    stiffness: list[float]
    """Torque per rad of tracking error, per joint, N·m/rad (CTC: through M̂(q(0)))."""
    damping: list[float]
    """Torque per rad/s of tracking-error rate, per joint, N·m·s/rad."""
    form: str
    """The gains they were read from, e.g. ``K_p, K_d`` (PD) or ``KΛ, K`` (eq. 20)."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class ControllerResult:
    """One controller deployed on the full scenario (one robot, or one per seed)."""

    diverged_at: list[float | None]
    """Per deployed robot (seed), the simulated time its state left the envelope, s; null: it
    never did."""
    rmse: list[float] | None
    """RMSE of the tracking error (eq. 31) per joint, rad; for several seeds the mean over the
    seeds that did not diverge; null: every seed diverged."""
    seeds: list[int] | None = None
    """The seeds of a population controller (one network per seed); absent for one robot."""
    rmse_std: list[float] | None = None
    """Sample standard deviation (n − 1) of the RMSE over the non-diverged seeds, per joint, rad;
    null with fewer than two such seeds; present with ``seeds``."""
    rmse_per_seed: list[list[float] | None] | None = None
    """RMSE per seed and joint, rad (null: that seed diverged); present with ``seeds``."""
    plant: PlantInfo
    """The plant it ran on."""
    saturation: list[float] | None
    """Fraction (0–1) of the samples with |τ| at the torque limit, per joint, over every seed
    (0 for an unlimited joint); null: the plant has no torque limits."""
    peak_torque: list[float]
    """Largest |τ| applied over every sample and seed, per joint, N·m."""
    joint_limit_exit: list[float | None] | None = None
    """Per joint, the time of the first sample outside the URDF range, earliest over the seeds,
    s (null: never); present only with ``plant.joint_limits``."""
    linear_part: LinearPart | None = None
    """The law's linear feedback (train's rows on the run's plant only)."""
    margins: Margins | None = None
    """Its delay margin, noise sensitivity and failure rate (``margins.enabled``)."""
    discretisation: DiscretisationError | None = None
    """Its RMSE against a finer plant step (``sim.reference_substeps``); absent without."""

    def omitted(self) -> set[str]:
        names = ("joint_limit_exit", "linear_part", "margins", "discretisation")
        skip = _none_fields(self, names)
        if self.seeds is None:  # the seed statistics come with the seeds, or not at all
            skip |= {"seeds", "rmse_std", "rmse_per_seed"}
        return skip

    @property
    def runs(self) -> int:
        """Deployed robots (1, or one per seed)."""
        return len(self.diverged_at)

    @property
    def diverged_runs(self) -> int:
        """How many of them diverged."""
        return sum(t is not None for t in self.diverged_at)

    @property
    def first_divergence(self) -> float | None:
        """The earliest divergence time, s (None: none diverged)."""
        times = [t for t in self.diverged_at if t is not None]
        return min(times) if times else None


# -- pretraining and tuning -----------------------------------------------------------------------
@with_config(_CONFIG)
@dataclass(kw_only=True)
class OptimiserHistory:
    """One optimiser seed's progress, one entry per evaluated population."""

    evaluations: list[int]
    """Objective rows evaluated so far (the default point's row included in tuning)."""
    best: list[float | None]
    """Best J so far, rad² (plus the torque term in tuning); null: nothing finite yet."""
    seconds: list[float] | None = None
    """Wall seconds since the start of the run (pretraining only; the seeds run in lockstep, so
    this is their shared time)."""

    def omitted(self) -> set[str]:
        return _none_fields(self, ("seconds",))


@with_config(_CONFIG)
@dataclass(kw_only=True)
class PretrainResult:
    """One pretraining method (``pretrain.<method>``): its seeds' runs on the design model."""

    best_objective: float | None
    """The lowest J = mean ‖ε‖²/2 over the samples [rad²] of its seeds (the checkpoint's);
    null: every candidate diverged."""
    evaluations: int
    """Objective rows evaluated, all seeds together."""
    seconds: float
    """Wall seconds of the stage (all seeds, in lockstep)."""
    objective_per_seed: list[float | None]
    """Best J of each seed, rad²."""
    evaluations_per_seed: list[int]
    """Objective rows each seed evaluated (may exceed the budget by part of its last
    population, arnac_torch.optim's budget rule)."""
    backward_passes_per_seed: list[int]
    """Forward + backward passes of the gradient method per seed (0 for the other methods)."""
    budget_per_seed: int
    """The budget in objective evaluations per seed."""
    seeds: list[int]
    """The optimiser seeds (seed + 1000 + i)."""
    best_seed: int
    """The seed whose network the checkpoint keeps (lowest J: what a designer knows)."""
    history_per_seed: list[OptimiserHistory]
    """Each seed's progress."""
    checkpoint: str | None = None
    """The checkpoint file in the run directory (``rbf_<controller>.pt``); null: not written
    (every candidate diverged)."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class TuneResult:
    """One controller's gain tuning (``tune.<controller>``)."""

    method: str
    """The optimiser."""
    budget_per_seed: int
    """Objective evaluations per seed, the default gains' row included."""
    seeds: list[int]
    """The tuning seeds (seed + 2000 + i)."""
    evaluations_per_seed: list[int]
    """Objective rows each seed evaluated."""
    objective_per_seed: list[float | None]
    """Best J of each seed (rad², + w · RMS τ with a torque weight); null: diverged."""
    default_objective: float | None
    """J of the config's gains; null: outside the box or diverged."""
    kept_default_per_seed: list[bool]
    """Per seed: no candidate beat the default gains."""
    best_seed: int
    """The seed whose gains are deployed as ``<controller>_tuned``."""
    best_objective: float | None
    """Its J (rad², + w · RMS τ); null: every candidate diverged (nothing deployed)."""
    gains: dict[str, float | list[float]]
    """The tuned gains, as config values (a list per joint, a number for a scalar gain)."""
    default_gains: dict[str, float | list[float]]
    """The config's gains, in the same form."""
    box: dict[str, list[float]]
    """Per gain, the [low, high] factors of its config value that were searched (log-uniform)."""
    on_edge: dict[str, list[bool]]
    """Per gain and entry: the tuned value sits on the box's edge (the box decided)."""
    torque_limits: list[float | None] | None
    """|τ| bound per joint during tuning, N·m (null entry: unbounded); null: none."""
    torque_rms_weight: float
    """w of J + w · RMS τ, rad²/(N·m) (0: the torque enters only through the limits)."""
    horizon: float
    """Simulated time of each tuning rollout, s."""
    joint: bool
    """An adaptive law's initial network was tuned with its gains, in one vector."""
    history_per_seed: list[OptimiserHistory]
    """Each seed's progress."""
    checkpoint: str | None = None
    """The tuned controller's checkpoint file; absent when every candidate diverged."""
    seconds: float
    """Wall seconds of this controller's tuning and deployment."""

    def omitted(self) -> set[str]:
        return _none_fields(self, ("checkpoint",))


# -- the run --------------------------------------------------------------------------------------
@with_config(_CONFIG)
@dataclass(kw_only=True)
class RobotInfo:
    """The robot every controller ran on."""

    name: str
    """Its name (``two_link``, ``panda``, a URDF's robot name)."""
    urdf: str
    """``robot.urdf`` of the config: a builtin name or a file path."""
    end_link: str
    """The link whose origin is the end effector."""
    dof: int
    """n, the actuated joints."""
    joint_names: list[str]
    """The joints, in the order of every per-joint list."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class ScenarioInfo:
    """The full scenario's perturbations (the config's ``scenario`` section)."""

    friction: bool
    """Viscous + Coulomb friction in the plant from t = 0."""
    payload_time: float | None
    """When the payload is added, s; null: never."""
    payload_mass: float
    """The payload, kg (a point mass at the payload link's origin)."""
    payload_link: str | None
    """The link carrying it; null: the end link."""
    disturbance_time: float | None
    """When the sinusoidal disturbance torque starts, s; null: never."""
    disturbance_amplitude: float | list[float]
    """Its amplitude a_i per joint, N·m (one number: every joint), in u_i = a_i cos(w t) for
    odd i and a_i sin(w t) for even i."""
    disturbance_frequency: float
    """Its angular frequency, rad/s."""
    noise: NoiseInfo | None = None
    """The measurement noise the controllers read; absent where the sensors are exact."""
    quantisation: QuantisationInfo | None = None
    """The encoder quantisation of q; absent where there is none."""
    delay: int = 0
    """The actuation delay, control periods (τ computed at t_k acts over [t_{k+d}, t_{k+d+1}),
    zero torque before the first); 0: none."""

    randomize: RandomizeInfo | None = None
    """The ranges of the scenario distribution; absent where nothing is randomised."""

    def omitted(self) -> set[str]:
        found = _none_fields(self, ("noise", "quantisation", "randomize"))
        return found | ({"delay"} if self.delay == 0 else set())

    @classmethod
    def of(cls, section: Any) -> ScenarioInfo:
        """From the config's ``scenario`` section (the sensors' keys only where they act)."""
        fields = dataclasses.asdict(section)
        noise, quantisation = fields.pop("noise"), fields.pop("quantisation")
        ranges = fields.pop("randomize")
        on = any(_levels(noise[k]) for k in ("q", "qd"))
        settings = ("seed", "draws", "objective", "cvar_alpha")
        randomised = any(v is not None for k, v in ranges.items() if k not in settings)
        return cls(
            **fields,
            noise=NoiseInfo(**noise) if on else None,
            quantisation=QuantisationInfo(**quantisation) if _levels(quantisation["q"]) else None,
            randomize=RandomizeInfo(**ranges) if randomised else None,
        )


def _levels(value: float | list[float] | tuple[float, ...]) -> bool:
    """Whether a per-joint level (a σ, a resolution) is on for any joint."""
    return any(v != 0 for v in (value if isinstance(value, (list, tuple)) else (value,)))


@with_config(_CONFIG)
@dataclass(kw_only=True)
class NoiseInfo:
    """White Gaussian noise on what the controller reads (the RMSE is on the true state)."""

    q: float | list[float]
    """σ of the joint-angle noise, rad (one number: every joint)."""
    qd: float | list[float]
    """σ of the joint-velocity noise, rad/s (one number: every joint)."""
    seed: int
    """The series' seed; robot b of a batch reads the stream (seed, b)."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class QuantisationInfo:
    """The encoder quantisation of the q the controller reads."""

    q: float | list[float]
    """The resolution, rad per count (one number: every joint; 0: that joint exact)."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class RandomizeInfo:
    """Uniform ranges [low, high] of a scenario distribution; null: the term as configured."""

    mass: list[float] | None = None
    """Factor of each link's mass (one draw per link)."""
    com: list[float] | None = None
    """Factor of each link's centre-of-mass offset (one draw per link)."""
    inertia: list[float] | None = None
    """Factor of each link's rotational inertia (one draw per link)."""
    viscous: list[float] | None = None
    """Factor of each joint's viscous friction (one draw per joint)."""
    coulomb: list[float] | None = None
    """Factor of each joint's Coulomb friction (one draw per joint)."""
    noise_q: list[float] | None = None
    """σ of the q noise, rad."""
    noise_qd: list[float] | None = None
    """σ of the q̇ noise, rad/s."""
    delay: list[float] | None = None
    """The actuation delay, periods (whole numbers low..high)."""
    payload_mass: list[float] | None = None
    """The payload, kg."""
    payload_time: list[float] | None = None
    """When the payload appears, s."""
    disturbance_amplitude: list[float] | None = None
    """Factor of the configured disturbance amplitudes."""
    seed: int = 0
    """The draws' seed."""
    draws: int = 0
    """K, the draws pretraining and tuning scored each candidate on; 0: the nominal model."""
    objective: Literal["mean", "cvar"] = "mean"
    """J over the K draws: their mean, or the CVaR (the mean of the worst ⌈α·K⌉)."""
    cvar_alpha: float = 0.25
    """α of the CVaR."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class DelayMargin:
    """The largest actuation delay d such that at every delay up to d each seed stays finite
    with each joint's RMSE at most the bound: every d rolled out where the rollouts share a
    batch (the torch plant at fixed steps), by bisection elsewhere (which assumes failure,
    once reached, persists)."""

    periods: int | None
    """The margin, control periods; null: the controller fails without delay."""
    seconds: float | None
    """The margin, s (periods × dt)."""
    censored: bool
    """True: it passed at delay_max, so the margin is at least ``periods``."""
    tried: list[int]
    """The delays rolled out, periods, in the order tried (every d from 0 where the rollouts
    share a batch)."""
    worst_rmse: list[float | None]
    """At each tried delay, the largest RMSE over joints and seeds, rad; null: diverged."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class NoiseSensitivity:
    """The RMSE against the measurement noise level (the RMSE on the true state)."""

    sigma_q: list[float]
    """The σ of the q noise at each level, rad."""
    sigma_qd: list[float]
    """The σ of the q̇ noise at each level, rad/s."""
    rmse: list[list[float] | None]
    """At each level, the RMSE per joint (mean over the seeds that did not diverge), rad;
    null: every seed diverged."""
    diverged: list[float]
    """At each level, the fraction of the seeds that diverged."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class FailureRate:
    """The fraction of rollouts over held-out draws of scenario.randomize that diverged or
    had a joint's RMSE above the bound."""

    rate: float
    """failed / rollouts."""
    failed: int
    """Rollouts that failed (diverged or above the bound)."""
    diverged: int
    """Of those, the ones that left the envelope."""
    rollouts: int
    """Draws × seeds."""
    draws: int
    """Scenario draws."""
    seed: int
    """The draws' seed (held out from the training draws')."""
    worst_rmse: list[float | None]
    """Each rollout's largest joint RMSE, rad, draw-major (draw 0's seeds first); null:
    diverged."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class Margins:
    """How close to failure one controller runs (``margins`` section)."""

    horizon: float
    """Each margin rollout's horizon, s."""
    rmse_bound: float
    """A rollout fails where a joint's RMSE exceeds this, rad (or it diverges)."""
    delay: DelayMargin
    """The delay margin."""
    noise: NoiseSensitivity
    """The noise-sensitivity curve."""
    failure: FailureRate | None = None
    """The failure rate; absent without scenario.randomize ranges or with margins.draws 0."""
    seconds: float
    """Wall seconds of this controller's margin rollouts."""

    def omitted(self) -> set[str]:
        return _none_fields(self, ("failure",))


@with_config(_CONFIG)
@dataclass(kw_only=True)
class DiscretisationError:
    """The deployed RMSE at the run's plant step against a rerun at a finer one (the same
    integrator, ``sim.reference_substeps`` times the substeps): what the step alone moves."""

    reference_substeps: int
    """Plant substeps per control period of the reference rerun."""
    rmse_reference: list[float] | None
    """The reference's RMSE per joint (mean over the seeds that did not diverge), rad; null:
    every seed diverged."""
    relative_error: list[float] | None
    """|RMSE − RMSE_reference| / RMSE_reference per joint; null where either diverged."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class ModelErrorInfo:
    """The deployed plant against the design model (CTC's and the pretraining's model): scale
    factors, 1 = as modelled (one number: every link / joint)."""

    mass: float | list[float]
    """Factor of each link's mass (a payload event adds on top)."""
    com: float | list[float]
    """Factor of each link's centre-of-mass offset in its frame."""
    inertia: float | list[float]
    """Factor of each link's rotational inertia about its centre of mass."""
    viscous: float | list[float]
    """Factor of each joint's viscous friction coefficient."""
    coulomb: float | list[float]
    """Factor of each joint's Coulomb friction coefficient."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class ClosedLoopRates:
    """The fastest |eigenvalue| of each linear feedback's linearised closed loop at the middle of
    the joint ranges: what the controller, sampled every dt, has to keep up with."""

    ctc: float
    """CTC's linear part, 1/s."""
    pd: float
    """PD's K_p, K_d, 1/s."""
    linear: float
    """The adaptive law's linear part KΛ, K, 1/s."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class StiffnessInfo:
    """The plant's fastest damped mode and the plant step it needs."""

    rate: float
    """The largest eigenvalue of M(q)⁻¹D over the configurations tried, 1/s (0: no damping)."""
    joint: str | None
    """The joint that dominates that mode; null: no damping."""
    integrator: str
    """The plant's integrator."""
    stable_step: float | None
    """The largest plant step the integrator is stable with on that mode, s; null: any."""
    needed_step: float | None
    """The step ``sim.substeps: auto`` keeps to (a margin below ``stable_step``), s; null: any."""
    substeps: int
    """Plant steps per control period in use."""
    dt: float
    """The control period, s."""
    plant_step: float
    """dt / substeps, s."""
    closed_loop_rate: ClosedLoopRates
    """The controllers' closed-loop rates at the config's gains."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class SimInfo:
    """The simulation settings of the full scenario."""

    T: float
    """The horizon, s."""
    dt: float
    """The control period (and sample spacing of eq. 31), s."""
    integrator: str
    """The plant's integrator."""
    dtype: str
    """The torch dtype of the simulation (``float64``, ``float32``)."""
    tolerance: float | None = None
    """The adaptive plant steps' tolerance (``sim.tolerance``), rad; absent: fixed steps."""

    def omitted(self) -> set[str]:
        return _none_fields(self, ("tolerance",))


@with_config(_CONFIG)
@dataclass(kw_only=True)
class Versions:
    """The software that wrote the file."""

    arnac_torch: str
    """This package's version."""
    torch: str
    """PyTorch's version."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class CheckpointSource:
    """Where ``evaluate`` read one controller from."""

    path: str
    """The checkpoint file, as given on the command line."""
    dt: float | None
    """The control period it was trained with, s; null: not recorded."""


@with_config(_CONFIG)
@dataclass(kw_only=True)
class RunMetrics:
    """A run's ``metrics.json`` (train and evaluate)."""

    SCHEMA_VERSION: ClassVar[str] = SCHEMA_VERSION

    controllers: dict[str, ControllerResult]
    """Every deployed controller by name (``ctc``, ``pd``, ``nnbc``, ``arnac``, ``grad``,
    ``<name>_tuned``, ...), on the run's plant."""
    pretrain: dict[str, PretrainResult]
    """Every pretraining method by name (``acroa``, ``grad``, ...); empty for ``evaluate``."""
    timings: dict[str, float]
    """Wall seconds per stage (``baselines``, each method, ``tune``, ``deploy``, ``outputs``)
    and ``total``."""
    robot: RobotInfo
    """The robot (name, URDF, end link, joints)."""
    scenario: ScenarioInfo
    """The full scenario's perturbations."""
    model_error: ModelErrorInfo | None = None
    """The plant's model error (``plant.model_error``); absent where the plant is the model."""
    stiffness: StiffnessInfo | None = None
    """The plant's stiffness and the substeps it ran with."""
    checkpoints: dict[str, CheckpointSource] | None = None
    """``evaluate``: where each controller came from; absent for ``train``."""
    compare: dict[str, dict[str, ControllerResult]] | None = None
    """``plant.compare``: per other engine, every controller deployed on it; absent without."""
    tune: dict[str, TuneResult] | None = None
    """The gain tuning per controller; absent without ``tune.controllers``."""
    sim: SimInfo
    """The simulation settings."""
    versions: Versions
    """The versions of arnac_torch and torch that wrote the file."""

    def omitted(self) -> set[str]:
        return _none_fields(self, ("stiffness", "tune", "compare", "checkpoints", "model_error"))

    # -- reading and writing
    def to_dict(self) -> dict[str, Any]:
        """The JSON data of metrics.json (non-finite floats as None, absent keys left out)."""
        return _plain(self)

    def to_json(self) -> str:
        """The text of metrics.json."""
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"

    @classmethod
    def from_dict(cls, data: Any) -> RunMetrics:
        """Validated against these classes; raises :class:`MetricsError` naming the first
        wrong field."""
        try:
            return _adapter().validate_python(data)
        except ValidationError as exc:
            raise _one_line(exc, "metrics") from None

    @classmethod
    def from_json(cls, path: str | Path) -> RunMetrics:
        """Read a run's metrics.json (or the run directory holding it); raises OSError or
        :class:`MetricsError`."""
        path = Path(path)
        if path.is_dir():
            path = path / "metrics.json"
        try:
            return _adapter().validate_json(path.read_bytes())
        except ValidationError as exc:
            raise _one_line(exc, str(path)) from None

    # -- what the reports ask of a run
    @property
    def joints(self) -> int:
        """n, from the per-joint lists; ``robot.dof`` when every controller diverged."""
        lengths = set()
        for name, c in self.controllers.items():
            lists = [c.rmse, c.rmse_std, *(c.rmse_per_seed or [])]
            found = {len(v) for v in lists if v is not None}
            if len(lengths | found) > 1:
                raise ValueError(f"controller {name!r}: rmse lists of different lengths")
            lengths |= found
        return lengths.pop() if lengths else self.robot.dof

    def engine(self) -> str:
        """The engine of the run's plant."""
        plants = [c.plant.engine for c in self.controllers.values()]
        return plants[0] if plants else "?"


@cache
def _adapter() -> TypeAdapter:
    return TypeAdapter(RunMetrics)


def json_schema() -> dict[str, Any]:
    """The JSON Schema of metrics.json, generated from :class:`RunMetrics` (draft 2020-12)."""
    schema = _adapter().json_schema()
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "version": SCHEMA_VERSION,
        **schema,
    }


def schema_text() -> str:
    """The shipped schema file's text."""
    return json.dumps(json_schema(), indent=2, ensure_ascii=False) + "\n"


def write_schema(path: Path = SCHEMA_FILE) -> Path:
    """Regenerate the shipped schema (after a change to these classes)."""
    path.write_text(schema_text(), encoding="utf-8")
    return path


if __name__ == "__main__":
    print(f"wrote {write_schema()}")
