"""Byzantine EVs: safety below one third of the stake, safe fallback above it,
replayed and forged votes ignored. A synthetic 127-EV EVA is driven through a whole day."""

import numpy as np
import pytest

from v2g_ros.core.battery import apply_power_kwh
from v2g_ros.core.envelopes import energy_envelopes_kwh, ev_power_bounds_kw
from v2g_ros.core.pos.allocator import EvaSlotState, PosAllocator
from v2g_ros.core.pos.behaviour import ByzantineEv
from v2g_ros.core.pos.consensus import SlotConsensus, SlotContext, Vote, VoteReason, make_proposal, validate_proposal
from v2g_ros.core.pos.params import PosParams
from v2g_ros.core.scenario import Fleet
from v2g_ros.core.time_axis import TimeAxis

N_EV, ETA, TIME = 127, 0.95, TimeAxis()


def synthetic_fleet(seed=3):
    """Cohorts of 4 consecutive EVs share arrival (15:00-18:00) and departure (06:00-10:00) slots."""
    rng = np.random.default_rng(seed)
    cohort = np.arange(N_EV) // 4
    return Fleet(ev_id=np.arange(1000, 1000 + N_EV), eva_index=np.zeros(N_EV, np.int64),
                 arrival_slot=cohort % 4, departure_slot=16 + cohort % 5,
                 soc_arrival=np.clip(rng.normal(0.5, 0.1, N_EV), 0.2, 0.8), soc_departure_target=np.full(N_EV, 0.8),
                 capacity_kwh=np.full(N_EV, 24.0), p_charge_max_kw=np.full(N_EV, 6.0),
                 p_discharge_max_kw=np.full(N_EV, 6.0), soc_min=np.full(N_EV, 0.2), soc_max=np.full(N_EV, 0.9))


def run_day(byzantine_mask, behaviour_for, params, seed=9):
    """Drive one day. Returns the allocator, the SlotResults, energy (N, K+1), per slot whether the
    applied power passes an independent validator's check, the attackers' share of the eligible
    stake per slot, and (fleet, e_min, e_max, plugged)."""
    fleet = synthetic_fleet()
    e_min, e_max = energy_envelopes_kwh(fleet, TIME, ETA, ETA)
    plugged = fleet.plugged_mask(TIME.n_slots)
    energy = np.zeros((N_EV, TIME.n_slots + 1))
    energy[:, 0] = fleet.soc_arrival * fleet.capacity_kwh
    allocator = PosAllocator(0, fleet.ev_id, eta_charge=ETA, eta_discharge=ETA, dt_h=1.0, seed=seed, params=params)
    rng = np.random.default_rng(seed)
    behaviours = {int(fleet.ev_id[n]): behaviour_for(i, np.random.default_rng([seed, n]))
                  for i, n in enumerate(np.flatnonzero(byzantine_mask))}
    results, verdicts, shares = [], [], []
    for k in range(TIME.n_slots):
        state = EvaSlotState(energy[:, k], e_min[:, k + 1], e_max[:, k + 1], fleet.p_charge_max_kw,
                             fleet.p_discharge_max_kw, plugged[:, k], np.full(N_EV, 97.0))
        low, high = ev_power_bounds_kw(*(getattr(state, f) for f in ("energy_kwh", "e_min_next_kwh", "e_max_next_kwh",
                                                                       "p_charge_max_kw", "p_discharge_max_kw",
                                                                       "plugged")), ETA, ETA, 1.0)
        # Evening setpoints low in the feasible range (discharging), night high; slot 10 infeasible.
        fraction = 0.15 if k < 7 else 0.75
        setpoint = low.sum() + fraction * (high.sum() - low.sum()) + rng.normal(0, 1)
        if k == 10:
            setpoint = high.sum() + 40.0
        allocator.ledger.lock_new_sessions(k, state.plugged, state.energy_kwh)
        stake = allocator.ledger.stake_kwh * state.plugged
        shares.append(stake[byzantine_mask].sum() / stake.sum())
        result = allocator.allocate_slot(k, setpoint, state, behaviours)
        results.append(result)
        public = SlotContext(0, k, setpoint, fleet.ev_id, *(getattr(state, f) for f in (
            "energy_kwh", "e_min_next_kwh", "e_max_next_kwh", "p_charge_max_kw", "p_discharge_max_kw", "plugged")),
            stake, state.soh_pct, ETA, ETA, 1.0, seed, params)
        applied = make_proposal(0, k, 0, public.proposer_ev_id(0), setpoint, fleet.ev_id, result.power_kw)
        verdicts.append(validate_proposal(applied, public).approve if not result.fallback else
                        np.array_equal(result.power_kw, public.rule_allocation.power_kw))
        assert np.all(result.power_kw >= low - 1e-9) and np.all(result.power_kw <= high + 1e-9)
        energy[:, k + 1] = np.where(state.plugged, apply_power_kwh(energy[:, k], result.power_kw, 1.0, ETA, ETA),
                                    energy[:, k])
    return allocator, results, energy, verdicts, np.array(shares), (fleet, e_min, e_max, plugged)


