from glob import glob

from setuptools import find_packages, setup

package_name = "quadpend_control"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", sorted(glob("launch/*.launch.py"))),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="quadpend developers",
    maintainer_email="quadpend@example.org",
    description="PD, PD-PD and MPC + Kalman controllers, headless runner and the quadpend CLI",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "pd_attitude_node = quadpend_control.executables:pd_attitude_node",
            "mpc_node = quadpend_control.executables:mpc_node",
            "pd_position_node = quadpend_control.executables:pd_position_node",
            "outer_loop_node = quadpend_control.executables:outer_loop_node",
            "graph_container = quadpend_control.executables:graph_container",
            "quadpend = quadpend_control.cli:main",
        ],
        # the outer-loop registry (controllers/registry.py); a user's package adds its own loops here
        "quadpend.outer_loops": [
            "mpc = quadpend_control.controllers.registry:mpc_spec",
            "pd = quadpend_control.controllers.registry:pd_spec",
            "swingfree = quadpend_control.controllers.registry:swingfree_spec",
        ],
    },
)
