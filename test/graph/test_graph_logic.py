"""Pure parts of the graph without ROS: the EV battery stepping, the agent observation and the PoS
participant (honest, Byzantine, tampered digest), checked against hand-computed values and the core."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graph_harness import small_config
from v2g_ros.core import battery, days
from v2g_ros.core.config import load_config
from v2g_ros.core.env import V2GVecEnv
from v2g_ros.core.pos import consensus
from v2g_ros.graph import slot_steps
from v2g_ros.graph.agent_node import GraphPolicy
from v2g_ros.graph.ev_logic import EvBatteries
from v2g_ros.graph.pos_participant import Call, PosParticipant, SlotContextCache, VoteOut, slot_context

SEED = 3


@pytest.fixture(scope="module")
def config_path(tmp_path_factory):
    return small_config(tmp_path_factory.mktemp("cfg"))


@pytest.fixture(scope="module")
def day(config_path):
    return days.build_day(load_config(config_path), SEED)


def test_day_file_round_trips_the_day(day, tmp_path):
    days.save_day(day, tmp_path / "day.npz")
    loaded = days.load_day(tmp_path / "day.npz")
    for name in days.FLEET_ARRAYS:
        np.testing.assert_array_equal(getattr(loaded.scenario.fleet, name), getattr(day.scenario.fleet, name))
    for name in days.PROFILE_ARRAYS:
        np.testing.assert_array_equal(getattr(loaded.scenario.profiles, name), getattr(day.scenario.profiles, name))
    for name in days.DAY_ARRAYS:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(day, name))
    assert (loaded.battery_params, loaded.pos_params) == (day.battery_params, day.pos_params)
    assert (loaded.scenario.time, loaded.scenario.grid, loaded.scenario.costs) == (
        day.scenario.time, day.scenario.grid, day.scenario.costs)
    assert (loaded.scenario.seed, loaded.scenario.eta_charge, loaded.n_eva) == (SEED, day.scenario.eta_charge, 4)


def _plugged_at(day, k):
    fleet = day.scenario.fleet
    return int(np.flatnonzero((fleet.arrival_slot <= k) & (k < fleet.departure_slot - 2))[0])


def test_ev_applies_power_with_the_efficiency_convention(day):
    n = _plugged_at(day, 4)
    ev = EvBatteries(day, np.array([n]))
    for _ in range(4):
        ev.apply(np.zeros(1))
    start_kwh = float(ev.energy_kwh[0])
    assert start_kwh == pytest.approx(day.scenario.fleet.soc_arrival[n] * 24.0)  # idle since arrival
    ev.apply(np.array([2.0]))  # 2 kW for 1 h at eta_charge 0.95 -> +1.9 kWh
    assert ev.energy_kwh[0] == pytest.approx(start_kwh + 1.9, abs=1e-12)
    ev.apply(np.array([-3.0]))  # 3 kW out for 1 h at eta_discharge 0.95 -> -3 / 0.95 kWh
    assert ev.energy_kwh[0] == pytest.approx(start_kwh + 1.9 - 3.0 / 0.95, abs=1e-12)
    assert ev.report().applied_power_kw[0] == -3.0 and ev.report().timeslot == 6


def test_ev_clips_its_setpoint_to_its_own_sop_and_idles_when_unplugged(day):
    n = _plugged_at(day, 4)
    ev = EvBatteries(day, np.array([n]))
    for _ in range(4):
        ev.apply(np.zeros(1))
    charge_kw, _ = ev.power_limits_kw()
    expected_charge = min(6.0, float(battery.sop_limits_kw(ev.energy_kwh / 24.0, np.array([24.0]), day.battery_params,
                                                           1.0, 0.2, 0.9)[0][0]) / 0.95)
    assert charge_kw[0] == pytest.approx(expected_charge, rel=1e-12)
    assert ev.apply(np.array([5.9]))[0] == pytest.approx(min(5.9, expected_charge))
    late = int(np.argmax(day.scenario.fleet.arrival_slot))
    idle = EvBatteries(day, np.array([late]))
    before = idle.energy_kwh.copy()
    assert idle.apply(np.array([4.0]))[0] == 0.0 and np.array_equal(idle.energy_kwh, before)


def _ev_at_soc(day, soc):
    """An EV plugged in at slot 4 with its energy set to ``soc`` of its capacity before slot 4's limits."""
    n = _plugged_at(day, 4)
    ev = EvBatteries(day, np.array([n]))
    for _ in range(4):
        ev.apply(np.zeros(1))
    ev.energy_kwh = np.array([soc * ev.capacity_kwh[0]])
    return ev


def test_ev_charging_at_its_sop_limit_stops_at_soc_max(day):
    ev = _ev_at_soc(day, 0.80)
    charge_kw, _ = ev.power_limits_kw()
    q_kwh = ev.capacity_kwh[0]
    # the SOP limit alone would overshoot: (0.80 Q + eta_ch p dt) / Q > 0.90 (0.90102 on the default fleet)
    assert (0.80 * q_kwh + 0.95 * charge_kw[0]) / q_kwh > 0.9 + 1e-4
    applied = ev.apply(charge_kw.copy())
    assert applied[0] == pytest.approx((0.9 - 0.8) * q_kwh / 0.95, rel=1e-12)  # (soc_max Q - e) / (eta_ch dt)
    assert abs(ev.energy_kwh[0] / q_kwh - 0.9) <= 1e-12
    assert ev.report().soc[0] <= 0.9 + 1e-12


