"""Headless runner: the node graph's algorithms composed in one process, without ROS.

It runs the tick of docs/architecture.md with the very objects the nodes build from the same
configuration (``SimulationCore`` of sim_node, the trajectory and preview of trajectory_node, the outer
loop of mpc_node / pd_position_node, ``AttitudePD`` of pd_attitude_node) and the same guards
(:mod:`quadpend_sim.guards`: command validation and stale-command fail-safe, divergence limits, the Kalman
consistency guard), so a lockstep graph run and a headless run agree to the last bit, also when a guard
trips; it is the oracle of the graph tests and the fast batch runner.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quadpend_control.controllers import registry
from quadpend_control.controllers.outer_loop import bad_setpoint, build_failure, step_failure
from quadpend_control.controllers.pd_attitude import AttitudePD
from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_control.settings import PdAttitudeNodeParameters
from quadpend_sim.errors import ConfigError, DivergenceError, QuadpendError
from quadpend_sim.guards import CommandGuard, check_divergence
from quadpend_sim.metrics import RunMetrics, compute_metrics
from quadpend_sim.physics.simulation import SimulationCore
from quadpend_sim.reference.preview import run_preview
from quadpend_sim.reference.trajectory import ParabolaTrajectory
from quadpend_sim.runtime import single_threaded_blas
from quadpend_sim.settings import config
from quadpend_sim.settings.schema import DivergenceLimits, HorizonSettings, SimNodeParameters, TrajectoryNodeParameters


@dataclass
class RunLog:
    """Per-tick series of one run; index k is tick k (states 0..K, commands 0..K-1)."""

    outer: str
    time_s: np.ndarray            # (K+1,)
    state: np.ndarray             # (K+1, 16)
    applied_inputs: np.ndarray    # (K+1, 4) inputs in effect when the state was reached
    saturated: np.ndarray         # (K+1,) bool
    link1_on_quad_n: np.ndarray   # (K+1, 3)
    reference: np.ndarray         # (K+1, 3) position reference
    setpoint: np.ndarray          # (K, 4) thrust (N), roll, pitch, yaw (rad)
    command: np.ndarray           # (K, 4) U1-U4 commanded
    mpc_solve_time_s: np.ndarray  # (K,) NaN on ticks without a solve
    mpc_failures: int
    wall_time_s: float
    diverged: str | None = None  # sim_node's divergence message; the log ends at the diverged state
    estimator_resets: int = 0     # Kalman filter re-initialisations by the estimator guard


@dataclass
class Stack:
    """Everything one run needs, built from configuration layers."""

    outer_name: str
    sim: SimulationCore
    sim_settings: SimNodeParameters
    divergence: DivergenceLimits
    trajectory: ParabolaTrajectory
    horizon: HorizonSettings
    outer: Any
    inner: AttitudePD


def build_stack(layers: config.Layers, outer: str) -> Stack:
    """Build the run's objects exactly as the nodes do from their sections of ``layers``."""
    spec = registry.get(outer)  # an unknown name stops here, listing the registered ones
    outer_settings = registry.settings(layers, outer)
    try:
        loop: Any = spec.build(outer_settings)
    except QuadpendError:
        raise
    except Exception as error:  # a plug-in's bug: one line naming the loop, not a traceback
        raise build_failure(outer, error) from error
    sim_settings = SimNodeParameters.from_params(config.node_parameters(layers, "sim_node"))
    sim = SimulationCore.from_settings(sim_settings)
    divergence = sim_settings.divergence
    trajectory_settings = TrajectoryNodeParameters.from_params(config.node_parameters(layers, "trajectory_node"))
    trajectory = ParabolaTrajectory(trajectory_settings)
    horizon = trajectory_settings.horizon
    outer_horizon = registry.previewed_horizon(loop, outer_settings)
    if outer_horizon is not None and outer_horizon != horizon:
        # a running graph fits the preview while the two differ (``ros2 param set`` on one node); a configuration
        # that sets them apart is a mistake, refused here and so before any node of a graph starts
        raise ConfigError(
            f"{spec.section} previews horizon.steps {outer_horizon.steps}, horizon.dt_s {outer_horizon.dt_s} but "
            f"trajectory_node publishes {horizon.steps}, {horizon.dt_s}: give both nodes the same horizon.* (set it "
            "once for every node, --set horizon.steps=N, with no per-node horizon keys)")
    inner_settings = PdAttitudeNodeParameters.from_params(config.node_parameters(layers, "pd_attitude_node"))
    check_one_clock({"sim_node": sim_settings, "trajectory_node": trajectory_settings,
                     spec.section: outer_settings, "pd_attitude_node": inner_settings})
    inner = AttitudePD.from_settings(inner_settings)
    check_changed_sections(layers, used=(*_RUN_SECTIONS, spec.section))
    return Stack(outer, sim, sim_settings, divergence, trajectory, horizon, loop, inner)


