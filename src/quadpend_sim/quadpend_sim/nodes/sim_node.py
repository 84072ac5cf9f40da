"""sim_node: integrates the quadrotor + double pendulum and publishes its state at 1 / tick_s (100 Hz).

Clock modes (parameter ``clock_mode``):

- ``realtime``: the tick (``realtime_clock``: an rclpy timer, or a thread holding absolute deadlines,
  quadpend_sim.ros.deadline_clock) advances the plant with the latest valid command; late ticks, the worst
  lateness and the drift behind the wall clock are counted and reported in the diagnostics and the summary.
- ``lockstep``: the node publishes ``/clock`` and tick k's state, then waits for the ``control_inputs``
  stamped tick k before integrating to k+1 (a wall-clock timeout logs and counts a missed tick and goes
  on with the held command). Runs are exactly repeatable and as fast as the graph answers.

Subscribes ``control_inputs`` (quadpend_msgs/ControlInputs) and ``reference`` (quadpend_msgs/TrajectoryReference,
for the position-error divergence limit). Publishes ``state`` and ``measurement``
(quadpend_msgs/VehicleState), ``viewer/state`` (the state at most ``viewer_feed_rate_hz`` of wall time, for live
views), ``pose`` (geometry_msgs/PoseStamped), ``markers``
(visualization_msgs/MarkerArray), ``flown_path`` (nav_msgs/Path), ``diagnostics`` and, in lockstep,
``/clock``. The flown path is a trail of the last ``flown_path_points`` visualised points, so every message
costs the same however long the run. Without noise the measurement is the state, and the same message is
published on both topics.
"""

from __future__ import annotations

import math
import sys
import threading
import time
import traceback
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.task import Future
from rclpy.timer import TimerInfo
from rosgraph_msgs.msg import Clock
from visualization_msgs.msg import Marker, MarkerArray

from quadpend_msgs.msg import ControlInputs, TrajectoryReference, VehicleState
from quadpend_sim.errors import EXIT_DIVERGED, EXIT_INTERRUPTED, DivergenceError, InputError
from quadpend_sim.guards import CommandGuard, check_divergence
from quadpend_sim.physics import kernels
from quadpend_sim.physics.simulation import SimulationCore
from quadpend_sim.ros import adapters as ra
from quadpend_sim.ros import wire
from quadpend_sim.ros.deadline_clock import DeadlineClock, DurationHistogram, Lateness, TimerSchedule
from quadpend_sim.ros.node_support import ParameterBinding, ViewerFeed, node_options, run_node, steady_timer
from quadpend_sim.ros.qos import CLOCK_QOS, STREAM_QOS, VIS_QOS
from quadpend_sim.ros.readiness import MatchReporter, StartGate
from quadpend_sim.settings.schema import SimNodeParameters

#: what a running simulation applies when it changes (read every tick); the plant, clock, gate and run
#: length are fixed once the node is built, so they are read-only
LIVE_PARAMETERS = ("divergence.", "stale_command_ticks", "lockstep_timeout_s", "visualization_every_ticks",
                   "diagnostics_every_ticks", "flown_path_points")

#: at the run's end, how long each of the per-tick publishers waits for its readers to acknowledge the last
#: samples (a repair takes one 100 ms heartbeat, config/fastdds.xml; a loaded machine takes longer)
_END_ACK_WAIT_S = 2.0


