"""The node graph of a run, described once: nodes, executables, topics, parameters, start gate, outer loop,
optional recorder. No rclpy, no launch.

``quadpend run`` (:mod:`quadpend_control.runner.launcher`) and ``launch/paper.launch.py`` both turn a
:class:`RunPlan` into processes, so the two start the same executables with the same arguments and the same
resolved parameter file. With ``composed`` the same nodes, each with the arguments its own process would get,
are built in one process (``graph_container``, :mod:`quadpend_control.nodes.graph_container`), on one executor
in lockstep and with the control path on a second one in realtime. With ``composed="control"`` only the control
path (sim_node and pd_attitude_node, what a flight controller runs) shares that process, and the other nodes
keep theirs.
sim_node's start gate is derived from the topics the nodes of the plan subscribe to
(``config/paper.yaml``'s default is the gate of a graph without recorder, which a test checks).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from quadpend_control.controllers import registry
from quadpend_control.controllers.registry import OuterLoopSpec
from quadpend_sim.errors import ConfigError, make_directory
from quadpend_sim.settings import config

# The per-tick topics: each node of the chain must be matched to its readers before tick 0.
STREAM_TOPICS = (
    "state",
    "measurement",
    "reference",
    "reference_horizon",
    "attitude_setpoint",
    "control_inputs",
)

#: the file in a run's directory the recorder writes once its bag is open and every reader is made
RECORDER_READY_FILE = "recorder.ready"


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: where its executable is and which topics (relative names) it uses."""

    package: str
    executable: str
    publishes: tuple[str, ...]
    subscribes: tuple[str, ...]
    description: str = ""
    node_name: str = ""  # the node name and its section of config/paper.yaml; default the executable
    component: str = ""  # "module:Class" of the node, for the composed mode

    @property
    def name(self) -> str:
        return self.node_name or self.executable


@dataclass(frozen=True)
class OuterLoop:
    """An outer loop that can be swapped in (``--outer NAME``, ``outer:=NAME``): its registry entry and node."""

    name: str
    node: NodeSpec
    spec: OuterLoopSpec

    @property
    def arguments(self) -> tuple[str, ...]:
        """Arguments before ``--ros-args`` (the generic ``outer_loop_node`` takes the loop's name)."""
        return tuple(self.spec.node_argv)


_OUTER_INPUTS = ("measurement", "reference_horizon")


def outer_loops() -> dict[str, OuterLoop]:
    """The available outer loops, by the name ``quadpend run --outer`` and ``outer:=`` take.

    Built from the outer-loop registry (entry points ``quadpend.outer_loops``,
    :mod:`quadpend_control.controllers.registry`), so installed plug-ins appear here too. The node's name is
    the loop's config section (``swingfree_node`` runs the generic ``outer_loop_node``).
    """
    loops = {}
    for name, spec in sorted(registry.outer_loops().items()):
        node = NodeSpec(spec.package, spec.executable, tuple(spec.publishes), _OUTER_INPUTS, spec.description,
                        node_name=spec.section, component=spec.node_component)
        loops[name] = OuterLoop(name, node, spec)
    return loops


