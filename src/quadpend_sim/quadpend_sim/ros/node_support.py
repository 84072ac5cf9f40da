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
    layers : config layers, optional
        Where the defaults come from; default config/paper.yaml (a plug-in outer loop adds its own section).
    """

    def __init__(self, node: Node, node_name: str, schema: Schema,
                 validate: Callable[[dict], None] | None = None, layers: config.Layers | None = None) -> None:
        self._node = node
        self._schema = schema
        self._validate_extra = validate
        self._listeners: list[Callable[[dict], None]] = []
        if layers is None:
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
    """The executor every quadpend node spins in.

    rclpy's EventsExecutor (rclpy.experimental, the default) dispatches from native code and makes a
    lockstep graph run 1.4x faster than the SingleThreadedExecutor (docs/performance.md);
    ``QUADPEND_EXECUTOR=single`` selects the latter. (Its intermittent bag gaps after a SIGKILLed publisher
    were late DDS matches, gone since the writers keep the run's history: qos.RUN_HISTORY_DEPTH.)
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
# tick 0); with a finite timeout both executors work. So every node waits in bounded slices.
_SPIN_SLICE_S = 1.0


def spin_until_done(executor, future) -> None:
    """Spin ``executor`` until ``future`` completes (works around the EventsExecutor no-timeout hang)."""
    import rclpy

    while not future.done() and rclpy.ok():
        executor.spin_until_future_complete(future, timeout_sec=_SPIN_SLICE_S)


def run_node(factory, name: str, args=None) -> int:
    """``main()`` of a node: init, build (a QuadpendError prints one line, exit 1), spin, shut down.

    A node with a ``done`` future (sim_node) returns its ``exit_code`` once the future completes.
    """
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.task import Future

    from quadpend_sim.errors import QuadpendError

    try:
        with rclpy.init(args=args):
            try:
                node = factory()
            except QuadpendError as error:
                print(f"{name}: {error}", file=sys.stderr)
                return 1
            executor = make_executor()
            executor.add_node(node)
            done = getattr(node, "done_future", None)
            # a node without a done future spins until shutdown (SIGINT)
            spin_until_done(executor, done if done is not None else Future())
            if done is not None:
                return int(getattr(node, "exit_code", 0))
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    return 0
