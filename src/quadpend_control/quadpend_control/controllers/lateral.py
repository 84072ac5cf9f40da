"""Lateral y hold for the outer loops whose model is planar (MPC-PD, swing-free).

The planar model of paper Eqs. 5-11 has no y: its roll input column is zero, so an MPC leaves y open-loop
and the vehicle drifts once rotor saturation yaws it (the pitch then pushes partly along y). A PD on y
closes the channel through the roll setpoint, inverting ``ÿ = -U1 sin φ / M`` (paper Eq. 4 at ψ = 0, with
the whole mass M = m + m1 + m2 where Eq. 4 has the quadrotor's m)::

    u_y = -kp y - kd ẏ,     φ_d = -arcsin(M u_y / U1)

with the pendulum carried rigidly in y (it swings only in X-Z), so M = m + m1 + m2.
"""

from __future__ import annotations

import math

import numpy as np

from quadpend_control.settings import LateralHoldSettings
from quadpend_sim.settings.schema import VehicleParams


class LateralHold:
    """Roll setpoint that holds y = 0 (stateless; ``reset`` exists for the outer-loop interface)."""

    def __init__(self, settings: LateralHoldSettings, params: VehicleParams) -> None:
        self.settings = settings
        self._mass = params.total_mass_kg
        # plain floats: the law runs on every tick of the outer loop, hold ticks included
        self._kp, self._kd, self._max_roll = settings.kp, settings.kd, settings.max_roll_rad

    def reset(self) -> None:
        """Nothing to forget: the law reads the measured y and ẏ."""

    def roll(self, measurement: np.ndarray, vertical_thrust_n: float) -> float:
        """φ_d from the measured y (index 1), ẏ (index 9) and the vertical thrust in force (N)."""
        u_y = -self._kp * measurement.item(1) - self._kd * measurement.item(9)
        thrust = max(vertical_thrust_n, 1e-6)
        ratio = min(max(self._mass * u_y / thrust, -1.0), 1.0)
        max_roll = self._max_roll
        return min(max(-math.asin(ratio), -max_roll), max_roll)
