"""Replaying a bag into the graph: timed (recorded timing scaled by --rate) or lockstep.

Timed: message i goes out at wall time t0 + (log_time_i - log_time_first) / rate, filtered by
topic and by a [start, end] window (seconds from the bag's first message), topics renamed by
remaps, optionally looped. Lockstep (deterministic, no timing at all): the recorded messages of
the consumer's output topics (``wait_for``, e.g. /eva_0/setpoint of the agent under test) are
barriers. The player publishes the recorded inputs in recorded order; when it reaches the
recorded output of slot k it stops and waits until the live consumer has published its own
output for slot k (same ``timeslot`` and ``day``), then continues. So every input the consumer
had seen before deciding slot k in the recording it sees again, and nothing later, and its
outputs can be compared field by field with the recorded ones (``stamp_ns`` ignored: it is the
wall clock of publication; so is ``signature``, which covers it, docs/security.md).

Lockstep orders the messages by the sender's ``stamp_ns`` (every v2g_interfaces message carries
it), not by the recorder's receive time: a reply can reach the recorder before the message that
caused it (two topics, two publishers), and replaying in receive order would then wait for an
output before sending its input. Senders on one machine share a clock, so ``stamp_ns`` order is
causal order; messages with stamp_ns 0 keep their receive time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import yaml

from v2g_ros.bag.qos import qos_from_dict
from v2g_ros.bag.reader import Bag, BagError, decode_cdr, message_fields
from v2g_ros.bag.recorder import message_class

DEFAULT_IGNORED_FIELDS = ("stamp_ns", "signature")


@dataclass(frozen=True)
class PlayItem:
    topic: str  # after remapping
    type_name: str
    log_time_ns: int
    data: bytes
    recorded_topic: str


@dataclass
class PlaySettings:
    rate: float = 1.0
    start_s: float | None = None  # offset from the bag's first message
    end_s: float | None = None
    topics: tuple[str, ...] = ()  # empty: all
    exclude: tuple[str, ...] = ()
    remaps: dict[str, str] = field(default_factory=dict)
    loop: bool = False
    wait_for: tuple[str, ...] = ()  # lockstep output topics (recorded names, before remapping)
    slot_timeout_s: float = 30.0
    match_timeout_s: float = 30.0
    min_subscribers: int = 0  # wait until every replayed topic has this many matched subscribers
    ignored_fields: tuple[str, ...] = DEFAULT_IGNORED_FIELDS
    skip_undecodable: bool = False  # skip (and count) messages the installed types cannot decode, else refuse


def parse_remaps(pairs: list[str]) -> dict[str, str]:
    remaps = {}
    for pair in pairs:
        source, sep, target = pair.partition(":=")
        if not sep or not source or not target:
            raise ValueError(f"remap {pair!r} is not of the form /from:=/to")
        remaps[source] = target
    return remaps


def select_items(bag: Bag, settings: PlaySettings) -> list[PlayItem]:
    """The bag's messages to publish, in log-time order, filtered, windowed and remapped."""
    known = {t.name for t in bag.topics}
    unknown = [t for t in settings.topics + settings.wait_for if t not in known]
    if unknown:
        raise BagError(f"{bag.location.mcap_path}: no topic {', '.join(unknown)} in the bag (it has {', '.join(sorted(known))})")
    first_ns = bag.report.start_ns or 0
    start_ns = None if settings.start_s is None else first_ns + round(settings.start_s * 1e9)
    end_ns = None if settings.end_s is None else first_ns + round(settings.end_s * 1e9) + 1
    wanted = [t for t in (settings.topics or sorted(known)) if t not in settings.exclude]
    wanted = sorted(set(wanted) | set(settings.wait_for))
    return [
        PlayItem(settings.remaps.get(topic, topic), type_name, message.log_time, message.data, topic)
        for topic, type_name, message in bag.iter_raw(wanted, start_ns, end_ns)
    ]


