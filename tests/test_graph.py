"""The node graph: lockstep runs reproduce the headless runner exactly; the outer node is swappable."""

from __future__ import annotations

import contextlib
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO_ROOT
from rosutil import BackgroundNode, wait_for

rclpy = pytest.importorskip("rclpy")

from quadpend_control.runner import headless  # noqa: E402
from quadpend_control.runner.launcher import GraphRun  # noqa: E402
from quadpend_sim.errors import ConfigError  # noqa: E402
from quadpend_sim.settings import config  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]


class StateListener(BackgroundNode):
    """Collects every `state` message of a run in this process."""

    def __init__(self) -> None:
        from quadpend_msgs.msg import VehicleState
        from quadpend_sim.ros.adapters import msg_to_state
        from quadpend_sim.ros.qos import STREAM_QOS

        self.states: dict[int, np.ndarray] = {}
        super().__init__("graph_test_listener")
        self.node.create_subscription(
            VehicleState, "state", lambda m: self.states.__setitem__(m.tick, msg_to_state(m)), STREAM_QOS)


@pytest.mark.parametrize("outer", ["pd", "mpc", "swingfree"])
def test_lockstep_graph_reproduces_the_headless_run(outer, ros_env, tmp_path):
    """Every state of every tick of a 32 s paper run agrees with the in-process run to 1e-9."""
    log = headless.run(headless.build_stack(config.load_config(), outer))
    listener = StateListener()
    try:
        result = subprocess.run(["quadpend", "run", "--outer", outer, "--logs", str(tmp_path / "logs"),
                                 "--wait-subscriber", "state"],
                                env=ros_env, capture_output=True, text=True, timeout=170)
        assert result.returncode == 0, result.stderr + result.stdout
        final = len(log.time_s) - 1
        wait_for(lambda: len(listener.states) == final + 1, 10.0, what=f"{final + 1} state messages")
    finally:
        listener.close()
    sim_log = (tmp_path / "logs" / "sim_node.log").read_text()
    assert "0 missed ticks" in sim_log and "0 rejected commands" in sim_log, sim_log[-800:]
    graph = np.array([listener.states[k] for k in range(final + 1)])
    difference = np.abs(graph - log.state)
    worst = np.unravel_index(np.argmax(difference), difference.shape)
    assert difference.max() <= 1e-9, (
        f"graph and headless differ by {difference.max():.3e} at tick {worst[0]}, state index {worst[1]}")


def _graph_states(ros_env, tmp_path, name: str, *extra: str) -> tuple[dict[int, np.ndarray], Path]:
    """Every `state` of one `quadpend run --outer mpc --record`, from its bag (the recorder loses nothing; an
    in-process listener can miss messages under load), and the bag. The run must have been lockstep throughout:
    no tick flown on a held command (a missed tick) and no controller restarted, which a comparison with the
    headless run would otherwise report only as a difference."""
    from quadpend_sim.bag.reader import read_run

    bag = tmp_path / f"{name}_bag"
    result = subprocess.run(["quadpend", "run", "--outer", "mpc", "--logs", str(tmp_path / name),
                             "--record", str(bag), *extra],
                            env=ros_env, capture_output=True, text=True, timeout=170)
    assert result.returncode == 0, result.stderr + result.stdout
    logs = {path.name: path.read_text() for path in (tmp_path / name).glob("*.log")}
    summaries = [line for text in logs.values() for line in text.splitlines() if "run complete" in line]
    assert len(summaries) == 1 and "0 missed ticks" in summaries[0], summaries
    restarted = {log: [line for line in text.splitlines() if "controller restarted" in line]
                 for log, text in logs.items()}
    assert not any(restarted.values()), restarted
    states = read_run(bag).state
    return dict(zip(states.tick.tolist(), states.state, strict=True)), bag


