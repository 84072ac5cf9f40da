"""The paper experiment as a ROS 2 launch file (for full ROS 2 installs; `quadpend run` is the equivalent
that works on the PyPI wheel underlay, where `launch` is not installable).

    ros2 launch quadpend_control paper.launch.py outer:=pd
    ros2 launch quadpend_control paper.launch.py outer:=mpc mode:=realtime overlay:=/path/to/paper_literal.yaml
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from quadpend_control.controllers import registry


def _nodes(context):
    outer = registry.get(LaunchConfiguration("outer").perform(context))  # any registered outer loop
    mode = LaunchConfiguration("mode").perform(context)
    params_file = LaunchConfiguration("params_file").perform(context)
    overlay = LaunchConfiguration("overlay").perform(context)
    files = [params_file] + ([overlay] if overlay else [])
    lockstep = mode == "lockstep"
    common = [*files, {"clock_mode": mode}]
    downstream = [*common, {"use_sim_time": lockstep}]
    return [
        Node(package="quadpend_sim", executable="trajectory_node", name="trajectory_node",
             parameters=downstream, output="screen"),
        Node(package=outer.package, executable=outer.executable, name=outer.section, arguments=outer.node_argv,
             parameters=downstream, output="screen"),
        Node(package="quadpend_control", executable="pd_attitude_node", name="pd_attitude_node",
             parameters=downstream, output="screen"),
        Node(package="quadpend_sim", executable="sim_node", name="sim_node", parameters=common, output="screen"),
    ]


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("quadpend_sim"), "config", "paper.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("outer", default_value="mpc",
                              description="outer loop: mpc (MPC + Kalman, paper Sec. 3.1), pd (PD-PD, Sec. 3.2), "
                                          "swingfree (docs/controllers.md) or a plug-in's name"),
        DeclareLaunchArgument("mode", default_value="lockstep", choices=["lockstep", "realtime"],
                              description="clock: lockstep (sim publishes /clock, repeatable) or realtime (100 Hz wall)"),
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="base parameter file (config/paper.yaml)"),
        DeclareLaunchArgument("overlay", default_value="",
                              description="optional overlay parameter file, e.g. config/paper_literal.yaml"),
        OpaqueFunction(function=_nodes),
    ])
