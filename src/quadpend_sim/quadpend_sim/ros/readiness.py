"""Matched-endpoint reports: how sim_node knows every node of the graph is ready to answer tick 0.

Graph discovery (``count_subscribers``) says a reader exists; it does not say that DDS has matched it to a
given writer, which on a loaded machine can happen seconds later. A volatile reliable writer delivers nothing
it wrote before that match. So every node runs a :class:`MatchReporter`: it publishes, latched on
``graph/matches`` (relative: one report topic per namespace), each of its publishers' own matched-subscription
count (``Publisher.get_subscription_count()``) and each subscription's matched-publisher count, whenever they
change. sim_node's start gate (:class:`StartGate`) reads these reports: an entry ``T:subscribers:N`` holds
once every publisher of ``T`` on the graph is matched to at least ``N`` readers by its own count, and every
reporting reader of ``T`` is matched to every publisher of ``T`` by its own count. Both sides matter: a
volatile reader that matches a writer late does not receive what the writer sent before, even if the writer
had matched it already. sim_node's own endpoints count directly; those of a node that does not report (a ROS
tool, ``ros2 topic pub``) by graph discovery. Every node creates its reporter first, so a graph view that
shows a node's endpoints shows its reporter too (one node-entities update), and its endpoints are never
mistaken for a tool's.

Only the start gate reads the reports, and only before tick 0. So sim_node marks its report
``run:started`` once the gate has opened (:meth:`MatchReporter.mark_started`), and every reporter that reads
that mark polls every ``RUNNING_POLL_PERIOD_S`` from then on instead of every ``POLL_PERIOD_S``: each poll is an
executor timer event, which costs more CPU than the poll (docs/performance.md, "The match reports after tick 0"),
and a graph's reporters took 20 of them a second per node for the whole run. When any reporter leaves the graph
(the sim_node whose run ended, most often), the others poll at once and every ``POLL_PERIOD_S`` again, so that the
next sim_node's gate reads counts without the one that left, not a second-old report that still has it; after
``DEPARTURE_CHECK_S`` the marks of nodes still on the graph count again (another node left mid-run).
"""

from __future__ import annotations

import functools
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile

from quadpend_sim.ros import qos
from quadpend_sim.ros.node_support import steady_timer

TOPIC_MATCHES = "graph/matches"
POLL_PERIOD_S = 0.05
#: once the run has started: nothing waits on the reports, which still follow a change within this period
RUNNING_POLL_PERIOD_S = 1.0
#: the key of sim_node's report that says its start gate opened
RUN_STARTED_KEY = "run:started"
#: after a reporter left, how long the polls stay fast before a mark whose node is still on the graph counts
#: again (graph discovery follows a departure within milliseconds)
DEPARTURE_CHECK_S = 1.0
_IGNORED = ("/rosout", "/parameter_events")


def reports_qos() -> QoSProfile:
    """A reader of ``graph/matches``: latched, with one sample per reporting node (a history as deep as the graph
    is large), so that reports arriving together are all read."""
    profile = qos.TABLE["latched"].to_rclpy()
    return QoSProfile(history=profile.history, depth=100, reliability=profile.reliability,
                      durability=profile.durability)


def _fully_qualified(node: Node) -> str:
    namespace = node.get_namespace().rstrip("/")
    return f"{namespace}/{node.get_name()}"


def _locked(method):
    """``method`` under the reporter's lock: a reporter polled from its node's own thread (``timer=False``) has its
    callbacks run on the executor's meanwhile, and a departure marked between a check and its reset was lost."""
    @functools.wraps(method)
    def locked(self, *args, **kwargs):
        with self._lock:
            return method(self, *args, **kwargs)
    return locked


