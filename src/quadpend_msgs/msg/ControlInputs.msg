# Thrust and torques U1-U4 (paper Eq. 3) commanded by pd_attitude_node, before the simulator's saturation.

std_msgs/Header header
uint64 tick                     # tick these inputs are for; the lockstep simulator waits for it

float64 thrust_n                # U1 (N)
float64 roll_torque_n_m         # U2 (N m)
float64 pitch_torque_n_m        # U3 (N m)
float64 yaw_torque_n_m          # U4 (N m)
float64[4] rotor_speeds_sq      # Omega_i^2 that realise U1-U4 after per-rotor clipping (rad^2/s^2)
