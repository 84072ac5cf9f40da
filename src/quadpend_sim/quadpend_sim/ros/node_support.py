"""ROS parameter plumbing shared by every quadpend node.

Each node declares exactly the keys of its section of ``config/paper.yaml`` (plus the shared ``/**``
section), described by the node's settings model (quadpend_sim.settings.schema,
quadpend_control.settings): the YAML value is the default, the field description and range go into the
``ParameterDescriptor``, and every key the node cannot apply while running is ``read_only``. Values given
at launch (``-p``, ``--params-file``) and at runtime (``ros2 param set``, ``SetParameters``) are validated
by the model; a bad value is refused with the model's one-line reason.
"""

from __future__ import annotations

import array
import difflib
import gc
import inspect
import math
import re
import signal
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.timer import TimerInfo

from quadpend_sim.errors import EXIT_INTERRUPTED, ConfigError, write_whole
from quadpend_sim.ros import qos
from quadpend_sim.runtime import dump_stacks_on_signal, single_threaded_blas
from quadpend_sim.settings import config, schema
from quadpend_sim.viewer.feed import FeedRate

#: keyword arguments every quadpend node passes to ``Node.__init__``: the overrides given with ``-p`` or
#: ``--params-file`` are declared as given, so :class:`ParameterBinding` sees each of them (a misspelt key
#: is named instead of silently ignored) and validates it before declaring the real parameter.
NODE_OPTIONS = {"automatically_declare_parameters_from_overrides": True}


def node_options(**node_kwargs) -> dict:
    """``Node.__init__`` keyword arguments: :data:`NODE_OPTIONS` under a node's own (the composed container's
    ``cli_args``, a test's ``context`` and ``parameter_overrides``)."""
    return {**NODE_OPTIONS, **node_kwargs}

#: parameters rclpy declares itself (and applies itself at runtime)
_RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")
_INT64_MIN, _INT64_MAX = -(2 ** 63), 2 ** 63 - 1


def _own(name: str) -> bool:
    return name not in _RCLPY_PARAMETERS and not name.startswith("qos_overrides.")


def _plain(value: Any) -> Any:
    """rclpy hands array parameters set through the SetParameters service over as ``array.array``."""
    return list(value) if isinstance(value, (array.array, tuple)) else value


def _descriptor(leaf: schema.Leaf, read_only: bool) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(name=leaf.name, description=leaf.description, read_only=read_only)
    if leaf.choices:  # ros2 param describe prints them under "Constraints"
        descriptor.additional_constraints = "one of " + ", ".join(repr(choice) for choice in leaf.choices)
    low, high, _ = leaf.bounds
    if low is None and high is None:
        return descriptor
    # ROS ranges are inclusive: an exclusive schema bound (gt=0) is declared as its edge, and the schema
    # refuses the edge itself with its own reason; an open side is the largest finite float, as every float
    # parameter is finite (schema.Float): ros2 param describe must not show inf as allowed
    if leaf.info.annotation is float:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=-sys.float_info.max if low is None else float(low),
            to_value=sys.float_info.max if high is None else float(high), step=0.0)]
    elif leaf.info.annotation is int:
        descriptor.integer_range = [IntegerRange(
            from_value=_INT64_MIN if low is None else math.ceil(low),
            to_value=_INT64_MAX if high is None else math.floor(high), step=1)]
    return descriptor


