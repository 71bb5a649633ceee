"""rosbag2-format MCAP writing: one bag directory with ``<name>_0.mcap`` and ``metadata.yaml``.

The layout and records follow rosbag2's MCAP storage plugin (rosbag2_storage_mcap): header
profile ``ros2``; one schema per message type, encoding ``ros2msg``, data = the full dependency
text (see schema.py); one channel per topic, message encoding ``cdr``, channel metadata
``offered_qos_profiles`` (YAML) and ``topic_type_hash`` (RIHS01); messages with log time = receive
time, publish time = send time and the publisher's sequence number; zstd-compressed chunks of
768 KiB (mcap's C++ writer default, which rosbag2 keeps); a ``rosbag2`` metadata record and the
summary (repeated schemas and channels, statistics, chunk and message indexes) at close; and
metadata.yaml (version 9) beside the file, written atomically.

Built on mcap.writer.Writer, not on rosbags' writer: rosbags' MCAP writer has a fixed 1 MiB chunk,
no channel ``topic_type_hash``, no sequence or publish time and no way to flush a chunk early, and
the recorder needs the last one so that a SIGKILLed recording keeps what it flushed.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer

from v2g_ros.bag.qos import SAFE_DUMPER, qos_yaml
from v2g_ros.bag.schema import MessageDefinitionLibrary, canonical_type_name

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9  # rosbag2's bag metadata version since Jazzy (Kilted writes 9)
ROS2_PROFILE = "ros2"
DEFAULT_CHUNK_SIZE_BYTES = 768 * 1024  # mcap C++ McapWriterOptions default chunk size
LIBRARY = "v2g_ros bag writer (mcap python)"


class BagExistsError(FileExistsError):
    """The target bag exists: recordings are never overwritten."""


@dataclass(frozen=True)
class TopicSpec:
    """One topic to record: what rosbag2 keeps as TopicMetadata."""

    name: str
    type_name: str  # pkg/msg/Type
    offered_qos_profiles: tuple[dict, ...] = ()
    type_hash: str = ""  # RIHS01_<hex>; computed from the definition text when empty
    serialization_format: str = "cdr"


@dataclass
class TopicStats:
    spec: TopicSpec
    channel_id: int
    message_count: int = 0


class _WriteThroughFile:
    """A file object without a user-space buffer: every record mcap emits reaches the OS at once,
    so a killed recorder loses only the chunk still being assembled in memory."""

    def __init__(self, path: Path):
        self._raw = io.FileIO(path, "xb")

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            view = view[self._raw.write(view) :]
        return len(data)

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        """Nothing is buffered here."""

    def close(self) -> None:
        self._raw.close()


def mcap_file_name(bag_dir: Path) -> str:
    return f"{bag_dir.name}_0.mcap"


def bagfile_information(
    file_name: str, topics: list[TopicStats], start_ns: int, end_ns: int, custom_data: dict | None = None,
) -> dict:
    """The ``rosbag2_bagfile_information`` mapping of metadata.yaml (rosbag2 version 9)."""
    count = sum(t.message_count for t in topics)
    start_ns = start_ns if count else 0
    duration_ns = max(0, end_ns - start_ns) if count else 0
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration_ns},
        "starting_time": {"nanoseconds_since_epoch": start_ns},
        "message_count": count,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.spec.name,
                    "type": t.spec.type_name,
                    "serialization_format": t.spec.serialization_format,
                    "offered_qos_profiles": list(t.spec.offered_qos_profiles),
                    "type_description_hash": t.spec.type_hash,
                },
                "message_count": t.message_count,
            }
            for t in topics
        ],
        # rosbag2 reports chunk compression of the MCAP plugin as storage-internal: empty here.
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [
            {
                "path": file_name,
                "starting_time": {"nanoseconds_since_epoch": start_ns},
                "duration": {"nanoseconds": duration_ns},
                "message_count": count,
            }
        ],
        "custom_data": custom_data or None,
        "ros_distro": os.environ.get("ROS_DISTRO", "kilted"),
    }


def write_metadata_yaml(bag_dir: Path, information: dict) -> Path:
    """Write metadata.yaml atomically (tmp file + rename), as rosbag2 does at close."""
    target = bag_dir / METADATA_FILE
    tmp = bag_dir / (METADATA_FILE + ".tmp")
    tmp.write_text(
        yaml.dump({"rosbag2_bagfile_information": information}, Dumper=SAFE_DUMPER, sort_keys=False), encoding="utf-8"
    )
    tmp.replace(target)
    return target


@dataclass
class BagWriter:
    """Writes one rosbag2 MCAP bag. Use as a context manager or call open() / close()."""

    bag_dir: Path
    definitions: MessageDefinitionLibrary = field(default_factory=MessageDefinitionLibrary)
    chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES
    compression: str = "zstd"  # "zstd", "lz4" or "none"
    file_name: str = ""  # default <bag dir name>_0.mcap, as rosbag2 names it
    topics: dict[str, TopicStats] = field(default_factory=dict)
    start_ns: int = 2**63 - 1
    end_ns: int = 0

    def __post_init__(self):
        self.bag_dir = Path(self.bag_dir)
        self._schema_ids: dict[str, int] = {}
        self._writer: Writer | None = None
        self._stream: _WriteThroughFile | None = None

    @property
    def mcap_path(self) -> Path:
        return self.bag_dir / (self.file_name or mcap_file_name(self.bag_dir))

    def open(self) -> BagWriter:
        if self.bag_dir.exists():
            raise BagExistsError(f"{self.bag_dir} exists already; a recording is never overwritten: choose a new path")
        try:
            self.bag_dir.mkdir(parents=True)
        except FileExistsError:
            raise BagExistsError(f"{self.bag_dir} exists already; a recording is never overwritten") from None
        compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if self.compression not in compression:
            raise ValueError(f"compression {self.compression!r} is not one of {sorted(compression)}")
        self._stream = _WriteThroughFile(self.mcap_path)
        self._writer = Writer(
            self._stream, chunk_size=self.chunk_size_bytes, compression=compression[self.compression]
        )
        self._writer.start(profile=ROS2_PROFILE, library=LIBRARY)
        return self

    def add_topic(self, spec: TopicSpec, schema_text: str | None = None) -> int:
        """Register a topic (and its type's schema once); returns its channel id.

        ``schema_text`` overrides the definition looked up from msg_defs (used when re-writing a
        bag whose stored schemas we keep verbatim)."""
        assert self._writer is not None, "open() the bag first"
        if spec.name in self.topics:
            return self.topics[spec.name].channel_id
        type_name = canonical_type_name(spec.type_name)
        if type_name not in self._schema_ids:
            text = schema_text if schema_text is not None else self.definitions.full_text(type_name)
            self._schema_ids[type_name] = self._writer.register_schema(type_name, "ros2msg", text.encode("utf-8"))
        if not spec.type_hash:
            spec = TopicSpec(spec.name, type_name, tuple(spec.offered_qos_profiles),
                             self.definitions.type_hash_rihs01(type_name), spec.serialization_format)
        channel_id = self._writer.register_channel(
            topic=spec.name,
            message_encoding=spec.serialization_format,
            schema_id=self._schema_ids[type_name],
            metadata={
                "offered_qos_profiles": qos_yaml(list(spec.offered_qos_profiles)),
                "topic_type_hash": spec.type_hash,
            },
        )
        self.topics[spec.name] = TopicStats(spec, channel_id)
        return channel_id

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        stats = self.topics[topic]
        self._writer.add_message(
            channel_id=stats.channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=sequence & 0xFFFFFFFF,
        )
        stats.message_count += 1
        self.start_ns = min(self.start_ns, log_time_ns)
        self.end_ns = max(self.end_ns, log_time_ns)

    def flush(self) -> None:
        """End the chunk in progress and hand it to the OS: it survives a SIGKILL from here on."""
        self._writer.flush()

    @property
    def message_count(self) -> int:
        return sum(t.message_count for t in self.topics.values())

    def information(self, custom_data: dict | None = None) -> dict:
        return bagfile_information(self.mcap_path.name, list(self.topics.values()), self.start_ns, self.end_ns,
                                   custom_data)

    def close(self, custom_data: dict | None = None) -> None:
        """Write the rosbag2 metadata record, the summary and index, then metadata.yaml."""
        if self._writer is None:
            return
        information = self.information(custom_data)
        self._writer.add_metadata(
            "rosbag2", {"serialized_metadata": yaml.dump(information, Dumper=SAFE_DUMPER, sort_keys=False)}
        )
        self._writer.finish()
        self._stream.close()
        self._writer = None
        write_metadata_yaml(self.bag_dir, information)

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()
