"""outer_loop_node: runs any registered outer loop (``outer_loop_node NAME --ros-args ...``).

The loop is looked up by NAME in the outer-loop registry (entry-point group ``quadpend.outer_loops``,
:mod:`quadpend_control.controllers.registry`); the node takes the loop's config section as its name
(``swingfree`` -> ``swingfree_node``), declares that section's parameters, and has the same topics in and
out as mpc_node and pd_position_node. A loop with an ``MPCResult``-like ``last_result`` also gets
``mpc/diagnostics`` and ``mpc/predicted_path`` at each solve.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from quadpend_sim.errors import ConfigError
from quadpend_sim.ros.node_support import NODE_OPTIONS, ParameterBinding, run_node
from quadpend_sim.settings import config

from quadpend_control.controllers import registry
from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_control.nodes.outer_node import OuterLoopNode


class RegisteredOuterLoopNode(OuterLoopNode):
    """Outer-loop node of a registered loop."""

    def __init__(self, name: str, **node_kwargs) -> None:
        self.spec = registry.get(name)
        super().__init__(self.spec.section, **{**NODE_OPTIONS, **node_kwargs})
        layers = registry.with_defaults(config.load_layers([config.default_config_path()]), self.spec)
        self.params = ParameterBinding(self, self.spec.section, self.spec.model, live=self.spec.live_parameters,
                                       layers=layers)
        self.mode = self.params.settings
        self.tick_ns = int(round(self.mode.tick_s * 1e9))
        self.build_loop(self.params.settings)
        self.params.on_change(self.build_loop)
        self.setup_solve_outputs()
        self.setup_io(self.mode.clock_mode)

    def build_loop(self, settings) -> None:
        """(Re)build the loop; an accepted runtime change restarts it at the next tick."""
        self.loop = self.spec.build(settings)

    def reset_loop(self) -> None:
        self.build_loop(self.params.settings)
        self.failures = 0

    def compute(self, tick: int, measurement: np.ndarray, horizon: np.ndarray,
                accel: np.ndarray) -> AttitudeSetpoint:
        started = time.perf_counter()
        before = getattr(self.loop, "last_result", None)
        setpoint = self.loop.step(tick, measurement, horizon, accel)
        result = getattr(self.loop, "last_result", None)
        if result is not None and result is not before:
            self.publish_solve(tick, result, started)
        return setpoint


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
