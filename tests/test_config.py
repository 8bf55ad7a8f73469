"""Typed config (arnac_torch/config.py): SPEC defaults, YAML loading, --set overrides, round trips.

The CLI side of bad input (exit code 2, one stderr line, nothing written) is in test_cli.py.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from arnac_torch.config import (
    Config,
    ConfigError,
    apply_override,
    from_dict,
    load_config,
    validate,
)

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "configs" / "tiny.yaml"
PAPER = ROOT / "configs" / "paper.yaml"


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
    assert c.dtype == "float64"
    assert c.device == "cpu"
    # §1 plant, Table 1 and eq. 28
    p = c.plant
    assert (p.m1, p.m2, p.l1, p.l2, p.g) == (2.0, 1.0, 0.8, 1.0, 9.81)
    assert p.viscous == (10.0, 3.0)
    assert p.coulomb == (0.4, 0.1)
    assert p.q0 == (0.6, 0.4)
    # §1 scenario: friction from 0, m2 -> 1.5 kg at 3 s, disturbance from 6 s
    s = c.scenario
    assert s.friction is True
    assert (s.mass_change_time, s.m2_after, s.disturbance_time) == (3.0, 1.5, 6.0)
    assert s.trajectory == "paper"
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
    assert c.pretrain.horizon == 3.0
    # §5 ACROA: ReacNum = 50, 100 iterations, uniform start
    assert (c.acroa.reac_num, c.acroa.iterations, c.acroa.init) == (50, 100, "uniform")
    assert c.acroa.enabled and c.grad.enabled
    assert c.output.tensorboard and c.output.figures
    validate(c)  # the defaults are a valid config


def test_paper_yaml_is_the_defaults():
    assert load_config(PAPER) == Config()


def test_defaults_are_independent_instances():
    a, b = Config(), Config()
    a.baselines.controllers.append("ctc")
    assert b.baselines.controllers == ["ctc", "pd", "nnbc"]


# -- load_config and overrides --------------------------------------------------------------------
def test_load_tiny_config():
    c = load_config(TINY)
    assert c.name == "tiny"
    assert (c.sim.T, c.pretrain.horizon) == (0.2, 0.05)
    assert c.baselines.nnbc_seeds == 2
    assert (c.acroa.reac_num, c.acroa.iterations, c.acroa.seeds) == (4, 2, 1)
    assert (c.grad.starts, c.grad.steps, c.grad.seeds) == (2, 1, 1)
    assert c.output.log_every == 10
    # everything not in the file keeps its default
    assert c.gains == Config().gains
    assert c.plant == Config().plant


def test_name_defaults_to_file_stem(tmp_path):
    assert load_config(write(tmp_path, "seed: 3\n", "my-exp.yaml")).name == "my-exp"
    assert load_config(write(tmp_path, "", "empty.yaml")) == dataclasses.replace(
        Config(), name="empty"
    )


def test_load_config_with_overrides():
    c = load_config(
        TINY,
        [
            "acroa.iterations=7",
            "gains.k=[1, 2.5]",
            "scenario.disturbance_time=null",
            "output.figures=false",
            "sim.T=1",
            "name=other run",
            "seed=5",
        ],
    )
    assert c.acroa.iterations == 7
    assert c.gains.k == (1.0, 2.5)
    assert c.scenario.disturbance_time is None
    assert c.output.figures is False
    assert c.sim.T == 1.0 and isinstance(c.sim.T, float)
    assert c.name == "other run"
    assert c.seed == 5
    # untouched keys of the file survive
    assert c.acroa.reac_num == 4
    assert c.pretrain.horizon == 0.05


def test_override_applies_after_file_and_later_override_wins():
    c = load_config(TINY, ["acroa.iterations=7", "acroa.iterations=9"])
    assert c.acroa.iterations == 9


def test_override_creates_missing_section(tmp_path):
    c = load_config(write(tmp_path, "seed: 1\n"), ["grad.lr=0.5", "network.hidden=3"])
    assert (c.grad.lr, c.network.hidden) == (0.5, 3)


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
        ("acroa.iterations", "--set expects key=value, got 'acroa.iterations'"),
        ("=5", "--set expects key=value"),
        ("  =5", "--set expects key=value"),
        ("acroa.iterations=[1,", "cannot parse value"),
        ("sim.T.x=1", "'T' is not a section"),
    ],
)
def test_bad_set_syntax_raises(item, match):
    with pytest.raises(ConfigError, match=match):
        load_config(TINY, [item])


@pytest.mark.parametrize(
    ("item", "match"),
    [
        ("acroa.iterations=many", r"'acroa.iterations' must be an integer, got 'many'"),
        ("acroa.iterations=true", r"'acroa.iterations' must be an integer, got True"),
        ("acroa.reac_num=2.5", r"'acroa.reac_num' must be an integer, got 2.5"),
        ("sim.dt=fast", r"'sim.dt' must be a number, got 'fast'"),
        ("sim.T=true", r"'sim.T' must be a number, got True"),
        ("gains.k=55", r"'gains.k' must be a list of 2 numbers"),
        ("gains.k=[1, 2, 3]", r"'gains.k' must be a list of 2 numbers"),
        ("gains.k=[1, x]", r"'gains.k\[1\]' must be a number"),
        ("baselines.controllers=ctc", r"'baselines.controllers' must be a list"),
        ("output.figures=yes please", r"'output.figures' must be a bool"),
        ("sim=fast", r"'sim' must be a mapping"),
    ],
)
def test_wrong_types_name_the_key(item, match):
    with pytest.raises(ConfigError, match=match):
        load_config(TINY, [item])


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
    config = load_config(TINY, ["scenario.mass_change_time=null", "gains.k=[1.5e-3, 40]"])
    path = write(tmp_path, dump_like_train(config), "config.yaml")
    assert load_config(path) == config  # the stored name wins over the file stem "config"


_pos = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False, allow_infinity=False)
_pair = st.tuples(_pos, _pos)
_box = st.tuples(st.floats(-1e6, 1e6, allow_nan=False), st.floats(1e-6, 1e6, allow_nan=False)).map(
    lambda t: (t[0], t[0] + t[1])
)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    k=_pair,
    lam=_pair,
    rate=st.floats(0, 1e3, allow_nan=False),
    hidden=st.integers(1, 64),
    weight_range=_box,
    reac_num=st.integers(2, 200),
    patience=st.none() | st.integers(1, 100),
    mass_change=st.none() | st.floats(0, 10, allow_nan=False),
    friction=st.booleans(),
    controllers=st.lists(st.sampled_from(["ctc", "pd", "nnbc"]), max_size=3, unique=True),
)
def test_round_trip_property(
    seed,
    k,
    lam,
    rate,
    hidden,
    weight_range,
    reac_num,
    patience,
    mass_change,
    friction,
    controllers,
):
    config = from_dict(
        {
            "seed": seed,
            "gains": {"k": list(k), "lam": list(lam), "adaptation_rate": rate},
            "network": {"hidden": hidden, "weight_range": list(weight_range)},
            "acroa": {"reac_num": reac_num, "patience": patience},
            "scenario": {"mass_change_time": mass_change, "friction": friction},
            "baselines": {"controllers": controllers},
        }
    )
    assert from_dict(config.to_dict()) == config
    assert from_dict(yaml.safe_load(dump_like_train(config))) == config
