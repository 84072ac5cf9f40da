"""The one configuration loader of quadpend: ROS 2 params YAML files -> flat parameter dicts -> settings.

Every node, the headless runner and the CLI read parameters through this module, so they all see the same
values. The files are ROS 2 parameter files (what ``--ros-args --params-file`` takes)::

    /**:                      # shared by every node
      ros__parameters:
        tick_s: 0.01
        vehicle:
          quad_mass_kg: 1.0   # -> parameter "vehicle.quad_mass_kg"
    /**/mpc_node:             # any namespace; plain "mpc_node:" works too
      ros__parameters:
        ...

Parsing follows rcl's YAML parameter parser (rcl_yaml_param_parser), so a file means here what it means to
a node: nested mappings are flattened to dotted names, a plain scalar is a bool if it is one of rcl's
spellings (``true``, ``yes``, ``on``, ``y``, ... and their negatives), else an int if ``strtol`` reads all of
it (``010`` is octal 8, ``0x1f`` is 31), else a double if ``strtod`` does (``1e4``, ``.inf``), else a string;
quoted scalars are strings; a sequence holds scalars of one type. A file rcl would reject is rejected.

Layering: the first file is the base (config/paper.yaml), which fixes every parameter and its type; later
files (overlays) and ``--set`` overrides may only change existing keys, with a value of the same type (an
int is accepted where a float is). Every error is a :class:`~quadpend_sim.errors.ConfigError` with a
one-line message naming the file (and line), the node, the key and the value. Each loaded section is a
:class:`Section` that remembers where every value was set (file and line, or the ``--set`` item), so an error
of the settings models built from it later names that place too.
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import yaml

from quadpend_sim.errors import ConfigError

#: Node-name key of the section shared by all nodes.
SHARED = "/**"
#: The key under a node name that holds its parameters.
PARAMS_KEY = "ros__parameters"



class Origin(NamedTuple):
    """Where a parameter value was set."""

    where: str  #: ``"config/x.yaml:12: mpc_node"`` (file, line of the value, section) or ``"--set 'k=v'"``
    layer: int  #: order of application: 0 the base file, then each overlay, then each ``--set`` item
    value: Any  #: the value it set


class Section(dict):
    """One section's flat parameters (a plain ``dict`` of them) plus ``origins``: parameter name -> the
    :class:`Origin` of its value, for the keys the configuration files and ``--set`` items gave."""

    def __init__(self, params: Mapping[str, Any] = (), origins: Mapping[str, Origin] | None = None) -> None:
        super().__init__(params)
        self.origins: dict[str, Origin] = dict(origins or {})

    def copy(self) -> Section:
        return Section(self, self.origins)

    def origin(self, key: str) -> Origin | None:
        """Where ``key``'s value was set, as long as the section still holds that value: code may change a
        value after loading (a node's ``-p`` override), and then its origin is not known."""
        origin = self.origins.get(key)
        if origin is None or key not in self or repr(self[key]) != repr(origin.value):
            return None
        return origin

    def set(self, key: str, value: Any, where: str, layer: int) -> None:
        """Set ``key`` to ``value`` and record that ``where`` (in application layer ``layer``) set it."""
        self[key] = value
        self.origins[key] = Origin(where, layer, value)


def origins_of(params: Mapping[str, Any]) -> Mapping[str, Origin]:
    """The origins ``params`` carries (a :class:`Section`), or none (a plain dict, e.g. built by a test)."""
    return params.origins if isinstance(params, Section) else {}


#: ``{node_name: {dotted_parameter_name: value}}``; values are bool, int, float, str or a list of one of them.
#: :func:`load_layers` and :func:`apply_overrides` return the sections as :class:`Section` objects.
Layers = dict[str, dict[str, Any]]

# rcl's spellings of booleans (rcl_yaml_param_parser/src/parse.c, get_value), checked before numbers.
_TRUE = frozenset(("Y", "y", "yes", "Yes", "YES", "true", "True", "TRUE", "on", "On", "ON"))
_FALSE = frozenset(("N", "n", "no", "No", "NO", "false", "False", "FALSE", "off", "Off", "OFF"))
# What strtol(value, &end, 0) consumes entirely (leading white space allowed, base from the prefix).
_INT_RE = re.compile(r"[ \t\n\v\f\r]*([+-]?)(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)")
# What strtod consumes entirely: decimal, hexadecimal, inf/infinity/nan.
_DEC_FLOAT_RE = re.compile(r"[ \t\n\v\f\r]*[+-]?((?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)")
_HEX_FLOAT_RE = re.compile(r"[ \t\n\v\f\r]*([+-]?0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)"
                           r"(?:[pP][+-]?[0-9]+)?)")
_INF_NAN_RE = re.compile(r"[ \t\n\v\f\r]*([+-]?)(inf|infinity|nan)", re.IGNORECASE)
# rcl's YAML-style special floats, read before strtod.
_YAML_SPECIAL = {".nan": math.nan, ".NaN": math.nan, ".NAN": math.nan}
_YAML_SPECIAL.update({f"{sign}.{inf}": (-math.inf if sign == "-" else math.inf)
                      for sign in ("", "+", "-") for inf in ("inf", "Inf", "INF")})
_INT64_MIN, _INT64_MAX = -(2 ** 63), 2 ** 63 - 1
_DBL_MIN = 2.2250738585072014e-308


# ----------------------------------------------------------------------------------------- scalars

def rcl_scalar(text: str, quoted: bool) -> Any:
    """Convert a scalar as rcl's get_value does: bool, else int (strtol), else double (strtod), else str."""
    if quoted:
        return text
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    match = _INT_RE.fullmatch(text)
    if match:
        sign, digits = match.groups()
        if digits[:2] in ("0x", "0X"):
            magnitude = int(digits[2:], 16)
        elif digits.startswith("0"):
            magnitude = int(digits, 8)
        else:
            magnitude = int(digits, 10)
        value = -magnitude if sign == "-" else magnitude
        if _INT64_MIN <= value <= _INT64_MAX:
            return value
        # strtol overflow sets ERANGE: rcl then tries strtod
    if text in _YAML_SPECIAL:
        return _YAML_SPECIAL[text]
    match = _DEC_FLOAT_RE.fullmatch(text)
    if match:
        value = float(text)
        mantissa = match.group(1).split("e")[0].split("E")[0]
        if math.isinf(value) or (abs(value) < _DBL_MIN and re.search(r"[1-9]", mantissa)):
            return text  # strtod over/underflow sets ERANGE: rcl keeps the string
        return value
    match = _HEX_FLOAT_RE.fullmatch(text)
    if match:
        body = match.group(1)
        if "p" not in body.lower():
            body += "p0"
        return float.fromhex(body)
    match = _INF_NAN_RE.fullmatch(text)
    if match:
        value = math.nan if match.group(2).lower() == "nan" else math.inf
        return -value if match.group(1) == "-" else value
    return text


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "string"
    if isinstance(value, (list, tuple)):
        return "list"
    return type(value).__name__


# --------------------------------------------------------------------------------------- file parsing

class _Param(NamedTuple):
    value: Any
    line: int


class _Section(NamedTuple):
    line: int
    params: dict[str, _Param]


def _line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def _convert_value(where: str, node: yaml.Node, *, homogeneous: bool) -> Any:
    """A scalar or a flat sequence of scalars, as rcl reads it; ``where`` prefixes error messages."""
    if isinstance(node, yaml.ScalarNode):
        quoted = node.style in ("'", '"')
        if not quoted and node.value == "":
            raise ConfigError(f"{where}: no value")
        return rcl_scalar(node.value, quoted)
    if isinstance(node, yaml.SequenceNode):
        if not node.value:
            raise ConfigError(f"{where}: empty list (rcl cannot tell its element type)")
        items = []
        for item in node.value:
            if not isinstance(item, yaml.ScalarNode):
                raise ConfigError(f"{where}: a list may hold only scalars (rcl has no nested lists or maps)")
            items.append(_convert_value(where, item, homogeneous=homogeneous))
        kinds = {_type_name(item) for item in items}
        if homogeneous and len(kinds) > 1:
            raise ConfigError(
                f"{where}: list mixes {' and '.join(sorted(kinds))} elements {items!r}; rcl rejects a mixed "
                f"sequence (write 1.0, not 1, in a list of floats)")
        return items
    raise ConfigError(f"{where}: expected a value, got a mapping")


def _flatten(path: Path, node_name: str, mapping: yaml.MappingNode, prefix: str,
             out: dict[str, _Param]) -> None:
    """Flatten nested mappings into dotted parameter names, as rcl does."""
    for key_node, value_node in mapping.value:
        if not isinstance(key_node, yaml.ScalarNode) or key_node.value == "":
            raise ConfigError(f"{path}:{_line(key_node)}: {node_name}: parameter names must be plain strings")
        if not key_node.value.isprintable() or any(c.isspace() for c in key_node.value):
            raise ConfigError(f"{path}:{_line(key_node)}: {node_name}: parameter name {key_node.value!r} has "
                              "white space or an unprintable character")
        name = prefix + key_node.value
        where = f"{path}:{_line(value_node)}: {node_name}: {name}"
        if isinstance(value_node, yaml.MappingNode):
            _flatten(path, node_name, value_node, name + ".", out)
            continue
        if name in out:
            raise ConfigError(f"{path}:{_line(key_node)}: {node_name}: duplicate parameter {name} "
                              f"(first set on line {out[name].line})")
        out[name] = _Param(_convert_value(where, value_node, homogeneous=True), _line(value_node))


def _node_name(path: Path, key_node: yaml.Node) -> str:
    if not isinstance(key_node, yaml.ScalarNode) or key_node.value == "":
        raise ConfigError(f"{path}:{_line(key_node)}: node names must be plain strings")
    name = key_node.value
    if name == SHARED:
        return name
    # rcl matches "sim_node", "/sim_node" and "/**/sim_node" (the last in any namespace) to the same node
    bare = name[len(SHARED) + 1:] if name.startswith(SHARED + "/") else name.lstrip("/") if name.count("/") == 1 \
        else name
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", bare):
        raise ConfigError(f"{path}:{_line(key_node)}: unsupported node name {name!r} (use {SHARED!r}, "
                          f"'/**/<node>' (any namespace) or a plain node name; fixed namespaces are not used "
                          f"by quadpend)")
    return bare


#: libyaml's parser where PyYAML was built with it: it composes config/paper.yaml in about 1 ms, the Python parser
#: in 20 ms, a tenth of a headless run's configuration time
_FAST_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _compose(text: str) -> yaml.Node | None:
    """The YAML node tree of ``text``. A document libyaml refuses is composed again by the Python parser, whose
    messages name more (the offending character, the undefined alias), so an error reads the same either way."""
    try:
        return yaml.compose(text, Loader=_FAST_LOADER)
    except yaml.YAMLError:
        if _FAST_LOADER is yaml.SafeLoader:
            raise
    return yaml.compose(text, Loader=yaml.SafeLoader)


def _parse_file(path: Path) -> dict[str, _Section]:
    """Read one params file into ``{node: _Section}``; every problem is a one-line ConfigError."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
        raise ConfigError(f"{path}: cannot read configuration file: {reason}") from None
    try:
        root = _compose(text)
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        line = f":{mark.line + 1}" if mark is not None else ""
        problem = error.problem or error.context or "syntax error"
        raise ConfigError(f"{path}{line}: invalid YAML: {problem}") from None
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: invalid YAML: {str(error).splitlines()[0]}") from None
    if root is None:
        return {}
    if not isinstance(root, yaml.MappingNode):
        raise ConfigError(f"{path}:{_line(root)}: expected a mapping of node names to "
                          f"'{PARAMS_KEY}' sections")
    sections: dict[str, _Section] = {}
    for key_node, value_node in root.value:
        node = _node_name(path, key_node)
        where = f"{path}:{_line(key_node)}: {node}"
        if node in sections:
            raise ConfigError(f"{where}: duplicate node section (first on line {sections[node].line})")
        if not isinstance(value_node, yaml.MappingNode) or [
                k.value for k, _ in value_node.value] != [PARAMS_KEY]:
            raise ConfigError(f"{where}: a node section must hold exactly one key, '{PARAMS_KEY}'")
        params_node = value_node.value[0][1]
        params: dict[str, _Param] = {}
        if isinstance(params_node, yaml.MappingNode):
            _flatten(path, node, params_node, "", params)
        else:
            raise ConfigError(f"{path}:{_line(params_node)}: {node}: '{PARAMS_KEY}' must be a mapping "
                              f"(write '{PARAMS_KEY}: {{}}' for none)")
        sections[node] = _Section(_line(key_node), params)
    return sections


# --------------------------------------------------------------------------------------- type checks

_ARTICLE = {"bool": "a", "int": "an", "float": "a", "string": "a"}


def _type_phrase(reference: Any) -> str:
    kind = _type_name(reference)
    if kind != "list":
        return f"{_ARTICLE[kind]} {kind}"
    return f"a list of {_type_name(reference[0])}s"


def _coerce_scalar(value: Any, reference: Any) -> tuple[bool, Any]:
    if isinstance(reference, bool):
        return isinstance(value, bool), value
    if isinstance(reference, int):
        return isinstance(value, int) and not isinstance(value, bool), value
    if isinstance(reference, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        return ok, (float(value) if ok else value)
    return isinstance(value, str), value


def _coerce(value: Any, reference: Any, where: str) -> Any:
    """``value`` converted to the type of ``reference`` (int -> float allowed), else a ConfigError. A list may have
    another length than ``reference``'s: the settings models check the lengths (``kalman.measured_indices`` and
    its noise list have as many entries as the channels measured)."""
    if isinstance(reference, list):
        if isinstance(value, list) and value:
            converted = [_coerce_scalar(item, reference[0]) for item in value]
            if all(ok for ok, _ in converted):
                return [item for _, item in converted]
    elif not isinstance(value, list):
        ok, converted_value = _coerce_scalar(value, reference)
        if ok:
            return converted_value
    raise ConfigError(f"{where} must be {_type_phrase(reference)}, got {value!r} ({_type_name(value)})")


def keys_only_for_every_node(argv: Sequence[str], node_name: str) -> frozenset[str]:
    """The keys that ``argv``'s ``--ros-args`` give only in params-file sections for many nodes (``/**``), not in a
    section of the node's own name (``node``, ``/**/node``, ``/ns/node``) or by ``-p`` (``key:=v``, ``node:key:=v``).
    Empty when a params file cannot be read here (then nothing is assumed).

    A node ignores such a key of another node's, as a ROS 2 node ignores overrides it does not declare; one given
    to it by name is a mistake to report."""
    rules, files, in_ros_args = [], [], False
    words = iter(argv)
    for word in words:
        if word == "--ros-args":
            in_ros_args = True
        elif word == "--":
            in_ros_args = False
        elif in_ros_args and word in ("-p", "--param"):
            rules.append(next(words, ""))
        elif in_ros_args and word == "--params-file":
            files.append(next(words, ""))
    by_name = {name.removeprefix(f"{node_name}:") for name in (rule.partition(":=")[0] for rule in rules)}
    for_every_node: set[str] = set()
    for path in files:
        try:
            document = yaml.load(Path(path).read_text(encoding="utf-8"), Loader=_FAST_LOADER)
        except (OSError, UnicodeDecodeError, yaml.YAMLError):
            return frozenset()
        for section, body in (document.items() if isinstance(document, dict) else ()):
            params = body.get(PARAMS_KEY) if isinstance(body, dict) else None
            if isinstance(params, dict):
                own = str(section).rstrip("/").rsplit("/", 1)[-1] == node_name
                (by_name if own else for_every_node).update(_dotted_keys(params))
    return frozenset(for_every_node - by_name)


def _dotted_keys(params: Mapping[str, Any], prefix: str = "") -> Iterator[str]:
    """The leaf keys of a nested ``ros__parameters`` mapping, dotted (``horizon.steps``)."""
    for key, value in params.items():
        if isinstance(value, dict):
            yield from _dotted_keys(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}"


def suggestion(word: str, candidates: Sequence[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``candidates`` to ``word``, or ``""``."""
    close = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def unknown_key_hint(layers: Mapping[str, Mapping[str, Any]], node: str, key: str) -> str:
    """`` (it is a parameter of X)`` when another section of ``layers`` has ``key``, else the closest of
    ``node``'s keys (its own and the shared ones), else ``""``."""
    elsewhere = sorted(n for n, params in layers.items() if n != node and key in params)
    if elsewhere:
        return f" (it is a parameter of {', '.join(elsewhere)})"
    candidates = list(layers.get(node, {}))
    if node != SHARED:
        candidates += list(layers.get(SHARED, {}))
    return suggestion(key, candidates)


