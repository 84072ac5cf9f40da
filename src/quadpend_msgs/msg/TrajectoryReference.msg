# The reference for one tick, published by trajectory_node.

std_msgs/Header header
uint64 tick
TrajectoryPoint point
