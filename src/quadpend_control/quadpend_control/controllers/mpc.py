"""Linear MPC of the planar quadrotor + double pendulum on OSQP (paper §3.1, Eqs. 13-20).

The QP has one of two layouts (``osqp.formulation``), with the same optimum:

- ``condensed``: the states are eliminated through Eq. 14, ``X = Φ x_0 + Γ U``, so the inputs are the only
  variables (3 N) and the constraints are their bounds; the Hessian is dense.
- ``sparse``: the layout of OSQP's MPC example, states and inputs both variables (8 (N + 1) + 3 N) and the
  dynamics equality constraints.
- ``auto`` (config/paper.yaml) picks condensed up to :data:`AUTO_CONDENSED_MAX_STEPS` steps, sparse beyond.

Either is built once; a solve rewrites only the vectors that depend on the current state and the reference,
and warm-starts from the previous solution.

With ``osqp.try_unconstrained_first`` (config/paper.yaml) and the condensed layout, a solve first takes the
unconstrained optimum ``U = -H⁻¹ g`` (:class:`UnconstrainedOptimum`), linear in the state and the reference and so
two products with gains built once; when it lies within the bounds it is the bounded QP's optimum too, exactly, and
OSQP is not called. OSQP solves the QPs where a bound is active (13 of the paper run's 320, docs/qp_layouts.md).
"""

from __future__ import annotations

import functools
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sparse

from quadpend_control.settings import MPCSettings, check_thrust_bounds, solve_period_ticks
from quadpend_sim.errors import ConfigError, InputError


@functools.cache
def _osqp_interrupt_flag() -> Callable[[], int] | None:
    """``osqp_is_interrupted`` of the osqp extension the solver runs in (the default, builtin algebra): nonzero
    when OSQP's interrupt listener took a SIGINT during the last solve (reset when a solve starts). None if the
    extension does not export it (an osqp built without the listener, or another layout)."""
    import ctypes

    try:
        from osqp import ext_builtin

        flag = ctypes.CDLL(ext_builtin.__file__).osqp_is_interrupted
    except (ImportError, OSError, AttributeError):
        return None
    flag.restype = ctypes.c_int
    flag.argtypes = []
    return flag


def _osqp_took_sigint() -> bool:
    """Whether OSQP's listener took a SIGINT during the last solve of this process."""
    flag = _osqp_interrupt_flag()
    return flag is not None and flag() != 0


@dataclass(frozen=True, slots=True)
class MPCResult:
    """Outcome of one MPC solve.

    Attributes
    ----------
    first_input : ndarray, shape (3,)
        ``u_0 = [ΔU1 (N), φ_ref (rad), θ_ref (rad)]``, the input to apply now.
    input_sequence : ndarray, shape (N, 3)
    predicted_states : ndarray, shape (N + 1, 8)
        Predicted planar states ``x_0 .. x_N`` under ``input_sequence`` (row 0 is the estimate).
    status : str
        OSQP status text ("solved", "maximum iterations reached", ...), or :data:`CLOSED_FORM_STATUS`.
    status_code : int
        OSQP's status value (``osqp.SolverStatus``: 1 solved, 7 maximum iterations reached, ...); 1 for a
        solve in closed form.
    solved : bool
        True when OSQP reported ``OSQP_SOLVED`` or the solve was in closed form; false means the inputs are the
        previous sequence shifted by one step (last input repeated), or the equilibrium input if there is none
        yet.
    iterations : int
        ADMM iterations used (0 in closed form).
    solve_time_s : float
        Wall time of the vector update plus the solve (s), or of the closed form and its bound check.
    cost : float
        Eq. 13 evaluated on the returned inputs and predicted states.
    """

    first_input: np.ndarray
    input_sequence: np.ndarray
    predicted_states: np.ndarray
    status: str
    status_code: int
    solved: bool
    iterations: int
    solve_time_s: float
    cost: float


def ticks_per_solve(horizon_dt_s: float, tick_s: float) -> int:
    """Ticks between two MPC solves, ``horizon_dt_s / tick_s``: an outer loop solves on every tick that is a
    multiple of it; a ConfigError unless it is an integer >= 1 (within 1e-9; the MPC nodes' models check it)."""
    try:
        return solve_period_ticks(horizon_dt_s, tick_s)
    except ValueError as error:
        raise ConfigError(str(error)) from None


