"""Inner attitude PD (paper Eq. 12) and PD-PD outer loop (Eqs. 23-24) against independent references."""

import math

import numpy as np
import pytest
from conftest import paper_yaml

from quadpend_control.controllers.outer_loop import PDOuterLoop
from quadpend_control.controllers.pd_attitude import AttitudePD, AttitudePDSettings
from quadpend_control.controllers.pd_position import PositionPD, PositionPDSettings
from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_sim.errors import ConfigError, InputError
from quadpend_sim.physics.dynamics import StateIndex, thrust_direction
from quadpend_sim.physics.plant import Plant
from quadpend_sim.settings.schema import PlantSettings

TICK_S = 0.01


_config = paper_yaml


def _build(cls, node: str, changes: dict):
    """``cls`` from its keys in the node's YAML section (the section may hold other node-level keys)."""
    section = _config()["/**/" + node]["ros__parameters"]
    values = {name: section[name] for name in cls.model_fields}
    values.update(changes)
    return cls(**values)


def _attitude_settings(**changes) -> AttitudePDSettings:
    return _build(AttitudePDSettings, "pd_attitude_node", changes)


def _position_settings(**changes) -> PositionPDSettings:
    return _build(PositionPDSettings, "pd_position_node", changes)


def _setpoint(
    thrust=0.0, roll=0.0, pitch=0.0, yaw=0.0, z_ref=None, z_rate=0.0, z_accel=0.0
) -> AttitudeSetpoint:
    return AttitudeSetpoint(
        thrust_n=thrust,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        has_z_reference=z_ref is not None,
        z_ref_m=0.0 if z_ref is None else z_ref,
        z_rate_ref_m_s=z_rate,
        z_accel_ref_m_s2=z_accel,
    )


def test_yaml_sections_hold_the_dataclass_fields():
    # no field has a default, so building from the section's keys is the check
    assert _attitude_settings().kp == (130.0, 130.0, 130.0, 130.0)
    assert _attitude_settings().kd == (39.0, 39.0, 39.0, 39.0)
    assert (_position_settings().kp1, _position_settings().kd1) == (0.25, 1.6)


# ----------------------------------------------------------------------------------------- inner PD law


def test_acceleration_law_matches_eq12_with_difference_derivative(params):
    pd = AttitudePD(_attitude_settings(), params, TICK_S)
    m0 = np.zeros(16)
    m0[StateIndex.Z], m0[StateIndex.ROLL], m0[StateIndex.PITCH], m0[StateIndex.YAW] = 0.2, 0.05, -0.03, 0.1
    sp = _setpoint(roll=0.1, pitch=0.02, yaw=0.0, z_ref=1.0, z_rate=0.5, z_accel=0.3)
    u0 = pd.step(sp, m0)
    e0 = np.array([1.0 - 0.2, 0.1 - 0.05, 0.02 + 0.03, 0.0 - 0.1])
    kp, kd = 130.0, 39.0
    total = params.total_mass_kg
    inertia = np.array([params.inertia_xx_kg_m2, params.inertia_yy_kg_m2, params.inertia_zz_kg_m2])
    # first tick: zero derivative
    tilt = math.cos(0.05) * math.cos(-0.03)
    expected_u1 = total * (params.gravity_m_s2 + 0.3 + kp * e0[0]) / tilt
    expected_tau = inertia * kp * e0[1:]
    np.testing.assert_allclose(u0[0], min(expected_u1, params.max_thrust_n), rtol=1e-12)
    np.testing.assert_allclose(u0[1:], expected_tau, rtol=1e-12)
    m1 = m0.copy()
    m1[StateIndex.Z], m1[StateIndex.ROLL], m1[StateIndex.PITCH], m1[StateIndex.YAW] = (
        0.21,
        0.055,
        -0.031,
        0.099,
    )
    u1 = pd.step(sp, m1)
    e1 = np.array([1.0 - 0.21, 0.1 - 0.055, 0.02 + 0.031, 0.0 - 0.099])
    de = (e1 - e0) / TICK_S
    tilt = math.cos(0.055) * math.cos(-0.031)
    expected_u1 = total * (params.gravity_m_s2 + 0.3 + kp * e1[0] + kd * de[0]) / tilt
    np.testing.assert_allclose(u1[0], min(max(expected_u1, 0.0), params.max_thrust_n), rtol=1e-12)
    np.testing.assert_allclose(u1[1:], inertia * (kp * e1[1:] + kd * de[1:]), rtol=1e-12)
    pd.reset()
    np.testing.assert_allclose(pd.step(sp, m1)[1:], inertia * kp * e1[1:], rtol=1e-12)


