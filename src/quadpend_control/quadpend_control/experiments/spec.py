"""Sweep and tuning specs (pydantic models) and their expansion into runs.

A spec names a base configuration (config/paper.yaml + ``overlays`` + ``set``, as ``quadpend headless``
takes them), the factors, the outer loops and the metrics. A factor key is a configuration key as ``--set``
writes it (``mpc_node.input_weights``, ``vehicle.mass1_kg``), optionally with an element index into a list of
numbers (``mpc_node.input_weights[1]``). Every run is the base plus one ``--set`` per factor, so each run is
exactly one ``quadpend headless`` command (:func:`replay_command`).

Expansion: ``outer × grid × samples``. Monte-Carlo sample ``i`` draws its factor values from
``numpy.random.default_rng(seed_i)`` with ``seed_i`` from ``SeedSequence([seed, i])``; the same sample
(the same perturbed plant, the same noise) is flown by every outer loop and grid point, so comparisons are
paired. ``seed_keys`` (e.g. ``sim_node.noise.seed``) receive ``seed_i`` too.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pydantic
import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, FiniteFloat, model_validator

from quadpend_sim.errors import ConfigError
from quadpend_sim.metrics import RunMetrics
from quadpend_sim.settings import config

#: The default outer loops of a sweep (the paper's pair); any registered loop may be named.
OUTER_LOOPS = ("mpc", "pd")
#: Metrics a run reports: the fields of RunMetrics (what ``quadpend headless --json`` prints) + MPC failures.
METRICS = (*RunMetrics.__dataclass_fields__, "mpc_failures")
#: Metrics every sweep records, whatever its ``metrics``: ``sweep report`` plots swing against tracking.
REPORTED_METRICS = ("max_abs_theta2_rad", "path_rmse_m")
#: Metrics that are wall-clock measurements: they differ between two flights of the same run.
TIMING_METRICS = ("mpc_solve_time_mean_s", "mpc_solve_time_p99_s", "mpc_solve_time_max_s")
#: Default cap on the number of runs one spec may expand to (``max_runs`` in the spec changes it).
DEFAULT_MAX_RUNS = 10_000


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Interval(_Strict):
    """A distribution on [low, high), high > low."""

    low: FiniteFloat
    high: FiniteFloat

    @model_validator(mode="after")
    def _ordered(self):
        if not self.high > self.low:
            raise ValueError(f"high must be > low, got low={self.low!r} high={self.high!r}")
        return self


class Uniform(_Interval):
    """Uniform on [low, high)."""

    distribution: Literal["uniform"]

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.low, self.high))


class Normal(_Strict):
    """Normal with mean and standard deviation."""

    distribution: Literal["normal"]
    mean: FiniteFloat
    std: FiniteFloat = Field(gt=0)

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.normal(self.mean, self.std))


class LogUniform(_Interval):
    """log(value) uniform on [log low, log high)."""

    distribution: Literal["log_uniform"]
    low: FiniteFloat = Field(gt=0)
    high: FiniteFloat = Field(gt=0)

    def draw(self, rng: np.random.Generator) -> float:
        return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))


Distribution = Annotated[Uniform | Normal | LogUniform, Field(discriminator="distribution")]


class MonteCarlo(_Strict):
    samples: int = Field(ge=1)
    seed: int = Field(default=0, ge=0)
    seed_keys: list[str] = []
    factors: dict[str, Distribution] = {}


def _registered_outer(name: str) -> str:
    from quadpend_control.controllers import registry

    problem = registry.outer_problem(name)  # built-in and plug-in loops (entry points)
    if problem is not None:
        raise ValueError(problem)
    return name


#: the name of a registered outer loop
OuterName = Annotated[str, AfterValidator(_registered_outer)]


def _distinct(names: list[str]) -> list[str]:
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ValueError(f"names {', '.join(map(repr, repeated))} more than once")
    return names


class _BaseSpec(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    overlays: list[str] = []
    overrides: list[str] = Field(default=[], alias="set")


class SweepSpec(_BaseSpec):
    """``quadpend sweep`` spec (docs/experiments.md)."""

    outer: list[OuterName] = Field(default=list(OUTER_LOOPS), min_length=1)
    grid: dict[str, list[Any]] = {}
    monte_carlo: MonteCarlo | None = None
    metrics: list[str] | None = None
    max_runs: int = Field(default=DEFAULT_MAX_RUNS, ge=1)


class TuneParameter(_Strict):
    low: FiniteFloat
    high: FiniteFloat
    log: bool = False

    @model_validator(mode="after")
    def _ordered(self):
        if not self.high > self.low:
            raise ValueError(f"high must be > low, got low={self.low!r} high={self.high!r}")
        if self.log and self.low <= 0:
            raise ValueError(f"a log range needs low > 0, got {self.low!r}")
        return self


class TuneSpec(_BaseSpec):
    """``quadpend tune`` spec (docs/experiments.md)."""

    outer: OuterName = "mpc"
    parameters: dict[str, TuneParameter] = Field(min_length=1)
    objectives: Annotated[list[str], AfterValidator(_distinct)] = Field(
        default=["max_abs_theta2_rad", "path_rmse_m"], min_length=1)
    trials: int = Field(default=32, ge=1)
    seed: int = Field(default=0, ge=0)


# ------------------------------------------------------------------------------------------ loading

def _one_line(path: Path, error: pydantic.ValidationError) -> str:
    first = error.errors()[0]
    where = ".".join(str(part) for part in first["loc"] if not str(part).startswith("function-after"))
    if first["type"] == "extra_forbidden":
        return f"{path}: unknown key {where!r}"
    if first["type"] == "missing":
        return f"{path}: missing key {where!r}"
    message = first["msg"].removeprefix("Value error, ")
    return f"{path}: {where or 'spec'}: {message} (got {first.get('input')!r})"


def load_spec(path: Path, model: type[_BaseSpec]) -> Any:
    """Read and validate a spec file; every problem is a one-line ConfigError naming the key or value."""
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except OSError as error:
        raise ConfigError(f"{path}: cannot read spec: {error.strerror or error}") from None
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: invalid YAML: {str(error).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a spec must be a mapping of keys (name, outer, grid, ...)")
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as error:
        raise ConfigError(_one_line(Path(path), error)) from None


# --------------------------------------------------------------------------------------- keys, values

@dataclass(frozen=True)
class Key:
    """A factor key: configuration node, dotted key, and an optional list element index."""

    text: str      # as written in the spec
    node: str      # node section, or config.SHARED
    key: str
    index: int | None

    @property
    def set_name(self) -> str:
        """The left-hand side of ``--set`` for this key (without the index)."""
        return self.key if self.node == config.SHARED else f"{self.node}.{self.key}"


def resolve_key(layers: config.Layers, text: str, where: str) -> Key:
    """Parse ``node.key`` / ``key`` / ``...[i]`` against the base layers (ConfigError if unknown)."""
    name, index = text, None
    if text.endswith("]") and "[" in text:
        name, _, rest = text.partition("[")
        try:
            index = int(rest[:-1])
        except ValueError:
            raise ConfigError(f"{where}: {text!r}: the index in [...] must be an integer") from None
    head, dot, rest = name.partition(".")
    if dot and head in layers and head != config.SHARED and rest:
        node, key = head, rest
    else:
        node, key = config.SHARED, name
    shared = node != config.SHARED and key in layers.get(config.SHARED, {})
    if key not in layers.get(node, {}) and not shared:
        # the loader's own message, with its suggestion
        try:
            config.apply_overrides(layers, [f"{name}=0"])
        except ConfigError as error:
            raise ConfigError(f"{where}: {str(error).split(': ', 1)[-1]}") from None
    value = _value(layers, Key(text, node, key, None))
    if index is not None:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: {text!r}: {name} is not a list, it cannot be indexed")
        if not 0 <= index < len(value):
            raise ConfigError(f"{where}: {text!r}: index {index} outside 0..{len(value) - 1}")
    return Key(text, node, key, index)


def _value(layers: config.Layers, key: Key) -> Any:
    params = layers.get(key.node, {})
    value = params[key.key] if key.key in params else layers[config.SHARED][key.key]
    return value[key.index] if key.index is not None else value


def is_numeric(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def format_value(value: Any) -> str:
    """A value as a ``--set`` right-hand side that the loader reads back exactly (floats by repr)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else (".nan" if math.isnan(value) else
                                                          ("-.inf" if value < 0 else ".inf"))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)  # a double-quoted YAML scalar stays a string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_value(item) for item in value) + "]"
    raise ConfigError(f"cannot write {value!r} as a configuration value")


