"""ROS parameter plumbing shared by every quadpend node.

Each node declares exactly the keys of its section of ``config/paper.yaml`` (plus the shared ``/**``
section), with the YAML values as defaults and the settings dataclass field descriptions as
descriptors. Values set at launch (``--params-file``) or at runtime are validated by building the
node's settings dataclasses; a bad value is rejected with the dataclass' one-line reason.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable, Sequence

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from quadpend_sim.settings import config
from quadpend_sim.errors import ConfigError

Schema = Sequence[tuple[type, str]]  # (settings dataclass, dotted key prefix)


def _field_info(schema: Schema) -> dict[str, tuple[str, type | None]]:
    """Dotted key -> (description, annotation), descending into nested settings dataclasses."""
    info: dict[str, tuple[str, type | None]] = {}
    for cls, prefix in schema:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            annotation = hints.get(f.name)
            if dataclasses.is_dataclass(annotation):
                info.update(_field_info([(annotation, prefix + f.name + ".")]))
            else:
                info[prefix + f.name] = (f.metadata.get("description", ""), annotation)
    return info


def _coerce(value, annotation):
    """YAML writes 100 where a float is meant; ROS would then type the parameter as an integer."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if annotation is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, list) and (annotation is None or origin in (tuple, list)):
        wants_float = annotation is None or float in args
        if wants_float and value and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            if any(isinstance(v, float) for v in value) or annotation is not None:
                return [float(v) for v in value]
    return value


class ParameterBinding:
    """The declared parameters of one node and their validation.

    Parameters
    ----------
    node : rclpy.node.Node
    node_name : str
        Section of the config file (``sim_node``, ``mpc_node``, ...).
    schema : sequence of (dataclass, prefix)
        The settings this node builds; used for descriptions, types and validation.
    validate : callable(dict) -> None, optional
        Extra validation of the whole parameter dict (raise ConfigError).
    """

    def __init__(self, node: Node, node_name: str, schema: Schema,
                 validate: Callable[[dict], None] | None = None) -> None:
        self._node = node
        self._schema = schema
        self._validate_extra = validate
        self._listeners: list[Callable[[dict], None]] = []
        layers = config.load_layers([config.default_config_path()])
        defaults = config.node_parameters(layers, node_name)
        info = _field_info(schema)
        for name in sorted(defaults):
            description, annotation = info.get(name, ("", None))
            default = _coerce(defaults[name], annotation)
            node.declare_parameter(name, default, ParameterDescriptor(name=name, description=description))
        self.values = {name: node.get_parameter(name).value for name in defaults}
        self.validate(self.values)  # a bad --params-file value stops the node here, with the reason
        node.add_on_set_parameters_callback(self._on_set)
        if hasattr(node, "add_post_set_parameters_callback"):
            node.add_post_set_parameters_callback(self._after_set)

    def build(self, cls: type, prefix: str = ""):
        return config.build(cls, self.values, prefix)

    def validate(self, values: dict) -> None:
        for cls, prefix in self._schema:
            config.build(cls, values, prefix)
        if self._validate_extra is not None:
            self._validate_extra(values)

    def on_change(self, listener: Callable[[dict], None]) -> None:
        """Call ``listener(values)`` after an accepted runtime change."""
        self._listeners.append(listener)

    def _on_set(self, parameters) -> SetParametersResult:
        candidate = dict(self.values)
        for p in parameters:
            if p.name not in candidate:
                return SetParametersResult(successful=False, reason=f"unknown parameter {p.name!r}")
            candidate[p.name] = p.value
        try:
            self.validate(candidate)
        except ConfigError as error:
            return SetParametersResult(successful=False, reason=str(error))
        except (TypeError, ValueError) as error:
            return SetParametersResult(successful=False, reason=f"invalid value: {error}")
        return SetParametersResult(successful=True)

    def _after_set(self, parameters) -> None:
        for p in parameters:
            self.values[p.name] = p.value
        for listener in self._listeners:
            listener(self.values)


def make_executor():
    """The executor every quadpend node spins in (run_node, the recorder's drain, bench).

    rclpy's EventsExecutor (rclpy.experimental, the default) dispatches from native code and makes a
    lockstep graph run 1.4x faster than the SingleThreadedExecutor (docs/performance.md), and takes a raw
    message in ~20 us against ~110 us, which decides whether the recorder keeps up with a lockstep run;
    ``QUADPEND_EXECUTOR=single`` selects the SingleThreadedExecutor.
    """
    import os

    from rclpy.executors import SingleThreadedExecutor

    if os.environ.get("QUADPEND_EXECUTOR", "events") == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:  # older distros
            return SingleThreadedExecutor()
        return EventsExecutor()
    return SingleThreadedExecutor()


