"""recorder node: records the graph's topics into a rosbag2-format MCAP bag (v2g_ros.bag.recorder).

Same options as `v2g bag record`; ROS arguments after --ros-args. Default topics: every
v2g_interfaces topic of the graph, discovered while recording. SIGINT / SIGTERM close the bag;
after a SIGKILL `v2g bag reindex BAG` completes it. See docs/bags.md.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from v2g_ros.graph.entry import parse_node_args

NODE_NAME = "recorder"
DESCRIPTION = (
    "Records the graph's topics (default: every v2g_interfaces topic) into a rosbag2-format MCAP bag, "
    "raw (no decoding), chunked, closed cleanly on SIGINT/SIGTERM. See docs/bags.md."
)


def main(argv: Sequence[str] | None = None) -> int:
    from v2g_ros.commands.bag import add_record_options, run

    parsed = parse_node_args(argv, DESCRIPTION, prog=NODE_NAME, add_options=add_record_options)
    options = parsed.options
    options.bag_command, options.ros_args = "record", parsed.ros_args
    return run(options)


if __name__ == "__main__":
    sys.exit(main())