def terminal_weight_matrix(kind: str, state_weights, input_weights, a_d: np.ndarray, b_d: np.ndarray) -> np.ndarray:
    """P_m of Eq. 13: Q (``kind`` 'q') or the DARE solution of (A_d, B_d, Q, R) ('dare'); a ConfigError when the
    Riccati equation has no finite solution."""
    q_diag, r_diag = np.array(state_weights, dtype=float), np.array(input_weights, dtype=float)
    if kind != "dare":
        return np.diag(q_diag)
    try:
        p_term = scipy.linalg.solve_discrete_are(a_d, b_d, np.diag(q_diag), np.diag(r_diag))
    except (np.linalg.LinAlgError, ValueError) as error:  # Q leaves an unstable mode unweighted, ...
        raise ConfigError(
            f"terminal_weight 'dare': the Riccati equation of state_weights {list(state_weights)!r} and "
            f"input_weights {list(input_weights)!r} has no finite solution ({str(error).rstrip('.')}); "
            "weigh the states the inputs move, or use terminal_weight 'q'") from None
    return 0.5 * (p_term + p_term.T)


#: ``MPCResult.status`` of a solve whose unconstrained optimum lay within the bounds (OSQP not called)
CLOSED_FORM_STATUS = "solved in closed form (no bound active)"

#: the longest horizon that ``formulation: auto`` solves condensed: the condensed QP's iterations grow with N
#: (its Hessian's conditioning), and on the paper's model it is the slower beyond about 55 steps
#: (docs/qp_layouts.md)
AUTO_CONDENSED_MAX_STEPS = 50


def uses_condensed_layout(formulation: str, horizon_steps: int) -> bool:
    """Whether ``osqp.formulation`` ('auto', 'condensed' or 'sparse') solves a horizon of N steps condensed."""
    if formulation == "auto":
        return horizon_steps <= AUTO_CONDENSED_MAX_STEPS
    return formulation == "condensed"


