"""Physics of the plant against analytic and independent references (docs/physics.md has the derivations).

Every test is deterministic; tolerances are stated where they are asserted. Tests that measure something
(energy growth of Euler, the RK4 substep choice) print the numbers quoted in docs/physics.md.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import paper_yaml

from quadpend_sim.physics import dynamics as dyn
from quadpend_sim.physics.dynamics import StateIndex as S
from quadpend_sim.physics.integrators import euler_step, rk4_step
from quadpend_sim.physics.plant import Plant
from quadpend_sim.settings.schema import PlantSettings, VehicleParams

_paper_yaml = paper_yaml


def _hover(params: VehicleParams) -> np.ndarray:
    return np.array([params.hover_thrust_n, 0.0, 0.0, 0.0])


def _random_states(rng: np.random.Generator, count: int) -> np.ndarray:
    """States with large swings, moderate attitudes and arbitrary rates (pitch kept away from +-pi/2)."""
    x = np.zeros((count, 16))
    x[:, 0:3] = rng.uniform(-5.0, 5.0, (count, 3))
    x[:, 3:6] = rng.uniform(-0.6, 0.6, (count, 3))
    x[:, 6:8] = rng.uniform(-2.5, 2.5, (count, 2))
    x[:, 8:11] = rng.uniform(-3.0, 3.0, (count, 3))
    x[:, 11:14] = rng.uniform(-2.0, 2.0, (count, 3))
    x[:, 14:16] = rng.uniform(-4.0, 4.0, (count, 2))
    return x


def _random_inputs(rng: np.random.Generator, params: VehicleParams) -> np.ndarray:
    return np.array([params.hover_thrust_n * rng.uniform(0.5, 1.2), *rng.uniform(-0.02, 0.02, 3)])


# ---------------------------------------------------------------------------------------------- model


def test_mass_matrix_is_the_hessian_of_the_kinetic_energy(vehicle):
    """M(q) from the code equals d^2 T / dq'^2 of T built from Eq. 1's velocities (exact for a quadratic)."""
    params = vehicle
    rng = np.random.default_rng(1)
    for th1, th2 in rng.uniform(-3.0, 3.0, (5, 2)):

        def kinetic(qdot, th1=th1, th2=th2):
            state = np.zeros(16)
            state[[S.THETA1, S.THETA2]] = th1, th2
            state[[S.VX, S.VZ, S.THETA1_RATE, S.THETA2_RATE]] = qdot
            v1, v2 = dyn.mass_velocities(state, params)
            v0 = state[8:11]
            return 0.5 * (
                params.quad_mass_kg * v0 @ v0 + params.mass1_kg * v1 @ v1 + params.mass2_kg * v2 @ v2
            )

        eye = np.eye(4)
        hessian = np.array(
            [
                [
                    (
                        kinetic(eye[i] + eye[j])
                        - kinetic(eye[i] - eye[j])
                        - kinetic(-eye[i] + eye[j])
                        + kinetic(-eye[i] - eye[j])
                    )
                    / 4.0
                    for j in range(4)
                ]
                for i in range(4)
            ]
        )
        mass = dyn.planar_mass_matrix(th1, th2, params)
        np.testing.assert_allclose(mass, hessian, rtol=0, atol=1e-12)
        # and it is the closed form of the brief, term by term
        mu, m2, l1, l2 = (
            params.mass1_kg + params.mass2_kg,
            params.mass2_kg,
            params.link1_length_m,
            params.link2_length_m,
        )
        total = params.total_mass_kg
        c1, s1, c2, s2, c12 = math.cos(th1), math.sin(th1), math.cos(th2), math.sin(th2), math.cos(th1 - th2)
        expected = np.array(
            [
                [total, 0, mu * l1 * c1, m2 * l2 * c2],
                [0, total, mu * l1 * s1, m2 * l2 * s2],
                [mu * l1 * c1, mu * l1 * s1, mu * l1**2, m2 * l1 * l2 * c12],
                [m2 * l2 * c2, m2 * l2 * s2, m2 * l1 * l2 * c12, m2 * l2**2],
            ]
        )
        np.testing.assert_allclose(mass, expected, rtol=0, atol=1e-15)


def test_closed_form_solve_equals_dense_solve(vehicle):
    """The Schur-complement solve in state_derivative equals np.linalg.solve(M, Q - C - G) to 1e-12."""
    params = vehicle
    rng = np.random.default_rng(2)
    for state in _random_states(rng, 50):
        u = _random_inputs(rng, params)
        wind = rng.uniform(-0.5, 0.5, (3, 2))
        deriv = dyn.state_derivative(state, u, params, wind)
        th1, th2, w1, w2 = state[[S.THETA1, S.THETA2, S.THETA1_RATE, S.THETA2_RATE]]
        thrust = u[0] * dyn.thrust_direction(*state[3:6])
        q = np.array(
            [
                thrust[0] + wind[:, 0].sum(),
                thrust[2],
                (wind[1, 0] + wind[2, 0]) * params.link1_length_m * math.cos(th1),
                wind[2, 0] * params.link2_length_m * math.cos(th2),
            ]
        )
        dense = np.linalg.solve(
            dyn.planar_mass_matrix(th1, th2, params), q - dyn.planar_bias_forces(th1, th2, w1, w2, params)
        )
        np.testing.assert_allclose(
            deriv[[S.VX, S.VZ, S.THETA1_RATE, S.THETA2_RATE]], dense, rtol=1e-12, atol=1e-12
        )
        assert deriv[S.VY] == pytest.approx(
            (thrust[1] + wind[:, 1].sum()) / params.total_mass_kg, rel=1e-14, abs=1e-15
        )


def test_lagrange_equals_newton_euler_with_tensions(vehicle):
    """An independent Newton-Euler solve (unknowns x0'', z0'', th1'', th2'', T1, T2; paper Eq. 2 plus the
    quadrotor's translation) gives the same accelerations and scalar tensions to 1e-9."""
    params = vehicle
    rng = np.random.default_rng(3)
    m, m1, m2 = params.quad_mass_kg, params.mass1_kg, params.mass2_kg
    l1, l2, g = params.link1_length_m, params.link2_length_m, params.gravity_m_s2
    for state in _random_states(rng, 50):
        u = _random_inputs(rng, params)
        wind = rng.uniform(-0.5, 0.5, (3, 2))
        th1, th2, w1, w2 = state[[S.THETA1, S.THETA2, S.THETA1_RATE, S.THETA2_RATE]]
        s1, c1, s2, c2 = math.sin(th1), math.cos(th1), math.sin(th2), math.cos(th2)
        fx, _, fz = u[0] * dyn.thrust_direction(*state[3:6])
        # a1 = a0 + L1 (c1 th1'' - s1 w1^2, s1 th1'' + c1 w1^2); a2 = a1 + L2 (...); unknown order as above
        a = np.zeros((6, 6))
        b = np.zeros(6)
        a[0, [0, 4]] = m, -s1  # quad x:  m x0'' = Fx + W0x + T1 s1
        b[0] = fx + wind[0, 0]
        a[1, [1, 4]] = m, c1  # quad z:  m z0'' = Fz - m g - T1 c1
        b[1] = fz - m * g
        a[2, [0, 2, 4, 5]] = m1, m1 * l1 * c1, s1, -s2  # m1 x: m1 a1x = -T1 s1 + T2 s2 + W1x
        b[2] = wind[1, 0] + m1 * l1 * s1 * w1**2
        a[3, [1, 2, 4, 5]] = m1, m1 * l1 * s1, -c1, c2  # m1 z: m1 a1z = T1 c1 - T2 c2 - m1 g
        b[3] = -m1 * g - m1 * l1 * c1 * w1**2
        a[4, [0, 2, 3, 5]] = m2, m2 * l1 * c1, m2 * l2 * c2, s2  # m2 x: m2 a2x = -T2 s2 + W2x
        b[4] = wind[2, 0] + m2 * (l1 * s1 * w1**2 + l2 * s2 * w2**2)
        a[5, [1, 2, 3, 5]] = m2, m2 * l1 * s1, m2 * l2 * s2, -c2  # m2 z: m2 a2z = T2 c2 - m2 g
        b[5] = -m2 * g - m2 * (l1 * c1 * w1**2 + l2 * c2 * w2**2)
        reference = np.linalg.solve(a, b)
        deriv = dyn.state_derivative(state, u, params, wind)
        forces = dyn.link_forces(state, u, params, wind)
        got = np.array(
            [
                deriv[S.VX],
                deriv[S.VZ],
                deriv[S.THETA1_RATE],
                deriv[S.THETA2_RATE],
                forces.tension1_n,
                forces.tension2_n,
            ]
        )
        np.testing.assert_allclose(got, reference, rtol=1e-9, atol=1e-9)


def test_planar_derivative_shares_the_full_model(vehicle):
    """planar_state_derivative equals the X-Z rows of state_derivative at yaw 0 (bit-for-bit: same code)."""
    params = vehicle
    rng = np.random.default_rng(4)
    rows = [S.X, S.Z, S.THETA1, S.THETA2, S.VX, S.VZ, S.THETA1_RATE, S.THETA2_RATE]
    for state in _random_states(rng, 20):
        state[S.YAW] = 0.0
        thrust = rng.uniform(5.0, 20.0)
        full = dyn.state_derivative(state, [thrust, 0.0, 0.0, 0.0], params)
        planar = dyn.planar_state_derivative(state[rows], thrust, state[S.ROLL], state[S.PITCH], params)
        np.testing.assert_array_equal(planar, full[rows])


def test_hover_is_an_exact_equilibrium(vehicle):
    """U1 = (m + m1 + m2) g with zero angles: derivative zero (<= 1e-12), |T1| = (m1 + m2) g (5.886 N for
    the paper's masses)."""
    params = vehicle
    t1 = (params.mass1_kg + params.mass2_kg) * params.gravity_m_s2
    length = params.link1_length_m + params.link2_length_m
    for position, yaw in (((0.0, 0.0, 0.0), 0.0), ((3.0, -2.0, 7.5), 0.7)):
        state = np.zeros(16)
        state[0:3] = position
        state[S.YAW] = yaw
        deriv = dyn.state_derivative(state, _hover(params), params)
        assert np.abs(deriv).max() <= 1e-12, deriv
        forces = dyn.link_forces(state, _hover(params), params)
        assert np.linalg.norm(forces.link1_on_quad_n) == pytest.approx(t1, abs=1e-12)
        np.testing.assert_allclose(forces.link1_on_quad_n, [0.0, 0.0, -t1], atol=1e-12)
        assert forces.tension1_n == pytest.approx(t1, abs=1e-12)
        assert forces.tension2_n == pytest.approx(params.mass2_kg * params.gravity_m_s2, abs=1e-12)
        np.testing.assert_allclose(forces.mass2_position_m, np.array(position) - [0.0, 0.0, length],
                                   atol=1e-15)


def test_mass_positions_follow_eq1(vehicle):
    params = vehicle
    state = np.zeros(16)
    state[0:3] = 1.0, 2.0, 3.0
    state[S.THETA1], state[S.THETA2] = 0.4, -1.1
    l1, l2 = params.link1_length_m, params.link2_length_m
    p1, p2 = dyn.mass_positions(state, params)
    np.testing.assert_allclose(p1, [1.0 + l1 * math.sin(0.4), 2.0, 3.0 - l1 * math.cos(0.4)], atol=1e-15)
    np.testing.assert_allclose(
        p2, p1 + np.array([l2 * math.sin(-1.1), 0.0, -l2 * math.cos(-1.1)]), atol=1e-15
    )


def test_link_forces_lie_along_links_and_satisfy_newton(vehicle):
    """x-z link forces are parallel to the links (cross product <= 1e-9); Newton holds for each body to 1e-9;
    the reported mass accelerations equal a finite-difference derivative of the mass velocities (1e-6)."""
    params = vehicle
    rng = np.random.default_rng(5)
    g_vec = np.array([0.0, 0.0, -params.gravity_m_s2])
    for state in _random_states(rng, 40):
        u = _random_inputs(rng, params)
        wind = rng.uniform(-0.5, 0.5, (3, 2))
        wind3 = np.hstack([wind, np.zeros((3, 1))])
        deriv = dyn.state_derivative(state, u, params, wind)
        f = dyn.link_forces(state, u, params, wind)
        th1, th2 = state[S.THETA1], state[S.THETA2]
        link1 = np.array([math.sin(th1), -math.cos(th1)])  # hinge -> m1 in x-z
        link2 = np.array([math.sin(th2), -math.cos(th2)])
        for force, link in (
            (f.link1_on_quad_n, link1),
            (f.link1_on_mass1_n, link1),
            (f.link2_on_mass2_n, link2),
        ):
            assert abs(force[0] * link[1] - force[2] * link[0]) <= 1e-9
        # scalar tensions: the pull along the link toward the hinge / toward m1
        np.testing.assert_allclose(f.link1_on_mass1_n[[0, 2]], -f.tension1_n * link1, atol=1e-9)
        np.testing.assert_allclose(f.link2_on_mass2_n[[0, 2]], -f.tension2_n * link2, atol=1e-9)
        np.testing.assert_allclose(f.link1_on_quad_n, -f.link1_on_mass1_n, atol=0)
        # Newton for each body (quadrotor acceleration from the Lagrangian solve)
        thrust = u[0] * dyn.thrust_direction(*state[3:6])
        np.testing.assert_allclose(
            params.quad_mass_kg * deriv[8:11],
            thrust + params.quad_mass_kg * g_vec + wind3[0] + f.link1_on_quad_n,
            atol=1e-9,
        )
        np.testing.assert_allclose(
            params.mass1_kg * f.mass1_acceleration_m_s2,
            f.link1_on_mass1_n - f.link2_on_mass2_n + params.mass1_kg * g_vec + wind3[1],
            atol=1e-9,
        )
        np.testing.assert_allclose(
            params.mass2_kg * f.mass2_acceleration_m_s2,
            f.link2_on_mass2_n + params.mass2_kg * g_vec + wind3[2],
            atol=1e-9,
        )
        # the accelerations themselves, independently: d/dt of Eq. 1's velocities along the flow
        h = 1e-6
        ahead = dyn.mass_velocities(state + h * deriv, params)
        behind = dyn.mass_velocities(state - h * deriv, params)
        np.testing.assert_allclose(f.mass1_acceleration_m_s2, (ahead[0] - behind[0]) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(f.mass2_acceleration_m_s2, (ahead[1] - behind[1]) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(f.quad_acceleration_m_s2, deriv[8:11], atol=0)


def _rotation(roll, pitch, yaw) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (docs/architecture.md)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def test_euler_rates_reproduce_the_body_rates(params):
    """d/dt R(phi, theta, psi) along the computed Euler rates equals R [w]x (finite difference, 1e-8), and the
    world thrust direction is R e3."""
    rng = np.random.default_rng(6)
    for state in _random_states(rng, 30):
        deriv = dyn.state_derivative(state, _hover(params), params)
        angles, rates = state[3:6], deriv[3:6]
        h = 1e-6
        r_dot = (_rotation(*(angles + h * rates)) - _rotation(*(angles - h * rates))) / (2 * h)
        p, q, r = state[11:14]
        skew = np.array([[0, -r, q], [r, 0, -p], [-q, p, 0]])
        np.testing.assert_allclose(r_dot, _rotation(*angles) @ skew, atol=1e-8)
        np.testing.assert_allclose(dyn.thrust_direction(*angles), _rotation(*angles)[:, 2], atol=1e-15)


def test_torque_free_rotation_conserves_world_angular_momentum(params):
    """Euler's equation with the Euler-angle kinematics: R I w stays constant to 1e-9 over 10 s (tumbling,
    three distinct inertias so every gyroscopic term matters; RK4 dt = 1e-3 s)."""
    params = params.replace(inertia_xx_kg_m2=4e-3, inertia_yy_kg_m2=6e-3, inertia_zz_kg_m2=9e-3)
    x = np.zeros(16)
    x[3:6] = 0.2, -0.3, 0.5
    x[11:14] = 0.8, -0.5, 1.3
    inertia = np.diag([params.inertia_xx_kg_m2, params.inertia_yy_kg_m2, params.inertia_zz_kg_m2])
    zero = np.zeros(4)

    def momentum(s):
        return _rotation(*s[3:6]) @ inertia @ s[11:14]

    start = momentum(x)
    dt, worst = 1e-3, 0.0
    for k in range(10_000):
        x = rk4_step(lambda t, s: dyn.state_derivative(s, zero, params), k * dt, x, dt)
        worst = max(worst, np.abs(momentum(x) - start).max())
    print(f"torque-free: |L| = {np.linalg.norm(start):.4e} N m s, max |dL| = {worst:.3e}; attitude {x[3:6]}")
    assert worst / np.linalg.norm(start) < 1e-9
    assert np.abs(x[11:14] - [0.8, -0.5, 1.3]).max() > 0.1  # the body rates changed: it did tumble


# ---------------------------------------------------------------------------------------------- energy


@pytest.mark.parametrize("path", ["numpy_rk4", "compiled_plant"])
def test_free_fall_conserves_energy(vehicle, path):
    """U = 0, large swing with rates, RK4 dt = 1e-3 s: max |E(t) - E0| / |E0| < 1e-8 over 10 s, both with
    the numpy reference RK4 on state_derivative and with the plant's compiled fused tick.

    (|E0| = 1.6 J here while the kinetic energy reaches 7.6 kJ, so the bound is strict.)
    """
    params = vehicle
    x = np.zeros(16)
    x[S.THETA1], x[S.THETA2], x[S.THETA1_RATE], x[S.THETA2_RATE] = 1.2, -0.8, 1.5, -2.0
    x[S.VX], x[S.P], x[S.Q], x[S.R] = 0.3, 0.2, -0.1, 0.3
    zero = np.zeros(4)

    def f(t, s):
        return dyn.state_derivative(s, zero, params)

    # a zero command allocates to zero rotor speeds
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=1), x)
    e0 = dyn.mechanical_energy(x, params)
    cm_z0, cm_vz0 = _centre_of_mass_z(x, params)
    dt = 1e-3
    worst = 0.0
    for k in range(10_000):
        if path == "numpy_rk4":
            x = rk4_step(f, k * dt, x, dt)
        else:
            assert not plant.advance(zero, dt)
            x = plant.state_view
        if k % 10 == 9:
            worst = max(worst, abs(dyn.mechanical_energy(x, params) - e0))
    print(f"free fall ({path}): E0 = {e0:.6f} J, max |dE| = {worst:.3e} J, relative {worst / abs(e0):.3e}")
    assert worst / abs(e0) < 1e-8
    # the centre of mass falls freely: z_cm(10 s) = z_cm0 + 10 vz_cm0 - g 100 / 2
    assert _centre_of_mass_z(x, params)[0] == pytest.approx(
        cm_z0 + 10.0 * cm_vz0 - 50.0 * params.gravity_m_s2, rel=1e-10
    )


def _centre_of_mass_z(state, params) -> tuple[float, float]:
    p1, p2 = dyn.mass_positions(state, params)
    v1, v2 = dyn.mass_velocities(state, params)
    m, m1, m2 = params.quad_mass_kg, params.mass1_kg, params.mass2_kg
    total = params.total_mass_kg
    return (
        (m * state[S.Z] + m1 * p1[2] + m2 * p2[2]) / total,
        (m * state[S.VZ] + m1 * v1[2] + m2 * v2[2]) / total,
    )


def test_work_energy_balance_with_inputs_and_wind(vehicle):
    """Time-varying thrust, torques and wind: E(t) - E0 = integral of input_power, to 1e-9 of the work done.

    The work integral is integrated as an extra state by the same RK4 (dt = 1e-3 s, 10 s)."""
    params = vehicle

    def inputs(t):
        # cosine torques: zero-mean body rates, so the attitude oscillates instead of drifting
        return np.array(
            [
                params.hover_thrust_n * (1.0 + 0.3 * math.sin(1.3 * t)),
                1e-3 * math.cos(2.1 * t),
                1.5e-3 * math.cos(1.7 * t),
                5e-4 * math.cos(0.9 * t),
            ]
        )

    def wind(t):
        return np.array(
            [[0.4 * math.sin(0.7 * t), -0.2], [0.3, 0.1 * math.cos(t)], [-0.25 * math.cos(1.1 * t), 0.15]]
        )

    def f(t, xa):
        s, u, w = xa[:16], inputs(t), wind(t)
        out = np.empty(17)
        dyn.state_derivative(s, u, params, w, out=out[:16])
        out[16] = dyn.input_power(s, u, params, w)
        return out

    x = np.zeros(17)
    x[S.THETA1], x[S.THETA2], x[S.THETA1_RATE], x[S.THETA2_RATE] = 1.2, -0.8, 1.5, -2.0
    e0 = dyn.mechanical_energy(x[:16], params)
    dt = 1e-3
    worst = work_scale = 0.0
    for k in range(10_000):
        x = rk4_step(f, k * dt, x, dt)
        if k % 10 == 9:
            worst = max(worst, abs(dyn.mechanical_energy(x[:16], params) - e0 - x[16]))
            work_scale = max(work_scale, abs(x[16]))
    print(
        f"work-energy: max |E - E0 - W| = {worst:.3e} J, max |W| = {work_scale:.3e} J, "
        f"relative {worst / work_scale:.3e}; final attitude {x[3:6]}"
    )
    assert work_scale > 100.0  # the inputs did real work
    # RK4 truncation at dt = 1e-3 s: 3.2e-9 on the asymmetric pendulum's faster mode; a model error is ~1e-1
    assert worst / work_scale < (1e-9 if params.mass1_kg == params.mass2_kg else 1e-8)
    assert np.abs(x[3:5]).max() < 1.2  # stayed clear of the Euler-angle singularity


# ---------------------------------------------------------------------------------------------- modes


def _zero_crossing_period(signal: np.ndarray, dt: float) -> float:
    """Period from linearly interpolated zero crossings (least-squares slope of crossing time vs index)."""
    idx = np.flatnonzero(np.signbit(signal[:-1]) != np.signbit(signal[1:]))
    times = (idx + signal[idx] / (signal[idx] - signal[idx + 1])) * dt
    slope = np.polyfit(np.arange(times.size), times, 1)[0]
    return 2.0 * slope


def _pinned_omega_sq(params) -> np.ndarray:
    g, length = params.gravity_m_s2, params.link1_length_m
    return np.array([g / length * (2 - math.sqrt(2)), g / length * (2 + math.sqrt(2))])


def _free_flying_reduced(params):
    """Reduced mass and stiffness matrices of the swing, horizontal momentum eliminated (docs/physics.md)."""
    m, m1, m2 = params.quad_mass_kg, params.mass1_kg, params.mass2_kg
    l1, l2, g = params.link1_length_m, params.link2_length_m, params.gravity_m_s2
    mu, total = m1 + m2, params.total_mass_kg
    reduced = (
        np.array([[mu * m * l1**2, m2 * m * l1 * l2], [m2 * m * l1 * l2, m2 * (m + m1) * l2**2]]) / total
    )
    stiffness = np.diag([mu * g * l1, m2 * g * l2])
    return reduced, stiffness


def _free_flying_omega_sq(params) -> np.ndarray:
    """Closed-form roots of det(K - w^2 M_red) = 0."""
    (a, b), (_, d) = _free_flying_reduced(params)[0]
    k1, k2 = np.diag(_free_flying_reduced(params)[1])
    det, tr = a * d - b * b, a * k2 + d * k1
    root = math.sqrt(tr * tr - 4.0 * det * k1 * k2)
    return np.array([(tr - root) / (2 * det), (tr + root) / (2 * det)])


def test_pinned_pivot_linearisation_matches_analytic_modes(params):
    """Pinned pivot (the pendulum block of the same mass-matrix code): w^2 = (g/L)(2 -+ sqrt 2) to 1e-9."""
    mass = dyn.planar_mass_matrix(0.0, 0.0, params)[2:, 2:]
    h = 1e-6
    stiffness = np.column_stack(
        [
            (
                dyn.planar_bias_forces(*(np.eye(2)[j] * h), 0.0, 0.0, params)
                - dyn.planar_bias_forces(*(-np.eye(2)[j] * h), 0.0, 0.0, params)
            )[2:]
            / (2 * h)
            for j in range(2)
        ]
    )
    omega_sq = np.sort(np.linalg.eigvals(np.linalg.solve(mass, stiffness)).real)
    np.testing.assert_allclose(omega_sq, _pinned_omega_sq(params), rtol=1e-9)


def test_heavy_quadrotor_swing_frequencies_match_pinned_modes(params):
    """A 1e6 kg quadrotor holds the pivot still: simulated periods of each pure mode match (g/L)(2 -+ sqrt 2).

    Tolerance 1e-5 relative (the finite quadrotor mass shifts the frequencies by ~3e-7)."""
    heavy = params.replace(quad_mass_kg=1e6, max_thrust_n=2e7)
    omega_expected = np.sqrt(_pinned_omega_sq(params))
    for mode, ratio in enumerate((math.sqrt(2), -math.sqrt(2))):  # theta2 / theta1 of the slow, fast mode
        state = np.zeros(16)
        state[S.THETA1], state[S.THETA2] = 1e-3, 1e-3 * ratio
        plant = Plant(heavy, PlantSettings(integrator="rk4", rk4_substeps=2), state)
        theta1 = np.empty(2000)
        for k in range(2000):
            plant.step(_hover(heavy), 0.01)
            theta1[k] = plant.state[S.THETA1]
        omega = 2 * math.pi / _zero_crossing_period(theta1, 0.01)
        print(f"pinned mode {mode}: simulated w = {omega:.7f} rad/s, analytic {omega_expected[mode]:.7f}")
        assert omega == pytest.approx(omega_expected[mode], rel=1e-5)


def test_free_flying_modes_match_analytic_linearisation_and_simulation(params):
    """Free quadrotor under constant hover thrust: closed-form w^2 (momentum eliminated) equals the
    eigenvalues of the numerical 16-state Jacobian (1e-7) and the simulated periods of each mode (1e-5)."""
    omega_sq = _free_flying_omega_sq(params)
    # eigenvalues of the linearisation of the full model
    hover_state, u = np.zeros(16), _hover(params)
    h = 1e-6
    jac = np.column_stack(
        [
            (
                dyn.state_derivative(hover_state + h * e, u, params)
                - dyn.state_derivative(hover_state - h * e, u, params)
            )
            / (2 * h)
            for e in np.eye(16)
        ]
    )
    eig = np.linalg.eigvals(jac)
    oscillatory = np.sort(np.abs(eig.imag[eig.imag > 1e-3]))
    print(f"free-flying: analytic w = {np.sqrt(omega_sq)}, Jacobian {oscillatory}")
    np.testing.assert_allclose(oscillatory, np.sqrt(omega_sq), rtol=1e-7)
    assert np.abs(eig.real).max() < 1e-6  # undamped: every eigenvalue on the imaginary axis
    # simulated pure modes
    reduced, stiffness = _free_flying_reduced(params)
    w2, vectors = np.linalg.eig(np.linalg.solve(reduced, stiffness))
    order = np.argsort(w2.real)
    for mode in range(2):
        vec = vectors[:, order[mode]].real
        state = np.zeros(16)
        state[[S.THETA1, S.THETA2]] = 1e-3 * vec / np.abs(vec).max()
        plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=2), state)
        theta1 = np.empty(2000)
        for k in range(2000):
            plant.step(u, 0.01)
            theta1[k] = plant.state[S.THETA1]
        omega = 2 * math.pi / _zero_crossing_period(theta1, 0.01)
        print(
            f"free-flying mode {mode}: simulated w = {omega:.7f} rad/s, "
            f"analytic {math.sqrt(omega_sq[mode]):.7f}"
        )
        assert omega == pytest.approx(math.sqrt(omega_sq[mode]), rel=1e-5)


