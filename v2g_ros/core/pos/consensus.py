"""Proposal, validation, voting and commit of one EVA's slot allocation (paper Section III-B,
"Power Proposal" and "Validation and Consensus"), as message-shaped dataclasses and a small pure
state machine that the pos_allocator node drives over topics and PosAllocator drives in process.

Per slot and round r (docs/pos.md, "Consensus"):
1. The eligible proposer of round r (v2g_ros.core.pos.stake.proposer_order) sends a Proposal: the
   per-EV powers and a digest of its content (the first 8 bytes of SHA-256, a uint64 as in
   msg_defs/msg/PosProposal.msg).
2. Each committee validator checks it with validate_proposal (the slot's public SlotContext:
   setpoint, every EV's energy, envelope, SOP limits, stakes, SOH and the selection seed) and sends
   a Vote carrying the digest it judged and a reason code (VoteReason = PosVote.msg's REASON_*).
3. The VoteTally counts only votes for this EVA, timeslot and round, from committee members, once
   per voter, carrying the digest of the round's proposal; everything else is ignored and counted.
   Approving stake strictly above quorum_fraction (2/3) of the committee stake commits.
4. Otherwise round r + 1 starts with the next proposer; after max_rounds rounds the allocator
   applies its own allocation (allocate_eva_power) as a fallback Commit, flagged.
"""

from __future__ import annotations

import hashlib
import struct
from collections import Counter
from dataclasses import dataclass, field
from enum import IntEnum
from functools import cached_property

import numpy as np

from v2g_ros.core.envelopes import ev_power_bounds_kw
from v2g_ros.core.pos.allocation import Allocation, allocate_eva_power
from v2g_ros.core.pos.params import PosParams
from v2g_ros.core.pos.stake import committee_indices, proposer_order, selection_weights

NO_PROPOSER = -1
NO_DIGEST = 0  # digest field of a fallback Commit (no proposal)


class VoteReason(IntEnum):
    """Why a validator approves or rejects; the values are PosVote.msg's REASON_* constants."""

    OK = 0
    SOP_LIMIT = 1
    ENVELOPE = 2
    RULE = 3
    SETPOINT = 4
    DIGEST = 5
    PROPOSER = 6  # the proposer is not the eligible one for the round
    SLOT = 7  # wrong EVA, timeslot, EV set or array shape
    DISSENT = 8  # a vote against the honest verdict (Byzantine EVs in the in-process runs)


@dataclass(frozen=True, eq=False)
class Proposal:
    eva_id: int
    timeslot: int
    round: int
    proposer_ev_id: int
    setpoint_kw: float
    ev_ids: np.ndarray  # (N,) int64
    power_kw: np.ndarray  # (N,) grid-side kW
    digest: int  # proposal_digest of the fields above (uint64)


@dataclass(slots=True)  # not frozen: a committee casts many per round and frozen init is slow
class Vote:
    eva_id: int
    timeslot: int
    round: int
    voter_ev_id: int
    proposal_digest: int
    approve: bool
    reason: VoteReason


@dataclass(frozen=True, eq=False)
class Commit:
    eva_id: int
    timeslot: int
    round: int  # round that committed; max_rounds for a fallback
    proposer_ev_id: int  # NO_PROPOSER for a fallback
    proposal_digest: int  # NO_DIGEST for a fallback
    ev_ids: np.ndarray
    power_kw: np.ndarray
    approve_stake_kwh: float
    committee_stake_kwh: float
    fallback: bool
    reason: str


@dataclass(frozen=True)
class Verdict:
    approve: bool
    code: VoteReason
    detail: str  # human-readable: which EV, which bound, which value


def proposal_digest(eva_id: int, timeslot: int, round_index: int, proposer_ev_id: int, setpoint_kw: float,
                    ev_ids: np.ndarray, power_kw: np.ndarray) -> int:
    """uint64 digest: the first 8 bytes (little-endian) of SHA-256 over a fixed little-endian layout
    of the content. 64 bits fit PosProposal.msg; forging another proposal with the same digest
    takes ~2^64 hashes (a second preimage), far beyond a slot."""
    header = struct.pack("<qqqqd", eva_id, timeslot, round_index, proposer_ev_id, setpoint_kw)
    ids = np.ascontiguousarray(ev_ids, dtype="<i8").tobytes()
    power = np.ascontiguousarray(power_kw, dtype="<f8").tobytes()
    return int.from_bytes(hashlib.sha256(header + struct.pack("<q", len(ids)) + ids + power).digest()[:8], "little")