def prediction_matrices(a_d: np.ndarray, b_d: np.ndarray, horizon_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Φ and Γ of the batch form of Eq. 14, ``[x_0; ..; x_N] = Φ x_0 + Γ [u_0; ..; u_{N-1}]``.

    Returns
    -------
    phi : ndarray, shape (nx (N + 1), nx)
        ``A_d^k`` in block row k.
    gamma : ndarray, shape (nx (N + 1), nu N)
        ``A_d^(k-1-j) B_d`` in block (k, j) for j < k, zero elsewhere.
    """
    nx, nu = b_d.shape
    n = int(horizon_steps)
    phi = np.empty(((n + 1) * nx, nx))
    gamma = np.zeros(((n + 1) * nx, n * nu))
    power = np.eye(nx)
    for k in range(n + 1):
        phi[k * nx:(k + 1) * nx] = power
        power = a_d @ power
    for k in range(1, n + 1):
        # block row k is block row k - 1 advanced by A_d, plus B_d for the newest input
        gamma[k * nx:(k + 1) * nx, :(k - 1) * nu] = a_d @ gamma[(k - 1) * nx:k * nx, :(k - 1) * nu]
        gamma[k * nx:(k + 1) * nx, (k - 1) * nu:k * nu] = b_d
    return phi, gamma


@dataclass(frozen=True, slots=True)
class CondensedQP:
    """Eq. 13 over ``U = [u_0; ..; u_{N-1}]`` with the states eliminated, ``X = Φ x_0 + Γ U`` (Eq. 14).

    With ``Q̄ = blkdiag(Q, .., Q, P_m)`` and ``R̄ = blkdiag(R, .., R)``, ``J = U'HU + 2 g'U + c`` where
    ``H = Γ'Q̄Γ + R̄``, ``g = G_x x_0 - G_r r`` (``G_r = Γ'Q̄``, ``G_x = Γ'Q̄Φ``, ``r = [r_0; ..; r_N]``) and c
    does not depend on U. H is dense and its conditioning worsens with N, so an ADMM iteration grows with N² and
    the iterations with N: on the paper's model the sparse layout solves faster beyond about 55 steps
    (docs/qp_layouts.md).
    """

    phi: np.ndarray
    gamma: np.ndarray
    hessian: np.ndarray
    state_to_gradient: np.ndarray
    reference_to_gradient: np.ndarray

    @classmethod
    def build(cls, a_d: np.ndarray, b_d: np.ndarray, horizon_steps: int, state_weights,
              terminal_weight: np.ndarray, input_weights) -> CondensedQP:
        n, nx = int(horizon_steps), a_d.shape[0]
        phi, gamma = prediction_matrices(a_d, b_d, n)
        # Γ'Q̄ block-column by block-column: Q̄ is diagonal but for its last block, so it is never formed
        weighted = np.empty((gamma.shape[1], gamma.shape[0]))
        weighted[:, : n * nx] = gamma[: n * nx].T * np.tile(np.asarray(state_weights, dtype=float), n)
        weighted[:, n * nx:] = gamma[n * nx:].T @ terminal_weight
        hessian = weighted @ gamma + np.diag(np.tile(np.asarray(input_weights, dtype=float), n))
        return cls(phi, gamma, 0.5 * (hessian + hessian.T), weighted @ phi, weighted)

    def gradient(self, x0: np.ndarray, reference: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """g of the state ``x0`` and the reference rows ``reference`` (shape (N + 1, nx))."""
        return np.subtract(self.state_to_gradient @ x0, self.reference_to_gradient @ reference.ravel(), out=out)

    def states(self, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """The predicted states ``x_0 .. x_N`` of ``inputs`` (shape (N, nu)), one per row."""
        return (self.phi @ x0 + self.gamma @ inputs.ravel()).reshape(-1, self.phi.shape[1])


@dataclass(frozen=True, slots=True)
class UnconstrainedOptimum:
    """``U* = -H⁻¹ g`` of a :class:`CondensedQP`, the inputs that minimise J without bounds: linear in the state
    and the reference, ``U* = K_x x_0 + K_r r`` with ``K_x = -H⁻¹ G_x`` and ``K_r = H⁻¹ G_r``. When U* lies within
    the bounds it is also the bounded QP's optimum: H is positive definite and no bound is active, so the KKT
    conditions hold with zero multipliers."""

    state_gain: np.ndarray
    reference_gain: np.ndarray

    @classmethod
    def of(cls, qp: CondensedQP) -> UnconstrainedOptimum:
        factor = scipy.linalg.cho_factor(qp.hessian)  # positive definite: R > 0, Q̄ >= 0
        return cls(-scipy.linalg.cho_solve(factor, qp.state_to_gradient),
                   scipy.linalg.cho_solve(factor, qp.reference_to_gradient))

    def __call__(self, x0: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """U* of the state ``x0`` and the reference rows ``reference`` (shape (N + 1, nx)), flat (nu N,)."""
        optimum = self.state_gain @ x0
        optimum += self.reference_gain @ reference.ravel()
        return optimum


class LinearMPC:
    """Reference-tracking linear MPC (paper Eq. 13 subject to Eqs. 14-18) solved by OSQP.

    Parameters
    ----------
    a_d, b_d : ndarray, shape (8, 8) and (8, 3)
        Discrete hover model ``x_{k+1} = A_d x_k + B_d u_k`` (Eq. 14) with ``u = [ΔU1, φ_ref, θ_ref]``.
    horizon_steps : int
        N >= 1 (Section 4.1: 10).
    settings : MPCSettings
    hover_thrust_n, max_thrust_n : float
        U1 at the equilibrium and the thrust limit; with ``settings.min_thrust_n`` they give
        ``min_thrust_n - U1_hover <= ΔU1 <= max_thrust_n - U1_hover`` (Eq. 18).

    Notes
    -----
    Cost (Eq. 13) with ``r_i`` the reference and ``u_i`` the deviation from ``u_eq``::

        J = (x_N - r_N)' P_m (x_N - r_N) + Σ_{i<N} (x_i - r_i)' Q (x_i - r_i) + u_i' R u_i

    OSQP minimises ``½ z'Pz + q'z``: see :meth:`_condensed_layout` and :meth:`_sparse_layout` for the two
    layouts of ``osqp.formulation``. The reported cost is J of the returned (clipped) inputs and their states;
    in the sparse layout, ``P = blkdiag(Q, .., Q, P_m, R, .., R)`` and ``q = -W r`` give
    ``J = 2 (½ z'Pz + q'z) + r'W r`` of OSQP's iterate.
    """

    def __init__(
        self,
        a_d: np.ndarray,
        b_d: np.ndarray,
        horizon_steps: int,
        settings: MPCSettings,
        hover_thrust_n: float,
        max_thrust_n: float,
    ) -> None:
        if (
            isinstance(horizon_steps, bool)
            or not isinstance(horizon_steps, (int, np.integer))
            or horizon_steps < 1
        ):
            raise ConfigError(f"horizon.steps must be an integer >= 1, got {horizon_steps!r}")
        a_d = np.asarray(a_d, dtype=float)
        b_d = np.asarray(b_d, dtype=float)
        nx, nu = len(settings.state_weights), len(settings.input_weights)
        if a_d.shape != (nx, nx) or b_d.shape != (nx, nu):
            raise ConfigError(
                f"MPC model must be A ({nx}, {nx}) and B ({nx}, {nu}), got {a_d.shape} and {b_d.shape}"
            )
        if not (np.isfinite(a_d).all() and np.isfinite(b_d).all()):
            raise ConfigError("MPC model A, B must be finite")
        check_thrust_bounds(settings.min_thrust_n, max_thrust_n, hover_thrust_n)
        n = int(horizon_steps)
        self.horizon_steps = n
        self.settings = settings
        self.a_d, self.b_d = a_d.copy(), b_d.copy()
        self._nx, self._nu = nx, nu
        q_diag = np.array(settings.state_weights)
        r_diag = np.array(settings.input_weights)
        self.terminal_weight_matrix = terminal_weight_matrix(settings.terminal_weight, settings.state_weights,
                                                             settings.input_weights, a_d, b_d)
        self.input_lower = np.array(
            [
                settings.min_thrust_n - hover_thrust_n,
                settings.roll_bounds_rad[0],
                settings.pitch_bounds_rad[0],
            ]
        )
        self.input_upper = np.array(
            [max_thrust_n - hover_thrust_n, settings.roll_bounds_rad[1], settings.pitch_bounds_rad[1]]
        )

        self._condensed = uses_condensed_layout(settings.osqp.formulation, n)
        if self._condensed:
            p_matrix, a_con = self._condensed_layout(q_diag, r_diag)
        else:
            p_matrix, a_con = self._sparse_layout(q_diag, r_diag)
        self._w_stages, self._w_inputs = np.tile(q_diag, n), np.tile(r_diag, n)  # Q, R of every step, flat
        # the closed form needs the condensed QP's dense gains, (nu N) x (nx (N + 1)), which the long horizons of
        # the sparse layout never build: a node builds its loop inside a tick when a parameter changes
        self._closed_form = (UnconstrainedOptimum.of(self._condensed_qp)
                             if self._condensed and settings.osqp.try_unconstrained_first else None)
        self._solver = osqp.OSQP()
        s = settings.osqp
        self._solver.setup(
            p_matrix,
            self._q,
            a_con,
            self._lower,
            self._upper,
            verbose=False,
            eps_abs=s.eps_abs,
            eps_rel=s.eps_rel,
            max_iter=s.max_iter,
            check_termination=s.check_termination,
            polishing=s.polishing,
            warm_starting=s.warm_starting,
            # OSQP's default (interval 0) adapts rho after a fraction of the measured setup *time*, which
            # makes solves depend on machine load; a fixed iteration interval keeps runs bit-repeatable
            adaptive_rho_interval=25,
        )
        self._previous_inputs: np.ndarray | None = None
        self.last_result: MPCResult | None = None

    def _condensed_layout(self, q_diag: np.ndarray, r_diag: np.ndarray) -> tuple[sparse.csc_matrix, sparse.csc_matrix]:
        """P and A of the condensed QP (:class:`CondensedQP`): OSQP's ``½ U'HU + g'U`` is Eq. 13's J / 2 up
        to a constant; the constraint rows are the bounds ``u_min <= u_k <= u_max``. Sets the QP's vectors
        ``_q``, ``_lower``, ``_upper`` and ``_condensed_qp``."""
        n, nu = self.horizon_steps, self._nu
        self._condensed_qp = CondensedQP.build(self.a_d, self.b_d, n, q_diag, self.terminal_weight_matrix, r_diag)
        self._lower = np.tile(self.input_lower, n)
        self._upper = np.tile(self.input_upper, n)
        self._q = np.zeros(n * nu)
        return sparse.csc_matrix(np.triu(self._condensed_qp.hessian)), sparse.eye(n * nu, format="csc")

    def _sparse_layout(self, q_diag: np.ndarray, r_diag: np.ndarray) -> tuple[sparse.csc_matrix, sparse.csc_matrix]:
        """P and A of the sparse QP, decision vector ``z = [x_0, .., x_N, u_0, .., u_{N-1}]``.

        Constraint rows: ``nx (N+1)`` equalities ``-x_0 = -x_init`` and ``A x_k + B u_k - x_{k+1} = 0``
        (``l = u``), then ``nu N`` bounds ``u_min <= u_k <= u_max``. Sets the QP's vectors ``_q``, ``_lower``,
        ``_upper``, the state weights ``_w_state`` that ``q`` takes and ``_n_x_vars``.
        """
        n, nx, nu = self.horizon_steps, self._nx, self._nu
        a_d, b_d = self.a_d, self.b_d
        self._n_x_vars = nx * (n + 1)
        p_matrix = sparse.block_diag(
            [
                sparse.kron(sparse.eye(n), sparse.diags(q_diag)),
                sparse.csc_matrix(self.terminal_weight_matrix),
                sparse.kron(sparse.eye(n), sparse.diags(r_diag)),
            ],
            format="csc",
        )
        a_x = sparse.kron(sparse.eye(n + 1), -sparse.eye(nx)) + sparse.kron(sparse.eye(n + 1, k=-1), a_d)
        b_u = sparse.kron(sparse.vstack([sparse.csc_matrix((1, n)), sparse.eye(n)]), b_d)
        a_eq = sparse.hstack([a_x, b_u])
        a_ineq = sparse.hstack([sparse.csc_matrix((nu * n, self._n_x_vars)), sparse.eye(nu * n)])
        a_con = sparse.vstack([a_eq, a_ineq], format="csc")
        self._lower = np.concatenate([np.zeros(self._n_x_vars), np.tile(self.input_lower, n)])
        self._upper = np.concatenate([np.zeros(self._n_x_vars), np.tile(self.input_upper, n)])
        self._q = np.zeros(self._n_x_vars + nu * n)
        self._w_state = q_diag
        return p_matrix, a_con

    def set_max_iter(self, max_iter: int) -> None:
        """Change the OSQP iteration limit at run time (a parameter update; also used to force failures)."""
        if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
            raise ConfigError(f"osqp.max_iter must be an integer >= 1, got {max_iter!r}")
        self._solver.update_settings(max_iter=max_iter)

    def reset(self) -> None:
        """Forget the previous solution (the fallback of the next failed solve is then the equilibrium)."""
        self._previous_inputs = None
        self.last_result = None
        self._solver.warm_start(x=np.zeros(self._q.size), y=np.zeros(self._lower.size))

    def solve(self, x0: np.ndarray, reference: np.ndarray) -> MPCResult:
        """Solve Eq. 13 from state ``x0`` toward ``reference``.

        Parameters
        ----------
        x0 : ndarray, shape (8,)
            Current (estimated) planar state.
        reference : ndarray, shape (N + 1, 8)
            Desired planar states ``x*_0 .. x*_N`` at the MPC steps.

        Returns
        -------
        MPCResult
            Never contains NaN: on any status other than ``OSQP_SOLVED`` the previous input sequence is
            shifted by one step (or the equilibrium input is used) and rolled out from ``x0``. A SIGINT that
            interrupted the solve (status ``interrupted``) is raised again once the result is built, for the
            handler in force (a node's stop request; Python's default raises KeyboardInterrupt here).

        Raises
        ------
        InputError
            If ``x0`` or ``reference`` has the wrong shape or a non-finite entry.
        """
        n, nx, nu = self.horizon_steps, self._nx, self._nu
        x0 = np.asarray(x0, dtype=float)
        reference = np.asarray(reference, dtype=float)
        if x0.shape != (nx,) or not np.isfinite(x0).all():
            raise InputError(f"MPC state must be {nx} finite floats, got {x0!r}")
        if reference.shape != (n + 1, nx) or not np.isfinite(reference).all():
            raise InputError(
                f"MPC reference must be finite with shape {(n + 1, nx)}, got shape {reference.shape}"
            )
        start = time.perf_counter()
        if self._closed_form is not None:
            optimum = self._closed_form(x0, reference)
            # the condensed QP's constraint rows are the bounds alone: l and u are the bounds of every step
            if (optimum >= self._lower).all() and (optimum <= self._upper).all():
                elapsed = time.perf_counter() - start
                inputs = optimum.reshape(n, nu)
                states = self._condensed_qp.states(x0, inputs)
                return self._result(inputs, states, self._cost(states, inputs, reference), CLOSED_FORM_STATUS,
                                    osqp.SolverStatus.OSQP_SOLVED, True, 0, elapsed)
        previous = self.last_result
        if previous is not None and previous.status == CLOSED_FORM_STATUS and self.settings.osqp.warm_starting:
            # OSQP's own iterate is older than the previous plan: start from that plan, as after a solve of its own;
            # its multipliers are zero, since no bound was active (the condensed QP's only constraints)
            self._solver.warm_start(x=previous.input_sequence.ravel(), y=np.zeros(self._lower.size))
        q = self._q
        if self._condensed:
            self._condensed_qp.gradient(x0, reference, out=q)
            self._solver.update(q=q)
        else:
            q[: nx * n] = -(reference[:n] * self._w_state).ravel()
            q[nx * n : self._n_x_vars] = -(self.terminal_weight_matrix @ reference[n])
            self._lower[:nx] = -x0
            self._upper[:nx] = -x0
            self._solver.update(q=q, l=self._lower, u=self._upper)
        res = self._solver.solve(raise_error=False)
        elapsed = time.perf_counter() - start
        info = res.info
        solved = info.status_val == osqp.SolverStatus.OSQP_SOLVED and np.isfinite(res.x).all()
        if solved and self._condensed:
            # ADMM meets the bounds only to the primal tolerance (~eps_abs + eps_rel |z|, 2e-7 here): clip so
            # the applied input respects Eqs. 16-18 exactly, and predict the states of the clipped inputs
            inputs = np.clip(res.x.reshape(n, nu), self.input_lower, self.input_upper)
            states = self._condensed_qp.states(x0, inputs)
            cost = self._cost(states, inputs, reference)
        elif solved:
            z = res.x
            states = z[: self._n_x_vars].reshape(n + 1, nx).copy()
            inputs = np.clip(z[self._n_x_vars :].reshape(n, nu), self.input_lower, self.input_upper)
            stages = reference[:n].ravel()
            cost = (
                2.0 * info.obj_val
                + float(self._w_stages @ np.square(stages))
                + float(reference[n] @ self.terminal_weight_matrix @ reference[n])
            )
        else:
            if self._previous_inputs is None:
                inputs = np.zeros((n, nu))
            else:
                inputs = np.vstack([self._previous_inputs[1:], self._previous_inputs[-1:]])
            inputs = np.clip(inputs, self.input_lower, self.input_upper)
            states = self._rollout(x0, inputs)
            cost = self._cost(states, inputs, reference)
            # the last ADMM iterate may be poor (or NaN): restart the next solve from the fallback plan
            plan = inputs.ravel() if self._condensed else np.concatenate([states.ravel(), inputs.ravel()])
            self._solver.warm_start(x=plan, y=np.zeros(self._lower.size))
        result = self._result(inputs, states, cost, str(info.status), info.status_val, solved, info.iter, elapsed)
        if info.status_val == osqp.SolverStatus.OSQP_SIGINT or _osqp_took_sigint():
            # OSQP's wheel is built with its interrupt listener: during a solve it takes SIGINT for itself and then
            # puts the previous handler back, so a Ctrl-C that landed in a solve never reached that handler and the
            # node kept running. Deliver it now, once the result is whole. The listener is checked once per
            # iteration, so a SIGINT after the last check (the solve converging) leaves the status 'solved': OSQP's
            # own flag still records it.
            signal.raise_signal(signal.SIGINT)
        return result

    def _result(self, inputs: np.ndarray, states: np.ndarray, cost: float, status: str, status_code: int,
                solved: bool, iterations: int, elapsed: float) -> MPCResult:
        """The solve's MPCResult, kept as ``last_result``; its inputs are the next fallback's plan."""
        self._previous_inputs = inputs
        self.last_result = MPCResult(
            first_input=inputs[0].copy(),
            input_sequence=inputs,
            predicted_states=states,
            status=status,
            status_code=int(status_code),
            solved=bool(solved),
            iterations=int(iterations),
            solve_time_s=elapsed,
            cost=float(cost),
        )
        return self.last_result

    def _rollout(self, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        states = np.empty((self.horizon_steps + 1, self._nx))
        states[0] = x0
        for k in range(self.horizon_steps):
            states[k + 1] = self.a_d @ states[k] + self.b_d @ inputs[k]
        return states

    def _cost(self, states: np.ndarray, inputs: np.ndarray, reference: np.ndarray) -> float:
        """Eq. 13 for a given plan."""
        n = self.horizon_steps
        err = states - reference
        stage = err[:n].ravel()
        terminal = err[n]
        effort = inputs.ravel()
        return float(stage @ (self._w_stages * stage) + terminal @ self.terminal_weight_matrix @ terminal
                     + effort @ (self._w_inputs * effort))
