# The paper scenario (Tables 1-2, Sections 3-4) as ROS 2 parameters.
#
# This file is the single source of parameter defaults: every node declares exactly the keys of its
# section (plus the shared "/**" section) with these values as defaults, and the headless runner reads the
# same file. Other files in config/ are overlays that change a few keys on top of this one.
# Units are SI and radians; the unit is in every key name.
/**:
  ros__parameters:
    vehicle:
      # Table 1 (quadrotor) and Table 2 (double pendulum)
      quad_mass_kg: 1.0
      arm_length_m: 0.25
      inertia_xx_kg_m2: 5.0e-3
      inertia_yy_kg_m2: 5.0e-3
      inertia_zz_kg_m2: 1.0e-2
      thrust_coefficient_n_s2: 3.0e-6
      drag_coefficient_n_m_s2: 1.0e-7
      mass1_kg: 0.3
      mass2_kg: 0.3
      link1_length_m: 0.5
      link2_length_m: 0.5
      gravity_m_s2: 9.81
      # Section 4.1: "Thrust of the drone is limited by hardware to 20 N"
      max_thrust_n: 20.0
      # first-order rotor lag; 0 = off (the paper has none)
      motor_time_constant_s: 0.0
    # simulation tick = state publication period = inner-loop period (Section 4.1: 0.01 s)
    tick_s: 0.01
    # Section 4.1: "all the simulations cover a time of 32 s"
    duration_s: 32.0
    # MPC preview: N steps of dt (Section 4.1: 1 s horizon, 0.1 s step, 10 steps)
    horizon:
      steps: 10
      dt_s: 0.1
