"""The console scripts of the node executables (``ros2 run quadpend_control mpc_node``): each ends quietly on a
Ctrl-C that comes while its modules import (:mod:`quadpend_sim.executables`)."""

from __future__ import annotations

from quadpend_sim.executables import entry

pd_attitude_node = entry("quadpend_control.nodes.pd_attitude_node")
mpc_node = entry("quadpend_control.nodes.mpc_node")
pd_position_node = entry("quadpend_control.nodes.pd_position_node")
outer_loop_node = entry("quadpend_control.nodes.outer_loop_node")
graph_container = entry("quadpend_control.nodes.graph_container")