def test_the_composed_graph_agrees_bit_for_bit_with_the_separate_processes(ros_env, tmp_path):
    """`quadpend run --composed` (every node in one process, the recorder too) and `--composed control` (sim_node
    and pd_attitude_node in one, the others in theirs) fly the very same run as the default one process per node,
    == headless to 1e-9, and their recorder loses nothing."""
    from quadpend_sim.bag.reader import check_bag

    log = headless.run(headless.build_stack(config.load_config(), "mpc"))
    separate, separate_bag = _graph_states(ros_env, tmp_path, "separate")
    composed, bag = _graph_states(ros_env, tmp_path, "composed", "--composed")
    control, control_bag = _graph_states(ros_env, tmp_path, "control", "--composed", "control")
    assert sorted(composed) == sorted(control) == sorted(separate) == list(range(3201))
    a = np.array([separate[k] for k in range(3201)])
    b = np.array([composed[k] for k in range(3201)])
    c = np.array([control[k] for k in range(3201)])
    assert np.array_equal(a, b), f"composed and separate differ by {np.abs(a - b).max():.3e}"
    assert np.array_equal(a, c), f"the composed control path and separate differ by {np.abs(a - c).max():.3e}"
    assert sorted(p.name for p in (tmp_path / "control").glob("*.log")) == [
        "graph_container.log", "mpc_node.log", "recorder_node.log", "trajectory_node.log"]
    assert np.abs(b - log.state).max() <= 1e-9, f"composed and headless differ by {np.abs(b - log.state).max():.3e}"
    logs = sorted(p.name for p in (tmp_path / "composed").glob("*.log"))
    assert logs == ["graph_container.log"], logs  # one process
    text = (tmp_path / "composed" / "graph_container.log").read_text()
    assert "run complete" in text and "0 missed ticks" in text, text[-800:]
    # every stream topic of every tick, the last tick's command too (sim_node ends on that tick's state, which the
    # inner loop beside it in the composed control process still answers)
    for recorded in (bag, separate_bag, control_bag):
        counts = {t.name.lstrip("/"): t.count for t in check_bag(recorded).topics}
        for topic in ("state", "measurement", "reference", "reference_horizon", "attitude_setpoint",
                      "control_inputs"):
            assert counts[topic] == 3201, (recorded.name, topic, counts[topic])


@pytest.mark.parametrize("outer", ["mpc", "swingfree"])
def test_a_composed_plan_is_one_process_building_the_separate_plans_nodes_with_their_arguments(outer, tmp_path):
    """`--composed` changes where the nodes run, not what they are: same nodes, order, arguments and ROS
    arguments (the generic outer_loop_node gets its loop's name), same resolved parameters."""
    import json

    from quadpend_control.runner.graph import plan_run

    layers = config.load_config()
    separate = plan_run(outer, layers, run_dir=tmp_path / "separate", record_dir=tmp_path / "bag1")
    composed = plan_run(outer, layers, run_dir=tmp_path / "composed", record_dir=tmp_path / "bag2", composed=True)
    assert [p.name for p in composed.processes] == ["graph_container"]
    assert composed.sim_process.name == "graph_container" and separate.sim_process.name == "sim_node"
    entries = json.loads((tmp_path / "composed" / "composed.json").read_text())
    assert [e["name"] for e in entries] == [p.name for p in separate.processes]
    modules = [e["component"].split(":")[0].rsplit(".", 1)[-1] for e in entries]
    assert modules == [p.node.executable for p in separate.processes]
    for entry, process in zip(entries, separate.processes, strict=True):
        expected = [a.replace(str(tmp_path / "separate"), "RUN").replace(str(tmp_path / "bag1"), "BAG")
                    for a in process.ros_arguments]
        got = [a.replace(str(tmp_path / "composed"), "RUN").replace(str(tmp_path / "bag2"), "BAG")
               for a in entry["ros_arguments"]]
        assert got == expected, entry["name"]
        assert entry["arguments"] == list(process.arguments), entry["name"]
    assert composed.resolved == separate.resolved


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_control_path_plan_composes_the_plant_and_the_inner_loop_and_starts_them_last(mode, tmp_path):
    """`--composed control`: the recorder, trajectory_node and the outer loop keep their processes, arguments and
    order; the container after them holds sim_node's and pd_attitude_node's entries of the separate plan (one
    executor: both are the control path); the same resolved parameters."""
    import json

    from quadpend_control.runner.graph import plan_run

    layers = config.load_config()
    separate = plan_run("mpc", layers, mode=mode, run_dir=tmp_path / "separate", record_dir=tmp_path / "bag1")
    control = plan_run("mpc", layers, mode=mode, run_dir=tmp_path / "control", record_dir=tmp_path / "bag2",
                       composed="control")
    assert [p.name for p in control.processes] == ["recorder_node", "trajectory_node", "mpc_node", "graph_container"]
    assert control.sim_process.name == "graph_container" and control.composed
    for kept in control.processes[:3]:
        before = separate.process(kept.name)
        assert [a.replace(str(tmp_path / "control"), "RUN").replace(str(tmp_path / "bag2"), "BAG")
                for a in kept.ros_arguments] == [
                    a.replace(str(tmp_path / "separate"), "RUN").replace(str(tmp_path / "bag1"), "BAG")
                    for a in before.ros_arguments]
    entries = json.loads((tmp_path / "control" / "composed.json").read_text())
    assert [e["name"] for e in entries] == ["pd_attitude_node", "sim_node"]
    assert not any(e["control_path"] for e in entries)
    for entry in entries:
        expected = [a.replace(str(tmp_path / "separate"), "RUN") for a in separate.process(entry["name"]).ros_arguments]
        assert [a.replace(str(tmp_path / "control"), "RUN") for a in entry["ros_arguments"]] == expected
    assert control.resolved == separate.resolved
    with pytest.raises(ConfigError, match="composed must be one of 'all', 'control', got 'most'"):
        plan_run("mpc", layers, run_dir=tmp_path / "bad", composed="most")


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_composed_realtime_plan_gives_the_control_path_its_own_executor_thread(mode, tmp_path):
    """Realtime: sim_node and pd_attitude_node spin apart from the trajectory and the outer loop (their answer to
    a state must not queue behind the MPC's callbacks of it); lockstep keeps one executor."""
    import json

    from quadpend_control.runner.graph import plan_run

    plan_run("mpc", config.load_config(), mode=mode, run_dir=tmp_path, record_dir=tmp_path / "bag", composed=True)
    entries = json.loads((tmp_path / "composed.json").read_text())
    control_path = [entry["name"] for entry in entries if entry["control_path"]]
    assert control_path == ([] if mode == "lockstep" else ["pd_attitude_node", "sim_node"])


