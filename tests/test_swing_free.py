"""The swing-free outer loop, the y hold of every outer loop, both readings of Eq. 23 and the registry."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from quadpend_control.controllers import registry
from quadpend_control.runner import headless
from quadpend_sim.errors import ConfigError
from quadpend_sim.settings import config

APEX_X = 2.0 / 0.132


@pytest.fixture(scope="module")
def runs():
    """One headless paper run per registered built-in outer loop."""
    out = {}
    for outer in ("pd", "mpc", "swingfree"):
        stack = headless.build_stack(config.load_config(), outer)
        log = headless.run(stack)
        out[outer] = (stack, log, headless.metrics(log, stack.trajectory))
    return out


def test_plan_is_rest_to_rest_on_the_path_with_the_smooth_bang_bang_peak():
    stack = headless.build_stack(config.load_config(), "swingfree")
    plan = stack.outer.plan
    t = np.round(np.arange(-100, 2001) * 0.01, 10)
    samples = np.array([plan.sample(ti)[0] for ti in t])
    law = np.array([plan.time_law(ti) for ti in t])
    np.testing.assert_allclose(samples[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(samples[-1], [APEX_X, APEX_X, 0, 0, 0, 0, 0, 0], atol=1e-9)
    # the quadrotor's reference lies on the parabola to within millimetres (m2 flies it 1 m lower)
    assert np.max(stack.trajectory.distance_to_segment_many(samples[:, 0], samples[:, 1])) < 0.01
    assert np.all(law[:, 1] >= -1e-12)  # m2 never moves backwards
    # peak acceleration between the constant-acceleration bound 4 D / T² and minimum jerk's 5.77 D / T²
    duration = stack.outer.settings.motion_duration_s
    assert 4 * APEX_X / duration**2 < np.max(np.abs(law[:, 2])) < 5.77 * APEX_X / duration**2
    # the time law's derivatives agree with each other (the piecewise polynomial is self-consistent)
    velocity = np.concatenate([[0.0], np.cumsum(0.5 * (law[1:, 2] + law[:-1, 2]) * np.diff(t))])
    np.testing.assert_allclose(velocity, law[:, 1], atol=1e-5)
    # the reference rates are the derivatives of the reference (flatness, not a quasi-static guess)
    for angle, rate in ((0, 4), (1, 5), (2, 6), (3, 7)):
        np.testing.assert_allclose(np.gradient(samples[:, angle], t), samples[:, rate], atol=2e-3)
    # link 2 is exactly along m2's apparent gravity: tan θ2 = -ẍ2 / (g + z̈2) (m2's z̈ from its position)
    p2x = samples[:, 0] + 0.5 * np.sin(samples[:, 2]) + 0.5 * np.sin(samples[:, 3])
    p2z = samples[:, 1] - 0.5 * np.cos(samples[:, 2]) - 0.5 * np.cos(samples[:, 3])
    ax, az = np.gradient(np.gradient(p2x, t), t), np.gradient(np.gradient(p2z, t), t)
    np.testing.assert_allclose(samples[5:-5, 3], np.arctan2(-ax, 9.81 + az)[5:-5], atol=2e-4)


def test_swing_free_meets_the_paper_task_targets(runs):
    stack, log, m = runs["swingfree"]
    assert m.max_abs_theta2_rad <= 0.045  # the stretch target (the target is 0.06)
    assert m.path_rmse_m <= 0.05 and m.max_path_error_m < 0.05  # stays on the path
    assert m.arrival_time_s is not None and m.arrival_time_s <= 13.0  # and still there at the end
    assert np.max(log.command[:, 0]) <= 20.0 and not log.saturated.any()
    assert np.max(np.abs(log.setpoint[:, 2])) <= stack.outer.settings.max_tilt_rad
    assert np.max(np.abs(log.state[:, 4])) < 0.1  # tilt stays far from the limits
    assert log.mpc_failures == 0


def test_swing_free_swings_less_than_pd_pd_at_better_path_accuracy(runs):
    pd, sf = runs["pd"][2], runs["swingfree"][2]
    assert sf.path_rmse_m <= pd.path_rmse_m
    assert sf.max_abs_theta2_rad < pd.max_abs_theta2_rad / 10


@pytest.mark.parametrize("outer", ["pd", "mpc", "swingfree"])
def test_y_is_held_under_every_outer_loop(runs, outer):
    assert np.max(np.abs(runs[outer][1].state[:, 1])) <= 0.01


def test_without_the_lateral_hold_the_mpc_lets_y_drift():
    layers = config.load_config((), ["mpc_node.lateral.kp=0.0", "mpc_node.lateral.kd=0.0"])
    log = headless.run(headless.build_stack(layers, "mpc"))
    assert np.max(np.abs(log.state[:, 1])) > 0.05


def test_thrust_mass_readings_of_eq_23():
    from quadpend_control.controllers.pd_position import PositionPD
    from quadpend_control.settings import PdPositionNodeParameters

    layers = config.load_config()
    params = config.node_parameters(layers, "pd_position_node")
    base = PdPositionNodeParameters.from_params(params)
    vehicle = base.vehicle
    measurement = np.zeros(16)
    reference = np.array([1.0, 0.0, 0, 0, 0, 0, 0, 0])
    pitches = {}
    for reading in ("total", "quadrotor"):
        settings = base.replace(thrust_mass=reading)
        setpoint = PositionPD(settings, vehicle, 0.01).step(measurement, reference, np.zeros(2))
        pitches[reading] = setpoint.pitch_rad
        u_x = settings.kp1 * 1.0
        mass = vehicle.total_mass_kg if reading == "total" else vehicle.quad_mass_kg
        assert setpoint.pitch_rad == pytest.approx(math.asin(u_x * mass / setpoint.thrust_n), rel=1e-12)
    assert pitches["total"] > pitches["quadrotor"] > 0
    with pytest.raises(ConfigError, match="thrust_mass must be one of 'total', 'quadrotor', got 'm'"):
        PdPositionNodeParameters.from_params({**params, "thrust_mass": "m"})
    # both readings fly the paper run; the literal one pitches less for the same error
    literal = headless.metrics(*_run(["pd_position_node.thrust_mass=quadrotor"]))
    assert literal.max_abs_theta2_rad != pytest.approx(0.5913, abs=1e-3)


def _run(overrides):
    stack = headless.build_stack(config.load_config((), overrides), "pd")
    return headless.run(stack), stack.trajectory


def test_registry_lists_the_built_in_loops_and_rejects_unknown_names():
    specs = registry.outer_loops()
    assert {"mpc", "pd", "swingfree"} <= set(specs)
    assert specs["swingfree"].section == "swingfree_node" and specs["swingfree"].node_argv == ["swingfree"]
    with pytest.raises(ConfigError, match=r"outer must be one of .*got 'nope'"):
        headless.build_stack(config.load_config(), "nope")


class _Distribution:
    def __init__(self, name: str) -> None:
        self.name = name


class _Entry:
    """An entry point of group quadpend.outer_loops, as importlib.metadata gives it."""

    def __init__(self, name: str, value: str, distribution: str, load) -> None:
        self.name, self.value, self.dist, self._load = name, value, _Distribution(distribution), load

    def load(self):
        return self._load()


@pytest.fixture
def installed_loops(monkeypatch):
    """Replace the installed entry points with the built-in loops plus the given ones (the registry re-read)."""
    from importlib import metadata

    original = metadata.entry_points
    real = list(original(group=registry.ENTRY_POINT_GROUP))

    def install(*extra: _Entry) -> None:
        def entry_points(**selection):  # other groups (pydantic's plug-ins) as installed
            return [*real, *extra] if selection == {"group": registry.ENTRY_POINT_GROUP} else original(**selection)

        monkeypatch.setattr(metadata, "entry_points", entry_points)
        registry._registered_loops.cache_clear()

    yield install
    registry._registered_loops.cache_clear()


def test_a_plug_in_whose_settings_model_cannot_be_built_names_itself_when_it_is_asked_for(installed_loops):
    """Settings models build on first use; a plug-in's is built when the registry reads the loops, so a model that
    pydantic cannot build is a ConfigError naming the plug-in, as a plug-in that fails to import is."""
    from pydantic import field_validator

    from quadpend_sim.settings.schema import SharedParameters

    class BrokenParameters(SharedParameters):
        gain: float = 1.0

        @field_validator("gian")  # a misspelt field: pydantic refuses the model when it builds it
        @classmethod
        def _positive(cls, value):
            return value

    spec = registry.OuterLoopSpec(name="broken", section="broken_node", model=BrokenParameters, build=lambda s: None)
    installed_loops(_Entry("broken", "quadpend_broken:spec", "quadpend-broken-plugin", lambda: spec))
    with pytest.raises(ConfigError, match=r"outer loop plug-in 'broken' \(quadpend_broken:spec\) failed to load: "
                                          r"PydanticUserError: Decorators defined with incorrect fields") as error:
        registry.get("broken")
    assert "\n" not in str(error.value)


def _import_error():
    raise ModuleNotFoundError("No module named 'myouter.nonexistent'")


@pytest.mark.parametrize("entry, reason", [
    (_Entry("gone", "myouter.nonexistent:spec", "myouter", _import_error),
     "outer loop plug-in 'gone' (myouter.nonexistent:spec) failed to load: ModuleNotFoundError: No module named "
     "'myouter.nonexistent'"),
    (_Entry("number", "myouter.mine:three", "myouter", lambda: 3),
     "outer loop plug-in 'number' (myouter.mine:three) is not an OuterLoopSpec, got int"),
])
def test_a_broken_plug_in_fails_only_the_runs_that_ask_for_it(installed_loops, entry, reason):
    """The built-in loops fly beside a plug-in that does not load; --outer of that plug-in (headless, a sweep
    spec) is one line with the reason, and the lists of loops (--help, the sweep default) leave it out."""
    from quadpend_control.experiments import spec as specs

    installed_loops(entry)
    assert {"mpc", "pd", "swingfree"} <= set(registry.outer_loops()) and entry.name not in registry.outer_loops()
    assert headless.build_stack(config.load_config((), ["duration_s=0.5"]), "pd").outer is not None
    with pytest.raises(ConfigError) as error:
        headless.build_stack(config.load_config(), entry.name)
    assert str(error.value) == reason
    assert specs.SweepSpec.model_validate({"name": "s", "outer": ["pd", "mpc"]}).outer == ["pd", "mpc"]
    with pytest.raises(ValueError, match=re.escape(reason)):
        specs.SweepSpec.model_validate({"name": "s", "outer": ["pd", entry.name]})


def test_a_plug_in_that_takes_a_built_in_loop_s_name_is_refused_not_flown_instead(installed_loops):
    """Two packages that declare one name: that name is refused, naming both, instead of flying whichever
    entry point came first; the other names fly."""
    impostor = dataclasses.replace(registry.pd_spec(), description="someone else's pd")
    installed_loops(_Entry("pd", "myouter.mine:spec_pd", "myouter", lambda: impostor))
    with pytest.raises(ConfigError) as error:
        registry.get("pd")
    assert str(error.value) == (
        "outer loop 'pd' is declared by more than one installed package: quadpend-control "
        "(quadpend_control.controllers.registry:pd_spec), myouter (myouter.mine:spec_pd); remove or rename all but "
        "one")
    assert "pd" not in registry.outer_loops() and registry.get("mpc").section == "mpc_node"


class _Loop:
    """An outer loop whose step misbehaves at tick 5: it raises, or returns something else than a setpoint."""

    def __init__(self, returns) -> None:
        self.returns = returns

    def reset(self) -> None:
        pass

    def step(self, tick, measurement, reference_horizon, reference_accel_m_s2):
        from quadpend_control.controllers.setpoint import AttitudeSetpoint

        if tick < 5:
            return AttitudeSetpoint(9.81 * 1.5, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0)
        return self.returns()


def _boom():
    raise RuntimeError("boom")


@pytest.mark.parametrize("build, message", [
    (lambda settings: _boom(), "outer loop 'odd' could not be built: RuntimeError: boom"),
    (lambda settings: _Loop(_boom), "outer loop 'odd' raised in its step at tick 5: RuntimeError: boom"),
    (lambda settings: _Loop(lambda: np.array([1.0, 2.0])),
     "outer loop 'odd' returned ndarray array([1., 2.]) from its step at tick 5; a step returns a "
     "quadpend_control.controllers.setpoint.AttitudeSetpoint"),
])
def test_a_plug_in_that_fails_in_its_build_or_step_is_one_line_naming_it(installed_loops, build, message):
    """headless (and so a sweep's row, and quadpend run before any node starts for a build) names the loop,
    the tick and what it raised or returned."""
    from quadpend_sim.errors import OuterLoopError

    odd = dataclasses.replace(registry.pd_spec(), name="odd", build=build)
    installed_loops(_Entry("odd", "myouter.mine:odd", "myouter", lambda: odd))
    with pytest.raises(OuterLoopError) as error:
        headless.run(headless.build_stack(config.load_config((), ["duration_s=0.5"]), "odd"))
    assert str(error.value) == message


def _max_theta2(outer, overlays=(), overrides=()):
    log = headless.run(headless.build_stack(config.load_config(list(overlays), list(overrides)), outer))
    return float(np.max(np.abs(log.state[:, 7])))


def test_kalman_estimate_costs_under_2_percent_and_keeps_the_paper_reduction(runs):
    kalman = runs["mpc"][2].max_abs_theta2_rad
    true_state = _max_theta2("mpc", overrides=["mpc_node.estimator=perfect"])
    assert abs(kalman - true_state) <= 0.02 * true_state
    assert runs["pd"][2].max_abs_theta2_rad / kalman >= 2.5


def _noisy_mpc_run(overrides=()):
    """MPC-PD under config/noisy_sensors.yaml (seed 0): metrics and the RMS error of the estimate it solved from."""
    from quadpend_control.settings import PLANAR_INDICES

    noisy = config.default_config_path().parent / "noisy_sensors.yaml"
    stack = headless.build_stack(config.load_config([noisy], list(overrides)), "mpc")
    loop, sim, errors = stack.outer, stack.sim, []
    step = loop.step

    def recording_step(tick, measurement, rows, accel):
        setpoint = step(tick, measurement, rows, accel)
        if tick % loop.steps_per_solve == 0:
            errors.append(loop.estimate - sim.current().state[list(PLANAR_INDICES)])
        return setpoint

    loop.step = recording_step
    log = headless.run(stack)
    return headless.metrics(log, stack.trajectory), np.sqrt(np.mean(np.square(errors), axis=0))


def test_kalman_beats_the_raw_noisy_measurement():
    """1 cm / 0.5° sensors: the filter halves the residual swing and arrives sooner; the peak swing and the
    path RMSE are at the true-state bound for both (docs/results.md, docs/noisy_estimators.md)."""
    kalman, kalman_error = _noisy_mpc_run()
    raw, raw_error = _noisy_mpc_run(["mpc_node.estimator=perfect"])
    # the estimate the MPC solves from: x, ẋ and θ̇2 at most 0.4 of the raw measurement's error (about 0.27)
    for channel in (0, 4, 7):
        assert kalman_error[channel] < 0.4 * raw_error[channel], (channel, kalman_error, raw_error)
    assert kalman.final_max_abs_theta2_rad < 0.5 * raw.final_max_abs_theta2_rad  # swing left at the apex
    assert kalman.arrival_time_s is not None and raw.arrival_time_s is not None
    assert kalman.arrival_time_s < raw.arrival_time_s - 1.0
    assert kalman.final_position_error_m < raw.final_position_error_m
    # not worse where neither can gain: peak swing and path RMSE within 2 % of the raw run or better
    assert kalman.max_abs_theta2_rad <= 1.02 * raw.max_abs_theta2_rad
    assert kalman.path_rmse_m <= 1.02 * raw.path_rmse_m
    # with 0.5° on the attitude the rate-sensor derivative keeps the run on the path; the paper's difference
    # of consecutive errors (Eq. 12) turns the same noise into torque noise that throws it off
    assert kalman.path_rmse_m < 0.1
    paper_derivative, _ = _noisy_mpc_run(["pd_attitude_node.derivative_source=error_difference",
                                          "pd_attitude_node.derivative_filter_time_constant_s=0.0"])
    assert paper_derivative.path_rmse_m > 1.0


def test_integral_action_removes_the_wind_offset_at_the_apex():
    def fly(overrides):
        stack = headless.build_stack(config.load_config((), ["sim_node.wind.enabled=true", *overrides]), "swingfree")
        log = headless.run(stack)
        hover = log.time_s >= 20.0
        return headless.metrics(log, stack.trajectory), float(np.mean(log.state[hover, 0]) - APEX_X)

    integral, offset = fly([])
    assert abs(offset) < 0.005  # the mean hover position is the apex
    assert integral.arrival_time_s is not None and integral.arrival_time_s <= 13.0
    assert integral.path_rmse_m < 0.03 and integral.max_abs_theta2_rad < 0.09
    proportional, offset = fly(["swingfree_node.integral_gains_1_s3=[0.0,0.0]"])
    assert offset > 0.03  # downwind of the apex for good, 6x the bound with the integral
    assert proportional.arrival_time_s is None


@pytest.mark.ros
@pytest.mark.slow
def test_a_recorded_swing_free_run_analyses_like_headless(ros_env, tmp_path):
    """The third outer node is recorded (mpc/diagnostics included) and analysed like the paper's two."""
    import subprocess

    from quadpend_sim.bag.analysis import analyze

    bag = tmp_path / "bag"
    result = subprocess.run(["quadpend", "run", "--outer", "swingfree", "--set", "duration_s=4.0", "--record",
                             str(bag), "--logs", str(tmp_path / "logs")],
                            env=ros_env, capture_output=True, text=True, timeout=170)
    assert result.returncode == 0, result.stderr + result.stdout
    summary = analyze([bag], tmp_path / "report", labels=["SF"], animation=False)
    stack = headless.build_stack(config.load_config((), ["duration_s=4.0"]), "swingfree")
    expected = headless.metrics(headless.run(stack), stack.trajectory)
    data = json.loads((tmp_path / "report" / "metrics.json").read_text())["runs"]["SF"]
    assert data["controller"] == "swing-free"
    for key in ("max_abs_theta2_rad", "path_rmse_m", "tracking_rmse_m", "max_thrust_n"):
        assert data["metrics"][key] == pytest.approx(getattr(expected, key), abs=1e-9), key
    assert data["metrics"]["mpc_solve_time_mean_s"] is not None  # the solves were recorded
    assert summary["figures"]
