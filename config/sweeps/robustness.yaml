# Robustness of swing-free transport to model mismatch (docs/experiments.md):
#   quadpend sweep config/sweeps/robustness.yaml --out results/robustness && quadpend sweep report results/robustness
# The simulated plant's m1, m2, L1, L2 are each drawn in +-20 % of the nominal (sim_node.plant_overrides,
# docs/physics.md section 9) while both controllers keep the nominal vehicle; wind (the paper.yaml breeze
# with gusts) and measurement noise are on, with a fresh noise and gust realisation per sample. The noise is
# the 1 mm / 1 mrad sensor the MPC's Kalman filter assumes (mpc_node.kalman.measurement_noise_std), with
# 1 cm/s and 10 mrad/s on the rates.
name: robustness
set:
  - sim_node.wind.enabled=true
  - sim_node.noise.position_std_m=0.001
  - sim_node.noise.attitude_std_rad=0.001
  - sim_node.noise.pendulum_angle_std_rad=0.001
  - sim_node.noise.velocity_std_m_s=0.01
  - sim_node.noise.body_rate_std_rad_s=0.01
  - sim_node.noise.pendulum_rate_std_rad_s=0.01
outer: [pd, mpc]
monte_carlo:
  samples: 64
  seed: 2026
  seed_keys: [sim_node.noise.seed, sim_node.wind.seed]
  factors:
    sim_node.plant_overrides.mass1_scale: {distribution: uniform, low: 0.8, high: 1.2}
    sim_node.plant_overrides.mass2_scale: {distribution: uniform, low: 0.8, high: 1.2}
    sim_node.plant_overrides.link1_length_scale: {distribution: uniform, low: 0.8, high: 1.2}
    sim_node.plant_overrides.link2_length_scale: {distribution: uniform, low: 0.8, high: 1.2}
