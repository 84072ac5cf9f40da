"""Reference trajectory: the paper's parabolic path with a chosen time law.

The path is the parabola of Section 4.1,

    z = a x + b x²,   a = 2, b = -0.066,   y = 0,

flown from the start point (0, 0). The paper gives the path only, not the time law x_d(t); the time law is
our assumption and is selectable (``time_law``): ``trapezoid`` (default, trapezoidal velocity in x),
``constant_speed``, ``minimum_jerk`` (quintic) and ``step``. docs/trajectory.md explains the default
(trapezoid from x = 0 to the apex x = a / (2|b|) in 12 s with 0.25 s ramps, then hover at the apex).

The z reference follows from x by the chain rule:

    z_d = a x_d + b x_d²,   ż_d = (a + 2 b x_d) ẋ_d,   z̈_d = (a + 2 b x_d) ẍ_d + 2 b ẋ_d².

This module is pure (numpy only); ``trajectory_node`` and the headless runner both wrap
:class:`ParabolaTrajectory`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from quadpend_sim.errors import InputError
from quadpend_sim.settings.schema import TrajectorySettings

# Below this |b| (1/m) the closed-form cubic of the foot point would work with apex coordinates beyond
# ~1e30 m and overflow, so the foot point is found by Newton from the tangent line's foot instead.
_NEAR_LINE_B = 1e-30



def parabola_distance(x, z, linear_coeff: float, quadratic_coeff: float) -> np.ndarray:
    """Euclidean distance from points (x, z) to the whole parabola z = a u + b u².

    The foot point u* minimises (u - x)² + (a u + b u² - z)². In apex coordinates (t = u - u_a,
    u_a = -a / (2b), z_a = -a² / (4b), X = x - u_a, Z = z - z_a) the stationarity condition is the
    depressed cubic

        2 b² t³ + (1 - 2 b Z) t - X = 0,

    solved in closed form (stable Cardano for one real root, the trigonometric form for three, keeping the
    root of least distance), then polished by one guarded Newton step on the cubic in the original
    coordinates, where it is well conditioned. b = 0 is the line z = a x.

    Parameters
    ----------
    x, z : array_like
        Point coordinates (m), broadcast against each other.
    linear_coeff, quadratic_coeff : float
        a (1) and b (1/m) of the parabola.

    Returns
    -------
    numpy.ndarray
        Distances (m), the broadcast shape of ``x`` and ``z``.
    """
    a = float(linear_coeff)
    b = float(quadratic_coeff)
    x, z = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(z, dtype=float))
    if b == 0.0:
        return np.abs(z - a * x) / math.hypot(1.0, a)
    if abs(b) < _NEAR_LINE_B:
        # foot point on the line z = a x, then Newton (the curvature is negligible at any sane scale)
        u = (x + a * z) / (1.0 + a * a)
        for _ in range(3):
            u = _newton_foot(u, x, z, a, b)
        return np.hypot(u - x, (a + b * u) * u - z)

    u_apex = -a / (2.0 * b)
    z_apex = -a * a / (4.0 * b)
    big_x = x - u_apex
    big_z = z - z_apex
    p = (1.0 - 2.0 * b * big_z) / (2.0 * b * b)
    q = -big_x / (2.0 * b * b)
    disc = 0.25 * q * q + p * p * p / 27.0

    # one real root: w is the cube root of larger magnitude, so w - p/(3w) does not cancel
    sq = np.sqrt(np.maximum(disc, 0.0))
    w = np.cbrt(-0.5 * q - np.copysign(sq, q))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_one = np.where(w != 0.0, w - p / (3.0 * w), 0.0)
    candidates = [t_one]
    three = disc < 0.0  # implies p < 0
    if np.any(three):
        neg_p = np.where(three, -p, 1.0)
        radius = 2.0 * np.sqrt(neg_p / 3.0)
        cos_arg = np.clip(np.where(three, 3.0 * q / (-neg_p * radius), 0.0), -1.0, 1.0)
        phi = np.arccos(cos_arg) / 3.0
        for k in range(3):
            t_k = radius * np.cos(phi - 2.0 * math.pi * k / 3.0)
            candidates.append(np.where(three, t_k, t_one))

    best = None
    best_d2 = None
    for t in candidates:
        u = _newton_foot(t + u_apex, x, z, a, b)
        d2 = (u - x) ** 2 + ((a + b * u) * u - z) ** 2
        if best is None:
            best, best_d2 = u, d2
        else:
            better = d2 < best_d2
            best = np.where(better, u, best)
            best_d2 = np.where(better, d2, best_d2)
    return np.sqrt(best_d2)


def _newton_foot(u, x, z, a: float, b: float):
    """One Newton step on the foot-point cubic g(u), kept only where it lowers the squared distance."""
    r = (a + b * u) * u - z
    slope = a + 2.0 * b * u
    g = (u - x) + r * slope
    dg = 1.0 + slope * slope + 2.0 * b * r
    with np.errstate(divide="ignore", invalid="ignore"):
        u_new = np.where(dg != 0.0, u - g / dg, u)
    d2_old = (u - x) ** 2 + r * r
    d2_new = (u_new - x) ** 2 + ((a + b * u_new) * u_new - z) ** 2
    return np.where(d2_new <= d2_old, u_new, u)


class ParabolaTrajectory:
    """Reference position, velocity and acceleration along the parabola z = a x + b x² (Section 4.1).

    Parameters
    ----------
    settings : TrajectorySettings
        Path coefficients and time law.

    Notes
    -----
    ``sample`` works on Python floats; ``sample_many`` is vectorised. Both paths implement the same
    formulas with the same operations and agree bit for bit (tested). The MPC's reference rows are built
    by :mod:`quadpend_sim.reference.preview`, from ``sample`` in trajectory_node and from ``sample_many`` in
    the headless runner.
    """

    def __init__(self, settings: TrajectorySettings) -> None:
        self.settings = settings
        self._a = settings.parabola_linear_coeff
        self._b = settings.parabola_quadratic_coeff
        self._x0 = settings.start_x_m
        self._x1 = settings.end_x_m
        self._t0 = settings.motion_start_s
        self._dur = settings.motion_duration_s
        self._dx = self._x1 - self._x0
        law = settings.time_law
        if law == "trapezoid":
            ramp = settings.ramp_time_s
            self._ramp = ramp
            self._cruise_v = self._dx / (self._dur - ramp)  # area of the trapezoid = distance
            self._accel = self._cruise_v / ramp
            self._knots = np.array([0.0, ramp, self._dur - ramp, self._dur])
            self._knot_signs = np.array([1.0, -1.0, -1.0, 1.0])
        self._law: Callable[[float], tuple[float, float, float]] = getattr(self, f"_{law}")
        self._law_many: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]] = getattr(
            self, f"_{law}_many")

    # ----------------------------------------------------------------------------------------- path

    @property
    def apex_x_m(self) -> float:
        """x of the parabola's apex, -a / (2b) (m); +inf for a straight line (b = 0)."""
        return math.inf if self._b == 0.0 else -self._a / (2.0 * self._b)

    @property
    def x_range_m(self) -> tuple[float, float]:
        """(min, max) of x along the planned path (m)."""
        return (min(self._x0, self._x1), max(self._x0, self._x1))

    @property
    def equation(self) -> str:
        """The configured path as plot text, e.g. ``z = 2x − 0.066x²`` for the paper's coefficients."""
        text = ""
        for coeff, power in ((self._a, "x"), (self._b, "x²")):
            if coeff == 0.0:
                continue
            term = ("" if abs(coeff) == 1.0 else f"{abs(coeff):g}") + power
            if text:
                text += (" − " if coeff < 0 else " + ") + term
            else:
                text = ("−" if coeff < 0 else "") + term
        return f"z = {text or '0'}"

    def path_z(self, x):
        """z = a x + b x² of the path at ``x`` (m); scalar or array."""
        return (self._a + self._b * x) * x

    def planned_path(self, num_points: int) -> np.ndarray:
        """The whole planned path from start_x_m to end_x_m as ``(num_points, 3)`` rows [x, 0, z] (m)."""
        if isinstance(num_points, bool) or not isinstance(num_points, (int, np.integer)) or num_points < 2:
            raise InputError(f"num_points must be an int >= 2, got {num_points!r}")
        xs = np.linspace(self._x0, self._x1, int(num_points))
        path = np.zeros((xs.size, 3))
        path[:, 0] = xs
        path[:, 2] = self.path_z(xs)
        return path

    def distance_to_path(self, x_m: float, z_m: float) -> float:
        """Euclidean distance from the point (x, z) to the parabola (m); see :func:`parabola_distance`."""
        return float(parabola_distance(x_m, z_m, self._a, self._b))

    def distance_to_path_many(self, x_m, z_m) -> np.ndarray:
        """Vectorised :meth:`distance_to_path` (m), the broadcast shape of ``x_m`` and ``z_m``."""
        return parabola_distance(x_m, z_m, self._a, self._b)

    def distance_to_segment_many(self, x_m, z_m) -> np.ndarray:
        """Distance from points (x, z) to the planned segment of the parabola, start point to end point (m).

        Unlike :meth:`distance_to_path_many` (the whole parabola), a point beyond either end is measured to
        the nearest point of the flown arc, so hovering past the end point or behind the start counts.
        The foot point is the nearest of 401 arc samples, refined by Newton steps on the foot-point cubic
        and clamped to the x range; the end points are candidates too.
        """
        x, z = np.broadcast_arrays(np.asarray(x_m, dtype=float), np.asarray(z_m, dtype=float))
        lo, hi = self.x_range_m
        a, b = self._a, self._b
        grid = np.linspace(lo, hi, 401)
        grid_z = (a + b * grid) * grid
        flat_x, flat_z = x.reshape(-1), z.reshape(-1)
        u = np.empty_like(flat_x)
        for start in range(0, flat_x.size, 4096):  # bounded memory: 4096 x 401 distances at a time
            chunk = slice(start, start + 4096)
            d2 = (flat_x[chunk, None] - grid) ** 2 + (flat_z[chunk, None] - grid_z) ** 2
            u[chunk] = grid[np.argmin(d2, axis=1)]
        for _ in range(4):
            u = np.clip(_newton_foot(u, flat_x, flat_z, a, b), lo, hi)
        best = np.hypot(u - flat_x, (a + b * u) * u - flat_z)
        for end in (lo, hi):
            best = np.minimum(best, np.hypot(end - flat_x, (a + b * end) * end - flat_z))
        return best.reshape(x.shape)

    # ---------------------------------------------------------------------------------- sampling

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference at time ``t_s`` (s).

        Returns
        -------
        position, velocity, acceleration : numpy.ndarray
            Each of shape (3,), world [x, y, z] in m, m/s, m/s² (y components are 0).
        """
        if not math.isfinite(t_s):
            raise InputError(f"t_s must be finite, got {t_s!r}")
        x, xd, xdd = self._law(float(t_s))
        slope = self._a + 2.0 * self._b * x
        return (np.array((x, 0.0, (self._a + self._b * x) * x)),
                np.array((xd, 0.0, slope * xd)),
                np.array((xdd, 0.0, slope * xdd + 2.0 * self._b * xd * xd)))

    def sample_many(self, times_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised :meth:`sample`: ``(n,)`` times (s) -> positions, velocities, accelerations (n, 3)."""
        t = np.asarray(times_s, dtype=float).reshape(-1)
        if not np.all(np.isfinite(t)):
            raise InputError(f"times_s must be finite, got {t[~np.isfinite(t)][0]!r}")
        # every branch is evaluated at every time: one far outside the motion (1e300 s) overflows in the branches
        # that np.where then discards, and its sample is the end's
        with np.errstate(over="ignore", invalid="ignore"):
            x, xd, xdd = self._law_many(t)
        slope = self._a + 2.0 * self._b * x
        pos = np.zeros((t.size, 3))
        vel = np.zeros((t.size, 3))
        acc = np.zeros((t.size, 3))
        pos[:, 0] = x
        pos[:, 2] = (self._a + self._b * x) * x
        vel[:, 0] = xd
        vel[:, 2] = slope * xd
        acc[:, 0] = xdd
        acc[:, 2] = slope * xdd + 2.0 * self._b * xd * xd
        return pos, vel, acc

    # ------------------------------------------------------------------------------- time laws
    # Each returns x, ẋ, ẍ; the vectorised variant evaluates the scalar one's branches with the same
    # operations in the same order, so the two agree bit for bit (the preview of the headless runner is
    # sampled vectorised, the node's per tick).

    def _trapezoid(self, t: float) -> tuple[float, float, float]:
        s = t - self._t0
        if s <= 0.0:
            return self._x0, 0.0, (self._accel if s == 0.0 else 0.0)
        acc, ramp, dur = self._accel, self._ramp, self._dur
        if s < ramp:
            return self._x0 + 0.5 * acc * s * s, acc * s, acc
        if s < dur - ramp:
            return self._x0 + self._cruise_v * (s - 0.5 * ramp), self._cruise_v, 0.0
        if s < dur:
            r = dur - s
            return self._x1 - 0.5 * acc * r * r, acc * r, -acc
        return self._x1, 0.0, 0.0

    def _trapezoid_many(self, t: np.ndarray):
        # the branches of _trapezoid, each with the same operations in the same order (bit for bit)
        s = t - self._t0
        acc, ramp, dur = self._accel, self._ramp, self._dur
        r = dur - s
        branches = [s <= 0.0, s < ramp, s < dur - ramp, s < dur]
        x = np.select(branches, [self._x0, self._x0 + 0.5 * acc * s * s, self._x0 + self._cruise_v * (s - 0.5 * ramp),
                                 self._x1 - 0.5 * acc * r * r], self._x1)
        xd = np.select(branches, [0.0, acc * s, self._cruise_v, acc * r], 0.0)
        xdd = np.select(branches, [np.where(s == 0.0, acc, 0.0), acc, 0.0, -acc], 0.0)
        return x, xd, xdd

    def _constant_speed(self, t: float) -> tuple[float, float, float]:
        s = t - self._t0
        if s < 0.0:
            return self._x0, 0.0, 0.0
        if s < self._dur:
            v = self._dx / self._dur
            return self._x0 + v * s, v, 0.0
        return self._x1, 0.0, 0.0

    def _constant_speed_many(self, t: np.ndarray):
        s = t - self._t0
        v = self._dx / self._dur
        branches = [s < 0.0, s < self._dur]
        x = np.select(branches, [self._x0, self._x0 + v * s], self._x1)
        return x, np.select(branches, [0.0, v], 0.0), np.zeros_like(s)

    def _minimum_jerk(self, t: float) -> tuple[float, float, float]:
        tau = min(max((t - self._t0) / self._dur, 0.0), 1.0)
        dx, dur = self._dx, self._dur
        tau2 = tau * tau
        return (self._x0 + dx * tau2 * tau * (10.0 - 15.0 * tau + 6.0 * tau2),
                dx / dur * 30.0 * tau2 * (1.0 - tau) ** 2,
                dx / (dur * dur) * 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau))

    def _minimum_jerk_many(self, t: np.ndarray):
        tau = np.clip((t - self._t0) / self._dur, 0.0, 1.0)
        dx, dur = self._dx, self._dur
        tau2 = tau * tau
        # Python's float ** 2 is libm's pow, numpy's a product: they differ in the last bit now and then
        rest_sq = np.fromiter(((1.0 - v) ** 2 for v in tau.tolist()), float, tau.size)
        return (self._x0 + dx * tau2 * tau * (10.0 - 15.0 * tau + 6.0 * tau2),
                dx / dur * 30.0 * tau2 * rest_sq,
                dx / (dur * dur) * 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau))

    def _step(self, t: float) -> tuple[float, float, float]:
        return (self._x1 if t >= self._t0 else self._x0), 0.0, 0.0

    def _step_many(self, t: np.ndarray):
        return np.where(t >= self._t0, self._x1, self._x0), np.zeros_like(t), np.zeros_like(t)
