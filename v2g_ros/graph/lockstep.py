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

from v2g_ros.core.safety import DEFAULT_TOLERANCE_KW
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


# A setpoint further than this from its projection was changed by it: a violation (the tolerance
# of the projection itself, core safety.project_eva_power).
VIOLATION_TOLERANCE_KW = DEFAULT_TOLERANCE_KW


class SetpointGate:
    """One EVA's slot k: pairs its setpoint (the agent's unprojected EvaSetpoint(k), or the
    allocator's hold) with the DSO's projected budget for k, whichever reaches the allocator first.

    The two come from different writers (the agent, the DSO), and DDS orders messages per writer
    only: the DSO can receive the agent's setpoint, project it and have its budget reach the
    allocator before the agent's own copy does. The allocation waits until both are in (`ready`);
    the EVA state then reports the setpoint and a violation judged on it, never the budget in its
    place. Each slot takes one setpoint and one budget for that timeslot: other slots are stale or
    future, second copies duplicates.
    """

    def __init__(self):
        self.timeslot: int | None = None
        self.setpoint_kw: float | None = None
        self.held = False  # the setpoint is the allocator's hold (its agent was silent)
        self.budget_kw: float | None = None
        self.unseen = False  # the setpoint never came (given up on): the budget stands in for it
        self.taken = False

    def open(self, timeslot: int) -> None:
        if self.timeslot is not None and timeslot <= self.timeslot:
            raise ValueError(f"slot {timeslot} opened after slot {self.timeslot}: timeslots only increase")
        self.timeslot, self.setpoint_kw, self.held, self.budget_kw = timeslot, None, False, None
        self.unseen = self.taken = False

    def _check(self, timeslot: int, known: float | None) -> Rejection | None:
        if self.timeslot is None or timeslot > self.timeslot:
            return Rejection.FUTURE
        if timeslot < self.timeslot:
            return Rejection.STALE
        return None if known is None else Rejection.DUPLICATE

    def offer_setpoint(self, timeslot: int, power_kw: float, held: bool = False) -> Rejection | None:
        """Accept (None) or reject the slot's setpoint; a rejection changes nothing."""
        if self.unseen and timeslot == self.timeslot:
            return Rejection.STALE  # given up on: the slot's allocation started without it
        rejection = self._check(timeslot, self.setpoint_kw)
        if rejection is None:
            self.setpoint_kw, self.held = float(power_kw), held
        return rejection

    def offer_budget(self, timeslot: int, budget_kw: float) -> Rejection | None:
        rejection = self._check(timeslot, self.budget_kw)
        if rejection is None:
            self.budget_kw = float(budget_kw)
        return rejection

    def give_up_setpoint(self) -> None:
        """The budget is in but the setpoint the DSO projected never reached this node (its agent
        died after sending it): the budget stands in for it, flagged `unseen`."""
        if self.budget_kw is None or self.setpoint_kw is not None:
            raise ValueError("give_up_setpoint: only when the budget is in and the setpoint is not")
        self.setpoint_kw, self.unseen = self.budget_kw, True

    @property
    def ready(self) -> bool:
        return not self.taken and self.setpoint_kw is not None and self.budget_kw is not None

    def take(self) -> tuple[float, float, bool]:
        """(setpoint_kw, budget_kw, violation) once ready; the slot's allocation starts."""
        if not self.ready:
            raise ValueError(f"slot {self.timeslot}: setpoint {self.setpoint_kw}, budget {self.budget_kw}: not ready")
        self.taken = True
        return self.setpoint_kw, self.budget_kw, abs(self.setpoint_kw - self.budget_kw) > VIOLATION_TOLERANCE_KW