class ParameterBinding:
    """The declared parameters of one node, validated by its settings model.

    Parameters
    ----------
    node : rclpy.node.Node
        Built with :data:`NODE_OPTIONS`.
    node_name : str
        Section of the config file (``sim_node``, ``mpc_node``, ...).
    model : type
        The node's settings model (``SimNodeParameters``, ``MpcNodeParameters``, ...).
    live : iterable of str
        The keys the node applies when they change at runtime: exact names, or group prefixes ending in
        ``"."`` (``"kalman."``). Every other key is declared ``read_only``.
    layers : config layers, optional
        Where the defaults come from; default config/paper.yaml (a plug-in outer loop adds its own section).
    check : callable(settings) -> None, optional
        Rules beyond the model's (an outer loop's ``OuterLoopSpec.check``): a runtime change whose settings it
        refuses with a ConfigError is refused with that reason.

    Attributes
    ----------
    settings
        The validated model instance in force; replaced after every accepted runtime change.
    values : dict
        The flat parameter values in force (lists for arrays).

    Raises
    ------
    ConfigError
        An override that is no parameter of any node (with a close-match suggestion), or a value the
        model refuses (key, value and rule named). A parameter of another node (``layers`` names its
        sections) is ignored, with one log line.
    """

    def __init__(self, node: Node, node_name: str, model: type[schema.Settings],
                 live: Iterable[str] = (), layers: config.Layers | None = None,
                 check: Callable[[Any], None] | None = None) -> None:
        self._node = node
        self._model = model
        self._check = check
        self._accepted: tuple[dict, Any] | None = None  # (candidate values, settings) _on_set last accepted
        self._live = tuple(live)
        self._listeners: list[Callable[[Any], None]] = []
        self._mistyped: dict[str, Any] = {}  # this request's values of another type than declared (_convert)
        self.leaves = {leaf.name: leaf for leaf in schema.leaves(model)}
        if layers is None:
            layers = config.load_layers([config.default_config_path()])
        values = config.node_parameters(layers, node_name)
        others: list[str] = []
        for_every_node = None  # the keys the process's params files give only to every node, read once if needed
        for name, parameter in node.get_parameters_by_prefix("").items():
            if not _own(name):
                continue
            node.undeclare_parameter(name)  # declared again below, typed and described by the schema
            if name not in self.leaves:
                owners = sorted(section for section, params in layers.items()
                                if section != node_name and name in params)
                # another node's key from a params-file section for every node (`/**`): ignored, as a ROS 2 node
                # ignores overrides it does not declare; one given to this node by name is a mistake
                if owners and for_every_node is None:
                    for_every_node = config.keys_only_for_every_node(sys.argv, node.get_name())
                if owners and name in for_every_node:
                    others.append(f"{name} ({', '.join(owners)})")
                    continue
                raise ConfigError(f"{name}: unknown parameter of {node_name}"
                                  f"{_unknown_parameter_hint(name, node_name, layers)}")
            values[name] = _plain(parameter.value)
        if others:
            node.get_logger().info(f"ignoring parameters of other nodes: {', '.join(others)}")
        self.settings = model.from_params(values)
        self.values = self.settings.to_params()
        for name, value in self.values.items():
            leaf = self.leaves[name]
            node.declare_parameter(name, value, _descriptor(leaf, read_only=not self.is_live(name)),
                                   ignore_override=True)
        node.add_pre_set_parameters_callback(self._convert)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._after_set)

    def is_live(self, name: str) -> bool:
        """Whether the node applies ``name`` when it changes at runtime (else it is read-only)."""
        return any(name == key or (key.endswith(".") and name.startswith(key)) for key in self._live)

    def on_change(self, listener: Callable[[Any], None]) -> None:
        """Call ``listener(settings)`` after an accepted runtime change."""
        self._listeners.append(listener)

    def _convert(self, parameters: list[Parameter]) -> list[Parameter]:
        """An int where a float is declared (``ros2 param set ... 60``) is the float, as in the YAML.

        So is a string that rcl's YAML parser reads as a number: rclpy's own params-file reader
        (``parameter_dict_from_yaml_file``, used by ``ros2 param load``) turns ``1e-05`` into a string.

        Any other value of another type than declared, and a non-finite float, is held back: rclpy would refuse it
        before the checks with ``Wrong parameter type, expected '2' got '4'`` or a bare "out of range", naming
        neither the key nor the value, so it passes on the value in force and :meth:`_on_set` refuses the request
        with the model's reason for the value given.
        """
        self._mistyped = {}
        converted = []
        for p in parameters:
            current = self.values.get(p.name)
            value = _plain(p.value)
            if isinstance(current, float) and isinstance(value, str):
                value = config.rcl_scalar(value, quoted=False)
            if isinstance(current, float) and isinstance(value, (int, float)) and not isinstance(value, bool):
                p = Parameter(p.name, Parameter.Type.DOUBLE, float(value))
            elif (isinstance(current, list) and current and isinstance(current[0], float)
                  and isinstance(value, list) and value
                  and all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
                p = Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in value])
            non_finite = any(isinstance(v, float) and not math.isfinite(v)
                             for v in (p.value if isinstance(p.value, (list, tuple, array.array)) else [p.value]))
            if (p.name in self.leaves and current is not None and current != [] and p.type_ != Parameter.Type.NOT_SET
                    and (p.type_ != Parameter.Type.from_parameter_value(current) or non_finite)):
                # a non-finite float too: every float is finite (schema.Float), and the declared range, whose open
                # side is the largest float, would have rclpy refuse it with its generic "out of range"
                self._mistyped[p.name] = value
                p = Parameter(p.name, Parameter.Type.from_parameter_value(current), current)
            converted.append(p)
        return converted

    def _candidate(self, parameters: Iterable[Parameter]) -> dict[str, Any]:
        candidate = dict(self.values)
        for p in parameters:
            if p.name in self.leaves:
                candidate[p.name] = _plain(p.value)
        return candidate

    def _on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        mistyped = [p.name for p in parameters if p.name in self._mistyped]
        if mistyped:  # rclpy calls this once per parameter of a set_parameters request, once for an atomic one
            name, value = mistyped[0], self._mistyped.pop(mistyped[0])
            try:
                self._model.from_params({**self.values, name: value})
            except ConfigError as error:
                return SetParametersResult(successful=False, reason=str(error))
            declared = type(self.values[name]).__name__
            return SetParametersResult(successful=False, reason=f"{name} must be a {declared}, got {value!r}")
        if not any(p.name in self.leaves for p in parameters):
            return SetParametersResult(successful=True)  # rclpy's own (use_sim_time)
        candidate = self._candidate(parameters)
        try:
            settings = self._model.from_params(candidate)
            if self._check is not None and candidate != self.values:  # (the request's values, as _convert typed them)
                self._check(settings)
        except ConfigError as error:
            return SetParametersResult(successful=False, reason=str(error))
        # _after_set takes these settings instead of validating the same values again: `ros2 param load` sets
        # dozens of parameters one by one, on the executor that also runs the node's ticks
        self._accepted = (candidate, settings)
        return SetParametersResult(successful=True)

    def restore(self, settings) -> None:
        """Make ``settings`` (valid, from this binding) the ones in force again, and the node's parameters say
        so, without calling the listeners: a node that could not apply an accepted change keeps what it runs."""
        self.settings, self.values = settings, settings.to_params()
        changed = [Parameter(name, value=value) for name, value in self.values.items()
                   if _plain(self._node.get_parameter(name).value) != value]
        if changed:  # _after_set finds nothing changed against the values restored: no listener is called
            refused = [f"{p.name} ({r.reason})" for p, r in zip(changed, self._node.set_parameters(changed),
                                                                  strict=True) if not r.successful]
            if refused:
                self._node.get_logger().error(f"parameters show values not in force: {', '.join(refused)}")

    def _after_set(self, parameters: list[Parameter]) -> None:
        if not any(p.name in self.leaves for p in parameters):
            return
        candidate = self._candidate(parameters)
        accepted, self._accepted = self._accepted, None
        if accepted is not None and accepted[0] == candidate:
            settings = accepted[1]
        else:
            settings = self._model.from_params(candidate)
        values = settings.to_params()
        if values == self.values:  # nothing changed (`ros2 param load` of the node's own dump): no rebuild
            return
        self.settings, self.values = settings, values
        for listener in self._listeners:
            listener(self.settings)


