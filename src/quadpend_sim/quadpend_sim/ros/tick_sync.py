"""Match messages of several inputs by tick index (lockstep) or take the latest of each (realtime). No rclpy."""

from __future__ import annotations

from collections.abc import Sequence


class TickSynchronizer:
    """Collects the inputs a node needs for one tick.

    In ``lockstep`` mode :meth:`add` returns the tick and the matched messages once every input of that
    tick has arrived (older partial ticks are dropped); in ``latest`` mode it returns as soon as the
    ``trigger`` input arrives and every other input has arrived at least once (their latest values), and once
    when the last missing input first arrives (the trigger's newest tick, with the latest of each).
    """

    def __init__(self, inputs: Sequence[str], mode: str, trigger: str | None = None) -> None:
        if mode not in ("lockstep", "latest"):
            raise ValueError(f"mode must be 'lockstep' or 'latest', got {mode!r}")
        self._inputs = tuple(inputs)
        self._mode = mode
        self._trigger = trigger or self._inputs[0]
        self._pending: dict[int, dict[str, object]] = {}
        self._latest: dict[str, object] = {}
        self._latest_tick: dict[str, int] = {}
        self.dropped_ticks = 0
        self.last_tick = -1

    def add(self, name: str, tick: int, message) -> tuple[int, dict[str, object]] | None:
        if self._mode == "latest":
            self._latest[name] = message
            self._latest_tick[name] = tick
            if len(self._latest) < len(self._inputs):
                return None
            trigger_tick = self._latest_tick[self._trigger]
            # the trigger serves its tick; another input serves the trigger's newest tick if that went unserved
            # for want of this input (the first ticks of a run: the reference follows the measurement it answers,
            # and on a loaded machine may come after the next measurement, which then is the one to answer)
            if name == self._trigger or trigger_tick > self.last_tick:
                self.last_tick = trigger_tick
                return trigger_tick, dict(self._latest)
            return None
        if tick <= self.last_tick:
            return None  # a duplicate or a message of a tick already served
        slot = self._pending.setdefault(tick, {})
        slot[name] = message
        if len(slot) < len(self._inputs):
            return None
        for old in [t for t in self._pending if t < tick]:
            del self._pending[old]
            self.dropped_ticks += 1
        del self._pending[tick]
        self.last_tick = tick
        return tick, slot

    def skip(self, tick: int) -> None:
        """Mark ``tick`` served without its match (a fail-safe answered it): its and older partial inputs
        are dropped, and in lockstep an input of it that arrives later is ignored."""
        for old in [t for t in self._pending if t <= tick]:
            del self._pending[old]
        self.last_tick = max(self.last_tick, tick)


class RunBoundary:
    """Notices that a new run began: an input's tick not above the newest tick seen on that input.

    A simulator restarted while its companions keep running starts again at tick 0; a companion that kept the
    old run's state would answer it from there (old pending ticks, a warm MPC, a primed filter). Each input of
    one run is a strictly increasing sequence (one reliable publisher, one message per tick).
    """

    def __init__(self) -> None:
        self._newest: dict[str, int] = {}

    def new_run(self, name: str, tick: int) -> bool:
        """Record ``tick`` on input ``name``; True when it starts a new run (the other inputs start over too)."""
        if name in self._newest and tick <= self._newest[name]:
            self._newest = {name: tick}
            return True
        self._newest[name] = tick
        return False
