"""Typed config (arnac_torch/pipeline/config.py): SPEC defaults, YAML loading, --set overrides,
round trips, per-joint settings (a number or one entry per joint) and the objects a config builds
(``experiment.build_robot``, ``build_trajectory``, ``initial_position``).

The CLI side of bad input (exit code 2, one stderr line, nothing written) is in test_cli.py.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
import torch
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from arnac_torch import SineSum, TwoLinkArm, paper_trajectory
from arnac_torch.pipeline.config import (
    Config,
    ConfigError,
    TrajectoryConfig,
    apply_override,
    check_dof,
    from_dict,
    per_joint_keys,
)
from arnac_torch.pipeline.experiment import build_robot, build_trajectory, initial_position
from arnac_torch.pipeline.experiment import (
    load as load_config,  # the schema plus the checks of a run
)
from arnac_torch.robots import RigidBodyRobot

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "configs" / "tiny.yaml"
PAPER = ROOT / "configs" / "paper.yaml"
TEST_ARM = ROOT / "tests" / "assets" / "test_arm.urdf"
D64 = torch.float64
#: every per-joint setting as a number: a config that fits a robot with any number of joints
ANY_DOF = {
    "gains": {name: 10.0 for name in ("kc", "kt", "kp", "kd", "lam", "k")},
    "scenario": {"disturbance_amplitude": 1.0},
}


def tiny(*items: str) -> Config:
    """tiny.yaml with ``--set`` items, typed and validated but not checked against its robot
    (``from_dict``; ``load_config`` also builds the robot and refuses what does not fit)."""
    data = yaml.safe_load(TINY.read_text())
    for item in items:
        apply_override(data, item)
    return from_dict(data)


def write(tmp_path: Path, text: str, name: str = "c.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def dump_like_train(config: Config) -> str:
    """What train.main writes as the run directory's config.yaml."""
    return yaml.safe_dump(config.to_dict(), sort_keys=False)


# -- defaults are the paper's experiment (SPEC §1-§6) ---------------------------------------------
def test_defaults_equal_spec_values():
    c = Config()
    # §2 time and numbers
    assert (c.sim.T, c.sim.dt, c.sim.integrator) == (10.0, 1e-3, "rk4")
    assert c.sim.divergence_limit == 1e3
    assert c.dtype == "float64"
    assert c.device == "cpu"
    # §1 robot: the closed-form two-link arm of Table 1, q(0) of Table 1, gravity along -z
    r = c.robot
    assert (r.urdf, r.end_link, r.gravity, r.q0) == (
        "two_link",
        None,
        (0.0, 0.0, -9.81),
        (0.6, 0.4),
    )
    assert (r.viscous, r.coulomb, r.dynamics) == (None, None, "auto")  # friction of the model
    # §1 scenario: friction from 0, a 0.5-kg payload at the tip at 3 s, disturbance from 6 s
    s = c.scenario
    assert s.friction is True
    assert (s.payload_time, s.payload_mass, s.payload_link) == (3.0, 0.5, None)
    assert (s.disturbance_time, s.disturbance_amplitude, s.disturbance_frequency) == (
        6.0,
        (2.0, 10.0),
        10.0,
    )
    # the trajectory: null kind (the paper's for two_link), the auto pattern's settings
    t = c.trajectory
    assert (t.kind, t.amplitude, t.frequencies, t.margin, t.q0_offset) == (
        None,
        0.5,
        (1.0, 2.0),
        0.1,
        None,
    )
    # §3 gains
    g = c.gains
    assert (g.kc, g.kt) == ((60.0, 80.0), (15.0, 35.0))
    assert (g.kp, g.kd) == ((1400.0, 800.0), (35.0, 20.0))
    assert (g.lam, g.k) == ((10.0, 5.0), (55.0, 40.0))
    assert g.adaptation_rate == 20.0  # X acts as the scalar 20
    assert (g.k_sigma, g.k_u) == (0.5, 0.5)
    # §3 network: r = 10, ranges of eq. 36 text, a positive width floor
    n = c.network
    assert n.hidden == 10
    assert n.width_range == (-10.0, 10.0)
    assert n.centre_range == (-1.0, 1.0)
    assert n.weight_range == (-5.0, 5.0)
    assert 0 < n.width_floor <= 1e-3
    assert c.baselines.controllers == ["ctc", "pd", "nnbc"]
    assert c.baselines.nnbc_seeds > 1  # nnbc reported over several seeds, never one
    # §4 pretraining horizon: the stage before the first change
    p = c.pretrain
    assert p.horizon == 3.0
    # §5 ACROA: ReacNum = 50, 100 iterations; the gradient baseline: 8 starts, lr 0.05
    assert p.methods == ["acroa", "grad"] and p.seeds == 3
    assert p.options["acroa"] == {"reac_num": 50, "iterations": 100}
    assert p.options["grad"] == {"starts": 8, "lr": 0.05}
    assert (p.evaluations, p.budgets) == (10_000, {"grad": 400})
    assert c.output.tensorboard and c.output.figures
    assert from_dict(c.to_dict()) == c  # the defaults pass their own schema


