"""The realtime tick: a dedicated thread that sleeps to absolute deadlines, and the lateness it measured. No rclpy.
(foxglove_bridge_node's sample period runs on one too, with no catch-up: a thread's sleep costs less CPU than an
executor's timer event.)

An rclpy timer re-arms from the executor's wake-up, so every late callback delays the ones after it, and the run
drifts behind the wall clock (a 120 s run ended 2.2 s behind). Here deadline k is ``t0 + k * period`` on the
monotonic clock, fixed when tick 0 starts: a late tick makes the next sleep shorter, never the schedule later, and
a tick a period or more late runs the missed ones back to back, so the plant keeps every tick and the wall clock.

Up to ``max_catchup_ticks``: a process descheduled for longer (an overloaded machine) would otherwise run that
many ticks open loop, faster than the controllers answer, and fly the vehicle into the ground. Beyond it the
schedule slips to the present (counted in ``slips``; the drift behind the wall clock then grows and is reported).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

HISTOGRAM_BIN_S = 1e-5  # resolution of the duration histograms
HISTOGRAM_BINS = 20000  # up to 0.2 s; longer durations land in the last bin (the exact worst is kept)


class DurationHistogram:
    """Durations (s) counted in ``HISTOGRAM_BIN_S`` bins: quantiles of a run of any length in O(1) memory."""

    def __init__(self) -> None:
        self.counts = np.zeros(HISTOGRAM_BINS, dtype=np.int64)
        self.worst_s = 0.0

    def add(self, duration_s: float) -> None:
        self.counts[min(max(int(duration_s / HISTOGRAM_BIN_S), 0), HISTOGRAM_BINS - 1)] += 1
        if duration_s > self.worst_s:
            self.worst_s = duration_s

    @property
    def n(self) -> int:
        return int(self.counts.sum())

    def quantile_s(self, q: float) -> float:
        """The ``q`` quantile, rounded up to a bin edge and capped at the worst; 0 when empty."""
        cumulative = np.cumsum(self.counts)
        if cumulative[-1] == 0:
            return 0.0
        index = int(np.searchsorted(cumulative, q * cumulative[-1]))
        return min((index + 1) * HISTOGRAM_BIN_S, self.worst_s)

    def text(self) -> str:
        """'p50 A p99 B worst C ms' (the form of sim_node's summary)."""
        return (f"p50 {self.quantile_s(0.5) * 1e3:.2f} p99 {self.quantile_s(0.99) * 1e3:.2f} worst "
                f"{self.worst_s * 1e3:.2f} ms")


@dataclass
class Lateness:
    """What the ticks' start times say against their deadlines (s).

    A tick is late when it starts more than half a period after its deadline.
    ``drift_s`` is the last tick's start minus its deadline on the schedule of tick 0 (slips included): how far the
    simulated time is behind the wall clock. The period error of a tick is ``|start - previous start - period|``.
    """

    period_s: float
    ticks: int = 0
    late_ticks: int = 0
    worst_lateness_s: float = 0.0
    drift_s: float = 0.0
    slips: int = 0
    period_error: DurationHistogram = field(default_factory=DurationHistogram)
    previous_start_s: float | None = None

    def record(self, deadline_s: float, started_s: float, slipped_s: float = 0.0) -> None:
        """Tick started at ``started_s`` for ``deadline_s`` of the current schedule, ``slipped_s`` behind tick 0's."""
        lateness = started_s - deadline_s
        self.ticks += 1
        self.drift_s = lateness + slipped_s
        if lateness > self.worst_lateness_s:
            self.worst_lateness_s = lateness
        if lateness > 0.5 * self.period_s:
            self.late_ticks += 1
        if self.previous_start_s is not None:
            self.period_error.add(abs(started_s - self.previous_start_s - self.period_s))
        self.previous_start_s = started_s


@dataclass
class TimerSchedule:
    """The schedule of an rcl timer, on which ``lateness`` records each tick (sim_node's ``timer`` clock).

    Each tick is measured against rcl's own deadline for its call (``TimerInfo.expected_call_time``), and tick 0's
    deadline is ``start_s``. rcl keeps a timer's phase and runs no backlog: after a call a period or more late it
    skips the periods missed, so tick k's deadline is ``start_s + (k + skipped) * period_s``. A call whose deadline
    shows more skipped periods than the one before is a schedule slip, counted in ``lateness.slips`` and in the
    drift, as the deadline clock's slips are; measured against ``start_s + k * period_s`` instead, one skip made
    every later tick of the run count as late.
    """

    period_s: float
    start_s: float
    lateness: Lateness
    skipped: int = 0  # the periods rcl skipped so far

    def record(self, tick: int, deadline_s: float, started_s: float) -> None:
        """Tick ``tick``, due at rcl's ``deadline_s`` (the steady clock, s), started at ``started_s``."""
        skipped = round((deadline_s - self.start_s) / self.period_s) - tick
        if skipped > self.skipped:
            self.lateness.slips += 1
            self.skipped = skipped
        self.lateness.record(deadline_s, started_s, self.skipped * self.period_s)


def set_fifo_priority(priority: int) -> str:
    """Put the calling thread under SCHED_FIFO at ``priority`` (1-99); '' on success, else the reason.

    Linux needs CAP_SYS_NICE or an RLIMIT_RTPRIO (``ulimit -r``) of at least ``priority``.
    """
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO is not available on this platform"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as error:
        return (f"SCHED_FIFO priority {priority} refused ({error.strerror or error}); needs CAP_SYS_NICE or "
                f"RLIMIT_RTPRIO >= {priority}")
    return ""


class DeadlineClock:
    """Calls ``tick()`` from its own thread at ``t0 + k * period_s``, k = 0, 1, ... until ``stop()`` or until
    ``tick()`` returns False.

    ``fifo_priority`` > 0 asks for SCHED_FIFO on the thread (:func:`set_fifo_priority`); the outcome is in
    ``scheduling`` ('SCHED_OTHER', 'SCHED_FIFO N' or the refusal's reason).
    """

    def __init__(self, period_s: float, tick: Callable[[], bool], fifo_priority: int = 0,
                 name: str = "deadline-clock", max_catchup_ticks: int = 1 << 30) -> None:
        self.period_s = float(period_s)
        self.max_catchup_ticks = int(max_catchup_ticks)
        self.lateness = Lateness(self.period_s)
        self.scheduling = "SCHED_OTHER"
        self._tick = tick
        self._priority = int(fifo_priority)
        self._now = time.monotonic
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def request_stop(self) -> None:
        """Ask the thread to end (it checks before each deadline and after each sleep); does not wait for it."""
        self._stop.set()

    def stop(self, timeout_s: float = 2.0) -> None:
        """request_stop(), then wait up to ``timeout_s`` for the thread to end (at once from the thread itself)."""
        self.request_stop()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def _run(self) -> None:
        if self._priority > 0:
            refusal = set_fifo_priority(self._priority)
            self.scheduling = refusal or f"SCHED_FIFO {self._priority}"
        t0 = self._now()
        slipped = 0.0  # how far the schedule was moved behind tick 0's
        k = 0
        while not self._stop.is_set():
            deadline = t0 + slipped + k * self.period_s
            now = self._now()
            remaining = deadline - now
            if remaining > 0:
                time.sleep(remaining)  # clock_nanosleep: tighter than a condition-variable wait; <= 1 period
                if self._stop.is_set():
                    return
                now = self._now()
            behind = int((now - deadline) / self.period_s)
            if behind > self.max_catchup_ticks:  # slip the schedule instead of running the backlog open loop
                self.lateness.slips += 1
                slipped += behind * self.period_s
                deadline += behind * self.period_s
            self.lateness.record(deadline, now, slipped)
            if not self._tick():
                return
            k += 1
