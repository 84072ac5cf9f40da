"""Helpers for tests that run ROS 2 nodes: condition waits with timeouts and subprocess cleanup.

``BackgroundNode`` (an in-process listener node spun by a thread) is the package's own
:class:`quadpend_sim.ros.background_node.BackgroundNode`, which the benchmarks use too.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator

from quadpend_sim.ros.background_node import BackgroundNode

__all__ = ["BackgroundNode", "call_service", "forbid_rclpy_deserializer", "nodes_in_context", "running", "stop",
           "wait_for", "where_is"]


@contextlib.contextmanager
def nodes_in_context(context) -> Iterator[None]:
    """Node classes built inside this block join ``context`` (they take no context argument themselves)."""
    from rclpy.node import Node

    original = Node.__init__

    def with_context(self, name, **kwargs):
        original(self, name, context=context, **kwargs)

    Node.__init__ = with_context
    try:
        yield
    finally:
        Node.__init__ = original


def wait_for(condition: Callable[[], bool], timeout_s: float, spin: Callable[[], None] | None = None,
             what: str | Callable[[], str] = "condition") -> None:
    """Spin (if given) until ``condition()`` holds; AssertionError naming ``what`` after ``timeout_s`` (a callable
    ``what`` is asked then, so it can tell what had happened by the deadline)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what() if callable(what) else what}")
        if spin is not None:
            spin()
        else:
            time.sleep(0.01)


def call_service(executor, send: Callable[[], object], what: str, attempts: int = 3,
                 attempt_timeout_s: float = 10.0):
    """The response to ``send()`` (a call that returns an rclpy Future), sending again if none comes.

    ``wait_for_service`` returns once the client has matched the server's endpoints, but the server may not
    yet have matched the client's response reader: Fast DDS then waits a bounded time and drops the
    response (ros2/rmw_fastrtps#390). A client that must get an answer repeats the (idempotent) request.
    """
    for _ in range(attempts):
        future = send()
        executor.spin_until_future_complete(future, timeout_sec=attempt_timeout_s)
        if future.done():
            return future.result()
        future.cancel()
    raise AssertionError(f"no response to {what} after {attempts} requests of {attempt_timeout_s} s each")


@contextlib.contextmanager
def running(cmd: list[str], env: dict, **kwargs) -> Iterator[subprocess.Popen]:
    """Start ``cmd`` in its own process group; on exit SIGINT it, then SIGKILL after 5 s."""
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)
    try:
        yield proc
    finally:
        stop(proc)


def where_is(proc: subprocess.Popen, lines: int = 40) -> str:
    """For a failed wait on a node process: how it ended and the tail of its output; a process still running is
    first asked for its threads' stacks (quadpend_sim.runtime.STACK_DUMP_SIGNAL) and then stopped."""
    from quadpend_sim.runtime import STACK_DUMP_SIGNAL

    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, STACK_DUMP_SIGNAL)
        time.sleep(0.5)
        how = "was still running (its stacks follow)"
    else:
        how = f"had exited with status {proc.returncode}"
    stop(proc, close_streams=False)
    streams = [stream for stream in (proc.stdout, proc.stderr) if stream is not None and not stream.closed]
    output = "".join(stream.read() for stream in streams)
    return f"{proc.args[0]} {how}:\n" + "\n".join(output.splitlines()[-lines:])


def stop(proc: subprocess.Popen, timeout_s: float = 5.0, close_streams: bool = True) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=timeout_s)
    for stream in (proc.stdout, proc.stderr) if close_streams else ():
        if stream is not None:
            stream.close()


def forbid_rclpy_deserializer(monkeypatch) -> None:
    """From here on in this test, a ``ros/wire.py`` reader that falls back to rclpy's deserializer fails it (the
    bytes were not read on the fast path)."""
    from quadpend_sim.ros import wire

    def refuse(data, type_name):
        raise AssertionError(f"{type_name} of {len(data)} bytes went through rclpy's deserializer")

    monkeypatch.setattr(wire, "_deserialize", refuse)