def test_measured_rate_derivative_is_the_setpoint_difference_minus_the_euler_rates(params):
    from quadpend_sim.physics.dynamics import state_derivative

    pd = AttitudePD(_attitude_settings(derivative_source="measured_rate"), params, TICK_S)
    m = np.zeros(16)
    m[StateIndex.Z], m[StateIndex.ROLL], m[StateIndex.PITCH], m[StateIndex.YAW] = 0.2, 0.15, -0.2, 0.1
    m[StateIndex.VZ], m[StateIndex.P], m[StateIndex.Q], m[StateIndex.R] = 0.4, 0.3, -0.5, 0.7
    euler_rates = state_derivative(m, np.zeros(4), params)[StateIndex.ROLL:StateIndex.YAW + 1]  # the plant's
    kp, kd = 130.0, 39.0
    inertia = np.array([params.inertia_xx_kg_m2, params.inertia_yy_kg_m2, params.inertia_zz_kg_m2])
    first = _setpoint(roll=0.1, pitch=0.02, yaw=0.05, z_ref=1.0, z_rate=0.5)
    errors = np.array([0.1 - 0.15, 0.02 + 0.2, 0.05 - 0.1])
    # first tick: no setpoint difference yet, the rate term is there already
    np.testing.assert_allclose(pd.step(first, m)[1:], inertia * (kp * errors - kd * euler_rates), rtol=1e-12)
    second = _setpoint(roll=0.12, pitch=0.0, yaw=0.05, z_ref=1.0, z_rate=0.5)
    steps = np.array([0.02, -0.02, 0.0]) / TICK_S
    errors2 = np.array([0.12 - 0.15, 0.0 + 0.2, 0.05 - 0.1])
    u = pd.step(second, m)
    np.testing.assert_allclose(u[1:], inertia * (kp * errors2 + kd * (steps - euler_rates)), rtol=1e-9)
    # z: the measured ż against the reference rate, not a difference of positions
    tilt = math.cos(0.15) * math.cos(-0.2)
    expected_u1 = params.total_mass_kg * (params.gravity_m_s2 + kp * 0.8 + kd * (0.5 - 0.4)) / tilt
    assert u[0] == pytest.approx(min(expected_u1, params.max_thrust_n), rel=1e-12)


def _torque_noise(params, **changes) -> float:
    """Pitch torque std of a hovering loop fed 0.5° attitude noise and 0.05 rad/s gyro noise."""
    pd = AttitudePD(_attitude_settings(**changes), params, TICK_S)
    rng = np.random.default_rng(3)
    torques = []
    for _ in range(2000):
        m = np.zeros(16)
        m[StateIndex.ROLL:StateIndex.YAW + 1] = rng.normal(0.0, math.radians(0.5), 3)
        m[StateIndex.P:StateIndex.R + 1] = rng.normal(0.0, 0.05, 3)
        torques.append(pd.step(_setpoint(thrust=15.7), m)[2])
    return float(np.std(torques))


def test_rate_sensor_derivative_does_not_differentiate_attitude_noise(params):
    paper = _torque_noise(params)
    # u = -(KP + KD/dt) n_k + (KD/dt) n_{k-1} for white attitude noise n: the 49 rad/s² of the docstring
    assert paper == pytest.approx(params.inertia_yy_kg_m2 * math.radians(0.5) * math.hypot(
        130.0 + 39.0 / TICK_S, 39.0 / TICK_S), rel=0.1)
    rate = _torque_noise(params, derivative_source="measured_rate")
    assert rate < paper / 20
    assert rate == pytest.approx(params.inertia_yy_kg_m2 * math.hypot(130.0 * math.radians(0.5), 39.0 * 0.05),
                                 rel=0.1)


