"""The two outer loops behind one interface (paper Figs. 3, 4): MPC + estimator, and the PD-PD position loop.

Both are called once per tick (architecture.md, "One tick", step 3) with the same arguments and return the
:class:`AttitudeSetpoint` the inner :class:`~quadpend_control.controllers.pd_attitude.AttitudePD` tracks.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

from quadpend_control.controllers.lateral import LateralHold
from quadpend_control.controllers.pd_position import PositionPD
from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_control.settings import LateralHoldSettings, MpcNodeParameters, PositionPDSettings
from quadpend_sim.errors import OuterLoopError
from quadpend_sim.guards import EstimatorGuard
from quadpend_sim.settings.schema import VehicleParams, require_tick_s

if TYPE_CHECKING:  # the MPC's modules import OSQP, scipy and filterpy: only MPCOuterLoop loads them
    from quadpend_control.controllers.estimator import PerfectEstimator, PlanarKalmanFilter
    from quadpend_control.controllers.mpc import MPCResult, MPCSettings


def build_failure(name: str, error: Exception) -> OuterLoopError:
    """The one-line error of an outer loop whose build raised ``error`` (not a ConfigError: that names its value)."""
    return OuterLoopError(f"outer loop {name!r} could not be built: {type(error).__name__}: {error}")


def step_failure(name: str, tick: int, error: Exception) -> OuterLoopError:
    """The one-line error of an outer loop whose step raised ``error`` at ``tick``."""
    return OuterLoopError(f"outer loop {name!r} raised in its step at tick {tick}: {type(error).__name__}: {error}")


def bad_setpoint(name: str, tick: int, setpoint: object) -> OuterLoopError:
    """The one-line error of an outer loop whose step returned ``setpoint``, not an AttitudeSetpoint."""
    return OuterLoopError(f"outer loop {name!r} returned {type(setpoint).__name__} {setpoint!r:.80} from its step at "
                          f"tick {tick}; a step returns a quadpend_control.controllers.setpoint.AttitudeSetpoint")


class OuterLoop(Protocol):
    """What the headless runner and the outer-loop nodes call every tick."""

    def step(
        self,
        tick: int,
        measurement: np.ndarray,
        reference_horizon: np.ndarray,
        reference_accel_m_s2: np.ndarray,
    ) -> AttitudeSetpoint:
        """Setpoint for tick ``tick`` from the measurement and the reference (see the implementations)."""
        ...

    def reset(self) -> None:
        """Return to the state after construction."""
        ...


class MPCOuterLoop:
    """Estimator + linear MPC with a zero-order hold at dt_mpc (paper §3.1, Fig. 3).

    Parameters
    ----------
    params : VehicleParams
    settings : MPCSettings
    tick_s : float
        Period of :meth:`step` calls (s), the shared ``tick_s`` (0.01 s).
    horizon_steps : int
        N (``horizon.steps``, 10).
    horizon_dt_s : float
        MPC step dt_mpc (``horizon.dt_s``, 0.1 s); must be an integer multiple of ``tick_s``.
    guard : EstimatorGuard, optional
        Kalman consistency guard: when it trips after a solve, the estimator is re-initialised and
        restarts from the measurement at the next solve (``estimator_reset`` says so for that step).
    lateral : LateralHoldSettings, optional
        Gains of the y hold through the roll setpoint (``lateral.*``); None leaves roll at the MPC's
        ``φ_ref`` (y open-loop, the paper's planar MPC).

    Notes
    -----
    The MPC solves on every tick that is a multiple of ``round(dt_mpc / tick)`` (tick 0 solves; so does the
    first call after construction or :meth:`reset`, whatever its tick) and the setpoint is held in between,
    so a non-solve tick only returns the stored object. The estimator runs on the solve ticks only, with
    the input held during the elapsed MPC step. The setpoint carries ``thrust = U1_hover + ΔU1`` (vertical
    component; the inner loop adds the tilt compensation), ``roll = φ_ref``, ``pitch = θ_ref``, yaw 0 and
    no z reference. With ``lateral`` the roll is the y hold's instead, recomputed every tick.
    """

    uses_preview = True  # reads the whole reference horizon on its solve ticks

    def __init__(
        self,
        params: VehicleParams,
        settings: MPCSettings,
        tick_s: float,
        horizon_steps: int,
        horizon_dt_s: float,
        guard: EstimatorGuard | None = None,
        lateral: LateralHoldSettings | None = None,
    ) -> None:
        require_tick_s(tick_s)
        from quadpend_control.controllers.estimator import PerfectEstimator, PlanarKalmanFilter
        from quadpend_control.controllers.linearize import discretize_zoh, linearize_hover
        from quadpend_control.controllers.mpc import LinearMPC, ticks_per_solve

        a, b = linearize_hover(params)
        a_d, b_d = discretize_zoh(a, b, horizon_dt_s)
        self.steps_per_solve = ticks_per_solve(horizon_dt_s, tick_s)
        filter_model = discretize_zoh(a, b, tick_s) if settings.kalman.rate == "tick" else (a_d, b_d)
        self.params = params
        self.settings = settings
        self.horizon_steps = int(horizon_steps)
        self.model = (a_d, b_d)
        self.mpc = LinearMPC(a_d, b_d, horizon_steps, settings, params.hover_thrust_n, params.max_thrust_n)
        self.estimator: PlanarKalmanFilter | PerfectEstimator
        if settings.estimator == "kalman":
            self.estimator = PlanarKalmanFilter(*filter_model, settings.kalman)
        else:
            self.estimator = PerfectEstimator()
        self._filter_every_tick = self.estimator.runs_every_tick
        self._hover_thrust = params.hover_thrust_n
        self.lateral = None if lateral is None else LateralHold(lateral, params)
        self._applied = np.zeros(3)
        self._filter_input = np.zeros(3)
        self._setpoint: AttitudeSetpoint | None = None
        self.estimate = np.zeros(8)
        self.last_result: MPCResult | None = None
        self.guard = guard
        self.estimator_reset = False
        self._nis = 0.0

    @classmethod
    def from_settings(cls, settings: MpcNodeParameters) -> MPCOuterLoop:
        """The loop mpc_node flies, headless or in the graph: ``settings``' vehicle, tick, horizon, Kalman guard and
        y hold."""
        return cls(settings.vehicle, settings, settings.tick_s, settings.horizon.steps, settings.horizon.dt_s,
                   EstimatorGuard(settings), lateral=settings.lateral)

    def reset(self) -> None:
        """Forget the estimate, the previous plan and the held setpoint."""
        self.estimator.reset()
        self.mpc.reset()
        self._applied = np.zeros(3)
        self._filter_input = np.zeros(3)
        self._setpoint = None
        self.estimate = np.zeros(8)
        self.last_result = None
        self.estimator_reset = False
        self._nis = 0.0

    @property
    def nis(self) -> float:
        """Normalised innovation squared of the last estimator update (0 for the perfect estimator)."""
        return self._nis

    def step(
        self,
        tick: int,
        measurement: np.ndarray,
        reference_horizon: np.ndarray,
        reference_accel_m_s2: np.ndarray,
    ) -> AttitudeSetpoint:
        """Setpoint for ``tick``; solves the MPC on solve ticks, else returns the held setpoint.

        Parameters
        ----------
        tick : int
            Tick index k (t = k tick_s).
        measurement : ndarray, shape (16,)
        reference_horizon : ndarray, shape (N + 1, 8)
            Planar references at ``t_k + i dt_mpc``, i = 0..N.
        reference_accel_m_s2 : ndarray, shape (2,)
            Unused (the MPC plans its own accelerations); accepted for the common interface.
        """
        estimator = self.estimator
        held = self._setpoint
        if held is not None and tick % self.steps_per_solve != 0:
            if self._filter_every_tick:
                self.estimate = estimator.step(measurement, self._filter_input)
                self._nis = estimator.nis
                self._filter_input = estimator.model_input(self._applied, measurement)
            if self.lateral is None:
                return held
            return self._with_lateral_roll(held, measurement)
        estimate = estimator.step(measurement, self._filter_input)
        self._nis = estimator.nis
        result = self.mpc.solve(estimate, reference_horizon)
        # a filter that keeps rejecting the measurements feeds the MPC a wrong x0 for good: restart it at the
        # next solve from the measurement (this solve's setpoint stays in force until then)
        self.estimator_reset = self.guard is not None and self.guard.update(self._nis)
        if self.estimator_reset:
            self.estimator.reset()
        u = result.first_input
        self._applied = u
        self._filter_input = estimator.model_input(u, measurement)
        self.estimate = estimate
        self.last_result = result
        self._setpoint = AttitudeSetpoint(
            thrust_n=self._hover_thrust + float(u[0]),
            roll_rad=float(u[1]),
            pitch_rad=float(u[2]),
            yaw_rad=0.0,
            has_z_reference=False,
            z_ref_m=0.0,
            z_rate_ref_m_s=0.0,
            z_accel_ref_m_s2=0.0,
        )
        return self._setpoint if self.lateral is None else self._with_lateral_roll(self._setpoint, measurement)

    def _with_lateral_roll(self, setpoint: AttitudeSetpoint, measurement: np.ndarray) -> AttitudeSetpoint:
        """The held setpoint with this tick's y-hold roll (what a hold tick costs with ``lateral``)."""
        thrust = setpoint.thrust_n
        return AttitudeSetpoint(thrust, self.lateral.roll(measurement, thrust), setpoint.pitch_rad,
                                0.0, False, 0.0, 0.0, 0.0)


class PDOuterLoop:
    """PD-PD position loop (paper §3.2, Fig. 4) behind the :class:`OuterLoop` interface.

    Parameters
    ----------
    params : VehicleParams
    settings : PositionPDSettings
    tick_s : float
        Period of :meth:`step` calls (s).
    """

    uses_preview = False  # row 0 only, every tick

    def __init__(self, params: VehicleParams, settings: PositionPDSettings, tick_s: float) -> None:
        self.settings = settings
        self.controller = PositionPD(settings, params, tick_s)

    def reset(self) -> None:
        """Forget the previous position sample."""
        self.controller.reset()

    def step(
        self,
        tick: int,
        measurement: np.ndarray,
        reference_horizon: np.ndarray,
        reference_accel_m_s2: np.ndarray,
    ) -> AttitudeSetpoint:
        """Setpoint for this tick from row 0 of ``reference_horizon`` and ``[ẍ_d, z̈_d]``; runs every tick."""
        return self.controller.step(measurement, reference_horizon[0], reference_accel_m_s2)
