"""``quadpend config``: the resolved configuration of a run, and the JSON Schema of the parameter files.

``quadpend config show [--config FILE]... [--set KEY=VALUE]...`` prints config/paper.yaml with the overlays
and overrides applied, validated by every node's settings model, as a ROS 2 params file (usable with
``--params-file``; node sections are ``/**/<node>`` so they apply in any namespace). Each section is validated on
its own: the rules between the sections of one run (an MPC's horizon equal to trajectory_node's) need its outer
loop, and ``quadpend run`` and ``quadpend headless`` check them.
``quadpend config schema`` prints the JSON Schema of those files (quadpend_control.settings), which YAML
editors use to complete and check config/*.yaml.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from quadpend_control.cli import config_args
from quadpend_control.settings import NODE_MODELS, config_json_schema
from quadpend_sim.errors import QuadpendError, report_error
from quadpend_sim.settings import config


def resolved_yaml(overlays: list[Path], overrides: list[str]) -> str:
    """The validated configuration as params-file YAML (ConfigError on a bad file, key or value)."""
    from quadpend_control.controllers import registry

    loops = registry.outer_loops()
    plugins = registry.default_sections([name for name, spec in loops.items() if spec.section not in NODE_MODELS])
    layers = config.load_config(overlays, extra_sections=plugins)
    named = {item.partition("=")[0].partition(".")[0] for item in overrides}
    # a plug-in's section, with its defaults, when an overlay or --set names it
    layers = {node: section for node, section in layers.items()
              if node not in plugins or node in named
              or any(origin.layer > 0 for origin in config.origins_of(section).values())}
    models = {**NODE_MODELS, **{spec.section: spec.model for spec in loops.values() if spec.section in layers}}
    layers = config.apply_overrides(layers, overrides)
    for node, model in models.items():
        if node in layers:
            model.from_params(config.node_parameters(layers, node))
    return config.params_yaml(layers)


def config_command(argv: list[str]) -> int:
    """quadpend config show|schema."""
    parser = argparse.ArgumentParser(
        prog="quadpend config",
        description=(
            "Print the resolved configuration (show) or the JSON Schema of the parameter files (schema)."
        ),
    )
    commands = parser.add_subparsers(dest="what", required=True, metavar="show|schema")
    show = commands.add_parser("show", help="config/paper.yaml with overlays and --set applied, validated")
    config_args(show)
    commands.add_parser("schema", help="JSON Schema of config/*.yaml, for editors")
    args = parser.parse_args(argv)
    if args.what == "schema":
        print(json.dumps(config_json_schema(), indent=2))
        return 0
    try:
        text = resolved_yaml(args.config, args.overrides)
    except QuadpendError as error:
        return report_error("config", error)
    sys.stdout.write(text)
    return 0
