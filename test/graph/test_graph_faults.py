"""Faults and bad input in the graph: validation as pure functions, then whole
graphs with injected bad messages, a killed EV host, a killed and restarted agent, and a Byzantine
EV in the PoS rounds."""

from __future__ import annotations

import json
import math
import signal
from types import SimpleNamespace

import numpy as np
import pytest

from v2g_ros.graph.lockstep import Diagnostics, SlotCollector
from v2g_ros.graph.validation import (EvLimits, Rejection, validate_ev_setpoint, validate_ev_setpoint_columns,
                                      validate_ev_state, validate_ev_state_columns, validate_eva_setpoint)

LIMITS = {7: EvLimits(eva_id=1, capacity_kwh=24.0, p_charge_max_kw=6.0, p_discharge_max_kw=6.0)}


def ev_state(**changes) -> SimpleNamespace:
    fields = dict(timeslot=3, sender="/eva_1/ev_0007", ev_id=7, eva_id=1, soc=0.5, energy_kwh=12.0,
                  capacity_kwh=24.0, e_min_kwh=10.0, e_max_kwh=14.0, p_charge_max_kw=6.0, p_discharge_max_kw=5.5,
                  applied_power_kw=-2.0, soh_pct=97.46, equivalent_full_cycles=50.0, plugged_in=True,
                  available=True, departure_slot=15, stake_kwh=0.6)
    fields.update(changes)
    return SimpleNamespace(**fields)


# ---- validation as pure functions ------------------------------------------------------------
def test_a_well_formed_ev_state_passes():
    assert validate_ev_state(ev_state(), eva_id=1, fleet=LIMITS) is None


@pytest.mark.parametrize("changes, rejection", [
    (dict(soc=math.nan), Rejection.NON_FINITE),
    (dict(energy_kwh=math.inf), Rejection.NON_FINITE),
    (dict(p_charge_max_kw=-math.inf), Rejection.NON_FINITE),
    (dict(applied_power_kw=6.5), Rejection.OUT_OF_RANGE),  # above the 6 kW charger
    (dict(p_discharge_max_kw=7.0), Rejection.OUT_OF_RANGE),
    (dict(energy_kwh=25.0), Rejection.OUT_OF_RANGE),  # above the capacity
    (dict(soc=1.2), Rejection.OUT_OF_RANGE),
    (dict(e_min_kwh=15.0), Rejection.OUT_OF_RANGE),  # envelope upside down while plugged in
    (dict(ev_id=4242), Rejection.UNKNOWN_SENDER),
    (dict(eva_id=2), Rejection.WRONG_EVA),
], ids=["nan-soc", "inf-energy", "-inf-sop", "power-above-charger", "sop-above-charger",
        "energy-above-capacity", "soc-above-1", "envelope-inverted", "unknown-ev", "wrong-eva"])
def test_bad_ev_states_are_rejected(changes, rejection):
    assert validate_ev_state(ev_state(**changes), eva_id=1, fleet=LIMITS) is rejection


@pytest.mark.parametrize("power_kw, ev_id, eva_id, rejection", [
    (3.0, 7, 1, None),
    (-6.0, 7, 1, None),  # exactly the discharge limit
    (6.01, 7, 1, Rejection.OUT_OF_RANGE),
    (-1e6, 7, 1, Rejection.OUT_OF_RANGE),
    (math.nan, 7, 1, Rejection.NON_FINITE),
    (math.inf, 7, 1, Rejection.NON_FINITE),
    (1.0, 8, 1, Rejection.UNKNOWN_SENDER),  # addressed to another EV
    (1.0, 7, 0, Rejection.WRONG_EVA),
])
def test_ev_setpoint_validation(power_kw, ev_id, eva_id, rejection):
    msg = SimpleNamespace(timeslot=3, sender="/eva_1/pos_allocator", ev_id=ev_id, eva_id=eva_id, power_kw=power_kw)
    assert validate_ev_setpoint(msg, ev_id=7, eva_id=1, limits=LIMITS[7]) is rejection


