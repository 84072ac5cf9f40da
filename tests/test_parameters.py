"""Node parameters the way the ROS 2 tools drive them, with only rclpy.

- In process: every declared parameter of every node is either applied when set (its effect is seen in the
  algorithm objects the node runs) or refused as read-only; descriptors come from the schema.
- Subprocess nodes driven through ``rclpy.parameter_client.AsyncParameterClient`` (what ``ros2 param`` uses):
  arrays arrive as ``array.array``, ``use_sim_time`` is rclpy's own, a dump loads back.
- Subprocess nodes started with ``--ros-args -p`` / ``--params-file``: a bad value or a misspelt key is one
  line on stderr and exit status 1; an int where a float is declared is accepted; overlays written for
  ``/**/<node>`` apply under ``-r __ns:=/uav1``.
"""

from __future__ import annotations

import math
import subprocess
import sys
import typing

import numpy as np
import pytest
import yaml
from conftest import CONFIG_DIR, REPO_ROOT
from rosutil import call_service, running, where_is

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402

from quadpend_sim.settings import schema  # noqa: E402
from quadpend_sim.settings.schema import unflatten  # noqa: E402

pytestmark = pytest.mark.ros
INSTALL = REPO_ROOT / "ros2_ws" / "install"
NODES = {
    "sim_node": "quadpend_sim",
    "trajectory_node": "quadpend_sim",
    "recorder_node": "quadpend_sim",
    "mpc_node": "quadpend_control",
    "pd_position_node": "quadpend_control",
    "pd_attitude_node": "quadpend_control",
}
RCLPY_OWN = ("use_sim_time", "start_type_description_service")


def _exe(name: str) -> str:
    package = NODES[name]
    return str(INSTALL / package / "lib" / package / name)


@pytest.fixture
def default_context(ros_domain):
    rclpy.init()
    yield
    rclpy.shutdown()


def _build(name: str, tmp_path):
    from quadpend_control.nodes.mpc_node import MpcNode
    from quadpend_control.nodes.pd_attitude_node import PdAttitudeNode
    from quadpend_control.nodes.pd_position_node import PdPositionNode
    from quadpend_sim.nodes.recorder_node import RecorderNode
    from quadpend_sim.nodes.sim_node import SimNode
    from quadpend_sim.nodes.trajectory_node import TrajectoryNode

    if name == "recorder_node":
        return RecorderNode(parameter_overrides=[Parameter("output_dir", value=str(tmp_path / "bag"))])
    return {
        "sim_node": SimNode,
        "trajectory_node": TrajectoryNode,
        "mpc_node": MpcNode,
        "pd_position_node": PdPositionNode,
        "pd_attitude_node": PdAttitudeNode,
    }[name]()


#: a valid new value where "scale by 0.9 / add 1 / the other choice" would not be one: the measured channels
#: in another order (the noise list keeps its length; mpc_node measures all eight planar channels)
SPECIAL_CHANGES = {"kalman.measured_indices": lambda value: list(reversed(value))}


def _changed(name: str, value, leaf: schema.Leaf):
    """A different value of ``name`` that its node accepts."""
    if name in SPECIAL_CHANGES:
        return SPECIAL_CHANGES[name](value)
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 0.9 if value else 0.01
    if isinstance(value, str):
        choices = typing.get_args(leaf.info.annotation)
        return next(choice for choice in choices if choice != value)
    if value and isinstance(value[0], float):
        return [v * 0.9 if v else 0.01 for v in value]
    raise AssertionError(f"no change defined for live parameter {name} = {value!r}")


