"""ROS 2 nodes of v2g_ros: thin adapters that parse and validate messages, call v2g_ros.core and publish.

Each node module exposes main(argv=None) -> int, installed as an executable in lib/v2g_ros/
(`ros2 run v2g_ros <node>`); the shared argument helpers are in v2g_ros/graph/entry.py; `python -m v2g_ros.nodes NODE` runs
one of the graph's executables by name.
"""
