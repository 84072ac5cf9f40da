"""Plug-in outer loops: a user's ament_python package declares a loop under ``quadpend.outer_loops`` and
quadpend flies it headless, in a sweep-style batch and as a node in the lockstep graph, unedited."""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import numpy as np
import pytest
import yaml
from conftest import REPO_ROOT

EXAMPLE = REPO_ROOT / "examples" / "quadpend_example_outer"

pytestmark = [pytest.mark.slow]


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory) -> dict:
    """Build the example package with colcon into a scratch prefix and return an environment that has it."""
    if shutil.which("colcon") is None:
        pytest.skip("colcon is not on PATH (source ros2_ws/activate.sh)")
    base = tmp_path_factory.mktemp("plugin")
    result = subprocess.run(["colcon", "--log-base", str(base / "log"), "build", "--base-paths", str(EXAMPLE),
                             "--build-base", str(base / "build"),
                             "--install-base", str(base / "install")],
                            capture_output=True, text=True, timeout=170, cwd=base)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    site = next((base / "install").glob("quadpend_example_outer/lib/python*/site-packages"))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")])
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(base / "install" / "quadpend_example_outer"),
                                                env.get("AMENT_PREFIX_PATH", "")])
    return env


def _headless(env, *args) -> dict:
    result = subprocess.run(["quadpend", "headless", "--json", *args], env=env, capture_output=True, text=True,
                            timeout=120, cwd=REPO_ROOT)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def test_the_plugin_is_not_there_without_its_package():
    result = subprocess.run(["quadpend", "headless", "--outer", "gentle"], capture_output=True, text=True,
                            timeout=120, cwd=REPO_ROOT)
    assert result.returncode == 1
    assert "outer must be one of" in result.stderr and "got 'gentle'" in result.stderr


def test_a_plugin_outer_loop_flies_headless_with_its_own_parameters(plugin_env):
    default = _headless(plugin_env, "--outer", "gentle")
    assert default["outer"] == "gentle"
    assert default["arrival_time_s"] is not None and default["final_position_error_m"] < 0.05
    slower = _headless(plugin_env, "--outer", "gentle", "--set", "gentle_node.kp=0.5")
    assert slower["arrival_time_s"] > default["arrival_time_s"]  # its parameter reached it
    bad = subprocess.run(["quadpend", "headless", "--outer", "gentle",
                          "--set", "gentle_node.kp=-1"],
                         env=plugin_env, capture_output=True, text=True, timeout=120, cwd=REPO_ROOT)
    assert bad.returncode == 1 and bad.stderr.strip() == (
        "quadpend headless: --set 'gentle_node.kp=-1': kp must be a number > 0, got -1.0")
    # `config show` resolves the same --set: the plug-in's section with its defaults and the value given
    shown = subprocess.run(["quadpend", "config", "show", "--set", "gentle_node.kp=0.5"], env=plugin_env,
                           capture_output=True, text=True, timeout=120, cwd=REPO_ROOT)
    assert shown.returncode == 0, shown.stderr
    assert yaml.safe_load(shown.stdout)["/**/gentle_node"]["ros__parameters"]["kp"] == 0.5


@pytest.mark.ros
def test_a_plugin_outer_loop_runs_as_a_node_and_matches_headless(plugin_env, ros_env, tmp_path):
    env = {**plugin_env, **{k: v for k, v in ros_env.items() if k.startswith("ROS")}}
    script = (
        "import numpy as np, sys\n"
        "from quadpend_sim.settings import config\n"
        "from quadpend_control.controllers import registry\n"
        "from quadpend_control.runner import headless\n"
        "layers = registry.with_defaults(config.load_config((), ['duration_s=4.0']),\n"
        "                                registry.get('gentle'))\n"
        "log = headless.run(headless.build_stack(layers, 'gentle'))\n"
        "np.save(sys.argv[1], log.state)\n")
    subprocess.run(["python", "-c", script, str(tmp_path / "headless.npy")], env=env, check=True, timeout=120)
    bag = tmp_path / "bag"
    result = subprocess.run(["quadpend", "run", "--outer", "gentle", "--set", "duration_s=4.0",
                             "--record", str(bag), "--logs", str(tmp_path / "logs")],
                            env=env, capture_output=True, text=True, timeout=170)
    assert result.returncode == 0, result.stderr + result.stdout
    assert (tmp_path / "logs" / "outer_loop_node.log").exists()
    from quadpend_sim.bag import reader

    data = reader.read_run(bag)
    expected = np.load(tmp_path / "headless.npy")
    assert data.state.state.shape == expected.shape
    assert np.max(np.abs(data.state.state - expected)) <= 1e-9


