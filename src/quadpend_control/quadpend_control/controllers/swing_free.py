"""Swing-free outer loop: a planned flat-output trajectory along the path, the exact pendulum reference it
implies, and an error-state MPC that tracks it (the third outer loop, ``swingfree``; docs/controllers.md
explains the choice).

1. **Time law** (:class:`SwingFreePlan`). The task is the path, not the reference's 12 s trapezoid in time
   (quadpend's, since the paper gives no time law), so
   the loop plans its own x(t) of the lower mass m2 from ``start_x_m`` to ``end_x_m`` in
   ``motion_duration_s``: a smooth bang-bang acceleration, ``+A`` for the first half and ``-A`` for the
   second, with transitions of ``jerk_time_s`` (2 ``jerk_time_s`` through zero in the middle) shaped by a
   6th-order smoothstep. For a rest-to-rest move of D in T the peak acceleration is at least 4 D / T²; the
   transitions cost a few per cent over that bound, where a minimum-jerk quintic costs 5.77 D / T². A lower
   peak acceleration is a lower swing: m2 accelerating at ``a`` needs link 2 tilted by
   ``atan(a_x / (g + a_z))`` whatever the controller.
2. **Reference** (:meth:`SwingFreePlan.sample`). m2's position is a flat output of the planar model, so
   the link angles, the quadrotor's position and the thrust direction all follow from derivatives of its
   trajectory (up to the 6th); the swing-free reference is exact, not quasi-static.
3. **Tracking** (:class:`SwingFreeOuterLoop`). The linear hover model (paper Eqs. 5-11) predicts the
   deviation from that reference, ``δx_{k+1} = A_d δx_k + B_d δu_k``; a :class:`LinearMPC` (OSQP, DARE
   terminal weight) drives ``δx`` to zero every ``horizon.dt_s``, and the pitch setpoint is
   ``θ_ff(t) + δθ`` with the feed-forward updated every tick. The vertical thrust is the feed-forward plus the
   MPC's ΔU1 (the inner PD's z loop is not used). A lateral PD on y closes the roll channel (the planar model
   has none).
4. **Offset-free tracking.** The error-state MPC is a proportional law on ``δx``: a steady force it does not
   model (wind, a payload heavier than the nominal) leaves a steady position offset. An integral of the
   quadrotor's position deviation from the plan adds an acceleration to the feed-forward, every tick::

       a_I = -k_I ∫ (p - p_plan) dt,     |a_I| <= integral_limit_m_s2 per axis (the integral is clamped there),

   so the feed-forward pitch becomes ``atan2(ẍ_plan + a_Ix, g + z̈_plan + a_Iz)`` and the z feed-forward
   ``z̈_plan + a_Iz``. In steady state the integral holds the force the model lacks and ``δx`` goes to zero.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import polynomial
from scipy.interpolate import PPoly

from quadpend_control.controllers.lateral import LateralHold
from quadpend_control.controllers.linearize import discretize_zoh, linearize_hover
from quadpend_control.controllers.mpc import LinearMPC, MPCResult, ticks_per_solve
from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_control.settings import PLANAR_INDICES, MPCSettings, PlanarMPCSettings, SwingFreeSettings
from quadpend_sim.errors import ConfigError, InputError
from quadpend_sim.settings.schema import PathSettings, VehicleParams


def _finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _smoothstep(order: int) -> np.ndarray:
    """Ascending coefficients of S(u) = ∫_0^u t^n (1-t)^n dt / B(n+1, n+1): S(0) = 0, S(1) = 1, and its first
    n derivatives vanish at both ends (degree 2n + 1)."""
    bump = np.zeros(2 * order + 1)
    for j in range(order + 1):
        bump[order + j] = math.comb(order, j) * (-1) ** j
    integral = polynomial.polyint(bump)
    return integral / polynomial.polyval(1.0, integral)


#: Derivatives of the flat output the reference needs: the quadrotor's acceleration is the 6th derivative
#: of m2's position, and the path correction below takes two more.
_JET_ORDER = 8


# Truncated Taylor arithmetic ("jets"): a jet is an array c[k] = f^(k)(t) / k!, k = 0..n-1, along axis 0
# (any trailing axes are independent time samples). Products and quotients are Cauchy products; atan2,
# sin and cos follow from their differential equations.

def _jmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = min(len(a), len(b))
    return np.stack([sum(a[j] * b[k - j] for j in range(k + 1)) for k in range(n)])


def _jdiv(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = min(len(a), len(b))
    c: list[np.ndarray] = []
    for k in range(n):
        c.append((a[k] - sum(c[j] * b[k - j] for j in range(k))) / b[0])
    return np.stack(c)


def _jder(a: np.ndarray) -> np.ndarray:
    return np.stack([(k + 1) * a[k + 1] for k in range(len(a) - 1)])


def _jatan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    n = min(len(y), len(x))
    rate = _jdiv(_jmul(x[: n - 1], _jder(y[:n])) - _jmul(y[: n - 1], _jder(x[:n])),
                 _jmul(x[: n - 1], x[: n - 1]) + _jmul(y[: n - 1], y[: n - 1]))
    return np.concatenate([np.arctan2(y[0], x[0])[None], np.stack([rate[k - 1] / k for k in range(1, n)])])


def _jsincos(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s, c = [np.sin(theta[0])], [np.cos(theta[0])]
    for k in range(1, len(theta)):
        s.append(sum(j * theta[j] * c[k - j] for j in range(1, k + 1)) / k)
        c.append(-sum(j * theta[j] * s[k - j] for j in range(1, k + 1)) / k)
    return np.stack(s), np.stack(c)


def _jacc(a: np.ndarray) -> np.ndarray:
    return _jder(_jder(a))


class SwingFreePlan:
    """Flat-output plan: m2's x(t) along a smooth bang-bang law, and the exact planar reference it implies.

    Parameters
    ----------
    path : PathSettings
    motion_start_s, motion_duration_s, jerk_time_s : float
        See :class:`SwingFreeSettings`.
    params : VehicleParams
    grid_s : float
        Spacing of the precomputed table (the loop's tick); other times are computed on demand.

    Notes
    -----
    The planar quadrotor + double pendulum is differentially flat with m2's position p2 as the flat output
    (massless links, point masses): m2's acceleration fixes link 2's direction, ``θ2 = atan2(-ẍ2, g + z̈2)``;
    ``p1 = p2 + L2 (-sin θ2, cos θ2)``; the force on m1 and m2 fixes link 1,
    ``θ1 = atan2(-(m1 ẍ1 + m2 ẍ2), m1 (g + z̈1) + m2 (g + z̈2))``; ``p0 = p1 + L1 (-sin θ1, cos θ1)``; and the
    thrust is ``F = m p̈0 + m1 p̈1 + m2 p̈2 + M g`` (its direction is the pitch). The quadrotor's acceleration
    is the 6th derivative of p2, so x2(t) must be C^6: the acceleration transitions are the smoothstep of
    order 6 (degree 13). m2 flies the parabola 1 m below the path, evaluated a quasi-static lead
    ``(L1 + L2) ẍ2 / g`` ahead, so the quadrotor above it stays on the path to within millimetres.
    """

    def __init__(self, path: PathSettings, motion_start_s: float, motion_duration_s: float,
                 jerk_time_s: float, params: VehicleParams, grid_s: float) -> None:
        self._a, self._b = path.parabola_linear_coeff, path.parabola_quadratic_coeff
        self._x0, self._x1, self._t0 = path.start_x_m, path.end_x_m, motion_start_s
        self.duration_s = t = motion_duration_s
        self._params = params
        tj = jerk_time_s
        step = _smoothstep(6)
        segments = [(0.0, tj, 0.0, 1.0), (tj, 0.5 * t - tj, 1.0, 1.0),
                    (0.5 * t - tj, 0.5 * t + tj, 1.0, -1.0),
                    (0.5 * t + tj, t - tj, -1.0, -1.0), (t - tj, t, -1.0, 0.0)]
        coeffs = np.zeros((len(step), len(segments)))
        for i, (begin, finish, a0, a1) in enumerate(segments):
            local = np.zeros(len(step))
            local[0] = a0
            if a0 != a1:
                local += (a1 - a0) * step / (finish - begin) ** np.arange(len(step))
            coeffs[:, i] = local[::-1]  # PPoly: highest power first
        unit = PPoly(coeffs, np.array([s[0] for s in segments] + [t])).antiderivative(2)
        self.peak_accel_m_s2 = (self._x1 - self._x0) / float(unit(t))
        unit.c *= self.peak_accel_m_s2
        self._derivatives = [unit] + [unit.derivative(k) for k in range(1, _JET_ORDER + 1)]
        self._grid_s = grid_s
        times = self._t0 + grid_s * np.arange(math.ceil(t / grid_s) + 1)
        self._table = self._evaluate(times)

    def time_law(self, t_s: float) -> tuple[float, float, float, float]:
        """m2's x, ẋ, ẍ, x⃛ at ``t_s`` (held before and after the motion)."""
        jet = self._x_jet(np.array([t_s]), 3)[:, 0]
        return float(jet[0]), float(jet[1]), float(2 * jet[2]), float(6 * jet[3])

    def _x_jet(self, times: np.ndarray, order: int) -> np.ndarray:
        tau = np.clip(times - self._t0, 0.0, self.duration_s)
        moving = (times > self._t0) & (times < self._t0 + self.duration_s)
        jet = np.stack([self._derivatives[k](tau) / math.factorial(k) * (moving if k else 1.0)
                        for k in range(order + 1)])
        jet[0] += self._x0
        return jet

    def _evaluate(self, times: np.ndarray) -> np.ndarray:
        """Rows ``[x, z, θ1, θ2, ẋ, ż, θ̇1, θ̇2, a_x, a_z]`` at ``times`` (a = F / M - g e_z, the mean
        acceleration the thrust must produce)."""
        p, g = self._params, self._params.gravity_m_s2
        length = p.link1_length_m + p.link2_length_m
        x2_long = self._x_jet(times, _JET_ORDER)
        x2 = x2_long[: _JET_ORDER - 1]
        lead = x2 + length * _jacc(x2_long) / g  # where the quadrotor is, to first order
        z2 = self._a * lead + self._b * _jmul(lead, lead)
        z2[0] -= length
        ax2, az2 = _jacc(x2), _jacc(z2)
        az2[0] += g
        theta2 = _jatan2(-ax2, az2)
        s2, c2 = _jsincos(theta2)
        n = len(theta2)
        x1, z1 = x2[:n] - p.link2_length_m * s2, z2[:n] + p.link2_length_m * c2
        ax1, az1 = _jacc(x1), _jacc(z1)
        n1 = len(ax1)
        fx = p.mass1_kg * ax1 + p.mass2_kg * ax2[:n1]
        fz = p.mass1_kg * az1 + p.mass2_kg * az2[:n1]
        fz[0] += p.mass1_kg * g
        theta1 = _jatan2(-fx, fz)
        s1, c1 = _jsincos(theta1)
        x0, z0 = x1[:n1] - p.link1_length_m * s1, z1[:n1] + p.link1_length_m * c1
        ax0, az0 = _jacc(x0), _jacc(z0)
        total = p.total_mass_kg
        force_x = p.quad_mass_kg * ax0[0] + p.mass1_kg * ax1[0] + p.mass2_kg * ax2[0]
        force_z = p.quad_mass_kg * az0[0] + p.mass1_kg * az1[0] + p.mass2_kg * (az2[0] - g) + total * g
        return np.stack([x0[0], z0[0], theta1[0], theta2[0], x0[1], z0[1], theta1[1], theta2[1],
                         force_x / total, force_z / total - g], axis=-1)

    def sample(self, t_s: float) -> tuple[np.ndarray, float, float]:
        """Planar reference ``[x, z, θ1, θ2, ẋ, ż, θ̇1, θ̇2]`` of the quadrotor at ``t_s`` and the mean
        acceleration ``(a_x, a_z)`` the thrust must give all of M (feed-forward)."""
        k = round((t_s - self._t0) / self._grid_s)
        if abs(t_s - self._t0 - k * self._grid_s) <= 1e-9 * max(1.0, abs(t_s)):
            row = self._table[min(max(k, 0), len(self._table) - 1)]
        else:
            row = self._evaluate(np.array([t_s]))[0]
        return row[:8].copy(), float(row[8]), float(row[9])


class SwingFreeOuterLoop:
    """Planned swing-free reference + error-state MPC behind the :class:`OuterLoop` interface.

    Parameters
    ----------
    params : VehicleParams
    settings : SwingFreeSettings
    path : PathSettings
    tick_s : float
        Period of :meth:`step` calls (s).
    horizon_steps, horizon_dt_s : int, float
        MPC horizon N and step (the shared ``horizon.*``).

    Notes
    -----
    The received ``reference_horizon`` (the trajectory node's trapezoid) is not used: this loop flies its
    own time law along the same path. It solves on ticks that are multiples of ``horizon_dt_s / tick_s``;
    the feed-forward and the lateral hold are recomputed every tick.
    """

    uses_preview = False

    def __init__(self, params: VehicleParams, settings: SwingFreeSettings, path: PathSettings, tick_s: float,
                 horizon_steps: int, horizon_dt_s: float) -> None:
        tick_s = _finite("tick_s", tick_s)
        if tick_s <= 0:
            raise ConfigError(f"tick_s must be a finite number > 0, got {tick_s!r}")
        self.steps_per_solve = ticks_per_solve(horizon_dt_s, tick_s)
        self.params, self.settings = params, settings
        self.tick_s = tick_s
        self.horizon_steps, self.horizon_dt_s = int(horizon_steps), float(horizon_dt_s)
        self.plan = SwingFreePlan(path, settings.motion_start_s, settings.motion_duration_s,
                                  settings.jerk_time_s, params, tick_s)
        a, b = linearize_hover(params)
        a_d, b_d = discretize_zoh(a, b, horizon_dt_s)
        low, high = settings.correction_bounds_rad
        # the roll input has a zero column in the x-z model's B (roll moves y, held by LateralHold), so the QP's
        # roll is 0 at any bound: the bound only has to be a valid one
        mpc_settings = MPCSettings(
            **{name: getattr(settings, name) for name in PlanarMPCSettings.model_fields},
            terminal_weight="dare", roll_bounds_rad=(low, high), pitch_bounds_rad=(low, high))
        self.mpc = LinearMPC(a_d, b_d, horizon_steps, mpc_settings, params.hover_thrust_n,
                             params.max_thrust_n)
        self.estimator = None
        if settings.estimator == "kalman":
            from quadpend_control.controllers.estimator import PlanarKalmanFilter

            filter_model = discretize_zoh(a, b, tick_s) if settings.kalman.rate == "tick" else (a_d, b_d)
            self.estimator = PlanarKalmanFilter(*filter_model, settings.kalman)
        self.lateral = LateralHold(settings.lateral, params)
        self._mass = params.total_mass_kg
        self._max_thrust = params.max_thrust_n
        self._rows = np.zeros((self.horizon_steps + 1, 8))
        self._zeros = np.zeros((self.horizon_steps + 1, 8))
        self.reset()

    def reset(self) -> None:
        """Forget the correction plan, the estimate and the lateral hold's state."""
        self.mpc.reset()
        if self.estimator is not None:
            self.estimator.reset()
        self.lateral.reset()
        self._correction = np.zeros(3)
        self._applied = np.zeros(3)
        self._filter_input = np.zeros(3)
        self._integral_m_s = np.zeros(2)
        self._solved_once = False
        self.last_result: MPCResult | None = None
        self.estimate = np.zeros(8)

    @property
    def nis(self) -> float:
        return 0.0 if self.estimator is None else self.estimator.nis

    def feed_forward(self, t_s: float, extra_accel_m_s2: tuple[float, float] = (0.0, 0.0)
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Planned planar state and the input ``[ΔU1, φ, θ]`` (vertical thrust over hover, roll, pitch) that
        gives the planned acceleration plus ``extra_accel_m_s2`` (x, z; the integral action's)."""
        row, xdd, zdd = self.plan.sample(t_s)
        xdd, zdd = xdd + extra_accel_m_s2[0], zdd + extra_accel_m_s2[1]
        vertical = self.params.gravity_m_s2 + zdd
        return row, np.array([self._mass * zdd, 0.0, math.atan2(xdd, vertical)])

    def integral_accel_m_s2(self) -> tuple[float, float]:
        """The integral action ``a_I = -k_I ∫ (p - p_plan) dt`` in x and z (m/s²), within its limit."""
        gains, limit = self.settings.integral_gains_1_s3, self.settings.integral_limit_m_s2
        return tuple(min(max(-k * i, -limit), limit) for k, i in zip(gains, self._integral_m_s, strict=True))

    def _integrate(self, measurement: np.ndarray, row: np.ndarray) -> None:
        """Add this tick's position deviation; clamp the integral where its action reaches the limit."""
        limit = self.settings.integral_limit_m_s2
        for axis, (index, gain) in enumerate(zip((0, 2), self.settings.integral_gains_1_s3, strict=True)):
            if gain > 0.0:
                value = self._integral_m_s[axis] + (measurement[index] - row[axis]) * self.tick_s
                self._integral_m_s[axis] = min(max(value, -limit / gain), limit / gain)

    def step(self, tick: int, measurement: np.ndarray, reference_horizon: np.ndarray,
             reference_accel_m_s2: np.ndarray) -> AttitudeSetpoint:
        """Setpoint for ``tick`` (``reference_horizon`` and ``reference_accel_m_s2`` are not used)."""
        measurement = np.asarray(measurement, dtype=float)
        if measurement.shape != (16,) or not np.isfinite(measurement).all():
            raise InputError(f"swing-free loop needs a finite 16-element measurement, got {measurement!r}")
        t_s = tick * self.tick_s
        row, u_ff = self.feed_forward(t_s, self.integral_accel_m_s2())
        self._integrate(measurement, row)
        estimator = self.estimator
        if not self._solved_once or tick % self.steps_per_solve == 0:
            if estimator is None:
                estimate = measurement[list(PLANAR_INDICES)]
            else:
                estimate = estimator.step(measurement, self._filter_input)
            for i in range(self.horizon_steps + 1):
                self._rows[i] = self.plan.sample(t_s + i * self.horizon_dt_s)[0]
            result = self.mpc.solve(estimate - self._rows[0], self._zeros)
            self._correction = result.first_input
            self._applied = u_ff + self._correction
            self.estimate = estimate
            self.last_result = result
            self._solved_once = True
        elif estimator is not None and estimator.runs_every_tick:
            self.estimate = estimator.step(measurement, self._filter_input)
        if estimator is not None:
            # the input held until the next filter step: the feed-forward of this tick plus the held correction
            commanded = self._applied if not estimator.runs_every_tick else u_ff + self._correction
            self._filter_input = estimator.model_input(commanded, measurement)
        bound = self.settings.max_tilt_rad
        vertical = min(max(self.params.hover_thrust_n + u_ff[0] + self._correction[0],
                           self.settings.min_thrust_n), self._max_thrust)
        pitch = min(max(u_ff[2] + self._correction[2], -bound), bound)
        roll = min(max(self.lateral.roll(measurement, vertical), -bound), bound)
        # the inner loop divides the vertical thrust by cos(roll) cos(pitch): keep the total within the limit
        vertical = min(vertical, self._max_thrust * math.cos(roll) * math.cos(pitch))
        # altitude: this loop commands the vertical thrust itself (feed-forward M (g + z̈_plan + a_Iz) plus the
        # MPC's ΔU1), as MPC-PD does; the z integral removes the offset a payload-mass error would leave. Handing
        # z to the inner PD instead differentiates the measured z every tick (Eq. 12): 1 mm of position noise
        # is then 39 · 1.6 · √2 · 0.001 / 0.01 = 8.8 N of thrust noise, and the rotors clip on most ticks
        return AttitudeSetpoint(thrust_n=vertical, roll_rad=roll, pitch_rad=pitch, yaw_rad=0.0,
                                has_z_reference=False, z_ref_m=float(row[1]), z_rate_ref_m_s=float(row[5]),
                                z_accel_ref_m_s2=float(u_ff[0] / self._mass))