def _applied(node, name: str):
    """The value of ``name`` held by the algorithm objects the node runs (not by its parameter store)."""
    kind = node.get_name()
    group, _, key = name.partition(".")
    if kind == "sim_node":
        if group == "divergence":
            return getattr(node.limits, key)
        if name == "flown_path_points":
            return node.flown.maxlen  # the trail the next visualisation tick publishes
        if name == "stale_command_ticks":
            return node.commands.stale_command_ticks  # the fail-safe's guard
        return getattr(node.settings, name)  # read from the node's settings every tick
    if kind == "trajectory_node":
        if group == "horizon":
            return getattr(node.horizon, key)
        if name == "planned_path_points":
            return node.node_settings.planned_path_points
        return getattr(node.trajectory.settings, name)
    if kind == "recorder_node":
        timer = node.flush_timer if name == "flush_period_s" else node.status_timer
        return timer.timer_period_ns / 1e9
    if kind == "mpc_node":
        loop = node.loop
        if group == "vehicle":
            assert getattr(loop.mpc.settings.vehicle, key) == getattr(loop.params, key)
            return getattr(loop.params, key)
        if name == "horizon.steps":
            return loop.horizon_steps
        if name == "horizon.dt_s":
            return loop.steps_per_solve * node.mode.tick_s
        if group == "kalman":
            return getattr(loop.estimator.settings, key)
        if group == "osqp":
            return getattr(loop.mpc.settings.osqp, key)
        if name == "estimator":
            return {"PlanarKalmanFilter": "kalman", "PerfectEstimator": "perfect"}[
                type(loop.estimator).__name__
            ]
        if name.startswith("kalman_nis"):
            return getattr(loop.guard.settings, name)
        if group == "lateral":
            return getattr(loop.lateral.settings, key)
        return getattr(loop.mpc.settings, name)
    if kind == "pd_position_node":
        controller = node.loop.controller
        return getattr(controller.params, key) if group == "vehicle" else getattr(controller.settings, name)
    if kind == "pd_attitude_node":
        if group == "vehicle":
            return getattr(node.controller.params, key)
        if name == "setpoint_timeout_ticks":
            return node.watchdog.settings.setpoint_timeout_ticks
        return getattr(node.controller.settings, name)
    raise AssertionError(kind)


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b or (isinstance(a, float) and math.isclose(a, b, rel_tol=1e-12))


@pytest.mark.parametrize("name", sorted(NODES))
def test_every_declared_parameter_is_applied_or_refused_as_read_only(name, default_context, tmp_path):
    from quadpend_control.settings import NODE_MODELS

    node = _build(name, tmp_path)
    try:
        leaves = {leaf.name: leaf for leaf in schema.leaves(NODE_MODELS[name])}
        declared = [n for n in node.get_parameters_by_prefix("") if n not in RCLPY_OWN]
        assert sorted(declared) == sorted(leaves)
        live = 0
        for parameter in sorted(declared):
            descriptor = node.describe_parameter(parameter)
            value = node.get_parameter(parameter).value
            value = list(value) if not isinstance(value, (bool, int, float, str)) else value
            # a read-only key is refused even when set to its own value (what a dump -> load does)
            new = value if descriptor.read_only else _changed(parameter, value, leaves[parameter])
            result = node.set_parameters([Parameter(parameter, value=new)])[0]
            if descriptor.read_only:
                assert not result.successful and "read-only" in result.reason, (parameter, result.reason)
                continue
            live += 1
            assert result.successful, (parameter, new, result.reason)
            assert _same(_applied(node, parameter), new), (parameter, new, _applied(node, parameter))
            node.set_parameters([Parameter(parameter, value=value)])  # back, so the next change is alone
        assert live > 0
    finally:
        if name == "recorder_node":
            node.finish()
        node.destroy_node()


