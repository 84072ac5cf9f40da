"""The part every outer-loop node shares: parameters, loop rebuilds, inputs, tick synchronisation, the
setpoint output and, for a loop that solves an optimisation, the solve diagnostics.

``mpc_node``, ``pd_position_node`` and ``outer_loop_node`` (any registered loop) are drop-in replacements
for each other: each subscribes to ``measurement`` (quadpend_msgs/VehicleState) and ``reference_horizon``
(quadpend_msgs/ReferenceHorizon) and publishes ``attitude_setpoint`` (quadpend_msgs/AttitudeSetpoint) once
per tick, and a copy on ``viewer/attitude_setpoint`` at most ``viewer_feed_rate_hz`` of wall time (live views).
"""

from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Path
from rclpy.node import Node

from quadpend_control.controllers.outer_loop import bad_setpoint, step_failure
from quadpend_control.controllers.registry import previewed_horizon
from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_msgs.msg import AttitudeSetpoint as AttitudeSetpointMsg
from quadpend_msgs.msg import MpcDiagnostics, ReferenceHorizon, VehicleState
from quadpend_sim.errors import ConfigError, InputError
from quadpend_sim.guards import check_horizon, check_measurement
from quadpend_sim.reference.preview import fit_horizon
from quadpend_sim.ros import adapters as ra
from quadpend_sim.ros import wire
from quadpend_sim.ros.node_support import ParameterBinding, ViewerFeed, node_options
from quadpend_sim.ros.qos import STREAM_QOS, VIS_QOS
from quadpend_sim.ros.readiness import MatchReporter
from quadpend_sim.ros.tick_sync import RunBoundary, TickSynchronizer
from quadpend_sim.settings import config


