"""Opening, checking and decoding rosbag2 MCAP bags (ours or anyone's), with diagnoses a user
can act on.

Every bag is first scanned record by record with mcap's record classes (chunks decompressed and
CRC-checked one at a time; after an unreadable record the scan resumes at the next chunk, so one
damaged record does not hide the records after it): that yields the true
per-topic counts and time range, and tells a complete bag (footer, summary) from a truncated one
(recorder killed, copy cut short), a corrupt one (bad chunk CRC or undecodable chunk), a foreign
MCAP (profile not ``ros2``, encodings not cdr / ros2msg) and a file that is not MCAP at all.
Messages are decoded with a rosbags typestore built from the schemas stored in the bag, so types
we do not know still list, decode and export. rosbags' AnyReader reads the same bags through
metadata.yaml (the tests check both readers agree).
"""

from __future__ import annotations

import io
import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message,
                          MessageIndex, Metadata, MetadataIndex, Schema, Statistics, SummaryOffset)
from mcap.stream_reader import breakup_chunk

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
    intact_chunks: int = 0  # chunks whose CRC and compression check out
    damaged_chunks: list[str] = field(default_factory=list)  # one "chunk at byte N (reason)" per lost chunk
    damaged_records: list[str] = field(default_factory=list)  # unreadable stretches skipped to the next record
    truncated_at: int | None = None  # byte offset of the record the end of the file cuts off
    footer_seen: bool = False
    metadata_records: dict[str, dict] = field(default_factory=dict)

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())

    @property
    def chunk_count(self) -> int:
        """Chunks found: intact and damaged (a chunk the end of the file cuts off is the truncation)."""
        return self.intact_chunks + len(self.damaged_chunks)

    @property
    def complete(self) -> bool:
        return self.footer_seen and not self.damaged_chunks and not self.damaged_records and self.truncated_at is None

    @property
    def orphan_message_count(self) -> int:
        """Messages on channel ids whose channel record was lost with the damage: not recoverable."""
        return sum(n for channel_id, n in self.message_counts.items() if channel_id not in self.channels)

    def recoverable(self) -> str:
        span = ""
        if self.start_ns is not None:
            span = f" between log times {self.start_ns} and {self.end_ns} ns"
        topics = len([c for c, n in self.message_counts.items() if n and c in self.channels])
        orphans = self.orphan_message_count
        lost = (f"; {orphans} more messages are on channels whose channel record was lost with the damage and "
                "cannot be recovered") if orphans else ""
        return (f"{self.message_count - orphans} messages on {topics} topics in {self.intact_chunks} intact chunks "
                f"are readable{span}{lost}")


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
    """One pass over the file; never raises on damage, records it in the report instead.

    Records are framed by opcode and length. A record that does not parse (a bad length, an
    unknown opcode, content cut short) costs only the bytes up to the next point where records
    are known to start again: the next chunk offset of the summary's chunk index (when the footer
    and summary are intact), the summary itself, or the next bytes that frame a well-formed chunk
    record. So a damaged message index loses no message, and a damaged chunk only its own.
    """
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
        with mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as data:
            _scan_records(data, report, messages if keep_messages else None)
    return report, messages


_RECORD_CLASSES = {
    Opcode.ATTACHMENT: Attachment, Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.CHANNEL: Channel,
    Opcode.CHUNK: Chunk, Opcode.CHUNK_INDEX: ChunkIndex, Opcode.DATA_END: DataEnd, Opcode.FOOTER: Footer,
    Opcode.HEADER: Header, Opcode.MESSAGE: Message, Opcode.MESSAGE_INDEX: MessageIndex, Opcode.METADATA: Metadata,
    Opcode.METADATA_INDEX: MetadataIndex, Opcode.SCHEMA: Schema, Opcode.STATISTICS: Statistics,
    Opcode.SUMMARY_OFFSET: SummaryOffset,
}
_RECORD_PREFIX_BYTES = 9  # opcode (1) + content length (8)
_FOOTER_BYTES = _RECORD_PREFIX_BYTES + 20
_CHUNK_FIXED_BYTES = 8 + 8 + 8 + 4 + 4 + 8  # times, uncompressed size and CRC, two length prefixes
_CHUNK_COMPRESSIONS = ("", "zstd", "lz4")
USER_OPCODE_START = 0x80