SIM = NodeSpec(
    "quadpend_sim",
    "sim_node",
    ("state", "measurement", "viewer/state", "pose", "markers", "flown_path", "diagnostics"),
    ("control_inputs", "reference"),
    component="quadpend_sim.nodes.sim_node:SimNode",
)
TRAJECTORY = NodeSpec(
    "quadpend_sim", "trajectory_node", ("reference", "reference_horizon", "planned_path"), ("state",),
    component="quadpend_sim.nodes.trajectory_node:TrajectoryNode",
)
INNER = NodeSpec(
    "quadpend_control",
    "pd_attitude_node",
    ("control_inputs", "diagnostics"),
    ("measurement", "attitude_setpoint"),
    component="quadpend_control.nodes.pd_attitude_node:PdAttitudeNode",
)
RECORDER = NodeSpec(
    "quadpend_sim", "recorder_node", (), (), component="quadpend_sim.nodes.recorder_node:RecorderNode"
)  # subscribes what it records (recorder_node.topics)
# the one process of a composed run (quadpend run --composed): every node above, each with its own arguments
CONTAINER = NodeSpec("quadpend_control", "graph_container", (), (), "every node of the run in one process")
# the live view (quadpend run --foxglove): optional, started by the launcher before the graph
VIEWER = NodeSpec(
    "quadpend_sim", "foxglove_bridge_node", (),
    ("viewer/state", "planned_path", "mpc/diagnostics", "viewer/attitude_setpoint"),
    "Foxglove WebSocket live view",
)
# what sim_node's start gate counts the viewer among the readers of (extra_subscribers): it sees tick 0
VIEWER_GATED_TOPICS = ("viewer/state",)
#: the compositions of ``plan_run(composed=...)``: every node in one process, or the control path only
COMPOSITIONS = ("all", "control")
# the control path: the plant and the inner loop, which answer every state within the tick
CONTROL_PATH = (SIM.name, INNER.name)


def outer_loop(name: str) -> OuterLoop:
    registry.get(name)  # ConfigError: why the name cannot fly
    return outer_loops()[name]


def graph_nodes(outer: str) -> list[NodeSpec]:
    """The flying nodes of a run, in start order (sim_node last: it waits for the others)."""
    return [TRAJECTORY, outer_loop(outer).node, INNER, SIM]


def start_gate(
    outer: str, recorded: tuple[str, ...] = (), lockstep: bool = True, extra_subscribers: tuple[str, ...] = ()
) -> list[str]:
    """sim_node's ``start_gate``: for every topic some node of the graph reads, the number of readers each of
    its publishers must be matched to before tick 0.

    ``recorded`` names the topics a recorder reads (recorder_node.topics, ``/clock`` absolute);
    ``extra_subscribers`` adds one reader to each topic it names (a visualiser or a test listener that must
    see the whole run).
    """
    nodes = graph_nodes(outer)
    published = {topic for node in nodes for topic in node.publishes}
    readers: dict[str, int] = {}
    for topic in STREAM_TOPICS:  # the chain first, in the order of one tick
        readers[topic] = sum(topic in node.subscribes for node in nodes)
    for topic in recorded:
        if topic in published:
            readers[topic] = readers.get(topic, 0) + 1
        elif topic == "/clock" and lockstep:
            # sim_node publishes /clock; the recording and every other node's time source (use_sim_time,
            # the recorder's too) read it
            readers[topic] = len(nodes) - 1 + 2
    for topic in extra_subscribers:
        readers[topic] = readers.get(topic, 0) + 1
    return [f"{topic}:subscribers:{count}" for topic, count in readers.items() if count > 0]


@dataclass(frozen=True)
class ProcessSpec:
    """One process of a run: ``<executable> <arguments> --ros-args <ros_arguments>``."""

    node: NodeSpec
    ros_arguments: tuple[str, ...]
    arguments: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return self.node.name


@dataclass
class RunPlan:
    """Everything needed to start one run; the parameter files are written into ``run_dir``."""

    outer: str
    clock_mode: str
    resolved: dict  # node -> flat parameters it will see
    run_dir: Path
    params_path: Path
    record_dir: Path | None
    processes: list[ProcessSpec] = field(default_factory=list)
    composition: str = ""  # "" (one process per node) or one of COMPOSITIONS
    temporary: bool = False  # run_dir is plan_run's own temporary directory (no --logs DIR)

    @contextlib.contextmanager
    def removed_if_it_fails(self) -> Iterator[RunPlan]:
        """Remove a temporary run directory when the block raises, so that a run refused before any node started
        leaves no directory behind; a ``--logs DIR`` stays."""
        try:
            yield self
        except BaseException:
            if self.temporary:
                shutil.rmtree(self.run_dir, ignore_errors=True)
            raise

    @property
    def composed(self) -> bool:
        """Whether sim_node runs in the ``graph_container`` process."""
        return bool(self.composition)

    @property
    def sim_process(self) -> ProcessSpec:
        """The process that holds sim_node (it ends the run)."""
        return self.process(CONTAINER.name if self.composed else SIM.name)

    @property
    def lockstep(self) -> bool:
        return self.clock_mode == "lockstep"

    def process(self, name: str) -> ProcessSpec:
        return next(p for p in self.processes if p.name == name)


