"""`quadpend run`: start the node graph as one process per node (or all of it in one process, ``--composed``),
supervise it, stop it cleanly.

The ROS 2 ``launch`` tooling is not installable from PyPI, so this is the launcher that works on every
install. It and ``launch/paper.launch.py`` (for full ROS 2 installs) start the processes of the same
:class:`~quadpend_control.runner.graph.RunPlan`: the configuration is validated before any node starts and the
resolved parameters go to every node through one params file.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from quadpend_control.runner.graph import (
    RECORDER,
    RECORDER_READY_FILE,
    VIEWER_GATED_TOPICS,
    ProcessSpec,
    check_viewer_port,
    outer_loops,
    plan_run,
    viewer_process,
)
from quadpend_sim.errors import EXIT_INTERRUPTED, ConfigError, QuadpendError
from quadpend_sim.runtime import STACK_DUMP_SIGNAL
from quadpend_sim.settings import config

#: a relative, absolute or private (~/) ROS topic name (each token: letters, digits and _, not starting with a digit)
_TOPIC_NAME = re.compile(r"(~/|/)?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")
EXIT_NODE_DIED = 1
#: how long a node that did not stop gets to write its stacks before the SIGKILL (a dump takes milliseconds)
_STACK_DUMP_WAIT_S = 1.0


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM it when the launcher dies (even by SIGKILL), so no node outlives
    its run and keeps publishing on the domain (Linux prctl PR_SET_PDEATHSIG; a no-op elsewhere)."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


class LaunchError(QuadpendError):
    """A node could not be found or started, or died during the run."""


def executable(package: str, name: str) -> str:
    """Path of a colcon-installed node executable (where ``ros2 run`` looks)."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        raise LaunchError(f"package {package!r} is not in the ament index; build and source the workspace "
                          "(make build; source ros2_ws/activate.sh)") from None
    path = Path(prefix) / "lib" / package / name
    if not os.access(path, os.X_OK):
        raise LaunchError(f"executable {name!r} of {package!r} not found at {path}")
    return str(path)


@dataclass(frozen=True)
class ViewerOptions:
    """``quadpend run --foxglove [--host H] [--port P]``: add the live view (foxglove_bridge_node); None keeps the
    configuration's ``foxglove_bridge_node.host`` / ``port``."""

    host: str | None = None
    port: int | None = None


@dataclass
class NodeProcess:
    name: str
    proc: subprocess.Popen
    log_path: Path
    log_file: object = field(repr=False, default=None)
    #: SIGKILLed after it outlived its grace period at the run's end, and its last log line before the stack dump
    killed_after_grace: bool = False
    tail_at_kill: str = ""

    def tail(self, lines: int = 5) -> str:
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])


@dataclass
class RunResult:
    exit_code: int
    message: str
    #: the run's logs and parameter files; None once run_graph removed a clean run's temporary directory
    run_dir: Path | None
    bag_dir: Path | None