def test_a_change_the_mpc_cannot_be_built_from_is_refused_or_undone_and_the_loop_flies_on(default_context,
                                                                                         monkeypatch):
    """A horizon.dt_s that is no multiple of tick_s is refused by the model; a thrust floor above the hover thrust
    and a DARE terminal weight without a finite solution by the loop's check (OuterLoopSpec.check), with the
    reason. A change the check lets through whose build fails is undone: the loop in force stays, and the
    parameters say its values again. The number of Kalman channels changes in one atomic request."""
    from quadpend_control.nodes.mpc_node import MpcNode
    from quadpend_sim.errors import ConfigError

    node = MpcNode()
    try:
        before = node.loop
        result = node.set_parameters([Parameter("horizon.dt_s", value=0.105)])[0]
        assert not result.successful and "must be an integer multiple >= 1 of tick_s" in result.reason
        result = node.set_parameters([Parameter("min_thrust_n", value=18.0)])[0]
        assert not result.successful and "hover thrust" in result.reason and "min_thrust_n" in result.reason
        assert node.set_parameters([Parameter("terminal_weight", value="dare")])[0].successful
        result = node.set_parameters([Parameter("state_weights", value=[0.0] * 8)])[0]
        assert not result.successful and "has no finite solution" in result.reason, result.reason
        assert node.set_parameters([Parameter("terminal_weight", value="q")])[0].successful
        before = node.loop
        # a build that fails past the check (a plug-in's loop without one)
        make_loop = MpcNode.make_loop

        def failing(self, settings):
            if settings.input_weights == (1.0, 50.0, 50.0):
                raise ConfigError("no")
            return make_loop(self, settings)

        monkeypatch.setattr(MpcNode, "make_loop", failing)
        assert node.set_parameters([Parameter("input_weights", value=[1.0, 50.0, 50.0])])[0].successful
        assert node.loop is before
        assert list(node.get_parameter("input_weights").value) == list(before.mpc.settings.input_weights)
        assert node.params.settings.input_weights == before.mpc.settings.input_weights
        # the same, when a new run begins before the next tick: a fresh loop of the settings in force
        assert node.set_parameters([Parameter("input_weights", value=[1.0, 50.0, 50.0])])[0].successful
        node.start_new_run(0)
        assert node.loop is not before and node.loop.mpc.settings.input_weights == before.mpc.settings.input_weights
        monkeypatch.undo()
        result = node.set_parameters_atomically([Parameter("kalman.measured_indices", value=[0, 2, 6, 7]),
                                                 Parameter("kalman.measurement_noise_std", value=[0.001] * 4)])
        assert result.successful, result.reason
        assert node.loop.estimator.settings.measured_indices == (0, 2, 6, 7)
    finally:
        node.destroy_node()


def test_a_live_gain_change_changes_what_the_controller_commands(default_context):
    from quadpend_control.controllers.setpoint import AttitudeSetpoint
    from quadpend_control.nodes.mpc_node import MpcNode
    from quadpend_control.nodes.pd_attitude_node import PdAttitudeNode

    inner, mpc = PdAttitudeNode(), MpcNode()
    try:
        state = np.zeros(16)
        state[3] = 0.05  # rolled 0.05 rad
        setpoint = AttitudeSetpoint(
            thrust_n=15.7,
            roll_rad=0.0,
            pitch_rad=0.0,
            yaw_rad=0.0,
            has_z_reference=False,
            z_ref_m=0.0,
            z_rate_ref_m_s=0.0,
            z_accel_ref_m_s2=0.0,
        )
        before = inner.controller.step(setpoint, state)
        assert inner.set_parameters([Parameter("kp", value=[130.0, 260.0, 130.0, 130.0])])[0].successful
        after = inner.controller.step(setpoint, state)
        assert after[1] == pytest.approx(2 * before[1], rel=1e-9)  # roll torque doubles with the roll gain
        horizon = np.zeros((11, 8))
        horizon[:, 0] = 1.0  # one metre ahead
        first = mpc.loop.step(0, np.zeros(16), horizon, np.zeros(2))
        assert mpc.set_parameters([Parameter("pitch_bounds_rad", value=[-0.05, 0.05])])[0].successful
        second = mpc.loop.step(0, np.zeros(16), horizon, np.zeros(2))
        assert first.pitch_rad > 0.05 and second.pitch_rad == pytest.approx(0.05, abs=1e-4)
    finally:
        inner.destroy_node()
        mpc.destroy_node()


