"""The settings schema of quadpend_sim: every parameter group of config/paper.yaml as a pydantic v2 model.

One model per section of the YAML, with the key names of the YAML as field names, so the schema *is* the
list of parameters: description (with unit), type, range (``Field(gt=..., le=...)``), enumeration
(``Literal``), cross-field rules (model validators) and nested groups (nested models, dotted ROS names).
The node models (``SimNodeParameters``, ...) are what one node declares: the shared ``/**`` keys plus its
own section; they inherit from the algorithm settings they carry, so an algorithm receives the node model
where it expects e.g. :class:`VehicleParams` and reads the same attribute names.

Every validation error is a :class:`~quadpend_sim.errors.ConfigError` with one line that names the key, the
rule and the value (``vehicle.quad_mass_kg must be > 0, got -1.0``). Floats accept ints (YAML writes
``1`` for ``1.0``) but not bools or strings; ints accept only ints; bools only bools (rcl's typing rules,
which settings/config.py applies to files). No rclpy here: nodes declare parameters from these models
through quadpend_sim.ros.node_support.

How to add a parameter: add the key to its section of config/paper.yaml, then a field to the model of that
section here (or in quadpend_control/settings.py) with a description naming the unit, its type and its
range; the node declares it from the schema. docs/architecture.md, "Settings", has the details.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Iterator, Mapping
from contextvars import ContextVar
from typing import Annotated, Any, ClassVar, Literal, get_args, get_origin

from annotated_types import Ge, Gt, Le, Lt, MaxLen, MinLen
from pydantic import AllowInfNan, BaseModel, ConfigDict, Field, Strict, ValidationError, model_validator
from pydantic.fields import FieldInfo

from quadpend_sim.errors import ConfigError

#: Longest run the schema accepts, in ticks: the runners keep per-tick logs in memory (about 1 kB a tick),
#: so this bounds a run at ~1 GB instead of ending in a MemoryError.
MAX_RUN_TICKS = 1_000_000


class Rule:
    """Field metadata: the rule text an error on this field prints (``must be <text>, got <value>``)."""

    def __init__(self, text: str) -> None:
        self.text = text


# Scalar types with rcl's typing: finite floats that accept ints, ints that accept only ints, strict bools.
Float = Annotated[float, Strict(), AllowInfNan(False)]
Int = Annotated[int, Strict()]
Bool = Annotated[bool, Strict()]
Str = Annotated[str, Strict()]
PositiveFloat = Annotated[Float, Field(gt=0)]
NonNegativeFloat = Annotated[Float, Field(ge=0)]
#: a finite float > 0 whose errors read "must be a finite number > 0"
FinitePositive = Annotated[Float, Field(gt=0), Rule("a finite number > 0")]


def require_tick_s(tick_s: Any) -> float:
    """``tick_s`` as a float when it is a finite number > 0 (bools refused), else a one-line ConfigError; for
    the algorithms that take the tick as an argument rather than from a settings model."""
    if isinstance(tick_s, bool) or not isinstance(tick_s, (int, float)) or not math.isfinite(tick_s) \
            or tick_s <= 0:
        raise ConfigError(f"tick_s must be a finite number > 0, got {tick_s!r}")
    return float(tick_s)


def count(minimum: int, maximum: int | None = None) -> Any:
    """An int >= ``minimum`` (and <= ``maximum`` when given) whose errors state the whole rule: "must be an
    integer >= N" or "must be an integer in N..M"."""
    if maximum is None:
        return Annotated[Int, Field(ge=minimum), Rule(f"an integer >= {minimum}")]
    return Annotated[Int, Field(ge=minimum, le=maximum), Rule(f"an integer in {minimum}..{maximum}")]


def floats(length: int | None = None, **item_bounds: float) -> Any:
    """A list of finite floats (a tuple in the model), of ``length`` entries when given, each within
    ``item_bounds`` (``gt=0``, ``ge=0``, ...)."""
    item = Annotated[Float, Field(**item_bounds)] if item_bounds else Float
    if length is None:
        return tuple[item, ...]
    return Annotated[tuple[item, ...], Field(min_length=length, max_length=length)]


_NESTING: ContextVar[int] = ContextVar("quadpend_settings_nesting", default=0)