#: the sections a run reads besides its outer loop's, with their models (:func:`build_stack` builds them)
_RUN_SECTIONS = {"sim_node": SimNodeParameters, "trajectory_node": TrajectoryNodeParameters,
                 "pd_attitude_node": PdAttitudeNodeParameters}


def check_settings(layers: config.Layers, outer: str) -> None:
    """ConfigError naming the bad value unless every section a run of ``outer`` reads passes its model, and the
    changed sections it does not read too (as :func:`build_stack` checks them), without building anything (about
    0.4 ms): what a sweep checks of each of its runs before it flies any. What only a build finds (the plant of
    ``plant_overrides``, the outer loop's preview against trajectory_node's horizon) is left to the run."""
    spec = registry.get(outer)
    settings = {spec.section: registry.settings(layers, outer)}
    for name, model in _RUN_SECTIONS.items():
        settings[name] = model.from_params(config.node_parameters(layers, name))
    check_one_clock(settings)
    check_changed_sections(layers, used=(*_RUN_SECTIONS, spec.section))


def check_one_clock(settings: dict[str, Any]) -> None:
    """ConfigError unless every node of the run has the same ``tick_s`` and ``clock_mode``: a per-node value
    (``--set pd_attitude_node.tick_s=0.02``) would differentiate or end the run on another clock than the
    plant's, so it is refused as a per-node horizon is."""
    for key in ("tick_s", "clock_mode"):
        values = {node: getattr(model, key) for node, model in settings.items()}
        if len(set(values.values())) > 1:
            given = ", ".join(f"{node} {value!r}" for node, value in values.items())
            raise ConfigError(f"{key} differs between the nodes of the run ({given}): set it once for every "
                              f"node (--set {key}=...), with no per-node {key}")


def check_changed_sections(layers: config.Layers, used: tuple[str, ...]) -> None:
    """Validate each section outside ``used`` that an overlay or a ``--set`` item changed (ConfigError naming it):
    a bad value there is a mistake even when this run does not read it (``--set pd_position_node.thrust_mass=x``
    in an MPC-PD run). The base file's own sections are valid and stay unbuilt (schema.Settings builds a model on
    first use)."""
    from quadpend_control.settings import NODE_MODELS

    models = {**NODE_MODELS, **{spec.section: spec.model for spec in registry.outer_loops().values()}}
    for name, section in layers.items():
        if name in used or name not in models:
            continue
        if any(origin.layer > 0 for origin in config.origins_of(section).values()):
            models[name].from_params(config.node_parameters(layers, name))


