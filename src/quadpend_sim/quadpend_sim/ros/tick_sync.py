"""Match messages of several inputs by tick index (lockstep) or take the latest of each (realtime). No rclpy."""

from __future__ import annotations

from collections.abc import Callable, Sequence

#: inputs a RunBoundary holds at most while the leader has not said whether a new run began
HELD_MAX = 16
#: how far (ticks) an input other than the leader may be from the leader's newest tick and belong to its run: far
#: above what a node's inputs drift apart by (a tick in lockstep, a few behind a slow solve in realtime)
RUN_WINDOW_TICKS = 100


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
    """Notices that a new run began, and holds back inputs from outside the run.

    A simulator restarted while its companions keep running starts again at tick 0; a companion that kept the
    old run's state would answer it from there (old pending ticks, a warm MPC, a primed filter). The ``leader``
    input (the simulator's measurement, which every other input of a tick follows from) is one strictly
    increasing sequence per run: a tick not above its newest starts a new run.

    Another input belongs to the run when its tick is above its own newest in the run and within
    :data:`RUN_WINDOW_TICKS` of the leader's newest. One that is not is held (at most :data:`HELD_MAX`): either a
    restarted simulator's first tick overtook its measurement on that input, and the leader's new run takes it
    (:meth:`take_held`), or it came from outside the run (``ros2 topic pub --once`` of tick 0, or of a tick far
    ahead), and it is dropped when the leader moves on, instead of restarting the node mid-run or standing in
    for a tick to come. ``dropped(reason)`` is called for each input dropped (one line naming it: what a node
    counts as rejected), so an input held and then taken is not counted.
    """

    def __init__(self, leader: str = "measurement", dropped: Callable[[str], None] | None = None) -> None:
        self.leader = leader
        self._dropped = dropped or (lambda reason: None)
        self._newest: dict[str, int] = {}  # per input, in the current run
        self._held: list[tuple[str, int, Callable[[], None]]] = []

    def new_run(self, name: str, tick: int, replay: Callable[[], None] | None = None) -> bool | None:
        """Record ``tick`` on input ``name``: True when it starts a new run, False when it belongs to the run,
        None when it is held (``replay`` handles it again if the leader's new run takes it)."""
        newest = self._newest.get(name)
        if name == self.leader:
            started = newest is not None and tick <= newest
            if started:
                self._newest = {}  # every input starts over
            else:
                self._drop(self._held, f"the measurement of tick {tick} goes on with the run")
                self._held = []
            self._newest[name] = tick
            return started
        leader = self._newest.get(self.leader)
        if (newest is None or tick > newest) and (leader is None or abs(tick - leader) <= RUN_WINDOW_TICKS):
            self._newest[name] = tick
            return False
        if replay is not None and len(self._held) < HELD_MAX:
            self._held.append((name, tick, replay))
        else:
            why = f"{HELD_MAX} inputs are held already" if replay is not None else "it cannot be handled again"
            self._drop([(name, tick, replay)], why)
        return None

    def take_held(self, start_tick: int) -> list[Callable[[], None]]:
        """The held inputs that belong to the new run from ``start_tick``, to handle again (the rest dropped)."""
        held, self._held = self._held, []
        belongs = [abs(tick - start_tick) <= RUN_WINDOW_TICKS for _, tick, _ in held]
        self._drop([item for item, taken in zip(held, belongs, strict=True) if not taken],
                   f"more than {RUN_WINDOW_TICKS} ticks from the new run's first, {start_tick}")
        return [replay for (_, _, replay), taken in zip(held, belongs, strict=True) if taken]

    def _drop(self, held: list[tuple[str, int, Callable[[], None] | None]], why: str) -> None:
        for name, tick, _ in held:
            self._dropped(f"{name} of tick {tick} was not this run's: dropped ({why})")

    def admit(self, name: str, tick: int, replay: Callable[[], None],
              restart: Callable[[int], None]) -> str | None:
        """A node's use of the rule for one input: None when the input is to be handled now, after
        ``restart(tick)`` and the replay of the held inputs the new run takes when it starts one; the reason (one
        line, for the node's log) when it is held. ``dropped`` is told when a held input is dropped."""
        started = self.new_run(name, tick, replay)
        if started is None:
            return (f"{name} of tick {tick} is not this run's (a repeated or older tick, or one more than "
                    f"{RUN_WINDOW_TICKS} ticks from the newest measurement's): held, and dropped at the next "
                    "measurement unless that starts a new run")
        if started:
            restart(tick)
            for held in self.take_held(tick):  # a restarted simulator's first inputs that came earlier
                held()
        return None
