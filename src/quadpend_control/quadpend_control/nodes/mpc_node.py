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
from quadpend_sim.ros.node_support import ParameterBinding, run_node
from quadpend_sim.settings.sim_settings import RunModeSettings

from quadpend_control.controllers import registry
from quadpend_control.nodes.outer_node import OuterLoopNode
from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_control.controllers.watchdog import EstimatorGuard, EstimatorGuardSettings

SCHEMA = [*registry.mpc_spec().schema, (RunModeSettings, ""), (EstimatorGuardSettings, "")]


class MpcNode(OuterLoopNode):
    """MPC-PD outer loop node."""

    def __init__(self) -> None:
        super().__init__("mpc_node")
        self.params = ParameterBinding(self, "mpc_node", SCHEMA)
        self.mode: RunModeSettings = self.params.build(RunModeSettings)
        self.tick_ns = int(round(self.mode.tick_s * 1e9))
        self.build_loop()
        self.params.on_change(lambda values: self.build_loop())
        self.setup_solve_outputs()
        self.setup_io(self.mode.clock_mode)

    def build_loop(self) -> None:
        """(Re)build the MPC; an accepted runtime change of weights or bounds restarts the controller."""
        self.loop = registry.mpc_spec().build(self.params.values)
        self.guard = EstimatorGuard(self.params.build(EstimatorGuardSettings))

    def compute(self, tick: int, measurement: np.ndarray, horizon: np.ndarray,
                accel: np.ndarray) -> AttitudeSetpoint:
        started = time.perf_counter()
        before = self.loop.last_result
        setpoint = self.loop.step(tick, measurement, horizon, accel)
        result = self.loop.last_result
        if result is not None and result is not before:
            self.publish_solve(tick, result, started)
            if self.guard.update(self.loop.nis):
                # a filter that keeps rejecting the measurements feeds the MPC a wrong x0 for good: restart it
                # at the next solve from the measurement (the held setpoint stays in force until then)
                self.loop.estimator.reset()
                self.get_logger().error(
                    f"Kalman filter diverged at tick {tick}: NIS {self.loop.nis:.3g} > "
                    f"{self.guard.settings.kalman_nis_limit:g} for {self.guard.settings.kalman_nis_solves} "
                    f"updates; re-initialised from the measurement ({self.guard.resets} resets)")
                self.publish_status(DiagnosticStatus.ERROR, "Kalman filter diverged: re-initialised",
                                    {"failures": self.failures, "estimator_resets": self.guard.resets})
        return setpoint


def main(args=None) -> int:
    return run_node(MpcNode, "mpc_node", args)


if __name__ == "__main__":
    sys.exit(main())
