"""The sweep worker: one headless run of a resolved configuration -> status, reason, metrics.

It is ``quadpend headless`` without the command line (``headless.build_stack`` + ``run`` + ``metrics``), so
a sweep row equals the metrics ``quadpend headless --json`` prints for the same configuration. The
headless runner does not stop a run that blows up; the worker applies sim_node's ``divergence.*`` limits
to the flown series afterwards, so a run that the graph would have ended with exit 3 is marked
``diverged`` with the first limit crossed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from quadpend_sim.errors import QuadpendError
from quadpend_sim.physics.simulation import DivergenceLimits
from quadpend_sim.settings import config

from quadpend_control.runner import headless

STATUSES = ("ok", "diverged", "error")


@dataclass(frozen=True)
class RunOutcome:
    status: str                      # one of STATUSES
    reason: str                      # "" when ok; one line otherwise
    metrics: dict[str, Any]          # metric name -> value (None where not computable)
    wall_time_s: float               # build + run + metrics, in the worker


def first_divergence(log: headless.RunLog, limits: DivergenceLimits, tick_s: float) -> str:
    """The first sim_node divergence limit the run crossed, as sim_node words it, or ``""``.

    Checks every tick's state, like ``SimulationCore.check_divergence`` after each advance (the position
    error against the reference of the same tick).
    """
    state = log.state
    bad = []  # (tick, message)
    finite = np.isfinite(state).all(axis=1)
    if not finite.all():
        tick = int(np.argmin(finite))
        bad.append((tick, f"state is not finite at tick {tick}"))
        state = state[:tick]
    for index, name in ((6, "theta1"), (7, "theta2")):
        over = np.flatnonzero(np.abs(state[:, index]) > limits.max_pendulum_angle_rad)
        if over.size:
            tick = int(over[0])
            bad.append((tick, f"{name} = {state[tick, index]:.3f} rad beyond the limit "
                              f"{limits.max_pendulum_angle_rad} rad at t = {tick * tick_s:.2f} s"))
    tilt = np.max(np.abs(state[:, 3:5]), axis=1) if len(state) else np.empty(0)
    over = np.flatnonzero(tilt > limits.max_tilt_rad)
    if over.size:
        tick = int(over[0])
        bad.append((tick, f"tilt {tilt[tick]:.3f} rad beyond the limit {limits.max_tilt_rad} rad "
                          f"at t = {tick * tick_s:.2f} s"))
    if limits.max_saturated_ticks > 0:
        run = 0
        for tick, saturated in enumerate(log.saturated[: len(state)]):
            run = run + 1 if saturated else 0
            if run >= limits.max_saturated_ticks:
                bad.append((tick, f"thrust saturated for {run} consecutive ticks (limit "
                                  f"{limits.max_saturated_ticks}) at t = {tick * tick_s:.2f} s"))
                break
    reference = log.reference[: len(state)]
    error = np.hypot(state[:, 0] - reference[:, 0], state[:, 2] - reference[:, 2])
    over = np.flatnonzero(error > limits.max_position_error_m)
    if over.size:
        tick = int(over[0])
        bad.append((tick, f"position error {error[tick]:.2f} m beyond the limit "
                          f"{limits.max_position_error_m} m at t = {tick * tick_s:.2f} s"))
    return min(bad)[1] if bad else ""


def _clean(value: Any) -> Any:
    """NaN/inf metrics become None (Parquet null), so a column never mixes numbers and sentinels."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def run_layers(outer: str, layers: config.Layers) -> RunOutcome:
    """Fly one configuration; never raises for a problem of the run itself (it becomes the status)."""
    started = time.perf_counter()
    metrics: dict[str, Any] = {}
    try:
        stack = headless.build_stack(layers, outer)
        limits = config.build(DivergenceLimits, config.node_parameters(layers, "sim_node"), "divergence.")
        log = headless.run(stack)
        reason = first_divergence(log, limits, stack.sim_settings.tick_s)
        metrics["mpc_failures"] = log.mpc_failures
        try:
            metrics.update(headless.metrics(log, stack.trajectory).to_dict())
        except QuadpendError as error:  # non-finite series: no metrics, the divergence says why
            reason = reason or str(error)
        status = "diverged" if reason else "ok"
    except QuadpendError as error:
        status, reason = "error", str(error).splitlines()[0]
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as error:
        # numerical blow-ups inside a run (overflow, singular matrices) end that run, not the sweep
        first_line = str(error).splitlines()[0] if str(error) else ""
        status, reason = "error", f"{type(error).__name__}: {first_line}"
    return RunOutcome(status, reason, {k: _clean(v) for k, v in metrics.items()},
                      time.perf_counter() - started)


def run_task(task) -> tuple[str, RunOutcome]:
    """Pool / Ray entry point: ``(run_id, outcome)`` of a :class:`~.spec.RunTask`."""
    return task.run_id, run_layers(task.outer, task.layers)