class Settings(BaseModel):
    """Base of every settings model: frozen, unknown keys rejected, errors as one-line ConfigErrors.

    ``key_prefix`` is the dotted group the model's keys live under in the YAML (``"vehicle"``), so an error
    of a directly built group names the full key.
    """

    # defer_build: a model's validator is built when first used, so a process pays only for the models it
    # validates (a headless run builds 4 of the node models; building every one at import took 0.05-0.1 s)
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, defer_build=True)
    key_prefix: ClassVar[str] = ""

    def __init__(self, *args: Any, **data: Any) -> None:
        if args:  # positional, in field order, as the dataclasses these models replace took them
            if len(args) > len(type(self).model_fields):
                raise ConfigError(
                    f"{type(self).__name__} takes {len(type(self).model_fields)} values, got {len(args)}"
                )
            data = {**dict(zip(type(self).model_fields, args, strict=False)), **data}
        # pydantic also calls a custom __init__ for nested groups; only the outermost call turns the errors
        # (nested ones included, with their full location) into one ConfigError line
        token = _NESTING.set(_NESTING.get() + 1)
        try:
            super().__init__(**data)
        except ValidationError as error:
            if _NESTING.get() > 1:
                raise
            prefix = f"{self.key_prefix}." if self.key_prefix else ""
            raise ConfigError(describe_error(type(self), error, data, prefix)) from None
        finally:
            _NESTING.reset(token)

    @classmethod
    def from_params(cls, params: Mapping[str, Any], prefix: str = ""):
        """The model from flat dotted parameters (``{"vehicle.quad_mass_kg": 1.0, ...}``).

        Only the keys under ``prefix`` are read (``"vehicle."`` for the vehicle group of a node's
        parameters); every one of them must be a field (a misspelt key is named, with a suggestion). When
        ``params`` come from the configuration files (a :class:`~quadpend_sim.settings.config.Section`),
        the error starts with the file, line and section where the bad value was set
        (``config/x.yaml:12: mpc_node: ...``), or with the ``--set`` item that set it (``--set
        'mpc_node.terminal_weight=foo': ...``).
        """
        data = unflatten(
            {key[len(prefix) :]: value for key, value in params.items() if key.startswith(prefix)}
        )
        token = _NESTING.set(_NESTING.get() + 1)
        try:
            return cls.model_validate(data)
        except ValidationError as error:
            message = describe_error(cls, error, data, prefix)
            where = _origin(error, message, prefix, params)
            # a file names its line and section, a --set item itself (as its type errors do)
            raise ConfigError(f"{where}: {message}" if where else message) from None
        finally:
            _NESTING.reset(token)

    def replace(self, **changes: Any):
        """A validated copy with ``changes`` (a nested group may be given as a mapping of its changes)."""
        data = self.model_dump()
        for key, value in changes.items():
            data[key] = (
                {**data[key], **value}
                if isinstance(value, Mapping) and isinstance(data.get(key), dict)
                else value
            )
        return type(self)(**data)

    def to_params(self, prefix: str = "") -> dict[str, Any]:
        """Flat dotted parameters of this model (tuples as lists): the inverse of :meth:`from_params`."""
        return flatten(self.model_dump(), prefix)


# ------------------------------------------------------------------------------------- flat <-> nested


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1}`` -> ``{"a": {"b": 1}}`` (ROS dotted names to nested groups)."""
    nested: dict[str, Any] = {}
    for key, value in flat.items():
        target = nested
        *groups, leaf = key.split(".")
        for group in groups:
            child = target.setdefault(group, {})
            if not isinstance(child, dict):
                raise ConfigError(f"{key}: {group} is a parameter, not a group")
            target = child
        target[leaf] = list(value) if isinstance(value, tuple) else value
    return nested


def flatten(nested: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``; tuples become lists (what rclpy declares)."""
    flat: dict[str, Any] = {}
    for key, value in nested.items():
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[prefix + key] = list(value) if isinstance(value, tuple) else value
    return flat


# -------------------------------------------------------------------------------------- leaf fields


class Leaf:
    """One declarable parameter of a model: dotted name, field info and annotation (for descriptors)."""

    def __init__(self, name: str, info: FieldInfo) -> None:
        self.name = name
        self.info = info
        self.description = info.description or ""

    @property
    def choices(self) -> tuple[Any, ...]:
        """The allowed values of an enumerated (``Literal``) field, empty for any other."""
        return get_args(self.info.annotation) if get_origin(self.info.annotation) is Literal else ()

    @property
    def bounds(self) -> tuple[float | None, float | None, bool]:
        """(lower, upper, exclusive-lower) bounds of a scalar field, None where unbounded."""
        low = high = None
        exclusive = False
        for item in self.info.metadata:
            if isinstance(item, Gt):
                low, exclusive = item.gt, True
            elif isinstance(item, Ge):
                low = item.ge
            elif isinstance(item, Lt):
                high = item.lt
            elif isinstance(item, Le):
                high = item.le
        return low, high, exclusive


def _nested_model(annotation: Any) -> type[BaseModel] | None:
    return annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None


def leaves(model: type[BaseModel], prefix: str = "") -> Iterator[Leaf]:
    """Every scalar or list field of ``model``, nested groups expanded to dotted names."""
    for name, info in model.model_fields.items():
        nested = _nested_model(info.annotation)
        if nested is not None:
            yield from leaves(nested, f"{prefix}{name}.")
        else:
            yield Leaf(prefix + name, info)


# ---------------------------------------------------------------------------------------- errors

_RULES = {
    "finite_number": "finite",
    "float_type": "a number",
    "float_parsing": "a number",
    "int_type": "an integer",
    "int_parsing": "an integer",
    "int_from_float": "an integer",
    "bool_type": "true or false",
    "bool_parsing": "true or false",
    "string_type": "a string",
    "tuple_type": "a list",
    "list_type": "a list",
    "model_type": "a group of keys",
    "model_attributes_type": "a group of keys",
    "dict_type": "a group of keys",
}
_BOUNDS = {
    "greater_than": ("gt", ">"),
    "greater_than_equal": ("ge", ">="),
    "less_than": ("lt", "<"),
    "less_than_equal": ("le", "<="),
}