def timed_offsets_s(items: list[PlayItem], rate: float) -> list[float]:
    """Wall-clock offset of each item from the playback start: recorded spacing divided by rate."""
    if rate <= 0:
        raise ValueError(f"--rate must be > 0, got {rate}")
    if not items:
        return []
    first = items[0].log_time_ns
    return [(item.log_time_ns - first) / 1e9 / rate for item in items]


def causal_order(items: list[PlayItem], typestore) -> list[PlayItem]:
    """Items sorted by the sender's stamp_ns (receive time where a message has none); stable."""
    def sent_ns(item: PlayItem) -> int:
        return int(getattr(decode_cdr(typestore, item.data, item.type_name), "stamp_ns", 0) or item.log_time_ns)

    return sorted(items, key=sent_ns)


def slot_key(message) -> tuple[int, int]:
    """(day, timeslot) of a decoded message; every v2g_interfaces message carries the timeslot."""
    return int(getattr(message, "day", 0)), int(message.timeslot)


@dataclass
class LockstepStep:
    day: int
    timeslot: int
    topic: str
    recorded: dict
    live: dict | None = None

    @property
    def equal(self) -> bool:
        return self.live is not None and self.live == self.recorded


@dataclass
class PlayReport:
    published: int = 0
    skipped_undecodable: dict[str, int] = field(default_factory=dict)  # recorded topic -> messages skipped
    loops: int = 0
    timing_errors_s: list[float] = field(default_factory=list)
    steps: list[LockstepStep] = field(default_factory=list)

    @property
    def mismatches(self) -> list[LockstepStep]:
        return [s for s in self.steps if not s.equal]


def publishable_classes(bag: Bag, items: list[PlayItem]) -> dict:
    """The rclpy message class of every type to publish or wait for; BagError if one is not installed."""
    classes = {}
    for item in items:
        if item.type_name in classes:
            continue
        try:
            classes[item.type_name] = message_class(item.type_name)
        except (ImportError, AttributeError, ValueError):
            raise BagError(
                f"{bag.location.mcap_path}: topic {item.recorded_topic} has type {item.type_name}, which is not "
                "installed here, so it cannot be published; exclude it (--exclude) or export it instead"
            ) from None
    return classes


