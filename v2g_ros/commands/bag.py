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

EXIT_BAD_INPUT = 2
EXIT_MISMATCH = 1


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


def record(args) -> int:
    """`v2g bag record` / the recorder node."""
    from v2g_ros.bag.recorder import RecorderSettings, run_recorder

    settings = RecorderSettings(
        bag_dir=args.output, topics=tuple(args.topics), exclude=tuple(args.exclude), queue_depth=args.queue_depth,
        flush_period_s=args.flush_period_s, compression=args.compression, max_messages=args.max_messages,
    )
    return run_recorder(settings, ros_args=getattr(args, "ros_args", None))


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
    from v2g_ros.bag.reader import BagError
    from v2g_ros.bag.writer import BagExistsError

    try:
        return COMMANDS[args.bag_command](args)
    except (BagError, BagExistsError, ValueError, OSError) as error:
        print(f"v2g bag {args.bag_command}: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        if getattr(args, "loop", False):  # a looping replay ends by Ctrl-C
            print(f"v2g bag {args.bag_command}: stopped")
            return 0
        print(f"v2g bag {args.bag_command}: interrupted", file=sys.stderr)
        return 130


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