def make_proposal(eva_id: int, timeslot: int, round_index: int, proposer_ev_id: int, setpoint_kw: float,
                  ev_ids: np.ndarray, power_kw: np.ndarray) -> Proposal:
    ev_ids = np.asarray(ev_ids, dtype=np.int64)
    power_kw = np.asarray(power_kw, dtype=float)
    digest = proposal_digest(eva_id, timeslot, round_index, proposer_ev_id, float(setpoint_kw), ev_ids, power_kw)
    return Proposal(eva_id, timeslot, round_index, proposer_ev_id, float(setpoint_kw), ev_ids, power_kw, digest)


@dataclass(frozen=True, eq=False)
class SlotContext:
    """The public data of one EVA's slot every participant validates against; arrays are (N,)."""

    eva_id: int
    timeslot: int
    setpoint_kw: float
    ev_ids: np.ndarray
    energy_kwh: np.ndarray
    e_min_next_kwh: np.ndarray
    e_max_next_kwh: np.ndarray
    p_charge_max_kw: np.ndarray
    p_discharge_max_kw: np.ndarray
    plugged: np.ndarray
    stake_kwh: np.ndarray
    soh_pct: np.ndarray
    eta_charge: float
    eta_discharge: float
    dt_h: float
    seed: int
    params: PosParams = field(default_factory=PosParams)

    @cached_property
    def power_bounds_kw(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-EV [low, high] this slot: SOP/charger limits and the energy envelope."""
        return ev_power_bounds_kw(self.energy_kwh, self.e_min_next_kwh, self.e_max_next_kwh, self.p_charge_max_kw,
                                  self.p_discharge_max_kw, self.plugged, self.eta_charge, self.eta_discharge, self.dt_h)

    @cached_property
    def rule_allocation(self) -> Allocation:
        """The allocation rule's result: what an honest proposer proposes, and the fallback."""
        return allocate_eva_power(self.setpoint_kw, self.energy_kwh, self.e_min_next_kwh, self.e_max_next_kwh,
                                  self.p_charge_max_kw, self.p_discharge_max_kw, self.plugged, self.eta_charge,
                                  self.eta_discharge, self.dt_h)

    @cached_property
    def eligible(self) -> np.ndarray:
        return np.asarray(self.plugged, dtype=bool) & (np.asarray(self.stake_kwh) > 0)

    @cached_property
    def selection_weights(self) -> np.ndarray:
        return selection_weights(self.stake_kwh, self.soh_pct, self.eligible, self.params)

    @cached_property
    def proposer_order(self) -> np.ndarray:
        """Indices of the proposers of rounds 0 .. max_rounds - 1 (stake.proposer_order); wraps around
        when fewer EVs are eligible."""
        return proposer_order(self.selection_weights, self.seed, self.eva_id, self.timeslot, self.params.max_rounds)

    def proposer_position(self, round_index: int) -> int:
        order = self.proposer_order
        return -1 if order.size == 0 else int(order[round_index % order.size])

    def proposer_ev_id(self, round_index: int) -> int:
        index = self.proposer_position(round_index)
        return NO_PROPOSER if index < 0 else int(self.ev_ids[index])

    def committee(self, round_index: int) -> tuple[np.ndarray, np.ndarray]:
        """(ev_ids, stake_kwh) of round round_index's validators."""
        members = committee_indices(self.stake_kwh, self.eligible, self.proposer_position(round_index), self.params,
                                    self.seed, self.eva_id, self.timeslot, round_index)
        return self.ev_ids[members], np.asarray(self.stake_kwh, dtype=float)[members]


def validate_proposal(proposal: Proposal, context: SlotContext) -> Verdict:
    """An honest validator's check of a proposal against the slot's public data."""
    params = context.params
    if proposal.eva_id != context.eva_id or proposal.timeslot != context.timeslot:
        return Verdict(False, VoteReason.SLOT, f"proposal for EVA {proposal.eva_id} slot {proposal.timeslot}, "
                                               f"expected EVA {context.eva_id} slot {context.timeslot}")
    recomputed = proposal_digest(proposal.eva_id, proposal.timeslot, proposal.round, proposal.proposer_ev_id,
                                 proposal.setpoint_kw, proposal.ev_ids, proposal.power_kw)
    if recomputed != proposal.digest:
        return Verdict(False, VoteReason.DIGEST, "digest does not match the proposal's content")
    expected = context.proposer_ev_id(proposal.round)
    if proposal.proposer_ev_id != expected:
        return Verdict(False, VoteReason.PROPOSER, f"EV {proposal.proposer_ev_id} is not the eligible proposer "
                                                   f"of round {proposal.round} (EV {expected} is)")
    if proposal.ev_ids.shape != context.ev_ids.shape or not np.array_equal(proposal.ev_ids, context.ev_ids):
        return Verdict(False, VoteReason.SLOT, "EV ids differ from the EVA's EV set")
    if proposal.setpoint_kw != context.setpoint_kw:
        return Verdict(False, VoteReason.SETPOINT,
                       f"setpoint {proposal.setpoint_kw} kW differs from {context.setpoint_kw} kW")
    power = proposal.power_kw
    if power.shape != context.ev_ids.shape or not np.all(np.isfinite(power)):
        return Verdict(False, VoteReason.SLOT, "power array has the wrong shape or non-finite values")
    tolerance = params.bound_tolerance_kw
    plugged = np.asarray(context.plugged, dtype=bool)
    sop_low = np.where(plugged, -np.asarray(context.p_discharge_max_kw), 0.0)
    sop_high = np.where(plugged, context.p_charge_max_kw, 0.0)
    low, high = context.power_bounds_kw
    for code, lower, upper, what in ((VoteReason.SOP_LIMIT, sop_low, sop_high, "SOP limits"),
                                     (VoteReason.ENVELOPE, low, high, "envelope bounds")):
        outside = (power < lower - tolerance) | (power > upper + tolerance)
        if outside.any():
            n = int(np.argmax(outside))
            return Verdict(False, code, f"EV {int(context.ev_ids[n])} power {power[n]:.6g} kW outside its {what} "
                                        f"[{lower[n]:.6g}, {upper[n]:.6g}] kW")
    rule = context.rule_allocation
    target_kw = float(np.clip(context.setpoint_kw, rule.feasible_low_kw, rule.feasible_high_kw))
    if abs(float(power.sum()) - target_kw) > params.sum_tolerance_kw:
        return Verdict(False, VoteReason.SETPOINT,
                       f"powers sum to {power.sum():.9g} kW, the deliverable setpoint is {target_kw:.9g} kW")
    deviation = float(np.max(np.abs(power - rule.power_kw), initial=0.0))
    if deviation > params.rule_tolerance_kw:
        return Verdict(False, VoteReason.RULE, f"powers deviate from the allocation rule by up to {deviation:.6g} kW")
    return Verdict(True, VoteReason.OK, "valid")


class VoteTally:
    """Stake-weighted votes on one proposal; ignores (and counts) every vote it must not count."""

    def __init__(self, eva_id: int, timeslot: int, round_index: int, proposal_digest_value: int,
                 committee_ev_ids: np.ndarray, committee_stake_kwh: np.ndarray, quorum_fraction: float):
        self.eva_id, self.timeslot, self.round = eva_id, timeslot, round_index
        self.proposal_digest = proposal_digest_value
        self.stake_by_voter = dict(zip(np.asarray(committee_ev_ids).tolist(), np.asarray(committee_stake_kwh).tolist()))
        self.committee_stake_kwh = float(np.sum(committee_stake_kwh))
        self.quorum_fraction = quorum_fraction
        self.approve_stake_kwh = 0.0
        self.reject_stake_kwh = 0.0
        self.votes: dict[int, Vote] = {}
        self.ignored: Counter[str] = Counter()

    def receive(self, vote: Vote) -> bool:
        """Count the vote if it is a first, well-addressed vote of a committee member; else ignore it."""
        voter = vote.voter_ev_id
        stake = self.stake_by_voter.get(voter)
        if vote.eva_id != self.eva_id or vote.timeslot != self.timeslot:
            reason = "wrong_slot"
        elif vote.round != self.round:
            reason = "wrong_round"
        elif stake is None:
            reason = "not_in_committee"
        elif voter in self.votes:
            reason = "duplicate"
        elif vote.proposal_digest != self.proposal_digest:
            reason = "wrong_digest"
        else:
            self.votes[voter] = vote
            if vote.approve:
                self.approve_stake_kwh += stake
            else:
                self.reject_stake_kwh += stake
            return True
        self.ignored[reason] += 1
        return False

    @property
    def committed(self) -> bool:
        return self.committee_stake_kwh > 0 and self.approve_stake_kwh > self.quorum_fraction * self.committee_stake_kwh

    @property
    def all_voted(self) -> bool:
        return len(self.votes) == len(self.stake_by_voter)


@dataclass(frozen=True, eq=False)
class RoundPlan:
    round: int
    proposer_ev_id: int
    committee_ev_ids: np.ndarray
    committee_stake_kwh: np.ndarray


class SlotConsensus:
    """State machine of one EVA's slot: open_round -> submit_proposal -> submit_vote* -> close_round."""

    def __init__(self, context: SlotContext):
        self.context = context
        self.round = 0
        self.plan: RoundPlan | None = None
        self.proposal: Proposal | None = None
        self.tally: VoteTally | None = None
        self.commit: Commit | None = None
        self.ignored: Counter[str] = Counter()

    def open_round(self) -> RoundPlan:
        if self.commit is not None:
            raise RuntimeError(f"EVA {self.context.eva_id} slot {self.context.timeslot} is already committed")
        committee_ids, committee_stake = self.context.committee(self.round)
        self.plan = RoundPlan(self.round, self.context.proposer_ev_id(self.round), committee_ids, committee_stake)
        self.proposal, self.tally = None, None
        return self.plan

    def submit_proposal(self, proposal: Proposal) -> bool:
        """Take the round's first proposal for this EVA and slot; the validators judge its proposer."""
        wrong = (proposal.eva_id != self.context.eva_id or proposal.timeslot != self.context.timeslot
                 or self.plan is None or proposal.round != self.round)
        if wrong or self.proposal is not None:
            self.ignored["proposal_wrong_round_or_extra"] += 1
            return False
        self.proposal = proposal
        self.tally = VoteTally(self.context.eva_id, self.context.timeslot, self.round, proposal.digest,
                               self.plan.committee_ev_ids, self.plan.committee_stake_kwh,
                               self.context.params.quorum_fraction)
        return True

    def submit_vote(self, vote: Vote) -> bool:
        if self.tally is None:
            self.ignored["vote_before_proposal"] += 1
            return False
        return self.tally.receive(vote)

    def close_round(self) -> Commit | None:
        """End the round (all votes in, or its timeout): the Commit, or None when a next round follows."""
        if self.tally is not None:
            self.ignored.update(self.tally.ignored)
        if self.tally is not None and self.tally.committed:
            self.commit = Commit(self.context.eva_id, self.context.timeslot, self.round, self.proposal.proposer_ev_id,
                                 self.proposal.digest, self.proposal.ev_ids, self.proposal.power_kw,
                                 self.tally.approve_stake_kwh, self.tally.committee_stake_kwh, False, "quorum")
            return self.commit
        self.round += 1
        if self.round < self.context.params.max_rounds:
            return None
        fallback = self.context.rule_allocation
        self.commit = Commit(self.context.eva_id, self.context.timeslot, self.round, NO_PROPOSER, NO_DIGEST,
                             self.context.ev_ids, fallback.power_kw, 0.0, 0.0, True,
                             f"no quorum in {self.round} rounds: the allocator applied its own allocation")
        return self.commit