@pytest.mark.parametrize("action, power_kw, rejection", [
    (0.2, 100.0, None), (1.5, 100.0, Rejection.OUT_OF_RANGE), (math.nan, 100.0, Rejection.NON_FINITE),
    (0.0, 800.0, Rejection.OUT_OF_RANGE), (0.0, -math.inf, Rejection.NON_FINITE)])
def test_eva_setpoint_validation(action, power_kw, rejection):
    msg = SimpleNamespace(eva_id=1, action=action, power_kw=power_kw)
    # An EVA of 100 EVs with 6 kW chargers: hardware range [-600, 600] kW.
    assert validate_eva_setpoint(msg, eva_id=1, fleet_power_low_kw=-600.0, fleet_power_high_kw=600.0) is rejection


def test_stale_duplicate_future_and_unknown_replies_change_nothing():
    collector = SlotCollector(expected=[1, 2, 3])
    collector.open(4)
    assert collector.offer(1, 4, "first") is None
    before = dict(collector.received)
    assert collector.offer(1, 4, "again") is Rejection.DUPLICATE
    assert collector.offer(2, 3, "late") is Rejection.STALE
    assert collector.offer(2, 5, "early") is Rejection.FUTURE
    assert collector.offer(9, 4, "stranger") is Rejection.UNKNOWN_SENDER
    assert collector.received == before and not collector.complete
    assert collector.missing() == [2, 3]
    assert collector.offer(2, 4) is None and collector.offer(3, 4) is None and collector.complete
    with pytest.raises(ValueError, match="timeslots only increase"):
        collector.open(4)


def test_a_late_copy_of_an_accepted_reply_is_a_duplicate_however_late():
    collector = SlotCollector(expected=[1, 2])
    collector.open(0)
    assert collector.offer(1, 0, "real") is None and collector.offer(2, 0, "real") is None
    collector.close()
    collector.open(1)
    collector.open(5)
    # EV 1's slot-0 reply was accepted: a copy is a duplicate five slots later too; an EV that
    # never replied for slot 3 is stale there.
    assert collector.offer(1, 0, "copy") is Rejection.DUPLICATE
    assert collector.offer(2, 3, "late") is Rejection.STALE
    assert collector.offer(1, -3, "corrupt") is Rejection.STALE
    assert collector.received == {}


@pytest.mark.parametrize("changes, rejection", [
    ({}, None), (dict(soc=math.nan), Rejection.NON_FINITE), (dict(energy_kwh=math.inf), Rejection.NON_FINITE),
    (dict(applied_power_kw=6.5), Rejection.OUT_OF_RANGE), (dict(p_discharge_max_kw=7.0), Rejection.OUT_OF_RANGE),
    (dict(energy_kwh=25.0), Rejection.OUT_OF_RANGE), (dict(soc=1.2), Rejection.OUT_OF_RANGE),
    (dict(e_min_kwh=15.0), Rejection.OUT_OF_RANGE), (dict(e_min_kwh=15.0, plugged_in=False), None),
    (dict(soh_pct=100.5), Rejection.OUT_OF_RANGE), (dict(stake_kwh=-0.1), Rejection.OUT_OF_RANGE),
    (dict(ev_id=4242), Rejection.UNKNOWN_SENDER)])
def test_batched_ev_state_entries_get_the_single_message_verdict(changes, rejection):
    """An EvStateArray entry is judged as the equivalent EvState: entry 1 carries the change, its
    neighbours (well formed) pass."""
    good, bad = ev_state(), ev_state(**changes)
    assert validate_ev_state(bad, eva_id=1, fleet=LIMITS) is rejection
    entries = [good, bad, good]
    columns = {name: np.array([getattr(e, name) for e in entries]) for name in vars(good)}
    known = np.array([e.ev_id in LIMITS for e in entries])
    limit = LIMITS[7]
    full = np.full(3, 1.0)
    verdicts = validate_ev_state_columns(columns, known, limit.capacity_kwh * full, limit.p_charge_max_kw * full,
                                         limit.p_discharge_max_kw * full)
    assert list(verdicts) == [None, rejection, None]


