"""Kalman filter (paper Eqs. 21-22) and perfect estimator of the MPC outer loop."""

import math

import numpy as np
import pytest
from conftest import paper_section

from quadpend_control.controllers.estimator import PLANAR_INDICES, KalmanSettings, PerfectEstimator, PlanarKalmanFilter
from quadpend_control.controllers.linearize import discretize_zoh, linearize_hover
from quadpend_control.settings import MpcNodeParameters
from quadpend_sim.errors import ConfigError, InputError
from quadpend_sim.physics.dynamics import StateIndex
from quadpend_sim.settings.config import load_config, node_parameters
from quadpend_sim.settings.schema import VehicleParams

DT_MPC_S = 0.1


@pytest.fixture(scope="module")
def model() -> tuple[np.ndarray, np.ndarray]:
    params = VehicleParams(**paper_section("/**")["vehicle"])
    a, b = linearize_hover(params)
    return discretize_zoh(a, b, DT_MPC_S)


_PAPER_KALMAN = MpcNodeParameters.from_params(node_parameters(load_config(), "mpc_node")).kalman


def _kalman_settings(**changes) -> KalmanSettings:
    """config/paper.yaml's Kalman settings (mpc_node's model) with ``changes``, validated."""
    return _PAPER_KALMAN.replace(**changes)


def test_planar_indices_follow_the_architecture_layout():
    assert PLANAR_INDICES == (
        StateIndex.X,
        StateIndex.Z,
        StateIndex.THETA1,
        StateIndex.THETA2,
        StateIndex.VX,
        StateIndex.VZ,
        StateIndex.THETA1_RATE,
        StateIndex.THETA2_RATE,
    )
    assert PLANAR_INDICES == (0, 2, 6, 7, 8, 10, 14, 15)


def _simulate(model, settings: KalmanSettings, steps: int, seed: int):
    """Linear model driven by the filter's own noise model; unmeasured measurement channels are junk."""
    a_d, b_d = model
    rng = np.random.default_rng(seed)
    q_std = np.array(settings.process_noise_std)
    r_std = np.array(settings.measurement_noise_std)
    measured = list(settings.measured_indices)
    x = rng.standard_normal(8) * np.array(settings.initial_std)
    truth, measurements, inputs = [], [], []
    u_prev = np.zeros(3)
    for _ in range(steps):
        m = rng.uniform(-1e3, 1e3, 16)  # must never be read
        m[measured] = x[[PLANAR_INDICES.index(i) for i in measured]] + r_std * rng.standard_normal(
            len(measured)
        )
        truth.append(x.copy())
        measurements.append(m)
        inputs.append(u_prev.copy())  # the input applied during the step that led to this measurement
        u_prev = np.array([0.5, 0.0, 0.02]) * rng.standard_normal(3)
        x = a_d @ x + b_d @ u_prev + q_std * rng.standard_normal(8)
    return np.array(truth), np.array(measurements), np.array(inputs)


def test_kalman_filter_converges_and_is_consistent_on_the_linear_model(model):
    # a noisy sensor (1 cm / 10 mrad) well above the process noise, so filtering must beat the raw sensor
    settings = _kalman_settings(initial_std=[1.0] * 8, measured_indices=[0, 2, 6, 7],
                                measurement_noise_std=[0.01] * 4,
                                process_noise_std=[0.001, 0.001, 0.001, 0.001, 0.02, 0.02, 0.05, 0.05])
    kf = PlanarKalmanFilter(*model, settings)
    steps = 600
    truth, measurements, inputs = _simulate(model, settings, steps, seed=3)
    errors, nees, nis, innovations, traces = [], [], [], [], []
    for k in range(steps):
        estimate = kf.step(measurements[k], inputs[k])
        p = kf.covariance
        e = estimate - truth[k]
        errors.append(e)
        nees.append(e @ np.linalg.solve(p, e))
        nis.append(kf.nis)
        innovations.append(kf.innovation)
        traces.append(np.trace(p))
    errors = np.array(errors)[100:]
    nees = np.array(nees)[100:]
    nis = np.array(nis)[100:]
    innovations = np.array(innovations)[100:]
    # the covariance shrinks from its initial value and the actual errors agree with it:
    # mean NEES ≈ 8 (χ² with 8 dof), mean NIS ≈ 4 (4 measured channels); the bands allow for correlation
    assert traces[-1] < 0.01 * traces[0], (traces[0], traces[-1])
    assert 6.0 < nees.mean() < 10.0, nees.mean()
    assert 3.3 < nis.mean() < 4.7, nis.mean()
    # filtering: measured positions better than the raw 0.01 m / rad measurements, velocities recovered
    rmse = np.sqrt(np.mean(errors**2, axis=0))
    assert np.all(rmse[:4] < 0.8 * np.array(settings.measurement_noise_std)), rmse
    np.testing.assert_allclose(rmse, np.sqrt(np.diag(kf.covariance)), rtol=0.3)
    # innovation whiteness: lag-1 autocorrelation of each channel within 3/sqrt(n)
    n = len(innovations)
    for channel in innovations.T:
        c = channel - channel.mean()
        rho1 = (c[1:] @ c[:-1]) / (c @ c)
        assert abs(rho1) < 3.0 / math.sqrt(n), rho1


