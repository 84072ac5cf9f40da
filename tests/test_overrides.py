"""`--set` reaches every node: a fast check over every key of every section of config/paper.yaml.

For each key a changed value is applied as ``--set``; it must appear in the parameters the launcher hands
that node (the params file of ``quadpend run``), and for a shared key in every node that declares it.
"""

from __future__ import annotations

import math

import pytest
import yaml

from quadpend_sim.errors import ConfigError
from quadpend_sim.settings import config

# another allowed value of each enumerated string parameter
STRING_ALTERNATIVES = {"rk4": "euler", "euler": "rk4", "trapezoid": "minimum_jerk", "lockstep": "realtime",
                       "realtime": "lockstep", "kalman": "perfect", "perfect": "kalman",
                       "acceleration": "literal", "literal": "acceleration", "measurement": "difference",
                       "difference": "measurement", "q": "dare", "dare": "q", "all": "state",
                       "total": "quadrotor", "quadrotor": "total", "error_difference": "measured_rate",
                       "measured_rate": "error_difference", "mpc_step": "tick", "tick": "mpc_step",
                       "command": "measured_attitude", "measured_attitude": "command",
                       "timer": "deadline", "deadline": "timer", "auto": "sparse", "condensed": "sparse",
                       "sparse": "condensed"}


def _changed(value):
    """Candidate replacements of ``value`` with its type (first the likeliest to pass validation)."""
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        return [value + 1, value * 2, value - 1]
    if isinstance(value, float):
        return [value * 1.5, value * 0.5, value + 1.0] if value else [1e-3, 1.0]
    if isinstance(value, str):
        return [STRING_ALTERNATIVES[value]] if value in STRING_ALTERNATIVES else [value + "_x"]
    if isinstance(value, (list, tuple)):
        if not value:
            return []
        return [[*element_candidates, *value[1:]] for element_candidates in ([c] for c in _changed(value[0]))]
    raise AssertionError(f"unexpected parameter type {type(value).__name__}")


def _yaml_text(value) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml_text(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return str(value)


def _outer_for(node: str) -> str:
    return {"pd_position_node": "pd", "swingfree_node": "swingfree"}.get(node, "mpc")


def _params_file(layers, outer: str) -> dict:
    from quadpend_control.runner.graph import params_file_text, resolve

    return yaml.safe_load(params_file_text(resolve(layers, outer, None, True)))


def _lookup(document: dict, node: str, key: str):
    target = document[f"/**/{node}"]["ros__parameters"]  # the launcher's sections match in any namespace
    for part in key.split("."):
        target = target[part]
    return target


BASE = config.load_config()
KEYS = [(node, key) for node, section in BASE.items() for key in sorted(section)
        if not (node == "sim_node" and key == "start_gate")]  # the launcher sets the start gate itself


def test_every_section_of_the_configuration_has_keys_to_override():
    assert {node for node, _ in KEYS} == set(BASE)


@pytest.mark.parametrize(("node", "key"), KEYS, ids=[f"{n}.{k}" for n, k in KEYS])
def test_a_set_reaches_the_nodes_that_declare_the_key(node, key):
    reference = BASE[node][key]
    item = key if node == config.SHARED else f"{node}.{key}"
    nodes = [name for name in BASE if name != config.SHARED and (name == node or node == config.SHARED)]
    errors = []
    for value in _changed(reference):
        layers = config.load_config(overrides=[f"{item}={_yaml_text(value)}"])
        for name in nodes:  # what the node's own section resolves to
            assert config.node_parameters(layers, name)[key] == value, (name, key)
        outer = _outer_for(node)
        try:
            document = _params_file(layers, outer)
        except ConfigError as error:  # a valid type but not a valid value (a cross-field rule): try the next
            errors.append(str(error))
            continue
        for name in (section.removeprefix("/**/") for section in document):  # ... and what the launcher
            # hands every node of the run
            if name == node or (node == config.SHARED and key in config.node_parameters(BASE, name)):
                assert _lookup(document, name, key) == value, (name, key, _lookup(document, name, key), value)
        return
    pytest.fail(f"no changed value of {item} passes validation: {errors}")