def test_derivative_low_pass_keeps_the_kick_area_and_lowers_its_peak(params):
    tau = 0.03
    alpha = tau / (tau + TICK_S)
    m = np.zeros(16)
    for source in ("error_difference", "measured_rate"):
        pd = AttitudePD(_attitude_settings(derivative_source=source, derivative_filter_time_constant_s=tau),
                        params, TICK_S)
        raw = AttitudePD(_attitude_settings(derivative_source=source), params, TICK_S)
        pd.step(_setpoint(thrust=15.7), m), raw.step(_setpoint(thrust=15.7), m)
        step = _setpoint(thrust=15.7, pitch=0.01)
        kp_part = params.inertia_yy_kg_m2 * 130.0 * 0.01
        kicks = np.array([pd.step(step, m)[2] - kp_part for _ in range(200)])
        unfiltered = raw.step(step, m)[2] - kp_part
        # unfiltered: one tick of KD Δr / dt; filtered: the same area spread as (1 - α) α^k
        assert unfiltered == pytest.approx(params.inertia_yy_kg_m2 * 39.0 * 0.01 / TICK_S, rel=1e-9)
        np.testing.assert_allclose(kicks[:3] / unfiltered, (1 - alpha) * alpha ** np.arange(3), rtol=1e-9)
        assert kicks.sum() == pytest.approx(unfiltered, rel=1e-6)
    with pytest.raises(ConfigError, match="derivative_filter_time_constant_s"):
        _attitude_settings(derivative_filter_time_constant_s=-0.01)


def test_literal_law_uses_the_gains_as_torques(params):
    pd = AttitudePD(_attitude_settings(law="literal"), params, TICK_S)
    m = np.zeros(16)
    u = pd.step(_setpoint(thrust=params.hover_thrust_n, pitch=1e-3), m)
    assert u[2] == pytest.approx(130.0 * 1e-3, rel=1e-12)
    # the MPC path (no z reference): thrust = setpoint thrust / (cos roll cos pitch)
    m[StateIndex.ROLL], m[StateIndex.PITCH] = 0.1, 0.2
    u = pd.step(_setpoint(thrust=12.0), m)
    assert u[0] == pytest.approx(12.0 / (math.cos(0.1) * math.cos(0.2)), rel=1e-12)


def test_literal_law_takes_the_altitude_and_yaw_gains_unscaled(params):
    """The literal law applies the altitude and yaw gains unscaled, like the pitch channel."""
    settings = _attitude_settings(law="literal")
    pd = AttitudePD(settings, params, TICK_S)
    u = pd.step(_setpoint(z_ref=0.01, yaw=1e-3), np.zeros(16))
    assert u[0] == pytest.approx(params.hover_thrust_n + settings.kp[0] * 0.01, rel=1e-12)
    assert u[3] == pytest.approx(settings.kp[3] * 1e-3, rel=1e-12)


def test_altitude_feed_forward_adds_the_reference_acceleration_and_thrust_floors_at_zero(params):
    """U1 = M (g + z̈_ref) + u_z with zero altitude error, never below 0."""
    pd = AttitudePD(_attitude_settings(), params, TICK_S)
    u = pd.step(_setpoint(z_ref=0.0, z_accel=1.5), np.zeros(16))
    assert u[0] == pytest.approx(params.total_mass_kg * (params.gravity_m_s2 + 1.5), rel=1e-12)
    pd.reset()
    u = pd.step(_setpoint(z_ref=0.0, z_accel=-2.0 * params.gravity_m_s2), np.zeros(16))
    assert u[0] == 0.0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_torques_saturate_at_the_rotor_limits(params, sign):
    """|U2|, |U3| <= l T_max / 4 and |U4| <= 2 (d / b) T_max / 4, in both directions."""
    pd = AttitudePD(_attitude_settings(), params, TICK_S)
    m = np.zeros(16)
    m[StateIndex.ROLL] = m[StateIndex.PITCH] = -sign * 1.4  # errors of 2.8 rad: beyond the limits
    u = pd.step(_setpoint(thrust=10.0, roll=sign * 1.4, pitch=sign * 1.4, yaw=sign * 3.0), m)
    rotor_max = params.max_thrust_n / 4.0
    arm_limit = params.arm_length_m * rotor_max
    yaw_limit = 2.0 * params.drag_coefficient_n_m_s2 / params.thrust_coefficient_n_s2 * rotor_max
    np.testing.assert_array_equal(u[1:], sign * np.array([arm_limit, arm_limit, yaw_limit]))


def test_yaw_error_takes_the_short_way(params):
    pd = AttitudePD(_attitude_settings(), params, TICK_S)
    m = np.zeros(16)
    m[StateIndex.YAW] = -math.pi + 0.01
    u = pd.step(_setpoint(thrust=10.0, yaw=math.pi - 0.01), m)
    assert u[3] == pytest.approx(params.inertia_zz_kg_m2 * 130.0 * -0.02, rel=1e-9)


