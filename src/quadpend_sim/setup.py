import os
import sys
from glob import glob

from setuptools import find_packages, setup

package_name = "quadpend_sim"


def compiled_extensions() -> list:
    """The plant's kernels compiled ahead of time (quadpend_sim.physics.aot). Without numba.pycc or a working
    C compiler the package builds without them, and the kernels run under numba's JIT
    (quadpend_sim.physics.kernels); any other error stops the build."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    try:
        from quadpend_sim.physics.aot import plant_kernels_extension

        return [plant_kernels_extension()]
    except ModuleNotFoundError as error:
        if error.name not in ("numba", "numba.pycc"):
            raise
        reason = f"no {error.name}"
    except RuntimeError:  # numba's toolchain check (its message spans lines and suggests conda)
        reason = "no working C compiler"
    finally:
        sys.path.pop(0)
    print(f"quadpend_sim: the plant kernels are not compiled ahead of time ({reason})", file=sys.stderr)
    return []


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        # config/ lives at the repository root, shared by every package; install it with this one
        ("share/" + package_name + "/config", sorted(glob("../../config/*.yaml") + glob("../../config/*.xml"))),
    ],
    ext_modules=compiled_extensions(),
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="quadpend developers",
    maintainer_email="quadpend@example.org",
    description="Quadrotor + double pendulum simulator, trajectory and recording nodes",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim_node = quadpend_sim.executables:sim_node",
            "trajectory_node = quadpend_sim.executables:trajectory_node",
            "recorder_node = quadpend_sim.executables:recorder_node",
            "foxglove_bridge_node = quadpend_sim.executables:foxglove_bridge_node",
        ],
    },
)
