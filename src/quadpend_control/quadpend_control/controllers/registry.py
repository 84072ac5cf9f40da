"""The outer-loop registry: name -> how to build the loop, which node runs it, which config section it reads.

Every outer loop, the three built-in ones included, is declared under the entry-point group
``quadpend.outer_loops`` of some installed package (quadpend_control's ``setup.py`` declares ``mpc``, ``pd``
and ``swingfree``). An entry point names an :class:`OuterLoopSpec`. ``quadpend headless --outer NAME``,
``quadpend run --outer NAME``, sweeps and the nodes all look the name up here, so a user's own ament_python
package adds a loop without editing quadpend (docs/controllers.md has the worked example).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from quadpend_sim.errors import ConfigError
from quadpend_sim.settings import config
from quadpend_sim.settings.params import VehicleParams
from quadpend_sim.settings.sim_settings import HorizonSettings

ENTRY_POINT_GROUP = "quadpend.outer_loops"
#: The generic node that runs any registered loop (``outer_loop_node NAME --ros-args ...``).
GENERIC_NODE = ("quadpend_control", "outer_loop_node")


@dataclass(frozen=True)
class OuterLoopSpec:
    """How to build and run one outer loop.

    Attributes
    ----------
    name : str
        ``--outer`` name.
    section : str
        Config section (and ROS node name) whose flat parameters (shared ``/**`` keys included)
        ``build`` receives.
    build : callable(dict) -> OuterLoop
        Builds the loop from those parameters (raise ConfigError on a bad value).
    schema : sequence of (settings dataclass, key prefix)
        What ``build`` reads; the node declares and validates its parameters with it.
    defaults : mapping
        Defaults of ``section`` (nested YAML form) when config/paper.yaml has no such section (plug-ins).
    package, executable : str
        The node that runs the loop; the default is the generic ``outer_loop_node``, started with the name.
    recorded_topics : sequence of str
        Topics the node publishes besides ``attitude_setpoint`` that a recording must capture from tick 0.
    """

    name: str
    section: str
    build: Callable[[dict[str, Any]], Any]
    schema: Sequence[tuple[type, str]]
    defaults: Mapping[str, Any] = field(default_factory=dict)
    package: str = GENERIC_NODE[0]
    executable: str = GENERIC_NODE[1]
    recorded_topics: Sequence[str] = ()

    @property
    def node_argv(self) -> list[str]:
        """Arguments before ``--ros-args``: the generic node needs the loop's name."""
        return [self.name] if (self.package, self.executable) == GENERIC_NODE else []


def outer_loops() -> dict[str, OuterLoopSpec]:
    """Every registered outer loop, by name (read from the installed packages' entry points)."""
    specs: dict[str, OuterLoopSpec] = {}
    for entry in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            spec = entry.load()
        except Exception as error:  # a broken plug-in names itself instead of breaking every command
            raise ConfigError(f"outer loop plug-in {entry.name!r} ({entry.value}) failed to load: "
                              f"{type(error).__name__}: {error}") from None
        if callable(spec) and not isinstance(spec, OuterLoopSpec):
            spec = spec()
        if not isinstance(spec, OuterLoopSpec):
            raise ConfigError(f"outer loop plug-in {entry.name!r} ({entry.value}) is not an OuterLoopSpec, "
                              f"got {type(spec).__name__}")
        if spec.name != entry.name:
            raise ConfigError(f"outer loop plug-in {entry.name!r} ({entry.value}) declares name "
                              f"{spec.name!r}")
        specs.setdefault(spec.name, spec)
    if not specs:
        raise ConfigError(f"no outer loops registered under entry point group {ENTRY_POINT_GROUP!r}; "
                          "build and source the workspace (make build; source ros2_ws/activate.sh)")
    return specs


def get(name: str) -> OuterLoopSpec:
    """The spec of ``name``; a ConfigError lists the registered names otherwise."""
    specs = outer_loops()
    if name not in specs:
        raise ConfigError(f"outer must be one of {', '.join(map(repr, sorted(specs)))}, got {name!r}")
    return specs[name]


def with_defaults(layers: config.Layers, spec: OuterLoopSpec) -> config.Layers:
    """``layers`` with ``spec.section`` added from ``spec.defaults`` when the configuration has none."""
    if spec.section in layers:
        return layers
    flat: dict[str, Any] = {}

    def walk(prefix: str, mapping: Mapping[str, Any]) -> None:
        for key, value in mapping.items():
            if isinstance(value, Mapping):
                walk(f"{prefix}{key}.", value)
            else:
                flat[prefix + key] = value

    walk("", spec.defaults)
    return {**layers, spec.section: flat}


def build_loop(layers: config.Layers, name: str) -> Any:
    """Build outer loop ``name`` from its section of ``layers`` (what headless and the node both do)."""
    spec = get(name)
    return spec.build(config.node_parameters(with_defaults(layers, spec), spec.section))


# --------------------------------------------------------------------------- the built-in outer loops


def _build_mpc(params: dict[str, Any]):
    from quadpend_control.controllers.lateral import LateralHoldSettings
    from quadpend_control.controllers.mpc import MPCSettings
    from quadpend_control.controllers.outer_loop import MPCOuterLoop

    horizon = config.build(HorizonSettings, params, "horizon.")
    return MPCOuterLoop(config.build(VehicleParams, params, "vehicle."), config.build(MPCSettings, params),
                        params["tick_s"], horizon.steps, horizon.dt_s,
                        lateral=config.build(LateralHoldSettings, params, "lateral."))


def _build_pd(params: dict[str, Any]):
    from quadpend_control.controllers.outer_loop import PDOuterLoop
    from quadpend_control.controllers.pd_position import PositionPDSettings

    return PDOuterLoop(config.build(VehicleParams, params, "vehicle."),
                       config.build(PositionPDSettings, params), params["tick_s"])


def _build_swingfree(params: dict[str, Any]):
    from quadpend_control.controllers.swing_free import PathSettings, SwingFreeOuterLoop, SwingFreeSettings

    horizon = config.build(HorizonSettings, params, "horizon.")
    return SwingFreeOuterLoop(config.build(VehicleParams, params, "vehicle."),
                              config.build(SwingFreeSettings, params), config.build(PathSettings, params),
                              params["tick_s"], horizon.steps, horizon.dt_s)


def _mpc_schema():
    from quadpend_control.controllers.lateral import LateralHoldSettings
    from quadpend_control.controllers.mpc import MPCSettings

    return [(VehicleParams, "vehicle."), (MPCSettings, ""), (HorizonSettings, "horizon."),
            (LateralHoldSettings, "lateral.")]


def _pd_schema():
    from quadpend_control.controllers.pd_position import PositionPDSettings

    return [(VehicleParams, "vehicle."), (PositionPDSettings, "")]


def _swingfree_schema():
    from quadpend_control.controllers.swing_free import PathSettings, SwingFreeSettings

    return [(VehicleParams, "vehicle."), (SwingFreeSettings, ""), (PathSettings, ""),
            (HorizonSettings, "horizon.")]


def mpc_spec() -> OuterLoopSpec:
    """MPC-PD (paper §3.1): ``mpc_node``."""
    return OuterLoopSpec("mpc", "mpc_node", _build_mpc, _mpc_schema(), package="quadpend_control",
                         executable="mpc_node", recorded_topics=("mpc/diagnostics", "mpc/predicted_path"))


def pd_spec() -> OuterLoopSpec:
    """PD-PD (paper §3.2): ``pd_position_node``."""
    return OuterLoopSpec("pd", "pd_position_node", _build_pd, _pd_schema(), package="quadpend_control",
                         executable="pd_position_node")


def swingfree_spec() -> OuterLoopSpec:
    """Swing-free planned reference + error-state MPC: the generic node as ``swingfree_node``."""
    return OuterLoopSpec("swingfree", "swingfree_node", _build_swingfree, _swingfree_schema(),
                         recorded_topics=("mpc/diagnostics", "mpc/predicted_path"))
