"""foxglove_bridge_node: the live view. Serves a Foxglove WebSocket server (foxglove-sdk) and streams the run.

Subscribes ``viewer/state`` (quadpend_msgs/VehicleState) and ``planned_path`` (nav_msgs/Path, latched), and
``mpc/diagnostics`` (quadpend_msgs/MpcDiagnostics) and ``viewer/attitude_setpoint`` while a client subscribes to
a channel that shows them; publishes nothing on ROS, so it cannot slow the lockstep graph except by the CPU it
and its deliveries take. The ``viewer/`` topics are the viewer feeds: sim_node and the outer loop copy the state
and the setpoint there at most ``viewer_feed_rate_hz`` times a second of wall time, where ``state`` and
``attitude_setpoint`` carry every tick (1000+ a second in lockstep). For a bag played by other tools, remap them
(``-r viewer/state:=state -r viewer/attitude_setpoint:=attitude_setpoint``; ``quadpend replay --foxglove`` does).
Channels on the WebSocket (quadpend_sim.viewer.foxglove_scene):

- ``/quadpend/scene`` (foxglove.SceneUpdate, protobuf) every ``scene_every_ticks`` ticks, the planned path and
  the trails with every ``paths_every_scenes``-th of them;
- ``/quadpend/plot`` (JSON) every ``plot_every_ticks`` ticks: θ1, θ2, pitch, thrust, T1, X-Z positions;
- ``/quadpend/mpc`` (JSON) every MPC solve: solve and step time;
- ``/state``, ``/mpc/diagnostics`` and ``/attitude_setpoint`` as received (CDR with the ``ros2msg`` schema a
  bag carries; the feeds under the names of the topics they copy), so that one layout's plots
  (config/foxglove/quadpend.json) read the same message paths live and from a bag.

With ``sample_rate_hz`` > 0 (config/paper.yaml: 50) the state and the attitude setpoint are sampled: their
readers keep only the newest message (``LATEST_QOS``, best effort) on a node no executor spins, and the
bridge's own clock thread (``DeadlineClock``) takes it at that rate, so the bridge costs the same CPU whether
the graph publishes 100 or 1500 states a second; the scene and plot decimation counts the ticks sampled. The
MPC diagnostics (every solve is shown) are taken in the same period, each message that came since the last.
That thread also sends the batches and polls the matched-endpoint report (at 20 Hz or more until the run has
started, then once a second; a timer below 20 Hz): one wake-up per period where the executor's timers took
three, each costing more CPU than a thread's sleep (docs/performance.md, "The bridge's clock thread"). 0 = a
callback per message, and executor timers.

Each message is logged at its header stamp (simulated time in lockstep), like the recorder's bags. Messages
are queued and handed to the server together every ``send_period_s`` of wall time (sampling: every whole number
of sample periods that fits in it, at least one), and a channel no client subscribes to costs no decoding or
encoding. The server binds to ``host`` (127.0.0.1 by
default). The Foxglove protocol has no authentication: whoever reaches the port sees the run. A port that
cannot be bound stops the node with one line (exit 1) before it writes ``ready_file``; once serving, the file
holds the URL (``ws://host:port``).
"""

from __future__ import annotations

import sys
import threading
import traceback

import foxglove
import numpy as np
from foxglove.channels import SceneUpdateChannel
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node
from rclpy.task import Future

from quadpend_msgs.msg import AttitudeSetpoint, MpcDiagnostics, VehicleState
from quadpend_sim.bag.writer import cdr_stamp_ns, make_typestore
from quadpend_sim.errors import ConfigError
from quadpend_sim.ros import adapters as ra
from quadpend_sim.ros import wire
from quadpend_sim.ros.deadline_clock import DeadlineClock
from quadpend_sim.ros.node_support import (
    ParameterBinding,
    check_ready_file,
    node_options,
    run_node,
    steady_timer,
    write_ready_file,
)
from quadpend_sim.ros.qos import LATCHED_QOS, LATEST_QOS, STREAM_QOS
from quadpend_sim.ros.readiness import POLL_PERIOD_S, MatchReporter
from quadpend_sim.settings.schema import FoxgloveBridgeNodeParameters
from quadpend_sim.viewer.foxglove_scene import (
    MPC_SCHEMA,
    MPC_TOPIC,
    PLOT_SCHEMA,
    PLOT_TOPIC,
    SCENE_TOPIC,
    Outbox,
    SceneBuilder,
    VehicleSample,
    mpc_sample,
    plot_sample,
)

