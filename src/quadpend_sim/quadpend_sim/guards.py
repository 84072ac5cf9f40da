"""The run's guards, one implementation for the node graph and the headless runner (pure, no rclpy).

- :class:`CommandGuard`: which U1-U4 the simulator applies at a tick. A non-finite command or a negative
  collective thrust is rejected (the last valid command is held); after ``stale_command_ticks`` ticks
  without a valid command it flies the fail-safe (hover thrust, zero torques). sim_node, headless runner.
- :func:`check_divergence`: ends the run when the state goes beyond :class:`DivergenceLimits` (non-finite
  state, swing, tilt, position error, thrust pinned at a rotor limit). sim_node, headless runner.
- :func:`check_tick`: a received message's tick must be one a run can have, else it came from outside the run
  (a stray ``ros2 topic pub``). trajectory_node, the outer-loop nodes and pd_attitude_node, before they use the
  tick (sim_node takes only the command of a tick it published, and only a reference of a tick between the one
  it holds and the current one); :func:`check_measurement` adds a finite state (trajectory_node's state, the
  controllers' measurement), :func:`check_horizon` a preview the outer loops can read.
- :class:`EstimatorGuard`: declares the Kalman filter diverged after consecutive inconsistent updates (NIS
  above a limit, Eqs. 21-22), so its owner re-initialises it. ``MPCOuterLoop``, hence mpc_node and the
  headless runner.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from quadpend_sim.errors import DivergenceError, InputError
from quadpend_sim.physics.simulation import SimulationCore
from quadpend_sim.settings.schema import MAX_RUN_TICKS, DivergenceLimits

INPUT_NAMES = ("thrust_n", "roll_torque_n_m", "pitch_torque_n_m", "yaw_torque_n_m")


def check_tick(topic: str, tick: int) -> int:
    """``tick`` of a received ``topic`` message; InputError when no run has it: beyond ``MAX_RUN_TICKS``, the
    longest run the settings allow, it came from outside the run (a tick near 2⁶⁴, as ``ros2 topic pub`` sends
    one, also gives a stamp whose seconds overflow a header's int32)."""
    if not 0 <= tick <= MAX_RUN_TICKS:
        raise InputError(f"{topic} of tick {tick} is beyond any run ({MAX_RUN_TICKS} ticks at most)")
    return tick


def check_horizon(topic: str, tick: int, dt_s: float, points: np.ndarray) -> None:
    """:func:`check_tick`, and a preview an outer loop can read (InputError otherwise): at least one point, every
    value finite, points in increasing time ``dt_s`` > 0 apart. What an outer loop checks of a received
    ``reference_horizon`` (``(n, 10)`` rows ``[time_s, position, velocity, acceleration]``) before its tick may
    start a new run."""
    check_tick(topic, tick)
    if len(points) == 0:
        raise InputError(f"{topic} has no points; rejected")
    if not (math.isfinite(dt_s) and np.isfinite(points).all()):
        raise InputError(f"{topic} of tick {tick} carries a non-finite value; rejected")
    if not dt_s > 0:
        raise InputError(f"{topic} of tick {tick} has dt_s {dt_s!r}; it must be > 0; rejected")
    steps = np.diff(points[:, 0])
    if not np.all(steps > 0):
        k = int(np.argmax(~(steps > 0)))
        raise InputError(f"{topic} of tick {tick} must have points in increasing time; got time_s "
                         f"{points[k, 0]!r} then {points[k + 1, 0]!r} (points {k} and {k + 1}); rejected")


def check_measurement(topic: str, tick: int, measurement: np.ndarray) -> None:
    """:func:`check_tick`, and every value of the received state finite (InputError otherwise): what a controller
    checks of a measurement before its tick may start a new run."""
    check_tick(topic, tick)
    if not np.isfinite(measurement).all():
        raise InputError(f"{topic} of tick {tick} has a non-finite value")


class CommandGuard:
    """Validation, hold and stale-command fail-safe of the simulator's input (see the module docstring).

    Parameters
    ----------
    hover_thrust_n : float
        Collective thrust of the fail-safe and of the command held before the first valid one (N).
    stale_command_ticks : int
        Ticks without a valid command after which the fail-safe flies.
    """

    def __init__(self, hover_thrust_n: float, stale_command_ticks: int) -> None:
        self.hover = np.array([float(hover_thrust_n), 0.0, 0.0, 0.0])
        self.stale_command_ticks = int(stale_command_ticks)
        self.command = self.hover.copy()
        self.command_tick = -1
        self.rejected = 0
        self.stale_ticks = 0
        self.failsafe_active = False
        self._engaged_at_command_tick = -1  # the held command's tick when the fail-safe engaged
        self.transition: str | None = None  # "engaged" / "released" when the last applied() changed it

    def validate(self, command) -> np.ndarray:
        """``command`` (U1-U4) as floats; InputError naming the bad field, counted in ``rejected``."""
        values = np.array(command, dtype=float)
        listed = values.tolist()
        if values.shape != (4,) or not all(map(math.isfinite, listed)):  # the per-tick test, then the detail
            for name, value in zip(INPUT_NAMES, listed, strict=True):
                if not math.isfinite(value):
                    self.rejected += 1
                    raise InputError(f"control_inputs.{name} is {value!r}; rejected")
        if listed[0] < 0.0:  # rotors only push: a negative collective thrust is a corrupt command
            self.rejected += 1
            raise InputError(f"control_inputs.thrust_n is {listed[0]!r} < 0; rejected")
        return values

    def take(self, tick: int, command: np.ndarray) -> None:
        """Hold a validated ``command`` received for ``tick``."""
        self.command = command
        self.command_tick = int(tick)

    def offer(self, tick: int, command) -> InputError | None:
        """Validate and take ``command`` for ``tick``; the rejection, if any (the held command stays)."""
        try:
            self.take(tick, self.validate(command))
        except InputError as error:
            return error
        return None

    def applied(self, tick: int) -> np.ndarray:
        """The command in force at ``tick``: the held one, or the fail-safe once commands went stale."""
        age = tick - self.command_tick
        stale = age > self.stale_command_ticks if self.command_tick >= 0 else tick > self.stale_command_ticks
        if self.failsafe_active and self.command_tick == self._engaged_at_command_tick:
            stale = True  # only a command that came since releases it (not stale_command_ticks raised meanwhile)
        self.transition = None
        if stale != self.failsafe_active:
            self.failsafe_active = stale
            self.transition = "engaged" if stale else "released"
            self._engaged_at_command_tick = self.command_tick
        if stale:
            self.stale_ticks += 1
            return self.hover.copy()
        return self.command


def check_divergence(core: SimulationCore, limits: DivergenceLimits,
                     reference_xz: tuple[float, float] | None = None) -> None:
    """Raise DivergenceError naming the quantity when the core's current state is beyond ``limits``.

    ``reference_xz`` is the latest valid position reference (m); without one the position error is not
    checked.
    """
    values = core.plant.state_view.tolist()  # floats: the per-tick test costs a few comparisons
    if not all(map(math.isfinite, values)):
        raise DivergenceError(f"state is not finite at tick {core.tick}")
    for index, name in ((6, "theta1"), (7, "theta2")):
        if abs(values[index]) > limits.max_pendulum_angle_rad:
            raise DivergenceError(f"{name} = {values[index]:.3f} rad beyond the limit "
                                  f"{limits.max_pendulum_angle_rad} rad {_at(core)}")
    tilt = max(abs(values[3]), abs(values[4]))
    if tilt > limits.max_tilt_rad:
        raise DivergenceError(f"tilt {tilt:.3f} rad beyond the limit {limits.max_tilt_rad} rad {_at(core)}")
    if 0 < limits.max_saturated_ticks <= core.saturated_run_ticks:
        raise DivergenceError(
            f"thrust saturated for {core.saturated_run_ticks} consecutive ticks (limit "
            f"{limits.max_saturated_ticks}) {_at(core)}")
    if reference_xz is not None:
        error = math.hypot(values[0] - reference_xz[0], values[2] - reference_xz[1])
        if error > limits.max_position_error_m:
            raise DivergenceError(
                f"position error {error:.2f} m beyond the limit {limits.max_position_error_m} m {_at(core)}")


def _at(core: SimulationCore) -> str:
    return f"at t = {core.tick * core.tick_s:.2f} s"


class EstimatorGuardLimits(Protocol):
    """What :class:`EstimatorGuard` reads of its settings (``EstimatorGuardSettings`` of mpc_node)."""

    kalman_nis_limit: float
    kalman_nis_solves: int


class EstimatorGuard:
    """Counts consecutive Kalman updates whose NIS exceeds the limit; ``update`` is True when it trips."""

    def __init__(self, settings: EstimatorGuardLimits) -> None:
        self.settings = settings
        self.run = 0
        self.resets = 0

    def update(self, nis: float) -> bool:
        """Feed one update's NIS (a non-finite NIS is inconsistent); True = diverged, reset the filter now."""
        inconsistent = not np.isfinite(nis) or nis > self.settings.kalman_nis_limit
        self.run = self.run + 1 if inconsistent else 0
        if self.run >= self.settings.kalman_nis_solves:
            self.run = 0
            self.resets += 1
            return True
        return False
