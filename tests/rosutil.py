"""Helpers for tests that run ROS 2 nodes: condition waits with timeouts and subprocess cleanup."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator


def wait_for(condition: Callable[[], bool], timeout_s: float, spin: Callable[[], None] | None = None,
             what: str = "condition") -> None:
    """Spin (if given) until ``condition()`` holds; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        if spin is not None:
            spin()
        else:
            time.sleep(0.01)


@contextlib.contextmanager
def running(cmd: list[str], env: dict, **kwargs) -> Iterator[subprocess.Popen]:
    """Start ``cmd`` in its own process group; on exit SIGINT it, then SIGKILL after 5 s."""
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)
    try:
        yield proc
    finally:
        stop(proc)


def stop(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=timeout_s)
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


class BackgroundNode:
    """An rclpy node in its own context, spun by a daemon thread until :meth:`close` (for test listeners)."""

    def __init__(self, name: str, domain: int | None = None, namespace: str | None = None) -> None:
        import threading

        import rclpy

        self.context = rclpy.Context()
        rclpy.init(context=self.context, **({} if domain is None else {"domain_id": domain}))
        self.node = rclpy.create_node(name, context=self.context, namespace=namespace)
        from quadpend_sim.ros.readiness import MatchReporter

        # a reporting listener is waited for by sim_node's start gate (its readers too), so it hears tick 0
        self.match_reporter = MatchReporter(self.node)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # the context went down under the spinning thread
            pass

    def close(self) -> None:
        import rclpy

        rclpy.shutdown(context=self.context)
        self.thread.join(timeout=5)
