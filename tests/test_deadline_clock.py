"""The realtime tick clock: absolute deadlines, late ticks, drift, SCHED_FIFO refusal (no rclpy, no timing bounds)."""

from __future__ import annotations

import itertools
import threading
import time

import pytest

from quadpend_sim.errors import ConfigError
from quadpend_sim.ros.deadline_clock import DeadlineClock, Lateness, TimerSchedule, set_fifo_priority


def test_lateness_counts_ticks_later_than_half_a_period_and_keeps_the_worst_and_the_drift():
    late = Lateness(period_s=0.01)
    late.record(1.000, 1.001)     # 1 ms late: on time
    late.record(1.010, 1.0151)    # 5.1 ms > half a period: late
    late.record(1.020, 1.0450)    # 25 ms: late, the worst
    late.record(1.030, 1.0302)    # caught up
    assert late.ticks == 4
    assert late.late_ticks == 2
    assert late.worst_lateness_s == pytest.approx(0.025)
    assert late.drift_s == pytest.approx(0.0002)  # the last tick's start behind its deadline



def test_an_rcl_timers_skipped_periods_slip_its_schedule_instead_of_making_every_later_tick_late():
    """rcl keeps a timer's phase and runs no backlog: a stall that delays tick 3's call by 22.3 ms makes the timer
    skip two periods, and tick 4 is due at the next phase point, 1.06 s. Tick 3 is late; the later ticks are not:
    the skip is one schedule slip of two periods, in the drift (a 150 s run had counted 13 919 late ticks after
    one stall). The deadlines are rcl's, so the measure does not depend on where the first call landed."""
    schedule = TimerSchedule(period_s=0.01, start_s=1.0, lateness=Lateness(period_s=0.01))
    deadlines = [1.0, 1.01, 1.02, 1.03] + [1.06 + 0.01 * k for k in range(10)]  # what TimerInfo says
    starts = [1.0004, 1.0101, 1.0201, 1.0523] + [1.0601 + 0.01 * k for k in range(10)]
    for tick, (deadline, start) in enumerate(zip(deadlines, starts, strict=True)):
        schedule.record(tick, deadline, start)
    late = schedule.lateness
    assert late.slips == 1 and schedule.skipped == 2
    assert late.late_ticks == 1  # tick 3, 22.3 ms after its deadline
    assert late.worst_lateness_s == pytest.approx(0.0223)
    assert late.drift_s == pytest.approx(0.0201)  # the run is two periods behind the wall clock, as it is
    schedule.record(14, 1.16, 1.1661)  # 6.1 ms after its deadline: late, no new slip
    assert late.late_ticks == 2 and late.slips == 1


def test_the_period_error_is_each_start_against_the_previous_one_and_its_quantiles_round_up_to_a_bin():
    late = Lateness(period_s=0.01)
    assert late.period_error.quantile_s(0.99) == 0.0  # no period before two ticks
    starts = [0.0]
    for k in range(1, 100):  # 98 periods 0.25 ms long, one 7 ms long (started late), then back on schedule
        starts.append(starts[-1] + (0.017 if k == 50 else 0.01025))
    for k, start in enumerate(starts):
        late.record(k * 0.01, start)
    errors = sorted(abs(b - a - 0.01) for a, b in itertools.pairwise(starts))
    histogram = late.period_error
    assert histogram.n == len(errors) == 99
    assert histogram.worst_s == pytest.approx(0.007)
    assert errors[48] <= histogram.quantile_s(0.5) <= errors[48] + 1e-5
    assert histogram.quantile_s(0.5) == pytest.approx(0.00025, abs=1e-5)
    assert histogram.quantile_s(1.0) == pytest.approx(0.007)  # capped at the worst, not the bin's edge
    assert histogram.quantile_s(0.99) == pytest.approx(0.007)  # the 99th of 99 periods is the long one
    assert histogram.text() == f"p50 {histogram.quantile_s(0.5) * 1e3:.2f} p99 7.00 worst 7.00 ms"
    late.record(100 * 0.01, starts[-1] + 5.0)  # beyond the histogram: the last bin, the exact worst
    assert histogram.counts[-1] == 1 and histogram.worst_s == pytest.approx(4.99)


def _run_clock(ticks: int, block_at: int | None = None, period_s: float = 0.002):
    calls: list[float] = []
    finished = threading.Event()

    def tick() -> bool:
        calls.append(time.monotonic())
        if len(calls) - 1 == block_at:
            time.sleep(5 * period_s)  # this tick overruns by four periods
        if len(calls) == ticks:
            finished.set()
            return False
        return True

    clock = DeadlineClock(period_s, tick)
    clock.start()
    assert finished.wait(30.0), "the clock did not run its ticks"
    clock.stop()
    return clock, calls


def test_the_clock_calls_every_tick_and_ends_when_the_tick_says_so():
    clock, calls = _run_clock(20)
    assert len(calls) == 20
    assert clock.lateness.ticks == 20
    assert clock.scheduling == "SCHED_OTHER"


def test_an_overrun_makes_the_next_tick_late_and_no_tick_is_dropped():
    period = 0.002
    clock, calls = _run_clock(30, block_at=3, period_s=period)
    assert len(calls) == 30  # no tick dropped
    # tick 4 starts at least 4 periods after its deadline: late, and the worst lateness says so
    assert clock.lateness.late_ticks >= 1
    assert clock.lateness.worst_lateness_s >= 3.5 * period


def test_sched_fifo_is_either_granted_or_refused_with_the_capability_it_needs():
    result: list[str] = []  # on a thread of its own, so a grant never changes the test process' scheduling
    thread = threading.Thread(target=lambda: result.append(set_fifo_priority(1)))
    thread.start()
    thread.join(10)
    assert result
    assert result[0] == "" or ("SCHED_FIFO priority 1 refused" in result[0] and "CAP_SYS_NICE" in result[0])


def test_sim_node_parameters_reject_a_bad_clock_fifo_priority_catch_up_and_flown_path_length():
    from quadpend_sim.settings import config
    from quadpend_sim.settings.schema import SimNodeParameters

    values = config.node_parameters(config.load_config(), "sim_node")
    settings = SimNodeParameters.from_params(values)
    assert settings.flown_path_points >= 1 and settings.realtime_clock == "timer"
    for key, value, reason in [
        ("realtime_fifo_priority", 100, "realtime_fifo_priority must be an integer in 0..99, got 100"),
        ("flown_path_points", 0, "flown_path_points must be an integer >= 1, got 0"),
        ("realtime_max_catchup_ticks", -1, "realtime_max_catchup_ticks must be an integer >= 0, got -1"),
        ("realtime_clock", "wall", "realtime_clock must be"),
    ]:
        with pytest.raises(ConfigError, match=reason) as raised:
            SimNodeParameters.from_params({**values, key: value})
        assert "\n" not in str(raised.value)


def test_a_tick_later_than_the_catch_up_bound_slips_the_schedule_and_the_drift_keeps_it():
    period = 0.002
    calls: list[float] = []
    finished = threading.Event()

    def tick() -> bool:
        calls.append(time.monotonic())
        if len(calls) == 3:
            time.sleep(10 * period)  # descheduled for ten periods
        if len(calls) == 12:
            finished.set()
        return len(calls) < 12

    clock = DeadlineClock(period, tick, max_catchup_ticks=2)
    clock.start()
    assert finished.wait(30.0)
    clock.stop()
    assert len(calls) == 12
    assert clock.lateness.slips >= 1
    # the slipped time stays in the drift: at least the eight periods beyond the catch-up bound
    assert clock.lateness.drift_s >= 7 * period