def test_batched_ev_setpoint_entries_get_the_single_message_verdict():
    power = np.array([3.0, -6.0, 6.01, -1e6, math.nan, math.inf, 1.0])
    known = np.array([True] * 6 + [False])
    verdicts = validate_ev_setpoint_columns(power, known, np.full(7, 6.0), np.full(7, 6.0))
    singles = [validate_ev_setpoint(SimpleNamespace(ev_id=7 if k else 8, eva_id=1, power_kw=p), ev_id=7, eva_id=1,
                                    limits=LIMITS[7]) for p, k in zip(power, known)]
    assert list(verdicts) == singles == [None, None, Rejection.OUT_OF_RANGE, Rejection.OUT_OF_RANGE,
                                         Rejection.NON_FINITE, Rejection.NON_FINITE, Rejection.UNKNOWN_SENDER]


def test_diagnostics_count_every_rejection_by_name():
    diagnostics = Diagnostics(["ev_timeouts"])
    assert diagnostics.count(Rejection.STALE) is True  # first of its kind: the node logs it
    assert diagnostics.count(Rejection.STALE) is False
    diagnostics.count("ev_timeouts", 3)
    names, values = diagnostics.as_lists()
    counters = dict(zip(names, values))
    assert counters["rejected_stale_timeslot"] == 2 and counters["ev_timeouts"] == 3
    assert counters["rejected_non_finite"] == 0 and diagnostics.rejected_total == 2


# ---- whole graphs ----------------------------------------------------------------------------


def _graph_modules():
    return pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")


SEED = 3
# slot_period_s paces the day (a slot opens at least 0.5 s after the previous one): a kill sent when
# the probe sees slot k then lands in slot k or k + 1, not wherever a fast day has got to.
FAST_TIMEOUTS = dict(ev_timeout_s=2.0, agent_timeout_s=2.0, pos_round_timeout_s=1.0, slot_timeout_s=15.0,
                     slot_period_s=0.5)


def _assert_parity(config_path, log_dir, policy="uncontrolled"):
    from graph_harness import day_results
    from test_graph_parity import in_process_day

    dso, evas = day_results(log_dir)
    _, expected = in_process_day(config_path, policy)
    np.testing.assert_allclose(np.array(dso["eva_power_kw"]), expected.eva_power_kw, rtol=0, atol=1e-9)
    for eva in evas:
        np.testing.assert_allclose(eva["power_kw"], expected.ev_power_kw[eva["ev_ids"]], rtol=0, atol=1e-9)
    return dso, evas


