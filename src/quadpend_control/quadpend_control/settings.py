"""The settings schema of quadpend_control: the controller sections of config/paper.yaml as pydantic models.

Same conventions as :mod:`quadpend_sim.settings.schema` (its module docstring): field names are the YAML
keys, descriptions carry the unit, ranges are ``Field`` bounds, enumerations ``Literal``, cross-field rules
model validators, and a node model (``MpcNodeParameters``, ...) is the shared ``/**`` keys plus the node's
own section. :data:`NODE_MODELS` maps every section of the file to its model and :func:`config_json_schema`
turns them into the JSON Schema that editors use for ``config/*.yaml``. No rclpy.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, Literal

from pydantic import AfterValidator, Field, model_validator
from pydantic_core import PydanticCustomError

from quadpend_sim.errors import ConfigError
from quadpend_sim.physics.dynamics import StateIndex
from quadpend_sim.settings.schema import (
    SIM_NODE_MODELS,
    Bool,
    FinitePositive,
    Float,
    Int,
    NonNegativeFloat,
    PositiveFloat,
    Settings,
    SharedParameters,
    count,
    floats,
)

#: Rows of the 16-element state/measurement that form the planar state [x, z, θ1, θ2, ẋ, ż, θ̇1, θ̇2].
PLANAR_INDICES: tuple[int, ...] = (
    StateIndex.X,
    StateIndex.Z,
    StateIndex.THETA1,
    StateIndex.THETA2,
    StateIndex.VX,
    StateIndex.VZ,
    StateIndex.THETA1_RATE,
    StateIndex.THETA2_RATE,
)


def _planar_index(value: int) -> int:
    if value not in PLANAR_INDICES:
        raise PydanticCustomError(
            "literal_error",
            "Input should be {expected}",
            {"expected": ", ".join(str(int(i)) for i in PLANAR_INDICES)},
        )
    return value


#: an index of the 16-element measurement that is a planar state channel
PlanarIndex = Annotated[Int, AfterValidator(_planar_index)]
#: a bound of a tilt angle (|roll|, |pitch|), in (0, π/2) rad
TiltBound = Annotated[Float, Field(gt=0, lt=math.pi / 2)]
#: [min, max] of an attitude setpoint, inside (-π/2, π/2) rad (min <= max: see _bounds_rule)
AngleBounds = floats(2, gt=-math.pi / 2, lt=math.pi / 2)

TERMINAL_WEIGHTS = ("q", "dare")
ESTIMATORS = ("kalman", "perfect")
LAWS = ("acceleration", "literal")
VELOCITY_SOURCES = ("measurement", "difference")
THRUST_MASSES = ("total", "quadrotor")


# ============================================================================= pd_attitude_node


class AttitudePDSettings(Settings):
    """The inner PD loop (Eq. 12; Section 4.1: KP = 130, KD = 39 on all four loops)."""

    law: Literal["acceleration", "literal"] = Field(
        description="'acceleration' (u = KP e + KD ė is an acceleration; torque = I u) or 'literal' "
        "(u is the torque / force itself, unstable with the paper's gains)"
    )
    kp: floats(4, ge=0) = Field(description="proportional gains of [z, roll, pitch, yaw], >= 0 (1/s² in the "
                                "acceleration law; N/m and N·m/rad in the literal law)")
    kd: floats(4, ge=0) = Field(description="derivative gains of [z, roll, pitch, yaw], >= 0 (1/s in the "
                                "acceleration law; N·s/m and N·m·s/rad in the literal law)")
    min_tilt_cosine: Float = Field(
        gt=0, le=1, description="floor of cos φ cos θ in the tilt compensation 1/(cos φ cos θ), in (0, 1] (-)"
    )
    derivative_source: Literal["error_difference", "measured_rate"] = Field(
        description="ė of Eq. 12: 'error_difference' ((e_k - e_{k-1}) / dt, the paper's) or 'measured_rate' "
        "(derivative on the measurement: -ż and the Euler rates from the measured body rates, which does not "
        "differentiate sensor noise)"
    )
    derivative_filter_time_constant_s: NonNegativeFloat = Field(
        le=1.0,
        description="τ of the first-order low-pass on the difference quotient of Eq. 12's derivative, "
        "d_k = α d_{k-1} + (1 - α) q_k with α = τ / (τ + tick_s), in [0, 1]; 0 = no filter (the paper's) (s)"
    )


class WatchdogSettings(Settings):
    """When pd_attitude_node stops waiting for the outer loop."""

    setpoint_timeout_ticks: count(1) = Field(
        description="ticks without an attitude_setpoint before the safe setpoint (level, hold "
        "altitude) (count)"
    )


class PdAttitudeNodeParameters(SharedParameters, AttitudePDSettings, WatchdogSettings):
    """Everything ``pd_attitude_node`` declares."""


# ============================================================================= pd_position_node


class PositionPDSettings(Settings):
    """The PD-PD outer loop (Eqs. 23-24; Section 4.1: KP1 = 0.25, KD1 = 1.6)."""

    kp1: NonNegativeFloat = Field(description="position gain KP1 of Eq. 24, >= 0 (1/s²)")
    kd1: NonNegativeFloat = Field(description="velocity gain KD1 of Eq. 24, >= 0 (1/s)")
    max_tilt_rad: TiltBound = Field(description="bound of |φ_d| and |θ_d|, in (0, π/2) (rad)")
    min_thrust_n: PositiveFloat = Field(
        description="floor of the thrust estimate U1 in the arcsin of Eq. 23, > 0 (N)"
    )
    velocity_source: Literal["measurement", "difference"] = Field(
        description="'measurement' (measured velocity) or 'difference' (consecutive positions / dt, "
        "zero on the "
        "first tick)"
    )
    thrust_mass: Literal["total", "quadrotor"] = Field(
        description="mass in Eq. 23: 'total' M = m + m1 + m2 (the thrust moves the whole system) or "
        "'quadrotor' m (the paper's literal Eq. 23)"
    )


def check_thrust_bounds(min_thrust_n: float, max_thrust_n: float, hover_thrust_n: float | None = None) -> None:
    """ConfigError unless an outer loop's thrust floor ``min_thrust_n`` lies below ``vehicle.max_thrust_n`` and,
    given ``hover_thrust_n`` (an MPC's input is the thrust's deviation from hover, Eq. 18), the hover thrust lies
    between them. The vehicle is a shared key, so no single model sees both halves of the rule."""
    if not min_thrust_n < max_thrust_n:
        raise ConfigError(f"min_thrust_n must be < vehicle.max_thrust_n ({max_thrust_n!r}), got {min_thrust_n!r}")
    if hover_thrust_n is not None and not min_thrust_n <= hover_thrust_n <= max_thrust_n:
        raise ConfigError(f"hover thrust {hover_thrust_n!r} N must lie in [min_thrust_n, max_thrust_n] = "
                          f"[{min_thrust_n!r}, {max_thrust_n!r}]")


class PdPositionNodeParameters(SharedParameters, PositionPDSettings):
    """Everything ``pd_position_node`` declares."""


# ===================================================================================== mpc_node


class OSQPSettings(Settings):
    """OSQP solver settings (``osqp.*`` in ``mpc_node``); verbose output is always off."""

    key_prefix: ClassVar[str] = "osqp"

    eps_abs: PositiveFloat = Field(description="absolute convergence tolerance, > 0 (QP units)")
    eps_rel: NonNegativeFloat = Field(description="relative convergence tolerance, >= 0 (-)")
    max_iter: Int = Field(ge=1, le=10_000_000, description="ADMM iteration limit per solve, >= 1 (count)")
    check_termination: Int = Field(
        ge=1, description="check convergence every this many iterations, >= 1 (count)"
    )
    polishing: Bool = Field(description="polish the ADMM solution by an extra active-set solve (bool)")
    warm_starting: Bool = Field(description="start each solve from the previous solution (bool)")
    formulation: Literal["auto", "condensed", "sparse"] = Field(
        description="QP layout, the same optimum: 'condensed' (the inputs are the only variables, the states "
        "eliminated through Eq. 14; the faster for short horizons), 'sparse' (states and inputs, Eq. 14 as "
        "equality constraints; the faster for long ones) or 'auto' (condensed up to 50 horizon steps, sparse "
        "beyond: docs/qp_layouts.md)"
    )
    try_unconstrained_first: Bool = Field(
        description="in the condensed layout, first take the unconstrained optimum -H⁻¹g (two products with gains "
        "built once); when it lies within the input bounds it is the QP's exact optimum and OSQP is not called "
        "(status 'solved in closed form (no bound active)', 0 iterations); false, or the sparse layout: OSQP "
        "solves every QP (bool)"
    )


class KalmanSettings(Settings):
    """Kalman filter tuning (``kalman.*`` in ``mpc_node``); the paper gives no values (§3.1).

    Noise is white and per filter step (``rate``): ``Q = diag(process_noise_std²) + B_d diag(input_noise_std²)
    B_d'`` enters Eq. 21 and ``R = diag(measurement_noise_std²)`` Eq. 22.
    """

    key_prefix: ClassVar[str] = "kalman"

    measured_indices: tuple[PlanarIndex, ...] = Field(
        min_length=1,
        description="measured channels as indices into the 16-element measurement; each a planar "
        "state channel (0 x, 2 z, 6 θ1, 7 θ2, 8 ẋ, 10 ż, 14 θ̇1, 15 θ̇2)",
    )
    measurement_noise_std: floats(gt=0) = Field(
        description="standard deviation of each measured channel, same order, > 0 (m, rad, m/s or rad/s)"
    )
    process_noise_std: floats(8, ge=0) = Field(
        description="process noise std per filter step (rate) of [x, z, θ1, θ2, ẋ, ż, θ̇1, θ̇2] (m, m, rad, "
        "rad, m/s, m/s, "
        "rad/s, rad/s)"
    )
    initial_std: floats(8, gt=0) = Field(
        description="initial estimate std of the 8 planar states, > 0; unmeasured ones start at 0 (SI units)"
    )
    rate: Literal["mpc_step", "tick"] = Field(
        description="when the filter runs: 'mpc_step' (once per horizon.dt_s, on the MPC model) or "
        "'tick' (every measurement, on the model discretised at tick_s)"
    )
    model_input: Literal["command", "measured_attitude"] = Field(
        description="input of the time update (Eq. 21): 'command' (the outer loop's [ΔU1, φ_ref, θ_ref]) or "
        "'measured_attitude' (ΔU1 commanded, φ and θ as measured: the attitude the plant flew, not the one "
        "asked of the inner loop)"
    )
    input_noise_std: floats(3, ge=0) = Field(
        description="std of the time update's input [ΔU1, φ, θ] (N, rad, rad), entering Q as B_d diag(std²) B_d'; "
        "with 'measured_attitude' the attitude sensor's noise"
    )

    @model_validator(mode="after")
    def _channels(self):
        indices = list(self.measured_indices)
        if len(set(indices)) != len(indices):
            raise ValueError(f"kalman.measured_indices must not repeat a channel, got {indices!r}")
        if len(self.measurement_noise_std) != len(indices):
            raise ValueError(
                f"kalman.measurement_noise_std must have one entry per kalman.measured_indices entry "
                f"({len(indices)}: {indices!r}), got {len(self.measurement_noise_std)}: "
                f"{list(self.measurement_noise_std)!r}"
            )
        return self


class PlanarMPCSettings(Settings):
    """What every planar MPC outer loop has (mpc_node and swingfree_node): its cost weights, thrust floor,
    solver and state estimator."""

    state_weights: floats(8, ge=0) = Field(
        description="diagonal of Q (Eq. 19) on the [x, z, θ1, θ2, ẋ, ż, θ̇1, θ̇2] error (swingfree_node: "
        "the deviation from its plan), >= 0 (1/m², 1/rad², s²/m², s²/rad²)"
    )
    input_weights: floats(3, gt=0) = Field(
        description="diagonal of R (Eq. 20) on [U1 - U1_hover, φ_ref, θ_ref] (swingfree_node: the correction "
        "[ΔU1, φ, θ] to the feed-forward), > 0 (1/N², 1/rad², 1/rad²); the paper's literal value is "
        "[1, 1e4, 1e4]"
    )
    min_thrust_n: NonNegativeFloat = Field(
        description="lower bound of the thrust U1, Eq. 18; the upper one is vehicle.max_thrust_n (N)"
    )
    estimator: Literal["kalman", "perfect"] = Field(
        description="state estimator feeding the MPC: 'kalman' (Eqs. 21-22) or 'perfect' (the planar "
        "state of the measurement)"
    )
    kalman: KalmanSettings = Field(description="Kalman filter tuning (group)")
    osqp: OSQPSettings = Field(description="OSQP solver settings (group)")


def _bounds_rule(name: str, bounds: tuple[float, float]) -> None:
    low, high = bounds
    if low > high:
        raise ValueError(f"{name} must be [min, max] with min <= max, got {[low, high]!r}")


class MPCSettings(PlanarMPCSettings):
    """The MPC cost and constraints (Eqs. 13-20), its solver and its state estimator (``mpc_node``)."""

    terminal_weight: Literal["q", "dare"] = Field(
        description="terminal weight P_m of Eq. 13: 'q' (P_m = Q) or 'dare' (solution of the discrete "
        "algebraic Riccati equation, i.e. the infinite-horizon LQR cost-to-go)"
    )
    roll_bounds_rad: AngleBounds = Field(description="[min, max] of φ_ref, Eq. 17, inside (-π/2, π/2) (rad)")
    pitch_bounds_rad: AngleBounds = Field(description="[min, max] of θ_ref, Eq. 16, inside (-π/2, π/2) (rad)")

    @model_validator(mode="after")
    def _ordered_bounds(self):
        _bounds_rule("roll_bounds_rad", self.roll_bounds_rad)
        _bounds_rule("pitch_bounds_rad", self.pitch_bounds_rad)
        return self


class EstimatorGuardSettings(Settings):
    """When mpc_node declares its Kalman filter diverged (innovation test on the NIS of Eqs. 21-22)."""

    kalman_nis_limit: FinitePositive = Field(
        description="NIS above which a Kalman update counts as inconsistent; chi2(k) 99.99 % for k measured "
        "channels is 23.5 (k = 4) or 31.8 (k = 8); the paper run peaks at 124 during the take-off transient (-)"
    )
    kalman_nis_solves: count(1) = Field(
        description="consecutive inconsistent updates that declare the filter diverged and "
        "re-initialise it from "
        "the measurement (count)"
    )


class LateralHoldSettings(Settings):
    """Gains of the y hold through the roll setpoint (``lateral.*`` of mpc_node and swingfree_node)."""

    key_prefix: ClassVar[str] = "lateral"

    kp: NonNegativeFloat = Field(description="position gain on y, >= 0 (1/s²); 0 with kd 0 = open loop")
    kd: NonNegativeFloat = Field(description="velocity gain on y, >= 0 (1/s)")
    max_roll_rad: TiltBound = Field(description="bound of the roll setpoint, in (0, π/2) (rad)")


class LateralHoldGroup(Settings):
    """The ``lateral.*`` group of an outer loop that holds y."""

    lateral: LateralHoldSettings = Field(description="lateral y hold (group)")


def solve_period_ticks(horizon_dt_s: float, tick_s: float) -> int:
    """``horizon_dt_s / tick_s``, the ticks between two solves of an MPC that steps at ``horizon_dt_s``; a
    ValueError unless it is an integer >= 1 (within 1e-9)."""
    ratio = horizon_dt_s / tick_s
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-9 * max(1.0, ratio):
        raise ValueError(f"horizon.dt_s ({horizon_dt_s!r}) must be an integer multiple >= 1 of tick_s "
                         f"({tick_s!r}), got ratio {ratio!r}")
    return int(steps)


class MpcNodeParameters(SharedParameters, MPCSettings, EstimatorGuardSettings, LateralHoldGroup):
    """Everything ``mpc_node`` declares."""

    @model_validator(mode="after")
    def _solves_on_ticks(self):
        solve_period_ticks(self.horizon.dt_s, self.tick_s)
        return self


# ============================================================================== swingfree_node


class SwingFreeSettings(PlanarMPCSettings, LateralHoldGroup):
    """The swing-free outer loop (controllers/swing_free.py): its plan and the error-state MPC that tracks it;
    the path geometry is the shared ``/**`` keys."""

    motion_start_s: NonNegativeFloat = Field(description="time the planned motion starts, >= 0 (s)")
    motion_duration_s: FinitePositive = Field(
        description="duration of the planned rest-to-rest motion, > 0 (s)"
    )
    jerk_time_s: FinitePositive = Field(
        description="duration of each smoothstep acceleration transition of m2's time law, "
        "in (0, motion_duration_s / 4] (s)"
    )
    correction_bounds_rad: AngleBounds = Field(
        description="[min, max] of the pitch correction on top of the feed-forward pitch, inside "
        "(-π/2, π/2) (rad)"
    )
    max_tilt_rad: TiltBound = Field(
        description="bound of the commanded |pitch| and |roll|, in (0, π/2) (rad)"
    )
    integral_gains_1_s3: floats(2, ge=0) = Field(
        description="k_I of the integral action a_I = -k_I ∫ (p - p_plan) dt on [x, z], >= 0; 0 turns an axis "
        "off (1/s³)"
    )
    integral_limit_m_s2: FinitePositive = Field(
        description="bound of |a_I| per axis; the integral is clamped where its action reaches it (anti-windup), "
        "> 0 (m/s²)"
    )

    @model_validator(mode="after")
    def _transitions(self):
        if self.jerk_time_s > 0.25 * self.motion_duration_s:
            raise ValueError(
                f"jerk_time_s must be in (0, motion_duration_s / 4 = {0.25 * self.motion_duration_s!r}], "
                f"got {self.jerk_time_s!r}"
            )
        _bounds_rule("correction_bounds_rad", self.correction_bounds_rad)
        return self


class SwingfreeNodeParameters(SharedParameters, SwingFreeSettings):
    """Everything ``swingfree_node`` declares."""

    @model_validator(mode="after")
    def _solves_on_ticks(self):
        solve_period_ticks(self.horizon.dt_s, self.tick_s)
        return self


#: every section of config/paper.yaml -> the model of what that node declares
NODE_MODELS: dict[str, type[Settings]] = {
    **SIM_NODE_MODELS,
    "pd_attitude_node": PdAttitudeNodeParameters,
    "pd_position_node": PdPositionNodeParameters,
    "mpc_node": MpcNodeParameters,
    "swingfree_node": SwingfreeNodeParameters,
}


def _optional(schema: Any) -> Any:
    """``schema`` with every ``required`` list dropped: an overlay sets only the keys it changes."""
    if isinstance(schema, dict):
        return {key: _optional(value) for key, value in schema.items() if key != "required"}
    if isinstance(schema, list):
        return [_optional(item) for item in schema]
    return schema


def config_json_schema() -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of a quadpend params file: ``/**`` and node sections, any namespace.

    Built from pydantic's schema of each node model; every key is optional (overlays change a few), unknown
    keys are errors. The loader accepts ``name``, ``/name`` and ``/**/name`` section keys.
    """
    from quadpend_sim.settings.config import PARAMS_KEY

    def section(model: type[Settings]) -> dict[str, Any]:
        body = _optional(model.model_json_schema(ref_template="#/$defs/{model}"))
        return body

    defs: dict[str, Any] = {}
    sections: dict[str, Any] = {}
    for name, model in {"shared": SharedParameters, **NODE_MODELS}.items():
        body = section(model)
        defs.update(body.pop("$defs", {}))
        defs[model.__name__] = body
        sections[name] = {
            "type": "object",
            "additionalProperties": False,
            "properties": {PARAMS_KEY: {"$ref": f"#/$defs/{model.__name__}"}},
        }
    pattern_properties = {r"^/\*\*$": sections["shared"]}
    for name in NODE_MODELS:
        pattern_properties[rf"^(/\*\*/|/)?{name}$"] = sections[name]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "quadpend ROS 2 parameter file",
        "description": "config/paper.yaml and its overlays: '/**' holds the shared keys, each node section "
        "its own (and may override shared ones). Units are SI and radians.",
        "type": "object",
        "patternProperties": pattern_properties,
        "additionalProperties": False,
        "$defs": defs,
    }
