"""QoS profiles as rosbag2 (metadata version 9) serialises them.

rosbag2 stores, per topic, the QoS profiles its publishers offered: in the MCAP channel metadata
key ``offered_qos_profiles`` as a YAML string, and in metadata.yaml as the same list inline
(rosbag2_storage qos.cpp / yaml.hpp). Version 9 writes each policy as its lower-case name
("keep_last", "reliable", "volatile", "automatic") and durations as sec/nsec, infinite being
2**63 - 1 ns (RMW_DURATION_INFINITE) = sec 9223372036, nsec 854775807.
"""

from __future__ import annotations

import yaml

INFINITE_DURATION_NS = 2**63 - 1
# Replay depth when a recorded profile carries no usable history (publisher info reports
# "unknown", 0). Deep even for the graph's transient-local depth-1 topics: a reliable keep-last-1
# writer may overwrite a sample before a reader took it, and the player publishes a slot's
# messages back to back; it waits for its subscribers to match first, so no late joiner needs
# the "latest value only" semantics.
REPLAY_DEFAULT_DEPTH = 1000


def _duration(nanoseconds: int) -> dict:
    return {"sec": int(nanoseconds // 1_000_000_000), "nsec": int(nanoseconds % 1_000_000_000)}


def _nanoseconds(value: dict) -> int:
    return int(value["sec"]) * 1_000_000_000 + int(value["nsec"])


def qos_to_dict(qos_profile) -> dict:
    """An rclpy QoSProfile as rosbag2's version-9 mapping (key order as rosbag2 writes it)."""
    return {
        "history": qos_profile.history.name.lower(),
        "depth": int(qos_profile.depth),
        "reliability": qos_profile.reliability.name.lower(),
        "durability": qos_profile.durability.name.lower(),
        "deadline": _duration(qos_profile.deadline.nanoseconds),
        "lifespan": _duration(qos_profile.lifespan.nanoseconds),
        "liveliness": qos_profile.liveliness.name.lower(),
        "liveliness_lease_duration": _duration(qos_profile.liveliness_lease_duration.nanoseconds),
        "avoid_ros_namespace_conventions": bool(qos_profile.avoid_ros_namespace_conventions),
    }


# libyaml's emitter when PyYAML has it: the pure-Python one took ~20 s for the metadata of a
# 548-topic bag (each topic's QoS profiles), which kept the recorder from closing in time.
SAFE_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def qos_yaml(profiles: list[dict]) -> str:
    """The channel-metadata string: a YAML block sequence, empty string for no profiles."""
    if not profiles:
        return ""
    return yaml.dump(profiles, Dumper=SAFE_DUMPER, sort_keys=False, default_flow_style=False)


def qos_from_dict(profile: dict):
    """A recorded profile as the rclpy QoSProfile the player offers when it republishes."""
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

    def policy(enum, key: str, default):
        try:
            return enum[str(profile.get(key, default.name)).upper()]
        except KeyError:
            return default

    history = policy(HistoryPolicy, "history", HistoryPolicy.KEEP_LAST)
    durability = policy(DurabilityPolicy, "durability", DurabilityPolicy.VOLATILE)
    depth = int(profile.get("depth", 0))
    if history not in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL) or depth <= 0:
        history = HistoryPolicy.KEEP_LAST
        depth = REPLAY_DEFAULT_DEPTH
    kwargs = {
        "history": history,
        "depth": depth,
        "reliability": policy(ReliabilityPolicy, "reliability", ReliabilityPolicy.RELIABLE),
        "durability": durability,
        "liveliness": policy(LivelinessPolicy, "liveliness", LivelinessPolicy.AUTOMATIC),
    }
    for key in ("deadline", "lifespan", "liveliness_lease_duration"):
        if key in profile and _nanoseconds(profile[key]) < INFINITE_DURATION_NS:
            kwargs[key] = Duration(nanoseconds=_nanoseconds(profile[key]))
    return QoSProfile(**kwargs)