class MatchReporter:
    """Publishes ``node``'s matched-endpoint counts on ``graph/matches`` whenever they change: polled every
    :attr:`poll_period_s` by a timer of the node, or, with ``timer=False``, by whoever calls :meth:`poll` that
    often (a node with its own clock thread, which spares its executor a timer event per poll). The period is
    ``POLL_PERIOD_S`` until a report says the run has started, ``RUNNING_POLL_PERIOD_S`` after."""

    def __init__(self, node: Node, timer: bool = True) -> None:
        self._node = node
        self._lock = threading.RLock()  # (reentrant: a callback may poll)
        self._publisher = node.create_publisher(DiagnosticArray, TOPIC_MATCHES, qos.profile("latched"))
        self._reports = node.create_subscription(
            DiagnosticArray, TOPIC_MATCHES, self._on_report, reports_qos(),
            event_callbacks=SubscriptionEventCallbacks(matched=self._on_reporters_matched))
        self._last: dict[str, int] | None = None
        self._started = False  # this node's own report carries the mark (sim_node's)
        self._started_by: set[str] = set()  # the nodes whose newest report carries it
        self._departure_s: float | None = None  # monotonic time a reporter left; the marks wait for a check
        self._timer = None
        if timer:
            self.start_timer()

    @property
    def running(self) -> bool:
        """A report (this node's own, or the newest of the node that marked it) says the run has started, and no
        reporter has left since (until ``DEPARTURE_CHECK_S`` tells whether the one that marked it is still there)."""
        return self._started or (bool(self._started_by) and self._departure_s is None)

    @property
    def poll_period_s(self) -> float:
        return RUNNING_POLL_PERIOD_S if self.running else POLL_PERIOD_S

    def start_timer(self) -> None:
        """Poll from a timer of the node, every :attr:`poll_period_s` (the default; for a ``timer=False`` reporter
        whose node cannot poll it that often after all)."""
        self._timer = steady_timer(self._node, self.poll_period_s, self.poll)

    @_locked
    def mark_started(self) -> None:
        """The start gate has opened (sim_node): the report says ``run:started``, and the polls slow down."""
        self._started = True
        self._follow_period()
        self.poll()

    @_locked
    def _on_report(self, msg: DiagnosticArray) -> None:
        """A node's newest report: with the mark, its run has started; without it (a restarted sim_node's first
        report), its start gate waits again, and the polls go back to ``POLL_PERIOD_S`` at once. This node's own
        name is skipped: its own mark is ``_started`` (a report of that name is a predecessor's, still latched)."""
        was_running = self.running
        me = _fully_qualified(self._node)
        for status in msg.status:
            if status.name == me:
                continue
            if any(item.key == RUN_STARTED_KEY for item in status.values):
                self._started_by.add(status.name)
            else:
                self._started_by.discard(status.name)
        if self.running != was_running:
            self._follow_period()
            if not self.running:
                self._poll_soon()

    @_locked
    def _on_reporters_matched(self, info) -> None:
        """A reporter joined or left ``graph/matches``. One that left may have taken matches of this node's
        endpoints with it: report them fresh and fast, and check after ``DEPARTURE_CHECK_S`` which marks are of
        nodes still on the graph. (The counts' changes are net since the last event: a departure and an arrival
        together leave ``current_count_change`` 0, and only ``total - current`` shows the departure.)"""
        if info.total_count_change - info.current_count_change > 0 and self._started_by:
            was_running = self.running
            self._departure_s = time.monotonic()
            if was_running:
                self._follow_period()
                self._poll_soon()

    def _check_departure(self) -> None:
        """``DEPARTURE_CHECK_S`` after a reporter left: only the marks of nodes still reporting count."""
        if self._departure_s is None or time.monotonic() - self._departure_s < DEPARTURE_CHECK_S:
            return
        reporting = {_owner(info) for info in
                     self._node.get_publishers_info_by_topic(self._node.resolve_topic_name(TOPIC_MATCHES))}
        self._started_by &= reporting
        self._departure_s = None
        if self.running:
            self._follow_period()

    def _poll_soon(self) -> None:
        """Poll now if a timer of the node polls (this is its executor's thread); a ``timer=False`` reporter's
        owner polls it at :attr:`poll_period_s` from its own thread."""
        if self._timer is not None:
            self.poll()

    def _follow_period(self) -> None:
        """The timer (if any) polls at :attr:`poll_period_s`, from now on."""
        if self._timer is not None:
            self._timer.timer_period_ns = int(self.poll_period_s * 1e9)
            self._timer.reset()  # else the next call keeps the old period's schedule

    def counts(self) -> dict[str, int]:
        """``publisher:<topic>`` -> matched subscriptions, ``subscription:<topic>`` -> matched publishers
        (the smallest, when the node has several endpoints on one topic)."""
        counts: dict[str, int] = {}
        for publisher in self._node.publishers:
            if publisher is self._publisher or publisher.topic_name.startswith(_IGNORED):
                continue
            key = f"publisher:{publisher.topic_name}"
            counts[key] = min(counts.get(key, 1 << 30), publisher.get_subscription_count())
        for subscription in self._node.subscriptions:
            if subscription is self._reports or subscription.topic_name.startswith(_IGNORED):
                continue
            key = f"subscription:{subscription.topic_name}"
            counts[key] = min(counts.get(key, 1 << 30), subscription.get_publisher_count())
        return counts

    @_locked
    def poll(self) -> None:
        self._check_departure()
        counts = self.counts()
        if self._started:
            counts[RUN_STARTED_KEY] = 1
        if counts == self._last:
            return
        self._last = counts
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK,
            name=_fully_qualified(self._node),
            message="matched endpoints",
            hardware_id="quadpend",
        )
        status.values = [KeyValue(key=key, value=str(value)) for key, value in sorted(counts.items())]
        self._publisher.publish(DiagnosticArray(status=[status]))