def _field_at(model: type[BaseModel], loc: tuple) -> tuple[FieldInfo | None, type[BaseModel] | None]:
    """The field a pydantic error location points at, and the model holding it."""
    info: FieldInfo | None = None
    owner: type[BaseModel] | None = model
    for part in loc:
        if isinstance(part, int):
            continue
        if owner is None or part not in owner.model_fields:
            return None, owner
        info = owner.model_fields[part]
        nested = _nested_model(info.annotation)
        if nested is not None:
            owner = nested
    return info, owner


def _value_at(data: Any, loc: tuple) -> Any:
    for part in loc:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return None
    return data


def _key(prefix: str, loc: tuple) -> str:
    text = prefix
    for part in loc:
        text += (
            f"[{part}]" if isinstance(part, int) else (part if text.endswith(".") or not text else f".{part}")
        )
    return text


def _rule(error: dict, info: FieldInfo | None) -> str:
    kind = error["type"]
    ctx = error.get("ctx") or {}
    if kind in _BOUNDS:
        name, symbol = _BOUNDS[kind]
        bound = ctx[name]
        return (
            f"{symbol} {bound:g}"
            if isinstance(bound, (int, float)) and float(bound).is_integer()
            else f"{symbol} {bound!r}"
        )
    if kind == "literal_error":
        return "one of " + str(ctx["expected"]).replace(" or ", ", ")
    return _RULES.get(kind, error["msg"][0].lower() + error["msg"][1:])


def _reported_errors(error: ValidationError) -> list[dict]:
    """The errors of ``error`` worth reporting, the one to name first at the head."""
    errors = error.errors()
    # an item error also fails the length check (pydantic counts the valid items): report the item only
    item_fields = {tuple(e["loc"][:-1]) for e in errors if e["loc"] and isinstance(e["loc"][-1], int)}
    errors = [
        e for e in errors if not (e["type"] in ("too_short", "too_long") and tuple(e["loc"]) in item_fields)
    ]
    # a misspelt key is the cause of the "missing" error that comes with it: name it first
    errors.sort(key=lambda e: e["type"] != "extra_forbidden")
    return errors


def _origin(error: ValidationError, message: str, prefix: str, params: Mapping[str, Any]) -> str:
    """Where the value behind the first reported error was set (``Section.origin``), or ``""``.

    A field's error points at that field's key. A rule over a group (a model validator) points at the most
    recently set of the keys its message names; when those all come from the base file, the most recently
    set key of the group is the change that broke the rule (the hover rule names vehicle.max_thrust_n, an
    overlay may have raised a mass), unless that is a ``--set`` item, which is named only for a key the message
    names. Nothing is named when one of these keys changed after loading.
    """
    origin_of = getattr(params, "origin", None)
    if origin_of is None:
        return ""
    loc = [str(part) for part in _reported_errors(error)[0]["loc"] if not isinstance(part, int)]
    key = prefix + ".".join(loc)
    if key in params:
        origin = origin_of(key)
        return origin.where if origin else ""
    group = f"{key}." if loc else prefix
    under = [name for name in params if name.startswith(group)]
    named = [name for name in under if any(
        re.search(rf"(?<![\w.]){re.escape(text)}(?!\w)", message)
        for text in {name, name[len(prefix):], name[len(group):]})]
    origins = [origin_of(name) for name in under]
    if not origins or None in origins:
        return ""
    latest = max(origins, key=lambda origin: origin.layer)
    named_latest = max((origin_of(name) for name in named), key=lambda origin: origin.layer, default=None)
    if named_latest is not None and named_latest.layer > 0:
        return named_latest.where
    # no key the message names changed: the group's latest change is a guess, which a --set item of an unnamed key
    # (always the latest layer) is too often wrong about to be named
    return "" if latest.where.startswith("--set") else latest.where


def describe_error(model: type[BaseModel], error: ValidationError, data: Any, prefix: str = "") -> str:
    """One line for the first error of ``error`` (and how many more), naming key, rule and value."""
    errors = _reported_errors(error)
    first = errors[0]
    loc = tuple(first["loc"])
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    kind = first["type"]
    if kind == "value_error":  # a model validator: its message names its keys
        return f"{first['ctx']['error']}{more}"
    key = _key(prefix, loc)
    if kind == "extra_forbidden":
        _, owner = _field_at(model, loc[:-1])
        candidates = list(owner.model_fields) if owner is not None else []
        close = difflib.get_close_matches(str(loc[-1]), candidates, n=1, cutoff=0.6)
        hint = f" (did you mean {_key(prefix, (*loc[:-1], close[0]))!r}?)" if close else ""
        return f"{key}: unknown parameter{hint}{more}"
    if kind == "missing":
        return f"missing parameter {key}{more}"
    info, _ = _field_at(model, loc)
    rule = next((item.text for item in (info.metadata if info else ()) if isinstance(item, Rule)), None)
    field_loc = tuple(part for part in loc if not isinstance(part, int)) if loc else loc
    item_index = isinstance(loc[-1], int) if loc else False
    if rule is not None:  # the field's own phrasing, with the whole value
        return f"{_key(prefix, field_loc)} must be {rule}, got {_value_at(data, field_loc)!r}{more}"
    if kind in ("too_short", "too_long"):
        value = _value_at(data, loc)
        length = _length_rule(info)
        return f"{key} must have {length} entries, got {len(value)}: {list(value)!r}{more}"
    got = f"got {first['input']!r}"
    if item_index:
        got += f" in {list(_value_at(data, loc[:-1]))!r}"
    return f"{key} must be {_rule(first, info)}, {got}{more}"


