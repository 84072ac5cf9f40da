# The paper scenario (Tables 1-2, Sections 3-4) as ROS 2 parameters.
#
# This file is the single source of parameter defaults: every node declares exactly the keys of its
# section (plus the shared "/**" section) with these values as defaults, and the headless runner reads the
# same file. Other files in config/ are overlays that change a few keys on top of this one.
# Units are SI and radians; a scalar key with a unit names it (mass1_kg, tick_s); vectors, coefficients and
# gains give their units in their descriptions.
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
    # The planned path, shared by trajectory_node and the swing-free planner (Section 4.1): the parabola
    # z = 2x - 0.066x^2, y = 0, from x = 0 to the apex a/(2|b|) = 2/0.132
    parabola_linear_coeff: 2.0
    parabola_quadratic_coeff: -0.066
    start_x_m: 0.0
    end_x_m: 15.15151515151515
    # the live view reads viewer/state and viewer/attitude_setpoint, which sim_node and the outer loop
    # publish at most this often of wall time (Hz; 0 = every tick): a lockstep run publishes 1000+ states
    # a second, and each delivery to one more reader costs the graph CPU. Twice the bridge's sample rate
    # (foxglove_bridge_node.sample_rate_hz: 50), so that every sample period holds a new one; in realtime,
    # every tick
    viewer_feed_rate_hz: 100.0
/**/trajectory_node:
  ros__parameters:
    # The time law x_d(t) is our assumption (the paper gives none; docs/trajectory.md): trapezoidal
    # velocity from start_x_m to end_x_m in 12 s with 0.25 s ramps, then hover there.
    time_law: trapezoid
    motion_start_s: 0.0
    motion_duration_s: 12.0
    ramp_time_s: 0.25
    planned_path_points: 200
/**/sim_node:
  ros__parameters:
    # Section 4.1: start at (0, 0), drone and pendulum angles 0, at rest
    initial_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    lockstep_timeout_s: 1.0
    visualization_every_ticks: 10
    # the running status on /diagnostics (tick, rejected and missed counts, realtime lateness) every N ticks
    diagnostics_every_ticks: 100
    # the flown path is a trail of the last N visualised points (10 s at the default rate): a whole-run path
    # republished every visualisation tick would cost O(run length) per tick and grow the bag quadratically
    flown_path_points: 100
    # realtime tick: 'timer' (rclpy timer: a late tick delays the schedule, so Python controllers that answer
    # slower than 100 Hz on a loaded machine slow the plant down with them) or 'deadline' (a thread holding
    # absolute deadlines: the plant keeps the wall clock, and controllers that fall behind it fly stale
    # commands). Both count late ticks, worst lateness and drift behind the wall clock.
    realtime_clock: timer
    # realtime, deadline clock: a tick up to 2 periods late runs the missed ticks back to back (the plant keeps
    # the wall clock); later (the process was descheduled) the schedule slips, since the controllers could not
    # answer the burst
    realtime_max_catchup_ticks: 2
    # realtime, deadline clock: 1-99 asks for SCHED_FIFO at that priority for the tick thread (needs
    # CAP_SYS_NICE, e.g. `setcap cap_sys_nice+ep` on the Python binary, or `ulimit -r` >= the priority);
    # refused, the run goes on under the normal scheduler and says so in one log line
    realtime_fifo_priority: 0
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
    plant_overrides:
      # Model mismatch (docs/physics.md, section 9): the simulated plant's vehicle is vehicle.* with these
      # factors applied; the controllers keep the nominal vehicle.*. All 1 / 0 = the paper's perfect model.
      quad_mass_scale: 1.0
      mass1_scale: 1.0
      mass2_scale: 1.0
      link1_length_scale: 1.0
      link2_length_scale: 1.0
      inertia_scale: 1.0
      thrust_coefficient_scale: 1.0  # rotor thrust per Omega^2; allocation keeps the nominal b
      extra_motor_time_constant_s: 0.0
