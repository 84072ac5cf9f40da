"""Tests of quadpend_sim.settings.config (the rcl-compatible params-YAML loader, overlays, overrides) and of
the settings schema built on it (quadpend_sim.settings.schema, quadpend_control.settings)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from pydantic import Field

from quadpend_control.settings import NODE_MODELS
from quadpend_sim.errors import ConfigError
from quadpend_sim.settings import config as config_module
from quadpend_sim.settings import schema
from quadpend_sim.settings.config import (
    SHARED,
    apply_overrides,
    default_config_path,
    load_config,
    load_layers,
    node_parameters,
    params_yaml,
)
from quadpend_sim.settings.schema import (
    Float,
    Int,
    SharedParameters,
    TrajectoryNodeParameters,
    TrajectorySettings,
    VehicleParams,
    floats,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
PAPER = REPO_ROOT / "config" / "paper.yaml"
CONFIG_DIR = REPO_ROOT / "config"

BASE_TEXT = """\
/**:
  ros__parameters:
    tick_s: 0.01
    vehicle:
      quad_mass_kg: 1.0
      max_thrust_n: 20.0
    horizon:
      steps: 10
mpc_node:
  ros__parameters:
    input_weights: [1.0, 1.0e+4, 1.0e+4]
    solver:
      verbose: false
      name: osqp
trajectory_node:
  ros__parameters:
    time_law: trapezoid
    end_x_m: 15.0
"""


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


@pytest.fixture
def base(tmp_path) -> Path:
    return write(tmp_path, "base.yaml", BASE_TEXT)


# ------------------------------------------------------------------------------- paper.yaml

def test_default_config_path_is_the_source_or_installed_paper_yaml():
    """From source it is config/paper.yaml; from the colcon install it is the installed copy of it."""
    found = default_config_path()
    assert found.name == "paper.yaml"
    assert found == PAPER.resolve() or found.parent.parts[-2:] == ("quadpend_sim", "config")
    assert found.read_text() == PAPER.read_text(), "installed config differs from config/paper.yaml: rebuild"


def test_paper_yaml_round_trip_into_the_settings_models():
    layers = load_layers([default_config_path()])
    trajectory = TrajectoryNodeParameters.from_params(node_parameters(layers, "trajectory_node"))
    fields = {name: getattr(trajectory, name) for name in TrajectorySettings.model_fields}
    assert TrajectorySettings(**fields) == TrajectorySettings(
        parabola_linear_coeff=2.0, parabola_quadratic_coeff=-0.066, time_law="trapezoid", start_x_m=0.0,
        end_x_m=2.0 / (2 * 0.066), motion_start_s=0.0, motion_duration_s=12.0, ramp_time_s=0.25)
    # the default ends exactly at the apex a / (2|b|)
    a, b = trajectory.parabola_linear_coeff, trajectory.parabola_quadratic_coeff
    assert trajectory.end_x_m == a / (2 * abs(b))
    vehicle = VehicleParams.from_params(node_parameters(layers, SHARED), prefix="vehicle.")
    assert (vehicle.quad_mass_kg, vehicle.mass1_kg, vehicle.mass2_kg) == (1.0, 0.3, 0.3)
    assert (vehicle.inertia_xx_kg_m2, vehicle.inertia_zz_kg_m2) == (5e-3, 1e-2)
    assert vehicle.thrust_coefficient_n_s2 == 3e-6 and vehicle.max_thrust_n == 20.0
    # every node sees the shared vehicle block
    for node in layers:
        if node != SHARED:
            assert NODE_MODELS[node].from_params(node_parameters(layers, node)).vehicle == vehicle


def test_paper_yaml_declarations_agree_with_the_yaml():
    """Every node model has exactly the keys of its section plus /**, each described, with the YAML default."""
    layers = load_layers([PAPER])
    assert set(NODE_MODELS) == set(layers) - {SHARED}
    assert sorted(leaf.name for leaf in schema.leaves(SharedParameters)) == sorted(layers[SHARED])
    for node, model in NODE_MODELS.items():
        params = node_parameters(layers, node)
        declared = {leaf.name: leaf for leaf in schema.leaves(model)}
        assert sorted(declared) == sorted(params), node
        defaults = model.from_params(params).to_params()
        for name, leaf in declared.items():
            assert leaf.description, (node, name)
            assert defaults[name] == params[name], (node, name)
            assert type(defaults[name]) is type(params[name]), (node, name)


def _run_isolated(code: str, pythonpath: Path, env_extra: dict[str, str]) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH")}
    env.update(env_extra)
    env["PYTHONPATH"] = str(pythonpath)
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                            timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    return result.stdout.strip()


def _fake_install(prefix: Path) -> Path:
    """A non-symlink install: <prefix>/lib/python3.X/site-packages/quadpend_sim, share/.../paper.yaml."""
    site = prefix / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
    package = site / "quadpend_sim"
    package.mkdir(parents=True)
    source = Path(config_module.__file__).parents[1]
    (package / "settings").mkdir()
    for name in ("__init__.py", "errors.py", "settings/__init__.py", "settings/config.py"):
        shutil.copy(source / name, package / name)
    share = prefix / "share" / "quadpend_sim" / "config"
    share.mkdir(parents=True)
    shutil.copy(PAPER, share / "paper.yaml")
    return site


def test_default_config_path_in_an_install_prefix_without_ament_index(tmp_path):
    site = _fake_install(tmp_path / "install")
    code = "from quadpend_sim.settings.config import default_config_path; print(default_config_path())"
    found = _run_isolated(code, site, {})
    expected = tmp_path / "install" / "share" / "quadpend_sim" / "config" / "paper.yaml"
    assert Path(found) == expected.resolve()


def test_default_config_path_through_the_ament_index(tmp_path):
    site = _fake_install(tmp_path / "install")
    (tmp_path / "install" / "share" / "quadpend_sim" / "config" / "paper.yaml").unlink()
    # the package registered in another prefix, as colcon does for an underlay
    other = tmp_path / "other_prefix"
    (other / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (other / "share" / "ament_index" / "resource_index" / "packages" / "quadpend_sim").write_text("")
    (other / "share" / "quadpend_sim" / "config").mkdir(parents=True)
    shutil.copy(PAPER, other / "share" / "quadpend_sim" / "config" / "paper.yaml")
    # a stand-in ament_index_python exposing the real API on AMENT_PREFIX_PATH
    stub = tmp_path / "stub"
    (stub / "ament_index_python").mkdir(parents=True)
    (stub / "ament_index_python" / "__init__.py").write_text("")
    (stub / "ament_index_python" / "packages.py").write_text(textwrap.dedent("""\
        import os
        class PackageNotFoundError(KeyError):
            pass
        def get_package_share_directory(name):
            for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
                marker = os.path.join(prefix, "share", "ament_index", "resource_index", "packages", name)
                if prefix and os.path.exists(marker):
                    return os.path.join(prefix, "share", name)
            raise PackageNotFoundError(name)
        """))
    code = "from quadpend_sim.settings.config import default_config_path; print(default_config_path())"
    pythonpath = Path(f"{site}{os.pathsep}{stub}")
    found = _run_isolated(code, pythonpath, {"AMENT_PREFIX_PATH": str(other)})
    assert Path(found) == (other / "share" / "quadpend_sim" / "config" / "paper.yaml").resolve()
    # not registered anywhere and no share file: a one-line ConfigError naming where it looked
    code_missing = ("from quadpend_sim.settings.config import default_config_path\n"
                    "try:\n    default_config_path()\nexcept Exception as e:\n    print(type(e).__name__, e)")
    out = _run_isolated(code_missing, pythonpath, {"AMENT_PREFIX_PATH": str(tmp_path / "nowhere")})
    assert out.startswith("ConfigError config/paper.yaml not found") and "\n" not in out


# --------------------------------------------------------------------------------- flattening

def test_nested_mappings_flatten_to_dotted_names(base):
    layers = load_layers([base])
    assert layers == {
        SHARED: {"tick_s": 0.01, "vehicle.quad_mass_kg": 1.0, "vehicle.max_thrust_n": 20.0,
                 "horizon.steps": 10},
        "mpc_node": {"input_weights": [1.0, 1.0e4, 1.0e4], "solver.verbose": False, "solver.name": "osqp"},
        "trajectory_node": {"time_law": "trapezoid", "end_x_m": 15.0},
    }
    merged = node_parameters(layers, "mpc_node")
    assert merged["tick_s"] == 0.01 and merged["solver.name"] == "osqp"
    merged["input_weights"].append(5.0)  # a copy: the layers are untouched
    assert layers["mpc_node"]["input_weights"] == [1.0, 1.0e4, 1.0e4]


@pytest.mark.parametrize("text, expected", [
    ("1e4", 10000.0), ("1.0e4", 10000.0), ("010", 8), ("0x1F", 31), ("08", 8.0), ("-12", -12),
    ("y", True), ("Off", False), ("yes", True), ("'1.0'", "1.0"), ('"true"', "true"), (".inf", float("inf")),
    ("-.inf", float("-inf")), ("~", "~"), ("null", "null"), ("1_000", "1_000"), ("1e400", "1e400"),
    ("0x1.8p1", 3.0), ("hello world", "hello world"), ("|\n      12", "12\n"),
])
def test_scalars_are_typed_as_rcl_types_them(tmp_path, text, expected):
    path = write(tmp_path, "s.yaml", f"n:\n  ros__parameters:\n    v: {text}\n")
    value = load_layers([path])["n"]["v"]
    assert value == expected and type(value) is type(expected)


@pytest.mark.ros
def test_flattening_and_typing_agree_with_rcl(tmp_path, ros_domain):
    """The same file read by rcl (through an rclpy node with its own context) and by load_layers."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context

    path = write(tmp_path, "rcl.yaml", """\
        /**:
          ros__parameters:
            shared_f: 1e4
            nested:
              deep:
                leaf_i: 010
                leaf_hex: 0x1F
            dotted.key: 2.5
        qp_cfg_probe:
          ros__parameters:
            b_y: y
            b_off: Off
            q_str: '1.0'
            inf_v: .inf
            tilde: ~
            under: 1_000
            eight: 08
            big: 1e400
            lst: [1.0, 2.5, 1e4]
            ilst: [1, 2, 3]
            slst: [a, "b", c]
            blst: [true, no]
            vehicle:
              max_thrust_n: 20
        """)
    context = Context()
    rclpy.init(args=["--ros-args", "--params-file", str(path)], context=context)
    try:
        node = rclpy.create_node("qp_cfg_probe", context=context,
                                 automatically_declare_parameters_from_overrides=True)
        try:
            from_rcl = {name: parameter.value for name, parameter in node.get_parameters_by_prefix("").items()
                        if name not in ("use_sim_time", "start_type_description_service")}
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    ours = node_parameters(load_layers([path]), "qp_cfg_probe")
    assert set(from_rcl) == set(ours)
    for name, value in from_rcl.items():
        if not isinstance(value, (bool, int, float, str)):
            value = list(value)
            assert [type(v) for v in value] == [type(v) for v in ours[name]], name
        assert value == ours[name] and type(value) is type(ours[name]), name


# ---------------------------------------------------------------------------------- overlays

def test_overlays_merge_in_order_and_node_keys_win_over_shared(tmp_path, base):
    first = write(tmp_path, "first.yaml", """\
        /**:
          ros__parameters:
            vehicle:
              max_thrust_n: 25      # an int would do too
            tick_s: 0.02
        mpc_node:
          ros__parameters:
            input_weights: [2.0, 3.0, 4.0]
        """)
    second = write(tmp_path, "second.yaml", """\
        /**:
          ros__parameters:
            tick_s: 0.005
        mpc_node:
          ros__parameters:
            tick_s: 0.001           # a shared key set for one node only
            solver: {verbose: true}
        """)
    layers = load_layers([base, first, second])
    assert layers[SHARED]["vehicle.max_thrust_n"] == 25.0
    assert isinstance(layers[SHARED]["vehicle.max_thrust_n"], float)
    assert layers[SHARED]["tick_s"] == 0.005  # the later file wins
    assert layers["mpc_node"]["input_weights"] == [2.0, 3.0, 4.0]
    assert node_parameters(layers, "mpc_node")["tick_s"] == 0.001
    assert node_parameters(layers, "trajectory_node")["tick_s"] == 0.005
    assert layers["mpc_node"]["solver.verbose"] is True
    # the base file's values are untouched by a later load
    assert load_layers([base])[SHARED]["tick_s"] == 0.01


def test_ints_accepted_for_floats_in_lists_and_scalars(tmp_path, base):
    overlay = write(tmp_path, "o.yaml", "mpc_node:\n  ros__parameters:\n    input_weights: [1, 2, 3]\n")
    assert load_layers([base, overlay])["mpc_node"]["input_weights"] == [1.0, 2.0, 3.0]
    assert all(isinstance(v, float) for v in load_layers([base, overlay])["mpc_node"]["input_weights"])


@pytest.mark.parametrize("overlay, fragments", [
    ("mpc_node:\n  ros__parameters:\n    input_weight: [1.0, 1.0, 1.0]\n",
     ["o.yaml:3", "mpc_node", "input_weight", "unknown parameter", "did you mean 'input_weights'"]),
    ("/**:\n  ros__parameters:\n    input_weights: [1.0, 1.0, 1.0]\n",
     ["o.yaml:3", "/**", "input_weights", "it is a parameter of mpc_node"]),
    ("mpc_nod:\n  ros__parameters:\n    tick_s: 0.1\n",
     ["o.yaml:1", "unknown node section 'mpc_nod'", "did you mean 'mpc_node'"]),
    ("/**:\n  ros__parameters:\n    tick_s: fast\n",
     ["o.yaml:3", "tick_s must be a float", "'fast'"]),
    ("/**:\n  ros__parameters:\n    horizon:\n      steps: 10.0\n",
     ["o.yaml:4", "horizon.steps must be an int", "10.0"]),
    ("/**:\n  ros__parameters:\n    tick_s: true\n",
     ["o.yaml:3", "tick_s must be a float", "True"]),
    ("mpc_node:\n  ros__parameters:\n    solver:\n      verbose: 1\n",
     ["o.yaml:4", "solver.verbose must be a bool", "1"]),
    ("mpc_node:\n  ros__parameters:\n    input_weights: [1, 2.0, 3.0]\n",
     ["o.yaml:3", "input_weights", "mixes", "rcl rejects"]),
    ("mpc_node:\n  ros__parameters:\n    input_weights: []\n",
     ["o.yaml:3", "input_weights", "empty list"]),
    ("/**:\n  ros__parameters:\n    tick_s:\n",
     ["o.yaml", "tick_s", "no value"]),
    ("/**:\n  ros__parameters:\n    tick_s: 0.1\n    tick_s: 0.2\n",
     ["o.yaml:4", "duplicate parameter tick_s", "line 3"]),
    ("/**:\n  ros__parameters:\n    vehicle.quad_mass_kg: 2.0\n    vehicle:\n      quad_mass_kg: 3.0\n",
     ["o.yaml:5", "duplicate parameter vehicle.quad_mass_kg"]),
    ("mpc_node:\n  parameters:\n    tick_s: 0.1\n",
     ["o.yaml:1", "mpc_node", "ros__parameters"]),
    ("/ns/mpc_node:\n  ros__parameters:\n    tick_s: 0.1\n",
     ["o.yaml:1", "unsupported node name '/ns/mpc_node'"]),
    ("mpc_node:\n  ros__parameters:\n    input_weights: [[1.0], [2.0], [3.0]]\n",
     ["o.yaml:3", "input_weights", "only scalars"]),
    ("- a\n- b\n", ["o.yaml:1", "expected a mapping of node names"]),
])
def test_overlay_errors_name_file_line_node_key_and_value(tmp_path, base, overlay, fragments):
    path = write(tmp_path, "o.yaml", overlay)
    with pytest.raises(ConfigError) as info:
        load_layers([base, path])
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_bad_yaml_is_one_line_with_file_and_line(tmp_path, base):
    path = write(tmp_path, "bad.yaml", "/**:\n  ros__parameters:\n    tick_s: [0.1\n    horizon: 3\n")
    with pytest.raises(ConfigError) as info:
        load_layers([base, path])
    message = str(info.value)
    assert message.startswith(f"{path}:") and "invalid YAML" in message and "\n" not in message
    line = int(message.split(":")[1])
    assert 3 <= line <= 4
    tabs = write(tmp_path, "tabs.yaml", "/**:\n\tros__parameters: {}\n")
    with pytest.raises(ConfigError, match=r"tabs\.yaml:2: invalid YAML"):
        load_layers([tabs])
    assert info.value.__cause__ is None and info.value.__suppress_context__


@pytest.mark.parametrize("name", sorted(path.name for path in CONFIG_DIR.glob("*.yaml")))
def test_libyaml_and_the_python_parser_read_every_shipped_file_alike(monkeypatch, name):
    fast = config_module._parse_file(CONFIG_DIR / name)
    monkeypatch.setattr(config_module, "_FAST_LOADER", config_module.yaml.SafeLoader)
    assert config_module._parse_file(CONFIG_DIR / name) == fast


def test_a_file_libyaml_refuses_gets_the_python_parsers_message(tmp_path):
    path = write(tmp_path, "alias.yaml", "/**:\n  ros__parameters:\n    a: &x 1\n    b: *y\n")
    with pytest.raises(ConfigError, match=r"alias\.yaml:4: invalid YAML: found undefined alias 'y'$"):
        load_layers([path])

def test_missing_or_empty_files(tmp_path, base):
    with pytest.raises(ConfigError, match=r"nope\.yaml: cannot read configuration file"):
        load_layers([base, tmp_path / "nope.yaml"])
    empty = write(tmp_path, "empty.yaml", "# everything commented out\n")
    assert load_layers([base, empty]) == load_layers([base])  # an empty overlay changes nothing
    with pytest.raises(ConfigError, match="no node sections"):
        load_layers([empty])
    with pytest.raises(ConfigError, match="no configuration file"):
        load_layers([])


def test_base_node_key_shadowing_a_shared_key_must_keep_its_type(tmp_path):
    path = write(tmp_path, "b.yaml", "/**:\n  ros__parameters:\n    tick_s: 0.01\n"
                                     "n:\n  ros__parameters:\n    tick_s: soon\n")
    with pytest.raises(ConfigError, match=r"b\.yaml:6: n: tick_s \(also in /\*\*\) must be a float"):
        load_layers([path])


# --------------------------------------------------------------------------------- overrides

def test_overrides_set_node_and_shared_keys(base):
    layers = load_layers([base])
    result = apply_overrides(layers, ["mpc_node.input_weights=[1,1e4,1e4]", "vehicle.max_thrust_n=25",
                                      "trajectory_node.time_law=minimum_jerk", "mpc_node.tick_s=0.02",
                                      "/**.horizon.steps=20"])
    assert result["mpc_node"]["input_weights"] == [1.0, 1e4, 1e4]
    assert result[SHARED]["vehicle.max_thrust_n"] == 25.0
    assert isinstance(result[SHARED]["vehicle.max_thrust_n"], float)
    assert result["trajectory_node"]["time_law"] == "minimum_jerk"
    assert node_parameters(result, "mpc_node")["tick_s"] == 0.02
    assert node_parameters(result, "trajectory_node")["tick_s"] == 0.01
    assert result[SHARED]["horizon.steps"] == 20
    assert layers == load_layers([base])  # the input is not modified


@pytest.mark.parametrize("item, fragments", [
    ("vehicle.max_thrust=25", ["unknown parameter vehicle.max_thrust",
                               "did you mean 'vehicle.max_thrust_n'"]),
    ("mpc_nod.input_weights=[1,1,1]", ["unknown parameter mpc_nod.input_weights",
                                       "did you mean 'mpc_node.input_weights'"]),
    ("input_weights=[1,1,1]", ["unknown parameter input_weights", "it is a parameter of mpc_node"]),
    ("mpc_node.input_weights=[1,x,1]", ["mpc_node.input_weights must be a list of floats", "[1, 'x', 1]"]),
    ("tick_s=abc", ["tick_s must be a float", "'abc'"]),
    ("horizon.steps=2.5", ["horizon.steps must be an int", "2.5"]),
    ("tick_s", ["expected key=value"]),
    ("=3", ["expected key=value"]),
    ("tick_s=", ["no value"]),
    ("tick_s=[0.1", ["invalid value"]),
    ("tick_s={a: 1}", ["expected a value, got a mapping"]),
])
def test_override_errors(base, item, fragments):
    with pytest.raises(ConfigError) as info:
        apply_overrides(load_layers([base]), [item])
    message = str(info.value)
    assert message.startswith(f"--set {item!r}") and "\n" not in message
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_load_config_uses_paper_yaml_by_default():
    layers = load_config(overrides=["trajectory_node.ramp_time_s=0.5"])
    assert layers["trajectory_node"]["ramp_time_s"] == 0.5
    assert layers[SHARED] == load_layers([PAPER])[SHARED]


# ----------------------------------------------------------------------------------- schema

class _Inner(schema.Settings):
    key_prefix = "inner"
    gain: Float = Field(gt=0, description="a gain (1)")
    weights: floats(2) = Field(description="weights (1)")


class _Outer(schema.Settings):
    steps: Int = Field(ge=1, le=10, description="steps (count)")
    inner: _Inner = Field(description="a group")
    flag: bool = Field(strict=True, description="a flag (-)")


_PARAMS = {"ctl.steps": 3, "ctl.inner.gain": 2, "ctl.inner.weights": [1, 2.5], "ctl.flag": False,
           "other": "ignored"}


def test_from_params_converts_types_and_recurses_into_nested_groups():
    built = _Outer.from_params(_PARAMS, prefix="ctl.")
    assert built.steps == 3 and built.flag is False
    assert built.inner == _Inner(gain=2.0, weights=(1.0, 2.5))
    assert isinstance(built.inner.gain, float) and all(isinstance(w, float) for w in built.inner.weights)
    assert built.to_params("ctl.") == {"ctl.steps": 3, "ctl.inner.gain": 2.0, "ctl.inner.weights": [1.0, 2.5],
                                       "ctl.flag": False}


@pytest.mark.parametrize("change, fragments", [
    ({"ctl.inner.gain": None}, ["missing parameter ctl.inner.gain"]),
    ({"ctl.stepz": 3, "ctl.steps": None}, ["ctl.stepz: unknown parameter", "did you mean 'ctl.steps'"]),
    ({"ctl.inner.extra": 1.0}, ["ctl.inner.extra: unknown parameter"]),
    ({"ctl.steps": 3.0}, ["ctl.steps must be an integer, got 3.0"]),
    ({"ctl.steps": 11}, ["ctl.steps must be <= 10, got 11"]),
    ({"ctl.inner.gain": 0}, ["ctl.inner.gain must be > 0, got 0"]),
    ({"ctl.inner.weights": [1.0, "x"]}, ["ctl.inner.weights[1] must be a number, got 'x' in [1.0, 'x']"]),
    ({"ctl.inner.weights": [1.0]}, ["ctl.inner.weights must have 2 entries, got 1: [1.0]"]),
    ({"ctl.flag": "no"}, ["ctl.flag must be true or false, got 'no'"]),
])
def test_from_params_errors_are_one_line_naming_key_rule_and_value(change, fragments):
    params = {k: v for k, v in {**_PARAMS, **change}.items() if v is not None}
    with pytest.raises(ConfigError) as info:
        _Outer.from_params(params, prefix="ctl.")
    assert "\n" not in str(info.value)
    for fragment in fragments:
        assert fragment in str(info.value), (fragment, str(info.value))


def test_a_group_built_alone_names_its_keys_with_its_prefix():
    with pytest.raises(ConfigError, match=r"^inner\.gain must be > 0, got -1\.0$"):
        _Inner(gain=-1.0, weights=[1.0, 2.0])


def test_schema_runs_the_model_validation():
    params = node_parameters(load_layers([PAPER]), "trajectory_node")
    params["time_law"] = "zigzag"
    with pytest.raises(ConfigError, match="time_law must be one of"):
        TrajectoryNodeParameters.from_params(params)
    params = node_parameters(load_layers([PAPER]), "trajectory_node")
    params["vehicle.quad_mass_kg"] = -1.0
    with pytest.raises(ConfigError, match=r"vehicle\.quad_mass_kg must be > 0, got -1\.0"):
        VehicleParams.from_params(params, prefix="vehicle.")


def test_parameter_leaves_carry_description_and_range():
    leaves = {leaf.name: leaf for leaf in schema.leaves(_Outer)}
    assert list(leaves) == ["steps", "inner.gain", "inner.weights", "flag"]
    assert leaves["steps"].bounds == (1, 10, False)
    assert leaves["inner.gain"].bounds == (0, None, True)
    assert leaves["inner.weights"].bounds == (None, None, False)
    assert leaves["inner.gain"].description == "a gain (1)"


@pytest.mark.parametrize("override, message", [
    ("duration_s=1e9", "duration_s / tick_s must be <= 1000000 ticks, got 1000000000.0 / 0.01 = 1e+11"),
    ("duration_s=0.001", "duration_s / tick_s must be at least 1 tick, got 0.001 / 0.01 = 0.1"),
    ("horizon.steps=100000", "horizon.steps must be an integer in 1..1000, got 100000"),
    ("sim_node.plant.rk4_substeps=100000000", "plant.rk4_substeps must be <= 1000, got 100000000"),
])
def test_absurd_values_get_a_clean_error(override, message):
    """A run of 1e11 ticks used to end in a MemoryError traceback."""
    from quadpend_control.runner import headless

    with pytest.raises(ConfigError) as info:
        headless.build_stack(load_config(overrides=[override]), "mpc")
    assert str(info.value) == f"--set {override!r}: {message}"


def test_a_bad_value_in_a_section_the_run_does_not_read_still_stops_it(tmp_path):
    """An MPC-PD run reads no pd_position_node section, but a bad value set there is a mistake all the same: the
    --set item or the overlay's line is named, as for a section the run reads."""
    from quadpend_control.runner import headless

    with pytest.raises(ConfigError) as info:
        headless.build_stack(load_config(overrides=["pd_position_node.thrust_mass=x"]), "mpc")
    assert str(info.value) == ("--set 'pd_position_node.thrust_mass=x': thrust_mass must be one of 'total', "
                               "'quadrotor', got 'x'")
    overlay = write(tmp_path, "deep.yaml", "recorder_node:\n  ros__parameters:\n    queue_depth: 0\n")
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(overlay))}:3: recorder_node: queue_depth must be"):
        headless.build_stack(load_config([overlay]), "pd")
    headless.build_stack(load_config(overrides=["pd_position_node.thrust_mass=quadrotor"]), "mpc")  # valid: runs


def _node_error(layers, node: str) -> str:
    with pytest.raises(ConfigError) as info:
        NODE_MODELS[node].from_params(node_parameters(layers, node))
    assert "\n" not in str(info.value)
    return str(info.value)


def test_a_bad_value_in_an_overlay_names_its_file_and_line(tmp_path):
    overlay = write(tmp_path, "x.yaml", """\
        /**/mpc_node:
          ros__parameters:
            kalman_nis_limit: -3
        """)
    assert _node_error(load_config([overlay]), "mpc_node") == (
        f"{overlay}:3: mpc_node: kalman_nis_limit must be a finite number > 0, got -3.0")


def test_a_bad_value_in_a_nested_group_names_its_file_line_and_section(tmp_path):
    overlay = write(tmp_path, "x.yaml", """\
        /**:
          ros__parameters:
            vehicle:
              quad_mass_kg: -1.0
        /**/mpc_node:
          ros__parameters:
            horizon:
              steps: 0
            osqp:
              max_iter: 0
        """)
    layers = load_config([overlay])
    assert _node_error(layers, "sim_node") == f"{overlay}:4: /**: vehicle.quad_mass_kg must be > 0, got -1.0"
    assert _node_error(load_config([overlay], ["vehicle.quad_mass_kg=1.0"]), "mpc_node") == (
        f"{overlay}:10: mpc_node: osqp.max_iter must be >= 1, got 0 (and 1 more)")
    # a shared key set in a node's own section: that section's line
    layers = load_config([overlay], ["vehicle.quad_mass_kg=1.0", "mpc_node.osqp.max_iter=10"])
    assert _node_error(layers, "mpc_node") == (
        f"{overlay}:8: mpc_node: horizon.steps must be an integer in 1..1000, got 0")


def test_a_bad_value_in_the_base_file_names_its_line(tmp_path):
    lines = PAPER.read_text().splitlines()
    number = next(i for i, line in enumerate(lines, 1) if line.strip() == "ramp_time_s: 0.25")
    lines[number - 1] = lines[number - 1].replace("0.25", "-0.5")
    base = write(tmp_path, "paper.yaml", "\n".join(lines) + "\n")
    assert _node_error(load_config(base=base), "trajectory_node").startswith(
        f"{base}:{number}: trajectory_node: ramp_time_s must be >= 0, got -0.5")


def test_a_list_of_another_length_is_checked_by_the_model_and_named_by_its_line(tmp_path):
    # the file's layer takes lists of any length: only the model knows which lists are fixed
    overlay = write(tmp_path, "x.yaml", """\
        mpc_node:
          ros__parameters:
            input_weights: [1.0, 2.0]
        """)
    assert _node_error(load_config([overlay]), "mpc_node") == (
        f"{overlay}:3: mpc_node: input_weights must have 3 entries, got 2: [1.0, 2.0]")
    assert _node_error(load_config(overrides=["mpc_node.input_weights=[1,1]"]), "mpc_node") == (
        "--set 'mpc_node.input_weights=[1,1]': input_weights must have 3 entries, got 2: [1.0, 1.0]")


def test_the_kalman_filter_can_measure_fewer_channels_than_the_shipped_eight(tmp_path):
    # Eq. 8's positions and angles without their rates: both lists of the channels change length together
    overlay = write(tmp_path, "x.yaml", """\
        mpc_node:
          ros__parameters:
            kalman:
              measured_indices: [0, 2, 6, 7]
              measurement_noise_std: [0.001, 0.001, 0.001, 0.001]
        """)
    settings = NODE_MODELS["mpc_node"].from_params(node_parameters(load_config([overlay]), "mpc_node"))
    assert settings.kalman.measured_indices == (0, 2, 6, 7)
    alone = load_config(overrides=["mpc_node.kalman.measured_indices=[0,2,6,7]"])
    assert _node_error(alone, "mpc_node") == (
        "--set 'mpc_node.kalman.measured_indices=[0,2,6,7]': kalman.measurement_noise_std must have one entry per "
        "kalman.measured_indices entry (4: [0, 2, 6, 7]), got 8: [0.001, 0.001, 0.001, 0.001, 0.001, 0.001, 0.001, "
        "0.001]")


def test_a_bad_set_value_is_named_by_its_set_item():
    assert _node_error(load_config(overrides=["mpc_node.osqp.max_iter=0"]), "mpc_node") == (
        "--set 'mpc_node.osqp.max_iter=0': osqp.max_iter must be >= 1, got 0")
    assert _node_error(load_config(overrides=["horizon.dt_s=-0.1"]), "trajectory_node") == (
        "--set 'horizon.dt_s=-0.1': horizon.dt_s must be a finite number > 0, got -0.1")


def test_a_broken_cross_field_rule_names_where_its_keys_were_last_set(tmp_path):
    overlay = write(tmp_path, "x.yaml", """\
        trajectory_node:
          ros__parameters:
            ramp_time_s: 100.0
        """)
    # the --set item that follows changes a key the rule does not name, so the overlay's line is the place
    layers = load_config([overlay], ["trajectory_node.planned_path_points=50"])
    assert _node_error(layers, "trajectory_node") == (
        f"{overlay}:3: trajectory_node: ramp_time_s must be in (0, motion_duration_s/2 = 6.0] for time_law "
        "trapezoid, got 100.0")
    # a later --set of a key the rule names is the change that broke it: that item is named
    layers = load_config([overlay], ["trajectory_node.motion_duration_s=20"])
    assert _node_error(layers, "trajectory_node") == (
        "--set 'trajectory_node.motion_duration_s=20': ramp_time_s must be in (0, motion_duration_s/2 = 10.0] for "
        "time_law trapezoid, got 100.0")
    assert _node_error(load_config(overrides=["vehicle.max_thrust_n=1"]), "sim_node").startswith(
        "--set 'vehicle.max_thrust_n=1': cannot hover: limit 1 N < required")
    # the rule names only vehicle.max_thrust_n (from the base file): the overlay's heavier m2 broke it
    overlay = write(tmp_path, "heavy.yaml", "/**:\n  ros__parameters:\n    vehicle:\n      mass2_kg: 100.0\n")
    assert _node_error(load_config([overlay], ["mpc_node.osqp.max_iter=10"]), "sim_node").startswith(
        f"{overlay}:4: /**: cannot hover: limit 20 N < required")
    # a later --set of another key of the group, which the rule does not name, is not blamed for it
    assert _node_error(load_config([overlay], ["vehicle.motor_time_constant_s=0.0"]), "sim_node").startswith(
        "cannot hover: limit 20 N < required")
    # a key the rule names changed after loading (a node's -p override): its origin is not known
    params = node_parameters(load_config(), "trajectory_node")
    params["ramp_time_s"] = 100.0
    with pytest.raises(ConfigError, match=r"^ramp_time_s must be in \(0, motion_duration_s/2"):
        TrajectoryNodeParameters.from_params(params)


def test_config_show_names_the_overlay_line_of_a_bad_value(tmp_path, capsys):
    from quadpend_control.config_cli import config_command

    overlay = write(tmp_path, "x.yaml", """\
        /**/mpc_node:
          ros__parameters:
            kalman:
              initial_std: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.0]
        """)
    assert config_command(["show", "--config", str(overlay)]) == 1
    assert capsys.readouterr().err == (
        f"quadpend config: {overlay}:4: mpc_node: kalman.initial_std[7] must be > 0, got 0.0 in "
        "[0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.0]\n")


def test_every_section_accepts_a_set_override():
    """A --set of one key per section reaches the settings model of every node that declares it."""
    layers = load_layers([PAPER])
    for node, model in NODE_MODELS.items():
        params = node_parameters(layers, node)
        for name in sorted(params):
            value = params[name]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value == 0:
                continue
            changed = value + 1 if isinstance(value, int) else value * 1.01
            key = name if name in layers[SHARED] else f"{node}.{name}"
            result = apply_overrides(layers, [f"{key}={changed!r}"])
            try:
                settings = model.from_params(node_parameters(result, node))
            except ConfigError:
                continue  # the change breaks a cross-field rule (e.g. ramp > half the motion)
            assert settings.to_params()[name] == changed, (node, name)


def test_params_yaml_writes_any_namespace_sections_that_load_back(tmp_path):
    layers = load_layers([PAPER])
    text = params_yaml({name: node_parameters(layers, name) for name in ("mpc_node", "sim_node")})
    assert "/**/mpc_node:" in text and "\nmpc_node:" not in text
    path = tmp_path / "resolved.yaml"
    path.write_text(text)
    again = load_layers([path])
    assert again["mpc_node"] == node_parameters(layers, "mpc_node")


@pytest.mark.parametrize("key", ["mpc_node", "/mpc_node", "/**/mpc_node"])
def test_node_sections_may_be_written_for_any_namespace(base, tmp_path, key):
    overlay = write(tmp_path, "o.yaml", f"{key}:\n  ros__parameters:\n    input_weights: [2.0, 3.0, 4.0]\n")
    assert load_layers([base, overlay])["mpc_node"]["input_weights"] == [2.0, 3.0, 4.0]


def test_fixed_namespaces_are_refused(base, tmp_path):
    overlay = write(tmp_path, "o.yaml", "/uav1/mpc_node:\n  ros__parameters:\n    input_weights: [2.0, 3.0, 4.0]\n")
    with pytest.raises(ConfigError, match=r"o\.yaml:1: unsupported node name '/uav1/mpc_node'"):
        load_layers([base, overlay])


def test_unknown_node_section(base):
    with pytest.raises(ConfigError, match=r"no section 'mpc_nod'.*did you mean 'mpc_node'"):
        node_parameters(load_layers([base]), "mpc_nod")


# --------------------------------------------------------------------------- quadpend config

def test_config_show_prints_the_resolved_configuration_as_a_loadable_params_file(tmp_path, capsys):
    from quadpend_control.config_cli import config_command

    overlay = CONFIG_DIR / "paper_literal.yaml"
    assert config_command(["show", "--config", str(overlay), "--set", "mpc_node.terminal_weight=dare"]) == 0
    text = capsys.readouterr().out
    path = tmp_path / "shown.yaml"
    path.write_text(text)
    shown = load_layers([path])
    expected = load_config([overlay], ["mpc_node.terminal_weight=dare"])
    assert shown == expected
    assert shown["mpc_node"]["input_weights"] == [1.0, 1e4, 1e4] and shown["mpc_node"]["terminal_weight"] == "dare"


def test_config_show_refuses_a_bad_value_with_one_line(capsys):
    from quadpend_control.config_cli import config_command

    assert config_command(["show", "--set", "duration_s=1e9"]) == 1
    err = capsys.readouterr().err
    assert err == ("quadpend config: --set 'duration_s=1e9': duration_s / tick_s must be <= 1000000 ticks, got "
                   "1000000000.0 / 0.01 = 1e+11\n")


def test_config_schema_is_a_json_schema_that_accepts_the_config_files_and_names_bad_keys(capsys):
    import json

    import yaml

    from quadpend_control.config_cli import config_command

    jsonschema = pytest.importorskip("jsonschema")  # pinned in ros2_ws/constraints.txt (a dependency of ray)

    assert config_command(["schema"]) == 0
    document = json.loads(capsys.readouterr().out)
    validator = jsonschema.Draft202012Validator(document)
    validator.check_schema(document)
    for path in sorted(CONFIG_DIR.glob("*.yaml")):
        errors = list(validator.iter_errors(yaml.safe_load(path.read_text())))
        assert not errors, (path.name, [e.message for e in errors])
    bad = {"/**/mpc_node": {"ros__parameters": {"input_weight": [1.0, 2.0, 3.0], "horizon": {"steps": 0}}}}
    messages = sorted(e.message for e in validator.iter_errors(bad))
    assert any("input_weight" in m for m in messages) and any("0 is less than the minimum of 1" in m
                                                              for m in messages), messages
    leaf = document["$defs"]["VehicleParams"]["properties"]["quad_mass_kg"]
    assert leaf["description"] == "quadrotor mass m, Table 1 (kg)" and leaf["exclusiveMinimum"] == 0