def test_default_robot_is_table_1():
    robot = build_robot(Config())
    assert isinstance(robot, TwoLinkArm)  # the closed form, not the URDF rigid-body model
    assert (robot.m1, robot.m2, robot.l1, robot.l2, robot.g) == (2.0, 1.0, 0.8, 1.0, 9.81)
    assert robot.viscous_coefficients == (10.0, 3.0)  # eq. 28
    assert robot.coulomb_coefficients == (0.4, 0.1)
    assert isinstance(build_trajectory(Config(), robot), SineSum)
    assert initial_position(Config(), paper_trajectory(), 2) == (0.6, 0.4)


def test_paper_yaml_is_the_defaults():
    """paper.yaml spells out the defaults; its one difference, ``trajectory.kind: paper``, is
    what the default ``null`` resolves to for the two-link arm."""
    paper = load_config(PAPER)
    assert paper == dataclasses.replace(Config(), trajectory=TrajectoryConfig(kind="paper"))
    robot = build_robot(paper)
    t = torch.linspace(0, 10, 101, dtype=D64)
    for config in (paper, Config()):
        trajectory = build_trajectory(config, robot)
        torch.testing.assert_close(trajectory(t), paper_trajectory()(t), rtol=0, atol=0)


def test_defaults_are_independent_instances():
    a, b = Config(), Config()
    a.baselines.controllers.append("ctc")
    a.pretrain.options["acroa"]["reac_num"] = 3
    a.pretrain.methods.append("de")
    assert b.baselines.controllers == ["ctc", "pd", "nnbc"]
    assert b.pretrain.options["acroa"]["reac_num"] == 50
    assert b.pretrain.methods == ["acroa", "grad"]


# -- load_config and overrides --------------------------------------------------------------------
def test_load_tiny_config():
    c = load_config(TINY)
    assert c.name == "tiny"
    assert (c.sim.T, c.pretrain.horizon) == (0.2, 0.05)
    assert c.baselines.nnbc_seeds == 2
    p = c.pretrain
    assert (p.methods, p.seeds, p.evaluations, p.budgets) == (["acroa", "grad"], 1, 16, {"grad": 2})
    assert p.options == {"acroa": {"reac_num": 4, "iterations": 2}, "grad": {"starts": 2}}
    assert c.output.log_every == 10
    # everything not in the file keeps its default
    assert c.gains == Config().gains
    assert c.robot == Config().robot
    assert c.scenario == Config().scenario
    assert c.trajectory == Config().trajectory


def test_name_defaults_to_file_stem(tmp_path):
    assert load_config(write(tmp_path, "seed: 3\n", "my-exp.yaml")).name == "my-exp"
    assert load_config(write(tmp_path, "", "empty.yaml")) == dataclasses.replace(
        Config(), name="empty"
    )


def test_load_config_with_overrides():
    c = load_config(
        TINY,
        [
            "pretrain.seeds=2",
            "gains.k=[1, 2.5]",
            "gains.kp=900",
            "scenario.disturbance_time=null",
            "scenario.payload_mass=1.25",
            "robot.q0=null",
            "robot.viscous=[1, 2]",
            "trajectory.kind=auto",
            "output.figures=false",
            "sim.T=1",
            "name=other run",
            "seed=5",
        ],
    )
    assert c.pretrain.seeds == 2
    assert c.gains.k == (1.0, 2.5)
    assert c.gains.kp == 900.0 and isinstance(c.gains.kp, float)
    assert c.scenario.disturbance_time is None and c.scenario.payload_mass == 1.25
    assert c.robot.q0 is None and c.robot.viscous == (1.0, 2.0)
    assert c.trajectory.kind == "auto"
    assert c.output.figures is False
    assert c.sim.T == 1.0 and isinstance(c.sim.T, float)
    assert c.name == "other run"
    assert c.seed == 5
    # untouched keys of the file survive
    assert c.pretrain.options["acroa"] == {"reac_num": 4, "iterations": 2}
    assert c.pretrain.horizon == 0.05


