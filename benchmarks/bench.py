"""`quadpend bench`: MPC solve and its peers, headless runner, lockstep graph, recorder, realtime jitter.

Reports medians and p99 over repeated runs, and ratios measured in the same run. ``--json FILE`` writes the
raw numbers; ``--compare OLD.json`` prints new/old ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quadpend_control.runner import headless
from quadpend_sim.errors import QuadpendError
from quadpend_sim.settings import config


def _stats(samples) -> dict:
    values = np.asarray(samples, dtype=float)
    return {"median": float(np.median(values)), "p99": float(np.percentile(values, 99)),
            "min": float(values.min()), "max": float(values.max()), "n": int(values.size)}


@dataclass(frozen=True)
class BenchContext:
    """What every benchmark function gets: the repeat count, a scratch directory removed afterwards, and the
    ``--set`` changes that every benchmark's configuration takes over config/paper.yaml."""

    repeats: int
    tmp: Path
    overrides: tuple[str, ...] = ()

    def layers(self, *extra: str) -> config.Layers:
        """config/paper.yaml with ``--set``, then ``extra`` (a benchmark's own arm)."""
        return config.load_config((), (*self.overrides, *extra))

    def set_arguments(self) -> list[str]:
        """``--set K=V`` of every override, for a ``quadpend`` command a benchmark starts."""
        return [part for override in self.overrides for part in ("--set", override)]


#: the MPC-PD run's peer configuration: OSQP solves every QP (no closed form where no bound is active)
OSQP_EVERY_SOLVE = ("mpc_node.osqp.try_unconstrained_first=false",)


def bench_headless(ctx: BenchContext) -> dict:
    """In-process headless 32 s paper runs, tick 0 to the end (``RunLog.wall_time_s``), the process CPU time
    of the MPC-PD run (less sensitive to other jobs than the wall time), and the per-tick parts. The runs
    alternate within each repeat, so a slow phase of the machine weighs on every configuration alike. The peers of
    the default (the closed form where no bound is active, else OSQP condensed to eps 1e-8: docs/control.md) are
    the MPC-PD run with OSQP on every solve, ``headless_mpc_osqp_every_solve_rk4_s`` condensed to 1e-8 and
    ``headless_mpc_sparse_qp_rk4_s`` sparse to 1e-5 (docs/control.md, "Why condensed")."""
    sparse_qp = (*OSQP_EVERY_SOLVE, "mpc_node.osqp.formulation=sparse", "mpc_node.osqp.eps_abs=1e-5",
                 "mpc_node.osqp.eps_rel=1e-5")
    runs = (("headless_mpc_rk4_s", "mpc", ()),
            ("headless_mpc_osqp_every_solve_rk4_s", "mpc", OSQP_EVERY_SOLVE),
            ("headless_mpc_sparse_qp_rk4_s", "mpc", sparse_qp),
            ("headless_mpc_euler_s", "mpc", ("sim_node.plant.integrator=euler",)),
            ("headless_pd_rk4_s", "pd", ()))
    layers = {name: ctx.layers(*overrides) for name, _, overrides in runs}
    for name, outer, _ in runs:
        headless.run(headless.build_stack(layers[name], outer))  # loads the compiled plant; not counted
    times: dict[str, list[float]] = {name: [] for name, _, _ in runs}
    cpu: list[float] = []
    for _ in range(ctx.repeats):
        for name, outer, _ in runs:
            stack = headless.build_stack(layers[name], outer)
            started = time.process_time()
            log = headless.run(stack)
            if name == "headless_mpc_rk4_s":
                cpu.append(time.process_time() - started)
            times[name].append(log.wall_time_s)
    out = {name: _stats(values) for name, values in times.items()}
    out["headless_mpc_rk4_cpu_s"] = _stats(cpu)
    out.update(_tick_parts(ctx))
    out.update(_run_parts(ctx))
    return out


def _timed_call(function, name: str, spent: dict[str, float]):
    """``function`` that adds its wall time to ``spent[name]``."""
    def call(*args):
        started = time.perf_counter()
        value = function(*args)
        spent[name] = spent.get(name, 0.0) + time.perf_counter() - started
        return value
    return call


def _run_parts(ctx: BenchContext) -> dict:
    """Where the headless MPC-PD run's time goes: each part's total per run, timed by wrapping its call
    (the wrappers add about 0.1 us per call; the rest of ``headless_mpc_rk4_s`` is the loop and logging)."""
    layers = ctx.layers()
    totals: dict[str, list[float]] = {}
    for _ in range(ctx.repeats):
        stack = headless.build_stack(layers, "mpc")
        spent: dict[str, float] = {}
        parts = {"outer_loop": (stack.outer, "step"), "mpc_qp": (stack.outer.mpc, "solve"),
                 "kalman": (stack.outer.estimator, "step"), "inner_pd": (stack.inner, "step"),
                 "plant_advance": (stack.sim, "advance"), "plant_current": (stack.sim, "current"),
                 "reference_preview": (headless, "run_preview")}
        originals = {name: getattr(owner, attr) for name, (owner, attr) in parts.items()}

        for name, (owner, attr) in parts.items():
            setattr(owner, attr, _timed_call(originals[name], name, spent))
        try:
            log = headless.run(stack)
        finally:
            headless.run_preview = originals["reference_preview"]
        spent["whole_run"] = log.wall_time_s
        for name, value in spent.items():
            totals.setdefault(name, []).append(value)
    return {f"headless_mpc_part_{name}_s": _stats(values) for name, values in totals.items()}


def _per_call_s(function, calls: int = 2000, blocks: int = 15) -> dict:
    """Time per call of ``function()``, one sample per block of ``calls`` calls."""
    samples = []
    for _ in range(blocks):
        started = time.perf_counter()
        for _ in range(calls):
            function()
        samples.append((time.perf_counter() - started) / calls)
    return _stats(samples)


def _tick_parts(ctx: BenchContext) -> dict:
    """Per-tick costs of the paper run's pieces: the compiled plant tick as SimulationCore runs it, and a
    hold tick of the MPC outer loop (the 9 of 10 ticks between solves: the held setpoint with the y hold's
    roll of this tick, and without the y hold the held setpoint object itself)."""
    stack = headless.build_stack(ctx.layers(), "mpc")
    sim = stack.sim
    hover = np.array([sim.vehicle.hover_thrust_n, 0.0, 0.0, 0.0])

    def plant_tick() -> None:
        sim.current()
        sim.advance(hover)

    out = {"sim_tick_s": _per_call_s(plant_tick)}
    view = sim.current()
    rows = np.zeros((stack.horizon.steps + 1, 8))
    accel = np.zeros(2)
    stack.outer.step(0, view.measurement, rows, accel)  # solve tick: the setpoint is held until tick 10
    out["mpc_hold_tick_s"] = _per_call_s(lambda: stack.outer.step(1, view.measurement, rows, accel))
    # the same without the y hold (mpc_node.lateral off): a hold tick then returns the held setpoint object
    planar = headless.build_stack(ctx.layers(), "mpc").outer
    planar.lateral = None
    planar.step(0, view.measurement, rows, accel)
    out["mpc_hold_tick_without_lateral_s"] = _per_call_s(lambda: planar.step(1, view.measurement, rows, accel))
    return out