def test_ev_discharging_at_its_sop_limit_stops_at_soc_min(day):
    # On the default cells the discharge SOP stays inside soc_min (the terminal voltage is below U_oc);
    # a pack rated at 2.5 V per cell, below its open-circuit voltage, would deliver more than the headroom.
    low_rated = dataclasses.replace(day, battery_params=dataclasses.replace(day.battery_params,
                                                                            cell_nominal_voltage_v=2.5))
    ev = _ev_at_soc(low_rated, 0.22)
    _, discharge_kw = ev.power_limits_kw()
    q_kwh = ev.capacity_kwh[0]
    assert (0.22 * q_kwh - discharge_kw[0] / 0.95) / q_kwh < 0.2 - 1e-3  # the SOP limit alone goes below soc_min
    applied = ev.apply(-discharge_kw)
    assert applied[0] == pytest.approx(-(0.22 - 0.2) * q_kwh * 0.95, rel=1e-12)  # (e - soc_min Q) eta_dis / dt
    assert abs(ev.energy_kwh[0] / q_kwh - 0.2) <= 1e-12


def test_ev_above_soc_max_may_idle_or_discharge_but_not_charge(day):
    ev = _ev_at_soc(day, 0.95)
    assert ev.apply(np.array([3.0]))[0] == 0.0
    ev = _ev_at_soc(day, 0.95)
    assert ev.apply(np.array([-2.0]))[0] == -2.0


def test_ev_reports_soh_after_the_day_from_the_core_aging_model(day):
    index = day.ev_index_of_eva(0)
    evs = EvBatteries(day, index)
    rng = np.random.default_rng(0)
    while not evs.day_over:
        charge, discharge = evs.power_limits_kw()
        evs.apply(rng.uniform(-discharge, charge))
    soc = evs.energy_trajectory_kwh / day.scenario.fleet.capacity_kwh[index, None]
    expected, _ = battery.age_over_trajectory(soc, battery.initial_aging_state(index.size, day.battery_params),
                                              day.battery_params, 1.0)
    np.testing.assert_array_equal(evs.report().soh_pct, expected)
    assert np.all(expected < day.initial_soh_pct[index])  # a day of cycling ages every plugged EV


def test_agent_observation_equals_the_environment_observation(day, config_path):
    """The 28 numbers the agent assembles from GridState and its ledger are the env's (obs order)."""
    config = load_config(config_path)
    env = V2GVecEnv(config, scenarios=[day.scenario])
    obs = env.reset()
    for k in range(6):
        window = env._load_window()[0]
        moved = env.eva_energy_moved_kwh[0]
        energy = env._eva_energy_kwh()[0]
        for g in range(env.n_agents):
            row = slot_steps.agent_observation(window, float(env.tariff[0, k]), float(energy[g]), float(moved[g]))
            np.testing.assert_array_equal(row, obs[0, g])
        obs, *_ = env.step(np.full((1, env.n_agents), 0.3))


def test_policy_parameter_is_checked_and_fallbacks_are_explicit(day):
    with pytest.raises(ValueError, match="policy = 'greedy'"):
        GraphPolicy(day, 0, "greedy", "")
    with pytest.raises(FileNotFoundError, match="policy:=zero|uncontrolled"):
        GraphPolicy(day, 0, "checkpoint", "/nonexistent/macpo.pt")
    zero, uncontrolled = GraphPolicy(day, 0, "zero", ""), GraphPolicy(day, 0, "uncontrolled", "")
    assert (zero.action(lambda: None, lambda: None), uncontrolled.action(lambda: None, lambda: None)) == (0.0, 1.0)
    assert zero.version == 0


def _round_setup(day, eva_id=0, k=5, setpoint_kw=8.0, byzantine=(), shared=False):
    index = day.ev_index_of_eva(eva_id)
    evs = EvBatteries(day, index)
    for _ in range(k):
        evs.apply(np.zeros(index.size))
    report = evs.report()
    ledger = {name: np.asarray(getattr(report, name)) for name in
              ("ev_id", "soc", "energy_kwh", "capacity_kwh", "e_min_kwh", "e_max_kwh", "p_charge_max_kw",
               "p_discharge_max_kw", "applied_power_kw", "soh_pct", "equivalent_full_cycles", "plugged_in",
               "available", "departure_slot", "stake_kwh")}
    context = slot_context(day, eva_id, k, setpoint_kw, ledger)
    cache = SlotContextCache(day, eva_id) if shared else None  # one per process, as in an EV host
    participants = {int(e): PosParticipant(day, eva_id, int(e), int(e) in byzantine, cache) for e in report.ev_id}
    for p in participants.values():
        p.on_ledger(k, ledger)
    return context, participants


