"""outer_loop_node: runs any registered outer loop (``outer_loop_node NAME --ros-args ...``).

The loop is looked up by NAME in the outer-loop registry (entry-point group ``quadpend.outer_loops``,
:mod:`quadpend_control.controllers.registry`); the node takes the loop's config section as its name
(``swingfree`` -> ``swingfree_node``), declares that section's parameters, and has the same topics in and
out as mpc_node and pd_position_node. A loop with an ``MPCResult``-like ``last_result`` also gets
``mpc/diagnostics`` and ``mpc/predicted_path`` at each solve.
"""

from __future__ import annotations

import sys

from quadpend_control.controllers import registry
from quadpend_control.nodes.outer_node import OuterLoopNode
from quadpend_sim.errors import ConfigError
from quadpend_sim.ros.node_support import run_node
from quadpend_sim.settings import config


class RegisteredOuterLoopNode(OuterLoopNode):
    """Outer-loop node of a registered loop."""

    def __init__(self, name: str, **node_kwargs) -> None:
        self.spec = registry.get(name)
        layers = registry.with_defaults(config.load_layers([config.default_config_path()]), self.spec)
        super().__init__(self.spec.section, self.spec.model, self.spec.live_parameters, solves=True,
                         layers=layers, check=self.spec.check, **node_kwargs)

    def make_loop(self, settings):
        return self.spec.build(settings)


def main(args=None) -> int:
    argv = list(sys.argv if args is None else args)
    names = [a for a in argv[1:argv.index("--ros-args") if "--ros-args" in argv else len(argv)]]
    if len(names) != 1:
        print("outer_loop_node: usage: outer_loop_node NAME [--ros-args ...] (NAME: a registered outer loop)",
              file=sys.stderr)
        return 1
    try:
        registry.get(names[0])
    except ConfigError as error:
        print(f"outer_loop_node: {error}", file=sys.stderr)
        return 1
    return run_node(lambda: RegisteredOuterLoopNode(names[0]), registry.get(names[0]).section, argv)


if __name__ == "__main__":
    sys.exit(main())
