"""The experiment's configuration: typed sections with their defaults in one place.

Defaults are the paper's experiment (SPEC §1–§6). A YAML file overrides any subset; unknown keys,
wrong types and out-of-range values raise :class:`ConfigError` with one readable line that names
the key (and the closest valid key for a typo).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .. import paper

Pair = tuple[float, float]
#: A per-joint setting: one number for every joint, or a list with one entry per joint.
PerJoint = float | tuple[float, ...]


class ConfigError(ValueError):
    """A configuration the experiment cannot run; the message is meant for the user."""


@dataclass
class SimConfig:
    T: float = paper.T  # s, the paper's figures
    dt: float = paper.DT  # s, control period (SPEC §2)
    integrator: str = "rk4"  # rk4 | euler | implicit_euler (implicit in the joint damping)
    # plant steps per control period (τ held, samples at dt); auto: the fewest that are stable
    # with margin on the robot's damping (1 for the paper's arm)
    substeps: int | str = "auto"
    divergence_limit: float = 1e3  # |q| or |q̇| beyond this marks a robot as diverged
    # auto: compiled when a rollout's work reaches a fixed threshold (sim/compiled.py); true/false
    compile: bool | str = "auto"


@dataclass
class RobotConfig:
    """The plant. Defaults: the paper's two-link arm (Table 1) with q(0) = [0.6, 0.4]."""

    # a builtin (two_link, panda, ur5) or a .urdf path (a relative one: from the config's folder)
    urdf: str = "two_link"
    end_link: str | None = None  # the chain is root -> end_link; null: the tip of a single chain
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)  # in the root link's frame
    q0: tuple[float, ...] | None = paper.Q0  # null: q_d(0) + trajectory.q0_offset
    viscous: PerJoint | None = None  # friction override (eq. 28 form); null: URDF damping
    coulomb: PerJoint | None = None  # null: URDF friction
    dynamics: str = "auto"  # auto: the closed form for two_link, rigid_body otherwise
    algorithm: str = "crba"  # rigid_body forward dynamics: crba (+ Cholesky) | aba


@dataclass
class ScenarioConfig:  # eqs. 28–30 generalised; null switches an event off
    friction: bool = True
    payload_time: float | None = paper.PAYLOAD_TIME  # eq. 29: a point mass at the payload link ...
    payload_mass: float = paper.PAYLOAD_MASS  # ... of this many kg (two_link: m2 1 -> 1.5 kg)
    payload_link: str | None = None  # null: the end link
    disturbance_time: float | None = paper.DISTURBANCE_TIME  # eq. 30
    # a_i: u_i = a_i cos(w t) (odd i) / sin (even i)
    disturbance_amplitude: PerJoint = paper.DISTURBANCE_AMPLITUDE
    disturbance_frequency: float = paper.DISTURBANCE_FREQUENCY  # w, rad/s


@dataclass
class TrajectoryConfig:
    kind: str | None = None  # paper | auto; null: paper for two_link, auto for other robots
    amplitude: float = 0.5  # auto: fraction of each joint's half-range
    frequencies: Pair = (1.0, 2.0)  # auto: the two sines' rad/s (the paper's 1 and 2)
    margin: float = 0.1  # auto: keep this fraction of the range / velocity limit free
    q0_offset: PerJoint | None = None  # q(0) - q_d(0) when robot.q0 is null; null: +0.3, -0.3, ...


_G = paper.GAINS


@dataclass
class GainsRule:
    """Gains from the loaded robot: critically damped joints of natural frequency ``omega`` on
    m_i = M_ii(q_mid) (q_mid: the middle of the joint ranges, 0 for a continuous joint):
    K_p = m_i ω², K_d = K = 2 m_i ω, K_c = ω², K_t = 2ω, Λ = ω/2."""

    kind: str = "critically_damped"
    omega: float = 10.0  # rad/s


@dataclass
class GainsConfig:  # eqs. 33, 35, 36; each a number (every joint) or one entry per joint
    """Every controller's gains: the fields of :class:`arnac_torch.paper.Gains`."""

    kc: PerJoint = _G.kc
    kt: PerJoint = _G.kt
    kp: PerJoint = _G.kp
    kd: PerJoint = _G.kd
    lam: PerJoint = _G.lam
    k: PerJoint = _G.k
    adaptation_rate: float = _G.adaptation_rate  # X, a scalar (SPEC §3)
    k_sigma: float = _G.k_sigma
    k_u: float = _G.k_u
    rule: GainsRule | None = None  # set: kc, kt, kp, kd, lam, k come from it (the loaded robot)


