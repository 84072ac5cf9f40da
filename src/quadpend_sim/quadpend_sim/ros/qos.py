"""Named QoS profiles of the quadpend graph (one place, so publishers, subscribers and the recorder agree)."""

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# History kept by every per-tick writer: a whole 40 s run at 100 Hz. DDS may match a reader (the recorder,
# a test listener, a visualiser) to a publisher seconds after both exist on the graph, on a loaded machine;
# with transient local durability and this depth such a reader still receives every message of the run
# from the writer's history, so a late match loses nothing. Fixed-size messages: ~2 MB per writer.
RUN_HISTORY_DEPTH = 4000

# State, measurement, references, setpoints and inputs: every message matters in lockstep (the
# simulator waits for the command of each tick), so reliable and transient local (see above).
STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=RUN_HISTORY_DEPTH,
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

# /clock: rclpy's time source subscribes volatile with depth 1, which a transient-local writer serves; the
# writer keeps the run's history for a late-matched recorder like the streams above.
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=RUN_HISTORY_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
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