# ---------------------------------------------------------------------------------------------- integrators


def _swing_invariant(state, params) -> float:
    """E - U1 z0: conserved under constant vertical thrust U1 (the thrust's work is U1 dz0)."""
    return dyn.mechanical_energy(state, params) - params.hover_thrust_n * state[S.Z]


def test_explicit_euler_at_paper_step_pumps_energy_into_the_swing(params):
    """Records what the paper's explicit Euler at 0.01 s does to an undamped swing over 32 s, vs RK4.

    Linear regime, slow mode alone: Euler multiplies the swing energy by (1 + w^2 dt^2) per step (its
    amplification factor for an undamped oscillator), 212x over 32 s; RK4 keeps it to 2e-7. At a paper-sized
    swing (theta1 = theta2 = 0.1 rad) Euler's fast mode grows until the pendulum goes over the top.
    Only the direction (growth) is asserted for Euler, not that it is acceptable.
    """
    u, dt, ticks = _hover(params), 0.01, 3200
    rest = _swing_invariant(np.zeros(16), params)
    reduced, stiffness = _free_flying_reduced(params)
    w2, vectors = np.linalg.eig(np.linalg.solve(reduced, stiffness))
    slow = int(np.argmin(w2.real))
    state0 = np.zeros(16)
    state0[[S.THETA1, S.THETA2]] = 1e-3 * vectors[:, slow].real / np.abs(vectors[:, slow].real).max()
    ratios = {}
    for integrator in ("euler", "rk4"):
        plant = Plant(params, PlantSettings(integrator, 1), state0)
        for _ in range(ticks):
            plant.step(u, dt)
        ratios[integrator] = (_swing_invariant(plant.state, params) - rest) / (
            _swing_invariant(state0, params) - rest
        )
    predicted = (1.0 + w2[slow].real * dt * dt) ** ticks
    print(
        f"slow mode, 32 s at 0.01 s: swing energy x{ratios['euler']:.4g} with Euler "
        f"(predicted (1 + w^2 dt^2)^3200 = {predicted:.4g}), x{ratios['rk4']:.9f} with RK4"
    )
    assert ratios["euler"] > 100.0
    assert ratios["euler"] == pytest.approx(predicted, rel=1e-2)
    assert abs(ratios["rk4"] - 1.0) < 1e-5

    state0 = np.zeros(16)
    state0[S.THETA1] = state0[S.THETA2] = 0.1
    for integrator in ("euler", "rk4"):
        plant = Plant(params, PlantSettings(integrator, 1), state0)
        theta2 = np.empty(ticks)
        over_one_rad = None
        for k in range(ticks):
            plant.step(u, dt)
            theta2[k] = plant.state[S.THETA2]
            if over_one_rad is None and abs(theta2[k]) > 1.0:
                over_one_rad = (k + 1) * dt
        energy_ratio = (_swing_invariant(plant.state, params) - rest) / (
            _swing_invariant(state0, params) - rest
        )
        first, last = np.abs(theta2[:200]).max(), np.abs(theta2[-200:]).max()
        print(
            f"{integrator}: max|theta2| first 2 s {first:.4f} rad, last 2 s {last:.4f} rad, swing energy "
            f"x{energy_ratio:.6g}, |theta2| > 1 rad first at {over_one_rad} s"
        )
        if integrator == "euler":
            assert last > 3.0 * first and energy_ratio > 10.0
        else:
            assert abs(energy_ratio - 1.0) < 1e-5 and last < 1.05 * first and over_one_rad is None


