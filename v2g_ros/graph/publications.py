"""What a node process published, per topic: the numbers a recording of the day is checked against.

run_node (graph/run.py) counts every rclpy Publisher.publish call of its process (one counter per
topic, whatever node published) and, once the day is done, publishes one NodeDiagnostics on
/diagnostics from its parameter node with a counter "published <topic>" per topic (the message
itself not included). It then spins until every one of its publishers' messages is acknowledged by
every matched reader (a recorder that is slow to take the last ones still gets them), at most
run.FLUSH_MAX_AFTER_DAY_S.
"""

from __future__ import annotations

from collections import Counter

PUBLISHED_PREFIX = "published "


class PublicationCounter:
    def __init__(self):
        self.per_topic: Counter[str] = Counter()
        self._publishers: dict[int, tuple[object, str]] = {}  # id -> (publisher, topic name)

    def install(self) -> None:
        """Count every Publisher.publish of this process from now on (once per process)."""
        from rclpy.publisher import Publisher

        publish = Publisher.publish
        publishers, per_topic = self._publishers, self.per_topic

        def counted_publish(publisher, msg) -> None:
            publish(publisher, msg)
            entry = publishers.get(id(publisher))
            if entry is None:
                entry = publishers[id(publisher)] = (publisher, publisher.topic_name)
            per_topic[entry[1]] += 1

        Publisher.publish = counted_publish

    def all_acknowledged(self) -> bool:
        """Every matched reader acknowledged every message this process published."""
        from rclpy.duration import Duration

        return all(publisher.wait_for_all_acked(Duration(seconds=0)) for publisher, _ in self._publishers.values())

    def diagnostics_message(self, sender: str, timeslot: int):
        """The NodeDiagnostics of the counts: counter "published <topic>" per topic."""
        from v2g_interfaces.msg import NodeDiagnostics

        from v2g_ros.graph.messages import now_ns

        msg = NodeDiagnostics()
        msg.timeslot, msg.stamp_ns, msg.sender = int(timeslot), now_ns(), sender
        msg.level = NodeDiagnostics.LEVEL_OK
        msg.message = "messages published by this process, per topic"
        topics = sorted(self.per_topic)
        msg.counter_names = [f"{PUBLISHED_PREFIX}{t}" for t in topics]
        msg.counter_values = [self.per_topic[t] for t in topics]
        return msg


def published_counts(diagnostics_messages) -> Counter:
    """The sum over processes of the published counts in these NodeDiagnostics (others ignored)."""
    total: Counter[str] = Counter()
    for msg in diagnostics_messages:
        for name, value in zip(msg.counter_names, msg.counter_values):
            if name.startswith(PUBLISHED_PREFIX):
                total[name[len(PUBLISHED_PREFIX):]] += int(value)
    return total
