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


def _imported_modules(path) -> set[str]:
    """Every absolute module an import statement of ``path`` names, function-local imports included."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_only_nodes_and_ros_plumbing_build_and_spin_nodes():
    """node_support builds and spins rclpy nodes: what uses it is a node (or its plumbing), never a pure module,
    even when it imports rclpy only through it (graph_container)."""
    offenders = []
    for package in ("quadpend_sim", "quadpend_control"):
        root = REPO_ROOT / "src" / package / package
        for path in sorted(root.rglob("*.py")):
            relative = path.relative_to(root).as_posix()
            if not relative.startswith(ROS_MODULES) and "quadpend_sim.ros.node_support" in _imported_modules(path):
                offenders.append(f"{package}/{relative}")
    assert not offenders, f"modules running nodes outside nodes/ and ros/: {offenders}"
    assert (REPO_ROOT / "src/quadpend_control/quadpend_control/nodes/graph_container.py").exists()


def test_ruff_finds_nothing_in_the_code_and_the_tests():
    """`make lint` (pyproject.toml's ruff settings, the one configuration) stays clean."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "src", "tests", "benchmarks",
                           "examples"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