class GraphRun:
    """One supervised run of the graph."""

    def __init__(self, outer: str, layers: config.Layers, mode: str | None = None, record_dir: Path | None = None,
                 run_dir: Path | None = None, run_info: str = "", timeout_s: float | None = None,
                 echo=print, extra_subscribers: tuple[str, ...] = (), viewer: ViewerOptions | None = None,
                 composed: bool | str = False, remove_clean_run_dir: bool = False) -> None:
        if timeout_s is not None and not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ConfigError(f"--timeout must be a finite number of seconds > 0, got {timeout_s}")
        for topic in extra_subscribers:  # rcl's rule for a topic name, checked before any node is started
            if not _TOPIC_NAME.fullmatch(topic):
                raise ConfigError(f"--wait-subscriber {topic!r}: not a ROS topic name (letters, digits, _ and /, "
                                  "not starting with a digit)")
        if viewer is not None:
            if viewer.port is not None:
                check_viewer_port(viewer.port)  # before the run's parameters are resolved and written
            extra_subscribers = (*extra_subscribers, *VIEWER_GATED_TOPICS)
        self.unclean_exits = False
        self.plan = plan_run(outer, layers, mode, record_dir, run_dir, run_info, tuple(extra_subscribers),
                             composed=composed)
        #: remove the run directory (a temporary one of plan_run's: no ``--logs DIR``) once the run has ended
        #: cleanly, every node with its expected status (:meth:`remove_run_dir_if_clean`)
        self.remove_clean_run_dir = remove_clean_run_dir and self.plan.temporary
        self.outer = outer
        #: the process that holds sim_node and ends the run: sim_node, or the composed graph's container
        self.sim_executable = self.plan.sim_process.node.executable
        self.record_dir = self.plan.record_dir
        self.resolved = self.plan.resolved
        self.run_dir = self.plan.run_dir
        self.params_path = self.plan.params_path
        self.viewer = viewer
        self.viewer_url: str | None = None
        #: the bridge writes its URL here once it serves (a client may wait for it before the graph starts)
        self.viewer_ready_file = self.run_dir / "foxglove_bridge.ready"
        if viewer is not None:
            with self.plan.removed_if_it_fails():  # the bridge's section of the configuration is checked here
                self.viewer_process = viewer_process(layers, self.plan, viewer.host, viewer.port,
                                                     self.viewer_ready_file)
        self.timeout_s = timeout_s
        self.echo = echo
        self.nodes: list[NodeProcess] = []
        self._interrupted = False

    # --- processes ---------------------------------------------------------------------------------
    def _spawn(self, process: ProcessSpec) -> NodeProcess:
        # named after the executable: the generic outer_loop_node runs under its loop's node name
        name = process.node.executable
        args = [executable(process.node.package, name), *process.arguments]
        if process.ros_arguments:
            args += ["--ros-args", *process.ros_arguments]
        log_path = self.run_dir / f"{name}.log"
        log_file = open(log_path, "w")
        env = dict(os.environ)
        env.setdefault("ROS_LOG_DIR", str(self.run_dir / "ros_log"))
        env["PYTHONUNBUFFERED"] = "1"
        proc = subprocess.Popen(args, stdout=log_file, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True, preexec_fn=_die_with_parent)
        node = NodeProcess(name, proc, log_path, log_file)
        self.nodes.append(node)
        return node

    def start(self) -> None:
        # a directory of an earlier run (--logs DIR again) holds its markers: they would pass for this run's
        for marker in (self.run_dir / RECORDER_READY_FILE, self.viewer_ready_file):
            marker.unlink(missing_ok=True)
        if self.viewer is not None:
            self._start_viewer()
        for process in self.plan.processes:
            self._spawn(process)
            if process.node is RECORDER:
                self._wait_recorder_ready()  # an unwritable bag stops the run before any other node starts
        shape = {"all": "1 process (composed)",
                 "control": f"{len(self.nodes)} processes (sim_node and pd_attitude_node composed)"}.get(
            self.plan.composition, f"{len(self.nodes)} nodes")
        kept = ", removed when the run ends cleanly; --logs DIR keeps them" if self.remove_clean_run_dir else ""
        self.echo(f"quadpend run: {self.outer} outer loop, {self.plan.clock_mode} clock, "
                  f"{shape} (logs: {self.run_dir}{kept})")

    def _wait_recorder_ready(self, timeout_s: float = 30.0) -> None:
        """The recorder has opened its bag and created every subscription (it then writes ``ready_file``)."""
        marker = self.run_dir / RECORDER_READY_FILE
        deadline = time.monotonic() + timeout_s
        recorder = self.nodes[-1]
        while time.monotonic() < deadline:
            if recorder.proc.poll() is not None:
                raise LaunchError(f"recorder_node exited with status {recorder.proc.returncode} before it was "
                                  f"ready: {recorder.tail(3)}")
            if marker.exists():
                return
            time.sleep(0.05)
        raise LaunchError(f"recorder_node was not ready within {timeout_s} s")

    def _start_viewer(self, timeout_s: float = 30.0) -> None:
        """foxglove_bridge_node, before the graph: a port it cannot bind stops the run before tick 0."""
        marker = self.viewer_ready_file
        viewer = self._spawn(self.viewer_process)
        deadline = time.monotonic() + timeout_s
        while not marker.exists():
            if viewer.proc.poll() is not None:
                raise LaunchError(viewer.tail(1) or f"foxglove_bridge_node exited with status "
                                  f"{viewer.proc.returncode} before it served")
            if time.monotonic() > deadline:
                raise LaunchError(f"foxglove_bridge_node was not serving within {timeout_s} s")
            time.sleep(0.05)
        self.viewer_url = marker.read_text().strip()
        self.echo(f"quadpend run: live view on {self.viewer_url} (Foxglove: Open connection > Foxglove WebSocket; "
                  "layout config/foxglove/quadpend.json; no authentication)")

    def supervise(self) -> RunResult:
        """Wait for sim_node to end the run; any other node ending first stops the run."""
        sim = next(n for n in self.nodes if n.name == self.sim_executable)
        started = time.monotonic()
        previous = signal.signal(signal.SIGINT, self._on_signal)
        previous_term = signal.signal(signal.SIGTERM, self._on_signal)
        try:
            while True:
                if self._interrupted:
                    self.stop()
                    return RunResult(EXIT_INTERRUPTED, "interrupted; all nodes stopped", self.run_dir,
                                     self.record_dir)
                code = sim.proc.poll()
                if code is not None:
                    self.stop()
                    tail = sim.tail(1)
                    if code == 0:
                        return RunResult(0, "run complete", self.run_dir, self.record_dir)
                    return RunResult(code, f"{sim.name} ended with status {code}: {tail}", self.run_dir,
                                     self.record_dir)
                for node in self.nodes:
                    if node is not sim and node.proc.poll() is not None:
                        status = node.proc.returncode
                        tail = node.tail(3).replace("\n", " | ")
                        self.stop()
                        return RunResult(EXIT_NODE_DIED, f"{node.name} died (exit status {status}); run stopped. "
                                         f"Last output: {tail}", self.run_dir, self.record_dir)
                if self.timeout_s is not None and time.monotonic() - started > self.timeout_s:
                    self.stop()
                    return RunResult(EXIT_NODE_DIED, f"run did not finish within {self.timeout_s} s",
                                     self.run_dir, self.record_dir)
                time.sleep(0.05)
        finally:
            signal.signal(signal.SIGINT, previous)
            signal.signal(signal.SIGTERM, previous_term)

    def _on_signal(self, signum, frame) -> None:
        self._interrupted = True

    def _report_unclean_exits(self, stopped: list[NodeProcess]) -> None:
        """One line per process in ``stopped`` that did not exit with 0 when the run's end (a Ctrl-C, another
        node's death) stopped it, as ``ros2 launch`` reports "process has died". sim_node's process (the composed
        graph's container holds it) exits 130 when stopped so, which is the run's status and not a line; any other
        status of it (a SIGKILL after the grace period) is one. A node that ended the run is named by its result
        already."""
        for node in stopped:
            expected = (0, None, EXIT_INTERRUPTED) if node.name == self.sim_executable else (0, None)
            if node.proc.returncode not in expected:
                tail = node.tail_at_kill if node.killed_after_grace else node.tail(1)
                line = (f"quadpend run: {node.name} exited with status {node.proc.returncode} when the run was "
                        f"stopped{': ' + tail if tail else ''}")
                self.unclean_exits = True  # its log is where the line points: keep the run directory
                if node.proc.returncode == -STACK_DUMP_SIGNAL:
                    line += " (it did not stop within its grace period, and the stack-dump signal ended it)"
                elif node.killed_after_grace:
                    line += (" (it did not stop within its grace period; its threads' stacks at the kill are in "
                             f"{node.log_path})")
                self.echo(line)

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGINT the nodes in three waves, each after the previous one has exited: sim_node's process (no new
        tick starts), then the controllers (whose answers to its last tick have long been delivered), then the
        recorder (so it records everything); SIGKILL stragglers."""
        stopped = [n for n in self.nodes if n.proc.poll() is None]
        waves = [[n for n in self.nodes if n.name == self.sim_executable],
                 [n for n in self.nodes if n.name not in (self.sim_executable, RECORDER.name)],
                 [n for n in self.nodes if n.name == RECORDER.name]]
        for group in (wave for wave in waves if wave):
            for node in group:
                if node.proc.poll() is None:
                    try:
                        os.killpg(node.proc.pid, signal.SIGINT)
                    except ProcessLookupError:
                        pass
            deadline = time.monotonic() + timeout_s
            for node in group:
                remaining = max(0.1, deadline - time.monotonic())
                try:
                    node.proc.wait(timeout=remaining)
                except subprocess.TimeoutExpired:
                    self._kill_straggler(node)
        for node in self.nodes:
            if node.log_file is not None:
                node.log_file.close()
                node.log_file = None
        self._report_unclean_exits(stopped)

    def remove_run_dir_if_clean(self, result: RunResult) -> RunResult:
        """With ``remove_clean_run_dir``: remove the run directory after a complete or interrupted run in which every
        node stopped as expected (nothing in the logs to read); a failed run keeps it where its first line said.
        Returns the result, with no ``run_dir`` once it is removed."""
        if self.remove_clean_run_dir and result.exit_code in (0, EXIT_INTERRUPTED) and not self.unclean_exits:
            shutil.rmtree(self.run_dir, ignore_errors=True)
            return dataclasses.replace(result, run_dir=None)
        return result

    def _kill_straggler(self, node: NodeProcess) -> None:
        """SIGKILL a node that did not stop, after asking it where it is stuck: its threads' stacks go to its log
        (quadpend_sim.runtime.STACK_DUMP_SIGNAL). :meth:`_report_unclean_exits` says so."""
        node.killed_after_grace = True
        node.tail_at_kill = node.tail(1)  # the stacks will follow it
        try:
            os.kill(node.proc.pid, STACK_DUMP_SIGNAL)
            node.proc.wait(timeout=_STACK_DUMP_WAIT_S)
            return  # it ended meanwhile
        except subprocess.TimeoutExpired:
            pass
        except ProcessLookupError:
            return
        try:
            os.killpg(node.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        node.proc.wait(timeout=5)


def run_graph(outer: str, layers: config.Layers, mode: str | None = None, record_dir: Path | None = None,
              run_dir: Path | None = None, timeout_s: float | None = None, echo=print,
              extra_subscribers: tuple[str, ...] = (), viewer: ViewerOptions | None = None,
              composed: bool | str = False) -> RunResult:
    graph = GraphRun(outer, layers, mode, record_dir, run_dir, timeout_s=timeout_s, echo=echo,
                     extra_subscribers=extra_subscribers, viewer=viewer, composed=composed, remove_clean_run_dir=True)
    try:
        graph.start()
    except BaseException:
        graph.stop()
        raise
    return graph.remove_run_dir_if_clean(graph.supervise())


def outer_names() -> list[str]:
    return sorted(outer_loops())


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: quadpend run")
