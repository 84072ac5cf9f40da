"""A plug-in outer loop: a gentle PD on position over quadpend's inner PD (docs/controllers.md).

One class against the OuterLoop protocol (``step`` and ``reset``), one settings model (pydantic, on
quadpend's ``Settings`` base with the shared ``/**`` keys), and the spec that tells quadpend how to build it;
no quadpend file is edited.
"""

from __future__ import annotations

import math
from typing import Annotated

import numpy as np
from pydantic import Field

from quadpend_control.controllers.registry import OuterLoopSpec
from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_sim.settings.schema import Float, Rule, Settings, SharedParameters, VehicleParams

Positive = Annotated[Float, Field(gt=0), Rule("a number > 0")]


class GentleSettings(Settings):
    """The loop's own parameters (the ``gentle_node`` section)."""

    kp: Positive = Field(description="position gain, > 0 (1/s²)")
    kd: Positive = Field(description="velocity gain, > 0 (1/s)")
    max_tilt_rad: Positive = Field(description="bound of |roll| and |pitch| (rad)")


class GentleNodeParameters(SharedParameters, GentleSettings):
    """Everything ``gentle_node`` declares: the shared keys and its own."""


class GentleOuterLoop:
    """Acceleration command from the position error, mapped to tilt; the inner z loop holds z_d."""

    uses_preview = False  # reads row 0 of the reference horizon only

    def __init__(self, params: VehicleParams, settings: GentleSettings) -> None:
        self.params, self.settings = params, settings

    def reset(self) -> None:
        """Stateless."""

    def step(self, tick: int, measurement: np.ndarray, reference_horizon: np.ndarray,
             reference_accel_m_s2: np.ndarray) -> AttitudeSetpoint:
        s, g = self.settings, self.params.gravity_m_s2
        x_d, z_d, vx_d, vz_d = reference_horizon[0][[0, 1, 4, 5]]
        a_x = reference_accel_m_s2[0] + s.kp * (x_d - measurement[0]) + s.kd * (vx_d - measurement[8])
        a_y = -s.kp * measurement[1] - s.kd * measurement[9]
        pitch = min(max(math.atan2(a_x, g), -s.max_tilt_rad), s.max_tilt_rad)
        roll = min(max(-math.atan2(a_y, g), -s.max_tilt_rad), s.max_tilt_rad)
        return AttitudeSetpoint(thrust_n=self.params.hover_thrust_n, roll_rad=roll, pitch_rad=pitch, yaw_rad=0.0,
                                has_z_reference=True, z_ref_m=float(z_d), z_rate_ref_m_s=float(vz_d),
                                z_accel_ref_m_s2=float(reference_accel_m_s2[1]))


def build(settings: GentleNodeParameters) -> GentleOuterLoop:
    return GentleOuterLoop(settings.vehicle, settings)


def spec() -> OuterLoopSpec:
    """The entry point ``quadpend.outer_loops: gentle``; its section's defaults ship with the plug-in."""
    return OuterLoopSpec(name="gentle", section="gentle_node", model=GentleNodeParameters, build=build,
                         defaults={"kp": 1.0, "kd": 1.8, "max_tilt_rad": 0.3},
                         description="gentle PD on position (example plug-in)")
