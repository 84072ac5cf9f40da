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

        self.name = name
        self.context = rclpy.Context()
        rclpy.init(context=self.context, **({} if domain is None else {"domain_id": domain}))
        self.node = rclpy.create_node(name, context=self.context, namespace=namespace)
        # a reporting listener is waited for by sim_node's start gate (its readers too), so it hears tick 0
        self.match_reporter = MatchReporter(self.node)
        self.error: Exception | None = None  # what stopped the spinning thread, if not close()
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
        except Exception as error:
            # a failed callback: the node would go deaf unnoticed, so close() raises it. Not an error of a spin
            # that close() shut the context down under (the wait set of a context no longer valid)
            if self.context.ok():
                self.error = error

    def close(self) -> None:
        """Shut the context down and wait for the spinning thread (safe to call twice). RuntimeError if the
        thread had stopped on an exception of a callback: what the node heard ends there."""
        if self.context.ok():
            rclpy.shutdown(context=self.context)
        self.thread.join(timeout=5)
        if self.error is not None:
            error, self.error = self.error, None
            raise RuntimeError(f"{self.name} stopped spinning: {type(error).__name__}: {error}") from error
