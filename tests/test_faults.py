"""Fault injection: bad parameters at runtime, stale and bad inputs, controller faults, divergence,
killed and failing processes, and two runs side by side. Each test injects one fault and checks what the
stack does about it: the exit status and message, the fail-safe, and that the bag holds exactly what was
published up to the fault (counts compared against an independent listener on the same topics)."""

from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
from typing import ClassVar

import numpy as np
import pytest
import yaml
from conftest import installed_executable
from rosutil import BackgroundNode, running, wait_for

rclpy = pytest.importorskip("rclpy")

from quadpend_sim.errors import DivergenceError  # noqa: E402
from quadpend_sim.reference.trajectory import ParabolaTrajectory  # noqa: E402
from quadpend_sim.settings import config  # noqa: E402

pytestmark = pytest.mark.ros
HOVER_N = 15.696  # (1.0 + 0.3 + 0.3) kg * 9.81 m/s^2, config/paper.yaml


_exe = installed_executable


class TickListener(BackgroundNode):
    """Records the ticks of every message on some topics of a run."""

    TYPES: ClassVar[dict[str, str]] = {"state": "VehicleState", "attitude_setpoint": "AttitudeSetpoint",
                                       "control_inputs": "ControlInputs"}

    def __init__(self, topics=("state", "attitude_setpoint", "control_inputs"), domain: int | None = None) -> None:
        import quadpend_msgs.msg as msgs
        from quadpend_sim.ros.qos import STREAM_QOS

        self.ticks: dict[str, list[int]] = {t: [] for t in topics}
        super().__init__("fault_test_listener", domain)
        for topic in topics:
            self.node.create_subscription(getattr(msgs, self.TYPES[topic]), topic,
                                          lambda m, t=topic: self.ticks[t].append(int(m.tick)), STREAM_QOS)


def _bag_ticks(bag) -> dict[str, list[int]]:
    """Ticks of the state / attitude_setpoint / control_inputs messages in a bag (works on unclosed bags)."""
    from rclpy.serialization import deserialize_message

    import quadpend_msgs.msg as msgs
    from quadpend_sim.bag.reader import read_raw

    raw = read_raw(bag)
    out: dict[str, list[int]] = {t: [] for t in TickListener.TYPES}
    for _, topic, data in raw.messages:
        name = topic.lstrip("/")
        if name in out:
            out[name].append(int(deserialize_message(data, getattr(msgs, TickListener.TYPES[name])).tick))
    return out


def _graph(tmp_path, outer="mpc", overrides=(), record=True):
    from quadpend_control.runner.launcher import GraphRun

    layers = config.load_config(overrides=list(overrides))
    return GraphRun(outer, layers, record_dir=tmp_path / "bag" if record else None, run_dir=tmp_path / "logs",
                    echo=lambda _: None, extra_subscribers=tuple(TickListener.TYPES), timeout_s=120.0)


def _node(graph, name):
    return next(n for n in graph.nodes if n.name == name)


def _assert_all_stopped(graph) -> None:
    alive = [n.name for n in graph.nodes if n.proc.poll() is None]
    assert not alive, f"still running after the run ended: {alive}"


def _contiguous(ticks: list[int]) -> bool:
    return sorted(ticks) == list(range(min(ticks), max(ticks) + 1)) if ticks else True


def _assert_bag_equals_published(bag, listener, killed: tuple[str, ...] = ()) -> dict[str, list[int]]:
    """The bag holds exactly the messages published: ``state`` tick by tick equal to the listener's.

    Every per-tick writer keeps the run's history (transient local, ``qos.RUN_HISTORY_DEPTH``), so even a
    subscriber that DDS matches late receives every message: each topic must be one run of ticks from 0,
    ending at the same tick on both sides, with no gap and no duplicate. The one exception is a topic whose
    writer was SIGKILLed (``killed``): its last message may have reached one reader and not the other, with no
    writer left to resend it, so the two ends may differ by that message.
    """
    recorded = _bag_ticks(bag)

    def slack(topic: str) -> int:
        return 1 if topic in killed else 0

    wait_for(lambda: len(listener.ticks["state"]) == len(recorded["state"])
             and all(max(listener.ticks[t], default=-1) >= max(recorded[t], default=-1) - slack(t)
                     for t in recorded), 10.0,
             what=f"listener counts {[len(v) for v in listener.ticks.values()]} vs bag counts "
                  f"{[len(v) for v in recorded.values()]}")
    assert sorted(recorded["state"]) == sorted(listener.ticks["state"]) == list(range(len(recorded["state"])))
    for topic, ticks in recorded.items():
        heard = listener.ticks[topic]
        assert len(set(ticks)) == len(ticks) and _contiguous(ticks), f"{topic}: bag has a gap or a duplicate"
        assert len(set(heard)) == len(heard) and _contiguous(heard), f"{topic}: listener has a gap or a duplicate"
        assert abs(max(ticks, default=-1) - max(heard, default=-1)) <= slack(topic), f"{topic}: the bag lost the tail"
        assert min(ticks, default=0) == 0 and min(heard, default=0) == 0, (
            f"{topic}: lost the start of the run (bag from tick {min(ticks, default=0)}, listener from "
            f"{min(heard, default=0)})")
    return recorded


# --- configuration: runtime set-parameter rejection --------------------------------------------------------

@pytest.fixture
def default_context(ros_domain):
    rclpy.init()
    yield
    rclpy.shutdown()


SIM_BAD = [
    ("divergence.max_saturated_ticks", -1, "max_saturated_ticks"),
    ("divergence.max_tilt_rad", 0.0, "divergence.max_tilt_rad must be a finite number > 0"),
    ("lockstep_timeout_s", math.nan, ""),  # outside the declared range: refused by ROS' own range check
    ("stale_command_ticks", "many", "got 'many'"),  # wrong type: the model's reason, not rclpy's type number
    # what a running simulation cannot apply is refused as read-only (value rules: MPC_BAD, on a live node)
    ("vehicle.quad_mass_kg", 2.0, "read-only"),
    ("tick_s", 0.02, "read-only"),
    ("clock_mode", "realtime", "read-only"),
    ("plant.integrator", "euler", "read-only"),
]
MPC_BAD = [
    ("vehicle.quad_mass_kg", -1.0, "quad_mass_kg"),
    ("vehicle.link1_length_m", 0.0, "link1_length_m"),
    ("vehicle.max_thrust_n", 10.0, "cannot hover"),
    ("tick_s", 0.0, "read-only"),
    ("clock_mode", "warp", "read-only"),
    ("horizon.steps", 0, ""),  # below the declared range: refused by ROS' own range check
    ("horizon.steps", 1001, ""),
    ("input_weights", [1.0, 1.0], "input_weights"),
    ("input_weights", [1.0, 0.0, 1.0], "input_weights"),
    ("state_weights", [50.0, 50.0, -1.0, 100.0, 1.0, 1.0, 10.0, 10.0], "state_weights"),
    ("roll_bounds_rad", [0.2, -0.2], "roll_bounds_rad"),
    ("estimator", "magic", "estimator must be one of"),
    ("osqp.eps_abs", 0.0, "osqp.eps_abs must be > 0, got 0.0"),
    ("kalman_nis_solves", 0, "kalman_nis_solves"),
    ("kalman.measurement_noise_std", [0.001, 0.0, 0.001, 0.001], "measurement_noise_std"),
]


