"""Parameter and settings dataclasses of the plant (paper Tables 1-2, Section 4.1).

Every class here is a frozen dataclass without defaults whose field names are exactly the YAML keys of its
section in ``config/paper.yaml``, so ``Cls(**section_dict)`` builds it. ``__post_init__`` validates every
field and raises :class:`quadpend_sim.errors.ConfigError` with a one-line message that names the key and the
bad value. Integer-valued floats coming from YAML (``1`` for ``1.0``) are accepted and stored as ``float``.

Sections and key prefixes:

- :class:`VehicleParams` — ``vehicle.*`` in the shared ``"/**"`` section;
- :class:`PlantSettings` — ``plant.*`` in ``sim_node``;
- :class:`WindSettings` — ``wind.*`` in ``sim_node``;
- :class:`NoiseSettings` — ``noise.*`` in ``sim_node``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from quadpend_sim.errors import ConfigError

#: integrator names accepted by :class:`PlantSettings`
INTEGRATORS = ("rk4", "euler")


def _describe(text: str):
    """A dataclass field without default that carries its description (with unit)."""
    return field(metadata={"description": text})


def _as_float(obj, prefix: str, name: str) -> float:
    """Return the field as a finite float (ints accepted, bools rejected), storing the converted value."""
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{prefix}.{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{prefix}.{name} must be finite, got {value!r}")
    object.__setattr__(obj, name, value)
    return value


def _positive(obj, prefix: str, name: str) -> float:
    value = _as_float(obj, prefix, name)
    if value <= 0.0:
        raise ConfigError(f"{prefix}.{name} must be > 0, got {value!r}")
    return value


def _non_negative(obj, prefix: str, name: str) -> float:
    value = _as_float(obj, prefix, name)
    if value < 0.0:
        raise ConfigError(f"{prefix}.{name} must be >= 0, got {value!r}")
    return value


def _integer(obj, prefix: str, name: str, minimum: int) -> int:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{prefix}.{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ConfigError(f"{prefix}.{name} must be >= {minimum}, got {value!r}")
    return value


def _boolean(obj, prefix: str, name: str) -> bool:
    value = getattr(obj, name)
    if not isinstance(value, bool):
        raise ConfigError(f"{prefix}.{name} must be true or false, got {value!r}")
    return value


def field_descriptions(cls) -> dict[str, str]:
    """Map field name -> description (with unit) of a settings dataclass (for node declarations)."""
    return {f.name: f.metadata["description"] for f in fields(cls)}


@dataclass(frozen=True)
class VehicleParams:
    """Quadrotor and double-pendulum parameters (paper Tables 1-2, Section 4.1).

    Raises
    ------
    ConfigError
        On a non-positive mass, length, inertia, coefficient or gravity, a negative motor time constant, or a
        thrust limit below the hover thrust ("cannot hover: limit X N < required Y N").
    """

    quad_mass_kg: float = _describe("quadrotor mass m, Table 1 (kg)")
    arm_length_m: float = _describe("rotor arm length l, centre to rotor axis, Table 1 (m)")
    inertia_xx_kg_m2: float = _describe("roll moment of inertia Ixx, Table 1 (kg m^2)")
    inertia_yy_kg_m2: float = _describe("pitch moment of inertia Iyy, Table 1 (kg m^2)")
    inertia_zz_kg_m2: float = _describe("yaw moment of inertia Izz, Table 1 (kg m^2)")
    thrust_coefficient_n_s2: float = _describe(
        "rotor thrust coefficient b, thrust = b Omega^2, Table 1 (N s^2)"
    )
    drag_coefficient_n_m_s2: float = _describe(
        "rotor drag coefficient d, yaw torque = d Omega^2, Table 1 (N m s^2)"
    )
    mass1_kg: float = _describe("first pendulum point mass m1, Table 2 (kg)")
    mass2_kg: float = _describe("second pendulum point mass m2, Table 2 (kg)")
    link1_length_m: float = _describe("length L1 of the massless link hinge -> m1, Table 2 (m)")
    link2_length_m: float = _describe("length L2 of the massless link m1 -> m2, Table 2 (m)")
    gravity_m_s2: float = _describe("gravitational acceleration g, acting along -z (m/s^2)")
    max_thrust_n: float = _describe("collective thrust limit, Section 4.1 (N)")
    motor_time_constant_s: float = _describe("first-order rotor lag on Omega^2; 0 = off as in the paper (s)")

    def __post_init__(self) -> None:
        prefix = "vehicle"
        for f in fields(self):
            if f.name == "motor_time_constant_s":
                _non_negative(self, prefix, f.name)
            else:
                _positive(self, prefix, f.name)
        if self.max_thrust_n < self.hover_thrust_n:
            raise ConfigError(
                f"cannot hover: limit {self.max_thrust_n:.6g} N < required {self.hover_thrust_n:.6g} N"
                f" (vehicle.max_thrust_n)"
            )

    @property
    def total_mass_kg(self) -> float:
        """M_tot = m + m1 + m2 (kg): the mass the thrust carries at hover (paper Eq. 11)."""
        return self.quad_mass_kg + self.mass1_kg + self.mass2_kg

    @property
    def hover_thrust_n(self) -> float:
        """U1 at hover, M_tot g (N) (paper Eq. 11)."""
        return self.total_mass_kg * self.gravity_m_s2


@dataclass(frozen=True)
class PlantSettings:
    """How the plant integrates its equations of motion over one tick."""

    integrator: str = _describe(
        "'rk4' (fixed-step, rk4_substeps per tick) or 'euler' (one explicit step per tick, the paper's)"
    )
    rk4_substeps: int = _describe("RK4 steps per tick, >= 1 (count)")

    def __post_init__(self) -> None:
        if self.integrator not in INTEGRATORS:
            allowed = ", ".join(repr(name) for name in INTEGRATORS)
            raise ConfigError(f"plant.integrator must be one of {allowed}, got {self.integrator!r}")
        _integer(self, "plant", "rk4_substeps", 1)


@dataclass(frozen=True)
class WindSettings:
    """Horizontal wind forces on the quadrotor and on each pendulum mass (off in the paper scenario).

    Each body i in (quad, mass1, mass2) feels ``(mean_i + gust_amplitude_i * g(t)) * [cos a, sin a]`` with
    ``a = direction_rad`` and ``g(t)`` a unit-RMS sum of ``gust_components`` sinusoids whose frequencies
    (log-uniform in the band) and phases are drawn once from ``numpy.random.default_rng(seed)``.
    """

    enabled: bool = _describe("apply wind forces at all (bool)")
    direction_rad: float = _describe("direction the wind pushes toward, from +x toward +y (rad)")
    quad_mean_force_n: float = _describe("constant wind force on the quadrotor (N)")
    mass1_mean_force_n: float = _describe("constant wind force on pendulum mass m1 (N)")
    mass2_mean_force_n: float = _describe("constant wind force on pendulum mass m2 (N)")
    quad_gust_amplitude_n: float = _describe("RMS gust force on the quadrotor, >= 0 (N)")
    mass1_gust_amplitude_n: float = _describe("RMS gust force on m1, >= 0 (N)")
    mass2_gust_amplitude_n: float = _describe("RMS gust force on m2, >= 0 (N)")
    gust_min_frequency_hz: float = _describe("lowest gust frequency, > 0 (Hz)")
    gust_max_frequency_hz: float = _describe("highest gust frequency, >= gust_min_frequency_hz (Hz)")
    gust_components: int = _describe("number of sinusoids in the gust signal, >= 1 (count)")
    seed: int = _describe("seed of the gust frequencies and phases, >= 0")

    def __post_init__(self) -> None:
        prefix = "wind"
        _boolean(self, prefix, "enabled")
        for name in ("direction_rad", "quad_mean_force_n", "mass1_mean_force_n", "mass2_mean_force_n"):
            _as_float(self, prefix, name)
        for name in ("quad_gust_amplitude_n", "mass1_gust_amplitude_n", "mass2_gust_amplitude_n"):
            _non_negative(self, prefix, name)
        low = _positive(self, prefix, "gust_min_frequency_hz")
        high = _positive(self, prefix, "gust_max_frequency_hz")
        if high < low:
            raise ConfigError(
                f"wind.gust_max_frequency_hz must be >= wind.gust_min_frequency_hz ({low!r}), got {high!r}"
            )
        _integer(self, prefix, "gust_components", 1)
        _integer(self, prefix, "seed", 0)


@dataclass(frozen=True)
class NoiseSettings:
    """Standard deviations of the zero-mean Gaussian measurement noise, per channel of the 16-state."""

    position_std_m: float = _describe("noise on x, y, z (m)")
    attitude_std_rad: float = _describe("noise on roll, pitch, yaw (rad)")
    pendulum_angle_std_rad: float = _describe("noise on theta1, theta2 (rad)")
    velocity_std_m_s: float = _describe("noise on the quadrotor velocity (m/s)")
    body_rate_std_rad_s: float = _describe("noise on the body rates p, q, r (rad/s)")
    pendulum_rate_std_rad_s: float = _describe("noise on the pendulum angle rates (rad/s)")
    seed: int = _describe("seed of numpy.random.default_rng for the noise, >= 0")

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "seed":
                _integer(self, "noise", "seed", 0)
            else:
                _non_negative(self, "noise", f.name)
