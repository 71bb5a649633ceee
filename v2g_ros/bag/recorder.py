"""The bag recorder: raw rclpy subscriptions written straight into a rosbag2 MCAP bag.

Topics are the ones asked for, or by default every topic of ours (type in package v2g_interfaces)
discovered from the graph, re-checked every ``discovery_period_s`` so late publishers are picked up
(a few new subscriptions per check, so no callback blocks the executor for long). With a topic plan
(``planned``: the graph's topics, v2g_ros.graph.topics.graph_topic_plan, given by `v2g bringup
--record`) every planned topic is subscribed before the recorder reports ready (RECORDER_READY), so
the graph started after that never publishes before the recorder's readers exist; a second line
(RECORDER_MATCHED) says when every planned topic has a matched publisher.
Subscriptions are ``raw=True``: the CDR bytes go to the writer without a decode, onto a queue that a
writer thread drains (chunk compression and file writes never stall the executor, so the DDS readers
are emptied while a chunk is flushed). QoS follows rosbag2's adaptation to the publishers' offers
(reliable unless a publisher is best effort, transient local when every publisher is), with a deep
keep-last queue so bursts are not dropped. The writer ends a chunk and hands it to the OS at least
every ``flush_period_s``; SIGINT / SIGTERM close the bag (summary, index, metadata.yaml), and after
a SIGKILL everything flushed stays readable and ``v2g bag reindex`` completes the bag.
"""

from __future__ import annotations

import importlib
import queue
import threading
import time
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
WRITE_PERIOD_S = 0.02  # the writer thread's batch period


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


_FLUSH = object()  # writer-thread command: end the chunk in progress
_STOP = object()  # writer-thread command: drain and stop


class BagRecorder:
    """Owns the rclpy node side of recording; a writer thread owns the file side."""

    def __init__(self, node, settings: RecorderSettings):
        self.node = node
        self.settings = settings
        self.writer = BagWriter(Path(settings.bag_dir), chunk_size_bytes=settings.chunk_size_bytes,
                                compression=settings.compression).open()
        self.stats = RecordingStats()
        self._subscriptions = {}
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._writer_thread = threading.Thread(target=self._write_loop, name="bag-writer", daemon=True)
        self._writer_thread.start()
        self.done = False
        for topic, type_name, writer_qos in settings.planned:
            if self.wanted(topic, type_name):
                self.subscribe(topic, type_name, (writer_qos,), "")
        self._unmatched = sorted(self._subscriptions)
        self._match_timer = node.create_timer(MATCH_CHECK_PERIOD_S, self.check_matched) if self._unmatched else None
        self.discover()
        self._discovery_timer = node.create_timer(settings.discovery_period_s, self.discover)
        self._flush_timer = node.create_timer(settings.flush_period_s, lambda: self._queue.put(_FLUSH))

    def _write_loop(self) -> None:
        # Wakes every WRITE_PERIOD_S and writes all that is queued: a wake-up per message would hand
        # the GIL back and forth with the executor thread on every message of a burst.
        get = self._queue.get_nowait
        while True:
            time.sleep(WRITE_PERIOD_S)
            while True:
                try:
                    item = get()
                except queue.Empty:
                    break
                if item is _STOP:
                    return
                if item is _FLUSH:
                    self.writer.flush()
                elif isinstance(item, TopicSpec):
                    self.writer.add_topic(item)
                else:
                    topic, data, log_time_ns = item
                    self.writer.write(topic, data, log_time_ns=log_time_ns)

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
        self._queue.put(TopicSpec(name=topic, type_name=type_name,
                                  offered_qos_profiles=tuple(qos_to_dict(q) for q in offered_qos), type_hash=type_hash))
        self.stats.per_topic[topic] = 0
        self._subscriptions[topic] = self.node.create_subscription(
            message_class(type_name), topic, self._make_callback(topic),
            subscription_qos(offered_qos, self.settings.queue_depth), raw=True,
        )

    def check_matched(self) -> None:
        """Log RECORDER_MATCHED once every planned topic has matched a publisher."""
        self._unmatched = [t for t in self._unmatched if self._subscriptions[t].get_publisher_count() == 0]
        if not self._unmatched:
            self._match_timer.cancel()
            self.node.get_logger().info(f"{RECORDER_MATCHED} ({len(self.settings.planned)} topics)")

    def _make_callback(self, topic: str):
        put, time_ns, stats, max_messages = self._queue.put, time.time_ns, self.stats, self.settings.max_messages
        per_topic = stats.per_topic

        def on_message(data: bytes) -> None:
            if self.done:
                return
            # EventsExecutor passes no MessageInfo (and the executors that do are ~15x slower
            # here), so log time = publish time = arrival in this callback, sequence 0.
            put((topic, data, time_ns()))
            stats.received += 1
            per_topic[topic] += 1
            if max_messages and stats.received >= max_messages:
                self.done = True

        return on_message

    def close(self) -> None:
        self.done = True
        self._queue.put(_STOP)
        self._writer_thread.join()
        self.writer.close(custom_data={"recorder": "v2g_ros", "topics_requested": ",".join(self.settings.topics)})


def run_recorder(settings: RecorderSettings, ros_args: list[str] | None = None, node_name: str = "recorder") -> int:
    """Record until SIGINT / SIGTERM (or max_messages); always close the bag. Returns an exit code."""
    from v2g_ros.graph.entry import stoppable_node

    with stoppable_node(node_name, ros_args) as (node, executor, stop):
        recorder = None
        try:
            recorder = BagRecorder(node, settings)
            node.get_logger().info(f"{RECORDER_READY} {recorder.writer.bag_dir}: {len(recorder.stats.per_topic)} topics "
                                   "subscribed, more as they are discovered")
            while not stop.requested and not recorder.done:
                executor.spin_once(timeout_sec=0.1)
        finally:
            if recorder is not None:
                recorder.close()
                node.get_logger().info(
                    f"closed {recorder.writer.bag_dir}: {recorder.stats.received} messages on "
                    f"{len(recorder.stats.per_topic)} topics"
                )
    return 0
