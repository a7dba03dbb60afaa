"""ament_python package of the seqrank-ur5 nodes (built by colcon from setup.sh)."""
import importlib.util
import os

from setuptools import find_packages, setup

# The node registry is pure data: load the file itself, not the package (not installed yet).
_spec = importlib.util.spec_from_file_location(
    "seqrank_ros_registry", os.path.join(os.path.dirname(os.path.abspath(__file__)), "seqrank_ros", "registry.py"))
registry = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(registry)

package_name = "seqrank_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    # The console's static page (index.html, app.js, style.css) ships inside the package.
    package_data={package_name: ["console/web/*"]},
    include_package_data=True,
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", ["config/defaults.yaml", "config/fastdds_this_host_only.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="seqrank-ur5 maintainers",
    maintainer_email="maintainers@seqrank-ur5.org",
    description="Thin ROS 2 nodes over seqrank_core and sim.",
    license="Apache-2.0",
    entry_points={
        # Every node executable comes from the one registry (seqrank_ros/registry.py), which the
        # launcher reads too; `seqrank up` starts them as `python -m <module>` (no ros2cli needed).
        "console_scripts": registry.console_scripts(),
    },
)