def test_override_applies_after_file_and_later_override_wins():
    c = load_config(TINY, ["pretrain.evaluations=7", "pretrain.evaluations=9"])
    assert c.pretrain.evaluations == 9


def test_override_creates_missing_section(tmp_path):
    c = load_config(write(tmp_path, "seed: 1\n"), ["robot.urdf=two_link", "network.hidden=3"])
    assert (c.robot.urdf, c.network.hidden) == ("two_link", 3)
    nested = load_config(TINY, ["pretrain.options.grad.lr=0.5"])
    assert nested.pretrain.options["grad"] == {"starts": 2, "lr": 0.5}


@pytest.mark.parametrize(
    ("item", "expected"),
    [
        ("a.b=[1, 2]", [1, 2]),
        ("a.b=[ctc, pd]", ["ctc", "pd"]),
        ("a.b=null", None),
        ("a.b=~", None),
        ("a.b=", None),
        ("a.b=true", True),
        ("a.b=false", False),
        ("a.b=3", 3),
        ("a.b=0.25", 0.25),
        ("a.b='3'", "3"),
        ("a.b=hello world", "hello world"),
        ("a.b=x=y", "x=y"),  # only the first '=' separates key and value
        ("a.b={c: 1}", {"c": 1}),
    ],
)
def test_set_values_are_parsed_as_yaml(item, expected):
    data: dict = {"a": {"z": 0}}
    apply_override(data, item)
    assert data == {"a": {"z": 0, "b": expected}}


def test_set_nested_key_creates_sections():
    data: dict = {}
    apply_override(data, "x.y.z=1")
    assert data == {"x": {"y": {"z": 1}}}


@pytest.mark.parametrize(
    ("item", "match"),
    [
        ("pretrain.seeds", "--set expects key=value, got 'pretrain.seeds'"),
        ("=5", "--set expects key=value"),
        ("  =5", "--set expects key=value"),
        ("pretrain.seeds=[1,", "cannot parse value"),
        ("sim.T.x=1", "'T' is not a section"),
    ],
)
def test_bad_set_syntax_raises(item, match):
    with pytest.raises(ConfigError, match=match):
        load_config(TINY, [item])


@pytest.mark.parametrize(
    ("item", "match"),
    [
        ("pretrain.seeds=many", r"'pretrain.seeds' must be an integer, got 'many'"),
        ("pretrain.seeds=true", r"'pretrain.seeds' must be an integer, got True"),
        ("pretrain.evaluations=2.5", r"'pretrain.evaluations' must be an integer, got 2.5"),
        ("sim.dt=fast", r"'sim.dt' must be a number, got 'fast'"),
        ("sim.T=true", r"'sim.T' must be a number, got True"),
        ("gains.k=fast", r"'gains.k' must be a number or a list of numbers, got 'fast'"),
        ("gains.k=true", r"'gains.k' must be a number or a list of numbers, got True"),
        ("gains.k=[]", r"'gains.k' must be a list of numbers, got \[\]"),
        ("gains.k=[1, x]", r"'gains.k\[1\]' must be a number"),
        ("gains.kp={a: 1}", r"'gains.kp' must be a number or a list of numbers"),
        ("robot.viscous=fast", r"'robot.viscous' must be a number or a list of numbers"),
        ("scenario.disturbance_amplitude=[2, no]", r"'scenario.disturbance_amplitude\[1\]'"),
        ("robot.q0=0.5", r"'robot.q0' must be a list of numbers, got 0.5"),
        ("robot.gravity=[0, 0]", r"'robot.gravity' must be a list of 3 numbers"),
        ("robot.end_link=5", r"'robot.end_link' must be a str, got 5"),
        ("trajectory.frequencies=[1]", r"'trajectory.frequencies' must be a list of 2 numbers"),
        ("baselines.controllers=ctc", r"'baselines.controllers' must be a list"),
        ("pretrain.methods=acroa", r"'pretrain.methods' must be a list"),
        ("pretrain.budgets=5", r"'pretrain.budgets' must be a mapping"),
        ("pretrain.options.grad=5", r"'pretrain.options.grad' must be a mapping of options"),
        ("output.figures=yes please", r"'output.figures' must be a bool"),
        ("sim=fast", r"'sim' must be a mapping"),
        ("robot=two_link", r"'robot' must be a mapping of settings"),
    ],
)
def test_wrong_types_name_the_key(item, match):
    with pytest.raises(ConfigError, match=match):
        load_config(TINY, [item])


