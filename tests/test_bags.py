"""Recording, checking, replaying and analysing bags (quadpend_sim.bag.writer, recorder_node, bagtools,
analysis, replay, bag_cli).

Round trips are checked by two independent readers: rosbags' AnyReader and the ``mcap`` package with the
``mcap_ros2`` decoder. ROS tests run on a private ROS_DOMAIN_ID and wait on conditions, never on sleeps.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import PAPER_CONFIG, installed_executable
from rosutil import running, wait_for

rclpy = pytest.importorskip("rclpy")

from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402

from quadpend_sim.bag import cli as bag_cli  # noqa: E402
from quadpend_sim.bag.analysis import analyze  # noqa: E402
from quadpend_sim.bag.reader import check_bag, read_raw, read_run  # noqa: E402
from quadpend_sim.bag.writer import (  # noqa: E402
    CUSTOM_DATA_RUN_INFO,
    OFFERED_QOS,
    RUN_INFO_TOPIC,
    RUN_TOPICS,
    BagWriter,
    make_typestore,
    select_topics,
)
from quadpend_sim.errors import BagError, ConfigError, InputError, QuadpendError  # noqa: E402
from quadpend_sim.reference.trajectory import ParabolaTrajectory  # noqa: E402
from quadpend_sim.settings import config  # noqa: E402
from quadpend_sim.settings.schema import TrajectoryNodeParameters  # noqa: E402

pytestmark = pytest.mark.ros
RECORDER = installed_executable("quadpend_sim", "recorder_node")
TICK_NS = 10_000_000
SPIN_TIMEOUT_S = 20.0


# ------------------------------------------------------------------------------------ ROS helpers


@pytest.fixture
def executor(context):
    ex = SingleThreadedExecutor(context=context)
    yield ex
    ex.shutdown()


def spinner(executor):
    return lambda: executor.spin_once(timeout_sec=0.02)


def vehicle_state(rng, tick: int):
    """A VehicleState with random (unique) content, stamped tick * 10 ms."""
    from quadpend_msgs.msg import VehicleState

    msg = VehicleState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(tick * TICK_NS, 1_000_000_000)
    msg.header.frame_id = "world"
    msg.tick = tick
    v = rng.normal(size=20)
    msg.position.x, msg.position.y, msg.position.z = v[0:3]
    msg.attitude.x, msg.attitude.y, msg.attitude.z = v[3:6]
    msg.pendulum_angles = [float(v[6]), float(v[7])]
    msg.velocity.x, msg.velocity.y, msg.velocity.z = v[8:11]
    msg.link1_force_on_quadrotor.z = float(v[11])
    msg.tension1_n = float(v[12])
    msg.applied_inputs = [float(x) for x in v[13:17]]
    msg.thrust_saturated = bool(v[17] > 0)
    return msg


def state_fields(msg) -> tuple:
    """Comparable content of a VehicleState from rclpy, rosbags or mcap_ros2."""
    return (
        int(msg.tick),
        msg.header.frame_id,
        msg.position.x,
        msg.position.y,
        msg.position.z,
        msg.attitude.y,
        float(msg.pendulum_angles[0]),
        float(msg.pendulum_angles[1]),
        msg.velocity.z,
        msg.link1_force_on_quadrotor.z,
        msg.tension1_n,
        *map(float, msg.applied_inputs),
        bool(msg.thrust_saturated),
    )


def recorder_node(context, bag: Path, **params):
    from quadpend_sim.nodes.recorder_node import RecorderNode

    overrides = [Parameter("output_dir", value=str(bag))]
    overrides += [Parameter(name, value=value) for name, value in params.items()]
    return RecorderNode(context=context, parameter_overrides=overrides)


def read_with_anyreader(bag: Path) -> dict[str, list]:
    with AnyReader([bag]) as reader:
        out: dict[str, list] = {c.topic: [] for c in reader.connections}
        for connection, _, data in reader.messages():
            out[connection.topic].append(reader.deserialize(data, connection.msgtype))
    return out


def read_with_mcap(bag: Path) -> dict[str, list]:
    (mcap_file,) = bag.glob("*.mcap")
    with mcap_file.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        out: dict[str, list] = {}
        for _, channel, _, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append(decoded)
    return out


def partial_count(bag: Path, topic: str) -> int:
    """Messages on ``topic`` a reader finds in a bag that is still being written (0 while unreadable)."""
    try:
        return check_bag(bag, required_topics=()).counts.get(topic, 0)
    except BagError:
        return 0


# ---------------------------------------------------------------------------------- pure: writer


def test_offered_qos_mirrors_the_qos_module_and_the_topic_table_covers_the_graph():
    from quadpend_sim.nodes.recorder_node import PROFILES, message_class, qos_spec
    from quadpend_sim.ros import adapters as ra

    for name, profile in PROFILES.items():
        assert qos_spec(profile) == OFFERED_QOS[name], name
    constants = {getattr(ra, n) for n in dir(ra) if n.startswith("TOPIC_")}
    # the viewer feeds copy state and attitude_setpoint at a rate of wall time: not the run, not recorded
    feeds = {ra.TOPIC_VIEWER_STATE, ra.TOPIC_VIEWER_SETPOINT}
    assert {spec.name for spec in RUN_TOPICS} == constants - feeds | {"/clock"}
    with pytest.raises(ConfigError, match="unknown topic 'viewer/state'"):
        select_topics(["viewer/state"])
    by_name = {spec.name: spec for spec in RUN_TOPICS}
    assert by_name["planned_path"].qos_profile == "latched"
    for spec in RUN_TOPICS:
        assert message_class(spec.msgtype).__name__ == spec.msgtype.rsplit("/", 1)[1]
    assert select_topics(["all"]) == RUN_TOPICS
    assert [s.name for s in select_topics(["state", "/clock", "state"])] == ["state", "/clock"]
    with pytest.raises(ConfigError, match="unknown topic 'stat'"):
        select_topics(["stat"])


def test_typestore_hashes_equal_the_installed_type_descriptions():
    from ament_index_python.packages import get_package_share_directory

    typestore = make_typestore()
    for msgtype in sorted({spec.msgtype for spec in RUN_TOPICS}):
        package, _, name = msgtype.split("/")
        description = Path(get_package_share_directory(package)) / "msg" / f"{name}.json"
        installed = json.loads(description.read_text())["type_hashes"][0]["hash_string"]
        assert typestore.hash_rihs01(msgtype) == installed, msgtype


def test_writer_refuses_an_existing_directory_and_closes_twice(tmp_path):
    existing = tmp_path / "bag"
    existing.mkdir()
    (existing / "keep.txt").write_text("mine")
    with pytest.raises(BagError, match=f"^{existing} already exists; refusing to overwrite"):
        BagWriter(existing, config_yaml="")
    assert (existing / "keep.txt").read_text() == "mine"
    writer = BagWriter(tmp_path / "new", config_yaml="x: 1\n", software_version_text="test 1.0")
    connection = writer.add_topic("/state", "quadpend_msgs/msg/VehicleState", OFFERED_QOS["stream"])
    writer.close()
    writer.close()
    assert (tmp_path / "new" / "metadata.yaml").is_file()
    with pytest.raises(BagError, match="bag is closed"):
        writer.write(connection, 0, b"")
    with pytest.raises(BagError, match="reserved"):
        BagWriter(tmp_path / "other", config_yaml="").add_topic(
            RUN_INFO_TOPIC, "std_msgs/msg/String", OFFERED_QOS["vis"]
        )


def test_flush_makes_everything_written_so_far_readable_without_closing(tmp_path):
    """The mechanism behind surviving SIGKILL: a copy of an unclosed bag taken after flush() is complete."""
    import shutil

    typestore = make_typestore()
    string = typestore.types["std_msgs/msg/String"]
    writer = BagWriter(tmp_path / "live", config_yaml="a: 1\n", software_version_text="test")
    connection = writer.add_topic("/diagnostics_text", "std_msgs/msg/String", OFFERED_QOS["vis"])
    for i in range(500):
        writer.write(
            connection, 1_000 + i, bytes(typestore.serialize_cdr(string(data=f"m{i}"), "std_msgs/msg/String"))
        )
    writer.flush()
    for i in range(500, 520):  # after the flush, still in the pending chunk: not in the copy
        writer.write(
            connection, 1_000 + i, bytes(typestore.serialize_cdr(string(data=f"m{i}"), "std_msgs/msg/String"))
        )
    copy = tmp_path / "copy"
    copy.mkdir()
    shutil.copy(tmp_path / "live" / "live.mcap", copy / "copy.mcap")
    writer.close()
    report = check_bag(copy, required_topics=())
    assert not report.closed_cleanly and not report.has_metadata_yaml and not report.has_summary
    assert report.counts["/diagnostics_text"] == 500
    assert report.run_info_present and report.software_version == "test"


def test_a_recorder_whose_clock_nobody_publishes_writes_no_clock_topic(tmp_path, context, executor):
    """A realtime run publishes no /clock: its bag has no /clock topic (as rosbag2 records only topics that have
    a publisher), so that `ros2 bag play --clock` is seen to be needed, not an empty recorded clock."""
    from quadpend_msgs.msg import VehicleState
    from quadpend_sim.ros.qos import STREAM_QOS

    node = rclpy.create_node("bag_test_publisher", context=context)
    executor.add_node(node)
    bag = tmp_path / "bag"
    recorder = recorder_node(context, bag, topics=["state", "/clock"])
    executor.add_node(recorder)
    state = node.create_publisher(VehicleState, "state", STREAM_QOS)
    spin = spinner(executor)
    wait_for(lambda: state.get_subscription_count() >= 1, SPIN_TIMEOUT_S, spin, "the recorder's subscription")
    for k in range(5):
        state.publish(VehicleState(tick=k))
    wait_for(lambda: recorder.counts == {"/state": 5}, SPIN_TIMEOUT_S, spin, "5 recorded states")
    assert recorder.finish() == {"/state": 5}
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert {t["topic_metadata"]["name"] for t in info["topics_with_message_count"]} == {"/state", RUN_INFO_TOPIC}
    assert set(read_with_mcap(bag)) == {"/state", RUN_INFO_TOPIC}
    assert check_bag(bag, required_topics=()).counts == {"/state": 5, RUN_INFO_TOPIC: 1}


# --------------------------------------------------------------------- in-process round trip


def test_round_trip_from_rclpy_publishers_checked_by_two_readers(tmp_path, context, executor):
    from nav_msgs.msg import Path as PathMsg
    from rosgraph_msgs.msg import Clock

    from quadpend_msgs.msg import MpcDiagnostics, TrajectoryReference, VehicleState
    from quadpend_sim.ros.qos import CLOCK_QOS, LATCHED_QOS, STREAM_QOS

    rng = np.random.default_rng(7)
    node = rclpy.create_node("bag_test_publisher", context=context)
    executor.add_node(node)
    # published before the recorder exists: transient local must still deliver it
    planned = node.create_publisher(PathMsg, "planned_path", LATCHED_QOS)
    path_msg = PathMsg()
    path_msg.header.frame_id = "world"
    from geometry_msgs.msg import PoseStamped

    for x in (0.0, 1.0, 2.0):
        pose = PoseStamped()
        pose.pose.position.x, pose.pose.position.z = x, 2 * x - 0.066 * x * x
        path_msg.poses.append(pose)
    planned.publish(path_msg)

    bag = tmp_path / "bag"
    run_info = "trajectory_node:\n  ros__parameters:\n    time_law: trapezoid  # unique 4711\n"
    recorder = recorder_node(
        context,
        bag,
        topics=["state", "reference", "mpc/diagnostics", "planned_path", "/clock"],
        run_info=run_info,
    )
    executor.add_node(recorder)
    ready = []
    from std_msgs.msg import Bool

    node.create_subscription(Bool, "recorder/ready", lambda m: ready.append(m.data), LATCHED_QOS)
    publishers = {
        "/state": node.create_publisher(VehicleState, "state", STREAM_QOS),
        "/reference": node.create_publisher(TrajectoryReference, "reference", STREAM_QOS),
        "/mpc/diagnostics": node.create_publisher(MpcDiagnostics, "mpc/diagnostics", STREAM_QOS),
        "/clock": node.create_publisher(Clock, "/clock", CLOCK_QOS),
    }
    spin = spinner(executor)
    wait_for(
        lambda: all(p.get_subscription_count() >= 1 for p in publishers.values()) and ready == [True],
        SPIN_TIMEOUT_S,
        spin,
        "recorder subscriptions and recorder/ready",
    )
    wait_for(lambda: recorder.counts["/planned_path"] == 1, SPIN_TIMEOUT_S, spin, "the latched planned_path")
    assert "/clock" not in recorder.counts  # /clock joins the bag with its first message

    states = [vehicle_state(rng, k) for k in range(300)]
    references, diagnostics = [], []
    for k, state in enumerate(states):
        publishers["/state"].publish(state)
        if k % 3 == 0:
            ref = TrajectoryReference(tick=k)
            ref.point.time_s = k * 0.01
            ref.point.position.x, ref.point.position.z = rng.normal(size=2)
            references.append(ref)
            publishers["/reference"].publish(ref)
        if k % 10 == 0:
            diag = MpcDiagnostics(
                tick=k,
                solve_time_s=float(rng.uniform(1e-4, 1e-3)),
                horizon_steps=2,
                solver_status="solved",
                predicted_states=rng.normal(size=24).tolist(),
                planned_inputs=rng.normal(size=6).tolist(),
            )
            diagnostics.append(diag)
            publishers["/mpc/diagnostics"].publish(diag)
        if k % 50 == 49:
            for publisher in publishers.values():
                publisher.wait_for_all_acked(Duration(seconds=5.0))
    clock = Clock()
    clock.clock.sec = 12
    publishers["/clock"].publish(clock)
    expected = {
        "/state": len(states),
        "/reference": len(references),
        "/mpc/diagnostics": len(diagnostics),
        "/planned_path": 1,
        "/clock": 1,
    }
    wait_for(lambda: recorder.counts == expected, SPIN_TIMEOUT_S, spin, f"recorder counts {expected}")
    # the type hash in the bag equals the one the graph reports
    graph_hash = str(node.get_publishers_info_by_topic("/state")[0].topic_type_hash)
    counts = recorder.finish()
    assert counts == expected
    recorder.finish()  # idempotent

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert topics["/state"]["topic_metadata"]["type_description_hash"] == graph_hash
    assert (
        topics["/planned_path"]["topic_metadata"]["offered_qos_profiles"][0]["durability"]
        == "transient_local"
    )
    assert topics["/state"]["topic_metadata"]["offered_qos_profiles"][0]["depth"] == STREAM_QOS.depth
    assert {name: t["message_count"] for name, t in topics.items()} == {**expected, RUN_INFO_TOPIC: 1}

    for reader in (read_with_anyreader, read_with_mcap):
        got = reader(bag)
        assert {topic: len(msgs) for topic, msgs in got.items() if msgs} == {**expected, RUN_INFO_TOPIC: 1}
        assert [state_fields(m) for m in got["/state"]] == [state_fields(m) for m in states], reader.__name__
        assert [(m.tick, m.point.position.x, m.point.position.z) for m in got["/reference"]] == [
            (m.tick, m.point.position.x, m.point.position.z) for m in references
        ]
        assert [
            (m.tick, m.solve_time_s, list(m.predicted_states), list(m.planned_inputs))
            for m in got["/mpc/diagnostics"]
        ] == [(m.tick, m.solve_time_s, list(m.predicted_states), list(m.planned_inputs)) for m in diagnostics]
        assert [p.pose.position.z for p in got["/planned_path"][0].poses] == [
            p.pose.position.z for p in path_msg.poses
        ]
        assert got["/clock"][0].clock.sec == 12
        document = yaml.safe_load(got[RUN_INFO_TOPIC][0].data)
        assert document["config_yaml"] == run_info and document["config_source"] == "parameter run_info"

    # run info: custom_data of metadata.yaml and the topic carry the same document; read_run returns it
    assert yaml.safe_load(info["custom_data"][CUSTOM_DATA_RUN_INFO])["config_yaml"] == run_info
    run = read_run(bag)
    assert run.closed_cleanly and run.config_yaml == run_info
    assert run.software_version.startswith("quadpend_sim ")
    np.testing.assert_array_equal(run.state.tick, [m.tick for m in states])
    np.testing.assert_array_equal(run.state.state[:, 7], [m.pendulum_angles[1] for m in states])
    np.testing.assert_array_equal(
        run.state.link1_force_on_mass1_n[:, 2], [-m.link1_force_on_quadrotor.z for m in states]
    )
    np.testing.assert_array_equal(
        run.mpc.predicted_states.reshape(len(diagnostics), -1), [m.predicted_states for m in diagnostics]
    )
    assert run.planned_path_m.shape == (3, 3)
    report = check_bag(bag)
    assert report.closed_cleanly and report.counts["/state"] == 300 and report.namespace == "/"


def test_a_namespaced_run_is_recorded_under_its_namespace(tmp_path, context, executor):
    from quadpend_msgs.msg import TrajectoryReference, VehicleState
    from quadpend_sim.nodes.recorder_node import RecorderNode
    from quadpend_sim.ros.qos import STREAM_QOS

    bag = tmp_path / "bag"
    recorder = RecorderNode(
        context=context,
        namespace="/run7",
        parameter_overrides=[
            Parameter("output_dir", value=str(bag)),
            Parameter("topics", value=["state", "reference"]),
        ],
    )
    node = rclpy.create_node("ns_publisher", namespace="/run7", context=context)
    executor.add_node(recorder)
    executor.add_node(node)
    state_pub = node.create_publisher(VehicleState, "state", STREAM_QOS)
    ref_pub = node.create_publisher(TrajectoryReference, "reference", STREAM_QOS)
    spin = spinner(executor)
    wait_for(
        lambda: state_pub.get_subscription_count() and ref_pub.get_subscription_count(),
        SPIN_TIMEOUT_S,
        spin,
        "the recorder in /run7",
    )
    for k in range(5):
        state_pub.publish(VehicleState(tick=k))
        ref_pub.publish(TrajectoryReference(tick=k))
    wait_for(
        lambda: recorder.counts == {"/run7/state": 5, "/run7/reference": 5},
        SPIN_TIMEOUT_S,
        spin,
        "10 namespaced messages",
    )
    recorder.finish()
    run = read_run(bag)
    assert run.namespace == "/run7/" and run.state.tick.tolist() == [0, 1, 2, 3, 4]
    assert check_bag(bag).namespace == "/run7/"


def test_recorder_settings_come_from_paper_yaml_and_reject_bad_values(tmp_path, context):
    from quadpend_sim.settings.schema import RecorderNodeParameters

    params = config.node_parameters(config.load_layers([PAPER_CONFIG]), "recorder_node")
    settings = RecorderNodeParameters.from_params(params)
    assert settings.topics == ("all",) and settings.queue_depth >= 50
    with pytest.raises(ConfigError, match=r"queue_depth must be an integer in 1\.\.1000000, got 0"):
        RecorderNodeParameters.from_params({**params, "queue_depth": 0})
    with pytest.raises(ConfigError, match="not both"):
        RecorderNodeParameters.from_params({**params, "run_info": "a: 1", "run_info_path": "/x"})
    with pytest.raises(ConfigError, match="unknown topic 'nope'"):
        recorder_node(context, tmp_path / "bag", topics=["nope"])
    assert not (tmp_path / "bag").exists()
    (tmp_path / "taken").mkdir()
    with pytest.raises(BagError, match="taken already exists"):
        recorder_node(context, tmp_path / "taken")


# ------------------------------------------------------------------------------ subprocesses


def publish_states(context, executor, count: int, references: bool = False):
    """A test node that publishes ``count`` states (and references), each acknowledged by the recorder."""
    from quadpend_msgs.msg import TrajectoryReference, VehicleState
    from quadpend_sim.ros.qos import STREAM_QOS

    node = rclpy.create_node("bag_test_states", context=context)
    executor.add_node(node)
    state_pub = node.create_publisher(VehicleState, "state", STREAM_QOS)
    ref_pub = node.create_publisher(TrajectoryReference, "reference", STREAM_QOS)
    wait_for(
        lambda: (
            state_pub.get_subscription_count() >= 1 and (not references or ref_pub.get_subscription_count())
        ),
        SPIN_TIMEOUT_S,
        spinner(executor),
        "the recorder to subscribe",
    )
    rng = np.random.default_rng(3)
    sent = []
    for k in range(count):
        msg = vehicle_state(rng, k)
        state_pub.publish(msg)
        sent.append(msg)
        if references:
            ref_pub.publish(TrajectoryReference(tick=k))
        if k % 40 == 39:
            state_pub.wait_for_all_acked(Duration(seconds=5.0))
    assert state_pub.wait_for_all_acked(Duration(seconds=5.0))
    assert ref_pub.wait_for_all_acked(Duration(seconds=5.0))
    return node, sent


def _recorder_command(**parameters) -> list[str]:
    """The recorder_node executable with ``-p name:=value`` for each of ``parameters``."""
    command = [str(RECORDER), "--ros-args"]
    for name, value in parameters.items():
        command += ["-p", f"{name}:={value}"]
    return command


@pytest.mark.parametrize("executable", ["recorder_node", "foxglove_bridge_node"])
def test_a_ready_file_that_is_a_directory_stops_the_node_with_one_line_before_its_work(tmp_path, ros_env,
                                                                                       executable):
    """The recorder opens no bag (one would be left without its summary, and a rerun refused), the bridge
    serves nothing: both say which parameter is wrong, exit 1, no traceback."""
    ready, bag = tmp_path / "ready", tmp_path / "bag"
    ready.mkdir()
    command = [str(installed_executable("quadpend_sim", executable)), "--ros-args", "-p", f"ready_file:={ready}"]
    command += ["-p", f"output_dir:={bag}"] if executable == "recorder_node" else ["-p", "port:=0"]
    done = subprocess.run(command, env=ros_env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1, done.stderr
    assert f"{executable}.ready_file: {ready} is a directory" in done.stderr and "Traceback" not in done.stderr
    assert not bag.exists()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_finalises_the_bag_of_a_recorder_process(tmp_path, ros_env, context, executor, signum):
    from std_msgs.msg import Bool

    from quadpend_sim.ros.qos import LATCHED_QOS

    bag, ready = tmp_path / "bag", tmp_path / "recorder.ready"
    info = tmp_path / "run_info.yaml"
    info.write_text(PAPER_CONFIG.read_text())
    cmd = _recorder_command(output_dir=bag, ready_file=ready, topics="[state, reference, planned_path]",
                            run_info_path=info)
    with running(cmd, ros_env) as proc:
        wait_for(lambda: ready.exists() or proc.poll() is not None, SPIN_TIMEOUT_S, what="recorder.ready")
        assert proc.poll() is None, proc.stderr.read()
        assert ready.read_text().strip() == str(bag.resolve())
        node, sent = publish_states(context, executor, 200)
        flags = []
        node.create_subscription(Bool, "recorder/ready", lambda m: flags.append(m.data), LATCHED_QOS)
        wait_for(
            lambda: flags[:1] == [True], SPIN_TIMEOUT_S, spinner(executor), "latched recorder/ready true"
        )
        os.killpg(proc.pid, signum)
        out, err = proc.communicate(timeout=SPIN_TIMEOUT_S)
        assert proc.returncode == 0, err
    assert "closed" in out + err and "/state 200" in out + err
    report = check_bag(bag)
    assert report.closed_cleanly and report.counts["/state"] == 200 and report.counts["/planned_path"] == 0
    got = read_with_mcap(bag)
    assert [state_fields(m) for m in got["/state"]] == [state_fields(m) for m in sent]
    assert yaml.safe_load(got[RUN_INFO_TOPIC][0].data)["config_yaml"] == PAPER_CONFIG.read_text()


def test_a_node_process_writes_its_stacks_on_the_dump_signal_and_runs_on(tmp_path, ros_env):
    """Every node process (node_support.run_nodes, here the recorder's) answers STACK_DUMP_SIGNAL with every
    thread's stack on stderr, main thread in its spin loop included, and goes on: a SIGINT then stops it with 0
    after closing its bag."""
    from quadpend_sim.runtime import STACK_DUMP_SIGNAL

    bag, ready = tmp_path / "bag", tmp_path / "recorder.ready"
    with running(_recorder_command(output_dir=bag, ready_file=ready, topics="[state]"), ros_env) as proc:
        wait_for(lambda: ready.exists() or proc.poll() is not None, SPIN_TIMEOUT_S, what="recorder.ready")
        assert proc.poll() is None, proc.stderr.read()
        os.kill(proc.pid, STACK_DUMP_SIGNAL)
        time.sleep(1.0)
        assert proc.poll() is None
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=SPIN_TIMEOUT_S)
    assert proc.returncode == 0, err
    assert "Current thread" in err and "(most recent call first)" in err and "in run_nodes" in err, err
    assert "closed" in out + err


def test_sigkill_leaves_a_partial_bag_readable_up_to_the_last_chunk(tmp_path, ros_env, context, executor):
    bag, ready = tmp_path / "bag", tmp_path / "ready"
    cmd = _recorder_command(output_dir=bag, ready_file=ready, topics="[state, reference]", flush_period_s=0.1,
                            run_info="killed run 42")
    with running(cmd, ros_env) as proc:
        wait_for(lambda: ready.exists() or proc.poll() is not None, SPIN_TIMEOUT_S, what="recorder ready")
        assert proc.poll() is None, proc.stderr.read()
        _, sent = publish_states(context, executor, 150, references=True)
        # the periodic flush puts everything on disk; only then kill
        wait_for(
            lambda: partial_count(bag, "/state") == 150 and partial_count(bag, "/reference") == 150,
            SPIN_TIMEOUT_S,
            what="150 flushed states and references",
        )
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=SPIN_TIMEOUT_S)
    assert not (bag / "metadata.yaml").exists()
    report = check_bag(bag)
    assert not report.closed_cleanly and not report.has_summary
    assert report.counts == {"/state": 150, "/reference": 150, RUN_INFO_TOPIC: 1}
    assert "NOT closed cleanly" in report.format()
    run = read_run(bag)
    assert not run.closed_cleanly and run.config_yaml == "killed run 42"
    np.testing.assert_array_equal(run.state.state[:, 0], [m.position.x for m in sent])
    assert bag_cli.bag_check_command([str(bag)]) == 0
    assert bag_cli.bag_check_command([str(bag), "--strict"]) == 1


# ----------------------------------------------------------------------------- bad input


def _good_bag(path: Path, topics=("state", "reference"), messages: int = 20) -> Path:
    typestore = make_typestore()
    writer = BagWriter(path, config_yaml=PAPER_CONFIG.read_text(), software_version_text="test")
    for name in topics:
        spec = next(s for s in RUN_TOPICS if s.name == name)
        connection = writer.add_topic("/" + name, spec.msgtype, OFFERED_QOS[spec.qos_profile])
        for k in range(messages):
            data = _default_message(typestore, spec.msgtype)
            if hasattr(data, "tick"):
                data.tick = k
            writer.write(
                connection, 1_000_000_000 + k * TICK_NS, bytes(typestore.serialize_cdr(data, spec.msgtype))
            )
    writer.close()
    return path


def _default_message(typestore, msgtype: str):
    """A message of ``msgtype`` with default values, built from the typestore's field definitions."""
    cls = typestore.types[msgtype]
    kwargs = {}
    for name, (kind, detail) in typestore.fielddefs[msgtype][1]:
        kwargs[name] = _default_value(typestore, kind, detail)
    return cls(**kwargs)


def _default_value(typestore, kind, detail):
    from rosbags.typesys.base import Nodetype

    if kind == Nodetype.BASE:
        name = detail[0]
        return "" if name == "string" else (False if name == "bool" else 0)
    if kind == Nodetype.NAME:
        return _default_message(typestore, detail)
    if kind == Nodetype.ARRAY:
        (sub_kind, sub_detail), length = detail
        if sub_kind == Nodetype.BASE and sub_detail[0] not in ("string", "bool"):
            return np.zeros(length, dtype=np.dtype(sub_detail[0]))
        return [_default_value(typestore, sub_kind, sub_detail) for _ in range(length)]
    if kind == Nodetype.SEQUENCE:
        (sub_kind, sub_detail), _ = detail
        if sub_kind == Nodetype.BASE and sub_detail[0].startswith("float"):
            return np.zeros(0, dtype=np.float64)
        return []
    raise AssertionError(kind)


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Every bad-input case: name -> (path, regex of the one-line message)."""
    tmp_path.mkdir()
    cases: dict[str, tuple[Path, str]] = {}
    cases["missing"] = (tmp_path / "nope", "nope: no such bag directory")
    (tmp_path / "file.txt").write_text("x")
    cases["not a directory"] = (tmp_path / "file.txt", "file.txt: not a directory")
    (tmp_path / "plain").mkdir()
    cases["not a bag"] = (tmp_path / "plain", "plain: not a bag")
    (tmp_path / "garbage").mkdir()
    (tmp_path / "garbage" / "garbage.mcap").write_bytes(b"not an mcap file at all" * 10)
    cases["not mcap"] = (tmp_path / "garbage", "garbage.mcap is not an MCAP file")
    (tmp_path / "zero").mkdir()
    (tmp_path / "zero" / "zero.mcap").write_bytes(b"")
    cases["empty file"] = (tmp_path / "zero", r"zero.mcap is empty \(0 bytes\)")
    truncated = _good_bag(tmp_path / "truncated", messages=400)
    data = (truncated / "truncated.mcap").read_bytes()
    (truncated / "truncated.mcap").write_bytes(data[: len(data) // 2])
    cases["truncated"] = (truncated, "truncated.mcap is truncated or corrupt")
    corrupt = _good_bag(tmp_path / "corrupt", messages=400)
    data = bytearray((corrupt / "corrupt.mcap").read_bytes())
    middle = len(data) // 2
    data[middle - 2000 : middle + 2000] = b"\xff" * 4000  # record lengths in the data section become absurd
    (corrupt / "corrupt.mcap").write_bytes(bytes(data))
    cases["corrupt"] = (corrupt, "corrupt: corrupt bag")
    empty = BagWriter(tmp_path / "empty", config_yaml="", software_version_text="test")
    empty.add_topic("/state", "quadpend_msgs/msg/VehicleState", OFFERED_QOS["stream"])
    empty.close()
    cases["empty bag"] = (tmp_path / "empty", "empty: empty bag: no messages besides the run info")
    cases["no expected topics"] = (
        _good_bag(tmp_path / "other", topics=("diagnostics",)),
        "other: bag without the run topics",
    )
    return cases


def test_every_bad_input_is_a_one_line_bag_error_in_check_analyze_and_cli(tmp_path, capsys):
    for name, (path, message) in _bad_inputs(tmp_path / "in").items():
        for function in (check_bag, read_run):
            with pytest.raises(BagError) as error:
                function(path)
            text = str(error.value)
            assert "\n" not in text, (name, text)
            assert re.search(message, text), (name, function.__name__, text)
        out = tmp_path / "out" / name.replace(" ", "_")
        with pytest.raises(BagError, match=message):
            analyze([path], out, animation=False)
        assert not out.exists(), name  # nothing written for a bad bag
        capsys.readouterr()
        assert bag_cli.bag_check_command([str(path)]) == 1
        assert bag_cli.analyze_command([str(path), "--out", str(out)]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert (
            len(err) == 2
            and err[0].startswith("quadpend bag check: ")
            and err[1].startswith("quadpend analyze: ")
        ), (name, err)
        assert re.search(message, err[0]) and re.search(message, err[1]), (name, err)


def test_a_bug_in_the_reading_code_is_not_reported_as_a_corrupt_bag(tmp_path, monkeypatch):
    """Only the readers' own errors mean 'corrupt bag'; a TypeError in a row decoder surfaces as itself."""

    from quadpend_sim.bag import reader

    bag = _good_bag(tmp_path / "bag")
    partial = tmp_path / "partial"
    partial.mkdir()
    data = (bag / "bag.mcap").read_bytes()
    (partial / "partial.mcap").write_bytes(data[: len(data) - 100])  # no footer: the NonSeekingReader path

    def broken_row(message):
        raise TypeError("a bug in the decoder")

    monkeypatch.setattr(reader, "_state_row", broken_row)
    for path in (bag, partial):
        with pytest.raises(TypeError, match="a bug in the decoder"):
            read_run(path)


def test_partial_and_closed_bags_decode_to_the_same_rows(tmp_path):
    """The mcap/mcap_ros2 reading of an unclosed bag gives the rows rosbags gives for the closed one."""
    bag = _good_bag(tmp_path / "bag", messages=400)
    partial = tmp_path / "partial"
    partial.mkdir()
    data = (bag / "bag.mcap").read_bytes()
    (partial / "partial.mcap").write_bytes(data[: len(data) - 100])
    closed, unclosed = read_run(bag), read_run(partial)
    assert closed.closed_cleanly and not unclosed.closed_cleanly
    n = unclosed.state.tick.size
    assert 0 < n <= 400
    np.testing.assert_array_equal(unclosed.state.tick, closed.state.tick[:n])
    np.testing.assert_array_equal(unclosed.state.state, closed.state.state[:n])
    assert unclosed.config_yaml == closed.config_yaml == PAPER_CONFIG.read_text()


def test_a_state_only_bag_is_checked_but_not_analysed(tmp_path):
    bag = _good_bag(tmp_path / "states", topics=("state",))
    assert check_bag(bag).counts["/state"] == 20
    with pytest.raises(BagError, match="bag without the expected topic /reference"):
        read_run(bag)


def test_analyze_refuses_an_existing_out_dir_and_touches_nothing(tmp_path, capsys):
    bag = _good_bag(tmp_path / "bag")
    out = tmp_path / "report"
    out.mkdir()
    (out / "report.md").write_text("old")
    with pytest.raises(QuadpendError, match=f"^{out} already exists; refusing to overwrite"):
        analyze([bag], out)
    assert bag_cli.analyze_command([str(bag), "--out", str(out)]) == 1
    assert (
        capsys.readouterr().err.strip() == f"quadpend analyze: {out} already exists; refusing to overwrite "
        "(choose a new output directory)"
    )
    assert [p.name for p in out.iterdir()] == ["report.md"] and (out / "report.md").read_text() == "old"
    with pytest.raises(InputError, match="2 labels for 1 bags"):
        analyze([bag], tmp_path / "new", labels=["a", "b"])
    # two labels that name the same figure files, and an output directory beneath a file: refused before
    # any bag is read (the bags here do not exist)
    with pytest.raises(InputError, match=r"^labels 'run a' and 'run_a' name the same figure files \(run_a_\*"):
        analyze([tmp_path / "x", tmp_path / "y"], tmp_path / "new", labels=["run a", "run_a"])
    assert bag_cli.analyze_command([str(bag), "--out", str(out / "report.md" / "figures")]) == 1
    assert capsys.readouterr().err.strip() == (f"quadpend analyze: {out / 'report.md' / 'figures'}: cannot create the "
                                               f"directory: {out / 'report.md'} is not a directory")
    assert not (tmp_path / "new").exists()


# --------------------------------------------------------------------------- synthetic runs

SYNTHETIC_TICKS = 801  # 8 s at 10 ms
FREQUENCY_HZ = 0.5  # sin reaches ±1 at t = 0.5 s + k: exactly on ticks


def paper_trajectory() -> ParabolaTrajectory:
    params = config.node_parameters(config.load_layers([PAPER_CONFIG]), "trajectory_node")
    return ParabolaTrajectory(TrajectoryNodeParameters.from_params(params))


def synthetic_signals(theta2_amplitude: float) -> dict:
    t = np.arange(SYNTHETIC_TICKS) * 0.01
    s = np.sin(2 * np.pi * FREQUENCY_HZ * t)
    command = 15.0 + 6.0 * s
    return {
        "t": t,
        "theta1": 0.5 * theta2_amplitude * s,
        "theta2": theta2_amplitude * s,
        "pitch": 0.1 * s,
        "command": command,
        "applied": np.minimum(command, 20.0),
        "saturated": command > 20.0,
        "t1z": 5.886 + 0.5 * np.cos(t),
    }


def write_synthetic_run(
    path: Path,
    theta2_amplitude: float,
    with_mpc: bool,
    with_clock: bool = True,
    config_yaml: str | None = None,
    stray_command: bool = False,
    state_from_tick: int = 0,
) -> dict:
    """A run that flies its reference exactly, with a known swing, thrust, T1z and MPC solve times
    (``stray_command``: plus one control_inputs of tick 2⁶⁴ − 1 mid-run, as ``ros2 topic pub`` sends it)."""
    ts = make_typestore()
    T = ts.types
    sig = synthetic_signals(theta2_amplitude)
    pos, vel, acc = paper_trajectory().sample_many(sig["t"])
    writer = BagWriter(
        path,
        config_yaml=PAPER_CONFIG.read_text() if config_yaml is None else config_yaml,
        software_version_text="synthetic 1",
    )
    specs = {s.name: s for s in RUN_TOPICS}
    names = ["state", "reference", "attitude_setpoint", "control_inputs", "planned_path"]
    names += ["mpc/diagnostics"] if with_mpc else []
    names += ["/clock"] if with_clock else []
    conns = {
        n: writer.add_topic(
            n if n.startswith("/") else "/" + n, specs[n].msgtype, OFFERED_QOS[specs[n].qos_profile]
        )
        for n in names
    }

    def header(k):
        sec, nsec = divmod(k * TICK_NS, 1_000_000_000)
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="world"
        )

    def vec(kind, v):
        return T[f"geometry_msgs/msg/{kind}"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def put(name, k, msg, offset_ns=0):
        if name is None:  # a message the recording missed
            return
        receive = 5_000_000_000 + k * TICK_NS + offset_ns  # receive time != stamp, as in a real run
        writer.write(conns[name], receive, bytes(ts.serialize_cdr(msg, specs[name].msgtype)))

    poses = [
        T["geometry_msgs/msg/PoseStamped"](
            header=header(0),
            pose=T["geometry_msgs/msg/Pose"](
                position=vec("Point", p),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
        )
        for p in paper_trajectory().planned_path(50)
    ]
    put("planned_path", 0, T["nav_msgs/msg/Path"](header=header(0), poses=poses), -1000)
    L = 0.5
    for k in range(SYNTHETIC_TICKS):
        p = pos[k]
        th1, th2 = sig["theta1"][k], sig["theta2"][k]
        m1 = p + L * np.array([math.sin(th1), 0.0, -math.cos(th1)])
        m2 = m1 + L * np.array([math.sin(th2), 0.0, -math.cos(th2)])
        zero3 = np.zeros(3)
        if with_clock:
            put("/clock", k, T["rosgraph_msgs/msg/Clock"](clock=header(k).stamp), -10)
        put(
            "state" if k >= state_from_tick else None,
            k,
            T["quadpend_msgs/msg/VehicleState"](
                header=header(k),
                tick=k,
                position=vec("Point", p),
                velocity=vec("Vector3", vel[k]),
                attitude=vec("Vector3", (0.0, sig["pitch"][k], 0.0)),
                body_rates=vec("Vector3", zero3),
                pendulum_angles=np.array([th1, th2]),
                pendulum_rates=np.zeros(2),
                mass1_position=vec("Point", m1),
                mass2_position=vec("Point", m2),
                link1_force_on_quadrotor=vec("Vector3", (0.0, 0.0, -sig["t1z"][k])),
                link2_force_on_mass2=vec("Vector3", zero3),
                tension1_n=sig["t1z"][k],
                tension2_n=2.943,
                applied_inputs=np.array([sig["applied"][k], 0.0, 0.0, 0.0]),
                rotor_speeds_sq=np.zeros(4),
                thrust_saturated=bool(sig["saturated"][k]),
            ),
        )
        point = T["quadpend_msgs/msg/TrajectoryPoint"](
            time_s=k * 0.01,
            position=vec("Point", p),
            velocity=vec("Vector3", vel[k]),
            acceleration=vec("Vector3", acc[k]),
        )
        put(
            "reference",
            k,
            T["quadpend_msgs/msg/TrajectoryReference"](header=header(k), tick=k, point=point),
            10,
        )
        put(
            "attitude_setpoint",
            k,
            T["quadpend_msgs/msg/AttitudeSetpoint"](
                header=header(k),
                tick=k,
                thrust_n=15.0,
                roll_rad=0.0,
                pitch_rad=sig["pitch"][k],
                yaw_rad=0.0,
                has_z_reference=True,
                z_ref_m=p[2],
                z_rate_ref_m_s=0.0,
                z_accel_ref_m_s2=0.0,
            ),
            20,
        )
        put(
            "control_inputs",
            k,
            T["quadpend_msgs/msg/ControlInputs"](
                header=header(k),
                tick=k,
                thrust_n=sig["command"][k],
                roll_torque_n_m=0.0,
                pitch_torque_n_m=0.0,
                yaw_torque_n_m=0.0,
                rotor_speeds_sq=np.zeros(4),
            ),
            30,
        )
        if with_mpc and k % 10 == 0:
            i = k // 10
            put(
                "mpc/diagnostics",
                k,
                T["quadpend_msgs/msg/MpcDiagnostics"](
                    header=header(k),
                    tick=k,
                    solve_time_s=1e-3 * (1 + i % 5),
                    step_time_s=2e-3,
                    solver_status="solved",
                    solver_status_code=1,
                    iterations=25,
                    cost=1.0,
                    used_fallback=False,
                    failures=0,
                    estimator_nis=0.0,
                    horizon_steps=10,
                    estimated_state=np.zeros(8),
                    predicted_states=np.zeros(88),
                    planned_inputs=np.zeros(30),
                ),
                40,
            )
        if stray_command and k == SYNTHETIC_TICKS // 2:
            put("control_inputs", k, T["quadpend_msgs/msg/ControlInputs"](
                header=header(0), tick=2**64 - 1, thrust_n=1.0e308, roll_torque_n_m=0.0, pitch_torque_n_m=0.0,
                yaw_torque_n_m=0.0, rotor_speeds_sq=np.zeros(4)), 35)
    writer.close()
    return sig


def test_a_message_from_outside_the_run_is_left_out_of_the_analysis_and_named(tmp_path):
    """A bag recorded while someone ran `ros2 topic pub --once /control_inputs ... '{tick: 18446744073709551615}'`:
    reading it raised an OverflowError traceback (the tick column is an int64). The message is left out of the
    series, counted, and named in the report's notes; the metrics are those of the run without it."""
    clean, stray = tmp_path / "clean", tmp_path / "stray"
    write_synthetic_run(clean, 0.1, with_mpc=False)
    write_synthetic_run(stray, 0.1, with_mpc=False, stray_command=True)
    run = read_run(stray)
    assert run.stray_messages == {"/control_inputs": 1}
    assert np.array_equal(run.inputs.tick, read_run(clean).inputs.tick)
    result = analyze([clean, stray], tmp_path / "out", labels=["clean", "stray"], animation=False)
    assert result["runs"]["stray"]["metrics"] == result["runs"]["clean"]["metrics"]
    text = Path(result["report"]).read_text()
    assert "left out messages of a tick beyond any run, from outside it (1 on /control_inputs)" in text


def test_analysis_names_a_plugin_s_run_by_its_section_and_notes_a_run_that_ended_early(tmp_path):
    """A run's configuration holds the sections of the nodes it flew: one outer-loop section that is none of the
    paper's names the controller (no paper reference for it). A bag whose states stop before duration_s is
    noted; the same bag with the matching duration is not."""
    layers = config.load_layers([PAPER_CONFIG])
    own = {name: layers[name] for name in (config.SHARED, "trajectory_node", "sim_node", "pd_attitude_node")}
    seconds = (SYNTHETIC_TICKS - 1) * TICK_NS / 1e9
    for duration, early in ((32.0, True), (seconds, False)):
        run_layers = {**own, "gentle_node": {"kp": 1.0}, config.SHARED: {**own[config.SHARED], "duration_s": duration}}
        bag = tmp_path / f"bag_{duration:g}"
        write_synthetic_run(bag, 0.1, with_mpc=False, config_yaml=config.params_yaml(run_layers))
        result = analyze([bag], tmp_path / f"out_{duration:g}", labels=["gentle"], animation=False)
        entry = result["runs"]["gentle"]
        assert entry["controller"] == "gentle_node" and entry["paper_max_abs_theta2_rad"] is None
        text = Path(result["report"]).read_text()
        note = (f"the run ended early: its last state is tick {SYNTHETIC_TICKS - 1} ({seconds:.2f} s) of 3200 (32 s); "
                "the metrics cover that part only")
        assert (note in text) is early, text
        assert "| gentle | gentle_node |" in text


def test_bag_check_warns_of_a_stream_whose_first_ticks_the_recording_missed(tmp_path, capsys):
    """A recorder started by hand after tick 0 (outside sim_node's start gate) lost the first states: bag check
    says which streams start late, and --strict exits 1 for it; a complete recording has no warning."""
    complete, late = tmp_path / "complete", tmp_path / "late"
    write_synthetic_run(complete, 0.1, with_mpc=False)
    write_synthetic_run(late, 0.1, with_mpc=False, state_from_tick=106)
    assert check_bag(complete).late_streams == {} and "warning" not in check_bag(complete).format()
    report = check_bag(late)
    assert report.late_streams == {"/state": pytest.approx(1.06)}
    assert set(report.stream_start_s) == {"/state", "/reference"}  # the streams of every tick from tick 0
    message = ("the recording missed the first ticks of some streams (/state from 1.060 s; the others from "
               "0.000 s): a recorder started by hand after tick 0 needs its place in sim_node's start_gate")
    assert f"warning:    {message}" in report.format()
    assert bag_cli.bag_check_command([str(complete), "--strict"]) == 0
    assert bag_cli.bag_check_command([str(late)]) == 0
    capsys.readouterr()
    assert bag_cli.bag_check_command([str(late), "--strict"]) == 1
    assert capsys.readouterr().err == f"quadpend bag check: {late}: {message}\n"


def test_analysis_of_synthetic_runs_matches_their_known_metrics(tmp_path):
    pd_bag, mpc_bag = tmp_path / "bag_pd", tmp_path / "bag_mpc"
    sig_pd = write_synthetic_run(pd_bag, 0.6, with_mpc=False)
    write_synthetic_run(mpc_bag, 0.2, with_mpc=True)
    out = tmp_path / "report"
    summary = analyze([mpc_bag, pd_bag], out, labels=["MPC-PD", "PD-PD"], animation_max_frames=8)

    expected_files = {"report.md", "report.html", "metrics.json", "metrics.csv", "animation.gif",
                      "theta2_all_runs.png"}
    for label, extra in (("MPC-PD", ["mpc_solve_time"]), ("PD-PD", [])):
        for name in ["path_xz", "theta2", "t1", "pitch", "theta1", "thrust", *extra]:
            expected_files.add(f"{label}_{name}.png")
    assert {p.name for p in out.iterdir()} == expected_files
    assert sorted(Path(p).name for p in summary["figures"]) == sorted(
        f for f in expected_files if f.endswith(".png")
    )

    data = json.loads((out / "metrics.json").read_text())
    pd, mpc = data["runs"]["PD-PD"], data["runs"]["MPC-PD"]
    assert pd["controller"] == "PD-PD" and mpc["controller"] == "MPC-PD"
    assert pd["metrics"]["max_abs_theta2_rad"] == pytest.approx(0.6, abs=1e-12)
    assert mpc["metrics"]["max_abs_theta2_rad"] == pytest.approx(0.2, abs=1e-12)
    assert data["swing_ratio_pd_pd_over_mpc_pd"] == pytest.approx(3.0, rel=1e-12) == summary["swing_ratio"]
    m = pd["metrics"]
    assert m["num_ticks"] == SYNTHETIC_TICKS and m["duration_s"] == pytest.approx(8.0)
    assert m["tracking_rmse_m"] == pytest.approx(0.0, abs=1e-12)  # the quadrotor sits on its reference
    assert m["path_rmse_m"] == pytest.approx(0.0, abs=1e-9)
    assert m["max_abs_pitch_deg"] == pytest.approx(math.degrees(0.1), rel=1e-12)
    assert m["max_thrust_n"] == 20.0
    assert m["saturated_share"] == pytest.approx(np.mean(sig_pd["command"] > 20.0), rel=0)
    after = sig_pd["t"] >= 3.0
    assert m["t1z_min_after_transient_n"] == pytest.approx(np.min(sig_pd["t1z"][after]), rel=1e-12)
    assert m["t1z_max_after_transient_n"] == pytest.approx(np.max(sig_pd["t1z"][after]), rel=1e-12)
    assert m["mpc_solve_time_mean_s"] is None
    solves = 1e-3 * (1 + np.arange(81) % 5)  # one solve every 10 ticks, 1..5 ms cycling
    assert mpc["metrics"]["mpc_solve_time_mean_s"] == pytest.approx(np.mean(solves), rel=1e-12)
    assert mpc["metrics"]["mpc_solve_time_max_s"] == pytest.approx(5e-3, rel=1e-12)
    assert pd["paper_max_abs_theta2_rad"] == 0.61 and mpc["paper_max_abs_theta2_rad"] == 0.23

    with (out / "metrics.csv").open() as stream:
        rows = {row["label"]: row for row in csv.DictReader(stream)}
    assert float(rows["PD-PD"]["max_abs_theta2_rad"]) == pytest.approx(0.6, abs=1e-12)
    assert rows["PD-PD"]["mpc_solve_time_mean_s"] == ""

    report = (out / "report.md").read_text()
    assert "0.61" in report and "0.23" in report and "ratio PD-PD / MPC-PD: 3.00" in report
    for name in re.findall(r"\]\(([^)]+)\)", report):
        assert (out / name).is_file(), name
    from PIL import Image

    with Image.open(out / "animation.gif") as gif:
        assert gif.n_frames == 8
    assert summary["table_markdown"] in report


def test_the_path_figure_names_the_configured_parabola(tmp_path, monkeypatch):
    from quadpend_sim.bag import analysis

    text = PAPER_CONFIG.read_text().replace("parabola_quadratic_coeff: -0.066",
                                            "parabola_quadratic_coeff: -0.05")
    assert "parabola_quadratic_coeff: -0.05" in text
    bag = tmp_path / "bag"
    write_synthetic_run(bag, 0.3, with_mpc=False, config_yaml=text)
    labels: list[str] = []
    path_spec = analysis._path_spec

    def recording_path_spec(run):
        spec = path_spec(run)
        labels.extend(curve.label for curve in spec.curves)
        return spec

    monkeypatch.setattr(analysis, "_path_spec", recording_path_spec)
    analyze([bag], tmp_path / "out", labels=["run"], animation=False)
    assert "planned path z = 2x − 0.05x²" in labels, labels


@pytest.mark.parametrize(
    ("config_yaml", "note"),
    [("", "configuration is missing"), ("a: [unclosed", "configuration is not usable")],
)
def test_analysis_falls_back_to_paper_yaml_when_the_bag_has_no_usable_config(tmp_path, config_yaml, note):
    bag = tmp_path / "bag"
    write_synthetic_run(bag, 0.4, with_mpc=False, with_clock=False, config_yaml=config_yaml)
    summary = analyze([bag], tmp_path / "out", animation=False)
    assert summary["runs"]["bag"]["metrics"]["max_abs_theta2_rad"] == pytest.approx(0.4, abs=1e-12)
    assert summary["animation"] is None and not (tmp_path / "out" / "animation.gif").exists()
    assert any(note in text for text in summary["runs"]["bag"]["notes"])
    assert note in (tmp_path / "out" / "report.md").read_text()


# -------------------------------------------------------------------------------------- replay


@pytest.mark.parametrize("with_clock", [True, False])
def test_replay_republishes_the_recorded_messages_with_clock(tmp_path, context, executor, with_clock):
    from nav_msgs.msg import Path as PathMsg
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock

    from quadpend_msgs.msg import VehicleState
    from quadpend_sim.bag.replay import replay
    from quadpend_sim.ros.qos import LATCHED_QOS

    bag = tmp_path / "bag"
    write_synthetic_run(bag, 0.3, with_mpc=False, with_clock=with_clock)
    start_s = 0.0 if with_clock else 2.0
    node = rclpy.create_node("replay_listener", context=context)
    sim_time = rclpy.create_node(
        "replay_sim_time", context=context, parameter_overrides=[Parameter("use_sim_time", value=True)]
    )
    executor.add_node(node)
    executor.add_node(sim_time)
    states, paths, clocks = [], [], []
    node.create_subscription(VehicleState, "state", states.append, QoSProfile(depth=5000))
    node.create_subscription(PathMsg, "planned_path", paths.append, LATCHED_QOS)
    node.create_subscription(
        Clock,
        "/clock",
        lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec),
        QoSProfile(depth=5000),
    )
    result: dict = {}

    def play():
        try:
            result.update(
                replay(
                    bag,
                    rate=20.0,
                    topics=["state", "planned_path"],
                    start_s=start_s,
                    wait_for_subscribers=1,
                    context=context,
                )
            )
        except BaseException as error:  # reported by the wait below
            result["error"] = repr(error)

    thread = threading.Thread(target=play)
    thread.start()
    skipped = round(start_s / 0.01)
    expected_states = SYNTHETIC_TICKS - skipped
    if with_clock:
        # the recorded /clock (simulation time 0 .. 8 s) goes out as recorded
        expected_clocks = [k * TICK_NS for k in range(SYNTHETIC_TICKS)]
    else:
        # no /clock in the bag: before each replayed message, a clock with its bag timestamp
        receive = [t for t, _, _ in read_raw(bag, ["/state", "/planned_path"]).messages]
        first_kept = receive[0] + int(start_s * 1e9)
        expected_clocks = sorted({t for t in receive if t >= first_kept} | {receive[0]})
    try:
        wait_for(
            lambda: (
                "error" in result
                or (
                    not thread.is_alive()
                    and len(states) == expected_states
                    and len(paths) == 1
                    and len(clocks) == len(expected_clocks)
                )
            ),
            SPIN_TIMEOUT_S * 2,
            spinner(executor),
            f"{expected_states} replayed states and {len(expected_clocks)} clocks",
        )
    finally:
        thread.join(timeout=SPIN_TIMEOUT_S)
    assert "error" not in result, result["error"]
    assert result["/state"] == expected_states and result["/planned_path"] == 1
    recorded = read_run(bag)
    assert [m.tick for m in states] == recorded.state.tick[skipped:].tolist()
    np.testing.assert_array_equal([m.pendulum_angles[1] for m in states], recorded.state.state[skipped:, 7])
    assert len(paths[0].poses) == 50
    assert clocks == expected_clocks
    final = expected_clocks[-1]
    wait_for(
        lambda: sim_time.get_clock().now().nanoseconds == final,
        SPIN_TIMEOUT_S,
        spinner(executor),
        "the sim-time node to follow /clock",
    )


def test_the_replay_waits_for_subscribers_of_its_volatile_topics_only(tmp_path, context):
    """--wait-for-subscribers: a latched topic (planned_path, the run info, which quadpend's recorder takes from its
    own run and never subscribes) reaches a later subscriber anyway, so the wait is for the volatile ones; a
    recorder started first then gets tick 0."""
    from quadpend_msgs.msg import VehicleState
    from quadpend_sim.bag.replay import ReplayNode
    from quadpend_sim.ros.qos import STREAM_QOS

    bag = tmp_path / "bag"
    write_synthetic_run(bag, 0.3, with_mpc=False, with_clock=True)
    raw = read_raw(bag, ["/state", "/planned_path"])
    listener = rclpy.create_node("replay_listener", context=context)
    node = ReplayNode(raw, ["/state", "/planned_path"], publish_clock=True, context=context)
    try:
        listener.create_subscription(VehicleState, "state", lambda _: None, STREAM_QOS)
        node.wait_for_subscribers(1, 5.0)  # nobody reads planned_path (or /clock)
        with pytest.raises(BagError, match=r"/state has 1 subscribers after 0\.2 s, waited for 2"):
            node.wait_for_subscribers(2, 0.2)
    finally:
        node.destroy_node()
        listener.destroy_node()


@pytest.mark.parametrize("loop", [False, True])
def test_a_ctrl_c_of_replay_exits_130_unless_it_ends_a_loop(tmp_path, ros_env, loop):
    """A replay cut short says so (130, one line); a loop, which only Ctrl-C ends, ends with 0 and its counts."""
    import time

    bag = _good_bag(tmp_path / "bag")  # 20 states over 0.19 s: 19 s at --rate 0.01
    command = ["quadpend", "replay", str(bag), "--topics", "state", "--rate", "0.01", *(["--loop"] if loop else [])]
    proc = subprocess.Popen(command, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        time.sleep(4.0)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    if loop:
        assert proc.returncode == 0 and out.startswith("quadpend replay: published "), (out, err)
    else:
        assert proc.returncode == 130 and err.strip().splitlines()[-1] == "quadpend replay: interrupted", (out, err)


def test_replay_and_record_commands_reject_bad_arguments(tmp_path, capsys):
    bag = _good_bag(tmp_path / "bag")
    assert bag_cli.replay_command([str(bag), "--rate", "0"]) == 1
    assert capsys.readouterr().err.strip() == "quadpend replay: rate must be a finite number > 0, got 0.0"
    assert bag_cli.replay_command([str(bag), "--topics", "nope"]) == 1
    assert capsys.readouterr().err.strip().startswith("quadpend replay: no topic 'nope' in the bag")
    assert bag_cli.replay_command([str(bag), "--topics", "state", "--start", "1"]) == 1  # 20 states: 0.19 s
    assert capsys.readouterr().err.strip() == ("quadpend replay: start_s 1.0 is beyond the end of the replayed "
                                               "messages (0.190 s)")
    assert bag_cli.replay_command([str(bag), "--topics", "state", "--start", "0.19", "--loop"]) == 1  # no pause
    assert capsys.readouterr().err.strip() == ("quadpend replay: nothing to loop: the replayed messages from "
                                               "start_s 0.19 on span 0 s")
    assert bag_cli.replay_command([str(bag), "--wait-for-subscribers", "-1"]) == 1
    assert capsys.readouterr().err.strip() == "quadpend replay: wait_for_subscribers must be an integer >= 0, got -1"
    assert bag_cli.replay_command([str(bag), "--port", "9000"]) == 1
    assert capsys.readouterr().err.strip() == "quadpend replay: --port needs --foxglove"
    assert bag_cli.record_command(["--out", str(tmp_path / "ns"), "--namespace", "1bad"]) == 1
    assert capsys.readouterr().err.strip().startswith("quadpend record: --namespace '1bad': a ROS namespace is")
    assert bag_cli.replay_command([str(tmp_path / "missing")]) == 1
    assert (
        capsys.readouterr().err.strip() == f"quadpend replay: {tmp_path / 'missing'}: no such bag directory"
    )
    assert bag_cli.record_command(["--out", str(bag)]) == 1
    assert (
        capsys.readouterr().err.strip() == f"quadpend record: {bag} already exists; refusing to overwrite "
        "(choose a new bag directory)"
    )
    assert bag_cli.bag_check_command([str(bag)]) == 0
    assert "closed cleanly" in capsys.readouterr().out
