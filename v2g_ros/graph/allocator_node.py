"""pos_allocator: one per EVA. Collects its EVs' states, publishes the EVA ledger and aggregate
state, splits the DSO-projected setpoint over the EVs (PoS rule, core pos) and holds a safe
setpoint when its agent is silent.

Per slot k (docs/graph.md, "Lockstep"):
1. collect EvState(k) of every EV (per-EV topics or one EvStateArray); an EV silent for
   ev_timeout_s is marked unavailable (it takes no part until it reports again);
2. publish EvaState(k-1) (the outcome of slot k-1) and the ledger EvStateArray(k);
3. once the DSO has opened slot k and step 2 is done (in either order), start agent_timeout_s; if
   the agent's EvaSetpoint(k) does not come, publish one on its behalf (sender = this node): the
   last projected setpoint, which the DSO's safety projection keeps feasible ("hold");
4. once the DSO's budget for k is in and step 2 is done (in either order, lockstep.SetpointGate):
   allocate (core SlotContext.rule_allocation, i.e. allocate_eva_power, eqs. 18-24) and publish the
   EV setpoints; back to 1 for k+1. The EVA state of k reports what the budget message says the DSO
   projected: the setpoint (the agent's or the hold), and the DSO's violation flag for it.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from v2g_interfaces.msg import (EvaSetpoint, EvaState, EvSetpointArray, EvState, EvStateArray,
                                GridState, NodeDiagnostics, PosCommit, PosProposal, PosVote)

from v2g_ros.core.pos.consensus import NO_DIGEST, Commit, SlotConsensus, Vote, VoteReason, make_proposal
from v2g_ros.core.days import DayModel
from v2g_ros.graph import slot_steps, topics
from v2g_ros.graph.pos_participant import slot_context
from v2g_ros.graph.lockstep import Diagnostics, SetpointGate, SlotBudget, SlotCollector, timer_state
from v2g_ros.graph.signing import Trust
from v2g_ros.graph.messages import (LEDGER_FIELDS, diagnostics_message, ev_state_array, find_sorted_ids, ledger_arrays,
                                    ledger_of_rows, now_ns, typed_array)
from v2g_ros.graph.validation import (EvLimits, Rejection, validate_ev_state, validate_ev_state_columns,
                                      validate_eva_setpoint, validate_grid_budget)


VOTE_REASON_CODES = frozenset(int(reason) for reason in VoteReason)
AVAILABLE = LEDGER_FIELDS.index("available")
LEDGER_ROW = operator.attrgetter(*LEDGER_FIELDS)  # an EvState's LEDGER_FIELDS values as a tuple


@dataclass(frozen=True)
class SlotClose:
    """What the EVA state of a slot reports, fixed when the slot's allocation starts."""

    aggregate: slot_steps.EvaAggregate  # the ledger's numbers the setpoint was projected on
    setpoint_kw: float  # the setpoint the DSO projected (the agent's, or this node's hold)
    violation: bool  # the DSO's flag: the safety projection changed that setpoint


