"""Settings of the simulator node that are not plant physics (clock, start gate, fail-safe). No rclpy."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from quadpend_sim.errors import ConfigError

CLOCK_MODES = ("realtime", "lockstep")


def _describe(text: str):
    return field(metadata={"description": text})


def _require_positive(label: str, value) -> None:
    """ConfigError naming ``label`` unless ``value`` is a finite number > 0 (bools are not numbers here)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{label} must be a finite number > 0, got {value!r}")


def _require_clock_mode(value) -> None:
    if value not in CLOCK_MODES:
        raise ConfigError(f"clock_mode must be one of {', '.join(map(repr, CLOCK_MODES))}, got {value!r}")


@dataclass(frozen=True)
class SimNodeSettings:
    """How sim_node runs the plant."""

    tick_s: float = _describe("simulation tick = state period = inner-loop period (s); the paper's 0.01 s")
    duration_s: float = _describe("simulated time of one run (s); the paper's 32 s")
    clock_mode: str = _describe("'realtime' (wall-clock timer) or 'lockstep' (publishes /clock, waits for each tick's command)")
    lockstep_timeout_s: float = _describe("lockstep: wall time to wait for a tick's command before counting it missed (s)")
    initial_state: tuple[float, ...] = _describe("initial 16-element state, layout of docs/architecture.md (SI, rad)")
    visualization_every_ticks: int = _describe("publish pose, markers and flown path every N ticks; 0 = never (count)")
    flown_path_points: int = _describe("the flown path holds the last N visualised points, so each message costs O(1) per tick (count)")
    realtime_clock: str = _describe("realtime tick source: 'deadline' (a thread sleeping to absolute deadlines; the plant keeps the wall clock) or 'timer' (an rclpy timer; late ticks push the schedule back) (name)")
    realtime_fifo_priority: int = _describe("realtime: SCHED_FIFO priority 1-99 of the tick thread (needs CAP_SYS_NICE or RLIMIT_RTPRIO); 0 = the normal scheduler (count)")
    realtime_max_catchup_ticks: int = _describe("realtime: a tick at most this many periods late runs the missed ones back to back; later, the schedule slips (counted, and the drift grows) rather than run the plant open loop; 0 = slip at once (count)")
    start_gate: tuple[str, ...] = _describe("'topic:subscribers|publishers:min' entries that must hold on the graph before tick 0")
    start_timeout_s: float = _describe("give up (exit 1) when the start gate is not met within this wall time (s)")
    stale_command_ticks: int = _describe("ticks without a valid command before the fail-safe (hover thrust, zero torques) (count)")

    def __post_init__(self) -> None:
        for name in ("tick_s", "duration_s", "lockstep_timeout_s", "start_timeout_s"):
            _require_positive(name, getattr(self, name))
        _require_clock_mode(self.clock_mode)
        state = tuple(self.initial_state)
        if len(state) != 16 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in state):
            raise ConfigError(f"initial_state must be 16 finite numbers, got {list(state)!r}")
        object.__setattr__(self, "initial_state", tuple(float(v) for v in state))
        for name in ("visualization_every_ticks", "stale_command_ticks"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"{name} must be an integer >= 0, got {value!r}")
        if self.realtime_clock not in ("deadline", "timer"):
            raise ConfigError(f"realtime_clock must be 'deadline' or 'timer', got {self.realtime_clock!r}")
        priority = self.realtime_fifo_priority
        if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= 99:
            raise ConfigError(f"realtime_fifo_priority must be an integer in 0..99, got {priority!r}")
        catchup = self.realtime_max_catchup_ticks
        if isinstance(catchup, bool) or not isinstance(catchup, int) or catchup < 0:
            raise ConfigError(f"realtime_max_catchup_ticks must be an integer >= 0, got {catchup!r}")
        if isinstance(self.flown_path_points, bool) or not isinstance(self.flown_path_points, int) \
                or self.flown_path_points < 1:
            raise ConfigError(f"flown_path_points must be an integer >= 1, got {self.flown_path_points!r}")
        gate = tuple(self.start_gate)
        for entry in gate:
            parts = str(entry).rsplit(":", 2)
            if len(parts) != 3 or parts[1] not in ("subscribers", "publishers") or not parts[2].isdigit():
                raise ConfigError(f"start_gate entry must be 'topic:subscribers|publishers:N', got {entry!r}")
        object.__setattr__(self, "start_gate", gate)


@dataclass(frozen=True)
class HorizonSettings:
    """The MPC preview the trajectory node publishes and the MPC consumes (shared ``horizon.*`` keys)."""

    steps: int = _describe("N, number of MPC steps; the preview has N + 1 points (count); the paper's 10")
    dt_s: float = _describe("spacing of the preview points = MPC step (s); the paper's 0.1 s")

    def __post_init__(self) -> None:
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1:
            raise ConfigError(f"horizon.steps must be an integer >= 1, got {self.steps!r}")
        _require_positive("horizon.dt_s", self.dt_s)


@dataclass(frozen=True)
class TrajectoryNodeSettings:
    """What trajectory_node needs besides the trajectory itself."""

    tick_s: float = _describe("simulation tick (s), for the stamps of the references")
    planned_path_points: int = _describe("number of poses in the published planned path (count)")

    def __post_init__(self) -> None:
        _require_positive("tick_s", self.tick_s)
        if isinstance(self.planned_path_points, bool) or not isinstance(self.planned_path_points, int) \
                or self.planned_path_points < 2:
            raise ConfigError(f"planned_path_points must be an integer >= 2, got {self.planned_path_points!r}")


@dataclass(frozen=True)
class RunModeSettings:
    """The shared tick and clock mode every node of the graph needs (``/**`` keys)."""

    tick_s: float = _describe("simulation tick (s)")
    clock_mode: str = _describe("'realtime' (use the latest inputs) or 'lockstep' (match inputs by tick)")

    def __post_init__(self) -> None:
        _require_positive("tick_s", self.tick_s)
        _require_clock_mode(self.clock_mode)
