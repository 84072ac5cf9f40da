# Overlay on config/paper.yaml: the Kalman filter measures what the paper's Eq. 8 gives it, positions and the
# pendulum angles (x, z, theta1, theta2; the planar model carries no attitude), not their rates, so it infers
# the velocities through its model. config/paper.yaml measures the rates too (docs/control.md).
/**/mpc_node:
  ros__parameters:
    kalman:
      measured_indices: [0, 2, 6, 7]
      measurement_noise_std: [0.001, 0.001, 0.001, 0.001]
