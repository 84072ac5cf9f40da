"""TickSynchronizer: pairs the inputs of one tick (lockstep) or takes the latest of each (realtime)."""

from __future__ import annotations

import pytest

from quadpend_sim.ros.tick_sync import TickSynchronizer


def test_lockstep_matches_by_tick_and_drops_older_partial_ticks():
    sync = TickSynchronizer(("measurement", "setpoint"), "lockstep", trigger="measurement")
    assert sync.add("measurement", 0, "m0") is None
    assert sync.add("setpoint", 0, "s0") == (0, {"measurement": "m0", "setpoint": "s0"})
    assert sync.add("measurement", 1, "m1") is None  # its setpoint never comes
    assert sync.add("setpoint", 2, "s2") is None
    assert sync.add("measurement", 2, "m2") == (2, {"setpoint": "s2", "measurement": "m2"})
    assert sync.dropped_ticks == 1
    assert sync.add("setpoint", 1, "s1 late") is None  # a tick already passed is ignored
    assert sync.add("measurement", 2, "m2 again") is None


def test_skip_serves_a_tick_without_its_match():
    sync = TickSynchronizer(("measurement", "setpoint"), "lockstep", trigger="measurement")
    assert sync.add("measurement", 5, "m5") is None
    sync.skip(5)  # answered by a fail-safe
    assert sync.add("setpoint", 5, "s5 late") is None
    assert sync.add("measurement", 6, "m6") is None
    assert sync.add("setpoint", 6, "s6") == (6, {"measurement": "m6", "setpoint": "s6"})
    assert sync.dropped_ticks == 0


def test_latest_mode_answers_each_trigger_with_the_latest_of_the_others():
    sync = TickSynchronizer(("measurement", "setpoint"), "latest", trigger="measurement")
    assert sync.add("measurement", 0, "m0") is None  # no setpoint yet
    # not the trigger, but it completes the trigger's tick 0 that went unserved for want of it (a run's first tick)
    assert sync.add("setpoint", 0, "s0") == (0, {"measurement": "m0", "setpoint": "s0"})
    assert sync.add("setpoint", 0, "s0 again") is None  # tick 0 is served
    assert sync.add("measurement", 1, "m1") == (1, {"measurement": "m1", "setpoint": "s0 again"})
    assert sync.add("measurement", 2, "m2") == (2, {"measurement": "m2", "setpoint": "s0 again"})


def test_latest_mode_answers_the_newest_trigger_when_the_other_input_comes_after_two_of_them():
    """A loaded machine: measurements 0 and 1 came before setpoint 0. Tick 1 is answered when setpoint 0 comes
    (the newest of each, as every later tick is), not only at measurement 2; tick 0 is past."""
    sync = TickSynchronizer(("measurement", "setpoint"), "latest", trigger="measurement")
    assert sync.add("measurement", 0, "m0") is None
    assert sync.add("measurement", 1, "m1") is None
    assert sync.add("setpoint", 0, "s0") == (1, {"measurement": "m1", "setpoint": "s0"})
    assert sync.add("setpoint", 1, "s1") is None  # tick 1 is served
    assert sync.add("measurement", 2, "m2") == (2, {"measurement": "m2", "setpoint": "s1"})


def test_an_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="mode must be 'lockstep' or 'latest', got 'sometimes'"):
        TickSynchronizer(("a", "b"), "sometimes")
