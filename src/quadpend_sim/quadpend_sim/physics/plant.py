"""The simulated plant: rotor allocation, optional motor lag and wind, and fixed-step integration per tick.

One call of :meth:`Plant.step` advances the state over ``[t_k, t_k + dt]`` with the command held constant
(zero-order hold, docs/architecture.md "One tick", step 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from quadpend_sim.physics.dynamics import (
    STATE_SIZE,
    LinkForces,
    StateIndex,
    _constants,
    _derivative_list,
    link_forces_from_derivative,
)
from quadpend_sim.errors import DivergenceError, InputError
from quadpend_sim.physics.integrators import euler_step_list, rk4_step_list
from quadpend_sim.settings.schema import PlantSettings, VehicleParams, WindSettings
from quadpend_sim.physics.rotors import RotorAllocator

_INPUT_NAMES = ("U1", "U2", "U3", "U4")


class WindModel:
    """Deterministic horizontal wind forces on (quadrotor, m1, m2): constant plus a unit-RMS gust signal.

    ``F_i(t) = (mean_i + amplitude_i g(t)) [cos a, sin a]`` with
    ``g(t) = sum_k sqrt(2/K) sin(2 pi f_k t + phi_k)``; ``f_k`` log-uniform in
    ``[gust_min_frequency_hz, gust_max_frequency_hz]`` and ``phi_k`` uniform, both drawn
    once from ``numpy.random.default_rng(seed)`` so a run is reproducible.
    """

    def __init__(self, settings: WindSettings) -> None:
        self.settings = settings
        rng = np.random.default_rng(settings.seed)
        k = settings.gust_components
        low, high = math.log(settings.gust_min_frequency_hz), math.log(settings.gust_max_frequency_hz)
        self._omega = (2.0 * math.pi * np.exp(rng.uniform(low, high, k))).tolist()
        self._phase = rng.uniform(0.0, 2.0 * math.pi, k).tolist()
        self._weight = math.sqrt(2.0 / k)
        self._cos = math.cos(settings.direction_rad)
        self._sin = math.sin(settings.direction_rad)
        self._mean = (settings.quad_mean_force_n, settings.mass1_mean_force_n, settings.mass2_mean_force_n)
        self._amplitude = (
            settings.quad_gust_amplitude_n,
            settings.mass1_gust_amplitude_n,
            settings.mass2_gust_amplitude_n,
        )

    def gust(self, t_s: float) -> float:
        """The unit-RMS gust signal g(t) (dimensionless)."""
        return self._weight * sum(
            math.sin(w * t_s + p) for w, p in zip(self._omega, self._phase, strict=True)
        )

    def forces_list(self, t_s: float) -> list[list[float]]:
        """Forces at ``t_s`` as nested lists (rows quad, m1, m2; columns world x, y) (N)."""
        g = self.gust(t_s)
        out = []
        for mean, amplitude in zip(self._mean, self._amplitude, strict=True):
            f = mean + amplitude * g
            out.append([f * self._cos, f * self._sin])
        return out

    def forces(self, t_s: float) -> np.ndarray:
        """Forces at ``t_s``, shape (3, 2) (N)."""
        return np.array(self.forces_list(t_s))


@dataclass(frozen=True)
class StepResult:
    """What one :meth:`Plant.step` applied, all at the start ``t_k`` of the step.

    Attributes
    ----------
    time_s : float
        ``t_k``.
    applied_inputs : ndarray, shape (4,)
        ``U`` acting on the body at ``t_k`` (after allocation and saturation; with motor lag the rotor-state
        ``U``, which then moves toward ``allocated_inputs`` during the step).
    allocated_inputs : ndarray, shape (4,)
        ``U`` of the clipped allocation of the command (equals ``applied_inputs`` without motor lag).
    rotor_speeds_sq : ndarray, shape (4,)
        Squared rotor speeds at ``t_k`` (rad^2/s^2).
    saturated : bool
        The allocation clipped the command.
    link_forces : LinkForces
        Link forces and tensions at ``t_k`` (sign conventions in :class:`quadpend_sim.physics.dynamics.LinkForces`),
        computed on first access from the step's first derivative evaluation (no second solve).
    """

    time_s: float
    applied_inputs: np.ndarray
    allocated_inputs: np.ndarray
    rotor_speeds_sq: np.ndarray
    saturated: bool
    _state: list = field(repr=False)
    _derivative: list = field(repr=False)
    _params: VehicleParams = field(repr=False)
    _wind_forces: list | None = field(repr=False)

    @cached_property
    def link_forces(self) -> LinkForces:
        return link_forces_from_derivative(
            np.array(self._state), np.array(self._derivative), self._params, self._wind_forces
        )


class Plant:
    """Quadrotor + double pendulum integrated tick by tick.

    Parameters
    ----------
    params : VehicleParams
    settings : PlantSettings
        ``integrator = 'rk4'`` takes ``rk4_substeps`` RK4 steps per tick; ``'euler'`` takes one explicit Euler
        step per tick (the paper's scheme at 0.01 s).
    initial_state : array_like, shape (16,)
        Layout :class:`quadpend_sim.physics.dynamics.StateIndex`.
    wind : WindSettings, optional
        Wind forces when given and ``enabled``.

    Notes
    -----
    The rotors start at the hover allocation ``U = [M_tot g, 0, 0, 0]`` (matters only with lag). With lag
    ``tau > 0`` the rotor state follows ``d(O^2)/dt = (O^2_alloc - O^2) / tau`` exactly within the step
    (``O^2(s) = O^2_alloc + (O^2_k - O^2_alloc) exp(-s / tau)``, linear in ``U`` as well).
    """

    def __init__(
        self,
        params: VehicleParams,
        settings: PlantSettings,
        initial_state: np.ndarray,
        wind: WindSettings | None = None,
    ) -> None:
        self.params = params
        self.settings = settings
        self._consts = _constants(params)
        self._allocator = RotorAllocator(params)
        self._wind = WindModel(wind) if wind is not None and wind.enabled else None
        self._tau_s = params.motor_time_constant_s
        self._euler = settings.integrator == "euler"
        self._substeps = 1 if self._euler else settings.rk4_substeps
        self.reset(initial_state)

    def reset(self, state: np.ndarray) -> None:
        """Set the state, time 0, and the rotors to the hover allocation."""
        self._state = _checked_state(state)
        self._time_s = 0.0
        hover = self._allocator.allocate(np.array([self.params.hover_thrust_n, 0.0, 0.0, 0.0]))
        self._rotor_sq = hover.rotor_speeds_sq
        self._rotor_inputs = hover.applied_inputs

    @property
    def state(self) -> np.ndarray:
        """Copy of the current 16-element state (kept internally as a list of floats for speed)."""
        return np.array(self._state)

    @property
    def time_s(self) -> float:
        """Simulated time since the last reset (s)."""
        return self._time_s

    @property
    def rotor_speeds_sq(self) -> np.ndarray:
        """Copy of the squared rotor speeds (rad^2/s^2): the lagged rotor state, or the last allocation."""
        return np.array(self._rotor_sq)

    @property
    def rotor_inputs(self) -> np.ndarray:
        """``U`` of the current rotor speeds: what acts on the body at :attr:`time_s` (N, N m, N m, N m)."""
        return np.array(self._rotor_inputs)

    def wind_forces(self, t_s: float) -> np.ndarray | None:
        """Wind forces at ``t_s``, shape (3, 2) (rows quad, m1, m2; columns x, y) (N); None without wind."""
        return None if self._wind is None else self._wind.forces(t_s)

    def step(self, commanded_inputs: np.ndarray, dt_s: float) -> StepResult:
        """Advance by ``dt_s`` holding ``commanded_inputs = [U1, U2, U3, U4]`` (N, N m, N m, N m).

        Raises
        ------
        InputError
            A non-finite or wrongly shaped command, or a non-positive / non-finite ``dt_s`` (nothing changes).
        DivergenceError
            The integrated state is not finite.
        """
        command = np.asarray(commanded_inputs, dtype=float)
        if command.shape != (4,):
            raise InputError(f"commanded_inputs must have shape (4,), got {command.shape}")
        values = command.tolist()
        for name, value in zip(_INPUT_NAMES, values, strict=True):
            if not math.isfinite(value):
                raise InputError(f"commanded_inputs {name} must be finite, got {value!r}")
        try:
            dt_s = float(dt_s)
        except (TypeError, ValueError):
            raise InputError(f"dt_s must be a finite number > 0, got {dt_s!r}") from None
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise InputError(f"dt_s must be a finite number > 0, got {dt_s!r}")

        allocation = self._allocator.allocate(command)
        t0 = self._time_s
        consts = self._consts
        wind = self._wind
        lag = self._tau_s > 0.0
        if lag:
            u_start = self._rotor_inputs
            rotor_start = self._rotor_sq
            target = allocation.applied_inputs.tolist()
            offset = (u_start - allocation.applied_inputs).tolist()
            inv_tau = 1.0 / self._tau_s
        else:
            u_start = allocation.applied_inputs
            rotor_start = allocation.rotor_speeds_sq
        u_const = u_start.tolist()

        def derivative(t_s: float, x: list) -> list:
            if lag:
                decay = math.exp(-(t_s - t0) * inv_tau)
                u = [a + b * decay for a, b in zip(target, offset, strict=True)]
            else:
                u = u_const
            return _derivative_list(x, u, consts, wind.forces_list(t_s) if wind is not None else None)

        x = self._state
        k1 = derivative(t0, x)
        start_state = x
        if self._euler:
            x = euler_step_list(derivative, t0, x, dt_s, k1)
        else:
            h = dt_s / self._substeps
            x = rk4_step_list(derivative, t0, x, h, k1)
            for i in range(1, self._substeps):
                x = rk4_step_list(derivative, t0 + i * h, x, h)
        if not math.isfinite(sum(x)):  # any NaN or Inf makes the sum non-finite
            bad = [StateIndex(i).name for i, v in enumerate(x) if not math.isfinite(v)]
            raise DivergenceError(
                f"plant state became non-finite at t = {t0 + dt_s:.6g} s in {', '.join(bad)}"
            )

        if lag:
            decay = math.exp(-dt_s * inv_tau)
            self._rotor_sq = allocation.rotor_speeds_sq + (rotor_start - allocation.rotor_speeds_sq) * decay
            self._rotor_inputs = allocation.applied_inputs + (u_start - allocation.applied_inputs) * decay
        else:
            self._rotor_sq = allocation.rotor_speeds_sq
            self._rotor_inputs = allocation.applied_inputs
        self._state = x
        self._time_s = t0 + dt_s
        return StepResult(
            time_s=t0,
            applied_inputs=u_start,
            allocated_inputs=allocation.applied_inputs,
            rotor_speeds_sq=rotor_start,
            saturated=allocation.saturated,
            _state=start_state,
            _derivative=k1,
            _params=self.params,
            _wind_forces=wind.forces_list(t0) if wind is not None else None,
        )


def _checked_state(state: np.ndarray) -> list:
    x = np.array(state, dtype=float)
    if x.shape != (STATE_SIZE,):
        raise InputError(f"state must have shape ({STATE_SIZE},), got {x.shape}")
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"state {StateIndex(i).name} must be finite, got {float(x[i])!r}")
    return x.tolist()
