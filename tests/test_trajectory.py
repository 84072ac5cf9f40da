"""Tests of quadpend_sim.reference.trajectory against analytic values, finite differences and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from quadpend_sim.errors import ConfigError, InputError
from quadpend_sim.reference.trajectory import ParabolaTrajectory, TrajectorySettings, parabola_distance
from quadpend_sim.settings.schema import TIME_LAWS

A, B = 2.0, -0.066
APEX_X = A / (2 * abs(B))


def paper_settings(**changes) -> TrajectorySettings:
    base = dict(parabola_linear_coeff=A, parabola_quadratic_coeff=B, time_law="trapezoid", start_x_m=0.0,
                end_x_m=APEX_X, motion_start_s=0.0, motion_duration_s=12.0, ramp_time_s=0.25)
    base.update(changes)
    return TrajectorySettings(**base)


def all_law_trajectories():
    # motion starting at 1 s, so the hold before the motion is exercised too
    return [ParabolaTrajectory(paper_settings(time_law=law, motion_start_s=1.0, start_x_m=0.5))
            for law in TIME_LAWS]


# ----------------------------------------------------------------------------------- settings

def test_settings_accept_ints_and_store_floats():
    s = paper_settings(start_x_m=0, motion_duration_s=12)
    assert isinstance(s.start_x_m, float) and isinstance(s.motion_duration_s, float)
    assert s.motion_duration_s == 12.0


def test_unknown_time_law_names_it_and_lists_valid_ones():
    with pytest.raises(ConfigError) as info:
        paper_settings(time_law="sinusoid")
    message = str(info.value)
    assert "time_law" in message and "'sinusoid'" in message
    for law in TIME_LAWS:
        assert law in message


@pytest.mark.parametrize("field, value", [
    ("parabola_linear_coeff", math.nan),
    ("parabola_quadratic_coeff", math.inf),
    ("start_x_m", "0.0"),
    ("end_x_m", True),
    ("motion_start_s", -1.0),
    ("motion_duration_s", 0.0),
    ("ramp_time_s", 0.0),
    ("ramp_time_s", 6.5),  # more than half the motion
])
def test_settings_reject_bad_values_naming_field_and_value(field, value):
    with pytest.raises(ConfigError) as info:
        paper_settings(**{field: value})
    assert field in str(info.value) and repr(value) in str(info.value)


def test_ramp_time_only_constrained_for_trapezoid():
    paper_settings(time_law="minimum_jerk", ramp_time_s=0.0)
    with pytest.raises(ConfigError, match="ramp_time_s"):
        paper_settings(time_law="minimum_jerk", ramp_time_s=-0.1)


def test_settings_fields_are_described():
    for name, info in TrajectorySettings.model_fields.items():
        assert info.description, name
        assert info.is_required(), name


# ---------------------------------------------------------------------------------- time laws

def test_trapezoid_matches_its_analytic_profile():
    traj = ParabolaTrajectory(paper_settings())
    cruise = APEX_X / (12.0 - 0.25)  # area of the velocity trapezoid = distance
    accel = cruise / 0.25
    pos, vel, acc = traj.sample(0.1)
    assert pos[0] == pytest.approx(0.5 * accel * 0.01, rel=1e-12)
    assert vel[0] == pytest.approx(accel * 0.1, rel=1e-12)
    assert acc[0] == pytest.approx(accel, rel=1e-12)
    pos, vel, acc = traj.sample(6.0)
    assert pos[0] == pytest.approx(cruise * (6.0 - 0.125), rel=1e-12)
    assert vel[0] == pytest.approx(cruise, rel=1e-12) and acc[0] == 0.0
    pos, vel, acc = traj.sample(11.9)
    assert pos[0] == pytest.approx(APEX_X - 0.5 * accel * 0.01, rel=1e-12)
    assert vel[0] == pytest.approx(accel * 0.1, rel=1e-9) and acc[0] == pytest.approx(-accel, rel=1e-12)
    for t in (12.0, 20.0, 32.0):  # hover at the apex until the end
        pos, vel, acc = traj.sample(t)
        np.testing.assert_allclose(pos, [APEX_X, 0.0, A * A / (4 * abs(B))], rtol=1e-12)
        np.testing.assert_array_equal(vel, 0.0)
        np.testing.assert_array_equal(acc, 0.0)
    pos, vel, acc = traj.sample(0.0)
    np.testing.assert_array_equal(pos, 0.0)
    np.testing.assert_array_equal(vel, 0.0)


def test_minimum_jerk_boundary_conditions_and_peaks():
    traj = ParabolaTrajectory(paper_settings(time_law="minimum_jerk"))
    distance, duration = APEX_X, 12.0
    for t in (0.0, duration):
        _, vel, acc = traj.sample(t)
        assert vel[0] == 0.0 and acc[0] == pytest.approx(0.0, abs=1e-15)
    assert traj.sample(duration / 2)[0][0] == pytest.approx(distance / 2, rel=1e-12)
    t = np.linspace(0.0, duration, 120001)
    _, vel, acc = traj.sample_many(t)
    assert vel[:, 0].max() == pytest.approx(1.875 * distance / duration, rel=1e-9)
    # quintic peak acceleration 10/sqrt(3) D/T^2 at tau = (3 - sqrt(3))/6
    assert acc[:, 0].max() == pytest.approx(10 / math.sqrt(3) * distance / duration ** 2, rel=1e-6)


def test_constant_speed_and_step():
    traj = ParabolaTrajectory(paper_settings(time_law="constant_speed"))
    assert traj.sample(3.0)[1][0] == pytest.approx(APEX_X / 12.0, rel=1e-12)
    assert traj.sample(3.0)[0][0] == pytest.approx(APEX_X * 3.0 / 12.0, rel=1e-12)
    assert traj.sample(12.5)[0][0] == APEX_X
    step = ParabolaTrajectory(paper_settings(time_law="step", motion_start_s=2.0))
    assert step.sample(1.99)[0][0] == 0.0
    assert step.sample(2.0)[0][0] == APEX_X
    np.testing.assert_array_equal(step.sample(5.0)[1], 0.0)


@pytest.mark.parametrize("traj", all_law_trajectories(), ids=TIME_LAWS)
def test_derivatives_match_finite_differences(traj):
    """ẋ, ẍ and the chain-rule ż, z̈ against central differences of the sampled position and velocity."""
    rng = np.random.default_rng(7)
    law = traj.settings.time_law
    knots = {"trapezoid": [1.0, 1.25, 12.75, 13.0], "constant_speed": [1.0, 13.0],
             "minimum_jerk": [1.0, 13.0], "step": [1.0]}[law]
    times = rng.uniform(0.0, 20.0, 400)
    times = times[np.min(np.abs(times[:, None] - np.array(knots)), axis=1) > 1e-3]
    h = 1e-5
    pos_p, vel_p, _ = traj.sample_many(times + h)
    pos_m, vel_m, _ = traj.sample_many(times - h)
    pos, vel, acc = traj.sample_many(times)
    np.testing.assert_allclose(vel, (pos_p - pos_m) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(acc, (vel_p - vel_m) / (2 * h), atol=1e-5)
    np.testing.assert_allclose(pos[:, 2], A * pos[:, 0] + B * pos[:, 0] ** 2, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(pos[:, 1], 0.0)


@pytest.mark.parametrize("traj", all_law_trajectories(), ids=TIME_LAWS)
def test_times_far_outside_the_motion_sample_its_ends_without_numpy_warnings(traj):
    """The vectorised law evaluates every branch at every time; 1e300 s must not print overflow warnings
    (trajectory_node's service answered such a request with them on stderr)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        many = traj.sample_many(np.array([-1e300, 1e300]))
    for i, t in enumerate((-1e3, 1e3)):
        for k in range(3):
            np.testing.assert_allclose(many[k][i], traj.sample(t)[k], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("traj", all_law_trajectories(), ids=TIME_LAWS)
def test_scalar_and_vectorised_sampling_agree(traj):
    rng = np.random.default_rng(3)
    # include the knots exactly: the branch conventions must agree there too
    times = np.concatenate([rng.uniform(-1.0, 20.0, 200), [0.0, 1.0, 1.25, 7.0, 12.75, 13.0, 13.5]])
    many = traj.sample_many(times)
    for i, t in enumerate(times):
        one = traj.sample(float(t))
        for k in range(3):
            np.testing.assert_allclose(one[k], many[k][i], rtol=1e-12, atol=1e-12,
                                       err_msg=f"t={t}, component {k}")


@pytest.mark.parametrize("traj", all_law_trajectories(), ids=TIME_LAWS)
def test_scalar_and_vectorised_sampling_agree_bit_for_bit(traj):
    """The headless runner samples vectorised and trajectory_node per tick: the same floats, to the bit,
    on the paper's preview grid (t_k + i dt_mpc), at the knots and at random times."""
    rng = np.random.default_rng(5)
    grid = (np.arange(1601) * 0.01)[:, None] + np.arange(11) * 0.1
    times = np.concatenate([grid.ravel(), rng.uniform(-2.0, 25.0, 3000),
                            [0.0, 1.0, 1.25, 12.75, 13.0, np.nextafter(13.0, 0.0), np.nextafter(1.0, 2.0)]])
    many = traj.sample_many(times)
    mismatched = [(t, k) for i, t in enumerate(times.tolist()) for k, one in enumerate(traj.sample(t))
                  if one.tobytes() != many[k][i].tobytes()]
    assert not mismatched, f"{len(mismatched)} samples differ, first (t, component): {mismatched[0]}"


def test_velocity_integrates_to_position():
    traj = ParabolaTrajectory(paper_settings())
    t = np.linspace(0.0, 14.0, 140001)
    pos, vel, _ = traj.sample_many(t)
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (vel[1:, 0] + vel[:-1, 0]) * np.diff(t))])
    np.testing.assert_allclose(integral, pos[:, 0], atol=1e-6)


