"""The v2g_ros graph for `ros2 launch` on a full ROS install: the processes of
v2g_ros.graph.launch.graph_nodes (written by `python -m v2g_ros.graph.launch`; test/graph checks
that it matches the plan). Every node builds the day from the launch arguments config and seed."""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

N_EVA = 4  # the EVAs of config/scenario_default.yaml


def generate_launch_description():
    common = {"config": ParameterValue(LaunchConfiguration("config"), value_type=str),
              "seed": ParameterValue(LaunchConfiguration("seed"), value_type=int),
              "keys": ParameterValue(LaunchConfiguration("keys"), value_type=str)}
    nodes = [
        Node(package="v2g_ros", executable="dso_grid",
             parameters=[common]),
    ]
    for eva_id in range(N_EVA):
        nodes += [
            Node(package="v2g_ros", executable="ev_battery",
                 parameters=[common, {"eva_id": eva_id, "batched": False}]),
            Node(package="v2g_ros", executable="pos_allocator",
                 parameters=[common, {"eva_id": eva_id, "batched": False}]),
            Node(package="v2g_ros", executable="eva_agent",
                 parameters=[common, {"eva_id": eva_id, "policy": "checkpoint"}]),
        ]
    return LaunchDescription([
        DeclareLaunchArgument("config", default_value="", description="scenario YAML (empty: the default)"),
        DeclareLaunchArgument("seed", default_value="-1", description="day seed (-1: the config seed)"),
        DeclareLaunchArgument("keys", description="the run's key set: v2g keys init DIR (docs/security.md)"),
        *nodes,
    ])
