"""`quadpend run`: start the node graph as one process per node, supervise it, stop it cleanly.

The ROS 2 ``launch`` tooling is not installable from PyPI, so this is the launcher that works on every
install (``launch/paper.launch.py`` is the equivalent for full ROS 2 installs). The configuration is
validated before any node starts; the resolved parameters go to every node through one params file.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from quadpend_sim.settings import config
from quadpend_sim.errors import ConfigError, QuadpendError

from quadpend_control.controllers import registry

EXIT_NODE_DIED = 1
EXIT_INTERRUPTED = 130

# (package, executable, config section)
SIM = ("quadpend_sim", "sim_node", "sim_node")
TRAJECTORY = ("quadpend_sim", "trajectory_node", "trajectory_node")
RECORDER = ("quadpend_sim", "recorder_node", "recorder_node")
INNER = ("quadpend_control", "pd_attitude_node", "pd_attitude_node")


def outer_node(outer: str) -> tuple[str, str, str, list[str]]:
    """(package, executable, config section, arguments before --ros-args) of a registered outer loop."""
    spec = registry.get(outer)
    return spec.package, spec.executable, spec.section, spec.node_argv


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


def start_gate(outer: str, recording: bool, extra_subscribers: tuple[str, ...] = ()) -> list[str]:
    """Subscriptions/publishers sim_node waits for before tick 0, so no node misses the first tick.

    ``extra_subscribers`` names topics that get one more expected subscriber each (a visualiser or a
    test listener that must see the whole run).
    """
    extra = 1 if recording else 0
    gate = [
        "control_inputs:publishers:1",
        f"state:subscribers:{1 + extra}",               # trajectory_node
        f"measurement:subscribers:{2 + extra}",         # outer loop, pd_attitude_node
        f"reference_horizon:subscribers:{1 + extra}",   # outer loop
        f"attitude_setpoint:subscribers:{1 + extra}",   # pd_attitude_node
        f"control_inputs:subscribers:{1 + extra}",      # sim_node
    ]
    if recording:
        gate += ["reference:subscribers:1", "planned_path:subscribers:1", "diagnostics:subscribers:1"]
        gate += [f"{topic}:subscribers:1" for topic in registry.get(outer).recorded_topics]
    for topic in extra_subscribers:
        for i, entry in enumerate(gate):
            name, kind, count = entry.rsplit(":", 2)
            if name == topic and kind == "subscribers":
                gate[i] = f"{name}:{kind}:{int(count) + 1}"
                break
        else:
            gate.append(f"{topic}:subscribers:1")
    return gate


def resolve(layers: config.Layers, outer: str, mode: str | None, recording: bool,
            extra_subscribers: tuple[str, ...] = ()) -> dict:
    """Per-node flat parameters of the run (what each node will see), validated by the headless builder."""
    from quadpend_control.runner.headless import build_stack

    layers = {name: dict(section) for name, section in registry.with_defaults(layers, registry.get(outer)).items()}
    if mode is not None:
        layers[config.SHARED]["clock_mode"] = mode
    layers["sim_node"]["start_gate"] = start_gate(outer, recording, extra_subscribers)
    build_stack(layers, outer)  # every settings dataclass of the run, validated before any node starts
    nodes = [SIM[2], TRAJECTORY[2], INNER[2], outer_node(outer)[2]]
    if recording:
        nodes.append(RECORDER[2])
    resolved = {name: config.node_parameters(layers, name) for name in nodes}
    # the graph-only guards the headless runner does not build
    from quadpend_sim.physics.simulation import DivergenceLimits

    from quadpend_control.controllers.watchdog import EstimatorGuardSettings

    config.build(DivergenceLimits, resolved[SIM[2]], "divergence.")
    if outer == "mpc":
        config.build(EstimatorGuardSettings, resolved[outer_node(outer)[2]])
    return resolved


def params_file_text(resolved: dict) -> str:
    """A ROS 2 params YAML with every node's resolved parameters (dotted names nest back)."""
    document = {}
    for node, params in resolved.items():
        nested: dict = {}
        for key, value in params.items():
            target = nested
            parts = key.split(".")
            for part in parts[:-1]:
                target = target.setdefault(part, {})
            target[parts[-1]] = list(value) if isinstance(value, tuple) else value
        document[node] = {"ros__parameters": nested}
    return yaml.safe_dump(document, sort_keys=True, default_flow_style=None)


@dataclass
class NodeProcess:
    name: str
    proc: subprocess.Popen
    log_path: Path
    log_file: object = field(repr=False, default=None)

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
    run_dir: Path
    bag_dir: Path | None


