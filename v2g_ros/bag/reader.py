"""Opening, checking and decoding rosbag2 MCAP bags (ours or anyone's), with diagnoses a user
can act on.

Every bag is first scanned record by record with mcap's StreamReader (chunks decompressed and
CRC-checked one at a time, so one damaged chunk does not hide the others): that yields the true
per-topic counts and time range, and tells a complete bag (footer, summary) from a truncated one
(recorder killed, copy cut short), a corrupt one (bad chunk CRC or undecodable chunk), a foreign
MCAP (profile not ``ros2``, encodings not cdr / ros2msg) and a file that is not MCAP at all.
Messages are decoded with a rosbags typestore built from the schemas stored in the bag, so types
we do not know still list, decode and export. rosbags' AnyReader reads the same bags through
metadata.yaml (the tests check both readers agree).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from v2g_ros.bag.writer import METADATA_FILE, ROS2_PROFILE

MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
SCHEMA_ENCODINGS = ("ros2msg", "ros2idl")


class BagError(Exception):
    """A bag that cannot be used as asked: the message names the file, the problem and the cure."""


@dataclass
class TopicSummary:
    name: str
    type_name: str
    message_count: int
    message_encoding: str
    schema_encoding: str
    offered_qos_profiles: str  # the stored YAML text
    type_hash: str


@dataclass
class ScanReport:
    """What a record-by-record pass over one MCAP file found."""

    mcap_path: Path
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    message_counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    chunk_count: int = 0
    damaged_chunks: list[str] = field(default_factory=list)  # "offset N: reason"
    truncated_at: int | None = None  # byte offset where the record stream breaks off
    footer_seen: bool = False
    metadata_records: dict[str, dict] = field(default_factory=dict)

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())

    @property
    def complete(self) -> bool:
        return self.footer_seen and not self.damaged_chunks and self.truncated_at is None

    def recoverable(self) -> str:
        span = ""
        if self.start_ns is not None:
            span = f" between log times {self.start_ns} and {self.end_ns} ns"
        return (
            f"{self.message_count} messages on {len([c for c in self.message_counts if self.message_counts[c]])}"
            f" topics in {self.chunk_count - len(self.damaged_chunks)} intact chunks are readable{span}"
        )


@dataclass
class BagLocation:
    given: Path
    mcap_path: Path
    bag_dir: Path | None  # the rosbag2 directory, when there is one
    metadata: dict | None  # parsed rosbag2_bagfile_information, when metadata.yaml is there


def locate(path: str | Path) -> BagLocation:
    """Resolve a bag directory or an .mcap file to its MCAP file and metadata.yaml."""
    given = Path(path)
    if not given.exists():
        raise BagError(f"{given}: no such file or directory")
    bag_dir = given if given.is_dir() else given.parent
    metadata = None
    meta_path = bag_dir / METADATA_FILE
    if meta_path.is_file():
        try:
            metadata = yaml.safe_load(meta_path.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        except (yaml.YAMLError, KeyError, TypeError) as error:
            raise BagError(
                f"{meta_path}: not a rosbag2 metadata file ({error}); the MCAP data may still be intact: "
                f"`v2g bag reindex {bag_dir}` rewrites metadata.yaml from it"
            ) from None
    if given.is_file():
        return BagLocation(given, given, bag_dir if metadata else None, metadata)
    if metadata is not None and metadata.get("relative_file_paths"):
        files = [bag_dir / name for name in metadata["relative_file_paths"]]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f"{meta_path}: lists {', '.join(missing)} which is missing")
        if metadata.get("storage_identifier") != "mcap":
            raise BagError(
                f"{bag_dir}: rosbag2 bag with storage {metadata.get('storage_identifier')!r}; these tools read the"
                " mcap storage only (convert it with `rosbags-convert` or `ros2 bag convert`)"
            )
        return BagLocation(given, files[0], bag_dir, metadata)
    candidates = sorted(bag_dir.glob("*.mcap"))
    if not candidates:
        raise BagError(f"{given}: a directory with neither metadata.yaml nor an .mcap file; not a bag")
    if len(candidates) > 1:
        raise BagError(f"{given}: no metadata.yaml and several .mcap files ({', '.join(c.name for c in candidates)}); "
                       "give the file to use")
    return BagLocation(given, candidates[0], bag_dir, None)


def scan(mcap_path: Path, keep_messages: bool = False) -> tuple[ScanReport, list[Message]]:
    """One pass over the file; never raises on damage, records it in the report instead."""
    report = ScanReport(mcap_path)
    messages: list[Message] = []
    with open(mcap_path, "rb") as stream:
        magic = stream.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            if magic + stream.read(len(SQLITE_MAGIC) - len(magic)) == SQLITE_MAGIC:
                raise BagError(f"{mcap_path}: an SQLite file (a rosbag2 .db3 bag?), not MCAP; these tools read "
                               "rosbag2's mcap storage (convert with `ros2 bag convert` or rosbags-convert)")
            raise BagError(f"{mcap_path}: not an MCAP file (first bytes {magic!r}, expected {MCAP_MAGIC!r}); "
                           "nothing here can be read as a bag")
        stream.seek(0)
        reader = StreamReader(stream, emit_chunks=True, record_size_limit=2**31)
        position = 0
        try:
            for record in reader.records:
                position = stream.tell()
                inner = [record]
                if isinstance(record, Chunk):
                    report.chunk_count += 1
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except Exception as error:  # bad CRC, bad compression, or bytes cut short
                        report.damaged_chunks.append(f"chunk {report.chunk_count} ({type(error).__name__}: {error})")
                        continue
                for item in inner:
                    _account(report, item, messages if keep_messages else None)
        except (McapError, struct.error, ValueError, UnicodeDecodeError, MemoryError) as error:
            report.truncated_at = position
            if not isinstance(error, EndOfFile):
                report.damaged_chunks.append(f"record stream breaks at byte {position} ({type(error).__name__})")
    return report, messages


def _account(report: ScanReport, record, messages: list | None) -> None:
    if isinstance(record, Header):
        report.header = record
    elif isinstance(record, Schema):
        report.schemas[record.id] = record
    elif isinstance(record, Channel):
        report.channels[record.id] = record
        report.message_counts.setdefault(record.id, 0)
    elif isinstance(record, Message):
        report.message_counts[record.channel_id] = report.message_counts.get(record.channel_id, 0) + 1
        report.start_ns = record.log_time if report.start_ns is None else min(report.start_ns, record.log_time)
        report.end_ns = record.log_time if report.end_ns is None else max(report.end_ns, record.log_time)
        if messages is not None:
            messages.append(record)
    elif isinstance(record, Metadata):
        report.metadata_records[record.name] = dict(record.metadata)
    elif isinstance(record, Footer):
        report.footer_seen = True


def foreign_reasons(report: ScanReport) -> list[str]:
    """Why this MCAP is not a rosbag2 bag (empty when it is one)."""
    reasons = []
    profile = report.header.profile if report.header else None
    if profile != ROS2_PROFILE:
        reasons.append(f"profile {profile!r} (rosbag2 writes 'ros2')")
    encodings = sorted({c.message_encoding for c in report.channels.values()} - {"cdr"})
    if encodings:
        reasons.append(f"message encodings {encodings} (rosbag2 writes 'cdr')")
    schema_encodings = sorted({s.encoding for s in report.schemas.values()} - set(SCHEMA_ENCODINGS))
    if schema_encodings:
        reasons.append(f"schema encodings {schema_encodings} (rosbag2 writes 'ros2msg')")
    return reasons


@dataclass
class Bag:
    """A checked rosbag2 MCAP bag: its location, scan and per-topic summary."""

    location: BagLocation
    report: ScanReport
    warnings: list[str]

    @property
    def topics(self) -> list[TopicSummary]:
        out = []
        for channel_id, channel in sorted(self.report.channels.items()):
            schema = self.report.schemas.get(channel.schema_id)
            out.append(TopicSummary(
                name=channel.topic,
                type_name=schema.name if schema else "(no schema)",
                message_count=self.report.message_counts.get(channel_id, 0),
                message_encoding=channel.message_encoding,
                schema_encoding=schema.encoding if schema else "",
                offered_qos_profiles=channel.metadata.get("offered_qos_profiles", ""),
                type_hash=channel.metadata.get("topic_type_hash", ""),
            ))
        return out

    def typestore(self):
        """A rosbags typestore holding every type whose schema is stored in the bag."""
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.EMPTY)
        for schema in self.report.schemas.values():
            if schema.encoding == "ros2msg":
                store.register(get_types_from_msg(schema.data.decode("utf-8"), schema.name))
        return store

    def iter_raw(self, topics: list[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[str, str, Message]]:
        """(topic, type name, mcap Message) in log-time order, from the bag's index."""
        with open(self.location.mcap_path, "rb") as stream:
            reader = make_reader(stream, validate_crcs=True)
            try:
                for schema, channel, message in reader.iter_messages(
                    topics=topics, starting_at=start_ns, ending_before=end_ns, log_time_order=True
                ):
                    yield channel.topic, schema.name if schema else "", message
            except (McapError, ValueError) as error:
                raise BagError(f"{self.location.mcap_path}: reading failed ({type(error).__name__}: {error})") from None