@pytest.mark.parametrize(
    ("item", "match"),
    [
        ("trajectory.kind=circle", r"'trajectory.kind': unknown name 'circle'; valid: paper, auto"),
        ("trajectory.amplitude=0", r"'trajectory.amplitude' must be in \(0, 1\]"),
        ("trajectory.margin=1", r"'trajectory.margin' must be in \[0, 1\)"),
        ("trajectory.frequencies=[0, 1]", r"'trajectory.frequencies' must be positive"),
        ("robot.dynamics=fast", r"'robot.dynamics': unknown name 'fast'; valid: auto, rigid_body"),
        ("scenario.payload_mass=-1", r"'scenario.payload_mass' must be >= 0"),
        ("gains.kp=0", r"'gains.kp' must be positive, got 0.0"),
        ("gains.lam=[10, -5]", r"'gains.lam' must be positive, got \[10.0, -5.0\]"),
        ("pretrain.methods=[lbfgs]", r"'pretrain.methods': unknown name 'lbfgs'; valid: acroa"),
        ("pretrain.methods=[acroa, acroa]", r"'pretrain.methods' repeats a name"),
        ("pretrain.seeds=0", r"'pretrain.seeds' must be >= 1"),
        ("pretrain.evaluations=0", r"'pretrain.evaluations' must be >= 1"),
        ("pretrain.budgets={lbfgs: 3}", r"'pretrain.budgets': unknown name 'lbfgs'"),
        ("pretrain.budgets={grad: 0}", r"'pretrain.budgets.grad' must be >= 1"),
        (
            "pretrain.options={acroa: {iteratons: 3}}",
            r"'pretrain.options.acroa': unknown option\(s\) 'iteratons' for method 'acroa'",
        ),
    ],
)
def test_out_of_range_values_name_the_key(item, match):
    with pytest.raises(ConfigError, match=match):
        load_config(TINY, [item])


@pytest.mark.parametrize(
    ("item", "match"),
    [
        (
            "robot.urdff=x",
            r"unknown config key 'robot.urdff'; did you mean 'robot.urdf'\? \(valid keys in "
            r"'robot': urdf, end_link, gravity, q0, viscous, coulomb, dynamics, algorithm\)",
        ),
        ("robot.mass=1", r"unknown config key 'robot.mass' \(valid keys in 'robot': urdf,"),
        # keys of the old layout: the plant section, the two-link mass change, acroa/grad
        ("plant.m2=1.5", r"unknown config key 'plant.m2'"),
        ("scenario.mass_change_time=3", r"unknown config key 'scenario.mass_change_time'"),
        ("scenario.m2_after=1.5", r"unknown config key 'scenario.m2_after'"),
        ("scenario.trajectory=paper", r"unknown config key 'scenario.trajectory'"),
        ("acroa.iterations=5", r"unknown config key 'acroa'"),
        ("trajectory.kinds=auto", r"did you mean 'trajectory.kind'\?"),
    ],
)
def test_unknown_keys_are_named(item, match):
    with pytest.raises(ConfigError, match=match):
        load_config(TINY, [item])


def test_unknown_scenario_key_lists_the_new_keys():
    with pytest.raises(ConfigError) as info:
        load_config(TINY, ["scenario.mass_change_time=3"])
    for key in ("payload_time", "payload_mass", "payload_link", "disturbance_amplitude"):
        assert key in str(info.value)


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


def test_from_dict_rejects_non_mapping():
    with pytest.raises(ConfigError, match="mapping"):
        from_dict([1, 2])  # type: ignore[arg-type]


def test_yaml_top_level_must_be_a_mapping(tmp_path):
    with pytest.raises(ConfigError, match="mapping"):
        load_config(write(tmp_path, "- a\n- b\n"))


@pytest.mark.parametrize("how", ["file", "set"])
def test_exponent_floats_are_numbers(tmp_path, how):
    if how == "file":
        c = load_config(
            write(tmp_path, "sim:\n  dt: 5e-4\n  T: 1e-1\npretrain:\n  horizon: 5e-2\n")
        )
    else:
        c = load_config(TINY, ["sim.dt=5e-4", "sim.T=1e-1", "pretrain.horizon=5e-2"])
    assert (c.sim.dt, c.sim.T) == (5e-4, 0.1)


