"""Fixed-step explicit integrators for ``x' = f(t, x)``.

The plant uses classical RK4 by default; explicit Euler is kept because the paper integrates Eq. 4 with it
at 0.01 s (Section 2.2). These are the textbook steps on numpy arrays, for tests and offline analysis, and
the independent check of the plant's per-tick path: ``kernels.plant_step`` fuses the same RK4 / Euler step
with the dynamics in one compiled call (tests compare the two).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

Derivative = Callable[[float, np.ndarray], np.ndarray]


def euler_step(
    f: Derivative, t_s: float, x: np.ndarray, dt_s: float, k1: np.ndarray | None = None
) -> np.ndarray:
    """One explicit Euler step ``x + dt f(t, x)`` (first order; it multiplies an undamped oscillation's
    energy by ``1 + (w dt)^2`` per step). Pass ``k1 = f(t, x)`` when already known."""
    if k1 is None:
        k1 = f(t_s, x)
    return x + dt_s * k1


def rk4_step(
    f: Derivative, t_s: float, x: np.ndarray, dt_s: float, k1: np.ndarray | None = None
) -> np.ndarray:
    """One classical fourth-order Runge-Kutta step of size ``dt_s``.

    ``k1 = f(t, x)``, ``k2 = f(t + h/2, x + h/2 k1)``, ``k3 = f(t + h/2, x + h/2 k2)``,
    ``k4 = f(t + h, x + h k3)``, ``x + h/6 (k1 + 2 k2 + 2 k3 + k4)``.
    Pass ``k1`` when ``f(t, x)`` is already known (saves one evaluation).
    """
    half = 0.5 * dt_s
    if k1 is None:
        k1 = f(t_s, x)
    k2 = f(t_s + half, x + half * k1)
    k3 = f(t_s + half, x + half * k2)
    k4 = f(t_s + dt_s, x + dt_s * k3)
    return x + (dt_s / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def integrate_fixed(
    step: Callable[[Derivative, float, np.ndarray, float], np.ndarray],
    f: Derivative,
    t0_s: float,
    x0: np.ndarray,
    dt_s: float,
    steps: int,
) -> np.ndarray:
    """Apply ``step`` ``steps`` times from ``(t0_s, x0)``; returns the trajectory, shape (steps + 1, n).

    A convenience for tests and offline analysis, not for the per-tick path.
    """
    x = np.asarray(x0, dtype=float)
    out = np.empty((steps + 1, x.size))
    out[0] = x
    t = t0_s
    for k in range(steps):
        x = step(f, t, x, dt_s)
        t = t0_s + (k + 1) * dt_s
        out[k + 1] = x
    return out