def _check_rejections(node, cases) -> int:
    from rclpy.parameter import Parameter

    for name, value, fragment in cases:
        before = node.get_parameter(name).value
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful, (name, value)
        assert result.reason and fragment in result.reason, (name, value, result.reason)
        assert node.get_parameter(name).value == before  # a rejected value never takes effect
    return len(cases)


def test_running_nodes_reject_bad_parameter_changes_with_a_reason(default_context):
    from rclpy.parameter import Parameter

    from quadpend_control.nodes.mpc_node import MpcNode
    from quadpend_control.nodes.pd_attitude_node import PdAttitudeNode
    from quadpend_sim.nodes.sim_node import SimNode

    sim, mpc, inner = SimNode(), MpcNode(), PdAttitudeNode()
    try:
        _check_rejections(sim, SIM_BAD)
        _check_rejections(mpc, MPC_BAD)
        _check_rejections(inner, [("setpoint_timeout_ticks", 0, "setpoint_timeout_ticks"),
                                  ("kp", [130.0, 130.0, 130.0], "kp"), ("law", "magic", "law")])
        # a good change is accepted and rebuilds the controller with it
        loop = mpc.loop
        assert mpc.set_parameters([Parameter("input_weights", value=[1.0, 10.0, 10.0])])[0].successful
        assert mpc.loop is not loop and mpc.params.values["input_weights"] == [1.0, 10.0, 10.0]
    finally:
        for node in (sim, mpc, inner):
            node.destroy_node()


def test_a_value_of_the_wrong_type_is_refused_with_the_models_reason_naming_key_and_value(default_context):
    """`ros2 param set /mpc_node horizon.steps abc` got rclpy's "Wrong parameter type, expected '2' got '4'",
    naming neither. The node now refuses it with its settings model's reason; in a request of several parameters
    (`ros2 param load`) the others are judged on their own, and the refused one keeps its value."""
    from rclpy.parameter import Parameter

    from quadpend_control.nodes.mpc_node import MpcNode

    mpc = MpcNode()
    try:
        (alone,) = mpc.set_parameters([Parameter("horizon.steps", value="abc")])
        assert not alone.successful and alone.reason == "horizon.steps must be an integer in 1..1000, got 'abc'"
        good, bad, flag = mpc.set_parameters([Parameter("input_weights", value=[1.0, 10.0, 10.0]),
                                              Parameter("terminal_weight", value=3),
                                              Parameter("lateral.kp", value="fast")])
        assert good.successful, good.reason
        assert not bad.successful and bad.reason == "terminal_weight must be one of 'q', 'dare', got 3", bad.reason
        assert not flag.successful and "lateral.kp" in flag.reason and "'fast'" in flag.reason, flag.reason
        assert list(mpc.get_parameter("input_weights").value) == [1.0, 10.0, 10.0]
        assert mpc.get_parameter("horizon.steps").value == 10 and mpc.get_parameter("terminal_weight").value == "q"
        assert mpc.get_parameter("lateral.kp").value == config.node_parameters(config.load_config(),
                                                                               "mpc_node")["lateral.kp"]
    finally:
        mpc.destroy_node()


def test_an_mpc_node_fed_another_horizon_than_its_own_resamples_it_and_keeps_flying(default_context):
    """`ros2 param set /mpc_node horizon.steps 20` while trajectory_node still publishes 10 steps: the MPC used to
    raise on the reference of the wrong size at its next solve, and the node died. It now resamples the horizon
    to its own (the last point held), says so once, and takes a matching horizon as it is; an empty horizon is
    rejected and counted."""
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from quadpend_control.nodes.mpc_node import MpcNode
    from quadpend_sim.reference.preview import preview_samples
    from quadpend_sim.ros import adapters as ra
    from quadpend_sim.ros import wire
    from quadpend_sim.settings.schema import TrajectoryNodeParameters

    trajectory = ParabolaTrajectory(TrajectoryNodeParameters.from_params(
        config.node_parameters(config.load_config(), "trajectory_node")))
    zeros = (0.0, 0.0, 0.0)

    def feed(node, tick: int, steps: int) -> None:  # one lockstep tick's inputs, as the raw subscriptions take them
        points = wire.points_array(preview_samples(trajectory, tick * 0.01, 0.1, steps)) if steps else np.empty((0, 10))
        node.on_horizon(wire.encode_horizon(tick, tick * 10_000_000, 0.1, points, ra.WORLD_FRAME))
        state = ra.state_to_msg(np.zeros(16), tick, ra.tick_stamp(tick, 10_000_000), mass1_position=zeros,
                                mass2_position=zeros, link1_force_on_quadrotor=zeros, link2_force_on_mass2=zeros,
                                tension1_n=0.0, tension2_n=0.0, applied_inputs=(15.696, 0.0, 0.0, 0.0),
                                rotor_speeds_sq=(0.0,) * 4, thrust_saturated=False)
        node.on_input("measurement", *wire.read_state(serialize_message(state)))

    mpc = MpcNode()
    try:
        published: list[bytes] = []
        mpc.setpoint_pub.publish = published.append
        feed(mpc, 0, 10)
        assert len(published) == 1 and not mpc.horizon_fitted
        assert mpc.set_parameters([Parameter("horizon.steps", value=20)])[0].successful
        assert mpc.loop.horizon_steps == 20
        feed(mpc, 10, 10)  # a solve tick: the MPC's reference has 21 rows
        assert len(published) == 2 and mpc.horizon_fitted
        feed(mpc, 20, 20)  # trajectory_node's horizon.steps set too
        assert len(published) == 3 and not mpc.horizon_fitted
        feed(mpc, 30, 0)
        assert len(published) == 3 and mpc.rejected_inputs == 1
        feed(mpc, 40, 20)
        assert len(published) == 4
    finally:
        mpc.destroy_node()


def test_an_outer_loop_node_whose_step_raises_or_returns_no_setpoint_ends_with_one_line_naming_it(default_context):
    """In the graph as headless: a loop's exception in its step, or a step that returns something else than an
    AttitudeSetpoint, is an OuterLoopError naming the node and the tick, which run_nodes prints as one line."""
    from quadpend_control.nodes.mpc_node import MpcNode
    from quadpend_sim.errors import OuterLoopError

    class Broken:
        def __init__(self, returns):
            self.returns = returns

        def step(self, tick, measurement, horizon, accel):
            return self.returns()

    def boom():
        raise RuntimeError("boom")

    node = MpcNode()
    try:
        for returns, message in ((boom, "outer loop 'mpc_node' raised in its step at tick 5: RuntimeError: boom"),
                                 (lambda: (15.0, 0.0), "outer loop 'mpc_node' returned tuple (15.0, 0.0) from its "
                                  "step at tick 5; a step returns a quadpend_control.controllers.setpoint."
                                  "AttitudeSetpoint")):
            node._loop = Broken(returns)  # the built loop the node flies
            with pytest.raises(OuterLoopError) as error:
                node.compute(5, np.zeros(16), np.zeros((11, 8)), np.zeros(2))
            assert str(error.value) == message
    finally:
        node.destroy_node()


