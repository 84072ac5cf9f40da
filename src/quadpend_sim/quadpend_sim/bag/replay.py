"""Replay a recorded bag: republish its raw messages with the recorded timing (like ``ros2 bag play``).

Messages go out undecoded (CDR bytes as recorded) on their recorded topic names, each publisher with the QoS
stored in the bag (so ``planned_path`` is latched again), at the recorded receive-time spacing divided by
``rate``. ``/clock``: with ``publish_clock`` the recorded ``/clock`` messages are replayed when the bag has
them (a lockstep run: sim-time subscribers follow the simulation time); otherwise a ``/clock`` carrying each
message's bag timestamp is published before it (``ros2 bag play --clock`` semantics). Without
``publish_clock``, ``/clock`` goes out only if named in ``topics``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from quadpend_sim.bag.reader import read_raw
from quadpend_sim.bag.writer import CLOCK_TOPIC, OFFERED_QOS, QosSpec
from quadpend_sim.errors import BagError, InputError
from quadpend_sim.nodes.recorder_node import message_class
from quadpend_sim.ros import adapters as ra

_ACK_TIMEOUT = Duration(seconds=2.0)


#: The longest single sleep between two messages: a slow ``rate`` (1e-12) may space them further apart than
#: ``time.sleep`` accepts
_LONGEST_SLEEP_S = 3600.0

#: Writer history of replayed volatile topics: at a high --rate a reliable keep-last-1 writer (/clock)
#: overwrites samples before a busy reader acknowledged them; depth does not affect QoS matching.
_VOLATILE_DEPTH = 1000


def rclpy_qos(spec: QosSpec | None) -> QoSProfile:
    """The rclpy profile of a stored QoS (reliable, volatile, depth 10 when the bag stores none).

    Transient-local topics keep the recorded depth (what a late joiner receives); volatile ones get a
    deeper history.
    """
    spec = spec or OFFERED_QOS["vis"]
    history = HistoryPolicy.KEEP_ALL if spec.history == "keep_all" else HistoryPolicy.KEEP_LAST
    reliability = (
        ReliabilityPolicy.BEST_EFFORT if spec.reliability == "best_effort" else ReliabilityPolicy.RELIABLE
    )
    latched = spec.durability == "transient_local"
    durability = DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
    depth = max(1, spec.depth) if latched else max(spec.depth, _VOLATILE_DEPTH)
    return QoSProfile(history=history, depth=depth, reliability=reliability, durability=durability)


def _select(bag_topics, namespace: str | None, topics, publish_clock: bool) -> list[str]:
    if topics is None:
        selected = [name for name in bag_topics if name != CLOCK_TOPIC]
    else:
        selected = []
        prefix = namespace or "/"
        for name in topics:
            full = name if name.startswith("/") else prefix + name
            if full not in bag_topics:
                raise BagError(f"no topic {name!r} in the bag (topics: {', '.join(sorted(bag_topics))})")
            if full not in selected:
                selected.append(full)
    if (
        publish_clock
        and CLOCK_TOPIC in bag_topics
        and CLOCK_TOPIC not in selected
        and bag_topics[CLOCK_TOPIC].count > 0
    ):
        selected.append(CLOCK_TOPIC)
    return selected


class ReplayNode(Node):
    """Publishers for a :class:`~quadpend_sim.bag.reader.RawBag`'s topics; :meth:`play` sends the messages."""

    def __init__(self, raw, topics: list[str], publish_clock: bool, **node_kwargs) -> None:
        super().__init__("quadpend_replay", **node_kwargs)
        self.raw = raw
        self.publishers_by_topic = {
            name: self.create_publisher(
                message_class(raw.topics[name].msgtype), name, rclpy_qos(raw.topics[name].qos)
            )
            for name in topics
        }
        self.synthetic_clock = None
        if publish_clock and CLOCK_TOPIC not in self.publishers_by_topic:
            self.synthetic_clock = self.create_publisher(Clock, CLOCK_TOPIC, rclpy_qos(OFFERED_QOS["clock"]))
        self.counts = {name: 0 for name in self.publishers_by_topic}
        if self.synthetic_clock is not None:
            self.counts[CLOCK_TOPIC] = 0

    def all_publishers(self):
        publishers = list(self.publishers_by_topic.values())
        return publishers + ([self.synthetic_clock] if self.synthetic_clock is not None else [])

    def wait_for_subscribers(self, count: int, timeout_s: float) -> None:
        """Until every volatile publisher but ``/clock``'s (read by sim-time nodes, not by whom the replay is for)
        has ``count`` matched subscriptions; BagError naming a topic on timeout. A latched topic (``planned_path``,
        the run info, which quadpend's recorder takes from its own run) reaches a later subscriber anyway."""
        deadline = time.monotonic() + timeout_s
        for publisher in self.all_publishers():
            latched = publisher.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
            if publisher.topic_name == CLOCK_TOPIC or latched:
                continue
            while publisher.get_subscription_count() < count:
                if time.monotonic() > deadline:
                    raise BagError(
                        f"{publisher.topic_name} has {publisher.get_subscription_count()} "
                        f"subscribers after {timeout_s} s, waited for {count}"
                    )
                time.sleep(0.005)

    def play(self, rate: float, start_s: float, loop: bool) -> None:
        """Publish the selected messages at ``(t - t_begin) / rate`` after the start; repeat if ``loop``.

        ``t_begin`` is the first selected message's timestamp plus ``start_s``.
        """
        selected = set(self.publishers_by_topic)
        messages = [m for m in self.raw.messages if m[1] in selected]
        if not messages:
            return
        begin = messages[0][0] + round(start_s * 1e9)
        # latched topics (transient local, depth 1: planned_path, run info): the last message before the start
        # still goes out first, as a late joiner of the recorded run would have received it
        latched = {
            name
            for name in selected
            if (qos := self.raw.topics[name].qos) is not None
            and qos.durability == "transient_local"
            and qos.depth == 1
        }
        before = {m[1]: m for m in messages if m[0] < begin and m[1] in latched}
        played = sorted(before.values(), key=lambda m: m[0]) + [m for m in messages if m[0] >= begin]
        publishers = self.publishers_by_topic
        clock = self.synthetic_clock
        while True:
            wall_start = time.monotonic()
            last_clock = -1
            for timestamp, topic, data in played:
                due = wall_start + max(0, timestamp - begin) * 1e-9 / rate
                while (delay := due - time.monotonic()) > 0:
                    time.sleep(min(delay, _LONGEST_SLEEP_S))
                if clock is not None and timestamp > last_clock:
                    last_clock = timestamp
                    msg = Clock()
                    msg.clock.sec, msg.clock.nanosec = divmod(timestamp, 1_000_000_000)
                    clock.publish(msg)
                    self.counts[CLOCK_TOPIC] += 1
                publishers[topic].publish(data)
                self.counts[topic] += 1
            if not loop:
                break
        for publisher in self.all_publishers():
            if publisher.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                publisher.wait_for_all_acked(_ACK_TIMEOUT)


