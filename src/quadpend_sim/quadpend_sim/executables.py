"""The console scripts of the node executables (``ros2 run quadpend_sim sim_node``).

A node's SIGINT/SIGTERM handling starts in ``run_nodes``, after its modules have imported (numpy, rclpy, the
plant's kernels: 0.5 s alone, over 2 s with a graph's five processes starting on two cores). A terminal's Ctrl-C
in that window would raise KeyboardInterrupt inside an import and print its traceback. Each script here first makes
such a signal end the process quietly with 128 + the signal, as the node does once it runs.
"""

from __future__ import annotations

import functools
import importlib
import os
import signal
from collections.abc import Callable


def _end_quietly(signum: int, frame) -> None:
    # at once, not by raising: an exception raised in the middle of an import can come out as another one
    # (Python 3.11 wraps one raised in a class body's __set_name__ in a RuntimeError, which pydantic models
    # meet), and before run_nodes takes the signal over nothing is open that must be closed
    os._exit(128 + signum)


def run(module: str) -> int:
    """``module``'s ``main()``, with SIGINT and SIGTERM ending the process quietly until it takes them over."""
    signal.signal(signal.SIGINT, _end_quietly)
    signal.signal(signal.SIGTERM, _end_quietly)
    return importlib.import_module(module).main()


def entry(module: str) -> Callable[[], int]:
    """The console script of the node ``module``: :func:`run` of it."""
    return functools.partial(run, module)


sim_node = entry("quadpend_sim.nodes.sim_node")
trajectory_node = entry("quadpend_sim.nodes.trajectory_node")
recorder_node = entry("quadpend_sim.nodes.recorder_node")
foxglove_bridge_node = entry("quadpend_sim.nodes.foxglove_bridge_node")
