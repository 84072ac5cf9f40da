<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>quadpend_sim</name>
  <version>0.1.0</version>
  <description>Quadrotor + double pendulum plant (coupled Lagrangian model, RK4/Euler), the 100 Hz simulator node with realtime and lockstep clocks, the parabola trajectory node, and MCAP recording, replay and analysis.</description>
  <maintainer email="quadpend@example.org">quadpend developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>quadpend_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-pydantic</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-threadpoolctl</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- from PyPI (ros2_ws/requirements.txt); rosdep has no keys for them: rosbags, mcap, mcap-ros2-support
       (bag writing and reading), foxglove-sdk (live view), plotly (report.html) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
