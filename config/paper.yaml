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
    # 'lockstep': the simulator publishes /clock and advances a tick only when that tick's command has
    # arrived (repeatable, faster than real time); 'realtime': wall-clock 100 Hz, latest inputs
    clock_mode: lockstep
    # MPC preview: N steps of dt (Section 4.1: 1 s horizon, 0.1 s step, 10 steps)
    horizon:
      steps: 10
      dt_s: 0.1
trajectory_node:
  ros__parameters:
    # Section 4.1: the path z = 2x - 0.066x^2 from (0, 0), y = 0
    parabola_linear_coeff: 2.0
    parabola_quadratic_coeff: -0.066
    # The time law x_d(t) is our assumption (the paper gives none; docs/trajectory.md): trapezoidal
    # velocity from x = 0 to the apex a/(2|b|) = 2/0.132 in 12 s with 0.25 s ramps, then hover there.
    time_law: trapezoid
    start_x_m: 0.0
    end_x_m: 15.15151515151515
    motion_start_s: 0.0
    motion_duration_s: 12.0
    ramp_time_s: 0.25
    planned_path_points: 200
sim_node:
  ros__parameters:
    # Section 4.1: start at (0, 0), drone and pendulum angles 0, at rest
    initial_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    lockstep_timeout_s: 1.0
    visualization_every_ticks: 10
    # the flown path is a trail of the last N visualised points (10 s at the default rate): a whole-run path
    # republished every visualisation tick would cost O(run length) per tick and grow the bag quadratically
    flown_path_points: 100
    # realtime tick: 'timer' (rclpy timer: a late tick delays the schedule, so Python controllers that answer
    # slower than 100 Hz on a loaded machine slow the plant down with them) or 'deadline' (a thread holding
    # absolute deadlines: the plant keeps the wall clock, and controllers that fall behind it fly stale commands).
    # Both count late ticks, worst lateness and drift behind the wall clock.
    realtime_clock: timer
    # realtime, deadline clock: 1-99 asks for SCHED_FIFO at that priority
    # (refused without CAP_SYS_NICE / RLIMIT_RTPRIO: the run goes on under the normal scheduler and says so)
    realtime_fifo_priority: 0
    # realtime, deadline clock: a tick up to 2 periods late runs the missed ticks back to back (the plant keeps the wall clock);
    # later (the process was descheduled) the schedule slips, since the controllers could not answer the burst
    realtime_max_catchup_ticks: 2
    # tick 0 is published once every publisher of each topic is matched (its own count) to this many readers:
    # the graph of quadpend_control.runner.graph without recorder, so a graph started by hand, in any order,
    # starts when all of it is ready ('quadpend run' and the launch file add the recorder's and listeners')
    start_gate: ["state:subscribers:1", "measurement:subscribers:2", "reference:subscribers:1",
                 "reference_horizon:subscribers:1", "attitude_setpoint:subscribers:1",
                 "control_inputs:subscribers:1"]
    start_timeout_s: 30.0
    # fail-safe after this many ticks without a valid command: hover thrust, zero torques
    stale_command_ticks: 50
    # the run ends with exit status 3 when the state goes beyond these
    divergence:
      max_pendulum_angle_rad: 3.0
      max_tilt_rad: 1.2
      max_position_error_m: 50.0
      # thrust pinned at a rotor limit this many ticks in a row (the paper runs saturate <= 157 ticks at the start)
      max_saturated_ticks: 300
    plant:
      # RK4 with one step per 0.01 s tick: halving the step changes max|theta2| of a 32 s forced swing by
      # 2.3e-7 rad (< 1e-4 required); explicit Euler (the paper's scheme) multiplies a free swing's energy by
      # (1 + (w dt)^2) per tick and blows up within 32 s (docs/physics.md).
      integrator: rk4
      rk4_substeps: 1
    noise:
      # The paper filters measurements (Section 3.1) but gives no noise levels: zero = exact measurements.
      position_std_m: 0.0
      attitude_std_rad: 0.0
      pendulum_angle_std_rad: 0.0
      velocity_std_m_s: 0.0
      body_rate_std_rad_s: 0.0
      pendulum_rate_std_rad_s: 0.0
      seed: 0
    wind:
      # Off in the paper (it neglects aerodynamics, Section 1); the values are a moderate breeze for overlays
      # that set enabled: true.
      enabled: false
      direction_rad: 0.0
      quad_mean_force_n: 0.3
      mass1_mean_force_n: 0.05
      mass2_mean_force_n: 0.05
      quad_gust_amplitude_n: 0.15
      mass1_gust_amplitude_n: 0.03
      mass2_gust_amplitude_n: 0.03
      gust_min_frequency_hz: 0.05
      gust_max_frequency_hz: 2.0
      gust_components: 8
      seed: 1
