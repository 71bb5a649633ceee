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
from dataclasses import dataclass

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


@dataclass(frozen=True)
class SlotBudget:
    """One EVA's entries of the DSO's budget GridState(k): the single source of its EvaState(k)."""

    budget_kw: float  # the projected power the allocator splits over its EVs
    setpoint_kw: float  # the setpoint the DSO projected (its stand-in when none came)
    sender: str  # whose setpoint it was: the agent, the allocator (a hold), "" (none came)
    violation: bool  # the projection changed it (core safety.project_eva_power raw_violation)


class SetpointGate:
    """One EVA's slot k at its allocator: the DSO's opening, the agent's setpoint or the allocator's
    hold, and the DSO's budget for k.

    The budget alone starts the allocation and carries what the EVA state reports (SlotBudget: the
    setpoint the DSO projected, whose it was, the DSO's violation flag), so the arrival order of the
    agent's setpoint and the budget (two writers, which DDS does not order) changes nothing. The
    agent's setpoint only tells the allocator its agent is alive: no hold is needed for the slot.

    Timeslots are classified as SlotCollector does: a second copy of an accepted message is a
    duplicate however late it comes, a later slot is future. An agent setpoint is accepted once per
    slot while the slot has neither a hold nor a budget, or whenever the slot's budget says the DSO
    projected the agent's setpoint (this copy was merely slower to reach the allocator); otherwise
    it is stale (its slot ran on a hold or without it).
    """

    def __init__(self, agent_name: str):
        self.agent_name = agent_name
        self.timeslot: int | None = None
        self.opened = False  # the DSO's GridState(k, OPEN) without a budget came
        self.held = False  # the allocator published a hold for the slot
        self.budget: SlotBudget | None = None
        self.taken = False
        self._setpoint_slots: set[int] = set()  # slots whose agent setpoint was accepted
        self._budget_slots: set[int] = set()
        self._projected_agent_slots: set[int] = set()  # slots whose budget projected the agent's setpoint

    def open(self, timeslot: int) -> None:
        if self.timeslot is not None and timeslot <= self.timeslot:
            raise ValueError(f"slot {timeslot} opened after slot {self.timeslot}: timeslots only increase")
        self.timeslot, self.opened, self.held, self.budget, self.taken = timeslot, False, False, None, False

    def _future(self, timeslot: int) -> bool:
        return self.timeslot is None or timeslot > self.timeslot

    def offer_open(self, timeslot: int) -> bool:
        """The DSO opened `timeslot`: True the first time for the current slot (start the agent's wait)."""
        if timeslot != self.timeslot or self.opened:
            return False
        self.opened = True
        return True

    def offer_setpoint(self, timeslot: int) -> Rejection | None:
        """Accept (None) or reject the agent's EvaSetpoint(timeslot); a rejection changes nothing."""
        if self._future(timeslot):
            return Rejection.FUTURE
        if timeslot in self._setpoint_slots:
            return Rejection.DUPLICATE
        current_and_waited_for = timeslot == self.timeslot and not self.held and self.budget is None
        if not (current_and_waited_for or timeslot in self._projected_agent_slots):
            return Rejection.STALE
        self._setpoint_slots.add(timeslot)
        return None

    @property
    def setpoint_seen(self) -> bool:
        """The current slot has its agent's setpoint or a hold: no (further) hold is needed."""
        return self.held or self.timeslot in self._setpoint_slots

    def hold(self) -> None:
        """The allocator published a hold for the current slot (its agent was silent)."""
        if self.setpoint_seen or self.budget is not None:
            raise ValueError(f"slot {self.timeslot}: a hold only while neither a setpoint nor the budget is in")
        self.held = True

    def offer_budget(self, timeslot: int, budget: SlotBudget) -> Rejection | None:
        """Accept (None) or reject the DSO's budget for `timeslot`; a rejection changes nothing."""
        if self._future(timeslot):
            return Rejection.FUTURE
        if timeslot in self._budget_slots:
            return Rejection.DUPLICATE
        if timeslot < self.timeslot:
            return Rejection.STALE
        self.budget = budget
        self._budget_slots.add(timeslot)
        if budget.sender == self.agent_name:
            self._projected_agent_slots.add(timeslot)
        return None

    @property
    def ready(self) -> bool:
        return not self.taken and self.budget is not None

    def take(self) -> SlotBudget:
        """The slot's budget, once: the slot's allocation starts."""
        if not self.ready:
            raise ValueError(f"slot {self.timeslot}: budget {self.budget}, taken {self.taken}: not ready")
        self.taken = True
        return self.budget


def check_timeout_nesting(slot_timeout_s: float, ev_timeout_s: float, agent_timeout_s: float,
                          pos_round_timeout_s: float, max_rounds: int, rounds_over_topics: bool) -> None:
    """Raise ValueError unless a healthy allocator's waits end within the DSO's phase waits, so the
    DSO never opens or budgets a slot its allocators have not reached (docs/graph.md, "Lockstep").

    The DSO's collect phase of slot k+1 starts with the budget of k: the allocator's PoS rounds of k
    (at most max_rounds rounds of pos_round_timeout_s, none with the rule allocation) and its wait
    for the EV states of k+1 (ev_timeout_s) must fit in slot_timeout_s. Its propose phase starts
    with the opening of k: the allocator's hold after agent_timeout_s must fit. The agent's wait does
    not add to the rounds: the budget alone starts the allocation (lockstep.SetpointGate).
    """
    rounds_s = max_rounds * pos_round_timeout_s if rounds_over_topics else 0.0
    collect_s = ev_timeout_s + rounds_s
    rounds = (f" + pos.max_rounds x pos_round_timeout_s = {max_rounds} x {pos_round_timeout_s:g} s"
              if rounds_over_topics else "")
    if not slot_timeout_s > collect_s:
        raise ValueError(f"slot_timeout_s = {slot_timeout_s:g} s must exceed ev_timeout_s = {ev_timeout_s:g} s"
                         f"{rounds} (= {collect_s:g} s): the DSO would close slots before a healthy allocator "
                         "has collected them; raise slot_timeout_s or lower the others (config/nodes_default.yaml)")
    if not slot_timeout_s > agent_timeout_s:
        raise ValueError(f"slot_timeout_s = {slot_timeout_s:g} s must exceed agent_timeout_s = {agent_timeout_s:g} s: "
                         "the DSO would project a slot before the allocator holds for a silent agent; raise "
                         "slot_timeout_s or lower agent_timeout_s (config/nodes_default.yaml)")


def timer_state(timer) -> str:
    """'off' for a cancelled timer, else the seconds until it fires (diagnostic dumps)."""
    if timer.is_canceled():
        return "off"
    return f"{timer.time_until_next_call() / 1e9:.1f}s"