class _Unreadable(Exception):
    """A record whose framing or content is not MCAP; ``cut_short`` when the file ends inside it."""

    def __init__(self, reason: str, cut_short: bool = False):
        super().__init__(reason)
        self.cut_short = cut_short


def _read_record(data, offset: int):
    """(record, offset after it) of the record at ``offset``; _Unreadable when it is not one."""
    if offset + _RECORD_PREFIX_BYTES > len(data):
        raise _Unreadable("the file ends inside a record header", cut_short=True)
    opcode = data[offset]
    (length,) = struct.unpack_from("<Q", data, offset + 1)
    end = offset + _RECORD_PREFIX_BYTES + length
    record_class = _RECORD_CLASSES.get(opcode)
    if record_class is None:
        if opcode >= USER_OPCODE_START and end <= len(data):
            return None, end  # the MCAP spec's user-defined records: skipped
        raise _Unreadable(f"unknown opcode 0x{opcode:02x}")
    if end > len(data):
        raise _Unreadable(f"{record_class.__name__} of {length} bytes runs past the end of the file", cut_short=True)
    content = ReadDataStream(io.BytesIO(data[offset + _RECORD_PREFIX_BYTES:end]))
    try:
        record = record_class.read(content, length) if record_class is Message else record_class.read(content)
    except (McapError, struct.error, ValueError, UnicodeDecodeError) as error:
        raise _Unreadable(f"{record_class.__name__} does not parse ({type(error).__name__})") from None
    if content.count > length:
        raise _Unreadable(f"{record_class.__name__} content overruns its length")
    return record, end


def _frames_chunk(data, offset: int, check_opcode: bool = True) -> bool:
    """Whether the bytes at ``offset`` frame a chunk record: opcode, and lengths that add up."""
    if (check_opcode and data[offset] != Opcode.CHUNK) or offset + _RECORD_PREFIX_BYTES + _CHUNK_FIXED_BYTES > len(data):
        return False
    (length,) = struct.unpack_from("<Q", data, offset + 1)
    start_ns, end_ns = struct.unpack_from("<QQ", data, offset + _RECORD_PREFIX_BYTES)
    compression_at = offset + _RECORD_PREFIX_BYTES + 28
    (compression_length,) = struct.unpack_from("<I", data, compression_at)
    if compression_length > 4 or start_ns > end_ns:
        return False
    compression = bytes(data[compression_at + 4:compression_at + 4 + compression_length])
    if compression.decode("ascii", "replace") not in _CHUNK_COMPRESSIONS:
        return False
    (records_length,) = struct.unpack_from("<Q", data, compression_at + 4 + compression_length)
    return length == _CHUNK_FIXED_BYTES + compression_length + records_length and \
        offset + _RECORD_PREFIX_BYTES + length <= len(data)


def _summary_chunk_offsets(data) -> tuple[list[int], int | None]:
    """(chunk offsets of the summary's chunk index, summary start) from an intact footer and
    summary; ([], None) when the file has none that reads."""
    footer_at = len(data) - len(MCAP_MAGIC) - _FOOTER_BYTES
    if footer_at < len(MCAP_MAGIC) or data[len(data) - len(MCAP_MAGIC):] != MCAP_MAGIC:
        return [], None
    try:
        footer, _ = _read_record(data, footer_at)
    except _Unreadable:
        return [], None
    if not isinstance(footer, Footer) or not len(MCAP_MAGIC) <= footer.summary_start < footer_at:
        return [], None
    chunk_offsets, offset = [], footer.summary_start
    while offset < footer_at:
        try:
            record, offset = _read_record(data, offset)
        except _Unreadable:
            break
        if isinstance(record, ChunkIndex) and len(MCAP_MAGIC) <= record.chunk_start_offset < footer.summary_start:
            chunk_offsets.append(record.chunk_start_offset)
    return sorted(set(chunk_offsets)), footer.summary_start


