"""The graph driven the way the ROS 2 tools drive it, with only what is on PyPI: nodes started by
hand in any order, default-QoS endpoints (what ``ros2 topic echo/pub`` use), Ctrl-C delivered to process
groups, remapped and namespaced graphs, a restarted simulator, and the launch file built from the graph
description."""

from __future__ import annotations

import atexit
import contextlib
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import PAPER_CONFIG, REPO_ROOT, installed_executable
from rosutil import BackgroundNode, wait_for

rclpy = pytest.importorskip("rclpy")

from quadpend_control.runner import graph, headless  # noqa: E402
from quadpend_sim.errors import ConfigError  # noqa: E402
from quadpend_sim.settings import config  # noqa: E402

INSTALL = REPO_ROOT / "ros2_ws" / "install"
LAUNCH_FILE = REPO_ROOT / "src" / "quadpend_control" / "launch" / "paper.launch.py"
DEFAULT_QOS_DEPTH = 10  # rclpy's default profile: reliable, volatile, keep last 10 (ros2 topic echo/pub)


def _exe(node: graph.NodeSpec) -> str:
    return str(INSTALL / node.package / "lib" / node.package / node.executable)


class Processes:
    """Node processes started by hand, each in its own process group with its output in a file."""

    def __init__(self, env: dict, log_dir: Path) -> None:
        self.env = env
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, node: graph.NodeSpec, *ros_args: str, label: str | None = None,
              arguments: tuple[str, ...] = ()) -> subprocess.Popen:
        return self.start_command(label or node.name, [_exe(node), *arguments, "--ros-args", *ros_args])

    def start_command(self, label: str, command: list[str]) -> subprocess.Popen:
        """Any process of the test (a node, or a script standing in for a tool), kept as ``label``."""
        with open(self.log_dir / f"{label}.log", "w") as log:
            proc = subprocess.Popen(command, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                    start_new_session=True)
        self.procs[label] = proc
        return proc

    def start_plan(self, plan, run_dir: Path) -> None:
        """Every process of a ``graph.plan_run`` plan, started by hand; after the recorder, wait for its ready file
        (it subscribes before the graph flies)."""
        for process in plan.processes:
            self.start(process.node, *process.ros_arguments, arguments=process.arguments)
            if process.node is graph.RECORDER:
                wait_for(lambda: (run_dir / "recorder.ready").exists(), 60.0, what="the recorder")

    def interrupt_all(self, times: int = 1, timeout_s: float = 30.0) -> None:
        """SIGINT to every process group ``times`` over (a terminal's Ctrl-C, plus the one launch forwards), then
        wait for each process to exit."""
        for _ in range(times):
            for proc in self.procs.values():
                os.killpg(proc.pid, signal.SIGINT)
        for proc in self.procs.values():
            proc.wait(timeout=timeout_s)

    def log(self, label: str) -> str:
        return (self.log_dir / f"{label}.log").read_text(errors="replace")

    def stop_all(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)


@pytest.fixture
def processes(ros_env, tmp_path):
    started = Processes(ros_env, tmp_path / "logs")
    yield started
    started.stop_all()


class Listener(BackgroundNode):
    """Collects messages of a few topics by tick (stream QoS: a busy test process loses nothing). It reports
    its matches as the graph's nodes do (BackgroundNode's MatchReporter), so a start gate that names its topics
    waits until every publisher reached it too (a volatile reader matched late misses what was sent before)."""

    def __init__(self, topics: dict[str, str]) -> None:
        import quadpend_msgs.msg as msgs
        from quadpend_sim.ros.qos import STREAM_QOS

        super().__init__("ros_tools_listener")
        self.messages: dict[str, dict[int, object]] = {topic: {} for topic in topics}
        for topic, type_name in topics.items():
            self.node.create_subscription(
                getattr(msgs, type_name),
                topic,
                lambda m, t=topic: self.messages[t].setdefault(int(m.tick), m),
                STREAM_QOS,
            )


def _short_run(duration_s: float, mode: str = "lockstep") -> list[str]:
    """-p arguments for every node of a short run."""
    return ["-p", f"duration_s:={duration_s}", "-p", f"clock_mode:={mode}"]


def _gate(outer: str, *listened: str) -> list[str]:
    """sim_node's -p for the graph's start gate plus this test's listener (it must hear tick 0 too)."""
    entries = ", ".join(f"'{entry}'" for entry in graph.start_gate(outer, extra_subscribers=listened))
    return ["-p", f"start_gate:=[{entries}]"]


def _companion_args(mode: str) -> list[str]:
    return ["-p", "use_sim_time:=true"] if mode == "lockstep" else []


def _headless(duration_s: float, outer: str):
    return headless.run(
        headless.build_stack(config.load_config(overrides=[f"duration_s={duration_s}"]), outer)
    )


# --- one description of the graph ---------------------------------------------------------------------------


def test_the_default_start_gate_is_the_graph_without_recorder():
    """config/paper.yaml's start_gate (what a hand-started sim_node waits for) is derived from the graph."""
    layers = config.load_layers([PAPER_CONFIG])
    for outer in graph.outer_loops():
        assert list(config.node_parameters(layers, "sim_node")["start_gate"]) == graph.start_gate(outer), (
            outer
        )


def test_the_start_gate_counts_every_reader_of_the_graph_and_the_recorder():
    gate = dict(
        entry.rsplit(":", 1)
        for entry in graph.start_gate("mpc", recorded=("state", "mpc/diagnostics", "/clock"))
    )
    # state: trajectory_node + recorder; measurement: outer + inner; /clock: 3 time sources, recorder twice
    assert gate == {
        "state:subscribers": "2",
        "measurement:subscribers": "2",
        "reference:subscribers": "1",
        "reference_horizon:subscribers": "1",
        "attitude_setpoint:subscribers": "1",
        "control_inputs:subscribers": "1",
        "mpc/diagnostics:subscribers": "1",
        "/clock:subscribers": "5",
    }
    realtime = graph.start_gate("pd", recorded=("mpc/diagnostics", "/clock"), lockstep=False)
    assert not any(entry.startswith(("mpc/", "/clock")) for entry in realtime)  # nobody publishes them


