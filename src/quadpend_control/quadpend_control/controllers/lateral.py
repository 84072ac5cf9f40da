"""Lateral y hold for the outer loops whose model is planar (MPC-PD, swing-free).

The planar model of paper Eqs. 5-11 has no y: its roll input column is zero, so an MPC leaves y open-loop
and the vehicle drifts once rotor saturation yaws it (the pitch then pushes partly along y). A PD on y
closes the channel through the roll setpoint, inverting ``ÿ = -U1 sin φ / M`` (paper Eq. 4 at ψ = 0)::

    u_y = -kp y - kd ẏ,     φ_d = -arcsin(M u_y / U1)

with the pendulum carried rigidly in y (it swings only in X-Z), so M = m + m1 + m2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from quadpend_sim.errors import ConfigError
from quadpend_sim.settings.params import VehicleParams


@dataclass(frozen=True)
class LateralHoldSettings:
    """Gains of the y hold (``lateral.*`` of mpc_node and swingfree_node)."""

    kp: float = field(metadata={"description": "position gain on y, >= 0 (1/s²); 0 with kd 0 = open loop"})
    kd: float = field(metadata={"description": "velocity gain on y, >= 0 (1/s)"})
    max_roll_rad: float = field(metadata={"description": "bound of the roll setpoint, in (0, π/2) (rad)"})

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "max_roll_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"lateral.{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.kp < 0 or self.kd < 0:
            raise ConfigError(f"lateral.kp and lateral.kd must be >= 0, got {self.kp!r}, {self.kd!r}")
        if not 0.0 < self.max_roll_rad < math.pi / 2:
            raise ConfigError(f"lateral.max_roll_rad must be in (0, pi/2), got {self.max_roll_rad!r}")


class LateralHold:
    """Roll setpoint that holds y = 0 (stateless; ``reset`` exists for the outer-loop interface)."""

    def __init__(self, settings: LateralHoldSettings, params: VehicleParams) -> None:
        self.settings = settings
        self._mass = params.total_mass_kg

    def reset(self) -> None:
        """Nothing to forget: the law reads the measured y and ẏ."""

    def roll(self, measurement: np.ndarray, vertical_thrust_n: float) -> float:
        """φ_d from the measured y (index 1), ẏ (index 9) and the vertical thrust in force (N)."""
        s = self.settings
        u_y = -s.kp * float(measurement[1]) - s.kd * float(measurement[9])
        thrust = max(vertical_thrust_n, 1e-6)
        ratio = min(max(self._mass * u_y / thrust, -1.0), 1.0)
        return min(max(-math.asin(ratio), -s.max_roll_rad), s.max_roll_rad)
