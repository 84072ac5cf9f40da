"""Hover linearisation, ZOH discretisation, OSQP MPC and MPC outer loop against independent references."""

import copy
import math

import numpy as np
import osqp
import pytest
import yaml
from conftest import CONFIG_DIR, paper_yaml

from quadpend_control.controllers.linearize import discretize_zoh, hover_input, linearize_hover
from quadpend_control.controllers.mpc import (
    AUTO_CONDENSED_MAX_STEPS,
    CLOSED_FORM_STATUS,
    LinearMPC,
    prediction_matrices,
)
from quadpend_control.controllers.outer_loop import MPCOuterLoop
from quadpend_control.controllers.pd_attitude import AttitudePD, AttitudePDSettings
from quadpend_control.settings import MPCSettings
from quadpend_sim.errors import ConfigError, InputError
from quadpend_sim.physics.dynamics import StateIndex
from quadpend_sim.physics.plant import Plant
from quadpend_sim.reference.preview import planar_rows, preview_samples
from quadpend_sim.reference.trajectory import ParabolaTrajectory, TrajectorySettings
from quadpend_sim.settings.schema import PlantSettings, VehicleParams

TICK_S = 0.01
DT_MPC_S = 0.1
N = 10
TIGHT_OSQP = {
    "eps_abs": 1e-10,
    "eps_rel": 1e-10,
    "max_iter": 200000,
    "check_termination": 25,
    "polishing": False,
    "warm_starting": True,
}


_config = paper_yaml


@pytest.fixture(scope="module")
def model(params) -> tuple[np.ndarray, np.ndarray]:
    a, b = linearize_hover(params)
    return discretize_zoh(a, b, DT_MPC_S)


def _section(**changes) -> dict:
    node_section = _config()["/**/mpc_node"]["ros__parameters"]
    section = copy.deepcopy({name: node_section[name] for name in MPCSettings.model_fields})
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(section.get(key), dict):
            section[key].update(value)
        else:
            section[key] = value
    return section


def _settings(**changes) -> MPCSettings:
    return MPCSettings(**_section(**changes))


FORMULATIONS = ("condensed", "sparse")
#: the ways a QP is solved: OSQP in either layout on every solve, and the closed form of an unconstrained
#: optimum within the bounds (OSQP for the rest)
SOLVERS = {
    "osqp_condensed": {"formulation": "condensed", "try_unconstrained_first": False},
    "osqp_sparse": {"formulation": "sparse", "try_unconstrained_first": False},
    "closed_form": {"formulation": "condensed", "try_unconstrained_first": True},
}
OSQP_EVERY_SOLVE = {"try_unconstrained_first": False}


def _tight(solver: str) -> dict:
    return {**TIGHT_OSQP, **SOLVERS[solver]}


def _check_solver_path(result, solver: str) -> None:
    """The solve took the path ``solver`` names: the closed form (no OSQP iteration) or OSQP."""
    if solver == "closed_form":
        assert (result.status, result.iterations) == (CLOSED_FORM_STATUS, 0)
    else:
        assert result.status == "solved" and result.iterations > 0, (result.status, result.iterations)


def _mpc(params, model, horizon=N, **changes) -> LinearMPC:
    a_d, b_d = model
    return LinearMPC(a_d, b_d, horizon, _settings(**changes), params.hover_thrust_n, params.max_thrust_n)


# ------------------------------------------------------------------------------------- linearisation


