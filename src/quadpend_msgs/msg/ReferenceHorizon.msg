# The MPC preview: points at t_k + i * dt_s for i = 0..N (N + 1 points).

std_msgs/Header header
uint64 tick
float64 dt_s                    # spacing of the points (s)
TrajectoryPoint[] points