/**/pd_attitude_node:
  ros__parameters:
    # Eq. 12 read at acceleration level (torque = I (KP e + KD de/dt)); 'literal' (torque = KP e + KD de/dt)
    # is unstable with these gains at dt = 0.01 s (KD dt / Iyy = 78; docs/control.md)
    law: acceleration
    # Section 4.1: KP = 130, KD = 39 on all four loops [z, roll, pitch, yaw]
    kp: [130.0, 130.0, 130.0, 130.0]
    kd: [39.0, 39.0, 39.0, 39.0]
    # guard of the tilt compensation 1/(cos(roll) cos(pitch)) (60 deg); never reached in the paper scenario
    min_tilt_cosine: 0.5
    # the derivative of Eq. 12: 'error_difference' (consecutive errors / tick, the paper's) or 'measured_rate'
    # (from the measured z rate and body rates, as a flight controller's gyro does; config/noisy_sensors.yaml):
    # differencing 0.5 deg of attitude noise puts 49 rad/s^2 of noise on the torque, a gyro's 0.05 rad/s 2 rad/s^2
    derivative_source: error_difference
    # low-pass time constant of that derivative's difference quotient (0 = none, the paper's)
    derivative_filter_time_constant_s: 0.0
    # the outer loop counts as silent after this many ticks without a setpoint: level, hold altitude
    setpoint_timeout_ticks: 5
/**/pd_position_node:
  ros__parameters:
    # Section 4.1: KP1 = 0.25, KD1 = 1.6 (Eq. 24)
    kp1: 0.25
    kd1: 1.6
    # guards of Eq. 23 (the paper has none): |roll_d|, |pitch_d| <= 30 deg, thrust estimate U1 >= 1 N
    max_tilt_rad: 0.5235987755982988
    min_thrust_n: 1.0
    # measured velocity (default) or consecutive positions / tick (Section 3.2's "numerical integration",
    # read as differentiation; docs/control.md)
    velocity_source: measurement
    # mass in Eq. 23's arcsin: 'total' M = m + m1 + m2 (the thrust moves the whole system; docs/control.md)
    # or 'quadrotor' m (the paper's literal Eq. 23)
    thrust_mass: total
/**/mpc_node:
  ros__parameters:
    # Eq. 19
    state_weights: [50.0, 50.0, 100.0, 100.0, 1.0, 1.0, 10.0, 10.0]
    # Eq. 20 prints R = diag(1, 1e4, 1e4); with it the MPC barely pitches (x lags ~2 m), so the default is
    # diag(1, 1e2, 1e2); config/paper_literal.yaml restores the printed value (docs/control.md)
    input_weights: [1.0, 100.0, 100.0]
    # P_m of Eq. 13: q (= Q) or dare (infinite-horizon LQR cost-to-go)
    terminal_weight: q
    # Eqs. 16-17: +-10 deg (Eq. 16's upper bound "1" read as 10, and the bounds as degrees, since the paper
    # gives no unit and +-10 rad would be meaningless; docs/control.md)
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
    # y hold through the roll setpoint (the planar MPC has no y; without it y drifts once rotor saturation
    # yaws the vehicle): roll_d = -asin(M (-kp y - kd y') / U1)
    lateral:
      kp: 4.0
      kd: 4.0
      max_roll_rad: 0.17453292519943295
    kalman:
      # the paper gives no Q, R. Measure the whole planar state (positions, angles and their rates), where
      # Eq. 8 measures positions and angles only (config/kalman_eq8.yaml flies that filter); R models a
      # 1 mm / 1 mrad sensor (the paper's sensors are exact); Q per 0.1 s MPC step covers the unmodelled
      # inner-loop lag and is set large against R, so with exact sensors the estimate is the measurement
      # and the Kalman run equals the true-state run (0.2271 vs 0.2271 rad); measuring only
      # [x, z, theta1, theta2] swings 0.240 (docs/results.md). config/noisy_sensors.yaml
      # is the noisy case.
      measured_indices: [0, 2, 6, 7, 8, 10, 14, 15]
      measurement_noise_std: [0.001, 0.001, 0.001, 0.001, 0.001, 0.001, 0.001, 0.001]
      process_noise_std: [0.01, 0.01, 0.01, 0.01, 0.1, 0.1, 0.2, 0.2]
      initial_std: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
      # once per MPC step on the MPC's model ('mpc_step'), or on every measurement ('tick'); the time update
      # driven by the commanded [dU1, roll, pitch] ('command') or by the measured attitude
      # ('measured_attitude'); input_noise_std enters Q through B_d (config/noisy_sensors.yaml uses all three)
      rate: mpc_step
      model_input: command
      input_noise_std: [0.0, 0.0, 0.0]
    osqp:
      # 'auto' takes the QP of the states eliminated at N = 10 (30 variables instead of 118). With
      # try_unconstrained_first a solve whose unconstrained optimum is within the bounds takes it, exactly,
      # without OSQP (307 of the paper run's 320 solves), and OSQP solves the others to eps 1e-8: the closed loop
      # flies within 5e-5 of the exact optimum's (docs/control.md, docs/qp_layouts.md)
      eps_abs: 1.0e-8
      eps_rel: 1.0e-8
      max_iter: 4000
      check_termination: 10
      polishing: false
      warm_starting: true
      formulation: auto
      try_unconstrained_first: true