def _hover_mass_stiffness(params: VehicleParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hover mass, stiffness and input matrices of q = [x, z, θ1, θ2], derived here from paper Eq. 1.

    Small angles: the masses sit at ``x + L1 θ1`` and ``x + L1 θ1 + L2 θ2`` (horizontally) and move with z, so
    ``T = ½ M ż² + ½ m ẋ² + ½ m1 (ẋ + L1 θ̇1)² + ½ m2 (ẋ + L1 θ̇1 + L2 θ̇2)²`` and
    ``V = ½ (m1 + m2) g L1 θ1² + ½ m2 g L2 θ2²``. The thrust acts on the quadrotor only: generalised force
    ``[U1_hover θ_ref, ΔU1, 0, 0]`` (roll tilts it out of the plane: no planar effect).
    """
    m, m1, m2 = params.quad_mass_kg, params.mass1_kg, params.mass2_kg
    l1, l2, g = params.link1_length_m, params.link2_length_m, params.gravity_m_s2
    mu, total = m1 + m2, m + m1 + m2
    mass = np.array(
        [
            [total, 0.0, mu * l1, m2 * l2],
            [0.0, total, 0.0, 0.0],
            [mu * l1, 0.0, mu * l1**2, m2 * l1 * l2],
            [m2 * l2, 0.0, m2 * l1 * l2, m2 * l2**2],
        ]
    )
    stiffness = np.diag([0.0, 0.0, mu * g * l1, m2 * g * l2])
    forcing = np.zeros((4, 3))
    forcing[0, 2] = total * g
    forcing[1, 0] = 1.0
    return mass, stiffness, forcing


def test_linearisation_matches_the_hover_mass_and_stiffness_matrices(vehicle):
    params = vehicle
    a, b = linearize_hover(params)
    mass, stiffness, forcing = _hover_mass_stiffness(params)
    a_ref = np.zeros((8, 8))
    a_ref[:4, 4:] = np.eye(4)
    a_ref[4:, :4] = -np.linalg.solve(mass, stiffness)
    b_ref = np.zeros((8, 3))
    b_ref[4:] = np.linalg.solve(mass, forcing)
    np.testing.assert_allclose(a, a_ref, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(b, b_ref, rtol=1e-7, atol=1e-7)
    assert np.all(b[:, 1] == 0.0)  # φ_ref has no effect in the X-Z model


def test_linearisation_eigenvalues_are_the_free_flying_swing_modes(params):
    a, _ = linearize_hover(params)
    mass, stiffness, _ = _hover_mass_stiffness(params)
    omega_sq = np.sort(np.linalg.eigvals(np.linalg.solve(mass, stiffness)).real)
    swing = np.sqrt(omega_sq[omega_sq > 1e-9])
    eig = np.linalg.eigvals(a)
    assert np.abs(eig.real).max() < 1e-6  # undamped
    frequencies = np.sort(np.abs(eig.imag))[-4:]
    np.testing.assert_allclose(frequencies, np.repeat(swing, 2), rtol=1e-8)
    # for the record: 4.094 and 8.573 rad/s (0.65 and 1.36 Hz) with the paper's parameters
    np.testing.assert_allclose(swing, [4.0941, 8.5727], atol=1e-3)


def test_hover_input_is_eq_11(params):
    np.testing.assert_array_equal(hover_input(params), [(1.0 + 0.3 + 0.3) * 9.81, 0.0, 0.0])


def test_zoh_discretisation_matches_the_series_definition(params):
    a, b = linearize_hover(params)
    a_d, b_d = discretize_zoh(a, b, DT_MPC_S)
    # e^{A dt} = Σ (A dt)^k / k!,  B_d = Σ A^k dt^{k+1} / (k+1)! B
    term = np.eye(8)
    a_series = np.eye(8)
    integral = np.eye(8) * DT_MPC_S
    for k in range(1, 60):
        term = term @ a * DT_MPC_S / k
        a_series = a_series + term
        integral = integral + term * DT_MPC_S / (k + 1)
    np.testing.assert_allclose(a_d, a_series, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(b_d, integral @ b, rtol=1e-10, atol=1e-12)
    # double integrator (z channel): exact [[1, dt], [0, 1]] and [dt²/2, dt] / M
    total = params.total_mass_kg
    assert a_d[1, 5] == pytest.approx(DT_MPC_S, rel=1e-12)
    assert b_d[1, 0] == pytest.approx(DT_MPC_S**2 / 2 / total, rel=1e-12)
    assert b_d[5, 0] == pytest.approx(DT_MPC_S / total, rel=1e-12)


def test_discretize_rejects_bad_step(params):
    a, b = linearize_hover(params)
    with pytest.raises(ConfigError, match=r"0\.0"):
        discretize_zoh(a, b, 0.0)


# ------------------------------------------------------------------------------------- MPC vs LQR


def _batch_least_squares(a_d, b_d, q_diag, r_diag, p_terminal, x0, reference, horizon):
    """Unconstrained minimiser of Eq. 13 by stacking X = Φ x0 + Γ U (numpy only)."""
    nx, nu = b_d.shape
    phi = np.vstack([np.linalg.matrix_power(a_d, i) for i in range(horizon + 1)])
    gamma = np.zeros((nx * (horizon + 1), nu * horizon))
    for i in range(1, horizon + 1):
        for j in range(i):
            gamma[nx * i : nx * (i + 1), nu * j : nu * (j + 1)] = np.linalg.matrix_power(a_d, i - 1 - j) @ b_d
    w = np.zeros((nx * (horizon + 1), nx * (horizon + 1)))
    for i in range(horizon):
        w[nx * i : nx * (i + 1), nx * i : nx * (i + 1)] = np.diag(q_diag)
    w[nx * horizon :, nx * horizon :] = p_terminal
    r_bar = np.kron(np.eye(horizon), np.diag(r_diag))
    residual = phi @ x0 - reference.ravel()
    u = -np.linalg.solve(gamma.T @ w @ gamma + r_bar, gamma.T @ w @ residual)
    x = phi @ x0 + gamma @ u
    cost = (x - reference.ravel()) @ w @ (x - reference.ravel()) + u @ r_bar @ u
    return u.reshape(horizon, nu), x.reshape(horizon + 1, nx), cost


@pytest.mark.parametrize("solver", SOLVERS)
def test_unconstrained_mpc_equals_batch_least_squares(params, model, solver):
    mpc = _mpc(params, model, osqp=_tight(solver))
    settings = mpc.settings
    rng = np.random.default_rng(7)
    x0 = np.array([0.05, -0.03, 0.02, -0.01, 0.01, 0.0, -0.02, 0.01])
    reference = np.zeros((N + 1, 8))
    reference[:, 0] = 0.02 * np.arange(N + 1)  # a slowly moving target
    reference[:, 4] = 0.2
    reference[:, 1] = 0.01 * rng.standard_normal(N + 1)
    result = mpc.solve(x0, reference)
    u_ref, x_ref, cost_ref = _batch_least_squares(
        *model,
        settings.state_weights,
        settings.input_weights,
        np.diag(settings.state_weights),
        x0,
        reference,
        N,
    )
    assert result.solved, result.status
    _check_solver_path(result, solver)
    # no constraint active, so the QP is the unconstrained problem
    assert np.all(np.abs(u_ref[:, 2]) < 0.5 * settings.pitch_bounds_rad[1])
    err = np.abs(result.input_sequence - u_ref).max()
    assert err <= 1e-4 * np.abs(u_ref).max(), f"max input difference {err:.3g}"
    np.testing.assert_allclose(result.predicted_states, x_ref, atol=1e-4 * np.abs(x_ref).max())
    assert result.cost == pytest.approx(cost_ref, rel=1e-4)
    np.testing.assert_array_equal(result.first_input, result.input_sequence[0])


def _infinite_horizon_gain(a_d, b_d, q, r, iterations=5000):
    """LQR gain by Riccati value iteration to convergence (independent of scipy's DARE solver)."""
    p = q.copy()
    for _ in range(iterations):
        s = r + b_d.T @ p @ b_d
        p_next = q + a_d.T @ p @ a_d - a_d.T @ p @ b_d @ np.linalg.solve(s, b_d.T @ p @ a_d)
        if np.abs(p_next - p).max() < 1e-12 * np.abs(p).max():
            p = p_next
            break
        p = p_next
    return np.linalg.solve(r + b_d.T @ p @ b_d, b_d.T @ p @ a_d)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize(("terminal", "horizon"), [("dare", N), ("q", 150)])
def test_first_input_matches_infinite_horizon_lqr(params, model, terminal, horizon, solver):
    mpc = _mpc(params, model, horizon=horizon, terminal_weight=terminal, osqp=_tight(solver))
    q, r = np.diag(mpc.settings.state_weights), np.diag(mpc.settings.input_weights)
    gain = _infinite_horizon_gain(*model, q, r)
    x0 = np.array([0.1, -0.05, 0.02, -0.03, 0.0, 0.02, 0.0, 0.01])
    result = mpc.solve(x0, np.zeros((horizon + 1, 8)))
    expected = -gain @ x0
    assert result.solved, result.status
    _check_solver_path(result, solver)
    assert abs(expected[2]) < 0.5 * mpc.settings.pitch_bounds_rad[1]  # unconstrained
    err = np.abs(result.first_input - expected).max()
    assert err <= 1e-4 * np.abs(expected).max(), f"first input {result.first_input} vs -K x0 {expected}"


# ------------------------------------------------------------------------------------- constraints


@pytest.mark.parametrize("solver", SOLVERS)
def test_constraints_hold_at_every_step_of_a_large_step_closed_loop(params, model, solver):
    mpc = _mpc(params, model, osqp=SOLVERS[solver])
    a_d, b_d = model
    low, high = mpc.input_lower, mpc.input_upper
    reference = np.zeros((N + 1, 8))
    reference[:, 0], reference[:, 1] = 8.0, 6.0  # 8 m forward, 6 m up
    x = np.zeros(8)
    inputs = []
    for k in range(300):
        if k == 100:
            reference[:, 1] = -6.0  # then 12 m down: the thrust lower bound (U1 >= 0)
        result = mpc.solve(x, reference)
        assert result.solved, f"step {k}: {result.status}"
        inputs.append(result.input_sequence)
        x = a_d @ x + b_d @ result.first_input
    inputs = np.array(inputs)
    # OSQP meets the bounds to its primal tolerance (~1.6e-4 here); the MPC clips its output to them exactly
    assert np.all(inputs >= low) and np.all(inputs <= high), (inputs.min((0, 1)), inputs.max((0, 1)))
    tol = 1e-9
    # the test has teeth: the pitch bound and both thrust bounds are reached
    assert inputs[:, :, 2].max() > high[2] - tol and inputs[:, :, 2].min() < low[2] + tol
    assert inputs[:, :, 0].max() > high[0] - tol and inputs[:, :, 0].min() < low[0] + tol
    assert abs(x[0] - 8.0) < 0.1 and abs(x[1] + 6.0) < 0.1, x


def _step_reference(horizon: int = N) -> np.ndarray:
    """Reference rows of a step 8 m forward and 6 m up, which saturates the pitch and the thrust."""
    reference = np.zeros((horizon + 1, 8))
    reference[:, 0], reference[:, 1] = 8.0, 6.0
    return reference


def _assert_same_plan(first, second, tolerance: float) -> None:
    """Two solves of one QP both solved it, to the same inputs, predicted states and cost."""
    assert first.solved and second.solved, (first.status, second.status)
    np.testing.assert_allclose(first.input_sequence, second.input_sequence, atol=tolerance)
    np.testing.assert_allclose(first.predicted_states, second.predicted_states, atol=tolerance)
    assert first.cost == pytest.approx(second.cost, rel=tolerance)


def test_both_layouts_solve_the_same_constrained_qp(params, model):
    """The condensed and the sparse QP have one optimum, also with bounds active: a step of 8 m forward and 6 m
    up saturates the pitch and the thrust; at tight tolerances the plans, states and costs agree."""
    condensed, sparse = (_mpc(params, model, osqp=_tight(f"osqp_{f}")) for f in FORMULATIONS)
    a_d, b_d = model
    reference, x = _step_reference(), np.zeros(8)
    active = 0
    for _ in range(40):
        first = condensed.solve(x, reference)
        _assert_same_plan(first, sparse.solve(x, reference), 1e-6)
        active += int(np.sum(np.isclose(first.input_sequence, condensed.input_upper, atol=1e-9)
                             | np.isclose(first.input_sequence, condensed.input_lower, atol=1e-9)))
        x = a_d @ x + b_d @ first.first_input
    assert active > 0  # the test has teeth: bounds were active


def test_the_closed_form_and_osqp_fly_the_same_closed_loop(params, model):
    """With ``try_unconstrained_first`` a solve whose unconstrained optimum is within the bounds takes it without
    OSQP, and OSQP solves the others: on a step that saturates the thrust and the pitch and then settles, the plans
    agree with OSQP's on every solve (both to 1e-10), and both paths were taken."""
    first_path, osqp_every = (_mpc(params, model, osqp={**TIGHT_OSQP, "formulation": "condensed",
                                                        "try_unconstrained_first": shortcut})
                              for shortcut in (True, False))
    a_d, b_d = model
    reference, x = _step_reference(), np.zeros(8)
    closed_form = 0
    for k in range(150):
        if k == 100:
            reference[:, 1] = -6.0  # down again: the lower thrust bound, OSQP after 50 solves in closed form
        first = first_path.solve(x, reference)
        _assert_same_plan(first, osqp_every.solve(x, reference), 1e-7)
        closed_form += first.iterations == 0
        inside = np.all(first.input_sequence > first_path.input_lower + 1e-6) and np.all(
            first.input_sequence < first_path.input_upper - 1e-6)
        assert (first.status == CLOSED_FORM_STATUS) == inside, (k, first.status)  # OSQP exactly where bounds bind
        x = a_d @ x + b_d @ first.first_input
    assert 0 < closed_form < 150, closed_form  # the test has teeth: both paths were taken


def test_osqp_after_solves_in_closed_form_starts_from_the_previous_plan(params, model):
    """OSQP's own iterate is that of its last solve, which may be many solves old when the closed form took the ones
    since: a solve OSQP takes after one in closed form is warm-started from that plan, with zero multipliers (no
    bound was active); after one of its own, from its own iterate, as OSQP's warm start does."""
    mpc = _mpc(params, model)
    starts = []
    warm_start = mpc._solver.warm_start
    mpc._solver.warm_start = lambda **vectors: (starts.append(vectors), warm_start(**vectors))
    far, near = np.zeros((N + 1, 8)), np.zeros((N + 1, 8))
    far[:, 0], near[:, 0] = 8.0, 0.05
    assert mpc.solve(np.zeros(8), far).iterations > 0 and not starts
    closed_form = mpc.solve(np.zeros(8), near)
    assert closed_form.status == CLOSED_FORM_STATUS and not starts
    bounded = mpc.solve(np.zeros(8), far)
    assert bounded.iterations > 0 and len(starts) == 1
    np.testing.assert_array_equal(starts[0]["x"], closed_form.input_sequence.ravel())
    np.testing.assert_array_equal(starts[0]["y"], np.zeros(3 * N))
    assert mpc.solve(np.zeros(8), far).iterations > 0 and len(starts) == 1


def test_the_sparse_layout_solves_every_qp_with_osqp(params, model):
    """The closed form needs the condensed QP's dense gains, which at the sparse layout's long horizons would cost
    seconds to build: there OSQP solves every QP, also where no bound is active."""
    horizon = AUTO_CONDENSED_MAX_STEPS + 1
    near = np.zeros((horizon + 1, 8))
    near[:, 0] = 0.05
    for formulation in ("auto", "sparse"):
        result = _mpc(params, model, horizon=horizon, osqp={"formulation": formulation}).solve(np.zeros(8), near)
        assert result.status == "solved" and result.iterations > 0, (formulation, result.status)
    assert _mpc(params, model, horizon=horizon, osqp={"formulation": "condensed"}).solve(
        np.zeros(8), near).status == CLOSED_FORM_STATUS


def test_the_closed_form_never_fails_and_osqp_failures_still_fall_back(params, model):
    """OSQP's iteration limit does not reach a solve in closed form; a solve with a bound active still fails
    to the shifted previous plan."""
    mpc = _mpc(params, model, osqp={"max_iter": 1})
    near = np.zeros((N + 1, 8))
    near[:, 0] = 0.05
    unconstrained = mpc.solve(np.zeros(8), near)
    assert (unconstrained.status, unconstrained.solved) == (CLOSED_FORM_STATUS, True)
    far = near.copy()
    far[:, 0] = 8.0
    failed = mpc.solve(np.zeros(8), far)
    assert failed.status == "maximum iterations reached" and not failed.solved
    np.testing.assert_array_equal(failed.input_sequence, np.vstack([unconstrained.input_sequence[1:],
                                                                    unconstrained.input_sequence[-1:]]))


@pytest.mark.parametrize(("horizon", "layout"), [(10, "condensed"), (AUTO_CONDENSED_MAX_STEPS, "condensed"),
                                                (AUTO_CONDENSED_MAX_STEPS + 1, "sparse")])
def test_auto_takes_the_condensed_layout_for_short_horizons_only(params, model, horizon, layout):
    """'auto' solves exactly as the layout it picks for the horizon: the same plans, bit for bit."""
    chosen, explicit = (_mpc(params, model, horizon=horizon, osqp={**OSQP_EVERY_SOLVE, "formulation": f})
                        for f in ("auto", layout))
    x0 = np.array([0.3, 0.1, 0.05, -0.02, 0.0, 0.0, 0.0, 0.0])
    reference = np.zeros((horizon + 1, 8))
    reference[:, 0] = 2.0
    for _ in range(3):
        first, second = chosen.solve(x0, reference), explicit.solve(x0, reference)
        np.testing.assert_array_equal(first.input_sequence, second.input_sequence)
        assert first.iterations == second.iterations
        x0 = model[0] @ x0 + model[1] @ first.first_input


def test_prediction_matrices_roll_out_eq_14(params, model):
    a_d, b_d = model
    phi, gamma = prediction_matrices(a_d, b_d, N)
    rng = np.random.default_rng(3)
    x0, inputs = rng.standard_normal(8), rng.standard_normal((N, 3))
    states = [x0]
    for k in range(N):
        states.append(a_d @ states[-1] + b_d @ inputs[k])
    np.testing.assert_allclose(phi @ x0 + gamma @ inputs.ravel(), np.concatenate(states), rtol=1e-12, atol=1e-12)


def test_distinct_roll_and_pitch_bounds_each_bind_their_own_input(params, model):
    """With roll and pitch bounds that differ (and are not symmetric), a large step forward pitches to
    exactly the pitch bounds, and the setpoint carries them as pitch, not roll."""
    roll, pitch = [-0.05, 0.08], [-0.12, 0.15]
    mpc = _mpc(params, model, roll_bounds_rad=roll, pitch_bounds_rad=pitch)
    np.testing.assert_array_equal(mpc.input_lower[1:], [roll[0], pitch[0]])
    np.testing.assert_array_equal(mpc.input_upper[1:], [roll[1], pitch[1]])
    a_d, b_d = model
    reference = np.zeros((N + 1, 8))
    reference[:, 0] = 8.0
    x = np.zeros(8)
    pitches = []
    for k in range(200):
        if k == 100:
            reference[:, 0] = -8.0  # and back: the lower pitch bound
        u = mpc.solve(x, reference).first_input
        pitches.append(u[2])
        assert roll[0] <= u[1] <= roll[1]
        x = a_d @ x + b_d @ u
    assert max(pitches) == pitch[1] and min(pitches) == pitch[0]

    settings = _settings(roll_bounds_rad=roll, pitch_bounds_rad=pitch)
    loop = MPCOuterLoop(params, settings, TICK_S, N, DT_MPC_S)
    horizon = np.zeros((N + 1, 8))
    horizon[:, 0] = 8.0
    setpoint = loop.step(0, np.zeros(16), horizon, np.zeros(2))
    assert setpoint.pitch_rad == pytest.approx(pitch[1], abs=1e-6) and roll[0] <= setpoint.roll_rad <= roll[1]


def test_bounds_follow_the_paper(params, model):
    mpc = _mpc(params, model)
    ten_degrees = math.radians(10.0)
    np.testing.assert_allclose(mpc.input_lower, [-params.hover_thrust_n, -ten_degrees, -ten_degrees])
    np.testing.assert_allclose(mpc.input_upper, [20.0 - params.hover_thrust_n, ten_degrees, ten_degrees])


# ------------------------------------------------------------------------------------- failure path


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_solver_failure_returns_the_shifted_previous_plan(params, model, formulation):
    mpc = _mpc(params, model, osqp={**OSQP_EVERY_SOLVE, "formulation": formulation})
    x0 = np.array([0.3, 0.1, 0.05, -0.02, 0.0, 0.0, 0.0, 0.0])
    reference = np.zeros((N + 1, 8))
    reference[:, 0] = 2.0
    good = mpc.solve(x0, reference)
    assert good.solved
    mpc.set_max_iter(1)
    bad = mpc.solve(x0 + 0.01, reference)
    assert not bad.solved
    assert bad.status == "maximum iterations reached"
    assert (good.status_code, bad.status_code) == (osqp.SolverStatus.OSQP_SOLVED,
                                                   osqp.SolverStatus.OSQP_MAX_ITER_REACHED)
    assert bad.iterations == 1
    expected = np.vstack([good.input_sequence[1:], good.input_sequence[-1:]])
    np.testing.assert_array_equal(bad.input_sequence, expected)
    np.testing.assert_array_equal(bad.first_input, good.input_sequence[1])
    # predicted states are the rollout of the fallback plan from the new state
    a_d, b_d = model
    x = x0 + 0.01
    np.testing.assert_allclose(bad.predicted_states[0], x)
    for k in range(N):
        x = a_d @ x + b_d @ expected[k]
        np.testing.assert_allclose(bad.predicted_states[k + 1], x, rtol=1e-12, atol=1e-12)
    assert np.isfinite(bad.cost) and np.isfinite(bad.predicted_states).all()
    # a second failure shifts again
    worse = mpc.solve(x0, reference)
    np.testing.assert_array_equal(worse.first_input, good.input_sequence[2])
    mpc.set_max_iter(4000)
    assert mpc.solve(x0, reference).solved


def test_failure_without_a_previous_plan_holds_the_equilibrium(params, model):
    mpc = _mpc(params, model, osqp={**OSQP_EVERY_SOLVE, "max_iter": 1})
    result = mpc.solve(np.full(8, 0.1), np.ones((N + 1, 8)))
    assert not result.solved
    np.testing.assert_array_equal(result.input_sequence, np.zeros((N, 3)))
    assert np.isfinite(result.cost)


def test_a_sigint_that_interrupts_a_solve_reaches_the_handler_in_force(params, model):
    """OSQP takes SIGINT for itself while it solves. A solve that cannot converge returns only when a SIGINT
    interrupts it: it returns the fallback plan, and the handler in force (a node's stop request) still sees the
    signal. Without the re-raise the handler sees none of the signals that land in the solve."""
    import os
    import signal
    import threading

    mpc = _mpc(params, model, osqp={**OSQP_EVERY_SOLVE, "eps_abs": 1e-300, "eps_rel": 0.0, "max_iter": 10_000_000})
    seen = []
    returned = threading.Event()

    def send_sigints() -> None:  # until the solve returns; the first after the solve has surely started
        while not returned.wait(0.05):
            os.kill(os.getpid(), signal.SIGINT)

    previous = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    sender = threading.Thread(target=send_sigints)
    try:
        sender.start()
        result = mpc.solve(np.full(8, 0.1), np.ones((N + 1, 8)))
    finally:
        returned.set()
        sender.join(timeout=5)
        signal.signal(signal.SIGINT, previous)
    assert result.status_code == osqp.SolverStatus.OSQP_SIGINT, result.status
    assert not result.solved and np.isfinite(result.input_sequence).all()
    assert seen and set(seen) == {signal.SIGINT}


def test_a_sigint_that_osqp_took_after_its_last_check_still_reaches_the_handler(params, model):
    """OSQP checks its interrupt listener once per iteration, so a SIGINT that lands after the last check (as
    the solve converges) leaves the status 'solved' and never reaches the handler in force: a Ctrl-C that a node
    lost (a CI run's mpc_node flew on for 30 s after it). Made deterministic here: right after a real solve, the
    SIGINT is taken by OSQP's listener the way it is during one. The handler must still see it."""
    import ctypes
    import os
    import signal

    from osqp import ext_builtin

    listener = ctypes.CDLL(ext_builtin.__file__)
    mpc = _mpc(params, model, osqp=OSQP_EVERY_SOLVE)
    solve = mpc._solver.solve

    def solve_then_a_late_sigint(*args, **kwargs):
        result = solve(*args, **kwargs)
        listener.osqp_start_interrupt_listener()  # as inside the solve: OSQP's handler for SIGINT, flag cleared
        os.kill(os.getpid(), signal.SIGINT)
        listener.osqp_end_interrupt_listener()  # the previous handler back; it never saw the signal
        return result

    seen = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    try:
        mpc._solver.solve = solve_then_a_late_sigint
        result = mpc.solve(np.full(8, 0.1), np.ones((N + 1, 8)))
        mpc._solver.solve = solve
        quiet = mpc.solve(np.full(8, 0.1), np.ones((N + 1, 8)))  # the next solve clears OSQP's flag
    finally:
        signal.signal(signal.SIGINT, previous)
    assert result.solved and quiet.solved
    assert seen == [signal.SIGINT]


def test_a_solve_in_closed_form_does_not_deliver_a_sigint_that_an_earlier_osqp_solve_took_again(params, model):
    """OSQP's flag of a SIGINT it took stays set until its next solve starts. A solve in closed form starts none:
    the SIGINT that the OSQP solve before it took reaches the handler once, not again."""
    import ctypes
    import os
    import signal

    from osqp import ext_builtin

    listener = ctypes.CDLL(ext_builtin.__file__)
    mpc = _mpc(params, model)
    solve = mpc._solver.solve

    def solve_then_a_late_sigint(*args, **kwargs):
        result = solve(*args, **kwargs)
        listener.osqp_start_interrupt_listener()
        os.kill(os.getpid(), signal.SIGINT)
        listener.osqp_end_interrupt_listener()
        return result

    far, near = np.zeros((N + 1, 8)), np.zeros((N + 1, 8))
    far[:, 0], near[:, 0] = 8.0, 0.05
    seen = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    try:
        mpc._solver.solve = solve_then_a_late_sigint
        bounded = mpc.solve(np.zeros(8), far)
        mpc._solver.solve = solve
        closed_form = mpc.solve(np.zeros(8), near)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert bounded.iterations > 0 and closed_form.status == CLOSED_FORM_STATUS
    assert seen == [signal.SIGINT]


def test_non_finite_state_or_reference_raises(params, model):
    mpc = _mpc(params, model)
    with pytest.raises(InputError, match="nan"):
        mpc.solve(np.array([0, 0, math.nan, 0, 0, 0, 0, 0.0]), np.zeros((N + 1, 8)))
    with pytest.raises(InputError, match=r"\(12, 8\)"):
        mpc.solve(np.zeros(8), np.zeros((12, 8)))


# ------------------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"state_weights": [1.0] * 7}, "got 7"),
        ({"state_weights": [50.0, -50.0, 100, 100, 1, 1, 10, 10]}, "-50.0"),
        ({"input_weights": [1.0, 0.0, 100.0]}, r"\[1.0, 0.0, 100.0\]"),
        ({"input_weights": [1.0, 100.0]}, "got 2"),
        ({"terminal_weight": "lqr"}, "'lqr'"),
        ({"pitch_bounds_rad": [0.2, -0.2]}, r"\[0.2, -0.2\]"),
        ({"roll_bounds_rad": [-2.0, 2.0]}, r"\[-2.0, 2.0\]"),
        ({"min_thrust_n": -1.0}, "-1.0"),
        ({"estimator": "ukf"}, "'ukf'"),
        ({"osqp": {"eps_abs": 0.0}}, "0.0"),
        ({"osqp": {"max_iter": 0}}, "max_iter.*0"),
        ({"osqp": {"polishing": "no"}}, "'no'"),
        ({"kalman": {"measured_indices": [0, 3]}}, "3"),
        ({"kalman": {"measurement_noise_std": [0.01, 0.01, 0.01]}}, "3"),
        ({"kalman": {"process_noise_std": [0.0] * 7 + [-1.0]}}, "-1.0"),
        ({"kalman": {"typo_std": 1.0}}, "typo_std"),
    ],
)
def test_settings_validation_names_the_value(changes, match):
    with pytest.raises(ConfigError, match=match):
        _settings(**changes)