#: How often the sampler's parameter services are answered (or every sample period, if that is longer): each
#: answer costs a take per service (7), and a ``ros2 param`` request waits this much longer at most.
SERVICE_PERIOD_S = 0.2


def _xyz(v) -> tuple[float, float, float]:
    return (v.x, v.y, v.z)


def vehicle_sample(data: bytes) -> VehicleSample:
    """What the viewer shows of one serialized VehicleState. The floats are read where they lie
    (``wire.read_state_values``, the message's field order): rosbags' full decode took 3.5 times as long, and
    this runs at the sample rate."""
    tick, stamp_ns, v = wire.read_state_values(data)
    return VehicleSample(
        tick=tick,
        stamp_ns=stamp_ns,
        position_m=v[wire.WIRE_POSITION],
        attitude_rad=v[wire.WIRE_ATTITUDE],
        pendulum_rad=v[wire.WIRE_PENDULUM_ANGLES],
        mass1_m=v[wire.WIRE_MASS1_POSITION],
        mass2_m=v[wire.WIRE_MASS2_POSITION],
        thrust_n=v[wire.WIRE_APPLIED_INPUTS][0],
        link1_force_on_quadrotor_n=v[wire.WIRE_LINK1_FORCE],
    )


class FoxgloveBridgeNode(Node):
    """ROS topics of a run -> Foxglove WebSocket channels. ``url`` is where it serves."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("foxglove_bridge_node", **node_options(**node_kwargs))
        # first: see quadpend_sim.ros.readiness. Sampling, the clock thread polls it (no timer of its own)
        self.match_reporter = MatchReporter(self, timer=False)
        # every parameter is read once, when the server starts, so all are read-only
        self.params = ParameterBinding(self, "foxglove_bridge_node", FoxgloveBridgeNodeParameters, live=())
        self.settings = self.params.settings
        self.clock_thread: DeadlineClock | None = None
        self.lock = threading.Lock()  # the clock thread's period against the executor's callbacks
        self.done_future = Future()  # completed only when the clock thread fails (run_node then ends the node)
        self.exit_code = 0
        self.failure = ""  # why the clock thread stopped, when it failed
        check_ready_file("foxglove_bridge_node", self.settings.ready_file)
        self.builder = SceneBuilder(self.settings)
        self.outbox = Outbox()
        self.typestore = make_typestore()  # the message definitions the forwarded channels carry
        self.context_fg = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="quadpend", host=self.settings.host, port=self.settings.port,
                                                context=self.context_fg)
        except (RuntimeError, OverflowError) as error:
            reason = str(error).removeprefix("FoxgloveError: ")
            raise ConfigError(f"cannot serve the live view on {self.settings.host}:{self.settings.port}: "
                              f"{reason}") from None
        self.url = f"ws://{self.settings.host}:{self.server.port}"
        self.scene_channel = SceneUpdateChannel(SCENE_TOPIC, context=self.context_fg)
        self.plot_channel = foxglove.Channel(PLOT_TOPIC, schema=PLOT_SCHEMA, context=self.context_fg)
        self.mpc_channel = foxglove.Channel(MPC_TOPIC, schema=MPC_SCHEMA, context=self.context_fg)
        self.state_channel = self._ros_channel(ra.TOPIC_STATE, "quadpend_msgs/msg/VehicleState")
        self.mpc_raw_channel = self._ros_channel(ra.TOPIC_MPC_DIAGNOSTICS, "quadpend_msgs/msg/MpcDiagnostics")
        self.setpoint_channel = self._ros_channel(ra.TOPIC_SETPOINT, "quadpend_msgs/msg/AttitudeSetpoint")
        self.scene_slot = self.plot_slot = -1  # tick // scene_every_ticks (plot_every_ticks) of the last one
        self.scenes_seen = 0
        self.last_tick = -1  # of the newest state handled: a lower tick is a new run
        self.states_handled = 0  # states given to on_state (each one, or each sample)
        self.sample_periods = 0
        # sampling: a node that no executor spins holds the sampled readers; their callback is called from
        # on_sample_period with what they received, never by an executor per message, and the requests to its
        # parameter services (`ros2 param list` asks every node) are answered there too. It ignores the
        # process's --ros-args: `-r __node:=NAME` (ros2 launch names each node so) renames every node of the
        # process, and a sampler with the bridge's name would have its readers taken for the bridge's own, which
        # the bridge's MatchReporter does not report (sim_node's start gate then waits for them for ever). Its
        # namespace is the bridge's, and its topics are resolved by the bridge (remaps included).
        self.sampler: Node | None = None
        self.sampled: dict = {}  # subscription -> (callback, newest_only)
        if self.settings.sample_rate_hz > 0:
            self.sampler = Node(f"{self.get_name()}_sampler", namespace=self.get_namespace(), context=self.context,
                                enable_rosout=False, use_global_arguments=False)
            self.service_every_periods = max(1, self.periods_in(SERVICE_PERIOD_S))
            self.send_every_periods = max(1, self.periods_in(self.settings.send_period_s))
            # the report's poll period holds at least one sample period: polled by the thread, else by a timer
            self.report_on_thread = self.periods_in(POLL_PERIOD_S) > 0
            # no catch-up: after a stall the next period takes the newest state, as one late period would
            self.clock_thread = DeadlineClock(1.0 / self.settings.sample_rate_hz, self.on_clock_period,
                                              name="foxglove-sampler", max_catchup_ticks=0)
        if self.clock_thread is None or not self.report_on_thread:
            self.match_reporter.start_timer()
        # raw: the bytes are forwarded as they are, and decoded here only when a scene or plot needs them.
        # state (the trails) and planned_path always; the topics below only while a client subscribes to one
        # of their channels (a subscription's callbacks cost the bridge CPU even when it forwards nothing)
        self.subscribe(VehicleState, ra.TOPIC_VIEWER_STATE, self.on_state, newest_only=True)
        self.create_subscription(PathMsg, ra.TOPIC_PLANNED_PATH, self.on_planned_path, LATCHED_QOS)
        self.topics = {self.resolve_topic_name(t) for t in (ra.TOPIC_VIEWER_STATE, ra.TOPIC_PLANNED_PATH)}
        # topic: (type, callback, the channels that show it, newest_only: a per-tick stream, not every solve)
        self.on_demand = {
            ra.TOPIC_MPC_DIAGNOSTICS: (MpcDiagnostics, self.on_mpc, (self.mpc_raw_channel, self.mpc_channel), False),
            ra.TOPIC_VIEWER_SETPOINT: (AttitudeSetpoint, self.on_setpoint, (self.setpoint_channel,), True),
        }
        self.on_demand_subscriptions: dict[str, object] = {}
        # wall time, so that a batch also goes out while simulated time stands still (a run's end, a replay)
        if self.clock_thread is None:
            steady_timer(self, self.settings.send_period_s, self.on_send_period)
        if self.settings.ready_file:
            try:
                write_ready_file("foxglove_bridge_node", self.settings.ready_file, self.url)
            except ConfigError:
                self.server.stop()
                raise
        self.get_logger().info(f"live view on {self.url} (Foxglove: Open connection, Foxglove WebSocket; "
                               "no authentication)")
        if self.clock_thread is not None:
            self.clock_thread.start()  # last: a node whose construction failed leaves no thread behind

    def _ros_channel(self, topic: str, msgtype: str) -> foxglove.Channel:
        """A channel carrying a ROS topic's CDR bytes, with the message definition a bag stores for it."""
        definition, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
        schema = foxglove.Schema(name=msgtype, encoding="ros2msg", data=definition.encode())
        return foxglove.Channel(self.resolve_topic_name(topic), schema=schema, message_encoding="cdr",
                                context=self.context_fg)

    def subscribe(self, msg_class, topic: str, callback, newest_only: bool):
        """A raw subscription of ``topic``. With ``sample_rate_hz`` > 0 it is taken at that rate: only its newest
        message (``newest_only``: a per-tick stream, from a reader that keeps one) or each message that came
        (a reliable reader: every MPC solve, in batches instead of an executor's dispatch per message);
        ``sample_rate_hz`` 0: a callback per message."""
        if self.sampler is None:
            return self.create_subscription(msg_class, topic, callback, STREAM_QOS, raw=True)
        subscription = self.sampler.create_subscription(msg_class, self.resolve_topic_name(topic), callback,
                                                        LATEST_QOS if newest_only else STREAM_QOS, raw=True)
        self.sampled[subscription] = (callback, newest_only)
        return subscription

    def unsubscribe(self, subscription) -> None:
        if self.sampled.pop(subscription, None) is not None:
            self.sampler.destroy_subscription(subscription)
        else:
            self.destroy_subscription(subscription)

    def periods_in(self, seconds: float) -> int:
        """The whole sample periods in ``seconds``."""
        return int(seconds * self.settings.sample_rate_hz + 1e-9)

    def on_clock_period(self) -> bool:
        """One period of the clock thread: sample; every ``send_every_periods`` send, every whole number of
        periods in the match report's poll period poll it. An exception ends the node (exit 1), as one raised in
        an executor's callback would, with its traceback in the log."""
        try:
            with self.lock:
                self.on_sample_period()
                if self.sample_periods % self.send_every_periods == 0:
                    self.on_send_period()
                if (self.report_on_thread
                        and self.sample_periods % self.periods_in(self.match_reporter.poll_period_s) == 0):
                    self.match_reporter.poll()
        except Exception as error:
            self.failure = f"{type(error).__name__}: {error}"
            self.get_logger().error(f"live view stopped: {self.failure}\n{traceback.format_exc()}")
            self.exit_code = 1
            self.done_future.done() or self.done_future.set_result(True)
            return False
        return True

    def on_sample_period(self) -> None:
        """Hand what every sampled reader received since the last period to its callback: the newest message
        only, when one came, or each one in order (taking is what rclpy's executors and wait_for_message do);
        and every ``SERVICE_PERIOD_S`` answer the sampler's service requests as an executor would."""
        self.sample_periods += 1
        for subscription, (callback, newest_only) in list(self.sampled.items()):
            newest = None
            while (taken := subscription.handle.take_message(subscription.msg_type, True)) is not None:
                if newest_only:
                    newest = taken[0]
                else:
                    callback(taken[0])
            if newest is not None:
                callback(newest)
        if self.sample_periods % self.service_every_periods:
            return
        for service in self.sampler.services:
            while True:
                with service.handle:
                    taken = service.handle.service_take_request(service.srv_type.Request)
                if taken is None or taken[1] is None:
                    break
                request, header = taken
                service.send_response(service.callback(request, service.srv_type.Response()), header)

    def on_send_period(self) -> None:
        """Hand the queued messages to the server; (un)subscribe the on-demand topics as clients come and go."""
        self.outbox.flush()
        for topic, (msg_class, callback, channels, newest_only) in self.on_demand.items():
            watched = any(channel.has_sinks() for channel in channels)
            subscription = self.on_demand_subscriptions.get(topic)
            if watched and subscription is None:
                self.on_demand_subscriptions[topic] = self.subscribe(msg_class, topic, callback, newest_only)
            elif not watched and subscription is not None:
                self.unsubscribe(self.on_demand_subscriptions.pop(topic))

    def _forward(self, channel: foxglove.Channel, data: bytes, msgtype: str) -> None:
        """Queue received CDR bytes for ``channel``, unless no client subscribes to it."""
        if channel.has_sinks():
            self.outbox.put(channel, data, cdr_stamp_ns(data, msgtype))

    def on_state(self, data: bytes) -> None:
        """Forward; a plot sample in every new slot of ``plot_every_ticks`` ticks, a scene in every new slot of
        ``scene_every_ticks`` (with every state, ``sample_rate_hz`` and ``viewer_feed_rate_hz`` 0: ticks 0, N, 2N,
        ...; otherwise the first state taken in each)."""
        self.states_handled += 1
        self._forward(self.state_channel, data, "quadpend_msgs/msg/VehicleState")
        tick = wire.read_tick(data)
        if tick < self.last_tick:  # a new run (sim_node restarted, a replay looping): its own trails
            self.builder.clear_trails()
            self.scene_slot = self.plot_slot = -1
        self.last_tick = tick
        scene_slot = tick // self.settings.scene_every_ticks
        scene_tick = scene_slot != self.scene_slot
        plot_slot = tick // self.settings.plot_every_ticks
        plotting = plot_slot != self.plot_slot and self.plot_channel.has_sinks()
        if not (plotting or scene_tick):
            return
        sample = vehicle_sample(data)
        if plotting:
            self.plot_slot = plot_slot
            self.outbox.put(self.plot_channel, plot_sample(sample), sample.stamp_ns)
        if scene_tick:
            self.scene_slot = scene_slot
            scene = self.scenes_seen
            self.scenes_seen += 1
            self.builder.extend_trails(sample)  # also unwatched: a viewer that connects later sees the whole path
            if self.scene_channel.has_sinks():
                with_paths = scene % self.settings.paths_every_scenes == 0
                self.outbox.put(self.scene_channel, self.builder.scene(sample, with_paths), sample.stamp_ns)

    def on_setpoint(self, data: bytes) -> None:
        self._forward(self.setpoint_channel, data, "quadpend_msgs/msg/AttitudeSetpoint")

    def on_planned_path(self, msg: PathMsg) -> None:
        path = np.array([_xyz(p.pose.position) for p in msg.poses])
        with self.lock:
            self.builder.set_planned_path(path)

    def on_mpc(self, data: bytes) -> None:
        self._forward(self.mpc_raw_channel, data, "quadpend_msgs/msg/MpcDiagnostics")
        if not self.mpc_channel.has_sinks():
            return
        tick, stamp_ns, solve_time_s, step_time_s, iterations = wire.read_mpc_timing(data)
        self.outbox.put(self.mpc_channel, mpc_sample(tick, stamp_ns, solve_time_s, step_time_s, iterations),
                        stamp_ns)

    def close(self, executor=None) -> None:
        """Take what the sampled readers hold, send what is queued and stop the server (safe to call twice):
        ``run_node``'s last step (which passes its executor, unused here), ``destroy_node`` and the replay's live
        view."""
        clock_thread = getattr(self, "clock_thread", None)
        if clock_thread is not None:  # its last period has run: nothing is queued after the flush below
            clock_thread.stop(timeout_s=2.0 + clock_thread.period_s)
        server, self.server = getattr(self, "server", None), None
        if server is not None:
            try:
                if clock_thread is not None and not self.exit_code:  # (not again after it failed)
                    self.on_sample_period()  # what came after the last period: a view ends where the run did
            finally:
                self.outbox.flush()
                server.stop()

    def destroy_node(self) -> None:
        self.close()
        if getattr(self, "sampler", None) is not None:  # None too when the server could not start
            self.sampler.destroy_node()
        super().destroy_node()


def main(args=None) -> int:
    return run_node(FoxgloveBridgeNode, "foxglove_bridge_node", args)


if __name__ == "__main__":
    sys.exit(main())