def _reference(base: Mapping[str, Mapping[str, Any]], node: str, key: str) -> tuple[bool, Any]:
    """The base value that fixes the type of ``node``'s ``key``: its own, else the shared one."""
    if key in base.get(node, {}):
        return True, base[node][key]
    if node != SHARED and key in base.get(SHARED, {}):
        return True, base[SHARED][key]
    return False, None


# ------------------------------------------------------------------------------------------ loading

def load_layers(paths: Sequence[Path | str], extra_sections: Mapping[str, Mapping[str, Any]] | None = None) -> Layers:
    """Load the base parameter file and apply overlays in order.

    Parameters
    ----------
    paths : sequence of path-like
        ``paths[0]`` is the base (normally :func:`default_config_path`); later files are overlays that may
        only set keys that exist in the base (in the same node section, or in ``/**``), each with a value of
        the base's type.
    extra_sections : mapping, optional
        ``{node: {dotted_key: default}}`` of node sections the base file lacks, taken as part of the base: an
        outer-loop plug-in's defaults, so that an overlay can set its keys (a section the file has wins).

    Returns
    -------
    Layers
        ``{node_name: {dotted_key: value}}``; the shared section stays under ``"/**"``, merge it with
        :func:`node_parameters`.

    Raises
    ------
    ConfigError
        Unreadable or invalid YAML (file and line named), an rcl-incompatible value, an unknown node or key
        in an overlay (with a close-match suggestion) or a value of the wrong type (file, key, value named).
    """
    if not paths:
        raise ConfigError("no configuration file given")
    base_path = Path(paths[0])
    base_sections = _parse_file(base_path)
    if not base_sections:
        raise ConfigError(f"{base_path}: the base configuration file has no node sections")
    base: Layers = {
        node: Section({key: p.value for key, p in section.params.items()},
                      {key: Origin(f"{base_path}:{p.line}: {node}", 0, p.value)
                       for key, p in section.params.items()})
        for node, section in base_sections.items()}
    for node, defaults in (extra_sections or {}).items():
        base.setdefault(node, Section(dict(defaults), {key: Origin(f"the defaults of {node}", 0, value)
                                                       for key, value in defaults.items()}))
    for node, section in base_sections.items():
        if node == SHARED:
            continue
        for key, param in section.params.items():
            if key in base.get(SHARED, {}):
                _coerce(param.value, base[SHARED][key],
                        f"{base_path}:{param.line}: {node}: {key} (also in {SHARED})")
    layers = copy.deepcopy(base)
    for layer, overlay_path in enumerate((Path(p) for p in paths[1:]), start=1):
        for node, section in _parse_file(overlay_path).items():
            if node not in base:
                raise ConfigError(f"{overlay_path}:{section.line}: unknown node section {node!r} (not in "
                                  f"{base_path}){suggestion(node, list(base))}")
            for key, param in section.params.items():
                known, reference = _reference(base, node, key)
                where = f"{overlay_path}:{param.line}: {node}: {key}"
                if not known:
                    raise ConfigError(f"{where}: unknown parameter (not in {base_path})"
                                      f"{unknown_key_hint(base, node, key)}")
                layers[node].set(key, _coerce(param.value, reference, where),
                                 f"{overlay_path}:{param.line}: {node}", layer)
    return layers


