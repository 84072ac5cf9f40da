"""The live view (foxglove_bridge_node, quadpend run --foxglove), the shipped Foxglove layout, and bags that
viewers read (every channel valid for the mcap library, log time = stamp in lockstep)."""

from __future__ import annotations

import json
import math
import os
import socket
import struct
import subprocess
import time

import numpy as np
import pytest
from conftest import REPO_ROOT, allocate_domain_id, paper_section
from rosutil import stop, wait_for

foxglove = pytest.importorskip("foxglove")
from quadpend_sim.viewer import foxglove_scene as fs  # noqa: E402

LAYOUT = REPO_ROOT / "config" / "foxglove" / "quadpend.json"
#: foxglove-sdk 0.30's server accepts only foxglove.sdk.v1 (a client offering only foxglove.websocket.v1 gets
#: HTTP 400 "Missing expected sec-websocket-protocol header"); the framing of both is the same.
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
RUN_TIMEOUT_S = 170  # below pytest's 180 s timeout, so this one fires first


def test_a_feed_rate_passes_every_other_tick_of_a_jittered_100_hz_stream_at_50_hz():
    from quadpend_sim.viewer.feed import FeedRate

    rate = FeedRate(50.0)
    jitter = np.random.default_rng(3).uniform(-0.002, 0.002, 1000)
    passed = [k for k, now in enumerate(np.arange(1000) * 0.01 + jitter) if rate.due(now)]
    assert passed == list(range(0, 1000, 2))


def test_a_feed_rate_holds_its_rate_on_a_fast_stream_and_bursts_no_catch_up_after_a_stall():
    """A lockstep graph's 0.7 ms ticks pass at 50 Hz (no two within 15 ms, none more than 20.7 ms apart), and
    after a 1 s stall the first tick passes, then the schedule restarts from it."""
    from quadpend_sim.viewer.feed import FeedRate

    rate = FeedRate(50.0)
    times = np.concatenate([np.arange(0.0, 2.0, 0.0007), 3.0 + np.arange(0.0, 0.1, 0.0007)])
    passed = np.array([now for now in times if rate.due(now)])
    gaps = np.diff(passed)
    assert 0.015 <= gaps.min() and np.sum(passed < 2.0) == 101  # 0 s, then from 15 ms every 20 ms
    assert passed[passed >= 3.0][0] == 3.0 and gaps[passed[1:] > 2.9].max() == pytest.approx(1.0, abs=0.03)
    assert gaps[passed[1:] > 3.0].min() >= 0.015 and gaps[gaps < 0.5].max() <= 0.0207 + 1e-12


def test_a_feed_rate_of_zero_passes_every_call_and_a_bad_rate_is_named():
    from quadpend_sim.viewer.feed import FeedRate

    rate = FeedRate(0.0)
    assert all(rate.due(now) for now in (0.0, 0.0, 1e-9, 5.0))
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match=f"^viewer feed rate must be >= 0 Hz, got {bad}$"):
            FeedRate(bad)


def _settings(**changes) -> fs.BridgeSettings:
    values = dict(host="127.0.0.1", port=0, scene_every_ticks=5, paths_every_scenes=1, plot_every_ticks=1,
                  sample_rate_hz=50.0, send_period_s=0.05,
                  trail_max_points=3, thrust_arrow_m_per_n=0.05, body_size_m=0.5, ready_file="")
    values.update(changes)
    return fs.BridgeSettings(**values)


def _sample(tick=7, attitude=(0.1, -0.2, 0.3), thrust=16.0) -> fs.VehicleSample:
    return fs.VehicleSample(tick=tick, stamp_ns=tick * 10_000_000, position_m=(1.0, 0.5, 2.0), attitude_rad=attitude,
                            pendulum_rad=(0.05, -0.1), mass1_m=(1.1, 0.5, 1.5), mass2_m=(1.2, 0.5, 1.0),
                            thrust_n=thrust, link1_force_on_quadrotor_n=(0.4, 0.0, -5.9))


def _rotate(q, v):
    """v rotated by the unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    u = np.array([x, y, z])
    return 2 * (u @ v) * u + (w * w - u @ u) * v + 2 * w * np.cross(u, v)


def _protobuf_class(schema_name: str, schema_data: bytes):
    """The protobuf message class of a Foxglove channel's schema (a FileDescriptorSet)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(schema_data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


# --------------------------------------------------------------------------------------- pure scene


def test_frame_is_the_world_frame_of_the_messages():
    from quadpend_sim.ros import adapters

    assert fs.FIXED_FRAME == adapters.WORLD_FRAME


@pytest.mark.parametrize("attitude", [(0.0, 0.0, 0.0), (0.1, -0.2, 0.3), (-0.4, 0.7, -1.2)])
def test_quaternion_and_thrust_direction_agree(attitude):
    q = fs.quaternion_zyx(*attitude)
    assert math.isclose(sum(c * c for c in q), 1.0, rel_tol=1e-12)
    np.testing.assert_allclose(_rotate(q, np.array([0.0, 0.0, 1.0])), fs.thrust_direction(*attitude), atol=1e-12)