@pytest.mark.parametrize("horizon", [0, -3, 2.5])
def test_horizon_below_one_is_rejected(params, model, horizon):
    with pytest.raises(ConfigError, match=str(horizon)):
        _mpc(params, model, horizon=horizon)


def test_model_of_wrong_size_is_rejected(params):
    with pytest.raises(ConfigError, match=r"\(7, 7\)"):
        LinearMPC(np.eye(7), np.zeros((7, 3)), N, _settings(), params.hover_thrust_n, params.max_thrust_n)


def test_min_thrust_above_hover_is_rejected(params, model):
    with pytest.raises(ConfigError, match=r"16\.0"):
        _mpc(params, model, min_thrust_n=16.0)


def test_paper_literal_overlay_sets_the_printed_input_weight():
    with open(CONFIG_DIR / "paper_literal.yaml", encoding="utf-8") as f:
        overlay = yaml.safe_load(f)
    assert set(overlay) == {"/**/mpc_node"}
    section = _section(**overlay["/**/mpc_node"]["ros__parameters"])
    assert MPCSettings(**section).input_weights == (1.0, 1e4, 1e4)


# ------------------------------------------------------------------------------------- outer loop


def test_outer_loop_solves_every_tenth_tick_and_holds_in_between(params):
    loop = MPCOuterLoop(params, _settings(), TICK_S, N, DT_MPC_S)
    assert loop.steps_per_solve == 10
    measurement = np.zeros(16)
    horizon = np.zeros((N + 1, 8))
    horizon[:, 0] = 1.0
    results, setpoints = [], []
    for tick in range(25):
        setpoints.append(loop.step(tick, measurement, horizon, np.zeros(2)))
        results.append(loop.last_result)
    solve_ticks = [k for k in range(25) if k == 0 or results[k] is not results[k - 1]]
    assert solve_ticks == [0, 10, 20]
    assert all(setpoints[k] is setpoints[0] for k in range(10))
    u = results[0].first_input
    sp = setpoints[0]
    assert sp.thrust_n == pytest.approx(params.hover_thrust_n + u[0])
    assert (sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.has_z_reference) == (u[1], u[2], 0.0, False)
    assert sp.pitch_rad > 0.0  # target ahead: pitch forward
    loop.reset()
    loop.step(7, measurement, horizon, np.zeros(2))  # first call after reset solves on any tick
    assert loop.last_result is not None and loop.last_result is not results[-1]