def apply_overrides(layers: Mapping[str, Mapping[str, Any]], overrides: Sequence[str]) -> Layers:
    """Apply command-line ``--set`` overrides on top of loaded layers (returns a new Layers).

    Parameters
    ----------
    layers : Layers
        From :func:`load_layers`.
    overrides : sequence of str
        ``"node.key=value"`` for a node's key (e.g. ``"mpc_node.input_weights=[1,1e4,1e4]"``), or a bare
        ``"key=value"`` for a ``/**`` key (e.g. ``"vehicle.max_thrust_n=25"``). Values are read as YAML
        scalars or flat lists with rcl's typing, then converted to the existing parameter's type.

    Raises
    ------
    ConfigError
        Malformed item, unknown node or key (with a suggestion), or a value of the wrong type.
    """
    result: Layers = {node: Section(copy.deepcopy(dict(params)), origins_of(params))
                      for node, params in layers.items()}
    first_layer = 1 + max(
        (origin.layer for params in result.values() for origin in origins_of(params).values()), default=0)
    for layer, item in enumerate(overrides, start=first_layer):
        lhs, sep, rhs = item.partition("=")
        lhs = lhs.strip()
        if not sep or not lhs:
            raise ConfigError(f"--set {item!r}: expected key=value or node.key=value")
        head, dot, rest = lhs.partition(".")
        if dot and head in result and rest:
            node, key = head, rest
        elif dot and head == SHARED and rest:
            node, key = SHARED, rest
        else:
            node, key = SHARED, lhs
        known, reference = _reference(result, node, key)
        if not known:
            hint = unknown_key_hint(result, node, key)
            if not hint:
                qualified = [f"{n}.{k}" if n != SHARED else k for n, params in result.items() for k in params]
                hint = suggestion(lhs, qualified)
            where = key if node == SHARED else f"{node}.{key}"
            raise ConfigError(f"--set {item!r}: unknown parameter {where}{hint}")
        try:
            value_node = yaml.compose(rhs, Loader=yaml.SafeLoader)
        except yaml.YAMLError as error:
            problem = getattr(error, "problem", None) or str(error).splitlines()[0]
            raise ConfigError(f"--set {item!r}: invalid value: {problem}") from None
        if value_node is None:
            raise ConfigError(f"--set {item!r}: no value")
        value = _convert_value(f"--set {item!r}", value_node, homogeneous=False)
        label = key if node == SHARED else f"{node}.{key}"
        result.setdefault(node, Section()).set(key, _coerce(value, reference, f"--set {item!r}: {label}"),
                                               f"--set {item!r}", layer)
    return result


