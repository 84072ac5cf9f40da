"""The plant's per-tick kernels, written for numba: the one implementation of the equations of motion,
the rotor allocation, the wind model, the fused RK4 / Euler tick and the link forces.

:mod:`quadpend_sim.physics.kernels` calls them; this module is compiled two ways from the same source:

- ahead of time, by ``colcon build`` (:mod:`quadpend_sim.physics.aot`), into the extension module
  ``quadpend_sim.physics._plant_kernels``, which runs without importing numba;
- just in time, by numba (``@njit(cache=True)``, the machine code cached on disk next to this file), where
  that extension is missing, was built from another version of this file, or ``QUADPEND_PLANT_KERNELS=jit``.

:mod:`quadpend_sim.physics.dynamics` documents the model (paper Eqs. 1-4, corrected) and wraps these
kernels in numpy-facing functions; :class:`quadpend_sim.physics.plant.Plant` calls :func:`plant_step` once
per tick. Everything a tick reads and writes lives in one preallocated float64 array per plant (the plant
buffer, :mod:`quadpend_sim.physics.layout`), so a tick allocates nothing and is one call with four
arguments: numba's dispatch costs about 0.3 us per array argument, more than the tick's arithmetic.

The kernels use no ``fastmath``: the float operations are those written here, in this order, so results are
reproducible, and both compiled forms give the same bits. ``error_model="numpy"``: a division by zero gives
inf/NaN as in IEEE arithmetic instead of raising, and the plant reports the non-finite state as a divergence
(a degenerate vehicle, e.g. a mass of 1e-300 kg).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from quadpend_sim.physics.layout import (
    C_G,
    C_IXX,
    C_IYY,
    C_IZZ,
    C_L1,
    C_L2,
    C_M1,
    C_M2,
    C_M2_G_L2,
    C_M2_L1_L2,
    C_M2_L2,
    C_M2_L2_SQ,
    C_MU_G_L1,
    C_MU_L1,
    C_MU_L1_SQ,
    C_TOTAL,
    C_WEIGHT,
    CONSTANTS_SIZE,
    LINK_SIZE,
    P_EULER,
    P_SUBSTEPS,
    P_TIME,
    R_ARM,
    R_B,
    R_B_ROTOR,
    R_D,
    R_MAX_ROTOR_SQ,
    R_MAX_THRUST,
    R_TAU,
    ROW_CONSTS,
    ROW_LINK,
    ROW_ROTOR,
    ROW_ROTOR_STATE,
    ROW_STATE,
    ROW_WORK,
    STATUS_BAD_COMMAND,
    STATUS_NOT_FINITE,
    STATUS_SATURATED,
    W_START_DERIVATIVE,
    WIND_HEADER_SIZE,
    WORK_ROWS,
    new_plant_buffer,
)


@njit(cache=True, error_model="numpy")
def mass_matrix_entries(c, s1, c1, s2, c2, c12):
    """Entries of M(q): coupling block B (rows x0, z0; columns theta1, theta2) and pendulum block D.

    The translational block is ``M_tot * I2`` (``c[C_TOTAL]``).
    """
    return (c[C_MU_L1] * c1, c[C_M2_L2] * c2, c[C_MU_L1] * s1, c[C_M2_L2] * s2,
            c[C_MU_L1_SQ], c[C_M2_L1_L2] * c12, c[C_M2_L2_SQ])


@njit(cache=True, error_model="numpy")
def bias_terms(c, s1, c1, s2, c2, s12, w1, w2):
    """C(q, q') + G(q) of the planar equations (Coriolis/centripetal plus gravity)."""
    w1_sq = w1 * w1
    w2_sq = w2 * w2
    hx = -c[C_MU_L1] * s1 * w1_sq - c[C_M2_L2] * s2 * w2_sq
    hz = c[C_MU_L1] * c1 * w1_sq + c[C_M2_L2] * c2 * w2_sq + c[C_WEIGHT]
    h1 = c[C_M2_L1_L2] * s12 * w2_sq + c[C_MU_G_L1] * s1
    h2 = -c[C_M2_L1_L2] * s12 * w1_sq + c[C_M2_G_L2] * s2
    return hx, hz, h1, h2


@njit(cache=True, error_model="numpy")
def planar_accelerations(c, th1, th2, w1, w2, qx, qz, q1, q2):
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
    b11, b12, b21, b22, d11, d12, d22 = mass_matrix_entries(c, s1, c1, s2, c2, c12)
    hx, hz, h1, h2 = bias_terms(c, s1, c1, s2, c2, s12, w1, w2)
    fx = qx - hx
    fz = qz - hz
    f1 = q1 - h1
    f2 = q2 - h2
    inv_total = 1.0 / c[C_TOTAL]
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


@njit(cache=True, error_model="numpy")
def derivative_into(s, u, c, wind6, has_wind, out):
    """Right-hand side of the 16-state ODE at state ``s`` with inputs ``u = [U1..U4]`` into ``out``."""
    phi, theta, psi = s[3], s[4], s[5]  # attitude
    th1, th2 = s[6], s[7]  # pendulum angles
    p, q, r = s[11], s[12], s[13]  # body rates
    w1, w2 = s[14], s[15]  # pendulum rates
    u1 = u[0]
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
    q1 = 0.0
    q2 = 0.0
    if has_wind:  # generalised forces of the horizontal wind on (quad, m1, m2)
        fx += wind6[0] + wind6[2] + wind6[4]
        fy += wind6[1] + wind6[3] + wind6[5]
        q1 = (wind6[2] + wind6[4]) * c[C_L1] * math.cos(th1)
        q2 = wind6[4] * c[C_L2] * math.cos(th2)
    ax, az, a1, a2 = planar_accelerations(c, th1, th2, w1, w2, fx, fz, q1, q2)
    # Z-Y-X Euler-angle rates from body rates (singular at theta = +-pi/2)
    k = q * sphi + r * cphi
    out[0] = s[8]
    out[1] = s[9]
    out[2] = s[10]
    out[3] = p + sth / cth * k
    out[4] = q * cphi - r * sphi
    out[5] = k / cth
    out[6] = w1
    out[7] = w2
    out[8] = ax
    out[9] = fy / c[C_TOTAL]
    out[10] = az
    # Euler's equation I w' = tau - w x I w (the hinge at the centre of mass adds no torque)
    out[11] = (u[1] - (c[C_IZZ] - c[C_IYY]) * q * r) / c[C_IXX]
    out[12] = (u[2] - (c[C_IXX] - c[C_IZZ]) * r * p) / c[C_IYY]
    out[13] = (u[3] - (c[C_IYY] - c[C_IXX]) * p * q) / c[C_IZZ]
    out[14] = a1
    out[15] = a2


@njit(cache=True, error_model="numpy")
def wind_forces_into(wind_model, t_s, wind6):
    """Wind forces at ``t_s`` into ``wind6``: ``F_i = (mean_i + amplitude_i g(t)) [cos a, sin a]``,
    ``g(t) = weight * sum_k sin(omega_k t + phase_k)`` (:class:`quadpend_sim.physics.plant.WindModel`)."""
    k = (wind_model.size - WIND_HEADER_SIZE) // 2
    total = 0.0
    for i in range(k):
        total += math.sin(wind_model[WIND_HEADER_SIZE + i] * t_s + wind_model[WIND_HEADER_SIZE + k + i])
    g = wind_model[0] * total
    for body in range(3):
        f = wind_model[3 + body] + wind_model[6 + body] * g
        wind6[2 * body] = f * wind_model[1]
        wind6[2 * body + 1] = f * wind_model[2]


@njit(cache=True, error_model="numpy")
def rotor_inverse(u1, u2, u3, u4, b, d, arm):
    """Exact inverse of Eq. 3 (corrected): squared rotor speeds for ``U`` (unclipped)."""
    t = u1 / (4.0 * b)
    roll = u2 / (2.0 * arm * b)
    pitch = u3 / (2.0 * arm * b)
    yaw = u4 / (4.0 * d)
    return t - pitch - yaw, t - roll + yaw, t + pitch - yaw, t + roll + yaw


@njit(cache=True, error_model="numpy")
def allocate_into(rotor, command, omega_sq, applied):
    """Clip the collective thrust to ``[0, max]``, invert Eq. 3 with the allocation's ``b``, clip each rotor
    to ``[0, max / 4b]`` and recompute ``U`` from the clipped speeds with the rotors' ``b_rotor`` (what acts
    on the body); returns whether anything was clipped."""
    b = rotor[R_B]
    d = rotor[R_D]
    arm = rotor[R_ARM]
    u1 = command[0]
    saturated = False
    if u1 < 0.0:
        u1 = 0.0
        saturated = True
    elif u1 > rotor[R_MAX_THRUST]:
        u1 = rotor[R_MAX_THRUST]
        saturated = True
    o1, o2, o3, o4 = rotor_inverse(u1, command[1], command[2], command[3], b, d, arm)
    omega_sq[0] = o1
    omega_sq[1] = o2
    omega_sq[2] = o3
    omega_sq[3] = o4
    top = rotor[R_MAX_ROTOR_SQ]
    for i in range(4):
        if omega_sq[i] < 0.0:
            omega_sq[i] = 0.0
            saturated = True
        elif omega_sq[i] > top:
            omega_sq[i] = top
            saturated = True
    o1 = omega_sq[0]
    o2 = omega_sq[1]
    o3 = omega_sq[2]
    o4 = omega_sq[3]
    b_rotor = rotor[R_B_ROTOR]
    applied[0] = b_rotor * (o1 + o2 + o3 + o4)
    applied[1] = arm * b_rotor * (o4 - o2)
    applied[2] = arm * b_rotor * (o3 - o1)
    applied[3] = d * (-o1 + o2 - o3 + o4)
    return saturated


@njit(cache=True, error_model="numpy")
def _stage_derivative(c, rotor, wind_model, t_s, t0_s, x, target, offset, lag, work, out):
    """One derivative evaluation of the tick at ``t_s``: the lagged inputs and the wind at that instant."""
    u = work[6]
    if lag:  # O^2(s) = O^2_alloc + (O^2_k - O^2_alloc) exp(-s / tau), linear in U as well
        decay = math.exp(-(t_s - t0_s) * (1.0 / rotor[R_TAU]))
        for i in range(4):
            u[i] = target[i] + offset[i] * decay
    else:
        for i in range(4):
            u[i] = target[i]
    wind6 = work[7]
    has_wind = wind_model.size > 0
    if has_wind:
        wind_forces_into(wind_model, t_s, wind6)
    derivative_into(x, u, c, wind6, has_wind, out)


@njit(cache=True, error_model="numpy")
def integrate(c, rotor, wind_model, state, rotor_sq, rotor_u, command, t0_s, dt_s, substeps, euler, work,
              allocation):
    """Advance ``state`` (and the rotor state) in place over ``[t0, t0 + dt]`` holding ``command``.

    ``substeps`` RK4 steps of ``dt / substeps`` each, or one explicit Euler step. ``allocation`` (8,)
    receives the clipped allocation of the command (``[O^2_1..4, U1..U4]``), ``work[W_START_DERIVATIVE]``
    the derivative at the start. Returns the status bits ``STATUS_*``; with ``STATUS_BAD_COMMAND`` or
    ``STATUS_NOT_FINITE`` nothing is changed.
    """
    for i in range(4):
        if not math.isfinite(command[i]):
            return STATUS_BAD_COMMAND
    omega_sq = allocation[0:4]
    applied = allocation[4:8]
    status = STATUS_SATURATED if allocate_into(rotor, command, omega_sq, applied) else 0
    lag = rotor[R_TAU] > 0.0
    # inputs of the step: U(t) = target + offset exp(-(t - t0) / tau) with lag, else the allocation
    target = applied
    offset = work[6, 8:12]
    for i in range(4):
        offset[i] = rotor_u[i] - applied[i]
    k1, k2, k3, k4, xs, x = work[0], work[1], work[2], work[3], work[4], work[5]
    n = state.size
    for i in range(n):
        x[i] = state[i]
    if euler:
        _stage_derivative(c, rotor, wind_model, t0_s, t0_s, x, target, offset, lag, work, k1)
        for i in range(n):
            work[W_START_DERIVATIVE, i] = k1[i]
            x[i] = x[i] + dt_s * k1[i]
    else:
        h = dt_s / substeps
        half = 0.5 * h
        sixth = h / 6.0
        for step in range(substeps):
            t = t0_s + step * h
            _stage_derivative(c, rotor, wind_model, t, t0_s, x, target, offset, lag, work, k1)
            if step == 0:
                for i in range(n):
                    work[W_START_DERIVATIVE, i] = k1[i]
            for i in range(n):
                xs[i] = x[i] + half * k1[i]
            _stage_derivative(c, rotor, wind_model, t + half, t0_s, xs, target, offset, lag, work, k2)
            for i in range(n):
                xs[i] = x[i] + half * k2[i]
            _stage_derivative(c, rotor, wind_model, t + half, t0_s, xs, target, offset, lag, work, k3)
            for i in range(n):
                xs[i] = x[i] + h * k3[i]
            _stage_derivative(c, rotor, wind_model, t + h, t0_s, xs, target, offset, lag, work, k4)
            for i in range(n):
                x[i] = x[i] + sixth * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
    for i in range(n):
        if not math.isfinite(x[i]):
            return status | STATUS_NOT_FINITE
    for i in range(n):
        state[i] = x[i]
    if lag:
        decay = math.exp(-dt_s * (1.0 / rotor[R_TAU]))
        for i in range(4):
            rotor_sq[i] = omega_sq[i] + (rotor_sq[i] - omega_sq[i]) * decay
            rotor_u[i] = applied[i] + (rotor_u[i] - applied[i]) * decay
    else:
        for i in range(4):
            rotor_sq[i] = omega_sq[i]
            rotor_u[i] = applied[i]
    return status


@njit(cache=True, error_model="numpy")
def link_forces_into(c, s, d, wind6, link):
    """Link forces, tensions (paper Eq. 2), mass positions and accelerations from state ``s`` and its
    derivative ``d`` into ``link`` (layout ``LINK_*``; signs as in ``dynamics.LinkForces``).

    ``T2_vec = m2 (a2 - g_vec) - W2`` and ``T1_vec = m1 (a1 - g_vec) - W1 + T2_vec``, ``g_vec = [0, 0, -g]``.
    """
    l1, l2 = c[C_L1], c[C_L2]
    th1, th2, w1, w2 = s[6], s[7], s[14], s[15]  # pendulum angles and rates
    ax, ay, az, a1, a2 = d[8], d[9], d[10], d[14], d[15]  # quadrotor and pendulum accelerations
    s1 = math.sin(th1)
    c1 = math.cos(th1)
    s2 = math.sin(th2)
    c2 = math.cos(th2)
    # second time derivative of Eq. 1
    acc1x = ax + l1 * (c1 * a1 - s1 * w1 * w1)
    acc1z = az + l1 * (s1 * a1 + c1 * w1 * w1)
    acc2x = acc1x + l2 * (c2 * a2 - s2 * w2 * w2)
    acc2z = acc1z + l2 * (s2 * a2 + c2 * w2 * w2)
    t2x = c[C_M2] * acc2x - wind6[4]
    t2y = c[C_M2] * ay - wind6[5]
    t2z = c[C_M2] * (acc2z + c[C_G])
    t1x = c[C_M1] * acc1x - wind6[2] + t2x
    t1y = c[C_M1] * ay - wind6[3] + t2y
    t1z = c[C_M1] * (acc1z + c[C_G]) + t2z
    link[0] = -t1x
    link[1] = -t1y
    link[2] = -t1z
    link[3] = t2x
    link[4] = t2y
    link[5] = t2z
    link[6] = -t1x * s1 + t1z * c1
    link[7] = -t2x * s2 + t2z * c2
    link[8] = s[0] + l1 * s1
    link[9] = s[1]
    link[10] = s[2] - l1 * c1
    link[11] = s[0] + l1 * s1 + l2 * s2
    link[12] = s[1]
    link[13] = s[2] - l1 * c1 - l2 * c2
    link[14] = ax
    link[15] = ay
    link[16] = az
    link[17] = acc1x
    link[18] = ay
    link[19] = acc1z
    link[20] = acc2x
    link[21] = ay
    link[22] = acc2z


@njit(cache=True, error_model="numpy")
def tick_link_forces(c, wind_model, t_s, state, u, work, link):
    """:func:`link_forces_into` at ``(t_s, state)`` with inputs ``u`` and the wind of ``wind_model``."""
    wind6 = work[7]
    has_wind = wind_model.size > 0
    if has_wind:
        wind_forces_into(wind_model, t_s, wind6)
    else:
        for i in range(6):
            wind6[i] = 0.0
    derivative_into(state, u, c, wind6, has_wind, work[0])
    link_forces_into(c, state, work[0], wind6, link)


@njit(cache=True, error_model="numpy")
def refresh_link_forces(buf, wind_model):
    """Link forces of the buffer's state, rotor inputs and time into its row ``ROW_LINK``."""
    tick_link_forces(buf[ROW_CONSTS], wind_model, buf[ROW_ROTOR, P_TIME], buf[ROW_STATE, 0:16],
                     buf[ROW_ROTOR_STATE, 4:8], buf[ROW_WORK:ROW_WORK + WORK_ROWS, 0:16],
                     buf[ROW_LINK, 0:LINK_SIZE])


@njit(cache=True, error_model="numpy")
def plant_step(buf, wind_model, command, dt_s):
    """One plant tick on the plant buffer: :func:`integrate` over ``[t_k, t_k + dt]``, the time advanced and
    the link forces of the new state refreshed. Returns the status bits of :func:`integrate`."""
    rotor = buf[ROW_ROTOR]
    rotor_state = buf[ROW_ROTOR_STATE]
    t0 = rotor[P_TIME]
    status = integrate(buf[ROW_CONSTS], rotor, wind_model, buf[ROW_STATE, 0:16], rotor_state[0:4],
                       rotor_state[4:8], command, t0, dt_s, int(rotor[P_SUBSTEPS]), rotor[P_EULER] != 0.0,
                       buf[ROW_WORK:ROW_WORK + WORK_ROWS, 0:16], rotor_state[8:16])
    if status & (STATUS_BAD_COMMAND | STATUS_NOT_FINITE) == 0:
        rotor[P_TIME] = t0 + dt_s
        refresh_link_forces(buf, wind_model)
    return status



def compile_all() -> float:
    """Compile (or load from numba's on-disk cache) every kernel with the argument types the package uses,
    and return the seconds it took, so that a process pays it before its first tick."""
    import time

    started = time.perf_counter()
    consts = np.ones(CONSTANTS_SIZE)  # a regular mass matrix: det S = (2/3)^2 - (1/6)^2
    consts[C_TOTAL] = 3.0
    consts[C_M2_L1_L2] = 0.5
    rotor = np.array([1e-5, 1e-7, 0.2, 20.0, 5e5, 0.0, 1e-5])
    state = np.zeros(16)
    u = np.array([10.0, 0.0, 0.0, 0.0])
    out = np.empty(16)
    wind6 = np.zeros(6)
    derivative_into(state, u, consts, wind6, False, out)
    planar_accelerations(consts, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    mass_matrix_entries(consts, 0.0, 1.0, 0.0, 1.0, 1.0)
    bias_terms(consts, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    link = np.empty(LINK_SIZE)
    link_forces_into(consts, state, out, wind6, link)
    rotor_inverse(10.0, 0.0, 0.0, 0.0, 1e-5, 1e-7, 0.2)
    allocate_into(rotor, u, np.empty(4), np.empty(4))
    wind_model = np.array([1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    wind_forces_into(wind_model, 0.0, wind6)
    buf = new_plant_buffer(consts, rotor, 1, False)
    plant_step(buf, np.empty(0), u, 0.01)
    refresh_link_forces(buf, np.empty(0))
    return time.perf_counter() - started