def test_outputs_are_finite_and_clipped_for_huge_errors(params):
    pd = AttitudePD(_attitude_settings(), params, TICK_S)
    m = np.zeros(16)
    m[StateIndex.ROLL], m[StateIndex.PITCH] = 1.5, -1.5  # near 90 deg: 1/(cos cos) would be ~200
    for sp in (
        _setpoint(z_ref=1e6, roll=-3.0, pitch=3.0, yaw=3.0),
        _setpoint(z_ref=-1e6),
        _setpoint(thrust=1e9),
    ):
        u = pd.step(sp, m)
        assert np.isfinite(u).all()
        assert 0.0 <= u[0] <= params.max_thrust_n
        arm_limit = params.arm_length_m * params.max_thrust_n / 4.0
        assert abs(u[1]) <= arm_limit and abs(u[2]) <= arm_limit


def test_non_finite_inputs_raise_input_error(params):
    pd = AttitudePD(_attitude_settings(), params, TICK_S)
    m = np.zeros(16)
    m[StateIndex.PITCH] = math.nan
    with pytest.raises(InputError, match="nan"):
        pd.step(_setpoint(thrust=10.0), m)
    with pytest.raises(InputError, match="inf"):
        pd.step(_setpoint(thrust=math.inf), np.zeros(16))


def _pitch_axis_closed_loop(gain_scale: float, inertia: float) -> np.ndarray:
    """Discrete closed loop of one attitude axis, built independently of AttitudePD.

    State ``[θ_k, ω_k, e_{k-1}]``; the double integrator ``I θ̈ = τ`` under a zero-order hold over dt,
    ``τ_k = s (KP e_k + KD (e_k - e_{k-1}) / dt)`` with ``e = -θ`` (setpoint 0), ``s = I`` (acceleration
    law) or 1 (literal law).
    """
    kp, kd, dt = 130.0, 39.0, TICK_S
    k = gain_scale * np.array([-(kp + kd / dt), 0.0, -kd / dt])
    a = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    b = np.array([dt * dt / (2.0 * inertia), dt / inertia, 0.0])
    return a + np.outer(b, k)


def test_literal_law_is_unstable_acceleration_law_stable_discrete_eigenvalues(params):
    iyy = params.inertia_yy_kg_m2
    rho_literal = max(abs(np.linalg.eigvals(_pitch_axis_closed_loop(1.0, iyy))))
    rho_acceleration = max(abs(np.linalg.eigvals(_pitch_axis_closed_loop(iyy, iyy))))
    # literal: KD dt / I = 78 gives an eigenvalue near -38; acceleration: the slow continuous pole
    # s = -3.68 1/s of s² + 39 s + 130 maps to exp(-3.68 dt) = 0.964
    assert rho_literal > 30.0
    assert rho_acceleration == pytest.approx(0.9647, abs=1e-3)


def _hover_pitch_history(params, law: str, seconds: float) -> np.ndarray:
    pd = AttitudePD(_attitude_settings(law=law), params, TICK_S)
    x0 = np.zeros(16)
    x0[StateIndex.PITCH] = 0.01
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=4), x0)
    sp = _setpoint(z_ref=0.0)
    pitch = []
    for _ in range(round(seconds / TICK_S)):
        state = plant.state
        pitch.append(state[StateIndex.PITCH])
        plant.step(pd.step(sp, state), TICK_S)
    return np.abs(np.array(pitch))


def test_literal_law_diverges_on_the_plant_acceleration_law_converges(params):
    literal = _hover_pitch_history(params, "literal", 1.0)
    acceleration = _hover_pitch_history(params, "acceleration", 2.0)
    # literal: the 0.01 rad error grows > 10x within 1 s (rotor saturation bounds it to a limit cycle)
    assert literal.max() > 0.1, f"literal law max |pitch| {literal.max():.3g} rad"
    # acceleration: decays as exp(-3.68 t): 0.01 * exp(-7.4) = 6e-6 rad at 2 s
    assert acceleration[-1] < 2e-5, f"acceleration law |pitch(2 s)| {acceleration[-1]:.3g} rad"
    assert acceleration.max() <= 0.01 + 1e-12


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"law": "pid"}, "'pid'"),
        ({"kp": [130.0, 130.0, 130.0]}, r"\[130.0, 130.0, 130.0\]"),
        ({"kd": [39.0, -1.0, 39.0, 39.0]}, "-1.0"),
        ({"kd": [39.0, "x", 39.0, 39.0]}, "'x'"),
        ({"min_tilt_cosine": 0.0}, "0.0"),
    ],
)
def test_attitude_settings_validation_names_the_value(changes, match):
    with pytest.raises(ConfigError, match=match):
        _attitude_settings(**changes)