# The probe's injections are transient-local messages published before the graph starts; when each
# node matches the probe's publishers is discovery timing. No assertion depends on it as long as the
# messages arrive before the nodes write their counters at the day's end (the day is paced, 0.5 s a
# slot, far past discovery's seconds): every injected message is rejected for its content whenever
# it arrives, and of the two copies of EV 5's
# slot-0 state one is a duplicate whichever comes first and however late (lockstep.SlotCollector
# remembers accepted slots, so a copy arriving after slot 0 has closed is a duplicate, not stale).
def test_injected_bad_messages_are_rejected_counted_and_change_nothing(tmp_path):
    msgs = _graph_modules()
    from graph_harness import GraphProbe, bringup_args, running_graph, small_config, write_params

    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day
    from v2g_ros.core.keys import KeySet
    from v2g_ros.graph import launch
    from v2g_ros.graph.ev_logic import EvBatteries
    from v2g_ros.graph.messages import ev_state_messages
    from v2g_ros.graph.signing import Trust, make_key_set

    config_path = small_config(tmp_path)
    log_dir = tmp_path / "logs"
    # Paced, so late matches of the probe's publishers still land within the day.
    args = bringup_args(config_path, log_dir, SEED, params_files=[write_params(tmp_path, "paced.yaml",
                                                                               {"slot_period_s": 0.5})])
    # EVA 0's EVs are ids 0..5; their true slot-0 states, for well-formed copies to corrupt.
    day = build_day(load_config(config_path), SEED)
    # The bad messages carry valid signatures (a participant with its own key sending bad values):
    # the checks below the signature still reject them.
    args.keys = str(make_key_set(tmp_path / "keys", day))
    insider = Trust(KeySet.load(args.keys), [f"/eva_0/ev_{e:04d}" for e in range(6)] +
                    ["/eva_0/pos_allocator", "/eva_0/eva_agent", "/eva_1/eva_agent", "/eva_2/eva_agent"])

    def signed(msg):
        insider.sign(msg, mac_peer="/eva_0/pos_allocator")
        return msg

    true_states = ev_state_messages(EvBatteries(day, day.ev_index_of_eva(0)).report(),
                                    [f"/eva_0/ev_{e:04d}" for e in range(6)])

    def corrupted(ev, **changes):
        msg = true_states[ev]
        copy = msgs.EvState()
        for name in copy.get_fields_and_field_types():
            setattr(copy, name, getattr(msg, name))
        for name, value in changes.items():
            setattr(copy, name, value)
        return signed(copy)

    def eva_setpoint(topic_eva, **fields):
        msg = msgs.EvaSetpoint(timeslot=0, sender=f"/eva_{topic_eva}/eva_agent", eva_id=topic_eva, action=0.0,
                               power_kw=1.0)
        for name, value in fields.items():
            setattr(msg, name, value)
        return signed(msg)

    probe = GraphProbe(args.domain_id)
    try:
        probe.publish(msgs.EvState, "/eva_0/ev_0000/state", corrupted(0, soc=math.nan))
        probe.publish(msgs.EvState, "/eva_0/ev_0001/state", corrupted(1, eva_id=1))
        probe.publish(msgs.EvState, "/eva_0/ev_0002/state", corrupted(2, ev_id=9999))
        probe.publish(msgs.EvState, "/eva_0/ev_0003/state", corrupted(3, p_charge_max_kw=50.0))
        probe.publish(msgs.EvState, "/eva_0/ev_0004/state", corrupted(4, timeslot=-3))
        probe.publish(msgs.EvState, "/eva_0/ev_0005/state", corrupted(5))  # a copy: one of the two is a duplicate
        # EV 0's entry beyond its charger, EV 1's infinite: both EVs reject their entry.
        probe.publish(msgs.EvSetpointArray, "/eva_0/ev_setpoints",
                      signed(msgs.EvSetpointArray(timeslot=0, sender="/eva_0/pos_allocator", eva_id=0, ev_id=[0, 1],
                                                  power_kw=[1e6, math.inf])))
        probe.publish(msgs.EvaSetpoint, "/eva_0/setpoint", eva_setpoint(0, action=math.nan))
        probe.publish(msgs.EvaSetpoint, "/eva_1/setpoint", eva_setpoint(1, eva_id=0))
        probe.publish(msgs.EvaSetpoint, "/eva_2/setpoint", eva_setpoint(2, power_kw=1e6))
        with running_graph(args) as processes:
            probe.wait_for_slot(0, processes=processes)
            error = launch.wait_for_day(processes, args.day_timeout_s)
    finally:
        probe.close()
    assert error is None, error

    dso, evas = _assert_parity(config_path, log_dir)  # no rejected message changed the day
    allocator_0 = dict(zip(evas[0]["counter_names"], evas[0]["counter_values"]))
    assert allocator_0["rejected_non_finite"] >= 2  # the NaN EV state and the NaN action
    assert allocator_0["rejected_wrong_eva"] >= 1
    assert allocator_0["rejected_unknown_sender"] >= 1
    assert allocator_0["rejected_out_of_range"] >= 1
    assert allocator_0["rejected_stale_timeslot"] >= 1
    assert allocator_0["rejected_duplicate_timeslot"] >= 1
    assert dict(zip(evas[1]["counter_names"], evas[1]["counter_values"]))["rejected_wrong_eva"] >= 1
    assert dict(zip(evas[2]["counter_names"], evas[2]["counter_values"]))["rejected_out_of_range"] >= 1
    host_0 = json.loads((log_dir / "ev_host_0.json").read_text())
    assert host_0["rejected_out_of_range"] >= 1 and host_0["rejected_non_finite"] >= 1
    assert dso["counters"]["rejected_non_finite"] >= 1 and dso["counters"]["rejected_out_of_range"] >= 1
    assert dso["counters"]["rejected_wrong_eva"] >= 1


