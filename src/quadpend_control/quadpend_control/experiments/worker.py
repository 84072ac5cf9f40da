"""The sweep worker: one headless run of a resolved configuration -> status, reason, metrics.

It is ``quadpend headless`` without the command line (``headless.build_stack`` + ``run`` + ``metrics``), so
a sweep row equals the metrics ``quadpend headless --json`` prints for the same configuration. The
headless runner applies sim_node's guards (``quadpend_sim.guards``), so a run that the graph would have
ended with exit 3 ends there too and is marked ``diverged`` with the limit it crossed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from quadpend_control.runner import headless
from quadpend_sim.errors import QuadpendError
from quadpend_sim.settings import config

STATUSES = ("ok", "diverged", "error")


@dataclass(frozen=True)
class RunOutcome:
    status: str                      # one of STATUSES
    reason: str                      # "" when ok; one line otherwise
    metrics: dict[str, Any]          # metric name -> value (None where not computable)
    wall_time_s: float               # build + run + metrics, in the worker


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
        log = headless.run(stack)
        reason = (log.diverged or "").removeprefix("diverged: ")
        metrics["mpc_failures"] = log.mpc_failures
        metrics["estimator_resets"] = log.estimator_resets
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
