"""The ``quadpend`` command line: sub-parser dispatch, per-command help and lazy imports."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from quadpend_control import cli


def test_every_registered_command_resolves_to_a_command_function():
    for name in cli.COMMANDS:
        command = cli.load_command(name)
        assert callable(command) and command.__name__.endswith("_command"), name


def test_top_level_help_lists_every_command_without_importing_numpy_or_rclpy():
    # a fresh interpreter, so that modules imported by other tests do not count
    probe = ("import sys; from quadpend_control import cli\n"
             "try:\n    cli.main(['--help'])\nexcept SystemExit as stop:\n    assert stop.code == 0\n"
             "print([m for m in ('numpy', 'rclpy', 'scipy', 'osqp', 'yaml') if m in sys.modules])")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    *help_lines, imported = done.stdout.strip().splitlines()
    assert imported == "[]"
    for name in cli.COMMANDS:
        assert any(line.split()[:1] == [name] for line in help_lines), name


def test_command_help_comes_from_the_command_parser(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["run", "--help"])
    assert stop.value.code == 0
    assert "--outer" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["bag", "check", "--help"])
    assert "--strict" in capsys.readouterr().out


def test_unknown_command_and_missing_subcommand_are_usage_errors(capsys):
    for argv in (["nope"], [], ["bag"], ["bag", "nope"]):
        with pytest.raises(SystemExit) as stop:
            cli.main(argv)
        assert stop.value.code == 2, argv
        assert "error:" in capsys.readouterr().err


def test_options_reach_the_command_in_order(capsys):
    assert cli.main(["headless", "--outer", "pd", "--json", "--set", "duration_s=0.5"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["outer"] == "pd"
    assert cli.main(["headless", "--set", "duration_s=-1"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("quadpend headless: ") and "duration_s" in err and len(err.splitlines()) == 1


def test_bag_check_error_is_one_line(tmp_path, capsys):
    assert cli.main(["bag", "check", str(tmp_path / "missing")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("quadpend bag check: ")


def test_a_reader_that_goes_away_ends_the_command_quietly():
    """`quadpend config schema | head -1`: the closed pipe ends the command with 128 + SIGPIPE, no traceback."""
    import os
    import signal

    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader has gone before the first write
    try:
        result = subprocess.run(["quadpend", "config", "schema"], stdout=write_end, stderr=subprocess.PIPE,
                                text=True, timeout=60)
    finally:
        os.close(write_end)
    assert result.returncode == 128 + signal.SIGPIPE
    assert result.stderr == ""


def test_ctrl_c_of_a_headless_run_ends_it_in_one_line():
    """SIGINT to a long headless MPC-PD run (whether it lands in an OSQP solve or not): exit 130 and one line,
    no traceback."""
    import os
    import signal
    import time

    proc = subprocess.Popen(["quadpend", "headless", "--set", "duration_s=3000.0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        time.sleep(4.0)  # past the imports; the run itself takes over 10 s
        assert proc.poll() is None, proc.communicate()
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, (proc.returncode, err)
    lines = [line for line in err.splitlines() if line != "Solver interrupted"]
    assert lines == ["quadpend headless: interrupted"], err


def test_the_launcher_names_a_node_that_exits_uncleanly_at_the_run_s_end(tmp_path):
    """A node stopped at the run's end with a status other than 0 (a traceback on shutdown, a SIGKILL after
    the grace period) is named in one line with its status and last log line; sim_node's status is the run's."""
    from types import SimpleNamespace

    from quadpend_control.runner.launcher import GraphRun, NodeProcess

    def node(name: str, code: int, last_line: str) -> NodeProcess:
        log = tmp_path / f"{name}.log"
        log.write_text(f"started\n{last_line}\n")
        return NodeProcess(name, SimpleNamespace(returncode=code), log, None)

    nodes = [node("trajectory_node", 0, "done"), node("foxglove_bridge_node", 1, "TypeError: close()"),
             node("recorder_node", -9, "draining"), node("sim_node", 130, "stopped by a signal before the end")]
    lines: list[str] = []
    GraphRun._report_unclean_exits(SimpleNamespace(echo=lines.append, sim_executable="sim_node"), nodes)
    assert lines == ["quadpend run: foxglove_bridge_node exited with status 1 when the run was stopped: "
                     "TypeError: close()",
                     "quadpend run: recorder_node exited with status -9 when the run was stopped: draining"]
    # composed: the container holds sim_node, and its 130 after a Ctrl-C is the run's status, not a line; a
    # container SIGKILLed after the grace period (the recorder in it, its bag unclosed) is named
    lines.clear()
    composed = SimpleNamespace(echo=lines.append, sim_executable="graph_container")
    GraphRun._report_unclean_exits(composed, [node("graph_container", 130, "recorder_node closed the bag"),
                                              node("foxglove_bridge_node", 1, "TypeError: close()")])
    assert lines == ["quadpend run: foxglove_bridge_node exited with status 1 when the run was stopped: "
                     "TypeError: close()"]
    lines.clear()
    GraphRun._report_unclean_exits(composed, [node("graph_container", -9, "draining")])
    assert lines == ["quadpend run: graph_container exited with status -9 when the run was stopped: draining"]


@pytest.mark.parametrize("stuck_in", ["a sleep", "exit-time code"])
def test_the_launcher_asks_a_node_that_does_not_stop_where_it_hangs_before_it_kills_it(tmp_path, stuck_in):
    """A node that ignored its SIGINT for the grace period gets STACK_DUMP_SIGNAL first: its threads' stacks
    (faulthandler, from inside a sleep in native code) land in its log, and the run's one line for it keeps its
    last output from before the dump and says where the stacks are. Stuck in exit-time native code (after Python's
    finalisation, an atexit handler of the C library), the request for its stacks does not end it (SIGUSR1's
    default action would): the SIGKILL does."""
    from types import SimpleNamespace

    from quadpend_control.runner.launcher import GraphRun, NodeProcess

    stuck = ("def stuck_in_teardown():\n"
             "    print('ready', flush=True)\n"
             "    time.sleep(600)\n"
             "stuck_in_teardown()\n") if stuck_in == "a sleep" else (
             "import ctypes\n"
             "libc = ctypes.CDLL(None)\n"
             # pause() until a signal ends the process, from the C library's exit handlers
             "libc.__cxa_atexit(ctypes.cast(libc.pause, ctypes.c_void_p), None, None)\n"
             "print('ready', flush=True)\n")
    script = ("import signal, time\n"
              "from quadpend_sim.runtime import dump_stacks_on_signal\n"
              "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
              "dump_stacks_on_signal()\n" + stuck)
    log_path = tmp_path / "stuck_node.log"
    with log_path.open("w") as log:
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while "ready" not in log_path.read_text() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.5)  # past the end of the script, into the C library's exit handlers
        assert proc.poll() is None, log_path.read_text()
        node = NodeProcess("stuck_node", proc, log_path)
        lines: list[str] = []
        launcher = SimpleNamespace(echo=lines.append, sim_executable="sim_node")
        GraphRun._kill_straggler(launcher, node)
        GraphRun._report_unclean_exits(launcher, [node])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -9
    text = log_path.read_text()
    if stuck_in == "a sleep":  # (after finalisation no Python frame is left to show)
        assert "most recent call first" in text and "stuck_in_teardown" in text, text
    assert lines == ["quadpend run: stuck_node exited with status -9 when the run was stopped: ready (it did not "
                     f"stop within its grace period; its threads' stacks at the kill are in {log_path})"]


def test_a_clean_run_s_temporary_directory_goes_and_one_with_a_reported_exit_stays(tmp_path):
    """GraphRun.remove_run_dir_if_clean: only a run that ended with 0 or 130 and whose nodes all stopped as expected
    loses its run directory; a line that named a node's log (a straggler's stacks) keeps it, as a failure does."""
    from types import SimpleNamespace

    from quadpend_control.runner.launcher import GraphRun, NodeProcess, RunResult

    def outcome(code: int, node_status: int) -> bool:
        run_dir = tmp_path / f"run-{code}-{node_status}"
        run_dir.mkdir()
        graph = SimpleNamespace(echo=lambda line: None, sim_executable="sim_node", remove_clean_run_dir=True,
                                unclean_exits=False, run_dir=run_dir)
        log = run_dir / "pd_attitude_node.log"
        log.write_text("last line\n")
        node = NodeProcess("pd_attitude_node", SimpleNamespace(returncode=node_status), log)
        GraphRun._report_unclean_exits(graph, [node])
        result = GraphRun.remove_run_dir_if_clean(graph, RunResult(code, "", run_dir, None))
        assert result.run_dir == (run_dir if run_dir.exists() else None)  # the result never names a removed directory
        return run_dir.exists()

    assert outcome(0, 0) is False and outcome(130, 0) is False
    assert outcome(0, -9) is True  # the run completed, but a node was killed at its end
    assert outcome(1, 0) is True and outcome(3, 0) is True


@pytest.mark.parametrize("argv, message", [
    (["--timeout", "0"], "--timeout must be a finite number of seconds > 0, got 0.0"),
    (["--timeout", "-1"], "--timeout must be a finite number of seconds > 0, got -1.0"),
    (["--timeout", "nan"], "--timeout must be a finite number of seconds > 0, got nan"),
    (["--logs", "/proc/quadpend-logs"], "/proc/quadpend-logs: cannot create the directory: No such file or directory"),
    (["--wait-subscriber", ""], "--wait-subscriber '': not a ROS topic name (letters, digits, _ and /, not starting "
     "with a digit)"),
    (["--wait-subscriber", "state/"], "--wait-subscriber 'state/': not a ROS topic name (letters, digits, _ and /, "
     "not starting with a digit)"),
])
def test_quadpend_run_refuses_a_bad_timeout_or_logs_directory_before_any_node_starts(argv, message, capsys):
    from quadpend_control.cli import run_command

    assert run_command(["--outer", "pd", *argv]) == 1
    assert capsys.readouterr().err == f"quadpend run: {message}\n"


def test_results_refuses_an_output_it_cannot_write_before_any_run(tmp_path, capsys):
    from quadpend_control.demo import results_command

    (tmp_path / "afile").write_text("")
    assert results_command(["--out", str(tmp_path)]) == 1
    assert capsys.readouterr().err.strip() == (f"quadpend results: --out {tmp_path}: is a directory; name the "
                                               "markdown file to write")
    assert results_command(["--out", str(tmp_path / "afile" / "results.md")]) == 1
    assert capsys.readouterr().err.strip() == (f"quadpend results: {tmp_path / 'afile'}: cannot create the "
                                               f"directory: {tmp_path / 'afile'} is not a directory")