@dataclass
class NetworkConfig:
    hidden: int = paper.HIDDEN  # r
    width_floor: float = paper.WIDTH_FLOOR
    width_range: Pair = paper.WIDTH_RANGE  # b (eq. 36 text)
    centre_range: Pair = paper.CENTRE_RANGE  # Z
    weight_range: Pair = paper.WEIGHT_RANGE  # W


@dataclass
class BaselinesConfig:
    """Controllers deployed besides each pretraining method's own (paper: ctc, pd, nnbc)."""

    controllers: list[str] = field(default_factory=lambda: ["ctc", "pd", "nnbc"])
    nnbc_seeds: int = 10  # nnbc is random: report mean ± std over this many draws


@dataclass
class PretrainConfig:
    """Which optimisers find the initial network, with what budget (paper §3.3)."""

    horizon: float = paper.PRETRAIN_HORIZON  # s, the stage before the first change
    methods: list[str] = field(default_factory=lambda: ["acroa", "grad"])  # arnac_torch.optim
    seeds: int = 3  # independent runs per method (seeds seed + 1000 + i)
    evaluations: int = 10_000  # objective rows per run: the same budget for every method ...
    budgets: dict[str, int] = field(default_factory=lambda: {"grad": 400})  # ... unless set here
    # per-method options (arnac_torch.optim); the paper: ReacNum = 50 for 100 iterations
    options: dict[str, dict] = field(
        default_factory=lambda: {
            "acroa": {"reac_num": 50, "iterations": 100},
            "grad": {"starts": 8, "lr": 0.05},
        }
    )


#: tune.box's default: each gain searched log-uniformly in [0.1, 10] x its config value.
TUNE_BOX = (0.1, 10.0)


@dataclass
class TuneConfig:
    """Gain tuning (``tune``): every listed controller's gains found by one optimiser at one
    budget, on the design model under the plant's torque limits (see arnac_torch.pipeline.tune)."""

    controllers: list[str] = field(default_factory=list)  # empty: no tuning
    method: str = "cmaes"  # any optimiser of arnac_torch.optim
    evaluations: int = 200  # objective rows per seed and controller, the default included ...
    budgets: dict[str, int] = field(default_factory=dict)  # ... unless set here per controller
    seeds: int = 3  # independent runs per controller (seeds seed + 2000 + i)
    # gain -> [low, high] factors of its config value, searched log-uniformly (default TUNE_BOX)
    box: dict[str, Pair] = field(default_factory=dict)
    # controller -> the gains to tune (default: every gain its law reads)
    gains: dict[str, list[str]] = field(default_factory=dict)
    torque_rms_weight: float = 0.0  # J + w * RMS torque [N m] (0: limits alone)
    joint: bool = False  # adaptive laws: gains and the initial network in one vector
    options: dict[str, dict] = field(default_factory=dict)  # per optimiser, as pretrain.options


@dataclass
class OutputConfig:
    tensorboard: bool = True
    figures: bool = True
    log_every: int = 10  # simulation steps between TensorBoard points (10 ms at dt = 1 ms)


@dataclass
class PlantConfig:
    """What every deployed controller runs on (pretraining always uses the package's model)."""

    engine: str = "torch"  # torch: the package's batched model; mujoco: MuJoCo (an extra)
    friction: str = "sgn"  # sgn: viscous + Coulomb sgn as a torque; native: MuJoCo's own
    # none | urdf (<limit effort>) | a number | one per joint; null: none for two_link, urdf
    # for a URDF robot that declares efforts
    torque_limits: str | PerJoint | None = None
    joint_limits: bool = False  # mujoco: enforced; torch: first exit time per joint reported
    compare: list[str] = field(default_factory=list)  # e.g. [torch, mujoco]: both RMSE tables


