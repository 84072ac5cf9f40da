# One sample of the planned trajectory.

float64 time_s                      # trajectory time (s)
geometry_msgs/Point position        # (m)
geometry_msgs/Vector3 velocity      # (m/s)
geometry_msgs/Vector3 acceleration  # (m/s^2)