class _LiveView:
    """foxglove_bridge_node beside the replay node, spun by a daemon thread until :meth:`close`."""

    def __init__(self, viewer: tuple[str, int], replayer: ReplayNode, timeout_s: float, node_kwargs: dict) -> None:
        import threading

        from rclpy.parameter import Parameter

        from quadpend_sim.nodes.foxglove_bridge_node import FoxgloveBridgeNode
        from quadpend_sim.ros.node_support import make_executor

        host, port = viewer
        # the bag has the per-tick topics, not the viewer feeds a graph publishes (its bridge reads those)
        remaps = ["--ros-args", "-r", f"{ra.TOPIC_VIEWER_STATE}:={ra.TOPIC_STATE}",
                  "-r", f"{ra.TOPIC_VIEWER_SETPOINT}:={ra.TOPIC_SETPOINT}"]
        # in the run's namespace, as the graph's bridge was: its relative topics are then the bag's
        namespace = (replayer.raw.namespace or "/").rstrip("/") or "/"
        node_kwargs = {**node_kwargs, "namespace": namespace,
                       "cli_args": [*node_kwargs.get("cli_args", ()), *remaps]}
        self.bridge = FoxgloveBridgeNode(parameter_overrides=[Parameter("host", value=host),
                                                              Parameter("port", value=int(port))], **node_kwargs)
        self.executor = make_executor(self.bridge.context)  # the replay's context, which may not be rclpy's default
        self.executor.add_node(self.bridge)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        shown = [p for p in replayer.all_publishers() if p.topic_name in self.bridge.topics]
        deadline = time.monotonic() + timeout_s
        for publisher in shown:
            while publisher.get_subscription_count() < 1:
                if time.monotonic() > deadline:
                    self.close()
                    raise BagError(f"the live view did not subscribe to {publisher.topic_name} "
                                   f"within {timeout_s} s")
                time.sleep(0.005)

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def drain(self, published: dict[str, int], timeout_s: float = 5.0) -> None:
        """Until the bridge has shown every replayed state (acknowledged by DDS is not yet taken), or, sampling,
        has taken the newest one (two sample periods after the replay's end), and handed its last batch to the
        server. BagError if the bridge's sampling thread failed."""
        bridge = self.bridge
        if bridge.sampler is None:
            states = published.get(bridge.resolve_topic_name(ra.TOPIC_VIEWER_STATE), 0)

            def shown() -> bool:
                return bridge.states_handled >= states
        else:
            periods = bridge.sample_periods

            def shown() -> bool:
                return bridge.sample_periods >= periods + 2
        deadline = time.monotonic() + timeout_s
        while (not shown() or bridge.outbox.pending) and time.monotonic() < deadline and not bridge.exit_code:
            time.sleep(0.01)
        if bridge.exit_code:  # its sampling thread failed: the replay played, the view did not show it
            raise BagError(f"the live view stopped: {bridge.failure}")

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)
        self.executor.remove_node(self.bridge)
        self.bridge.destroy_node()


