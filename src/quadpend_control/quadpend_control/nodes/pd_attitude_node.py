"""pd_attitude_node: the inner PD loop (paper Eq. 12) that turns attitude setpoints into U1-U4 at 100 Hz.

Subscribes ``measurement`` (quadpend_msgs/VehicleState) and ``attitude_setpoint``
(quadpend_msgs/AttitudeSetpoint); publishes ``control_inputs`` (quadpend_msgs/ControlInputs) for every
measurement tick. A TickSynchronizer pairs them: in lockstep the setpoint of the same tick is awaited, in
realtime the latest one is used. When the outer loop has been silent for ``setpoint_timeout_ticks`` ticks
the node flies a safe setpoint instead (level attitude, hold the altitude where the outer loop went
silent) and says so once.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from quadpend_control.controllers.pd_attitude import AttitudePD
from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_control.controllers.watchdog import SetpointWatchdog
from quadpend_control.settings import AttitudePDSettings, PdAttitudeNodeParameters, WatchdogSettings
from quadpend_msgs.msg import AttitudeSetpoint as AttitudeSetpointMsg
from quadpend_msgs.msg import ControlInputs, VehicleState
from quadpend_sim.errors import InputError
from quadpend_sim.guards import check_measurement, check_tick
from quadpend_sim.physics import kernels
from quadpend_sim.physics.rotors import RotorAllocator
from quadpend_sim.ros import adapters as ra
from quadpend_sim.ros import wire
from quadpend_sim.ros.node_support import ParameterBinding, node_options, run_node
from quadpend_sim.ros.qos import STREAM_QOS, VIS_QOS
from quadpend_sim.ros.readiness import MatchReporter
from quadpend_sim.ros.tick_sync import RunBoundary, TickSynchronizer

#: how long a closing node waits for the run's last setpoint (s)
LAST_SETPOINT_WAIT_S = 0.5
#: gains, law, watchdog and vehicle are rebuilt at the next tick; the tick and clock mode belong to the graph
LIVE_PARAMETERS = (*AttitudePDSettings.model_fields, *WatchdogSettings.model_fields, "vehicle.")


class PdAttitudeNode(Node):
    """Inner attitude/altitude PD loop node."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("pd_attitude_node", **node_options(**node_kwargs))
        self.match_reporter = MatchReporter(self)  # first: see quadpend_sim.ros.readiness
        self.params = ParameterBinding(self, "pd_attitude_node", PdAttitudeNodeParameters, live=LIVE_PARAMETERS)
        self.mode = self.params.settings
        self.lockstep = self.mode.clock_mode == "lockstep"
        self.tick_ns = round(self.mode.tick_s * 1e9)
        self.params.on_change(self.build_controller)
        self.runs = RunBoundary(dropped=lambda reason: self.reject(InputError(reason)))
        self.start_new_run()
        # ready the rotor kernels now: numba's JIT build loads machine code at a kernel's first call (about
        # 0.4 s), which inside the first tick makes a realtime run fly its first 50 ticks on the fail-safe
        kernels.compile_all()
        self.rejected_inputs = 0
        self.latest_tick = 0  # of the newest measurement: what the diagnostics are stamped with
        self.inputs_pub = self.create_publisher(ControlInputs, ra.TOPIC_INPUTS, STREAM_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, ra.TOPIC_DIAGNOSTICS, VIS_QOS)
        # raw: the state and the setpoint are read from the bytes, without converting the messages (ros/wire.py)
        self.create_subscription(VehicleState, ra.TOPIC_MEASUREMENT, self.on_measurement, STREAM_QOS, raw=True)
        self.create_subscription(AttitudeSetpointMsg, ra.TOPIC_SETPOINT, self.on_setpoint, STREAM_QOS, raw=True)

    def start_new_run(self) -> None:
        """The state one run accumulates, fresh (at start, and when a restarted simulator begins a new run)."""
        self.watchdog = SetpointWatchdog(self.params.settings)
        self.answered_tick = -1  # of the run's newest control_inputs
        self.sync = TickSynchronizer(("measurement", "setpoint"), "lockstep" if self.lockstep else "latest",
                                     trigger="measurement")
        self.build_controller(self.params.settings)

    def check_new_run(self, name: str, tick: int, replay) -> bool:
        """False when the input is held, outside the run (:meth:`RunBoundary.admit`); a new run restarts the
        controller and takes the held inputs that belong to it."""
        held = self.runs.admit(name, tick, replay, self.restart)
        if held is not None:  # counted as rejected when it is dropped, not if a new run takes it
            self.get_logger().warning(held, throttle_duration_sec=1.0)
        return held is None

    def restart(self, tick: int) -> None:
        self.get_logger().info(f"new run from tick {tick}: controller restarted")
        self.start_new_run()

    def build_controller(self, settings: PdAttitudeNodeParameters) -> None:
        """The controller, allocator and watchdog limit of ``settings`` (at start and after a runtime change)."""
        self.vehicle = settings.vehicle
        self.allocator = RotorAllocator(self.vehicle)
        self.controller = AttitudePD.from_settings(settings)
        self.watchdog.settings = settings  # keeps the watchdog's count of silent ticks

    def reject(self, error: Exception) -> None:
        self.rejected_inputs += 1
        self.get_logger().warning(f"{error}; input rejected ({self.rejected_inputs} so far)",
                                  throttle_duration_sec=1.0)

    def on_setpoint(self, data: bytes) -> None:
        tick, fields = wire.read_setpoint(data)
        try:  # before the new-run rule: a message from outside the run must not restart the loop
            check_tick(ra.TOPIC_SETPOINT, tick)
            setpoint = AttitudeSetpoint(**ra.checked_setpoint_fields(fields))
        except InputError as error:
            self.reject(error)
            return
        if not self.check_new_run("attitude_setpoint", tick, lambda: self.on_setpoint(data)):
            return
        self.watchdog.setpoint_received(tick)
        ready = self.sync.add("setpoint", tick, setpoint)
        if ready is not None:
            tick, inputs = ready
            self.respond(tick, inputs["measurement"], inputs["setpoint"])

    def on_measurement(self, data: bytes) -> None:
        tick, measurement = wire.read_state(data)
        try:  # before the new-run rule: a message from outside the run must not restart the loop
            check_measurement(ra.TOPIC_MEASUREMENT, tick, measurement)
        except InputError as error:
            self.reject(error)
            return
        self.check_new_run("measurement", tick, lambda: self.on_measurement(data))  # the leader: never held
        self.latest_tick = tick
        if self.watchdog.outer_loop_silent(tick):
            setpoint = self.watchdog.safe_setpoint(measurement, self.vehicle)
            if self.watchdog.just_tripped:
                self.get_logger().error(
                    f"no attitude_setpoint for {self.watchdog.settings.setpoint_timeout_ticks} ticks: "
                    f"holding level attitude at z = {setpoint.z_ref_m:.2f} m")
                self.publish_status(DiagnosticStatus.ERROR, "outer loop silent: safe setpoint")
            self.sync.skip(tick)  # answered by the fail-safe; a late setpoint of this tick is dropped
            self.respond(tick, measurement, setpoint)
            return
        ready = self.sync.add("measurement", tick, measurement)  # lockstep: waits for this tick's setpoint
        if ready is not None:
            tick, inputs = ready
            self.respond(tick, inputs["measurement"], inputs["setpoint"])

    def respond(self, tick: int, measurement: np.ndarray, setpoint: AttitudeSetpoint) -> None:
        self.answered_tick = tick
        inputs = self.controller.step(setpoint, measurement)
        allocation = self.allocator.allocate(inputs)
        self.inputs_pub.publish(wire.encode_inputs(inputs, allocation.rotor_speeds_sq, tick, tick * self.tick_ns,
                                                   ra.BODY_FRAME))

    def close(self, executor) -> None:
        """Before the node goes, in a lockstep run that reached its last tick: answer that tick, for at most
        :data:`LAST_SETPOINT_WAIT_S`. sim_node ends the run as it publishes the last state, without waiting for
        its command, so in a process shared with sim_node (``--composed control``) its measurement and setpoint
        may still be on their way; a process of its own outlives sim_node's end and answers it. A run stopped
        before (Ctrl-C, a divergence) has no last tick coming, and closes at once."""
        final = self.mode.final_tick
        deadline = time.monotonic() + LAST_SETPOINT_WAIT_S
        while (self.lockstep and final - 1 <= self.latest_tick and self.answered_tick < final
               and time.monotonic() < deadline and self.context.ok()):
            executor.spin_once(timeout_sec=0.01)

    def publish_status(self, level: bytes, message: str) -> None:
        status = DiagnosticStatus(level=level, name=self.get_name(), message=message, hardware_id="quadpend_control")
        status.values = [KeyValue(key="rejected_inputs", value=str(self.rejected_inputs)),
                         KeyValue(key="safe_setpoint_ticks", value=str(self.watchdog.safe_ticks))]
        array = DiagnosticArray(status=[status])
        # the tick's time, as every stream of the run (realtime's node clock is the wall clock); a rejected
        # input's own tick may be anything, so the newest measurement's
        array.header.stamp = ra.tick_stamp(self.latest_tick, self.tick_ns)
        self.diagnostics_pub.publish(array)


def main(args=None) -> int:
    return run_node(PdAttitudeNode, "pd_attitude_node", args)


if __name__ == "__main__":
    sys.exit(main())
