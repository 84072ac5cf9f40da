"""Equations of motion of the quadrotor carrying a planar double pendulum (paper Sections 2.1-2.2, corrected).

Model
-----
A rigid-body quadrotor (mass m, inertia diag(Ixx, Iyy, Izz), Z-Y-X Euler angles) carries a double pendulum
hinged at its centre of mass: point masses m1, m2 on massless rigid links L1, L2 that swing in the world X-Z
plane (paper Eq. 1: angles from the downward vertical, positive toward +x; z up). The hinge is at the centre
of mass, so the pendulum exerts no torque on the body; in y the masses move with the hinge.

Translation in the X-Z plane, with ``q = [x0, z0, theta1, theta2]``, ``mu = m1 + m2``, ``M = m + m1 + m2``,
follows from Lagrange's equations (derived with a computer-algebra system, see docs/physics.md)::

    M(q) q'' = Q - C(q, q') - G(q)

    M = [[M,           0,           mu L1 c1,          m2 L2 c2        ],
         [0,           M,           mu L1 s1,          m2 L2 s2        ],
         [mu L1 c1,    mu L1 s1,    mu L1^2,           m2 L1 L2 c12    ],
         [m2 L2 c2,    m2 L2 s2,    m2 L1 L2 c12,      m2 L2^2         ]]
    C = [-mu L1 s1 w1^2 - m2 L2 s2 w2^2,  mu L1 c1 w1^2 + m2 L2 c2 w2^2,
         m2 L1 L2 s12 w2^2,               -m2 L1 L2 s12 w1^2]
    G = [0,  M g,  mu g L1 s1,  m2 g L2 s2]
    Q = [Fx + Wx0 + Wx1 + Wx2,  Fz,  (Wx1 + Wx2) L1 c1,  Wx2 L2 c2]

with ``ci = cos(theta_i)``, ``c12 = cos(theta1 - theta2)``, ``wi = theta_i'``, thrust force ``F = U1 R e3``
and horizontal wind forces ``W`` on the quadrotor (0) and the masses (1, 2). The y axis carries the total
mass: ``M y'' = Fy + Wy0 + Wy1 + Wy2``. The 4x4 system is solved in closed form by eliminating [x0, z0] (its
Schur complement on the pendulum block is 2x2 and never singular). Rotation is Euler's rigid-body equation
``I w' = tau - w x I w`` with ``tau = [U2, U3, U4]`` and the Z-Y-X Euler-rate kinematics.

The equations are implemented once, as compiled kernels in :mod:`quadpend_sim.physics.kernels`; the
functions here give them a numpy interface (validation, shapes, new arrays) for the MPC model, tests and
analysis, and the plant calls the kernels directly on its preallocated arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from quadpend_sim.physics import kernels, layout
from quadpend_sim.settings.schema import VehicleParams

STATE_SIZE = 16
PLANAR_STATE_SIZE = 8


class StateIndex(IntEnum):
    """Layout of the 16-element simulator state (docs/architecture.md)."""

    X = 0
    Y = 1
    Z = 2
    ROLL = 3
    PITCH = 4
    YAW = 5
    THETA1 = 6
    THETA2 = 7
    VX = 8
    VY = 9
    VZ = 10
    P = 11
    Q = 12
    R = 13
    THETA1_RATE = 14
    THETA2_RATE = 15


class PlanarIndex(IntEnum):
    """Layout of the 8-element planar (MPC) state ``[x, z, theta1, theta2, x', z', theta1', theta2']``."""

    X = 0
    Z = 1
    THETA1 = 2
    THETA2 = 3
    VX = 4
    VZ = 5
    THETA1_RATE = 6
    THETA2_RATE = 7


_CONSTANTS_CACHE: dict[int, tuple[VehicleParams, np.ndarray]] = {}


def constants_vector(params: VehicleParams) -> np.ndarray:
    """The packed parameter products the kernels use (``layout.C_*``), cached by identity.

    The cache holds the parameter object, so its id stays valid. The array is shared: do not write into it
    (it stays writeable because numba compiles read-only arrays as a separate type).
    """
    entry = _CONSTANTS_CACHE.get(id(params))
    if entry is not None and entry[0] is params:
        return entry[1]
    m, m1, m2 = params.quad_mass_kg, params.mass1_kg, params.mass2_kg
    l1, l2, g = params.link1_length_m, params.link2_length_m, params.gravity_m_s2
    mu = m1 + m2
    consts = np.empty(layout.CONSTANTS_SIZE)
    consts[layout.C_M] = m
    consts[layout.C_M1] = m1
    consts[layout.C_M2] = m2
    consts[layout.C_TOTAL] = params.total_mass_kg
    consts[layout.C_L1] = l1
    consts[layout.C_L2] = l2
    consts[layout.C_G] = g
    consts[layout.C_MU_L1] = mu * l1
    consts[layout.C_M2_L2] = m2 * l2
    consts[layout.C_MU_L1_SQ] = mu * l1 * l1
    consts[layout.C_M2_L1_L2] = m2 * l1 * l2
    consts[layout.C_M2_L2_SQ] = m2 * l2 * l2
    consts[layout.C_WEIGHT] = params.hover_thrust_n
    consts[layout.C_MU_G_L1] = mu * g * l1
    consts[layout.C_M2_G_L2] = m2 * g * l2
    consts[layout.C_IXX] = params.inertia_xx_kg_m2
    consts[layout.C_IYY] = params.inertia_yy_kg_m2
    consts[layout.C_IZZ] = params.inertia_zz_kg_m2
    if len(_CONSTANTS_CACHE) > 64:  # parameter objects are few; bound the cache anyway
        _CONSTANTS_CACHE.clear()
    _CONSTANTS_CACHE[id(params)] = (params, consts)
    return consts


def planar_mass_matrix(theta1_rad: float, theta2_rad: float, params: VehicleParams) -> np.ndarray:
    """The 4x4 mass matrix M(q) of ``q = [x0, z0, theta1, theta2]`` (Lagrange; the paper omits it).

    Returns
    -------
    ndarray, shape (4, 4)
        Symmetric positive-definite, in kg / kg m / kg m^2 by block.
    """
    c = constants_vector(params)
    d = theta1_rad - theta2_rad
    b11, b12, b21, b22, d11, d12, d22 = kernels.mass_matrix_entries(
        c, math.sin(theta1_rad), math.cos(theta1_rad), math.sin(theta2_rad), math.cos(theta2_rad), math.cos(d)
    )
    total = c[layout.C_TOTAL]
    return np.array(
        [
            [total, 0.0, b11, b12],
            [0.0, total, b21, b22],
            [b11, b21, d11, d12],
            [b12, b22, d12, d22],
        ]
    )


def planar_bias_forces(
    theta1_rad: float,
    theta2_rad: float,
    theta1_rate_rad_s: float,
    theta2_rate_rad_s: float,
    params: VehicleParams,
) -> np.ndarray:
    """``C(q, q') + G(q)`` of the planar equations, shape (4,) (N, N, N m, N m)."""
    c = constants_vector(params)
    d = theta1_rad - theta2_rad
    return np.array(
        kernels.bias_terms(
            c,
            math.sin(theta1_rad),
            math.cos(theta1_rad),
            math.sin(theta2_rad),
            math.cos(theta2_rad),
            math.sin(d),
            float(theta1_rate_rad_s),  # float64 whatever the caller's type, as the compiled signature
            float(theta2_rate_rad_s),
        )
    )


# ---------------------------------------------------------------------------------------------------------
# Full 16-state model
# ---------------------------------------------------------------------------------------------------------


def wind_vector(wind_forces) -> np.ndarray:
    """``wind_forces`` (shape (3, 2): rows quad, mass1, mass2; columns x, y) flattened for the kernels."""
    w = np.asarray(wind_forces, dtype=float)
    if w.shape != (3, 2):
        raise ValueError(
            f"wind_forces must have shape (3, 2) (rows quad, mass1, mass2; columns x, y), got {w.shape}"
        )
    return np.ascontiguousarray(w).reshape(6)


_NO_WIND = np.zeros(6)


def state_derivative(
    state: np.ndarray,
    applied_inputs: np.ndarray,
    params: VehicleParams,
    wind_forces: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Time derivative of the 16-element state (paper Eqs. 1-4, corrected; see module docstring).

    Parameters
    ----------
    state : ndarray, shape (16,)
        Layout :class:`StateIndex` (m, rad, m/s, rad/s).
    applied_inputs : array_like, shape (4,)
        ``[U1, U2, U3, U4]`` after rotor allocation and saturation (N, N m, N m, N m).
    params : VehicleParams
    wind_forces : array_like, shape (3, 2), optional
        Horizontal world-frame wind forces (N); rows quadrotor, m1, m2; columns x, y.
    out : ndarray, shape (16,), optional
        Written in place and returned when given.

    Returns
    -------
    ndarray, shape (16,)
    """
    x = np.ascontiguousarray(state, dtype=float)
    u = np.ascontiguousarray(applied_inputs, dtype=float)
    if x.shape != (STATE_SIZE,) or u.shape != (4,):
        raise ValueError(f"state must have shape (16,) and applied_inputs (4,), got {x.shape} and {u.shape}")
    wind = _NO_WIND if wind_forces is None else wind_vector(wind_forces)
    direct = (out is not None and out.dtype == np.float64 and out.flags.c_contiguous and out.flags.writeable
              and out.shape == (STATE_SIZE,))
    target = out if direct else np.empty(STATE_SIZE)
    kernels.derivative_into(x, u, constants_vector(params), wind, wind_forces is not None, target)
    if out is None or direct:
        return target
    out[:] = target
    return out


def planar_state_derivative(
    planar_state: np.ndarray, thrust_n: float, roll_rad: float, pitch_rad: float, params: VehicleParams
) -> np.ndarray:
    """Derivative of the planar state ``[x, z, theta1, theta2, x', z', theta1', theta2']`` (the MPC model).

    The attitude is an input (yaw = 0), so the world thrust is
    ``U1 [cos(roll) sin(pitch), -, cos(pitch) cos(roll)]`` (paper Eq. 4); the pendulum and translation use
    the same closed-form mass-matrix solve as :func:`state_derivative`.

    Returns
    -------
    ndarray, shape (8,)
    """
    _, _, th1, th2, vx, vz, w1, w2 = np.asarray(planar_state, dtype=float).tolist()
    cphi = math.cos(roll_rad)
    fx = thrust_n * (math.sin(pitch_rad) * cphi)  # the same float operations as state_derivative at yaw 0
    fz = thrust_n * (math.cos(pitch_rad) * cphi)
    consts = constants_vector(params)
    ax, az, a1, a2 = kernels.planar_accelerations(consts, th1, th2, w1, w2, fx, fz, 0.0, 0.0)
    return np.array([vx, vz, w1, w2, ax, az, a1, a2])


def thrust_direction(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """World thrust direction ``R e3`` for ``R = Rz(yaw) Ry(pitch) Rx(roll)``, shape (3,)."""
    sphi, cphi = math.sin(roll_rad), math.cos(roll_rad)
    sth, cth = math.sin(pitch_rad), math.cos(pitch_rad)
    spsi, cpsi = math.sin(yaw_rad), math.cos(yaw_rad)
    return np.array([cpsi * sth * cphi + spsi * sphi, spsi * sth * cphi - cpsi * sphi, cth * cphi])


def mass_positions(state: np.ndarray, params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """World positions of m1 and m2 (paper Eq. 1; y equal to the hinge's), each shape (3,) (m)."""
    x, y, z = state[0], state[1], state[2]
    th1, th2 = state[StateIndex.THETA1], state[StateIndex.THETA2]
    l1, l2 = params.link1_length_m, params.link2_length_m
    p1 = np.array([x + l1 * math.sin(th1), y, z - l1 * math.cos(th1)])
    p2 = np.array([p1[0] + l2 * math.sin(th2), y, p1[2] - l2 * math.cos(th2)])
    return p1, p2


def mass_velocities(state: np.ndarray, params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """World velocities of m1 and m2 (time derivative of Eq. 1), each shape (3,) (m/s)."""
    vx, vy, vz = state[StateIndex.VX], state[StateIndex.VY], state[StateIndex.VZ]
    th1, th2 = state[StateIndex.THETA1], state[StateIndex.THETA2]
    w1, w2 = state[StateIndex.THETA1_RATE], state[StateIndex.THETA2_RATE]
    l1, l2 = params.link1_length_m, params.link2_length_m
    v1 = np.array([vx + l1 * math.cos(th1) * w1, vy, vz + l1 * math.sin(th1) * w1])
    v2 = np.array([v1[0] + l2 * math.cos(th2) * w2, vy, v1[2] + l2 * math.sin(th2) * w2])
    return v1, v2


def mechanical_energy(state: np.ndarray, params: VehicleParams) -> float:
    """Total mechanical energy (J): translational and rotational kinetic plus gravitational potential.

    ``E = 1/2 m |v0|^2 + 1/2 m1 |v1|^2 + 1/2 m2 |v2|^2 + 1/2 w^T I w + g (m z0 + m1 z1 + m2 z2)``.
    """
    state = np.asarray(state, dtype=float)
    v0 = state[8:11]
    v1, v2 = mass_velocities(state, params)
    p1, p2 = mass_positions(state, params)
    p, q, r = state[11:14]
    kinetic = 0.5 * (params.quad_mass_kg * v0 @ v0 + params.mass1_kg * v1 @ v1 + params.mass2_kg * v2 @ v2)
    rotational = 0.5 * (
        params.inertia_xx_kg_m2 * p * p + params.inertia_yy_kg_m2 * q * q + params.inertia_zz_kg_m2 * r * r
    )
    potential = params.gravity_m_s2 * (
        params.quad_mass_kg * state[2] + params.mass1_kg * p1[2] + params.mass2_kg * p2[2]
    )
    return float(kinetic + rotational + potential)


def input_power(
    state: np.ndarray,
    applied_inputs: np.ndarray,
    params: VehicleParams,
    wind_forces: np.ndarray | None = None,
) -> float:
    """Power of the non-conservative forces (W): ``U1 (R e3) . v0 + tau . w + sum_i W_i . v_i``.

    By the work-energy theorem ``dE/dt`` equals this (``E`` from :func:`mechanical_energy`).
    """
    state = np.asarray(state, dtype=float)
    u = np.asarray(applied_inputs, dtype=float)
    power = u[0] * float(thrust_direction(state[3], state[4], state[5]) @ state[8:11]) + float(
        u[1:] @ state[11:14]
    )
    if wind_forces is not None:
        w = np.asarray(wind_forces, dtype=float)
        v1, v2 = mass_velocities(state, params)
        power += float(w[0] @ state[8:10] + w[1] @ v1[:2] + w[2] @ v2[:2])
    return power


@dataclass(frozen=True)
class LinkForces:
    """Forces of the massless links and the body accelerations at one instant (world frame, paper Eq. 2).

    Sign conventions (each vector is the force that the named link exerts ON the named body):

    - ``link1_on_quad_n``: link 1 on the quadrotor (= -``link1_on_mass1_n``); at hover ``[0, 0, -(m1+m2) g]``.
      This is "T1 acting on the quadrotor" of the state message. The paper's plotted ``T1X, T1Z``
      (Fig. 9, ~ +6 N) are the components of ``link1_on_mass1_n``.
    - ``link1_on_mass1_n``: link 1 on m1 (``T1 [-sin th1, ., cos th1]`` in x-z, paper Eq. 2).
    - ``link2_on_mass2_n``: link 2 on m2 (``T2 [-sin th2, ., cos th2]`` in x-z); link 2 pushes m1 with the
      opposite force. This is "T2 acting on mass 2" of the state message.

    The x-z parts lie along the links. The y parts (non-zero only when the hinge accelerates in y or wind
    pushes in y) are the out-of-plane constraint forces that keep the masses in the hinge's y (the planar
    pendulum assumption). ``tension1_n``, ``tension2_n`` are the scalar tensions ``T1``, ``T2`` of Eq. 2
    (positive = taut).
    """

    link1_on_quad_n: np.ndarray
    link1_on_mass1_n: np.ndarray
    link2_on_mass2_n: np.ndarray
    tension1_n: float
    tension2_n: float
    mass1_position_m: np.ndarray
    mass2_position_m: np.ndarray
    quad_acceleration_m_s2: np.ndarray
    mass1_acceleration_m_s2: np.ndarray
    mass2_acceleration_m_s2: np.ndarray

    @classmethod
    def from_packed(cls, link: np.ndarray) -> LinkForces:
        """From the packed layout ``layout.LINK_*`` (copies, so ``link`` may be reused)."""
        link1_on_quad = link[layout.LINK1_ON_QUAD].copy()
        return cls(
            link1_on_quad_n=link1_on_quad,
            link1_on_mass1_n=-link1_on_quad,
            link2_on_mass2_n=link[layout.LINK2_ON_MASS2].copy(),
            tension1_n=float(link[layout.LINK_TENSION1]),
            tension2_n=float(link[layout.LINK_TENSION2]),
            mass1_position_m=link[layout.LINK_MASS1_POSITION].copy(),
            mass2_position_m=link[layout.LINK_MASS2_POSITION].copy(),
            quad_acceleration_m_s2=link[layout.LINK_QUAD_ACCELERATION].copy(),
            mass1_acceleration_m_s2=link[layout.LINK_MASS1_ACCELERATION].copy(),
            mass2_acceleration_m_s2=link[layout.LINK_MASS2_ACCELERATION].copy(),
        )


def link_forces_from_derivative(
    state: np.ndarray,
    derivative: np.ndarray,
    params: VehicleParams,
    wind_forces: np.ndarray | None = None,
) -> LinkForces:
    """:class:`LinkForces` from a state and its already computed :func:`state_derivative` (no second solve).

    ``T2_vec = m2 (a2 - g_vec) - W2`` and ``T1_vec = m1 (a1 - g_vec) - W1 + T2_vec``, ``g_vec = [0, 0, -g]``.
    """
    x = np.ascontiguousarray(state, dtype=float)
    d = np.ascontiguousarray(derivative, dtype=float)
    if x.shape != (STATE_SIZE,) or d.shape != (STATE_SIZE,):
        raise ValueError(f"state and derivative must have shape (16,), got {x.shape} and {d.shape}")
    link = np.empty(layout.LINK_SIZE)
    wind = _NO_WIND if wind_forces is None else wind_vector(wind_forces)
    kernels.link_forces_into(constants_vector(params), x, d, wind, link)
    return LinkForces.from_packed(link)


def link_forces(
    state: np.ndarray,
    applied_inputs: np.ndarray,
    params: VehicleParams,
    wind_forces: np.ndarray | None = None,
) -> LinkForces:
    """Link forces, scalar tensions (paper Eq. 2), mass positions and accelerations at ``state``.

    See :class:`LinkForces` for the sign conventions.
    """
    derivative = state_derivative(state, applied_inputs, params, wind_forces)
    return link_forces_from_derivative(state, derivative, params, wind_forces)
