"""Tests of quadpend_sim.settings.config: the rcl-compatible params-YAML loader, overlays, overrides, building."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from quadpend_sim.settings.config import (
    SHARED,
    ParameterDescription,
    apply_overrides,
    build,
    dataclass_parameter_descriptions,
    default_config_path,
    load_config,
    load_layers,
    node_parameters,
)
from quadpend_sim.errors import ConfigError
from quadpend_sim.settings.params import VehicleParams
from quadpend_sim.reference.trajectory import TrajectorySettings

from quadpend_sim.settings import config as config_module

REPO_ROOT = Path(__file__).resolve().parents[1]
PAPER = REPO_ROOT / "config" / "paper.yaml"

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


def test_paper_yaml_round_trip_into_the_settings_dataclasses():
    layers = load_layers([default_config_path()])
    trajectory = build(TrajectorySettings, node_parameters(layers, "trajectory_node"))
    assert trajectory == TrajectorySettings(
        parabola_linear_coeff=2.0, parabola_quadratic_coeff=-0.066, time_law="trapezoid", start_x_m=0.0,
        end_x_m=2.0 / (2 * 0.066), motion_start_s=0.0, motion_duration_s=12.0, ramp_time_s=0.25)
    # the default ends exactly at the apex a / (2|b|)
    a, b = trajectory.parabola_linear_coeff, trajectory.parabola_quadratic_coeff
    assert trajectory.end_x_m == a / (2 * abs(b))
    vehicle = build(VehicleParams, node_parameters(layers, SHARED), prefix="vehicle.")
    assert (vehicle.quad_mass_kg, vehicle.mass1_kg, vehicle.mass2_kg) == (1.0, 0.3, 0.3)
    assert (vehicle.inertia_xx_kg_m2, vehicle.inertia_zz_kg_m2) == (5e-3, 1e-2)
    assert vehicle.thrust_coefficient_n_s2 == 3e-6 and vehicle.max_thrust_n == 20.0
    # every node sees the shared vehicle block
    for node in layers:
        assert build(VehicleParams, node_parameters(layers, node), prefix="vehicle.") == vehicle


def test_paper_yaml_declarations_agree_with_the_yaml():
    layers = load_layers([PAPER])
    params = node_parameters(layers, "trajectory_node")
    declared = dataclass_parameter_descriptions(TrajectorySettings, params)
    # the node may declare more (e.g. its publishing options), but every settings field is in the YAML
    assert [d.name for d in declared] == [f.name for f in dataclasses.fields(TrajectorySettings)]
    # the path geometry is shared with the swing-free planner (the /** section)
    assert set(d.name for d in declared) <= set(layers["trajectory_node"]) | set(layers[SHARED])
    for d in declared:
        assert d.default == params[d.name] and type(d.default) is type(params[d.name])
        assert d.description
    vehicle = dataclass_parameter_descriptions(VehicleParams, params, prefix="vehicle.")
    assert sorted(d.name for d in vehicle) == sorted(k for k in layers[SHARED] if k.startswith("vehicle."))
    assert all(isinstance(d.default, float) for d in vehicle)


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
    ("mpc_node:\n  ros__parameters:\n    input_weights: [1.0, 2.0]\n",
     ["o.yaml:3", "input_weights must be a list of 3 floats", "[1.0, 2.0]"]),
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
    ("mpc_node.input_weights=[1,1]", ["mpc_node.input_weights must be a list of 3 floats", "[1, 1]"]),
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


# ------------------------------------------------------------------------------------ build

@dataclasses.dataclass(frozen=True)
class _Inner:
    gain: float = dataclasses.field(metadata={"description": "a gain (1)"})
    weights: tuple[float, ...] = dataclasses.field(metadata={"description": "weights (1)"})


@dataclasses.dataclass(frozen=True)
class _Outer:
    steps: int = dataclasses.field(metadata={"description": "steps (count)"})
    inner: _Inner
    offsets: np.ndarray = dataclasses.field(metadata={"description": "offsets (m)"})
    flag: bool = dataclasses.field(metadata={"description": "a flag (-)"})


_PARAMS = {"ctl.steps": 3, "ctl.inner.gain": 2, "ctl.inner.weights": [1, 2.5], "ctl.offsets": [0, 1],
           "ctl.flag": False, "other": "ignored"}


def test_build_converts_types_and_recurses_into_nested_dataclasses():
    built = build(_Outer, _PARAMS, prefix="ctl.")
    assert built.steps == 3 and built.flag is False
    assert built.inner == _Inner(gain=2.0, weights=(1.0, 2.5))
    assert isinstance(built.inner.gain, float) and all(isinstance(w, float) for w in built.inner.weights)
    assert isinstance(built.offsets, np.ndarray) and built.offsets.dtype == float
    np.testing.assert_array_equal(built.offsets, [0.0, 1.0])


@pytest.mark.parametrize("change, fragments", [
    ({"ctl.inner.gain": None}, ["missing parameter ctl.inner.gain", "_Inner"]),
    ({"ctl.stepz": 3, "ctl.steps": None}, ["missing parameter ctl.steps", "did you mean 'ctl.stepz'"]),
    ({"ctl.inner.extra": 1.0}, ["ctl.inner.extra is not a field of _Inner"]),
    ({"ctl.steps": 3.0}, ["ctl.steps must be an int", "3.0"]),
    ({"ctl.inner.weights": [1.0, "x"]}, ["ctl.inner.weights[1] must be a float", "'x'"]),
    ({"ctl.flag": "no"}, ["ctl.flag must be a bool", "'no'"]),
    ({"ctl.offsets": 1.0}, ["ctl.offsets must be a list of floats"]),
])
def test_build_errors(change, fragments):
    params = {k: v for k, v in {**_PARAMS, **change}.items() if v is not None}
    with pytest.raises(ConfigError) as info:
        build(_Outer, params, prefix="ctl.")
    for fragment in fragments:
        assert fragment in str(info.value), (fragment, str(info.value))


def test_build_runs_the_dataclass_validation():
    params = node_parameters(load_layers([PAPER]), "trajectory_node")
    params["time_law"] = "zigzag"
    with pytest.raises(ConfigError, match="time_law must be one of"):
        build(TrajectorySettings, params)
    params = node_parameters(load_layers([PAPER]), "trajectory_node")
    params["vehicle.quad_mass_kg"] = -1.0
    with pytest.raises(ConfigError, match=r"vehicle\.quad_mass_kg must be > 0, got -1\.0"):
        build(VehicleParams, params, prefix="vehicle.")


def test_parameter_descriptions_expand_nested_fields_with_ros_ready_defaults():
    described = dataclass_parameter_descriptions(_Outer, _PARAMS, prefix="ctl.")
    assert described == [
        ParameterDescription("ctl.steps", 3, "steps (count)"),
        ParameterDescription("ctl.inner.gain", 2.0, "a gain (1)"),
        ParameterDescription("ctl.inner.weights", [1.0, 2.5], "weights (1)"),
        ParameterDescription("ctl.offsets", [0.0, 1.0], "offsets (m)"),
        ParameterDescription("ctl.flag", False, "a flag (-)"),
    ]
    assert type(described[1].default) is float and type(described[3].default) is list

    @dataclasses.dataclass(frozen=True)
    class Undocumented:
        gain: float

    with pytest.raises(ConfigError, match="gain of Undocumented has no 'description'"):
        dataclass_parameter_descriptions(Undocumented, {"gain": 1.0})


def test_unknown_node_section(base):
    with pytest.raises(ConfigError, match=r"no section 'mpc_nod'.*did you mean 'mpc_node'"):
        node_parameters(load_layers([base]), "mpc_nod")