pd_attitude_node:
  ros__parameters:
    # Eq. 12 read at acceleration level (torque = I (KP e + KD de/dt)); 'literal' (torque = KP e + KD de/dt)
    # is unstable with these gains at dt = 0.01 s (KD dt / Iyy = 78; docs/control.md)
    law: acceleration
    # Section 4.1: KP = 130, KD = 39 on all four loops [z, roll, pitch, yaw]
    kp: [130.0, 130.0, 130.0, 130.0]
    kd: [39.0, 39.0, 39.0, 39.0]
    # guard of the tilt compensation 1/(cos(roll) cos(pitch)) (60 deg); never reached in the paper scenario
    min_tilt_cosine: 0.5
    # the outer loop counts as silent after this many ticks without a setpoint: level, hold altitude
    setpoint_timeout_ticks: 5
pd_position_node:
  ros__parameters:
    # Section 4.1: KP1 = 0.25, KD1 = 1.6 (Eq. 24)
    kp1: 0.25
    kd1: 1.6
    # guards of Eq. 23 (the paper has none): |roll_d|, |pitch_d| <= 30 deg, thrust estimate U1 >= 1 N
    max_tilt_rad: 0.5235987755982988
    min_thrust_n: 1.0
    # measured velocity (default) or consecutive positions / tick ("numerical differentiation", Section 3.2)
    velocity_source: measurement
mpc_node:
  ros__parameters:
    # Eq. 19
    state_weights: [50.0, 50.0, 100.0, 100.0, 1.0, 1.0, 10.0, 10.0]
    # Eq. 20 prints R = diag(1, 1e4, 1e4); with it the MPC barely pitches (x lags ~2 m), so the default is
    # diag(1, 1e2, 1e2); config/paper_literal.yaml restores the printed value (docs/control.md)
    input_weights: [1.0, 100.0, 100.0]
    # P_m of Eq. 13: q (= Q) or dare (infinite-horizon LQR cost-to-go)
    terminal_weight: q
    # Eqs. 16-17: +-10 deg (Eq. 16's upper bound "1" read as 10; degrees, the paper's units)
    roll_bounds_rad: [-0.17453292519943295, 0.17453292519943295]
    pitch_bounds_rad: [-0.17453292519943295, 0.17453292519943295]
    # Eq. 18: 0 <= U1 <= vehicle.max_thrust_n
    min_thrust_n: 0.0
    # Section 3.1 puts a Kalman filter (Eqs. 21-22) before the MPC: 'kalman'. 'perfect' reads the planar
    # state straight from the measurement (an upper bound; docs/control.md and docs/results.md compare them)
    estimator: kalman
    # Kalman divergence (innovation test): this many consecutive updates with NIS above the limit
    # re-initialise the filter from the measurement (the paper run peaks at NIS 124 while taking off)
    kalman_nis_limit: 10000.0
    kalman_nis_solves: 3
    kalman:
      # the paper gives no Q, R. Measure [x, z, theta1, theta2] (Eq. 8 without the attitude, which the
      # planar model does not carry); R models a 1 mm / 1 mrad sensor (the paper's sensors are exact);
      # Q per 0.1 s MPC step covers the unmodelled inner-loop lag. With R = (1 cm)^2 max theta2 rises
      # from 0.24 to 0.29 rad (docs/results.md).
      measured_indices: [0, 2, 6, 7]
      measurement_noise_std: [0.001, 0.001, 0.001, 0.001]
      process_noise_std: [0.001, 0.001, 0.001, 0.001, 0.02, 0.02, 0.05, 0.05]
      initial_std: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
    osqp:
      # accurate enough for the LQR-equivalence test at 1e-4, median solve ~0.1 ms (docs/control.md)
      eps_abs: 1.0e-5
      eps_rel: 1.0e-5
      max_iter: 4000
      check_termination: 10
      polishing: false
      warm_starting: true
recorder_node:
  ros__parameters:
    # bag directory to create (must not exist); "" = quadpend_<YYYY_MM_DD-HH_MM_SS> in the working directory
    output_dir: ""
    # topics to record, relative to the run's namespace (docs/recording.md), or [all]
    topics: [all]
    # the run's resolved configuration stored in the bag: YAML text, or a file holding it (at most one)
    run_info: ""
    run_info_path: ""
    # subscription history depth: DDS acks into this buffer, so a burst is queued rather than overwritten
    queue_depth: 4000
    # close the MCAP chunk and flush the file this often: a killed recorder loses at most this much
    flush_period_s: 1.0
    # publish recorder/status (per-topic counts and matched publishers) this often
    status_period_s: 1.0
    # file written (bag path inside) once the bag is open and every subscription exists; "" = none
    ready_file: ""