def test_killed_ev_host_marks_its_evs_unavailable_and_the_day_completes(tmp_path):
    _graph_modules()
    from graph_harness import (GraphProbe, bringup_args, by_name, day_results, running_graph, small_config,
                               wait_for_dso, write_params)

    from v2g_ros.core.config import load_config
    from v2g_ros.core.scenario import sample_scenario

    config_path = small_config(tmp_path)
    log_dir = tmp_path / "logs"
    args = bringup_args(config_path, log_dir, SEED, params_files=[write_params(tmp_path, "fast.yaml", FAST_TIMEOUTS)])
    kill_slot = 6
    probe = GraphProbe(args.domain_id)
    try:
        with running_graph(args) as processes:
            probe.wait_for_slot(kill_slot, processes=processes)
            by_name(processes, "ev_host_1").process.send_signal(signal.SIGKILL)
            assert wait_for_dso(processes, args.day_timeout_s) == 0
    finally:
        probe.close()

    dso, evas = day_results(log_dir)
    fleet = sample_scenario(load_config(config_path), SEED).fleet
    eva_1_ids = evas[1]["ev_ids"]
    assert sorted(evas[1]["lost"].tolist()) == sorted(eva_1_ids.tolist())
    counters_1 = dict(zip(evas[1]["counter_names"], evas[1]["counter_values"]))
    assert counters_1["ev_timeouts"] == len(eva_1_ids)  # each marked once, within ev_timeout_s
    assert dso["timed_out_slots"] == []  # the allocator's EV timeout kept the slots inside the DSO's
    assert dso["eva_unavailable_evs"][1] >= 1  # reported up to the DSO
    # A lost EV claims no ageing and no SOH gain: every EVA's degradation cost stays >= 0.
    assert min(dso["eva_degradation_cost"]) >= 0.0 and dso["F3"] >= 0.0
    eva_power = np.array(dso["eva_power_kw"])
    np.testing.assert_array_equal(eva_power[1, kill_slot + 1:], 0.0)
    # The other EVAs' EVs stayed inside their SOC bounds whenever plugged in and met their targets.
    boundary = np.arange(eva_power.shape[1] + 1)[None, :]
    for eva in (evas[0], evas[2], evas[3]):
        ids = eva["ev_ids"]
        soc = eva["energy_kwh"] / fleet.capacity_kwh[ids, None]
        plugged = (boundary >= fleet.arrival_slot[ids, None]) & (boundary <= fleet.departure_slot[ids, None])
        assert np.all(soc[plugged] >= fleet.soc_min[ids, None].repeat(soc.shape[1], 1)[plugged] - 1e-9)
        assert np.all(soc[plugged] <= fleet.soc_max[ids, None].repeat(soc.shape[1], 1)[plugged] + 1e-9)
        departure_soc = soc[np.arange(ids.size), fleet.departure_slot[ids]]
        assert np.all(departure_soc >= fleet.soc_departure_target[ids] - 1e-9)