def _unknown_parameter_hint(name: str, node_name: str, layers: config.Layers) -> str:
    """:func:`config.unknown_key_hint`, else the closest of the other nodes' keys (a typo of another node's key)."""
    if hint := config.unknown_key_hint(layers, node_name, name):
        return hint
    elsewhere = {key: section for section, params in layers.items() for key in params}
    close = difflib.get_close_matches(name, list(elsewhere), n=1, cutoff=0.8)
    return f" (did you mean {close[0]!r}, a parameter of {elsewhere[close[0]]}?)" if close else ""


def check_ready_file(node_name: str, path: str) -> None:
    """ConfigError (one line) unless a node's ``ready_file`` can be written: its directory exists and the path is
    not a directory. Checked before the node does its work (the recorder opens its bag after it)."""
    if not path:
        return
    if not Path(path).parent.is_dir():
        raise ConfigError(f"{node_name}.ready_file: directory of {path} does not exist")
    if Path(path).is_dir():
        raise ConfigError(f"{node_name}.ready_file: {path} is a directory")


def write_ready_file(node_name: str, path: str, text: str) -> None:
    """Write ``text`` and a newline to ``path`` at once (a reader never sees half of it); ConfigError naming
    the file when the disk refuses."""
    try:
        write_whole(Path(path), f"{text}\n")
    except OSError as error:
        raise ConfigError(f"{node_name}.ready_file: cannot write {path}: {error.strerror or error}") from None