def run(stack: Stack) -> RunLog:
    """Fly one run tick by tick (docs/architecture.md, "One tick").

    The per-tick path reads the simulator's outputs in place (``SimulationCore.current``) and writes them
    straight into the log's preallocated rows; the references of every tick are sampled before the first
    (:func:`~quadpend_sim.reference.preview.run_preview`); only the controllers allocate.
    """
    single_threaded_blas()  # as every node of the graph does (quadpend_sim.runtime)
    sim, trajectory, outer, inner = stack.sim, stack.trajectory, stack.outer, stack.inner
    tick_s = stack.sim_settings.tick_s
    final = stack.sim_settings.final_tick
    steps, dt = stack.horizon.steps, stack.horizon.dt_s
    solve_every = getattr(outer, "steps_per_solve", 1)
    needs_preview = getattr(outer, "uses_preview", True)  # only the MPC reads the reference beyond row 0
    state = np.empty((final + 1, 16))
    applied = np.empty((final + 1, 4))
    saturated = np.zeros(final + 1, dtype=bool)
    link1 = np.empty((final + 1, 3))
    setpoints = np.empty((final, 4))
    commands = np.empty((final, 4))
    solve_times = np.full(final, np.nan)
    rows = np.zeros((steps + 1, 8))
    failures = 0
    command_guard = CommandGuard(sim.vehicle.hover_thrust_n, stack.sim_settings.stale_command_ticks)
    diverged = None
    before = getattr(outer, "last_result", None)
    started = time.perf_counter()
    # every tick's reference at once: the same floats as trajectory_node's per-tick preview
    preview = run_preview(trajectory, tick_s, final, dt, steps if needs_preview else 0, solve_every)
    reference = preview.position
    reference_xz = reference[:, ::2].tolist()
    # bound methods and tables as locals: the loop body runs 3200 times a 32 s run
    current, advance, outer_step, inner_step = sim.current, sim.advance, outer.step, inner.step
    offer, applied_command = command_guard.offer, command_guard.applied
    horizon, row0, accel_xz, limits = preview.horizon, preview.row0, preview.acceleration_xz, stack.divergence
    for tick in range(final + 1):
        out = current()
        state[tick] = out.state
        applied[tick] = out.applied_inputs
        saturated[tick] = out.saturated
        link1[tick] = out.link1_on_quad_n
        if tick == final:
            break
        if needs_preview and tick % solve_every == 0:
            rows[:] = horizon[tick // solve_every]
        else:
            rows[0] = row0[tick]
        try:
            setpoint = outer_step(tick, out.measurement, rows, accel_xz[tick])
        except Exception as error:  # a plug-in's bug: one line naming the loop and the tick, not a traceback
            raise step_failure(stack.outer_name, tick, error) from error
        if not isinstance(setpoint, AttitudeSetpoint):
            raise bad_setpoint(stack.outer_name, tick, setpoint)
        result = getattr(outer, "last_result", None)
        if result is not before:
            solve_times[tick] = result.solve_time_s
            failures += 0 if result.solved else 1
            before = result
        command = inner_step(setpoint, out.measurement)
        setpoints[tick] = (setpoint.thrust_n, setpoint.roll_rad, setpoint.pitch_rad, setpoint.yaw_rad)
        commands[tick] = command
        offer(tick, command)
        advance(applied_command(tick))
        try:
            check_divergence(sim, limits, reference_xz[tick])
        except DivergenceError as error:
            diverged, final = f"diverged: {error}", tick + 1  # record the diverged state, then stop
    wall = time.perf_counter() - started
    n = final + 1
    guard = getattr(stack.outer, "guard", None)
    return RunLog(stack.outer_name, np.arange(n) * tick_s, state[:n], applied[:n], saturated[:n], link1[:n],
                  reference[:n], setpoints[:final], commands[:final], solve_times[:final], failures, wall,
                  diverged, guard.resets if guard is not None else 0)


def run_config(overlays: list[Path] | tuple = (), overrides: list[str] | tuple = (), outer: str = "mpc",
               base: Path | None = None) -> RunLog:
    """Load ``base`` (default config/paper.yaml) + overlays + ``--set`` overrides and fly one run."""
    layers = config.load_config(overlays, overrides, base)
    return run(build_stack(layers, outer))


def metrics(log: RunLog, trajectory: ParabolaTrajectory) -> RunMetrics:
    """The metrics table row of a run (T1z is the vertical link-1 force on m1, the paper's Fig. 9 sign)."""
    return compute_metrics(
        time_s=log.time_s, x_m=log.state[:, 0], z_m=log.state[:, 2], pitch_rad=log.state[:, 4],
        theta1_rad=log.state[:, 6], theta2_rad=log.state[:, 7], thrust_n=log.applied_inputs[:, 0],
        saturated=log.saturated, t1z_n=-log.link1_on_quad_n[:, 2], x_ref_m=log.reference[:, 0],
        z_ref_m=log.reference[:, 2], path=trajectory,
        mpc_solve_time_s=log.mpc_solve_time_s if np.isfinite(log.mpc_solve_time_s).any() else None)
