"""Named QoS profiles of the quadpend graph (one place, so publishers, subscribers and the recorder agree)."""

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# State, measurement, references, setpoints and inputs: every message matters in lockstep (the
# simulator waits for the command of each tick), so reliable; depth covers a burst of a few ticks.
# Transient local: a reader whose match completes just after a message went out (discovery races at
# start-up) still receives it from the writer's history, so no node misses tick 0.
STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=50,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

# The planned path is published once; late joiners (a visualiser, the recorder) still get it.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

# Visualisation (markers, flown path, predicted path): losing one is harmless.
VIS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# /clock as rclpy's own time source subscribes to it.
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def with_deadline(profile: QoSProfile, period_s: float) -> QoSProfile:
    """Copy of ``profile`` with a deadline, to notice a periodic stream missing its period."""
    return QoSProfile(
        history=profile.history,
        depth=profile.depth,
        reliability=profile.reliability,
        durability=profile.durability,
        deadline=Duration(nanoseconds=int(round(period_s * 1e9))),
    )