def _length_rule(info: FieldInfo | None) -> str:
    """'8', 'at least 1' or 'between 2 and 4' from the MinLen/MaxLen metadata of a list field."""
    low = next(
        (item.min_length for item in (info.metadata if info else ()) if isinstance(item, MinLen)), None
    )
    high = next(
        (item.max_length for item in (info.metadata if info else ()) if isinstance(item, MaxLen)), None
    )
    if low == high:
        return str(low)
    if high is None:
        return f"at least {low}"
    return f"at most {high}" if low is None else f"between {low} and {high}"


# ================================================================================== /** (shared)


class VehicleParams(Settings):
    """Quadrotor and double-pendulum parameters (paper Tables 1-2, Section 4.1); ``vehicle.*`` in ``/**``."""

    key_prefix: ClassVar[str] = "vehicle"

    quad_mass_kg: PositiveFloat = Field(description="quadrotor mass m, Table 1 (kg)")
    arm_length_m: PositiveFloat = Field(description="rotor arm length l, centre to rotor axis, Table 1 (m)")
    inertia_xx_kg_m2: PositiveFloat = Field(description="roll moment of inertia Ixx, Table 1 (kg m^2)")
    inertia_yy_kg_m2: PositiveFloat = Field(description="pitch moment of inertia Iyy, Table 1 (kg m^2)")
    inertia_zz_kg_m2: PositiveFloat = Field(description="yaw moment of inertia Izz, Table 1 (kg m^2)")
    thrust_coefficient_n_s2: PositiveFloat = Field(
        description="rotor thrust coefficient b, thrust = b Omega^2, Table 1 (N s^2)"
    )
    drag_coefficient_n_m_s2: PositiveFloat = Field(
        description="rotor drag coefficient d, yaw torque = d Omega^2, Table 1 (N m s^2)"
    )
    mass1_kg: PositiveFloat = Field(description="first pendulum point mass m1, Table 2 (kg)")
    mass2_kg: PositiveFloat = Field(description="second pendulum point mass m2, Table 2 (kg)")
    link1_length_m: PositiveFloat = Field(
        description="length L1 of the massless link hinge -> m1, Table 2 (m)"
    )
    link2_length_m: PositiveFloat = Field(description="length L2 of the massless link m1 -> m2, Table 2 (m)")
    gravity_m_s2: PositiveFloat = Field(description="gravitational acceleration g, acting along -z (m/s^2)")
    max_thrust_n: PositiveFloat = Field(description="collective thrust limit, Section 4.1 (N)")
    motor_time_constant_s: NonNegativeFloat = Field(
        description="first-order rotor lag on Omega^2; 0 = off as in the paper (s)"
    )

    @model_validator(mode="after")
    def _can_hover(self):
        if self.max_thrust_n < self.hover_thrust_n:
            raise ValueError(
                f"cannot hover: limit {self.max_thrust_n:.6g} N < required "
                f"{self.hover_thrust_n:.6g} N (vehicle.max_thrust_n)"
            )
        return self

    @property
    def total_mass_kg(self) -> float:
        """M_tot = m + m1 + m2 (kg): the mass the thrust carries at hover (paper Eq. 11)."""
        return self.quad_mass_kg + self.mass1_kg + self.mass2_kg

    @property
    def hover_thrust_n(self) -> float:
        """U1 at hover, M_tot g (N) (paper Eq. 11)."""
        return self.total_mass_kg * self.gravity_m_s2


class HorizonSettings(Settings):
    """The MPC preview the trajectory node publishes and the MPC consumes (``horizon.*`` in ``/**``)."""

    key_prefix: ClassVar[str] = "horizon"

    steps: count(1, 1000) = Field(
        description="N, number of MPC steps; the preview has N + 1 points (count); the paper's 10"
    )
    dt_s: FinitePositive = Field(
        description="spacing of the preview points = MPC step (s); the paper's 0.1 s"
    )


class RunModeSettings(Settings):
    """The shared tick and clock mode every node of the graph needs (``/**`` keys)."""

    tick_s: FinitePositive = Field(
        description="simulation tick = state period = inner-loop period (s); the paper's 0.01 s"
    )
    clock_mode: Literal["lockstep", "realtime"] = Field(
        description="'lockstep' (sim publishes /clock, waits for each tick's command; repeatable) or "
        "'realtime' (paced by the wall clock, tick source realtime_clock; latest inputs)"
    )


