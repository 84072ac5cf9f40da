"""graph_container: every node of a run in one process (``quadpend run --composed``).

What rclcpp's component containers give C++ users. The nodes, their parameters and topics are those of the
separate-process graph: each node is built with the arguments and the ROS arguments its own process would get,
from the ``composed.json`` that :func:`quadpend_control.runner.graph.plan_run` writes, so both runs agree bit
for bit; the ticks just stop crossing process boundaries and the scheduler. The nodes run under
:func:`quadpend_sim.ros.node_support.run_nodes`, the machinery of every node's own ``main()``. An entry with
``"control_path": true`` (sim_node and pd_attitude_node of a realtime run) spins on a second executor, which
those nodes share on a thread of their own. The container's own ``--ros-args`` (``ros2 launch`` under a pushed
namespace, ``-r __ns:=/uav1``) apply to every node.
"""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path


def component_factory(component: str, arguments: list[str], ros_arguments: list[str]):
    """A factory of the node ``module:Class``, built with ``arguments`` and its own (node-local) ``--ros-args``."""
    module_name, _, class_name = component.partition(":")

    def build():
        node_class = getattr(importlib.import_module(module_name), class_name)
        return node_class(*arguments, cli_args=["--ros-args", *ros_arguments] if ros_arguments else None)

    return build


def shared_ros_arguments(argv: list[str]) -> list[str]:
    """The container's own ``--ros-args``, which apply to every node it holds (a namespace that ros2 launch
    pushes, a remap, a params file), without a node-name remap: ``ros2 launch`` and ``ros2 run -r __node:=``
    name the process with it, and it would give every node that one name."""
    shared, in_ros_args, index = [], False, 0
    while index < len(argv):
        arg = argv[index]
        if arg == "--ros-args":
            in_ros_args = True
        elif arg == "--":
            in_ros_args = False
        elif in_ros_args and arg in ("-r", "--remap") and index + 1 < len(argv):
            rule = argv[index + 1]
            if rule.partition(":=")[0].rpartition(":")[2] != "__node":
                shared += [arg, rule]
            index += 1
        elif in_ros_args:
            shared.append(arg)
        index += 1
    return ["--ros-args", *shared] if shared else []


def main(argv: list[str] | None = None) -> int:
    from quadpend_sim.ros.node_support import run_nodes

    argv = sys.argv[1:] if argv is None else argv
    shared = shared_ros_arguments(argv)
    argv = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    if len(argv) != 1:
        print("graph_container: usage: graph_container COMPOSED_JSON", file=sys.stderr)
        return 2
    path = Path(argv[0])
    try:
        entries = json.loads(path.read_text())
        factories = [(entry["name"], component_factory(entry["component"], list(entry.get("arguments", ())),
                                                       list(entry["ros_arguments"])))
                     for entry in entries]
        control_path = [entry["name"] for entry in entries if entry.get("control_path", False)]
    except (OSError, ValueError, KeyError, TypeError) as error:
        print(f"graph_container: cannot read {path}: {error}", file=sys.stderr)
        return 2
    # a node stopped before the end says where
    return run_nodes(factories, args=[sys.argv[0], *shared], control_path=control_path)


if __name__ == "__main__":
    sys.exit(main())
