"""player node: replays a rosbag2 MCAP bag into the graph (v2g_ros.bag.player).

Same options as `v2g bag replay`: recorded timing scaled by --rate, --start-s / --end-s,
--topics / --exclude, --remap, --loop, or --lockstep --wait-for TOPIC ... (deterministic: one
slot at a time, waiting for the consumer's outputs, compared with the recorded ones). See
docs/bags.md.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from v2g_ros.graph.entry import parse_node_args

NODE_NAME = "player"
DESCRIPTION = (
    "Replays a rosbag2 MCAP bag into the graph with the recorded timing (--rate, window, filters, "
    "remaps, loop) or in deterministic lockstep against a consumer's outputs. See docs/bags.md."
)


def main(argv: Sequence[str] | None = None) -> int:
    from v2g_ros.commands.bag import add_replay_options, run

    parsed = parse_node_args(argv, DESCRIPTION, prog=NODE_NAME, add_options=add_replay_options)
    options = parsed.options
    options.bag_command, options.ros_args = "replay", parsed.ros_args
    return run(options)


if __name__ == "__main__":
    sys.exit(main())
