"""The outer-loop registry: name -> how to build the loop, which node runs it, which config section it reads.

Every outer loop, the three built-in ones included, is declared under the entry-point group
``quadpend.outer_loops`` of some installed package (quadpend_control's ``setup.py`` declares ``mpc``, ``pd``
and ``swingfree``). An entry point names an :class:`OuterLoopSpec`. ``quadpend headless --outer NAME``,
``quadpend run --outer NAME``, sweeps and the nodes all look the name up here, so a user's own ament_python
package adds a loop without editing quadpend (docs/controllers.md has the worked example).
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from quadpend_sim.errors import ConfigError
from quadpend_sim.settings import config
from quadpend_sim.settings.schema import Settings

ENTRY_POINT_GROUP = "quadpend.outer_loops"
#: the distribution of the built-in loops (their settings models are this package's own)
OWN_DISTRIBUTION = "quadpend-control"
#: The generic node that runs any registered loop (``outer_loop_node NAME --ros-args ...``).
GENERIC_NODE = ("quadpend_control", "outer_loop_node")
#: The node class of the generic node (``quadpend run --composed`` builds it in one process with the others).
GENERIC_COMPONENT = "quadpend_control.nodes.outer_loop_node:RegisteredOuterLoopNode"
#: Topics every outer-loop node publishes.
OUTER_OUTPUTS = ("attitude_setpoint", "viewer/attitude_setpoint", "diagnostics")
#: Shared keys that belong to the graph, not to a loop: never changed at runtime.
GRAPH_KEYS = ("tick_s", "clock_mode", "duration_s", "viewer_feed_rate_hz")


@dataclass(frozen=True)
class OuterLoopSpec:
    """How to build and run one outer loop.

    Attributes
    ----------
    name : str
        ``--outer`` name.
    section : str
        Config section (and ROS node name) whose parameters (shared ``/**`` keys included) the loop reads.
    model : type of Settings
        The node model of that section (pydantic; ``SharedParameters`` plus the loop's own keys): the node
        declares and validates its parameters with it and ``build`` receives its instance.
    build : callable(model instance) -> OuterLoop
        Builds the loop from the validated parameters.
    defaults : mapping
        Defaults of ``section`` (nested YAML form) when config/paper.yaml has no such section (plug-ins).
    package, executable : str
        The node that runs the loop; the default is the generic ``outer_loop_node``, started with the name.
    recorded_topics : sequence of str
        Topics the node publishes besides :data:`OUTER_OUTPUTS` (a recording captures
        them from tick 0).
    description : str
        One line for the graph description.
    check : callable(model instance) -> None, optional
        Raises ConfigError for validated parameters the loop cannot be built from (a rule beyond the model's),
        at a fraction of a build's cost: a node runs it on every runtime change, which ``ros2 param set`` then
        refuses with the reason. A change it lets through whose build fails is undone by the node.
    component : str
        ``module:Class`` of the node that ``executable`` runs, so ``quadpend run --composed`` can build it in
        the one process of the run (called with the ``node_argv`` arguments and node keyword arguments);
        the generic node's is known, a loop with an executable of its own names its class here.
    """

    name: str
    section: str
    model: type[Settings]
    build: Callable[[Any], Any]
    defaults: Mapping[str, Any] = field(default_factory=dict)
    package: str = GENERIC_NODE[0]
    executable: str = GENERIC_NODE[1]
    recorded_topics: Sequence[str] = ()
    description: str = ""
    component: str = ""
    check: Callable[[Any], None] | None = None

    @property
    def node_component(self) -> str:
        """``module:Class`` of the loop's node ('' when its own executable names none)."""
        if (self.package, self.executable) == GENERIC_NODE:
            return self.component or GENERIC_COMPONENT
        return self.component

    @property
    def node_argv(self) -> list[str]:
        """Arguments before ``--ros-args``: the generic node needs the loop's name."""
        return [self.name] if (self.package, self.executable) == GENERIC_NODE else []

    @property
    def publishes(self) -> tuple[str, ...]:
        return (*OUTER_OUTPUTS, *self.recorded_topics)

    @property
    def live_parameters(self) -> tuple[str, ...]:
        """Keys the generic node applies at runtime (rebuilding the loop): all but the graph's."""
        names = []
        for name, info in self.model.model_fields.items():
            if name in GRAPH_KEYS:
                continue
            nested = info.annotation
            names.append(f"{name}." if isinstance(nested, type) and issubclass(nested, Settings) else name)
        return tuple(names)


def outer_loops() -> dict[str, OuterLoopSpec]:
    """Every registered outer loop that loads, by name (read from the installed packages' entry points once per
    process: a scan of every installed distribution's metadata takes 10-20 ms, and one command asks
    several times). A plug-in that fails to load is left out; :func:`get` names it with its reason."""
    return dict(_registered_loops()[0])


@functools.cache
def _registered_loops() -> tuple[dict[str, OuterLoopSpec], dict[str, str]]:
    """The loops that load, and for each name that does not, why (a broken plug-in names itself instead of
    breaking every command; a name two packages declare is refused rather than one of them flown)."""
    loaded: dict[str, list[tuple[Any, OuterLoopSpec]]] = {}
    broken: dict[str, str] = {}
    for entry in metadata.entry_points(group=ENTRY_POINT_GROUP):
        where = f"outer loop plug-in {entry.name!r} ({entry.value})"
        try:
            spec = entry.load()
            if callable(spec) and not isinstance(spec, OuterLoopSpec):
                spec = spec()
            # settings models build on first use (schema.Settings): a plug-in's broken model is built here, so
            # that it names itself as a load failure would; this package's own stay deferred
            if isinstance(spec, OuterLoopSpec) and _distribution(entry) != OWN_DISTRIBUTION:
                spec.model.model_rebuild(raise_errors=True)
        except Exception as error:
            # one line: pydantic's messages span several and end with a link
            reason = " ".join(line.strip() for line in str(error).splitlines()
                              if line.strip() and not line.startswith("For further information visit"))
            broken[entry.name] = f"{where} failed to load: {type(error).__name__}: {reason}"
            continue
        if not isinstance(spec, OuterLoopSpec):
            broken[entry.name] = f"{where} is not an OuterLoopSpec, got {type(spec).__name__}"
        elif spec.name != entry.name:
            broken[entry.name] = f"{where} declares name {spec.name!r}"
        else:
            loaded.setdefault(spec.name, []).append((entry, spec))
    loops = {}
    for name, declared in loaded.items():
        if len(declared) > 1 or name in broken:
            packages = ", ".join(f"{_distribution(entry) or '?'} ({entry.value})" for entry, _ in declared)
            broken[name] = (f"outer loop {name!r} is declared by more than one installed package: {packages}"
                            + (f", and {broken[name]}" if name in broken else "") + "; remove or rename all but one")
        else:
            loops[name] = declared[0][1]
    if not loops and not broken:
        raise ConfigError(f"no outer loops registered under entry point group {ENTRY_POINT_GROUP!r}; "
                          "build and source the workspace (make build; source ros2_ws/activate.sh)")
    return loops, broken


def outer_problem(name: str) -> str | None:
    """Why ``--outer name`` cannot fly (a plug-in that fails to load, a name two packages declare, an unknown
    name), or None."""
    loops, broken = _registered_loops()
    if name in loops:
        return None
    return broken.get(name) or f"outer must be one of {', '.join(map(repr, sorted(loops)))}, got {name!r}"


def _distribution(entry) -> str:
    """The normalised name of the distribution that declares ``entry`` (PEP 503: '' when unknown)."""
    name = getattr(getattr(entry, "dist", None), "name", None) or ""
    return re.sub(r"[-_.]+", "-", name).lower()


def get(name: str) -> OuterLoopSpec:
    """The spec of ``name``; a ConfigError says why otherwise (:func:`outer_problem`)."""
    problem = outer_problem(name)
    if problem is not None:
        raise ConfigError(problem)
    return _registered_loops()[0][name]


def default_sections(names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``{section: {dotted_key: default}}`` of the outer loops ``names`` (ConfigError: why one cannot fly):
    ``config.load_config(extra_sections=...)`` takes them, so that an overlay, ``--set``, a sweep or a tune can
    name a plug-in's keys; a built-in loop's section, in config/paper.yaml, wins over these."""
    sections: dict[str, dict[str, Any]] = {}
    for name in names:
        spec = get(name)
        flat = sections.setdefault(spec.section, {})

        def walk(prefix: str, mapping: Mapping[str, Any], flat=flat) -> None:
            for key, value in mapping.items():
                if isinstance(value, Mapping):
                    walk(f"{prefix}{key}.", value)
                else:
                    flat[prefix + key] = value

        walk("", spec.defaults)
    return sections


def with_defaults(layers: config.Layers, spec: OuterLoopSpec) -> config.Layers:
    """``layers`` with ``spec.section`` added from ``spec.defaults`` when the configuration has none."""
    if spec.section in layers:
        return layers
    return {**layers, **default_sections([spec.name])}


def settings(layers: config.Layers, name: str) -> Any:
    """The validated node model of outer loop ``name`` from ``layers`` (its defaults added if missing)."""
    spec = get(name)
    return spec.model.from_params(config.node_parameters(with_defaults(layers, spec), spec.section))


def previewed_horizon(loop: Any, settings: Any) -> Any:
    """The ``horizon`` settings on which ``loop`` reads the reference preview, or None.

    None for a loop that reads row 0 only (``uses_preview = False``: PD-PD, the swing-free loop's own time law),
    one without ``horizon_steps``, or node settings without ``horizon``. The outer-loop node fits the preview it
    receives to this horizon, and ``headless.build_stack`` refuses a trajectory_node horizon that differs from it.
    """
    if not getattr(loop, "uses_preview", True) or not hasattr(loop, "horizon_steps"):
        return None
    return getattr(settings, "horizon", None)


# --------------------------------------------------------------------------- the built-in outer loops


def check_planar_mpc(settings, terminal_weight: str | None = None) -> None:
    """What an MPC outer loop (mpc_node, swingfree_node: ``terminal_weight`` 'dare') checks of its parameters
    beyond the model: the thrust bounds around hover, and a DARE terminal weight with a finite solution."""
    from quadpend_control.controllers.linearize import discretize_zoh, linearize_hover
    from quadpend_control.controllers.mpc import terminal_weight_matrix
    from quadpend_control.settings import check_thrust_bounds

    vehicle = settings.vehicle
    check_thrust_bounds(settings.min_thrust_n, vehicle.max_thrust_n, vehicle.hover_thrust_n)
    kind = terminal_weight or settings.terminal_weight
    if kind == "dare":
        model = discretize_zoh(*linearize_hover(vehicle), settings.horizon.dt_s)
        terminal_weight_matrix(kind, settings.state_weights, settings.input_weights, *model)


def check_position_pd(settings) -> None:
    """What the PD-PD outer loop checks of its parameters beyond the model (PositionPD's thrust floor)."""
    from quadpend_control.settings import check_thrust_bounds

    check_thrust_bounds(settings.min_thrust_n, settings.vehicle.max_thrust_n)


def _build_mpc(settings):
    from quadpend_control.controllers.outer_loop import MPCOuterLoop

    return MPCOuterLoop.from_settings(settings)


def _build_pd(settings):
    from quadpend_control.controllers.outer_loop import PDOuterLoop

    return PDOuterLoop(settings.vehicle, settings, settings.tick_s)


def _build_swingfree(settings):
    from quadpend_control.controllers.swing_free import SwingFreeOuterLoop

    # the node model carries the shared path keys (PathSettings) next to the loop's own
    return SwingFreeOuterLoop(settings.vehicle, settings, settings, settings.tick_s, settings.horizon.steps,
                              settings.horizon.dt_s)


def mpc_spec() -> OuterLoopSpec:
    """MPC-PD (paper §3.1): ``mpc_node``."""
    from quadpend_control.settings import MpcNodeParameters

    return OuterLoopSpec("mpc", "mpc_node", MpcNodeParameters, _build_mpc, package="quadpend_control",
                         executable="mpc_node", recorded_topics=("mpc/diagnostics", "mpc/predicted_path"),
                         description="MPC + Kalman estimate (paper Sec. 3.1)",
                         component="quadpend_control.nodes.mpc_node:MpcNode", check=check_planar_mpc)


def pd_spec() -> OuterLoopSpec:
    """PD-PD (paper §3.2): ``pd_position_node``."""
    from quadpend_control.settings import PdPositionNodeParameters

    return OuterLoopSpec("pd", "pd_position_node", PdPositionNodeParameters, _build_pd,
                         package="quadpend_control", executable="pd_position_node",
                         description="PD-PD baseline (paper Sec. 3.2)",
                         component="quadpend_control.nodes.pd_position_node:PdPositionNode",
                         check=check_position_pd)


def swingfree_spec() -> OuterLoopSpec:
    """Swing-free planned reference + error-state MPC: the generic node as ``swingfree_node``."""
    from quadpend_control.settings import SwingfreeNodeParameters

    return OuterLoopSpec("swingfree", "swingfree_node", SwingfreeNodeParameters, _build_swingfree,
                         recorded_topics=("mpc/diagnostics", "mpc/predicted_path"),
                         description="swing-free planned reference + error-state MPC (docs/controllers.md)",
                         check=functools.partial(check_planar_mpc, terminal_weight="dare"))
