"""Fail-safe of the inner loop when the outer loop goes silent, and the settings of mpc_node's estimator
guard (:class:`quadpend_sim.guards.EstimatorGuard`). No rclpy."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from quadpend_sim.errors import ConfigError
from quadpend_sim.settings.params import VehicleParams

from quadpend_control.controllers.setpoint import AttitudeSetpoint


@dataclass(frozen=True)
class WatchdogSettings:
    """When pd_attitude_node stops waiting for the outer loop."""

    setpoint_timeout_ticks: int = field(metadata={
        "description": "ticks without an attitude_setpoint before the safe setpoint (level, hold altitude) (count)"})

    def __post_init__(self) -> None:
        value = self.setpoint_timeout_ticks
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"setpoint_timeout_ticks must be an integer >= 1, got {value!r}")


class SetpointWatchdog:
    """Tracks the last setpoint tick; past the timeout it supplies a level, altitude-holding setpoint."""

    def __init__(self, settings: WatchdogSettings) -> None:
        self.settings = settings
        self.last_tick = -1
        self.safe_ticks = 0
        self.tripped = False
        self.just_tripped = False
        self._hold_z = 0.0

    def setpoint_received(self, tick: int) -> None:
        self.last_tick = max(self.last_tick, int(tick))
        self.tripped = False

    def outer_loop_silent(self, tick: int) -> bool:
        reference = self.last_tick if self.last_tick >= 0 else 0
        return tick - reference > self.settings.setpoint_timeout_ticks

    def safe_setpoint(self, measurement: np.ndarray, vehicle: VehicleParams) -> AttitudeSetpoint:
        self.just_tripped = not self.tripped
        if self.just_tripped:
            self.tripped = True
            self._hold_z = float(measurement[2])
        self.safe_ticks += 1
        return AttitudeSetpoint(thrust_n=vehicle.hover_thrust_n, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0,
                                has_z_reference=True, z_ref_m=self._hold_z, z_rate_ref_m_s=0.0,
                                z_accel_ref_m_s2=0.0)


@dataclass(frozen=True)
class EstimatorGuardSettings:
    """When mpc_node declares its Kalman filter diverged (innovation test on the NIS of Eqs. 21-22)."""

    kalman_nis_limit: float = field(metadata={
        "description": "NIS above which a Kalman update counts as inconsistent; chi2(4) 99.99 % is 23.5, the paper "
                       "run peaks at 124 during the take-off transient (dimensionless)"})
    kalman_nis_solves: int = field(metadata={
        "description": "consecutive inconsistent updates that declare the filter diverged and re-initialise it "
                       "from the measurement (count)"})

    def __post_init__(self) -> None:
        value = self.kalman_nis_limit
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
            raise ConfigError(f"kalman_nis_limit must be a finite number > 0, got {value!r}")
        object.__setattr__(self, "kalman_nis_limit", float(value))
        value = self.kalman_nis_solves
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"kalman_nis_solves must be an integer >= 1, got {value!r}")
