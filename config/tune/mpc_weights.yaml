# Optuna search of the MPC's input and swing weights for the swing-vs-tracking trade-off (docs/experiments.md):
#   quadpend tune config/tune/mpc_weights.yaml --out results/tune-mpc_weights
# then fly the chosen configuration: quadpend run --outer mpc --config results/tune-mpc_weights/best.yaml
name: mpc_weights
outer: mpc
parameters:
  # Eq. 20's R on roll and pitch (the default is 1e2, the paper prints 1e4)
  mpc_node.input_weights[1]: {low: 10.0, high: 10000.0, log: true}
  mpc_node.input_weights[2]: {low: 10.0, high: 10000.0, log: true}
  # Eq. 19's Q on theta1 and theta2 (default 100)
  mpc_node.state_weights[2]: {low: 10.0, high: 1000.0, log: true}
  mpc_node.state_weights[3]: {low: 10.0, high: 1000.0, log: true}
objectives: [max_abs_theta2_rad, path_rmse_m]
trials: 32
seed: 0
