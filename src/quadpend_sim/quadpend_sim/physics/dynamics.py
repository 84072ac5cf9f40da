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

All per-tick functions take plain floats internally (``ndarray.tolist``): for 16-element states scalar
``math`` is several times faster than numpy calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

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


@dataclass(frozen=True)
class _Constants:
    """Products of the parameters that the equations use, computed once per parameter object."""

    m: float
    m1: float
    m2: float
    total: float  # M = m + m1 + m2 (same float as VehicleParams.total_mass_kg, so hover is exact)
    l1: float
    l2: float
    g: float
    mu_l1: float  # (m1 + m2) L1
    m2_l2: float  # m2 L2
    mu_l1_sq: float  # (m1 + m2) L1^2
    m2_l1_l2: float  # m2 L1 L2
    m2_l2_sq: float  # m2 L2^2
    weight: float  # M g
    mu_g_l1: float  # (m1 + m2) g L1
    m2_g_l2: float  # m2 g L2
    ixx: float
    iyy: float
    izz: float


_CONSTANTS_CACHE: dict[int, tuple[VehicleParams, _Constants]] = {}


def _constants(params: VehicleParams) -> _Constants:
    """Derived constants of ``params`` (cached by identity; the cache holds the object, so ids stay valid)."""
    entry = _CONSTANTS_CACHE.get(id(params))
    if entry is not None and entry[0] is params:
        return entry[1]
    m, m1, m2 = params.quad_mass_kg, params.mass1_kg, params.mass2_kg
    l1, l2, g = params.link1_length_m, params.link2_length_m, params.gravity_m_s2
    mu = m1 + m2
    total = params.total_mass_kg
    consts = _Constants(
        m=m,
        m1=m1,
        m2=m2,
        total=total,
        l1=l1,
        l2=l2,
        g=g,
        mu_l1=mu * l1,
        m2_l2=m2 * l2,
        mu_l1_sq=mu * l1 * l1,
        m2_l1_l2=m2 * l1 * l2,
        m2_l2_sq=m2 * l2 * l2,
        weight=params.hover_thrust_n,
        mu_g_l1=mu * g * l1,
        m2_g_l2=m2 * g * l2,
        ixx=params.inertia_xx_kg_m2,
        iyy=params.inertia_yy_kg_m2,
        izz=params.inertia_zz_kg_m2,
    )
    if len(_CONSTANTS_CACHE) > 64:  # parameter objects are few; bound the cache anyway
        _CONSTANTS_CACHE.clear()
    _CONSTANTS_CACHE[id(params)] = (params, consts)
    return consts


# ---------------------------------------------------------------------------------------------------------
# The planar mass matrix: one definition, used by the closed-form solve, the 4x4 matrix and the MPC model
# ---------------------------------------------------------------------------------------------------------


def _mass_matrix_entries(c: _Constants, s1: float, c1: float, s2: float, c2: float, c12: float):
    """Entries of M(q): coupling block B (rows x0, z0; columns theta1, theta2) and pendulum block D.

    The translational block is ``M_tot * I2`` (``c.total``).
    """
    b11 = c.mu_l1 * c1
    b12 = c.m2_l2 * c2
    b21 = c.mu_l1 * s1
    b22 = c.m2_l2 * s2
    d11 = c.mu_l1_sq
    d12 = c.m2_l1_l2 * c12
    d22 = c.m2_l2_sq
    return b11, b12, b21, b22, d11, d12, d22


def _bias_terms(c: _Constants, s1, c1, s2, c2, s12, w1, w2):
    """C(q, q') + G(q) of the planar equations (Coriolis/centripetal plus gravity)."""
    w1_sq = w1 * w1
    w2_sq = w2 * w2
    hx = -c.mu_l1 * s1 * w1_sq - c.m2_l2 * s2 * w2_sq
    hz = c.mu_l1 * c1 * w1_sq + c.m2_l2 * c2 * w2_sq + c.weight
    h1 = c.m2_l1_l2 * s12 * w2_sq + c.mu_g_l1 * s1
    h2 = -c.m2_l1_l2 * s12 * w1_sq + c.m2_g_l2 * s2
    return hx, hz, h1, h2