class GraphRun:
    """One supervised run of the graph."""

    def __init__(self, outer: str, layers: config.Layers, mode: str | None = None, record_dir: Path | None = None,
                 run_dir: Path | None = None, run_info: str = "", timeout_s: float | None = None,
                 echo=print, extra_subscribers: tuple[str, ...] = ()) -> None:
        outer_node(outer)  # an unknown name stops here, listing the registered ones
        if record_dir is not None and Path(record_dir).exists():
            raise ConfigError(f"--record {record_dir}: already exists; choose a new directory")
        self.outer = outer
        self.record_dir = Path(record_dir) if record_dir is not None else None
        self.resolved = resolve(layers, outer, mode, self.record_dir is not None, tuple(extra_subscribers))
        self.run_dir = Path(run_dir) if run_dir else Path(tempfile.mkdtemp(prefix="quadpend-run-"))
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.params_path = self.run_dir / "params.yaml"
        self.params_path.write_text(params_file_text(self.resolved))
        self.run_info = run_info or self.params_path.read_text()
        self.timeout_s = timeout_s
        self.echo = echo
        self.nodes: list[NodeProcess] = []
        self._interrupted = False

    # --- processes ---------------------------------------------------------------------------------
    def _spawn(self, spec: tuple, extra_args: list[str]) -> NodeProcess:
        package, name, _ = spec[:3]
        node_argv = list(spec[3]) if len(spec) > 3 else []
        args = [executable(package, name), *node_argv, "--ros-args", "--params-file", str(self.params_path),
                *extra_args]
        lockstep = self.resolved[SIM[2]]["clock_mode"] == "lockstep"
        if lockstep and name != SIM[1]:
            args += ["-p", "use_sim_time:=true"]
        log_path = self.run_dir / f"{name}.log"
        log_file = open(log_path, "w")  # noqa: SIM115 (closed in stop())
        env = dict(os.environ)
        env.setdefault("ROS_LOG_DIR", str(self.run_dir / "ros_log"))
        env["PYTHONUNBUFFERED"] = "1"
        proc = subprocess.Popen(args, stdout=log_file, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True, preexec_fn=_die_with_parent)
        node = NodeProcess(name, proc, log_path, log_file)
        self.nodes.append(node)
        return node

    def start(self) -> None:
        if self.record_dir is not None:
            info_path = self.run_dir / "run_info.yaml"
            info_path.write_text(self.run_info)
            self._spawn(RECORDER, ["-p", f"output_dir:={self.record_dir}", "-p", f"run_info_path:={info_path}",
                                   "-p", f"ready_file:={self.run_dir / 'recorder.ready'}"])
            self._wait_recorder_ready()
        for spec in (TRAJECTORY, outer_node(self.outer), INNER, SIM):
            self._spawn(spec, [])
        self.echo(f"quadpend run: {self.outer} outer loop, {self.resolved[SIM[2]]['clock_mode']} clock, "
                  f"{len(self.nodes)} nodes (logs: {self.run_dir})")

    def _wait_recorder_ready(self, timeout_s: float = 30.0) -> None:
        """The recorder has opened its bag and created every subscription (it then writes ``ready_file``)."""
        marker = self.run_dir / "recorder.ready"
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

    def supervise(self) -> RunResult:
        """Wait for sim_node to end the run; any other node ending first stops the run."""
        sim = next(n for n in self.nodes if n.name == SIM[1])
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
                    return RunResult(code, f"sim_node ended with status {code}: {tail}", self.run_dir,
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

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGINT the nodes in three waves, each after the previous one has exited: sim_node (no new tick
        starts), then the controllers (whose answers to its last tick have long been delivered), then the
        recorder (so it records everything); SIGKILL stragglers."""
        waves = [[n for n in self.nodes if n.name == SIM[1]],
                 [n for n in self.nodes if n.name not in (SIM[1], RECORDER[1])],
                 [n for n in self.nodes if n.name == RECORDER[1]]]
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
                    try:
                        os.killpg(node.proc.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                    node.proc.wait(timeout=5)
        for node in self.nodes:
            if node.log_file is not None:
                node.log_file.close()
                node.log_file = None


def run_graph(outer: str, layers: config.Layers, mode: str | None = None, record_dir: Path | None = None,
              run_dir: Path | None = None, timeout_s: float | None = None, echo=print,
              extra_subscribers: tuple[str, ...] = ()) -> RunResult:
    graph = GraphRun(outer, layers, mode, record_dir, run_dir, timeout_s=timeout_s, echo=echo,
                     extra_subscribers=extra_subscribers)
    try:
        graph.start()
    except BaseException:
        graph.stop()
        raise
    return graph.supervise()


def outer_names() -> list[str]:
    return sorted(registry.outer_loops())


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: quadpend run")