def test_loading_many_parameters_rebuilds_the_mpc_once_and_its_own_values_not_at_all(default_context, monkeypatch):
    """`ros2 param load` sets the parameters one by one (rclpy calls the callbacks per parameter): the node
    rebuilds its loop once, at the next use, and not at all when no value changed (loading its own dump)."""
    from quadpend_control.nodes.mpc_node import MpcNode

    mpc = MpcNode()
    try:
        builds = []
        make_loop = MpcNode.make_loop
        monkeypatch.setattr(MpcNode, "make_loop", lambda self, settings: builds.append(1) or make_loop(self, settings))
        loop = mpc.loop
        own = [Parameter(name, value=value) for name, value in mpc.params.values.items()
               if mpc.params.is_live(name)]
        assert len(own) > 20 and all(result.successful for result in mpc.set_parameters(own))
        assert mpc.loop is loop and builds == []
        changed = [Parameter("pitch_bounds_rad", value=[-0.05, 0.05]), Parameter("roll_bounds_rad", value=[-0.1, 0.1]),
                   Parameter("input_weights", value=[1.0, 200.0, 200.0])]
        assert all(result.successful for result in mpc.set_parameters(changed))
        assert mpc.loop is not loop and list(mpc.loop.mpc.settings.input_weights) == [1.0, 200.0, 200.0]
        assert builds == [1]
    finally:
        mpc.destroy_node()


def test_declarations_come_from_the_schema(default_context):
    from quadpend_control.nodes.mpc_node import MpcNode

    node = MpcNode()
    try:
        steps = node.describe_parameter("horizon.steps")
        assert "MPC steps" in steps.description
        assert (steps.integer_range[0].from_value, steps.integer_range[0].to_value) == (1, 1000)
        mass = node.describe_parameter("vehicle.quad_mass_kg")
        assert mass.description == "quadrotor mass m, Table 1 (kg)" and not mass.read_only
        assert (mass.floating_point_range[0].from_value, mass.floating_point_range[0].to_value) == (
            0.0,
            sys.float_info.max,  # every float parameter is finite: describe shows no inf as allowed
        )
        assert node.describe_parameter("tick_s").read_only and node.describe_parameter("clock_mode").read_only
        estimator = node.describe_parameter("estimator")
        assert not estimator.floating_point_range
        assert estimator.additional_constraints == "one of 'kalman', 'perfect'"  # an enumeration names its values
        assert node.describe_parameter("osqp.formulation").additional_constraints == (
            "one of 'auto', 'condensed', 'sparse'")
        assert not steps.additional_constraints
        # a value outside the declared range is refused by ROS itself, inside it by the schema
        assert "out of range" in node.set_parameters([Parameter("horizon.steps", value=0)])[0].reason
        assert (
            node.set_parameters([Parameter("vehicle.quad_mass_kg", value=0.0)])[0].reason
            == "vehicle.quad_mass_kg must be > 0, got 0.0"
        )
        # inf is outside the declared range (every float is finite), and refused with the model's reason
        for value in (math.inf, -math.inf, math.nan):
            assert (node.set_parameters([Parameter("kalman_nis_limit", value=value)])[0].reason
                    == f"kalman_nis_limit must be a finite number > 0, got {value}")
        assert (node.set_parameters([Parameter("input_weights", value=[1.0, math.inf, 1.0])])[0].reason
                .startswith("input_weights"))
        assert math.isfinite(node.get_parameter("kalman_nis_limit").value)  # the value in force stayed
        assert node.set_parameters([Parameter("kalman_nis_limit", value=1e308)])[0].successful
    finally:
        node.destroy_node()


# ------------------------------------------------------------------------ the ros2 param way


