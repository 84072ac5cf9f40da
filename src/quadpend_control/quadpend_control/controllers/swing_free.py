"""Swing-free outer loop: a planned time law along the path, quasi-static pendulum reference, and an
error-state MPC that tracks it (the third outer loop, ``swingfree``; docs/controllers.md explains the choice).

Three parts:

1. **Time law** (:class:`SwingFreePlan`). The task is the path, not the paper's 12 s trapezoid in time, so
   the loop plans its own x(t) from ``start_x_m`` to ``end_x_m`` in ``motion_duration_s``: a smooth
   bang-bang acceleration, ``+A`` for the first half and ``-A`` for the second, with raised-cosine
   transitions of ``jerk_time_s`` (2 ``jerk_time_s`` through zero in the middle). For a rest-to-rest move of
   D in T the peak acceleration is at least 4 D / T² (constant ±A); the transitions cost a few per cent over
   that bound, where a minimum-jerk quintic costs 5.77 D / T² (44 % more). A lower peak acceleration is a
   lower swing: m2 accelerating at ``a`` needs the link tilted by ``atan(a_x / (g + a_z))``.
2. **Reference** (:meth:`SwingFreePlan.planar_reference`). The quadrotor follows the parabola point x(t),
   and both links hang along the apparent gravity ``g + a`` (the pendulum at rest in the accelerating
   frame), ``θ1 = θ2 = atan2(-ẍ, g + z̈)``, with the rates from the jerk. The feed-forward input is the
   one that produces the path acceleration for all of M = m + m1 + m2: vertical thrust ``M (g + z̈)`` and
   pitch ``atan2(ẍ, g + z̈)``.
3. **Tracking** (:class:`SwingFreeOuterLoop`). The linear hover model (paper Eqs. 5-11) predicts the
   deviation from that reference, ``δx_{k+1} = A_d δx_k + B_d δu_k``; a :class:`LinearMPC` (OSQP, DARE
   terminal weight) drives ``δx`` to zero every ``horizon.dt_s``, and the pitch setpoint is
   ``θ_ff(t) + δθ`` with the feed-forward updated every tick. Altitude goes to the inner PD's z loop
   (planned z, ż, z̈), as in PD-PD. A lateral PD on y closes the roll channel (the planar model has none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from quadpend_sim.errors import ConfigError, InputError
from quadpend_sim.settings.params import VehicleParams

from quadpend_control.controllers.estimator import PLANAR_INDICES, KalmanSettings, float_tuple
from quadpend_control.controllers.lateral import LateralHold, LateralHoldSettings
from quadpend_control.controllers.linearize import discretize_zoh, linearize_hover
from quadpend_control.controllers.mpc import LinearMPC, MPCResult, MPCSettings, OSQPSettings
from quadpend_control.controllers.setpoint import AttitudeSetpoint


def _describe(text: str):
    return field(metadata={"description": text})


def _finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class SwingFreeSettings:
    """Parameters of ``swingfree_node`` (the path geometry comes from the shared ``path.*`` keys)."""

    motion_start_s: float = _describe("time the planned motion starts, >= 0 (s)")
    motion_duration_s: float = _describe("duration of the planned rest-to-rest motion, > 0 (s)")
    jerk_time_s: float = _describe(
        "duration of each raised-cosine acceleration transition, in (0, motion_duration_s / 4] (s)")
    state_weights: tuple[float, ...] = _describe(
        "diagonal of Q on the deviation from the planned [x, z, θ1, θ2, ẋ, ż, θ̇1, θ̇2], >= 0 "
        "(1/m², 1/rad², s²/m², s²/rad²)")
    input_weights: tuple[float, ...] = _describe(
        "diagonal of R on the correction [ΔU1, φ, θ] to the feed-forward, > 0 (1/N², 1/rad², 1/rad²)")
    correction_bounds_rad: tuple[float, ...] = _describe(
        "[min, max] of the pitch correction on top of the feed-forward pitch (rad)")
    max_tilt_rad: float = _describe("bound of the commanded |pitch| and |roll|, in (0, π/2) (rad)")
    min_thrust_n: float = _describe("lower bound of the commanded vertical thrust, >= 0 (N)")
    estimator: str = _describe("'perfect' (planar state from the measurement) or 'kalman'")
    kalman: KalmanSettings = field(metadata={"description": "Kalman filter tuning (group)"})
    lateral: LateralHoldSettings = field(metadata={"description": "lateral y hold (group)"})
    osqp: OSQPSettings = field(metadata={"description": "OSQP solver settings (group)"})

    def __post_init__(self) -> None:
        for name in ("motion_start_s", "motion_duration_s", "jerk_time_s", "max_tilt_rad", "min_thrust_n"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        if self.motion_start_s < 0:
            raise ConfigError(f"motion_start_s must be >= 0, got {self.motion_start_s!r}")
        if self.motion_duration_s <= 0:
            raise ConfigError(f"motion_duration_s must be > 0, got {self.motion_duration_s!r}")
        if not 0.0 < self.jerk_time_s <= 0.25 * self.motion_duration_s:
            raise ConfigError(f"jerk_time_s must be in (0, motion_duration_s / 4 = "
                              f"{0.25 * self.motion_duration_s!r}], got {self.jerk_time_s!r}")
        if not 0.0 < self.max_tilt_rad < math.pi / 2:
            raise ConfigError(f"max_tilt_rad must be in (0, pi/2), got {self.max_tilt_rad!r}")
        if self.min_thrust_n < 0:
            raise ConfigError(f"min_thrust_n must be >= 0, got {self.min_thrust_n!r}")
        object.__setattr__(self, "state_weights",
                           float_tuple("state_weights", self.state_weights, 8, minimum=0.0))
        object.__setattr__(self, "input_weights",
                           float_tuple("input_weights", self.input_weights, 3, strictly_positive=True))
        low, high = float_tuple("correction_bounds_rad", self.correction_bounds_rad, 2)
        if not -math.pi / 2 < low <= high < math.pi / 2:
            raise ConfigError(f"correction_bounds_rad must be [min, max] inside (-pi/2, pi/2), got {[low, high]!r}")
        object.__setattr__(self, "correction_bounds_rad", (low, high))
        if self.estimator not in ("perfect", "kalman"):
            raise ConfigError(f"estimator must be one of ('perfect', 'kalman'), got {self.estimator!r}")
        for name, cls in (("kalman", KalmanSettings), ("lateral", LateralHoldSettings), ("osqp", OSQPSettings)):
            value = getattr(self, name)
            if isinstance(value, dict):
                try:
                    value = cls(**value)
                except TypeError as error:
                    raise ConfigError(f"{name} group has wrong keys: {error}") from None
                object.__setattr__(self, name, value)
            elif not isinstance(value, cls):
                raise ConfigError(f"{name} must be a mapping of its keys, got {value!r}")


@dataclass(frozen=True)
class PathSettings:
    """The planned path shared by the trajectory node and the swing-free planner (shared ``path.*`` keys)."""

    parabola_linear_coeff: float = _describe("a in z = a x + b x² (Section 4.1: 2) (1)")
    parabola_quadratic_coeff: float = _describe("b in z = a x + b x² (Section 4.1: -0.066) (1/m)")
    start_x_m: float = _describe("x where the motion starts (m)")
    end_x_m: float = _describe("x where the motion ends and is held (m)")

    def __post_init__(self) -> None:
        for name in ("parabola_linear_coeff", "parabola_quadratic_coeff", "start_x_m", "end_x_m"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))


class SwingFreePlan:
    """Smooth bang-bang time law x(t) along z = a x + b x² and the quasi-static reference it implies.

    Parameters
    ----------
    path : PathSettings
    motion_start_s, motion_duration_s, jerk_time_s : float
        See :class:`SwingFreeSettings`.
    gravity_m_s2 : float
    """

    def __init__(self, path: PathSettings, motion_start_s: float, motion_duration_s: float,
                 jerk_time_s: float, gravity_m_s2: float) -> None:
        self._a, self._b = path.parabola_linear_coeff, path.parabola_quadratic_coeff
        self._x0, self._t0 = path.start_x_m, motion_start_s
        self._g = gravity_m_s2
        t, tj = motion_duration_s, jerk_time_s
        self.duration_s = t
        # (segment start, duration, acceleration at start, at end) for unit peak acceleration
        unit = [(0.0, tj, 0.0, 1.0), (tj, 0.5 * t - 2 * tj, 1.0, 1.0), (0.5 * t - tj, 2 * tj, 1.0, -1.0),
                (0.5 * t + tj, 0.5 * t - 2 * tj, -1.0, -1.0), (t - tj, tj, -1.0, 0.0)]
        distance_per_unit = self._integrate(unit, t)[0]
        self.peak_accel_m_s2 = (path.end_x_m - path.start_x_m) / distance_per_unit
        scale = self.peak_accel_m_s2
        self._segments = []
        p = v = 0.0
        for start, duration, a0, a1 in unit:
            self._segments.append((start, duration, scale * a0, scale * a1, p, v))
            p, v = self._segment_state(duration, duration, scale * a0, scale * a1, p, v)[:2]
        self._end_x = self._x0 + p

    @staticmethod
    def _segment_state(tau: float, duration: float, a0: float, a1: float, p0: float, v0: float):
        """Position, velocity, acceleration, jerk ``tau`` into a raised-cosine segment from a0 to a1."""
        half = 0.5 * (a1 - a0)
        if duration <= 0.0 or half == 0.0:
            return p0 + v0 * tau + 0.5 * a0 * tau * tau, v0 + a0 * tau, a0, 0.0
        w = math.pi / duration
        accel = a0 + half * (1.0 - math.cos(w * tau))
        velocity = v0 + a0 * tau + half * (tau - math.sin(w * tau) / w)
        position = p0 + v0 * tau + 0.5 * a0 * tau * tau + half * (0.5 * tau * tau + (math.cos(w * tau) - 1.0) / (w * w))
        return position, velocity, accel, half * w * math.sin(w * tau)

    def _integrate(self, segments, t: float):
        p = v = 0.0
        for start, duration, a0, a1 in segments:
            if t <= start + duration:
                return self._segment_state(t - start, duration, a0, a1, p, v)
            p, v = self._segment_state(duration, duration, a0, a1, p, v)[:2]
        return p, v, 0.0, 0.0

    def time_law(self, t_s: float) -> tuple[float, float, float, float]:
        """x, ẋ, ẍ, x⃛ at time ``t_s`` (held at the end point before and after the motion)."""
        tau = t_s - self._t0
        if tau <= 0.0:
            return self._x0, 0.0, 0.0, 0.0
        if tau >= self.duration_s:
            return self._end_x, 0.0, 0.0, 0.0
        for start, duration, a0, a1, p0, v0 in self._segments:
            if tau <= start + duration:
                p, v, acc, jerk = self._segment_state(tau - start, duration, a0, a1, p0, v0)
                return self._x0 + p, v, acc, jerk
        return self._end_x, 0.0, 0.0, 0.0  # pragma: no cover (tau < duration ends in the last segment)

    def sample(self, t_s: float) -> tuple[np.ndarray, float, float]:
        """Planar reference ``[x, z, θ1, θ2, ẋ, ż, θ̇1, θ̇2]`` at ``t_s`` and the path acceleration (ẍ, z̈)."""
        x, xd, xdd, xddd = self.time_law(t_s)
        a, b = self._a, self._b
        slope = a + 2.0 * b * x
        zd = slope * xd
        zdd = slope * xdd + 2.0 * b * xd * xd
        zddd = slope * xddd + 6.0 * b * xd * xdd
        vertical = self._g + zdd
        angle = math.atan2(-xdd, vertical)
        # d/dt atan2(-ẍ, g + z̈) = (-x⃛ (g + z̈) + ẍ z⃛) / (ẍ² + (g + z̈)²)
        rate = (-xddd * vertical + xdd * zddd) / (xdd * xdd + vertical * vertical)
        row = np.array([x, (a + b * x) * x, angle, angle, xd, zd, rate, rate])
        return row, xdd, zdd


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
        ratio = horizon_dt_s / tick_s
        steps = round(ratio)
        if steps < 1 or abs(ratio - steps) > 1e-9 * max(1.0, ratio):
            raise ConfigError(f"horizon.dt_s ({horizon_dt_s!r}) must be an integer multiple >= 1 of tick_s "
                              f"({tick_s!r}), got ratio {ratio!r}")
        self.params, self.settings = params, settings
        self.tick_s = tick_s
        self.steps_per_solve = int(steps)
        self.horizon_steps, self.horizon_dt_s = int(horizon_steps), float(horizon_dt_s)
        self.plan = SwingFreePlan(path, settings.motion_start_s, settings.motion_duration_s,
                                  settings.jerk_time_s, params.gravity_m_s2)
        a, b = linearize_hover(params)
        a_d, b_d = discretize_zoh(a, b, horizon_dt_s)
        low, high = settings.correction_bounds_rad
        mpc_settings = MPCSettings(
            state_weights=settings.state_weights, input_weights=settings.input_weights, terminal_weight="dare",
            roll_bounds_rad=(-0.1, 0.1), pitch_bounds_rad=(low, high), min_thrust_n=settings.min_thrust_n,
            estimator=settings.estimator, kalman=settings.kalman, osqp=settings.osqp)
        self.mpc = LinearMPC(a_d, b_d, horizon_steps, mpc_settings, params.hover_thrust_n, params.max_thrust_n)
        self.estimator = None
        if settings.estimator == "kalman":
            from quadpend_control.controllers.estimator import PlanarKalmanFilter

            self.estimator = PlanarKalmanFilter(a_d, b_d, settings.kalman)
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
        self._solved_once = False
        self.last_result: MPCResult | None = None
        self.estimate = np.zeros(8)

    @property
    def nis(self) -> float:
        return 0.0 if self.estimator is None else self.estimator.nis

    def feed_forward(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Planned planar state and the input ``[ΔU1, φ, θ]`` (vertical thrust over hover, roll, pitch)."""
        row, xdd, zdd = self.plan.sample(t_s)
        vertical = self.params.gravity_m_s2 + zdd
        return row, np.array([self._mass * zdd, 0.0, math.atan2(xdd, vertical)])

    def step(self, tick: int, measurement: np.ndarray, reference_horizon: np.ndarray,
             reference_accel_m_s2: np.ndarray) -> AttitudeSetpoint:
        """Setpoint for ``tick`` (``reference_horizon`` and ``reference_accel_m_s2`` are not used)."""
        measurement = np.asarray(measurement, dtype=float)
        if measurement.shape != (16,) or not np.isfinite(measurement).all():
            raise InputError(f"swing-free loop needs a finite 16-element measurement, got {measurement!r}")
        t_s = tick * self.tick_s
        row, u_ff = self.feed_forward(t_s)
        if not self._solved_once or tick % self.steps_per_solve == 0:
            if self.estimator is None:
                estimate = measurement[list(PLANAR_INDICES)]
            else:
                estimate = self.estimator.step(measurement, self._applied)
            for i in range(self.horizon_steps + 1):
                self._rows[i] = self.plan.sample(t_s + i * self.horizon_dt_s)[0]
            result = self.mpc.solve(estimate - self._rows[0], self._zeros)
            self._correction = result.first_input
            self._applied = u_ff + self._correction
            self.estimate = estimate
            self.last_result = result
            self._solved_once = True
        bound = self.settings.max_tilt_rad
        vertical = min(max(self.params.hover_thrust_n + u_ff[0] + self._correction[0],
                           self.settings.min_thrust_n), self._max_thrust)
        pitch = min(max(u_ff[2] + self._correction[2], -bound), bound)
        roll = min(max(self.lateral.roll(measurement, vertical), -bound), bound)
        # the inner loop divides the vertical thrust by cos(roll) cos(pitch): keep the total within the limit
        vertical = min(vertical, self._max_thrust * math.cos(roll) * math.cos(pitch))
        # altitude: the inner z loop (Eq. 12) tracks the planned z with its feed-forward z̈, stiff enough
        # (KP = 130) to absorb a payload-mass error that the open feed-forward thrust M (g + z̈) would turn
        # into a lasting z offset; ``thrust_n`` reports the thrust this loop expects
        return AttitudeSetpoint(thrust_n=vertical, roll_rad=roll, pitch_rad=pitch, yaw_rad=0.0,
                                has_z_reference=True, z_ref_m=float(row[1]), z_rate_ref_m_s=float(row[5]),
                                z_accel_ref_m_s2=float(u_ff[0] / self._mass))