# -- per-joint settings: a number (every joint) or a list (one entry per joint) -----------------
PER_JOINT = [
    "gains.kc",
    "gains.kt",
    "gains.kp",
    "gains.kd",
    "gains.lam",
    "gains.k",
    "robot.viscous",
    "robot.coulomb",
    "scenario.disturbance_amplitude",
    "trajectory.q0_offset",
]


@pytest.mark.parametrize(
    ("text", "expected"),
    [("55", 55.0), ("0.25", 0.25), ("[1, 2]", (1.0, 2.0)), ("[1, 2, 3.5]", (1.0, 2.0, 3.5))],
)
def test_per_joint_is_a_number_or_a_list(text, expected):
    for key in PER_JOINT:
        c = tiny(f"{key}={text}")
        section, name = key.split(".")
        value = getattr(getattr(c, section), name)
        assert value == expected, key
        assert type(value) is type(expected), key  # a float, or a tuple of floats
        assert all(type(v) is float for v in (value if isinstance(value, tuple) else [value]))
    sim2real = {"scenario.noise.q", "scenario.noise.qd", "scenario.quantisation.q"}
    sim2real |= {f"plant.model_error.{k}" for k in ("mass", "com", "inertia", "viscous", "coulomb")}
    assert set(per_joint_keys(Config())) == {"robot.q0", *PER_JOINT, *sim2real}


def test_check_dof_names_the_key_and_the_robot():
    check_dof(Config(), 2, "two_link")  # the defaults fit the two-link arm
    config = tiny("gains.kp=[1, 2, 3]")
    with pytest.raises(ConfigError) as info:
        check_dof(config, 2, "two_link")
    assert str(info.value) == (
        "config key 'gains.kp' has 3 entries but robot 'two_link' has 2 joints: "
        "give a number or a list of 2"
    )
    with pytest.raises(ConfigError) as info:
        check_dof(tiny("robot.q0=[0.1]"), 2, "two_link")
    assert str(info.value) == (
        "config key 'robot.q0' has 1 entries but robot 'two_link' has 2 joints: "
        "give a number or a list of 2 (or null: q_d(0) + trajectory.q0_offset)"
    )
    # numbers fit any robot; the paper's lists do not fit seven joints
    anywhere = from_dict({**ANY_DOF, "robot": {"q0": None}})
    check_dof(anywhere, 7, "panda")
    with pytest.raises(ConfigError, match="robot 'panda' has 7 joints: give a number or a list"):
        check_dof(Config(), 7, "panda")
    with pytest.raises(ConfigError, match="'scenario.disturbance_amplitude' has 2 entries"):
        check_dof(from_dict({"gains": ANY_DOF["gains"], "robot": {"q0": None}}), 7, "panda")


# -- what a config builds: the robot, its trajectory, q(0) ----------------------------------------
def test_build_robot_two_link_gravity_and_friction_overrides():
    robot = build_robot(load_config(TINY, ["robot.gravity=[0, 0, -9.5]"]))
    assert isinstance(robot, TwoLinkArm) and robot.g == 9.5
    robot = build_robot(load_config(TINY, ["robot.viscous=2", "robot.coulomb=[0.3, 0.7]"]))
    assert robot.viscous_coefficients == (2.0, 2.0)
    assert robot.coulomb_coefficients == (0.3, 0.7)
    only_viscous = build_robot(load_config(TINY, ["robot.viscous=[1, 4]"]))
    assert only_viscous.viscous_coefficients == (1.0, 4.0)
    assert only_viscous.coulomb_coefficients == (0.4, 0.1)  # null keeps the model's