def make_executor(context=None):
    """The executor every quadpend node spins in (run_node, the recorder's drain, the replay's live view, bench),
    of ``context`` (rclpy's default context if None: an executor spins only while its own context is ok).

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
            return SingleThreadedExecutor(context=context)
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def timer_callback(callback: Callable[..., Any], timer_info: bool = False) -> Callable[..., Any]:
    """``callback`` (a plain function, not a coroutine function) for ``Node.create_timer``, wrapped so that the
    executor finds its signature at once. ``timer_info``: the executor passes the call's ``TimerInfo`` (rcl's
    expected and actual call time) to ``callback``.

    rclpy's executors look up a timer callback's signature on every call (``inspect.signature``: a callback
    with a ``TimerInfo`` parameter gets one), which for a bound method was half of a timer call's CPU in the
    EventsExecutor (100-126 us against 51-62 us per call with this wrapper, docs/performance.md). A function
    that carries its ``__signature__`` answers that lookup without inspecting anything.
    """

    if timer_info:
        def call_with_info(info: TimerInfo) -> Any:
            return callback(info)

        # the executors pass TimerInfo to the parameter annotated with that class
        call_with_info.__signature__ = inspect.Signature(
            [inspect.Parameter("info", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=TimerInfo)])
        return call_with_info

    def call() -> Any:
        return callback()

    call.__signature__ = inspect.Signature()
    return call


def steady_timer(node: Node, period_s: float, callback: Callable[..., Any], timer_info: bool = False):
    """A timer of ``node`` on the steady clock that calls ``callback`` (through :func:`timer_callback`, with the
    call's ``TimerInfo`` when ``timer_info``).

    A node's own clock is /clock once ``use_sim_time`` is set (``ros2 param set`` can set it on any node), and
    /clock stands still before tick 0, after the run, and all through a realtime run, which nothing publishes it
    in. The simulator's tick and supervision, the match reports, the live view's batches and the stop requests
    run on wall time whatever ``use_sim_time`` says. (The recorder's flushes follow its node's clock on purpose:
    in lockstep a flush period is simulated time.)
    """
    return node.create_timer(period_s, timer_callback(callback, timer_info),
                             clock=Clock(clock_type=ClockType.STEADY_TIME))


class ViewerFeed:
    """A copy of a per-tick stream for live views: the same serialized message on ``topic``, at most ``rate_hz``
    times a second of wall time (:class:`quadpend_sim.viewer.feed.FeedRate`; 0 = every message), and the run's
    last message whenever it comes, so that a view ends where the run did."""

    def __init__(self, node: Node, msg_type, topic: str, rate_hz: float) -> None:
        self.publisher = node.create_publisher(msg_type, topic, qos.STREAM_QOS)  # ros2 topic echo's default
        self.rate = FeedRate(rate_hz)
        self.held: bytes | None = None  # the newest message not published

    def offer(self, data: bytes, now_s: float, last: bool = False) -> None:
        """Publish ``data`` (CDR bytes) if the feed is due at monotonic time ``now_s`` or it is the run's ``last``;
        hold it otherwise (:meth:`flush`)."""
        if self.rate.due(now_s) or last:
            self.publisher.publish(data)
            self.held = None
        else:
            self.held = data

    def flush(self) -> None:
        """Publish the held message, if any: a run that ends before its last tick (a divergence, a stop)."""
        if self.held is not None:
            self.publisher.publish(self.held)
            self.held = None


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
    """SIGINT/SIGTERM handler that only records the request; also the request of a node that ended a composed
    run on its own (:meth:`request` with its reason).

    rclpy's own handler raises KeyboardInterrupt wherever the main thread happens to be, which may be inside
    a callback that native code (pybind11) called: "Unable to convert call argument", or an abort in
    ``error_already_set``. Recording a flag and letting the spin loop act on it between slices keeps any
    number of signals (a terminal's Ctrl-C to the process group plus the one ros2 launch forwards) quiet.
    """

    def __init__(self) -> None:
        self.requested = False
        #: what the nodes asked to stop say in their summaries (the first request's)
        self.reason = "stopped by a signal before the end"
        #: called with the reason at the request (each sets a flag only): sim_node ends its run at its next tick,
        #: not a spin slice later, when the controllers that ``ros2 launch`` signalled with it may have gone
        self.listeners: list[Callable[[str], None]] = []

    def __call__(self, signum, frame) -> None:
        self.request()

    def request(self, reason: str | None = None) -> None:
        """Record a stop request (a signal's, without ``reason``) and tell the listeners; a later one keeps the
        first one's reason."""
        if not self.requested:
            self.reason = reason or self.reason  # before the flag: another thread may act on the flag at once
            self.requested = True
        for listener in self.listeners:
            listener(self.reason)

    def install(self) -> None:
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self)

    @staticmethod
    def ignore_from_now_on() -> None:
        """For the rest of the process (the node is torn down): ignore SIGINT/SIGTERM, and skip the final
        garbage collections.

        Python's finalisation puts SIG_DFL back for a Python handler (not for SIG_IGN), so a second Ctrl-C
        or launch's forwarded SIGINT/SIGTERM arriving then killed the node (exit -2/-15, ``ros2 run``:
        "Interrupt"). Those collections over numba's objects made finalisation take 0.6-1 s idle and over
        5 s on a loaded machine, so ``ros2 launch`` escalated to SIGTERM; frozen objects are not collected
        (0.04 s). Everything a node owns was closed before this.
        """
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)
        gc.freeze()


# the RMW implementations that read Fast DDS XML profiles (rmw_fastrtps_cpp is the default of the wheels)
_FASTDDS_RMWS = ("rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")
#: after a node's run, how long its publishers may wait, together, for every reliable reader to acknowledge
#: what they sent (a reader that missed a sample gets it repaired before the writer is gone)
_ACK_WAIT_S = 1.0


def use_quadpend_dds_profile() -> None:
    """Have Fast DDS load ``config/fastdds.xml`` (the writers' 100 ms heartbeat), before ``rclpy.init``.

    Not when the user chose Fast DDS settings (``FASTDDS_DEFAULT_PROFILES_FILE``, its older spelling
    ``FASTRTPS_DEFAULT_PROFILES_FILE``, or ``DEFAULT_FASTDDS_PROFILES.xml`` in the working directory, which Fast
    DDS loads by itself) or another RMW implementation.
    """
    import os

    if os.environ.get("RMW_IMPLEMENTATION", _FASTDDS_RMWS[0]) not in _FASTDDS_RMWS:
        return
    if ("FASTDDS_DEFAULT_PROFILES_FILE" in os.environ or "FASTRTPS_DEFAULT_PROFILES_FILE" in os.environ
            or os.path.exists("DEFAULT_FASTDDS_PROFILES.xml")):
        return
    try:
        profile = config.default_config_path().parent / "fastdds.xml"
    except ConfigError:
        return
    if profile.is_file():
        os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = str(profile)


def wait_for_acknowledgements(nodes, timeout_s: float = _ACK_WAIT_S) -> None:
    """Let every reliable publisher of ``nodes`` wait, within one shared ``timeout_s``, until its matched
    readers acknowledged all it sent: a node destroyed at once (a controller on Ctrl-C) took with it the samples a
    busy reader (the recorder) still had to have repaired."""
    import time

    from rclpy.duration import Duration
    from rclpy.qos import ReliabilityPolicy

    deadline = time.monotonic() + timeout_s
    for node in nodes:
        for publisher in node.publishers:
            if publisher.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            publisher.wait_for_all_acked(Duration(nanoseconds=int(remaining * 1e9)))


def report_unfinished(built, reason: str = "stopped by a signal before the end") -> None:
    """On stderr, where each ``(name, node)`` with a ``summary()`` that is not ``done`` stopped (a SIGINT/SIGTERM
    before the run's end, or ``reason``: sim_node's tick and counts)."""
    import sys

    for name, node in built:
        if getattr(node, "done", True) is False and hasattr(node, "summary"):
            print(f"{name}: {reason}: {node.summary()}", file=sys.stderr, flush=True)


def run_node(factory, name: str, args=None) -> int:
    """``main()`` of every quadpend node: init, build, spin, stop on SIGINT/SIGTERM, shut down.

    - A QuadpendError while building prints one line ``<name>: <reason>`` and returns 1.
    - A node with a ``done_future`` (sim_node, the recorder) returns its ``exit_code`` once the future
      completes; on a stop request its ``request_stop()`` is called (if it has one) and it gets
      ``_STOP_GRACE_S`` to complete the future. A node without one spins until the stop request.
    - A node's ``close(executor)`` (the recorder: drain and close the bag) runs before it is destroyed, and then
      its reliable publishers wait for their readers' acknowledgements (:func:`wait_for_acknowledgements`).
    - Fast DDS gets ``config/fastdds.xml`` unless the user chose a profile (:func:`use_quadpend_dds_profile`).
    - A node stopped before its run's end says where (:func:`report_unfinished`).
    """
    return run_nodes([(name, factory)], args)


def untyped_parameter_reason(argv: Iterable[str]) -> str:
    """Why rclpy refused to declare a parameter override whose value has no type (its ValueError names none):
    rcl reads ``-p name:=[]``, an empty list, as unset, and every override is declared with its value."""
    import itertools

    import yaml

    for flag, value in itertools.pairwise(argv):
        name, separator, text = value.partition(":=")
        if flag in ("-p", "--param") and separator:
            try:
                parsed = yaml.safe_load(text)
            except yaml.YAMLError:
                continue
            if parsed is None or parsed == []:
                return (f"parameter {name} has no type: rcl reads {text!r} as unset (an empty list has no element "
                        "type); give it a typed value or leave it out")
    return ("a parameter override has no type (rcl reads an empty list or a null as unset, from -p or a "
            "parameter file); give it a typed value or leave it out")


def ros_arguments_reason(error: Exception) -> str:
    """rcl's refusal of the command line's ``--ros-args`` in one line, without the C source locations it appends
    (``..., at /project/src/rcl/arguments.c:415``)."""
    text = " ".join(str(error).split())
    text = re.sub(r"(, at \S+:\d+)+", "", text).removeprefix("failed to initialize rcl: ")
    return f"cannot read --ros-args: {text}"


def run_nodes(factories, args=None, control_path: Iterable[str] = ()) -> int:
    """Several nodes in one process (``quadpend run --composed``), with :func:`run_node`'s rules.

    ``factories`` is a list of ``(name, factory)``, built in that order. The run ends when the first
    ``done_future`` of any node completes, or on a stop request
    as in :func:`run_node` (every node with ``request_stop()`` is asked). Then every node's
    ``close(executor)`` runs while all nodes are still spinning, so the recorder's drain also lets the
    other nodes answer what they were sent. Returns the first nonzero ``exit_code``, the last built node first
    (sim_node, which ends the run, is built last).

    Every node spins on one executor in this thread, except those named in ``control_path``: they share a second
    executor on a second thread (a composed realtime run's sim_node and pd_attitude_node), so that their answer
    to a state does not queue behind the outer loop's callbacks of the same state. Those nodes close last, after
    their thread has stopped, each node with its own executor. An exception in a callback on that thread ends
    the run as it would on this one.
    """
    import sys
    import threading
    import time

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.impl.implementation_singleton import rclpy_implementation
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future

    from quadpend_sim.errors import QuadpendError

    single_threaded_blas()  # quadpend_sim.runtime: BLAS threads would spin against the other nodes
    use_quadpend_dds_profile()
    stop = StopRequest()
    stop.install()
    dump_stacks_on_signal()
    built = []  # (name, node)
    try:
        initialized = rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except rclpy_implementation.RCLError as error:  # rcl could not read --ros-args (a params file, a rule)
        print(f"{', '.join(name for name, _ in factories)}: {ros_arguments_reason(error)}", file=sys.stderr)
        return 1
    with initialized:
        nodes = []
        executor = make_executor()
        control_path = set(control_path) & {name for name, _ in factories}
        if len(control_path) == len(factories):
            control_path = set()  # a second executor for every node would leave this thread nothing to spin
        control = make_executor() if control_path else None
        executor_of = {}  # node -> the executor it spins on
        control_stop = threading.Event()
        control_thread = None
        control_error: list[BaseException] = []
        callback_error: list[QuadpendError] = []

        def spin_control_path() -> None:
            try:
                while not control_stop.is_set():
                    control.spin_once(timeout_sec=_SPIN_SLICE_S)
            except BaseException as error:  # a callback's exception ends the run, as on the main thread
                control_error.append(error)
                done.done() or done.set_result(False)

        done = Future()
        stoppable = []  # the built nodes with request_stop (sim_node)

        def on_node_done() -> None:
            """A node's run ended. The run ends with it once no node that can be stopped is mid-run; a node that
            ended a composed run on its own (a recorder's write error, a failed bridge) leaves sim_node mid-run,
            which is then stopped as on a signal, with the reason, and gets the same grace to end its run."""
            if any(getattr(node, "done", True) is False for node in stoppable):
                stop.request("stopped before the end: another node of the run ended it")
            else:
                done.done() or done.set_result(True)

        try:
            for name, factory in factories:
                try:
                    node = factory()
                except QuadpendError as error:
                    print(f"{name}: {error}", file=sys.stderr)
                    return 1
                except ValueError as error:
                    if "PARAMETER_NOT_SET" not in str(error):
                        raise
                    print(f"{name}: {untyped_parameter_reason(sys.argv if args is None else args)}", file=sys.stderr)
                    return 1
                nodes.append(node)
                built.append((name, node))
                if hasattr(node, "request_stop"):
                    stoppable.append(node)
                executor_of[node] = control if name in control_path else executor
                executor_of[node].add_node(node)
                node_done = getattr(node, "done_future", None)
                if node_done is not None:
                    node_done.add_done_callback(lambda _: on_node_done())
            stop.listeners = [node.request_stop for node in stoppable]
            stop_seen_at = None

            def act_on_stop_request() -> None:
                nonlocal stop_seen_at
                if stop.requested and stop_seen_at is None:
                    stop_seen_at = time.monotonic()
                    for node in stoppable:
                        node.request_stop(stop.reason)
                if stop_seen_at is not None and (not stoppable
                                                 or time.monotonic() - stop_seen_at > _STOP_GRACE_S):
                    done.done() or done.set_result(False)

            # also from a timer: while callbacks keep coming (a composed lockstep graph), the EventsExecutor's
            # spin_until_future_complete does not return at its timeout
            timer_node = next(node for node in nodes if executor_of[node] is executor)  # spun by this thread
            stop_timer = steady_timer(timer_node, _SPIN_SLICE_S, act_on_stop_request)
            if control is not None:
                control_thread = threading.Thread(target=spin_control_path, name="control-path", daemon=True)
                control_thread.start()
            while not done.done() and nodes[0].context.ok():
                act_on_stop_request()
                executor.spin_until_future_complete(done, timeout_sec=_SPIN_SLICE_S)
            timer_node.destroy_timer(stop_timer)
        except ExternalShutdownException:
            pass
        except QuadpendError as error:  # raised on purpose in a callback (an outer loop's OuterLoopError): one line
            callback_error.append(error)
        finally:
            close_failed = False

            def close_nodes_of(spinning) -> None:
                nonlocal close_failed
                for node in nodes:
                    if executor_of[node] is spinning and hasattr(node, "close"):
                        try:  # one node's failing close must not leave the others (a recorder's bag) unclosed
                            node.close(spinning)
                        except Exception as error:  # reported in one line; the exit status says it
                            print(f"{node.get_name()}: close failed: {type(error).__name__}: {error}",
                                  file=sys.stderr)
                            close_failed = True

            close_nodes_of(executor)  # while the control path still answers what the recorder drains
            if control_thread is not None:
                control_stop.set()
                control_thread.join()
            if control is not None:
                close_nodes_of(control)
            if nodes and nodes[0].context.ok():
                wait_for_acknowledgements(nodes)
            for node in nodes:
                executor_of[node].remove_node(node)
                node.destroy_node()
            stop.ignore_from_now_on()
        report_unfinished(built, f"stopped before the end: {type(control_error[0]).__name__} on the control path"
                          if control_error else stop.reason if stop.requested
                          else "stopped before the end: another node of the run ended it")
        if control_error:  # also one raised after the run's end, while the nodes closed
            raise control_error[0]
        if callback_error:
            print(f"{', '.join(name for name, _ in built)}: {callback_error[0]}", file=sys.stderr)
            return 1
        codes = [int(getattr(node, "exit_code", 0)) for node in reversed(nodes)]
        # a failure outranks an interruption: Ctrl-C's 130 (sim_node's) must not hide a node that failed, or a
        # recorder whose bag did not close
        failed = [code for code in codes if code not in (0, EXIT_INTERRUPTED)]
        if failed:
            return failed[0]
        if close_failed:
            return 1
        return EXIT_INTERRUPTED if EXIT_INTERRUPTED in codes else 0