@pytest.mark.parametrize("input_noise_std", [[0.0, 0.0, 0.0], [0.3, 0.01, 0.02]])
def test_kalman_filter_equals_an_independent_implementation_of_eqs_21_22(model, input_noise_std):
    settings = _kalman_settings(
        measured_indices=[0, 2, 6, 7, 8], measurement_noise_std=[0.01, 0.02, 0.005, 0.005, 0.05],
        input_noise_std=input_noise_std,
    )
    kf = PlanarKalmanFilter(*model, settings)
    _, measurements, inputs = _simulate(model, settings, 50, seed=11)
    a_d, b_d = model
    h = np.zeros((5, 8))
    for row, index in enumerate(settings.measured_indices):
        h[row, PLANAR_INDICES.index(index)] = 1.0
    # white noise on the states, plus white noise on the held input carried through B_d
    q = np.diag(np.square(settings.process_noise_std))
    for j, std in enumerate(input_noise_std):
        q = q + std**2 * np.outer(b_d[:, j], b_d[:, j])
    r = np.diag(np.square(settings.measurement_noise_std))
    x_hat, p = None, None
    for k in range(50):
        y = measurements[k][list(settings.measured_indices)]
        if x_hat is None:
            x_hat = h.T @ y
            p = np.diag(np.square(settings.initial_std))
        else:
            x_prior = a_d @ x_hat + b_d @ inputs[k]  # Eq. 21
            p_prior = a_d @ p @ a_d.T + q
            s = h @ p_prior @ h.T + r  # Eq. 22
            gain = p_prior @ h.T @ np.linalg.inv(s)
            nu = y - h @ x_prior
            x_hat = x_prior + gain @ nu
            p = (np.eye(8) - gain @ h) @ p_prior
            expected_nis = nu @ np.linalg.solve(s, nu)
        estimate = kf.step(measurements[k], inputs[k])
        np.testing.assert_allclose(estimate, x_hat, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(kf.covariance, p, rtol=1e-7, atol=1e-14)
        if k > 0:
            assert kf.nis == pytest.approx(expected_nis, rel=1e-8)


def test_first_step_initialises_from_the_measured_channels(model):
    # config/paper.yaml measures the whole planar state: the first estimate is the measurement
    m = np.arange(16, dtype=float)
    np.testing.assert_array_equal(PlanarKalmanFilter(*model, _kalman_settings()).step(m, np.zeros(3)),
                                  m[list(PLANAR_INDICES)])
    kf = PlanarKalmanFilter(*model, _kalman_settings(measured_indices=[0, 2, 6, 7],
                                                      measurement_noise_std=[0.001] * 4))
    estimate = kf.step(m, np.zeros(3))
    np.testing.assert_array_equal(estimate, [0.0, 2.0, 6.0, 7.0, 0.0, 0.0, 0.0, 0.0])
    assert kf.nis == 0.0
    kf.step(m, np.zeros(3))
    assert kf.nis > 0.0
    kf.reset()
    np.testing.assert_array_equal(kf.step(m + 1.0, np.zeros(3))[:4], [1.0, 3.0, 7.0, 8.0])


def test_tick_rate_filter_runs_on_every_measurement_driven_by_the_measured_attitude(params):
    """kalman.rate: tick + model_input: measured_attitude, wired through the MPC outer loop."""
    from quadpend_control.controllers.outer_loop import MPCOuterLoop
    from quadpend_control.settings import MPCSettings

    section = paper_section("mpc_node")
    values = {name: section[name] for name in MPCSettings.model_fields}
    values["kalman"] = _kalman_settings(rate="tick", model_input="measured_attitude")
    loop = MPCOuterLoop(params, MPCSettings(**values), 0.01, 10, 0.1)
    a, b = linearize_hover(params)
    filter_a, filter_b = loop.estimator.model  # the filter's model is the tick model, not the MPC step's
    for filter_matrix, tick_matrix in zip((filter_a, filter_b), discretize_zoh(a, b, 0.01), strict=True):
        np.testing.assert_allclose(filter_matrix, tick_matrix)
    horizon, accel = np.zeros((11, 8)), np.zeros(2)
    m = np.zeros(16)
    loop.step(0, m, horizon, accel)
    commanded = loop.last_result.first_input
    estimates = []
    for tick in range(1, 10):  # no solve on these ticks, but every one updates the estimate
        m = m.copy()
        m[StateIndex.X] += 0.001
        m[StateIndex.PITCH] = 0.01 * tick
        before = loop.estimator.model_input(commanded, m)
        loop.step(tick, m, horizon, accel)
        estimates.append(loop.estimate.copy())
        np.testing.assert_array_equal(before, [commanded[0], 0.0, 0.01 * tick])  # ΔU1 held, attitude measured
    assert loop.last_result is not None and len({e.tobytes() for e in estimates}) == 9
    # the default (once per MPC step, commanded input) leaves the estimate alone between solves
    paper = MPCOuterLoop(params, MPCSettings(**{**values, "kalman": _kalman_settings()}), 0.01, 10, 0.1)
    paper.step(0, np.zeros(16), horizon, accel)
    held = paper.estimate.copy()
    paper.step(1, m, horizon, accel)
    np.testing.assert_array_equal(paper.estimate, held)
    assert paper.estimator.model_input(commanded, m) is commanded


def test_perfect_estimator_reads_the_planar_state():
    m = np.random.default_rng(0).standard_normal(16)
    est = PerfectEstimator()
    np.testing.assert_array_equal(est.step(m, np.zeros(3)), m[[0, 2, 6, 7, 8, 10, 14, 15]])
    assert est.nis == 0.0


@pytest.mark.parametrize("estimator", ["kalman", "perfect"])
def test_non_finite_measurement_raises(model, estimator):
    est = PlanarKalmanFilter(*model, _kalman_settings()) if estimator == "kalman" else PerfectEstimator()
    m = np.zeros(16)
    m[StateIndex.Z] = math.inf
    with pytest.raises(InputError, match="inf"):
        est.step(m, np.zeros(3))
    with pytest.raises(InputError, match=r"\(15,\)"):
        est.step(np.zeros(15), np.zeros(3))


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"measured_indices": [0, 4]}, "4"),
        ({"measured_indices": [0, 0, 6, 7]}, r"\[0, 0, 6, 7\]"),
        ({"measured_indices": []}, r"\[\]"),
        ({"measured_indices": [0, 2.0, 6, 7]}, "2.0"),
        ({"measurement_noise_std": [0.01, 0.01, 0.0, 0.01]}, r"\[0.01, 0.01, 0.0, 0.01\]"),
        ({"measurement_noise_std": [0.01, 0.01]}, "got 2"),
        ({"process_noise_std": [0.001] * 7 + [-0.001]}, "-0.001"),
        ({"process_noise_std": [0.001] * 7 + [math.nan]}, "nan"),
        ({"initial_std": "0.1"}, "'0.1'"),
    ],
)
def test_kalman_settings_validation_names_the_value(changes, match):
    with pytest.raises(ConfigError, match=match):
        _kalman_settings(**changes)