def open_bag(path: str | Path, require_complete: bool = True) -> Bag:
    """Locate, scan and check a bag; raise BagError naming what is wrong and what can be recovered."""
    location = locate(path)
    report, _ = scan(location.mcap_path)
    reasons = foreign_reasons(report)
    if reasons:
        raise BagError(
            f"{location.mcap_path}: an MCAP file but not a rosbag2 bag: {'; '.join(reasons)}. "
            "Its data is not ROS 2 CDR, so these tools cannot decode or replay it; generic MCAP tools "
            "(`mcap info`, Foxglove) can still open it"
        )
    warnings = []
    if not report.complete:
        problems = []
        if report.damaged_chunks:
            problems.append("damaged: " + "; ".join(report.damaged_chunks))
        if not report.footer_seen:
            problems.append("the file ends without the MCAP footer and summary (truncated: the recorder was killed"
                            " or the copy was cut short)")
        message = (f"{location.mcap_path}: {', '.join(problems)}. Recoverable: {report.recoverable()}; "
                   f"`v2g bag reindex {location.bag_dir or location.mcap_path}` rewrites them into a complete bag "
                   "with its index and metadata.yaml")
        if require_complete:
            raise BagError(message)
        warnings.append(message)
    if location.metadata is None:
        warnings.append(f"{location.mcap_path.parent}: no metadata.yaml (rosbag2 and rosbags' reader need it); "
                        f"`v2g bag reindex {location.mcap_path.parent}` writes it")
    else:
        recorded = int(location.metadata.get("message_count", -1))
        if report.complete and recorded != report.message_count:
            warnings.append(f"{location.bag_dir / METADATA_FILE}: says {recorded} messages, the file holds "
                            f"{report.message_count}; `v2g bag reindex` rewrites it")
    return Bag(location, report, warnings)


