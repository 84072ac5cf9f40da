"""recorder_node: record the topics of a run to a rosbag2/MCAP bag (raw CDR, no deserialisation).

Each topic gets a raw subscription (``raw=True``: the callback receives the serialized bytes) with the
reliability and durability its publishers offer (quadpend_sim.ros.qos; transient local for ``planned_path``, so
the recorder still receives a path published before it started) and a deep history (``queue_depth``): DDS
acknowledges a sample once it is in that history, so a burst waits there instead of being overwritten
in the publisher's keep-last queue while Python is busy. Each message is written with its receive time
(the node clock: wall time, or /clock time with ``use_sim_time``).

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
import importlib
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.task import Future
from std_msgs.msg import Bool

from quadpend_sim.bag.writer import BagWriter, QosSpec, TopicSpec, select_topics
from quadpend_sim.errors import ConfigError
from quadpend_sim.ros.node_support import ParameterBinding, run_node
from quadpend_sim.ros.qos import CLOCK_QOS, LATCHED_QOS, STREAM_QOS, VIS_QOS
from quadpend_sim.ros.readiness import MatchReporter

#: bag_writer's profile names -> the profiles the publishers use.
PROFILES = {"stream": STREAM_QOS, "latched": LATCHED_QOS, "vis": VIS_QOS, "clock": CLOCK_QOS}
TOPIC_READY = "recorder/ready"
TOPIC_STATUS = "recorder/status"
# After a stop request: keep taking messages until none arrived for this long (or the cap passed).
_DRAIN_QUIET_S = 0.05
_DRAIN_MAX_S = 2.0
EXIT_WRITE_ERROR = 2


def _positive_number(name: str, value) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ConfigError(f"recorder_node.{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class RecorderSettings:
    """The ``recorder_node`` section of config/paper.yaml."""

    output_dir: str = field(
        metadata={
            "description": "bag directory to create, must not exist; '' = "
            "quadpend_<YYYY_MM_DD-HH_MM_SS> in the working directory (path)"
        }
    )
    topics: tuple[str, ...] = field(
        metadata={
            "description": "topics to record, relative to the namespace (docs/recording.md), or [all] (names)"
        }
    )
    run_info: str = field(metadata={"description": "the run's resolved configuration as YAML text (text)"})
    run_info_path: str = field(
        metadata={
            "description": "file holding the run's resolved configuration; "
            "at most one of run_info, run_info_path (path)"
        }
    )
    queue_depth: int = field(metadata={"description": "history depth of each subscription, >= 1 (messages)"})
    flush_period_s: float = field(
        metadata={
            "description": "close the MCAP chunk and flush the file this "
            "often; bounds the loss when killed (s)"
        }
    )
    status_period_s: float = field(metadata={"description": "period of recorder/status (s)"})
    ready_file: str = field(metadata={"description": "file written once recording; '' = none (path)"})

    def __post_init__(self) -> None:
        for name in ("output_dir", "run_info", "run_info_path", "ready_file"):
            if not isinstance(getattr(self, name), str):
                raise ConfigError(f"recorder_node.{name} must be a string, got {getattr(self, name)!r}")
        select_topics(self.topics)
        if self.run_info and self.run_info_path:
            raise ConfigError(
                "recorder_node: set run_info or run_info_path, not both "
                f"(run_info_path={self.run_info_path!r})"
            )
        if (
            isinstance(self.queue_depth, bool)
            or not isinstance(self.queue_depth, int)
            or self.queue_depth < 1
        ):
            raise ConfigError(f"recorder_node.queue_depth must be an integer >= 1, got {self.queue_depth!r}")
        _positive_number("flush_period_s", self.flush_period_s)
        _positive_number("status_period_s", self.status_period_s)


SCHEMA = [(RecorderSettings, "")]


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
        super().__init__("recorder_node", **node_kwargs)
        self.match_reporter = MatchReporter(self)  # first: see quadpend_sim.ros.readiness
        self.params = ParameterBinding(self, "recorder_node", SCHEMA)
        self.settings: RecorderSettings = self.params.build(RecorderSettings)
        specs = select_topics(self.settings.topics)
        config_yaml, source = self._run_info()
        if self.settings.ready_file and not Path(self.settings.ready_file).parent.is_dir():
            raise ConfigError(
                f"recorder_node.ready_file: directory of {self.settings.ready_file} does not exist"
            )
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
        try:
            for spec in specs:
                self._subscribe(spec, clock)
        except BaseException:
            self.writer.close()
            raise
        self.ready_pub = self.create_publisher(Bool, TOPIC_READY, LATCHED_QOS)
        self.status_pub = self.create_publisher(DiagnosticArray, TOPIC_STATUS, VIS_QOS)
        self.create_timer(self.settings.flush_period_s, self._flush)
        self.create_timer(self.settings.status_period_s, self.publish_status)
        self.ready_pub.publish(Bool(data=True))
        if self.settings.ready_file:
            ready = Path(self.settings.ready_file)
            tmp = ready.with_name(ready.name + ".tmp")
            tmp.write_text(f"{self.bag_path.resolve()}\n")
            tmp.replace(ready)
        self.get_logger().info(f"recording {len(specs)} topics to {self.bag_path}")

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
        connection = self.writer.add_topic(topic, spec.msgtype, qos_spec(profile))
        write = self.writer.write

        def on_message(data: bytes) -> None:
            if self.write_error is not None:
                return
            try:
                write(connection, clock.now().nanoseconds, data)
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

    def _failed(self, error: OSError) -> None:
        """A full disk or a file-size limit: stop recording; what was flushed before stays readable."""
        self.write_error = (f"cannot write {self.bag_path}: {error.strerror or error} "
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
            name="recorder_node",
            message=f"recording to {self.bag_path}",
            hardware_id="quadpend_sim",
        )
        counts = self.counts
        values = []
        for topic, subscription in self._recorded.items():
            values.append(KeyValue(key=f"{topic}:count", value=str(counts[topic])))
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
        except OSError as error:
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