def installed_typestore(bag: Bag, type_names: set[str]):
    """A rosbags typestore of the installed definitions (this workspace's .msg files) of the types
    to publish: what the graph's subscribers will deserialize the bytes with."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from v2g_ros.bag.schema import DefinitionNotFoundError, MessageDefinitionLibrary

    library = MessageDefinitionLibrary()
    store = get_typestore(Stores.EMPTY)
    for type_name in sorted(type_names):
        try:
            store.register(get_types_from_msg(library.full_text(type_name), type_name))
        except DefinitionNotFoundError as error:
            raise BagError(f"{bag.location.mcap_path}: {error}; cannot check the messages before publishing") from None
    return store


def decodable_items(bag: Bag, items: list[PlayItem], skip: bool) -> tuple[list[PlayItem], dict[str, int]]:
    """The items whose bytes decode as the installed message type, and per recorded topic how many
    do not. A bag recorded with another version of a type (or damaged bytes) would otherwise reach
    the subscribers as garbage; unless ``skip``, any such message refuses the replay."""
    store = installed_typestore(bag, {item.type_name for item in items})
    kept, skipped, first_reason = [], {}, {}
    for item in items:
        try:
            decode_cdr(store, item.data, item.type_name)
        except BagError as error:
            skipped[item.recorded_topic] = skipped.get(item.recorded_topic, 0) + 1
            first_reason.setdefault(item.recorded_topic, (item.log_time_ns, str(error)))
            continue
        kept.append(item)
    if skipped and not skip:
        totals = {}
        for item in items:
            totals[item.recorded_topic] = totals.get(item.recorded_topic, 0) + 1
        detail = "; ".join(f"topic {topic}: {count} of {totals[topic]} (first at log time {first_reason[topic][0]} ns: "
                           f"{first_reason[topic][1]})" for topic, count in sorted(skipped.items()))
        raise BagError(f"{bag.location.mcap_path}: messages that do not decode as the installed type: {detail}; "
                       "the bag was recorded with another definition of the type or is damaged. Exclude the topic "
                       "(--exclude) or skip those messages (--skip-undecodable)")
    return kept, skipped


def playable_items(bag: Bag, settings: PlaySettings) -> tuple[list[PlayItem], dict[str, int]]:
    """select_items, checked: every type installed and every message decodable as it (or skipped)."""
    items = select_items(bag, settings)
    publishable_classes(bag, items)
    return decodable_items(bag, items, settings.skip_undecodable)


class BagPlayer:
    """Publishes a bag's messages from one rclpy node (timed or lockstep)."""

    def __init__(self, node, executor, bag: Bag, settings: PlaySettings,
                 checked: tuple[list[PlayItem], dict[str, int]] | None = None):
        self.node = node
        self.executor = executor
        self.bag = bag
        self.settings = settings
        self.items, self.skipped_undecodable = checked or playable_items(bag, settings)
        classes = publishable_classes(bag, self.items)
        qos_by_topic = {t.name: t.offered_qos_profiles for t in bag.topics}
        # The bag's own schemas decode the recorded outputs a lockstep replay compares with.
        self.typestore = bag.typestore() if settings.wait_for else None
        self.publishers = {}
        for item in self.items:
            if item.recorded_topic in settings.wait_for or item.topic in self.publishers:
                continue
            profiles = yaml.safe_load(qos_by_topic.get(item.recorded_topic) or "[]") or [{}]
            self.publishers[item.topic] = node.create_publisher(classes[item.type_name], item.topic,
                                                                qos_from_dict(profiles[0]))
        self._live: dict[tuple[str, int, int], dict] = {}
        # The outputs are subscribed with the QoS their recorded publisher offered, so a
        # transient-local output published before the match still arrives.
        self._subscriptions = {
            topic: node.create_subscription(
                classes[self._type_of(topic)], settings.remaps.get(topic, topic), self._make_output_callback(topic),
                qos_from_dict((yaml.safe_load(qos_by_topic.get(topic) or "[]") or [{}])[0]), raw=True)
            for topic in settings.wait_for
        }

    def _type_of(self, topic: str) -> str:
        return next(t.type_name for t in self.bag.topics if t.name == topic)

    def _make_output_callback(self, recorded_topic: str):
        type_name = self._type_of(recorded_topic)

        def on_output(data: bytes) -> None:
            message = decode_cdr(self.typestore, data, type_name)
            day, slot = slot_key(message)
            self._live.setdefault((recorded_topic, day, slot), message_fields(message, self.settings.ignored_fields))

        return on_output

    def wait_for_matches(self) -> None:
        """Until every publisher has reached the graph's subscribers of its topic and every
        lockstep output topic has a live publisher (the consumer under test)."""
        deadline = time.monotonic() + self.settings.match_timeout_s
        while True:
            missing = [topic for topic, subscription in self._subscriptions.items()
                       if subscription.get_publisher_count() == 0]
            unmatched = [topic for topic, pub in self.publishers.items() if pub.get_subscription_count()
                         < max(self.node.count_subscribers(topic), self.settings.min_subscribers)]
            if not missing and not unmatched:
                return
            if time.monotonic() > deadline:
                raise BagError(f"replay: after {self.settings.match_timeout_s} s still no publisher on "
                               f"{missing} / unmatched subscribers on {unmatched}; is the consumer running "
                               "(same ROS_DOMAIN_ID)?")
            self.executor.spin_once(timeout_sec=0.05)

    def _publish(self, item) -> None:
        """Publish a recorded message; Ctrl-C is an interruption even when it lands inside the publish
        call (rclpy's SIGINT handler invalidates the context before Python raises KeyboardInterrupt)."""
        try:
            self.publishers[item.topic].publish(item.data)
        except Exception:  # rclpy's RCLError "context is invalid"; anything else is re-raised
            if not self.node.context.ok():
                raise KeyboardInterrupt from None
            raise

    def play_timed(self, report: PlayReport) -> None:
        offsets = timed_offsets_s(self.items, self.settings.rate)
        t0 = time.monotonic()
        for item, offset_s in zip(self.items, offsets):
            if item.recorded_topic in self.settings.wait_for:
                continue
            delay_s = t0 + offset_s - time.monotonic()
            if delay_s > 0:
                time.sleep(delay_s)
            self._publish(item)
            report.timing_errors_s.append(time.monotonic() - t0 - offset_s)
            report.published += 1

    def play_lockstep(self, report: PlayReport) -> None:
        inputs_sent: set[tuple[int, int]] = set()
        for item in causal_order(self.items, self.typestore):
            if item.recorded_topic not in self.settings.wait_for:
                self.publishers[item.topic].publish(item.data)
                inputs_sent.add(slot_key(decode_cdr(self.typestore, item.data, item.type_name)))
                report.published += 1
                continue
            recorded = decode_cdr(self.typestore, item.data, item.type_name)
            day, slot = slot_key(recorded)
            step = LockstepStep(day, slot, item.recorded_topic, message_fields(recorded, self.settings.ignored_fields))
            key = (item.recorded_topic, day, slot)
            deadline = time.monotonic() + self.settings.slot_timeout_s
            while key not in self._live:
                if time.monotonic() > deadline:
                    report.steps.append(step)
                    hint = "" if (day, slot) in inputs_sent else (
                        f"; the bag holds no input of day {day} slot {slot} before this output: the recorder missed "
                        "it (a reliable keep-last-1 publisher replaces samples a slow reader has not taken) or the "
                        "--start-s window cut it off")
                    raise BagError(f"replay --lockstep: no {item.recorded_topic} for day {day} slot {slot} within "
                                   f"{self.settings.slot_timeout_s} s; the consumer stopped or ignores the inputs{hint}")
                self.executor.spin_once(timeout_sec=0.05)
            step.live = self._live[key]
            report.steps.append(step)

    def play(self) -> PlayReport:
        """Lockstep once, or timed once (again and again with --loop, until Ctrl-C)."""
        report = PlayReport(skipped_undecodable=dict(self.skipped_undecodable))
        self.wait_for_matches()
        if self.settings.wait_for:
            self.play_lockstep(report)
            report.loops = 1
        else:
            while True:
                self.play_timed(report)
                report.loops += 1
                if not self.settings.loop:
                    break
        self.wait_for_acks()
        return report

    def wait_for_acks(self) -> None:
        """Reliable delivery ends with the readers' acks: leaving earlier drops the last messages."""
        from rclpy.duration import Duration

        for publisher in self.publishers.values():
            publisher.wait_for_all_acked(Duration(seconds=self.settings.match_timeout_s))


def run_player(bag: Bag, settings: PlaySettings, ros_args: list[str] | None = None,
               node_name: str = "player") -> PlayReport:
    """Create a node, replay, shut down (also when interrupted)."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    if settings.loop and settings.wait_for:
        raise ValueError("--loop and lockstep (--wait-for) exclude each other: a lockstep replay is one pass")
    checked = playable_items(bag, settings)  # fail before any ROS set-up
    if settings.wait_for:
        bag.typestore()
    rclpy.init(args=ros_args)
    node = rclpy.create_node(node_name, start_parameter_services=False)
    executor = EventsExecutor()
    executor.add_node(node)
    try:
        return BagPlayer(node, executor, bag, settings, checked).play()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