class PathSettings(Settings):
    """The planned path (``/**`` keys), shared by trajectory_node and the swing-free planner (Section 4.1)."""

    parabola_linear_coeff: Float = Field(description="a in the path z = a x + b x^2 (Section 4.1: 2) (1)")
    parabola_quadratic_coeff: Float = Field(
        description="b in the path z = a x + b x^2 (Section 4.1: -0.066) (1/m)"
    )
    start_x_m: Float = Field(description="x where the motion starts; held before motion_start_s (m)")
    end_x_m: Float = Field(
        description="x where the motion ends and is held (paper scenario: the apex a/(2|b|)) (m)"
    )


class SharedParameters(RunModeSettings, PathSettings):
    """The ``/**`` section: what every node declares besides its own section."""

    vehicle: VehicleParams = Field(description="quadrotor and pendulum (Tables 1-2)")
    duration_s: FinitePositive = Field(description=f"simulated time of one run (s), at most {MAX_RUN_TICKS} "
                                                   "ticks (duration_s / tick_s); the paper's 32 s")
    horizon: HorizonSettings = Field(description="MPC preview (Section 4.1: 10 steps of 0.1 s)")
    viewer_feed_rate_hz: Annotated[Float, Field(ge=0, le=1000), Rule("a finite number in [0, 1000]")] = Field(
        description="sim_node and the outer loop copy the state and the attitude setpoint to viewer/state and "
        "viewer/attitude_setpoint at most this often (wall clock, Hz), for live views, so that what a view "
        "costs the graph does not grow with its speed; the other nodes ignore it; 0 = every tick (Hz, "
        "[0, 1000])"
    )

    @model_validator(mode="after")
    def _bounded_run(self):
        ticks = self.duration_s / self.tick_s
        if round(ticks) < 1:  # a run of tick 0 alone: nothing is flown
            raise ValueError(f"duration_s / tick_s must be at least 1 tick, got {self.duration_s!r} / "
                             f"{self.tick_s!r} = {ticks:.6g}")
        if ticks > MAX_RUN_TICKS:
            raise ValueError(
                f"duration_s / tick_s must be <= {MAX_RUN_TICKS} ticks, got {self.duration_s!r} / "
                f"{self.tick_s!r} = {ticks:.6g}"
            )
        return self

    @property
    def final_tick(self) -> int:
        """The run's last tick, ``duration_s / tick_s`` rounded (its state is the run's last)."""
        return round(self.duration_s / self.tick_s)


# ===================================================================================== sim_node


class PlantSettings(Settings):
    """How the plant integrates its equations of motion over one tick (``plant.*`` in ``sim_node``)."""

    key_prefix: ClassVar[str] = "plant"

    integrator: Literal["rk4", "euler"] = Field(
        description="'rk4' (fixed-step, rk4_substeps per tick) or 'euler' (one explicit step per "
        "tick, the paper's)"
    )
    rk4_substeps: Int = Field(ge=1, le=1000, description="RK4 steps per tick, >= 1 (count)")


#: integrator names accepted by :class:`PlantSettings`
INTEGRATORS = ("rk4", "euler")


class WindSettings(Settings):
    """Horizontal wind forces on the quadrotor and on each pendulum mass (off in the paper scenario).

    Each body i in (quad, mass1, mass2) feels ``(mean_i + gust_amplitude_i * g(t)) * [cos a, sin a]`` with
    ``a = direction_rad`` and ``g(t)`` a unit-RMS sum of ``gust_components`` sinusoids whose frequencies
    (log-uniform in the band) and phases are drawn once from ``numpy.random.default_rng(seed)``.
    """

    key_prefix: ClassVar[str] = "wind"

    enabled: Bool = Field(description="apply wind forces at all (bool)")
    direction_rad: Float = Field(description="direction the wind pushes toward, from +x toward +y (rad)")
    quad_mean_force_n: Float = Field(description="constant wind force on the quadrotor (N)")
    mass1_mean_force_n: Float = Field(description="constant wind force on pendulum mass m1 (N)")
    mass2_mean_force_n: Float = Field(description="constant wind force on pendulum mass m2 (N)")
    quad_gust_amplitude_n: NonNegativeFloat = Field(description="RMS gust force on the quadrotor, >= 0 (N)")
    mass1_gust_amplitude_n: NonNegativeFloat = Field(description="RMS gust force on m1, >= 0 (N)")
    mass2_gust_amplitude_n: NonNegativeFloat = Field(description="RMS gust force on m2, >= 0 (N)")
    gust_min_frequency_hz: PositiveFloat = Field(description="lowest gust frequency, > 0 (Hz)")
    gust_max_frequency_hz: PositiveFloat = Field(
        description="highest gust frequency, >= gust_min_frequency_hz (Hz)"
    )
    gust_components: Int = Field(
        ge=1, le=10_000, description="number of sinusoids in the gust signal (count)"
    )
    seed: Int = Field(ge=0, description="seed of the gust frequencies and phases, >= 0")

    @model_validator(mode="after")
    def _band(self):
        if self.gust_max_frequency_hz < self.gust_min_frequency_hz:
            raise ValueError(
                f"wind.gust_max_frequency_hz must be >= wind.gust_min_frequency_hz "
                f"({self.gust_min_frequency_hz!r}), got {self.gust_max_frequency_hz!r}"
            )
        return self


