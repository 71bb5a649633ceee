"""ament_python build of v2g_ros (colcon build, or pip install for the pure-Python parts).

Executables go to <prefix>/lib/v2g_ros/ (setup.cfg), where `ros2 run v2g_ros <name>` looks.
"""

import re
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE_NAME = "v2g_ros"
NODE_NAMES = ("dso_grid", "eva_agent", "pos_allocator", "ev_battery", "trainer", "recorder", "player", "ocpp_gateway",
              "ocpp_station_sim")


def read_version() -> str:
    """The version lives once, in v2g_ros/__init__.py (package.xml must match it)."""
    init_text = (Path(__file__).parent / PACKAGE_NAME / "__init__.py").read_text()
    return re.search(r'^__version__ = "([^"]+)"', init_text, re.MULTILINE).group(1)


setup(
    name=PACKAGE_NAME,
    version=read_version(),
    packages=find_packages(include=[PACKAGE_NAME, f"{PACKAGE_NAME}.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE_NAME}"]),
        (f"share/{PACKAGE_NAME}", ["package.xml"]),
        (f"share/{PACKAGE_NAME}/config", sorted(glob("config/*.yaml"))),
        (f"share/{PACKAGE_NAME}/launch", sorted(glob("launch/*.launch.py"))),
        # the shipped policies, which eva_agent loads by default on an install without the sources
        (f"share/{PACKAGE_NAME}/checkpoints", sorted(glob("checkpoints/*.pt") + glob("checkpoints/*.json"))),
    ],
    # The ROS dependencies (rclpy, ament_index_python, v2g_interfaces) come from the ROS prefix and
    # are declared in package.xml only; these are the Python distributions of its python3-* keys.
    install_requires=[
        "setuptools",
        "numpy",
        "scipy",
        "pandas",
        "PyYAML",
        "matplotlib",
        "tqdm",
        "rich",
        "torch",
        "demandlib",
        "pvlib",
        "windpowerlib",
        "cvxpy",
        "clarabel",
        "highspy",
        "pettingzoo",
        "gymnasium",
        "rosbags",
        "mcap",
        "mcap-ros2-support",
        "rainflow",
        "cryptography",
        "ocpp",
        "websockets",
    ],
    extras_require={"test": ["pytest", "hypothesis", "trustme"]},
    maintainer="v2g_ros developers",
    maintainer_email="v2g_ros@example.org",
    description="MHVCS hierarchical V2G coordination (MACPO agents, PoS allocation) on ROS 2",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"v2g = {PACKAGE_NAME}.cli:main"]
        + [f"{name} = {PACKAGE_NAME}.nodes.{name}:main" for name in NODE_NAMES],
    },
)