def _forced_swing_max_theta2(params, substeps: int) -> tuple[float, np.ndarray]:
    """A representative 32 s forced swing: a test-local attitude PD tracks pitch pulses (accelerate, brake,
    back and forth), thrust keeps the altitude; then the pendulum swings freely. Returns max|theta2| and
    the theta2 time series."""

    def pulse(t, t0, t1):
        if not t0 < t < t1:
            return 0.0, 0.0, 0.0
        w = 2 * math.pi / (t1 - t0)
        ph = w * (t - t0)
        return 0.5 * (1 - math.cos(ph)), 0.5 * w * math.sin(ph), 0.5 * w * w * math.cos(ph)

    schedule = ((1.0, 3.0, 0.2), (4.0, 5.0, -0.2), (9.0, 10.5, -0.2), (12.0, 13.0, 0.2))
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=substeps), np.zeros(16))
    kp, kd, dt = 100.0, 20.0, 0.01
    theta2 = np.empty(3200)
    for k in range(3200):
        t, s = k * dt, plant.state
        ref = np.zeros(3)
        for t0, t1, amp in schedule:
            ref += amp * np.array(pulse(t, t0, t1))
        u1 = params.hover_thrust_n / (math.cos(s[S.ROLL]) * math.cos(s[S.PITCH])) - 2.0 * s[S.VZ] - s[S.Z]
        u2 = params.inertia_xx_kg_m2 * (-kd * s[S.P] - kp * s[S.ROLL])
        u3 = params.inertia_yy_kg_m2 * (ref[2] + kd * (ref[1] - s[S.Q]) + kp * (ref[0] - s[S.PITCH]))
        u4 = params.inertia_zz_kg_m2 * (-kd * s[S.R] - kp * s[S.YAW])
        plant.step([u1, u2, u3, u4], dt)
        theta2[k] = plant.state[S.THETA2]
    return float(np.abs(theta2).max()), theta2