def test_build_robot_rigid_body_two_link_equals_the_closed_form():
    urdf = build_robot(load_config(TINY, ["robot.dynamics=rigid_body"]))
    assert isinstance(urdf, RigidBodyRobot) and urdf.dof == 2
    closed = build_robot(Config())
    q = torch.rand(6, 2, dtype=D64, generator=torch.Generator().manual_seed(0)) * 4 - 2
    torch.testing.assert_close(urdf.mass_matrix(q), closed.mass_matrix(q), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(urdf.gravity(q), closed.gravity(q), rtol=1e-12, atol=1e-12)


def test_the_trajectory_follows_the_config_not_the_dynamics_class():
    """two_link keeps the paper's trajectory whether its plant is the closed form or RNEA."""
    t = torch.linspace(0, 2, 5, dtype=D64)
    closed, urdf = load_config(TINY), load_config(TINY, ["robot.dynamics=rigid_body"])
    a = build_trajectory(closed, build_robot(closed))(t)
    b = build_trajectory(urdf, build_robot(urdf))(t)
    assert torch.equal(a, b) and torch.equal(a, paper_trajectory()(t))


@pytest.mark.parametrize(
    ("items", "match"),
    [
        (["robot.gravity=[0, -9.81, 0]"], r"'robot.gravity'.*along -z"),
        (["scenario.payload_link=elbow"], r"'scenario.payload_link'.*'tip' only"),
        (["robot.urdf=no_such_robot"], r"no_such_robot.*not found"),
        (["gains.kp=[1, 2, 3]"], r"'gains.kp' has 3 entries but robot 'two_link' has 2 joints"),
        pytest.param(
            ["robot.viscous=[1, 2, 3]"],
            r"'robot.viscous' has 3 entries",
            id="friction-list-of-the-wrong-length",
        ),
        (["scenario.disturbance_amplitude=[1]"], r"'scenario.disturbance_amplitude' has 1"),
    ],
)
def test_settings_that_do_not_fit_the_robot_are_config_errors(items, match):
    config = tiny(*items)  # each is valid on its own; only the robot tells
    with pytest.raises(ConfigError, match=match):
        build_robot(config)
    with pytest.raises(ConfigError, match=match):  # load_config builds the robot to check
        load_config(TINY, items)


def test_a_urdf_robot_needs_settings_that_fit_its_joints():
    config = from_dict({**ANY_DOF, "robot": {"urdf": str(TEST_ARM), "end_link": "tool"}})
    with pytest.raises(ConfigError, match="'robot.q0' has 2 entries but robot 'test_arm' has 4"):
        build_robot(config)
    config = from_dict(
        {**ANY_DOF, "robot": {"urdf": str(TEST_ARM), "end_link": "tool", "q0": None}}
    )
    robot = build_robot(config)
    assert isinstance(robot, RigidBodyRobot) and robot.dof == 4
    # null kind: the auto trajectory for a robot other than two_link; q(0) = q_d(0) + offset
    trajectory = build_trajectory(config, robot)
    q_d0 = trajectory(torch.zeros((), dtype=D64))[0]
    q0 = initial_position(config, trajectory, robot.dof)
    torch.testing.assert_close(
        torch.tensor(q0, dtype=D64) - q_d0, torch.tensor([0.3, -0.3, 0.3, -0.3], dtype=D64)
    )
    offset = dataclasses.replace(config, trajectory=TrajectoryConfig(q0_offset=0.1))
    q0 = initial_position(offset, trajectory, robot.dof)
    torch.testing.assert_close(torch.tensor(q0, dtype=D64) - q_d0, torch.full((4,), 0.1, dtype=D64))
    paper = dataclasses.replace(config, trajectory=TrajectoryConfig(kind="paper"))
    with pytest.raises(ConfigError, match="the paper trajectory is for 2 joints"):
        build_trajectory(paper, robot)


def test_relative_urdf_path_is_read_from_the_configs_folder(tmp_path, monkeypatch):
    folder = tmp_path / "configs"
    folder.mkdir()
    shutil.copy(TEST_ARM, folder / "arm.urdf")
    settings = {**ANY_DOF, "robot": {"urdf": "arm.urdf", "end_link": "tool", "q0": None}}
    path = write(folder, yaml.safe_dump(settings))
    monkeypatch.chdir(tmp_path)  # the working directory is not the config's folder
    config = load_config(path)
    robot = build_robot(config)
    assert isinstance(robot, RigidBodyRobot) and robot.dof == 4
    # written back absolute, so that a run's config.yaml stands on its own
    assert Path(config.robot.urdf) == (folder / "arm.urdf").resolve()
    assert load_config(write(tmp_path, dump_like_train(config))) == config


# -- round trips ----------------------------------------------------------------------------------
def _assert_plain(value):
    if isinstance(value, dict):
        for k, v in value.items():
            assert isinstance(k, str)
            _assert_plain(v)
    elif isinstance(value, list):
        for v in value:
            _assert_plain(v)
    else:
        assert value is None or isinstance(value, (bool, int, float, str)), value


@pytest.mark.parametrize("source", ["defaults", "paper", "tiny"])
def test_to_dict_from_dict_round_trip(source):
    config = {"defaults": Config(), "paper": load_config(PAPER), "tiny": load_config(TINY)}[source]
    data = config.to_dict()
    _assert_plain(data)
    assert from_dict(data) == config
    # and through the YAML text train writes as config.yaml
    assert from_dict(yaml.safe_load(dump_like_train(config))) == config


def test_written_config_yaml_reloads_to_same_config(tmp_path):
    config = load_config(
        TINY,
        [
            "scenario.payload_time=null",
            "gains.k=[1.5e-3, 40]",
            "gains.kp=900",
            "robot.viscous=2",
            "robot.q0=null",
            "trajectory.q0_offset=[0.1, -0.1]",
        ],
    )
    path = write(tmp_path, dump_like_train(config), "config.yaml")
    assert load_config(path) == config  # the stored name wins over the file stem "config"


_pos = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False, allow_infinity=False)
_per_joint = _pos | st.tuples(_pos, _pos) | st.tuples(_pos, _pos, _pos)
_box = st.tuples(st.floats(-1e6, 1e6, allow_nan=False), st.floats(1e-6, 1e6, allow_nan=False)).map(
    lambda t: (t[0], t[0] + t[1])
)


