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
from nav_msgs.msg import Path
from quadpend_msgs.msg import MpcDiagnostics
from quadpend_sim.ros import adapters as ra
from quadpend_sim.ros.node_support import ParameterBinding, run_node
from quadpend_sim.settings.params import VehicleParams
from quadpend_sim.ros.qos import STREAM_QOS, VIS_QOS
from quadpend_sim.settings.sim_settings import HorizonSettings, RunModeSettings

from quadpend_control.controllers.mpc import MPCSettings
from quadpend_control.controllers.outer_loop import MPCOuterLoop
from quadpend_control.nodes.outer_node import OuterLoopNode
from quadpend_control.controllers.setpoint import AttitudeSetpoint
from quadpend_control.controllers.watchdog import EstimatorGuard, EstimatorGuardSettings

SCHEMA = [(VehicleParams, "vehicle."), (MPCSettings, ""), (HorizonSettings, "horizon."), (RunModeSettings, ""),
          (EstimatorGuardSettings, "")]


class MpcNode(OuterLoopNode):
    """MPC-PD outer loop node."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("mpc_node", **node_kwargs)
        self.params = ParameterBinding(self, "mpc_node", SCHEMA)
        self.mode: RunModeSettings = self.params.build(RunModeSettings)
        self.tick_ns = int(round(self.mode.tick_s * 1e9))
        self.build_loop()
        self.params.on_change(lambda values: self.build_loop())
        self.failures = 0
        self.diagnostics_mpc_pub = self.create_publisher(MpcDiagnostics, ra.TOPIC_MPC_DIAGNOSTICS, STREAM_QOS)
        self.predicted_pub = self.create_publisher(Path, ra.TOPIC_MPC_PREDICTED_PATH, VIS_QOS)
        self.setup_io(self.mode.clock_mode)

    def build_loop(self) -> None:
        """(Re)build the MPC; an accepted runtime change of weights or bounds restarts the controller."""
        horizon = self.params.build(HorizonSettings, "horizon.")
        self.loop = MPCOuterLoop(self.params.build(VehicleParams, "vehicle."), self.params.build(MPCSettings),
                                 self.mode.tick_s, horizon.steps, horizon.dt_s)
        self.guard = EstimatorGuard(self.params.build(EstimatorGuardSettings))

    def reset_loop(self) -> None:
        self.build_loop()
        self.failures = 0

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

    def publish_solve(self, tick: int, result, started: float) -> None:
        stamp = ra.tick_stamp(tick, self.tick_ns)
        if not result.solved:
            self.failures += 1
            self.get_logger().warning(f"MPC solve at tick {tick} ended '{result.status}'; "
                                      f"applying the shifted previous plan ({self.failures} failures)",
                                      throttle_duration_sec=1.0)
            self.publish_status(DiagnosticStatus.WARN, f"solver {result.status}", {"failures": self.failures})
        msg = MpcDiagnostics()
        msg.header.stamp = stamp
        msg.header.frame_id = ra.WORLD_FRAME
        msg.tick = tick
        msg.solve_time_s = float(result.solve_time_s)
        msg.solver_status = str(result.status)
        msg.solver_status_code = int(getattr(result, "status_code", 0))
        msg.iterations = int(result.iterations)
        msg.cost = float(result.cost) if np.isfinite(result.cost) else 0.0
        msg.used_fallback = not result.solved
        msg.failures = self.failures
        msg.estimator_nis = float(self.loop.nis)
        msg.horizon_steps = int(result.predicted_states.shape[0] - 1)
        msg.estimated_state = [float(v) for v in self.loop.estimate]
        msg.predicted_states = result.predicted_states.ravel().tolist()
        msg.planned_inputs = result.input_sequence.ravel().tolist()
        msg.step_time_s = time.perf_counter() - started
        self.diagnostics_mpc_pub.publish(msg)
        predicted = result.predicted_states
        points = np.column_stack([predicted[:, 0], np.zeros(len(predicted)), predicted[:, 1]])
        self.predicted_pub.publish(ra.path_msg(points, stamp))


def main(args=None) -> int:
    return run_node(MpcNode, "mpc_node", args)


if __name__ == "__main__":
    sys.exit(main())