def node_parameters(layers: Mapping[str, Mapping[str, Any]], node_name: str) -> Section:
    """The flat parameters of ``node_name``: the ``/**`` section overlaid by the node's own (a copy, with
    the origins of both)."""
    if node_name not in layers:
        raise ConfigError(f"no section {node_name!r} in the configuration"
                          f"{suggestion(node_name, [n for n in layers if n != SHARED])}")
    shared, own = layers.get(SHARED, {}), layers[node_name]
    return Section(copy.deepcopy({**shared, **own}), {**origins_of(shared), **origins_of(own)})


def load_config(overlays: Sequence[Path | str] = (), overrides: Sequence[str] = (),
                base: Path | str | None = None, extra_sections: Mapping[str, Mapping[str, Any]] | None = None
                ) -> Layers:
    """:func:`load_layers` on ``[base or default_config_path(), *overlays]`` (with ``extra_sections``), then
    :func:`apply_overrides`."""
    base_path = Path(base) if base is not None else default_config_path()
    return apply_overrides(load_layers([base_path, *overlays], extra_sections), overrides)


def default_config_path() -> Path:
    """Path of config/paper.yaml, in the source tree or in the installed share directory.

    Looked up, in order: ``<repo>/config/paper.yaml`` next to ``src/`` (running from source, or a colcon
    ``--symlink-install``); the ament index's ``share/quadpend_sim/config/paper.yaml`` when
    ``ament_index_python`` is importable and knows the package; ``<prefix>/share/quadpend_sim/config`` of
    the install prefix this module sits in (``<prefix>/lib/pythonX.Y/site-packages/quadpend_sim``).
    """
    here = Path(__file__).resolve()
    candidates: list[Path] = []
    if len(here.parents) > 4:
        candidates.append(here.parents[4] / "config" / "paper.yaml")
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        pass
    else:
        try:
            candidates.append(Path(get_package_share_directory("quadpend_sim")) / "config" / "paper.yaml")
        except (LookupError, ValueError, OSError):  # PackageNotFoundError is a KeyError
            pass
    if len(here.parents) > 5:
        candidates.append(here.parents[5] / "share" / "quadpend_sim" / "config" / "paper.yaml")
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ConfigError("config/paper.yaml not found; looked in: " + ", ".join(str(c) for c in candidates))


def string_argument(name: str, value: Any) -> str:
    """``name:=value`` for a ``-p`` argument, with ``value`` as a string: rcl reads a ``-p`` value as YAML, so
    a path such as a bag directory named ``true`` or ``2026`` arrived as a bool or an int. A JSON string is a
    YAML string."""
    return f"{name}:={json.dumps(str(value))}"


def params_yaml(sections: Mapping[str, Mapping[str, Any]]) -> str:
    """A ROS 2 params file of flat per-node parameters (``{node: {dotted_key: value}}``).

    Node sections are written as ``/**/<node>`` so they apply in any namespace (``-r __ns:=/uav1``); the
    shared section stays ``/**``. Dotted names nest back into groups; :func:`load_layers` reads it back.
    """
    from quadpend_sim.settings.schema import unflatten

    document = {}
    for node, params in sections.items():
        key = node if node == SHARED else f"{SHARED}/{node}"
        document[key] = {PARAMS_KEY: unflatten(params)}
    return yaml.safe_dump(document, sort_keys=False, default_flow_style=None)
