"""trajectory_node: serves the paper's parabola z = 2x - 0.066x^2 (Section 4.1) with a chosen time law.

For every ``state`` tick it publishes ``reference`` (quadpend_msgs/TrajectoryReference, the point at t_k)
and ``reference_horizon`` (quadpend_msgs/ReferenceHorizon, N + 1 points spaced ``horizon.dt_s`` from t_k,
the MPC preview), both stamped with the tick, so the graph stays in lockstep. It publishes the planned
path once on ``planned_path`` (nav_msgs/Path, transient local: late joiners get it) and answers
``sample_trajectory`` (quadpend_msgs/srv/SampleTrajectory).
"""

from __future__ import annotations

import sys

import numpy as np
from nav_msgs.msg import Path
from rclpy.node import Node

from quadpend_msgs.msg import ReferenceHorizon, TrajectoryReference, VehicleState
from quadpend_msgs.srv import SampleTrajectory
from quadpend_sim.errors import InputError
from quadpend_sim.guards import check_measurement
from quadpend_sim.reference.preview import preview_samples
from quadpend_sim.reference.trajectory import ParabolaTrajectory
from quadpend_sim.ros import adapters as ra
from quadpend_sim.ros import wire
from quadpend_sim.ros.node_support import ParameterBinding, node_options, run_node
from quadpend_sim.ros.qos import LATCHED_QOS, STREAM_QOS
from quadpend_sim.ros.readiness import MatchReporter
from quadpend_sim.settings.schema import TrajectoryNodeParameters, TrajectorySettings

#: applied at once (the next reference, and a new planned path); the tick and clock belong to the graph
LIVE_PARAMETERS = (*TrajectorySettings.model_fields, "horizon.", "planned_path_points")
#: The most times one ``sample_trajectory`` request may ask for: the answer is built on the executor that
#: publishes the references (about 30 µs a point), so a bigger one would hold back the stream (1000: 30 ms)
MAX_SAMPLE_TIMES = 1000


class TrajectoryNode(Node):
    """Publishes the reference and the MPC preview for each simulator tick."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("trajectory_node", **node_options(**node_kwargs))
        self.match_reporter = MatchReporter(self)  # first: see quadpend_sim.ros.readiness
        self.params = ParameterBinding(self, "trajectory_node", TrajectoryNodeParameters, live=LIVE_PARAMETERS)
        self.params.on_change(self.rebuild)
        self.rebuild(self.params.settings)
        self.reference_pub = self.create_publisher(TrajectoryReference, ra.TOPIC_REFERENCE, STREAM_QOS)
        self.horizon_pub = self.create_publisher(ReferenceHorizon, ra.TOPIC_HORIZON, STREAM_QOS)
        self.rejected_states = 0
        self.current_tick = 0  # of the newest state: the planned path is stamped in the streams' time base
        self.path_pub = self.create_publisher(Path, ra.TOPIC_PLANNED_PATH, LATCHED_QOS)
        # raw: only the tick is read, without converting the whole message (ros/wire.py)
        self.create_subscription(VehicleState, ra.TOPIC_STATE, self.on_state, STREAM_QOS, raw=True)
        self.create_service(SampleTrajectory, ra.SERVICE_SAMPLE, self.on_sample)
        self.publish_planned_path()

    def rebuild(self, settings: TrajectoryNodeParameters) -> None:
        self.node_settings = settings
        self.horizon = settings.horizon
        self.trajectory = ParabolaTrajectory(settings)
        self.tick_ns = round(self.node_settings.tick_s * 1e9)
        if hasattr(self, "path_pub"):
            self.publish_planned_path()

    def on_state(self, data: bytes) -> None:
        try:
            tick, state = wire.read_state(data)
            check_measurement(ra.TOPIC_STATE, tick, state)  # a state from outside the run is answered by nobody
        except InputError as error:
            self.rejected_states += 1
            self.get_logger().warning(f"{error}; rejected ({self.rejected_states} so far)", throttle_duration_sec=1.0)
            return
        self.current_tick = tick
        t_s = tick * self.node_settings.tick_s
        samples = preview_samples(self.trajectory, t_s, self.horizon.dt_s, self.horizon.steps)
        points = wire.points_array(samples)
        stamp_ns = tick * self.tick_ns
        self.reference_pub.publish(wire.encode_reference(tick, stamp_ns, points[0], ra.WORLD_FRAME))
        self.horizon_pub.publish(wire.encode_horizon(tick, stamp_ns, self.horizon.dt_s, points, ra.WORLD_FRAME))

    def publish_planned_path(self) -> None:
        points = self.trajectory.planned_path(self.node_settings.planned_path_points)
        # the tick's time, as every stream's stamp (the clock would give wall time in realtime)
        self.path_pub.publish(ra.path_msg(points, ra.tick_stamp(self.current_tick, self.tick_ns)))

    def on_sample(self, request, response):
        times = np.asarray(request.times_s, dtype=float)
        if times.size > MAX_SAMPLE_TIMES:
            response.success = False
            response.message = (f"times_s may hold at most {MAX_SAMPLE_TIMES} times per request, got {times.size}; "
                                "ask in several requests")
            return response
        if not np.all(np.isfinite(times)):
            response.success = False
            response.message = f"times_s must be finite, got {float(times[~np.isfinite(times)][0])!r}"
            return response
        position, velocity, acceleration = self.trajectory.sample_many(times)
        response.points = [ra.trajectory_point(t, position[i], velocity[i], acceleration[i])
                           for i, t in enumerate(times.tolist())]
        response.success = True
        return response


def main(args=None) -> int:
    return run_node(TrajectoryNode, "trajectory_node", args)


if __name__ == "__main__":
    sys.exit(main())