class StartGate:
    """sim_node's start gate: ``topic:subscribers|publishers:N`` entries, topic names resolved as the node
    resolves its own (remaps, namespace).

    - ``T:subscribers:N``: at least one publisher of ``T`` is on the graph and each is matched to at least
      ``N``
      subscriptions by its own count (see the module docstring);
    - ``T:publishers:N``: at least ``N`` publishers of ``T`` are on the graph.
    """

    def __init__(self, node: Node, entries) -> None:
        self._node = node
        self._entries = []
        for entry in entries:
            topic, kind, count = entry.rsplit(":", 2)
            self._entries.append((entry, node.resolve_topic_name(topic), kind, int(count)))
        self._reports: dict[str, dict[str, int]] = {}
        node.create_subscription(DiagnosticArray, TOPIC_MATCHES, self._on_report, reports_qos())

    def _on_report(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            counts = {}
            for item in status.values:
                try:
                    counts[item.key] = int(item.value)
                except ValueError:
                    continue
            self._reports[status.name] = counts

    def _reporting(self) -> set[str]:
        """Nodes that report (a publisher on the report topic): their endpoints count by their reports."""
        topic = self._node.resolve_topic_name(TOPIC_MATCHES)
        nodes = {_owner(info) for info in self._node.get_publishers_info_by_topic(topic)}
        return nodes | set(self._reports)

    def matched(self, topic: str) -> tuple[int, list[str]]:
        """(the fewest readers any publisher of ``topic`` is matched to, 0 without a publisher; the reporting
        readers of ``topic`` not yet matched to every publisher)."""
        node = self._node
        me = _fully_qualified(node)
        reporting = self._reporting()
        writers = node.get_publishers_info_by_topic(topic)
        counts = []
        for info in writers:
            owner = _owner(info)
            if owner == me:
                counts += [p.get_subscription_count() for p in node.publishers if p.topic_name == topic]
            elif owner in reporting:
                counts.append(self._reports.get(owner, {}).get(f"publisher:{topic}", 0))
            else:  # a node that does not report (a ROS tool): graph discovery is all there is
                counts.append(node.count_subscribers(topic))
        unmatched = []
        for info in node.get_subscriptions_info_by_topic(topic):
            owner = _owner(info)
            if owner == me:
                have = min(
                    (s.get_publisher_count() for s in node.subscriptions if s.topic_name == topic), default=0
                )
            elif owner in reporting:
                have = self._reports.get(owner, {}).get(f"subscription:{topic}", 0)
            else:
                continue  # a reader that does not report: only its writers' counts say anything
            if have < len(writers):
                unmatched.append(owner)
        return (min(counts) if counts else 0), unmatched

    def unmet(self) -> list[str]:
        """The entries that do not hold yet, as 'entry (have N)'."""
        unmet = []
        for entry, topic, kind, count in self._entries:
            if kind == "publishers":
                have = self._node.count_publishers(topic)
                if have < count:
                    unmet.append(f"{entry} (have {have})")
                continue
            have, unmatched = self.matched(topic)
            if have < count:
                unmet.append(f"{entry} (have {have})")
            elif unmatched:
                unmet.append(f"{entry} (readers not matched yet: {', '.join(sorted(unmatched))})")
        return unmet


def _owner(info) -> str:
    """Fully qualified node name of a graph endpoint (TopicEndpointInfo)."""
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"