class NoiseSettings(Settings):
    """Standard deviations of the zero-mean Gaussian measurement noise, per channel of the 16-state."""

    key_prefix: ClassVar[str] = "noise"

    position_std_m: NonNegativeFloat = Field(description="noise on x, y, z (m)")
    attitude_std_rad: NonNegativeFloat = Field(description="noise on roll, pitch, yaw (rad)")
    pendulum_angle_std_rad: NonNegativeFloat = Field(description="noise on theta1, theta2 (rad)")
    velocity_std_m_s: NonNegativeFloat = Field(description="noise on the quadrotor velocity (m/s)")
    body_rate_std_rad_s: NonNegativeFloat = Field(description="noise on the body rates p, q, r (rad/s)")
    pendulum_rate_std_rad_s: NonNegativeFloat = Field(description="noise on the pendulum angle rates (rad/s)")
    seed: Int = Field(ge=0, description="seed of numpy.random.default_rng for the noise, >= 0")


class DivergenceLimits(Settings):
    """When a run is declared blown up (``divergence.*`` in ``sim_node``; checked every tick)."""

    key_prefix: ClassVar[str] = "divergence"

    max_pendulum_angle_rad: FinitePositive = Field(
        description="|theta1| or |theta2| beyond this ends the run (rad)"
    )
    max_tilt_rad: FinitePositive = Field(description="|roll| or |pitch| beyond this ends the run (rad)")
    max_position_error_m: FinitePositive = Field(
        description="x-z distance from the latest reference beyond this ends the run (m)"
    )
    max_saturated_ticks: count(0) = Field(
        description="consecutive ticks of saturated thrust ('thrust pinned') that end the run; 0 = "
        "unchecked (count)"
    )


class _Scales:
    """Field metadata of a :class:`PlantOverrides` factor: the VehicleParams fields it multiplies."""

    def __init__(self, targets: tuple[str, ...]) -> None:
        self.targets = targets


def _factor(what: str, *targets: str) -> Any:
    """A finite factor > 0 on the plant's ``targets`` (VehicleParams fields), described by them."""
    described = ", ".join(f"vehicle.{target}" for target in targets)
    description = f"plant {what} / {described} (factor)"
    return Annotated[FinitePositive, _Scales(targets), Field(description=description)]


class PlantOverrides(Settings):
    """Model mismatch (``plant_overrides.*`` in ``sim_node``; docs/physics.md, section 9): factors on the
    simulated plant's vehicle parameters, on its rotors' thrust coefficient, and extra rotor lag. The
    controllers keep the nominal ``vehicle.*``; all factors 1 and no extra lag is the nominal plant."""

    key_prefix: ClassVar[str] = "plant_overrides"

    quad_mass_scale: _factor("quadrotor mass", "quad_mass_kg")
    mass1_scale: _factor("m1", "mass1_kg")
    mass2_scale: _factor("m2", "mass2_kg")
    link1_length_scale: _factor("L1", "link1_length_m")
    link2_length_scale: _factor("L2", "link2_length_m")
    inertia_scale: _factor("Ixx, Iyy, Izz (all three axes)", "inertia_xx_kg_m2", "inertia_yy_kg_m2",
                           "inertia_zz_kg_m2")
    extra_motor_time_constant_s: NonNegativeFloat = Field(
        description="rotor lag added to vehicle.motor_time_constant_s in the plant only, >= 0 (s)"
    )
    # not a _factor: the plant's vehicle keeps the nominal b, which its allocation inverts Eq. 3 with
    thrust_coefficient_scale: FinitePositive = Field(
        description="thrust per Omega^2 of the plant's rotors / vehicle.thrust_coefficient_n_s2; the "
        "commanded U is still allocated with the nominal b and per-rotor speed limit (factor)"
    )

    @classmethod
    def scaled_fields(cls) -> dict[str, tuple[str, ...]]:
        """factor -> the VehicleParams fields it multiplies."""
        return {name: item.targets for name, info in cls.model_fields.items()
                for item in info.metadata if isinstance(item, _Scales)}

    def apply(self, nominal: VehicleParams) -> VehicleParams:
        """The vehicle the plant integrates: ``nominal`` with the factors and the extra lag applied.

        ``thrust_coefficient_scale`` is not applied here: the plant allocates with this vehicle's (nominal)
        ``b`` and its rotors give ``thrust_coefficient_scale * b``
        (:class:`quadpend_sim.physics.plant.Plant`).

        Raises
        ------
        ConfigError
            When the perturbed vehicle is invalid (e.g. it can no longer hover within ``max_thrust_n``, or,
            with the rotors' thrust coefficient, within ``thrust_coefficient_scale * max_thrust_n``).
        """
        changes = {target: getattr(nominal, target) * getattr(self, name)
                   for name, targets in self.scaled_fields().items() for target in targets}
        changes["motor_time_constant_s"] = nominal.motor_time_constant_s + self.extra_motor_time_constant_s
        scale = self.thrust_coefficient_scale
        try:
            vehicle = nominal.replace(**changes)
            if scale != 1.0:  # at the nominal per-rotor speed limit the rotors give scale * max_thrust_n
                vehicle.replace(max_thrust_n=scale * vehicle.max_thrust_n)
            return vehicle
        except ConfigError as error:
            rotors = f" at plant_overrides.thrust_coefficient_scale = {scale!r}" if scale != 1.0 else ""
            raise ConfigError(f"plant_overrides: the perturbed plant is invalid{rotors}: {error}") from None