def test_scene_holds_every_body_in_the_fixed_frame():
    builder = fs.SceneBuilder(_settings())
    builder.set_planned_path(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 1.9], [2.0, 0.0, 3.7]]))
    for tick in range(5):
        builder.extend_trails(_sample(tick))
    scene = builder.scene(_sample(4))
    cls = _protobuf_class("foxglove.SceneUpdate", fs.SceneUpdate.get_schema().data)
    decoded = cls.FromString(scene.encode())
    entities = {e.id: e for e in decoded.entities}
    assert set(entities) == {"quadrotor", "thrust", "pendulum", "flown_path", "m2_path", "planned_path"}
    assert {e.frame_id for e in decoded.entities} == {fs.FIXED_FRAME}
    assert entities["quadrotor"].timestamp.nanos == 40_000_000
    assert builder.scene(_sample(4)).encode() == scene.encode()  # building a scene leaves the trails alone
    body = entities["quadrotor"].cubes[0].pose
    o = body.orientation
    np.testing.assert_allclose([o.x, o.y, o.z, o.w], fs.quaternion_zyx(0.1, -0.2, 0.3))
    assert (body.position.x, body.position.y, body.position.z) == (1.0, 0.5, 2.0)
    arrow = entities["thrust"].arrows[0]
    a = arrow.pose.orientation
    np.testing.assert_allclose(_rotate((a.x, a.y, a.z, a.w), np.array([1.0, 0.0, 0.0])),
                               fs.thrust_direction(0.1, -0.2, 0.3), atol=1e-12)
    assert math.isclose(arrow.shaft_length + arrow.head_length, 16.0 * 0.05)
    links = entities["pendulum"].lines[0].points
    assert [(p.x, p.z) for p in links] == [(1.0, 2.0), (1.1, 1.5), (1.2, 1.0)]
    assert len(entities["pendulum"].spheres) == 2
    assert len(entities["flown_path"].lines[0].points) == 3  # trail_max_points
    assert len(entities["planned_path"].lines[0].points) == 3
    moving = cls.FromString(builder.scene(_sample(4), with_paths=False).encode())  # the viewer keeps them
    assert [e.id for e in moving.entities] == ["quadrotor", "thrust", "pendulum"]
    assert moving.entities[0].cubes[0] == entities["quadrotor"].cubes[0]


def test_thrust_arrow_along_minus_x_and_zero_thrust():
    builder = fs.SceneBuilder(_settings())
    decoded = _protobuf_class("foxglove.SceneUpdate", fs.SceneUpdate.get_schema().data).FromString(
        builder.scene(_sample(attitude=(0.0, -math.pi / 2, 0.0), thrust=-1.0)).encode())
    arrow = next(e for e in decoded.entities if e.id == "thrust").arrows[0]
    a = arrow.pose.orientation
    np.testing.assert_allclose(_rotate((a.x, a.y, a.z, a.w), np.array([1.0, 0.0, 0.0])), [-1.0, 0.0, 0.0],
                               atol=1e-12)
    assert arrow.shaft_length == 0.0


def test_plot_sample_values():
    sample = fs.plot_sample(_sample())
    assert set(sample) == set(fs.PLOT_SCHEMA["properties"])
    assert sample["theta2_rad"] == -0.1 and sample["pitch_rad"] == -0.2 and sample["thrust_n"] == 16.0
    assert (sample["t1x_n"], sample["t1z_n"]) == (-0.4, 5.9)  # force on m1 = -(force on the quadrotor)
    assert set(fs.mpc_sample(3, 30_000_000, 2e-4, 5e-4, 12)) == set(fs.MPC_SCHEMA["properties"])


@pytest.mark.parametrize("change, text", [
    ({"port": 70000}, "got 70000"), ({"port": -1}, "got -1"), ({"port": True}, "got True"),
    ({"scene_every_ticks": 0}, "scene_every_ticks"), ({"thrust_arrow_m_per_n": math.nan}, "thrust_arrow"),
    ({"host": ""}, "host"), ({"plot_every_ticks": 0}, "plot_every_ticks"),
    ({"paths_every_scenes": 0}, "paths_every"),
    ({"send_period_s": 0.0}, "send_period_s"),
    ({"sample_rate_hz": -1.0}, "sample_rate_hz"), ({"sample_rate_hz": math.inf}, "sample_rate_hz"),
    ({"send_period_s": 1.5}, "got 1.5"),
])
def test_bad_bridge_settings_are_named(change, text):
    from quadpend_sim.errors import ConfigError

    with pytest.raises(ConfigError, match=text):
        _settings(**change)


# ------------------------------------------------------------------------------ bridge node, in process


def _state_cdr(tick: int) -> bytes:
    """A VehicleState's bytes as sim_node publishes them (ros/wire.py: the same bytes for the same tick; rclpy's
    serializer leaves the padding bytes unset, so two of its serializations may differ)."""
    from quadpend_sim.ros import wire

    state = np.zeros(16)
    state[0], state[6], state[7] = 0.1 * tick, 0.01 * tick, -0.02 * tick
    zeros = np.zeros(3)
    return wire.encode_state(state, tick, tick * 10_000_000, mass1_position=zeros, mass2_position=zeros,
                             link1_force_on_quadrotor=zeros, link2_force_on_mass2=zeros, tension1_n=0.0,
                             tension2_n=0.0, applied_inputs=np.zeros(4), rotor_speeds_sq=np.zeros(4),
                             thrust_saturated=False, frame_id=fs.FIXED_FRAME)


def test_a_new_run_starts_its_own_trails(context):
    """States whose tick goes back (sim_node restarted, a looping replay): the trails drawn are the new run's only."""
    from rclpy.parameter import Parameter

    from quadpend_sim.nodes.foxglove_bridge_node import FoxgloveBridgeNode

    node = FoxgloveBridgeNode(context=context, parameter_overrides=[
        Parameter("port", value=0), Parameter("sample_rate_hz", value=0.0), Parameter("scene_every_ticks", value=4)])
    try:
        for tick in [*range(10), *range(6)]:
            node.on_state(_state_cdr(tick))
        assert len(node.builder.flown) == len(node.builder.m2_trail) == 2  # ticks 0 and 4 of the second run
    finally:
        node.destroy_node()


