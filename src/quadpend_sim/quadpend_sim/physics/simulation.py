"""The simulator core shared by ``sim_node`` and the headless runner (no rclpy).

One object owns the plant, the sensor model and the tick counter, so the node and the headless runner
produce identical state, measurement and link-force sequences from the same configuration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from quadpend_sim.physics.dynamics import STATE_SIZE, LinkForces, link_forces
from quadpend_sim.errors import ConfigError
from quadpend_sim.settings.params import NoiseSettings, PlantSettings, VehicleParams, WindSettings
from quadpend_sim.physics.plant import Plant
from quadpend_sim.physics.sensors import MeasurementModel


@dataclass(frozen=True)
class DivergenceLimits:
    """When a run is declared blown up (checked every tick by :func:`quadpend_sim.guards.check_divergence`).
    """

    max_pendulum_angle_rad: float = field(metadata={"description": "|theta1| or |theta2| beyond this ends the run (rad)"})
    max_tilt_rad: float = field(metadata={"description": "|roll| or |pitch| beyond this ends the run (rad)"})
    max_position_error_m: float = field(metadata={
        "description": "x-z distance from the latest reference beyond this ends the run (m)"})
    max_saturated_ticks: int = field(metadata={
        "description": "consecutive ticks of saturated thrust ('thrust pinned') that end the run; 0 = unchecked (count)"})

    def __post_init__(self) -> None:
        for name in ("max_pendulum_angle_rad", "max_tilt_rad", "max_position_error_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"divergence.{name} must be a finite number > 0, got {value!r}")
        value = self.max_saturated_ticks
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ConfigError(f"divergence.max_saturated_ticks must be an integer >= 0, got {value!r}")


@dataclass(frozen=True)
class TickOutputs:
    """Everything the simulator reports at tick k (before the command of tick k is applied).

    ``applied_inputs``/``rotor_speeds_sq`` are the inputs in effect when the state was reached (the
    command of tick k-1; at tick 0 the hover allocation the plant starts from), and ``link_forces`` are
    evaluated with them.
    """

    tick: int
    time_s: float
    state: np.ndarray
    measurement: np.ndarray
    applied_inputs: np.ndarray
    rotor_speeds_sq: np.ndarray
    saturated: bool
    link_forces: LinkForces


class SimulationCore:
    """Plant + sensors + tick counter: ``outputs()`` for tick k, then ``advance(U_k)`` to tick k+1.

    Parameters
    ----------
    vehicle, plant_settings, noise, wind
        See :mod:`quadpend_sim.settings.params`.
    initial_state : array_like, shape (16,)
    tick_s : float
        Integration and publication period (s); the paper's 0.01 s.
    """

    def __init__(self, vehicle: VehicleParams, plant_settings: PlantSettings, noise: NoiseSettings,
                 wind: WindSettings | None, initial_state, tick_s: float) -> None:
        if not (isinstance(tick_s, (int, float)) and math.isfinite(tick_s) and tick_s > 0):
            raise ConfigError(f"tick_s must be a finite number > 0, got {tick_s!r}")
        initial = np.asarray(initial_state, dtype=float)
        if initial.shape != (STATE_SIZE,):
            raise ConfigError(f"initial_state must have {STATE_SIZE} elements, got {initial.size}")
        self.vehicle = vehicle
        self.tick_s = float(tick_s)
        self._initial = initial.copy()
        self._plant = Plant(vehicle, plant_settings, initial, wind)
        self._sensors = MeasurementModel(noise)
        self.reset()

    def reset(self) -> None:
        self._plant.reset(self._initial)
        self._sensors.reset()
        self.tick = 0
        self._applied = self._plant.rotor_inputs  # the plant starts at the hover allocation
        self._rotor_sq = self._plant.rotor_speeds_sq
        self._saturated = False
        self.saturated_run_ticks = 0  # consecutive ticks ending now with saturated thrust
        self._outputs: TickOutputs | None = None

    @property
    def plant(self) -> Plant:
        return self._plant

    def outputs(self) -> TickOutputs:
        """The outputs of the current tick (computed once per tick: the noise stream advances once)."""
        if self._outputs is None or self._outputs.tick != self.tick:
            state = self._plant.state
            forces = link_forces(state, self._applied, self.vehicle, self._plant.wind_forces(self._plant.time_s))
            self._outputs = TickOutputs(
                tick=self.tick,
                time_s=self.tick * self.tick_s,
                state=state,
                measurement=self._sensors.measure(state),
                applied_inputs=self._applied,
                rotor_speeds_sq=self._rotor_sq,
                saturated=self._saturated,
                link_forces=forces,
            )
        return self._outputs

    def advance(self, commanded_inputs) -> None:
        """Apply ``U_k`` over one tick (InputError for a bad command, DivergenceError on blow-up)."""
        self.outputs()  # the tick's measurement must be drawn before the state moves on
        result = self._plant.step(commanded_inputs, self.tick_s)
        self._applied = self._plant.rotor_inputs
        self._rotor_sq = self._plant.rotor_speeds_sq
        self._saturated = result.saturated
        self.saturated_run_ticks = self.saturated_run_ticks + 1 if result.saturated else 0
        self.tick += 1
