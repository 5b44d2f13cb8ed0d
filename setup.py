"""ament_python package definition for pneumatic_control.

`ros2 run pneumatic_control <exe>` looks for ``<prefix>/lib/pneumatic_control/<exe>``. The node
executables are small POSIX-sh launchers installed there as ``data_files`` (see ``scripts/``): each
runs ``<prefix>/bin/python3`` when the package was pip-installed into a venv (pip does not rewrite
shebangs of data files) and ``python3`` from PATH after a colcon build on a ROS install.
"""
from __future__ import annotations

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "pneumatic_control"
NODE_EXECUTABLES = ["plant_node", "eso_node", "controller_node", "reference_node", "graph_node",
                    "ros2_control_bridge"]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench", "scripts"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
        (f"share/{PACKAGE}/config/devices", sorted(glob("config/devices/*.yaml"))),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
        (f"lib/{PACKAGE}", [f"scripts/{exe}" for exe in NODE_EXECUTABLES]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="pneumatic_control maintainers",
    maintainer_email="maintainers@pneumatic-control.invalid",
    description="ESO + backstepping sliding-mode position control of a pneumatic cylinder (ROS 2 Jazzy)",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "pneumatic = pneumatic_control.cli:main",
        ],
    },
)
