# What an outer loop (mpc_node or pd_position_node) asks of the inner PD attitude loop.

std_msgs/Header header
uint64 tick                     # tick this setpoint is for (lockstep synchronisation)

float64 thrust_n                # collective thrust U1 (N); used when has_z_reference is false
float64 roll_rad                # phi reference (rad)
float64 pitch_rad               # theta reference (rad)
float64 yaw_rad                 # psi reference (rad)

bool has_z_reference            # true: the inner z loop computes U1 from the z reference below
float64 z_ref_m                 # altitude reference (m)
float64 z_rate_ref_m_s          # altitude rate reference (m/s)
float64 z_accel_ref_m_s2        # altitude acceleration feed-forward (m/s^2)
