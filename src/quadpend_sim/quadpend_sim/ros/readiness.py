"""Matched-endpoint reports: how sim_node knows every node of the graph is ready to answer tick 0.

Graph discovery (``count_subscribers``) says a reader exists; it does not say that DDS has matched it to a given
writer, which on a loaded machine can happen seconds later. A volatile reliable writer delivers nothing it wrote
before that match. So every node runs a :class:`MatchReporter`: it publishes, latched on ``graph/matches``
(relative: one report topic per namespace), each of its publishers' own matched-subscription count
(``Publisher.get_subscription_count()``) and each subscription's matched-publisher count, whenever they change.
sim_node's start gate (:class:`StartGate`) reads these reports: an entry ``T:subscribers:N`` holds once every
publisher of ``T`` on the graph is matched to at least ``N`` readers by its own count (sim_node's own
publishers directly; a publisher whose node does not report, such as a ROS tool, by graph discovery).
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile

from quadpend_sim.ros import qos

TOPIC_MATCHES = "graph/matches"
_POLL_PERIOD_S = 0.05
_IGNORED = ("/rosout", "/parameter_events")


def _fully_qualified(node: Node) -> str:
    namespace = node.get_namespace().rstrip("/")
    return f"{namespace}/{node.get_name()}"


class MatchReporter:
    """Publishes ``node``'s matched-endpoint counts on ``graph/matches`` whenever they change."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self._publisher = node.create_publisher(DiagnosticArray, TOPIC_MATCHES, qos.profile("latched"))
        self._last: dict[str, int] | None = None
        # a steady-clock timer: the node's clock may be /clock, which stands still before tick 0
        node.create_timer(_POLL_PERIOD_S, self.poll, clock=Clock(clock_type=ClockType.STEADY_TIME))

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
            if subscription.topic_name.startswith(_IGNORED):
                continue
            key = f"subscription:{subscription.topic_name}"
            counts[key] = min(counts.get(key, 1 << 30), subscription.get_publisher_count())
        return counts

    def poll(self) -> None:
        counts = self.counts()
        if counts == self._last:
            return
        self._last = counts
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=_fully_qualified(self._node),
                                  message="matched endpoints", hardware_id="quadpend")
        status.values = [KeyValue(key=key, value=str(value)) for key, value in sorted(counts.items())]
        self._publisher.publish(DiagnosticArray(status=[status]))


class StartGate:
    """sim_node's start gate: ``topic:subscribers|publishers:N`` entries, topic names resolved as the node
    resolves its own (remaps, namespace).

    - ``T:subscribers:N``: at least one publisher of ``T`` is on the graph and each is matched to at least ``N``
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
        # one latched sample per reporting node: a history as deep as the graph is large
        profile = qos.TABLE["latched"].to_rclpy()
        depth_profile = QoSProfile(history=profile.history, depth=100, reliability=profile.reliability,
                                   durability=profile.durability)
        node.create_subscription(DiagnosticArray, TOPIC_MATCHES, self._on_report, depth_profile)

    def _on_report(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            counts = {}
            for item in status.values:
                try:
                    counts[item.key] = int(item.value)
                except ValueError:
                    continue
            self._reports[status.name] = counts

    def _own_publishers(self, topic: str) -> list:
        return [p for p in self._node.publishers if p.topic_name == topic]

    def matched_readers(self, topic: str) -> int:
        """The fewest readers any publisher of ``topic`` is matched to (0 without a publisher)."""
        me = _fully_qualified(self._node)
        counts = []
        for info in self._node.get_publishers_info_by_topic(topic):
            owner = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
            if owner == me:
                counts += [p.get_subscription_count() for p in self._own_publishers(topic)]
                continue
            report = self._reports.get(owner, {})
            key = f"publisher:{topic}"
            counts.append(report[key] if key in report else self._node.count_subscribers(topic))
        return min(counts) if counts else 0

    def unmet(self) -> list[str]:
        """The entries that do not hold yet, as 'entry (have N)'."""
        unmet = []
        for entry, topic, kind, count in self._entries:
            have = self.matched_readers(topic) if kind == "subscribers" else self._node.count_publishers(topic)
            if have < count:
                unmet.append(f"{entry} (have {have})")
        return unmet