/**/swingfree_node:
  ros__parameters:
    # The swing-free outer loop (controllers/swing_free.py, docs/controllers.md): its own time law for m2 (the
    # flat output) along the shared path, smooth bang-bang acceleration (+A, then -A) with smoothstep
    # transitions; 13.6 s with 1.2 s transitions settles within 0.05 m of the apex by 12.8 s (target: 13 s).
    # Shorter transitions lower the peak acceleration but raise the reference's higher derivatives: at
    # 0.6 s the feed-forward pitch saturates the thrust and the run leaves the path
    motion_start_s: 0.0
    motion_duration_s: 13.6
    jerk_time_s: 1.2
    # error-state MPC on the hover model around the planned reference (DARE terminal weight); x weighs 500 (not
    # MPC-PD's 50) so that gusts move the hover at the apex by cm, not 5 cm (the nominal run does not change);
    # the pitch correction costs 200 (not 100) so that its steps at the solves never clip a rotor
    state_weights: [500.0, 50.0, 100.0, 100.0, 1.0, 1.0, 10.0, 10.0]
    input_weights: [1.0, 100.0, 200.0]
    correction_bounds_rad: [-0.1, 0.1]
    max_tilt_rad: 0.5
    min_thrust_n: 0.0
    # offset-free tracking: a_I = -k_I * integral of (p - p_plan) dt on [x, z], added to the feed-forward
    # acceleration, |a_I| <= the limit (docs/controllers.md); without it a steady wind leaves an x offset
    integral_gains_1_s3: [1.0, 1.0]
    integral_limit_m_s2: 1.0
    # 'perfect': planar state from the measurement; 'kalman': the filter below (as in mpc_node)
    estimator: perfect
    kalman:
      measured_indices: [0, 2, 6, 7]
      measurement_noise_std: [0.001, 0.001, 0.001, 0.001]
      process_noise_std: [0.001, 0.001, 0.001, 0.001, 0.02, 0.02, 0.05, 0.05]
      initial_std: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
      rate: mpc_step
      model_input: command
      input_noise_std: [0.0, 0.0, 0.0]
    lateral:
      kp: 4.0
      kd: 4.0
      max_roll_rad: 0.17453292519943295
    osqp:
      eps_abs: 1.0e-8
      eps_rel: 1.0e-8
      max_iter: 4000
      check_termination: 10
      polishing: false
      warm_starting: true
      formulation: auto
      try_unconstrained_first: true
/**/recorder_node:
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
/**/foxglove_bridge_node:
  ros__parameters:
    # live view (quadpend run --foxglove): the WebSocket server's address; the Foxglove protocol has no
    # authentication, so anything but loopback shows the run to whoever reaches the port
    host: 127.0.0.1
    # TCP port; 0 = any free port (the URL is logged and written to ready_file)
    port: 8765
    # 3-D scene every N state ticks (5 = 20 Hz at tick_s 0.01)
    scene_every_ticks: 5
    # the planned path and the trails (hundreds of points) go with every Nth scene (4 = 5 Hz); the viewer
    # keeps them in between, so only the bodies move at the scene rate
    paths_every_scenes: 4
    # /quadpend/plot sample every N state ticks (5 = 20 Hz, the scene's ticks: one decode serves both); the
    # forwarded /state, which the layout plots, carries every sampled tick
    plot_every_ticks: 5
    # the newest state and attitude setpoint are taken this often (wall clock, Hz) instead of every message: a
    # lockstep run publishes over 1000 states a second, and each one delivered to the bridge costs CPU the
    # graph needs (docs/performance.md, "Live view cost"); 0 = every message
    sample_rate_hz: 50.0
    # queued messages are handed to the server together once per period of wall time (s): one wake-up of its
    # sender per batch instead of per message, which was most of the bridge's CPU (docs/performance.md);
    # sampling, every whole number of sample periods that fits (0.05 s at 50 Hz: every 2nd, 40 ms)
    send_period_s: 0.05
    # longest trail (flown path of the quadrotor and of m2) kept per body
    trail_max_points: 4000
    # thrust arrow length per newton of U1 (hover, about 16 N, draws 0.8 m)
    thrust_arrow_m_per_n: 0.05
    # edge of the square drawn for the quadrotor body (m)
    body_size_m: 0.5
    # file written with the server's URL once it serves; "" = none
    ready_file: ""