def test_configured_rk4_substeps_are_converged(params):
    """Halving the RK4 step from config/paper.yaml's rk4_substeps changes max|theta2| of the forced swing
    by < 1e-4 rad (the criterion for the choice, docs/physics.md)."""
    plant_section = _paper_yaml()["/**/sim_node"]["ros__parameters"]["plant"]
    settings = PlantSettings(**plant_section)
    assert settings.integrator == "rk4"
    n = settings.rk4_substeps
    coarse, series_coarse = _forced_swing_max_theta2(params, n)
    fine, series_fine = _forced_swing_max_theta2(params, 2 * n)
    print(
        f"forced swing: max|theta2| = {coarse:.9f} rad with {n} substep(s), {fine:.9f} with {2 * n}: "
        f"difference {abs(coarse - fine):.3e} rad; "
        f"max |dtheta2(t)| {np.abs(series_coarse - series_fine).max():.3e} rad"
    )
    assert coarse > 0.3  # a real swing, comparable to the paper's PD-PD 0.61 rad
    assert abs(coarse - fine) < 1e-4


def test_euler_and_rk4_steps_are_the_textbook_formulas():
    """On x' = A x (a harmonic oscillator) one step equals the truncated exponential series (1e-15)."""
    a = np.array([[0.0, 1.0], [-4.0, 0.0]])
    x = np.array([0.3, -0.2])
    dt = 0.05
    eye = np.eye(2)
    rk4_matrix = (
        eye
        + dt * a
        + (dt * a) @ (dt * a) / 2
        + np.linalg.matrix_power(dt * a, 3) / 6
        + np.linalg.matrix_power(dt * a, 4) / 24
    )
    np.testing.assert_allclose(rk4_step(lambda t, s: a @ s, 0.0, x, dt), rk4_matrix @ x, rtol=0, atol=1e-15)
    np.testing.assert_allclose(
        euler_step(lambda t, s: a @ s, 0.0, x, dt), (eye + dt * a) @ x, rtol=0, atol=1e-15
    )
