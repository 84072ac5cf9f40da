# Overlay on config/paper.yaml: the MPC input weight exactly as printed in the paper (Eq. 20),
# R = diag(1, 1e4, 1e4). The MPC then barely pitches and the quadrotor lags the reference (docs/control.md).
/**/mpc_node:
  ros__parameters:
    input_weights: [1.0, 1.0e+4, 1.0e+4]
