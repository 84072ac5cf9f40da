"""The simulator core shared by ``sim_node`` and the headless runner (no rclpy).

One object owns the plant, the sensor model and the tick counter, so the node and the headless runner
produce identical state, measurement and link-force sequences from the same configuration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quadpend_sim.errors import ConfigError
from quadpend_sim.physics import layout
from quadpend_sim.physics.dynamics import STATE_SIZE, LinkForces
from quadpend_sim.physics.plant import Plant
from quadpend_sim.physics.sensors import MeasurementModel
from quadpend_sim.settings.schema import (
    NoiseSettings,
    PlantSettings,
    SimNodeParameters,
    VehicleParams,
    WindSettings,
    require_tick_s,
)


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


class TickView:
    """The outputs of the current tick in arrays owned by :class:`SimulationCore`, refreshed in place.

    The per-tick path of the headless runner: nothing is allocated, and every array is overwritten by the
    next :meth:`SimulationCore.advance`, so copy what you keep (:meth:`SimulationCore.outputs` does).
    Fields as :class:`TickOutputs`; ``link`` holds the link forces in the layout ``layout.LINK_*`` and
    ``link1_on_quad_n`` is a view of its first three entries.
    """

    __slots__ = (
        "applied_inputs",
        "link",
        "link1_on_quad_n",
        "measurement",
        "rotor_speeds_sq",
        "saturated",
        "state",
        "tick",
        "time_s",
    )

    def __init__(self, plant: Plant) -> None:
        self.tick = -1
        self.time_s = 0.0
        self.state = plant.state_view
        self.measurement = np.empty(STATE_SIZE)
        self.applied_inputs = plant.rotor_inputs_view
        self.rotor_speeds_sq = plant.rotor_speeds_sq_view
        self.saturated = False
        self.link = plant.link_view
        self.link1_on_quad_n = self.link[layout.LINK1_ON_QUAD]


class SimulationCore:
    """Plant + sensors + tick counter: ``outputs()`` (or ``current()``) for tick k, then ``advance(U_k)``.

    Parameters
    ----------
    vehicle, plant_settings, noise, wind
        See :mod:`quadpend_sim.settings.schema`.
    initial_state : array_like, shape (16,)
    tick_s : float
        Integration and publication period (s); the paper's 0.01 s.
    thrust_coefficient_scale : float
        The plant's rotors give this times ``vehicle.thrust_coefficient_n_s2`` (:class:`Plant`; model
        mismatch, ``plant_overrides.thrust_coefficient_scale``).
    """

    def __init__(self, vehicle: VehicleParams, plant_settings: PlantSettings, noise: NoiseSettings,
                 wind: WindSettings | None, initial_state, tick_s: float,
                 thrust_coefficient_scale: float = 1.0) -> None:
        require_tick_s(tick_s)
        initial = np.asarray(initial_state, dtype=float)
        if initial.shape != (STATE_SIZE,):
            raise ConfigError(f"initial_state must have {STATE_SIZE} elements, got {initial.size}")
        self.vehicle = vehicle
        self.tick_s = float(tick_s)
        self._initial = initial.copy()
        self._plant = Plant(vehicle, plant_settings, initial, wind, thrust_coefficient_scale)
        self._sensors = MeasurementModel(noise)
        # the applied inputs of tick k are the plant's rotor inputs: the hover allocation at tick 0, then
        # those of the command of tick k-1 (with lag, the rotor state reached); the plant keeps the link
        # forces of its state and rotor inputs up to date
        self._view = TickView(self._plant)
        self.reset()

    @classmethod
    def from_settings(cls, settings: SimNodeParameters) -> SimulationCore:
        """The simulation sim_node flies, headless or in the graph: the plant of ``plant_overrides`` applied to
        ``vehicle.*`` (model mismatch: the controllers keep the nominal vehicle), its sensors, wind and start."""
        return cls(settings.plant_vehicle, settings.plant, settings.noise, settings.wind,
                   np.asarray(settings.initial_state, dtype=float), settings.tick_s,
                   settings.plant_overrides.thrust_coefficient_scale)

    def reset(self) -> None:
        self._plant.reset(self._initial)
        self._sensors.reset()
        self.tick = 0
        self._saturated = False
        self.saturated_run_ticks = 0  # consecutive ticks ending now with saturated thrust
        self._view.tick = -1
        self._outputs: TickOutputs | None = None

    @property
    def plant(self) -> Plant:
        return self._plant

    def current(self) -> TickView:
        """The outputs of the current tick in place (computed once per tick: the noise stream advances once).

        The same object every tick; its arrays are overwritten by :meth:`advance`.
        """
        view = self._view
        if view.tick != self.tick:
            self._sensors.measure_into(view.state, view.measurement)
            view.tick = self.tick
            view.time_s = self.tick * self.tick_s
            view.saturated = self._saturated
        return view

    def outputs(self) -> TickOutputs:
        """The outputs of the current tick as an independent record (copies of :meth:`current`)."""
        if self._outputs is None or self._outputs.tick != self.tick:
            view = self.current()
            self._outputs = TickOutputs(
                tick=view.tick,
                time_s=view.time_s,
                state=view.state.copy(),
                measurement=view.measurement.copy(),
                applied_inputs=view.applied_inputs.copy(),
                rotor_speeds_sq=view.rotor_speeds_sq.copy(),
                saturated=view.saturated,
                link_forces=LinkForces.from_packed(view.link),
            )
        return self._outputs

    def advance(self, commanded_inputs) -> None:
        """Apply ``U_k`` over one tick (InputError for a bad command, DivergenceError on blow-up)."""
        if self._view.tick != self.tick:
            self.current()  # the tick's measurement must be drawn before the state moves on
        saturated = self._plant.advance(commanded_inputs, self.tick_s)
        self._saturated = saturated
        self.saturated_run_ticks = self.saturated_run_ticks + 1 if saturated else 0
        self.tick += 1
