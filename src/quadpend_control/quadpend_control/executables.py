"""The console scripts of the node executables (``ros2 run quadpend_control mpc_node``): each ends quietly on a
Ctrl-C that comes while its modules import (:mod:`quadpend_sim.executables`)."""

from __future__ import annotations

from quadpend_sim.executables import run


def pd_attitude_node() -> int:
    return run("quadpend_control.nodes.pd_attitude_node")


def mpc_node() -> int:
    return run("quadpend_control.nodes.mpc_node")


def pd_position_node() -> int:
    return run("quadpend_control.nodes.pd_position_node")


def outer_loop_node() -> int:
    return run("quadpend_control.nodes.outer_loop_node")


def graph_container() -> int:
    return run("quadpend_control.nodes.graph_container")
