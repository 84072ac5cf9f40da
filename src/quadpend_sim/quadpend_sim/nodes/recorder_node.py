"""recorder_node: record the topics of a run to a rosbag2/MCAP bag (raw CDR, no deserialisation).

Each topic gets a raw subscription (``raw=True``: the callback receives the serialized bytes) with the
reliability and durability its publishers offer (quadpend_sim.ros.qos; transient local for ``planned_path``, so
the recorder still receives a path published before it started) and a deep history (``queue_depth``): DDS
acknowledges a sample once it is in that history, so a burst waits there instead of being overwritten
in the publisher's keep-last queue while Python is busy. Log time: with ``use_sim_time`` (a lockstep run) a
stamped message is written at its header stamp, the simulated time it describes, so that playback (Foxglove,
``ros2 bag play``) shows the run as simulated rather than as DDS delivered it (a burst of the first ticks
would otherwise share one /clock time); unstamped messages, and every message on the wall clock, are written
with their receive time (the node clock).

Ready signal (for launchers and tests): once the bag is open, the run info written and every subscription
created, the node publishes ``recorder/ready`` (std_msgs/Bool ``true``, transient local, so a late
subscriber still sees it) and, if ``ready_file`` is set, writes that file (holding the bag path). It
publishes ``recorder/status`` (diagnostic_msgs/DiagnosticArray: per topic the message count and the number
of matched publishers) every ``status_period_s``. On SIGINT/SIGTERM it drains what DDS already delivered,
closes the bag (summary, footer, metadata.yaml), logs the per-topic counts, publishes ``recorder/ready``
``false`` and exits 0.
"""

from __future__ import annotations

import datetime as _dt
import functools
import importlib
import sys
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.task import Future
from std_msgs.msg import Bool

from quadpend_sim.bag.writer import (
    CLOCK_TOPIC,
    BagWriter,
    QosSpec,
    TopicSpec,
    cdr_stamp_ns,
    is_stamped,
    select_topics,
)
from quadpend_sim.errors import BagError, ConfigError
from quadpend_sim.ros.node_support import (
    ParameterBinding,
    check_ready_file,
    node_options,
    run_node,
    timer_callback,
    write_ready_file,
)
from quadpend_sim.ros.qos import CLOCK_QOS, LATCHED_QOS, STREAM_QOS, VIS_QOS
from quadpend_sim.ros.readiness import MatchReporter
from quadpend_sim.settings.schema import RecorderNodeParameters

#: bag_writer's profile names -> the profiles the publishers use.
PROFILES = {"stream": STREAM_QOS, "latched": LATCHED_QOS, "vis": VIS_QOS, "clock": CLOCK_QOS}
TOPIC_READY = "recorder/ready"
TOPIC_STATUS = "recorder/status"
# After a stop request: keep taking messages until none arrived for this long (or the cap passed). Over two of
# the writers' 100 ms heartbeat periods (config/fastdds.xml): a sample this reader missed holds back every later
# one of its topic until the writer's next heartbeat has it repaired.
_DRAIN_QUIET_S = 0.25
_DRAIN_MAX_S = 2.0
EXIT_WRITE_ERROR = 2


#: the flush and status periods restart their timers when changed; what is recorded and where is fixed
#: once the bag is open
LIVE_PARAMETERS = ("flush_period_s", "status_period_s")


def message_class(msgtype: str):
    """The rclpy message class of ``pkg/msg/Name``."""
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def qos_spec(profile: QoSProfile) -> QosSpec:
    """The rosbag2 ``offered_qos_profiles`` entry of an rclpy profile."""
    return QosSpec(
        profile.history.name.lower(),
        profile.depth,
        profile.reliability.name.lower(),
        profile.durability.name.lower(),
    )