def _client_node():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("param_tool", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    return context, node, executor


def _call(executor, send, what: str):
    return call_service(executor, send, what)


def _start_args(name: str, tmp_path) -> list[str]:
    args = [_exe(name), "--ros-args"]
    if name == "sim_node":  # waits for a start gate nobody meets: hold it long enough for the test
        args += ["-p", "start_timeout_s:=600.0"]
    if name == "recorder_node":
        args += ["-p", f"output_dir:={tmp_path / 'bag'}"]
    return args


def _dump(executor, client) -> dict:
    """What ``ros2 param dump`` reads: every parameter of the remote node and its value."""
    from rcl_interfaces.msg import Parameter as ParameterMsg

    names = _call(executor, lambda: client.list_parameters(), "list_parameters").result.names
    values = _call(executor, lambda: client.get_parameters(names), "get_parameters").values
    return {
        name: Parameter.from_parameter_msg(ParameterMsg(name=name, value=value)).value
        for name, value in zip(names, values, strict=True)
    }


def test_parameter_client_sets_arrays_use_sim_time_and_loads_a_dump_of_every_node(ros_env, tmp_path):
    from contextlib import ExitStack

    from rclpy.parameter_client import AsyncParameterClient

    context, tool, executor = _client_node()
    try:
        with ExitStack() as stack:
            procs = {name: stack.enter_context(running(_start_args(name, tmp_path), ros_env)) for name in NODES}
            clients = {name: AsyncParameterClient(tool, name) for name in NODES}
            for name, client in clients.items():
                assert client.wait_for_services(timeout_sec=60.0), f"{name} parameter services; {where_is(procs[name])}"
            mpc = clients["mpc_node"]
            # an array through the SetParameters service arrives as array.array('d')
            response = _call(
                executor,
                lambda: mpc.set_parameters([Parameter("input_weights", value=[1.0, 1000.0, 1000.0])]),
                "set input_weights",
            )
            assert [r.successful for r in response.results] == [True], response.results[0].reason
            assert list(_dump(executor, mpc)["input_weights"]) == [1.0, 1000.0, 1000.0]
            # an int where a float is declared is taken as the float
            response = _call(
                executor, lambda: mpc.set_parameters([Parameter("kalman_nis_limit", value=500)]), "set int"
            )
            assert response.results[0].successful, response.results[0].reason
            assert _dump(executor, mpc)["kalman_nis_limit"] == 500.0
            for name, client in clients.items():
                response = _call(
                    executor,
                    lambda client=client: client.set_parameters([Parameter("use_sim_time", value=True)]),
                    f"{name} use_sim_time",
                )
                assert response.results[0].successful, (name, response.results[0].reason)
                dumped = _dump(executor, client)
                assert dumped["use_sim_time"] is True
                path = tmp_path / f"{name}.yaml"
                ours = {
                    k: (list(v) if not isinstance(v, (bool, int, float, str)) else v)
                    for k, v in dumped.items()
                    if k not in RCLPY_OWN
                }
                path.write_text(yaml.safe_dump({f"/{name}": {"ros__parameters": unflatten(ours)}}))
                response = _call(executor, lambda c=client, p=path: c.load_parameter_file(str(p)), f"{name} load")
                descriptors = _call(
                    executor, lambda c=client, keys=ours: c.describe_parameters(sorted(keys)), "describe"
                ).descriptors
                read_only = {d.name for d in descriptors if d.read_only}
                failures = [r.reason for r in response.results if not r.successful]
                # the only refusals of a round trip are the read-only keys (ROS refuses any set of those)
                assert len(failures) == len(read_only), (name, failures)
                assert all("read-only" in reason for reason in failures), (name, failures)
                assert len(response.results) == len(ours)
                assert _dump(executor, client) == dumped, f"{name}: the round trip changed a value"
    finally:
        tool.destroy_node()
        rclpy.shutdown(context=context)


def test_both_nodes_of_the_live_view_s_process_answer_the_parameter_services(ros_env):
    """`ros2 param list` asks every node of the graph. The bridge's process holds two, the bridge and the
    sampler that holds its sampled readers (foxglove_bridge_node), and each must answer; a node without
    parameter services makes the tool wait and warn."""
    from rclpy.parameter_client import AsyncParameterClient

    bridge = str(INSTALL / "quadpend_sim" / "lib" / "quadpend_sim" / "foxglove_bridge_node")
    context, tool, executor = _client_node()
    try:
        with running([bridge, "--ros-args", "-p", "port:=0", "-r", "__node:=viewer"], ros_env):
            for name, own in (("/viewer", "sample_rate_hz"), ("/viewer_sampler", "use_sim_time")):
                client = AsyncParameterClient(tool, name)
                assert client.wait_for_services(timeout_sec=60.0), f"{name} parameter services"
                names = _call(executor, lambda client=client: client.list_parameters(), f"{name} list").result.names
                assert own in names, (name, names)
    finally:
        tool.destroy_node()
        rclpy.shutdown(context=context)


# ------------------------------------------------------------------------ -p and --params-file


def _fails_with_one_line(args: list[str], env: dict) -> str:
    result = subprocess.run(args, env=env, capture_output=True, text=True, timeout=120, check=False)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1, (result.returncode, result.stderr)
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    return lines[0]


def test_a_bad_value_through_p_is_one_line(ros_env):
    line = _fails_with_one_line([_exe("mpc_node"), "--ros-args", "-p", "horizon.steps:=abc"], ros_env)
    assert line == "mpc_node: horizon.steps must be an integer in 1..1000, got 'abc'"
    line = _fails_with_one_line([_exe("sim_node"), "--ros-args", "-p", "duration_s:=1e9"], ros_env)
    assert line == "sim_node: duration_s / tick_s must be <= 1000000 ticks, got 1000000000.0 / 0.01 = 1e+11"


def test_ros_args_that_rcl_cannot_read_are_one_line(ros_env, tmp_path):
    """A missing or malformed ``--params-file`` and a ``-p`` without ``:=``: rcl refuses the command line in
    rclpy.init, which raised a 20-line traceback. The node now says what rcl could not read in one line, after
    rcl's own log line, without the C source locations."""
    import re

    malformed = tmp_path / "malformed.yaml"
    malformed.write_text("a: [\n")
    missing = tmp_path / "missing.yaml"
    cases = [(["--params-file", str(missing)],
              f"Couldn't parse params file: '--params-file {missing}'. Error: Error opening YAML file"),
             (["--params-file", str(malformed)], f"Couldn't parse params file: '--params-file {malformed}'"),
             (["-p", "horizon.steps"], "Couldn't parse parameter override rule: '-p horizon.steps'")]
    for arguments, reason in cases:
        result = subprocess.run([_exe("mpc_node"), "--ros-args", *arguments], env=ros_env, capture_output=True,
                                text=True, timeout=120, check=False)
        assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
        ours = [line for line in result.stderr.splitlines() if not re.match(r"\[ERROR\] \[[\d.]+\] \[rcl\]: ", line)]
        assert len(ours) == 1, result.stderr
        assert ours[0].startswith(f"mpc_node: cannot read --ros-args: {reason}"), ours[0]
        assert ", at /" not in ours[0], ours[0]


def test_an_empty_list_through_p_is_one_line_that_names_it(ros_env, tmp_path):
    """rcl reads `-p start_gate:=[]` as an unset value, and rclpy refuses to declare it with a ValueError that
    names no parameter; a params file's `[]` the same, named in general."""
    line = _fails_with_one_line([_exe("sim_node"), "--ros-args", "-p", "start_gate:=[]"], ros_env)
    assert line == ("sim_node: parameter start_gate has no type: rcl reads '[]' as unset (an empty list has no "
                    "element type); give it a typed value or leave it out")
    path = tmp_path / "empty.yaml"
    path.write_text("/**/sim_node:\n  ros__parameters:\n    start_gate: []\n")
    line = _fails_with_one_line([_exe("sim_node"), "--ros-args", "--params-file", str(path)], ros_env)
    assert line.startswith("sim_node: a parameter override has no type (rcl reads an empty list or a null as unset")


def test_another_nodes_key_in_a_wildcard_section_is_ignored_and_one_given_by_name_refused(default_context, tmp_path,
                                                                                          monkeypatch):
    """One `/**` section for every node (common with ros2 launch): each node takes its own keys and ignores the
    others' (a ROS 2 node ignores overrides it does not declare), with one log line. Another node's key given to
    this node by name (`-p`, its own section) and a key of no node stop it."""
    from quadpend_sim.errors import ConfigError
    from quadpend_sim.nodes.trajectory_node import TrajectoryNode

    def start(*ros_args: str) -> TrajectoryNode:
        argv = ["--ros-args", *ros_args]
        monkeypatch.setattr(sys, "argv", ["trajectory_node", *argv])  # as `ros2 run` passes them
        return TrajectoryNode(cli_args=argv)

    every_node = tmp_path / "every_node.yaml"
    every_node.write_text("/**:\n  ros__parameters:\n    stale_command_ticks: 20\n    motion_duration_s: 11.0\n")
    node = start("--params-file", str(every_node))
    try:
        assert not node.has_parameter("stale_command_ticks")
        assert node.get_parameter("motion_duration_s").value == 11.0
    finally:
        node.destroy_node()
    by_name = tmp_path / "by_name.yaml"
    by_name.write_text("/**/trajectory_node:\n  ros__parameters:\n    stale_command_ticks: 20\n")
    typo = tmp_path / "typo.yaml"
    typo.write_text("/**:\n  ros__parameters:\n    stale_command_tick: 20\n")
    for ros_args, message in [
            (["-p", "stale_command_ticks:=20"], "stale_command_ticks: unknown parameter of trajectory_node (it is a "
                                                "parameter of sim_node)"),
            (["--params-file", str(by_name)], "stale_command_ticks: unknown parameter of trajectory_node (it is a "
                                              "parameter of sim_node)"),
            (["--params-file", str(typo)], "stale_command_tick: unknown parameter of trajectory_node (did you mean "
                                           "'stale_command_ticks', a parameter of sim_node?)")]:
        with pytest.raises(ConfigError) as error:
            start(*ros_args)
        assert str(error.value).startswith(message), str(error.value)


def test_a_misspelt_key_in_a_params_file_is_named_with_a_suggestion(ros_env, tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text("/**/mpc_node:\n  ros__parameters:\n    input_weight: [1.0, 2.0, 3.0]\n")
    line = _fails_with_one_line([_exe("mpc_node"), "--ros-args", "--params-file", str(path)], ros_env)
    assert line == "mpc_node: input_weight: unknown parameter of mpc_node (did you mean 'input_weights'?)"


def test_an_int_for_a_float_is_accepted_through_p_and_a_params_file_and_overlays_apply_in_a_namespace(
    ros_env, tmp_path
):
    from rclpy.parameter_client import AsyncParameterClient

    overlay = tmp_path / "int.yaml"
    overlay.write_text(
        "/**:\n  ros__parameters:\n    duration_s: 60\n"
        "/**/pd_attitude_node:\n  ros__parameters:\n    kp: [100.0, 100.0, 100.0, 100.0]\n"
    )
    literal = str(CONFIG_DIR / "paper_literal.yaml")
    context, tool, executor = _client_node()
    try:
        with (
            running(
                [
                    _exe("mpc_node"),
                    "--ros-args",
                    "-r",
                    "__ns:=/uav1",
                    "-p",
                    "duration_s:=60",
                    "--params-file",
                    literal,
                ],
                ros_env,
            ),
            running(
                [
                    _exe("pd_attitude_node"),
                    "--ros-args",
                    "-r",
                    "__ns:=/uav1",
                    "--params-file",
                    str(CONFIG_DIR / "paper.yaml"),
                    "--params-file",
                    str(overlay),
                ],
                ros_env,
            ),
        ):
            mpc = AsyncParameterClient(tool, "/uav1/mpc_node")
            inner = AsyncParameterClient(tool, "/uav1/pd_attitude_node")
            for client in (mpc, inner):
                assert client.wait_for_services(timeout_sec=60.0)
            values = _dump(executor, mpc)
            assert values["duration_s"] == 60.0 and isinstance(values["duration_s"], float)
            assert list(values["input_weights"]) == [1.0, 1.0e4, 1.0e4]  # paper_literal.yaml, namespaced
            values = _dump(executor, inner)
            assert values["duration_s"] == 60.0 and list(values["kp"]) == [100.0] * 4
    finally:
        tool.destroy_node()
        rclpy.shutdown(context=context)