def _play_round(context, participants, round_index=0, tamper=None):
    proposer = context.proposer_ev_id(round_index)
    call = Call(context.timeslot, round_index, proposer, context.setpoint_kw)
    proposals = [out for p in participants.values() for out in p.on_call(call)]
    assert len(proposals) == 1 and proposals[0].proposer_ev_id == proposer
    proposal = proposals[0]
    power = proposal.power_kw.copy() if tamper is None else tamper(proposal.power_kw.copy())
    votes = [out for e, p in participants.items() if e != proposer
             for out in p.on_proposal(context.timeslot, round_index, proposer, proposal.setpoint_kw,
                                      proposal.ev_ids, power, proposal.digest)]
    return proposal, votes


def test_honest_round_proposes_the_rule_and_the_committee_approves(day):
    context, participants = _round_setup(day)
    proposal, votes = _play_round(context, participants)
    np.testing.assert_array_equal(proposal.power_kw, context.rule_allocation.power_kw)
    committee, _ = context.committee(0)
    assert sorted(v.round for v in votes) == [0] * len(committee) and all(isinstance(v, VoteOut) for v in votes)
    assert all(v.approve and v.reason == consensus.VoteReason.OK for v in votes)


def test_tampered_powers_fail_the_digest_check(day):
    context, participants = _round_setup(day)

    def shift(power):
        power[0] += 0.5
        return power

    _, votes = _play_round(context, participants, tamper=shift)
    assert votes and all(not v.approve and v.reason == consensus.VoteReason.DIGEST for v in votes)


def test_byzantine_proposer_is_rejected_by_honest_validators(day):
    context, _ = _round_setup(day)
    proposer = context.proposer_ev_id(0)
    context, participants = _round_setup(day, byzantine={proposer})
    proposal, votes = _play_round(context, participants)
    assert not np.allclose(proposal.power_kw, context.rule_allocation.power_kw)
    assert votes and not any(v.approve for v in votes)


def test_a_block_naming_the_wrong_proposer_is_voted_down_with_the_proposer_code(day):
    context, participants = _round_setup(day)
    proposer = context.proposer_ev_id(0)
    impostor = next(e for e in participants if e != proposer)
    call = Call(context.timeslot, 0, proposer, context.setpoint_kw)
    for p in participants.values():
        p.on_call(call)
    block = consensus.make_proposal(context.eva_id, context.timeslot, 0, impostor, context.setpoint_kw,
                                    context.ev_ids, context.rule_allocation.power_kw)
    votes = [out for e, p in participants.items() if e != impostor
             for out in p.on_proposal(block.timeslot, 0, impostor, block.setpoint_kw, block.ev_ids, block.power_kw,
                                      block.digest)]
    # Code 6 travels as itself (PosVote.reason carries every core VoteReason, not RULE).
    assert votes and all(not v.approve and v.reason == consensus.VoteReason.PROPOSER == 6 for v in votes)


@pytest.mark.parametrize("byzantine", [(), "proposer"], ids=["honest", "byzantine-proposer"])
def test_participants_sharing_a_process_cache_vote_as_they_would_alone(day, byzantine):
    context, _ = _round_setup(day)
    bad = {context.proposer_ev_id(0)} if byzantine else set()
    results = []
    for shared in (False, True):
        context, participants = _round_setup(day, byzantine=bad, shared=shared)
        proposal, votes = _play_round(context, participants)
        results.append((proposal.digest, [(v.round, v.digest, v.approve, v.reason) for v in votes]))
    assert results[0] == results[1] and results[0][1]


def test_pos_vote_reason_constants_are_the_core_vote_reasons():
    """PosVote.msg names every core VoteReason code (0-8), with the same values."""
    msgs = pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")
    constants = {name.removeprefix("REASON_"): getattr(msgs.PosVote, name) for name in dir(msgs.PosVote)
                 if name.startswith("REASON_")}
    assert constants == {reason.name: int(reason) for reason in consensus.VoteReason}


def test_ev_state_array_round_trips_a_ledger_column_by_column(day):
    """The SoA EvStateArray carries a ledger exactly (dtypes and values), through serialization."""
    pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")
    from rclpy.serialization import deserialize_message, serialize_message
    from v2g_interfaces.msg import EvStateArray

    from v2g_ros.graph.ev_logic import EvBatteries
    from v2g_ros.graph.messages import LEDGER_FIELDS, ev_state_array, ledger_arrays

    batteries = EvBatteries(day, day.ev_index_of_eva(1))
    batteries.apply(np.full(batteries.n_ev, 2.0))
    report = batteries.report()
    raw = serialize_message(ev_state_array(report.timeslot, "/eva_1/ev_fleet", 1, report))
    ledger = ledger_arrays(deserialize_message(raw, EvStateArray))
    for name in LEDGER_FIELDS:
        expected = np.asarray(getattr(report, name))
        assert ledger[name].shape == expected.shape and np.array_equal(ledger[name], expected), name
