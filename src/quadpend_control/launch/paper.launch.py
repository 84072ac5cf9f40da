"""The paper experiment as a ROS 2 launch file, for full ROS 2 installs (``launch``/``launch_ros`` are not on
PyPI; ``quadpend run`` is the equivalent on the wheel underlay).

    ros2 launch quadpend_control paper.launch.py outer:=pd
    ros2 launch quadpend_control paper.launch.py outer:=mpc mode:=realtime record:=/tmp/bag \
        overlay:=/path/to/paper_literal.yaml
    ros2 launch quadpend_control paper.launch.py composed:=true    # every node in one process
    ros2 launch quadpend_control paper.launch.py composed:=control # sim_node + pd_attitude_node in one process
    ros2 launch quadpend_control paper.launch.py foxglove:=true    # + the live view on ws://127.0.0.1:8765

Both start the processes of one :class:`quadpend_control.runner.graph.RunPlan`: the same executables with the
same resolved parameter file, start gate and recorder (with ``composed:=true``, the one ``graph_container``
process of ``quadpend run --composed``; with ``foxglove:=true``, the foxglove_bridge_node of ``quadpend run
--foxglove``, which sim_node waits for, so a port it cannot bind stops the launch before tick 0). The launch
ends when sim_node ends the run; its exit status is 0 only when sim_node completed the run and no other node
died first.
"""

import atexit
import shutil

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from quadpend_control.runner.graph import VIEWER_GATED_TOPICS, outer_loops, plan_run, viewer_process
from quadpend_sim.settings import config


class RunFailedError(RuntimeError):
    """Raised inside launch so that ``ros2 launch`` exits non-zero (launch reports it in one line)."""


def _arguments(context) -> dict:
    return {
        name: LaunchConfiguration(name).perform(context)
        for name in ("outer", "mode", "record", "overlay", "composed", "foxglove", "foxglove_host", "foxglove_port")
    }


def plan_from_arguments(outer: str, mode: str, record: str, overlay: str, composed: str, foxglove: str = "false",
                        foxglove_host: str = "", foxglove_port: str = ""):
    """The run plan of the launch arguments ('' = not given), as ``quadpend run`` builds it, and its processes in
    start order (the live view first, when asked for)."""
    layers = config.load_config([overlay] if overlay else [])
    viewer = foxglove == "true"
    plan = plan_run(outer, layers, mode or None, record or None,
                    composed={"true": "all", "control": "control"}.get(composed, ""),
                    extra_subscribers=VIEWER_GATED_TOPICS if viewer else ())
    if not viewer:
        return plan, list(plan.processes)
    with plan.removed_if_it_fails():  # a bad foxglove_port or bridge section is refused here
        return plan, [viewer_process(layers, plan, foxglove_host or None, foxglove_port or None), *plan.processes]


def exit_handler(name: str, run_process: str, ending: dict):
    """What the launch does when process ``name`` exits: ``run_process`` (the one holding sim_node) with 0
    ends it (the run is complete); that process with another status, or any other process first, ends it
    with a non-zero exit status. ``ending`` is shared by the handlers of one launch: once it ends, the other
    processes' exits are expected."""

    def on_exit(event, context):
        if ending["now"] or context.is_shutdown:  # stopping (after the run, a failure, or Ctrl-C)
            return None
        ending["now"] = True
        code = event.returncode
        if name == run_process and code == 0:
            return [EmitEvent(event=Shutdown(reason="run complete"))]
        what = (
            f"{name} ended with status {code}" if name == run_process else f"{name} died (exit status {code})"
        )
        raise RunFailedError(f"{what}; run stopped")

    return on_exit


def _nodes(context):
    plan, processes = plan_from_arguments(**_arguments(context))
    ending = {"now": False}
    actions = []
    for process in processes:
        node = Node(
            package=process.node.package,
            executable=process.node.executable,
            name=process.name,
            arguments=list(process.arguments),
            ros_arguments=list(process.ros_arguments),
            output="screen",
        )
        handler = OnProcessExit(target_action=node,
                                on_exit=exit_handler(process.name, plan.sim_process.name, ending))
        actions += [node, RegisterEventHandler(handler)]
    # the plan's files (params.yaml, run_info.yaml, composed.json) are read when the processes start, which a
    # Ctrl-C in the first seconds can still be doing when launch shuts down: the directory goes when the launch
    # process exits, after launch has waited for every process it started, so that a launch that ends, however
    # it ends, leaves no directory behind and no node finds its files gone
    atexit.register(shutil.rmtree, plan.run_dir, True)
    return actions


def generate_launch_description():
    loops = outer_loops()
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "outer",
                default_value="mpc",
                choices=list(loops),
                description="outer loop: "
                + "; ".join(
                    f"{name} = {loop.node.name} ({loop.node.description})"
                    for name, loop in loops.items()
                ),
            ),
            DeclareLaunchArgument(
                "mode",
                default_value="",
                description="clock: lockstep (sim publishes /clock, repeatable) or realtime (100 Hz "
                "wall clock); default: clock_mode of the configuration (lockstep)",
            ),
            DeclareLaunchArgument(
                "record",
                default_value="",
                description="record every topic to this new rosbag2/MCAP bag directory",
            ),
            DeclareLaunchArgument(
                "overlay",
                default_value="",
                description="overlay parameter file on config/paper.yaml, e.g. config/paper_literal.yaml",
            ),
            DeclareLaunchArgument(
                "composed",
                default_value="false",
                choices=["true", "false", "control"],
                description="true: every node in one graph_container process (as quadpend run --composed), "
                "bit-identical to the separate processes; control: only sim_node and pd_attitude_node in it "
                "(quadpend run --composed control)",
            ),
            DeclareLaunchArgument(
                "foxglove",
                default_value="false",
                choices=["true", "false"],
                description="true: add the live view (foxglove_bridge_node, as quadpend run --foxglove); the "
                "Foxglove protocol has no authentication",
            ),
            DeclareLaunchArgument("foxglove_host", default_value="",
                                  description="address the live view binds to ('' = foxglove_bridge_node.host of "
                                  "the config, 127.0.0.1; anyone who reaches it sees the run)"),
            DeclareLaunchArgument("foxglove_port", default_value="",
                                  description="port of the live view ('' = foxglove_bridge_node.port of the config, "
                                  "8765; 0 = any free one)"),
            OpaqueFunction(function=_nodes),
        ]
    )