def _planar_accelerations(c: _Constants, th1, th2, w1, w2, qx, qz, q1, q2):
    """Solve ``M(q) q'' = Q - C - G`` for ``q'' = [x0'', z0'', theta1'', theta2'']`` in closed form.

    ``qx, qz, q1, q2`` are the generalised forces Q. Eliminating [x0, z0] leaves the 2x2 Schur complement
    ``S = D - B^T B / M_tot``, whose determinant is
    ``L1^2 L2^2 m m2 ((m1+m2)(m+m1) - m m2 c12^2) / M_tot^2 > 0``.
    """
    s1 = math.sin(th1)
    c1 = math.cos(th1)
    s2 = math.sin(th2)
    c2 = math.cos(th2)
    d = th1 - th2
    s12 = math.sin(d)
    c12 = math.cos(d)
    b11, b12, b21, b22, d11, d12, d22 = _mass_matrix_entries(c, s1, c1, s2, c2, c12)
    hx, hz, h1, h2 = _bias_terms(c, s1, c1, s2, c2, s12, w1, w2)
    fx = qx - hx
    fz = qz - hz
    f1 = q1 - h1
    f2 = q2 - h2
    inv_total = 1.0 / c.total
    s11 = d11 - (b11 * b11 + b21 * b21) * inv_total
    s12_ = d12 - (b11 * b12 + b21 * b22) * inv_total
    s22 = d22 - (b12 * b12 + b22 * b22) * inv_total
    g1 = f1 - (b11 * fx + b21 * fz) * inv_total
    g2 = f2 - (b12 * fx + b22 * fz) * inv_total
    det = s11 * s22 - s12_ * s12_
    a1 = (s22 * g1 - s12_ * g2) / det
    a2 = (s11 * g2 - s12_ * g1) / det
    ax = (fx - b11 * a1 - b12 * a2) * inv_total
    az = (fz - b21 * a1 - b22 * a2) * inv_total
    return ax, az, a1, a2


