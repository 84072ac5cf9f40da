"""Inner attitude/altitude loop: four decoupled discrete SISO PD loops on z, φ, θ, ψ (paper §3.1, Eq. 12).

``u = KP e + KD ė`` (Eq. 12). Two sources of the derivative ``ė`` (``derivative_source``):

- ``error_difference`` (default, the paper's): ``ė_k = (e_k - e_{k-1}) / dt`` from consecutive errors (zero on
  the first tick after construction or reset). White noise ``n`` of std ``σ`` on the measured angle reaches
  ``u`` as ``-(KP + KD/dt) n_k + (KD/dt) n_{k-1}``, of std ``σ √((KP + KD/dt)² + (KD/dt)²)`` (about
  ``√2 KD σ / dt``): with 0.5° attitude noise 49 rad/s², 0.24 N·m of pitch torque, a fifth of the torque range.
- ``measured_rate``: derivative on the measurement from the rate sensors, as flight controllers do, plus the
  difference of the setpoint: ``ė_z = ż_ref - ż`` (``ż`` measured; 0 without a z reference) and for the
  angles ``ė = (r_k - r_{k-1}) / dt - η̇`` with the Z-Y-X Euler rates η̇ from the measured body rates (the
  plant's kinematics)::

      φ̇ = p + tan θ (q sin φ + r cos φ),   θ̇ = q cos φ - r sin φ,   ψ̇ = (q sin φ + r cos φ) / cos θ

  The setpoint difference is kept: the outer loops hold their setpoints between solves, and the one-tick
  kick of each step is what makes the loop reach a new setpoint quickly (its zero at -KP/KD nearly cancels the
  slow closed-loop pole at -3.68 1/s). Attitude noise then enters through KP
  only and rate noise as ``KD σ_rate`` (39 · 0.05 = 2 rad/s² for a 0.05 rad/s gyro).

Either difference quotient ``q_k = (s_k - s_{k-1}) / dt`` (of the error, or of the setpoint) can be low-passed,
``d_k = α d_{k-1} + (1 - α) q_k`` with ``α = τ / (τ + dt)`` (``derivative_filter_time_constant_s`` τ; 0 = none,
the paper's): the kick keeps its area (the same setpoint step) but spreads over a few ticks, and white noise
on the differenced signal shrinks by ``(1 - α) / sqrt(1 + α)`` (0.19 at τ = 0.03 s).

Two readings of the output ``u``:

- ``law: acceleration`` (default): ``u`` is an angular / vertical acceleration. Torques are ``I u``; the
  thrust is ``U1 = M (g + z̈_ref + u_z) / (cos φ cos θ)`` with ``M = m + m1 + m2`` when the setpoint carries
  a z reference, else ``U1 = thrust_n / (cos φ cos θ)``. M is the total mass because the rigid links make the
  pendulum masses move vertically with the quadrotor at small swing (the z row of the hover mass matrix is
  ``M_tot``), so the thrust must accelerate and carry all of it (paper Eq. 11 uses the same M).
- ``law: literal``: ``u`` is the torque (N·m) or force (N) itself,
  ``U1 = (M (g + z̈_ref) + u_z) / (cos φ cos θ)``;
  the feed-forward terms are the same, only the gain scaling differs. With ``KD / Iyy = 7800 1/s`` and
  ``dt = 0.01 s`` the discrete attitude loop has ``KD dt / I = 78 >> 2`` and is unstable (docs/control.md).
"""

from __future__ import annotations

import math

import numpy as np

from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_control.settings import AttitudePDSettings, PdAttitudeNodeParameters
from quadpend_sim.errors import InputError
from quadpend_sim.settings.schema import VehicleParams, require_tick_s