def _stub_launch_modules(monkeypatch) -> None:
    """Minimal stand-ins for launch / launch_ros (not on PyPI) that record how the launch file calls them."""

    class Recorded:
        def __init__(self, *args, **kwargs) -> None:
            self.args, self.kwargs = args, kwargs

    class LaunchConfiguration(Recorded):
        def perform(self, context):
            return context.arguments[self.args[0]]

    modules = {
        "launch": {"LaunchDescription": Recorded},
        "launch.actions": {
            name: type(name, (Recorded,), {})
            for name in ("DeclareLaunchArgument", "EmitEvent", "OpaqueFunction", "RegisterEventHandler")
        },
        "launch.event_handlers": {name: type(name, (Recorded,), {}) for name in ("OnProcessExit", "OnShutdown")},
        "launch.events": {"Shutdown": type("Shutdown", (Recorded,), {})},
        "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration},
        "launch_ros": {},
        "launch_ros.actions": {"Node": type("Node", (Recorded,), {})},
    }
    for name, attributes in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(attributes)
        monkeypatch.setitem(sys.modules, name, module)


def _load_launch_file():
    spec = importlib.util.spec_from_file_location("paper_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("outer, mode, record, composed, foxglove",
                         [("mpc", "", False, False, False), ("pd", "realtime", True, False, False),
                          ("mpc", "", True, True, False), ("pd", "", False, False, True),
                          ("mpc", "", True, True, True)])
def test_the_launch_file_starts_the_processes_of_quadpend_run(outer, mode, record, composed, foxglove, monkeypatch,
                                                               tmp_path):
    """paper.launch.py's node list, arguments and parameters are those of `quadpend run` (GraphRun); with
    foxglove:=true, the live view of `quadpend run --foxglove` first."""
    from quadpend_control.runner.launcher import GraphRun, ViewerOptions

    _stub_launch_modules(monkeypatch)
    launch_file = _load_launch_file()
    description = launch_file.generate_launch_description()
    declared = {
        a.args[0]: a.kwargs for a in description.args[0] if type(a).__name__ == "DeclareLaunchArgument"
    }
    assert set(declared) == {"outer", "mode", "record", "overlay", "composed", "foxglove", "foxglove_host",
                             "foxglove_port"}
    assert declared["foxglove"]["choices"] == ["true", "false"] and declared["foxglove"]["default_value"] == "false"
    assert declared["foxglove_host"]["default_value"] == declared["foxglove_port"]["default_value"] == ""
    assert declared["outer"]["choices"] == list(graph.outer_loops())
    assert declared["composed"]["choices"] == ["true", "false", "control"]
    assert declared["composed"]["default_value"] == "false"
    opaque = next(a for a in description.args[0] if type(a).__name__ == "OpaqueFunction")

    overlay = tmp_path / "overlay.yaml"
    overlay.write_text(
        yaml.safe_dump({"mpc_node": {"ros__parameters": {"input_weights": [1.0, 1.0e4, 1.0e4]}}})
    )
    context = types.SimpleNamespace(
        arguments={
            "outer": outer,
            "mode": mode,
            "overlay": str(overlay),
            "record": str(tmp_path / "launch_bag") if record else "",
            "composed": "true" if composed else "false",
            "foxglove": "true" if foxglove else "false",
            "foxglove_host": "127.0.0.1",
            "foxglove_port": "0",
        }
    )
    at_exit: list = []  # the launch process's exit: after launch has waited for every process it started
    monkeypatch.setattr(atexit, "register", lambda function, *args: at_exit.append((function, args)))
    actions = opaque.kwargs["function"](context)
    launched = [a for a in actions if type(a).__name__ == "Node"]
    handlers = [a for a in actions if type(a).__name__ == "RegisterEventHandler"]
    exits = [h for h in handlers if type(h.args[0]).__name__ == "OnProcessExit"]
    assert len(exits) == len(launched) == len(handlers)  # every process' exit is watched (the live view's too)

    run = GraphRun(
        outer,
        config.load_config([overlay]),
        mode or None,
        record_dir=tmp_path / "run_bag" if record else None,
        run_dir=tmp_path / "run",
        composed=composed,
        viewer=ViewerOptions(port=0) if foxglove else None,
    )
    expected = run.plan.processes
    if foxglove:  # the same bridge parameters; only quadpend run waits for a ready file
        viewer, *launched = launched
        assert (viewer.kwargs["package"], viewer.kwargs["executable"]) == (graph.VIEWER.package,
                                                                            graph.VIEWER.executable)

        def bridge_params(ros_arguments) -> dict:
            (section,) = yaml.safe_load(Path(ros_arguments[1]).read_text()).values()
            return {**section["ros__parameters"], "ready_file": None}

        assert bridge_params(viewer.kwargs["ros_arguments"]) == bridge_params(run.viewer_process.ros_arguments)
    assert [(n.kwargs["package"], n.kwargs["executable"]) for n in launched] == [
        (p.node.package, p.node.executable) for p in expected
    ]

    def normalised(arguments, run_dir, bag):  # the per-run files differ: params, run info, ready file, bag
        return [a.replace(str(bag), "BAG").replace(str(run_dir), "RUN") for a in arguments]

    if composed:  # one container: the nodes, their arguments and parameters are in its composed.json
        (container,) = launched
        composition = Path(container.kwargs["arguments"][0])
        launch_dir = composition.parent
        entries = [
            {**entry, "ros_arguments": normalised(entry["ros_arguments"], base, bag)}
            for path, base, bag in ((composition, launch_dir, tmp_path / "launch_bag"),
                                    (Path(expected[0].arguments[0]), run.run_dir, tmp_path / "run_bag"))
            for entry in json.loads(path.read_text())
        ]
        half = len(entries) // 2
        assert entries[:half] == entries[half:] and half == len(graph.graph_nodes(outer)) + record
    else:
        launch_dir = Path(launched[0].kwargs["ros_arguments"][1]).parent
    try:
        for node, process in zip(launched, expected, strict=True):
            assert normalised(node.kwargs["ros_arguments"], launch_dir, tmp_path / "launch_bag") == normalised(
                process.ros_arguments, run.run_dir, tmp_path / "run_bag"), process.name
        params = yaml.safe_load((launch_dir / "params.yaml").read_text())
        assert params == yaml.safe_load(run.params_path.read_text())
        assert [function for function, _ in at_exit] == [shutil.rmtree]  # no removal before the process exits
        for function, args in at_exit:  # the launch process's end leaves no directory behind
            function(*args)
        assert not launch_dir.exists()
    finally:
        shutil.rmtree(launch_dir, ignore_errors=True)
    recorded = [n.kwargs["executable"] for n in launched] if not composed else [e["name"] for e in entries[:half]]
    assert ("recorder_node" in recorded) == record