# Fast CDR 2 (rmw_fastrtps in Kilted) pads a payload to 8-byte alignment and leaves up to 7 bytes
# after the last field; rosbags' strict check accepts 3, so decode through the msgdef directly.
MAX_CDR_TRAILING_PADDING = 7


def decode_cdr(typestore, data: bytes, type_name: str):
    """Decode one CDR message with a rosbags typestore, tolerating Fast CDR's end padding."""
    if len(data) < 4 or bytes(data[:2]) not in (b"\x00\x00", b"\x00\x01"):
        raise BagError(f"{type_name}: not a CDR payload (encapsulation {bytes(data[:4])!r})")
    msgdef = typestore.get_msgdef(type_name)
    decode = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    try:
        message, end = decode(memoryview(data)[4:], 0, msgdef.cls, typestore)
    except (struct.error, UnicodeDecodeError, ValueError, IndexError) as error:
        raise BagError(f"{type_name}: payload does not decode with the stored schema ({error})") from None
    if len(data) - 4 - end > MAX_CDR_TRAILING_PADDING:
        raise BagError(f"{type_name}: {len(data) - 4 - end} bytes after the last field; schema and data disagree")
    return message


def message_fields(message, ignored: tuple[str, ...] = ()) -> dict:
    """A decoded rosbags message as a plain dict (nested messages, arrays as lists), for comparison."""
    return {name: to_plain(getattr(message, name)) for name in data_fields(message) if name not in ignored}


def data_fields(message) -> list[str]:
    """The message's fields (rosbags dataclasses also carry a ``__msgtype__`` pseudo-field)."""
    return [name for name in message.__dataclass_fields__ if not name.startswith("__")]


def to_plain(value):
    """Nested messages as dicts, numpy arrays as lists."""
    if hasattr(value, "__dataclass_fields__"):
        return message_fields(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, list):
        return [to_plain(v) for v in value]
    return value
