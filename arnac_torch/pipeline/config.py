"""The experiment's configuration: one schema, declared once, with its defaults and descriptions.

Every section is a pydantic dataclass (``extra="forbid"``): the types, the ranges and the names a
key admits are declared on the field, the checks that relate two keys on the section, and
:func:`from_dict` turns pydantic's first error into one readable line (:class:`ConfigError`)
that names the key (and the closest valid key for a typo). Defaults are the paper's experiment
(SPEC §1–§6); a YAML file overrides any subset, ``--set key=value`` too, through the same schema.
:func:`json_schema` is the schema as JSON Schema, every key with its description.

What only the robot can tell (a list of the wrong length, an unknown link) and the names that
plugins may add (controllers, optimisers) are checked by
:func:`arnac_torch.pipeline.experiment.check`. The module imports no torch (a test checks).

Why over 500 lines: it is the whole input schema, every key's type, range and description
declared once, on the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
from dataclasses import field
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    AfterValidator,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainValidator,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    TypeAdapter,
    ValidationError,
    model_validator,
)
from pydantic.dataclasses import dataclass

from .. import names, paper


class ConfigError(ValueError):
    """A configuration the experiment cannot run; the message is meant for the user."""


class _Rule(ValueError):
    """A value a key does not admit: ``tail`` follows the key in the message (``" must be a
    number, got 'x'"``); ``suffix`` names an element (``"[1]"``)."""

    def __init__(self, tail: str, suffix: str = "") -> None:
        super().__init__(tail)
        self.tail, self.suffix = tail, suffix


# -- the value types ---------------------------------------------------------------------------
def _describe(text: str) -> Any:
    return Field(description=text)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _shown(value: Any) -> Any:
    """A value as the messages show it: numbers and lists as written, text quoted."""
    if isinstance(value, tuple):
        return list(value)
    return value if _is_number(value) or isinstance(value, list) else repr(value)


def _number(value: Any, suffix: str = "") -> float:
    if not _is_number(value):
        raise _Rule(f" must be a number, got {value!r}", suffix)
    return float(value)


def _number_list(value: Any, length: int | None = None) -> tuple[float, ...]:
    if length is not None and (not isinstance(value, (list, tuple)) or len(value) != length):
        raise _Rule(f" must be a list of {length} numbers, got {value!r}")
    if not isinstance(value, (list, tuple)) or not value:
        raise _Rule(f" must be a list of numbers, got {value!r}")
    return tuple(_number(v, f"[{i}]") for i, v in enumerate(value))


def _list_of(length: int | None = None) -> PlainValidator:
    return PlainValidator(lambda v: _number_list(v, length), json_schema_input_type=list[float])


def _per_joint(value: Any) -> float | tuple[float, ...]:
    if isinstance(value, (list, tuple)):
        return _number_list(value)
    if not _is_number(value):
        raise _Rule(f" must be a number or a list of numbers, got {value!r}")
    return float(value)


#: A number.
Real = StrictFloat
#: A whole number (not a bool, not 2.0).
Integer = StrictInt
#: A list of numbers (one per joint), as a tuple of floats.
Numbers = Annotated[tuple[float, ...], _list_of()]
#: Two numbers.
Pair = Annotated[tuple[float, float], _list_of(2)]
#: Three numbers.
Triple = Annotated[tuple[float, float, float], _list_of(3)]
#: A per-joint setting: one number for every joint, or a list with one entry per joint.
PerJoint = Annotated[
    float | tuple[float, ...],
    PlainValidator(_per_joint, json_schema_input_type=float | list[float]),
]


def _positive(value: float | tuple[float, ...]) -> float | tuple[float, ...]:
    if min(value if isinstance(value, tuple) else (value,)) <= 0:
        raise _Rule(f" must be positive, got {_shown(value)}")
    return value


#: A per-joint gain: every entry > 0.
PositivePerJoint = Annotated[PerJoint, AfterValidator(_positive)]


def _nonnegative(value: float | tuple[float, ...]) -> float | tuple[float, ...]:
    if min(value if isinstance(value, tuple) else (value,)) < 0:
        raise _Rule(f" must be >= 0, got {_shown(value)}")
    return value


#: A per-joint level (a noise σ, a resolution): every entry >= 0.
NonNegativePerJoint = Annotated[PerJoint, AfterValidator(_nonnegative)]


def choice_error(value: Any, valid) -> str:
    """The tail of a message for a name not among ``valid`` (with the closest as a hint)."""
    close = difflib.get_close_matches(str(value), list(valid), n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return f": unknown name {value!r}; {hint}valid: {', '.join(valid)}"


def _one_of(valid: tuple[str, ...]):
    def check(value: str) -> str:
        if value not in valid:
            raise _Rule(choice_error(value, valid))
        return value

    return AfterValidator(check)


def OneOf(valid: tuple[str, ...]) -> Any:  # noqa: N802 - a type
    """A name among ``valid`` (a str; a JSON Schema enum)."""
    return Annotated[StrictStr, _one_of(valid), Field(json_schema_extra={"enum": list(valid)})]


def _interval(low: float, high: float, *, open_low: bool, open_high: bool):
    text = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"

    def check(value: float) -> float:
        above = value > low if open_low else value >= low
        below = value < high if open_high else value <= high
        if not (above and below):
            raise _Rule(f" must be in {text}, got {_shown(value)}")
        return value

    return AfterValidator(check)


def _repeats(what: str = "a name"):
    def check(value: list) -> list:
        if len(set(value)) != len(value):
            raise _Rule(f" repeats {what}")
        return value

    return AfterValidator(check)


def _none_is_empty(value: Any) -> Any:
    """A section (or mapping) whose settings are all commented out reads as empty."""
    return {} if value is None else value


def _options(value: Any) -> Any:
    """Per-method option mappings: ``acroa:`` alone (null) is no option."""
    if not isinstance(value, dict):
        return value
    for name, options in value.items():
        if not isinstance(options, dict | None):
            raise _Rule(" must be a mapping of options", f".{name}")
    return {k: ({} if v is None else v) for k, v in value.items()}


#: Method -> its options (checked against the optimiser's own: experiment.check).
OptionsByMethod = Annotated[
    dict[StrictStr, dict[StrictStr, Any]],
    BeforeValidator(_options),
    BeforeValidator(_none_is_empty),
]


def _section(cls):
    """A config section: a pydantic dataclass that refuses unknown keys."""
    return dataclass(config=ConfigDict(extra="forbid"))(cls)


def _whole_steps(duration: float, dt: float) -> bool:
    steps = round(duration / dt)
    return math.isclose(steps * dt, duration, rel_tol=1e-9, abs_tol=1e-12)


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


# -- the sections ------------------------------------------------------------------------------
def _substeps(value: Any) -> int | str:
    if value == "auto" or (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
        return value
    raise _Rule(f" must be auto or a whole number >= 1, got {value!r}")


def _compile(value: Any) -> bool | str:
    if value == "auto" or isinstance(value, bool):
        return value
    raise _Rule(f" must be auto, true or false, got {value!r}")


@_section
class SimConfig:
    T: Annotated[Real, Field(gt=0), _describe("s, the simulated time (the paper's figures)")] = (
        paper.T
    )
    dt: Annotated[Real, Field(gt=0), _describe("s, the control period (SPEC §2)")] = paper.DT
    integrator: Annotated[
        OneOf(names.INTEGRATORS),
        _describe(
            "rk4 | euler | implicit_euler (implicit in the joint damping) | rk4_stick_slip "
            "(RK4 with Coulomb friction's stick and slide held over each step, crossings "
            "located: converges where rk4 chatters)"
        ),
    ] = "rk4"
    substeps: Annotated[
        int | Literal["auto"],
        PlainValidator(_substeps, json_schema_input_type=int | Literal["auto"]),
        _describe(
            "plant steps per control period (τ held, samples at dt); auto: the fewest that are "
            "stable with margin on the robot's damping (1 for the paper's arm)"
        ),
    ] = "auto"
    divergence_limit: Annotated[
        Real, Field(gt=0), _describe("rad, rad/s: |q| or |q̇| beyond this marks a robot diverged")
    ] = 1e3
    compile: Annotated[
        bool | Literal["auto"],
        PlainValidator(_compile, json_schema_input_type=bool | Literal["auto"]),
        _describe(
            "torch.compile the rollouts: true, false or auto (a rule on the work, sim/compiled.py)"
        ),
    ] = "auto"
    reference_substeps: Annotated[
        Integer | None,
        Field(ge=2),
        _describe(
            "report each deployed row's discretisation error: its RMSE against a rerun with "
            "this many times the plant substeps (e.g. 40); null: not measured"
        ),
    ] = None
    tolerance: Annotated[
        Real | None,
        Field(gt=0),
        _describe(
            "rad: adaptive plant steps (step doubling, for Coulomb friction's jumps) with this "
            "tolerance on |Δq| and dt·|Δq̇| per step; null: sim.substeps fixed steps"
        ),
    ] = None

    @model_validator(mode="after")
    def _steps(self) -> SimConfig:
        _check(
            self.tolerance is None or self.compile is not True,
            "config key 'sim.tolerance': adaptive plant steps run eagerly (their number depends "
            "on the state); set sim.compile: auto or false",
        )
        _check(self.dt <= self.T, f"config key 'sim.T' must be >= sim.dt ({self.dt}), got {self.T}")
        _check(
            _whole_steps(self.T, self.dt),
            f"config key 'sim.T' ({self.T}) must be a whole number of steps of sim.dt ({self.dt})",
        )
        return self


@_section
class RobotConfig:
    """The plant. Defaults: the paper's two-link arm (Table 1) with q(0) = [0.6, 0.4]."""

    urdf: Annotated[
        StrictStr,
        _describe(
            "a builtin robot name (two_link, panda, ur5, ...: arnac_torch.robots.BUILTIN_ROBOTS) "
            "or a .urdf path (a relative one: from the config's folder)"
        ),
    ] = "two_link"
    end_link: Annotated[
        StrictStr | None,
        _describe("the chain is root -> end_link; null: the builtin's, or the tip of one chain"),
    ] = None
    gravity: Annotated[Triple, _describe("m/s², in the root link's frame")] = (0.0, 0.0, -9.81)
    q0: Annotated[
        Numbers | None, _describe("rad, q(0) per joint; null: q_d(0) + trajectory.q0_offset")
    ] = paper.Q0
    viscous: Annotated[
        PerJoint | None, _describe("N·m·s/rad, friction override (eq. 28); null: URDF damping")
    ] = None
    coulomb: Annotated[
        PerJoint | None, _describe("N·m, Coulomb friction override; null: URDF friction")
    ] = None
    dynamics: Annotated[
        OneOf(names.DYNAMICS),
        _describe("auto: the closed form for two_link, rigid_body otherwise; rigid_body: always"),
    ] = "auto"
    algorithm: Annotated[
        OneOf(names.ALGORITHMS),
        _describe(
            "rigid-body forward dynamics: crba (the mass matrix) or aba (articulated bodies)"
        ),
    ] = "crba"


@_section
class NoiseConfig:
    """White Gaussian measurement noise the controller reads (the RMSE stays on the true q)."""

    q: Annotated[NonNegativePerJoint, _describe("rad, σ of the q noise (one per joint or one)")] = (
        0.0
    )
    qd: Annotated[
        NonNegativePerJoint, _describe("rad/s, σ of the q̇ noise (one per joint or one)")
    ] = 0.0
    seed: Annotated[
        Integer, _describe("the noise series' seed (robot b of a batch: the stream (seed, b))")
    ] = 0


@_section
class QuantisationConfig:
    """Encoder quantisation of the q the controller reads: a pointwise round."""

    q: Annotated[
        NonNegativePerJoint, _describe("rad per count, the encoder resolution (0: none)")
    ] = 0.0


def _range(value: Any) -> tuple[float, float] | None:
    if value is None:
        return None
    low, high = _number_list(value, 2)
    if not low <= high:
        raise _Rule(f" must be [low, high] with low <= high, got {_shown(value)}")
    return low, high


#: A range [low, high], or null (not randomised).
Range = Annotated[
    tuple[float, float] | None,
    PlainValidator(_range, json_schema_input_type=list[float] | None),
]


@_section
class RandomizeConfig:
    """A distribution of scenarios (sim/randomize.py): a uniform range per term, null: as
    configured. Each draw has a numpy stream of its own, (seed, draw index)."""

    mass: Annotated[Range, _describe("factor of each link's mass, one draw per link")] = None
    com: Annotated[Range, _describe("factor of each link's COM offset, one draw per link")] = None
    inertia: Annotated[Range, _describe("factor of each link's inertia, one draw per link")] = None
    viscous: Annotated[Range, _describe("factor of each joint's viscous friction")] = None
    coulomb: Annotated[Range, _describe("factor of each joint's Coulomb friction")] = None
    noise_q: Annotated[Range, _describe("rad, σ of the q noise (every joint)")] = None
    noise_qd: Annotated[Range, _describe("rad/s, σ of the q̇ noise (every joint)")] = None
    delay: Annotated[Range, _describe("periods, the delay: whole numbers low..high")] = None
    payload_mass: Annotated[Range, _describe("kg, the payload")] = None
    payload_time: Annotated[Range, _describe("s, when the payload appears")] = None
    disturbance_amplitude: Annotated[
        Range, _describe("factor of the configured disturbance amplitudes a_i")
    ] = None
    seed: Annotated[Integer, _describe("the seed of the draws (held-out draws: another)")] = 0
    draws: Annotated[
        Integer,
        Field(ge=0),
        _describe(
            "K: pretraining and tuning score every candidate on K draws (one rollout per draw); "
            "0: on the nominal design model"
        ),
    ] = 0
    objective: Annotated[
        OneOf(("mean", "cvar")),
        _describe("J over the K draws: mean, or cvar (the mean of the worst ⌈α·K⌉)"),
    ] = "mean"
    cvar_alpha: Annotated[
        Real, Field(gt=0, le=1), _describe("α of the cvar objective, the worst fraction")
    ] = 0.25

    @model_validator(mode="after")
    def _draws_need_ranges(self) -> RandomizeConfig:
        ranged = [f.name for f in dataclasses.fields(self) if f.name not in _RANDOMIZE_SETTINGS]
        _check(
            self.draws == 0 or any(getattr(self, k) is not None for k in ranged),
            "config key 'scenario.randomize.draws': there is nothing to draw; give a range "
            f"(one of {', '.join(ranged)})",
        )
        return self


_RANDOMIZE_SETTINGS = ("seed", "draws", "objective", "cvar_alpha")


@_section
class ScenarioConfig:
    """The events of eqs. 28–30 generalised; null switches an event off."""

    friction: Annotated[StrictBool, _describe("the plant's joint friction on")] = True
    payload_time: Annotated[
        Real | None, _describe("s, when a point mass appears at the payload link (eq. 29)")
    ] = paper.PAYLOAD_TIME
    payload_mass: Annotated[
        Real, Field(ge=0), _describe("kg, the payload (two_link: m2 1 -> 1.5 kg)")
    ] = paper.PAYLOAD_MASS
    payload_link: Annotated[
        StrictStr | None, _describe("the link the payload sits at; null: the end link")
    ] = None
    disturbance_time: Annotated[
        Real | None, _describe("s, when the disturbance u starts (eq. 30)")
    ] = paper.DISTURBANCE_TIME
    disturbance_amplitude: Annotated[
        PerJoint, _describe("N·m, a_i of u_i = a_i cos(w t) (odd i) / sin(w t) (even i)")
    ] = paper.DISTURBANCE_AMPLITUDE
    disturbance_frequency: Annotated[Real, _describe("rad/s, w")] = paper.DISTURBANCE_FREQUENCY
    noise: Annotated[
        _sections(NoiseConfig), _describe("measurement noise on q and q̇ (off: σ = 0)")
    ] = field(default_factory=NoiseConfig)
    quantisation: Annotated[
        _sections(QuantisationConfig), _describe("encoder quantisation of q (off: 0)")
    ] = field(default_factory=QuantisationConfig)
    delay: Annotated[
        Integer,
        Field(ge=0),
        _describe(
            "control periods, the actuation delay: τ computed at t_k acts over "
            "[t_{k+d}, t_{k+d+1}), zero torque before the first arrives"
        ),
    ] = 0
    randomize: Annotated[
        _sections(RandomizeConfig),
        _describe("ranges of a scenario distribution (the margins' failure rate draws from it)"),
    ] = field(default_factory=RandomizeConfig)


@_section
class TrajectoryConfig:
    kind: Annotated[
        OneOf(names.TRAJECTORIES) | None,
        _describe("paper | auto; null: paper for two_link, auto for other robots"),
    ] = None
    amplitude: Annotated[
        Real,
        _interval(0, 1, open_low=True, open_high=False),
        _describe("auto: the fraction of each joint's half-range"),
    ] = 0.5
    frequencies: Annotated[Pair, _describe("rad/s, auto: the two sines' (the paper's 1 and 2)")] = (
        1.0,
        2.0,
    )
    margin: Annotated[
        Real,
        _interval(0, 1, open_low=False, open_high=True),
        _describe("auto: keep this fraction of the range / velocity limit free"),
    ] = 0.1
    q0_offset: Annotated[
        PerJoint | None,
        _describe("rad, q(0) - q_d(0) when robot.q0 is null; null: +0.3, -0.3, ..."),
    ] = None

    @model_validator(mode="after")
    def _positive_frequencies(self) -> TrajectoryConfig:
        _check(
            min(self.frequencies) > 0,
            f"config key 'trajectory.frequencies' must be positive, got {list(self.frequencies)}",
        )
        return self


_G = paper.GAINS


@dataclass(config=ConfigDict(extra="forbid"), frozen=True)
class GainsRule:
    """Gains from the loaded robot: critically damped joints of natural frequency ``omega`` on
    m_i = M_ii(q_mid) (q_mid: the middle of the joint ranges, 0 for a continuous joint):
    K_p = m_i ω², K_d = K = 2 m_i ω, K_c = ω², K_t = 2ω, Λ = ω/2."""

    kind: Annotated[OneOf(names.GAIN_RULES), _describe("the rule: critically_damped")] = (
        "critically_damped"
    )
    omega: Annotated[Real, Field(gt=0), _describe("rad/s, the joints' natural frequency ω")] = 10.0


@_section
class GainsConfig:
    """Every controller's gains (eqs. 33, 35, 36): the fields of :class:`arnac_torch.paper.Gains`.
    A per-joint gain is one number (every joint) or one entry per joint."""

    kc: Annotated[PositivePerJoint, _describe("CTC's K_c (eq. 33), 1/s²: the stiffness")] = _G.kc
    kt: Annotated[PositivePerJoint, _describe("CTC's K_t (eq. 33), 1/s: the damping")] = _G.kt
    kp: Annotated[PositivePerJoint, _describe("PD's K_p (eq. 35), N·m/rad")] = _G.kp
    kd: Annotated[PositivePerJoint, _describe("PD's K_d (eq. 35), N·m·s/rad")] = _G.kd
    lam: Annotated[
        PositivePerJoint, _describe("Λ of the adaptive law (eq. 36), 1/s: δ = ε̇ + Λε")
    ] = _G.lam
    k: Annotated[
        PositivePerJoint, _describe("K of the adaptive law (eq. 36), N·m·s/rad: τ ∋ Kδ")
    ] = _G.k
    adaptation_rate: Annotated[
        Real, Field(ge=0), _describe("X, the network's adaptation rate (eq. 22; a scalar, SPEC §3)")
    ] = _G.adaptation_rate
    k_sigma: Annotated[
        Real, Field(ge=0), _describe("k_σ, N·m: the robust term's bound on the network error")
    ] = _G.k_sigma
    k_u: Annotated[
        Real, Field(ge=0), _describe("k_u, N·m: the robust term's bound on the disturbance")
    ] = _G.k_u
    rule: Annotated[
        GainsRule | None,
        _describe("set: kc, kt, kp, kd, lam and k are computed from the loaded robot"),
    ] = None


@_section
class NetworkConfig:
    hidden: Annotated[Integer, Field(ge=1), _describe("r, the RBF network's hidden nodes")] = (
        paper.HIDDEN
    )
    width_floor: Annotated[Real, Field(gt=0), _describe("the smallest RBF width |b|")] = (
        paper.WIDTH_FLOOR
    )
    width_range: Annotated[Pair, _describe("b's range (eq. 36 text)")] = paper.WIDTH_RANGE
    centre_range: Annotated[Pair, _describe("Z, the centres' range")] = paper.CENTRE_RANGE
    weight_range: Annotated[Pair, _describe("W, the output weights' range")] = paper.WEIGHT_RANGE

    @model_validator(mode="after")
    def _ranges(self) -> NetworkConfig:
        for name in ("width_range", "centre_range", "weight_range"):
            lo, hi = getattr(self, name)
            _check(
                lo < hi,
                f"config key 'network.{name}': lower bound {lo} must be < upper bound {hi}",
            )
        return self


@_section
class BaselinesConfig:
    """Controllers deployed besides each pretraining method's own (paper: ctc, pd, nnbc)."""

    controllers: Annotated[
        list[StrictStr],
        _repeats(),
        _describe("controller names (arnac_torch.controllers.registry), e.g. ctc, pd, nnbc"),
    ] = field(default_factory=lambda: ["ctc", "pd", "nnbc"])
    nnbc_seeds: Annotated[
        Integer, Field(ge=1), _describe("nnbc is random: mean ± std over this many draws")
    ] = 10


_Budget = Annotated[Integer, Field(ge=1)]


@_section
class PretrainConfig:
    """Which optimisers find the initial network, with what budget (paper §3.3)."""

    horizon: Annotated[Real, _describe("s, the stage before the first change")] = (
        paper.PRETRAIN_HORIZON
    )
    methods: Annotated[
        list[StrictStr], _repeats(), _describe("optimisers of arnac_torch.optim")
    ] = field(default_factory=lambda: ["acroa", "grad"])
    seeds: Annotated[
        Integer, Field(ge=1), _describe("independent runs per method (seeds seed + 1000 + i)")
    ] = 3
    evaluations: Annotated[
        Integer,
        Field(ge=1),
        _describe("objective rows per run: the same budget for every method unless in budgets"),
    ] = 10_000
    budgets: Annotated[
        dict[StrictStr, _Budget],
        BeforeValidator(_none_is_empty),
        _describe("method -> its own budget of objective rows"),
    ] = field(default_factory=lambda: {"grad": 400})
    options: Annotated[
        OptionsByMethod,
        _describe("method -> its options (arnac_torch.optim.options); the paper: ReacNum = 50"),
    ] = field(
        default_factory=lambda: {
            "acroa": {"reac_num": 50, "iterations": 100},
            "grad": {"starts": 8, "lr": 0.05},
        }
    )


def _box(value: Any) -> Any:
    for name, (lo, hi) in value.items():
        if not 0 < lo < hi:
            raise _Rule(
                f": factors [{lo}, {hi}] must satisfy 0 < low < high (an empty or inverted box)",
                f".{name}",
            )
    return value


@_section
class TuneConfig:
    """Gain tuning (``tune``): every listed controller's gains found by one optimiser at one
    budget, on the design model under the plant's torque limits (see arnac_torch.pipeline.tune)."""

    controllers: Annotated[
        list[StrictStr], _repeats(), _describe("the controllers to tune; empty: no tuning")
    ] = field(default_factory=list)
    method: Annotated[StrictStr, _describe("an optimiser of arnac_torch.optim")] = "cmaes"
    evaluations: Annotated[
        Integer, Field(ge=1), _describe("objective rows per seed and controller")
    ] = 200
    budgets: Annotated[
        dict[StrictStr, _Budget],
        BeforeValidator(_none_is_empty),
        _describe("controller -> its own budget"),
    ] = field(default_factory=dict)
    seeds: Annotated[
        Integer, Field(ge=1), _describe("independent runs per controller (seeds seed + 2000 + i)")
    ] = 3
    box: Annotated[
        dict[StrictStr, Pair],
        BeforeValidator(_none_is_empty),
        AfterValidator(_box),
        _describe(
            "gain -> [low, high] factors of its config value, searched log-uniformly "
            f"(default {list(names.TUNE_BOX)})"
        ),
    ] = field(default_factory=dict)
    gains: Annotated[
        dict[StrictStr, list[StrictStr]],
        BeforeValidator(_none_is_empty),
        _describe("controller -> the gains to tune (default: every gain its law reads)"),
    ] = field(default_factory=dict)
    torque_rms_weight: Annotated[
        Real, Field(ge=0), _describe("1/(N·m): J + w · RMS torque (0: the limits alone)")
    ] = 0.0
    joint: Annotated[
        StrictBool, _describe("adaptive laws: the gains and the initial network in one vector")
    ] = False
    options: Annotated[OptionsByMethod, _describe("per optimiser, as pretrain.options")] = field(
        default_factory=dict
    )


@_section
class OutputConfig:
    tensorboard: Annotated[StrictBool, _describe("write TensorBoard event files")] = True
    figures: Annotated[StrictBool, _describe("draw the figures")] = True
    log_every: Annotated[
        Integer, Field(ge=1), _describe("simulation steps between TensorBoard points")
    ] = 10


def _torque_limits(value: Any) -> str | float | tuple[float, ...] | None:
    if value is None:
        return None
    if isinstance(value, str):
        if value not in names.TORQUE_LIMITS:
            raise _Rule(choice_error(value, names.TORQUE_LIMITS))
        return value
    limits = _per_joint(value)
    if min(limits if isinstance(limits, tuple) else (limits,)) < 0:
        raise _Rule(f" must be >= 0, got {_shown(limits)}")
    return limits


@_section
class ModelErrorConfig:
    """The plant against the design model: factors per link / joint of the chain (1 = as
    modelled; a number: every one). The controllers' models (CTC's, the pretraining's) stay
    the design model; a payload event adds its mass on top of the scaled link."""

    mass: Annotated[PositivePerJoint, _describe("factor of each link's mass")] = 1.0
    com: Annotated[
        PositivePerJoint, _describe("factor of each link's centre-of-mass offset (its frame)")
    ] = 1.0
    inertia: Annotated[
        PositivePerJoint, _describe("factor of each link's rotational inertia about its COM")
    ] = 1.0
    viscous: Annotated[PositivePerJoint, _describe("factor of each joint's viscous friction")] = 1.0
    coulomb: Annotated[PositivePerJoint, _describe("factor of each joint's Coulomb friction")] = 1.0


@_section
class PlantConfig:
    """What every deployed controller runs on (pretraining always uses the package's model)."""

    engine: Annotated[
        OneOf(names.ENGINES),
        _describe("torch: the package's batched model; mujoco: MuJoCo (an extra)"),
    ] = "torch"
    friction: Annotated[
        OneOf(names.FRICTIONS),
        _describe("sgn: viscous + Coulomb sgn as a torque; native: MuJoCo's own"),
    ] = "sgn"
    torque_limits: Annotated[
        str | float | tuple[float, ...] | None,
        PlainValidator(_torque_limits, json_schema_input_type=str | float | list[float] | None),
        _describe(
            "N·m: none | urdf (<limit effort>) | a number | one per joint; null: none for "
            "two_link, urdf for a URDF robot that declares efforts"
        ),
    ] = None
    joint_limits: Annotated[
        StrictBool, _describe("mujoco: enforced; torch: the first exit time per joint reported")
    ] = False
    compare: Annotated[
        list[OneOf(names.ENGINES)],
        _repeats("an engine"),
        _describe("e.g. [torch, mujoco]: an RMSE table per engine"),
    ] = field(default_factory=list)
    model_error: Annotated[
        _sections(ModelErrorConfig),
        _describe("the plant's inertias and friction against the design model (1 = exact)"),
    ] = field(default_factory=ModelErrorConfig)

    @model_validator(mode="after")
    def _native_needs_mujoco(self) -> PlantConfig:
        _check(
            self.friction != "native" or "mujoco" in (self.engine, *self.compare),
            f"config key 'plant.friction': native (MuJoCo's damping + frictionloss) needs the "
            f"mujoco engine; plant.engine is {self.engine!r}, whose friction is sgn only",
        )
        return self


@_section
class MarginsConfig:
    """How close to failure each deployed controller runs (pipeline/margins.py): the delay
    margin, the noise sensitivity and the failure rate over scenario.randomize's draws."""

    enabled: Annotated[StrictBool, _describe("measure the margins of every deployed row")] = False
    horizon: Annotated[
        Real | None, Field(gt=0), _describe("s, each margin rollout's horizon (null: sim.T)")
    ] = None
    rmse_bound: Annotated[
        Real,
        Field(gt=0),
        _describe("rad: a rollout fails where a joint's RMSE exceeds it (or it diverges)"),
    ] = 0.1
    delay_max: Annotated[
        Integer,
        Field(ge=1),
        _describe("periods, the largest delay rolled out (the scan's or bisection's end)"),
    ] = 32
    noise_q: Annotated[Numbers, _describe("rad, the σ_q levels of the noise-sensitivity curve")] = (
        0.0,
        1e-4,
        3e-4,
        1e-3,
        3e-3,
    )
    noise_qd_per_q: Annotated[
        Real, Field(ge=0), _describe("1/s, σ_q̇ = this × σ_q at each level")
    ] = 10.0
    draws: Annotated[
        Integer,
        Field(ge=0),
        _describe("draws of scenario.randomize for the failure rate (0: no failure rate)"),
    ] = 16
    seed: Annotated[
        Integer, _describe("the failure-rate draws' seed (held out from scenario.randomize.seed)")
    ] = 1000


def _device(value: str) -> str:
    if value in ("cpu", "cuda") or re.fullmatch(r"cuda:\d+", value):
        return value
    raise _Rule(f": unknown device {value!r}; use cpu, cuda or cuda:N")


def _sections(cls):
    return Annotated[cls, BeforeValidator(_none_is_empty)]


@_section
class Config:
    name: Annotated[StrictStr, _describe("the run's name (default: the config file's stem)")] = (
        "paper"
    )
    seed: Annotated[Integer, _describe("the run's seed")] = 0
    plugins: Annotated[
        list[StrictStr],
        _describe(
            "Python modules imported before the config is checked: where a user's own "
            "controllers (arnac_torch.controllers.register) or optimisers are registered"
        ),
    ] = field(default_factory=list)
    device: Annotated[StrictStr, AfterValidator(_device), _describe("cpu, cuda or cuda:N")] = "cpu"
    dtype: Annotated[OneOf(names.DTYPES), _describe("float64 | float32")] = "float64"
    sim: _sections(SimConfig) = field(default_factory=SimConfig)
    robot: _sections(RobotConfig) = field(default_factory=RobotConfig)
    scenario: _sections(ScenarioConfig) = field(default_factory=ScenarioConfig)
    trajectory: _sections(TrajectoryConfig) = field(default_factory=TrajectoryConfig)
    gains: _sections(GainsConfig) = field(default_factory=GainsConfig)
    network: _sections(NetworkConfig) = field(default_factory=NetworkConfig)
    baselines: _sections(BaselinesConfig) = field(default_factory=BaselinesConfig)
    pretrain: _sections(PretrainConfig) = field(default_factory=PretrainConfig)
    tune: _sections(TuneConfig) = field(default_factory=TuneConfig)
    output: _sections(OutputConfig) = field(default_factory=OutputConfig)
    plant: _sections(PlantConfig) = field(default_factory=PlantConfig)
    margins: _sections(MarginsConfig) = field(default_factory=MarginsConfig)

    @model_validator(mode="after")
    def _horizon(self) -> Config:
        s, h = self.sim, self.pretrain.horizon
        _check(
            s.dt <= h <= s.T,
            f"config key 'pretrain.horizon' must lie in [sim.dt, sim.T] = [{s.dt}, {s.T}], got {h}",
        )
        _check(
            _whole_steps(h, s.dt),
            f"config key 'pretrain.horizon' ({h}) must be a whole number of steps of sim.dt "
            f"({s.dt})",
        )
        return self

    def to_dict(self) -> dict[str, Any]:
        return _plain(dataclasses.asdict(self))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


_SCHEMA = TypeAdapter(Config)


def json_schema() -> dict[str, Any]:
    """The configuration as JSON Schema (draft 2020-12): every key, its type and description."""
    return _SCHEMA.json_schema()


# -- pydantic's first error, as one line -------------------------------------------------------
def _key(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _fields_at(loc: tuple) -> list[str] | None:
    """The keys of the section at ``loc`` (None if ``loc`` is not a section)."""
    cls: Any = Config
    for part in loc:
        fields = getattr(cls, "__pydantic_fields__", None)
        if fields is None or part not in fields:
            return None
        cls = _section_type(fields[part].annotation)
    return list(cls.__pydantic_fields__) if hasattr(cls, "__pydantic_fields__") else None


def _section_type(annotation: Any) -> Any:
    for arg in (annotation, *getattr(annotation, "__args__", ())):
        if hasattr(arg, "__pydantic_fields__"):
            return arg
    return None


_TYPE_TEXT = {
    "int_type": "an integer",
    "int_from_float": "an integer",
    "float_type": "a number",
    "bool_type": "a bool",
    "string_type": "a str",
    "list_type": "a list",
    "dict_type": "a mapping",
    "dataclass_type": "a mapping of settings",
}
_BOUND_TEXT = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<"}
_BOUND_TEXT["less_than_equal"] = "<="


def _message(error: dict) -> str:
    loc, kind, value = tuple(error["loc"]), error["type"], error.get("input")
    # a union's branch names (a Literal, a section class) are no part of the key
    loc = tuple(p for p in loc if isinstance(p, int) or not re.search(r"[\[\]'() ]", str(p)))
    key = _key(loc)
    cause = (error.get("ctx") or {}).get("error")
    if isinstance(cause, ConfigError):
        return str(cause)
    if isinstance(cause, _Rule):
        return f"config key '{key}{cause.suffix}'{cause.tail}"
    if kind == "unexpected_keyword_argument":
        prefix = _key(loc[:-1])
        valid = _fields_at(loc[:-1]) or []
        return _unknown_key(key, loc[-1], valid, prefix)
    if kind in _BOUND_TEXT:
        bound = next(iter(error["ctx"].values()))
        if isinstance(bound, float) and _is_number(value):  # a number key: 0 reads 0.0
            value = float(value)
        return f"config key '{key}' must be {_BOUND_TEXT[kind]} {bound:g}, got {_shown(value)}"
    if kind in _TYPE_TEXT:
        return f"config key '{key}' must be {_TYPE_TEXT[kind]}, got {value!r}"
    return f"config key '{key}': {error['msg']}, got {value!r}"  # a type this table lacks


def _unknown_key(full: str, key: Any, names_: list[str], prefix: str) -> str:
    close = difflib.get_close_matches(str(key), names_, n=1)
    where = f" in '{prefix}'" if prefix else ""
    hint = f"; did you mean '{(prefix + '.') if prefix else ''}{close[0]}'?" if close else ""
    return f"unknown config key '{full}'{hint} (valid keys{where}: {', '.join(names_)})"


def from_dict(data: dict[str, Any]) -> Config:
    """The config of a mapping of settings (a YAML file's data); ConfigError, one line."""
    if not isinstance(data, dict):
        raise ConfigError(f"a config must be a mapping of settings, got {type(data).__name__}")
    try:
        return _SCHEMA.validate_python(data)
    except ValidationError as exc:
        raise ConfigError(_message(exc.errors()[0])) from None


# -- parsing -----------------------------------------------------------------------------------
class DuplicateKeyError(ConfigError):
    """A YAML mapping names a key twice (PyYAML alone would keep the last one silently)."""

    def __init__(self, key: Any, line: int) -> None:
        super().__init__(f"duplicate config key '{key}' at line {line}")
        self.key, self.line = key, line


class _Loader(yaml.SafeLoader):
    """YAML 1.2 floats (PyYAML alone reads ``1e-3`` as a string) and no duplicate keys."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise DuplicateKeyError(key, key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _parse_yaml(text: str):
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


def read_yaml(path: Path):
    """A YAML file's data (YAML 1.2 floats, no duplicate keys); ConfigError with the line of a
    syntax error (:class:`DuplicateKeyError` for a repeated key)."""
    try:
        return _parse_yaml(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"YAML syntax error in {path}{where}: {problem}") from None


def load_config(path: str | Path, overrides: list[str] = ()) -> Config:
    """Read a YAML config, apply ``key.sub=value`` overrides (values parsed as YAML), validate
    what the schema alone can tell. :func:`arnac_torch.pipeline.experiment.load` adds the checks
    against
    the robot, the controller registry and the optimisers (what ``train`` and ``sweep`` use)."""
    path = Path(path)
    data = _read_config_file(path)
    data.setdefault("name", path.stem)
    for item in overrides:
        apply_override(data, item)
    return from_dict(data)


def _read_config_file(path: Path, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """One config file as a dict, on top of the file its ``extends`` key names (a path
    relative to it): its own mappings merge into the base's key by key, every other value
    (a list included) replaces the base's. The name is the file's own, never the base's."""
    if not path.is_file():
        what = "is a directory, not a YAML file" if path.is_dir() else "not found"
        where = f"{chain[-1]}: extends: " if chain else ""
        raise ConfigError(f"{where}config file {what}: {path}")
    data = read_yaml(path) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config must be a mapping of settings")
    robot = data.get("robot")
    if isinstance(robot, dict) and isinstance(robot.get("urdf"), str):
        robot["urdf"] = _resolve_urdf(robot["urdf"], path.parent)
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: 'extends' must be the path of a config file, got {base!r}")
    base_path = path.parent / base
    if base_path.resolve() in {p.resolve() for p in (*chain, path)}:
        raise ConfigError(f"{path}: 'extends: {base}' makes a cycle of config files")
    merged = _read_config_file(base_path, (*chain, path))
    merged.pop("name", None)
    _merge_into(merged, data)
    return merged


def _merge_into(base: dict[str, Any], changes: dict[str, Any]) -> None:
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _merge_into(base[key], value)
        else:
            base[key] = value


def _resolve_urdf(source: str, folder: Path) -> str:
    """A relative ``.urdf`` path is relative to the config's folder (written back absolute, so
    the resolved config.yaml of a run stands on its own); builtin names stay as they are."""
    candidate = Path(source).expanduser()
    if candidate.suffix.lower() != ".urdf" or candidate.is_absolute():
        return source
    return str((folder / candidate).resolve())


def parse_override(item: str) -> tuple[str, Any]:
    """``key=value`` (the CLI's ``--set``) as (key, the value parsed as YAML)."""
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set expects key=value, got {item!r}")
    try:
        return key.strip(), _parse_yaml(raw)
    except yaml.YAMLError:
        raise ConfigError(f"--set {key}: cannot parse value {raw!r}") from None


def apply_override(data: dict[str, Any], item: str) -> None:
    key, value = parse_override(item)
    *parents, leaf = key.split(".")
    node = data
    for part in parents:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {key}: '{part}' is not a section")
    node[leaf] = value


# -- what only the robot can tell (arnac_torch.pipeline.experiment.check) ----------------------
def check_choice(key: str, value: str, valid) -> None:
    """ConfigError unless ``value`` is one of ``valid`` (with the closest name as a hint): for
    the names plugins may add (controllers, optimisers), which the schema cannot list."""
    if value not in valid:
        raise ConfigError(f"config key '{key}'{choice_error(value, valid)}")


def per_joint_keys(c: Config) -> dict[str, float | tuple[float, ...] | None]:
    """The settings whose lists must have one entry per joint of the robot."""
    return {
        "robot.q0": c.robot.q0,
        "robot.viscous": c.robot.viscous,
        "robot.coulomb": c.robot.coulomb,
        "trajectory.q0_offset": c.trajectory.q0_offset,
        "scenario.disturbance_amplitude": c.scenario.disturbance_amplitude,
        "scenario.noise.q": c.scenario.noise.q,
        "scenario.noise.qd": c.scenario.noise.qd,
        "scenario.quantisation.q": c.scenario.quantisation.q,
        **{
            f"plant.model_error.{f.name}": getattr(c.plant.model_error, f.name)
            for f in dataclasses.fields(ModelErrorConfig)
        },
        **{f"gains.{k}": getattr(c.gains, k) for k in names.PER_JOINT_GAINS},
    }


def check_dof(c: Config, dof: int, robot_name: str) -> None:
    """Every per-joint list of ``c`` has ``dof`` entries (a number fits any robot)."""
    for key, value in per_joint_keys(c).items():
        if isinstance(value, tuple) and len(value) != dof:
            hint = " (or null: q_d(0) + trajectory.q0_offset)" if key == "robot.q0" else ""
            raise ConfigError(
                f"config key '{key}' has {len(value)} entries but robot {robot_name!r} has "
                f"{dof} joints: give a number or a list of {dof}{hint}"
            )


def check_plant(p: PlantConfig, dof: int, robot_name: str) -> None:
    """A torque-limit list has one entry per joint of the robot."""
    limits = p.torque_limits
    if isinstance(limits, tuple) and len(limits) != dof:
        raise ConfigError(
            f"config key 'plant.torque_limits' has {len(limits)} entries but robot "
            f"{robot_name!r} has {dof} joints: give a number or a list of {dof}"
        )