@pytest.mark.ros
@pytest.mark.parametrize("name", ["true", "2026", "3.5"])
def test_a_bag_directory_whose_name_reads_as_a_yaml_value_is_recorded_there(
    name, processes, tmp_path, monkeypatch
):
    """`ros2 launch ... record:=true` (or a bag named 2026): rcl reads a `-p` value as YAML, so the recorder
    got `output_dir` as a bool or int and stopped; the plan must pass every path as a string."""
    monkeypatch.chdir(tmp_path)  # a relative bag directory, as typed on the command line
    plan = graph.plan_run("pd", config.load_config(), record_dir=name, run_dir=tmp_path / "plan")
    recorder = plan.process(graph.RECORDER.name)
    proc = processes.start(recorder.node, *recorder.ros_arguments)
    ready = tmp_path / "plan" / "recorder.ready"
    wait_for(lambda: ready.exists() or proc.poll() is not None, 60.0, what="the recorder")
    assert proc.poll() is None, processes.log(graph.RECORDER.name)
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=30) == 0, processes.log(graph.RECORDER.name)
    assert Path(ready.read_text().strip()).resolve() == (tmp_path / name).resolve()  # the bag it opened
    assert (tmp_path / name / "metadata.yaml").exists()  # ... and closed


@pytest.mark.ros
@pytest.mark.parametrize("path", ["true", "2026", "3.5", "null", "bags/it's: [here]", "~"])
def test_a_string_argument_reaches_the_node_as_that_string(path, ros_domain):
    """What `quadpend run --record` / `quadpend bag record --out` / `record:=` pass with -p, read by rcl."""
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    # the conftest `context` fixture's init, with this test's command line (no SIGINT handler for the session)
    context = Context()
    rclpy.init(args=["--ros-args", "-p", config.string_argument("output_dir", path)], context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = Node(
            "string_argument_probe", context=context, automatically_declare_parameters_from_overrides=True
        )
        assert node.get_parameter("output_dir").value == path
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_the_launch_ends_with_the_run_and_fails_when_it_fails(monkeypatch):
    _stub_launch_modules(monkeypatch)
    launch_file = _load_launch_file()
    running = types.SimpleNamespace(is_shutdown=False)
    exited = types.SimpleNamespace

    def fresh():  # the handlers of one launch share its state
        return {"now": False}

    ending = fresh()
    done = launch_file.exit_handler("sim_node", "sim_node", ending)(exited(returncode=0), running)
    assert [type(a).__name__ for a in done] == ["EmitEvent"]
    assert type(done[0].kwargs["event"]).__name__ == "Shutdown"
    # the nodes stopped after a complete run exit as expected: no failure
    assert launch_file.exit_handler("mpc_node", "sim_node", ending)(exited(returncode=0), running) is None
    with pytest.raises(launch_file.RunFailedError, match=r"^sim_node ended with status 3; run stopped$"):
        launch_file.exit_handler("sim_node", "sim_node", fresh())(exited(returncode=3), running)
    with pytest.raises(launch_file.RunFailedError, match=r"^mpc_node died \(exit status -9\); run stopped$"):
        launch_file.exit_handler("mpc_node", "sim_node", fresh())(exited(returncode=-9), running)
    stopping = types.SimpleNamespace(is_shutdown=True)  # Ctrl-C: every exit is expected
    assert launch_file.exit_handler("sim_node", "sim_node", fresh())(exited(returncode=130), stopping) is None
    # composed:=true: the one container process holds sim_node and ends the run
    container = graph.CONTAINER.name
    done = launch_file.exit_handler(container, container, fresh())(exited(returncode=0), running)
    assert [type(a).__name__ for a in done] == ["EmitEvent"]
    with pytest.raises(launch_file.RunFailedError, match=rf"^{container} ended with status 2; run stopped$"):
        launch_file.exit_handler(container, container, fresh())(exited(returncode=2), running)


def test_the_launch_arguments_plan_the_run_quadpend_run_plans(monkeypatch, tmp_path):
    """outer/mode/record/overlay/composed give the processes of `quadpend run` with the same options; a launch
    refused for its arguments leaves no run directory behind (a launch that starts removes its own at exit)."""
    _stub_launch_modules(monkeypatch)
    launch_file = _load_launch_file()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where the plans make their run directories
    separate, processes = launch_file.plan_from_arguments("pd", "realtime", str(tmp_path / "bag"), "", "false")
    assert [p.name for p in processes] == [graph.RECORDER.name, *(n.name for n in graph.graph_nodes("pd"))]
    assert processes == separate.processes
    assert separate.sim_process.name == graph.SIM.name and not separate.lockstep
    composed, processes = launch_file.plan_from_arguments("mpc", "", "", "", "true")
    assert [p.name for p in processes] == [graph.CONTAINER.name] == [composed.sim_process.name]
    assert composed.lockstep
    # composed:=control: the plant and the inner loop in the container, which starts last and ends the run
    control, processes = launch_file.plan_from_arguments("mpc", "realtime", "", "", "control")
    assert [p.name for p in processes] == [graph.TRAJECTORY.name, "mpc_node", graph.CONTAINER.name]
    assert control.sim_process.name == graph.CONTAINER.name and control.composition == "control"
    # foxglove:=true: the bridge first, and sim_node waits for a reader of the viewer feed
    watched, processes = launch_file.plan_from_arguments("pd", "", "", "", "false", "true", "127.0.0.1", "8765")
    assert [p.name for p in processes] == [graph.VIEWER.name, *(n.name for n in graph.graph_nodes("pd"))]
    gate = {entry.split(":")[0]: entry for entry in watched.resolved[graph.SIM.name]["start_gate"]}
    plain, _ = launch_file.plan_from_arguments("pd", "", "", "", "false")
    unwatched = {entry.split(":")[0]: entry for entry in plain.resolved[graph.SIM.name]["start_gate"]}
    assert gate.pop("viewer/state") == "viewer/state:subscribers:1" and "viewer/state" not in unwatched
    assert gate == unwatched
    planned = {plan.run_dir for plan in (separate, composed, control, watched, plain)}
    assert set(tmp_path.glob("quadpend-run-*")) == planned
    for port in ("80x", "70000", "-1"):
        with pytest.raises(ConfigError, match=rf"^foxglove port must be an integer in 0\.\.65535, got '?{port}'?$"):
            launch_file.plan_from_arguments("pd", "", "", "", "false", "true", "127.0.0.1", port)
    assert set(tmp_path.glob("quadpend-run-*")) == planned


def test_the_live_view_binds_where_the_configuration_says_unless_the_command_line_says_otherwise(monkeypatch,
                                                                                                  tmp_path):
    """foxglove_bridge_node.host/port of the configuration (an overlay, --set) reach the bridge of `quadpend run
    --foxglove` and of `ros2 launch ... foxglove:=true`; --host/--port and foxglove_host/foxglove_port win."""
    from quadpend_control.runner.launcher import GraphRun, ViewerOptions

    def bound(spec) -> tuple[str, int]:
        path = spec.ros_arguments[spec.ros_arguments.index("--params-file") + 1]
        params = yaml.safe_load(Path(path).read_text())[f"/**/{graph.VIEWER.executable}"]["ros__parameters"]
        return params["host"], params["port"]

    overlay = tmp_path / "overlay.yaml"
    overlay.write_text(yaml.safe_dump({"foxglove_bridge_node": {"ros__parameters": {"host": "0.0.0.0", "port": 9001}}}))
    layers = config.load_config([overlay])
    plan = graph.plan_run("pd", layers, run_dir=tmp_path / "plan")
    assert bound(graph.viewer_process(layers, plan)) == ("0.0.0.0", 9001)
    assert bound(graph.viewer_process(layers, plan, "127.0.0.1", 0)) == ("127.0.0.1", 0)
    run = GraphRun("pd", config.load_config(overrides=["foxglove_bridge_node.port=9002"]), run_dir=tmp_path / "run",
                   viewer=ViewerOptions())
    assert bound(run.viewer_process) == ("127.0.0.1", 9002)
    _stub_launch_modules(monkeypatch)
    launch_file = _load_launch_file()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where the plans make their run directories
    _, processes = launch_file.plan_from_arguments("pd", "", "", str(overlay), "false", "true")
    assert bound(processes[0]) == ("0.0.0.0", 9001)
    _, processes = launch_file.plan_from_arguments("pd", "", "", str(overlay), "false", "true", "127.0.0.2", "0")
    assert bound(processes[0]) == ("127.0.0.2", 0)


@pytest.mark.ros
@pytest.mark.parametrize("node_name", ["foxglove_bridge_node", "viewer"])
def test_a_live_view_renamed_as_ros2_launch_names_it_lets_sim_node_start(node_name, processes, tmp_path):
    """ros2 launch passes `-r __node:=NAME` to every node it names, which renames each node of the process. The
    bridge's feed reader sits on a second node of its process (the sampler): renamed too, it took the bridge's
    name, the gate took the reader for the bridge's own and waited for a report that never came, and the run
    never started. sim_node must start once the renamed bridge reads its viewer feed."""
    plan = graph.plan_run("pd", config.load_config(), run_dir=tmp_path / "plan")
    bridge = graph.viewer_process(config.load_config(), plan, "127.0.0.1", 0)
    processes.start(bridge.node, *bridge.ros_arguments, "-r", f"__node:={node_name}")
    sim = processes.start(graph.SIM, *_short_run(0.5, "realtime"), "-p", "start_gate:=['viewer/state:subscribers:1']",
                          "-p", "start_timeout_s:=20.0")
    sim.wait(timeout=60)
    log = processes.log("sim_node")
    assert sim.returncode == 0, log + processes.log(graph.VIEWER.name)
    assert "run complete" in log, log


@pytest.mark.ros
@pytest.mark.parametrize("package, executable", [("quadpend_sim", "sim_node"),
                                                 ("quadpend_control", "pd_attitude_node")])
def test_a_ctrl_c_while_a_node_s_modules_import_ends_it_quietly(package, executable, ros_env):
    """A terminal's Ctrl-C in a node's first second (numpy, rclpy and the kernels importing; over 2 s for a launch's
    five processes on two cores) printed a KeyboardInterrupt traceback and ended it with -2: it now ends with 130
    and no traceback, at every moment of its start."""
    for delay_s in (0.2, 0.4, 0.7, 1.2):
        proc = subprocess.Popen([installed_executable(package, executable)], env=ros_env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        time.sleep(delay_s)
        os.killpg(proc.pid, signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=30)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
        assert proc.returncode in (0, 130), (delay_s, proc.returncode, err)
        assert "Traceback" not in err + out, (delay_s, err)


# --- restarts and the first tick (pure) ------------------------------------------------------------------------


def test_a_measurement_tick_not_above_the_newest_starts_a_new_run_and_another_input_far_from_it_is_held():
    from quadpend_sim.ros.tick_sync import RUN_WINDOW_TICKS, RunBoundary

    runs = RunBoundary("measurement")
    assert not any(runs.new_run(name, tick) for tick in range(300) for name in ("measurement", "horizon"))
    taken: list[int] = []
    # a restarted simulator whose first reference came before its first measurement: held, then taken by the run
    assert runs.new_run("horizon", 0, lambda: taken.append(0)) is None
    assert runs.new_run("measurement", 0) is True
    for replay in runs.take_held(0):
        replay()
    assert taken == [0] and runs.new_run("horizon", 0) is False and runs.new_run("measurement", 1) is False
    # messages from outside the run (ros2 topic pub --once: tick 0 mid-run, or a tick far ahead): held, and
    # dropped when the next measurement continues the run; neither restarts it
    for tick in range(2, 400):
        runs.new_run("measurement", tick)
    assert runs.new_run("horizon", 0, lambda: taken.append(-1)) is None
    assert runs.new_run("horizon", 399 + RUN_WINDOW_TICKS + 1, lambda: taken.append(-2)) is None
    assert runs.new_run("horizon", 399 - RUN_WINDOW_TICKS) is False  # a late one of the run still belongs to it
    assert runs.new_run("horizon", 399) is False
    assert runs.new_run("horizon", 398, lambda: taken.append(-3)) is None  # not above its newest: not the run's
    assert runs.new_run("measurement", 400) is False and runs.take_held(400) == [] and taken == [0]


@pytest.mark.parametrize("ticks", [3, 150])
def test_a_restart_after_a_run_of_any_length_takes_the_new_run_s_first_input_that_came_before_its_measurement(
        ticks):
    """sim_node publishes state before measurement, so trajectory_node's horizon of a new run's tick 0 can reach
    the outer loop before that measurement, after a short run (3 ticks: within the window of tick 0) as after a
    long one: it is held, and the new run takes it."""
    from quadpend_sim.ros.tick_sync import RunBoundary

    runs = RunBoundary("measurement")
    for tick in range(ticks):
        assert runs.new_run("measurement", tick) is False and runs.new_run("horizon", tick) is False
    taken: list[int] = []
    assert runs.new_run("horizon", 0, lambda: taken.append(runs.new_run("horizon", 0))) is None
    assert runs.new_run("horizon", 0, lambda: taken.append(runs.new_run("horizon", 0))) is None  # a duplicate
    assert runs.new_run("measurement", 0) is True
    for replay in runs.take_held(0):
        replay()
    assert taken == [False, None]  # the first belongs to the new run, its duplicate does not


def test_a_held_input_counts_as_rejected_when_it_is_dropped_and_not_when_a_new_run_takes_it():
    """A node counts an input from outside the run as rejected once it is dropped, with a line naming it: a stray
    ``ros2 topic pub --once`` of tick 0 when the run's next measurement comes, one too far from a new run's first
    tick when that run starts. A restarted simulator's first input, held until its measurement, is taken and not
    counted."""
    from quadpend_sim.ros.tick_sync import RUN_WINDOW_TICKS, RunBoundary

    reasons: list[str] = []
    runs = RunBoundary("measurement", dropped=reasons.append)
    for tick in range(5):
        assert runs.new_run("measurement", tick) is False and runs.new_run("horizon", tick) is False
    assert runs.new_run("horizon", 0, lambda: None) is None and reasons == []  # held
    assert runs.new_run("measurement", 5) is False
    assert reasons == ["horizon of tick 0 was not this run's: dropped (the measurement of tick 5 goes on with the run)"]
    taken: list[int] = []
    far = 2 * RUN_WINDOW_TICKS
    assert runs.new_run("horizon", 0, lambda: taken.append(0)) is None
    assert runs.new_run("horizon", far, lambda: taken.append(far)) is None
    assert runs.new_run("measurement", 0) is True  # a restarted simulator's first measurement
    for replay in runs.take_held(0):
        replay()
    assert taken == [0] and reasons[1:] == [
        f"horizon of tick {far} was not this run's: dropped (more than {RUN_WINDOW_TICKS} ticks from the new run's "
        "first, 0)"]


def test_realtime_synchronisation_answers_the_first_tick_when_its_second_input_arrives():
    from quadpend_sim.ros.tick_sync import TickSynchronizer

    sync = TickSynchronizer(("measurement", "horizon"), "latest", trigger="measurement")
    assert sync.add("measurement", 0, "m0") is None
    assert sync.add("horizon", 0, "h0") == (0, {"measurement": "m0", "horizon": "h0"})
    assert sync.add("horizon", 1, "h1") is None  # tick 1's measurement has not come
    assert sync.add("measurement", 1, "m1") == (1, {"measurement": "m1", "horizon": "h1"})
    assert sync.add("measurement", 2, "m2") == (2, {"measurement": "m2", "horizon": "h1"})  # latest horizon
    assert sync.add("horizon", 2, "h2") is None  # tick 2 was served already


# --- default QoS: what ros2 topic echo / pub use ------------------------------------------------------------


@pytest.mark.ros
def test_default_qos_publisher_and_subscriber_talk_to_sim_node(processes):
    """A default-QoS node (reliable, volatile, depth 10) hears every state and flies sim_node by publishing
    `control_inputs` for each tick, as `ros2 topic echo` / `ros2 topic pub` would."""
    from quadpend_msgs.msg import ControlInputs, VehicleState

    commander = BackgroundNode("default_qos_commander")
    states: dict[int, float] = {}
    try:
        publisher = commander.node.create_publisher(ControlInputs, "control_inputs", DEFAULT_QOS_DEPTH)

        def answer(msg: VehicleState) -> None:
            states[int(msg.tick)] = msg.position.z
            publisher.publish(ControlInputs(tick=msg.tick, header=msg.header, thrust_n=15.696))

        commander.node.create_subscription(VehicleState, "state", answer, DEFAULT_QOS_DEPTH)
        sim = processes.start(
            graph.SIM,
            "-p",
            "duration_s:=1.0",
            "-p",
            "start_gate:=['state:subscribers:1', 'control_inputs:subscribers:1']",
        )
        sim.wait(timeout=60)
    finally:
        commander.close()
    log = processes.log("sim_node")
    assert sim.returncode == 0, log
    assert sorted(states) == list(range(101)), log
    assert "0 missed ticks" in log and "0 rejected commands" in log, log
    assert max(abs(z) for z in states.values()) < 1e-9  # hover thrust: the vehicle stays put


# --- a graph started by hand --------------------------------------------------------------------------------

ORDERS = {
    "sim first": ("sim_node", "pd_attitude_node", "outer", "trajectory_node"),
    "sim between": ("pd_attitude_node", "sim_node", "trajectory_node", "outer"),
}


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("order", list(ORDERS))
def test_a_realtime_graph_started_by_hand_in_any_order_flies_from_tick_0(order, processes):
    """Realtime, default start gate: whatever the start order, tick 0 is published only once every node is
    ready, so every node answers from the first ticks on and the run tracks the path as the headless run does."""
    duration_s = 3.0
    nodes = {
        "sim_node": graph.SIM,
        "pd_attitude_node": graph.INNER,
        "trajectory_node": graph.TRAJECTORY,
        "outer": graph.outer_loop("pd").node,
    }
    listener = Listener({"state": "VehicleState", "reference_horizon": "ReferenceHorizon",
                         "attitude_setpoint": "AttitudeSetpoint", "control_inputs": "ControlInputs"})
    try:
        for name in ORDERS[order]:
            gate = _gate("pd", *listener.messages) if name == "sim_node" else []
            processes.start(nodes[name], *_short_run(duration_s, "realtime"), *gate)
        sim = processes.procs["sim_node"]
        sim.wait(timeout=90)
        log = processes.log("sim_node")
        assert sim.returncode == 0, log
        final = round(duration_s / 0.01)
        heard = listener.messages["state"]
        wait_for(lambda: final in heard, 10.0,
                 what=lambda: f"the last state: heard {len(heard)} states, newest {max(heard, default=None)}; "
                              f"sim_node:\n{log}")
    finally:
        listener.close()
    assert "0 fail-safe ticks" in log, log
    # the graph was ready at tick 0: trajectory_node answered every state from tick 0 on; the outer and the inner
    # loop answer from the first tick whose inputs they both have, every tick from then on. A loaded machine may
    # deliver the first horizon (or setpoint) after the next state, so a loop's first answer may be a few ticks
    # late (sim_node holds its starting hover until then); a clock started before the graph was ready has it
    # start a second or more late.
    assert set(range(final)) <= set(listener.messages["reference_horizon"])
    reference = _headless(duration_s, "pd")
    for topic in ("attitude_setpoint", "control_inputs"):
        answered = sorted(listener.messages[topic])
        assert answered[0] <= 20, f"{topic} starts at tick {answered[0]}"
        assert set(range(answered[0], final)) <= set(answered), topic
    if 0 in listener.messages["attitude_setpoint"]:  # from the initial state exactly as the headless run did
        setpoint = listener.messages["attitude_setpoint"][0]
        np.testing.assert_allclose([setpoint.roll_rad, setpoint.pitch_rad, setpoint.yaw_rad],
                                   reference.setpoint[0, 1:], rtol=1e-12, atol=1e-12)
    if 0 in listener.messages["control_inputs"]:  # from the tick-0 setpoint and the initial state, as headless
        inputs = listener.messages["control_inputs"][0]
        np.testing.assert_allclose([inputs.thrust_n, inputs.roll_torque_n_m, inputs.pitch_torque_n_m,
                                    inputs.yaw_torque_n_m], reference.command[0], rtol=1e-12, atol=1e-12)
    assert "holding level attitude" not in processes.log("pd_attitude_node")
    x = np.array([listener.messages["state"][k].position.x for k in sorted(listener.messages["state"])])
    ticks = np.array(sorted(listener.messages["state"]))
    error = np.abs(x - reference.state[ticks, 0])
    # after tick 0, realtime flies each command from the tick it arrives in, so it trails the headless run:
    # 0.1 m on an idle machine, up to 0.31 m under load; a clock started before the graph was ready trails
    # the path by metres
    assert error.max() < 0.6, f"x differs from the headless run by up to {error.max():.3f} m"


@pytest.mark.ros
@pytest.mark.slow
def test_restarting_sim_node_with_its_companions_up_starts_a_clean_equal_run(processes):
    """Lockstep, MPC-PD: companions stay up, sim_node runs twice; the second run equals the first (and the
    headless run) state for state: no command of the first run is replayed and nothing stalls."""
    from quadpend_sim.ros.adapters import msg_to_state

    duration_s = 2.0
    final = round(duration_s / 0.01)
    listener = Listener({"state": "VehicleState"})
    runs = []
    try:
        for node in (graph.TRAJECTORY, graph.outer_loop("mpc").node, graph.INNER):
            processes.start(node, *_short_run(duration_s), *_companion_args("lockstep"))
        for run in range(2):
            listener.messages["state"].clear()
            sim = processes.start(
                graph.SIM, *_short_run(duration_s), *_gate("mpc", "state"), label=f"sim_node_{run}"
            )
            sim.wait(timeout=90)
            assert sim.returncode == 0, processes.log(f"sim_node_{run}")
            wait_for(lambda: len(listener.messages["state"]) == final + 1, 10.0, what=f"{final + 1} states")
            runs.append(np.array([msg_to_state(m) for _, m in sorted(listener.messages["state"].items())]))
            log = processes.log(f"sim_node_{run}")
            assert "0 missed ticks" in log and "0 fail-safe ticks" in log, log
    finally:
        listener.close()
    assert np.array_equal(runs[0], runs[1]), np.abs(runs[0] - runs[1]).max()
    assert np.abs(runs[1] - _headless(duration_s, "mpc").state).max() <= 1e-9


def test_the_container_passes_its_ros_arguments_to_every_node_but_its_own_name():
    from quadpend_control.nodes.graph_container import shared_ros_arguments

    # what launch_ros gives the container under PushRosNamespace('uav1'), and ros2 run with remaps
    assert shared_ros_arguments(["run/composed.json", "--ros-args", "--ros-args", "-r", "__node:=graph_container",
                                 "-r", "__ns:=/uav1"]) == ["--ros-args", "-r", "__ns:=/uav1"]
    assert shared_ros_arguments(["c.json", "--ros-args", "--remap", "graph_container:__node:=x", "-r",
                                 "state:=truth", "--params-file", "o.yaml", "--", "--ros-args", "-p", "a:=1"]) == [
        "--ros-args", "-r", "state:=truth", "--params-file", "o.yaml", "-p", "a:=1"]
    assert shared_ros_arguments(["c.json"]) == shared_ros_arguments(["c.json", "--ros-args"]) == []


@pytest.mark.ros
@pytest.mark.slow
def test_a_composed_run_under_a_namespace_puts_every_node_in_it(processes, tmp_path):
    """The composed graph as ros2 launch starts it inside PushRosNamespace('uav1'): every node and topic is
    under /uav1 (and none is named after the container), and the run flies."""
    from quadpend_msgs.msg import VehicleState
    from quadpend_sim.ros.qos import STREAM_QOS

    plan = graph.plan_run("pd", config.load_config(overrides=["duration_s=600.0"]), run_dir=tmp_path / "plan",
                          composed=True)
    (container,) = plan.processes
    ours = {node.name for node in graph.graph_nodes("pd")}
    listener = BackgroundNode("namespace_listener", namespace="/uav1")
    ticks: set[int] = set()

    def graph_names() -> set[tuple[str, str]]:
        return {(name, ns) for name, ns in listener.node.get_node_names_and_namespaces()
                if name in ours | {"graph_container"}}

    try:
        listener.node.create_subscription(VehicleState, "/uav1/state", lambda m: ticks.add(int(m.tick)),
                                          STREAM_QOS)
        proc = processes.start(container.node, *container.ros_arguments, "-r", "__node:=graph_container",
                               "-r", "__ns:=/uav1", arguments=container.arguments)
        wait_for(lambda: len(ticks) >= 100 and {name for name, _ in graph_names()} >= ours, 90.0,
                 what="100 states on /uav1/state and every node discovered")
        names = graph_names()
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        listener.close()
    assert names == {(name, "/uav1") for name in ours}, names
    log = processes.log(container.name)
    assert proc.returncode == 130 and "[uav1.sim_node]: stopped by a signal before the end" in log, log


@pytest.mark.ros
@pytest.mark.slow
def test_the_start_gate_follows_remaps_and_namespaces(processes):
    """Every node in namespace /uav1, control_inputs remapped to cmd on sim_node and pd_attitude_node: the
    gate resolves its topics as the node does and the run completes."""
    duration_s = 1.0
    ns = ["-r", "__ns:=/uav1"]
    remap = ["-r", "control_inputs:=cmd"]
    from quadpend_msgs.msg import ControlInputs
    from quadpend_sim.ros.qos import STREAM_QOS

    listener = BackgroundNode(
        "remap_listener", namespace="/uav1"
    )  # its report goes where sim_node's gate reads
    commands: set[int] = set()
    try:
        listener.node.create_subscription(
            ControlInputs, "/uav1/cmd", lambda m: commands.add(int(m.tick)), STREAM_QOS
        )
        processes.start(graph.TRAJECTORY, *ns, *_short_run(duration_s), *_companion_args("lockstep"))
        processes.start(
            graph.outer_loop("pd").node, *ns, *_short_run(duration_s), *_companion_args("lockstep")
        )
        processes.start(graph.INNER, *ns, *remap, *_short_run(duration_s), *_companion_args("lockstep"))
        sim = processes.start(graph.SIM, *ns, *remap, *_short_run(duration_s), *_gate("pd", "control_inputs"))
        sim.wait(timeout=90)
        wait_for(lambda: set(range(100)) <= commands, 10.0, what="the commands of ticks 0-99 on /uav1/cmd")
    finally:
        listener.close()
    log = processes.log("sim_node")
    assert sim.returncode == 0, log
    assert "0 missed ticks" in log, log
    assert sorted(commands)[:100] == list(range(100))


# --- Ctrl-C -------------------------------------------------------------------------------------------------


@pytest.mark.ros
@pytest.mark.slow
def test_a_recorder_that_was_paused_records_everything_of_a_run_stopped_right_after(processes, tmp_path):
    """The recorder of a lockstep MPC-PD graph started by hand is paused (SIGSTOP: a process that waited that long
    for a core) for 1 s and until 200 more states were published, resumed, and the whole graph gets its Ctrl-C
    50 ms later. Its shared-memory port overflowed meanwhile, and a reliable reader that missed a sample holds
    back every later one of that topic until the writer repairs it. The bag still has every state, reference,
    setpoint and command published: the writers' heartbeat is 100 ms (config/fastdds.xml), every node's
    publishers wait for their readers' acknowledgements before the node is destroyed, and the recorder drains
    until 0.25 s pass without a message. With Fast DDS's defaults (3 s heartbeat) the bag ended 170-180 messages
    into each of these topics."""
    from quadpend_sim.bag.reader import check_bag

    bag = tmp_path / "bag"
    # the start gate counts the listener, so it hears tick 0 as the recorder does (a late match misses ticks)
    plan = graph.plan_run("mpc", config.load_config(overrides=["duration_s=600.0"]), mode="lockstep", record_dir=bag,
                          run_dir=tmp_path / "plan", extra_subscribers=("state",))
    listener = Listener({"state": "VehicleState"})
    try:
        processes.start_plan(plan, tmp_path / "plan")
        recorder = processes.procs[graph.RECORDER.name]
        wait_for(lambda: len(listener.messages["state"]) >= 100, 90.0, what="100 ticks")
        paused_at = len(listener.messages["state"])
        os.kill(recorder.pid, signal.SIGSTOP)
        time.sleep(1.0)
        # the backlog the test is about: at least 200 states published past the recorder (one local run in 26
        # had only 29 after the second)
        wait_for(lambda: len(listener.messages["state"]) >= paused_at + 200, 30.0,
                 what="200 states published while the recorder is paused")
        os.kill(recorder.pid, signal.SIGCONT)
        time.sleep(0.05)
        processes.interrupt_all()
    finally:
        listener.close()
    published = len(listener.messages["state"])
    assert published > 200  # the graph flew on while the recorder was paused
    report = check_bag(bag)
    assert report.closed_cleanly
    counts = {t.name: t.count for t in report.topics}
    assert counts["/state"] == published, counts
    for topic in ("/measurement", "/reference", "/reference_horizon", "/attitude_setpoint", "/control_inputs"):
        assert counts[topic] >= published - 1, (topic, counts)  # the last state may go unanswered


_STATE_READER = """
import rclpy
from rclpy.node import Node
from quadpend_msgs.msg import VehicleState
from quadpend_sim.ros.qos import STREAM_QOS
rclpy.init()
node = Node("stalled_state_reader")
node.create_subscription(VehicleState, "state", lambda msg: print(msg.tick, flush=True), STREAM_QOS)
rclpy.spin(node)
"""


@pytest.mark.ros
def test_sim_node_names_the_topics_whose_readers_did_not_acknowledge_the_end_of_the_run(processes):
    """A reader of `state` is paused (SIGSTOP) once it has heard tick 0: it acknowledges nothing more. sim_node
    ends its run normally, and its log names `state`, and only it, as not acknowledged by every reader: the
    reader may never get the last samples."""
    reader = processes.start_command("stalled_state_reader", [sys.executable, "-c", _STATE_READER])
    try:
        sim = processes.start(graph.SIM, *_short_run(1.0, "realtime"), "-p", "start_gate:=['state:subscribers:1']")
        wait_for(lambda: processes.log("stalled_state_reader").strip() != "", 60.0,
                 what=lambda: f"tick 0: {processes.log('stalled_state_reader')}")
        os.kill(reader.pid, signal.SIGSTOP)
        sim.wait(timeout=60)
    finally:
        os.kill(reader.pid, signal.SIGCONT)  # so that the fixture's SIGINT stops it
    log = processes.log("sim_node")
    assert sim.returncode == 0, log
    warnings = [line for line in log.splitlines() if "not every reader acknowledged" in line]
    assert len(warnings) == 1 and warnings[0].endswith("the last samples of /state within 2 s"), log


# OSQP never converges to this tolerance: every solve runs its 60 000 iterations (about 0.1 s); OSQP solves every
# QP, also those whose unconstrained optimum is within the bounds
_SOLVES_THAT_TAKE_LONG = ["mpc_node.osqp.eps_abs=1e-300", "mpc_node.osqp.eps_rel=0.0", "mpc_node.osqp.max_iter=60000",
                          "mpc_node.osqp.try_unconstrained_first=false"]


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize(("composed", "mode", "in_a_solve"),
                         [(False, "lockstep", False), (True, "lockstep", False), (True, "realtime", False),
                          (False, "lockstep", True), (True, "lockstep", True)],
                         ids=["separate", "composed", "composed-realtime", "separate-in-a-solve",
                              "composed-in-a-solve"])
def test_two_sigints_to_every_process_group_stop_every_node_quietly_and_close_the_bag(composed, mode, in_a_solve,
                                                                                       processes, tmp_path):
    """A terminal's Ctrl-C (SIGINT to the process group) plus the one ros2 launch forwards, mid-flight, to a
    recorded MPC-PD graph started by hand (or its one composed process, whose realtime control path spins on a
    thread of its own): every node exits with a sane status and no traceback, sim_node stops before the end,
    and the recorder closes its bag.

    ``in_a_solve``: the MPC's solves take tens of ms and the signals are sent 10 ms after tick 100 (a solve
    tick) was published, so they land in OSQP, which takes SIGINT for itself while it solves. Before
    ``LinearMPC.solve`` raised it again, mpc_node (and the composed process) kept running in every such run."""
    from quadpend_sim.bag.reader import check_bag

    bag = tmp_path / "bag"
    overrides = ["duration_s=600.0", *(_SOLVES_THAT_TAKE_LONG if in_a_solve else ())]
    plan = graph.plan_run("mpc", config.load_config(overrides=overrides), mode=mode, record_dir=bag,
                          run_dir=tmp_path / "plan", composed=composed)
    listener = Listener({"state": "VehicleState"})
    try:
        processes.start_plan(plan, tmp_path / "plan")
        wait_for(lambda: len(listener.messages["state"]) >= (101 if in_a_solve else 100), 90.0, what="100 ticks")
        if in_a_solve:
            time.sleep(0.01)
        processes.interrupt_all(times=2)
    finally:
        listener.close()
    for name, proc in processes.procs.items():
        log = processes.log(name)
        expected = 130 if name == plan.sim_process.name else 0  # sim_node: stopped before its run ended
        assert proc.returncode == expected, (name, proc.returncode, log)
        for sign in ("Traceback", "KeyboardInterrupt", "Aborted", "terminate called", "Unable to convert"):
            assert sign not in log, (name, log)
    assert "stopped by a signal before the end" in processes.log(plan.sim_process.name)
    report = check_bag(bag)
    assert report.closed_cleanly
    assert {t.name: t.count for t in report.topics}["/state"] >= 100


@pytest.mark.ros
def test_sigints_that_keep_coming_while_a_node_shuts_down_leave_a_quiet_exit(processes):
    """A second Ctrl-C a moment after the first (or launch's forwarded SIGINT, then its SIGTERM) reaches a
    node while it is already shutting down: it must not kill it by the signal (``ros2 run`` then prints
    "Interrupt"). SIGINT or SIGTERM goes to each process group every 20 ms until the node has exited. The live
    view's bridge, started as ``ros2 run`` would, is one of them."""
    from rclpy.parameter_client import AsyncParameterClient

    nodes = [graph.TRAJECTORY, graph.outer_loop("pd").node, graph.INNER, graph.SIM, graph.VIEWER]
    arguments = {graph.SIM.name: ("-p", "start_timeout_s:=60.0"), graph.VIEWER.name: ("-p", "port:=0")}
    for node in nodes:
        processes.start(node, *arguments.get(node.name, ()))
    tool = BackgroundNode("shutdown_prober")
    try:
        for node in nodes:  # every node is up and serving its parameters before the first signal
            client = AsyncParameterClient(tool.node, node.name)
            assert client.wait_for_services(timeout_sec=60.0), processes.log(node.name)
    finally:
        tool.close()
    signals = {node.name: (signal.SIGINT if i % 2 == 0 else signal.SIGTERM) for i, node in enumerate(nodes)}

    def signal_the_running() -> bool:
        running = {name: proc for name, proc in processes.procs.items() if proc.poll() is None}
        for name, proc in running.items():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signals[name])
        return not running

    wait_for(signal_the_running, 60.0, lambda: time.sleep(0.02), what="every node to exit")
    for name, proc in processes.procs.items():
        log = processes.log(name)
        expected = {130} if name == graph.SIM.name else {0}  # sim_node: stopped before its run ended
        assert proc.returncode in expected, (name, proc.returncode, log)
        for sign in ("Traceback", "KeyboardInterrupt", "Aborted", "terminate called"):
            assert sign not in log, (name, log)


# --- ros2 launch itself, where it is installed --------------------------------------------------------------


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("viewer", [(), ("foxglove:=true", "foxglove_port:=0")], ids=["plain", "foxglove"])
def test_ros2_launch_runs_the_paper_graph_and_ends_with_it(viewer, ros_env, tmp_path):
    """The real `ros2 launch`, recorded, with and without the live view (which it names `-r __node:=...`)."""
    pytest.importorskip("launch_ros")  # only on a full ROS 2 install
    if shutil.which("ros2") is None:
        pytest.skip("no ros2 command")
    overlay = tmp_path / "short.yaml"
    overlay.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"duration_s": 2.0}}}))
    result = subprocess.run(
        [
            "ros2",
            "launch",
            "quadpend_control",
            "paper.launch.py",
            "outer:=pd",
            f"overlay:={overlay}",
            f"record:={tmp_path / 'bag'}",
            *viewer,
        ],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=170,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert ("live view on ws://127.0.0.1:" in result.stdout + result.stderr) == bool(viewer)
    from quadpend_sim.bag.reader import check_bag

    assert {t.name: t.count for t in check_bag(tmp_path / "bag").topics}["/state"] == 201
