"""``v2g bag reindex``: make a killed or damaged recording a complete bag again.

rosbag2's own ``ros2 bag reindex`` rebuilds metadata.yaml; for MCAP a killed recorder also leaves
no summary or index, so this rewrites the file: every record the scan (reader.scan, which resumes
after a damaged record at the next chunk) could read (schemas and channels kept verbatim, the
messages of every intact chunk) goes into a fresh MCAP
with summary and index through the normal writer, then metadata.yaml is written. The damaged
original is kept beside it as ``<name>.mcap.orig`` (nothing is deleted).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import yaml

from v2g_ros.bag.reader import BagError, foreign_reasons, locate, scan
from v2g_ros.bag.writer import METADATA_FILE, BagWriter, TopicSpec, mcap_file_name


@dataclass
class ReindexResult:
    bag_dir: Path
    mcap_path: Path
    original_kept: Path | None
    message_count: int
    topic_count: int
    damaged: list[str]
    rewritten: bool


def reindex(path: str | Path) -> ReindexResult:
    """Rewrite the bag at ``path`` (directory or .mcap) from what can be read; idempotent."""
    location = locate(path)
    report, messages = scan(location.mcap_path, keep_messages=True)
    reasons = foreign_reasons(report)
    if reasons:
        raise BagError(f"{location.mcap_path}: not a rosbag2 MCAP ({'; '.join(reasons)}); reindex only repairs rosbag2 bags")
    if report.header is None:
        raise BagError(f"{location.mcap_path}: ends before the MCAP header; nothing is recoverable")
    bag_dir = location.mcap_path.parent
    tmp_dir = bag_dir / ".reindex.tmp"
    if tmp_dir.exists():
        shutil.rmtree(tmp_dir)
    if report.complete and location.metadata is not None and \
            int(location.metadata.get("message_count", -1)) == report.message_count:
        return ReindexResult(bag_dir, location.mcap_path, None, report.message_count,
                             len(report.channels), [], rewritten=False)
    if report.orphan_message_count and report.orphan_message_count == report.message_count:
        raise BagError(f"{location.mcap_path}: the channel records of all {report.message_count} readable messages were "
                       "lost with the damage; nothing is recoverable, the file is left as it is")
    target = bag_dir / mcap_file_name(bag_dir)
    unschemed = sorted(c.topic for c in report.channels.values() if c.schema_id not in report.schemas)
    if unschemed:
        raise BagError(f"{location.mcap_path}: topic {', '.join(unschemed)}: its schema record is lost in the damage; "
                       "without a schema the messages cannot be rewritten as a rosbag2 bag")
    writer = BagWriter(tmp_dir, file_name=target.name).open()
    for channel_id, channel in sorted(report.channels.items()):
        schema = report.schemas[channel.schema_id]
        profiles = yaml.safe_load(channel.metadata.get("offered_qos_profiles") or "[]") or []
        writer.add_topic(
            TopicSpec(channel.topic, schema.name, tuple(profiles), channel.metadata.get("topic_type_hash", ""),
                      channel.message_encoding),
            schema_text=schema.data.decode("utf-8"),
        )
    by_channel = {cid: channel.topic for cid, channel in report.channels.items()}
    for message in sorted(messages, key=lambda m: m.log_time):
        if message.channel_id in by_channel:
            writer.write(by_channel[message.channel_id], message.data, message.log_time, message.publish_time,
                         message.sequence)
    custom = (location.metadata or {}).get("custom_data") or {}
    writer.close(custom_data={**custom, "reindexed_from": location.mcap_path.name})
    original_kept = location.mcap_path.with_name(location.mcap_path.name + ".orig")
    location.mcap_path.replace(original_kept)
    (tmp_dir / target.name).replace(target)
    (tmp_dir / METADATA_FILE).replace(bag_dir / METADATA_FILE)
    tmp_dir.rmdir()
    orphans = report.orphan_message_count
    lost = report.damaged_chunks + ([f"{orphans} messages whose channel record was lost with the damage"] if orphans else [])
    return ReindexResult(bag_dir, target, original_kept, writer.message_count, len(report.channels), lost,
                         rewritten=True)