# EventsExecutor.spin() and spin_until_future_complete(future) WITHOUT a timeout busy-loop on clock_gettime
# and never dispatch a timer or message (rclpy Kilted wheels, measured: 100 % CPU, sim_node never published
# tick 0); with a finite timeout both executors work. So every node waits in bounded slices, which also bounds
# how long a stop request waits to be seen.
_SPIN_SLICE_S = 0.2
# After a stop request, a node with a done future (sim_node) gets this long to end its run between ticks.
_STOP_GRACE_S = 5.0


def spin_until_done(executor, future) -> None:
    """Spin ``executor`` until ``future`` completes (works around the EventsExecutor no-timeout hang)."""
    import rclpy

    while not future.done() and rclpy.ok():
        executor.spin_until_future_complete(future, timeout_sec=_SPIN_SLICE_S)


class StopRequest:
    """SIGINT/SIGTERM handler that only records the request.

    rclpy's own handler raises KeyboardInterrupt wherever the main thread happens to be, which may be inside
    a callback that native code (pybind11) called: "Unable to convert call argument", or an abort in
    ``error_already_set``. Recording a flag and letting the spin loop act on it between slices keeps any
    number of signals (a terminal's Ctrl-C to the process group plus the one ros2 launch forwards) quiet.
    """

    def __init__(self) -> None:
        self.requested = False
        self.signals = 0

    def __call__(self, signum, frame) -> None:
        self.requested = True
        self.signals += 1

    def install(self) -> None:
        import signal

        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self)


def run_node(factory, name: str, args=None) -> int:
    """``main()`` of every quadpend node: init, build, spin, stop on SIGINT/SIGTERM, shut down.

    - A QuadpendError while building prints one line ``<name>: <reason>`` and returns 1.
    - A node with a ``done_future`` (sim_node, the recorder) returns its ``exit_code`` once the future
      completes; on a stop request its ``request_stop()`` is called (if it has one) and it gets
      ``_STOP_GRACE_S`` to complete the future. A node without one spins until the stop request.
    - A node's ``close(executor)`` (the recorder: drain and close the bag) runs before it is destroyed.
    """
    return run_nodes([(name, factory)], args)


def run_nodes(factories, args=None) -> int:
    """Several nodes in one process on one executor (``quadpend run --composed``), with :func:`run_node`'s rules.

    ``factories`` is a list of ``(name, factory)``, built in that order. The run ends when the first
    ``done_future`` of any node completes (or on a stop request, as in :func:`run_node`); then every node's
    ``close(executor)`` runs while all nodes are still on the executor, so the recorder's drain also lets the
    other nodes answer what they were sent. Returns the first nonzero ``exit_code``, the last built node first.
    """
    import sys
    import time

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future

    from quadpend_sim.errors import QuadpendError

    stop = StopRequest()
    stop.install()
    with rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO):
        nodes = []
        executor = make_executor()
        done = Future()
        try:
            for name, factory in factories:
                try:
                    node = factory()
                except QuadpendError as error:
                    print(f"{name}: {error}", file=sys.stderr)
                    return 1
                nodes.append(node)
                executor.add_node(node)
                node_done = getattr(node, "done_future", None)
                if node_done is not None:
                    node_done.add_done_callback(lambda _: done.done() or done.set_result(True))
            stoppable = [node for node in nodes if hasattr(node, "request_stop")]
            stop_seen_at = None
            while not done.done() and nodes[0].context.ok():
                if stop.requested and stop_seen_at is None:
                    stop_seen_at = time.monotonic()
                    if not stoppable:
                        break
                    for node in stoppable:
                        node.request_stop()
                if stop_seen_at is not None and time.monotonic() - stop_seen_at > _STOP_GRACE_S:
                    break
                executor.spin_until_future_complete(done, timeout_sec=_SPIN_SLICE_S)
        except ExternalShutdownException:
            pass
        finally:
            for node in nodes:
                if hasattr(node, "close"):
                    node.close(executor)
            for node in nodes:
                executor.remove_node(node)
                node.destroy_node()
        for node in reversed(nodes):
            code = int(getattr(node, "exit_code", 0))
            if code:
                return code
        return 0
