# MPC weights and reference time laws on the nominal paper scenario (docs/experiments.md):
#   quadpend sweep config/sweeps/weights.yaml --out results/weights && quadpend sweep report results/weights
# input_weights: Eq. 20's R (the default diag(1, 1e2, 1e2), the printed diag(1, 1e4, 1e4) and one between);
# the swing weights are the theta1, theta2 entries of Eq. 19's Q; time laws of docs/trajectory.md.
name: weights
outer: [mpc]
grid:
  mpc_node.input_weights: [[1.0, 100.0, 100.0], [1.0, 1000.0, 1000.0], [1.0, 10000.0, 10000.0]]
  mpc_node.state_weights[2]: [10.0, 100.0, 1000.0]
  mpc_node.state_weights[3]: [10.0, 100.0, 1000.0]
  trajectory_node.time_law: [trapezoid, minimum_jerk]
  trajectory_node.motion_duration_s: [8.0, 12.0, 20.0]