def _listed(value):
    return list(value) if isinstance(value, tuple) else value


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    k=_per_joint,
    lam=_per_joint,
    amplitude=st.floats(0, 100, allow_nan=False) | st.tuples(_pos, _pos),
    rate=st.floats(0, 1e3, allow_nan=False),
    hidden=st.integers(1, 64),
    weight_range=_box,
    evaluations=st.integers(1, 10**6),
    reac_num=st.integers(2, 200),
    payload_time=st.none() | st.floats(0, 10, allow_nan=False),
    payload_mass=st.floats(0, 10, allow_nan=False),
    q0=st.none() | st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
    friction=st.booleans(),
    kind=st.none() | st.sampled_from(["paper", "auto"]),
    controllers=st.lists(st.sampled_from(["ctc", "pd", "nnbc"]), max_size=3, unique=True),
    methods=st.lists(st.sampled_from(["acroa", "grad", "cmaes", "de"]), max_size=4, unique=True),
)
def test_round_trip_property(
    seed,
    k,
    lam,
    amplitude,
    rate,
    hidden,
    weight_range,
    evaluations,
    reac_num,
    payload_time,
    payload_mass,
    q0,
    friction,
    kind,
    controllers,
    methods,
):
    config = from_dict(
        {
            "seed": seed,
            "robot": {"q0": _listed(q0)},
            "gains": {"k": _listed(k), "lam": _listed(lam), "adaptation_rate": rate},
            "network": {"hidden": hidden, "weight_range": list(weight_range)},
            "pretrain": {
                "methods": methods,
                "evaluations": evaluations,
                "options": {"acroa": {"reac_num": reac_num}},
            },
            "scenario": {
                "payload_time": payload_time,
                "payload_mass": payload_mass,
                "friction": friction,
                "disturbance_amplitude": _listed(amplitude),
            },
            "trajectory": {"kind": kind},
            "baselines": {"controllers": controllers},
        }
    )
    assert config.gains.k == (float(k) if not isinstance(k, tuple) else k)
    assert from_dict(config.to_dict()) == config
    assert from_dict(yaml.safe_load(dump_like_train(config))) == config


# -- every arm of example-robot-data the docs list is a builtin name (issue 33, item 9) ---------
#: (builtin name, end link, joints): the README's table of arms
EXAMPLE_ROBOT_DATA_ARMS = [
    ("panda", "panda_link8", 7),
    ("ur3", "tool0", 6),
    ("ur5", "tool0", 6),
    ("ur10", "tool0", 6),
    ("xarm7", "link_eef", 7),
    ("kinova", "j2s6s200_end_effector", 6),
    ("z1", "link06", 6),
    ("so100", "jaw", 6),
    ("so101", "moving_jaw_so101_v1_link", 6),
    ("talos_arm", "arm_left_7_link", 6),
]