def test_killed_agent_is_covered_by_a_held_setpoint_and_resumes_after_restart(tmp_path):
    _graph_modules()
    from graph_harness import (GraphProbe, bringup_args, by_name, day_results, restart, running_graph,
                               small_config, wait_for_dso, write_params)

    from v2g_ros.graph import launch

    config_path = small_config(tmp_path)
    log_dir = tmp_path / "logs"
    args = bringup_args(config_path, log_dir, SEED, params_files=[write_params(tmp_path, "fast.yaml", FAST_TIMEOUTS)])
    kill_slot, restart_slot = 4, 8
    probe = GraphProbe(args.domain_id)
    try:
        with running_graph(args) as processes:
            agent = by_name(processes, "eva_agent_2")
            probe.wait_for_slot(kill_slot, processes=processes)
            agent.process.send_signal(signal.SIGKILL)
            agent.process.wait(timeout=10)
            probe.wait_for_slot(restart_slot, processes=[p for p in processes if p is not agent])
            restart(agent, launch.graph_environment(args.domain_id))
            assert wait_for_dso(processes, args.day_timeout_s) == 0
    finally:
        probe.close()

    dso, evas = day_results(log_dir)
    held = evas[2]["held"]
    # The kill and the restart land when the probe has seen slots 4 and 8, which the graph may have
    # passed by a slot or two: the outage is one unbroken run of held slots from after the kill,
    # as long as the agent was away, and the restarted agent's setpoints are used again.
    held_slots = np.flatnonzero(held)
    assert held_slots.size >= 2 and np.all(np.diff(held_slots) == 1) and held_slots[0] >= kill_slot
    assert not held[-4:].any()
    # Every hold sent is counted; on the restart slot the agent's own setpoint may reach the DSO before
    # the hold does, so one counted hold may go unused.
    holds_sent = dict(zip(evas[2]["counter_names"], evas[2]["counter_values"]))["agent_silent_slots"]
    assert holds_sent in (held_slots.size, held_slots.size + 1)
    # The held setpoint is the previous projected power, kept inside this slot's feasible interval:
    # the DSO's projection took it unchanged (no violation charged to EVA 2 on held slots).
    np.testing.assert_allclose(evas[2]["budget_kw"][held_slots], evas[2]["setpoint_kw"][held_slots], atol=1e-6)
    # The only slot the DSO may wait out is the kill slot itself, when the SIGKILL landed after the
    # agent's setpoint reached the allocator but before it reached the DSO (docs/graph.md, "Faults").
    assert dso["timed_out_slots"] in ([], [int(held_slots[0]) - 1])


def test_byzantine_ev_cannot_get_an_invalid_allocation_committed(tmp_path):
    _graph_modules()
    from graph_harness import bringup_args, running_graph, small_config, write_params

    from v2g_ros.graph import launch

    config_path = small_config(tmp_path)
    log_dir = tmp_path / "logs"
    byzantine = [1, 7, 13, 19]  # one EV in each EVA: biased proposals, votes against the honest verdict
    params = write_params(tmp_path, "byzantine.yaml", dict(FAST_TIMEOUTS, byzantine_ev_ids=byzantine))
    args = bringup_args(config_path, log_dir, SEED, params_files=[params])
    with running_graph(args) as processes:
        error = launch.wait_for_day(processes, args.day_timeout_s)
    assert error is None, error
    # Every committed allocation is the rule's (the honest in-process day), though Byzantine
    # proposers were selected: their rounds were rejected and another proposer committed.
    dso, evas = _assert_parity(config_path, log_dir)
    counters = [dict(zip(e["counter_names"], e["counter_values"])) for e in evas]
    assert sum(c["pos_votes_against"] for c in counters) >= 1  # validators did vote proposals down
    assert sum(c["pos_rounds_rejected"] for c in counters) >= 1
    assert sum(int(e["rounds"].max()) for e in evas) > len(evas)  # some slot needed a second round