def _wrap_angle(angle_rad: float) -> float:
    """Map an angle difference to [-π, π) so the yaw loop turns the short way."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


class AttitudePD:
    """Discrete inner PD loop (Eq. 12): attitude setpoint + measurement -> ``U = [U1, U2, U3, U4]``.

    Parameters
    ----------
    settings : AttitudePDSettings
    params : VehicleParams
    dt_s : float
        Tick = period between calls (s); Section 4.1: 0.01 s.

    Notes
    -----
    Outputs are clipped to what the rotors could ever deliver: ``0 <= U1 <= max_thrust_n``;
    ``|U2|, |U3| <= l max_thrust_n / 4`` (one rotor at its limit, the opposite one off, Eq. 3);
    ``|U4| <= 2 (d / b) max_thrust_n / 4``. The plant's rotor allocation saturates further.
    """

    def __init__(self, settings: AttitudePDSettings, params: VehicleParams, dt_s: float) -> None:
        require_tick_s(dt_s)
        self.settings = settings
        self.params = params
        self.dt_s = float(dt_s)
        self._inv_dt = 1.0 / self.dt_s
        self._kp = settings.kp
        self._kd = settings.kd
        if settings.law == "acceleration":
            self._scale = (
                params.total_mass_kg,
                params.inertia_xx_kg_m2,
                params.inertia_yy_kg_m2,
                params.inertia_zz_kg_m2,
            )
        else:
            self._scale = (1.0, 1.0, 1.0, 1.0)
        self._mass = params.total_mass_kg
        self._g = params.gravity_m_s2
        self._max_thrust = params.max_thrust_n
        rotor_max = params.max_thrust_n / 4.0
        self._max_torque = (
            params.arm_length_m * rotor_max,
            params.arm_length_m * rotor_max,
            2.0 * params.drag_coefficient_n_m_s2 / params.thrust_coefficient_n_s2 * rotor_max,
        )
        self._min_cos = settings.min_tilt_cosine
        self._measured_rate = settings.derivative_source == "measured_rate"
        tau = settings.derivative_filter_time_constant_s
        self._alpha = tau / (tau + self.dt_s)
        self._prev: list[float] | None = None
        self._filtered = [0.0, 0.0, 0.0, 0.0]

    @classmethod
    def from_settings(cls, settings: PdAttitudeNodeParameters) -> AttitudePD:
        """The inner loop pd_attitude_node flies, headless or in the graph: its gains on the nominal vehicle, at the
        shared tick."""
        return cls(settings, settings.vehicle, settings.tick_s)

    def reset(self) -> None:
        """Forget the previous errors: the next step has zero derivative."""
        self._prev = None
        self._filtered = [0.0, 0.0, 0.0, 0.0]

    def _difference(self, signal: list[float], wrap_yaw: bool) -> list[float]:
        """``(s_k - s_{k-1}) / dt`` of the 4-vector ``signal`` (zero on the first tick), low-passed when
        ``derivative_filter_time_constant_s`` τ > 0 (module docstring). ``wrap_yaw`` wraps the last entry's step
        (a yaw setpoint crossing ±π); the errors are wrapped already and differenced as they are (Eq. 12)."""
        prev, self._prev = self._prev, signal
        if prev is None:
            return [0.0] * 4
        inv_dt = self._inv_dt
        yaw_step = signal[3] - prev[3]
        quotient = [(signal[0] - prev[0]) * inv_dt, (signal[1] - prev[1]) * inv_dt,
                    (signal[2] - prev[2]) * inv_dt, (_wrap_angle(yaw_step) if wrap_yaw else yaw_step) * inv_dt]
        if self._alpha == 0.0:
            return quotient
        a = self._alpha
        self._filtered = [a * f + (1.0 - a) * q for f, q in zip(self._filtered, quotient, strict=True)]
        return self._filtered

    def _rate_errors(self, m: list[float], sp: AttitudeSetpoint) -> list[float]:
        """``ė`` of [z, φ, θ, ψ] for ``measured_rate``: setpoint difference minus measured rate (module docstring)."""
        phi, theta = m[3], m[4]
        p, q, r = m[11], m[12], m[13]
        if not all(map(math.isfinite, (m[10], p, q, r))):
            raise InputError(f"attitude PD got a non-finite rate in measurement {[m[10], p, q, r]}")
        sin_phi, cos_phi, cos_theta = math.sin(phi), math.cos(phi), math.cos(theta)
        k = q * sin_phi + r * cos_phi
        steps = self._difference([0.0, sp.roll_rad, sp.pitch_rad, sp.yaw_rad], wrap_yaw=True)
        return [
            sp.z_rate_ref_m_s - m[10] if sp.has_z_reference else 0.0,
            steps[1] - (p + math.sin(theta) / cos_theta * k),
            steps[2] - (q * cos_phi - r * sin_phi),
            steps[3] - k / cos_theta,
        ]

    def step(self, setpoint: AttitudeSetpoint, measurement: np.ndarray) -> np.ndarray:
        """Compute the control inputs for this tick.

        Parameters
        ----------
        setpoint : AttitudeSetpoint
        measurement : ndarray, shape (16,)
            StateIndex layout; z (index 2) and roll, pitch, yaw (3-5) are read, and with ``measured_rate`` ż
            (10) and the body rates p, q, r (11-13).

        Returns
        -------
        ndarray, shape (4,)
            ``[U1 (N), U2, U3, U4 (N·m)]``, finite and clipped (see class notes).

        Raises
        ------
        InputError
            On a non-finite setpoint or measurement value that the loop reads.
        """
        m = measurement.tolist() if isinstance(measurement, np.ndarray) else list(measurement)
        if len(m) != 16:
            raise InputError(f"measurement must have 16 entries, got {len(m)}")
        z, phi, theta, psi = m[2], m[3], m[4], m[5]
        sp = setpoint
        # one finiteness test of the sum per tick; only a non-finite (or overflowing) sum tests each value
        if not math.isfinite(z + phi + theta + psi + sp.thrust_n + sp.roll_rad + sp.pitch_rad + sp.yaw_rad
                             + sp.z_ref_m + sp.z_rate_ref_m_s + sp.z_accel_ref_m_s2) and not all(map(
                math.isfinite, (z, phi, theta, psi, sp.thrust_n, sp.roll_rad, sp.pitch_rad, sp.yaw_rad,
                                sp.z_ref_m, sp.z_rate_ref_m_s, sp.z_accel_ref_m_s2))):
            raise InputError(f"attitude PD got a non-finite value in measurement {m[2:6]} or setpoint {sp}")
        has_z = sp.has_z_reference
        errors = [
            sp.z_ref_m - z if has_z else 0.0,
            sp.roll_rad - phi,
            sp.pitch_rad - theta,
            _wrap_angle(sp.yaw_rad - psi),
        ]
        if self._measured_rate:
            d_z, d_roll, d_pitch, d_yaw = self._rate_errors(m, sp)
        else:
            d_z, d_roll, d_pitch, d_yaw = self._difference(errors, wrap_yaw=False)
        e_z, e_roll, e_pitch, e_yaw = errors
        kp, kd, scale = self._kp, self._kd, self._scale
        u_roll = scale[1] * (kp[1] * e_roll + kd[1] * d_roll)
        u_pitch = scale[2] * (kp[2] * e_pitch + kd[2] * d_pitch)
        u_yaw = scale[3] * (kp[3] * e_yaw + kd[3] * d_yaw)
        tilt_cos = max(math.cos(phi) * math.cos(theta), self._min_cos)
        if has_z:
            vertical = self._mass * (self._g + sp.z_accel_ref_m_s2) + scale[0] * (kp[0] * e_z + kd[0] * d_z)
        else:
            vertical = sp.thrust_n
        thrust = min(max(vertical / tilt_cos, 0.0), self._max_thrust)
        mx = self._max_torque
        return np.array(
            (
                thrust,
                min(max(u_roll, -mx[0]), mx[0]),
                min(max(u_pitch, -mx[1]), mx[1]),
                min(max(u_yaw, -mx[2]), mx[2]),
            )
        )
