"""Lockstep bookkeeping of the graph: which replies a node still waits for in the current slot.

A SlotCollector is told the timeslot it is collecting and the senders it expects. Each offered
(sender, timeslot) pair is accepted once; a second copy of an accepted pair is a duplicate whenever
it comes (also after the collector moved on to later slots: the classification never depends on
how late a copy is delivered), any other earlier slot is stale, a later slot a future message, an
unexpected sender unknown. The node decides what "complete" and
"timed out" mean for its slot: collectors never look at a clock, so correctness never depends on
wall-clock sleeps; timeouts (ROS timers in the nodes) only end waits for senders that failed.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Hashable, Iterable

from v2g_ros.graph.validation import Rejection


class SlotCollector:
    """Collects one payload per expected sender for the current timeslot."""

    def __init__(self, expected: Iterable[Hashable]):
        self.expected = frozenset(expected)
        self.timeslot: int | None = None
        self.closed = False
        self.received: dict[Hashable, object] = {}
        # Per sender the timeslots (>= 0) accepted so far, as bits of one int: tells a late copy of
        # an accepted reply (duplicate) from a reply for a slot that was never received (stale).
        self._accepted_slots: dict[Hashable, int] = {}

    def open(self, timeslot: int) -> None:
        """Start collecting `timeslot`; whatever was received for the previous slot is dropped."""
        if self.timeslot is not None and timeslot <= self.timeslot:
            raise ValueError(f"slot {timeslot} opened after slot {self.timeslot}: timeslots only increase")
        self.timeslot = timeslot
        self.closed = False
        self.received = {}

    def close(self) -> None:
        """Stop collecting the current slot (complete or timed out): later replies for it are late."""
        self.closed = True

    def offer(self, sender: Hashable, timeslot: int, payload: object = None) -> Rejection | None:
        """Accept (None) or reject one reply; a rejected reply leaves the collector unchanged."""
        if sender not in self.expected:
            return Rejection.UNKNOWN_SENDER
        if self.timeslot is None or timeslot > self.timeslot:
            return Rejection.FUTURE
        if timeslot >= 0 and (self._accepted_slots.get(sender, 0) >> timeslot) & 1:
            return Rejection.DUPLICATE
        if timeslot < self.timeslot or self.closed:
            return Rejection.STALE  # an earlier slot, or the current one after its collection closed
        self.received[sender] = payload
        if timeslot >= 0:
            self._accepted_slots[sender] = self._accepted_slots.get(sender, 0) | (1 << timeslot)
        return None

    @property
    def complete(self) -> bool:
        return len(self.received) == len(self.expected)

    def missing(self) -> list:
        return sorted(self.expected - self.received.keys())


class Diagnostics:
    """Named event counters of one node, published as NodeDiagnostics."""

    def __init__(self, names: Iterable[str] = ()):
        self.counters: Counter[str] = Counter({name: 0 for name in names})
        for rejection in Rejection:
            self.counters.setdefault(rejection.value, 0)

    def count(self, name: str | Rejection, amount: int = 1) -> bool:
        """Add to a counter; True when this was its first event (the node logs the first of a kind)."""
        key = name.value if isinstance(name, Rejection) else name
        first = self.counters[key] == 0
        self.counters[key] += amount
        return first

    @property
    def rejected_total(self) -> int:
        return sum(self.counters[r.value] for r in Rejection)

    def as_lists(self) -> tuple[list[str], list[int]]:
        names = sorted(self.counters)
        return names, [int(self.counters[name]) for name in names]