def test_the_container_spins_the_entries_marked_control_path_on_their_own_executor(monkeypatch, tmp_path):
    """graph_container hands run_nodes the names that composed.json marks ``control_path``, in order."""
    import json

    from quadpend_control.nodes import graph_container
    from quadpend_sim.ros import node_support

    composition = tmp_path / "composed.json"
    composition.write_text(json.dumps([
        {"name": name, "component": "quadpend_sim.nodes.sim_node:SimNode", "ros_arguments": [],
         "control_path": name != "trajectory_node"} for name in ("trajectory_node", "pd_attitude_node", "sim_node")]))
    calls = []
    monkeypatch.setattr(node_support, "run_nodes", lambda factories, args, control_path: calls.append(
        ([name for name, _ in factories], control_path)) or 0)
    assert graph_container.main([str(composition)]) == 0
    assert calls == [(["trajectory_node", "pd_attitude_node", "sim_node"], ["pd_attitude_node", "sim_node"])]


def test_the_container_refuses_an_unreadable_composition_in_one_line(ros_env, tmp_path):
    bad = tmp_path / "composed.json"
    bad.write_text('[{"name": "sim_node"}]')
    for path in (tmp_path / "missing.json", bad):
        result = subprocess.run(["graph_container", str(path)], env=ros_env, capture_output=True, text=True,
                                timeout=60)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1, result.stderr
        assert lines[0].startswith(f"graph_container: cannot read {path}: "), lines


def test_swapping_the_outer_loop_changes_only_the_outer_node(tmp_path):
    """`--outer pd` and `--outer mpc` start the same nodes with the same parameters but for the outer one."""
    layers = config.load_config()
    mpc = GraphRun("mpc", layers, run_dir=tmp_path / "mpc")
    pd = GraphRun("pd", layers, run_dir=tmp_path / "pd")
    assert set(mpc.resolved) ^ set(pd.resolved) == {"mpc_node", "pd_position_node"}
    for node in set(mpc.resolved) & set(pd.resolved):
        assert mpc.resolved[node] == pd.resolved[node], node


