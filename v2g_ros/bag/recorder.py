"""The bag recorder: raw rclpy subscriptions written straight into a rosbag2 MCAP bag.

Topics are the ones asked for, or by default every topic of ours (type in package v2g_interfaces)
discovered from the graph, re-checked every ``discovery_period_s`` so late publishers are picked up
(a few new subscriptions per check, so no callback blocks the executor for long). With a topic plan
(``planned``: the graph's topics, v2g_ros.graph.topics.graph_topic_plan, given by `v2g bringup
--record`) every planned topic is subscribed before the recorder reports ready (RECORDER_READY), so
the graph started after that never publishes before the recorder's readers exist; a second line
(RECORDER_MATCHED) says when every planned topic has a matched publisher.
Subscriptions are ``raw=True``: the CDR bytes go to the writer without a decode, onto a queue that a
sender thread hands in batches to a writer process (MCAP encoding, chunk compression and file writes
never stall the executor and do not compete for its interpreter, so the DDS readers are emptied
while a chunk is flushed). QoS follows rosbag2's adaptation to the publishers' offers
(reliable unless a publisher is best effort, transient local when every publisher is), with a deep
keep-last queue so bursts are not dropped. The writer ends a chunk and hands it to the OS at least
every ``flush_period_s``; SIGINT / SIGTERM close the bag (summary, index, metadata.yaml). A SIGKILL
of the recorder alone closes the pipe and the writer process closes the bag with what it got; after
a SIGKILL of both (the process group) everything flushed stays readable and ``v2g bag reindex``
completes the bag.
"""

from __future__ import annotations

import importlib
import pickle
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from v2g_ros.bag.qos import qos_to_dict
from v2g_ros.bag.schema import OWN_INTERFACE_PACKAGE, canonical_type_name
from v2g_ros.bag.writer import BagWriter, TopicSpec

DEFAULT_QUEUE_DEPTH = 10_000  # messages per topic the reader may hold while the writer catches up
RECORDER_READY = "recording into"  # logged once every planned topic is subscribed
RECORDER_MATCHED = "matched a publisher on every planned topic"
NEW_SUBSCRIPTIONS_PER_CHECK = 16  # discovered topics subscribed per discovery callback
MATCH_CHECK_PERIOD_S = 0.2
WRITE_PERIOD_S = 0.02  # the sender thread's batch period


def message_class(type_name: str):
    """The generated Python class of 'pkg/msg/Type' (the type support a raw subscription needs)."""
    package, _, short_name = canonical_type_name(type_name).split("/")
    return getattr(importlib.import_module(f"{package}.msg"), short_name)


@dataclass
class RecorderSettings:
    bag_dir: Path
    topics: tuple[str, ...] = ()  # empty: every topic whose type is in v2g_interfaces
    exclude: tuple[str, ...] = ()
    queue_depth: int = DEFAULT_QUEUE_DEPTH
    discovery_period_s: float = 0.5
    flush_period_s: float = 1.0
    chunk_size_bytes: int = 768 * 1024
    compression: str = "zstd"
    max_messages: int = 0  # stop after this many (0: record until stopped)
    planned: tuple = ()  # (topic, type name, the writers' QoS) subscribed at start (topics.graph_topic_plan)


@dataclass
class RecordingStats:
    received: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)


