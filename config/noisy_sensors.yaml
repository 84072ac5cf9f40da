# Noisy sensors overlay: 1 cm position, 0.5 deg pendulum angles, 5 cm/s and 0.05 rad/s rates, and the
# Kalman filter told so (R = the sensor's variances). The attitude stays exact: with 0.5 deg on roll/pitch
# the inner PD's derivative of consecutive errors (Eq. 12) turns the noise into 39 * 0.0087 / 0.01 =
# 34 rad/s^2 of torque noise and both estimators diverge from the path (docs/results.md).
# quadpend headless --outer mpc --config config/noisy_sensors.yaml            (Kalman estimate)
# quadpend headless --outer mpc --config config/noisy_sensors.yaml --set mpc_node.estimator=perfect
#                                                                             (raw measurement into the MPC)
/**/sim_node:
  ros__parameters:
    noise:
      position_std_m: 0.01
      attitude_std_rad: 0.0
      pendulum_angle_std_rad: 0.008726646259971648
      velocity_std_m_s: 0.05
      body_rate_std_rad_s: 0.05
      pendulum_rate_std_rad_s: 0.05
      seed: 0
/**/mpc_node:
  ros__parameters:
    kalman:
      measurement_noise_std: [0.01, 0.01, 0.008726646259971648, 0.008726646259971648, 0.05, 0.05, 0.05, 0.05]
      # Q against the larger R: the filter then averages over several MPC steps (paper.yaml's larger Q
      # suits exact sensors, where the estimate should be the measurement)
      process_noise_std: [0.001, 0.001, 0.001, 0.001, 0.02, 0.02, 0.05, 0.05]
