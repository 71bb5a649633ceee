"""An EV's side of the PoS consensus rounds (paper Section III-B, "Power Proposal", "Validation and
Consensus"), pure Python: what an ev_battery node does with the round messages of its EVA.

Per slot the allocator sends each round's participants (the stake-selected proposer and the
committee, core pos.consensus.SlotContext) the slot's public data (the ledger), then announces the
round on the shared proposal topic: a PosProposal with empty ev_ids is a call naming the proposer
and the setpoint. The proposer answers with a full PosProposal (core make_proposal on the
allocation rule, SlotContext.rule_allocation); each committee member validates it (core
validate_proposal) and votes. Messages of one round may arrive in any order: the participant keeps
what it has and acts once the ledger, the call and (for validators) the proposal are all there.

How the EV proposes and votes is a core behaviour (core pos.behaviour): HonestEv, or ByzantineEv
for the fault tests (biased proposals, votes against the honest verdict).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from v2g_ros.core.pos import behaviour, consensus
from v2g_ros.core.days import DayModel
from v2g_ros.graph import slot_steps

def slot_context(day: DayModel, eva_id: int, timeslot: int, setpoint_kw: float,
                 ledger: dict[str, np.ndarray]) -> consensus.SlotContext:
    """The SlotContext every participant and the allocator build from the same ledger."""
    return consensus.SlotContext(
        eva_id=eva_id, timeslot=timeslot, setpoint_kw=float(setpoint_kw),
        ev_ids=ledger["ev_id"].astype(np.int64), energy_kwh=ledger["energy_kwh"],
        e_min_next_kwh=ledger["e_min_kwh"], e_max_next_kwh=ledger["e_max_kwh"],
        p_charge_max_kw=ledger["p_charge_max_kw"], p_discharge_max_kw=ledger["p_discharge_max_kw"],
        plugged=slot_steps.participating(ledger), stake_kwh=ledger["stake_kwh"], soh_pct=ledger["soh_pct"],
        eta_charge=day.scenario.eta_charge, eta_discharge=day.scenario.eta_discharge, dt_h=day.dt_h,
        seed=int(day.scenario.seed or 0), params=day.pos_params)


@dataclass(frozen=True)
class Call:
    timeslot: int
    round: int
    proposer_ev_id: int
    setpoint_kw: float


@dataclass(frozen=True)
class VoteOut:
    round: int
    digest: int
    approve: bool
    reason: int


class SlotContextCache:
    """The SlotContext of the slot being agreed (its timeslot, setpoint and ledger) and the committee
    of each of its rounds, for the EV nodes of one process to share.

    Also the honest verdict on each block (core validate_proposal of the proposal against the
    context). All three are pure functions of the slot's public data and the block, the same for
    every honest participant (that is what makes a round verifiable), so one process computes them
    once for all of its EV nodes instead of once per node (rule allocation, stake-weighted committee
    draw and the validation of a 127-EV block: ~1.5 ms per node and round). Sharing changes no
    vote: each node still casts its own, by its own behaviour (a Byzantine EV votes against the
    verdict), on the block it received. The ledger is compared by identity (the process's EV nodes
    share one decoded ledger per broadcast, ev_nodes.SharedSlotData), a block by its content."""

    def __init__(self, day: DayModel, eva_id: int):
        self.day, self.eva_id = day, eva_id
        self._ledger: dict[str, np.ndarray] | None = None
        self._key: tuple[int, float] | None = None
        self._context: consensus.SlotContext | None = None
        self._committees: dict[int, frozenset[int]] = {}
        self._verdicts: dict[tuple, consensus.Verdict] = {}

    def context(self, call: Call, ledger: dict[str, np.ndarray]) -> consensus.SlotContext:
        key = (call.timeslot, call.setpoint_kw)
        if ledger is not self._ledger or key != self._key:
            self._ledger, self._key, self._committees, self._verdicts = ledger, key, {}, {}
            self._context = slot_context(self.day, self.eva_id, call.timeslot, call.setpoint_kw, ledger)
        return self._context

    def verdict(self, context: consensus.SlotContext, proposal: consensus.Proposal) -> consensus.Verdict:
        """The honest verdict on `proposal` (context: the one context() returned last)."""
        key = (proposal.eva_id, proposal.timeslot, proposal.round, proposal.proposer_ev_id, proposal.setpoint_kw,
               proposal.digest, proposal.ev_ids.tobytes(), proposal.power_kw.tobytes())
        if key not in self._verdicts:
            self._verdicts[key] = consensus.validate_proposal(proposal, context)
        return self._verdicts[key]

    def committee(self, context: consensus.SlotContext, round_index: int) -> frozenset[int]:
        """EV ids of the round's validators (context: the one context() returned last)."""
        if round_index not in self._committees:
            committee_ids, _ = context.committee(round_index)
            self._committees[round_index] = frozenset(int(e) for e in committee_ids)
        return self._committees[round_index]