def test_sampling_rejects_non_finite_times():
    traj = ParabolaTrajectory(paper_settings())
    with pytest.raises(InputError):
        traj.sample(math.nan)
    with pytest.raises(InputError):
        traj.sample_many([0.0, math.inf])


# ------------------------------------------------------------------------------------ horizon

@pytest.mark.parametrize("steps", [10, 60])
def test_planar_reference_rows_of_the_preview(steps):
    from quadpend_sim.reference.preview import planar_rows, preview_samples

    traj = ParabolaTrajectory(paper_settings())
    t0, dt = 11.43, 0.1
    horizon = planar_rows(preview_samples(traj, t0, dt, steps))
    assert horizon.shape == (steps + 1, 8)
    for i in range(steps + 1):
        pos, vel, _ = traj.sample(t0 + i * dt)
        expected = [pos[0], pos[2], 0.0, 0.0, vel[0], vel[2], 0.0, 0.0]
        np.testing.assert_allclose(horizon[i], expected, rtol=1e-12, atol=1e-12, err_msg=f"row {i}")
    out = np.zeros((steps + 1, 8))  # the per-tick buffer: its pendulum columns stay zero
    assert planar_rows(preview_samples(traj, t0, dt, steps), out) is out
    np.testing.assert_array_equal(out, horizon)


