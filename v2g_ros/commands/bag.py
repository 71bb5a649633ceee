"""Record, inspect, export, replay and repair rosbag2 MCAP bags of the graph.

  v2g bag record -o BAG [--topics T ...]      record (default: every v2g_interfaces topic)
  v2g bag info BAG                            topics, types, counts, duration, time range
  v2g bag export BAG --topic T -o OUT.csv     one topic to CSV, fields flattened
  v2g bag replay BAG [--rate R] [--lockstep --wait-for T ...]   timed or lockstep replay
  v2g bag reindex BAG                         restore summary, index and metadata.yaml

Bags are directories as rosbag2 writes them (``<name>_0.mcap`` + ``metadata.yaml``); every
command also takes the .mcap file itself. Errors name the file, what is wrong and what can be
recovered, and exit with status 2. See docs/bags.md.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path

from v2g_ros.bag.exits import run_bag_command
from v2g_ros.nodes.player import add_replay_options, replay
from v2g_ros.nodes.recorder import add_record_options, record


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bag_command", required=True, metavar="{info,export,replay,record,reindex}")

    info = sub.add_parser("info", help="topics, types, counts, duration and time range of a bag")
    info.add_argument("bag", type=Path, help="bag directory or .mcap file")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")

    export = sub.add_parser("export", help="export one topic to CSV (fields flattened)")
    export.add_argument("bag", type=Path)
    export.add_argument("--topic", required=True, help="topic to export, e.g. /eva_0/setpoint")
    export.add_argument("-o", "--output", type=Path, required=True, help="CSV file to create (never overwritten)")
    export.add_argument("--arrays", choices=("json", "columns"), default="json",
                        help="arrays as one JSON column (default) or one column per element")

    add_replay_options(sub.add_parser("replay", help="replay a bag into the graph (timed or lockstep)"))
    add_record_options(sub.add_parser("record", help="record topics of the running graph"))
    reindex = sub.add_parser("reindex", help="make a killed or damaged recording complete again")
    reindex.add_argument("bag", type=Path)


def _stamp(ns: int | None) -> str:
    if ns is None:
        return "-"
    return dt.datetime.fromtimestamp(ns / 1e9, tz=dt.timezone.utc).isoformat(timespec="milliseconds")


def _info(args) -> int:
    from v2g_ros.bag.reader import open_bag

    bag = open_bag(args.bag)
    report = bag.report
    duration_s = 0.0 if report.start_ns is None else (report.end_ns - report.start_ns) / 1e9
    summary = {
        "file": str(bag.location.mcap_path),
        "size_bytes": bag.location.mcap_path.stat().st_size,
        "profile": report.header.profile,
        "library": report.header.library,
        "messages": report.message_count,
        "chunks": report.chunk_count,
        "start_ns": report.start_ns,
        "end_ns": report.end_ns,
        "duration_s": duration_s,
        "topics": [
            {"name": t.name, "type": t.type_name, "count": t.message_count, "encoding": t.message_encoding}
            for t in bag.topics
        ],
        "warnings": bag.warnings,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"file:       {summary['file']} ({summary['size_bytes']} bytes, {report.chunk_count} chunks)")
    print(f"profile:    {summary['profile']} (written by {summary['library']})")
    print(f"messages:   {report.message_count}")
    print(f"duration:   {duration_s:.3f} s")
    print(f"start:      {_stamp(report.start_ns)} ({report.start_ns} ns)")
    print(f"end:        {_stamp(report.end_ns)} ({report.end_ns} ns)")
    width = max((len(t.name) for t in bag.topics), default=5)
    print(f"topics:     {len(bag.topics)}")
    for topic in bag.topics:
        print(f"  {topic.name:<{width}}  {topic.type_name:<40} {topic.message_count:>9} msgs  {topic.message_encoding}")
    for warning in bag.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return 0


def _export(args) -> int:
    from v2g_ros.bag.export import export_topic_csv
    from v2g_ros.bag.reader import open_bag

    rows = export_topic_csv(open_bag(args.bag), args.topic, args.output, args.arrays)
    print(f"wrote {rows} rows of {args.topic} to {args.output}")
    return 0


def _reindex(args) -> int:
    from v2g_ros.bag.recovery import reindex

    result = reindex(args.bag)
    if not result.rewritten:
        print(f"{result.mcap_path}: complete and indexed ({result.message_count} messages); nothing to do")
        return 0
    print(f"rewrote {result.mcap_path}: {result.message_count} messages on {result.topic_count} topics, "
          f"summary, index and metadata.yaml restored; original kept as {result.original_kept}")
    for problem in result.damaged:
        print(f"  lost: {problem}")
    return 0


COMMANDS = {"info": _info, "export": _export, "replay": replay, "record": record, "reindex": _reindex}


def run(args: argparse.Namespace) -> int:
    return run_bag_command(args.bag_command, COMMANDS[args.bag_command], args)


def own_arguments(argv: list[str]) -> list[str]:
    """argv without the ROS section (``--ros-args ...`` up to a lone ``--``). Not rclpy's
    remove_ros_args: that also takes ``a:=b`` outside the section, which is our --remap syntax."""
    if "--ros-args" not in argv:
        return list(argv)
    start = argv.index("--ros-args")
    end = argv.index("--", start) if "--" in argv[start:] else len(argv)
    return argv[:start] + argv[end + 1 :]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(prog="v2g bag", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(own_arguments(argv)[1:])
    args.ros_args = argv if "--ros-args" in argv else None
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
