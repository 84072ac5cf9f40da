"""Single nodes as subprocesses (the trajectory service, sim_node rejecting bad commands), and node pieces in this
process (the measurement message, the viewer feeds, the flown path, the tick thread, the timer wrapper)."""

from __future__ import annotations

import itertools
import math
import re
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import installed_executable
from rosutil import call_service, running, wait_for

rclpy = pytest.importorskip("rclpy")

pytestmark = pytest.mark.ros
_exe = installed_executable


def test_trajectory_service_samples_the_parabola_and_rejects_nan(ros_env, context):
    from quadpend_msgs.srv import SampleTrajectory

    node = rclpy.create_node("service_test", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    client = node.create_client(SampleTrajectory, "sample_trajectory")
    with running([_exe("quadpend_sim", "trajectory_node")], ros_env):
        assert client.wait_for_service(timeout_sec=30.0)
        request = SampleTrajectory.Request(times_s=[0.0, 6.0, 12.0, 20.0])
        response = call_service(executor, lambda: client.call_async(request), "sample_trajectory")
        assert response.success
        for point in response.points:
            x, z = point.position.x, point.position.z
            assert z == pytest.approx(2 * x - 0.066 * x * x, abs=1e-12)
        apex = 2.0 / (2 * 0.066)
        assert response.points[0].position.x == 0.0
        assert response.points[2].position.x == pytest.approx(apex, abs=1e-9)  # the apex at 12 s
        assert response.points[3].position.x == pytest.approx(apex, abs=1e-9)  # hold until 32 s
        request = SampleTrajectory.Request(times_s=[1.0, math.nan])
        bad = call_service(executor, lambda: client.call_async(request), "sample_trajectory with a nan")
        assert not bad.success and bad.message == "times_s must be finite, got nan"
        # a request too big to answer without holding back the references: refused, and one at the limit answered
        request = SampleTrajectory.Request(times_s=[0.5] * 1001)
        big = call_service(executor, lambda: client.call_async(request), "sample_trajectory of 1001 times")
        assert not big.success and big.message == ("times_s may hold at most 1000 times per request, got 1001; "
                                                   "ask in several requests")
        request = SampleTrajectory.Request(times_s=[0.5] * 1000)
        full = call_service(executor, lambda: client.call_async(request), "sample_trajectory of 1000 times")
        assert full.success and len(full.points) == 1000 and full.points[-1].time_s == 0.5


def test_the_planned_path_is_stamped_in_the_streams_time_base(context):
    """Realtime (no sim time): the planned path is stamped at the tick it was planned in, tick 0 before any
    state, as the reference streams are (tick x tick_s), not at the wall clock's time."""
    from nav_msgs.msg import Path as PathMsg
    from rclpy.parameter import Parameter

    from quadpend_msgs.msg import VehicleState
    from quadpend_sim.nodes.trajectory_node import TrajectoryNode
    from quadpend_sim.ros.qos import LATCHED_QOS, STREAM_QOS

    node = TrajectoryNode(context=context)
    listener = rclpy.create_node("path_listener", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    for each in (node, listener):
        executor.add_node(each)
    paths = []
    listener.create_subscription(PathMsg, "planned_path", paths.append, LATCHED_QOS)
    try:
        wait_for(lambda: paths, 30.0, lambda: executor.spin_once(timeout_sec=0.05), "the planned path")
        assert (paths[0].header.stamp.sec, paths[0].header.stamp.nanosec) == (0, 0)
        state_pub = listener.create_publisher(VehicleState, "state", STREAM_QOS)
        wait_for(lambda: state_pub.get_subscription_count() > 0, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "trajectory_node's state subscription")
        state_pub.publish(VehicleState(tick=250))
        wait_for(lambda: node.current_tick == 250, 30.0, lambda: executor.spin_once(timeout_sec=0.05), "tick 250")
        # a parameter change plans the path again
        assert node.set_parameters([Parameter("planned_path_points", value=50)])[0].successful
        wait_for(lambda: len(paths) > 1, 30.0, lambda: executor.spin_once(timeout_sec=0.05), "the new path")
        assert len(paths[1].poses) == 50
        assert (paths[1].header.stamp.sec, paths[1].header.stamp.nanosec) == (2, 500_000_000)
    finally:
        executor.shutdown()
        node.destroy_node()
        listener.destroy_node()


def test_sim_node_rejects_nan_commands_and_keeps_integrating(ros_env, context):
    from quadpend_msgs.msg import ControlInputs, VehicleState
    from quadpend_sim.ros.qos import STREAM_QOS

    node = rclpy.create_node("sim_test", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    states: list[VehicleState] = []
    node.create_subscription(VehicleState, "state", states.append, STREAM_QOS)
    publisher = node.create_publisher(ControlInputs, "control_inputs", STREAM_QOS)
    cmd = [_exe("quadpend_sim", "sim_node"), "--ros-args", "-p", "clock_mode:=realtime", "-p", "duration_s:=3.0",
           "-p", "start_gate:=['control_inputs:publishers:1']"]  # this test is the only other node
    with running(cmd, ros_env) as proc:
        wait_for(lambda: publisher.get_subscription_count() > 0, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "sim_node to subscribe")
        hover = ControlInputs(thrust_n=15.696)
        for _ in range(20):
            publisher.publish(hover)
            executor.spin_once(timeout_sec=0.02)
        publisher.publish(ControlInputs(thrust_n=math.nan))
        wait_for(lambda: proc.poll() is not None, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "the 3 s realtime run to end")
        output = proc.stderr.read() + proc.stdout.read()
    assert proc.returncode == 0, output
    assert "control_inputs.thrust_n is nan; rejected" in output
    assert "1 rejected commands" in output
    assert states and all(math.isfinite(s.position.z) for s in states)
    # hover thrust holds the vehicle: it never fell more than a few millimetres
    assert min(s.position.z for s in states) > -0.05


def test_sim_node_s_status_carries_its_own_name_and_warns_while_it_flies_the_fail_safe(ros_env, context):
    """The running status on diagnostics is named as `ros2 node list` names the node (here renamed, as ros2 launch
    renames), and is a WARN while no valid command came for stale_command_ticks (the fail-safe flies), so that a
    monitor sees it; OK while commands come."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from quadpend_msgs.msg import ControlInputs
    from quadpend_sim.ros.qos import STREAM_QOS, VIS_QOS

    node = rclpy.create_node("sim_status_test", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    statuses: list = []
    node.create_subscription(DiagnosticArray, "diagnostics", lambda m: statuses.extend(m.status), VIS_QOS)
    publisher = node.create_publisher(ControlInputs, "control_inputs", STREAM_QOS)
    cmd = [_exe("quadpend_sim", "sim_node"), "--ros-args", "-r", "__node:=plant", "-p", "clock_mode:=realtime",
           "-p", "duration_s:=2.0", "-p", "stale_command_ticks:=5", "-p", "diagnostics_every_ticks:=10",
           "-p", "start_gate:=['control_inputs:publishers:1', 'diagnostics:subscribers:1']"]
    with running(cmd, ros_env) as proc:
        wait_for(lambda: publisher.get_subscription_count() > 0, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "sim_node to subscribe")
        # hover commands for the first half second (the ticks are read from the status), then silence
        started = None
        while proc.poll() is None and (started is None or started < 50):
            publisher.publish(ControlInputs(thrust_n=15.696))
            executor.spin_once(timeout_sec=0.005)
            ticks = [int(v.value) for st in statuses for v in st.values if v.key == "tick"]
            started = max(ticks) if ticks else None
        wait_for(lambda: proc.poll() is not None, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "the 2 s realtime run to end")
        output = proc.stderr.read() + proc.stdout.read()
    assert proc.returncode == 0, output
    running_statuses = [st for st in statuses if st.message.startswith("running")]
    assert running_statuses and {st.name for st in statuses} == {"plant"}, {st.name for st in statuses}
    levels = {(st.level, st.message.split(" (")[0].split(":")[0]) for st in running_statuses}
    assert (DiagnosticStatus.OK, "running") in levels, levels
    assert (DiagnosticStatus.WARN, "running on the fail-safe") in levels, levels
    warned = [st for st in running_statuses if st.level == DiagnosticStatus.WARN]
    assert all({v.key: v.value for v in st.values}["failsafe_active"] == "true" for st in warned)
    assert warned[-1].message.startswith("running on the fail-safe (hover thrust): no valid command since tick ")


def test_a_rejected_lockstep_command_before_the_start_gate_opens_moves_nothing(context):
    """A stray invalid command for tick 0 must not step the plant past the start gate: tick 1 would go out before
    tick 0, and the companions would read the gate's tick 0 as a new run."""
    from quadpend_sim.nodes.sim_node import SimNode
    from quadpend_sim.ros import wire

    node = SimNode(context=context)  # lockstep; nobody else on the graph, so the gate stays closed
    try:
        node.on_command(wire.encode_inputs([math.nan, 0.0, 0.0, 0.0], np.zeros(4), 0, 0, "base_link"))
        node.on_command(wire.encode_inputs([15.0, 0.0, 0.0, 0.0], np.zeros(4), 0, 0, "base_link"))
        assert (node.started, node.core.tick, node.published_states, node.commands.rejected) == (False, 0, 0, 1)
    finally:
        node.destroy_node()


@pytest.mark.parametrize("clock", ["timer", "deadline"])
def test_realtime_sim_node_reports_late_ticks_and_drift_and_keeps_a_bounded_flown_path(clock, ros_env, context):
    """Both realtime clocks count late ticks, worst lateness, drift, the period error of the tick starts and the
    latency from a state to the command answering it, in the diagnostics and the summary; the flown path holds
    at most flown_path_points poses however long the run, the newest last. The deadline clock
    asks for SCHED_FIFO and says in one line whether it got it."""
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Path

    from quadpend_sim.ros.qos import VIS_QOS

    node = rclpy.create_node("sim_realtime_test", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    diagnostics: list[dict] = []
    paths: list[Path] = []
    node.create_subscription(DiagnosticArray, "diagnostics",
                             lambda m: diagnostics.append({v.key: v.value for v in m.status[0].values}), VIS_QOS)
    node.create_subscription(Path, "flown_path", paths.append, VIS_QOS)
    # a stand-in controller: hover inputs answering every state's tick, so the node measures its latency
    from quadpend_msgs.msg import ControlInputs, VehicleState
    from quadpend_sim.ros import wire
    from quadpend_sim.ros.qos import STREAM_QOS

    answers = node.create_publisher(ControlInputs, "control_inputs", STREAM_QOS)

    def answer(data: bytes) -> None:
        tick = wire.read_tick(data)
        answers.publish(wire.encode_inputs([15.696, 0.0, 0.0, 0.0], [0.0] * 4, tick, tick * 10_000_000, "base_link"))

    node.create_subscription(VehicleState, "state", answer, STREAM_QOS, raw=True)
    cmd = [_exe("quadpend_sim", "sim_node"), "--ros-args", "-p", "clock_mode:=realtime", "-p", "duration_s:=2.0",
           "-p", f"realtime_clock:={clock}", "-p", f"realtime_fifo_priority:={1 if clock == 'deadline' else 0}",
           "-p", "visualization_every_ticks:=5", "-p", "flown_path_points:=7", "-p", "diagnostics_every_ticks:=40",
           "-p", "start_gate:=['diagnostics:subscribers:1', 'flown_path:subscribers:1']"]
    with running(cmd, ros_env) as proc:
        wait_for(lambda: proc.poll() is not None, 60.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "the 2 s realtime run to end")
        output = proc.stderr.read() + proc.stdout.read()
        wait_for(lambda: any(d.get("tick") == "200" for d in diagnostics) and paths, 10.0,
                 lambda: executor.spin_once(timeout_sec=0.05), "the last diagnostics")
    assert proc.returncode == 0, output
    assert "201 states published" in output  # every tick ran, late or not
    assert " late ticks (start > 5 ms after the deadline), worst lateness " in output, output
    final = [d for d in diagnostics if d.get("tick") == "200"][-1]
    assert {int(d["tick"]) for d in diagnostics} <= set(range(0, 201, 40))  # diagnostics_every_ticks
    # the accounting itself is unit-tested with injected overruns (test_deadline_clock.py); here: the node reports
    # one consistent account of its 201 ticks, in the diagnostics and the summary alike
    late_ticks, worst_s, drift_s = int(final["late_ticks"]), float(final["worst_lateness_s"]), float(final["drift_s"])
    assert 0 <= late_ticks <= 201
    if late_ticks > 0:
        assert worst_s > 0.5 * 0.01  # a late tick started more than half a period after its deadline
    if int(final["schedule_slips"]) == 0:
        assert drift_s <= worst_s + 1e-9  # without a slip the drift is the last tick's lateness
    reported = re.search(r"(\d+) late ticks \(start > 5 ms after the deadline\), worst lateness ([\d.]+) ms, tick "
                         r"period error p50 ([\d.]+) p99 ([\d.]+) worst ([\d.]+) ms, state -> command latency "
                         r"p50 ([\d.]+) p99 ([\d.]+) worst ([\d.]+) ms \((\d+) ticks answered\), drift "
                         r"(-?[\d.]+) ms behind the wall clock \((\d+) schedule slips\)", output)
    assert reported, output
    assert int(reported[1]) == late_ticks and int(reported[11]) == int(final["schedule_slips"])
    assert float(reported[2]) == pytest.approx(worst_s * 1e3, abs=0.006)
    assert float(reported[10]) == pytest.approx(drift_s * 1e3, abs=0.006)
    # the period error of the tick starts and the latency from a state to its tick's first command, the same in
    # the summary and the last diagnostics; 200 periods, and a command answered most of the 201 states
    keys = ("period_error_p50_s", "period_error_p99_s", "worst_period_error_s", "command_latency_p50_s",
            "command_latency_p99_s", "worst_command_latency_s")
    for index, key in enumerate(keys, start=3):
        assert float(reported[index]) == pytest.approx(float(final[key]) * 1e3, abs=0.006)
    for first in (3, 6):
        quantiles = [float(reported[i]) for i in range(first, first + 3)]
        assert quantiles == sorted(quantiles) and quantiles[-1] > 0  # p50 <= p99 <= worst
    assert int(reported[9]) == int(final["answered_ticks"]) and 100 <= int(reported[9]) <= 201
    # no tick starts before its deadline: the thread's, or rcl's for each of the timer's calls
    assert float(final["drift_s"]) >= 0.0
    if clock == "timer":
        # a period rcl skipped (a loaded machine) is a slip, and the drift holds it
        assert " schedule slips), rclpy timer" in output and final["scheduling"] == "rclpy timer"
        assert float(final["drift_s"]) >= 0.01 * int(final["schedule_slips"]) - 1e-9
    else:
        notice = [line for line in output.splitlines() if "tick thread: " in line]
        assert len(notice) == 1, output
        granted = notice[0].endswith("tick thread: SCHED_FIFO 1")
        assert granted or ("SCHED_FIFO priority 1 refused" in notice[0] and "CAP_SYS_NICE" in notice[0]), notice
        assert final["scheduling"] == ("SCHED_FIFO 1" if granted else notice[0].split("tick thread: ")[1])
    assert max(len(p.poses) for p in paths) == 7
    last = paths[-1].poses
    stamps = [p.header.stamp.sec + p.header.stamp.nanosec * 1e-9 for p in last]
    assert stamps == sorted(stamps) and abs(stamps[-1] - 2.0) < 1e-9  # the trail ends at the last tick
    assert all(abs(b - a - 0.05) < 1e-9 for a, b in itertools.pairwise(stamps))


@pytest.mark.parametrize("noisy", [False, True])
def test_the_measurement_reuses_the_state_message_when_noise_is_off(noisy, context, monkeypatch):
    """One serialization per tick without noise (the same bytes on `state` and `measurement`), two with it;
    the bytes are the VehicleState of the tick."""
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message

    from quadpend_msgs.msg import VehicleState
    from quadpend_sim.nodes import sim_node
    from quadpend_sim.ros import wire

    overrides = [Parameter("noise.position_std_m", value=0.01)] if noisy else []
    node = sim_node.SimNode(context=context, parameter_overrides=overrides)
    published: dict[str, list] = {"state": [], "measurement": []}
    encodings = []
    monkeypatch.setattr(node.state_pub, "publish", published["state"].append)
    monkeypatch.setattr(node.measurement_pub, "publish", published["measurement"].append)
    original = wire.encode_state
    monkeypatch.setattr(sim_node.wire, "encode_state", lambda *a, **k: encodings.append(1) or original(*a, **k))
    try:
        initial = node.core.outputs().state.copy()
        node.publish_tick()
    finally:
        node.destroy_node()
    state, measurement = (deserialize_message(published[t][0], VehicleState) for t in ("state", "measurement"))
    assert len(encodings) == (2 if noisy else 1)
    assert (published["measurement"][0] is published["state"][0]) is not noisy
    assert state.tick == 0 and state.header.frame_id == "world"
    assert (state.position.x, state.position.z, state.pendulum_angles[0]) == (initial[0], initial[2], initial[6])
    assert (measurement.position.x != state.position.x) is noisy


@pytest.mark.parametrize("rate_hz", [0.0, 1.0])
def test_the_viewer_feeds_carry_the_tick_s_own_bytes_at_their_rate_and_the_run_s_last(rate_hz, context, monkeypatch):
    """sim_node's viewer/state and the outer loop's viewer/attitude_setpoint are the very bytes of state and
    attitude_setpoint: every tick with viewer_feed_rate_hz 0; at 1 Hz, of ticks that come within a second, the
    first, and the run's last: the outer loop's final tick, and the state held back when sim_node ends early."""
    from rclpy.parameter import Parameter

    from quadpend_control.nodes.pd_position_node import PdPositionNode
    from quadpend_sim.nodes.sim_node import SimNode

    overrides = [Parameter("viewer_feed_rate_hz", value=rate_hz), Parameter("duration_s", value=0.1)]  # 10 ticks
    sim = SimNode(context=context, parameter_overrides=overrides)
    outer = PdPositionNode(context=context, parameter_overrides=overrides)
    published: dict[str, list] = {"state": [], "viewer/state": [], "setpoint": [], "viewer/setpoint": []}
    for name, publisher in (("state", sim.state_pub), ("viewer/state", sim.viewer_feed.publisher),
                            ("setpoint", outer.setpoint_pub), ("viewer/setpoint", outer.viewer_feed.publisher)):
        monkeypatch.setattr(publisher, "publish", published[name].append)
    try:
        assert (sim.viewer_feed.publisher.topic_name, outer.viewer_feed.publisher.topic_name) == (
            "/viewer/state", "/viewer/attitude_setpoint")
        for tick in [*range(1, 6), 10]:  # the outer loop answers ticks 1-5 and the final tick 10
            if tick <= 5:
                sim.core.advance(sim.applied_command())
                sim.publish_tick()
            outer.process(tick, {"measurement": sim.core.outputs().state, "horizon": (0.1, np.zeros((11, 10)))})
        sim.finish(0, "stopped at tick 5")  # before the end of its run
    finally:
        sim.destroy_node()
        outer.destroy_node()
    assert len(published["state"]) == 5 and len(published["setpoint"]) == 6
    fed = {"state": [0, 4], "setpoint": [0, 5]} if rate_hz else {"state": range(5), "setpoint": range(6)}
    for topic, feed in (("state", "viewer/state"), ("setpoint", "viewer/setpoint")):
        expected = [published[topic][i] for i in fed[topic]]
        assert len(published[feed]) == len(expected)
        assert all(copy is data for copy, data in zip(published[feed], expected, strict=True)), topic


class _RecordingLock:
    """The node's lock, recording the trail's size at every acquire and release (in that order)."""

    def __init__(self, node) -> None:
        self.node, self.lock, self.events = node, node.lock, []

    def __enter__(self):
        self.lock.__enter__()
        self.events.append(("acquire", self.node.flown.maxlen))
        return self

    def __exit__(self, *exc):
        self.events.append(("release", self.node.flown.maxlen))
        return self.lock.__exit__(*exc)


def test_a_live_flown_path_points_change_rebuilds_the_trail_under_the_node_lock(context):
    """The deadline clock's thread appends to the trail under the lock; the executor's change must take it too."""
    from rclpy.parameter import Parameter

    from quadpend_sim.nodes import sim_node

    node = sim_node.SimNode(context=context, parameter_overrides=[Parameter("flown_path_points", value=5)])
    try:
        node.lock = _RecordingLock(node)
        result = node.set_parameters([Parameter("flown_path_points", value=3)])[0]
    finally:
        node.destroy_node()
    assert result.successful, result.reason
    assert node.flown.maxlen == 3
    assert ("acquire", 5) in node.lock.events
    held = node.lock.events[node.lock.events.index(("acquire", 5)) + 1]
    assert held == ("release", 3)  # the deque was replaced while the lock was held


def _warnings_of_a_second_simulator(context, namespaces: tuple[str, str], topic: str) -> list[str]:
    """The warnings of the second of two lockstep sim_nodes (in ``namespaces``) as its run starts, once both
    publish ``topic``."""
    from quadpend_sim.nodes import sim_node

    first, second = (sim_node.SimNode(context=context, namespace=namespace) for namespace in namespaces)
    warnings: list[str] = []
    try:
        second.get_logger = lambda: SimpleNamespace(warning=warnings.append, info=lambda *a, **k: None,
                                                    error=lambda *a, **k: None)
        second.gate_open = lambda: True
        wait_for(lambda: second.count_publishers(topic) == 2, 10.0, what=f"both publishers of {topic}")
        second.try_start()
        assert second.started
    finally:
        for node in (first, second):
            node.destroy_node()
    return warnings


def test_a_second_simulator_on_the_state_topic_is_named_when_the_run_starts(context):
    """Two runs in one ROS domain mix their states and commands (a second `quadpend run` made the first diverge and
    the second hang): sim_node says so in one warning at tick 0, naming the topic, and still flies."""
    clock = ("1 other publisher(s) on /clock: another lockstep simulator in this ROS domain? The use_sim_time "
             "nodes and the recorders of both runs follow both clocks (give each run its own ROS_DOMAIN_ID)")
    assert _warnings_of_a_second_simulator(context, ("", ""), "/state") == [
        "1 other publisher(s) on /state: another simulator in this ROS domain and namespace? Its states and these "
        "would mix (give each run its own ROS_DOMAIN_ID)", clock]


def test_a_second_lockstep_simulator_in_another_namespace_is_named_for_the_clock_they_share(context):
    """Namespaces keep the runs' topics apart, but /clock is global: a recorder of each run records both clocks."""
    warnings = _warnings_of_a_second_simulator(context, ("/uav1", "/uav2"), "/clock")
    assert len(warnings) == 1 and warnings[0].startswith("1 other publisher(s) on /clock: "), warnings


def test_finish_waits_for_the_tick_thread_only_after_releasing_the_lock(context):
    """A tick thread waiting for the lock would otherwise make the join run out its timeout (shutdown stalls)."""
    import threading

    from quadpend_sim.errors import EXIT_INTERRUPTED
    from quadpend_sim.nodes import sim_node

    node = sim_node.SimNode(context=context)
    lock_free_at_join: list[bool] = []

    def lock_free() -> bool:  # asked from another thread, as the tick thread would
        got: list[bool] = []

        def probe() -> None:
            got.append(node.lock.acquire(blocking=False))
            if got[0]:
                node.lock.release()

        thread = threading.Thread(target=probe)
        thread.start()
        thread.join()
        return got[0]

    class Clock:  # the DeadlineClock interface finish() uses
        requested = False

        def request_stop(self) -> None:
            self.requested = True

        def stop(self, timeout_s: float = 2.0) -> None:
            self.requested = True
            lock_free_at_join.append(lock_free())

    node.clock = Clock()
    try:
        node.finish(EXIT_INTERRUPTED, "stopped by a signal before the end")
    finally:
        node.destroy_node()
    assert node.clock.requested and node.done_future.done()
    assert lock_free_at_join == [True]


def test_a_node_stopped_before_the_end_of_its_run_says_where_it_stopped(capsys):
    """sim_node's own process and the composed container share one report (node_support.report_unfinished)."""
    import types

    from quadpend_sim.ros.node_support import report_unfinished

    report_unfinished([
        ("sim_node", types.SimpleNamespace(done=False, summary=lambda: "tick 200, 201 states published")),
        ("finished", types.SimpleNamespace(done=True, summary=lambda: "never printed")),
        ("mpc_node", types.SimpleNamespace()),  # no run of its own to report
    ])
    assert capsys.readouterr().err == "sim_node: stopped by a signal before the end: tick 200, 201 states published\n"


def test_a_timer_callback_answers_the_executor_s_signature_lookup_and_is_called(context, monkeypatch):
    """rclpy's executors look up a timer callback's signature on every call; ``timer_callback`` hands them one
    ready-made (no parameters: no TimerInfo is passed), and the timer calls the method it wraps."""
    import inspect

    import rclpy
    from rclpy.experimental import EventsExecutor  # what the nodes spin in (node_support.make_executor)

    from quadpend_sim.ros.node_support import timer_callback

    class Counter:
        def __init__(self) -> None:
            self.calls = 0

        def on_timer(self) -> None:
            self.calls += 1

    counter = Counter()
    wrapped = timer_callback(counter.on_timer)
    assert inspect.signature(wrapped) is wrapped.__signature__ and not inspect.signature(wrapped).parameters
    inspected = []
    real = inspect._signature_from_function
    monkeypatch.setattr(inspect, "_signature_from_function", lambda *a, **k: inspected.append(a) or real(*a, **k))
    node = rclpy.create_node("timer_callback_probe", context=context)
    executor = EventsExecutor(context=context)
    bare = Counter()  # the control: a bound method, whose signature the executor builds at each call
    try:
        timer = node.create_timer(0.01, wrapped)
        executor.add_node(node)
        wait_for(lambda: counter.calls >= 5, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "five calls of the timer")
        assert inspected == []  # the executor found the signature without building one
        node.destroy_timer(timer)
        node.create_timer(0.01, bare.on_timer)
        wait_for(lambda: bare.calls >= 2, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "two calls of the bare timer")
        assert inspected  # the lookup the wrapper saves
    finally:
        executor.shutdown()
        node.destroy_node()


def test_the_match_reports_slow_down_once_sim_node_s_report_says_the_run_started(ros_env, context):
    """Only sim_node's start gate reads the matched-endpoint reports, before tick 0: sim_node's report says
    ``run:started`` once its gate opens, and a reporter that reads it polls every RUNNING_POLL_PERIOD_S instead of
    every POLL_PERIOD_S. The reporter's own reader of the reports is not one of the node's counted endpoints."""
    from quadpend_msgs.msg import ControlInputs
    from quadpend_sim.ros.qos import STREAM_QOS
    from quadpend_sim.ros.readiness import (
        POLL_PERIOD_S,
        RUN_STARTED_KEY,
        RUNNING_POLL_PERIOD_S,
        MatchReporter,
        StartGate,
    )

    node = rclpy.create_node("reports_test", context=context)
    watcher = rclpy.create_node("reports_watcher", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(watcher)
    reporter = MatchReporter(node)
    gate = StartGate(watcher, [])  # reads every node's report
    assert reporter.poll_period_s == POLL_PERIOD_S and reporter._timer.timer_period_ns == int(POLL_PERIOD_S * 1e9)
    cmd = [_exe("quadpend_sim", "sim_node"), "--ros-args", "-p", "clock_mode:=realtime", "-p", "duration_s:=3.0",
           "-p", "start_gate:=['control_inputs:publishers:1']"]
    with running(cmd, ros_env) as proc:
        wait_for(lambda: "/sim_node" in gate._reports, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "sim_node's first report")
        for _ in range(20):  # its gate waits for a control_inputs publisher: no run yet
            executor.spin_once(timeout_sec=0.05)
        assert RUN_STARTED_KEY not in gate._reports["/sim_node"] and not reporter.running
        publisher = node.create_publisher(ControlInputs, "control_inputs", STREAM_QOS)  # the gate opens
        # (each reader gets the report in its own time)
        wait_for(lambda: reporter.running and RUN_STARTED_KEY in gate._reports["/sim_node"], 30.0,
                 lambda: executor.spin_once(timeout_sec=0.05), "sim_node's report that the run started")
        assert gate._reports["/sim_node"][RUN_STARTED_KEY] == 1
        assert reporter.poll_period_s == RUNNING_POLL_PERIOD_S
        assert reporter._timer.timer_period_ns == int(RUNNING_POLL_PERIOD_S * 1e9)
        # (the gate asked for a publisher only: sim_node's reader may match it after the start)
        wait_for(lambda: publisher.get_subscription_count() == 1, 30.0,
                 lambda: executor.spin_once(timeout_sec=0.05), "sim_node's reader of control_inputs")
        assert reporter.counts() == {"publisher:/control_inputs": 1}  # sim_node's reader; not the reports' reader
        wait_for(lambda: proc.poll() is not None, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "the 3 s realtime run to end")
        # sim_node left: the next one's gate must read fresh counts, so the reports are fast again
        wait_for(lambda: not reporter.running, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "the fast polls back once sim_node left")
        assert reporter._timer.timer_period_ns == int(POLL_PERIOD_S * 1e9)
    assert proc.returncode == 0, proc.stderr.read()


def test_a_restarted_sim_node_s_first_report_brings_the_fast_polls_back(context, monkeypatch):
    """A companion outlives sim_node (a restarted simulator starts a new run, docs/architecture.md): the new
    sim_node's first report has no ``run:started``, so its start gate gets the companions' reports at
    POLL_PERIOD_S again, and the first of them at once. So does a reporter that leaves (the old sim_node, even
    when another joined in the same event), until DEPARTURE_CHECK_S shows which marking nodes are still on the
    graph. A latched report under the reporter's own name (a killed predecessor's) is not read as a mark, and a
    ``timer=False`` reporter is polled only by its owner."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from quadpend_sim.ros import readiness
    from quadpend_sim.ros.readiness import POLL_PERIOD_S, RUN_STARTED_KEY, RUNNING_POLL_PERIOD_S, MatchReporter

    node = rclpy.create_node("restart_test", context=context)
    reporter = MatchReporter(node)
    polls = []
    reporter.poll = lambda: polls.append(True)

    def report(name: str, started: bool) -> DiagnosticArray:
        values = [KeyValue(key="publisher:/state", value="3")]
        values += [KeyValue(key=RUN_STARTED_KEY, value="1")] if started else []
        return DiagnosticArray(status=[DiagnosticStatus(name=name, values=values)])

    def period_s() -> float:
        return reporter._timer.timer_period_ns * 1e-9

    reporter._on_report(report("/trajectory_node", False))
    assert not reporter.running and period_s() == pytest.approx(POLL_PERIOD_S)
    reporter._on_report(report("/sim_node", True))
    assert reporter.running and period_s() == pytest.approx(RUNNING_POLL_PERIOD_S)
    reporter._on_report(report("/trajectory_node", False))  # another node's report changes nothing
    assert reporter.running and not polls
    reporter._on_report(report("/sim_node", False))  # the restarted sim_node, waiting at its gate
    assert not reporter.running and period_s() == pytest.approx(POLL_PERIOD_S) and polls == [True]
    reporter._on_report(report("/restart_test", True))  # its own name: a predecessor's latched report
    assert not reporter.running

    reporter._on_report(report("/sim_node", True))
    reporter._on_reporters_matched(SimpleNamespace(current_count_change=1, total_count_change=1))  # a join
    assert reporter.running
    # a departure and an arrival in one event: the net current change is 0
    reporter._on_reporters_matched(SimpleNamespace(current_count_change=0, total_count_change=1))
    assert not reporter.running and period_s() == pytest.approx(POLL_PERIOD_S) and polls == [True, True]
    on_graph: list[str] = []
    monkeypatch.setattr(node, "get_publishers_info_by_topic", lambda topic: [
        SimpleNamespace(node_name=name, node_namespace="/") for name in on_graph])
    reporter._check_departure()  # too soon: still waiting
    assert not reporter.running
    reporter._departure_s -= readiness.DEPARTURE_CHECK_S
    on_graph.append("sim_node")  # the one that marked the run is still there (another node left)
    reporter._check_departure()
    assert reporter.running and period_s() == pytest.approx(RUNNING_POLL_PERIOD_S)
    reporter._on_reporters_matched(SimpleNamespace(current_count_change=-1, total_count_change=0))
    reporter._departure_s -= readiness.DEPARTURE_CHECK_S
    on_graph.clear()  # now it left
    reporter._check_departure()
    assert not reporter.running and period_s() == pytest.approx(POLL_PERIOD_S)

    owned = MatchReporter(rclpy.create_node("restart_test_owned", context=context), timer=False)
    owned.poll = lambda: polls.append("owned")
    owned._on_report(report("/sim_node", True))
    owned._on_report(report("/sim_node", False))
    assert not owned.running and "owned" not in polls  # its owner's thread polls it, at its period
    node.destroy_node()


def test_a_reporter_that_leaves_while_the_clock_thread_polls_is_checked_later(context):
    """The bridge polls its MatchReporter from its own clock thread while the executor runs the reporter's
    callbacks: a departure reported between the poll's check and its reset was lost (the node then kept the slow
    polls with a departed simulator's mark). The reporter's lock makes the callback wait for the poll."""
    import threading
    import time

    from quadpend_sim.ros.readiness import MatchReporter

    node = rclpy.create_node("reporter_test", context=context)
    try:
        reporter = MatchReporter(node, timer=False)
        reporter._started_by = {"/sim_node"}
        reporter._departure_s = time.monotonic() - 60.0  # an earlier departure, due for its check
        left = SimpleNamespace(total_count_change=1, current_count_change=0)
        callbacks: list[threading.Thread] = []

        def endpoints_during_the_check(topic):  # the executor's callback comes in the middle of the check
            callbacks.append(threading.Thread(target=reporter._on_reporters_matched, args=(left,)))
            callbacks[0].start()
            callbacks[0].join(0.2)
            return [SimpleNamespace(node_name="sim_node", node_namespace="/")]  # still on the graph

        node.get_publishers_info_by_topic = endpoints_during_the_check
        reporter.poll()
        callbacks[0].join(5.0)
        assert reporter._departure_s is not None, "the second departure was lost"
    finally:
        node.destroy_node()