@dataclass
class Config:
    name: str = "paper"
    seed: int = 0
    #: Python modules imported before the config is checked: where a user's own controllers
    #: (arnac_torch.controllers.register) or optimisers are registered.
    plugins: list[str] = field(default_factory=list)
    device: str = "cpu"
    dtype: str = "float64"
    sim: SimConfig = field(default_factory=SimConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    gains: GainsConfig = field(default_factory=GainsConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    baselines: BaselinesConfig = field(default_factory=BaselinesConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    tune: TuneConfig = field(default_factory=TuneConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)

    def to_dict(self) -> dict[str, Any]:
        return _plain(dataclasses.asdict(self))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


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


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def _coerce(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None and type(None) in options:
            return None
        inner = [t for t in options if t is not type(None)]
        if str in inner and len(inner) > 1:  # a name or a number (plant.torque_limits)
            if isinstance(value, str):
                return value
            inner = [t for t in inner if t is not str]
        if len(inner) == 1:
            return _coerce(value, inner[0], key)
        # PerJoint: a number, or a list of numbers
        if isinstance(value, (list, tuple)):
            (listy,) = [t for t in inner if typing.get_origin(t) is tuple]
            return _coerce(value, listy, key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(
                f"config key '{key}' must be a number or a list of numbers, got {value!r}"
            )
        return float(value)
    if dataclasses.is_dataclass(tp):
        if value is None:  # a section whose settings are all commented out
            value = {}
        if not isinstance(value, dict):
            raise ConfigError(f"config key '{key}' must be a mapping of settings, got {value!r}")
        return _build(tp, value, key)
    if origin is tuple and typing.get_args(tp)[-1] is Ellipsis:
        if not isinstance(value, (list, tuple)) or not value:
            raise ConfigError(f"config key '{key}' must be a list of numbers, got {value!r}")
        return tuple(_coerce(v, float, f"{key}[{i}]") for i, v in enumerate(value))
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(
                f"config key '{key}' must be a list of {len(args)} numbers, got {value!r}"
            )
        return tuple(
            _coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if origin is dict:
        _, inner = typing.get_args(tp)
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise ConfigError(f"config key '{key}' must be a mapping, got {value!r}")
        if inner is dict:
            bad = {k: v for k, v in value.items() if not isinstance(v, dict | None)}
            if bad:
                k = next(iter(bad))
                raise ConfigError(f"config key '{key}.{k}' must be a mapping of options")
            return {str(k): dict(v or {}) for k, v in value.items()}
        return {str(k): _coerce(v, inner, f"{key}.{k}") for k, v in value.items()}
    if origin is list:
        (inner,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(f"config key '{key}' must be a list, got {value!r}")
        return [_coerce(v, inner, f"{key}[{i}]") for i, v in enumerate(value)]
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key '{key}' must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key '{key}' must be an integer, got {value!r}")
        return value
    if tp is bool or tp is str:
        if not isinstance(value, tp):
            raise ConfigError(f"config key '{key}' must be a {_type_name(tp)}, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {tp!r} for {key}")  # internal: a new field type


def _build(cls: type, data: dict[str, Any], prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        full = f"{prefix}.{key}" if prefix else str(key)
        if key not in hints:
            raise ConfigError(_unknown_key(full, key, names, prefix))
        kwargs[key] = _coerce(value, hints[key], full)
    return cls(**kwargs)


def _unknown_key(full: str, key: Any, names: list[str], prefix: str) -> str:
    close = difflib.get_close_matches(str(key), names, n=1)
    where = f" in '{prefix}'" if prefix else ""
    hint = f"; did you mean '{(prefix + '.') if prefix else ''}{close[0]}'?" if close else ""
    return f"unknown config key '{full}'{hint} (valid keys{where}: {', '.join(names)})"


def from_dict(data: dict[str, Any]) -> Config:
    if not isinstance(data, dict):
        raise ConfigError(f"a config must be a mapping of settings, got {type(data).__name__}")
    config = _build(Config, data)
    validate(config)
    return config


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


def apply_override(data: dict[str, Any], item: str) -> None:
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set expects key=value, got {item!r}")
    try:
        value = _parse_yaml(raw)
    except yaml.YAMLError:
        raise ConfigError(f"--set {key}: cannot parse value {raw!r}") from None
    *parents, leaf = key.strip().split(".")
    node = data
    for part in parents:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {key}: '{part}' is not a section")
    node[leaf] = value


# -- validation --------------------------------------------------------------------------------
def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def check_choice(key: str, value: str, valid) -> None:
    """ConfigError unless ``value`` is one of ``valid`` (with the closest name as a hint)."""
    if value in valid:
        return
    close = difflib.get_close_matches(str(value), list(valid), n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    raise ConfigError(
        f"config key '{key}': unknown name {value!r}; {hint}valid: {', '.join(valid)}"
    )


def _whole_steps(duration: float, dt: float) -> bool:
    steps = round(duration / dt)
    return math.isclose(steps * dt, duration, rel_tol=1e-9, abs_tol=1e-12)


def _numbers(value: PerJoint) -> tuple[float, ...]:
    return value if isinstance(value, tuple) else (value,)


def _shown(value: PerJoint):
    return list(value) if isinstance(value, tuple) else value


def per_joint_keys(c: Config) -> dict[str, PerJoint | None]:
    """The settings whose lists must have one entry per joint of the robot."""
    return {
        "robot.q0": c.robot.q0,
        "robot.viscous": c.robot.viscous,
        "robot.coulomb": c.robot.coulomb,
        "trajectory.q0_offset": c.trajectory.q0_offset,
        "scenario.disturbance_amplitude": c.scenario.disturbance_amplitude,
        **{f"gains.{k}": getattr(c.gains, k) for k in ("kc", "kt", "kp", "kd", "lam", "k")},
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


def validate(c: Config) -> None:
    """Range checks the types alone cannot express."""
    s = c.sim
    _check(s.dt > 0, f"config key 'sim.dt' must be > 0, got {s.dt}")
    _check(s.dt <= s.T, f"config key 'sim.T' must be >= sim.dt ({s.dt}), got {s.T}")
    _check(
        s.divergence_limit > 0,
        f"config key 'sim.divergence_limit' must be > 0, got {s.divergence_limit}",
    )
    _check(
        _whole_steps(s.T, s.dt),
        f"config key 'sim.T' ({s.T}) must be a whole number of steps of sim.dt ({s.dt})",
    )
    _check(
        s.substeps == "auto" or (isinstance(s.substeps, int) and s.substeps >= 1),
        f"config key 'sim.substeps' must be auto or a whole number >= 1, got {s.substeps!r}",
    )
    _check(
        s.compile in (True, False, "auto"),
        f"config key 'sim.compile' must be auto, true or false, got {s.compile!r}",
    )
    check_choice("robot.algorithm", c.robot.algorithm, ["crba", "aba"])
    if c.gains.rule is not None:
        check_choice("gains.rule.kind", c.gains.rule.kind, ["critically_damped"])
        _check(
            c.gains.rule.omega > 0,
            f"config key 'gains.rule.omega' must be > 0, got {c.gains.rule.omega}",
        )
    check_choice("dtype", c.dtype, ["float64", "float32"])
    t = c.trajectory
    _check(
        0 < t.amplitude <= 1,
        f"config key 'trajectory.amplitude' must be in (0, 1], got {t.amplitude}",
    )
    _check(0 <= t.margin < 1, f"config key 'trajectory.margin' must be in [0, 1), got {t.margin}")
    _check(
        min(t.frequencies) > 0,
        f"config key 'trajectory.frequencies' must be positive, got {list(t.frequencies)}",
    )
    check_choice("robot.dynamics", c.robot.dynamics, ["auto", "rigid_body"])
    _check(
        c.device == "cpu" or c.device == "cuda" or re.fullmatch(r"cuda:\d+", c.device) is not None,
        f"config key 'device': unknown device {c.device!r}; use cpu, cuda or cuda:N",
    )
    _check(
        c.scenario.payload_mass >= 0,
        f"config key 'scenario.payload_mass' must be >= 0, got {c.scenario.payload_mass}",
    )
    for name in ("kc", "kt", "kp", "kd", "lam", "k"):
        value = getattr(c.gains, name)
        _check(
            min(_numbers(value)) > 0,
            f"config key 'gains.{name}' must be positive, got {_shown(value)}",
        )
    for name in ("adaptation_rate", "k_sigma", "k_u"):
        value = getattr(c.gains, name)
        _check(value >= 0, f"config key 'gains.{name}' must be >= 0, got {value}")
    n = c.network
    _check(n.hidden >= 1, f"config key 'network.hidden' (r) must be >= 1, got {n.hidden}")
    _check(n.width_floor > 0, f"config key 'network.width_floor' must be > 0, got {n.width_floor}")
    for name in ("width_range", "centre_range", "weight_range"):
        lo, hi = getattr(n, name)
        _check(lo < hi, f"config key 'network.{name}': lower bound {lo} must be < upper bound {hi}")
    _check(
        len(set(c.baselines.controllers)) == len(c.baselines.controllers),
        "config key 'baselines.controllers' repeats a name",
    )
    _check(
        c.baselines.nnbc_seeds >= 1,
        f"config key 'baselines.nnbc_seeds' must be >= 1, got {c.baselines.nnbc_seeds}",
    )
    h = c.pretrain.horizon
    _check(
        s.dt <= h <= s.T,
        f"config key 'pretrain.horizon' must lie in [sim.dt, sim.T] = [{s.dt}, {s.T}], got {h}",
    )
    _check(
        _whole_steps(h, s.dt),
        f"config key 'pretrain.horizon' ({h}) must be a whole number of steps of sim.dt ({s.dt})",
    )
    p = c.pretrain
    _check(len(set(p.methods)) == len(p.methods), "config key 'pretrain.methods' repeats a name")
    _check(p.seeds >= 1, f"config key 'pretrain.seeds' must be >= 1, got {p.seeds}")
    _check(
        p.evaluations >= 1, f"config key 'pretrain.evaluations' must be >= 1, got {p.evaluations}"
    )
    for name, budget in p.budgets.items():
        _check(budget >= 1, f"config key 'pretrain.budgets.{name}' must be >= 1, got {budget}")
    validate_plant(c.plant)
    validate_tune(c.tune)
    _check(
        c.output.log_every >= 1,
        f"config key 'output.log_every' must be >= 1, got {c.output.log_every}",
    )


def validate_tune(t: TuneConfig) -> None:
    """The ``tune`` section on its own (names against the registries: experiment.check)."""
    _check(
        len(set(t.controllers)) == len(t.controllers),
        "config key 'tune.controllers' repeats a name",
    )
    _check(t.evaluations >= 1, f"config key 'tune.evaluations' must be >= 1, got {t.evaluations}")
    for name, budget in t.budgets.items():
        _check(budget >= 1, f"config key 'tune.budgets.{name}' must be >= 1, got {budget}")
    _check(t.seeds >= 1, f"config key 'tune.seeds' must be >= 1, got {t.seeds}")
    for name, (lo, hi) in t.box.items():
        _check(
            0 < lo < hi,
            f"config key 'tune.box.{name}': factors [{lo}, {hi}] must satisfy 0 < low < high "
            "(an empty or inverted box)",
        )
    _check(
        t.torque_rms_weight >= 0,
        f"config key 'tune.torque_rms_weight' must be >= 0, got {t.torque_rms_weight}",
    )


PLANT_ENGINES = ("torch", "mujoco")


def validate_plant(p: PlantConfig) -> None:
    """The ``plant`` section on its own (its lengths against the robot: :func:`check_plant`)."""
    check_choice("plant.engine", p.engine, PLANT_ENGINES)
    check_choice("plant.friction", p.friction, ["sgn", "native"])
    for i, name in enumerate(p.compare):
        check_choice(f"plant.compare[{i}]", name, PLANT_ENGINES)
    _check(len(set(p.compare)) == len(p.compare), "config key 'plant.compare' repeats an engine")
    _check(
        p.friction != "native" or "mujoco" in (p.engine, *p.compare),
        f"config key 'plant.friction': native (MuJoCo's damping + frictionloss) needs the "
        f"mujoco engine; plant.engine is {p.engine!r}, whose friction is sgn only",
    )
    limits = p.torque_limits
    if isinstance(limits, str):
        check_choice("plant.torque_limits", limits, ["none", "urdf"])
    elif limits is not None:
        _check(
            min(_numbers(limits)) >= 0,
            f"config key 'plant.torque_limits' must be >= 0, got {_shown(limits)}",
        )


def check_plant(p: PlantConfig, dof: int, robot_name: str) -> None:
    """A torque-limit list has one entry per joint of the robot."""
    limits = p.torque_limits
    if isinstance(limits, tuple) and len(limits) != dof:
        raise ConfigError(
            f"config key 'plant.torque_limits' has {len(limits)} entries but robot "
            f"{robot_name!r} has {dof} joints: give a number or a list of {dof}"
        )