class SimNode(Node):
    """The simulator node (one tick = ``tick_s``)."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("sim_node", **node_options(**node_kwargs))
        self.match_reporter = MatchReporter(self)  # first: see quadpend_sim.ros.readiness
        # realtime: the tick thread and the executor's callbacks (commands, stop, live parameter changes) take
        # turns on the node's state; created before the binding, whose changes apply under it
        self.lock = threading.RLock()
        self.flown: deque = deque(maxlen=1)  # the visualised poses of the trail (apply_settings sizes it)
        self.params = ParameterBinding(self, "sim_node", SimNodeParameters, live=LIVE_PARAMETERS)
        self.params.on_change(self.apply_settings)
        self.apply_settings(self.params.settings)
        self.core = SimulationCore.from_settings(self.settings)
        vehicle = self.core.vehicle  # model mismatch: plant_overrides apply to the plant only
        # ready every plant kernel before tick 0: numba's JIT build loads machine code at a kernel's first
        # call (about 0.4 s), which would make the first realtime ticks late
        kernels.compile_all()
        self.tick_ns = round(self.settings.tick_s * 1e9)
        self.final_tick = self.settings.final_tick
        self.lockstep = self.settings.clock_mode == "lockstep"

        self.commands = CommandGuard(vehicle.hover_thrust_n, self.settings.stale_command_ticks)
        self.rejected_references = 0
        self.published_states = 0
        self.reference_xz: tuple[float, float] | None = None  # latest valid reference, for the divergence check
        self.reference_tick = 0  # its tick
        self.missed_ticks = 0
        self.started = False
        self.done = False
        self.done_future = Future()  # completed by finish(); main() returns exit_code then
        self.exit_code = 0
        self.exit_message = ""
        self.clock: DeadlineClock | None = None
        self.lateness: Lateness | None = None  # realtime: the ticks' start times against t0 + k * tick_s
        # realtime: from a state's publication to the arrival of the first command answering its tick
        self.command_latency = DurationHistogram()
        self.latest_publication: tuple[int, float] = (-1, 0.0)  # (tick, monotonic time) of the last state
        # realtime: the visualisation of the latest tick, published once a command is in (or before the next
        # tick, or at the run's end), so that building markers does not delay the controllers' answer
        self.pending_visualization = None
        self.timer_schedule: TimerSchedule | None = None  # realtime_clock 'timer': set when tick 0 starts
        self.last_publish_wall = time.monotonic()

        self.state_pub = self.create_publisher(VehicleState, ra.TOPIC_STATE, STREAM_QOS)
        self.measurement_pub = self.create_publisher(VehicleState, ra.TOPIC_MEASUREMENT, STREAM_QOS)
        self.pose_pub = self.create_publisher(PoseStamped, ra.TOPIC_POSE, VIS_QOS)
        self.markers_pub = self.create_publisher(MarkerArray, ra.TOPIC_MARKERS, VIS_QOS)
        self.path_pub = self.create_publisher(Path, ra.TOPIC_FLOWN_PATH, VIS_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, ra.TOPIC_DIAGNOSTICS, VIS_QOS)
        self.viewer_feed = ViewerFeed(self, VehicleState, ra.TOPIC_VIEWER_STATE, self.settings.viewer_feed_rate_hz)
        self.clock_pub = self.create_publisher(Clock, "/clock", CLOCK_QOS) if self.lockstep else None
        # raw: the commands and references are read from the bytes (ros/wire.py)
        self.create_subscription(ControlInputs, ra.TOPIC_INPUTS, self.on_command, STREAM_QOS, raw=True)
        self.create_subscription(TrajectoryReference, ra.TOPIC_REFERENCE, self.on_reference, STREAM_QOS, raw=True)

        if self.lockstep:
            steady_timer(self, 0.02, self.lockstep_watchdog)
        elif self.settings.realtime_clock == "deadline":
            steady_timer(self, 0.02, self.realtime_supervisor)
        else:
            steady_timer(self, self.settings.tick_s, self.realtime_timer_tick, timer_info=True)
        self.gate = StartGate(self, self.settings.start_gate)
        self.start_deadline = time.monotonic() + self.settings.start_timeout_s
        self.stop_requested = False
        self.stop_reason = ""
        self.get_logger().info(
            f"{self.settings.clock_mode} simulation of {self.settings.duration_s} s at "
            f"{1 / self.settings.tick_s:.0f} Hz, "
            f"{self.core.plant.settings.integrator} integrator")

    def apply_settings(self, settings: SimNodeParameters) -> None:
        """The settings in force; the live ones (LIVE_PARAMETERS) are read from here every tick."""
        with self.lock:  # never mid-tick: the tick thread reads the settings and appends to the trail
            self.settings = settings
            self.limits = settings.divergence
            if hasattr(self, "commands"):  # (built after the first call) the guard counts with its own copy
                self.commands.stale_command_ticks = settings.stale_command_ticks
            if self.flown.maxlen != settings.flown_path_points:
                self.flown = deque(self.flown, maxlen=settings.flown_path_points)

    # --- start gate ----------------------------------------------------------------------------------
    def unmet_gate(self) -> list[str]:
        """The ``start_gate`` entries that do not hold yet, as 'entry (have N)' (quadpend_sim.ros.readiness)."""
        return self.gate.unmet()

    def gate_open(self) -> bool:
        """Every publisher of the graph is matched to the readers ``start_gate`` expects."""
        return not self.unmet_gate()

    def try_start(self, timer_deadline_s: float | None = None) -> None:
        """Tick 0 once the start gate is open (``timer_deadline_s``: rcl's deadline of the timer call that asks, the
        ``timer`` clock's tick 0)."""
        if self.gate_open():
            self.started = True
            self.match_reporter.mark_started()  # the graph's reports slow down: nothing waits on them now
            others = self.count_publishers(self.state_pub.topic_name) - 1
            if others > 0:  # two runs in one ROS domain mix their states and commands: the user should know
                self.get_logger().warning(
                    f"{others} other publisher(s) on {self.state_pub.topic_name}: another simulator in this ROS "
                    "domain and namespace? Its states and these would mix (give each run its own ROS_DOMAIN_ID)")
            clocks = self.count_publishers("/clock") - 1 if self.clock_pub is not None else 0
            if clocks > 0:  # /clock is global: namespaced lockstep runs in one domain share it
                self.get_logger().warning(
                    f"{clocks} other publisher(s) on /clock: another lockstep simulator in this ROS domain? The "
                    "use_sim_time nodes and the recorders of both runs follow both clocks (give each run its own "
                    "ROS_DOMAIN_ID)")
            if self.lockstep:
                self.publish_tick()
            elif self.settings.realtime_clock == "deadline":  # tick 0 is the clock's first deadline
                self.clock = DeadlineClock(self.settings.tick_s, self.realtime_tick,
                                           self.settings.realtime_fifo_priority, name="sim_node-tick",
                                           max_catchup_ticks=self.settings.realtime_max_catchup_ticks)
                self.lateness = self.clock.lateness
                self.clock.start()
            else:
                started = time.monotonic()
                deadline = started if timer_deadline_s is None else timer_deadline_s
                self.lateness = Lateness(self.settings.tick_s)
                self.timer_schedule = TimerSchedule(self.settings.tick_s, deadline, self.lateness)
                self.timer_schedule.record(0, deadline, started)
                self.publish_tick()
        elif time.monotonic() > self.start_deadline:
            self.finish(1, f"start gate not met within {self.settings.start_timeout_s} s: "
                           f"{', '.join(self.unmet_gate())}")

    # --- commands --------------------------------------------------------------------------------------
    def on_reference(self, data: bytes) -> None:
        tick, point = wire.read_reference(data)
        x, z = float(point[1]), float(point[3])
        if not (math.isfinite(x) and math.isfinite(z)):
            reason = f"is not finite ({x!r}, {z!r})"
        elif not self.reference_tick <= tick <= self.core.tick:
            # older than the reference held, or for a tick not yet published: from outside the run (a stray ros2
            # topic pub), whose position would otherwise end the run as diverged
            reason = (f"is outside {self.reference_tick}..{self.core.tick} (the held reference's tick to the "
                      "current one)")
        else:
            self.reference_xz, self.reference_tick = (x, z), tick
            return
        self.rejected_references += 1
        self.get_logger().warning(f"reference of tick {tick} {reason}; rejected "
                                  f"({self.rejected_references} so far)", throttle_duration_sec=1.0)

    def on_command(self, data: bytes) -> None:
        arrived = time.monotonic()
        tick, inputs = wire.read_inputs(data)
        with self.lock:
            if tick == self.latest_publication[0]:  # realtime only (lockstep keeps it at -1)
                self.command_latency.add(arrived - self.latest_publication[1])
                self.latest_publication = (-1, 0.0)  # the first answer only
            self.take_command(tick, inputs)
            self.publish_pending_visualization()

    def take_command(self, tick: int, inputs: np.ndarray) -> None:
        try:
            command = self.commands.validate(inputs)
        except InputError as error:
            self.get_logger().warning(
                f"{error} (holding the last valid command; {self.commands.rejected} rejected)",
                throttle_duration_sec=1.0)
            if self.lockstep and self.started and not self.done and tick == self.core.tick:
                self.step_and_publish()  # a rejected command still answers its tick (once the run has begun)
            return
        if self.lockstep:
            if tick != self.core.tick or not self.started or self.done:
                return  # late (after a timeout) or foreign
            self.commands.take(tick, command)
            self.step_and_publish()
        elif not self.commands.command_tick <= tick <= self.core.tick:
            # older than the command held, or for a tick not yet published: from outside the run (a stray
            # ros2 topic pub), which would otherwise trip the stale-command fail-safe or keep it from engaging
            self.commands.rejected += 1
            self.get_logger().warning(
                f"control_inputs of tick {tick} outside {self.commands.command_tick}..{self.core.tick} (the held "
                f"command's tick to the current one): rejected ({self.commands.rejected} rejected)",
                throttle_duration_sec=1.0)
        else:
            self.commands.take(tick, command)

    def request_stop(self, reason: str = "stopped by a signal before the end") -> None:
        """SIGINT/SIGTERM (run_node), or another node of a composed run that ended it (``reason``): only a flag,
        the timers end the run between ticks, after the last acks."""
        self.stop_reason = reason
        self.stop_requested = True

    def stop_if_requested(self) -> bool:
        if self.stop_requested and not self.done:
            self.finish(EXIT_INTERRUPTED, self.stop_reason)
        return self.done

    def lockstep_watchdog(self) -> None:
        if self.stop_if_requested():
            return
        if not self.started:
            self.try_start()
            return
        # the first command waits as long as the start gate: every node imports its message type support
        # and builds its controller on the first message, which takes seconds on a loaded machine
        started = self.commands.command_tick >= 0
        timeout = self.settings.lockstep_timeout_s if started else self.settings.start_timeout_s
        if time.monotonic() - self.last_publish_wall > timeout:
            self.missed_ticks += 1
            self.get_logger().warning(
                f"no control_inputs for tick {self.core.tick} within {timeout} s; "
                f"holding the last command ({self.missed_ticks} missed)", throttle_duration_sec=1.0)
            self.step_and_publish()

    def realtime_timer_tick(self, info: TimerInfo) -> None:
        """realtime_clock 'timer': the rclpy timer ticks; lateness is measured against rcl's deadline of each call,
        its skipped periods counted as slips (deadline_clock.TimerSchedule)."""
        if self.stop_if_requested():
            return
        deadline_s = info.expected_call_time.nanoseconds * 1e-9  # the steady clock: time.monotonic's
        if not self.started:
            self.try_start(deadline_s)
            return
        self.timer_schedule.record(self.core.tick + 1, deadline_s, time.monotonic())
        self.step_and_publish()

    def realtime_supervisor(self) -> None:
        """Executor timer of the deadline clock: the start gate, then only the stop request (the thread ticks)."""
        if self.stop_if_requested():  # outside the lock: finish() joins the tick thread after releasing it
            return
        with self.lock:
            if not self.started:
                self.try_start()

    def realtime_tick(self) -> bool:
        """One deadline of the clock thread: tick 0 is published, every later one advances; False ends it. An
        exception ends the run (exit 1, its traceback in the log), as one raised in an executor's callback ends
        the node: the thread alone would die, and the node wait for ever."""
        with self.lock:
            if self.done:
                return False
            try:
                if self.published_states == 0:
                    self.publish_tick()
                    if self.settings.realtime_fifo_priority > 0:
                        scheduling = self.clock.scheduling  # set by the clock thread before its first deadline
                        granted = scheduling.startswith("SCHED_FIFO ")
                        (self.get_logger().info if granted else self.get_logger().warning)(
                            f"tick thread: {scheduling}")
                else:
                    self.step_and_publish()
            except Exception as error:
                self.get_logger().error(f"tick thread failed:\n{traceback.format_exc()}")
                try:
                    self.finish_locked(1, f"tick thread failed: {type(error).__name__}: {error}")
                finally:  # finishing may fail the same way (its last publications): the run ends all the same
                    if not self.done_future.done():
                        self.done, self.exit_code = True, 1
                        self.done_future.set_result(1)
            return not self.done

    # --- integration -----------------------------------------------------------------------------------
    def applied_command(self) -> np.ndarray:
        """The command in force at this tick (held, or the fail-safe when commands went stale)."""
        command = self.commands.applied(self.core.tick)
        if self.commands.transition == "engaged":
            self.get_logger().error(
                f"no valid control_inputs for {self.settings.stale_command_ticks} ticks: fail-safe "
                "(hover thrust, zero torques)")
        elif self.commands.transition == "released":
            self.get_logger().info("control_inputs are back; fail-safe released")
        return command

    def step_and_publish(self) -> None:
        self.publish_pending_visualization()  # realtime: the previous tick's, when no command came for it
        if self.stop_if_requested():
            return
        if self.core.tick >= self.final_tick:
            self.finish(0, "run complete")
            return
        try:
            self.core.advance(self.applied_command())
            check_divergence(self.core, self.limits, self.reference_xz)
        except DivergenceError as error:
            self.finish(EXIT_DIVERGED, f"diverged: {error}")
            return
        self.publish_tick()
        if self.core.tick >= self.final_tick:
            self.finish(0, "run complete")

    def publish_tick(self) -> None:
        out = self.core.outputs()
        stamp = ra.tick_stamp(out.tick, self.tick_ns)
        if self.clock_pub is not None:
            self.clock_pub.publish(Clock(clock=stamp))
        forces = out.link_forces
        common = dict(
            mass1_position=forces.mass1_position_m, mass2_position=forces.mass2_position_m,
            link1_force_on_quadrotor=forces.link1_on_quad_n, link2_force_on_mass2=forces.link2_on_mass2_n,
            tension1_n=forces.tension1_n, tension2_n=forces.tension2_n, applied_inputs=out.applied_inputs,
            rotor_speeds_sq=out.rotor_speeds_sq, thrust_saturated=out.saturated, frame_id=ra.WORLD_FRAME)
        # serialized here (ros/wire.py): rclpy's conversion of the nested message costs 15 times more
        stamp_ns = out.tick * self.tick_ns
        state_bytes = wire.encode_state(out.state, out.tick, stamp_ns, **common)
        if not self.lockstep:  # before publish: an answer may come during it
            self.latest_publication = (out.tick, time.monotonic())
        self.state_pub.publish(state_bytes)
        # without noise the measurement is the state: the same bytes, not a second serialization
        same = out.measurement.tobytes() == out.state.tobytes()  # bit for bit (signed zeros too)
        self.measurement_pub.publish(state_bytes if same else wire.encode_state(out.measurement, out.tick,
                                                                                stamp_ns, **common))
        self.published_states += 1
        self.last_publish_wall = time.monotonic()
        # after the measurement, which the controllers answer
        self.viewer_feed.offer(state_bytes, self.last_publish_wall, last=out.tick >= self.final_tick)
        every = self.settings.visualization_every_ticks
        if every > 0 and out.tick % every == 0:
            if self.lockstep:
                self.publish_visualization(out, stamp)
            else:
                self.pending_visualization = (out, stamp)
        status_every = self.settings.diagnostics_every_ticks
        if status_every > 0 and out.tick % status_every == 0:
            if self.commands.failsafe_active:  # a monitor (rqt_robot_monitor, an aggregator) must see it
                since = self.commands.command_tick
                self.publish_diagnostics(DiagnosticStatus.WARN, "running on the fail-safe (hover thrust): no valid "
                                         + (f"command since tick {since}" if since >= 0 else "command yet"))
            else:
                self.publish_diagnostics(DiagnosticStatus.OK, "running")

    def publish_pending_visualization(self) -> None:
        if self.pending_visualization is not None:
            pending, self.pending_visualization = self.pending_visualization, None
            self.publish_visualization(*pending)

    def publish_visualization(self, out, stamp) -> None:
        pose = ra.pose_from_state(out.state, stamp)
        self.pose_pub.publish(pose)
        self.flown.append(pose)  # bounded trail: each pose is built once, the message has <= flown_path_points
        self.path_pub.publish(ra.path_from_poses(self.flown, stamp))
        self.markers_pub.publish(self.markers(out, stamp))

    def markers(self, out, stamp) -> MarkerArray:
        quad = Marker(ns="quadpend", id=0, type=Marker.CUBE, action=Marker.ADD)
        quad.pose = ra.pose_from_state(out.state, stamp).pose
        quad.scale.x, quad.scale.y, quad.scale.z = 0.5, 0.5, 0.08
        quad.color.r, quad.color.g, quad.color.b, quad.color.a = 0.2, 0.4, 0.9, 1.0
        links = Marker(ns="quadpend", id=1, type=Marker.LINE_STRIP, action=Marker.ADD)
        links.scale.x = 0.02
        links.color.r, links.color.g, links.color.b, links.color.a = 0.1, 0.1, 0.1, 1.0
        links.pose.orientation.w = 1.0
        from geometry_msgs.msg import Point

        links.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                        for p in (out.state[0:3], out.link_forces.mass1_position_m, out.link_forces.mass2_position_m)]
        result = [quad, links]
        for i, p in enumerate((out.link_forces.mass1_position_m, out.link_forces.mass2_position_m)):
            mass = Marker(ns="quadpend", id=2 + i, type=Marker.SPHERE, action=Marker.ADD)
            mass.pose.position.x, mass.pose.position.y, mass.pose.position.z = (float(v) for v in p)
            mass.pose.orientation.w = 1.0
            mass.scale.x = mass.scale.y = mass.scale.z = 0.12
            mass.color.r, mass.color.g, mass.color.b, mass.color.a = 0.9, 0.3, 0.1, 1.0
            result.append(mass)
        for m in result:
            m.header.stamp = stamp
            m.header.frame_id = ra.WORLD_FRAME
        return MarkerArray(markers=result)

    def publish_diagnostics(self, level: bytes, message: str) -> None:
        status = DiagnosticStatus(level=level, name=self.get_name(), message=message, hardware_id="quadpend_sim")
        status.values = [
            KeyValue(key="tick", value=str(self.core.tick)),
            KeyValue(key="rejected_commands", value=str(self.commands.rejected)),
            KeyValue(key="rejected_references", value=str(self.rejected_references)),
            KeyValue(key="missed_ticks", value=str(self.missed_ticks)),
            KeyValue(key="stale_ticks", value=str(self.commands.stale_ticks)),
            KeyValue(key="failsafe_active", value=str(self.commands.failsafe_active).lower()),
        ]
        if self.lateness is not None:
            late = self.lateness
            status.values += [
                KeyValue(key="late_ticks", value=str(late.late_ticks)),
                KeyValue(key="worst_lateness_s", value=f"{late.worst_lateness_s:.6f}"),
                KeyValue(key="drift_s", value=f"{late.drift_s:.6f}"),
                KeyValue(key="schedule_slips", value=str(late.slips)),
                KeyValue(key="period_error_p50_s", value=f"{late.period_error.quantile_s(0.5):.6f}"),
                KeyValue(key="period_error_p99_s", value=f"{late.period_error.quantile_s(0.99):.6f}"),
                KeyValue(key="worst_period_error_s", value=f"{late.period_error.worst_s:.6f}"),
                KeyValue(key="command_latency_p50_s", value=f"{self.command_latency.quantile_s(0.5):.6f}"),
                KeyValue(key="command_latency_p99_s", value=f"{self.command_latency.quantile_s(0.99):.6f}"),
                KeyValue(key="worst_command_latency_s", value=f"{self.command_latency.worst_s:.6f}"),
                KeyValue(key="answered_ticks", value=str(self.command_latency.n)),
                KeyValue(key="scheduling", value=self.scheduling()),
            ]
        array = DiagnosticArray(status=[status])
        array.header.stamp = ra.tick_stamp(self.core.tick, self.tick_ns)
        self.diagnostics_pub.publish(array)

    def summary(self) -> str:
        text = (f"tick {self.core.tick}, {self.published_states} states published, {self.commands.rejected} "
                f"rejected commands, {self.rejected_references} rejected references, {self.missed_ticks} missed "
                f"ticks, {self.commands.stale_ticks} fail-safe ticks")
        if self.lateness is not None:
            late = self.lateness
            text += (f", {late.late_ticks} late ticks (start > {0.5e3 * self.settings.tick_s:g} ms after the "
                     f"deadline), worst lateness {late.worst_lateness_s * 1e3:.2f} ms, tick period error "
                     f"{late.period_error.text()}, state -> command latency {self.command_latency.text()} "
                     f"({self.command_latency.n} ticks answered), drift {late.drift_s * 1e3:.2f} ms behind the "
                     f"wall clock ({late.slips} schedule slips), {self.scheduling()}")
        return text

    def scheduling(self) -> str:
        """How the realtime ticks are scheduled: the deadline thread's policy, or the rclpy timer."""
        return self.clock.scheduling if self.clock is not None else "rclpy timer"

    def finish(self, code: int, message: str) -> None:
        with self.lock:
            self.finish_locked(code, message)
        if self.clock is not None:
            # joined after the lock is released: the tick thread may be waiting for it (its next tick then sees
            # done and ends); returns at once from the clock's own thread
            self.clock.stop()

    def finish_locked(self, code: int, message: str) -> None:
        if self.done:
            return
        self.done = True
        self.publish_pending_visualization()  # realtime: the last tick's (its command is not waited for)
        self.viewer_feed.flush()  # a run that ended early: its last state
        if self.clock is not None:
            self.clock.request_stop()  # no join under the lock (finish() joins)
        self.exit_code = code
        self.exit_message = message
        self.publish_diagnostics(DiagnosticStatus.OK if code == 0 else DiagnosticStatus.ERROR, message)
        summary = f"{message}: {self.summary()}"
        if code in (0, EXIT_INTERRUPTED):
            self.get_logger().info(summary)
        else:
            self.get_logger().error(summary)
        unacknowledged = [pub.topic_name for pub in (self.state_pub, self.measurement_pub, self.diagnostics_pub)
                          if not pub.wait_for_all_acked(Duration(seconds=_END_ACK_WAIT_S))]
        if unacknowledged:  # a reader that missed the last samples may never get them: say which topics
            self.get_logger().warning(f"not every reader acknowledged the last samples of "
                                      f"{', '.join(unacknowledged)} within {_END_ACK_WAIT_S:g} s")
        self.done_future.set_result(code)


def main(args=None) -> int:
    return run_node(SimNode, "sim_node", args)  # a stop before the end prints summary() (report_unfinished)


if __name__ == "__main__":
    sys.exit(main())
