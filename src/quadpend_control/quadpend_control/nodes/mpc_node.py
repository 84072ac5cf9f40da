"""mpc_node: MPC outer loop with Kalman state estimate (paper §2.3, §3.1, Eqs. 13-22) at 1 / horizon.dt_s.

Subscribes ``measurement`` and ``reference_horizon``; solves every ``horizon.dt_s`` (10 Hz) and publishes
``attitude_setpoint`` every tick (the held solution between solves), ``mpc/diagnostics``
(quadpend_msgs/MpcDiagnostics) and ``mpc/predicted_path`` (nav_msgs/Path) at every solve.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from quadpend_sim.guards import EstimatorGuard
from quadpend_sim.ros.node_support import NODE_OPTIONS, ParameterBinding, run_node

from quadpend_control.controllers.outer_loop import MPCOuterLoop
from quadpend_control.nodes.outer_node import OuterLoopNode
from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_control.settings import EstimatorGuardSettings, MPCSettings, MpcNodeParameters

#: a change of any of these restarts the MPC and its estimator at the next tick; the tick and clock mode
#: belong to the graph (the tick synchroniser and the stamps are built for them)
LIVE_PARAMETERS = (*MPCSettings.model_fields, "kalman.", "osqp.", *EstimatorGuardSettings.model_fields,
                   "lateral.", "vehicle.", "horizon.")


class MpcNode(OuterLoopNode):
    """MPC-PD outer loop node."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("mpc_node", **{**NODE_OPTIONS, **node_kwargs})
        self.params = ParameterBinding(self, "mpc_node", MpcNodeParameters, live=LIVE_PARAMETERS)
        self.mode = self.params.settings
        self.tick_ns = int(round(self.mode.tick_s * 1e9))
        self.build_loop(self.params.settings)
        self.params.on_change(self.build_loop)
        self.setup_solve_outputs()
        self.setup_io(self.mode.clock_mode)

    def build_loop(self, settings: MpcNodeParameters) -> None:
        """(Re)build the MPC; an accepted runtime change of weights or bounds restarts the controller."""
        self.loop = MPCOuterLoop(settings.vehicle, settings, self.mode.tick_s, settings.horizon.steps,
                                 settings.horizon.dt_s, EstimatorGuard(settings), lateral=settings.lateral)

    def reset_loop(self) -> None:
        self.build_loop(self.params.settings)
        self.failures = 0

    def compute(self, tick: int, measurement: np.ndarray, horizon: np.ndarray,
                accel: np.ndarray) -> AttitudeSetpoint:
        started = time.perf_counter()
        before = self.loop.last_result
        setpoint = self.loop.step(tick, measurement, horizon, accel)
        result = self.loop.last_result
        if result is not None and result is not before:
            self.publish_solve(tick, result, started)
            if self.loop.estimator_reset:
                guard = self.loop.guard
                self.get_logger().error(
                    f"Kalman filter diverged at tick {tick}: NIS {self.loop.nis:.3g} > "
                    f"{guard.settings.kalman_nis_limit:g} for {guard.settings.kalman_nis_solves} "
                    f"updates; re-initialised from the measurement ({guard.resets} resets)")
                self.publish_status(DiagnosticStatus.ERROR, "Kalman filter diverged: re-initialised",
                                    {"failures": self.failures, "estimator_resets": guard.resets})
        return setpoint


def main(args=None) -> int:
    return run_node(MpcNode, "mpc_node", args)


if __name__ == "__main__":
    sys.exit(main())