def test_a_sweep_and_a_tune_vary_a_plugin_s_own_parameters(plugin_env, tmp_path):
    """A spec names the plug-in's keys as it names a built-in loop's: in ``set``, a grid and the tuned
    parameters (the plug-in's section comes with its defaults, as for --set)."""
    import pyarrow.dataset as ds

    spec = tmp_path / "gentle.yaml"
    spec.write_text(yaml.safe_dump({"name": "gentle", "outer": ["gentle"],
                                    "set": ["duration_s=20.0", "gentle_node.kp=1.0"],
                                    "grid": {"gentle_node.kp": [0.5, 1.0]}}))
    swept = subprocess.run(["quadpend", "sweep", str(spec), "--out", str(tmp_path / "sweep"), "--workers", "1"],
                           env=plugin_env, capture_output=True, text=True, timeout=170, cwd=REPO_ROOT)
    assert swept.returncode == 0, swept.stderr
    rows = ds.dataset(tmp_path / "sweep" / "runs", format="parquet").to_table().to_pylist()
    by_gain = {row["gentle_node.kp"]: row for row in rows}
    assert set(by_gain) == {0.5, 1.0} and all(row["status"] == "ok" for row in rows)
    # the grid's value reached the loop: each row is the headless run of its gain
    for gain, row in by_gain.items():
        alone = _headless(plugin_env, "--outer", "gentle", "--set", "duration_s=20.0",
                          "--set", f"gentle_node.kp={gain}")
        assert row["path_rmse_m"] == alone["path_rmse_m"] and row["max_abs_theta2_rad"] == alone["max_abs_theta2_rad"]
    assert by_gain[0.5]["path_rmse_m"] != by_gain[1.0]["path_rmse_m"]
    tune = tmp_path / "tune.yaml"
    tune.write_text(yaml.safe_dump({"name": "gentle_tune", "outer": "gentle", "trials": 2, "set": ["duration_s=20.0"],
                                    "parameters": {"gentle_node.kp": {"low": 0.5, "high": 1.5}}}))
    tuned = subprocess.run(["quadpend", "tune", str(tune), "--out", str(tmp_path / "tune"), "--workers", "1"],
                           env=plugin_env, capture_output=True, text=True, timeout=170, cwd=REPO_ROOT)
    assert tuned.returncode == 0, tuned.stderr
    best = yaml.safe_load((tmp_path / "tune" / "best.yaml").read_text())
    gain = best["gentle_node"]["ros__parameters"]["kp"]
    assert 0.5 <= gain <= 1.5
    # an overlay names the plug-in's section as it names a built-in one: best.yaml flies the chosen gain
    overlay = _headless(plugin_env, "--outer", "gentle", "--config", str(tmp_path / "tune" / "best.yaml"))
    alone = _headless(plugin_env, "--outer", "gentle", "--set", "duration_s=20.0", "--set", f"gentle_node.kp={gain!r}")
    assert {**overlay, "wall_time_s": None} == {**alone, "wall_time_s": None}
    shown = subprocess.run(["quadpend", "config", "show", "--config", str(tmp_path / "tune" / "best.yaml")],
                           env=plugin_env, capture_output=True, text=True, timeout=120, cwd=REPO_ROOT)
    assert shown.returncode == 0, shown.stderr
    assert yaml.safe_load(shown.stdout)["/**/gentle_node"]["ros__parameters"]["kp"] == gain
    plain = subprocess.run(["quadpend", "config", "show"], env=plugin_env, capture_output=True, text=True,
                           timeout=120, cwd=REPO_ROOT)
    assert "/**/gentle_node" not in yaml.safe_load(plain.stdout)  # only when an overlay or --set names it