def assert_day_is_safe(energy, envelopes):
    fleet, e_min, e_max, plugged = envelopes
    # Boundary k + 1 follows slot k: inside the envelope after every plugged-in slot.
    inside = (energy[:, 1:] >= e_min[:, 1:] - 1e-9) & (energy[:, 1:] <= e_max[:, 1:] + 1e-9)
    assert np.all(inside[plugged])
    departure_energy = energy[np.arange(N_EV), fleet.departure_slot]
    assert np.all(departure_energy >= fleet.soc_departure_target * fleet.capacity_kwh - 1e-9)


ATTACKS = [("biased", "against"), ("out_of_bounds", "random"), ("scaled", "against"), ("biased", "random")]


def mixed_attacker(i, rng):
    proposal, vote = ATTACKS[i % len(ATTACKS)]
    return ByzantineEv(proposal, vote, rng)


@pytest.mark.parametrize("committee_size", [0, 64])
def test_below_one_third_byzantine_stake_every_committed_allocation_is_valid(committee_size):
    byzantine = np.arange(N_EV) % 4 == 0  # one EV per cohort
    allocator, results, energy, verdicts, shares, envelopes = run_day(
        byzantine, mixed_attacker, PosParams(committee_size=committee_size))
    assert shares.max() < 1.0 / 3.0  # the premise holds in every slot
    assert len(results) == TIME.n_slots and all(verdicts)
    assert all(r.committed_valid for r in results)
    assert sum(r.invalid_proposals for r in results) > 0  # the attackers did propose
    assert_day_is_safe(energy, envelopes)
    # Feasible slots are tracked exactly, whichever path (commit or fallback) applied the power.
    tracking = np.array([abs(r.tracking_error_kw) for k, r in enumerate(results) if k != 10])
    assert tracking.max() < 1e-9 and results[10].tracking_error_kw == pytest.approx(40.0)
    summary = allocator.day_summary()
    book = allocator.ledger
    assert summary["stake_slashed_kwh"] > 0
    assert np.all(book.slashed_kwh[~byzantine] == 0.0)  # honest EVs never lose stake
    if committee_size == 0:  # every honest validator votes: only invalid proposals fail to commit
        assert all(r.invalid_proposals == r.rounds - (0 if r.fallback else 1) for r in results)