def set_items(layers: config.Layers, keys: tuple[Key, ...] | list[Key], values: list[Any]) -> list[str]:
    """The ``--set`` items that give each key its value; indexed keys into one list share one item."""
    assigned: dict[str, Any] = {}
    for key, value in zip(keys, values, strict=True):
        if key.index is None:
            assigned[key.set_name] = value
            continue
        items = assigned.get(key.set_name)
        if not isinstance(items, list):
            items = list(_value(layers, Key(key.text, key.node, key.key, None)))
        items[key.index] = float(value) if isinstance(items[key.index], float) else value
        assigned[key.set_name] = items
    return [f"{name}={format_value(value)}" for name, value in assigned.items()]


def config_hash(outer: str, layers: config.Layers) -> str:
    """sha256 of the resolved configuration and the outer loop: the identity of a run."""
    text = json.dumps({"outer": outer, "layers": layers}, sort_keys=True, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


# ------------------------------------------------------------------------------------------ expansion

@dataclass(frozen=True)
class RunTask:
    """One run: what the worker needs, plus the bookkeeping columns of its result row."""

    run_id: str
    config_hash: str
    outer: str
    sample: int
    seed: int
    factors: dict[str, Any]     # factor key text -> resolved value
    overrides: tuple[str, ...]  # the complete --set list (spec set + factors + seeds)
    layers: config.Layers


@dataclass(frozen=True)
class Plan:
    """A validated spec expanded into runs."""

    spec: SweepSpec
    spec_path: Path
    overlays: tuple[Path, ...]
    base: config.Layers           # paper.yaml + overlays + spec set
    grid_keys: tuple[Key, ...]
    mc_keys: tuple[Key, ...]
    metrics: tuple[str, ...]
    tasks: tuple[RunTask, ...]

    @property
    def factor_names(self) -> tuple[str, ...]:
        return tuple(k.text for k in self.grid_keys + self.mc_keys)


def sample_seed(seed: int, sample: int) -> int:
    """Seed of Monte-Carlo sample ``sample``: deterministic, distinct per sample, 0 <= seed < 2**63."""
    return int(np.random.SeedSequence([seed, sample]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def plugin_sections(spec: SweepSpec | TuneSpec) -> dict[str, dict[str, Any]]:
    """The default sections of the spec's outer loops (``config.load_config``'s ``extra_sections``)."""
    from quadpend_control.controllers import registry

    return registry.default_sections([spec.outer] if isinstance(spec.outer, str) else spec.outer)


def base_layers(spec: SweepSpec | TuneSpec, spec_path: Path) -> tuple[tuple[Path, ...], config.Layers]:
    """Overlays (relative paths are relative to the spec file) and paper.yaml + overlays + the sections of the
    spec's outer loops that these lack (a plug-in's, with its defaults, so that ``set``, a grid, the factors and
    the tuned parameters can name its keys) + ``set``."""
    overlays = tuple((spec_path.parent / p).resolve() if not Path(p).is_absolute() else Path(p)
                     for p in spec.overlays)
    try:
        return overlays, config.load_config(overlays, spec.overrides, extra_sections=plugin_sections(spec))
    except ConfigError as error:
        raise ConfigError(f"{spec_path}: {error}") from None


def expand(spec: SweepSpec, spec_path: Path) -> Plan:
    """Validate ``spec`` against the configuration and expand it into runs (ConfigError before any run: also for
    a value one run's settings refuse)."""
    from quadpend_control.runner.headless import check_settings

    overlays, base = base_layers(spec, spec_path)
    grid_keys = tuple(resolve_key(base, text, f"{spec_path}: grid") for text in spec.grid)
    mc = spec.monte_carlo
    mc_keys = tuple(resolve_key(base, text, f"{spec_path}: monte_carlo.factors")
                    for text in (mc.factors if mc else {}))
    for key in mc_keys:
        value = _value(base, key)
        if not is_numeric(value):
            raise ConfigError(f"{spec_path}: monte_carlo.factors: {key.text!r} is not a numeric key "
                              f"(its value is {value!r}); a distribution needs a number")
        if isinstance(value, int):
            raise ConfigError(f"{spec_path}: monte_carlo.factors: {key.text!r} is an integer key (its value is "
                              f"{value!r}) and a distribution draws real numbers; give its values in grid")
    seed_keys = tuple(resolve_key(base, text, f"{spec_path}: monte_carlo.seed_keys")
                      for text in (mc.seed_keys if mc else ()))
    for key in seed_keys:
        value = _value(base, key)
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(f"{spec_path}: monte_carlo.seed_keys: {key.text!r} is not an integer key "
                              f"(its value is {value!r})")
    overlap = set(k.text for k in grid_keys) & set(k.text for k in mc_keys)
    if overlap:
        raise ConfigError(f"{spec_path}: {sorted(overlap)[0]!r} is both a grid and a Monte-Carlo factor")
    for text, values in spec.grid.items():
        if not values:
            raise ConfigError(f"{spec_path}: grid: {text!r} has no values")
    metrics = tuple(spec.metrics) if spec.metrics is not None else METRICS
    for name in metrics:
        if name not in METRICS:
            raise ConfigError(f"{spec_path}: metrics: unknown metric {name!r} (one of {', '.join(METRICS)})")
    # the two that `sweep report` plots against each other are always recorded
    metrics += tuple(name for name in REPORTED_METRICS if name not in metrics)
    samples = mc.samples if mc else 1
    total = len(spec.outer) * math.prod(len(v) for v in spec.grid.values()) * samples
    if total > spec.max_runs:
        raise ConfigError(f"{spec_path}: the spec expands to {total} runs, "
                          f"more than max_runs = {spec.max_runs}")
    seeds = [sample_seed(mc.seed if mc else 0, i) for i in range(samples)]
    draws = []
    for i in range(samples):
        rng = np.random.default_rng(seeds[i])
        draws.append([mc.factors[k.text].draw(rng) for k in mc_keys] if mc else [])
    tasks: list[RunTask] = []
    seen: dict[str, str] = {}
    grid_values = [spec.grid[k.text] for k in grid_keys]
    for point in itertools.product(*grid_values):
        for i in range(samples):
            run_items = set_items(base, grid_keys + mc_keys + seed_keys,
                                  list(point) + draws[i] + [seeds[i]] * len(seed_keys))
            try:
                layers = config.apply_overrides(base, run_items)
            except ConfigError as error:
                given = dict(zip((k.text for k in grid_keys + mc_keys), list(point) + draws[i], strict=False))
                where = f"sample {i} " if mc else ""
                raise ConfigError(f"{spec_path}: the run {where}{given}: {_reason(error, run_items)}") from None
            factors = {k.text: _value(layers, k) for k in grid_keys + mc_keys}
            for outer in spec.outer:
                digest = config_hash(outer, layers)
                label = f"{outer} {factors}"
                try:  # a value no run can fly (a negative mass drawn, a grid's bad duration) stops the sweep here
                    check_settings(layers, outer)
                except ConfigError as error:
                    where = f"sample {i} " if mc else ""
                    raise ConfigError(f"{spec_path}: the run {where}{label}: {_reason(error, run_items)}") from None
                if digest in seen:
                    raise ConfigError(f"{spec_path}: two runs resolve to the same configuration "
                                      f"({seen[digest]}); add a factor or seed_keys that tells them apart")
                seen[digest] = label
                tasks.append(RunTask(digest[:16], digest, outer, i, seeds[i], factors,
                                     tuple(spec.overrides) + tuple(run_items), layers))
    tasks.sort(key=lambda t: (spec.outer.index(t.outer), t.sample))  # stable: keeps the grid order
    return Plan(spec, spec_path, overlays, base, grid_keys, mc_keys, metrics, tuple(tasks))


def _reason(error: ConfigError, run_items: list[str]) -> str:
    """``error`` without the ``--set 'ITEM': `` that names one of a run's own items: the spec's user wrote a
    factor, not that ``--set``, and the run the message is about already names its value."""
    text = str(error)
    for item in run_items:
        text = text.removeprefix(f"--set {item!r}: ")
    return text


def replay_command(outer: str, overlays: Sequence[str], overrides: Sequence[str]) -> str:
    """The ``quadpend headless`` command line that flies the same configuration."""
    words = ["quadpend", "headless", "--outer", outer, "--json"]
    for overlay in overlays:
        words += ["--config", str(overlay)]
    for item in overrides:
        words += ["--set", item]
    return shlex.join(words)