def resolve(
    layers: config.Layers,
    outer: str,
    mode: str | None,
    recording: bool,
    extra_subscribers: tuple[str, ...] = (),
) -> dict:
    """Per-node flat parameters of the run (what each node will see), validated before any node starts."""
    from quadpend_control.runner.headless import build_stack

    spec = outer_loop(outer).spec
    layers = {name: section.copy() for name, section in registry.with_defaults(layers, spec).items()}
    if mode is not None:
        layers[config.SHARED]["clock_mode"] = mode
    build_stack(layers, outer)  # every settings group of the run, validated before any node starts
    lockstep = config.node_parameters(layers, SIM.name)["clock_mode"] == "lockstep"
    recorded: tuple[str, ...] = ()
    if recording:
        from quadpend_sim.bag.writer import select_topics

        recorded = tuple(
            spec.name for spec in select_topics(config.node_parameters(layers, RECORDER.name)["topics"])
        )
    layers[SIM.name]["start_gate"] = start_gate(outer, recorded, lockstep, extra_subscribers)
    names = [node.name for node in graph_nodes(outer)] + ([RECORDER.name] if recording else [])
    resolved = {name: config.node_parameters(layers, name) for name in names}
    from quadpend_control.settings import NODE_MODELS

    models = {**NODE_MODELS, spec.section: spec.model}
    for name in names:  # everything each node declares, guards included
        models[name].from_params(resolved[name])
    return resolved


def params_file_text(resolved: dict) -> str:
    """A ROS 2 params YAML with every node's resolved parameters, in ``/**/<node>`` sections (any namespace)."""
    return config.params_yaml(resolved)


def check_viewer_port(port: int | str) -> int:
    """``port`` of the live view as an int (0 = any free one), also from a launch argument's text; a ConfigError
    naming it otherwise."""
    value = port
    if isinstance(port, str):
        try:
            value = int(port)
        except ValueError:
            value = None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 65535:
        raise ConfigError(f"foxglove port must be an integer in 0..65535, got {port!r}")
    return value


def viewer_process(layers: config.Layers, plan: RunPlan, host: str | None = None, port: int | str | None = None,
                   ready_file: Path | None = None) -> ProcessSpec:
    """foxglove_bridge_node for ``plan`` (``quadpend run --foxglove``, ``ros2 launch ... foxglove:=true``): its
    section of ``layers`` with the run's clock mode, ``host`` and ``port`` where given (the command line's, over
    the configuration's) and ``ready_file`` (where it writes its URL once it serves), validated and written to
    ``plan.run_dir`` before any node starts.

    The plan must count the viewer among the readers of :data:`VIEWER_GATED_TOPICS` (``extra_subscribers``), so
    that sim_node waits for it and it sees tick 0. No use_sim_time: the bridge logs at header stamps and times
    its batches on the steady clock, so a /clock subscription would only cost it a callback per tick.
    """
    from quadpend_sim.settings.schema import FoxgloveBridgeNodeParameters

    params = config.node_parameters(layers, VIEWER.executable)
    if host is not None:
        params["host"] = host
    if port is not None:
        params["port"] = check_viewer_port(port)
    params.update(clock_mode=plan.clock_mode, ready_file=str(ready_file) if ready_file is not None else "")
    FoxgloveBridgeNodeParameters.from_params(params)
    path = plan.run_dir / "foxglove_bridge_params.yaml"
    path.write_text(config.params_yaml({VIEWER.executable: params}))
    return ProcessSpec(VIEWER, ("--params-file", str(path)))


