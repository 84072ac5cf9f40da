"""pd_position_node: the PD-PD outer loop (paper §3.2, Eqs. 23-24), a drop-in replacement for mpc_node.

Subscribes ``measurement`` and ``reference_horizon`` (row 0 and its acceleration are used), publishes
``attitude_setpoint`` every tick with a z reference for the inner PD's altitude loop.
"""

from __future__ import annotations

import sys

from quadpend_sim.ros.node_support import ParameterBinding, run_node
from quadpend_sim.settings.params import VehicleParams
from quadpend_sim.settings.sim_settings import RunModeSettings

from quadpend_control.controllers.outer_loop import PDOuterLoop
from quadpend_control.nodes.outer_node import OuterLoopNode
from quadpend_control.controllers.pd_position import PositionPDSettings

SCHEMA = [(VehicleParams, "vehicle."), (PositionPDSettings, ""), (RunModeSettings, "")]


class PdPositionNode(OuterLoopNode):
    """PD-PD outer loop node."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("pd_position_node", **node_kwargs)
        self.params = ParameterBinding(self, "pd_position_node", SCHEMA)
        self.mode: RunModeSettings = self.params.build(RunModeSettings)
        self.tick_ns = int(round(self.mode.tick_s * 1e9))
        self.loop = PDOuterLoop(self.params.build(VehicleParams, "vehicle."),
                                self.params.build(PositionPDSettings), self.mode.tick_s)
        self.params.on_change(self.rebuild)
        self.setup_io(self.mode.clock_mode)

    def reset_loop(self) -> None:
        self.rebuild(self.params.values)

    def rebuild(self, values: dict) -> None:
        """Accepted runtime gain changes take effect from the next tick."""
        self.loop = PDOuterLoop(self.params.build(VehicleParams, "vehicle."),
                                self.params.build(PositionPDSettings), self.mode.tick_s)


def main(args=None) -> int:
    return run_node(PdPositionNode, "pd_position_node", args)


if __name__ == "__main__":
    sys.exit(main())