def subscription_qos(profile: QoSProfile, depth: int) -> QoSProfile:
    """The publisher's reliability and durability (so the two match) with a deeper keep-last history."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(depth, profile.depth),
        reliability=profile.reliability,
        durability=profile.durability,
    )


def default_output_dir() -> str:
    return _dt.datetime.now().strftime("quadpend_%Y_%m_%d-%H_%M_%S")


class RecorderNode(Node):
    """Records the selected topics to a new bag; ``counts`` holds the messages written per topic.

    Keyword arguments go to :class:`rclpy.node.Node` (``parameter_overrides``, ``context``, ``namespace``...).
    """

    def __init__(self, **node_kwargs) -> None:
        super().__init__("recorder_node", **node_options(**node_kwargs))
        self.match_reporter = MatchReporter(self)  # first: see quadpend_sim.ros.readiness
        self.params = ParameterBinding(self, "recorder_node", RecorderNodeParameters, live=LIVE_PARAMETERS)
        self.settings = self.params.settings
        specs = select_topics(self.settings.topics)
        config_yaml, source = self._run_info()
        check_ready_file("recorder_node", self.settings.ready_file)
        self.bag_path = Path(self.settings.output_dir or default_output_dir())
        clock = self.get_clock()
        self.writer = BagWriter(
            self.bag_path,
            config_yaml=config_yaml,
            config_source=source,
            start_time_ns=clock.now().nanoseconds,
        )
        self.finished = False
        self.write_error: str | None = None  # set when the disk refuses a write; the node then stops
        self.done_future = Future()  # completed by a write error (run_node then closes the node)
        self._recorded: dict[str, object] = {}
        # sim time = lockstep: log stamped messages at their stamp (module docstring)
        self._log_at_stamp = bool(self.get_parameter("use_sim_time").value)
        try:
            for spec in specs:
                self._subscribe(spec, clock)
        except BaseException:
            self.writer.close()
            raise
        self.ready_pub = self.create_publisher(Bool, TOPIC_READY, LATCHED_QOS)
        self.status_pub = self.create_publisher(DiagnosticArray, TOPIC_STATUS, VIS_QOS)
        # the node's clock: in lockstep (use_sim_time) a flush period counts simulated seconds, so a killed
        # recorder loses at most that much of the run however fast the graph flies (use_sim_time set in realtime,
        # where nothing publishes /clock, leaves the flushes to close())
        self.flush_timer = self.create_timer(self.settings.flush_period_s, timer_callback(self._flush))
        self.status_timer = self.create_timer(self.settings.status_period_s, timer_callback(self.publish_status))
        self.params.on_change(self.apply_periods)
        self.ready_pub.publish(Bool(data=True))
        if self.settings.ready_file:
            try:
                write_ready_file("recorder_node", self.settings.ready_file, str(self.bag_path.resolve()))
            except ConfigError:
                self.writer.close()  # a closed, empty bag rather than one without its summary
                raise
        self.get_logger().info(f"recording {len(specs)} topics to {self.bag_path}")

    def apply_periods(self, settings: RecorderNodeParameters) -> None:
        """A changed flush or status period restarts its timer."""
        old, self.settings = self.settings, settings
        if settings.flush_period_s != old.flush_period_s:
            self.destroy_timer(self.flush_timer)
            self.flush_timer = self.create_timer(settings.flush_period_s, timer_callback(self._flush))
        if settings.status_period_s != old.status_period_s:
            self.destroy_timer(self.status_timer)
            self.status_timer = self.create_timer(settings.status_period_s, timer_callback(self.publish_status))

    def _run_info(self) -> tuple[str, str]:
        if self.settings.run_info:
            return self.settings.run_info, "parameter run_info"
        if self.settings.run_info_path:
            path = Path(self.settings.run_info_path)
            try:
                return path.read_text(), str(path)
            except OSError as error:
                raise ConfigError(
                    f"recorder_node.run_info_path: cannot read {path}: {error.strerror}"
                ) from None
        return "", "none given"

    def _subscribe(self, spec: TopicSpec, clock) -> None:
        profile = PROFILES[spec.qos_profile]
        topic = self.resolve_topic_name(spec.name)
        add_topic = functools.partial(self.writer.add_topic, topic, spec.msgtype, qos_spec(profile))
        # /clock joins the bag with its first message, as rosbag2 adds a topic once it has a publisher: nothing
        # publishes it in a realtime run, and an empty /clock would read as a recorded clock (ros2 bag play --clock)
        connection = None if spec.name == CLOCK_TOPIC else add_topic()
        write = self.writer.write
        msgtype = spec.msgtype if self._log_at_stamp and is_stamped(spec.msgtype) else None

        def on_message(data: bytes) -> None:
            nonlocal connection
            if self.write_error is not None:
                return
            stamp_ns = cdr_stamp_ns(data, msgtype) if msgtype is not None else None
            try:
                if connection is None:
                    connection = add_topic()
                write(connection, clock.now().nanoseconds if stamp_ns is None else stamp_ns, data)
            except OSError as error:
                self._failed(error)

        self._recorded[topic] = self.create_subscription(
            message_class(spec.msgtype),
            spec.name,
            on_message,
            subscription_qos(profile, self.settings.queue_depth),
            raw=True,
        )

    def _flush(self) -> None:
        if self.write_error is None:
            try:
                self.writer.flush()
            except OSError as error:
                self._failed(error)

    def _failed(self, error: Exception) -> None:
        """A full disk or a file-size limit: stop recording; what was flushed before stays readable."""
        self.write_error = (f"cannot write {self.bag_path}: {getattr(error, 'strerror', None) or error} "
                            f"({sum(self.counts.values())} messages recorded before)")
        if not self.done_future.done():
            self.done_future.set_result(EXIT_WRITE_ERROR)

    @property
    def exit_code(self) -> int:
        return EXIT_WRITE_ERROR if self.write_error is not None else 0

    def close(self, executor) -> None:
        """run_node's last step (a stop request or a write error): drain what DDS delivered, close the bag."""
        self.finish(executor if self.context.ok() and self.write_error is None else None)
        if self.write_error is not None:
            print(f"recorder_node: {self.write_error}", file=sys.stderr)

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per (fully qualified) topic."""
        return self.writer.counts

    def publish_status(self) -> None:
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK,
            name=self.get_name(),
            message=f"recording to {self.bag_path}",
            hardware_id="quadpend_sim",
        )
        counts = self.counts
        values = []
        for topic, subscription in self._recorded.items():
            values.append(KeyValue(key=f"{topic}:count", value=str(counts.get(topic, 0))))
            values.append(KeyValue(key=f"{topic}:publishers", value=str(subscription.get_publisher_count())))
        status.values = values
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.status_pub.publish(array)

    def finish(self, executor=None) -> dict[str, int]:
        """Take what DDS already delivered (with ``executor``), close the bag, log the counts. Idempotent."""
        if self.finished:
            return self.counts
        if executor is not None:
            started = last_change = time.monotonic()
            total = sum(self.counts.values())
            while (
                time.monotonic() - last_change < _DRAIN_QUIET_S and time.monotonic() - started < _DRAIN_MAX_S
            ):
                executor.spin_once(timeout_sec=_DRAIN_QUIET_S)
                now_total = sum(self.counts.values())
                if now_total != total:
                    total, last_change = now_total, time.monotonic()
        for subscription in self._recorded.values():
            self.destroy_subscription(subscription)
        self.finished = True
        counts = self.counts
        try:
            self.writer.close()
        except (OSError, BagError) as error:  # BagError: the writer's own report of a failed close
            if self.write_error is None:
                self._failed(error)
            self.get_logger().error(f"{self.write_error}; the bag is not closed cleanly")
            return counts
        summary = ", ".join(f"{topic} {count}" for topic, count in counts.items())
        self.get_logger().info(f"closed {self.bag_path}: {sum(counts.values())} messages ({summary})")
        if self.context.ok():
            self.ready_pub.publish(Bool(data=False))
        return counts


def main(args=None) -> int:
    return run_node(RecorderNode, "recorder_node", args)


if __name__ == "__main__":
    sys.exit(main())
