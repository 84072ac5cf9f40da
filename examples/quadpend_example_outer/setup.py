from setuptools import find_packages, setup

package_name = "quadpend_example_outer"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="quadpend developers",
    maintainer_email="quadpend@example.org",
    description="Example plug-in outer loop for quadpend",
    license="Apache-2.0",
    # the one line that makes `quadpend headless|run --outer gentle` and the node find the loop
    entry_points={"quadpend.outer_loops": ["gentle = quadpend_example_outer.gentle:spec"]},
)
