"""recorder node: records the graph's topics into a rosbag2-format MCAP bag (v2g_ros.bag.recorder).

Same options as `v2g bag record`; ROS arguments after --ros-args. Default topics: every
v2g_interfaces topic of the graph, discovered while recording. SIGINT / SIGTERM close the bag;
after a SIGKILL `v2g bag reindex BAG` completes it. See docs/bags.md.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from v2g_ros.bag.exits import run_bag_command
from v2g_ros.graph.entry import parse_node_args

NODE_NAME = "recorder"
DESCRIPTION = (
    "Records the graph's topics (default: every v2g_interfaces topic) into a rosbag2-format MCAP bag, "
    "raw (no decoding), chunked, closed cleanly on SIGINT/SIGTERM. See docs/bags.md."
)


def add_record_options(parser: argparse.ArgumentParser) -> None:
    """Options of `v2g bag record` and of the recorder node."""
    parser.add_argument("-o", "--output", type=Path, required=True, help="bag directory to create (never overwritten)")
    parser.add_argument("--topics", nargs="+", default=[], help="topics to record (default: all of v2g_interfaces)")
    parser.add_argument("--exclude", nargs="+", default=[], help="topics not to record")
    parser.add_argument("--max-messages", type=int, default=0, help="stop after this many messages (0: until Ctrl-C)")
    parser.add_argument("--flush-period-s", type=float, default=1.0,
                        help="end a chunk at least this often: what a SIGKILL can lose (default 1 s)")
    parser.add_argument("--queue-depth", type=int, default=10_000, help="subscription queue depth per topic")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    parser.add_argument("--plan", type=Path, default=None, metavar="DAY_FILE",
                        help="subscribe before reporting ready to every topic of the graph of this day file "
                             "(v2g bringup's day.npz; v2g_ros.graph.topics.graph_topic_plan)")
    parser.add_argument("--batched", action="store_true", help="with --plan: the graph's EV hosts are batched")


def planned_topics(day_file: Path, batched: bool) -> list:
    """The graph's topics for the day in day_file (its fleet's EVs per EVA)."""
    from v2g_ros.core.days import load_day
    from v2g_ros.graph.topics import graph_topic_plan

    day = load_day(day_file)
    fleet = day.scenario.fleet
    ev_ids = {g: [int(e) for e in fleet.ev_id[day.ev_index_of_eva(g)]] for g in range(day.n_eva)}
    return graph_topic_plan(ev_ids, batched)


def record(args) -> int:
    """`v2g bag record` / the recorder node."""
    from v2g_ros.bag.recorder import RecorderSettings, run_recorder

    settings = RecorderSettings(
        bag_dir=args.output, topics=tuple(args.topics), exclude=tuple(args.exclude), queue_depth=args.queue_depth,
        flush_period_s=args.flush_period_s, compression=args.compression, max_messages=args.max_messages,
        planned=tuple(planned_topics(args.plan, args.batched)) if getattr(args, "plan", None) else (),
    )
    return run_recorder(settings, ros_args=getattr(args, "ros_args", None))


def main(argv: Sequence[str] | None = None) -> int:
    parsed = parse_node_args(argv, DESCRIPTION, prog=NODE_NAME, add_options=add_record_options)
    options = parsed.options
    options.ros_args = parsed.ros_args
    return run_bag_command("record", record, options)


if __name__ == "__main__":
    sys.exit(main())