def test_bridge_sends_nothing_unwatched_and_decimates_plots_and_scenes(context, tmp_path):
    """No sink on a channel: nothing is queued for it (the trail still grows on scene ticks), and the topics
    shown only on such channels (mpc/diagnostics, attitude_setpoint) are not subscribed. With a sink (an
    MCAP writer on the bridge's Foxglove context stands in for a subscribed client): those topics are
    subscribed at the next send period, and every state forwarded as
    received, a plot sample every plot_every_ticks states and a scene every scene_every_ticks (with the paths
    every paths_every_scenes scenes), each at its stamp, all queued until the outbox is flushed. (A callback per
    message: sample_rate_hz 0.)"""
    from mcap.reader import make_reader
    from rclpy.parameter import Parameter

    from quadpend_sim.nodes.foxglove_bridge_node import FoxgloveBridgeNode

    node = FoxgloveBridgeNode(context=context, parameter_overrides=[
        Parameter("port", value=0), Parameter("plot_every_ticks", value=3), Parameter("sample_rate_hz", value=0.0),
        Parameter("scene_every_ticks", value=4), Parameter("paths_every_scenes", value=2)])
    try:
        on_demand = {node.resolve_topic_name(t) for t in ("mpc/diagnostics", "viewer/attitude_setpoint")}

        def subscribed() -> set[str]:
            return {topic for topic, _types in node.get_subscriber_names_and_types_by_node(node.get_name(),
                                                                                            node.get_namespace())}

        for tick in range(6):
            node.on_state(_state_cdr(tick))
        node.on_send_period()
        assert node.outbox.pending == []
        assert len(node.builder.flown) == 2  # scene ticks 0 and 4
        assert not subscribed() & on_demand and node.resolve_topic_name("viewer/state") in subscribed()
        path = tmp_path / "sink.mcap"
        sink = foxglove.open_mcap(path, context=node.context_fg)
        node.on_send_period()
        assert subscribed() >= on_demand
        for tick in range(6, 20):
            node.on_state(_state_cdr(tick))
        queued = len(node.outbox.pending)
        assert node.outbox.flush() == queued and node.outbox.pending == []
        sink.close()
        node.on_send_period()
        assert not subscribed() & on_demand
    finally:
        node.destroy_node()
    logged: dict[str, list] = {}
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            logged.setdefault(channel.topic, []).append((message.log_time, message.data))
    stamp = 10_000_000
    assert logged["/state"] == [(tick * stamp, _state_cdr(tick)) for tick in range(6, 20)]
    plots = [(log_time, json.loads(data)) for log_time, data in logged[fs.PLOT_TOPIC]]
    assert [(log_time, sample["tick"], sample["theta2_rad"]) for log_time, sample in plots] == [
        (tick * stamp, tick, -0.02 * tick) for tick in (6, 9, 12, 15, 18)]
    assert [log_time for log_time, _ in logged[fs.SCENE_TOPIC]] == [tick * stamp for tick in (8, 12, 16)]
    scene_cls = _protobuf_class("foxglove.SceneUpdate", fs.SceneUpdate.get_schema().data)
    # scenes 2, 3, 4 of the run (ticks 8, 12, 16): the paths go with 2 and 4; the trail holds ticks 0-16
    scenes = [{e.id: e for e in scene_cls.FromString(data).entities} for _, data in logged[fs.SCENE_TOPIC]]
    assert ["flown_path" in entities for entities in scenes] == [True, False, True]
    trail = scenes[2]["flown_path"].lines[0].points
    assert [p.x for p in trail] == pytest.approx([0.0, 0.4, 0.8, 1.2, 1.6])
    assert queued == 14 + 5 + 3


