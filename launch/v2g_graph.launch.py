"""The v2g_ros graph for `ros2 launch` on a full ROS install: the processes of
v2g_ros.graph.launch.graph_nodes (written by `python -m v2g_ros.graph.launch`; test/graph checks
that it matches the plan). Every node builds the day from the launch arguments config and seed."""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    common = {"config": ParameterValue(LaunchConfiguration("config"), value_type=str),
              "seed": ParameterValue(LaunchConfiguration("seed"), value_type=int)}
    return LaunchDescription([
        DeclareLaunchArgument("config", default_value="", description="scenario YAML (empty: the default)"),
        DeclareLaunchArgument("seed", default_value="-1", description="day seed (-1: the config seed)"),
        Node(package="v2g_ros", executable="dso_grid", name="dso_grid",
             parameters=[common]),
        Node(package="v2g_ros", executable="ev_battery", name="ev_host_0",
             parameters=[common, {"eva_id": 0, "batched": False}]),
        Node(package="v2g_ros", executable="pos_allocator", name="pos_allocator_0",
             parameters=[common, {"eva_id": 0, "batched": False}]),
        Node(package="v2g_ros", executable="eva_agent", name="eva_agent_0",
             parameters=[common, {"eva_id": 0, "policy": 'checkpoint'}]),
        Node(package="v2g_ros", executable="ev_battery", name="ev_host_1",
             parameters=[common, {"eva_id": 1, "batched": False}]),
        Node(package="v2g_ros", executable="pos_allocator", name="pos_allocator_1",
             parameters=[common, {"eva_id": 1, "batched": False}]),
        Node(package="v2g_ros", executable="eva_agent", name="eva_agent_1",
             parameters=[common, {"eva_id": 1, "policy": 'checkpoint'}]),
        Node(package="v2g_ros", executable="ev_battery", name="ev_host_2",
             parameters=[common, {"eva_id": 2, "batched": False}]),
        Node(package="v2g_ros", executable="pos_allocator", name="pos_allocator_2",
             parameters=[common, {"eva_id": 2, "batched": False}]),
        Node(package="v2g_ros", executable="eva_agent", name="eva_agent_2",
             parameters=[common, {"eva_id": 2, "policy": 'checkpoint'}]),
        Node(package="v2g_ros", executable="ev_battery", name="ev_host_3",
             parameters=[common, {"eva_id": 3, "batched": False}]),
        Node(package="v2g_ros", executable="pos_allocator", name="pos_allocator_3",
             parameters=[common, {"eva_id": 3, "batched": False}]),
        Node(package="v2g_ros", executable="eva_agent", name="eva_agent_3",
             parameters=[common, {"eva_id": 3, "policy": 'checkpoint'}]),
    ])
