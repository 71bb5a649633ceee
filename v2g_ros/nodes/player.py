"""player node: replays a rosbag2 MCAP bag into the graph (v2g_ros.bag.player).

Same options as `v2g bag replay`: recorded timing scaled by --rate, --start-s / --end-s,
--topics / --exclude, --remap, --loop, or --lockstep --wait-for TOPIC ... (deterministic: one
slot at a time, waiting for the consumer's outputs, compared with the recorded ones). See
docs/bags.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from v2g_ros.bag.exits import EXIT_MISMATCH, run_bag_command
from v2g_ros.graph.entry import parse_node_args

NODE_NAME = "player"
DESCRIPTION = (
    "Replays a rosbag2 MCAP bag into the graph with the recorded timing (--rate, window, filters, "
    "remaps, loop) or in deterministic lockstep against a consumer's outputs. See docs/bags.md."
)


def add_replay_options(parser: argparse.ArgumentParser) -> None:
    """Options of `v2g bag replay` and of the player node."""
    parser.add_argument("bag", type=Path)
    parser.add_argument("--rate", type=float, default=1.0, help="speed factor of the recorded timing (default 1)")
    parser.add_argument("--start-s", type=float, default=None, help="start this many seconds after the first message")
    parser.add_argument("--end-s", type=float, default=None, help="stop after this many seconds from the first message")
    parser.add_argument("--topics", nargs="+", default=[], help="replay only these topics")
    parser.add_argument("--exclude", nargs="+", default=[], help="do not replay these topics")
    parser.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO", help="publish topic FROM as TO")
    parser.add_argument("--loop", action="store_true", help="start again at the end (timed mode; Ctrl-C stops)")
    parser.add_argument("--lockstep", action="store_true",
                        help="deterministic: wait for the consumer's outputs (--wait-for) before each slot goes on")
    parser.add_argument("--wait-for", nargs="+", default=[], metavar="TOPIC",
                        help="output topics of the consumer under test (recorded copies are not replayed)")
    parser.add_argument("--slot-timeout-s", type=float, default=30.0, help="lockstep: give up after this wait")
    parser.add_argument("--wait-subscribers", type=int, default=0, metavar="N",
                        help="start only when every replayed topic has N matched subscribers (default: those "
                             "already discovered)")
    parser.add_argument("--skip-undecodable", action="store_true",
                        help="skip (and count) messages that do not decode as the installed type instead of refusing "
                             "the replay")
    parser.add_argument("--report-csv", type=Path, default=None,
                        help="lockstep: write recorded vs live outputs per slot to this CSV")


def replay(args) -> int:
    """`v2g bag replay` / the player node."""
    import csv

    from v2g_ros.bag.player import PlaySettings, parse_remaps, run_player
    from v2g_ros.bag.reader import open_bag

    if args.lockstep != bool(args.wait_for):
        raise ValueError("--lockstep needs --wait-for TOPIC ... (the consumer's outputs), and --wait-for needs --lockstep")
    settings = PlaySettings(
        rate=args.rate, start_s=args.start_s, end_s=args.end_s, topics=tuple(args.topics),
        exclude=tuple(args.exclude), remaps=parse_remaps(args.remap), loop=args.loop,
        wait_for=tuple(args.wait_for), slot_timeout_s=args.slot_timeout_s, min_subscribers=args.wait_subscribers,
        skip_undecodable=args.skip_undecodable,
    )
    report = run_player(open_bag(args.bag), settings, ros_args=getattr(args, "ros_args", None))
    for topic, count in sorted(report.skipped_undecodable.items()):
        print(f"v2g bag replay: skipped {count} messages of {topic} that do not decode as the installed type",
              file=sys.stderr)
    if not settings.wait_for:
        worst_ms = max((abs(e) for e in report.timing_errors_s), default=0.0) * 1e3
        print(f"published {report.published} messages in {report.loops} pass(es); worst timing error {worst_ms:.2f} ms")
        return 0
    if args.report_csv is not None:
        with open(args.report_csv, "x", newline="", encoding="utf-8") as stream:
            writer = csv.writer(stream)
            writer.writerow(["day", "timeslot", "topic", "equal", "recorded", "live"])
            for step in report.steps:
                writer.writerow([step.day, step.timeslot, step.topic, step.equal, json.dumps(step.recorded),
                                 json.dumps(step.live)])
    equal = sum(step.equal for step in report.steps)
    print(f"lockstep: published {report.published} inputs; {equal}/{len(report.steps)} outputs equal the recording")
    for step in report.mismatches[:10]:
        differing = sorted(k for k in step.recorded if (step.live or {}).get(k) != step.recorded[k])
        print(f"  day {step.day} slot {step.timeslot} {step.topic}: differs in {differing}")
    return 0 if equal == len(report.steps) else EXIT_MISMATCH


def main(argv: Sequence[str] | None = None) -> int:
    parsed = parse_node_args(argv, DESCRIPTION, prog=NODE_NAME, add_options=add_replay_options)
    options = parsed.options
    options.ros_args = parsed.ros_args
    return run_bag_command("replay", replay, options)


if __name__ == "__main__":
    sys.exit(main())