def subscription_qos(offers, depth: int):
    """rosbag2's adapt-request-to-offers: a QoS every offered profile (the publishers') matches."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    transient = bool(offers) and all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
    )


_FLUSH = object()  # sender-thread command: end the chunk in progress
_STOP = object()  # sender-thread command: send what is left and close the bag
FRAME_HEADER = struct.Struct("<IqI")  # per message in a data frame: topic id, log time ns, length
_DATA, _TOPIC, _FLUSH_TAG, _CLOSE, _OPENED, _FAILED = b"D", b"T", b"F", b"C", b"K", b"E"


def _writer_process(conn, bag_dir: str, chunk_size_bytes: int, compression: str) -> None:
    """The bag's file side, in a process of its own (its own GIL, the other core): frames from the
    recorder's pipe in order; a closed pipe (the recorder gone, even by SIGKILL) closes the bag too."""
    import pickle
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C: the recorder decides when to close
    try:
        writer = BagWriter(Path(bag_dir), chunk_size_bytes=chunk_size_bytes, compression=compression).open()
    except Exception as error:  # reported to the recorder, which raises it
        conn.send_bytes(_FAILED + pickle.dumps(error))
        return
    conn.send_bytes(_OPENED)
    names: list[str] = []  # topic id -> name
    custom_data = None
    unpack, header_size = FRAME_HEADER.unpack_from, FRAME_HEADER.size
    while True:
        try:
            frame = conn.recv_bytes()
        except EOFError:
            break
        tag, body = frame[:1], memoryview(frame)[1:]
        if tag == _DATA:
            offset = 0
            while offset < len(body):
                topic_id, log_time_ns, size = unpack(body, offset)
                offset += header_size
                writer.write(names[topic_id], bytes(body[offset:offset + size]), log_time_ns=log_time_ns)
                offset += size
        elif tag == _TOPIC:
            spec = pickle.loads(body)
            names.append(spec.name)
            writer.add_topic(spec)
        elif tag == _FLUSH_TAG:
            writer.flush()
        elif tag == _CLOSE:
            custom_data = pickle.loads(body)
            break
    writer.close(custom_data=custom_data)


