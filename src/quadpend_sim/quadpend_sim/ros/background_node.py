"""An rclpy node spun by a background thread: in-process listeners of tests and benchmarks.

The node lives in its own rclpy Context (so it never shares the global one of the process under test) and
is spun in slices by a daemon thread until :meth:`BackgroundNode.close`.
"""

from __future__ import annotations

import threading

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor


class BackgroundNode:
    """``self.node`` in ``self.context``, spun by a daemon thread; subscribe on it, then :meth:`close`."""

    def __init__(self, name: str, domain: int | None = None, namespace: str | None = None) -> None:
        from quadpend_sim.ros.readiness import MatchReporter

        self.context = rclpy.Context()
        rclpy.init(context=self.context, **({} if domain is None else {"domain_id": domain}))
        self.node = rclpy.create_node(name, context=self.context, namespace=namespace)
        # a reporting listener is waited for by sim_node's start gate (its readers too), so it hears tick 0
        self.match_reporter = MatchReporter(self.node)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, name=f"spin {name}", daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:
            pass  # close() shut the context down under the spinning thread

    def close(self) -> None:
        """Shut the context down and wait for the spinning thread (safe to call twice)."""
        if self.context.ok():
            rclpy.shutdown(context=self.context)
        self.thread.join(timeout=5)
