"""The part both outer-loop nodes share: inputs, tick synchronisation and the setpoint output.

``mpc_node`` and ``pd_position_node`` are drop-in replacements for each other: both subscribe to
``measurement`` (quadpend_msgs/VehicleState) and ``reference_horizon`` (quadpend_msgs/ReferenceHorizon)
and publish ``attitude_setpoint`` (quadpend_msgs/AttitudeSetpoint) once per tick.
"""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from quadpend_msgs.msg import AttitudeSetpoint as AttitudeSetpointMsg
from quadpend_msgs.msg import ReferenceHorizon, VehicleState
from quadpend_sim.ros import adapters as ra
from quadpend_sim.errors import InputError
from quadpend_sim.ros.qos import STREAM_QOS, VIS_QOS
from quadpend_sim.ros.readiness import MatchReporter
from quadpend_sim.ros.tick_sync import RunBoundary, TickSynchronizer
from rclpy.node import Node

from quadpend_control.controllers.setpoint import AttitudeSetpoint


class OuterLoopNode(Node):
    """Base of the outer-loop nodes; a subclass sets ``self.loop`` (an OuterLoop) and ``self.tick_ns``."""

    def __init__(self, node_name: str, **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        self.match_reporter = MatchReporter(self)  # first: see quadpend_sim.ros.readiness

    def setup_io(self, clock_mode: str) -> None:
        self.sync_mode = "lockstep" if clock_mode == "lockstep" else "latest"
        self.sync = TickSynchronizer(("measurement", "horizon"), self.sync_mode, trigger="measurement")
        self.runs = RunBoundary()
        self.rejected_inputs = 0
        self.measurement = np.empty(16)
        self.setpoint_pub = self.create_publisher(AttitudeSetpointMsg, ra.TOPIC_SETPOINT, STREAM_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, ra.TOPIC_DIAGNOSTICS, VIS_QOS)
        self.create_subscription(VehicleState, ra.TOPIC_MEASUREMENT,
                                 lambda m: self.on_input("measurement", m), STREAM_QOS)
        self.create_subscription(ReferenceHorizon, ra.TOPIC_HORIZON,
                                 lambda m: self.on_input("horizon", m), STREAM_QOS)

    def on_input(self, name: str, msg) -> None:
        if self.runs.new_run(name, msg.tick):
            self.start_new_run(msg.tick)
        ready = self.sync.add(name, msg.tick, msg)
        if ready is not None:
            self.process(*ready)

    def start_new_run(self, tick: int) -> None:
        """A restarted simulator: answer its run as a freshly started node would."""
        self.get_logger().info(f"new run from tick {tick}: controller restarted")
        self.sync = TickSynchronizer(("measurement", "horizon"), self.sync_mode, trigger="measurement")
        self.reset_loop()

    def reset_loop(self) -> None:
        """Rebuild ``self.loop`` (and whatever else a run accumulates) from the parameters; subclasses do."""
        raise NotImplementedError(f"{type(self).__name__} must rebuild its outer loop for a new run")

    def process(self, tick: int, msgs: dict) -> None:
        try:
            measurement = ra.msg_to_state(msgs["measurement"], self.measurement)
            if not np.isfinite(measurement).all():
                raise InputError(f"measurement of tick {msgs['measurement'].tick} has a non-finite value")
            horizon, accel = ra.horizon_to_planar(msgs["horizon"])
        except InputError as error:
            self.rejected_inputs += 1
            self.get_logger().warning(f"{error}; input rejected ({self.rejected_inputs} so far)",
                                      throttle_duration_sec=1.0)
            self.publish_status(DiagnosticStatus.WARN, str(error))
            return
        setpoint = self.compute(tick, measurement, horizon, accel)
        self.setpoint_pub.publish(ra.setpoint_to_msg(setpoint, tick, ra.tick_stamp(tick, self.tick_ns)))

    def compute(self, tick: int, measurement: np.ndarray, horizon: np.ndarray,
                accel: np.ndarray) -> AttitudeSetpoint:
        return self.loop.step(tick, measurement, horizon, accel)

    def publish_status(self, level: bytes, message: str, values: dict | None = None) -> None:
        status = DiagnosticStatus(level=level, name=self.get_name(), message=message, hardware_id="quadpend_control")
        items = {"rejected_inputs": self.rejected_inputs, **(values or {})}
        status.values = [KeyValue(key=k, value=str(v)) for k, v in items.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_pub.publish(array)