class PosAllocatorNode(Node):
    def __init__(self, day: DayModel, eva_id: int, batched: bool, ev_timeout_s: float,
                 agent_timeout_s: float, result_path: str = "", consensus_mode: str = "topics",
                 pos_round_timeout_s: float = 5.0, startup_timeout_s: float = 120.0, trust: Trust | None = None,
                 **node_options):
        super().__init__("pos_allocator", namespace=topics.eva_namespace(eva_id), **node_options)
        self.trust = trust or Trust(None)
        self.day, self.eva_id, self.batched = day, eva_id, batched
        self.ev_timeout_s, self.agent_timeout_s, self.startup_timeout_s = ev_timeout_s, agent_timeout_s, startup_timeout_s
        self.result_path = result_path
        if consensus_mode not in ("topics", "local"):
            raise ValueError(f"pos_allocator parameter consensus = {consensus_mode!r}: must be 'topics' or 'local'")
        # Batched EVs are one node: there are no independent validators to hold rounds with.
        self.consensus_mode = "local" if batched else consensus_mode
        fleet = day.scenario.fleet
        index = day.ev_index_of_eva(eva_id)
        self.ev_ids = [int(e) for e in fleet.ev_id[index]]
        self.fleet_limits = {int(fleet.ev_id[n]): EvLimits(eva_id, float(fleet.capacity_kwh[n]),
                                                           float(fleet.p_charge_max_kw[n]),
                                                           float(fleet.p_discharge_max_kw[n]))
                             for n in index}
        # An EV that never reported is carried at its start-of-day SOH: no ageing is claimed for it.
        self.initial_soh_pct = {int(fleet.ev_id[n]): float(day.initial_soh_pct[n]) for n in index}
        # The EVA's fleet as arrays sorted by EV id, for the vectorised checks of batched reports.
        order = np.argsort(fleet.ev_id[index])
        self.sorted_ev_ids = fleet.ev_id[index][order].astype(np.int64)
        self.sorted_capacity_kwh = fleet.capacity_kwh[index][order]
        self.sorted_p_charge_kw = fleet.p_charge_max_kw[index][order]
        self.sorted_p_discharge_kw = fleet.p_discharge_max_kw[index][order]
        self.hardware_low_kw = -float(fleet.p_discharge_max_kw[index].sum())
        self.hardware_high_kw = float(fleet.p_charge_max_kw[index].sum())
        self.diagnostics = Diagnostics(["ev_timeouts", "agent_silent_slots", "slots_allocated", "pos_rounds",
                                        "pos_rounds_rejected", "pos_fallbacks", "pos_votes_ignored",
                                        "pos_votes_against"])
        self.name = self.get_fully_qualified_name()

        self.timeslot = 0
        self.collector = SlotCollector(self.ev_ids)
        self.lost: set[int] = set()
        self.awaiting: set[int] = set()  # EVs neither reported nor lost in the slot being collected
        self.open_collection(0)
        # The last accepted state of each EV as a row of LEDGER_FIELDS values.
        self.last_state: dict[int, tuple] = {}
        self.ledger: dict[str, np.ndarray] | None = None
        self.aggregate: slot_steps.EvaAggregate | None = None
        self.gate = SetpointGate(topics.agent_name(eva_id))  # the slot's opening, setpoint and budget
        self.gate.open(0)
        self.early_grid: dict[int, list[GridState]] = {}  # openings of slots the DSO reached first
        self.held_setpoint_kw = 0.0
        n_slots = day.n_slots
        self.energy_log = np.full((len(self.ev_ids), n_slots + 1), np.nan)
        self.available_log = np.zeros((len(self.ev_ids), n_slots + 1), dtype=bool)
        self.power_log = np.zeros((len(self.ev_ids), n_slots))
        self.eva_power_log = np.zeros(n_slots)
        self.setpoint_log = np.full(n_slots, np.nan)
        self.budget_log = np.full(n_slots, np.nan)
        self.violation_log = np.zeros(n_slots, dtype=bool)  # the DSO's flag for the setpoint it projected
        self.pending_close: SlotClose | None = None
        self.rounds_log = np.zeros(n_slots, dtype=np.int64)
        self.fallback_log = np.zeros(n_slots, dtype=bool)
        self.held_log = np.zeros(n_slots, dtype=bool)  # slots the DSO projected this node's hold for
        self.consensus: SlotConsensus | None = None
        # Votes can overtake their proposal (different topics, no ordering between them): kept
        # until the round's proposal arrives, then counted.
        self.early_votes: list[Vote] = []
        self.finished = False

        lock, rounds = topics.LOCKSTEP_QOS, topics.ROUND_WRITER_QOS
        self.eva_state_pub = self.create_publisher(EvaState, topics.eva_state(eva_id), lock)
        self.ledger_pub = self.create_publisher(EvStateArray, topics.eva_ledger(eva_id), lock)
        self.setpoint_pub = self.create_publisher(EvaSetpoint, topics.eva_setpoint(eva_id), lock)
        self.diag_pub = self.create_publisher(NodeDiagnostics, topics.DIAGNOSTICS, rounds)
        self.create_subscription(EvaSetpoint, topics.eva_setpoint(eva_id), self.on_agent_setpoint, topics.LOCKSTEP_READER_QOS)
        self.create_subscription(GridState, topics.GRID_STATE, self.on_grid, topics.LOCKSTEP_READER_QOS)
        # One setpoint message per slot for all the EVA's EVs (each takes its entry), in both modes.
        self.ev_setpoints_pub = self.create_publisher(EvSetpointArray, topics.ev_setpoints(eva_id), lock)
        if batched:
            self.create_subscription(EvStateArray, topics.ev_states_batched(eva_id), self.on_ev_state_array,
                                     topics.LOCKSTEP_READER_QOS)
        else:
            for e in self.ev_ids:
                self.create_subscription(EvState, topics.ev_state(eva_id, e), self.on_ev_state, topics.LOCKSTEP_READER_QOS)
        if self.consensus_mode == "topics":
            self.context_pub = self.create_publisher(EvStateArray, topics.pos_context(eva_id), lock)
            self.round_pub = self.create_publisher(PosProposal, topics.pos_round(eva_id), rounds)
            self.commit_pub = self.create_publisher(PosCommit, topics.pos_commit(eva_id), rounds)
            # Raw: the accepted proposal is relayed to the EVs as the very bytes the proposer sent.
            self.create_subscription(PosProposal, topics.pos_proposal(eva_id), self.on_proposal, topics.COLLECT_QOS,
                                     raw=True)
            self.create_subscription(PosVote, topics.pos_vote(eva_id), self.on_vote, topics.COLLECT_QOS)
            self.round_timer = self.create_timer(pos_round_timeout_s, self.on_round_timeout)
            self.round_timer.cancel()
        # Slot 0 waits for the other processes to start (imports, discovery): the startup timeout.
        self.ev_timer = self.create_timer(startup_timeout_s, self.on_ev_timeout)
        self.agent_timer = self.create_timer(startup_timeout_s, self.on_agent_timeout)
        self.agent_timer.cancel()
        # An EVA without EVs has no report to wait for: slot 0's collection is complete now (later
        # slots close at once in apply_commit), instead of after the startup timeout.
        if self._collected():
            self.finish_collection()

    def signed(self, msg):
        self.trust.sign(msg)
        return msg

    @staticmethod
    def _set_period(timer, seconds: float) -> None:
        timer.timer_period_ns = int(seconds * 1e9)

    def reject(self, rejection: Rejection, msg) -> None:
        if self.diagnostics.count(rejection):
            self.get_logger().warning(f"slot {self.timeslot}: rejected {type(msg).__name__} from {msg.sender!r} "
                                      f"(timeslot {msg.timeslot}): {rejection.value}; further ones only counted")

    # ---- EV states ---------------------------------------------------------------------------
    def open_collection(self, timeslot: int) -> None:
        self.collector.open(timeslot)
        self.awaiting = set(self.ev_ids) - self.lost

    def on_ev_state_array(self, msg: EvStateArray) -> None:
        """Batched: every entry checked as an EvState of its own (vectorised), then collected."""
        if msg.eva_id != self.eva_id or msg.sender != topics.ev_fleet_name(self.eva_id):
            self.reject(Rejection.WRONG_EVA if msg.eva_id != self.eva_id else Rejection.UNKNOWN_SENDER, msg)
            return
        rejection = self.trust.check(msg, msg.sender, self.diagnostics)
        if rejection is not None:
            self.reject(rejection, msg)
            return
        columns = ledger_arrays(msg)
        ev_ids = columns["ev_id"]
        position, known = find_sorted_ids(self.sorted_ev_ids, ev_ids)
        rejections = validate_ev_state_columns(columns, known, self.sorted_capacity_kwh[position],
                                               self.sorted_p_charge_kw[position], self.sorted_p_discharge_kw[position])
        rows = zip(*(columns[name].tolist() for name in LEDGER_FIELDS))
        for ev_id, rejection, row in zip(ev_ids.tolist(), rejections, rows):
            self.collect(ev_id, int(msg.timeslot), row, rejection, msg)

    def on_ev_state(self, msg: EvState) -> None:
        rejection = validate_ev_state(msg, self.eva_id, self.fleet_limits)
        if rejection is None and msg.sender not in topics.ev_sender_names(self.eva_id, msg.ev_id):
            rejection = Rejection.UNKNOWN_SENDER
        rejection = rejection or self.trust.check(msg, msg.sender, self.diagnostics, verifier=self.name)
        self.collect(msg.ev_id, msg.timeslot, LEDGER_ROW(msg), rejection, msg)

    def collect(self, ev_id: int, timeslot: int, row: tuple, rejection: Rejection | None, msg) -> None:
        """One EV's state (a row of LEDGER_FIELDS values) for the collection, unless rejected."""
        if rejection is None and ev_id in self.lost and timeslot == self.timeslot:
            self.lost.discard(ev_id)  # a lost EV that reports for the current slot rejoins
        if rejection is None and ev_id in self.lost:
            rejection = Rejection.STALE
        rejection = rejection or self.collector.offer(ev_id, timeslot, row)
        if rejection is not None:
            self.reject(rejection, msg)
            return
        self.last_state[ev_id] = row
        self.awaiting.discard(ev_id)
        if self._collected():
            self.finish_collection()

    def _collected(self) -> bool:
        return not self.collector.closed and self.collector.timeslot == self.timeslot and not self.awaiting

    def on_ev_timeout(self) -> None:
        waited_s = self.ev_timer.timer_period_ns / 1e9  # slot 0: the startup timeout
        self.ev_timer.cancel()
        if self.collector.closed or self.collector.timeslot != self.timeslot or self.finished:
            return
        missing = [e for e in self.collector.missing() if e not in self.lost]
        self.lost.update(missing)
        self.diagnostics.count("ev_timeouts", len(missing))
        self.get_logger().warning(f"slot {self.timeslot}: EVs {missing} silent for {waited_s:g} s, "
                                  "marked unavailable")
        self.finish_collection()

    def finish_collection(self) -> None:
        self.ev_timer.cancel()
        k = self.timeslot
        rows = []
        for e in self.ev_ids:
            row = self.collector.received.get(e)
            if row is None:  # lost: its last known state, not available
                row = self.last_state.get(e) or self._unknown_state(e)
                row = row[:AVAILABLE] + (False,) + row[AVAILABLE + 1:]
            rows.append(row)
        self.collector.close()  # collection of slot k done; the next opens with the setpoints
        self.ledger = ledger_of_rows(rows)
        self.aggregate = slot_steps.eva_aggregate(self.day, self.ledger)
        row = np.arange(len(self.ev_ids))
        self.energy_log[row, k] = self.ledger["energy_kwh"]
        self.available_log[row, k] = self.ledger["available"].astype(bool)
        if k >= 1:
            delivered = float(np.sum(np.where(self.ledger["available"].astype(bool),
                                              self.ledger["applied_power_kw"], 0.0)))
            self.eva_power_log[k - 1] = delivered
            self.publish_eva_state(k - 1, delivered)
        self.ledger_pub.publish(self.signed(ev_state_array(k, self.name, self.eva_id, self.ledger)))
        self.publish_diagnostics(k)
        if k >= self.day.n_slots:
            # Done, but spinning on until the DSO's day end: it still has to receive these reports.
            self.write_result()
            return
        # The DSO's opening or budget for k may have come first (it closed its phase without this
        # EVA's reports): what waited for the collection goes on now.
        if not self._try_allocate() and self.gate.opened:
            self._start_agent_wait()

    def _unknown_state(self, ev_id: int) -> tuple:
        """The row of an EV that never reported: nothing stored, not plugged in, its start-of-day SOH."""
        values = dict.fromkeys(LEDGER_FIELDS, 0.0)
        values.update(ev_id=ev_id, capacity_kwh=self.fleet_limits[ev_id].capacity_kwh,
                      soh_pct=self.initial_soh_pct[ev_id], plugged_in=False, available=False, departure_slot=0)
        return tuple(values[name] for name in LEDGER_FIELDS)

    def publish_eva_state(self, k: int, delivered_kw: float) -> None:
        close = self.pending_close
        msg = EvaState()
        msg.timeslot, msg.stamp_ns, msg.sender, msg.eva_id = k, now_ns(), self.name, self.eva_id
        msg.energy_kwh = self.aggregate.energy_kwh  # E after slot k (= at the start of k+1)
        msg.power_kw = delivered_kw
        agg = close.aggregate
        msg.power_min_kw, msg.power_max_kw = agg.power_min_kw, agg.power_max_kw
        msg.feasible_low_kw, msg.feasible_high_kw = agg.feasible_low_kw, agg.feasible_high_kw
        msg.n_plugged, msg.n_unavailable = agg.n_plugged, agg.n_unavailable
        msg.setpoint_kw, msg.violation = close.setpoint_kw, close.violation
        msg.tracking_error_kw = delivered_kw - msg.setpoint_kw
        msg.consensus_rounds = int(self.rounds_log[k])
        msg.fallback = bool(self.fallback_log[k])
        self.eva_state_pub.publish(self.signed(msg))

    # ---- agent setpoint and the DSO's budget --------------------------------------------------
    def on_agent_setpoint(self, msg: EvaSetpoint) -> None:
        """The agent's setpoint only says it is alive (no hold needed): the DSO's budget message
        carries the setpoint it projected, whichever of the two reaches this node first."""
        if msg.sender == self.name:
            return  # our own hold setpoint coming back
        rejection = None if msg.sender == topics.agent_name(self.eva_id) else Rejection.UNKNOWN_SENDER
        rejection = rejection or validate_eva_setpoint(msg, self.eva_id, self.hardware_low_kw, self.hardware_high_kw)
        rejection = rejection or self.trust.check(msg, msg.sender, self.diagnostics)
        rejection = rejection or self.gate.offer_setpoint(msg.timeslot)
        if rejection is not None:
            self.reject(rejection, msg)
            return
        if msg.timeslot == self.gate.timeslot:
            self.agent_timer.cancel()

    def on_grid(self, msg: GridState) -> None:
        rejection = (Rejection.UNKNOWN_SENDER if msg.sender != topics.DSO_NAME
                     else self.trust.check(msg, topics.DSO_NAME, self.diagnostics))
        if rejection is not None:  # the day's end and the budgets are the DSO's alone
            self.reject(rejection, msg)
            return
        if msg.phase == GridState.PHASE_DAY_END:
            self.finished = True
            return
        if msg.phase != GridState.PHASE_OPEN:
            return
        if self.timeslot < msg.timeslot <= self.day.n_slots:
            # The DSO is ahead: it closed slots without this EVA (a link down). Kept until this
            # allocator reaches that slot, so it catches up on the DSO's budgets instead of stalling.
            self.early_grid.setdefault(msg.timeslot, []).append(msg)
            return
        rejection = validate_grid_budget(msg, self.day.n_eva, self.eva_id,
                                         (topics.agent_name(self.eva_id), self.name, ""),
                                         self.hardware_low_kw, self.hardware_high_kw)
        if rejection is not None:
            self.reject(rejection, msg)
            return
        if len(msg.eva_power_budget_kw) == 0:
            if self.gate.offer_open(msg.timeslot) and self._collection_done():
                self._start_agent_wait()
            return
        g = self.eva_id
        budget = SlotBudget(float(msg.eva_power_budget_kw[g]), float(msg.eva_setpoint_kw[g]),
                            msg.eva_setpoint_sender[g], bool(msg.eva_violation[g]))
        rejection = self.gate.offer_budget(msg.timeslot, budget)
        if rejection is not None:
            self.reject(rejection, msg)
            return
        self._try_allocate()

    def _collection_done(self) -> bool:
        """The EV states of the current slot are collected: its ledger and aggregate are this slot's."""
        return self.collector.closed and self.collector.timeslot == self.timeslot

    def _try_allocate(self) -> bool:
        """Allocate the current slot once its budget is in and its collection is done."""
        if not (self.gate.ready and self._collection_done()):
            return False
        self.allocate()
        return True

    def _start_agent_wait(self) -> None:
        """The slot is open and collected: wait for the agent's setpoint, then hold for it."""
        if self.gate.setpoint_seen or self.gate.budget is not None:
            return
        # Slot 0 waits for the agent's process start; every later slot for its reply only.
        self.agent_timer.cancel()
        self._set_period(self.agent_timer, self.startup_timeout_s if self.timeslot == 0 else self.agent_timeout_s)
        self.agent_timer.reset()

    def on_agent_timeout(self) -> None:
        waited_s = self.agent_timer.timer_period_ns / 1e9  # slot 0: the startup timeout
        self.agent_timer.cancel()
        if self.gate.setpoint_seen or self.gate.budget is not None or not self._collection_done():
            return
        agg = self.aggregate
        hold_kw = float(np.clip(self.held_setpoint_kw, agg.feasible_low_kw, agg.feasible_high_kw))
        self.diagnostics.count("agent_silent_slots")
        self.get_logger().warning(f"slot {self.timeslot}: agent silent for {waited_s:g} s, "
                                  f"holding {hold_kw:.3f} kW")
        msg = EvaSetpoint()
        msg.timeslot, msg.stamp_ns, msg.sender, msg.eva_id = self.timeslot, now_ns(), self.name, self.eva_id
        msg.power_kw = hold_kw
        msg.action = slot_steps.power_to_action(hold_kw, agg.power_min_kw, agg.power_max_kw)
        msg.policy_version = 0
        self.gate.hold()
        self.setpoint_pub.publish(self.signed(msg))

    def allocate(self) -> None:
        """Start the slot's split of the projected budget: PoS rounds over topics, or locally."""
        k, agg = self.timeslot, self.aggregate
        budget = self.gate.take()
        self.agent_timer.cancel()  # the DSO projected the slot: a hold would come too late
        context = slot_context(self.day, self.eva_id, k, budget.budget_kw, self.ledger)
        self.pending_close = SlotClose(agg, budget.setpoint_kw, budget.violation)
        self.setpoint_log[k], self.budget_log[k] = budget.setpoint_kw, budget.budget_kw
        self.violation_log[k], self.held_log[k] = budget.violation, budget.sender == self.name
        self.held_setpoint_kw = budget.budget_kw
        self.consensus = SlotConsensus(context)
        # A round needs a validator besides the proposer; with fewer than two eligible EVs there is
        # nothing to agree on and the allocator applies the rule every honest proposer proposes.
        if self.consensus_mode == "local" or int(context.eligible.sum()) < 2:
            rule = context.rule_allocation
            self.apply_commit(Commit(self.eva_id, k, 0, -1, NO_DIGEST, context.ev_ids, rule.power_kw, 0.0, 0.0,
                                     False, "local"))
            return
        # The slot's public data, once for all its rounds: one broadcast the EV nodes of a host
        # process decode once (ev_nodes.SharedSlotData), instead of one copy per participant.
        self.context_pub.publish(self.signed(ev_state_array(k, self.name, self.eva_id, self.ledger)))
        self.open_round()

    # ---- PoS rounds over topics --------------------------------------------------------------
    def open_round(self) -> None:
        consensus = self.consensus
        plan = consensus.open_round()
        self.early_votes = []
        self.diagnostics.count("pos_rounds")
        k, context = consensus.context.timeslot, consensus.context
        call = PosProposal()
        call.timeslot, call.stamp_ns, call.sender, call.eva_id = k, now_ns(), self.name, self.eva_id
        call.consensus_round, call.proposer_ev_id, call.setpoint_kw = plan.round, int(plan.proposer_ev_id), context.setpoint_kw
        self.round_pub.publish(self.signed(call))
        self.round_timer.reset()

    def on_proposal(self, raw: bytes) -> None:
        consensus = self.consensus
        if consensus is None or consensus.commit is not None:
            return
        msg = deserialize_message(raw, PosProposal)
        if msg.eva_id != self.eva_id or msg.timeslot != consensus.context.timeslot:
            self.reject(Rejection.WRONG_EVA if msg.eva_id != self.eva_id else
                        Rejection.STALE if msg.timeslot < self.timeslot else Rejection.FUTURE, msg)
            return
        if msg.sender != topics.ev_sender_names(self.eva_id, msg.proposer_ev_id)[0]:
            self.reject(Rejection.UNKNOWN_SENDER, msg)  # a proposal comes from the EV it names
            return
        rejection = self.trust.check(msg, msg.sender, self.diagnostics)  # the proposer's own key
        if rejection is not None:
            self.reject(rejection, msg)
            return
        proposal = make_proposal(self.eva_id, msg.timeslot, msg.consensus_round, msg.proposer_ev_id, msg.setpoint_kw,
                                 np.asarray(msg.ev_ids, dtype=np.int64), np.asarray(msg.power_kw, dtype=float))
        if proposal.digest != msg.digest:
            self.reject(Rejection.BAD_DIGEST, msg)
            return
        if not consensus.submit_proposal(proposal):
            self.diagnostics.count("pos_votes_ignored")
            return
        # The block: the round's proposal, unchanged, to every EV node; the committee validates it.
        self.round_pub.publish(raw)
        early, self.early_votes = self.early_votes, []
        for vote in early:
            self.count_vote(vote)

    def on_vote(self, msg: PosVote) -> None:
        consensus = self.consensus
        if consensus is None or consensus.commit is not None:
            return
        if msg.reason not in VOTE_REASON_CODES:  # codes are core VoteReason values (0-8)
            self.reject(Rejection.OUT_OF_RANGE, msg)
            return
        # Only a vote with the voter's own MAC counts (the key enrolled for it in the key set).
        rejection = (Rejection.UNKNOWN_SENDER if msg.sender != topics.ev_sender_names(self.eva_id, msg.voter_ev_id)[0]
                     else self.trust.check(msg, msg.sender, self.diagnostics, verifier=self.name))
        if rejection is not None:
            self.reject(rejection, msg)
            return
        vote = Vote(msg.eva_id, msg.timeslot, msg.consensus_round, msg.voter_ev_id, int(msg.proposal_digest),
                    bool(msg.approve), VoteReason(msg.reason))
        if consensus.proposal is None and (msg.timeslot, msg.consensus_round) == (self.timeslot, consensus.round):
            self.early_votes.append(vote)
            return
        self.count_vote(vote)

    def count_vote(self, vote: Vote) -> None:
        consensus = self.consensus
        if not consensus.submit_vote(vote):
            self.diagnostics.count("pos_votes_ignored")
            return
        if not vote.approve:
            self.diagnostics.count("pos_votes_against")
        # BFT commit: the round ends once the approving stake passes the quorum (or everyone voted);
        # stragglers' later votes are ignored, counted.
        if consensus.tally.committed or consensus.tally.all_voted:
            self.close_round()

    def on_round_timeout(self) -> None:
        self.round_timer.cancel()
        if self.consensus is not None and self.consensus.commit is None:
            self.close_round()

    def close_round(self) -> None:
        self.round_timer.cancel()
        commit = self.consensus.close_round()
        for reason, count in self.consensus.ignored.items():  # why votes or proposals did not count
            self.diagnostics.count(f"pos_ignored_{reason}", count)
        self.consensus.ignored.clear()
        if commit is None:
            self.diagnostics.count("pos_rounds_rejected")
            self.open_round()
            return
        self.apply_commit(commit)

    def apply_commit(self, commit: Commit) -> None:
        k = self.timeslot
        active = slot_steps.participating(self.ledger)
        power = np.asarray(commit.power_kw, dtype=float)
        if commit.reason == "local":
            self.rounds_log[k] = 0
        else:  # rounds held: the committing round's index + 1, or all of them for a fallback
            self.rounds_log[k] = commit.round if commit.fallback else commit.round + 1
        self.fallback_log[k] = commit.fallback
        if commit.fallback:
            self.diagnostics.count("pos_fallbacks")
        if self.consensus_mode == "topics":
            msg = PosCommit()
            msg.timeslot, msg.stamp_ns, msg.sender, msg.eva_id = k, now_ns(), self.name, self.eva_id
            msg.consensus_round, msg.committed, msg.fallback = commit.round, not commit.fallback, commit.fallback
            msg.proposal_digest = int(commit.proposal_digest)
            msg.approve_stake_kwh, msg.total_stake_kwh = commit.approve_stake_kwh, commit.committee_stake_kwh
            msg.ev_ids = [int(e) for e in commit.ev_ids]
            msg.power_kw = [float(p) for p in power]
            self.commit_pub.publish(self.signed(msg))
        self.power_log[:, k] = power
        self.diagnostics.count("slots_allocated")
        self.consensus = None
        # Next collection opens before the setpoints leave, so no reply can arrive unexpected.
        self.timeslot = k + 1
        self.gate.open(k + 1)
        self.open_collection(k + 1)
        self._set_period(self.ev_timer, self.ev_timeout_s)
        self.ev_timer.reset()
        # Every EV not lost gets an entry: the unplugged ones 0 kW, so their clocks advance.
        ev_ids = np.asarray(self.ev_ids, dtype=np.int64)
        addressed = ~np.isin(ev_ids, list(self.lost))
        msg = EvSetpointArray()
        msg.timeslot, msg.stamp_ns, msg.sender, msg.eva_id = k, now_ns(), self.name, self.eva_id
        msg.consensus_round, msg.fallback = int(commit.round), bool(commit.fallback)
        msg.ev_id = typed_array("I", ev_ids[addressed])
        msg.power_kw = typed_array("d", np.where(active, power, 0.0)[addressed])
        self.ev_setpoints_pub.publish(self.signed(msg))
        for early in self.early_grid.pop(k + 1, []):
            self.on_grid(early)
        if self._collected():  # every EV lost: no state to wait for, the slot closes at once
            self.finish_collection()

    def describe(self) -> str:
        """The lockstep state in one line (run.py prints it on SIGUSR2, for stall reports)."""
        consensus = self.consensus
        rounds = "none" if consensus is None else (
            f"round {consensus.round}, proposal {'in' if consensus.proposal is not None else 'missing'}, "
            f"{0 if consensus.tally is None else len(consensus.tally.votes)} votes, {len(self.early_votes)} early")
        timers = [f"{name} {timer_state(getattr(self, name))}" for name in ("ev_timer", "agent_timer", "round_timer")
                  if hasattr(self, name)]
        return (f"slot {self.timeslot}; collecting slot {self.collector.timeslot} closed {self.collector.closed} "
                f"missing {[e for e in self.collector.missing() if e not in self.lost]}; lost {sorted(self.lost)}; "
                f"ledger {'none' if self.ledger is None else 'in'}; opened {self.gate.opened}, "
                f"setpoint seen {self.gate.setpoint_seen} (held {self.gate.held}), budget {self.gate.budget}, "
                f"allocating {self.gate.taken}; consensus {rounds}; "
                f"{', '.join(timers)}")

    def publish_diagnostics(self, timeslot: int) -> None:
        rejected = self.diagnostics.rejected_total
        self.diag_pub.publish(diagnostics_message(
            timeslot, self.name, bool(rejected or self.lost),
            f"{len(self.lost)} EVs unavailable, {rejected} messages rejected", self.diagnostics))

    def write_result(self) -> None:
        if not self.result_path:
            return
        names, values = self.diagnostics.as_lists()
        Path(self.result_path).parent.mkdir(parents=True, exist_ok=True)
        np.savez(self.result_path, ev_ids=np.array(self.ev_ids), energy_kwh=self.energy_log,
                 available=self.available_log, power_kw=self.power_log, eva_power_kw=self.eva_power_log,
                 setpoint_kw=self.setpoint_log, budget_kw=self.budget_log, violation=self.violation_log,
                 lost=np.array(sorted(self.lost)),
                 rounds=self.rounds_log, fallback=self.fallback_log, held=self.held_log,
                 counter_names=np.array(names), counter_values=np.array(values))