class PosParticipant:
    """One EV's round logic; feed it messages, publish what it returns. `shared`: the process's
    SlotContextCache (default: one of its own)."""

    def __init__(self, day: DayModel, eva_id: int, ev_id: int, byzantine: bool = False,
                 shared: SlotContextCache | None = None):
        self.day, self.eva_id, self.ev_id = day, eva_id, ev_id
        self.behaviour = (behaviour.ByzantineEv(rng=np.random.default_rng([int(day.scenario.seed or 0), ev_id]))
                          if byzantine else behaviour.HonestEv())
        self.shared = shared if shared is not None else SlotContextCache(day, eva_id)
        self.timeslot = -1
        self.ledger: dict[str, np.ndarray] | None = None
        self.calls: dict[int, Call] = {}
        self.proposals: dict[int, consensus.Proposal] = {}
        self.acted: set[tuple[int, str]] = set()

    def on_ledger(self, timeslot: int, ledger: dict[str, np.ndarray]) -> list:
        if timeslot > self.timeslot:
            self.timeslot, self.calls, self.proposals, self.acted = timeslot, {}, {}, set()
        if timeslot == self.timeslot:
            self.ledger = ledger
        return self._act()

    def on_call(self, call: Call) -> list:
        if call.timeslot > self.timeslot:
            self.timeslot, self.ledger, self.calls, self.proposals, self.acted = call.timeslot, None, {}, {}, set()
        if call.timeslot == self.timeslot:
            self.calls[call.round] = call
        return self._act()

    def on_proposal(self, timeslot: int, round_index: int, proposer_ev_id: int, setpoint_kw: float,
                    ev_ids: np.ndarray, power_kw: np.ndarray, digest: int) -> list:
        if timeslot != self.timeslot or proposer_ev_id == self.ev_id:
            return []
        # The digest as received: validate_proposal recomputes it and rejects a mismatch.
        self.proposals[round_index] = consensus.Proposal(self.eva_id, timeslot, round_index, proposer_ev_id,
                                                         float(setpoint_kw), np.asarray(ev_ids, dtype=np.int64),
                                                         np.asarray(power_kw, dtype=float), int(digest))
        return self._act()

    def _act(self) -> list:
        """Proposals (consensus.Proposal) and votes (VoteOut) this EV owes for the rounds it knows."""
        if self.ledger is None:
            return []
        out = []
        for round_index, call in sorted(self.calls.items()):
            context = self.shared.context(call, self.ledger)
            if call.proposer_ev_id == self.ev_id and (round_index, "propose") not in self.acted:
                self.acted.add((round_index, "propose"))
                out.append(self._propose(context, round_index))
            proposal = self.proposals.get(round_index)
            if proposal is not None and (round_index, "vote") not in self.acted:
                if self.ev_id in self.shared.committee(context, round_index):
                    self.acted.add((round_index, "vote"))
                    out.append(self._vote(context, proposal))
        return out

    def _propose(self, context: consensus.SlotContext, round_index: int) -> consensus.Proposal:
        position = int(np.flatnonzero(context.ev_ids == self.ev_id)[0])
        power = self.behaviour.propose(position, context)
        return consensus.make_proposal(self.eva_id, context.timeslot, round_index, self.ev_id,
                                       context.setpoint_kw, context.ev_ids, power)

    def _vote(self, context: consensus.SlotContext, proposal: consensus.Proposal) -> VoteOut:
        verdict = self.shared.verdict(context, proposal)
        approve = bool(self.behaviour.vote(verdict.approve))
        # The message carries every core code, PROPOSER, SLOT and DISSENT included (PosVote.msg).
        code = verdict.code if approve == verdict.approve else consensus.VoteReason.DISSENT
        return VoteOut(proposal.round, int(proposal.digest), approve, int(code))