def test_attitude_pd_rejects_bad_tick(params):
    with pytest.raises(ConfigError, match=r"-0\.01"):
        AttitudePD(_attitude_settings(), params, -0.01)


# ----------------------------------------------------------------------------------------- PD-PD


def test_pd_pd_angles_match_eqs_23_24(params):
    pd = PositionPD(_position_settings(), params, TICK_S)
    m = np.zeros(16)
    m[StateIndex.X], m[StateIndex.Y], m[StateIndex.Z] = 0.3, -0.2, 0.1
    m[StateIndex.ROLL], m[StateIndex.PITCH] = 0.02, -0.01
    m[StateIndex.VX], m[StateIndex.VY], m[StateIndex.VZ] = 0.1, 0.05, -0.1
    ref = np.array([1.0, 0.5, 0.0, 0.0, 0.4, 0.2, 0.0, 0.0])
    acc = np.array([0.2, -0.1])
    sp = pd.step(m, ref, acc)
    kp1, kd1, total, g = 0.25, 1.6, params.total_mass_kg, params.gravity_m_s2
    u_x = 0.2 + kd1 * (0.4 - 0.1) + kp1 * (1.0 - 0.3)
    u_y = kd1 * (0.0 - 0.05) + kp1 * (0.0 + 0.2)
    u_z = -0.1 + kd1 * (0.2 + 0.1) + kp1 * (0.5 - 0.1)
    u1 = total * (g + u_z) / (math.cos(0.02) * math.cos(-0.01))
    roll = -math.asin(u_y * total / u1)
    pitch = math.asin(u_x * total / (u1 * math.cos(roll)))
    assert sp.roll_rad == pytest.approx(roll, rel=1e-12)
    assert sp.pitch_rad == pytest.approx(pitch, rel=1e-12)
    assert sp.thrust_n == pytest.approx(u1, rel=1e-12)
    assert sp.has_z_reference and (sp.z_ref_m, sp.z_rate_ref_m_s, sp.z_accel_ref_m_s2) == (0.5, 0.2, -0.1)
    # the commanded attitude accelerates the vehicle along (u_x, u_y): thrust direction check, Eq. 4
    direction = thrust_direction(sp.roll_rad, sp.pitch_rad, 0.0) * u1 / total
    assert direction[0] == pytest.approx(u_x, rel=1e-9)
    assert direction[1] == pytest.approx(u_y, rel=1e-9)


@pytest.mark.parametrize("z_ref", [-1e6, -100.0, -40.0])
def test_pd_pd_arcsin_guard_keeps_angles_finite_and_bounded(params, z_ref):
    settings = _position_settings()
    pd = PositionPD(settings, params, TICK_S)
    m = np.zeros(16)
    # u_z << -g drives the thrust estimate U1 -> 0; huge x, y errors push the arcsin argument far beyond 1
    for x_ref, y_pos in ((1e6, -1e6), (-1e6, 1e6), (1e-3, 0.0)):
        m[StateIndex.Y] = y_pos
        sp = pd.step(m, np.array([x_ref, z_ref, 0, 0, 0, 0, 0, 0.0]), np.zeros(2))
        for angle in (sp.roll_rad, sp.pitch_rad):
            assert math.isfinite(angle) and abs(angle) <= settings.max_tilt_rad
        assert settings.min_thrust_n <= sp.thrust_n <= params.max_thrust_n
    assert abs(sp.pitch_rad) < settings.max_tilt_rad  # a small error stays unsaturated at the U1 floor
    assert sp.thrust_n == settings.min_thrust_n