def _gate_entry(entry: str) -> str:
    parts = entry.rsplit(":", 2)
    if len(parts) != 3 or parts[1] not in ("subscribers", "publishers") or not parts[2].isdigit():
        raise ValueError(f"start_gate entry must be 'topic:subscribers|publishers:N', got {entry!r}")
    return entry


class SimNodeParameters(SharedParameters):
    """Everything ``sim_node`` declares: shared keys, clock, start gate, fail-safe and the plant groups."""

    initial_state: floats(16) = Field(
        description="initial 16-element state, layout of docs/architecture.md (SI, rad)"
    )
    lockstep_timeout_s: FinitePositive = Field(
        description="lockstep: wall time to wait for a tick's command before counting it missed (s)"
    )
    visualization_every_ticks: count(0) = Field(
        description="publish pose, markers and flown path every N ticks; 0 = never (count)"
    )
    diagnostics_every_ticks: count(0) = Field(
        description="publish the running status on diagnostics every N ticks (100 = 1 Hz at tick_s 0.01); 0 = "
        "only at the run's end (count)"
    )
    flown_path_points: count(1) = Field(
        description="the flown path holds the last N visualised points, so each message costs O(1) per tick "
        "however long the run (count)"
    )
    realtime_clock: Literal["timer", "deadline"] = Field(
        description="realtime tick source: 'timer' (an rclpy timer; a late tick pushes the schedule back) or "
        "'deadline' (a thread sleeping to absolute deadlines t0 + k tick_s; the plant keeps the wall clock)"
    )
    realtime_max_catchup_ticks: count(0) = Field(
        description="realtime, deadline clock: a tick at most this many periods late runs the missed ones "
        "back to back; later, the schedule slips (counted, and the drift keeps it) rather than run the "
        "plant open loop; 0 = slip at once (count)"
    )
    realtime_fifo_priority: Annotated[Int, Field(ge=0, le=99), Rule("an integer in 0..99")] = Field(
        description="realtime, deadline clock: SCHED_FIFO priority 1-99 of the tick thread (needs "
        "CAP_SYS_NICE or RLIMIT_RTPRIO >= the priority; refused: the normal scheduler, said once in the "
        "log); 0 = the normal scheduler (-)"
    )
    start_gate: tuple[Str, ...] = Field(
        description="'topic:subscribers|publishers:min' entries that must hold on the graph before tick 0"
    )
    start_timeout_s: FinitePositive = Field(
        description="give up (exit 1) when the start gate is not met within this wall time (s)"
    )
    stale_command_ticks: count(0) = Field(
        description="ticks without a valid command before the fail-safe (hover thrust, zero torques) (count)"
    )

    @model_validator(mode="after")
    def _gate(self):
        for entry in self.start_gate:
            _gate_entry(entry)
        return self

    divergence: DivergenceLimits = Field(description="divergence limits (exit status 3)")
    plant: PlantSettings = Field(description="integrator")
    noise: NoiseSettings = Field(description="measurement noise")
    wind: WindSettings = Field(description="wind and gusts")
    plant_overrides: PlantOverrides = Field(description="model mismatch: the simulated plant only")

    @property
    def plant_vehicle(self) -> VehicleParams:
        """The vehicle the plant integrates: ``vehicle`` with ``plant_overrides`` applied."""
        return self.plant_overrides.apply(self.vehicle)


# ============================================================================== trajectory_node

#: Names accepted by ``TrajectorySettings.time_law``.
TIME_LAWS = ("constant_speed", "minimum_jerk", "step", "trapezoid")


class TrajectorySettings(PathSettings):
    """Path and time law of the reference: the shared ``/**`` path keys and the ``trajectory_node`` section.

    The parabola is Section 4.1's; every time-law field is our assumption (the paper gives none).
    """

    time_law: Literal["constant_speed", "minimum_jerk", "step", "trapezoid"] = Field(
        description="x_d(t) law: trapezoid | constant_speed | minimum_jerk | step (-)"
    )
    motion_start_s: NonNegativeFloat = Field(
        description="time the motion starts; for time_law step, the instant of the jump (s)"
    )
    motion_duration_s: PositiveFloat = Field(
        description="duration of the motion from start_x_m to end_x_m (unused by step) (s)"
    )
    ramp_time_s: NonNegativeFloat = Field(
        description="trapezoid: duration of each constant-acceleration ramp, 0 < ramp <= "
        "motion_duration_s / 2 "
        "(unused by the other laws) (s)"
    )

    @model_validator(mode="after")
    def _ramp(self):
        if self.time_law == "trapezoid" and not 0.0 < self.ramp_time_s <= 0.5 * self.motion_duration_s:
            raise ValueError(
                f"ramp_time_s must be in (0, motion_duration_s/2 = {0.5 * self.motion_duration_s!r}] "
                f"for time_law trapezoid, got {self.ramp_time_s!r}"
            )
        return self