def _next_restart(data, offset: int, known_starts: list[int]) -> int | None:
    """The first offset after ``offset`` where records start again: a known start (summary) or
    the next bytes that frame a chunk, whichever comes first; None when there is none."""
    known = next((p for p in known_starts if p > offset), None)
    search_end = len(data) if known is None else known
    candidate = data.find(bytes([Opcode.CHUNK]), offset + 1, search_end)
    while candidate != -1:
        if _frames_chunk(data, candidate):
            return candidate
        candidate = data.find(bytes([Opcode.CHUNK]), candidate + 1, search_end)
    return known


def _scan_records(data, report: ScanReport, messages: list | None) -> None:
    summary_chunks, summary_start = _summary_chunk_offsets(data)
    known_starts = summary_chunks + ([summary_start] if summary_start is not None else [])
    offset = len(MCAP_MAGIC)
    while offset < len(data):
        try:
            record, next_offset = _read_record(data, offset)
        except _Unreadable as error:
            resume = _next_restart(data, offset, known_starts)
            if resume is None and error.cut_short:
                report.truncated_at = offset
                return
            end = len(data) if resume is None else resume
            lost = [p for p in summary_chunks if offset <= p < end]
            if not summary_chunks and (data[offset] == Opcode.CHUNK or _frames_chunk(data, offset, check_opcode=False)):
                lost = [offset]  # a chunk whose opcode or framing is damaged
            report.damaged_chunks.extend(f"chunk at byte {p} (unreadable record framing)" for p in lost)
            report.damaged_records.append(f"bytes {offset}-{end} ({error})")
            if resume is None:
                return
            offset = resume
            continue
        if isinstance(record, Chunk):
            try:
                inner = breakup_chunk(record, validate_crc=True)
            except Exception as error:  # bad CRC, bad compression, or records cut short inside
                report.damaged_chunks.append(f"chunk at byte {offset} ({type(error).__name__}: {error})")
                inner = None
            if inner is not None:
                report.intact_chunks += 1
                for item in inner:
                    _account(report, item, messages)
        else:
            _account(report, record, messages)
        offset = next_offset
        if isinstance(record, Footer):
            report.footer_seen = data[offset:offset + len(MCAP_MAGIC)] == MCAP_MAGIC
            return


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
        from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

        store = get_typestore(Stores.EMPTY)
        for schema_id, schema in sorted(self.report.schemas.items()):
            if schema.encoding != "ros2msg":
                continue
            try:
                store.register(get_types_from_msg(schema.data.decode("utf-8"), schema.name))
            except (TypesysError, UnicodeDecodeError) as error:
                topics = sorted(c.topic for c in self.report.channels.values() if c.schema_id == schema_id)
                reason = _parse_error_reason(error)
                raise BagError(
                    f"{self.location.mcap_path}: topic {', '.join(topics) or '(none)'}: the stored schema of "
                    f"{schema.name} does not parse as a ROS 2 message definition ({reason}); exclude the topic "
                    "(--exclude / --topics) or export the others"
                ) from None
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


def _parse_error_reason(error: Exception) -> str:
    """One line from rosbags' parse error ("Could not parse:", the text, the position, the rest)."""
    lines = str(error).strip().splitlines()
    if len(lines) >= 4 and lines[0].startswith("Could not parse"):
        return f"cannot parse at character {lines[2]}: {lines[3]!r}"
    return lines[0] if lines else type(error).__name__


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
        if report.damaged_chunks or report.damaged_records:
            problems.append(f"damaged: {len(report.damaged_chunks)} chunks lost ("
                            + "; ".join(report.damaged_chunks + [f"skipped {r}" for r in report.damaged_records]) + ")")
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
    from rosbags.serde import SerdeError

    msgdef = typestore.get_msgdef(type_name)
    decode = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    try:
        message, end = decode(memoryview(data)[4:], 0, msgdef.cls, typestore)
    except (SerdeError, struct.error, UnicodeDecodeError, ValueError, IndexError) as error:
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
