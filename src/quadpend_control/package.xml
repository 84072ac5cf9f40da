<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>quadpend_control</name>
  <version>0.1.0</version>
  <description>Controllers for the quadrotor + double pendulum: PD attitude loop (paper Eq. 12), PD-PD position loop (Eqs. 23-24), MPC with Kalman state estimate on OSQP; their nodes, the headless runner and the quadpend command line.</description>
  <maintainer email="quadpend@example.org">quadpend developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>quadpend_msgs</exec_depend>
  <exec_depend>quadpend_sim</exec_depend>
  <!-- launch/paper.launch.py (ros2 launch); not on PyPI: `quadpend run` starts the same processes without them -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-pydantic</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- from PyPI (ros2_ws/requirements.txt); rosdep has no keys for them: osqp (MPC), filterpy (Kalman filter),
       pyarrow, rich, ray, optuna (experiments) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
