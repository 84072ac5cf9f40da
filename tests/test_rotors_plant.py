"""Rotor map and allocation, Plant stepping, wind, motor lag, the noise model and parameter validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import paper_section

from quadpend_sim.errors import ConfigError, DivergenceError, InputError
from quadpend_sim.physics import dynamics as dyn
from quadpend_sim.physics.dynamics import StateIndex as S
from quadpend_sim.physics.integrators import rk4_step
from quadpend_sim.physics.plant import Plant, WindModel
from quadpend_sim.physics.rotors import (
    RotorAllocator,
    inputs_from_rotor_speeds_sq,
    rotor_map_matrix,
    rotor_speeds_sq_from_inputs,
)
from quadpend_sim.physics.sensors import MeasurementModel
from quadpend_sim.settings.schema import NoiseSettings, PlantSettings, VehicleParams, WindSettings


def _sections() -> tuple[dict, dict]:
    return paper_section("/**")["vehicle"], paper_section("sim_node")


def _hover(params) -> np.ndarray:
    return np.array([params.hover_thrust_n, 0.0, 0.0, 0.0])


# ---------------------------------------------------------------------------------------------- rotors


def test_allocation_round_trip_is_exact_when_unsaturated(params):
    rng = np.random.default_rng(10)
    allocator = RotorAllocator(params)
    a = rotor_map_matrix(params)
    np.testing.assert_allclose(
        a @ np.column_stack([rotor_speeds_sq_from_inputs(e, params) for e in np.eye(4)]),
        np.eye(4),
        atol=1e-12,
    )
    for _ in range(100):
        u = np.array([rng.uniform(8.0, 18.0), *rng.uniform(-0.05, 0.05, 2), rng.uniform(-2e-3, 2e-3)])
        result = allocator.allocate(u)
        assert not result.saturated
        np.testing.assert_allclose(result.applied_inputs, u, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(
            inputs_from_rotor_speeds_sq(result.rotor_speeds_sq, params), u, rtol=1e-12, atol=1e-15
        )
        np.testing.assert_allclose(a @ result.rotor_speeds_sq, u, rtol=1e-12, atol=1e-15)


def test_allocation_saturates_thrust_then_rotors(params):
    allocator = RotorAllocator(params)
    top = params.max_thrust_n / (4 * params.thrust_coefficient_n_s2)
    # too much thrust: clipped to the limit, every rotor at its maximum
    result = allocator.allocate([30.0, 0.0, 0.0, 0.0])
    assert result.saturated
    np.testing.assert_allclose(result.rotor_speeds_sq, [top] * 4, rtol=1e-15)
    assert result.applied_inputs[0] == pytest.approx(params.max_thrust_n, rel=1e-15)
    # negative thrust: rotors off
    result = allocator.allocate([-3.0, 0.0, 0.0, 0.0])
    assert result.saturated and np.all(result.rotor_speeds_sq == 0.0) and np.all(result.applied_inputs == 0.0)
    # a pitch torque beyond what hover thrust leaves: rotor 1 clipped at 0, applied U recomputed from the clip
    result = allocator.allocate([params.hover_thrust_n, 0.0, 2.0, 0.0])
    assert result.saturated
    assert result.rotor_speeds_sq[0] == 0.0 and result.rotor_speeds_sq[2] == top
    np.testing.assert_allclose(
        result.applied_inputs, inputs_from_rotor_speeds_sq(result.rotor_speeds_sq, params), rtol=1e-15
    )
    assert 0.0 < result.applied_inputs[2] < 2.0
    assert np.all((result.rotor_speeds_sq >= 0.0) & (result.rotor_speeds_sq <= top))
    # exactly at the limit is not saturation
    assert not allocator.allocate([params.max_thrust_n, 0.0, 0.0, 0.0]).saturated


def test_rotor_torque_signs_follow_the_geometry(params):
    """Rotor 3 faster than rotor 1 -> U3 > 0 -> pitch up -> thrust tilts toward +x (x'' > 0);
    rotor 4 faster than rotor 2 -> U2 > 0 -> roll up -> y'' < 0 (Eq. 4); rotors 2, 4 faster -> U4 > 0."""
    base = params.hover_thrust_n / (4 * params.thrust_coefficient_n_s2)
    u = inputs_from_rotor_speeds_sq([base * 0.99, base, base * 1.01, base], params)
    assert u[2] > 0 and u[1] == 0 and abs(u[3]) < 1e-15
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=1), np.zeros(16))
    for _ in range(20):
        plant.step(u, 0.01)
    s = plant.state
    assert s[S.Q] > 0 and s[S.PITCH] > 0 and s[S.VX] > 0
    u = inputs_from_rotor_speeds_sq([base, base * 0.99, base, base * 1.01], params)
    assert u[1] > 0 and u[2] == 0
    plant.reset(np.zeros(16))
    for _ in range(20):
        plant.step(u, 0.01)
    s = plant.state
    assert s[S.P] > 0 and s[S.ROLL] > 0 and s[S.VY] < 0
    u = inputs_from_rotor_speeds_sq([base * 0.99, base * 1.01, base * 0.99, base * 1.01], params)
    assert u[3] > 0 and u[1] == u[2] == 0
    assert dyn.state_derivative(np.zeros(16), u, params)[S.R] > 0


# ---------------------------------------------------------------------------------------------- plant


def test_plant_hover_stays_exactly_put(params):
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=1), np.zeros(16))
    for _ in range(100):
        result = plant.step(_hover(params), 0.01)
    assert np.abs(plant.state).max() <= 1e-12
    assert plant.time_s == pytest.approx(1.0, abs=1e-12)
    assert result.link_forces.tension1_n == pytest.approx(5.886, abs=1e-12)
    assert not result.saturated


def test_plant_rk4_substeps_equal_manual_rk4_on_state_derivative(params):
    """The plant's compiled fused RK4 equals the numpy integrators.rk4_step on dynamics.state_derivative
    (1e-13)."""
    state = np.zeros(16)
    state[S.THETA1], state[S.THETA2], state[S.THETA1_RATE], state[S.VX], state[S.ROLL] = (
        0.7,
        -0.4,
        1.0,
        0.5,
        0.1,
    )
    u = np.array([params.hover_thrust_n * 1.05, 1e-3, -2e-3, 5e-4])
    for substeps in (1, 3):
        plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=substeps), state)
        x = state.copy()
        for _ in range(50):
            plant.step(u, 0.01)
            for _ in range(substeps):
                x = rk4_step(lambda t, s: dyn.state_derivative(s, u, params), 0.0, x, 0.01 / substeps)
        np.testing.assert_allclose(plant.state, x, rtol=1e-13, atol=1e-13)


def test_plant_euler_is_one_explicit_step_per_tick(params):
    state = np.zeros(16)
    state[S.THETA1], state[S.THETA2_RATE] = 0.3, 0.5
    u = np.array([params.hover_thrust_n, 0.0, 1e-3, 0.0])
    plant = Plant(params, PlantSettings(integrator="euler", rk4_substeps=7), state)  # substeps are an RK4 setting
    applied = plant.step(u, 0.01).applied_inputs
    np.testing.assert_allclose(applied, u, rtol=1e-12)
    np.testing.assert_array_equal(plant.state, state + 0.01 * dyn.state_derivative(state, applied, params))


def test_step_result_reports_the_start_of_the_step(params):
    state = np.zeros(16)
    state[S.THETA1], state[S.THETA2], state[S.THETA1_RATE] = 0.5, -0.2, 1.0
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=1), state)
    u = np.array([params.hover_thrust_n * 1.1, 0.0, 1e-3, 0.0])
    result = plant.step(u, 0.01)
    expected = dyn.link_forces(state, u, params)
    assert result.time_s == 0.0
    np.testing.assert_allclose(result.applied_inputs, u, rtol=1e-12)
    np.testing.assert_allclose(
        result.link_forces.link1_on_quad_n, expected.link1_on_quad_n, rtol=0, atol=1e-12
    )
    assert result.link_forces.tension2_n == pytest.approx(expected.tension2_n, abs=1e-12)
    np.testing.assert_allclose(result.rotor_speeds_sq, plant.rotor_speeds_sq)


def test_bad_commands_raise_input_error_naming_the_value_and_change_nothing(params):
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=1), np.zeros(16))
    plant.step(_hover(params), 0.01)
    before, t = plant.state, plant.time_s
    with pytest.raises(InputError, match=r"U3 must be finite, got nan"):
        plant.step([params.hover_thrust_n, 0.0, float("nan"), 0.0], 0.01)
    with pytest.raises(InputError, match=r"U1 must be finite, got inf"):
        plant.step([float("inf"), 0.0, 0.0, 0.0], 0.01)
    with pytest.raises(InputError, match=r"shape \(4,\), got \(3,\)"):
        plant.step([1.0, 2.0, 3.0], 0.01)
    with pytest.raises(InputError, match=r"dt_s must be a finite number > 0, got -0.01"):
        plant.step(_hover(params), -0.01)
    with pytest.raises(InputError, match=r"dt_s .* got nan"):
        plant.step(_hover(params), float("nan"))
    np.testing.assert_array_equal(plant.state, before)
    assert plant.time_s == t
    bad = np.zeros(16)
    bad[S.THETA2] = float("inf")
    with pytest.raises(InputError, match=r"THETA2 must be finite, got inf"):
        plant.reset(bad)
    with pytest.raises(InputError, match=r"shape \(16,\), got \(15,\)"):
        Plant(params, PlantSettings(integrator="rk4", rk4_substeps=1), np.zeros(15))


def test_divergence_is_reported(params):
    """A state that overflows in one step raises DivergenceError naming the components."""
    state = np.zeros(16)
    state[S.VX] = 1e308
    plant = Plant(params, PlantSettings(integrator="euler", rk4_substeps=1), state)
    with pytest.raises(DivergenceError, match=r"non-finite .* X"):
        for _ in range(3):
            plant.step(_hover(params), 1e300)


def test_motor_lag_follows_the_first_order_response_exactly(params):
    """tau = 0.05 s, a thrust step at rest: applied U1(t_k) = U_t + (U_0 - U_t) exp(-t_k / tau) and the
    vertical motion matches the analytic double integral of (U1(t) - M g) / M (pendulum hangs still)."""
    tau = 0.05
    lagged = params.replace(motor_time_constant_s=tau)
    plant = Plant(lagged, PlantSettings(integrator="rk4", rk4_substeps=1), np.zeros(16))
    u0, target = params.hover_thrust_n, params.hover_thrust_n + 1.0
    total = params.total_mass_kg
    for k in range(50):
        t = k * 0.01
        result = plant.step([target, 0.0, 0.0, 0.0], 0.01)
        assert result.applied_inputs[0] == pytest.approx(
            target + (u0 - target) * math.exp(-t / tau), rel=1e-12
        )
        assert result.allocated_inputs[0] == pytest.approx(target, rel=1e-12)
    t = 0.5
    # z'' = (target - u0)(1 - exp(-t/tau)) / M, from rest
    dz = (target - u0) / total
    z_exact = dz * (t * t / 2 - tau * t + tau * tau * (1 - math.exp(-t / tau)))
    assert plant.state[S.Z] == pytest.approx(z_exact, rel=1e-6)
    assert abs(plant.state[S.THETA1]) < 1e-15
    # without lag the same step is immediate
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=1), np.zeros(16))
    assert plant.step([target, 0.0, 0.0, 0.0], 0.01).applied_inputs[0] == pytest.approx(target, rel=1e-12)


# ------------------------------------------------------------------------------- thrust coefficient mismatch


def test_weaker_rotors_allocate_with_the_nominal_b_and_apply_their_own(params):
    """thrust_coefficient_scale 0.9: the speeds are the nominal allocation of the command, clipped at the
    nominal per-rotor speed limit; the applied U1, U2, U3 are 0.9 x the nominal ones, U4 (from d) is not."""
    nominal, weaker = RotorAllocator(params), RotorAllocator(params, 0.9)
    top = params.max_thrust_n / (4 * params.thrust_coefficient_n_s2)
    true_params = params.replace(thrust_coefficient_n_s2=0.9 * params.thrust_coefficient_n_s2)
    command = np.array([params.hover_thrust_n, 0.02, -0.03, 1e-3])
    result, reference = weaker.allocate(command), nominal.allocate(command)
    assert not result.saturated
    np.testing.assert_array_equal(result.rotor_speeds_sq, reference.rotor_speeds_sq)
    np.testing.assert_allclose(result.applied_inputs[:3], 0.9 * command[:3], rtol=1e-12)
    assert result.applied_inputs[3] == pytest.approx(command[3], rel=1e-12)
    np.testing.assert_allclose(
        result.applied_inputs, inputs_from_rotor_speeds_sq(result.rotor_speeds_sq, true_params), rtol=1e-15
    )
    # the per-rotor limit is a motor-speed limit: the nominal one, which now gives 0.9 x max_thrust_n
    full = weaker.allocate([30.0, 0.0, 0.0, 0.0])
    assert full.saturated and weaker.max_rotor_speed_sq == nominal.max_rotor_speed_sq
    np.testing.assert_array_equal(full.rotor_speeds_sq, [top] * 4)
    assert full.applied_inputs[0] == pytest.approx(0.9 * params.max_thrust_n, rel=1e-15)
    torque = weaker.allocate([params.hover_thrust_n, 0.0, 2.0, 0.0])
    assert torque.saturated and torque.rotor_speeds_sq[0] == 0.0 and torque.rotor_speeds_sq[2] == top
    # scale 1 is the nominal rotor, in the kernels' layout too
    np.testing.assert_array_equal(RotorAllocator(params, 1.0).packed, nominal.packed)
    assert nominal.rotor_thrust_coefficient_n_s2 == params.thrust_coefficient_n_s2
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match=rf"scale must be a finite number > 0, got {bad}$"):
            RotorAllocator(params, bad)


def test_plant_with_weaker_rotors_applies_scale_times_the_hover_command(params):
    """Unclipped hover command: applied U1 = 0.9 x commanded U1, the state follows RK4 on the dynamics with
    the applied inputs, and a nominal plant fed the applied inputs flies the same state; the rotors start at
    the speeds that hold the weight."""
    settings = PlantSettings(integrator="rk4", rk4_substeps=2)
    plant = Plant(params, settings, np.zeros(16), thrust_coefficient_scale=0.9)
    nominal = Plant(params, settings, np.zeros(16))
    assert plant.rotor_inputs[0] == pytest.approx(params.hover_thrust_n, rel=1e-15)
    np.testing.assert_allclose(plant.rotor_speeds_sq, nominal.rotor_speeds_sq / 0.9, rtol=1e-15)
    command = _hover(params)
    commanded_speeds_sq = RotorAllocator(params).allocate(command).rotor_speeds_sq
    x = np.zeros(16)
    for _ in range(30):
        result = plant.step(command, 0.01)
        assert not result.saturated
        assert result.applied_inputs[0] == pytest.approx(0.9 * command[0], rel=1e-15)
        np.testing.assert_array_equal(result.rotor_speeds_sq, commanded_speeds_sq)
        applied = result.applied_inputs
        nominal.step(applied, 0.01)
        for _ in range(2):
            x = rk4_step(lambda t, s, u=applied: dyn.state_derivative(s, u, params), 0.0, x, 0.005)
    np.testing.assert_allclose(plant.state, x, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(plant.state, nominal.state, rtol=1e-12, atol=1e-14)
    # 10 % of the weight missing: the vehicle sinks at 0.1 g (0.3 s from rest)
    assert plant.state[S.Z] == pytest.approx(-0.5 * 0.1 * params.gravity_m_s2 * 0.3**2, rel=1e-9)


def test_motor_lag_moves_weaker_rotors_toward_the_scaled_allocation(params):
    """Lag and mismatch together: from the weight-holding start U0 = M g, applied
    U1(t_k) = 0.9 U_c + (U0 - 0.9 U_c) exp(-t_k / tau) for a held command U_c."""
    tau = 0.05
    lagged = params.replace(motor_time_constant_s=tau)
    plant = Plant(lagged, PlantSettings(integrator="rk4", rk4_substeps=1), np.zeros(16),
                  thrust_coefficient_scale=0.9)
    u0, command = params.hover_thrust_n, params.hover_thrust_n + 1.0
    for k in range(50):
        result = plant.step([command, 0.0, 0.0, 0.0], 0.01)
        assert result.allocated_inputs[0] == pytest.approx(0.9 * command, rel=1e-12)
        assert result.applied_inputs[0] == pytest.approx(
            0.9 * command + (u0 - 0.9 * command) * math.exp(-k * 0.01 / tau), rel=1e-12
        )


# ---------------------------------------------------------------------------------------------- wind


def _wind_settings(**changes) -> WindSettings:
    return WindSettings(**_sections()[1]["wind"]).replace(**changes)


def test_wind_is_deterministic_unit_rms_and_off_in_the_paper(params):
    paper = WindSettings(**_sections()[1]["wind"])
    assert paper.enabled is False
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=1), np.zeros(16), paper)
    assert plant.wind_forces(1.0) is None
    a, b = WindModel(paper), WindModel(paper)
    c = WindModel(paper.replace(seed=paper.seed + 1))
    times = np.linspace(0.0, 2000.0, 200_001)
    gust_a = np.array([a.gust(t) for t in times])
    np.testing.assert_array_equal(gust_a[:100], [b.gust(t) for t in times[:100]])
    assert np.abs(gust_a[:100] - [c.gust(t) for t in times[:100]]).max() > 1e-3
    rms = math.sqrt(np.mean(gust_a**2))
    assert rms == pytest.approx(1.0, abs=0.05)
    forces = a.forces(3.0)
    g = a.gust(3.0)
    np.testing.assert_allclose(
        forces[:, 0],
        [
            paper.quad_mean_force_n + paper.quad_gust_amplitude_n * g,
            paper.mass1_mean_force_n + paper.mass1_gust_amplitude_n * g,
            paper.mass2_mean_force_n + paper.mass2_gust_amplitude_n * g,
        ],
        rtol=1e-15,
    )
    np.testing.assert_allclose(forces[:, 1], 0.0, atol=1e-15)  # direction 0: along +x


def test_mass_proportional_wind_translates_without_swing(params):
    """Wind forces proportional to each body's mass act like a uniform field: the whole system accelerates
    at F/m without any pendulum motion (theta stays 0 to 1e-12 after 2 s)."""
    accel = 0.2  # m/s^2 per kg, toward 30 degrees
    settings = _wind_settings(
        enabled=True,
        direction_rad=math.radians(30.0),
        quad_mean_force_n=accel * params.quad_mass_kg,
        mass1_mean_force_n=accel * params.mass1_kg,
        mass2_mean_force_n=accel * params.mass2_kg,
        quad_gust_amplitude_n=0.0,
        mass1_gust_amplitude_n=0.0,
        mass2_gust_amplitude_n=0.0,
    )
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=1), np.zeros(16), settings)
    for _ in range(200):
        plant.step(_hover(params), 0.01)
    s = plant.state
    assert np.abs(s[[S.THETA1, S.THETA2, S.THETA1_RATE, S.THETA2_RATE]]).max() < 1e-12
    np.testing.assert_allclose(
        s[[S.X, S.Y]],
        0.5 * accel * 4.0 * np.array([math.cos(math.radians(30)), math.sin(math.radians(30))]),
        rtol=1e-12,
    )


def test_gusting_wind_matches_rk4_on_the_time_varying_derivative(params):
    """The plant evaluates the wind at the RK4 stage times (1e-12 against a manual integration)."""
    settings = _wind_settings(enabled=True)
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=2), np.zeros(16), settings)
    model = WindModel(settings)
    x = np.zeros(16)
    u = _hover(params)
    for k in range(100):
        plant.step(u, 0.01)
        for i in range(2):
            x = rk4_step(
                lambda t, s: dyn.state_derivative(s, u, params, model.forces(t)),
                k * 0.01 + i * 0.005,
                x,
                0.005,
            )
    np.testing.assert_allclose(plant.state, x, rtol=1e-12, atol=1e-14)
    assert abs(x[S.THETA2]) > 1e-3  # the gusts made it swing


# ---------------------------------------------------------------------------------------------- noise


def _noise(**changes) -> NoiseSettings:
    return NoiseSettings(**_sections()[1]["noise"]).replace(**changes)


def test_zero_noise_is_bit_identical():
    state = np.random.default_rng(11).normal(size=16)
    state[::2] = -0.0  # x + 0.0 would turn -0.0 into +0.0: zero sigma must not even add zeros
    model = MeasurementModel(_noise())
    out = model.measure(state)
    assert out.tobytes() == state.tobytes()
    assert out is not state


def test_noise_statistics_per_channel_and_reproducible():
    sigmas = dict(
        position_std_m=0.01,
        attitude_std_rad=0.002,
        pendulum_angle_std_rad=0.005,
        velocity_std_m_s=0.0,
        body_rate_std_rad_s=0.02,
        pendulum_rate_std_rad_s=0.03,
    )
    model = MeasurementModel(_noise(seed=7, **sigmas))
    state = np.arange(16, dtype=float)
    samples = np.array([model.measure(state) for _ in range(20_000)]) - state
    expected = np.array([0.01] * 3 + [0.002] * 3 + [0.005] * 2 + [0.0] * 3 + [0.02] * 3 + [0.03] * 2)
    std = samples.std(axis=0)
    np.testing.assert_array_equal(samples[:, 8:11], 0.0)  # sigma 0: untouched
    noisy = expected > 0
    np.testing.assert_allclose(std[noisy], expected[noisy], rtol=0.03)  # 20k samples: ~0.5 % standard error
    assert np.abs(samples.mean(axis=0)[noisy] / expected[noisy]).max() < 0.03
    again = MeasurementModel(_noise(seed=7, **sigmas))
    np.testing.assert_array_equal(again.measure(state), samples[0] + state)
    model.reset()
    np.testing.assert_array_equal(model.measure(state), samples[0] + state)
    with pytest.raises(InputError, match=r"shape \(16,\), got \(8,\)"):
        model.measure(np.zeros(8))


# ---------------------------------------------------------------------------------------------- params


def test_paper_sections_build():
    vehicle, sim = _sections()
    params = VehicleParams(**vehicle)
    assert params.total_mass_kg == pytest.approx(1.6)
    assert params.hover_thrust_n == pytest.approx(15.696)
    PlantSettings(**sim["plant"])
    NoiseSettings(**sim["noise"])
    WindSettings(**sim["wind"])


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("quad_mass_kg", -1.0, r"^vehicle\.quad_mass_kg must be > 0, got -1\.0$"),
        ("inertia_yy_kg_m2", 0.0, r"^vehicle\.inertia_yy_kg_m2 must be > 0, got 0\.0$"),
        ("link2_length_m", float("inf"), r"^vehicle\.link2_length_m must be finite, got inf$"),
        (
            "thrust_coefficient_n_s2",
            float("nan"),
            r"^vehicle\.thrust_coefficient_n_s2 must be finite, got nan$",
        ),
        ("mass1_kg", True, r"^vehicle\.mass1_kg must be a number, got True$"),
        (
            "drag_coefficient_n_m_s2",
            "1e-7",
            r"^vehicle\.drag_coefficient_n_m_s2 must be a number, got '1e-7'$",
        ),
        ("motor_time_constant_s", -0.01, r"^vehicle\.motor_time_constant_s must be >= 0, got -0\.01$"),
        ("max_thrust_n", 10.0, r"^cannot hover: limit 10 N < required 15\.696 N \(vehicle\.max_thrust_n\)$"),
    ],
)
def test_vehicle_validation_names_the_value(key, value, message):
    vehicle = dict(_sections()[0])
    vehicle[key] = value
    with pytest.raises(ConfigError, match=message):
        VehicleParams(**vehicle)


def test_vehicle_accepts_integer_floats():
    vehicle = dict(_sections()[0])
    vehicle["quad_mass_kg"] = 1
    params = VehicleParams(**vehicle)
    assert isinstance(params.quad_mass_kg, float) and params.quad_mass_kg == 1.0


@pytest.mark.parametrize(
    ("cls", "section", "key", "value", "message"),
    [
        (
            PlantSettings,
            "plant",
            "integrator",
            "midpoint",
            r"plant\.integrator must be one of 'rk4', 'euler', got 'midpoint'",
        ),
        (PlantSettings, "plant", "rk4_substeps", 0, r"plant\.rk4_substeps must be >= 1, got 0"),
        (PlantSettings, "plant", "rk4_substeps", 2.0, r"plant\.rk4_substeps must be an integer, got 2\.0"),
        (
            NoiseSettings,
            "noise",
            "attitude_std_rad",
            -0.1,
            r"noise\.attitude_std_rad must be >= 0, got -0\.1",
        ),
        (NoiseSettings, "noise", "seed", -3, r"noise\.seed must be >= 0, got -3"),
        (WindSettings, "wind", "enabled", 1, r"wind\.enabled must be true or false, got 1"),
        (
            WindSettings,
            "wind",
            "quad_gust_amplitude_n",
            -1.0,
            r"wind\.quad_gust_amplitude_n must be >= 0, got -1\.0",
        ),
        (
            WindSettings,
            "wind",
            "gust_max_frequency_hz",
            0.01,
            r"wind\.gust_max_frequency_hz must be >= .*, got 0\.01",
        ),
        (WindSettings, "wind", "gust_components", 0, r"wind\.gust_components must be >= 1, got 0"),
    ],
)
def test_settings_validation_names_the_value(cls, section, key, value, message):
    values = dict(_sections()[1][section])
    values[key] = value
    with pytest.raises(ConfigError, match=message):
        cls(**values)


def test_settings_have_descriptions_with_units():
    for cls in (VehicleParams, PlantSettings, WindSettings, NoiseSettings):
        for name, info in cls.model_fields.items():
            assert info.description, (cls.__name__, name)
            assert info.is_required(), (cls.__name__, name)  # the YAML is the one source of defaults


# ---------------------------------------------------------------------------------------------- core


def _core(params, noise: NoiseSettings, wind: WindSettings | None = None):
    from quadpend_sim.physics.simulation import SimulationCore

    state = np.zeros(16)
    state[S.THETA1], state[S.THETA2_RATE] = 0.4, -0.6
    return SimulationCore(params, PlantSettings(integrator="rk4", rk4_substeps=1), noise, wind, state, 0.01)


def test_current_tick_view_matches_outputs_and_outputs_are_independent_copies(params):
    """current() (the headless runner's in-place view) and outputs() report the same tick; outputs() keeps
    its values when the core advances, and the view's link forces are dyn.link_forces at its state."""
    noisy = _noise(position_std_m=0.01, pendulum_angle_std_rad=1e-3, seed=5)
    core = _core(params, noisy, _wind_settings(enabled=True))
    twin = _core(params, noisy, _wind_settings(enabled=True))
    u = np.array([params.hover_thrust_n * 1.02, 1e-3, -2e-3, 5e-4])
    for tick in range(30):
        view = core.current()
        assert view is core.current() and view.tick == tick
        record = twin.outputs()
        assert twin.outputs() is record  # one record per tick: the noise stream advances once
        np.testing.assert_array_equal(view.state, record.state)
        np.testing.assert_array_equal(view.measurement, record.measurement)
        np.testing.assert_array_equal(view.applied_inputs, record.applied_inputs)
        np.testing.assert_array_equal(view.rotor_speeds_sq, record.rotor_speeds_sq)
        np.testing.assert_array_equal(view.link1_on_quad_n, record.link_forces.link1_on_quad_n)
        assert view.saturated == record.saturated
        wind = twin.plant.wind_forces(tick * 0.01)
        expected = dyn.link_forces(view.state, view.applied_inputs, params, wind)
        np.testing.assert_allclose(record.link_forces.mass2_acceleration_m_s2,
                                   expected.mass2_acceleration_m_s2, rtol=0, atol=1e-12)
        assert record.link_forces.tension2_n == pytest.approx(expected.tension2_n, abs=1e-12)
        kept = record.state.copy(), record.measurement.copy()
        core.advance(u)
        twin.advance(u)
        np.testing.assert_array_equal(record.state, kept[0])
        np.testing.assert_array_equal(record.measurement, kept[1])
    assert np.abs(core.current().state - core.current().measurement).max() > 0  # the noise was applied


def test_bad_command_and_divergence_leave_the_core_unchanged(params):
    core = _core(params, _noise())
    core.advance(_hover(params))
    before = core.outputs()
    with pytest.raises(InputError, match=r"commanded_inputs U3 must be finite, got nan"):
        core.advance([params.hover_thrust_n, 0.0, float("nan"), 0.0])
    with pytest.raises(InputError, match=r"must have shape \(4,\), got \(3,\)"):
        core.advance([1.0, 2.0, 3.0])
    assert core.tick == 1
    np.testing.assert_array_equal(core.current().state, before.state)
    np.testing.assert_array_equal(core.current().applied_inputs, before.applied_inputs)
    assert core.plant.time_s == pytest.approx(0.01, abs=1e-15)