@pytest.mark.parametrize(("name", "end_link", "dof"), EXAMPLE_ROBOT_DATA_ARMS)
def test_every_listed_arm_is_a_builtin_name(name, end_link, dof):
    """``--set robot.urdf=<name>`` on panda.yaml loads the arm, and its model is Pinocchio's."""
    pin = pytest.importorskip("pinocchio")
    config = load_config(ROOT / "configs" / "panda.yaml", [f"robot.urdf={name}"])
    robot = build_robot(config)
    assert (robot.dof, robot.end_link, robot.urdf) == (dof, end_link, name)
    full = pin.buildModelFromUrdf(str(robot.chain.path))
    lock = [full.getJointId(j) for j in full.names[1:] if j not in robot.joint_names]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    assert tuple(model.names[1:]) == robot.joint_names
    q = torch.rand(dof, dtype=D64, generator=torch.Generator().manual_seed(1)) - 0.5
    x = pin.integrate(model, pin.neutral(model), q.numpy())
    expected = pin.crba(model, model.createData(), x)
    expected = torch.from_numpy(expected).triu() + torch.from_numpy(expected).triu(1).T
    torch.testing.assert_close(robot.mass_matrix(q), expected, rtol=1e-9, atol=1e-12)


# -- the schema: one declaration, with its names and descriptions -------------------------------
def test_every_key_has_a_description_and_the_gains_are_named_once():
    from arnac_torch import names, paper
    from arnac_torch.pipeline.config import GainsConfig, json_schema

    schema = json_schema()
    for section, spec in schema["$defs"].items():
        for key, prop in spec["properties"].items():
            assert prop.get("description"), f"{section}.{key}"
    gains = schema["$defs"]["GainsConfig"]["properties"]
    assert tuple(gains) == (*names.GAINS, "rule")
    assert tuple(f.name for f in dataclasses.fields(paper.Gains)) == names.GAINS
    assert tuple(f.name for f in dataclasses.fields(GainsConfig))[:-1] == names.GAINS
    engines = schema["$defs"]["PlantConfig"]["properties"]["engine"]
    assert engines["enum"] == list(names.ENGINES)


@pytest.mark.parametrize(
    ("item", "expected"),
    [
        ("sim.compile=auto", "auto"),
        ("sim.compile=true", True),
        ("sim.compile=false", False),
        ("robot.algorithm=aba", "aba"),
        ("robot.algorithm=crba", "crba"),
    ],
)
def test_compile_and_algorithm_keys(item, expected):
    key, _ = item.split("=")
    section, name = key.split(".")
    assert getattr(getattr(tiny(item), section), name) == expected
    assert (Config().sim.compile, Config().robot.algorithm) == ("auto", "crba")


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("sim.compile=yes please", "config key 'sim.compile' must be auto, true or false, got "),
        (
            "robot.algorithm=abba",
            "config key 'robot.algorithm': unknown name 'abba'; did you mean 'aba'? valid: "
            "crba, aba",
        ),
        (
            "sim.integrator=rk5",
            "config key 'sim.integrator': unknown name 'rk5'; did you mean 'rk4'? valid: rk4, "
            "euler, implicit_euler",
        ),
        ("plant.compare=[torch, bulet]", "config key 'plant.compare[1]': unknown name 'bulet'"),
        ("tune.box={kp: [2, 1]}", "config key 'tune.box.kp': factors [2.0, 1.0] must satisfy"),
        ("sim.dt=0", "config key 'sim.dt' must be > 0, got 0.0"),
        ("network.hidden=0", "config key 'network.hidden' must be >= 1, got 0"),
    ],
)
def test_the_schema_says_one_line_naming_the_key(item, message):
    """The schema alone (no robot, no registry) refuses these, in one line."""
    with pytest.raises(ConfigError) as info:
        tiny(item)
    assert str(info.value).startswith(message) and "\n" not in str(info.value)


def test_the_published_json_schemas_agree_with_the_validators():
    """Every shipped config (its extends resolved) and sweep file is valid by the JSON Schema
    the package publishes, as by its validator; a typo is not."""
    import jsonschema

    from arnac_torch.pipeline.config import _read_config_file, json_schema
    from arnac_torch.pipeline.sweep import read_sweep_file, sweep_schema

    configs = jsonschema.Draft202012Validator(json_schema())
    sweeps = jsonschema.Draft202012Validator(sweep_schema())
    for path in sorted((ROOT / "configs").glob("*.yaml")):
        if "base" in yaml.safe_load(path.read_text()):  # a sweep file
            assert not list(sweeps.iter_errors(yaml.safe_load(path.read_text()))), path.name
            read_sweep_file(path)
            continue
        data = _read_config_file(path)
        assert not list(configs.iter_errors(data)), path.name
        from_dict(data)
    assert list(configs.iter_errors({"robot": {"urdff": "x"}}))
    assert list(configs.iter_errors({"plant": {"engine": "bullet"}}))
    assert list(sweeps.iter_errors({"base": "quick.yaml", "gird": {}}))
