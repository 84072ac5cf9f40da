"""Outer PD position loop of the PD-PD baseline (paper §3.2, Eqs. 23-24, corrected).

Per horizontal axis (Eq. 24, with the misplaced brace of its second line removed)::

    u_x = ẍ_d + KD1 (ẋ_d - ẋ) + KP1 (x_d - x),     u_y likewise with y_d = ẏ_d = ÿ_d = 0

and the desired attitude (Eq. 23, whose first line has ``u_z`` where the lateral command ``u_y`` is meant:
z is held by the inner z loop, which receives ``z_d, ż_d, z̈_d``)::

    φ_d = -arcsin(u_y M / U1),     θ_d = arcsin(u_x M / (U1 cos φ_d))

from ``ẍ = U1 cos φ sin θ / M`` and ``ÿ = -U1 sin φ / M``: Eq. 4 at ψ = 0 with M = m + m1 + m2 where Eq. 4 has
the quadrotor's m (the thrust moves the whole system horizontally at small swing). ``U1`` is the thrust the
inner loop is producing, estimated as ``M (g + u_z) / (cos φ cos θ)`` from the measured attitude and Eq. 24's
``u_z`` (the vertical command at the outer gains), bounded to ``[min_thrust_n, max_thrust_n]`` so the arcsin
never divides by ~0. The arcsin arguments are clipped to [-1, 1] and the angles to ``±max_tilt_rad``. The
paper's "derivatives are obtained by the numerical integration" means differentiation: ``velocity_source:
difference`` takes ``(x_k - x_{k-1}) / dt``; the default ``measurement`` reads the measured velocity. Reference
derivatives come from the trajectory.
"""

import math

import numpy as np

from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_control.settings import PositionPDSettings, check_thrust_bounds
from quadpend_sim.errors import InputError
from quadpend_sim.settings.schema import VehicleParams, require_tick_s


def _clip(value: float, bound: float) -> float:
    return min(max(value, -bound), bound)


class PositionPD:
    """PD-PD outer loop (Eqs. 23-24): position error -> attitude setpoint with altitude reference.

    Parameters
    ----------
    settings : PositionPDSettings
    params : VehicleParams
    dt_s : float
        Tick (s), for ``velocity_source: difference``.
    """

    def __init__(self, settings: PositionPDSettings, params: VehicleParams, dt_s: float) -> None:
        require_tick_s(dt_s)
        check_thrust_bounds(settings.min_thrust_n, params.max_thrust_n)
        self.settings = settings
        self.params = params
        self.dt_s = float(dt_s)
        # Eq. 23's mass: the thrust estimate below stays M (g + u_z) (the inner z loop lifts all of M either
        # way); only the arcsin's u M / U1 takes the chosen reading
        self._mass = params.total_mass_kg
        self._eq23_mass = params.total_mass_kg if settings.thrust_mass == "total" else params.quad_mass_kg
        self._g = params.gravity_m_s2
        self._differentiate = settings.velocity_source == "difference"
        self._prev_position: tuple[float, float, float] | None = None

    def reset(self) -> None:
        """Forget the previous position (the next 'difference' velocity is zero)."""
        self._prev_position = None

    def step(
        self, measurement: np.ndarray, reference: np.ndarray, reference_accel_m_s2: np.ndarray
    ) -> AttitudeSetpoint:
        """Attitude setpoint for this tick.

        Parameters
        ----------
        measurement : ndarray, shape (16,)
            StateIndex layout: position (0-2), roll and pitch (3-4) and velocity (8-10) are read.
        reference : ndarray, shape (8,)
            Planar reference ``[x_d, z_d, θ1_d, θ2_d, ẋ_d, ż_d, θ̇1_d, θ̇2_d]`` at this tick (pendulum
            entries unused).
        reference_accel_m_s2 : ndarray, shape (2,)
            ``[ẍ_d, z̈_d]`` (m/s²).

        Returns
        -------
        AttitudeSetpoint
            Finite angles within ``±max_tilt_rad``, ``has_z_reference`` true, ``thrust_n`` = the U1 estimate.
        """
        m = measurement.tolist() if isinstance(measurement, np.ndarray) else list(measurement)
        r = reference.tolist() if isinstance(reference, np.ndarray) else list(reference)
        a = (
            reference_accel_m_s2.tolist()
            if isinstance(reference_accel_m_s2, np.ndarray)
            else list(reference_accel_m_s2)
        )
        if len(m) != 16 or len(r) != 8 or len(a) != 2:
            raise InputError(
                f"PD-PD needs measurement (16), reference (8), reference accel (2); got "
                f"{len(m)}, {len(r)}, {len(a)}"
            )
        x, y, z, phi, theta = m[0], m[1], m[2], m[3], m[4]
        x_d, z_d, vx_d, vz_d = r[0], r[1], r[4], r[5]
        ax_d, az_d = a
        if not all(
            map(math.isfinite, (x, y, z, phi, theta, m[8], m[9], m[10], x_d, z_d, vx_d, vz_d, ax_d, az_d))
        ):
            raise InputError(f"PD-PD got a non-finite input: measurement {m}, reference {r}, accel {a}")
        if self._differentiate:
            prev = self._prev_position
            if prev is None:
                vx = vy = vz = 0.0
            else:
                vx, vy, vz = (x - prev[0]) / self.dt_s, (y - prev[1]) / self.dt_s, (z - prev[2]) / self.dt_s
            self._prev_position = (x, y, z)
        else:
            vx, vy, vz = m[8], m[9], m[10]
        s = self.settings
        u_x = ax_d + s.kd1 * (vx_d - vx) + s.kp1 * (x_d - x)
        u_y = s.kd1 * (0.0 - vy) + s.kp1 * (0.0 - y)
        u_z = az_d + s.kd1 * (vz_d - vz) + s.kp1 * (z_d - z)
        # the floor only keeps the estimate finite near 90° of measured tilt; the thrust clip bounds it anyway
        tilt_cos = max(math.cos(phi) * math.cos(theta), 0.1)
        thrust = min(max(self._mass * (self._g + u_z) / tilt_cos, s.min_thrust_n), self.params.max_thrust_n)
        bound = s.max_tilt_rad
        mass = self._eq23_mass
        roll = _clip(-math.asin(_clip(u_y * mass / thrust, 1.0)), bound)
        # |roll| <= max_tilt_rad < π/2, so cos(roll) > 0
        pitch = _clip(math.asin(_clip(u_x * mass / (thrust * math.cos(roll)), 1.0)), bound)
        return AttitudeSetpoint(
            thrust_n=thrust,
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=0.0,
            has_z_reference=True,
            z_ref_m=z_d,
            z_rate_ref_m_s=vz_d,
            z_accel_ref_m_s2=az_d,
        )