def bench_sweep_backends(ctx: BenchContext, runs: int = 64, bare_runs: int = 8) -> dict:
    """Throughput of ``quadpend sweep`` on one 64-run sweep: local pool vs local Ray, against bare headless.

    Ideal throughput is cores / (bare headless run time, build + run + metrics, in this process); the local
    pool's efficiency is its runs/s over that (target >= 0.9). Overhead per run is workers x wall / runs
    minus the bare run time; Ray's per-task overhead is also measured with empty tasks (target <= 10 ms).
    """
    import yaml as _yaml

    from quadpend_control.experiments import backends as sweep_backends
    from quadpend_control.experiments import spec as sweep_spec
    from quadpend_control.experiments.worker import run_layers

    workers = os.cpu_count() or 1
    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="quadpend-bench-sweep-") as tmp:
        spec_path = Path(tmp) / "bench.yaml"
        spec_path.write_text(_yaml.safe_dump({"name": "bench", "outer": ["pd", "mpc"], "set": list(ctx.overrides),
                                              "monte_carlo": {
            "samples": runs // 2, "seed": 1, "factors": {"sim_node.plant_overrides.mass2_scale": {
                "distribution": "uniform", "low": 0.8, "high": 1.2}}}}))
        plan = sweep_spec.expand(sweep_spec.load_spec(spec_path, sweep_spec.SweepSpec), spec_path)
        bare = []
        for task in plan.tasks[: bare_runs // 2] + plan.tasks[-(bare_runs // 2):]:  # both outer loops
            started = time.perf_counter()
            run_layers(task.outer, task.layers)
            bare.append(time.perf_counter() - started)
        bare_s = float(np.mean(bare))
        out["sweep_bare_headless_run_s"] = _stats(bare)
        ideal = workers / bare_s
        for name in ("local", "ray"):
            started = time.perf_counter()
            backend = sweep_backends.make_backend(name, workers)
            startup = time.perf_counter() - started
            try:
                started = time.perf_counter()
                done = sum(1 for _ in backend.run(plan.tasks))
                wall = time.perf_counter() - started
                if name == "ray":
                    import ray

                    noop = ray.remote(num_cpus=1)(lambda: None)
                    ray.get([noop.remote() for _ in range(50)])  # warm the workers
                    started = time.perf_counter()
                    ray.get([noop.remote() for _ in range(400)])
                    out["sweep_ray_empty_task_overhead_s"] = (time.perf_counter() - started) * workers / 400
            finally:
                backend.close()
            out[f"sweep_{name}_startup_s"] = startup
            out[f"sweep_{name}_runs_per_s"] = done / wall
            out[f"sweep_{name}_efficiency_vs_ideal"] = done / wall / ideal
            out[f"sweep_{name}_overhead_per_run_s"] = workers * wall / done - bare_s
    out["sweep_ideal_runs_per_s"] = ideal
    out["sweep_load_average_1min"] = os.getloadavg()[0]  # other processes on the cores bound the efficiency
    # the table printer and --compare take a dict per entry
    return {name: value if isinstance(value, dict) else {"value": value} for name, value in out.items()}


def bench_mpc_solves(ctx: BenchContext) -> dict:
    """Solve times of the paper run's MPC: as flown (``mpc_solve_closed_form_first_s``: the closed form where no
    bound is active, else OSQP), and with OSQP on every solve, warm-started (``mpc_solve_warm_s``) and cold."""
    layers = ctx.layers()
    osqp_every_solve = config.apply_overrides(layers, list(OSQP_EVERY_SOLVE))
    arms = {"mpc_solve_closed_form_first_s": layers, "mpc_solve_warm_s": osqp_every_solve,
            "mpc_solve_cold_s": config.apply_overrides(osqp_every_solve, ["mpc_node.osqp.warm_starting=false"])}
    out = {}
    for name, arm_layers in arms.items():
        times: list[float] = []
        for _ in range(ctx.repeats):
            log = headless.run(headless.build_stack(arm_layers, "mpc"))
            times.extend(log.mpc_solve_time_s[np.isfinite(log.mpc_solve_time_s)].tolist())
        out[name] = _stats(times)
    return out


def _captured_qps(layers) -> tuple:
    """The (x0, reference) of every QP of one paper run, and the run's LinearMPC (for the peers)."""
    import runpy

    run_recording_solves = runpy.run_path(str(Path(__file__).with_name("qp_layouts.py")))["run_recording_solves"]
    stack = headless.build_stack(layers, "mpc")
    _, solves = run_recording_solves(stack)
    return stack.outer.mpc, [(x0, reference) for x0, reference, _ in solves]


def bench_mpc_peers(ctx: BenchContext) -> dict:
    """Peers of the OSQP solve on the very QPs of the paper run: unconstrained + clip, dense scipy."""
    repeats = ctx.repeats
    import scipy.linalg
    import scipy.optimize

    from quadpend_control.controllers.mpc import CondensedQP

    mpc, qps = _captured_qps(ctx.layers())
    condensed = CondensedQP.build(mpc.a_d, mpc.b_d, mpc.horizon_steps, mpc.settings.state_weights,
                                  mpc.terminal_weight_matrix, mpc.settings.input_weights)
    hessian = condensed.hessian
    factor = scipy.linalg.cho_factor(hessian)
    n, nu = mpc.horizon_steps, mpc.b_d.shape[1]
    lower, upper = np.tile(mpc.input_lower, n), np.tile(mpc.input_upper, n)
    unconstrained: list[float] = []
    for _ in range(repeats):
        for x0, reference in qps:
            started = time.perf_counter()
            u = -scipy.linalg.cho_solve(factor, condensed.gradient(x0, reference))
            np.clip(u, lower, upper, out=u)
            unconstrained.append(time.perf_counter() - started)
    dense: list[float] = []
    dense_failures = 0
    bounds = list(zip(lower, upper, strict=True))
    for x0, reference in qps:  # one pass: ~100x slower than OSQP
        started = time.perf_counter()
        g = condensed.gradient(x0, reference)
        result = scipy.optimize.minimize(lambda u, g=g: 0.5 * u @ hessian @ u + g @ u, np.zeros(n * nu),
                                         jac=lambda u, g=g: hessian @ u + g, bounds=bounds, method="SLSQP")
        dense.append(time.perf_counter() - started)
        dense_failures += 0 if result.success else 1
    return {"mpc_solve_unconstrained_clip_s": _stats(unconstrained),
            "mpc_solve_dense_scipy_slsqp_s": _stats(dense),
            "mpc_solve_dense_scipy_failures": {"count": dense_failures, "of": len(qps)}}


def _node_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a live process (Linux /proc), None when it is gone."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _listener():
    """Receive wall times of every ``state`` and ``control_inputs`` tick in this process (own context)."""
    from quadpend_msgs.msg import ControlInputs, VehicleState
    from quadpend_sim.ros import adapters as ra
    from quadpend_sim.ros import wire
    from quadpend_sim.ros.background_node import BackgroundNode
    from quadpend_sim.ros.qos import STREAM_QOS

    class TickTimes(BackgroundNode):
        def __init__(self) -> None:
            self.state_s: dict[int, float] = {}
            self.inputs_s: dict[int, float] = {}
            super().__init__("bench_listener")
            clock = time.perf_counter
            # raw, the tick read from the bytes: the observer takes a fifth of the CPU rclpy's conversion would
            # on the cores the graph runs on
            self.node.create_subscription(VehicleState, ra.TOPIC_STATE,
                                          lambda data: self.state_s.setdefault(wire.read_tick(data), clock()),
                                          STREAM_QOS, raw=True)
            self.node.create_subscription(ControlInputs, ra.TOPIC_INPUTS,
                                          lambda data: self.inputs_s.setdefault(wire.read_inputs(data)[0], clock()),
                                          STREAM_QOS, raw=True)

    return TickTimes()


def _graph_run(layers, mode: str | None = None, record_dir: Path | None = None, composed: bool | str = False,
               allow_failure: bool = False, listen: bool = True) -> dict:
    """One MPC-PD graph run with a listener; wall time incl. start, tick-0-to-end time, node CPU seconds
    (``composed``: every node in one process, ``quadpend run --composed``; ``"control"``: sim_node and
    pd_attitude_node in one, ``--composed control``). ``allow_failure``: a run that ends
    early (a realtime run that diverged) is measured up to its end and its exit recorded, instead of raised.
    ``listen=False``: no listener, as ``quadpend run`` starts the graph (no states, inputs or tick-0-to-end time)."""
    import threading

    from quadpend_control.runner.launcher import GraphRun

    listener = _listener() if listen else None
    cpu: dict[str, float] = {}
    cpu_series: list[tuple[float, float]] = []  # (perf_counter, CPU s of all the run's processes)
    try:
        graph = GraphRun("mpc", layers, mode, record_dir, echo=lambda text: None,
                         extra_subscribers=("state", "control_inputs") if listen else (), composed=composed,
                         remove_clean_run_dir=True)
        started = time.perf_counter()
        try:
            graph.start()
        except BaseException:
            graph.stop()
            raise
        watching = threading.Event()

        def watch_cpu() -> None:  # the last reading before each process ends, and the total over time
            while not watching.is_set():
                for node in graph.nodes:
                    value = _node_cpu_s(node.proc.pid)
                    if value is not None:
                        cpu[node.name] = value
                cpu_series.append((time.perf_counter(), sum(cpu.values())))
                time.sleep(0.1)

        watcher = threading.Thread(target=watch_cpu, daemon=True)
        watcher.start()
        result = graph.supervise()
        wall = time.perf_counter() - started
        watching.set()
        watcher.join()
        if result.exit_code != 0 and not allow_failure:
            raise RuntimeError(result.message)
        deadline = time.monotonic() + (5.0 if result.exit_code == 0 else 1.0)
        sim = graph.resolved["sim_node"]
        final = round(float(sim["duration_s"]) / float(sim["tick_s"]))
        while listener is not None and time.monotonic() < deadline and len(listener.state_s) < final + 1:
            time.sleep(0.05)
    finally:
        if listener is not None:
            listener.close()
    states, inputs = (dict(listener.state_s), dict(listener.inputs_s)) if listener is not None else ({}, {})
    log = (graph.run_dir / f"{graph.plan.sim_process.node.executable}.log").read_text()
    graph.remove_run_dir_if_clean(result)  # as quadpend run does: a failed run keeps its logs
    return {"wall_s": wall, "states": states, "inputs": inputs, "final": final, "cpu_s": cpu,
            "end": {"exit_code": result.exit_code, "message": result.message}, "cpu_series": cpu_series,
            "run_s": states[max(states)] - states[0] if states else float("nan"), "log": log}


def bench_graph(ctx: BenchContext) -> dict:
    """Lockstep graph speed, tick 0 to the last tick (excludes process start), for both executors, and the
    composed graph (every node in one process on one EventsExecutor, ``quadpend run --composed``)."""
    repeats = min(ctx.repeats, 3)

    layers = ctx.layers()
    out: dict = {}
    previous = os.environ.get("QUADPEND_EXECUTOR")
    try:
        for executor in ("events", "single"):
            os.environ["QUADPEND_EXECUTOR"] = executor
            run_s, wall_s = [], []
            for _ in range(repeats):
                run = _graph_run(layers)
                run_s.append(run["run_s"])
                wall_s.append(run["wall_s"])
            out[f"graph_lockstep_mpc_{executor}_run_s"] = _stats(run_s)
            out[f"graph_lockstep_mpc_{executor}_wall_incl_start_s"] = _stats(wall_s)
        os.environ["QUADPEND_EXECUTOR"] = "events"
        run_s, wall_s, cpu_s = [], [], []
        for _ in range(repeats):
            run = _graph_run(layers, composed=True)
            run_s.append(run["run_s"])
            wall_s.append(run["wall_s"])
            cpu_s.append(sum(run["cpu_s"].values()))
        out["graph_lockstep_mpc_composed_run_s"] = _stats(run_s)
        out["graph_lockstep_mpc_composed_wall_incl_start_s"] = _stats(wall_s)
        out["graph_lockstep_mpc_composed_process_cpu_s"] = _stats(cpu_s)  # one process: CPU / run_s = its load
    finally:
        if previous is None:
            os.environ.pop("QUADPEND_EXECUTOR", None)
        else:
            os.environ["QUADPEND_EXECUTOR"] = previous
    return out


# A Foxglove client subscribed to every channel, or to those named in argv[2] (comma-separated), in its own process
# as a viewer is (in a thread of the bench's process it would share the interpreter lock with the listener that
# times the run). It waits for the bridge's ready file (argv[1]) and connects while the other nodes start, so its
# own start-up is not in the run; prints "subscribed", then, when terminated, the frames it received.
_LIVE_VIEW_CLIENT = """
import json, signal, sys, time
from pathlib import Path
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
ready, deadline = Path(sys.argv[1]), time.monotonic() + 60
while not (ready.exists() and ready.read_text().strip()):
    if stop:
        sys.exit(0)
    if time.monotonic() > deadline:
        sys.exit(f"no live view was served within 60 s ({ready} not written)")
    time.sleep(0.02)
frames = 0
with connect(ready.read_text().strip(), subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
             max_size=None) as ws:
    while True:
        message = json.loads(ws.recv(timeout=30))
        if message.get("op") == "advertise":
            break
    wanted = set(sys.argv[2].split(",")) if len(sys.argv) > 2 else None
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": i, "channelId": channel["id"]} for i, channel in enumerate(message["channels"])
        if wanted is None or channel["topic"] in wanted]}))
    print("subscribed", flush=True)
    try:
        while not stop:
            try:
                frames += isinstance(ws.recv(timeout=0.2), bytes)
            except TimeoutError:
                pass
    except ConnectionClosed:
        pass
print(frames, flush=True)
"""


# What any view of the per-tick `state` topic costs at least: a process whose reader keeps the newest message, as
# the bridge's reader of its feed does, and takes nothing (Fast DDS still delivers every state to it; the bridge
# reads viewer/state, at most viewer_feed_rate_hz); prints "ready" once its reader exists, exits on SIGTERM (the
# run's start gate waits for it to match).
_STATE_READER_PROCESS = """
import signal, sys, time
import rclpy
from quadpend_msgs.msg import VehicleState
from quadpend_sim.ros.qos import LATEST_QOS
signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
rclpy.init()
node = rclpy.create_node("bench_state_reader")
reader = node.create_subscription(VehicleState, "state", lambda data: None, LATEST_QOS, raw=True)
print("ready", flush=True)
while True:
    time.sleep(1.0)
"""


def _layout_topics() -> list[str]:
    """The topics the panels of the shipped Foxglove layout (config/foxglove/quadpend.json) show: those a viewer
    that opens it subscribes to (the 3-D panel's visible topics, the plots' message paths)."""
    layout = json.loads((Path(__file__).resolve().parents[1] / "config" / "foxglove" / "quadpend.json").read_text())
    topics = set()
    for panel in layout["configById"].values():
        topics |= {topic for topic, shown in panel.get("topics", {}).items() if shown.get("visible")}
        paths = [p["value"] for p in panel.get("paths", [])] + [panel.get("xAxisPath", {}).get("value", "")]
        topics |= {path.split(".")[0] for path in paths if path}
    return sorted(topics)


def _script_process(script: str, *args: str) -> subprocess.Popen:
    """``python -c script args``, its standard output a text pipe (the helper processes of the benchmarks)."""
    return subprocess.Popen([sys.executable, "-c", script, *args], stdout=subprocess.PIPE, text=True)


def _wait_for_line(process: subprocess.Popen, line: str, what: str) -> None:
    """Return once ``process`` printed ``line``; RuntimeError naming ``what`` (and its exit status) otherwise."""
    if process.stdout.readline().strip() != line:
        process.kill()
        process.communicate(timeout=30)
        raise RuntimeError(f"{what} did not start (exit status {process.returncode})")


def _stop_processes(processes: list[subprocess.Popen]) -> None:
    """Terminate every process, then wait for each (and read its pipes) for up to 10 s, killing one that stays."""
    for process in processes:
        process.terminate()
    for process in processes:
        try:
            process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.communicate()


def _stop_live_view_client(client: subprocess.Popen) -> int:
    """Terminate the client; the frames it received."""
    client.terminate()
    out, _ = client.communicate(timeout=30)
    return int(out.split()[-1]) if out.split() and out.split()[-1].isdigit() else 0


def bench_viewer(ctx: BenchContext) -> dict:
    """Lockstep MPC-PD graph without the live view, with it (``quadpend run --foxglove``, a client subscribed
    to every channel, in its own process), with a client subscribed to what the shipped layout shows (as Foxglove
    with it open is) and with it unwatched (no client), runs interleaved: tick 0 to the last tick, the bridge's CPU
    seconds (all of its process, and what it had taken when the graph started).
    Target: the view slows the graph < 5 %. In the same invocation, what a view of the per-tick topic would cost
    (the bridge reads the viewer feed): the graph with a process that only receives every state (no bridge)."""
    return _viewer_cost(ctx, composed=False)


def bench_viewer_composed(ctx: BenchContext) -> dict:
    """:func:`bench_viewer` on the composed graph (``quadpend run --composed --foxglove``: the graph in one
    process, the bridge in its own)."""
    return _viewer_cost(ctx, composed=True)


def _viewer_cost(ctx: BenchContext, composed: bool) -> dict:
    import threading

    from quadpend_control.runner.launcher import GraphRun, ViewerOptions

    layers = ctx.layers()
    layout_topics = ",".join(_layout_topics())
    run_s: dict[str, list[float]] = {"without": [], "with": [], "layout": [], "unwatched": [], "reader": []}
    frames: dict[str, list[int]] = {"with": [], "layout": []}
    graph_cpu_s = []
    bridge_cpu_s: dict[str, list[float]] = {"with": [], "layout": [], "unwatched": []}
    bridge_startup_cpu_s: list[float] = []
    bridge_during_s: dict[str, list[float]] = {"with": [], "layout": [], "unwatched": []}
    graph_during_s: dict[str, list[float]] = {name: [] for name in run_s}
    for _ in range(ctx.repeats):
        for name, viewer in (("without", None), ("with", ViewerOptions(port=0)), ("layout", ViewerOptions(port=0)),
                             ("unwatched", ViewerOptions(port=0)), ("reader", None)):
            listener = _listener()
            stop, client, reader, series = threading.Event(), None, None, {}
            try:
                # the start gate counts the state reader too: matched by it alone, the run could start unheard
                graph = GraphRun("mpc", layers, echo=lambda text: None, viewer=viewer, composed=composed,
                                 extra_subscribers=("state", "state") if name == "reader" else ("state",),
                                 remove_clean_run_dir=True)

                def watch_cpu(graph=graph, stop=stop, series=series) -> None:
                    # every node's (time, CPU s) readings; the last one is from just before it ended
                    while not stop.is_set():
                        for node in graph.nodes:
                            value = _node_cpu_s(node.proc.pid)
                            if value is not None:
                                series.setdefault(node.name, []).append((time.perf_counter(), value))
                        time.sleep(0.05)

                try:
                    if name == "with":
                        client = _script_process(_LIVE_VIEW_CLIENT, str(graph.viewer_ready_file))
                    if name == "layout":  # what Foxglove subscribes to with the shipped layout open
                        client = _script_process(_LIVE_VIEW_CLIENT, str(graph.viewer_ready_file), layout_topics)
                    if name == "reader":
                        reader = _script_process(_STATE_READER_PROCESS)
                        _wait_for_line(reader, "ready", "the state reader")
                    graph.start()
                    if viewer is not None:  # it served before the other nodes started
                        bridge = next(n for n in graph.nodes if n.name == "foxglove_bridge_node")
                        bridge_startup_cpu_s.append(_node_cpu_s(bridge.proc.pid) or float("nan"))
                    watcher = threading.Thread(target=watch_cpu, daemon=True)
                    watcher.start()
                    if client is not None:
                        _wait_for_line(client, "subscribed", "the live-view client")
                    result = graph.supervise()
                except BaseException:
                    graph.stop()
                    raise
                if result.exit_code != 0:
                    raise RuntimeError(result.message)
                graph.remove_run_dir_if_clean(result)
                sim = graph.resolved["sim_node"]
                final = round(float(sim["duration_s"]) / float(sim["tick_s"]))
                deadline = time.monotonic() + 5.0
                while time.monotonic() < deadline and len(listener.state_s) < final + 1:
                    time.sleep(0.05)
            finally:
                stop.set()
                if client is not None:
                    received = _stop_live_view_client(client)
                if reader is not None:
                    reader.terminate()
                    reader.communicate(timeout=30)
                listener.close()
            states = listener.state_s
            run_s[name].append(states[max(states)] - states[0])
            cpu = {node: readings[-1][1] for node, readings in series.items()}
            # CPU from tick 0 to the last tick (readings every 50 ms, interpolated), without start and shutdown
            during = {node: float(np.diff(np.interp([states[0], states[max(states)]], *np.array(readings).T))[0])
                      for node, readings in series.items() if len(readings) > 1}
            if viewer is not None:
                bridge_cpu_s[name].append(cpu.pop("foxglove_bridge_node", float("nan")))
                bridge_during_s[name].append(during.pop("foxglove_bridge_node", float("nan")))
            graph_during_s[name].append(sum(during.values()))
            if name in frames:
                frames[name].append(received)
            if name == "with":
                graph_cpu_s.append(sum(cpu.values()))
    without, with_view, with_layout = _stats(run_s["without"]), _stats(run_s["with"]), _stats(run_s["layout"])
    unwatched, reader_only = _stats(run_s["unwatched"]), _stats(run_s["reader"])
    graph, fox = (("graph_lockstep_mpc_composed", "foxglove_composed") if composed
                  else ("graph_lockstep_mpc", "foxglove"))
    # the table printer and --compare take a dict per entry
    return {f"{graph}_no_view_run_s": without, f"{graph}_foxglove_run_s": with_view,
            f"{graph}_foxglove_unwatched_run_s": unwatched, f"{graph}_state_reader_run_s": reader_only,
            f"{graph}_foxglove_layout_run_s": with_layout,
            f"{fox}_slowdown (median with / without)": {"value": with_view["median"] / without["median"],
                                                        "target": "< 1.05"},
            f"{fox}_unwatched_slowdown (median / without)": {"value": unwatched["median"] / without["median"],
                                                              "target": "< 1.05"},
            # each repeat's runs ran back to back: their ratios cancel the VM's drift between repeats
            f"{fox}_slowdown_paired (median of with / without per repeat)": {
                "value": float(np.median(np.divide(run_s["with"], run_s["without"]))),
                "unwatched": float(np.median(np.divide(run_s["unwatched"], run_s["without"]))), "target": "< 1.05"},
            # a client subscribed to the channels the shipped layout shows, as Foxglove with it open is
            f"{fox}_layout_slowdown (median / without)": {"value": with_layout["median"] / without["median"],
                                                          "paired": float(np.median(np.divide(run_s["layout"],
                                                                                              run_s["without"]))),
                                                          "topics": layout_topics, "target": "< 1.05"},
            # what one more process receiving every state costs the graph (no bridge; the bridge reads the feed)
            f"{fox}_state_reader_slowdown (median / without)": {
                "value": reader_only["median"] / without["median"],
                "paired": float(np.median(np.divide(run_s["reader"], run_s["without"])))},
            f"{fox}_frames_received_per_run": {"value": frames["with"], "layout": frames["layout"]},
            f"{fox}_bridge_cpu_s_per_run": {"value": bridge_cpu_s["with"], "layout": bridge_cpu_s["layout"]},
            f"{fox}_unwatched_bridge_cpu_s_per_run": {"value": bridge_cpu_s["unwatched"]},
            f"{fox}_bridge_cpu_s_at_graph_start": {"value": bridge_startup_cpu_s},
            # tick 0 to the last tick: the bridge's CPU against the graph's own (the lever the wall ratio
            # depends on, and much less on the machine's other load)
            f"{fox}_bridge_cpu_s_tick0_to_end": {"watched": bridge_during_s["with"],
                                                 "layout": bridge_during_s["layout"],
                                                 "unwatched": bridge_during_s["unwatched"]},
            f"{fox}_graph_cpu_s_tick0_to_end": graph_during_s,
            f"{fox}_bridge_over_graph_cpu_tick0_to_end": {
                variant: float(np.median(bridge_during_s[variant]) / np.median(graph_during_s[variant]))
                for variant in ("with", "layout", "unwatched")},
            f"{'composed_' if composed else ''}other_nodes_cpu_s_per_run": {"value": graph_cpu_s}}


def _thread_cpu_s() -> dict[int, tuple[str, float]]:
    """Thread id -> (name, CPU seconds) of each live thread of this process (Linux ``/proc``, nanoseconds:
    ``schedstat``'s time on a CPU)."""
    out: dict[int, tuple[str, float]] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            name = Path(f"/proc/self/task/{tid}/comm").read_text().strip()
            on_cpu_ns = int(Path(f"/proc/self/task/{tid}/schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):  # the thread ended between the listing and the read
            continue
        out[int(tid)] = (name, on_cpu_ns * 1e-9)
    return out


#: the names of the foxglove-sdk server's threads (its tokio runtime's workers)
_SERVER_THREADS = "tokio"
#: what the viewer-frames benchmark logs per batch: (name, frames per batch); a batch per send period
_FRAME_PATTERNS = (("cdr_one_per_batch", 1), ("cdr_10_per_batch", 10), ("scene_10_per_batch", 10),
                   ("scene_with_paths_10_per_batch", 10))
#: the trails of the scenes with paths (points each): a 32 s lockstep run's near its end
_BENCH_TRAIL_POINTS = 200


def bench_viewer_frames(ctx: BenchContext, frames: int = 2000, period_s: float = 0.04) -> dict:
    """What one frame to a live-view client costs the bridge's process, without ROS: a foxglove-sdk server in this
    process, the bench's Foxglove client (subscribed to every channel) in its own, and frames logged in batches
    of 1 or 10 a ``period_s`` apart (the bridge's send period: 2 sample periods of 20 ms): 300-byte CDR payloads
    (the forwarded ROS channels), the bridge's bodies-only 3-D scene (``SceneBuilder.scene``, protobuf) and the
    scene with the planned path and both trails, as every ``paths_every_scenes``-th scene is. CPU per frame of
    this process's Python thread (for a scene, building it too) and of the server's threads, after what the same
    sleeps cost with nothing logged (``viewer_frames_idle_batch_cpu_s``: those sleeps' own cost per batch);
    ``viewer_frames_scene_build_cpu_s`` is building one bodies-only scene, not logged. A RuntimeError if the
    client did not receive every frame or no server thread was found."""
    import foxglove
    from foxglove.channels import SceneUpdateChannel

    from quadpend_sim.reference.trajectory import ParabolaTrajectory
    from quadpend_sim.settings.schema import FoxgloveBridgeNodeParameters, TrajectoryNodeParameters
    from quadpend_sim.viewer.foxglove_scene import SceneBuilder, VehicleSample

    layers = ctx.layers()
    settings = FoxgloveBridgeNodeParameters.from_params(config.node_parameters(layers, "foxglove_bridge_node"))
    trajectory = TrajectoryNodeParameters.from_params(config.node_parameters(layers, "trajectory_node"))
    builder = SceneBuilder(settings)
    sample = VehicleSample(tick=1200, stamp_ns=12_000_000_000, position_m=(14.0, 0.0, 15.1),
                           attitude_rad=(0.0, -0.05, 0.0), pendulum_rad=(0.04, -0.02), mass1_m=(14.02, 0.0, 14.6),
                           mass2_m=(14.03, 0.0, 14.1), thrust_n=17.8, link1_force_on_quadrotor_n=(0.3, 0.0, -4.0))
    # the planned path trajectory_node publishes
    builder.set_planned_path(ParabolaTrajectory(trajectory).planned_path(trajectory.planned_path_points))
    for _ in range(_BENCH_TRAIL_POINTS):
        builder.extend_trails(sample)
    payload = bytes(range(256)) + bytes(44)
    context = foxglove.Context()
    server = foxglove.start_server(name="quadpend-bench", host="127.0.0.1", port=0, context=context)
    cdr = foxglove.Channel("/bench/cdr", schema=foxglove.Schema(name="bench/Bytes", encoding="ros2msg", data=b""),
                           message_encoding="cdr", context=context)
    scenes = SceneUpdateChannel("/bench/scene", context=context)
    ready = ctx.tmp / "viewer-frames.url"
    ready.write_text(f"ws://127.0.0.1:{server.port}\n")
    client = _script_process(_LIVE_VIEW_CLIENT, str(ready))
    main_thread = os.getpid()  # this thread: the bench runs benchmarks in its main thread
    per_frame: dict[str, dict[str, list[float]]] = {name: {"python": [], "server": []} for name, _ in _FRAME_PATTERNS}
    idle_per_batch_s: list[float] = []
    logged = 0
    server_total_s = 0.0
    try:
        _wait_for_line(client, "subscribed", "the live-view client")
        time.sleep(0.2)  # its subscriptions reach the server

        def spend(batches: int, log) -> tuple[float, float]:
            """CPU seconds of this thread and of the server's threads over ``batches`` batches."""
            nonlocal server_total_s
            before = _thread_cpu_s()
            for batch in range(batches):
                log(batch)
                time.sleep(period_s)
            after = _thread_cpu_s()
            spent = {tid: (name, cpu - before.get(tid, (name, 0.0))[1]) for tid, (name, cpu) in after.items()}
            server_s = sum(cpu for name, cpu in spent.values() if name.startswith(_SERVER_THREADS))
            server_total_s += server_s
            return spent[main_thread][1], server_s

        for _ in range(ctx.repeats):
            idle_python, idle_server = (cpu / (frames // 10) for cpu in spend(frames // 10, lambda batch: None))
            idle_per_batch_s.append(idle_python + idle_server)
            for name, per_batch in _FRAME_PATTERNS:
                batches = frames // per_batch if per_batch > 1 else frames // 8  # a wake per frame: fewer
                with_paths = name.startswith("scene_with_paths")
                if name.startswith("scene"):
                    def log(batch, per_batch=per_batch, with_paths=with_paths):
                        for _ in range(per_batch):
                            scenes.log(builder.scene(sample, with_paths=with_paths), log_time=batch)
                else:
                    def log(batch, per_batch=per_batch):
                        for _ in range(per_batch):
                            cdr.log(payload, log_time=batch)
                python_s, server_s = spend(batches, log)
                n = batches * per_batch
                logged += n
                per_frame[name]["python"].append((python_s - idle_python * batches) / n)
                per_frame[name]["server"].append((server_s - idle_server * batches) / n)
        builds = []
        for _ in range(ctx.repeats):
            started = time.thread_time()
            for _ in range(500):
                builder.scene(sample, with_paths=False)
            builds.append((time.thread_time() - started) / 500)
    finally:
        time.sleep(0.5)  # the frames still in flight reach the client before it counts them
        received = _stop_live_view_client(client)
        server.stop()
    if received != logged:
        raise RuntimeError(f"the live-view client received {received} of the {logged} frames logged")
    if server_total_s <= 0.0:
        raise RuntimeError(f"no CPU on a foxglove server thread ({_SERVER_THREADS}*): its threads were not found")
    out: dict = {"viewer_frames_idle_batch_cpu_s": _stats(idle_per_batch_s),
                 "viewer_frames_scene_build_cpu_s": _stats(builds),
                 "viewer_frames_received": {"value": received, "logged": logged}}
    for name, _ in _FRAME_PATTERNS:
        out[f"viewer_frames_{name}_python_cpu_s"] = _stats(per_frame[name]["python"])
        out[f"viewer_frames_{name}_server_cpu_s"] = _stats(per_frame[name]["server"])
    return out


def bench_recorded(ctx: BenchContext) -> dict:
    """A recorded lockstep run: mpc_node's step time (from the bag), messages lost, recorder CPU share."""
    from quadpend_sim.bag import reader as bagtools

    bag = ctx.tmp / "bench_bag"
    run = _graph_run(ctx.layers(), record_dir=bag)
    data = bagtools.read_run(bag)
    final = run["final"]
    # every node answers every measurement tick, the final one included
    expected = {"state": final + 1, "measurement": final + 1, "control_inputs": final + 1,
                "attitude_setpoint": final + 1, "reference_horizon": final + 1}
    lost = {}
    for topic, count in expected.items():
        have = next((v for k, v in data.counts.items() if k.rsplit("/", 1)[-1] == topic
                     and not k.endswith("mpc/" + topic)), 0)
        lost[topic] = count - have
    total_cpu = sum(run["cpu_s"].values())
    return {"mpc_node_step_s (bag)": _stats(data.mpc.step_time_s),
            "recorder_lost_messages": lost,
            "recorder_cpu_s": {"recorder": run["cpu_s"].get("recorder_node", float("nan")),
                               "all_nodes": total_cpu, "run_s": run["run_s"]}}


def bench_swingfree_node(ctx: BenchContext) -> dict:
    """The swing-free outer loop: solve and node step time in a recorded lockstep run (``mpc/diagnostics``
    of outer_loop_node), and its solve times in the headless run. Target: step p99 <= 20 ms."""
    from quadpend_control.runner.launcher import GraphRun
    from quadpend_sim.bag import reader as bagtools

    layers = ctx.layers()
    stack = headless.build_stack(layers, "swingfree")
    log = headless.run(stack)
    bag = ctx.tmp / "bench_swingfree_bag"
    graph = GraphRun("swingfree", layers, record_dir=bag, echo=lambda text: None, remove_clean_run_dir=True)
    try:
        graph.start()
    except BaseException:
        graph.stop()
        raise
    result = graph.supervise()
    if result.exit_code != 0:
        raise RuntimeError(result.message)
    graph.remove_run_dir_if_clean(result)
    data = bagtools.read_run(bag)
    return {"swingfree_node_step_s (bag)": _stats(data.mpc.step_time_s),
            "swingfree_node_solve_s (bag)": _stats(data.mpc.solve_time_s),
            "swingfree_headless_solve_s": _stats(log.mpc_solve_time_s[np.isfinite(log.mpc_solve_time_s)])}


def bench_realtime(ctx: BenchContext) -> dict:
    """Realtime mode: state period error and state -> control_inputs latency (receive times, one listener),
    against a bare rclpy 100 Hz timer spinning in this process during the same run, and sim_node's own count of
    late ticks, worst lateness and drift (the clock of config/paper.yaml)."""
    return _realtime_with_bare_timer(ctx.layers())


def bench_realtime_composed(ctx: BenchContext) -> dict:
    """:func:`bench_realtime` with every node in one process (``quadpend run --composed``), where sim_node and
    pd_attitude_node spin on their own executor thread: keys ``realtime_composed_*``."""
    result = _realtime_with_bare_timer(ctx.layers(), composed=True)
    return {f"realtime_composed_{key.removeprefix('realtime_')}": value for key, value in result.items()}


def bench_realtime_control(ctx: BenchContext) -> dict:
    """:func:`bench_realtime` with the control path in one process and the trajectory and the outer loop in their
    own (``quadpend run --composed control``): keys ``realtime_control_*``."""
    result = _realtime_with_bare_timer(ctx.layers(), composed="control")
    return {f"realtime_control_{key.removeprefix('realtime_')}": value for key, value in result.items()}


def bench_realtime_unobserved(ctx: BenchContext) -> dict:
    """The three realtime layouts as ``quadpend run`` starts them, with no listener of the benchmark's (which is one
    more reader of the state and the U1-U4, in one more process) and no bare timers: sim_node's own figures (its
    closing summary), one 32 s MPC-PD run each: keys ``realtime_unobserved_{processes,composed,control}_*``."""
    out: dict = {}
    for layout, composed in (("processes", False), ("composed", True), ("control", "control")):
        run = _graph_run(ctx.layers(), mode="realtime", composed=composed, listen=False)
        out[f"realtime_unobserved_{layout}_sim_node_clock"] = {**_summary_numbers(run["log"]),
                                                              "exit_code": run["end"]["exit_code"]}
    return out


#: The readers of the control path's topics in a realtime graph, besides the two nodes of the path: trajectory_node
#: (state) and the outer loop (measurement); the realtime benchmarks' listener (state, U1-U4) besides.
_FLOOR_READERS = (("state",), ("measurement",))
_FLOOR_LISTENER = ("state", "control_inputs")


def _floor_reader(topics: str) -> None:
    """A process of ``bench_realtime_floor`` that subscribes to ``topics`` (comma separated, under ``bench_floor/``)
    and does nothing with what it receives, until SIGTERM."""
    import signal

    import rclpy

    from quadpend_msgs.msg import ControlInputs, VehicleState
    from quadpend_sim.ros.node_support import make_executor, use_quadpend_dds_profile
    from quadpend_sim.ros.qos import STREAM_QOS

    use_quadpend_dds_profile()  # the Fast DDS settings of every quadpend node
    rclpy.init()
    node = rclpy.create_node("bench_floor_reader")
    for topic in topics.split(","):
        kind = ControlInputs if topic == "control_inputs" else VehicleState
        node.create_subscription(kind, f"bench_floor/{topic}", lambda data: None, STREAM_QOS, raw=True)
    executor = make_executor()
    executor.add_node(node)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    print("ready", flush=True)
    while not stop:
        executor.spin_once(timeout_sec=0.05)


def _floor_loop(ticks: int, readers: tuple[tuple[str, ...], ...], out_path: str) -> None:
    """The process of ``bench_realtime_floor``: sim_node's and pd_attitude_node's exchange with no work in it.

    Two nodes on one executor, as ``--composed control`` holds them. A 100 Hz rclpy timer encodes the tick's
    VehicleState (``wire.encode_state``, all zeros but the tick) and publishes its bytes on ``state``, then on
    ``measurement``; the other node reads the measurement's tick and answers with a ControlInputs' bytes. The
    latency is taken as sim_node takes it, from before the state's publication to the arrival of the answer.
    Starts once the other readers (``readers``: the topics of each) are matched, publishes ``ticks`` ticks and writes
    one latency a line.
    """
    import rclpy

    from quadpend_msgs.msg import ControlInputs, VehicleState
    from quadpend_sim.ros import wire
    from quadpend_sim.ros.adapters import BODY_FRAME, WORLD_FRAME
    from quadpend_sim.ros.node_support import make_executor, use_quadpend_dds_profile
    from quadpend_sim.ros.qos import STREAM_QOS

    use_quadpend_dds_profile()
    rclpy.init()
    plant, controller = rclpy.create_node("bench_floor_plant"), rclpy.create_node("bench_floor_controller")
    state_pub = plant.create_publisher(VehicleState, "bench_floor/state", STREAM_QOS)
    measurement_pub = plant.create_publisher(VehicleState, "bench_floor/measurement", STREAM_QOS)
    inputs_pub = controller.create_publisher(ControlInputs, "bench_floor/control_inputs", STREAM_QOS)
    vector = np.zeros(3)
    fields = dict(mass1_position=vector, mass2_position=vector, link1_force_on_quadrotor=vector,
                  link2_force_on_mass2=vector, tension1_n=0.0, tension2_n=0.0, applied_inputs=np.zeros(4),
                  rotor_speeds_sq=np.zeros(4), thrust_saturated=False, frame_id=WORLD_FRAME)
    latencies: list[float] = []
    published = {"tick": -1, "at": 0.0, "start_at": None, "answered": -1}

    def answer(data: bytes) -> None:
        tick, _ = wire.read_state(data)
        inputs_pub.publish(wire.encode_inputs(np.zeros(4), np.zeros(4), tick, 0, BODY_FRAME))

    def arrived(data: bytes) -> None:
        at = time.monotonic()
        tick, _ = wire.read_inputs(data)
        if tick == published["tick"]:  # as sim_node counts: an answer after the next state is not
            latencies.append(at - published["at"])
            published["answered"] = tick

    controller.create_subscription(VehicleState, "bench_floor/measurement", answer, STREAM_QOS, raw=True)
    plant.create_subscription(ControlInputs, "bench_floor/control_inputs", arrived, STREAM_QOS, raw=True)

    matched = [(state_pub, sum("state" in topics for topics in readers)),
               (measurement_pub, 1 + sum("measurement" in topics for topics in readers)),
               (inputs_pub, 1 + sum("control_inputs" in topics for topics in readers))]

    def tick() -> None:
        if published["start_at"] is None:
            # every reader matched (the controller reads the measurement, the plant the U1-U4), then a second more
            if all(pub.get_subscription_count() >= expected for pub, expected in matched):
                published["start_at"] = time.monotonic() + 1.0
            return
        if time.monotonic() < published["start_at"] or published["tick"] == ticks - 1:
            return
        state = wire.encode_state(np.zeros(16), published["tick"] + 1, 0, **fields)  # as sim_node: before the clock
        published["tick"], published["at"] = published["tick"] + 1, time.monotonic()
        state_pub.publish(state)
        measurement_pub.publish(state)

    plant.create_timer(0.01, tick)
    executor = make_executor()
    executor.add_node(plant)
    executor.add_node(controller)
    deadline = time.monotonic() + ticks * 0.01 + 60
    # until the last tick's answer came, or half a second after its publication
    while time.monotonic() < deadline and not (published["tick"] == ticks - 1 and (
            published["answered"] == ticks - 1 or time.monotonic() > published["at"] + 0.5)):
        executor.spin_once(timeout_sec=0.05)
    Path(out_path).write_text("\n".join(repr(value) for value in latencies))


def bench_realtime_floor(ctx: BenchContext, ticks: int = 3200) -> dict:
    """The floor of the realtime latency at sim_node: the control path's exchange with no work in it
    (:func:`_floor_loop`), alone, with a process for each of the graph's other readers of its topics
    (:data:`_FLOOR_READERS`), and with the realtime benchmarks' listener besides, each reader doing nothing;
    ``ticks`` ticks at 100 Hz each, as many as a 32 s run."""
    out: dict = {}
    for name, readers in (("realtime_floor_alone", ()), ("realtime_floor_with_readers", _FLOOR_READERS),
                          ("realtime_floor_with_readers_and_listener", (*_FLOOR_READERS, _FLOOR_LISTENER))):
        procs: list[subprocess.Popen] = []
        with tempfile.TemporaryDirectory(prefix="quadpend-floor-") as tmp:
            result = Path(tmp) / "latencies"
            try:
                for topics in readers:
                    procs.append(_script_process(
                        f"import runpy; runpy.run_path({__file__!r})['_floor_reader']({','.join(topics)!r})"))
                for proc in procs:
                    _wait_for_line(proc, "ready", "a reader of the latency floor")
                subprocess.run([sys.executable, "-c", f"import runpy; runpy.run_path({__file__!r})['_floor_loop']"
                                f"({ticks}, {readers!r}, {str(result)!r})"], check=True, timeout=ticks * 0.01 + 120)
            finally:
                _stop_processes(procs)
            latencies = [float(line) for line in result.read_text().split()]
        if len(latencies) < ticks // 2:
            raise RuntimeError(f"{name}: {len(latencies)} answers of {ticks} ticks")
        out[f"{name}_state_to_inputs_latency_s"] = _stats(latencies)
    return out


# A bare rclpy 100 Hz timer alone in its own process (rclpy's default executor), beside the run: the peer of
# sim_node's own tick starts. Writes its callback times (one per line) when SIGTERM ends it.
_BARE_TIMER_PROCESS = """
import signal, sys, time
import rclpy
from rclpy.executors import SingleThreadedExecutor
rclpy.init()
node = rclpy.create_node("bench_bare_timer_process")
ticks = []
node.create_timer(0.01, lambda: ticks.append(time.perf_counter()))
executor = SingleThreadedExecutor()
executor.add_node(node)
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
print("ready", flush=True)
while not stop:
    executor.spin_once(timeout_sec=0.05)
open(sys.argv[1], "w").write("\\n".join(repr(t) for t in ticks))
"""


def _realtime_with_bare_timer(layers, composed: bool | str = False, allow_failure: bool = False) -> dict:
    """One realtime run. Period error and latency three ways: at sim_node (its tick starts, and its state's
    publication to the arrival of the command of that tick: what the plant sees), at this process's listener
    (receive times, which add the listener's own scheduling), and for bare rclpy 100 Hz timers, one spinning in
    this process beside the listener and one alone in its own process."""
    from quadpend_sim.ros.background_node import BackgroundNode

    bare = BackgroundNode("bench_bare_timer")
    ticks: list[float] = []
    bare.node.create_timer(0.01, lambda: ticks.append(time.perf_counter()))
    handle, name = tempfile.mkstemp(prefix="quadpend-bare-timer-")
    os.close(handle)
    process_ticks = Path(name)
    alone = _script_process(_BARE_TIMER_PROCESS, str(process_ticks))
    try:
        alone.stdout.readline()  # "ready": its timer runs
        run = _graph_run(layers, mode="realtime", composed=composed, allow_failure=allow_failure)
    finally:  # also when the run fails: no process, pipe or file of the bare timer is left
        bare.close()
        alone.terminate()
        alone.wait(timeout=30)
        alone.stdout.close()
        alone_text = process_ticks.read_text()
        process_ticks.unlink()
    alone_ticks = np.array([float(line) for line in alone_text.split()])
    # its ticks while the run's states arrived (perf_counter is one system-wide clock on Linux: CLOCK_MONOTONIC)
    first, last = min(run["states"].values()), max(run["states"].values())
    alone_error = np.abs(np.diff(alone_ticks[(alone_ticks >= first) & (alone_ticks <= last)]) - 0.01)
    clock = _summary_numbers(run["log"])
    states, inputs = run["states"], run["inputs"]
    ordered = [states[k] for k in sorted(states)]
    period_error = np.abs(np.diff(ordered) - 0.01)
    bare_error = np.abs(np.diff(ticks) - 0.01)
    gaps = np.diff(sorted(states))
    latency = [inputs[k] - states[k] for k in states if k in inputs]
    missed = int(np.sum(gaps - 1)) + (run["final"] + 1 - (max(states) - min(states) + 1))
    return {"realtime_state_period_error_s": _stats(period_error),
            "realtime_bare_timer_period_error_s": _stats(bare_error),
            "realtime_bare_timer_process_period_error_s": _stats(alone_error),
            "realtime_state_to_inputs_latency_s": _stats(latency),
            "realtime_missed_ticks": {"count": missed, "of": run["final"] + 1},
            "realtime_sim_node_clock": {**clock, "exit_code": run["end"]["exit_code"]},
            **({"realtime_run_end": run["end"]} if run["end"]["exit_code"] else {})}


def _summary_numbers(log: str) -> dict:
    """sim_node's closing summary (its log line) as numbers: late ticks, worst lateness, the period error of its
    tick starts and the latency from a state to its command (p50, p99, worst), drift, slips."""
    import re

    found: dict = {}
    for key, pattern, scale in (("late_ticks", r"(\d+) late ticks", 1), ("missed_ticks", r"(\d+) missed ticks", 1),
                                ("worst_lateness_s", r"worst lateness ([-\d.]+) ms", 1e-3),
                                ("drift_s", r"drift ([-\d.]+) ms", 1e-3),
                                ("answered_ticks", r"\((\d+) ticks answered\)", 1),
                                ("schedule_slips", r"\((\d+) schedule slips\)", 1)):
        match = re.findall(pattern, log)
        if match:
            found[key] = float(match[-1]) * scale
    for key, label in (("tick_period_error", "tick period error"), ("command_latency", "command latency")):
        match = re.findall(label + r" p50 ([\d.]+) p99 ([\d.]+) worst ([\d.]+) ms", log)  # DurationHistogram.text
        if match:
            p50, p99, worst = (float(value) * 1e-3 for value in match[-1])
            found.update({f"{key}_p50_s": p50, f"{key}_p99_s": p99, f"worst_{key}_s": worst})
    scheduling = re.findall(r"schedule slips\), (.+)$", log, flags=re.MULTILINE)
    if scheduling:
        found["scheduling"] = scheduling[-1].strip()
    return found


def _bag_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 1e6


def _bag_topic_mb(path: Path, top: int = 6) -> dict:
    """Serialized message MB per topic of an MCAP bag, the largest ``top`` (what bounds its size)."""
    from mcap.reader import make_reader

    sizes: dict[str, int] = {}
    for file in sorted(path.glob("*.mcap")):
        with open(file, "rb") as stream:
            for _, channel, message in make_reader(stream).iter_messages():
                sizes[channel.topic] = sizes.get(channel.topic, 0) + len(message.data)
    return {topic: size / 1e6 for topic, size in sorted(sizes.items(), key=lambda item: -item[1])[:top]}


def _wall_per_sim_minute(receive_s: dict[int, float], first_tick: int, last_tick: int, tick_s: float = 0.01,
                         cpu_series: list | None = None) -> tuple[float, float]:
    """Wall seconds and CPU seconds (all the run's processes) per simulated minute between the received ticks
    nearest inside [first_tick, last_tick]. CPU time varies less with the machine's load than wall time."""
    inside = [k for k in receive_s if first_tick <= k <= last_tick]
    a, b = min(inside), max(inside)
    scale = 60.0 / ((b - a) * tick_s)
    cpu = float("nan")
    if cpu_series:
        times, totals = np.array(cpu_series).T
        cpu = float(np.interp(receive_s[b], times, totals) - np.interp(receive_s[a], times, totals))
    return (receive_s[b] - receive_s[a]) * scale, cpu * scale


def _long_lockstep(ctx: BenchContext, duration_s: float, short_s: float, composed: bool) -> dict:
    """Recorded lockstep MPC-PD runs of ``short_s`` and ``duration_s``: wall time of the first and the last
    simulated minute of the long one (target: last within 10 % of first), bag MB per simulated minute of both
    (target: within 10 %), and the long bag's largest topics (what bounds the bag)."""
    from quadpend_sim.bag import reader as bagtools

    mode = "composed" if composed else "processes"
    out: dict = {}
    per_minute: dict[float, float] = {}
    for seconds in (short_s, duration_s):
        bag = ctx.tmp / f"long_{mode}_{seconds:g}"
        run = _graph_run(ctx.layers(f"duration_s={seconds}"), record_dir=bag, composed=composed)
        per_minute[seconds] = _bag_mb(bag) / (seconds / 60.0)
        if seconds == duration_s:
            states = run["states"]
            minute = round(60.0 / 0.01)
            last = run["final"]
            # wall time per simulated minute between the received ticks nearest the minute's ends (the bench's
            # Python listener may miss some of a fast run's states; the bag has them all)
            first_s, first_cpu_s = _wall_per_sim_minute(states, 0, minute, cpu_series=run["cpu_series"])
            last_s, last_cpu_s = _wall_per_sim_minute(states, last - minute, last, cpu_series=run["cpu_series"])
            name = f"long_lockstep_{duration_s:g}s_{mode}"
            out[f"{name}_first_minute_wall_s"] = _stats([first_s])
            out[f"{name}_last_minute_wall_s"] = _stats([last_s])
            out[f"{name}_speed"] = {
                "first_minute_x_real_time": 60.0 / first_s, "last_minute_x_real_time": 60.0 / last_s,
                "last_over_first_wall": last_s / first_s, "target_last_over_first_wall_max": 1.10,
                "first_minute_cpu_s": first_cpu_s, "last_minute_cpu_s": last_cpu_s,
                "last_over_first_cpu": last_cpu_s / first_cpu_s,
                "whole_run_x_real_time": duration_s / run["run_s"], "node_cpu_s": run["cpu_s"],
                "listener_states_received": len(states), "of": last + 1}
            counts = bagtools.read_run(bag).counts
            out[f"{name}_bag_messages"] = dict(sorted(counts.items(), key=lambda item: -item[1])[:6])
            out[f"{name}_bag_topic_mb"] = _bag_topic_mb(bag)
    out[f"long_lockstep_{mode}_bag_mb_per_sim_minute"] = {
        f"{short_s:g}s": per_minute[short_s], f"{duration_s:g}s": per_minute[duration_s],
        "long_over_short": per_minute[duration_s] / per_minute[short_s], "target": "0.90-1.10"}
    return out


def bench_long_lockstep(ctx: BenchContext) -> dict:
    """A 300 s recorded lockstep run (one process per node) against a 32 s one: O(1) cost per tick."""
    return _long_lockstep(ctx, 300.0, 32.0, composed=False)


def bench_long_lockstep_composed(ctx: BenchContext) -> dict:
    """The same long runs as :func:`bench_long_lockstep`, composed (every node in one process)."""
    return _long_lockstep(ctx, 300.0, 32.0, composed=True)


def bench_long_realtime(ctx: BenchContext) -> dict:
    """120 s realtime MPC-PD runs, composed with each realtime clock (rclpy timer, absolute-deadline thread) and
    the deadline clock in one process per node, each beside bare rclpy 100 Hz timers: state period error and
    state -> control_inputs latency (at sim_node, and receive times at a listener), and sim_node's own late
    ticks, worst lateness and drift behind the wall clock (targets: drift <= 1 period, no tick later than one
    period)."""
    out: dict = {}
    for variant, clock, composed in REALTIME_120S_VARIANTS:
        layers = ctx.layers("duration_s=120", f"sim_node.realtime_clock={clock}")
        result = _realtime_with_bare_timer(layers, composed=composed, allow_failure=True)
        out.update({f"realtime_120s_{variant}_{key.removeprefix('realtime_')}": value
                    for key, value in result.items()})
    return out


# (name in the keys, realtime_clock, composed): both clocks composed, and the deadline clock in one process per node
REALTIME_120S_VARIANTS = (("timer", "timer", True), ("deadline", "deadline", True),
                          ("deadline_processes", "deadline", False))


def bench_sim_messages(ctx: BenchContext) -> dict:
    """sim_node's per-tick message costs, built and serialised as published (in this process): the flown path of
    a whole run republished every visualisation tick (the points of a 32 s and of a 300 s run at every 10th
    tick) against the bounded trail of ``flown_path_points`` poses; the measurement as a second conversion of the
    state against the reuse of the state's message (noise off); the per-tick messages through rclpy's
    conversion against ``ros/wire.py``'s bytes."""
    from collections import deque

    from rclpy.serialization import serialize_message

    from quadpend_sim.ros import adapters as ra

    trail = config.node_parameters(ctx.layers(), "sim_node")["flown_path_points"]
    rng = np.random.default_rng(0)
    stamp = ra.tick_stamp(100, 10_000_000)
    out: dict = {}
    for points in (320, 3000):
        xyz = rng.standard_normal((points, 3))
        out[f"sim_flown_path_whole_run_{points}_points_s"] = _per_call_s(
            lambda xyz=xyz: serialize_message(ra.path_msg(xyz, stamp)), calls=20, blocks=5)
    poses = deque((ra.pose_from_state(rng.standard_normal(16), stamp) for _ in range(trail)), maxlen=trail)
    pose = ra.pose_from_state(rng.standard_normal(16), stamp)

    def bounded() -> None:
        poses.append(pose)  # as sim_node: the newest pose built once, the message holds the trail
        serialize_message(ra.path_from_poses(poses, stamp))

    out[f"sim_flown_path_trail_{trail}_points_s"] = _per_call_s(bounded, calls=200, blocks=5)
    state = rng.standard_normal(16)
    measurement = state.copy()
    common = {"mass1_position": state[:3], "mass2_position": state[:3], "link1_force_on_quadrotor": state[:3],
              "link2_force_on_mass2": state[:3], "tension1_n": 1.0, "tension2_n": 1.0,
              "applied_inputs": state[:4], "rotor_speeds_sq": state[:4], "thrust_saturated": False}
    out["sim_measurement_second_conversion_s"] = _per_call_s(
        lambda: (ra.state_to_msg(state, 1, stamp, **common), ra.state_to_msg(measurement, 1, stamp, **common)),
        calls=300, blocks=15)
    out["sim_measurement_reused_s"] = _per_call_s(
        lambda: (ra.state_to_msg(state, 1, stamp, **common), measurement.tobytes() == state.tobytes()),
        calls=300, blocks=15)
    out.update(_wire_messages(state, common, ctx.layers()))
    return out


def _wire_messages(state: np.ndarray, common: dict, layers: config.Layers) -> dict:
    """The per-tick messages through rclpy's conversion (build + serialize to publish; deserialize + convert
    to take) against ``ros/wire.py``'s bytes (encode; read): VehicleState and the 11-point ReferenceHorizon."""
    from rclpy.serialization import deserialize_message, serialize_message

    from quadpend_msgs.msg import ReferenceHorizon, VehicleState
    from quadpend_sim.reference.preview import fit_horizon, preview_samples
    from quadpend_sim.ros import adapters as ra
    from quadpend_sim.ros import wire

    stamp = ra.tick_stamp(100, 10_000_000)
    fields = {**common, "frame_id": ra.WORLD_FRAME}
    state_bytes = wire.encode_state(state, 100, 1_000_000_000, **fields)
    stack = headless.build_stack(layers, "mpc")
    samples = preview_samples(stack.trajectory, 1.0, stack.horizon.dt_s, stack.horizon.steps)
    points = wire.points_array(samples)
    horizon_bytes = wire.encode_horizon(100, 1_000_000_000, stack.horizon.dt_s, points, ra.WORLD_FRAME)

    def horizon_message() -> ReferenceHorizon:
        msg = ReferenceHorizon(tick=100, dt_s=stack.horizon.dt_s, points=[ra.trajectory_point(*x) for x in samples])
        msg.header.stamp, msg.header.frame_id = stamp, ra.WORLD_FRAME
        return msg

    def horizon_rows(msg: ReferenceHorizon):
        return ra.horizon_to_planar(wire.points_from_messages(msg.points))

    def read_horizon_as_the_outer_node():
        """The points and their spacing, the fit to the loop's horizon, the MPC rows."""
        _, dt_s, points = wire.read_spaced_horizon(horizon_bytes)
        return ra.horizon_to_planar(fit_horizon(points, dt_s, stack.horizon.steps, stack.horizon.dt_s)[0])

    return {
        "msg_state_rclpy_publish_s": _per_call_s(
            lambda: serialize_message(ra.state_to_msg(state, 100, stamp, **common)), calls=300),
        "msg_state_wire_encode_s": _per_call_s(lambda: wire.encode_state(state, 100, 1_000_000_000, **fields)),
        "msg_state_rclpy_take_s": _per_call_s(
            lambda: ra.msg_to_state(deserialize_message(state_bytes, VehicleState)), calls=300),
        "msg_state_wire_read_s": _per_call_s(lambda: wire.read_state(state_bytes)),
        "msg_horizon_rclpy_publish_s": _per_call_s(lambda: serialize_message(horizon_message()), calls=100),
        "msg_horizon_wire_encode_s": _per_call_s(
            lambda: wire.encode_horizon(100, 1_000_000_000, stack.horizon.dt_s, wire.points_array(samples),
                                        ra.WORLD_FRAME)),
        "msg_horizon_rclpy_take_s": _per_call_s(
            lambda: horizon_rows(deserialize_message(horizon_bytes, ReferenceHorizon)), calls=100),
        "msg_horizon_wire_read_s": _per_call_s(read_horizon_as_the_outer_node),
    }


def _ring_node(index: int, hops: int, kind: str, rounds: int, out_path: str) -> None:
    """One process of the bare rclpy ring (``bench_ring``): relay topic ``ring_i`` to ``ring_{i+1}``.

    Process 0 closes the ring, sends ``rounds`` messages one after another and writes the elapsed time.
    """
    import rclpy
    from rclpy.task import Future
    from std_msgs.msg import Int64

    from quadpend_msgs.msg import VehicleState
    from quadpend_sim.ros.node_support import make_executor
    from quadpend_sim.ros.qos import STREAM_QOS

    msg_type = VehicleState if kind == "state" else Int64
    rclpy.init()
    node = rclpy.create_node(f"bench_ring_{index}")
    pub = node.create_publisher(msg_type, f"ring_{(index + 1) % hops}", STREAM_QOS)
    done = Future()
    state = {"n": 0, "started": 0.0}

    def make() -> object:
        msg = msg_type()
        if kind == "state":
            msg.tick = state["n"]
        else:
            msg.data = state["n"]
        return msg

    if index == 0:
        def on_message(msg) -> None:
            state["n"] += 1
            if state["n"] == rounds:
                Path(out_path).write_text(str(time.perf_counter() - state["started"]))
                done.set_result(True)
                return
            pub.publish(make())

        def start() -> None:  # every relay is matched: go
            if pub.get_subscription_count() >= 1 and node.count_publishers(f"ring_{index}") >= 1 \
                    and not state["started"]:
                time.sleep(1.0)  # let the remaining matches of the ring complete
                state["started"] = time.perf_counter()
                pub.publish(make())
                timer.cancel()

        timer = node.create_timer(0.05, start)
    else:
        def on_message(msg) -> None:
            pub.publish(msg)

    node.create_subscription(msg_type, f"ring_{index}", on_message, STREAM_QOS)
    executor = make_executor()
    executor.add_node(node)
    deadline = time.monotonic() + 120.0
    while not done.done() and rclpy.ok() and time.monotonic() < deadline:
        executor.spin_until_future_complete(done, timeout_sec=1.0)
    rclpy.try_shutdown()


def bench_ring(ctx: BenchContext, hops: int = 4, rounds: int = 3200) -> dict:
    """The floor of a lockstep tick: a ring of ``hops`` bare rclpy relay processes, one message in flight,
    with an Int64 and with the VehicleState message, for both executors (same run as the graph)."""
    out: dict = {}
    for executor in ("events", "single"):
        for kind in ("int64", "state"):
            with tempfile.TemporaryDirectory(prefix="quadpend-ring-") as tmp:
                result = Path(tmp) / "elapsed"
                env = dict(os.environ, QUADPEND_EXECUTOR=executor)
                procs = [subprocess.Popen(
                    [sys.executable, "-c", f"import runpy; runpy.run_path({__file__!r})['_ring_node']"
                     f"({i}, {hops}, {kind!r}, {rounds}, {str(result)!r})"],
                    env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for i in range(hops)]
                try:
                    procs[0].wait(timeout=150)
                finally:
                    _stop_processes(procs[1:])
                if result.exists():
                    out[f"ring_{hops}_hops_{kind}_{executor}_per_round_s"] = \
                        _stats([float(result.read_text()) / rounds])
    return out


def _quadpend_command() -> list[str]:
    """The installed ``quadpend`` executable (what a user starts), else the CLI module of this interpreter."""
    exe = shutil.which("quadpend")
    return [exe] if exe else [sys.executable, "-m", "quadpend_control.cli"]


def _timed_process(argv: list[str], env: dict | None = None) -> tuple[float, float, str]:
    """Wall time of one process from start to exit (s), its user + system CPU time (s, less sensitive to
    other jobs than the wall time) and its stdout; a failing process is an error."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} exited {done.returncode}: {done.stderr.strip()[-400:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, done.stdout


def _snippet_times(setup: str, statement: str, runs: int,
                   env_of: Callable[[int], dict] | None = None) -> tuple[dict, dict]:
    """Wall and CPU seconds of ``statement`` after ``setup``, each run in a fresh interpreter (``env_of(i)``:
    run i's environment), as the :func:`_stats` of both."""
    code = (f"import time; {setup}; t, c = time.perf_counter(), time.process_time(); {statement}; "
            "print(time.perf_counter() - t, time.process_time() - c)")
    walls, cpus = [], []
    for i in range(runs):
        env = env_of(i) if env_of is not None else None
        wall, cpu = map(float, _timed_process([sys.executable, "-c", code], env)[2].split())
        walls.append(wall)
        cpus.append(cpu)
    return _stats(walls), _stats(cpus)


#: modules of a headless run whose import time bounds the process start, each timed after numpy
_IMPORTS = ("numba", "scipy.linalg", "osqp", "filterpy.kalman", "yaml")


def bench_process_start(ctx: BenchContext) -> dict:
    """``quadpend headless`` as a whole process: start, imports, the plant's kernels made ready, the 32 s run,
    exit.

    ``*_warm`` runs the plant's default build (the ahead-of-time extension of a built workspace);
    ``*_jit_warm`` the same with ``QUADPEND_PLANT_KERNELS=jit``, numba loading its on-disk cache;
    ``*_cold`` the JIT from an empty cache (``NUMBA_CACHE_DIR`` in a fresh directory), so it includes compiling
    the kernels once. The imports are timed one module per process, after numpy, as the bound of the start;
    ``load_filterpy_kalman_filter_alone_*`` is what the Kalman filter loads instead of ``filterpy.kalman``.
    ``*_cpu_s`` are the same processes' CPU times.
    """
    out: dict = {}
    command = _quadpend_command()
    jit = dict(os.environ, QUADPEND_PLANT_KERNELS="jit")
    for outer in ("mpc", "pd"):
        for label, env in (("warm", None), ("jit_warm", jit)):
            walls, cpus, runs = [], [], []
            for _ in range(ctx.repeats):
                wall, cpu, stdout = _timed_process([*command, "headless", "--outer", outer, "--json",
                                                    *ctx.set_arguments()], env)
                walls.append(wall)
                cpus.append(cpu)
                runs.append(json.loads(stdout)["wall_time_s"])
            out[f"process_headless_{outer}_{label}_s"] = _stats(walls)
            out[f"process_headless_{outer}_{label}_cpu_s"] = _stats(cpus)
            out[f"process_headless_{outer}_{label}_run_part_s"] = _stats(runs)
    cold, cold_cpu = [], []
    for i in range(min(ctx.repeats, 3)):
        cache = ctx.tmp / f"numba-cache-{i}"
        cache.mkdir()
        env = dict(jit, NUMBA_CACHE_DIR=str(cache))
        wall, cpu, _ = _timed_process([*command, "headless", "--outer", "mpc", "--json", *ctx.set_arguments()], env)
        cold.append(wall)
        cold_cpu.append(cpu)
    out["process_headless_mpc_cold_s"] = _stats(cold)
    out["process_headless_mpc_cold_cpu_s"] = _stats(cold_cpu)
    out["numba_compile_once_s"] = _stats([c - out["process_headless_mpc_jit_warm_s"]["median"] for c in cold])
    out["numba_compile_once_cpu_s"] = _stats(
        [c - out["process_headless_mpc_jit_warm_cpu_s"]["median"] for c in cold_cpu])
    # kernels.compile_all() alone under the JIT: from an empty cache (compile and write) and from the warm cache
    # (load); and the import of the kernels from the ahead-of-time extension
    def fresh_cache(i: int) -> dict:
        cache = ctx.tmp / f"numba-compile-{i}"
        cache.mkdir()
        return dict(jit, NUMBA_CACHE_DIR=str(cache))

    for label, runs, env_of in (("numba_compile_all_cold", min(ctx.repeats, 3), fresh_cache),
                                ("numba_cache_load", ctx.repeats, lambda i: jit)):
        out[f"{label}_s"], out[f"{label}_cpu_s"] = _snippet_times(
            "from quadpend_sim.physics import kernels", "kernels.compile_all()", runs, env_of)
    out["load_aot_kernels_after_numpy_s"], out["load_aot_kernels_after_numpy_cpu_s"] = _snippet_times(
        "import numpy", "from quadpend_sim.physics import kernels; assert kernels.BUILD == 'aot'", ctx.repeats)
    floor, floor_cpu = [], []
    for _ in range(ctx.repeats):
        wall, cpu, _ = _timed_process([sys.executable, "-c", "import numpy"])
        floor.append(wall)
        floor_cpu.append(cpu)
    out["process_python_numpy_s"] = _stats(floor)
    out["process_python_numpy_cpu_s"] = _stats(floor_cpu)
    for module in _IMPORTS:
        key = f"import_{module.replace('.', '_')}_after_numpy"
        out[f"{key}_s"], out[f"{key}_cpu_s"] = _snippet_times("import numpy", f"import {module}", ctx.repeats)
    # what a Kalman-filter run loads of filterpy instead of the package above: its kalman_filter module alone
    # (after scipy.linalg, which filterpy.common imports and an MPC run loads for its linearisation anyway)
    out["load_filterpy_kalman_filter_alone_s"], out["load_filterpy_kalman_filter_alone_cpu_s"] = _snippet_times(
        "import scipy.linalg; from quadpend_control.controllers import estimator",
        "estimator._filterpy_kalman_filter()", ctx.repeats)
    return out


#: Every benchmark: (name for --only, function, needs the node graph). Adding one is one line here.
BENCHMARKS: list[tuple[str, Callable[[BenchContext], dict], bool]] = [
    ("mpc_solves", bench_mpc_solves, False),
    ("mpc_peers", bench_mpc_peers, False),
    ("headless", bench_headless, False),
    ("process_start", bench_process_start, False),
    ("graph", bench_graph, True),
    ("ring", bench_ring, True),
    ("recorded", bench_recorded, True),
    ("swingfree_node", bench_swingfree_node, True),
    ("realtime", bench_realtime, True),
    ("realtime_composed", bench_realtime_composed, True),
    ("realtime_control", bench_realtime_control, True),
    ("realtime_unobserved", bench_realtime_unobserved, True),
    ("realtime_floor", bench_realtime_floor, True),
    ("sweep_backends", bench_sweep_backends, False),
    ("viewer", bench_viewer, True),
    ("viewer_composed", bench_viewer_composed, True),
    ("viewer_frames", bench_viewer_frames, False),
    ("sim_messages", bench_sim_messages, True),
    ("long_lockstep", bench_long_lockstep, True),
    ("long_lockstep_composed", bench_long_lockstep_composed, True),
    ("long_realtime", bench_long_realtime, True),
]
#: minutes each: run only with ``--long`` or when named by ``--only``
LONG_BENCHMARKS = ("long_lockstep", "long_lockstep_composed", "long_realtime")


def _print(results: dict) -> None:
    for name, value in results.items():
        if name in ("machine", "configuration"):
            continue
        if "median" in value:
            scale, unit = (1e6, "us") if value["median"] < 1e-4 else (1e3, "ms")
            print(f"{name:52s} median {value['median'] * scale:9.3f} {unit}  "
                  f"p99 {value['p99'] * scale:9.3f} {unit}  "
                  f"min-max {value['min'] * scale:.3f}-{value['max'] * scale:.3f} {unit}  (n={value['n']})")
        else:
            print(f"{name:52s} {value}")


def _print_summary(results: dict) -> None:
    """Real-time factors and same-run ratios of what was measured."""
    median = {name: value["median"] for name, value in results.items()
              if isinstance(value, dict) and "median" in value}
    rk4 = median.get("headless_mpc_rk4_s")
    if rk4 is not None:
        euler = median["headless_mpc_euler_s"]
        print(f"headless MPC-PD 32 s run: {32.0 / rk4:.0f}x real time (RK4), "
              f"{32.0 / euler:.0f}x (Euler plant), "
              f"{32.0 / median['headless_mpc_osqp_every_solve_rk4_s']:.0f}x (OSQP on every solve), "
              f"{32.0 / median['headless_mpc_sparse_qp_rk4_s']:.0f}x (OSQP on every solve, sparse to eps 1e-5)")
    warm = median.get("mpc_solve_warm_s")
    if warm is not None:
        as_flown = median["mpc_solve_closed_form_first_s"]
        print(f"MPC solve median, as flown (closed form first): {as_flown * 1e6:.1f} us, "
              f"OSQP on every solve: {warm * 1e6:.1f} us")
    if warm is not None and "mpc_solve_unconstrained_clip_s" in median:
        print(f"MPC solve medians / OSQP warm: cold {median['mpc_solve_cold_s'] / warm:.2f}, "
              f"unconstrained+clip {median['mpc_solve_unconstrained_clip_s'] / warm:.2f}, "
              f"dense scipy SLSQP {median['mpc_solve_dense_scipy_slsqp_s'] / warm:.1f}")
    for outer in ("mpc", "pd"):
        if f"process_headless_{outer}_warm_s" in median:
            process = median[f"process_headless_{outer}_warm_s"]
            print(f"quadpend headless --outer {outer} process: {process:.3f} s "
                  f"(run {median[f'process_headless_{outer}_warm_run_part_s']:.3f} s of it)")
    for executor in ("events", "single", "composed"):
        run = median.get(f"graph_lockstep_mpc_{executor}_run_s")
        if run is not None:
            ratio = f", graph / headless = {run / rk4:.0f}" if rk4 is not None else ""
            shape = "composed, one process" if executor == "composed" else f"{executor} executor"
            print(f"lockstep graph ({shape}), tick 0 to end: {32.0 / run:.1f}x real time{ratio}")
    for mode in ("processes", "composed"):
        speed = results.get(f"long_lockstep_300s_{mode}_speed")
        bag = results.get(f"long_lockstep_{mode}_bag_mb_per_sim_minute")
        if speed is not None and bag is not None:
            print(f"300 s lockstep ({mode}): first minute {speed['first_minute_x_real_time']:.1f}x, last minute "
                  f"{speed['last_minute_x_real_time']:.1f}x real time (last/first wall "
                  f"{speed['last_over_first_wall']:.2f}); bag {bag['32s']:.2f} -> {bag['300s']:.2f} MB per "
                  f"simulated minute (300 s / 32 s = {bag['long_over_short']:.2f})")
    for prefix, layout in (("realtime", "one process per node"), ("realtime_composed", "composed"),
                           ("realtime_control", "control path composed")):
        summary = results.get(f"{prefix}_sim_node_clock")
        if summary:
            nan = float("nan")
            print(f"32 s realtime ({layout}): tick period error p99 at sim_node "
                  f"{summary.get('tick_period_error_p99_s', nan) * 1e3:.2f} ms (bare rclpy timer alone in a process "
                  f"{results[f'{prefix}_bare_timer_process_period_error_s']['p99'] * 1e3:.2f} ms); state -> command "
                  f"latency at sim_node p50 / p99 {summary.get('command_latency_p50_s', nan) * 1e3:.2f} / "
                  f"{summary.get('command_latency_p99_s', nan) * 1e3:.2f} ms")
    for layout in ("processes", "composed", "control"):
        summary = results.get(f"realtime_unobserved_{layout}_sim_node_clock")
        if summary:
            nan = float("nan")
            print(f"32 s realtime ({layout}, no listener): state -> command latency at sim_node p50 / p99 "
                  f"{summary.get('command_latency_p50_s', nan) * 1e3:.2f} / "
                  f"{summary.get('command_latency_p99_s', nan) * 1e3:.2f} ms, tick period error p99 "
                  f"{summary.get('tick_period_error_p99_s', nan) * 1e3:.2f} ms")
    arms = ("alone", "with_readers", "with_readers_and_listener")
    floor = [results.get(f"realtime_floor_{arm}_state_to_inputs_latency_s") for arm in arms]
    if all(floor):
        print("latency floor (the exchange with no work in it), p50 / p99: alone "
              f"{floor[0]['median'] * 1e3:.2f} / {floor[0]['p99'] * 1e3:.2f} ms, with the graph's other readers "
              f"{floor[1]['median'] * 1e3:.2f} / {floor[1]['p99'] * 1e3:.2f} ms, and the listener besides "
              f"{floor[2]['median'] * 1e3:.2f} / {floor[2]['p99'] * 1e3:.2f} ms")
    for variant, clock, composed in REALTIME_120S_VARIANTS:
        summary = results.get(f"realtime_120s_{variant}_sim_node_clock")
        if summary:
            error = results[f"realtime_120s_{variant}_state_period_error_s"]
            bare = results[f"realtime_120s_{variant}_bare_timer_period_error_s"]
            ended = "" if not summary.get("exit_code") else \
                f" (ended early: {results[f'realtime_120s_{variant}_run_end']['message'][-160:]})"
            alone = results[f"realtime_120s_{variant}_bare_timer_process_period_error_s"]
            nan = float("nan")
            layout = "composed" if composed else "one process per node"
            print(f"120 s realtime ({clock} clock, {layout}){ended}: {summary.get('late_ticks', 0):.0f} late "
                  f"ticks, worst {summary.get('worst_lateness_s', nan) * 1e3:.1f} ms, drift "
                  f"{summary.get('drift_s', nan) * 1e3:.1f} ms; tick period error p99 at sim_node "
                  f"{summary.get('tick_period_error_p99_s', nan) * 1e3:.2f} ms (bare rclpy timer alone in a "
                  f"process {alone['p99'] * 1e3:.2f} ms); state -> command latency at sim_node p50 / p99 "
                  f"{summary.get('command_latency_p50_s', nan) * 1e3:.2f} / "
                  f"{summary.get('command_latency_p99_s', nan) * 1e3:.2f} ms; received by the bench's listener: "
                  f"period error p99 {error['p99'] * 1e3:.2f} ms (bare timer beside it {bare['p99'] * 1e3:.2f} ms)")


def bench_command(argv: list[str]) -> int:
    names = [name for name, _, _ in BENCHMARKS]
    parser = argparse.ArgumentParser(prog="quadpend bench", description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-graph", action="store_true", help="skip every node-graph benchmark")
    parser.add_argument("--long", action="store_true",
                        help=f"also the long runs ({', '.join(LONG_BENCHMARKS)}: minutes each)")
    parser.add_argument("--only", default=None, metavar="NAME[,NAME]",
                        help=f"run only these benchmarks ({', '.join(names)})")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the raw numbers")
    parser.add_argument("--compare", type=Path, default=None, metavar="OLD", help="print ratios new / OLD")
    parser.add_argument("--set", action="append", default=[], metavar="K=V", dest="overrides",
                        help="change a key of every benchmark's configuration (as quadpend run --set); repeatable; "
                             "recorded in the JSON file")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        print(f"quadpend bench: --repeats must be >= 1, got {args.repeats}", file=sys.stderr)
        return 1
    if args.only is None:
        selected = [n for n in names if args.long or n not in LONG_BENCHMARKS]
    else:
        selected = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in selected if n not in names]
    if unknown or not selected:
        print(f"quadpend bench: --only must name benchmarks among {', '.join(names)}, got {args.only!r}",
              file=sys.stderr)
        return 1
    old = None
    if args.compare is not None:
        try:
            old = json.loads(args.compare.read_text())
        except (OSError, ValueError) as error:
            print(f"quadpend bench: cannot read {args.compare}: {error}", file=sys.stderr)
            return 1
    if args.json is not None and not args.json.parent.is_dir():
        print(f"quadpend bench: the directory of --json {args.json} does not exist", file=sys.stderr)
        return 1
    try:  # every section a --set changes, and the MPC-PD run's, before any benchmark
        headless.check_settings(config.load_config((), args.overrides), "mpc")
    except QuadpendError as error:
        print(f"quadpend bench: {error}", file=sys.stderr)
        return 1
    results = {"machine": {"python": platform.python_version(), "processor": platform.processor(),
                           "cpus": os.cpu_count(), "load_average_1_5_15": list(os.getloadavg()),
                           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())},
               "configuration": {"set": list(args.overrides)}}
    if args.json is not None:  # before any benchmark: a file that cannot be written stops it, not its end
        try:
            args.json.write_text(json.dumps(results, indent=2))
        except OSError as error:
            print(f"quadpend bench: cannot write --json {args.json}: {error.strerror or error}", file=sys.stderr)
            return 1
    with tempfile.TemporaryDirectory(prefix="quadpend-bench-") as tmp:
        for name, function, needs_graph in BENCHMARKS:
            if name in selected and not (needs_graph and args.no_graph):
                scratch = Path(tmp) / name
                scratch.mkdir()
                results.update(function(BenchContext(args.repeats, scratch, tuple(args.overrides))))
                if args.json is not None:  # after each benchmark: a later one that fails loses nothing
                    args.json.write_text(json.dumps(results, indent=2))
    results["machine"]["load_average_after_1_5_15"] = list(os.getloadavg())
    _print(results)
    _print_summary(results)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
        print(f"quadpend bench: wrote {args.json}")
    if old is not None:
        for name, value in results.items():
            if name in old and isinstance(value, dict) and "median" in value and "median" in old[name]:
                print(f"{name:52s} new/old median {value['median'] / old[name]['median']:.3f}")
    return 0
