# Noisy sensors overlay: 1 cm position, 0.5 deg attitude and pendulum angles, 5 cm/s velocities, 0.05 rad/s body
# and pendulum rates (white, every tick), and the controllers a controls engineer would fly on such sensors
# (docs/results.md, "Noisy sensors"):
# - the inner PD takes its derivative from the rate sensors (derivative_source: measured_rate) and low-passes
#   the setpoint difference it keeps (tau = 0.02 s): differencing 0.5 deg of attitude noise (Eq. 12) is
#   0.0087 * sqrt(4030^2 + 3900^2) = 49 rad/s^2 of torque noise, which pins the thrust (the run ends at t = 3 s);
# - the Kalman filter runs on every measurement (rate: tick) on the hover model at tick_s, driven by the
#   measured attitude (model_input: measured_attitude), with R = the sensor's variances, the attitude sensor's
#   variance as input noise, and Q = 10x the one-tick model residuals of the exact-sensor run (docs/results.md).
# quadpend headless --outer mpc --config config/noisy_sensors.yaml            (Kalman estimate)
# quadpend headless --outer mpc --config config/noisy_sensors.yaml --set mpc_node.estimator=perfect
#                                                                             (raw measurement into the MPC)
/**/sim_node:
  ros__parameters:
    noise:
      position_std_m: 0.01
      attitude_std_rad: 0.008726646259971648
      pendulum_angle_std_rad: 0.008726646259971648
      velocity_std_m_s: 0.05
      body_rate_std_rad_s: 0.05
      pendulum_rate_std_rad_s: 0.05
      seed: 0
/**/pd_attitude_node:
  ros__parameters:
    derivative_source: measured_rate
    derivative_filter_time_constant_s: 0.02
/**/mpc_node:
  ros__parameters:
    kalman:
      measurement_noise_std: [0.01, 0.01, 0.008726646259971648, 0.008726646259971648, 0.05, 0.05, 0.05, 0.05]
      # per 0.01 s tick: 10x the RMS one-tick residual x_{k+1} - A x_k - B u_k of the hover model driven by the
      # measured attitude along this overlay's exact-sensor run (x, z, theta1, theta2: 2-6e-6 m or rad; velocities
      # 4-6e-4 m/s; pendulum rates 0.8-1.2e-3 rad/s). The residual is not white (linearisation and rotor-clip
      # errors last many ticks), so the filter needs more than its one-tick RMS: at 1x and 3x it lags in the
      # take-off and the peak swing grows, at 30x more noise reaches the hover; 10x is within 1 % of the
      # true-state bound on peak swing and path RMSE (benchmarks/noisy_estimators.py, docs/noisy_estimators.md)
      process_noise_std: [3.0e-5, 2.0e-5, 6.0e-5, 4.2e-5, 6.1e-3, 4.1e-3, 1.2e-2, 8.4e-3]
      rate: tick
      model_input: measured_attitude
      # [dU1, roll, pitch]: 0.1 N of thrust uncertainty, the attitude sensor's 0.5 deg on roll and pitch
      input_noise_std: [0.1, 0.008726646259971648, 0.008726646259971648]