def test_the_kalman_filter_is_filterpys_own_class_loaded_without_scipy_stats():
    """The estimator loads filterpy's kalman_filter module alone (its package import costs about 0.75 s, mostly
    scipy.stats), and a filter's steps do not load it either. The class must still be filterpy's: a later full
    import returns the same class object, instances pickle, and the likelihood (which calls filterpy.stats)
    works."""
    import json
    import subprocess
    import sys

    probe = """
import json, pickle, sys
import numpy as np
from quadpend_control.controllers.estimator import _filterpy_kalman_filter
cls = _filterpy_kalman_filter()
kf = cls(dim_x=2, dim_z=1)
kf.F = np.array([[1.0, 0.1], [0.0, 1.0]])
kf.H = np.array([[1.0, 0.0]])
kf.predict()
kf.update(np.array([[0.5]]))
before = {"scipy.stats": "scipy.stats" in sys.modules, "filterpy": "filterpy" in sys.modules}
import filterpy.kalman
from filterpy.stats import logpdf
print(json.dumps({**before, "same_class": filterpy.kalman.KalmanFilter is cls,
                  "same_again": _filterpy_kalman_filter() is cls,
                  "pickled_x": pickle.loads(pickle.dumps(kf)).x.ravel().tolist(), "x": kf.x.ravel().tolist(),
                  "log_likelihood": kf.log_likelihood, "expected": float(logpdf(x=kf.y, cov=kf.S))}))
"""
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["scipy.stats"] is False and result["filterpy"] is False
    assert result["same_class"] and result["same_again"]
    assert result["pickled_x"] == result["x"]
    assert result["log_likelihood"] == result["expected"]