def test_the_bridge_reads_the_states_and_solves_it_shows_without_decoding_them(context, tmp_path, monkeypatch):
    """A scene, a plot sample and an MPC sample come from the fields read where they lie in the bytes
    (``wire.read_state_values``, ``wire.read_mpc_timing``): neither rclpy's deserializer nor rosbags' decodes a
    message, and the values are the message's."""
    from mcap.reader import make_reader
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message, serialize_message
    from rosutil import forbid_rclpy_deserializer

    from quadpend_msgs.msg import MpcDiagnostics, VehicleState
    from quadpend_sim.nodes.foxglove_bridge_node import FoxgloveBridgeNode, vehicle_sample
    from quadpend_sim.ros import adapters as ra
    from quadpend_sim.ros import wire

    # every field a value of its own, so that a field read from the wrong place shows
    values = np.arange(1.0, 39.0) / 8.0
    distinct = wire.encode_state(
        values[:16][wire.STATE_FROM_WIRE], 12, 120_000_000, mass1_position=values[16:19],
        mass2_position=values[19:22], link1_force_on_quadrotor=values[22:25], link2_force_on_mass2=values[25:28],
        tension1_n=values[28], tension2_n=values[29], applied_inputs=values[30:34], rotor_speeds_sq=values[34:38],
        thrust_saturated=False, frame_id=fs.FIXED_FRAME)
    msg = deserialize_message(distinct, VehicleState)

    def xyz(v) -> tuple:
        return (v.x, v.y, v.z)

    assert vehicle_sample(distinct) == fs.VehicleSample(
        tick=12, stamp_ns=120_000_000, position_m=xyz(msg.position), attitude_rad=xyz(msg.attitude),
        pendulum_rad=tuple(msg.pendulum_angles), mass1_m=xyz(msg.mass1_position), mass2_m=xyz(msg.mass2_position),
        thrust_n=msg.applied_inputs[0], link1_force_on_quadrotor_n=xyz(msg.link1_force_on_quadrotor))

    node = FoxgloveBridgeNode(context=context, parameter_overrides=[
        Parameter("port", value=0), Parameter("sample_rate_hz", value=0.0)])
    try:
        sink = foxglove.open_mcap(tmp_path / "sink.mcap", context=node.context_fg)
        forbid_rclpy_deserializer(monkeypatch)
        monkeypatch.setattr(node.typestore, "deserialize_cdr", lambda *args: pytest.fail("decoded by rosbags"))
        solve = MpcDiagnostics(tick=30, solve_time_s=0.002, step_time_s=0.004, iterations=27, solver_status="solved",
                               predicted_states=[0.0] * 88, planned_inputs=[0.0] * 30)
        solve.header.stamp = ra.tick_stamp(30, 10_000_000)
        node.on_state(_state_cdr(30))
        node.on_mpc(serialize_message(solve))
        node.outbox.flush()
        sink.close()
    finally:
        node.destroy_node()
    logged: dict[str, list] = {}
    with (tmp_path / "sink.mcap").open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            logged.setdefault(channel.topic, []).append((message.log_time, message.data))
    (plot_time, plot), = [(t, json.loads(data)) for t, data in logged[fs.PLOT_TOPIC]]
    assert plot_time == 300_000_000 and (plot["tick"], plot["x_m"], plot["theta1_rad"], plot["theta2_rad"]) == (
        30, 0.1 * 30, 0.01 * 30, -0.02 * 30)
    assert [t for t, _ in logged[fs.SCENE_TOPIC]] == [300_000_000]
    (mpc_time, mpc), = [(t, json.loads(data)) for t, data in logged[fs.MPC_TOPIC]]
    assert mpc_time == 300_000_000 and mpc == {"tick": 30, "time_s": 300_000_000 * 1e-9, "solve_time_ms": 2.0,
                                               "step_time_ms": 4.0, "iterations": 27}


def test_a_sampling_bridge_takes_only_the_newest_state_and_decimates_the_sampled_ticks(context, tmp_path):
    """sample_rate_hz > 0: the state reader keeps the newest message only, and each sample period hands that one
    (if a new one came) to on_state, whose scene slots count the sampled ticks. The MPC diagnostics reader is
    taken at the same periods, each message in order."""
    import rclpy
    from rclpy.parameter import Parameter

    from quadpend_msgs.msg import MpcDiagnostics, VehicleState
    from quadpend_sim.nodes.foxglove_bridge_node import FoxgloveBridgeNode
    from quadpend_sim.ros.qos import STREAM_QOS

    node = FoxgloveBridgeNode(context=context, parameter_overrides=[
        Parameter("port", value=0), Parameter("sample_rate_hz", value=10.0), Parameter("scene_every_ticks", value=4)])
    node.clock_thread.stop()  # the test hands out the periods itself
    graph = rclpy.create_node("sampling_test_publisher", context=context)
    sink = None
    try:
        assert len(list(node.timers)) == 1  # below 20 Hz, the match report's own poll timer
        # no callback of the bridge's own node takes states: the reader is on its sampler node
        subscribed = {topic for topic, _ in node.get_subscriber_names_and_types_by_node(node.get_name(),
                                                                                           node.get_namespace())}
        assert node.resolve_topic_name("viewer/state") not in subscribed
        publisher = graph.create_publisher(VehicleState, "viewer/state", STREAM_QOS)
        wait_for(lambda: publisher.get_subscription_count() >= 1, 30.0, lambda: time.sleep(0.05),
                 "the sampler's reader to match")

        trail_ticks: list[int] = []  # the ticks whose state reached a scene slot (and the trails)
        extend = node.builder.extend_trails
        node.builder.extend_trails = lambda sample: (trail_ticks.append(sample.tick), extend(sample))

        def burst(ticks) -> None:
            for tick in ticks:
                publisher.publish(_state_cdr(tick))
            time.sleep(1.0)  # delivered: only the last stays in the reader's history of 1
            node.on_sample_period()

        node.on_sample_period()
        assert trail_ticks == []  # nothing came: nothing handed on
        burst(range(0, 6))
        assert trail_ticks == [5]  # the newest only
        node.on_sample_period()
        assert trail_ticks == [5]  # no new state: the last one is not handed on twice
        burst(range(6, 8))
        assert trail_ticks == [5]  # tick 7: still slot 1 of scene_every_ticks 4, no new scene
        burst(range(8, 13))
        assert trail_ticks == [5, 12] and node.scenes_seen == 2

        # every MPC solve is shown: watched, its reader (on the sampler too) hands each message that came
        sink = foxglove.open_mcap(tmp_path / "sink.mcap", context=node.context_fg)
        node.on_send_period()
        assert node.resolve_topic_name("mpc/diagnostics") not in set(
            topic for topic, _ in node.get_subscriber_names_and_types_by_node(node.get_name(), node.get_namespace()))
        solves = graph.create_publisher(MpcDiagnostics, "mpc/diagnostics", STREAM_QOS)
        wait_for(lambda: solves.get_subscription_count() >= 1, 30.0, lambda: time.sleep(0.05),
                 "the sampler's MPC reader to match")
        node.outbox.flush()
        for tick in (10, 20, 30):
            solves.publish(MpcDiagnostics(tick=tick, solver_status="solved", predicted_states=[0.0] * 8,
                                          planned_inputs=[0.0] * 3))

        def shown() -> list[int]:
            return [message["tick"] for channel, message, _ in node.outbox.pending if channel is node.mpc_channel]

        wait_for(lambda: len(shown()) >= 3, 30.0, lambda: (time.sleep(0.05), node.on_sample_period()),
                 "the three MPC solves to be handed on")
        assert shown() == [10, 20, 30]

        # stopping, the bridge takes what came after its last period: a view ends where the run did
        publisher.publish(_state_cdr(40))
        time.sleep(1.0)
        node.close()
        assert trail_ticks[-1] == 40
    finally:
        if sink is not None:
            sink.close()
        graph.destroy_node()
        node.destroy_node()