class BagRecorder:
    """Owns the rclpy node side of recording; a writer process owns the file side.

    The subscription callbacks only append (topic id, bytes, log time) to a deque; a sender thread
    packs what is there every WRITE_PERIOD_S into one frame for the writer process (one pipe write:
    the GIL is released while it goes), so this process's interpreter spends its time taking
    messages and the MCAP encoding and compression run in parallel.
    """

    def __init__(self, node, settings: RecorderSettings):
        import multiprocessing

        self.node = node
        self.settings = settings
        self.bag_dir = Path(settings.bag_dir)
        context = multiprocessing.get_context("spawn")  # no fork of a process that runs DDS threads
        self._conn, child_conn = context.Pipe()
        self._writer_process = context.Process(
            target=_writer_process, name="bag-writer", daemon=False,
            args=(child_conn, str(self.bag_dir), settings.chunk_size_bytes, settings.compression))
        self._writer_process.start()
        child_conn.close()
        reply = self._conn.recv_bytes()
        if reply[:1] == _FAILED:
            self._writer_process.join()
            raise pickle.loads(reply[1:])
        self.stats = RecordingStats()
        self._subscriptions = {}
        self._topic_ids: dict[str, int] = {}
        self._pending: deque = deque()
        self._sender = threading.Thread(target=self._send_loop, name="bag-sender", daemon=True)
        self._sender.start()
        self.done = False
        for topic, type_name, writer_qos in settings.planned:
            if self.wanted(topic, type_name):
                self.subscribe(topic, type_name, (writer_qos,), "")
        self._unmatched = sorted(self._subscriptions)
        self._match_timer = node.create_timer(MATCH_CHECK_PERIOD_S, self.check_matched) if self._unmatched else None
        self.discover()
        self._discovery_timer = node.create_timer(settings.discovery_period_s, self.discover)
        self._flush_timer = node.create_timer(settings.flush_period_s, lambda: self._pending.append(_FLUSH))

    def _send_loop(self) -> None:
        # Wakes every WRITE_PERIOD_S and sends all that is queued as one frame: a wake-up per message
        # would hand the GIL back and forth with the executor thread on every message of a burst.
        pending, send, pack = self._pending, self._conn.send_bytes, FRAME_HEADER.pack
        while True:
            time.sleep(WRITE_PERIOD_S)
            parts = [_DATA]
            for _ in range(len(pending)):
                item = pending.popleft()
                if isinstance(item, tuple):
                    topic_id, data, log_time_ns = item
                    parts += (pack(topic_id, log_time_ns, len(data)), data)
                    continue
                if len(parts) > 1:  # the messages before a command go first
                    send(b"".join(parts))
                    parts = [_DATA]
                if item is _STOP:
                    send(_CLOSE + pickle.dumps({"recorder": "v2g_ros", "topics_requested": ",".join(self.settings.topics)}))
                    return
                send(_FLUSH_TAG if item is _FLUSH else _TOPIC + pickle.dumps(item))
            if len(parts) > 1:
                send(b"".join(parts))

    def wanted(self, topic: str, type_name: str) -> bool:
        if topic in self.settings.exclude:
            return False
        if self.settings.topics:
            return topic in self.settings.topics
        return type_name.split("/")[0] == OWN_INTERFACE_PACKAGE

    def discover(self) -> None:
        created = 0
        for topic, types in self.node.get_topic_names_and_types():
            if created >= NEW_SUBSCRIPTIONS_PER_CHECK:
                return  # the rest at the next check: this callback stays short
            if topic in self._subscriptions or len(types) != 1 or not self.wanted(topic, types[0]):
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            type_hash = str(infos[0].topic_type_hash)
            self.subscribe(topic, types[0], tuple(info.qos_profile for info in infos),
                           type_hash if type_hash.startswith("RIHS01_") else "")
            created += 1

    def subscribe(self, topic: str, type_name: str, offered_qos: tuple, type_hash: str) -> None:
        """Record topic: its bag entry (the offered QoS profiles) and a raw subscription that matches them."""
        self._pending.append(TopicSpec(name=topic, type_name=type_name,
                                       offered_qos_profiles=tuple(qos_to_dict(q) for q in offered_qos),
                                       type_hash=type_hash))
        self._topic_ids[topic] = len(self._topic_ids)
        self.stats.per_topic[topic] = 0
        self._subscriptions[topic] = self.node.create_subscription(
            message_class(type_name), topic, self._make_callback(topic),
            subscription_qos(offered_qos, self.settings.queue_depth), raw=True,
        )
        self.node.get_logger().info(f"recording {topic} [{type_name}]")

    def check_matched(self) -> None:
        """Log RECORDER_MATCHED once every planned topic has matched a publisher. A topic whose message
        arrived has matched one, also when its publisher has gone since (a short day under load ends
        before the graph cache shows every publisher)."""
        per_topic = self.stats.per_topic
        self._unmatched = [t for t in self._unmatched
                           if per_topic[t] == 0 and self._subscriptions[t].get_publisher_count() == 0]
        if not self._unmatched:
            self._match_timer.cancel()
            self.node.get_logger().info(f"{RECORDER_MATCHED} ({len(self.settings.planned)} topics)")

    def _make_callback(self, topic: str):
        append, time_ns, stats, max_messages = self._pending.append, time.time_ns, self.stats, self.settings.max_messages
        per_topic, topic_id = stats.per_topic, self._topic_ids[topic]

        def on_message(data: bytes) -> None:
            if self.done:
                return
            # EventsExecutor passes no MessageInfo (and the executors that do are ~15x slower
            # here), so log time = publish time = arrival in this callback, sequence 0.
            append((topic_id, data, time_ns()))
            stats.received += 1
            per_topic[topic] += 1
            if max_messages and stats.received >= max_messages:
                self.done = True

        return on_message

    def close(self) -> None:
        """Send what is left, then wait for the writer process to close the bag."""
        self.done = True
        self._pending.append(_STOP)
        self._sender.join()
        self._conn.close()
        self._writer_process.join()


def run_recorder(settings: RecorderSettings, ros_args: list[str] | None = None, node_name: str = "recorder") -> int:
    """Record until SIGINT / SIGTERM (or max_messages); always close the bag. Returns an exit code."""
    from v2g_ros.graph.entry import stoppable_node

    with stoppable_node(node_name, ros_args) as (node, executor, stop):
        recorder = None
        try:
            recorder = BagRecorder(node, settings)
            node.get_logger().info(f"{RECORDER_READY} {recorder.bag_dir}: {len(recorder.stats.per_topic)} topics "
                                   "subscribed, more as they are discovered")
            while not stop.requested and not recorder.done:
                executor.spin_once(timeout_sec=0.1)
        finally:
            if recorder is not None:
                recorder.close()
                node.get_logger().info(
                    f"closed {recorder.bag_dir}: {recorder.stats.received} messages on "
                    f"{len(recorder.stats.per_topic)} topics"
                )
    return 0
