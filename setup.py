"""Installs the three Python packages of the suite and its console scripts.

The ROS interface package (msg_schemas/, mapf_gpt_msgs) is a package of its own, because
rosidl code generation is not a setuptools job: scripts/setup.sh builds it with CMake into the
venv, and a colcon workspace builds both (docs/ROS.md, "Packages, executables and a colcon
workspace").
"""
from setuptools import find_packages, setup

setup(
    name="mapf_gpt_ros",
    version="0.1.0",
    description="MAPF-GPT-DDG as a ROS 2 fleet suite: simulator, policy nodes, training",
    python_requires=">=3.11",
    packages=[*find_packages(include=["mapf_gpt_core*", "mapf_gpt_ros*", "training*"]),
              "mapf_gpt_weights"],
    # The shipped weights stay in weights/ of the repository and install as a package, so
    # code finds them with importlib.resources instead of counting parent folders.
    package_dir={"mapf_gpt_weights": "weights"},
    package_data={"": ["*.xml", "*.json"], "mapf_gpt_weights": ["*.pt", "*.md"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/mapf_gpt_ros"]),
        ("share/mapf_gpt_ros", ["package.xml"]),
        ("share/mapf_gpt_ros/rviz", ["rviz/mapf_gpt_fleet.rviz"]),
    ],
    entry_points={
        # Each layer registers its own subcommand table; mapf_gpt_core.cli discovers them.
        "mapf_gpt.commands": [
            "core = mapf_gpt_core.commands:COMMANDS",
            "training = training.commands:COMMANDS",
            "ros = mapf_gpt_ros.commands:COMMANDS",
        ],
        # The command line, and the nodes under ROS's snake_case executable names
        # (`ros2 run mapf_gpt_ros simulator_node`; setup.cfg puts them in lib/mapf_gpt_ros).
        "console_scripts": [
            "mapf-gpt = mapf_gpt_core.cli:main",
            "simulator_node = mapf_gpt_ros.simulator_node:main",
            "policy_node = mapf_gpt_ros.policy_node:main",
            "recorder_node = mapf_gpt_ros.recorder_node:main",
            "marker_node = mapf_gpt_ros.marker_node:main",
            "world_node = mapf_gpt_ros.world_node:main",
        ]
    },
)