def test_a_sampling_bridge_s_clock_thread_sends_and_reports_at_their_periods_and_ends_the_node_on_an_error(
        context):
    """Sampling, one thread does the bridge's periodic work: each period samples, every send_period_s (whole
    periods) hands the batch to the server, every match-report period polls the report (a second, once the run
    has started); the executor gets no timer of the bridge's. An exception there ends the node (exit 1) through
    its done future."""
    from rclpy.parameter import Parameter

    from quadpend_sim.nodes.foxglove_bridge_node import FoxgloveBridgeNode

    node = FoxgloveBridgeNode(context=context, parameter_overrides=[
        Parameter("port", value=0), Parameter("sample_rate_hz", value=50.0), Parameter("send_period_s", value=0.07)])
    try:
        assert list(node.timers) == []
        wait_for(lambda: node.sample_periods >= 3, 30.0, lambda: time.sleep(0.05), "the clock thread's periods")
        node.clock_thread.stop()
        calls = []
        node.on_send_period = lambda: calls.append("send")
        node.match_reporter.poll = lambda: calls.append("report")
        node.sample_periods = 0
        for _ in range(6):
            node.on_clock_period()
            calls.append("|")
        # 0.07 s holds 3 whole periods of 20 ms; the report's 50 ms, 2
        assert "".join(c[0] for c in calls) == "|r|s|r||sr|"
        node.match_reporter._started_by.add("/sim_node")  # its report said the run started: a poll a second
        calls.clear()
        node.sample_periods = 0
        for _ in range(100):
            node.on_clock_period()
        assert calls.count("report") == 2 and calls.count("send") == 33

        def fail() -> None:
            raise RuntimeError("scene builder broke")

        node.on_sample_period = fail
        assert node.on_clock_period() is False
        assert node.done_future.done() and node.exit_code == 1
    finally:
        node.destroy_node()


# ------------------------------------------------------------------------------------------- layout


#: Topics the bridge forwards as received (CDR), so that the layout reads them live too.
FORWARDED = {"/state": "quadpend_msgs/msg/VehicleState", "/mpc/diagnostics": "quadpend_msgs/msg/MpcDiagnostics",
             "/attitude_setpoint": "quadpend_msgs/msg/AttitudeSetpoint"}


def _layout_panels(prefix: str) -> dict:
    return {name: config for name, config in json.loads(LAYOUT.read_text())["configById"].items()
            if name.startswith(prefix)}


def test_layout_names_the_fixed_frame_and_the_paper_plots():
    from quadpend_sim.bag.writer import make_typestore

    three_d = list(_layout_panels("3D!").values())
    assert len(three_d) == 1 and three_d[0]["followTf"] == fs.FIXED_FRAME
    for topic in (fs.SCENE_TOPIC, "/markers", "/planned_path", "/flown_path"):  # live and recorded
        assert three_d[0]["topics"][topic]["visible"] is True, topic
    plots = {config["title"]: config for config in _layout_panels("Plot!").values()}
    paths = {title: {p["value"] for p in config["paths"]} for title, config in plots.items()}
    wanted = {
        "θ2 (Fig. 8)": "/state.pendulum_angles[1]",
        "T1 (Fig. 9)": "/state.tension1_n",
        "pitch (Fig. 10)": "/state.attitude.y",
        "X-Z path (Figs. 5-6)": "/state.position.z",
        "thrust and MPC solve time": "/mpc/diagnostics.solve_time_s",
    }
    for title, path in wanted.items():
        assert path in paths[title], (title, paths.get(title))
    assert plots["X-Z path (Figs. 5-6)"]["xAxisVal"] == "custom"
    assert plots["X-Z path (Figs. 5-6)"]["xAxisPath"]["value"] == "/state.position.x"
    # every plotted path names a field of a topic the bridge forwards live (and the recorder records)
    typestore = make_typestore()
    for config in plots.values():
        for path in [p["value"] for p in config["paths"]] + [config.get("xAxisPath", {}).get("value")]:
            if path is None:
                continue
            topic = next(t for t in FORWARDED if path.startswith(t + "."))
            field = path[len(topic) + 1:].split(".")[0].split("[")[0]
            _, fields = typestore.fielddefs[FORWARDED[topic]]
            assert field in [name for name, _ in fields], path


# ------------------------------------------------------------------------------------ graph tests