class TrajectoryNodeParameters(SharedParameters, TrajectorySettings):
    """Everything ``trajectory_node`` declares."""

    planned_path_points: count(2, 100_000) = Field(
        description="number of poses in the published planned path (count)"
    )


# ================================================================================ recorder_node


class RecorderSettings(Settings):
    """The ``recorder_node`` section of config/paper.yaml."""

    output_dir: Str = Field(
        description="bag directory to create, must not exist; '' = "
        "quadpend_<YYYY_MM_DD-HH_MM_SS> in the working directory (path)"
    )
    topics: tuple[Str, ...] = Field(
        description="topics to record, relative to the namespace (docs/recording.md), or [all] (names)"
    )
    run_info: Str = Field(description="the run's resolved configuration as YAML text (text)")
    run_info_path: Str = Field(
        description="file holding the run's resolved configuration; at most one of "
        "run_info, run_info_path (path)"
    )
    queue_depth: count(1, 1_000_000) = Field(description="history depth of each subscription (messages)")
    flush_period_s: FinitePositive = Field(
        description="close the MCAP chunk and flush the file this often; bounds the loss when killed (s)"
    )
    status_period_s: FinitePositive = Field(description="period of recorder/status (s)")
    ready_file: Str = Field(description="file written once recording; '' = none (path)")

    @model_validator(mode="after")
    def _sources(self):
        from quadpend_sim.bag.writer import select_topics

        try:
            select_topics(self.topics)
        except ConfigError as error:
            raise ValueError(str(error)) from None
        if self.run_info and self.run_info_path:
            raise ValueError(
                f"recorder_node: set run_info or run_info_path, not both "
                f"(run_info_path={self.run_info_path!r})"
            )
        return self


class RecorderNodeParameters(SharedParameters, RecorderSettings):
    """Everything ``recorder_node`` declares."""


#: node section name -> the model of what that node declares (quadpend_control adds its nodes)
class BridgeSettings(Settings):
    """The ``foxglove_bridge_node`` section of config/paper.yaml (the live view)."""

    host: Annotated[Str, Field(min_length=1)] = Field(
        description="address the Foxglove WebSocket server binds to; anything but loopback exposes the run: "
        "the protocol has no authentication"
    )
    port: Annotated[Int, Field(ge=0, le=65535), Rule("an integer in 0..65535")] = Field(
        description="TCP port of the server, 0 = any free port (0..65535)"
    )
    scene_every_ticks: count(1) = Field(
        description="send the 3-D scene every N state ticks (count)"
    )
    paths_every_scenes: count(1) = Field(
        description="send the planned path and the two trails with every Nth scene (count); the viewer "
        "keeps an entity until it is sent again, so the bodies move at the scene rate and the paths follow "
        "at this one"
    )
    plot_every_ticks: count(1) = Field(
        description="send the plot sample (/quadpend/plot) every N state ticks (count); 1 = every tick"
    )
    sample_rate_hz: Annotated[Float, Field(ge=0, le=1000), Rule("a finite number in [0, 1000]")] = Field(
        description="take the newest state and attitude setpoint this often (wall clock, Hz) instead of every "
        "message, so that the bridge's CPU does not grow with the graph's speed (a lockstep run publishes "
        "1000+ states a second); the scene and plot decimation then applies to the sampled ticks; 0 = every "
        "message as it arrives (Hz, [0, 1000])"
    )
    send_period_s: Annotated[Float, Field(gt=0, le=1), Rule("a finite number in (0, 1]")] = Field(
        description="queued messages go to the server together once per period of wall time (s, (0, 1]): "
        "its sender wakes once per batch instead of once per message; a viewer sees them up to this late; "
        "sampling, every whole number of sample periods that fits in it (at least one)"
    )
    trail_max_points: count(2) = Field(description="longest flown-path trail kept per body (points)")
    thrust_arrow_m_per_n: FinitePositive = Field(description="length of the thrust arrow per newton of U1 (m/N)")
    body_size_m: FinitePositive = Field(description="edge of the square drawn for the quadrotor body (m)")
    ready_file: Str = Field(description="file written with the URL once serving; '' = none (path)")


class FoxgloveBridgeNodeParameters(SharedParameters, BridgeSettings):
    """Everything ``foxglove_bridge_node`` declares."""


SIM_NODE_MODELS: dict[str, type[Settings]] = {
    "sim_node": SimNodeParameters,
    "trajectory_node": TrajectoryNodeParameters,
    "recorder_node": RecorderNodeParameters,
    "foxglove_bridge_node": FoxgloveBridgeNodeParameters,
}