def plan_run(
    outer: str,
    layers: config.Layers,
    mode: str | None = None,
    record_dir: Path | str | None = None,
    run_dir: Path | str | None = None,
    run_info: str = "",
    extra_subscribers: tuple[str, ...] = (),
    composed: bool | str = False,
) -> RunPlan:
    """Resolve and validate the run's parameters, write them to ``run_dir`` and list its processes in start
    order: the recorder first (when recording), then the graph nodes with sim_node last.

    ``composed`` (True or ``"all"``): one ``graph_container`` process instead, which builds those nodes in that
    order from ``run_dir/composed.json`` (each node's component, its arguments and the ROS arguments of its own
    process). ``"control"``: the container holds only the control path (:data:`CONTROL_PATH`); the recorder,
    trajectory_node and the outer loop keep their processes and start before it.
    """
    composition = "all" if composed is True else (composed or "")
    if composition not in ("", *COMPOSITIONS):
        raise ConfigError(f"composed must be one of {', '.join(map(repr, COMPOSITIONS))}, got {composed!r}")
    if record_dir is not None and Path(record_dir).exists():
        raise ConfigError(f"record directory {record_dir}: already exists; choose a new directory")
    record = Path(record_dir) if record_dir is not None else None
    resolved = resolve(layers, outer, mode, record is not None, tuple(extra_subscribers))
    run_path = make_directory(Path(run_dir)) if run_dir else Path(tempfile.mkdtemp(prefix="quadpend-run-"))
    params_path = run_path / "params.yaml"
    plan = RunPlan(outer, resolved[SIM.name]["clock_mode"], resolved, run_path, params_path, record,
                   temporary=not run_dir)
    with plan.removed_if_it_fails():
        params_path.write_text(params_file_text(resolved))
        common = ("--params-file", str(params_path))
        sim_time = ("-p", "use_sim_time:=true") if plan.lockstep else ()
        if record is not None:
            info_path = run_path / "run_info.yaml"
            info_path.write_text(run_info or params_path.read_text())
            recorder_args = ("-p", config.string_argument("output_dir", record),
                             "-p", config.string_argument("run_info_path", info_path),
                             "-p", config.string_argument("ready_file", run_path / RECORDER_READY_FILE))
            plan.processes.append(ProcessSpec(RECORDER, (*common, *recorder_args, *sim_time)))
        outer_node = outer_loop(outer).node
        for node in graph_nodes(outer):
            node_args = outer_loop(outer).arguments if node == outer_node else ()
            plan.processes.append(ProcessSpec(node, common + (sim_time if node is not SIM else ()), node_args))
        if composition:
            held = [p for p in plan.processes if composition == "all" or p.name in CONTROL_PATH]
            missing = [p.node for p in held if not p.node.component]
            if missing:
                raise ConfigError(f"--composed: node {missing[0].name} ({missing[0].package}/{missing[0].executable}) "
                                  "names no component (module:Class) to build in one process; run it without "
                                  "--composed")
            composition_path = run_path / "composed.json"
            # realtime, every node in one process: the control path spins on an executor thread of its own, so the
            # answer to a state does not wait for the trajectory's and the outer loop's callbacks of that state
            control_path = CONTROL_PATH if composition == "all" and not plan.lockstep else ()
            composition_path.write_text(json.dumps(
                [{"name": p.name, "component": p.node.component, "arguments": list(p.arguments),
                  "ros_arguments": list(p.ros_arguments), "control_path": p.name in control_path}
                 for p in held], indent=1))
            # the container holds sim_node, so it starts last, as sim_node does (it waits for the others)
            plan.processes = [p for p in plan.processes if p not in held] + [
                ProcessSpec(CONTAINER, (), (str(composition_path),))]
            plan.composition = composition
    return plan
