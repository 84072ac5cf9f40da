# Full state of the quadrotor + double pendulum at one simulation tick (world frame: x forward, z up).
# Published by sim_node as the true state ("state") and, with sensor noise added, as "measurement".
# Pendulum angles follow the paper's Eq. 1: measured from the downward vertical, positive toward +x.

std_msgs/Header header          # stamp = simulation time of this tick
uint64 tick                     # tick index k; stamp = k * tick_s

geometry_msgs/Point position    # quadrotor centre (m)
geometry_msgs/Vector3 velocity  # quadrotor velocity (m/s)
geometry_msgs/Vector3 attitude  # Z-Y-X Euler angles: x = roll phi, y = pitch theta, z = yaw psi (rad)
geometry_msgs/Vector3 body_rates  # body angular rates p, q, r (rad/s)

float64[2] pendulum_angles      # theta1, theta2 (rad)
float64[2] pendulum_rates       # d(theta1)/dt, d(theta2)/dt (rad/s)

geometry_msgs/Point mass1_position  # m1 (m), Eq. 1
geometry_msgs/Point mass2_position  # m2 (m), Eq. 1

geometry_msgs/Vector3 link1_force_on_quadrotor  # force link 1 exerts on the quadrotor (N); T1 of Eq. 2 as a vector
geometry_msgs/Vector3 link2_force_on_mass2      # force link 2 exerts on m2 (N); T2 of Eq. 2 as a vector
float64 tension1_n              # scalar tension of link 1, positive when taut (N)
float64 tension2_n              # scalar tension of link 2, positive when taut (N)

float64[4] applied_inputs       # U1 thrust (N), U2 roll, U3 pitch, U4 yaw torque (N m), after saturation
float64[4] rotor_speeds_sq      # applied rotor speeds squared Omega_i^2 (rad^2/s^2), Eq. 3
bool thrust_saturated           # true when allocation clipped the command this tick