@pytest.fixture(scope="module")
def graph_env(tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("viewer_env")
    env = dict(os.environ, ROS_DOMAIN_ID=str(allocate_domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(base / "ros_log"), ROS_HOME=str(base / "ros_home"))
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


def _watch(url: str, topics: tuple[str, ...], timeout_s: float) -> dict:
    """Speak the Foxglove WebSocket protocol to ``url``: read serverInfo and advertise, subscribe to
    ``topics``, collect MessageData frames until the server closes the connection (the run ended)."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    with connect(url, subprotocols=SUBPROTOCOLS, open_timeout=30, max_size=None) as ws:
        ops: dict[str, dict] = {}
        while "advertise" not in ops:
            message = json.loads(ws.recv(timeout=30))
            ops.setdefault(message["op"], message)
        by_topic = {channel["topic"]: channel for channel in ops["advertise"]["channels"]}
        subscriptions = {i + 1: by_topic[topic] for i, topic in enumerate(topics)}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sub_id, "channelId": channel["id"]} for sub_id, channel in subscriptions.items()]}))
        frames: list[tuple[int, int, bytes]] = []  # (subscription id, log time ns, payload)
        try:
            while True:
                frame = ws.recv(timeout=timeout_s)
                if isinstance(frame, bytes) and frame[0] == 0x01:
                    # MessageData: opcode, uint32 subscription id, uint64 log time, payload
                    sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                    frames.append((sub_id, log_time, frame[13:]))
        except ConnectionClosed:
            pass
        return {"info": ops["serverInfo"], "channels": by_topic, "subscriptions": subscriptions,
                "messages": frames, "subprotocol": ws.subprotocol}


def _launch(args: list[str], env: dict) -> subprocess.Popen:
    return subprocess.Popen(["quadpend", "run", *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def _live_view_url(proc) -> str | None:
    """The URL of the ``live view on URL`` line a command prints, None when its stdout ends without one."""
    for line in proc.stdout:
        if "live view on " in line:
            return line.split("live view on ", 1)[1].split()[0]
    return None


@pytest.fixture(scope="module")
def live_run(graph_env, tmp_path_factory):
    """One lockstep MPC-PD run with --foxglove and --record, watched by a Foxglove protocol client."""
    base = tmp_path_factory.mktemp("viewer_run")
    bag = base / "bag"
    proc = _launch(["--outer", "mpc", "--foxglove", "--port", "0", "--record", str(bag), "--logs", str(base / "logs"),
                    "--timeout", str(RUN_TIMEOUT_S)], graph_env)
    try:
        url = _live_view_url(proc)
        assert url is not None and url.startswith("ws://127.0.0.1:"), "no live-view line on stdout"
        watched = _watch(url, (fs.SCENE_TOPIC, fs.PLOT_TOPIC, fs.MPC_TOPIC, "/state"), RUN_TIMEOUT_S)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
    finally:
        stop(proc)
    return {"bag": bag, "stdout": out, "logs": base / "logs", **watched}


def test_the_bridge_stops_quietly_at_the_run_s_end(live_run):
    """Stopped by the launcher at the run's end, the bridge exits 0 without a traceback; a node that does not
    would be named in a line of ``quadpend run``'s output."""
    log = (live_run["logs"] / "foxglove_bridge_node.log").read_text()
    assert "live view on ws://127.0.0.1:" in log
    assert "Traceback" not in log, log
    assert "exited with status" not in live_run["stdout"], live_run["stdout"]


def test_live_view_advertises_its_channels(live_run):
    assert live_run["subprotocol"] in SUBPROTOCOLS
    assert live_run["info"]["name"] == "quadpend"
    channels = live_run["channels"]
    assert set(channels) == {fs.SCENE_TOPIC, fs.PLOT_TOPIC, fs.MPC_TOPIC, *FORWARDED}
    for topic, msgtype in FORWARDED.items():  # as a bag carries them
        assert (channels[topic]["encoding"], channels[topic]["schemaName"], channels[topic]["schemaEncoding"]) == (
            "cdr", msgtype, "ros2msg")
    scene = channels[fs.SCENE_TOPIC]
    assert (scene["encoding"], scene["schemaName"], scene["schemaEncoding"]) == (
        "protobuf", "foxglove.SceneUpdate", "protobuf")
    for topic in (fs.PLOT_TOPIC, fs.MPC_TOPIC):
        assert (channels[topic]["encoding"], channels[topic]["schemaEncoding"]) == ("json", "jsonschema")
    assert json.loads(channels[fs.PLOT_TOPIC]["schema"]) == fs.PLOT_SCHEMA


def test_live_view_matches_the_bag_of_the_same_run(live_run):
    import base64

    from quadpend_sim.bag.reader import read_run

    data = read_run(live_run["bag"])
    row_of_tick = {int(t): i for i, t in enumerate(data.state.tick)}
    subscriptions = live_run["subscriptions"]
    scene_cls = _protobuf_class("foxglove.SceneUpdate",
                                base64.b64decode(live_run["channels"][fs.SCENE_TOPIC]["schema"]))
    by_topic: dict[str, list] = {channel["topic"]: [] for channel in subscriptions.values()}
    for sub_id, log_time, payload in live_run["messages"]:
        by_topic[subscriptions[sub_id]["topic"]].append((log_time, payload))
    assert by_topic[fs.SCENE_TOPIC] and by_topic[fs.MPC_TOPIC], {t: len(m) for t, m in by_topic.items()}

    st = data.state
    # the bridge samples the states (sample_rate_hz): plot ticks in tick order, one per slot of plot_every_ticks
    # at most, many of them over the run (about 100 in 2-3 s at 50 Hz)
    bridge = paper_section("foxglove_bridge_node")
    assert bridge["sample_rate_hz"] > 0
    plot_ticks = [json.loads(payload)["tick"] for _, payload in by_topic[fs.PLOT_TOPIC]]
    slots = [tick // bridge["plot_every_ticks"] for tick in plot_ticks]
    assert len(plot_ticks) >= 20 and slots == sorted(set(slots)), plot_ticks
    for log_time, payload in by_topic[fs.PLOT_TOPIC]:
        sample = json.loads(payload)
        row = row_of_tick[sample["tick"]]
        assert log_time == round(st.stamp_s[row] * 1e9)
        assert sample["theta1_rad"] == st.state[row, 6] and sample["theta2_rad"] == st.state[row, 7]
        assert sample["pitch_rad"] == st.state[row, 4] and sample["thrust_n"] == st.applied_inputs[row, 0]
        assert sample["t1z_n"] == st.link1_force_on_mass1_n[row, 2]
        assert (sample["m2_x_m"], sample["m2_z_m"]) == tuple(st.mass2_position_m[row, [0, 2]])

    stamp_row = {round(s * 1e9): i for i, s in enumerate(st.stamp_s)}
    with_paths, with_planned = [], []  # indices of the scenes that carry the trails, and the planned path
    for index, (log_time, payload) in enumerate(by_topic[fs.SCENE_TOPIC]):
        entities = {e.id: e for e in scene_cls.FromString(payload).entities}
        if "flown_path" in entities:
            with_paths.append(index)
        row = stamp_row[log_time]
        p = entities["quadrotor"].cubes[0].pose.position
        assert (p.x, p.y, p.z) == tuple(st.state[row, 0:3])
        o = entities["quadrotor"].cubes[0].pose.orientation
        np.testing.assert_allclose([o.x, o.y, o.z, o.w], fs.quaternion_zyx(*st.state[row, 3:6]), atol=1e-15)
        m2 = entities["pendulum"].spheres[1].pose.position
        assert (m2.x, m2.y, m2.z) == tuple(st.mass2_position_m[row])
        if "planned_path" in entities:
            planned = entities["planned_path"].lines[0].points
            assert [(q.x, q.z) for q in planned] == [tuple(v) for v in data.planned_path_m[:, [0, 2]]]
            with_planned.append(index)
    # the paths go with every paths_every_scenes-th scene the bridge builds; it counts the scenes built before
    # the client subscribed too, so the first one the client sees is any of the first paths_every_scenes
    every = paper_section("foxglove_bridge_node")["paths_every_scenes"]
    assert with_paths == list(range(with_paths[0], len(by_topic[fs.SCENE_TOPIC]), every)) and with_paths[0] < every
    # and the planned path with each of them once the bridge has it (latched, it may come after the first scene)
    assert with_planned and with_planned == with_paths[len(with_paths) - len(with_planned):]

    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    channel = live_run["channels"]["/state"]
    decode = DecoderFactory().decoder_for("cdr", Schema(id=1, name=channel["schemaName"], encoding="ros2msg",
                                                        data=channel["schema"].encode()))
    forwarded = [decode(payload) for _, payload in by_topic["/state"]]
    ticks = [state.tick for state in forwarded]  # the sampled states, in order, each as the bag has it
    assert len(ticks) >= 20 and ticks == sorted(set(ticks)), ticks
    assert ticks[-1] == int(st.tick[-1])  # the view ends at the run's last tick (the feed always carries it)
    for (log_time, _payload), state in zip(by_topic["/state"], forwarded, strict=True):
        row = row_of_tick[state.tick]
        assert log_time == round(st.stamp_s[row] * 1e9)
        assert list(state.pendulum_angles) == list(st.state[row, 6:8])

    mpc = data.mpc
    solve_of_tick = {int(t): i for i, t in enumerate(mpc.tick)}
    for _log_time, payload in by_topic[fs.MPC_TOPIC]:
        sample = json.loads(payload)
        assert sample["solve_time_ms"] == 1e3 * mpc.solve_time_s[solve_of_tick[sample["tick"]]]


def test_lockstep_bag_log_time_is_the_stamp(live_run):
    """Playback follows simulated time: every stamped stream message is logged at its header stamp."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from quadpend_sim.bag.writer import RUN_TOPICS

    stream = {"/" + spec.name for spec in RUN_TOPICS if spec.qos_profile == "stream"}
    checked = dict.fromkeys(stream, 0)
    mcap_path = next(live_run["bag"].glob("*.mcap"))
    with mcap_path.open("rb") as f:
        for _schema, channel, message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages(topics=sorted(stream)):
            stamp = decoded.header.stamp
            assert message.log_time == stamp.sec * 1_000_000_000 + stamp.nanosec, (channel.topic, stamp)
            checked[channel.topic] += 1
    assert min(checked.values()) >= 321, checked  # every stream topic, mpc/diagnostics at 10 Hz


def test_every_channel_of_a_recorded_bag_is_valid_for_viewers(live_run):
    """mcap's reader and its ros2 decoder accept every channel and message; markers render in the layout's
    fixed frame."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    mcap_path = next(live_run["bag"].glob("*.mcap"))
    with mcap_path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 0
        assert {c.topic for c in summary.channels.values()} >= {"/state", "/markers", "/planned_path", "/clock"}
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert (channel.message_encoding, schema.encoding) == ("cdr", "ros2msg"), channel.topic
            assert schema.name and schema.data, channel.topic
            assert summary.statistics.channel_message_counts[channel.id] > 0, channel.topic
        frames = set()
        counts: dict[str, int] = {}
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/markers":
                frames |= {marker.header.frame_id for marker in decoded.markers}
            elif channel.topic in ("/planned_path", "/flown_path", "/pose"):
                frames.add(decoded.header.frame_id)
    assert counts == {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    assert frames == {json.loads(LAYOUT.read_text())["configById"]["3D!quadpend"]["followTf"]}


def _one_stderr_line(proc: subprocess.Popen) -> str:
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_busy_port_stops_the_run_before_tick_0(graph_env, tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = _launch(["--foxglove", "--port", str(port), "--logs", str(tmp_path / "logs")], graph_env)
        try:
            line = _one_stderr_line(proc)
        finally:
            stop(proc)
    assert line.startswith(f"quadpend run: foxglove_bridge_node: cannot serve the live view on 127.0.0.1:{port}: ")
    assert "in use" in line
    assert not (tmp_path / "logs" / "sim_node.log").exists()  # no other node was started


def test_bad_port_is_named_before_any_node_starts(graph_env, tmp_path):
    proc = _launch(["--foxglove", "--port", "70000", "--logs", str(tmp_path / "logs")], graph_env)
    try:
        assert _one_stderr_line(proc) == "quadpend run: foxglove port must be an integer in 0..65535, got 70000"
    finally:
        stop(proc)
    assert not list((tmp_path / "logs").glob("*.log"))


def test_replay_serves_the_live_view_of_a_bag(live_run, graph_env):
    """quadpend replay BAG --foxglove: the bridge shows the replayed run (values of the bag)."""
    from quadpend_sim.bag.reader import read_run

    proc = subprocess.Popen(["quadpend", "replay", str(live_run["bag"]), "--foxglove", "--port", "0", "--rate", "4"],
                            env=graph_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        url = _live_view_url(proc)
        assert url is not None, proc.stderr.read() if proc.poll() is not None else "no live-view line"
        watched = _watch(url, (fs.PLOT_TOPIC, fs.SCENE_TOPIC), RUN_TIMEOUT_S)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
    finally:
        stop(proc)
    assert "quadpend replay: published" in out
    st = read_run(live_run["bag"]).state
    row_of_tick = {int(t): i for i, t in enumerate(st.tick)}
    plots = [json.loads(payload) for sub_id, _, payload in watched["messages"]
             if watched["subscriptions"][sub_id]["topic"] == fs.PLOT_TOPIC]
    assert len(plots) > 100
    for sample in plots:
        assert sample["theta2_rad"] == st.state[row_of_tick[sample["tick"]], 7]
    assert plots[-1]["tick"] == int(st.tick[-1])


@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_replay_whose_live_view_fails_says_so(live_run, context, monkeypatch):
    """The bridge's sampling thread failing during `quadpend replay --foxglove` ends the replay with a BagError
    that names the failure, instead of a success with a view that stopped. In a context of the caller's (not
    rclpy's default), the view's executor spins in that context: no thread of the replay raises."""
    from quadpend_sim.bag.replay import replay
    from quadpend_sim.errors import BagError
    from quadpend_sim.nodes.foxglove_bridge_node import FoxgloveBridgeNode

    def fail(self) -> None:
        raise RuntimeError("scene builder broke")

    monkeypatch.setattr(FoxgloveBridgeNode, "on_sample_period", fail)
    with pytest.raises(BagError, match=r"^the live view stopped: RuntimeError: scene builder broke"):
        replay(live_run["bag"], rate=20.0, topics=["/state"], publish_clock=False, context=context,
               viewer=("127.0.0.1", 0))


def test_the_live_view_of_a_namespaced_bag_shows_its_states(live_run, context, tmp_path, monkeypatch):
    """A run recorded under /uav1: the replay's bridge runs in that namespace, so it reads /uav1/state (in the
    root namespace it read /state, and showed nothing)."""
    from quadpend_sim.bag.reader import read_raw
    from quadpend_sim.bag.replay import replay
    from quadpend_sim.bag.writer import RUN_INFO_TOPIC, BagWriter
    from quadpend_sim.nodes.foxglove_bridge_node import FoxgloveBridgeNode

    raw = read_raw(live_run["bag"])
    writer = BagWriter(tmp_path / "uav1", config_yaml="", config_source="test", start_time_ns=0)
    connections = {name: writer.add_topic("/uav1" + name, info.msgtype, info.qos)
                   for name, info in raw.topics.items() if name not in (RUN_INFO_TOPIC, "/clock")}
    first = raw.messages[0][0]
    for timestamp, topic, data in raw.messages:
        if topic in connections and timestamp < first + 2_000_000_000:
            writer.write(connections[topic], timestamp, data)
    writer.close()
    shown: list[int] = []
    on_state = FoxgloveBridgeNode.on_state
    monkeypatch.setattr(FoxgloveBridgeNode, "on_state", lambda self, data: shown.append(1) or on_state(self, data))
    counts = replay(tmp_path / "uav1", rate=4.0, topics=["state"], publish_clock=False, context=context,
                    viewer=("127.0.0.1", 0))
    assert counts["/uav1/state"] > 100 and len(shown) > 10, (counts, len(shown))


def test_paper_yaml_section_builds_the_bridge_settings(paper_config_path):
    from quadpend_sim.settings import config

    params = config.node_parameters(config.load_layers([paper_config_path]), "foxglove_bridge_node")
    from quadpend_sim.settings.schema import FoxgloveBridgeNodeParameters

    settings = FoxgloveBridgeNodeParameters.from_params(params)
    assert (settings.host, settings.port) == ("127.0.0.1", 8765)  # loopback unless told otherwise
    assert set(fs.BridgeSettings.model_fields) <= set(params)  # every field has its YAML key