def test_messages_from_outside_the_run_are_rejected_before_they_can_restart_a_node(default_context):
    """`ros2 topic pub --once /measurement ... '{tick: 18446744073709551615}'` killed trajectory_node, mpc_node and
    pd_attitude_node (the tick's stamp overflowed a header), and a rejected input still read as a new run's first
    tick and restarted the controller. A tick no run has, a non-finite measurement and an empty horizon are now
    rejected and counted first; the nodes keep flying the run, unrestarted. In realtime sim_node rejects a command
    older than the one it holds or for a tick it has not published, and a reference outside the held one's tick to
    the current one; trajectory_node answers no non-finite state, and an outer loop restarts for no horizon it
    cannot read."""
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from quadpend_control.controllers.setpoint import AttitudeSetpoint
    from quadpend_control.nodes.mpc_node import MpcNode
    from quadpend_control.nodes.pd_attitude_node import PdAttitudeNode
    from quadpend_sim.nodes.sim_node import SimNode
    from quadpend_sim.nodes.trajectory_node import TrajectoryNode
    from quadpend_sim.reference.preview import preview_samples
    from quadpend_sim.ros import adapters as ra
    from quadpend_sim.ros import wire
    from quadpend_sim.settings.schema import TrajectoryNodeParameters

    trajectory = ParabolaTrajectory(TrajectoryNodeParameters.from_params(
        config.node_parameters(config.load_config(), "trajectory_node")))
    zeros, huge = (0.0, 0.0, 0.0), 2**64 - 1

    def state_bytes(tick: int, value: float = 0.0) -> bytes:
        return serialize_message(ra.state_to_msg(
            np.full(16, value), tick, ra.tick_stamp(min(tick, 10**6), 10_000_000), mass1_position=zeros,
            mass2_position=zeros, link1_force_on_quadrotor=zeros, link2_force_on_mass2=zeros, tension1_n=0.0,
            tension2_n=0.0, applied_inputs=(15.696, 0.0, 0.0, 0.0), rotor_speeds_sq=(0.0,) * 4,
            thrust_saturated=False))

    def horizon_bytes(tick: int, steps: int = 10) -> bytes:
        points = wire.points_array(preview_samples(trajectory, tick * 0.01, 0.1, steps)) if steps else np.empty((0, 10))
        return wire.encode_horizon(tick, min(tick, 10**6) * 10_000_000, 0.1, points, ra.WORLD_FRAME)

    mpc, inner, traj = MpcNode(), PdAttitudeNode(), TrajectoryNode()
    sim = SimNode(parameter_overrides=[Parameter("clock_mode", value="realtime")])
    try:
        published: list[bytes] = []
        mpc.setpoint_pub.publish = published.append
        for tick in range(3):
            mpc.on_horizon(horizon_bytes(tick))
            mpc.on_input("measurement", *wire.read_state(state_bytes(tick)))
        loop = mpc.loop
        mpc.on_input("measurement", *wire.read_state(state_bytes(huge)))
        mpc.on_input("measurement", *wire.read_state(state_bytes(0, math.nan)))
        mpc.on_horizon(horizon_bytes(0, steps=0))
        # a horizon of an older tick that no loop can read: non-finite, or its times not increasing
        bad = wire.points_array(preview_samples(trajectory, 1.0, 0.1, 10))
        bad[0, 1] = math.nan
        mpc.on_horizon(wire.encode_horizon(1, 10_000_000, 0.1, bad, ra.WORLD_FRAME))
        backwards = wire.points_array(preview_samples(trajectory, 1.0, 0.1, 10))[::-1].copy()
        mpc.on_horizon(wire.encode_horizon(1, 10_000_000, -0.1, backwards, ra.WORLD_FRAME))
        assert mpc.rejected_inputs == 5 and mpc.loop is loop and len(published) == 3  # not restarted
        mpc.on_horizon(horizon_bytes(3))
        mpc.on_input("measurement", *wire.read_state(state_bytes(3)))
        assert len(published) == 4 and mpc.loop is loop

        # `ros2 topic pub --once /reference_horizon` of tick 0 (or far ahead) in the middle of a run: held and
        # dropped, not a restart; the run's next tick is answered
        for tick in range(4, 300):
            mpc.on_horizon(horizon_bytes(tick))
            mpc.on_input("measurement", *wire.read_state(state_bytes(tick)))
        flown = len(published)
        mpc.on_horizon(horizon_bytes(0))
        mpc.on_horizon(horizon_bytes(999_999))
        assert mpc.rejected_inputs == 5  # held: counted when the next measurement drops them
        mpc.on_horizon(horizon_bytes(300))
        mpc.on_input("measurement", *wire.read_state(state_bytes(300)))
        assert mpc.loop is loop and mpc.rejected_inputs == 7 and len(published) == flown + 1

        answered: list[bytes] = []
        inner.inputs_pub.publish = answered.append
        inner.on_measurement(state_bytes(huge))
        level = AttitudeSetpoint(15.696, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0)
        inner.on_setpoint(wire.encode_setpoint(level, huge, 0, ra.WORLD_FRAME))
        assert inner.rejected_inputs == 2 and not answered
        for tick in range(300):
            inner.on_setpoint(wire.encode_setpoint(level, tick, 0, ra.WORLD_FRAME))
            inner.on_measurement(state_bytes(tick))
        controller = inner.controller
        inner.on_setpoint(wire.encode_setpoint(level, 0, 0, ra.WORLD_FRAME))  # a stray of tick 0: not a restart
        assert inner.rejected_inputs == 2  # held, not yet dropped
        inner.on_setpoint(wire.encode_setpoint(level, 300, 0, ra.WORLD_FRAME))
        inner.on_measurement(state_bytes(300))
        assert inner.controller is controller and inner.rejected_inputs == 3 and len(answered) == 301

        sent: list[bytes] = []
        traj.reference_pub.publish = sent.append
        traj.on_state(state_bytes(huge))
        traj.on_state(state_bytes(1, math.nan))  # answered, its horizon would restart the outer loop
        assert traj.rejected_states == 2 and not sent
        traj.on_state(state_bytes(0))
        assert len(sent) == 1

        before = sim.commands.rejected
        sim.take_command(5, np.array([15.696, 0.0, 0.0, 0.0]))  # a tick sim_node has not published
        assert sim.commands.rejected == before + 1 and sim.commands.command_tick == -1
        sim.take_command(0, np.array([15.696, 0.0, 0.0, 0.0]))
        assert sim.commands.command_tick == 0
        for _ in range(3):
            sim.core.advance(np.array([15.696, 0.0, 0.0, 0.0]))
        sim.take_command(3, np.array([15.696, 0.0, 0.0, 0.0]))
        sim.take_command(1, np.array([15.696, 0.0, 0.0, 0.0]))  # older than the command held
        assert sim.commands.command_tick == 3 and sim.commands.rejected == before + 2
        # a reference of a tick not yet published (a stray far from the path) would end the run as diverged
        far = np.array([0.0, 1000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        sim.on_reference(wire.encode_reference(10**6, 0, far, ra.WORLD_FRAME))
        near = wire.points_array(preview_samples(trajectory, 0.03, 0.1, 0))[0]
        sim.on_reference(wire.encode_reference(3, 30_000_000, near, ra.WORLD_FRAME))
        sim.on_reference(wire.encode_reference(2, 20_000_000, far, ra.WORLD_FRAME))  # older than the one held
        assert sim.rejected_references == 2 and sim.reference_xz == (near[1], near[3])
    finally:
        for node in (mpc, inner, traj, sim):
            node.destroy_node()


@pytest.mark.parametrize("override, message", [
    ("sim_node.divergence.max_tilt_rad=-1",
     "--set 'sim_node.divergence.max_tilt_rad=-1': divergence.max_tilt_rad must be a finite number > 0, got -1.0"),
    ("sim_node.divergence.max_saturated_ticks=-3", "--set 'sim_node.divergence.max_saturated_ticks=-3': "
     "divergence.max_saturated_ticks must be an integer >= 0, got -3"),
    ("mpc_node.kalman_nis_limit=nan",
     "--set 'mpc_node.kalman_nis_limit=nan': kalman_nis_limit must be a finite number > 0, got nan"),
    ("mpc_node.horizon.steps=20", "mpc_node previews horizon.steps 20, horizon.dt_s 0.1 but trajectory_node "
     "publishes 10, 0.1: give both nodes the same horizon.* (set it once for every node, --set horizon.steps=N, "
     "with no per-node horizon keys)"),
    ("pd_attitude_node.tick_s=0.02", "tick_s differs between the nodes of the run (sim_node 0.01, trajectory_node "
     "0.01, mpc_node 0.01, pd_attitude_node 0.02): set it once for every node (--set tick_s=...), with no per-node "
     "tick_s"),
    ("sim_node.clock_mode=realtime", "clock_mode differs between the nodes of the run (sim_node 'realtime', "
     "trajectory_node 'lockstep', mpc_node 'lockstep', pd_attitude_node 'lockstep'): set it once for every node "
     "(--set clock_mode=...), with no per-node clock_mode"),
])
def test_graph_only_guards_are_validated_before_any_node_starts(override, message, tmp_path):
    from quadpend_control.runner.launcher import GraphRun
    from quadpend_sim.errors import ConfigError

    with pytest.raises(ConfigError) as error:
        GraphRun("mpc", config.load_config(overrides=[override]), run_dir=tmp_path / "logs")
    assert str(error.value) == message
    assert not (tmp_path / "logs").exists()


# --- messages: stale commands, silent outer loop, bad inputs -----------------------------------------------

@contextlib.contextmanager
def _state_probe(name: str):
    """``(node, executor, states)``: a probe node in a context of its own that collects every ``state``."""
    from quadpend_msgs.msg import VehicleState
    from quadpend_sim.ros.qos import STREAM_QOS

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node(name, context=context)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        states: list = []
        node.create_subscription(VehicleState, "state", states.append, STREAM_QOS)
        yield node, executor, states
    finally:
        rclpy.shutdown(context=context)


def test_stale_commands_put_the_vehicle_in_the_fail_safe_and_log_it_once(ros_env):
    from quadpend_msgs.msg import ControlInputs
    from quadpend_sim.ros.qos import STREAM_QOS

    with _state_probe("stale_test") as (node, executor, states):
        publisher = node.create_publisher(ControlInputs, "control_inputs", STREAM_QOS)
        cmd = [_exe("quadpend_sim", "sim_node"), "--ros-args", "-p", "clock_mode:=realtime", "-p", "duration_s:=1.5",
               "-p", "stale_command_ticks:=10", "-p", "start_gate:=['control_inputs:publishers:1']"]
        with running(cmd, ros_env) as proc:
            wait_for(lambda: publisher.get_subscription_count() > 0, 30.0,
                     lambda: executor.spin_once(timeout_sec=0.05), "sim_node to subscribe")
            publisher.publish(ControlInputs(thrust_n=-5.0))  # out of range: rotors only push
            publisher.publish(ControlInputs(thrust_n=math.inf))
            wait_for(lambda: proc.poll() is not None, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                     "the 1.5 s realtime run to end")
            output = proc.stderr.read() + proc.stdout.read()
    assert proc.returncode == 0, output
    assert output.count("fail-safe (hover thrust, zero torques)") == 1, output
    assert "thrust_n is -5.0 < 0; rejected" in output and "2 rejected commands" in output
    fail_safe_ticks = int(output.split(" fail-safe ticks")[0].rsplit(", ", 1)[1])
    assert fail_safe_ticks >= 150 - 10 - 1  # every tick after the first 10 (none was ever valid)
    # the fail-safe holds hover: the vehicle never fell more than a few millimetres
    assert states and min(s.position.z for s in states) > -0.01


@pytest.mark.parametrize("realtime_clock", ["timer", "deadline"])
def test_a_realtime_sim_node_keeps_its_tick_under_use_sim_time(ros_env, realtime_clock):
    """`ros2 param set /sim_node use_sim_time true` (or `-p use_sim_time:=true`) in realtime, where nothing
    publishes /clock: the tick, the start gate and the stop requests run on the steady clock, so the run still
    flies and ends, instead of standing still without a word."""
    with _state_probe("sim_time_test") as (_, executor, states):
        cmd = [_exe("quadpend_sim", "sim_node"), "--ros-args", "-p", "clock_mode:=realtime", "-p", "duration_s:=0.5",
               "-p", f"realtime_clock:={realtime_clock}", "-p", "use_sim_time:=true",
               "-p", "start_gate:=['state:subscribers:1']"]
        with running(cmd, ros_env) as proc:
            wait_for(lambda: proc.poll() is not None, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                     "the 0.5 s realtime run to end")
            output = proc.stderr.read() + proc.stdout.read()
    assert proc.returncode == 0, output
    assert "run complete: tick 50, 51 states published" in output, output
    assert len(states) == 51


def _state_msg(tick: int, z: float = 1.0, nan: bool = False):
    from quadpend_sim.ros import adapters as ra

    state = np.zeros(16)
    state[2] = math.nan if nan else z
    zeros = (0.0, 0.0, 0.0)
    return ra.state_to_msg(state, tick, ra.tick_stamp(tick, 10_000_000), mass1_position=zeros,
                           mass2_position=zeros, link1_force_on_quadrotor=zeros, link2_force_on_mass2=zeros,
                           tension1_n=0.0, tension2_n=0.0, applied_inputs=(HOVER_N, 0.0, 0.0, 0.0),
                           rotor_speeds_sq=(0.0, 0.0, 0.0, 0.0), thrust_saturated=False)


def test_a_silent_outer_loop_makes_the_attitude_node_hold_a_safe_setpoint(ros_env):
    from diagnostic_msgs.msg import DiagnosticArray

    from quadpend_msgs.msg import ControlInputs, VehicleState
    from quadpend_sim.ros.qos import STREAM_QOS, VIS_QOS

    context = rclpy.Context()
    rclpy.init(context=context)
    inputs: dict[int, ControlInputs] = {}
    diagnostics: list = []
    try:
        node = rclpy.create_node("silent_outer_test", context=context)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        subs = [node.create_subscription(ControlInputs, "control_inputs", lambda m: inputs.__setitem__(m.tick, m),
                                         STREAM_QOS),
                node.create_subscription(DiagnosticArray, "diagnostics", diagnostics.append, VIS_QOS)]
        publisher = node.create_publisher(VehicleState, "measurement", STREAM_QOS)
        cmd = [_exe("quadpend_control", "pd_attitude_node"), "--ros-args", "-p", "clock_mode:=realtime"]
        with running(cmd, ros_env):
            spin = lambda: executor.spin_once(timeout_sec=0.02)  # noqa: E731
            wait_for(lambda: publisher.get_subscription_count() > 0 and all(s.get_publisher_count() > 0 for s in subs),
                     30.0, spin, "pd_attitude_node to connect")
            publisher.publish(_state_msg(3, nan=True))  # rejected, counted
            for tick in range(12):
                publisher.publish(_state_msg(tick))
                spin()
            wait_for(lambda: 11 in inputs, 20.0, spin, "control_inputs of tick 11")
            wait_for(lambda: diagnostics, 10.0, spin, "the diagnostics of the trip")
    finally:
        rclpy.shutdown(context=context)
    timeout = 5  # setpoint_timeout_ticks of config/paper.yaml
    assert sorted(inputs) == list(range(timeout + 1, 12))  # nothing before the timeout, then every tick
    for msg in inputs.values():  # level attitude, altitude held at rest: exactly hover thrust, no torque
        assert msg.thrust_n == pytest.approx(HOVER_N, abs=1e-9)
        assert (msg.roll_torque_n_m, msg.pitch_torque_n_m, msg.yaw_torque_n_m) == (0.0, 0.0, 0.0)
    status = diagnostics[0].status[0]
    assert status.message == "outer loop silent: safe setpoint"
    values = {kv.key: kv.value for kv in status.values}
    assert values["rejected_inputs"] == "1"


def test_a_realtime_attitude_node_falls_back_to_the_safe_setpoint_when_setpoints_stop(ros_domain):
    """Realtime: the latest setpoint is used only until the outer loop has been silent for the timeout."""
    from rclpy.serialization import serialize_message
    from rosutil import nodes_in_context

    from quadpend_control.nodes.pd_attitude_node import PdAttitudeNode
    from quadpend_msgs.msg import AttitudeSetpoint
    from quadpend_sim.ros import wire

    context = rclpy.Context()
    rclpy.init(context=context, args=["--ros-args", "-p", "clock_mode:=realtime"])
    try:
        with nodes_in_context(context):
            node = PdAttitudeNode()
        sent = []
        node.inputs_pub.publish = sent.append  # what it would publish
        node.on_setpoint(serialize_message(AttitudeSetpoint(tick=0, thrust_n=18.0, pitch_rad=0.05)))
        for tick in range(9):
            node.on_measurement(serialize_message(_state_msg(tick)))  # as its raw subscription takes it
        safe_ticks = node.watchdog.safe_ticks
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    timeout = 5  # setpoint_timeout_ticks of config/paper.yaml
    answers = [wire.read_inputs(data) for data in sent]
    assert [tick for tick, _ in answers] == list(range(9)) and safe_ticks == 8 - timeout
    tracking, safe = answers[: timeout + 1], answers[timeout + 1:]
    assert all(inputs[0] > 17.0 for _, inputs in tracking)  # flying the outer loop's 18 N setpoint
    for _, inputs in safe:  # hover thrust to hold the altitude of the vehicle at rest
        assert inputs[0] == pytest.approx(HOVER_N, abs=1e-9)


def test_kalman_divergence_guard_trips_on_consecutive_inconsistent_updates():
    from quadpend_control.settings import EstimatorGuardSettings
    from quadpend_sim.errors import ConfigError
    from quadpend_sim.guards import EstimatorGuard

    guard = EstimatorGuard(EstimatorGuardSettings(kalman_nis_limit=100.0, kalman_nis_solves=3))
    trips = [guard.update(v) for v in (1e3, 1e3, 1.0, 1e3, 1e3, math.nan, 1e3, 1e3, 1e3)]
    assert trips == [False, False, False, False, False, True, False, False, True]
    assert guard.resets == 2
    with pytest.raises(ConfigError, match="kalman_nis_limit must be a finite number > 0, got -1"):
        EstimatorGuardSettings(kalman_nis_limit=-1, kalman_nis_solves=3)


def test_command_guard_rejects_holds_and_falls_back_to_hover_after_stale_ticks():
    from quadpend_sim.errors import InputError
    from quadpend_sim.guards import CommandGuard

    guard = CommandGuard(HOVER_N, stale_command_ticks=3)
    np.testing.assert_array_equal(guard.applied(0), [HOVER_N, 0.0, 0.0, 0.0])  # before the first command
    assert guard.offer(0, [16.0, 0.1, 0.0, 0.0]) is None
    for command, text in (([math.nan, 0, 0, 0], "control_inputs.thrust_n is nan; rejected"),
                          ([16.0, 0, math.inf, 0], "control_inputs.pitch_torque_n_m is inf; rejected"),
                          ([-1.0, 0, 0, 0], "control_inputs.thrust_n is -1.0 < 0; rejected")):
        with pytest.raises(InputError, match=re.escape(text)):
            guard.validate(command)
    assert guard.rejected == 3
    assert str(guard.offer(1, [math.nan, 0, 0, 0])) == "control_inputs.thrust_n is nan; rejected"
    held = [guard.applied(tick).tolist() for tick in range(1, 4)]  # ticks 1..3: the command of tick 0 holds
    assert held == [[16.0, 0.1, 0.0, 0.0]] * 3 and not guard.failsafe_active
    np.testing.assert_array_equal(guard.applied(4), [HOVER_N, 0.0, 0.0, 0.0])  # 4 ticks old: stale
    assert guard.transition == "engaged" and guard.stale_ticks == 1
    guard.stale_command_ticks = 50  # raised live (sim_node): the refused old command must not come back
    np.testing.assert_array_equal(guard.applied(5), [HOVER_N, 0.0, 0.0, 0.0])
    assert guard.transition is None and guard.failsafe_active
    guard.offer(5, [17.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(guard.applied(5), [17.0, 0.0, 0.0, 0.0])
    assert guard.transition == "released" and not guard.failsafe_active


def test_thrust_pinned_and_position_error_end_the_run():
    from quadpend_sim.guards import check_divergence
    from quadpend_sim.physics.simulation import SimulationCore
    from quadpend_sim.settings.schema import DivergenceLimits, NoiseSettings, PlantSettings, VehicleParams, WindSettings

    layers = config.load_config()
    params = config.node_parameters(layers, "sim_node")
    core = SimulationCore(VehicleParams.from_params(params, "vehicle."), PlantSettings.from_params(params, "plant."),
                          NoiseSettings.from_params(params, "noise."), WindSettings.from_params(params, "wind."),
                          np.zeros(16), 0.01)
    limits = DivergenceLimits(max_pendulum_angle_rad=3.0, max_tilt_rad=1.2, max_position_error_m=50.0,
                              max_saturated_ticks=5)
    for _ in range(4):
        core.advance([1000.0, 0.0, 0.0, 0.0])  # far above max_thrust_n: saturated
        check_divergence(core, limits)
    core.advance([1000.0, 0.0, 0.0, 0.0])
    with pytest.raises(DivergenceError, match="thrust saturated for 5 consecutive ticks"):
        check_divergence(core, limits)
    core.advance([HOVER_N, 0.0, 0.0, 0.0])  # not saturated: the run of saturated ticks ends
    check_divergence(core, limits)
    z = core.plant.state[2]
    with pytest.raises(DivergenceError, match="position error"):
        check_divergence(core, limits, (0.0, z + 50.001))
    check_divergence(core, limits, (0.0, z + 49.999))


# --- divergence and process faults through the launcher -----------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("override, what", [("sim_node.divergence.max_pendulum_angle_rad=0.02", "theta"),
                                            ("sim_node.divergence.max_position_error_m=0.01", "position error")])
def test_divergence_ends_the_run_with_status_3_after_the_bag_is_complete(override, what, ros_env, tmp_path):
    from quadpend_sim.bag.reader import check_bag

    listener = TickListener()
    try:
        graph = _graph(tmp_path, "pd", [override])
        graph.start()
        result = graph.supervise()
        _assert_all_stopped(graph)
        assert result.exit_code == 3, result.message
        assert "sim_node ended with status 3" in result.message and f"diverged: {what}" in result.message
        assert check_bag(tmp_path / "bag").closed_cleanly
        recorded = _assert_bag_equals_published(tmp_path / "bag", listener)
    finally:
        listener.close()
    published = int(result.message.split(" states published")[0].rsplit(", ", 1)[1])
    assert len(recorded["state"]) == published > 1


@pytest.mark.slow
@pytest.mark.parametrize("victim", ["mpc_node", "recorder_node"])
def test_sigkill_of_a_node_mid_flight_stops_the_run_and_keeps_the_bag(victim, ros_env, tmp_path):
    from quadpend_sim.bag.reader import check_bag

    listener = TickListener()
    try:
        # sim_node waits 5 s for a lost tick's command before flying on with the held one, so the launcher,
        # which polls its nodes every 50 ms, stops the run before a tick is flown without its command
        graph = _graph(tmp_path, "mpc", ["duration_s=20.0", "sim_node.lockstep_timeout_s=5.0"])
        graph.start()
        try:
            # past the recorder's 1 s flush period, so a killed recorder has flushed chunks to lose nothing of
            wait_for(lambda: len(listener.ticks["state"]) >= 300, 120.0, what="300 ticks")
            os.kill(_node(graph, victim).proc.pid, signal.SIGKILL)
            result = graph.supervise()
        finally:
            graph.stop()
        _assert_all_stopped(graph)
        assert result.exit_code == 1
        assert result.message.startswith(f"{victim} died (exit status -9); run stopped"), result.message
        if victim == "mpc_node":  # the recorder outlived the fault: everything published is in the bag
            assert check_bag(tmp_path / "bag").closed_cleanly
            _assert_bag_equals_published(tmp_path / "bag", listener, killed=("attitude_setpoint",))
        else:  # the killed recorder's bag is a readable prefix of what was published, up to its last flush
            assert not check_bag(tmp_path / "bag").closed_cleanly
            recorded = _bag_ticks(tmp_path / "bag")
            assert recorded["state"] == list(range(len(recorded["state"])))
            assert set(recorded["state"]) <= set(listener.ticks["state"])
            for topic, ticks in recorded.items():  # controllers' topics: one contiguous run (see above)
                assert len(set(ticks)) == len(ticks) and _contiguous(ticks), topic
                assert max(ticks, default=-1) <= max(listener.ticks["state"]), topic
            assert len(recorded["state"]) >= 100
    finally:
        listener.close()


def _processes_using(path) -> list[str]:
    """Command lines of live processes that mention ``path`` (the node processes of one run)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/cmdline", "rb") as f:
                    cmdline = f.read().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if str(path) in cmdline:
                found.append(cmdline)
    return found


@pytest.mark.slow
def test_sigint_of_the_whole_run_stops_every_node_and_closes_the_bag(ros_env, tmp_path):
    """Ctrl-C on `quadpend run` (SIGINT to its process group) mid-flight."""
    from quadpend_sim.bag.reader import check_bag

    listener = TickListener()
    try:
        cmd = ["quadpend", "run", "--outer", "mpc", "--set", "duration_s=20.0", "--record", str(tmp_path / "bag"),
               "--logs", str(tmp_path / "logs")]
        for topic in TickListener.TYPES:
            cmd += ["--wait-subscriber", topic]
        with running(cmd, ros_env) as proc:
            wait_for(lambda: len(listener.ticks["state"]) >= 200 or proc.poll() is not None, 120.0,
                     what="200 ticks")
            os.killpg(proc.pid, signal.SIGINT)
            stdout, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 130, stderr
        last = f"quadpend run: interrupted; all nodes stopped; bag: {tmp_path / 'bag'}"
        assert stderr.strip().splitlines()[-1:] == [last], stderr
        assert "exited with status" not in stdout, stdout  # every node but sim_node stopped with 0
        assert not _processes_using(tmp_path / "logs")  # every node process of the run has ended
        assert check_bag(tmp_path / "bag").closed_cleanly
        recorded = _assert_bag_equals_published(tmp_path / "bag", listener)
    finally:
        listener.close()
    assert 200 <= len(recorded["state"]) < 2001
    sim_log = (tmp_path / "logs" / "sim_node.log").read_text()
    assert "stopped by a signal before the end: " in sim_log, sim_log
    assert f"{len(recorded['state'])} states published" in sim_log.split("stopped by a signal before the end: ")[1]


@pytest.mark.slow
def test_a_node_that_fails_to_start_stops_the_run_with_its_reason(ros_env, tmp_path):
    graph = _graph(tmp_path, "mpc", record=False)
    document = yaml.safe_load(graph.params_path.read_text())
    document["/**/mpc_node"]["ros__parameters"]["kalman_nis_solves"] = 0  # passes the launcher, fails in the node
    graph.params_path.write_text(yaml.safe_dump(document))
    graph.start()
    try:
        result = graph.supervise()
    finally:
        graph.stop()
    _assert_all_stopped(graph)
    assert result.exit_code == 1
    assert result.message.startswith("mpc_node died (exit status 1); run stopped"), result.message
    assert "mpc_node: kalman_nis_solves must be an integer >= 1, got 0" in result.message


@pytest.mark.slow
def test_two_runs_on_different_domains_do_not_see_each_other(ros_env, ros_domain, tmp_path):
    """Two recorded 2 s runs at once; a listener on each domain sees its own run's 201 states, once each."""
    from conftest import allocate_domain_id

    from quadpend_sim.bag.reader import check_bag

    # the second domain from this session's range too (a domain id above 232 makes Fast DDS exit the process)
    domains = (ros_domain, allocate_domain_id())
    assert domains[0] != domains[1]
    listeners = [TickListener(("state",), domain) for domain in domains]
    runs = []
    try:
        for i, domain in enumerate(domains):
            env = dict(ros_env, ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=str(tmp_path / f"ros_log{i}"))
            cmd = ["quadpend", "run", "--outer", "pd", "--set", "duration_s=2.0", "--record", str(tmp_path / f"bag{i}"),
                   "--logs", str(tmp_path / f"logs{i}"), "--wait-subscriber", "state"]
            runs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        outputs = [proc.communicate(timeout=150) for proc in runs]
        for listener in listeners:
            wait_for(lambda listener=listener: len(listener.ticks["state"]) >= 201, 10.0, what="201 states")
    finally:
        for proc in runs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        for listener in listeners:
            listener.close()
    for i, proc in enumerate(runs):
        assert proc.returncode == 0, outputs[i]
        # a listener, recorder or simulator that saw the other run would hold or answer twice as many messages
        assert sorted(listeners[i].ticks["state"]) == list(range(201)), i
        counts = {t.name.lstrip("/"): t.count for t in check_bag(tmp_path / f"bag{i}").topics}
        assert counts["state"] == counts["measurement"] == 201, (i, counts)
        log = (tmp_path / f"logs{i}" / "sim_node.log").read_text()
        assert "201 states published, 0 rejected commands" in log and "0 missed ticks" in log, log


def test_a_full_disk_stops_the_recorder_with_one_line_and_keeps_what_was_flushed(tmp_path, ros_env):
    """A file-size limit (RLIMIT_FSIZE, the per-process form of a full disk) on the recorder: it stops with
    one line naming the bag and the error, exit status 2, and the bag stays readable up to its last chunk."""
    import resource

    from quadpend_msgs.msg import VehicleState
    from quadpend_sim.bag.reader import check_bag
    from quadpend_sim.ros.qos import STREAM_QOS

    limit_bytes = 3_000_000  # the 1 MiB chunks of about 2 s of states fit, the rest does not

    def limit_file_size() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    bag = tmp_path / "bag"
    cmd = [_exe("quadpend_sim", "recorder_node"), "--ros-args", "-p", f"output_dir:={bag}",
           "-p", "topics:=[state]", "-p", "flush_period_s:=0.2"]
    publisher_node = BackgroundNode("full_disk_publisher")
    try:
        publisher = publisher_node.node.create_publisher(VehicleState, "state", STREAM_QOS)
        with running(cmd, ros_env, preexec_fn=limit_file_size) as proc:
            wait_for(lambda: publisher.get_subscription_count() > 0, 30.0, what="the recorder to subscribe")
            msg = VehicleState()
            msg.header.frame_id = "x" * 200  # larger messages fill the limit sooner
            tick = 0
            while proc.poll() is None and tick < 200_000:
                msg.tick = tick
                try:
                    publisher.publish(msg)
                except RuntimeError:  # rclpy's RCLError "cannot publish data": the reliable writer waited on a
                    continue          # reader that stopped taking (the recorder failing, what is under test)
                tick += 1
            proc.wait(timeout=30)
            stderr = proc.stderr.read()
    finally:
        publisher_node.close()
    assert proc.returncode == 2, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("recorder_node:")]
    assert len(errors) == 1 and f"cannot write {bag}" in errors[0] and "File too large" in errors[0], stderr
    assert "Traceback" not in stderr
    report = check_bag(bag)
    assert not report.closed_cleanly
    assert report.counts["/state"] > 0


def test_an_unwritable_bag_directory_stops_the_run_with_one_line_before_tick_0(tmp_path, ros_env):
    """--record into a place nobody can write (the tests run as root, so chmod cannot forbid it; /proc can). The run
    directory of an earlier run (``--logs`` again) holds its recorder's marker: it must not pass for this one's."""
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "recorder.ready").write_text("ok\n")
    result = subprocess.run(["quadpend", "run", "--outer", "pd", "--record", "/proc/quadpend_bag",
                             "--logs", str(tmp_path / "logs")], env=ros_env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert lines == ["quadpend run: recorder_node exited with status 1 before it was ready: recorder_node: "
                     "/proc/quadpend_bag: cannot create the bag: [Errno 2] No such file or directory: "
                     "'/proc/quadpend_bag'"], result.stderr
    assert not list((tmp_path / "logs").glob("sim_node.log")), "no simulation may start without its recorder"


@pytest.mark.parametrize("interrupted", [False, True], ids=["run-complete", "sim-node-interrupted"])
def test_a_node_whose_close_raises_is_named_and_the_others_are_still_closed(ros_env, interrupted):
    """node_support.run_nodes: a ``close(executor)`` that raises at shutdown is one stderr line naming the node
    and exit status 1, and the next node's ``close`` still runs (a recorder's bag would still be closed). The 1
    stands also when the node that ends the run was interrupted (sim_node's 130 on Ctrl-C): a failure outranks
    the interruption."""
    script = textwrap.dedent(
        """
        import sys
        from rclpy.node import Node
        from rclpy.task import Future
        from quadpend_sim.ros.node_support import run_nodes

        class Ending(Node):
            def __init__(self, name, fails, exit_code=0):
                super().__init__(name)
                self.fails = fails
                self.exit_code = exit_code
                self.done_future = Future()
                self.create_timer(0.05, lambda: self.done_future.done() or self.done_future.set_result(True))

            def close(self, executor):
                if self.fails:
                    raise RuntimeError("boom")
                print(f"{self.get_name()} closed", flush=True)

        ending_code = int(sys.argv[1])
        sys.exit(run_nodes([("failing", lambda: Ending("failing_node", True)),
                            ("closing", lambda: Ending("closing_node", False, ending_code))]))
        """
    )
    done = subprocess.run([sys.executable, "-c", script, "130" if interrupted else "0"], env=ros_env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1, done.stderr
    assert "failing_node: close failed: RuntimeError: boom" in done.stderr.splitlines(), done.stderr
    assert "closing_node closed" in done.stdout, done.stdout
    assert "Traceback" not in done.stderr, done.stderr


def test_a_failed_node_outranks_an_interrupted_one_in_the_exit_status(ros_env):
    """node_support.run_nodes: the composed graph's status is the failure (a recorder's 2) rather than the
    interruption of sim_node (130, built last), and 130 when nothing failed."""
    script = textwrap.dedent(
        """
        import sys
        from rclpy.node import Node
        from rclpy.task import Future
        from quadpend_sim.ros.node_support import run_nodes

        class Ending(Node):
            def __init__(self, name, exit_code):
                super().__init__(name)
                self.exit_code = exit_code
                self.done_future = Future()
                self.create_timer(0.05, lambda: self.done_future.done() or self.done_future.set_result(True))

        sys.exit(run_nodes([("recorder", lambda: Ending("recorder_node", int(sys.argv[1]))),
                            ("sim", lambda: Ending("sim_node", 130))]))
        """
    )
    statuses = [subprocess.run([sys.executable, "-c", script, code], env=ros_env, capture_output=True, text=True,
                               timeout=60).returncode for code in ("2", "0")]
    assert statuses == [2, 130]


@pytest.mark.parametrize("clock", ["timer", "deadline"])
def test_a_composed_run_ended_by_another_node_stops_sim_node_with_that_reason(ros_env, clock):
    """node_support.run_nodes: when another node ends the run (a recorder's write error: its done_future, exit 2),
    sim_node is stopped as on a signal and ends its run before the nodes are destroyed: no tick thread left on
    destroyed publishers, its summary names the cause, and the status is the failure."""
    script = textwrap.dedent(
        """
        import sys
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rclpy.task import Future
        from quadpend_sim.nodes.sim_node import SimNode
        from quadpend_sim.ros.node_support import run_nodes

        class Failing(Node):
            def __init__(self):
                super().__init__("recorder_node")
                self.exit_code = 0
                self.done_future = Future()
                self.create_timer(1.0, self.fail)

            def fail(self):
                self.exit_code = 2
                self.done_future.done() or self.done_future.set_result(2)

        built = []

        def sim():
            built.append(SimNode(parameter_overrides=[
                Parameter("clock_mode", value="realtime"), Parameter("realtime_clock", value=sys.argv[1]),
                Parameter("start_gate", value=["state:publishers:1"]), Parameter("duration_s", value=20.0)]))
            return built[0]

        code = run_nodes([("recorder_node", Failing), ("sim_node", sim)])
        node = built[0]
        alive = node.clock is not None and node.clock._thread.is_alive()
        print("done", node.done, "code", node.exit_code, "thread", alive)
        sys.exit(code)
        """
    )
    done = subprocess.run([sys.executable, "-c", script, clock], env=ros_env, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2, done.stderr
    assert "done True code 130 thread False" in done.stdout, (done.stdout, done.stderr)
    assert "stopped before the end: another node of the run ended it: tick " in done.stderr, done.stderr
    assert "Traceback" not in done.stderr and "by a signal" not in done.stderr, done.stderr


def test_an_exception_on_sim_node_s_deadline_thread_ends_the_run_with_status_1(ros_env):
    """The deadline clock's thread would die alone and leave the node waiting for ever; the run ends instead, with
    the traceback in the log and the reason in the summary."""
    script = textwrap.dedent(
        """
        import sys
        from rclpy.parameter import Parameter
        from quadpend_sim.nodes.sim_node import SimNode
        from quadpend_sim.ros.node_support import run_nodes

        def sim():
            node = SimNode(parameter_overrides=[
                Parameter("clock_mode", value="realtime"), Parameter("realtime_clock", value="deadline"),
                Parameter("start_gate", value=["state:publishers:1"]), Parameter("duration_s", value=20.0)])
            advance = node.core.advance

            def failing_advance(command):
                if node.core.tick == 20:
                    raise RuntimeError("boom in the plant")
                return advance(command)

            node.core.advance = failing_advance
            return node

        sys.exit(run_nodes([("sim_node", sim)]))
        """
    )
    done = subprocess.run([sys.executable, "-c", script], env=ros_env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1, done.stderr
    assert "RuntimeError: boom in the plant" in done.stderr
    assert "tick thread failed: RuntimeError: boom in the plant: tick 20, " in done.stderr, done.stderr


def test_nodes_on_their_own_executor_thread_spin_apart_and_a_callback_error_there_ends_the_run(ros_env):
    """node_support.run_nodes(control_path=...): the named nodes' callbacks run on a second thread, the others on
    the main one; an exception in a callback on that thread ends the run as it would on the main thread (exit 1,
    its traceback), and every node is still closed."""
    script = textwrap.dedent(
        """
        import sys, threading
        from rclpy.node import Node
        from quadpend_sim.ros.node_support import run_nodes

        class Ticking(Node):
            def __init__(self, name, ticks_until_failure):
                super().__init__(name)
                self.threads, self.ticks_until_failure = set(), ticks_until_failure
                self.create_timer(0.01, self.tick)

            def tick(self):
                self.threads.add(threading.current_thread().name)
                if self.ticks_until_failure is not None:
                    self.ticks_until_failure -= 1
                    if self.ticks_until_failure == 0:
                        raise RuntimeError("tick failed")

            def close(self, executor):
                print(f"{self.get_name()} closed, ran on {sorted(self.threads)}", flush=True)

        sys.exit(run_nodes([("main", lambda: Ticking("main_node", None)),
                            ("apart", lambda: Ticking("apart_node", 20))], control_path=["apart"]))
        """
    )
    done = subprocess.run([sys.executable, "-c", script], env=ros_env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1, done.stderr
    assert done.stderr.strip().splitlines()[-1] == "RuntimeError: tick failed", done.stderr
    assert "main_node closed, ran on ['MainThread']" in done.stdout, done.stdout
    assert "apart_node closed, ran on ['control-path']" in done.stdout, done.stdout


def test_every_node_loads_the_shipped_dds_profile_unless_the_user_chose_one(tmp_path, monkeypatch):
    """node_support.use_quadpend_dds_profile: config/fastdds.xml (the writers' 100 ms heartbeat) for Fast DDS,
    and nothing when FASTDDS_DEFAULT_PROFILES_FILE (or its older FASTRTPS_ spelling) is set, when Fast DDS's own
    ./DEFAULT_FASTDDS_PROFILES.xml exists, or under another RMW."""
    import xml.etree.ElementTree as ElementTree

    from quadpend_sim.ros.node_support import use_quadpend_dds_profile

    for name in ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.chdir(tmp_path)
    use_quadpend_dds_profile()
    profile = os.environ["FASTDDS_DEFAULT_PROFILES_FILE"]
    assert profile == str(config.default_config_path().parent / "fastdds.xml")
    period = ElementTree.parse(profile).find(".//{http://www.eprosima.com}heartbeat_period")
    assert [child.text for child in period] == ["0", "100000000"]

    for chosen in ({"FASTDDS_DEFAULT_PROFILES_FILE": "mine.xml"}, {"FASTRTPS_DEFAULT_PROFILES_FILE": "mine.xml"},
                   {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}):
        monkeypatch.delenv("FASTDDS_DEFAULT_PROFILES_FILE", raising=False)
        for name, value in chosen.items():
            monkeypatch.setenv(name, value)
        use_quadpend_dds_profile()
        assert os.environ.get("FASTDDS_DEFAULT_PROFILES_FILE") == chosen.get("FASTDDS_DEFAULT_PROFILES_FILE"), chosen
        for name in chosen:
            monkeypatch.delenv(name)
    (tmp_path / "DEFAULT_FASTDDS_PROFILES.xml").write_text("<dds/>")
    monkeypatch.delenv("FASTDDS_DEFAULT_PROFILES_FILE", raising=False)
    use_quadpend_dds_profile()
    assert "FASTDDS_DEFAULT_PROFILES_FILE" not in os.environ


def test_a_listener_whose_callback_fails_says_so_when_it_is_closed(ros_domain):
    """An in-process listener (BackgroundNode) whose callback raises stops hearing anything: close() raises,
    naming the node and the error, so a test never mistakes a deaf listener for a silent graph."""
    from std_msgs.msg import String

    listener = BackgroundNode("failing_listener")
    heard: list[str] = []

    def fail_on_the_third(msg: String) -> None:
        heard.append(msg.data)
        if len(heard) == 3:
            raise ValueError(f"bad message {msg.data!r}")

    listener.node.create_subscription(String, "chatter", fail_on_the_third, 10)
    publisher = listener.node.create_publisher(String, "chatter", 10)
    try:
        wait_for(lambda: publisher.get_subscription_count() == 1, 10.0, what="the subscription's match")
        for k in range(5):
            publisher.publish(String(data=str(k)))
        wait_for(lambda: not listener.thread.is_alive(), 10.0, what="the spinning thread to stop")
    finally:
        with pytest.raises(RuntimeError, match=r"^failing_listener stopped spinning: ValueError: bad message '2'$"):
            listener.close()
    assert heard == ["0", "1", "2"]
    listener.close()  # once raised, a second close is quiet