def planar_mass_matrix(theta1_rad: float, theta2_rad: float, params: VehicleParams) -> np.ndarray:
    """The 4x4 mass matrix M(q) of ``q = [x0, z0, theta1, theta2]`` (Lagrange; the paper omits it).

    Returns
    -------
    ndarray, shape (4, 4)
        Symmetric positive-definite, in kg / kg m / kg m^2 by block.
    """
    c = _constants(params)
    d = theta1_rad - theta2_rad
    b11, b12, b21, b22, d11, d12, d22 = _mass_matrix_entries(
        c, math.sin(theta1_rad), math.cos(theta1_rad), math.sin(theta2_rad), math.cos(theta2_rad), math.cos(d)
    )
    return np.array(
        [
            [c.total, 0.0, b11, b12],
            [0.0, c.total, b21, b22],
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
    c = _constants(params)
    d = theta1_rad - theta2_rad
    return np.array(
        _bias_terms(
            c,
            math.sin(theta1_rad),
            math.cos(theta1_rad),
            math.sin(theta2_rad),
            math.cos(theta2_rad),
            math.sin(d),
            theta1_rate_rad_s,
            theta2_rate_rad_s,
        )
    )


# ---------------------------------------------------------------------------------------------------------
# Full 16-state model
# ---------------------------------------------------------------------------------------------------------


def _wind_terms(wind_forces, c1: float, c2: float, c: _Constants):
    """Generalised forces of the horizontal wind forces (rows quad, m1, m2; columns world x, y)."""
    (w0x, w0y), (w1x, w1y), (w2x, w2y) = wind_forces
    qx = w0x + w1x + w2x
    qy = w0y + w1y + w2y
    q1 = (w1x + w2x) * c.l1 * c1
    q2 = w2x * c.l2 * c2
    return qx, qy, q1, q2


def _derivative_list(s, u, c: _Constants, wind):
    """Right-hand side of the 16-state ODE on plain floats; ``wind`` is a (3, 2) nested sequence or None."""
    (_, _, _, phi, theta, psi, th1, th2, vx, vy, vz, p, q, r, w1, w2) = s
    u1, u2, u3, u4 = u
    sphi = math.sin(phi)
    cphi = math.cos(phi)
    sth = math.sin(theta)
    cth = math.cos(theta)
    spsi = math.sin(psi)
    cpsi = math.cos(psi)
    # world thrust U1 R e3 with R = Rz(psi) Ry(theta) Rx(phi) (paper Eq. 4 at psi = 0)
    fx = u1 * (cpsi * sth * cphi + spsi * sphi)
    fy = u1 * (spsi * sth * cphi - cpsi * sphi)
    fz = u1 * (cth * cphi)
    q1 = q2 = 0.0
    if wind is not None:
        wx, wy, q1, q2 = _wind_terms(wind, math.cos(th1), math.cos(th2), c)
        fx += wx
        fy += wy
    ax, az, a1, a2 = _planar_accelerations(c, th1, th2, w1, w2, fx, fz, q1, q2)
    # Z-Y-X Euler-angle rates from body rates (singular at theta = +-pi/2)
    k = q * sphi + r * cphi
    # Euler's equation I w' = tau - w x I w (the hinge at the centre of mass adds no torque)
    return [
        vx,
        vy,
        vz,
        p + sth / cth * k,
        q * cphi - r * sphi,
        k / cth,
        w1,
        w2,
        ax,
        fy / c.total,
        az,
        (u2 - (c.izz - c.iyy) * q * r) / c.ixx,
        (u3 - (c.ixx - c.izz) * r * p) / c.iyy,
        (u4 - (c.iyy - c.ixx) * p * q) / c.izz,
        a1,
        a2,
    ]


def _wind_list(wind_forces):
    if wind_forces is None:
        return None
    w = np.asarray(wind_forces, dtype=float)
    if w.shape != (3, 2):
        raise ValueError(
            f"wind_forces must have shape (3, 2) (rows quad, mass1, mass2; columns x, y), got {w.shape}"
        )
    return w.tolist()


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
    deriv = _derivative_list(
        np.asarray(state, dtype=float).tolist(),
        np.asarray(applied_inputs, dtype=float).tolist(),
        _constants(params),
        _wind_list(wind_forces),
    )
    if out is None:
        return np.array(deriv)
    out[:] = deriv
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
    ax, az, a1, a2 = _planar_accelerations(_constants(params), th1, th2, w1, w2, fx, fz, 0.0, 0.0)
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


def link_forces_from_derivative(
    state: np.ndarray,
    derivative: np.ndarray,
    params: VehicleParams,
    wind_forces: np.ndarray | None = None,
) -> LinkForces:
    """:class:`LinkForces` from a state and its already computed :func:`state_derivative` (no second solve).

    ``T2_vec = m2 (a2 - g_vec) - W2`` and ``T1_vec = m1 (a1 - g_vec) - W1 + T2_vec``, ``g_vec = [0, 0, -g]``.
    """
    s = np.asarray(state, dtype=float).tolist()
    dv = np.asarray(derivative, dtype=float).tolist()
    c = _constants(params)
    x, y, z = s[0], s[1], s[2]
    th1, th2, w1, w2 = s[6], s[7], s[14], s[15]
    ax, ay, az, a1, a2 = dv[8], dv[9], dv[10], dv[14], dv[15]
    s1, c1, s2, c2 = math.sin(th1), math.cos(th1), math.sin(th2), math.cos(th2)
    # second time derivative of Eq. 1
    acc1 = [ax + c.l1 * (c1 * a1 - s1 * w1 * w1), ay, az + c.l1 * (s1 * a1 + c1 * w1 * w1)]
    acc2 = [acc1[0] + c.l2 * (c2 * a2 - s2 * w2 * w2), ay, acc1[2] + c.l2 * (s2 * a2 + c2 * w2 * w2)]
    if wind_forces is None:
        wind = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    else:
        wind = np.asarray(wind_forces, dtype=float).tolist()
    t2 = [c.m2 * acc2[0] - wind[2][0], c.m2 * acc2[1] - wind[2][1], c.m2 * (acc2[2] + c.g)]
    t1 = [
        c.m1 * acc1[0] - wind[1][0] + t2[0],
        c.m1 * acc1[1] - wind[1][1] + t2[1],
        c.m1 * (acc1[2] + c.g) + t2[2],
    ]
    t1_vec = np.array(t1)
    return LinkForces(
        link1_on_quad_n=-t1_vec,
        link1_on_mass1_n=t1_vec,
        link2_on_mass2_n=np.array(t2),
        tension1_n=-t1[0] * s1 + t1[2] * c1,
        tension2_n=-t2[0] * s2 + t2[2] * c2,
        mass1_position_m=np.array([x + c.l1 * s1, y, z - c.l1 * c1]),
        mass2_position_m=np.array([x + c.l1 * s1 + c.l2 * s2, y, z - c.l1 * c1 - c.l2 * c2]),
        quad_acceleration_m_s2=np.array([ax, ay, az]),
        mass1_acceleration_m_s2=np.array(acc1),
        mass2_acceleration_m_s2=np.array(acc2),
    )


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