class OuterLoopNode(Node):
    """Base of the outer-loop nodes: a subclass names its section, model and live keys and builds its loop
    (:meth:`make_loop`); this class declares the parameters, rebuilds the loop on an accepted runtime change
    or a new run, and wires the topics.

    Parameters
    ----------
    section : str
        The node's name and its section of the config file.
    model : type
        The node's settings model.
    live : tuple of str
        The keys it applies at runtime (see :class:`~quadpend_sim.ros.node_support.ParameterBinding`).
    solves : bool
        Whether the loop solves an optimisation: adds ``mpc/diagnostics`` and ``mpc/predicted_path``,
        published after each solve (a loop's ``last_result``).
    layers : config layers, optional
        Where the defaults come from (a plug-in's own section); default config/paper.yaml.
    check : callable, optional
        The loop's ``OuterLoopSpec.check``: a runtime change it refuses is refused (``ros2 param set`` says why).
    """

    def __init__(self, section: str, model: type, live: tuple[str, ...], solves: bool,
                 layers: config.Layers | None = None, check=None, **node_kwargs) -> None:
        super().__init__(section, **node_options(**node_kwargs))  # node_kwargs: the composed container's
        self.match_reporter = MatchReporter(self)  # first: see quadpend_sim.ros.readiness
        self.params = ParameterBinding(self, section, model, live=live, layers=layers, check=check)
        self.mode = self.params.settings  # the tick and clock mode belong to the graph: read-only
        self.tick_ns = round(self.mode.tick_s * 1e9)
        self.failures = 0
        self._in_force = None  # (settings, loop, preview horizon) of the last loop built
        self._fresh_loop_due = False
        self.build_loop(self.params.settings)
        self._built_loop()  # now, not in the first tick
        self.params.on_change(self.build_loop)
        if solves:
            self.setup_solve_outputs()
        self.setup_io(self.mode.clock_mode)

    def make_loop(self, settings):
        """The outer loop of ``settings`` (``step(tick, measurement, horizon, accel) -> AttitudeSetpoint``)."""
        raise NotImplementedError(f"{type(self).__name__} must build its outer loop")

    def build_loop(self, settings) -> None:
        """(Re)build the loop from ``settings`` when it is next used (the next tick): an accepted runtime change
        restarts it there, and a request that changes many parameters (``ros2 param load`` sets them one by
        one) builds it once, not once per parameter (an MPC takes milliseconds to build). The parameter services
        and the inputs are served by one thread (no layout puts this node on the control path's), so a tick
        never sees a rebuild half done."""
        self._loop_settings = settings
        self._loop = None

    def _built_loop(self):
        if self._loop is None:
            try:
                self._loop = self.make_loop(self._loop_settings)
            except Exception as error:
                if self._in_force is None:
                    raise  # at start: the node cannot run (a ConfigError is one line, run_node)
                # a change that passed the loop's check but that it cannot be built from (a plug-in without a
                # check): the loop in force flies on (a fresh one of its settings for a new run), and the
                # parameters say its values again
                settings, self._loop, self._preview_horizon = self._in_force
                if self._fresh_loop_due:
                    self._loop = self.make_loop(settings)
                self._loop_settings = settings
                self.params.restore(settings)
                reason = str(error) if isinstance(error, ConfigError) else f"{type(error).__name__}: {error}"
                self.get_logger().error(f"parameter change not applied: {reason}; the loop keeps its settings")
            else:
                self._preview_horizon = previewed_horizon(self._loop, self._loop_settings)
            self._in_force = (self._loop_settings, self._loop, self._preview_horizon)
            self._fresh_loop_due = False
        return self._loop

    @property
    def loop(self):
        """The outer loop in force, built from the parameters in force."""
        return self._built_loop()

    @property
    def preview_horizon(self):
        """The horizon the loop reads the preview on (what fit_horizon fits it to), or None."""
        self._built_loop()
        return self._preview_horizon

    def setup_io(self, clock_mode: str) -> None:
        self.sync_mode = "lockstep" if clock_mode == "lockstep" else "latest"
        self.sync = TickSynchronizer(("measurement", "horizon"), self.sync_mode, trigger="measurement")
        self.runs = RunBoundary(dropped=lambda reason: self.reject(InputError(reason)))
        self.rejected_inputs = 0
        self.latest_tick = 0  # of the newest inputs processed: what the diagnostics are stamped with
        self.setpoint_pub = self.create_publisher(AttitudeSetpointMsg, ra.TOPIC_SETPOINT, STREAM_QOS)
        self.viewer_feed = ViewerFeed(self, AttitudeSetpointMsg, ra.TOPIC_VIEWER_SETPOINT,
                                      self.mode.viewer_feed_rate_hz)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, ra.TOPIC_DIAGNOSTICS, VIS_QOS)
        # raw: the state and the horizon are read from the bytes, without converting the messages (ros/wire.py)
        self.create_subscription(VehicleState, ra.TOPIC_MEASUREMENT,
                                 lambda data: self.on_input("measurement", *wire.read_state(data)),
                                 STREAM_QOS, raw=True)
        self.create_subscription(ReferenceHorizon, ra.TOPIC_HORIZON, self.on_horizon, STREAM_QOS, raw=True)
        self.horizon_fitted = False  # whether the last horizon was resampled to the loop's (a warning's edge)

    def on_horizon(self, data: bytes) -> None:
        tick, dt_s, points = wire.read_spaced_horizon(data)
        self.on_input("horizon", tick, (dt_s, points))

    def on_input(self, name: str, tick: int, value) -> None:
        """A measurement or horizon of ``tick``: checked first, so that a message from outside the run (a stray
        ``ros2 topic pub``: a tick no run has, a non-finite state, an empty horizon) is rejected before its tick
        can read as a new run's and restart the controller."""
        try:
            if name == "measurement":
                check_measurement(ra.TOPIC_MEASUREMENT, tick, value)
            else:
                check_horizon(ra.TOPIC_HORIZON, tick, *value)
        except InputError as error:
            self.reject(error)
            return
        held = self.runs.admit(name, tick, lambda: self.on_input(name, tick, value), self.start_new_run)
        if held is not None:  # counted as rejected when it is dropped, not if a new run takes it
            self.get_logger().warning(held, throttle_duration_sec=1.0)
            return
        ready = self.sync.add(name, tick, value)
        if ready is not None:
            self.process(*ready)

    def start_new_run(self, tick: int) -> None:
        """A restarted simulator: answer its run as a freshly started node would."""
        self.get_logger().info(f"new run from tick {tick}: controller restarted")
        self.sync = TickSynchronizer(("measurement", "horizon"), self.sync_mode, trigger="measurement")
        self.reset_loop()

    def reset_loop(self) -> None:
        """Rebuild the loop and the solve-failure count from the parameters, as for a fresh node."""
        self.build_loop(self.params.settings)
        self._fresh_loop_due = True  # a new run: not even a failed rebuild's fallback may keep the old loop's state
        self.failures = 0

    def reject(self, error: InputError) -> None:
        self.rejected_inputs += 1
        self.get_logger().warning(f"{error}; input rejected ({self.rejected_inputs} so far)",
                                  throttle_duration_sec=1.0)
        self.publish_status(DiagnosticStatus.WARN, str(error))

    def process(self, tick: int, msgs: dict) -> None:
        self.latest_tick = tick
        measurement = msgs["measurement"]  # finite: on_input checked it
        try:
            horizon, accel = ra.horizon_to_planar(self.fit_horizon(*msgs["horizon"]))
        except InputError as error:
            self.reject(error)
            return
        setpoint = self.compute(tick, measurement, horizon, accel)
        data = wire.encode_setpoint(setpoint, tick, tick * self.tick_ns, ra.WORLD_FRAME)
        self.setpoint_pub.publish(data)
        self.viewer_feed.offer(data, time.monotonic(), last=tick >= self.mode.final_tick)

    def fit_horizon(self, dt_s: float, points: np.ndarray) -> np.ndarray:
        """The received preview as the loop previews it (``fit_horizon``). A loop that reads the preview
        (``previewed_horizon``) gets ``horizon_steps`` steps of ``horizon.dt_s``, so that trajectory_node's
        ``horizon.*`` set apart from this node's (two ``ros2 param set`` calls) neither stops it nor feeds the MPC
        a reference of the wrong size. A warning says so when it starts; one whose times do not increase is
        rejected (an empty one was, in :meth:`on_input`)."""
        if self.preview_horizon is None:
            return points  # a loop that reads row 0 only (PD-PD, the swing-free loop's own time law)
        steps, want_dt_s = self.loop.horizon_steps, self.preview_horizon.dt_s
        received = len(points)
        points, fitted = fit_horizon(points, dt_s, steps, want_dt_s)
        if fitted and not self.horizon_fitted:
            self.get_logger().warning(
                f"reference_horizon has {received} points {dt_s:g} s apart, {self.get_name()} previews "
                f"{steps + 1} {want_dt_s:g} s apart: resampled, the last point held; set horizon.steps and "
                "horizon.dt_s alike on trajectory_node")
        self.horizon_fitted = fitted
        return points

    def compute(self, tick: int, measurement: np.ndarray, horizon: np.ndarray,
                accel: np.ndarray) -> AttitudeSetpoint:
        """The loop's setpoint; a new solve of the loop (its ``last_result``) is published."""
        started = time.perf_counter()
        loop = self.loop
        before = getattr(loop, "last_result", None)
        try:
            setpoint = loop.step(tick, measurement, horizon, accel)
        except Exception as error:  # a plug-in's bug: the node ends with one line naming the loop and the tick
            raise step_failure(self.get_name(), tick, error) from error
        if not isinstance(setpoint, AttitudeSetpoint):
            raise bad_setpoint(self.get_name(), tick, setpoint)
        result = getattr(loop, "last_result", None)
        if result is not None and result is not before:
            self.publish_solve(tick, result, started)
            self.after_solve(tick)
        return setpoint

    def after_solve(self, tick: int) -> None:
        """Called after a solve is published; a subclass reports what the solve's loop found."""

    def setup_solve_outputs(self) -> None:
        """Publishers of a loop that solves an optimisation (``mpc/diagnostics``, ``mpc/predicted_path``)."""
        self.failures = 0
        self.diagnostics_mpc_pub = self.create_publisher(MpcDiagnostics, ra.TOPIC_MPC_DIAGNOSTICS, STREAM_QOS)
        self.predicted_pub = self.create_publisher(Path, ra.TOPIC_MPC_PREDICTED_PATH, VIS_QOS)

    def publish_solve(self, tick: int, result, started: float) -> None:
        stamp_ns = tick * self.tick_ns
        if not result.solved:
            self.failures += 1
            self.get_logger().warning(f"MPC solve at tick {tick} ended '{result.status}'; "
                                      f"applying the shifted previous plan ({self.failures} failures)",
                                      throttle_duration_sec=1.0)
            self.publish_status(DiagnosticStatus.WARN, f"solver {result.status}", {"failures": self.failures})
        predicted = result.predicted_states
        # serialized here (ros/wire.py): rclpy's conversion of these messages held the interpreter for most of a
        # millisecond every solve, which a composed realtime run's control thread waited for
        self.diagnostics_mpc_pub.publish(wire.encode_mpc_diagnostics(
            tick=tick, stamp_ns=stamp_ns, frame_id=ra.WORLD_FRAME, solve_time_s=float(result.solve_time_s),
            step_time_s=time.perf_counter() - started, solver_status=str(result.status),
            solver_status_code=int(getattr(result, "status_code", 0)), iterations=int(result.iterations),
            cost=float(result.cost) if np.isfinite(result.cost) else 0.0, used_fallback=not result.solved,
            failures=self.failures, estimator_nis=float(self.loop.nis), horizon_steps=int(predicted.shape[0] - 1),
            estimated_state=self.loop.estimate, predicted_states=predicted, planned_inputs=result.input_sequence))
        points = np.column_stack([predicted[:, 0], np.zeros(len(predicted)), predicted[:, 1]])
        self.predicted_pub.publish(wire.encode_path(points, stamp_ns, ra.WORLD_FRAME))

    def publish_status(self, level: bytes, message: str, values: dict | None = None) -> None:
        status = DiagnosticStatus(level=level, name=self.get_name(), message=message, hardware_id="quadpend_control")
        items = {"rejected_inputs": self.rejected_inputs, **(values or {})}
        status.values = [KeyValue(key=k, value=str(v)) for k, v in items.items()]
        array = DiagnosticArray(status=[status])
        # the tick's time, as every stream of the run (realtime's node clock is the wall clock); a rejected
        # input's own tick may be anything, so the newest tick processed
        array.header.stamp = ra.tick_stamp(self.latest_tick, self.tick_ns)
        self.diagnostics_pub.publish(array)
