"""Fail-safe of the inner loop when the outer loop goes silent. No rclpy."""

from __future__ import annotations

import numpy as np

from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_control.settings import WatchdogSettings
from quadpend_sim.settings.schema import VehicleParams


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

    def outer_loop_silent(self, tick: int) -> bool:
        """Whether the newest setpoint is more than ``setpoint_timeout_ticks`` older than the measurement of
        ``tick``. An outage ends (and a later one trips anew) only when the setpoints are fresh again at a
        measurement: the late setpoints of a backlog, each still stale, are one outage."""
        reference = self.last_tick if self.last_tick >= 0 else 0
        silent = tick - reference > self.settings.setpoint_timeout_ticks
        if not silent:
            self.tripped = False
        return silent

    def safe_setpoint(self, measurement: np.ndarray, vehicle: VehicleParams) -> AttitudeSetpoint:
        self.just_tripped = not self.tripped
        if self.just_tripped:
            self.tripped = True
            self._hold_z = float(measurement[2])
        self.safe_ticks += 1
        return AttitudeSetpoint(thrust_n=vehicle.hover_thrust_n, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0,
                                has_z_reference=True, z_ref_m=self._hold_z, z_rate_ref_m_s=0.0,
                                z_accel_ref_m_s2=0.0)



