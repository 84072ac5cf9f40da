"""Fixed-step explicit integrators for ``x' = f(t, x)``.

The plant uses classical RK4 by default; explicit Euler is kept because the paper integrates Eq. 4 with it
at 0.01 s (Section 2.2). Each comes twice: on numpy arrays (``rk4_step``, ``euler_step``; one temporary per
stage) and on plain lists of floats (``rk4_step_list``, ``euler_step_list``). For a 16-element state a numpy
call costs about 1 us of overhead, more than the arithmetic, so the plant's per-tick path keeps its state as
a list and uses the list versions (measured in docs/physics.md); both compute the same formula.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

Derivative = Callable[[float, np.ndarray], np.ndarray]
ListDerivative = Callable[[float, list], list]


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


def euler_step_list(
    f: ListDerivative, t_s: float, x: list[float], dt_s: float, k1: list[float] | None = None
) -> list[float]:
    """:func:`euler_step` on plain lists of floats (the plant's per-tick path; see module docstring)."""
    if k1 is None:
        k1 = f(t_s, x)
    return [a + dt_s * b for a, b in zip(x, k1, strict=True)]


def rk4_step_list(
    f: ListDerivative, t_s: float, x: list[float], dt_s: float, k1: list[float] | None = None
) -> list[float]:
    """:func:`rk4_step` on plain lists of floats (the plant's per-tick path; see module docstring)."""
    half = 0.5 * dt_s
    if k1 is None:
        k1 = f(t_s, x)
    k2 = f(t_s + half, [a + half * b for a, b in zip(x, k1, strict=True)])
    k3 = f(t_s + half, [a + half * b for a, b in zip(x, k2, strict=True)])
    k4 = f(t_s + dt_s, [a + dt_s * b for a, b in zip(x, k3, strict=True)])
    sixth = dt_s / 6.0
    return [a + sixth * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=True)]