def replay(
    bag_dir,
    rate: float = 1.0,
    topics=None,
    start_s: float = 0.0,
    loop: bool = False,
    publish_clock: bool = True,
    *,
    wait_for_subscribers: int = 0,
    wait_timeout_s: float = 10.0,
    context=None,
    viewer: tuple[str, int] | None = None,
    on_viewer_ready=None,
) -> dict[str, int]:
    """Republish a bag's messages with their recorded timing scaled by ``rate``.

    Parameters
    ----------
    bag_dir : path-like
        The bag (closed or not; an unclosed one is replayed up to its last complete chunk).
    rate : float
        Playback speed factor (> 0; 2 = twice as fast).
    topics : sequence of str, optional
        Topics to replay, fully qualified (``/state``) or relative to the run's namespace (``state``);
        default every recorded topic.
    start_s : float
        Skip the first ``start_s`` seconds of the bag (latched topics, transient local with depth 1, still
        send their last earlier message).
    loop : bool
        Start over at the end (until interrupted).
    publish_clock : bool
        Publish ``/clock`` (see the module docstring).
    wait_for_subscribers : int
        Before the first message, wait until every publisher has this many matched subscriptions.
    wait_timeout_s : float
        Limit of that wait (s).
    context : rclpy.context.Context, optional
        Context to create the node in; by default rclpy's default context, initialised (and shut down) here
        if it is not yet.
    viewer : (host, port), optional
        Also serve the live view (foxglove_bridge_node in this process, spun by a thread) of the replayed
        messages; playback starts once it is subscribed to every replayed topic it shows.
    on_viewer_ready : callable(url), optional
        Called with the live view's URL once it serves.

    Returns
    -------
    dict
        Messages published per topic (``/clock`` included).

    Raises
    ------
    InputError
        ``rate`` not finite and > 0, ``start_s`` negative or beyond the replayed messages, a loop of no length.
    BagError
        The bag cannot be read, a topic is not in it, or the subscribers did not appear in time.
    """
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
        raise InputError(f"rate must be a finite number > 0, got {rate!r}")
    if not isinstance(start_s, (int, float)) or not math.isfinite(start_s) or start_s < 0:
        raise InputError(f"start_s must be a finite number >= 0, got {start_s!r}")
    if isinstance(wait_for_subscribers, bool) or not isinstance(wait_for_subscribers, int) or wait_for_subscribers < 0:
        raise InputError(f"wait_for_subscribers must be an integer >= 0, got {wait_for_subscribers!r}")
    if topics is not None and list(topics) == ["all"]:
        topics = None  # as the recorder's topics: every recorded topic
    raw = read_raw(Path(bag_dir))
    if not raw.messages:
        raise BagError(f"{raw.path}: empty bag: nothing to replay")
    selected = _select(raw.topics, raw.namespace, topics, publish_clock)
    replayed = set(selected)
    stamps = [m[0] for m in raw.messages if m[1] in replayed]
    span_ns = max(stamps) - min(stamps) if stamps else 0  # (in ns, as play() counts: 0.19 s is 190 000 000)
    if round(start_s * 1e9) > span_ns:
        raise InputError(f"start_s {start_s!r} is beyond the end of the replayed messages ({span_ns * 1e-9:.3f} s)")
    if loop and round(start_s * 1e9) == span_ns:
        raise InputError(f"nothing to loop: the replayed messages from start_s {start_s!r} on span 0 s")
    own_context = context is None and not rclpy.ok()
    if own_context:
        from quadpend_sim.ros.node_support import use_quadpend_dds_profile

        use_quadpend_dds_profile()  # its writers repair a reader's missed sample as quickly as the graph's do
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    try:
        node_kwargs = {"context": context} if context is not None else {}
        node = ReplayNode(raw, selected, publish_clock, **node_kwargs)
        live_view = None
        try:
            if viewer is not None:
                live_view = _LiveView(viewer, node, wait_timeout_s, node_kwargs)
                if on_viewer_ready is not None:
                    on_viewer_ready(live_view.bridge.url)
            if wait_for_subscribers > 0:
                node.wait_for_subscribers(wait_for_subscribers, wait_timeout_s)
            interrupted = False
            try:
                node.play(float(rate), float(start_s), loop)
            except KeyboardInterrupt:  # the end of a loop; any other replay stopped before its end
                interrupted = not loop
            if live_view is not None and not interrupted:
                live_view.drain(node.counts)
            if interrupted:
                raise KeyboardInterrupt
            return dict(node.counts)
        finally:
            if live_view is not None:
                live_view.close()
            node.destroy_node()
    finally:
        if own_context:
            rclpy.shutdown()
