"""mpc_node: MPC outer loop with Kalman state estimate (paper §2.3, §3.1, Eqs. 13-22) at 1 / horizon.dt_s.

Subscribes ``measurement`` and ``reference_horizon``; solves every ``horizon.dt_s`` (10 Hz) and publishes
``attitude_setpoint`` every tick (the held solution between solves), ``mpc/diagnostics``
(quadpend_msgs/MpcDiagnostics) and ``mpc/predicted_path`` (nav_msgs/Path) at every solve.
"""

from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticStatus

from quadpend_control.controllers.outer_loop import MPCOuterLoop
from quadpend_control.controllers.registry import check_planar_mpc
from quadpend_control.nodes.outer_node import OuterLoopNode
from quadpend_control.settings import EstimatorGuardSettings, MpcNodeParameters, MPCSettings
from quadpend_sim.ros.node_support import run_node

#: a change of any of these restarts the MPC and its estimator at the next tick; the tick and clock mode
#: belong to the graph (the tick synchroniser and the stamps are built for them)
LIVE_PARAMETERS = (*MPCSettings.model_fields, "kalman.", "osqp.", *EstimatorGuardSettings.model_fields,
                   "lateral.", "vehicle.", "horizon.")


class MpcNode(OuterLoopNode):
    """MPC-PD outer loop node."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("mpc_node", MpcNodeParameters, LIVE_PARAMETERS, solves=True, check=check_planar_mpc,
                         **node_kwargs)

    def make_loop(self, settings: MpcNodeParameters) -> MPCOuterLoop:
        """The MPC; an accepted runtime change of weights or bounds restarts the controller."""
        return MPCOuterLoop.from_settings(settings)

    def after_solve(self, tick: int) -> None:
        if self.loop.estimator_reset:
            guard = self.loop.guard
            self.get_logger().error(
                f"Kalman filter diverged at tick {tick}: NIS {self.loop.nis:.3g} > "
                f"{guard.settings.kalman_nis_limit:g} for {guard.settings.kalman_nis_solves} "
                f"updates; re-initialised from the measurement ({guard.resets} resets)")
            self.publish_status(DiagnosticStatus.ERROR, "Kalman filter diverged: re-initialised",
                                {"failures": self.failures, "estimator_resets": guard.resets})


def main(args=None) -> int:
    return run_node(MpcNode, "mpc_node", args)


if __name__ == "__main__":
    sys.exit(main())
