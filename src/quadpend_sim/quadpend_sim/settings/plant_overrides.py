"""Model mismatch: how the simulated plant differs from the nominal ``vehicle.*`` the controllers use.

``vehicle.*`` is shared by every node, so by default the plant and the controllers' models (MPC
linearisation, PD-PD hover thrust, inner-loop inertia) are the same vehicle. The ``plant_overrides.*``
keys of ``sim_node`` change only the vehicle that ``SimulationCore`` integrates; the controller nodes
never read them. All factors 1 and no extra lag is the nominal plant (docs/physics.md, section 9).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from quadpend_sim.errors import ConfigError
from quadpend_sim.settings.params import VehicleParams

# ``PlantOverrides`` field -> the ``VehicleParams`` fields it multiplies.
_SCALED_FIELDS = {
    "quad_mass_scale": ("quad_mass_kg",),
    "mass1_scale": ("mass1_kg",),
    "mass2_scale": ("mass2_kg",),
    "link1_length_scale": ("link1_length_m",),
    "link2_length_scale": ("link2_length_m",),
    "inertia_scale": ("inertia_xx_kg_m2", "inertia_yy_kg_m2", "inertia_zz_kg_m2"),
}


@dataclass(frozen=True)
class PlantOverrides:
    """Multiplicative factors on the plant's vehicle parameters, and extra rotor lag (``plant_overrides.*``).

    Raises
    ------
    ConfigError
        A factor that is not a finite number > 0, or a negative extra lag.
    """

    quad_mass_scale: float = field(metadata={
        "description": "plant quadrotor mass / vehicle.quad_mass_kg (factor)"})
    mass1_scale: float = field(metadata={"description": "plant m1 / vehicle.mass1_kg (factor)"})
    mass2_scale: float = field(metadata={"description": "plant m2 / vehicle.mass2_kg (factor)"})
    link1_length_scale: float = field(metadata={"description": "plant L1 / vehicle.link1_length_m (factor)"})
    link2_length_scale: float = field(metadata={"description": "plant L2 / vehicle.link2_length_m (factor)"})
    inertia_scale: float = field(metadata={
        "description": "plant Ixx, Iyy, Izz / vehicle.inertia_*_kg_m2, all three axes (factor)"})
    extra_motor_time_constant_s: float = field(metadata={
        "description": "rotor lag added to vehicle.motor_time_constant_s in the plant only, >= 0 (s)"})

    def __post_init__(self) -> None:
        for name in _SCALED_FIELDS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value <= 0:
                raise ConfigError(f"plant_overrides.{name} must be a finite number > 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        lag = self.extra_motor_time_constant_s
        if isinstance(lag, bool) or not isinstance(lag, (int, float)) or not math.isfinite(lag) or lag < 0:
            raise ConfigError(f"plant_overrides.extra_motor_time_constant_s must be a finite number >= 0, "
                              f"got {lag!r}")
        object.__setattr__(self, "extra_motor_time_constant_s", float(lag))

    def apply(self, nominal: VehicleParams) -> VehicleParams:
        """The vehicle the plant integrates: ``nominal`` with the factors and the extra lag applied.

        Raises
        ------
        ConfigError
            When the perturbed vehicle is invalid (e.g. it can no longer hover within ``max_thrust_n``).
        """
        changes = {target: getattr(nominal, target) * getattr(self, name)
                   for name, targets in _SCALED_FIELDS.items() for target in targets}
        changes["motor_time_constant_s"] = nominal.motor_time_constant_s + self.extra_motor_time_constant_s
        try:
            return dataclasses.replace(nominal, **changes)
        except ConfigError as error:
            raise ConfigError(f"plant_overrides: the perturbed plant is invalid: {error}") from None
