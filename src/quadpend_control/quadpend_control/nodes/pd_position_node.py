"""pd_position_node: the PD-PD outer loop (paper §3.2, Eqs. 23-24), a drop-in replacement for mpc_node.

Subscribes ``measurement`` and ``reference_horizon`` (row 0 and its acceleration are used), publishes
``attitude_setpoint`` every tick with a z reference for the inner PD's altitude loop.
"""

from __future__ import annotations

import sys

from quadpend_control.controllers.outer_loop import PDOuterLoop
from quadpend_control.controllers.registry import check_position_pd
from quadpend_control.nodes.outer_node import OuterLoopNode
from quadpend_control.settings import PdPositionNodeParameters, PositionPDSettings
from quadpend_sim.ros.node_support import run_node

#: gains, guards and the vehicle rebuild the controller; the tick and clock mode belong to the graph
LIVE_PARAMETERS = (*PositionPDSettings.model_fields, "vehicle.")


class PdPositionNode(OuterLoopNode):
    """PD-PD outer loop node."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("pd_position_node", PdPositionNodeParameters, LIVE_PARAMETERS, solves=False,
                         check=check_position_pd, **node_kwargs)

    def make_loop(self, settings: PdPositionNodeParameters) -> PDOuterLoop:
        """Accepted runtime gain changes take effect from the next tick."""
        return PDOuterLoop(settings.vehicle, settings, self.mode.tick_s)


def main(args=None) -> int:
    return run_node(PdPositionNode, "pd_position_node", args)


if __name__ == "__main__":
    sys.exit(main())