def test_a_bad_configuration_stops_before_any_node_starts(ros_env, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    vehicle:\n      max_thrust_n: 10.0\n")
    result = subprocess.run(["quadpend", "run", "--config", str(bad), "--logs", str(tmp_path / "logs")],
                            env=ros_env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        f"quadpend run: {bad}:4: /**: cannot hover: limit 10 N < required 15.696 N (vehicle.max_thrust_n)"]
    assert not (tmp_path / "logs").exists()


def test_launch_file_exists_for_full_installs():
    launch_ros = pytest.importorskip("launch_ros")  # only on a full ROS 2 install
    assert launch_ros
    path = REPO_ROOT / "src" / "quadpend_control" / "launch" / "paper.launch.py"
    assert path.is_file()


def test_a_recorded_lockstep_run_loses_nothing_and_analyses_like_headless(ros_env, tmp_path):
    """32 s MPC-PD run with --record: per-topic bag counts equal what the nodes published, and the
    metrics read back from the bag equal the headless run's."""
    from quadpend_sim.bag.reader import check_bag, read_run

    bag = tmp_path / "bag"
    result = subprocess.run(["quadpend", "run", "--outer", "mpc", "--record", str(bag),
                             "--logs", str(tmp_path / "logs")],
                            env=ros_env, capture_output=True, text=True, timeout=170)
    assert result.returncode == 0, result.stderr + result.stdout
    report = check_bag(bag)
    assert report.closed_cleanly
    counts = {t.name.lstrip("/"): t.count for t in report.topics}
    ticks = 3201  # states of ticks 0..3200; every node answers each of them
    for topic in ("state", "measurement", "reference", "reference_horizon", "attitude_setpoint", "control_inputs",
                  "clock"):
        assert counts[topic] == ticks, (topic, counts[topic])
    assert counts["mpc/diagnostics"] == 321  # a solve every 10 ticks, 0..3200
    assert counts["planned_path"] == 1
    data = read_run(bag)
    # the solver's outcome reaches the bag: every solve of the paper run solved (status value 1), OSQP on the 13 of
    # the climb (ADMM iterations), the closed form on the others (none)
    assert data.mpc.status_code.tolist() == [1] * 321
    assert (data.mpc.iterations[:13] > 0).all() and (data.mpc.iterations[13:] == 0).all()
    log = headless.run(headless.build_stack(config.load_config(), "mpc"))
    assert np.abs(data.state.state - log.state).max() <= 1e-9
    _assert_stamps_are_ticks(bag, data, ticks)


def test_header_stamp_is_tick_times_tick_s_and_equals_clock_on_a_recorded_run(ros_env, tmp_path):
    """header.stamp == tick * tick_s == the /clock of that tick, on every topic of a short recorded run."""
    from quadpend_sim.bag.reader import read_run

    bag = tmp_path / "bag"
    command = ["quadpend", "run", "--outer", "pd", "--record", str(bag), "--set", "duration_s=2.0",
               "--logs", str(tmp_path / "logs")]
    result = subprocess.run(command, env=ros_env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr + result.stdout
    _assert_stamps_are_ticks(bag, read_run(bag), 201)


def _assert_stamps_are_ticks(bag, data, ticks: int) -> None:
    """Every message of tick k is stamped k * tick_s, and /clock publishes exactly those times."""
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock

    from quadpend_msgs.msg import VehicleState
    from quadpend_sim.bag.reader import read_raw

    tick_ns = 10_000_000  # tick_s of config/paper.yaml
    expected = np.arange(ticks) * tick_ns
    for name, series in (("state", data.state), ("reference", data.reference), ("setpoint", data.setpoint),
                         ("control_inputs", data.inputs)):
        assert series.tick.tolist() == list(range(ticks)), name
        stamps_ns = np.rint(series.stamp_s * 1e9).astype(np.int64)
        assert np.array_equal(stamps_ns, series.tick * tick_ns), (name, stamps_ns[:3], series.tick[:3])
    raw = read_raw(bag, ["/measurement", "/clock"])
    measured, clock = [], []
    for _, topic, payload in raw.messages:
        if topic == "/measurement":
            msg = deserialize_message(payload, VehicleState)
            stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            assert stamp_ns == msg.tick * tick_ns, msg.tick
            measured.append(msg.tick)
        else:
            stamp = deserialize_message(payload, Clock).clock
            clock.append(stamp.sec * 1_000_000_000 + stamp.nanosec)
    assert measured == list(range(ticks))
    assert np.array_equal(np.array(clock), expected), "/clock must step through tick * tick_s, once each"


def test_a_120_s_recorded_run_loses_nothing(ros_env, tmp_path):
    """Longer than any history the writers keep: the start gate, not a history depth, makes the bag whole."""
    from quadpend_sim.bag.reader import check_bag

    bag = tmp_path / "bag"
    result = subprocess.run(["quadpend", "run", "--outer", "pd", "--set", "duration_s=120.0", "--record", str(bag),
                             "--logs", str(tmp_path / "logs")], env=ros_env, capture_output=True, text=True,
                            timeout=170)
    assert result.returncode == 0, result.stderr + result.stdout
    report = check_bag(bag)
    assert report.closed_cleanly
    counts = {t.name.lstrip("/"): t.count for t in report.topics}
    for topic in ("state", "measurement", "reference", "reference_horizon", "attitude_setpoint", "control_inputs",
                  "clock"):
        assert counts[topic] == 12001, (topic, counts[topic])


def test_replaying_recorded_measurements_into_a_fresh_mpc_node_reproduces_its_setpoints(ros_env, tmp_path):
    """Open-loop re-evaluation: a new mpc_node fed the bag's measurement and reference_horizon computes
    exactly the setpoints the recorded run applied."""
    from rosutil import running

    from quadpend_msgs.msg import AttitudeSetpoint
    from quadpend_sim.bag.reader import read_run
    from quadpend_sim.bag.replay import replay
    from quadpend_sim.ros.qos import STREAM_QOS

    bag = tmp_path / "bag"
    result = subprocess.run(["quadpend", "run", "--outer", "mpc", "--record", str(bag), "--set", "duration_s=3.0",
                             "--logs", str(tmp_path / "logs")], env=ros_env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr + result.stdout
    recorded = read_run(bag).setpoint

    received: dict[int, tuple] = {}
    listener = BackgroundNode("replay_listener")
    try:
        listener.node.create_subscription(AttitudeSetpoint, "attitude_setpoint", lambda m: received.__setitem__(
            m.tick, (m.thrust_n, m.roll_rad, m.pitch_rad)), STREAM_QOS)
        mpc = REPO_ROOT / "ros2_ws" / "install" / "quadpend_control" / "lib" / "quadpend_control" / "mpc_node"
        with running([str(mpc), "--ros-args", "-p", "use_sim_time:=true"], ros_env):
            counts = replay(bag, rate=2.0, topics=["measurement", "reference_horizon"], wait_for_subscribers=1,
                            wait_timeout_s=30.0, context=listener.context)
            assert counts["/measurement"] == 301
            wait_for(lambda: len(received) == 301, 20.0, what="301 setpoints from the fresh mpc_node")
    finally:
        listener.close()
    replayed = np.array([received[int(k)] for k in recorded.tick])
    original = np.column_stack([recorded.thrust_n, recorded.roll_rad, recorded.pitch_rad])
    assert np.abs(replayed - original).max() <= 1e-12


def _processes_mentioning(text: str) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if text in cmdline:
                pids.append(int(entry.name))
    return pids


def test_nodes_do_not_outlive_a_killed_launcher(ros_env, tmp_path):
    """SIGKILL of `quadpend run` itself: every node it started ends too (parent-death signal)."""
    import os
    import signal

    logs = tmp_path / "logs"
    launcher = subprocess.Popen(["quadpend", "run", "--outer", "pd", "--mode", "realtime", "--logs", str(logs)],
                                env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        params = str(logs / "params.yaml")
        wait_for(lambda: len(_processes_mentioning(params)) == 4, 30.0, what="the four node processes")
        wait_for(lambda: "realtime simulation" in (logs / "sim_node.log").read_text(), 30.0, what="sim_node up")
        os.kill(launcher.pid, signal.SIGKILL)
        launcher.wait(timeout=10)

        def survivors() -> str:  # which nodes, in which state, and what their logs say
            lines = []
            for pid in _processes_mentioning(params):
                with contextlib.suppress(OSError):  # it may end meanwhile
                    state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
                    # argv: the interpreter, then the node's script (named like its log)
                    names = [Path(arg).name for arg in Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")]
                    name = next((n for n in names if (logs / f"{n}.log").exists()), " ".join(names[:2]))
                    log = logs / f"{name}.log"
                    lines.append(f"{name} (pid {pid}, state {state}): "
                                 f"{log.read_text()[-500:] if log.exists() else 'no log'!r}")
            return "the orphaned nodes to exit; still running: " + "; ".join(lines)

        wait_for(lambda: not _processes_mentioning(params), 20.0, what=survivors)
    finally:
        for pid in _processes_mentioning(str(logs / "params.yaml")):
            os.kill(pid, signal.SIGKILL)
        if launcher.poll() is None:
            launcher.kill()


def test_sim_node_flies_the_plant_only_thrust_coefficient_like_headless(ros_env, tmp_path):
    """A lockstep run whose plant's rotors are 10 % weaker (plant_overrides.thrust_coefficient_scale): every
    recorded state and applied input (the rotors' U, 0.9 x the command's thrust) equals headless to 1e-9."""
    from quadpend_sim.bag.reader import read_run
    from quadpend_sim.physics.rotors import RotorAllocator

    overrides = ["sim_node.plant_overrides.thrust_coefficient_scale=0.9", "duration_s=2.0"]
    log = headless.run(headless.build_stack(config.load_config(overrides=overrides), "mpc"))
    states, bag = _graph_states(ros_env, tmp_path, "weaker", *[a for o in overrides for a in ("--set", o)])
    recorded = read_run(bag)
    assert sorted(states) == list(range(len(log.time_s)))
    np.testing.assert_allclose(recorded.state.state, log.state, rtol=0, atol=1e-9)
    np.testing.assert_allclose(recorded.state.applied_inputs, log.applied_inputs, rtol=0, atol=1e-9)
    assert recorded.inputs.tick.tolist() == list(range(len(log.time_s)))
    # the applied inputs of tick k + 1 are the weaker rotors' allocation of the command of tick k; the climb
    # pins the thrust near the weaker rotors' limit, 0.9 x the nominal 20 N
    rotors = RotorAllocator(headless.build_stack(config.load_config(), "mpc").sim.vehicle, 0.9)
    expected = np.array([rotors.allocate(u).applied_inputs for u in recorded.inputs.inputs[:-1]])
    np.testing.assert_allclose(recorded.state.applied_inputs[1:], expected, rtol=1e-12, atol=1e-12)
    assert 17.9 < recorded.state.applied_inputs[:, 0].max() <= 18.0 + 1e-12


def test_graph_and_headless_agree_on_a_run_where_the_guards_trip(ros_env, tmp_path):
    """The Kalman consistency guard re-initialises the filter twice and the swing limit then ends the run
    (exit 3): the headless runner applies the same guards, so it resets at the same solves, diverges at the
    same tick with the same message, and every recorded state agrees to 1e-9."""
    from quadpend_sim.bag.reader import read_run

    overrides = ["mpc_node.kalman_nis_limit=3.0", "mpc_node.kalman_nis_solves=2",
                 "sim_node.divergence.max_pendulum_angle_rad=0.2"]
    log = headless.run(headless.build_stack(config.load_config(overrides=overrides), "mpc"))
    assert log.estimator_resets == 2 and (log.diverged or "").startswith("diverged: theta2"), log.diverged
    bag, logs = tmp_path / "bag", tmp_path / "logs"
    command = ["quadpend", "run", "--outer", "mpc", "--record", str(bag), "--logs", str(logs)]
    result = subprocess.run(command + [arg for o in overrides for arg in ("--set", o)], env=ros_env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 3, result.stderr + result.stdout
    assert log.diverged in result.stderr, result.stderr
    assert "re-initialised from the measurement (2 resets)" in (logs / "mpc_node.log").read_text()
    recorded = read_run(bag).state
    # sim_node stops without publishing the diverged state; the headless log ends with it
    assert recorded.tick.tolist() == list(range(len(log.time_s) - 1))
    difference = np.abs(recorded.state - log.state[:-1])
    assert difference.max() <= 1e-9, f"graph and headless differ by {difference.max():.3e}"


@pytest.mark.parametrize("ending", ["complete", "diverged"])
def test_a_run_without_logs_removes_its_temporary_directory_unless_it_failed(ros_env, tmp_path, ending):
    """`quadpend run` without --logs writes its parameters and node logs to a temporary directory: removed once the
    run ends cleanly (its first line says so), kept where that line said when the run failed (here sim_node's
    divergence, exit 3)."""
    temporary = tmp_path / "tmp"
    temporary.mkdir()
    overrides = ["duration_s=1.0"] + (["sim_node.divergence.max_position_error_m=0.001"] if ending == "diverged"
                                      else [])
    command = ["quadpend", "run", "--outer", "pd"] + [arg for o in overrides for arg in ("--set", o)]
    result = subprocess.run(command, env={**ros_env, "TMPDIR": str(temporary)}, capture_output=True, text=True,
                            timeout=120)
    (run_dir,) = re.findall(r"\(logs: (\S+), removed when the run ends cleanly; --logs DIR keeps them\)",
                            result.stdout)
    assert Path(run_dir).parent == temporary, result.stdout
    if ending == "complete":
        assert result.returncode == 0, result.stderr + result.stdout
        assert not list(temporary.iterdir())
    else:
        assert result.returncode == 3, result.stderr + result.stdout
        assert (Path(run_dir) / "sim_node.log").is_file()
