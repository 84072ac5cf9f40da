"""The tree is the architecture: only the ROS plumbing, the nodes and replay import rclpy or messages."""

from __future__ import annotations

import ast

from conftest import REPO_ROOT

ROS_MODULES = ("ros/", "nodes/", "bag/replay.py")
ROS_IMPORTS = ("rclpy", "quadpend_msgs", "rosgraph_msgs", "diagnostic_msgs", "geometry_msgs", "nav_msgs",
               "visualization_msgs", "std_msgs", "builtin_interfaces")


def _imports(path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_pure_modules_import_no_rclpy_and_no_messages():
    offenders = {}
    for package in ("quadpend_sim", "quadpend_control"):
        root = REPO_ROOT / "src" / package / package
        for path in sorted(root.rglob("*.py")):
            relative = path.relative_to(root).as_posix()
            if relative.startswith(ROS_MODULES):
                continue
            found = sorted(_imports(path) & set(ROS_IMPORTS))
            if found:
                offenders[f"{package}/{relative}"] = found
    assert not offenders, f"pure modules importing ROS: {offenders}"
