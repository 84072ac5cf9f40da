# One MPC solve (published every solve by mpc_node).

std_msgs/Header header
uint64 tick

float64 solve_time_s            # wall time of the QP solve alone (s)
float64 step_time_s             # wall time of estimator update + QP + the solve's bookkeeping, up to this message (s)
string solver_status            # OSQP status text, e.g. "solved"; "solved in closed form (no bound active)" without OSQP
int32 solver_status_code        # OSQP status value; 1 (solved) also in closed form
uint32 iterations               # ADMM iterations; 0 in closed form, which is how the two solved kinds differ
float64 cost                    # optimal cost of Eq. 13 (deviation form)
bool used_fallback              # true when the shifted previous solution was applied
uint32 failures                 # solver failures so far in this run
float64 estimator_nis           # normalised innovation squared of the Kalman update (0 for the perfect estimator)

uint32 horizon_steps            # N
float64[8] estimated_state      # [x, z, theta1, theta2, dx, dz, dtheta1, dtheta2] used as x0
float64[] predicted_states      # (N + 1) x 8, row-major
float64[] planned_inputs        # N x 3, row-major: [U1 - U1_hover (N), phi_ref (rad), theta_ref (rad)]