def test_a_hold_tick_with_the_y_hold_keeps_the_solve_and_takes_this_ticks_roll(params):
    """Between solves the y hold recomputes only the roll (from this tick's y, ẏ and the held thrust):
    the thrust and pitch are the solve's, the roll is the law's, a fresh immutable setpoint each tick."""
    from quadpend_control.controllers.lateral import LateralHold
    from quadpend_control.settings import LateralHoldSettings

    lateral = LateralHoldSettings(kp=4.0, kd=4.0, max_roll_rad=0.17453292519943295)
    loop = MPCOuterLoop(params, _settings(), TICK_S, N, DT_MPC_S, lateral=lateral)
    law = LateralHold(lateral, params)
    horizon = np.zeros((N + 1, 8))
    horizon[:, 0] = 1.0
    measurement = np.zeros(16)
    solved = loop.step(0, measurement, horizon, np.zeros(2))
    for tick, (y, y_rate) in enumerate([(0.01, 0.0), (-0.02, 0.05), (0.0, -0.3)], start=1):
        measurement[1], measurement[9] = y, y_rate
        held = loop.step(tick, measurement, horizon, np.zeros(2))
        assert (held.thrust_n, held.pitch_rad) == (solved.thrust_n, solved.pitch_rad)
        assert held.roll_rad == law.roll(measurement, solved.thrust_n) != 0.0
        assert (held.yaw_rad, held.has_z_reference) == (0.0, False)
        with pytest.raises(AttributeError):
            held.roll_rad = 0.0