@pytest.mark.parametrize("law", TIME_LAWS)
def test_the_run_preview_is_the_per_tick_preview_of_every_tick(law):
    """run_preview (the headless runner's references of a whole run at once) against preview_samples
    (trajectory_node's per tick) with t_s = tick * tick_s: equal bit for bit, rows and accelerations."""
    from quadpend_sim.reference.preview import planar_rows, preview_samples, run_preview

    traj = ParabolaTrajectory(paper_settings(time_law=law, motion_start_s=0.5))
    tick_s, final, dt, steps, every = 0.01, 1400, 0.1, 10, 10
    preview = run_preview(traj, tick_s, final, dt, steps, every)
    assert preview.horizon.shape == (final // every + 1, steps + 1, 8)
    for tick in range(final + 1):
        samples = preview_samples(traj, tick * tick_s, dt, steps)
        position, _, acceleration = traj.sample(tick * tick_s)
        np.testing.assert_array_equal(preview.position[tick], position)
        np.testing.assert_array_equal(preview.acceleration_xz[tick], acceleration[::2])
        np.testing.assert_array_equal(preview.row0[tick], planar_rows(samples[:1])[0])
        if tick % every == 0:
            np.testing.assert_array_equal(preview.horizon[tick // every], planar_rows(samples))


def test_the_reference_horizon_message_gives_the_same_rows_as_the_headless_preview():
    pytest.importorskip("quadpend_msgs")
    from quadpend_sim.reference.preview import planar_rows, preview_samples
    from quadpend_sim.ros import adapters as ra
    from quadpend_sim.ros import wire

    traj = ParabolaTrajectory(paper_settings())
    samples = preview_samples(traj, 3.0, 0.1, 10)
    data = wire.encode_horizon(300, 3_000_000_000, 0.1, wire.points_array(samples), ra.WORLD_FRAME)
    tick, dt_s, points = wire.read_spaced_horizon(data)
    assert tick == 300 and dt_s == 0.1
    rows, accel = ra.horizon_to_planar(points)
    np.testing.assert_array_equal(rows, planar_rows(samples))
    np.testing.assert_array_equal(accel, [samples[0][3][0], samples[0][3][2]])


def test_a_horizon_fitted_to_another_loop_s_preview_is_sliced_or_resampled_in_time():
    """fit_horizon: a loop previewing N steps of dt gets the first N + 1 points of a horizon with that spacing,
    unchanged; one with fewer points or another spacing is interpolated at t_0 + j dt, the last point held."""
    pytest.importorskip("quadpend_msgs")
    from quadpend_sim.reference.preview import fit_horizon, preview_samples
    from quadpend_sim.ros import wire

    traj = ParabolaTrajectory(paper_settings())
    ten = wire.points_array(preview_samples(traj, 3.0, 0.1, 10))
    twenty = wire.points_array(preview_samples(traj, 3.0, 0.1, 20))

    same, changed = fit_horizon(twenty, 0.1, 10, 0.1)
    assert not changed
    np.testing.assert_array_equal(same, ten)  # a longer horizon of the same spacing: its first 11 points
    assert fit_horizon(ten, 0.1, 10, 0.1)[1] is False

    longer, changed = fit_horizon(ten, 0.1, 20, 0.1)  # the loop previews 20 steps, the horizon has 10
    assert changed and longer.shape == (21, wire.POINT_FLOATS)
    np.testing.assert_allclose(longer[:11], ten, rtol=0, atol=1e-12)
    np.testing.assert_allclose(longer[:, 0], 3.0 + 0.1 * np.arange(21), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(longer[11:, 1:], np.repeat(ten[-1:, 1:], 10, axis=0))  # the last one held

    fine = wire.points_array(preview_samples(traj, 3.0, 0.05, 20))  # the same 1 s at half the spacing
    coarse, changed = fit_horizon(fine, 0.05, 10, 0.1)
    assert changed
    np.testing.assert_allclose(coarse, ten, rtol=0, atol=1e-9)  # every other point, up to rounding of t
    between, _ = fit_horizon(ten, 0.1, 20, 0.05)  # and the midpoints interpolated
    np.testing.assert_allclose(between[1::2][:10, 1:], (ten[:-1, 1:] + ten[1:, 1:]) / 2, rtol=0, atol=1e-12)

    empty = np.empty((0, wire.POINT_FLOATS))
    assert fit_horizon(empty, 0.1, 10, 0.1)[0].shape == (0, wire.POINT_FLOATS)
    with pytest.raises(InputError, match="increasing time"):  # np.interp would answer anything
        fit_horizon(ten[::-1].copy(), 0.1, 20, 0.1)
    with pytest.raises(InputError, match="dt_s nan"):
        fit_horizon(ten, math.nan, 10, 0.1)


# -------------------------------------------------------------------------------- path geometry

def test_planned_path():
    traj = ParabolaTrajectory(paper_settings())
    path = traj.planned_path(101)
    assert path.shape == (101, 3)
    np.testing.assert_allclose(path[0], [0.0, 0.0, 0.0], atol=0)
    np.testing.assert_allclose(path[-1], [APEX_X, 0.0, A * A / (4 * abs(B))], rtol=1e-12)
    np.testing.assert_allclose(path[:, 2], A * path[:, 0] + B * path[:, 0] ** 2, rtol=1e-12)
    assert np.all(np.diff(path[:, 0]) > 0)
    assert traj.apex_x_m == pytest.approx(APEX_X, rel=1e-15)
    assert traj.x_range_m == (0.0, APEX_X)
    with pytest.raises(InputError):
        traj.planned_path(1)


def brute_force_distance(x: float, z: float, a: float, b: float) -> float:
    """Dense grid over the only interval that can hold the foot point, then a bounded 1-D refinement."""
    def dist(u):
        return math.hypot(u - x, a * u + b * u * u - z)
    bound = dist(x) + 1e-9  # the foot point is no farther from x than the curve point straight above/below
    grid = np.linspace(x - bound, x + bound, 40001)
    values = np.hypot(grid - x, a * grid + b * grid ** 2 - z)
    i = int(np.argmin(values))
    step = grid[1] - grid[0]
    result = minimize_scalar(dist, bounds=(grid[i] - step, grid[i] + step), method="bounded",
                             options={"xatol": 1e-13})
    return min(float(result.fun), float(values[i]))


@pytest.mark.parametrize("a, b", [(A, B), (0.5, 0.8), (-1.0, 2.0), (2.0, -1e-6), (0.0, -3.0)])
def test_distance_matches_brute_force(a, b):
    rng = np.random.default_rng(11)
    scale = min(20.0, 5.0 / abs(b))
    x = rng.uniform(-scale, scale, 150) - a / (2 * b)
    z = rng.uniform(-scale, scale, 150) - a * a / (4 * b)
    got = parabola_distance(x, z, a, b)
    expected = np.array([brute_force_distance(xi, zi, a, b) for xi, zi in zip(x, z, strict=True)])
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)


def test_distance_in_the_three_root_region_and_on_the_axis():
    # below the apex of z = 2x - 0.066x^2, deeper than the radius of curvature 1/(2|b|): two symmetric feet
    apex_z = A * A / (4 * abs(B))
    for depth in (1.0, 7.5757, 7.6, 20.0, 200.0):
        expected = brute_force_distance(APEX_X, apex_z - depth, A, B)
        got = float(parabola_distance(APEX_X, apex_z - depth, A, B))
        assert got == pytest.approx(expected, rel=1e-9, abs=1e-9), depth
    assert float(parabola_distance(APEX_X, apex_z - 1.0, A, B)) == pytest.approx(1.0, rel=1e-12)


def test_distance_of_points_on_and_normal_to_the_path():
    traj = ParabolaTrajectory(paper_settings())
    u = np.linspace(-5.0, 30.0, 71)
    on = traj.distance_to_path_many(u, A * u + B * u * u)
    np.testing.assert_allclose(on, 0.0, atol=1e-12)
    # offset along the unit normal by less than the radius of curvature (>= 1/(2|b|) = 7.58 m): exact distance
    slope = A + 2 * B * u
    normal = np.stack([-slope, np.ones_like(u)]) / np.hypot(1.0, slope)
    for offset in (-0.3, 0.05, 2.0):
        px = u + offset * normal[0]
        pz = A * u + B * u * u + offset * normal[1]
        np.testing.assert_allclose(traj.distance_to_path_many(px, pz), abs(offset), rtol=1e-12)


def test_distance_scalar_vectorised_line_and_tiny_curvature():
    traj = ParabolaTrajectory(paper_settings())
    d = traj.distance_to_path(3.0, 1.0)
    assert isinstance(d, float)
    assert d == pytest.approx(float(traj.distance_to_path_many(np.array([3.0]), np.array([1.0]))[0]), rel=0)
    assert traj.distance_to_path_many(np.zeros((2, 3)), 1.0).shape == (2, 3)
    # b = 0 is the line z = a x; a vanishing b tends to it
    line_distance = abs(1.0 - 2.0 * 3.0) / math.sqrt(5.0)
    assert float(parabola_distance(3.0, 1.0, 2.0, 0.0)) == pytest.approx(line_distance, rel=1e-15)
    assert float(parabola_distance(3.0, 1.0, 2.0, 1e-35)) == pytest.approx(line_distance, rel=1e-12)
    assert float(parabola_distance(3.0, 1.0, 2.0, 1e-9)) == pytest.approx(
        brute_force_distance(3.0, 1.0, 2.0, 1e-9), rel=1e-9)


def test_equation_text_follows_the_coefficients():
    from quadpend_sim.settings import config
    from quadpend_sim.settings.schema import TrajectoryNodeParameters

    base = TrajectoryNodeParameters.from_params(config.node_parameters(config.load_config(), "trajectory_node"))
    cases = {(2.0, -0.066): "z = 2x − 0.066x²", (1.0, 0.5): "z = x + 0.5x²", (-3.0, 0.0): "z = −3x",
             (0.0, -0.1): "z = −0.1x²", (0.0, 0.0): "z = 0"}
    for (a, b), text in cases.items():
        settings = base.replace(parabola_linear_coeff=a, parabola_quadratic_coeff=b, end_x_m=1.0)
        assert ParabolaTrajectory(settings).equation == text