def test_pd_pd_difference_velocity(params):
    pd = PositionPD(_position_settings(velocity_source="difference", kp1=0.0), params, TICK_S)
    m = np.zeros(16)
    m[StateIndex.VX] = 123.0  # ignored in 'difference' mode
    ref = np.zeros(8)
    first = pd.step(m, ref, np.zeros(2))
    assert first.pitch_rad == 0.0  # zero velocity on the first tick
    m[StateIndex.X] = 0.001  # 0.1 m/s forward
    second = pd.step(m, ref, np.zeros(2))
    u_x = -1.6 * 0.1
    expected = math.asin(u_x * params.total_mass_kg / (params.total_mass_kg * params.gravity_m_s2))
    assert second.pitch_rad == pytest.approx(expected, rel=1e-9)


def _smooth_reference(t: float, amplitude: float, period_s: float) -> tuple[float, float, float]:
    """Half-cosine rise 0 -> amplitude over period_s, then hold: position, velocity, acceleration."""
    if t >= period_s:
        return amplitude, 0.0, 0.0
    w = math.pi / period_s
    return (
        0.5 * amplitude * (1.0 - math.cos(w * t)),
        0.5 * amplitude * w * math.sin(w * t),
        0.5 * amplitude * w * w * math.cos(w * t),
    )


def test_pd_pd_on_the_plant_follows_a_slow_reference(params):
    outer = PDOuterLoop(params, _position_settings(), TICK_S)
    inner = AttitudePD(_attitude_settings(), params, TICK_S)
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=1), np.zeros(16))
    duration_s, rise_s = 40.0, 20.0
    errors = []
    for k in range(round(duration_s / TICK_S)):
        t = k * TICK_S
        x, vx, ax = _smooth_reference(t, 2.0, rise_s)
        z, vz, az = _smooth_reference(t, 1.0, rise_s)
        horizon = np.zeros((11, 8))
        horizon[0] = [x, z, 0.0, 0.0, vx, vz, 0.0, 0.0]
        state = plant.state
        sp = outer.step(k, state, horizon, np.array([ax, az]))
        plant.step(inner.step(sp, state), TICK_S)
        errors.append(math.hypot(state[StateIndex.X] - x, state[StateIndex.Z] - z))
    errors = np.array(errors)
    final = plant.state
    assert errors.max() < 0.02, f"max tracking error {errors.max():.4f} m"  # measured 0.0041 m
    assert abs(final[StateIndex.X] - 2.0) < 0.01 and abs(final[StateIndex.Z] - 1.0) < 0.01, final[:3]
    assert abs(final[StateIndex.Y]) < 1e-9


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"kp1": -0.25}, "-0.25"),
        ({"kd1": "fast"}, "'fast'"),
        ({"max_tilt_rad": 2.0}, "2.0"),
        ({"min_thrust_n": 0.0}, "0.0"),
        ({"velocity_source": "gps"}, "'gps'"),
    ],
)
def test_position_settings_validation_names_the_value(changes, match):
    with pytest.raises(ConfigError, match=match):
        _position_settings(**changes)


def test_position_pd_rejects_min_thrust_above_limit(params):
    with pytest.raises(ConfigError, match=r"25\.0"):
        PositionPD(_position_settings(min_thrust_n=25.0), params, TICK_S)


def test_the_setpoint_watchdog_trips_once_per_outage_however_many_late_setpoints_arrive(params):
    """pd_attitude_node logs the outage when it trips: the backlog of late setpoints that a stalled outer loop
    sends when it resumes, each still older than the timeout, is the same outage (it was logged again per
    setpoint); fresh setpoints end it, and a later outage trips anew."""
    from quadpend_control.controllers.watchdog import SetpointWatchdog
    from quadpend_control.settings import WatchdogSettings

    watchdog = SetpointWatchdog(WatchdogSettings(setpoint_timeout_ticks=5))
    measurement = np.zeros(16)
    trips = []

    def tick(measurement_tick: int, *setpoint_ticks: int) -> None:
        for setpoint_tick in setpoint_ticks:
            watchdog.setpoint_received(setpoint_tick)
        if watchdog.outer_loop_silent(measurement_tick):
            watchdog.safe_setpoint(measurement, params)
            trips.append(watchdog.just_tripped)

    tick(0, 0)
    for t in range(1, 30):  # the outer loop stalls after tick 0, then sends its backlog one by one
        tick(t, *([t - 20] if t >= 20 else []))
    assert trips.count(True) == 1
    for t in range(30, 35):  # fresh again, then silent anew
        tick(t, t)
    for t in range(35, 45):
        tick(t)
    assert trips.count(True) == 2