def test_outer_loop_rejects_a_non_multiple_mpc_step(params):
    with pytest.raises(ConfigError, match=r"0\.105"):
        MPCOuterLoop(params, _settings(), TICK_S, N, 0.105)


def _fly_paper_parabola(params, settings: MPCSettings) -> dict:
    # the path geometry lives in the shared section, the time law in trajectory_node's
    section = {**_config()["/**"]["ros__parameters"], **_config()["/**/trajectory_node"]["ros__parameters"]}
    trajectory = ParabolaTrajectory(
        TrajectorySettings(**{name: section[name] for name in TrajectorySettings.model_fields})
    )
    loop = MPCOuterLoop(params, settings, TICK_S, N, DT_MPC_S)
    attitude = _config()["/**/pd_attitude_node"]["ros__parameters"]
    inner = AttitudePD(
        AttitudePDSettings(**{name: attitude[name] for name in AttitudePDSettings.model_fields}), params, TICK_S
    )
    plant = Plant(params, PlantSettings(integrator="rk4", rk4_substeps=1), np.zeros(16))
    theta2, error, pitch_sp = [], [], []
    for k in range(3200):
        t = k * TICK_S
        state = plant.state
        horizon = planar_rows(preview_samples(trajectory, t, DT_MPC_S, N))
        sp = loop.step(k, state, horizon, np.zeros(2))
        plant.step(inner.step(sp, state), TICK_S)
        theta2.append(abs(state[StateIndex.THETA2]))
        error.append(math.hypot(state[StateIndex.X] - horizon[0, 0], state[StateIndex.Z] - horizon[0, 1]))
        pitch_sp.append(abs(sp.pitch_rad))
    # the first seconds are thrust-limited (the reference climbs at 2.6 m/s after a 0.25 s ramp while
    # U1 <= 20 N leaves 2.7 m/s² of vertical acceleration): judge tracking after t = 3 s
    return {
        "theta2": max(theta2),
        "error_after_3s": max(error[300:]),
        "pitch": max(pitch_sp),
        "final": plant.state,
    }


@pytest.mark.parametrize(("estimator", "theta2_bound"), [("perfect", 0.25), ("kalman", 0.35)])
def test_mpc_pd_flies_the_paper_parabola_swing_free(params, estimator, theta2_bound):
    run = _fly_paper_parabola(params, _settings(estimator=estimator))
    # paper Fig. 7: max θ2 = 0.23 rad (measured: 0.227 perfect, 0.289 Kalman; PD-PD 0.59, paper 0.61)
    assert run["theta2"] < theta2_bound, run
    assert run["error_after_3s"] < 0.6, run
    assert run["pitch"] <= math.radians(10.0), run
    assert abs(run["final"][StateIndex.X] - 15.1515) < 0.01 and abs(run["final"][StateIndex.THETA2]) < 0.01


def test_paper_literal_weight_barely_pitches_and_lags(params):
    run = _fly_paper_parabola(params, _settings(input_weights=[1.0, 1e4, 1e4], estimator="perfect"))
    # measured: max pitch setpoint 0.052 rad (bound 0.1745), trails the reference by up to 2.0 m
    assert run["pitch"] < 0.08, run
    assert run["error_after_3s"] > 1.5, run
