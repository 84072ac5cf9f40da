"""The simulated plant: rotor allocation, optional motor lag and wind, and fixed-step integration per tick.

One call of :meth:`Plant.step` advances the state over ``[t_k, t_k + dt]`` with the command held constant
(zero-order hold, docs/architecture.md "One tick", step 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from quadpend_sim.errors import DivergenceError, InputError
from quadpend_sim.physics import kernels, layout
from quadpend_sim.physics.dynamics import (
    STATE_SIZE,
    LinkForces,
    StateIndex,
    constants_vector,
    link_forces_from_derivative,
)
from quadpend_sim.physics.rotors import RotorAllocator
from quadpend_sim.settings.schema import PlantSettings, VehicleParams, WindSettings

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

        #: the model in the layout of ``kernels.wind_forces_into``, which the plant evaluates per RK4 stage
        self.packed = np.array([self._weight, self._cos, self._sin, *self._mean, *self._amplitude,
                                *self._omega, *self._phase])

    def gust(self, t_s: float) -> float:
        """The unit-RMS gust signal g(t) (dimensionless; evaluated in Python, the check of the kernel)."""
        return self._weight * sum(
            math.sin(w * t_s + p) for w, p in zip(self._omega, self._phase, strict=True)
        )

    def forces(self, t_s: float) -> np.ndarray:
        """Forces at ``t_s``, shape (3, 2) (rows quad, m1, m2; columns world x, y) (N)."""
        out = np.empty(6)
        kernels.wind_forces_into(self.packed, float(t_s), out)
        return out.reshape(3, 2)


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
    _state: np.ndarray = field(repr=False)
    _derivative: np.ndarray = field(repr=False)
    _params: VehicleParams = field(repr=False)
    _wind_forces: np.ndarray | None = field(repr=False)

    @cached_property
    def link_forces(self) -> LinkForces:
        return link_forces_from_derivative(self._state, self._derivative, self._params, self._wind_forces)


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
    thrust_coefficient_scale : float
        Model mismatch of the rotors (``plant_overrides.thrust_coefficient_scale``, docs/physics.md,
        section 9): the command is allocated with ``params``' nominal ``b`` and per-rotor limit, and the
        rotors give ``scale * b`` of thrust per ``O^2``; 1 is the nominal rotor.

    Notes
    -----
    The rotors start at the speeds that hold the plant's weight, ``U = [M_tot g, 0, 0, 0]`` at the rotors'
    thrust coefficient (matters only with lag, or for the inputs reported before the first step). With lag
    ``tau > 0`` the rotor state follows ``d(O^2)/dt = (O^2_alloc - O^2) / tau`` exactly within the step
    (``O^2(s) = O^2_alloc + (O^2_k - O^2_alloc) exp(-s / tau)``, linear in ``U`` as well).
    """

    def __init__(
        self,
        params: VehicleParams,
        settings: PlantSettings,
        initial_state: np.ndarray,
        wind: WindSettings | None = None,
        thrust_coefficient_scale: float = 1.0,
    ) -> None:
        self.params = params
        self.settings = settings
        self.thrust_coefficient_scale = thrust_coefficient_scale
        self._allocator = RotorAllocator(params, thrust_coefficient_scale)
        self._wind = WindModel(wind) if wind is not None and wind.enabled else None
        self._wind_packed = self._wind.packed if self._wind is not None else np.empty(0)
        euler = settings.integrator == "euler"
        # the plant's whole state, updated in place by kernels.plant_step (no per-tick allocation); the
        # attributes below are views of it
        self._buf = layout.new_plant_buffer(constants_vector(params), self._allocator.packed,
                                             1 if euler else int(settings.rk4_substeps), euler)
        buf = self._buf
        self._state = buf[layout.ROW_STATE, :STATE_SIZE]
        self._rotor_sq = buf[layout.ROW_ROTOR_STATE, 0:4]
        self._rotor_inputs = buf[layout.ROW_ROTOR_STATE, 4:8]
        self._allocation = buf[layout.ROW_ROTOR_STATE, 8:16]
        self._work = buf[layout.ROW_WORK:layout.ROW_WORK + layout.WORK_ROWS, :STATE_SIZE]
        self._link = buf[layout.ROW_LINK, :layout.LINK_SIZE]
        self.reset(initial_state)

    def reset(self, state: np.ndarray) -> None:
        """Set the state, time 0, and the rotors to the speeds whose thrust holds the plant's weight."""
        self._state[:] = _checked_state(state)
        self._buf[layout.ROW_ROTOR, layout.P_TIME] = 0.0
        # the command whose allocation (nominal b) the rotors (scale * b) turn into M_tot g
        hover_command = self.params.hover_thrust_n / self.thrust_coefficient_scale
        hover = self._allocator.allocate(np.array([hover_command, 0.0, 0.0, 0.0]))
        self._rotor_sq[:] = hover.rotor_speeds_sq
        self._rotor_inputs[:] = hover.applied_inputs
        kernels.refresh_link_forces(self._buf, self._wind_packed)

    @property
    def state(self) -> np.ndarray:
        """Copy of the current 16-element state."""
        return self._state.copy()

    @property
    def state_view(self) -> np.ndarray:
        """The plant's own state array (read only by convention; overwritten by the next step)."""
        return self._state

    @property
    def time_s(self) -> float:
        """Simulated time since the last reset (s)."""
        return float(self._buf[layout.ROW_ROTOR, layout.P_TIME])

    @property
    def rotor_speeds_sq(self) -> np.ndarray:
        """Copy of the squared rotor speeds (rad^2/s^2): the lagged rotor state, or the last allocation."""
        return self._rotor_sq.copy()

    @property
    def rotor_inputs(self) -> np.ndarray:
        """``U`` of the current rotor speeds: what acts on the body at :attr:`time_s` (N, N m, N m, N m)."""
        return self._rotor_inputs.copy()

    @property
    def rotor_inputs_view(self) -> np.ndarray:
        """The plant's own :attr:`rotor_inputs` array (overwritten by the next step)."""
        return self._rotor_inputs

    @property
    def rotor_speeds_sq_view(self) -> np.ndarray:
        """The plant's own :attr:`rotor_speeds_sq` array (overwritten by the next step)."""
        return self._rotor_sq

    @property
    def link_view(self) -> np.ndarray:
        """Link forces at the current state and rotor inputs, layout ``layout.LINK_*`` (the plant's own
        array, refreshed by every step)."""
        return self._link

    def wind_forces(self, t_s: float) -> np.ndarray | None:
        """Wind forces at ``t_s``, shape (3, 2) (rows quad, m1, m2; columns x, y) (N); None without wind."""
        return None if self._wind is None else self._wind.forces(t_s)

    def advance(self, commanded_inputs: np.ndarray, dt_s: float) -> bool:
        """Advance by ``dt_s`` holding ``commanded_inputs = [U1, U2, U3, U4]``; returns whether the allocation
        saturated. The per-tick path: one compiled call, nothing allocated (see :meth:`step` for what it
        applied).

        Raises
        ------
        InputError
            A non-finite or wrongly shaped command, or a non-positive / non-finite ``dt_s`` (nothing changes).
        DivergenceError
            The integrated state is not finite (nothing changes).
        """
        command = np.asarray(commanded_inputs, dtype=float)
        if command.shape != (4,):
            raise InputError(f"commanded_inputs must have shape (4,), got {command.shape}")
        if not command.flags.c_contiguous:  # one compiled specialisation: contiguous float64
            command = command.copy()
        if type(dt_s) is not float:
            try:
                dt_s = float(dt_s)
            except (TypeError, ValueError):
                raise InputError(f"dt_s must be a finite number > 0, got {dt_s!r}") from None
        if not 0.0 < dt_s < math.inf:
            raise InputError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        status = kernels.plant_step(self._buf, self._wind_packed, command, dt_s)
        if status & layout.STATUS_BAD_COMMAND:
            for name, value in zip(_INPUT_NAMES, command.tolist(), strict=True):
                if not math.isfinite(value):
                    raise InputError(f"commanded_inputs {name} must be finite, got {value!r}")
        if status & layout.STATUS_NOT_FINITE:
            new = self._work[layout.W_NEW_STATE]
            bad = [StateIndex(i).name for i, v in enumerate(new.tolist()) if not math.isfinite(v)]
            raise DivergenceError(
                f"plant state became non-finite at t = {self.time_s + dt_s:.6g} s in {', '.join(bad)}"
            )
        return bool(status & layout.STATUS_SATURATED)

    def step(self, commanded_inputs: np.ndarray, dt_s: float) -> StepResult:
        """:meth:`advance`, returning what the step applied (:class:`StepResult`; allocates, for tests and
        analysis).

        Raises
        ------
        InputError, DivergenceError
            As :meth:`advance`.
        """
        t0 = self.time_s
        start_state = self._state.copy()
        u_start = self._rotor_inputs.copy()
        rotor_start = self._rotor_sq.copy()
        saturated = self.advance(commanded_inputs, dt_s)
        allocated = self._allocation[4:8].copy()
        lag = self.params.motor_time_constant_s > 0.0
        return StepResult(
            time_s=t0,
            applied_inputs=u_start if lag else allocated,
            allocated_inputs=allocated,
            rotor_speeds_sq=rotor_start if lag else self._allocation[0:4].copy(),
            saturated=saturated,
            _state=start_state,
            _derivative=self._work[layout.W_START_DERIVATIVE].copy(),
            _params=self.params,
            _wind_forces=self.wind_forces(t0),
        )


def _checked_state(state: np.ndarray) -> np.ndarray:
    x = np.array(state, dtype=float)
    if x.shape != (STATE_SIZE,):
        raise InputError(f"state must have shape ({STATE_SIZE},), got {x.shape}")
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"state {StateIndex(i).name} must be finite, got {float(x[i])!r}")
    return x
