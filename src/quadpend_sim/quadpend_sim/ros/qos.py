"""The QoS table of the quadpend graph: one place, so publishers, subscribers, the recorder and the bag
metadata agree.

The table (:data:`TABLE`) is plain data in rosbag2's ``offered_qos_profiles`` spelling, so the bag tools read
it without rclpy; the rclpy profiles (``STREAM_QOS``, ...) are built from it on first use.

Every stream topic is reliable and **volatile**, so the ROS tools with their default QoS (``ros2 topic
echo/pub``: reliable, volatile, depth 10) talk to it, a late subscriber never receives an earlier run's
messages, and a restarted simulator starts from a clean graph. That a reader matched late loses nothing is the
start gate's job: sim_node publishes tick 0 only once every publisher of the graph reports its own matched
subscriptions (``quadpend_sim.ros.readiness``, docs/reliability.md).
"""

from __future__ import annotations

from dataclasses import dataclass

# Keep-last depth of the per-tick writers. Not a history for late joiners (the writers are volatile): the
# samples a reliable writer keeps until every matched reader acknowledged them. A reader busy for longer than
# this many ticks (the recorder flushing to a slow disk) would lose the oldest ones; 1000 ticks is 10 s at
# 100 Hz, about 3 s of a lockstep run. VehicleState is ~0.5 kB, so ~0.5 MB per writer.
STREAM_DEPTH = 1000


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as rosbag2 metadata stores it (lower-case policy names of ``offered_qos_profiles``)."""

    history: str
    depth: int
    reliability: str
    durability: str

    def to_rosbags(self):
        """The rosbags :class:`~rosbags.interfaces.Qos` (deadline, lifespan, lease: 0 = default/infinite)."""
        from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

        zero = QosTime(0, 0)
        return Qos(
            QosHistory[self.history.upper()],
            self.depth,
            QosReliability[self.reliability.upper()],
            QosDurability[self.durability.upper()],
            zero,
            zero,
            QosLiveliness.SYSTEM_DEFAULT,
            zero,
            False,
        )

    def to_rclpy(self):
        """The rclpy :class:`~rclpy.qos.QoSProfile`."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        return QoSProfile(
            history=HistoryPolicy[self.history.upper()],
            depth=self.depth,
            reliability=ReliabilityPolicy[self.reliability.upper()],
            durability=DurabilityPolicy[self.durability.upper()],
        )


TABLE: dict[str, QosSpec] = {
    # state, measurement, references, setpoints, inputs, MPC diagnostics: every message matters in lockstep
    # (the simulator waits for the command of each tick), so reliable
    "stream": QosSpec("keep_last", STREAM_DEPTH, "reliable", "volatile"),
    # published once (planned_path, recorder/ready, match reports); late joiners still get the latest
    "latched": QosSpec("keep_last", 1, "reliable", "transient_local"),
    # visualisation and diagnostics: losing one is harmless
    "vis": QosSpec("keep_last", 10, "reliable", "volatile"),
    # /clock: rclpy's time source subscribes best effort, depth 1, which a reliable writer serves; the depth
    # is for the recorder as for the streams
    "clock": QosSpec("keep_last", STREAM_DEPTH, "reliable", "volatile"),
    # a viewer's reader of a stream it samples (the live view): the newest message only, never acknowledged,
    # so that the writer neither waits for it nor resends to it
    "latest": QosSpec("keep_last", 1, "best_effort", "volatile"),
}

_RCLPY_NAMES = {"STREAM_QOS": "stream", "LATCHED_QOS": "latched", "VIS_QOS": "vis", "CLOCK_QOS": "clock",
                "LATEST_QOS": "latest"}
_built: dict = {}


def profile(name: str):
    """The rclpy profile of a :data:`TABLE` entry (built once)."""
    if name not in _built:
        _built[name] = TABLE[name].to_rclpy()
    return _built[name]


def __getattr__(attribute: str):
    # STREAM_QOS, LATCHED_QOS, VIS_QOS, CLOCK_QOS, LATEST_QOS: built on first access, so the table needs no rclpy
    if attribute in _RCLPY_NAMES:
        return profile(_RCLPY_NAMES[attribute])
    raise AttributeError(f"module {__name__!r} has no attribute {attribute!r}")