def test_at_or_above_one_third_stake_voting_against_the_allocator_falls_back_and_says_so():
    byzantine = np.arange(N_EV) % 2 == 0  # about half the stake, rejecting every valid proposal
    allocator, results, energy, verdicts, shares, envelopes = run_day(
        byzantine, lambda i, rng: ByzantineEv("honest", "against", rng), PosParams(committee_size=0))
    plugged_slots = [k for k in range(TIME.n_slots) if envelopes[3][:, k].any()]
    assert shares[plugged_slots].min() >= 1.0 / 3.0
    assert all(results[k].fallback for k in plugged_slots)
    assert all("no quorum" in results[k].commit.reason for k in plugged_slots)
    assert all(verdicts) and allocator.day_summary()["fallback_count"] == len(plugged_slots)
    assert_day_is_safe(energy, envelopes)


def test_above_one_third_attacking_proposers_and_voters_cannot_commit_and_slashing_restores_liveness():
    byzantine = np.arange(N_EV) % 2 == 0
    allocator, results, energy, verdicts, shares, envelopes = run_day(
        byzantine, lambda i, rng: ByzantineEv("out_of_bounds", "against", rng), PosParams(committee_size=0))
    assert shares[0] >= 1.0 / 3.0
    assert results[0].fallback and all(verdicts) and all(r.committed_valid for r in results)
    # Approving invalid proposals is slashed until the attackers hold less than a third: commits resume.
    assert shares[-1] < 1.0 / 3.0 and not results[-1].fallback
    assert_day_is_safe(energy, envelopes)


def test_replayed_and_forged_votes_cannot_complete_a_quorum():
    n_ev = 6
    energy = np.full(n_ev, 12.0)
    context = SlotContext(0, 4, 3.0, np.arange(n_ev), energy, energy - 2.0, energy + 2.0, np.full(n_ev, 6.0),
                          np.full(n_ev, 6.0), np.ones(n_ev, bool), np.ones(n_ev), np.full(n_ev, 97.0),
                          1.0, 1.0, 1.0, 21, PosParams(committee_size=0))
    machine = SlotConsensus(context)
    plan0 = machine.open_round()
    proposal0 = make_proposal(0, 4, 0, plan0.proposer_ev_id, 3.0, context.ev_ids, context.rule_allocation.power_kw)
    machine.submit_proposal(proposal0)
    round0_votes = [Vote(0, 4, 0, v, proposal0.digest, True, VoteReason.OK) for v in plan0.committee_ev_ids.tolist()]
    for vote in round0_votes[:3]:  # 3 of 5 committee members: not above 2/3
        machine.submit_vote(vote)
    assert machine.close_round() is None
    plan1 = machine.open_round()
    proposal1 = make_proposal(0, 4, 1, plan1.proposer_ev_id, 3.0, context.ev_ids, context.rule_allocation.power_kw)
    machine.submit_proposal(proposal1)
    honest, silent = plan1.committee_ev_ids.tolist()[:3], plan1.committee_ev_ids.tolist()[3:]
    for voter in honest:
        machine.submit_vote(Vote(0, 4, 1, voter, proposal1.digest, True, VoteReason.OK))
    attacks = (round0_votes  # replayed from round 0
               + [Vote(0, 4, 1, 77, proposal1.digest, True, VoteReason.OK)]  # not an EV of the committee
               + [Vote(0, 4, 1, plan1.proposer_ev_id, proposal1.digest, True, VoteReason.OK)]
               + [Vote(0, 4, 1, honest[0], proposal1.digest, True, VoteReason.OK)]
               + [Vote(0, 5, 1, honest[1] + 1, proposal1.digest, True, VoteReason.OK)]
               + [Vote(0, 4, 1, v, proposal0.digest, True, VoteReason.OK) for v in silent])
    assert not any(machine.submit_vote(v) for v in attacks)
    assert machine.tally.approve_stake_kwh == 3.0 and not machine.tally.committed
    assert machine.close_round() is None
    ignored = machine.ignored
    assert ignored["wrong_round"] == len(round0_votes) and ignored["not_in_committee"] == 2
    assert ignored["duplicate"] == 1 and ignored["wrong_slot"] == 1 and ignored["wrong_digest"] == len(silent) == 2
