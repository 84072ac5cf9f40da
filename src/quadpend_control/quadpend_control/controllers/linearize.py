"""Hover linearisation and zero-order-hold discretisation of the planar model (paper §2.3, Eqs. 5-11).

The Jacobians are taken numerically from :func:`quadpend_sim.physics.dynamics.planar_state_derivative`, the very
function the simulator integrates, so the MPC and Kalman filter model cannot drift from the plant's equations.
"""

import math

import numpy as np
import scipy.linalg

from quadpend_sim.errors import ConfigError
from quadpend_sim.physics.dynamics import PLANAR_STATE_SIZE, planar_state_derivative
from quadpend_sim.settings.schema import VehicleParams

INPUT_SIZE = 3

# Central differences: truncation error ~ h² f''' and round-off ~ eps |f| / h balance at h ~ eps^(1/3) ≈ 6e-6
# (relative); the resulting Jacobian entries are accurate to ~1e-10 relative.
_STEP = np.finfo(float).eps ** (1.0 / 3.0)


def hover_input(params: VehicleParams) -> np.ndarray:
    """Equilibrium input in absolute terms, ``[U1, φ, θ] = [(m + m1 + m2) g, 0, 0]`` (paper Eq. 11).

    Returns
    -------
    ndarray, shape (3,)
        (N, rad, rad)
    """
    return np.array([params.hover_thrust_n, 0.0, 0.0])


def linearize_hover(params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time Jacobians of the planar model at hover (paper Eq. 5 before discretisation).

    The state is ``x = [x, z, θ1, θ2, ẋ, ż, θ̇1, θ̇2]`` at ``x_eq`` = 0 (Eq. 10; the model is invariant to the
    hover position), the input ``u = [U1 - U1_hover, φ_ref, θ_ref]`` at ``u_eq`` = 0 (Eqs. 9, 11). ``φ_ref``
    only tilts the thrust out of the X-Z plane, which the planar model does not contain: its column of ``B``
    is zero (kept for the paper's input layout, Eq. 7).

    Returns
    -------
    a : ndarray, shape (8, 8)
        ``∂ẋ/∂x`` (1/s, 1/s²).
    b : ndarray, shape (8, 3)
        ``∂ẋ/∂u`` (m/s² per N, m/s² per rad, rad/s² per rad).
    """
    u_eq = hover_input(params)

    def f(state: np.ndarray, u: np.ndarray) -> np.ndarray:
        return planar_state_derivative(state, u[0], u[1], u[2], params)

    x_eq = np.zeros(PLANAR_STATE_SIZE)
    a = np.empty((PLANAR_STATE_SIZE, PLANAR_STATE_SIZE))
    for j in range(PLANAR_STATE_SIZE):
        h = _STEP * max(1.0, abs(x_eq[j]))
        dx = np.zeros(PLANAR_STATE_SIZE)
        dx[j] = h
        a[:, j] = (f(x_eq + dx, u_eq) - f(x_eq - dx, u_eq)) / (2.0 * h)
    b = np.empty((PLANAR_STATE_SIZE, INPUT_SIZE))
    for j in range(INPUT_SIZE):
        h = _STEP * max(1.0, abs(u_eq[j]))
        du = np.zeros(INPUT_SIZE)
        du[j] = h
        b[:, j] = (f(x_eq, u_eq + du) - f(x_eq, u_eq - du)) / (2.0 * h)
    return a, b


def discretize_zoh(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation (paper Eq. 5): ``A_d = e^{A dt}``, ``B_d = ∫_0^dt e^{A s} ds B``.

    Both come from one matrix exponential of the augmented matrix ``[[A, B], [0, 0]] dt``.

    Parameters
    ----------
    a : ndarray, shape (n, n)
    b : ndarray, shape (n, m)
    dt_s : float
        Sample time > 0 (s); the MPC step, Section 4.1: 0.1 s.

    Returns
    -------
    a_d : ndarray, shape (n, n)
    b_d : ndarray, shape (n, m)
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or b.ndim != 2 or b.shape[0] != a.shape[0]:
        raise ConfigError(f"discretize_zoh needs A (n, n) and B (n, m), got {a.shape} and {b.shape}")
    if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float)) or not math.isfinite(dt_s) or dt_s <= 0.0:
        raise ConfigError(f"horizon.dt_s must be a finite number > 0, got {dt_s!r}")
    n, m = b.shape
    augmented = np.zeros((n + m, n + m))
    augmented[:n, :n] = a
    augmented[:n, n:] = b
    phi = scipy.linalg.expm(augmented * float(dt_s))
    return phi[:n, :n].copy(), phi[:n, n:].copy()
