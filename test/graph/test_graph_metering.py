"""The DSO counts the feeder load it has no report for: lost EVs at their worst case
(graph/feeder_meter.py), reserved out of the safety projection's headroom and added to the grid load.

Checked on the meter alone, then on a real DsoGridNode whose callbacks are fed one slot in-process
and unspun: every EV of EVA 0 lost while plugged in (a forged setpoint could drive them at full
charge), a transformer limit the other EVAs' proposals would reach by themselves.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from v2g_ros.graph.feeder_meter import LostEvMeter

SEED = 3


@pytest.fixture
def day(tmp_path):
    from graph_harness import small_config

    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day

    return build_day(load_config(small_config(tmp_path)), SEED)


def test_a_lost_ev_counts_at_its_charge_limit_while_plugged_in_until_its_battery_would_be_full(day):
    from v2g_ros.graph.ev_logic import EvBatteries

    fleet = day.scenario.fleet
    meter = LostEvMeter(day)
    ev = 0
    arrival, departure = int(fleet.arrival_slot[ev]), int(fleet.departure_slot[ev])
    assert meter.reserve(arrival - 1, [fleet.ev_id[ev]]) == 0.0  # not plugged in yet
    # The same EV simulated as its host does, driven at its charger's limit every slot (a forged setpoint).
    evs = EvBatteries(day, np.array([ev]))
    powers = []
    for k in range(arrival):
        evs.apply(np.zeros(1))
    for k in range(arrival, departure):
        applied = float(evs.apply(np.array([fleet.p_charge_max_kw[ev]]))[0])
        assert meter.reserve(k, [fleet.ev_id[ev]]) == pytest.approx(applied, abs=1e-12)
        powers.append(applied)
    energy = float(meter.energy_kwh[ev])
    assert meter.reserve(departure, [fleet.ev_id[ev]]) == 0.0  # gone
    assert powers[0] == pytest.approx(float(fleet.p_charge_max_kw[ev]))
    assert powers[-1] < 1e-6  # full at soc_max: the worst case stops growing
    assert energy <= fleet.soc_max[ev] * fleet.capacity_kwh[ev] + 1e-9
    assert meter.lost_ev_slots == departure - arrival
    assert meter.unmetered_energy_kwh == pytest.approx(sum(powers) * day.dt_h)


def test_a_reported_ev_is_metered_at_its_reported_energy(day):
    from v2g_ros.graph.ev_logic import EvBatteries

    meter = LostEvMeter(day)
    report = EvBatteries(day, day.ev_index_of_eva(0)).report()
    ledger = {name: np.array(getattr(report, name)) for name in ("ev_id", "energy_kwh", "plugged_in", "available")}
    ledger["plugged_in"][:] = True
    ledger["energy_kwh"] = ledger["energy_kwh"] * 0 + 1.5
    meter.observe(ledger)
    np.testing.assert_array_equal(meter.energy_kwh[day.ev_index_of_eva(0)], 1.5)
    assert meter.reserve(30, []) == 0.0 and meter.lost_ev_slots == 0


class Captured:
    def __init__(self):
        self.messages = []

    def publish(self, msg) -> None:
        self.messages.append(msg)


def test_the_dso_reserves_the_lost_evs_worst_case_and_counts_it_in_the_load(day):
    pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")
    import rclpy
    from v2g_interfaces.msg import EvaSetpoint, EvaState

    from v2g_ros.graph import topics
    from v2g_ros.graph.dso_node import DsoGridNode
    from v2g_ros.graph.entry import lean_node_options
    from v2g_ros.graph.ev_logic import EvBatteries
    from v2g_ros.graph.messages import ev_state_array

    fleet = day.scenario.fleet
    fleet.arrival_slot[:] = 0  # every EV plugged in from slot 0
    exogenous_kw = float(day.scenario.profiles.net_exogenous_kw()[0])
    # Room for 50 kW of EV charging: the other EVAs' 18 EVs at 6 kW would take 108 kW.
    limit_kw = exogenous_kw + 50.0
    day.scenario.grid = dataclasses.replace(day.scenario.grid, transformer_kva=limit_kw / day.scenario.grid.power_factor)
    context = rclpy.Context()
    rclpy.init(context=context)
    dso = DsoGridNode(day, slot_timeout_s=40.0, startup_timeout_s=120.0, context=context, **lean_node_options())
    for name in ("grid_pub", "indices_pub", "diag_pub"):
        setattr(dso, name, Captured())
    reports = []
    try:
        for g in range(day.n_eva):
            report = EvBatteries(day, day.ev_index_of_eva(g)).report()
            reports.append(report)
            report.plugged_in[:] = True
            report.e_min_kwh[:] = report.energy_kwh
            report.e_max_kwh[:] = report.capacity_kwh * 0.9
            report.p_charge_max_kw[:] = fleet.p_charge_max_kw[day.ev_index_of_eva(g)]
            report.available[:] = g != 0  # EVA 0: every EV lost
            dso.on_ledger(ev_state_array(0, topics.allocator_name(g), g, report), g)
        assert dso.phase == "propose"
        for g in range(day.n_eva):
            dso.on_setpoint(EvaSetpoint(timeslot=0, sender=topics.agent_name(g), eva_id=g, action=1.0,
                                        power_kw=dso.hw_high[g]), g)
        budget = np.array(dso.grid_pub.messages[-1].eva_power_budget_kw)
        lost_kw = float(fleet.p_charge_max_kw[day.ev_index_of_eva(0)].sum())
        assert dso.meter.unmetered_kw[0] == pytest.approx(lost_kw)
        assert budget[0] == 0.0
        # The projection left the lost EVs' worst case out of the headroom: without it the others got 50 kW.
        assert exogenous_kw + lost_kw + budget.sum() == pytest.approx(limit_kw, abs=1e-6)
        # Closing slot 0: the grid load holds the metered EVAs and the lost EVs' worst case.
        for g in range(day.n_eva):
            dso.on_ledger(ev_state_array(1, topics.allocator_name(g), g, reports[g]), g)
            dso.on_eva_state(EvaState(timeslot=0, sender=topics.allocator_name(g), eva_id=g,
                                      power_kw=float(budget[g])), g)
        assert dso.grid_load_kw[0] == pytest.approx(limit_kw, abs=1e-6)
    finally:
        dso.destroy_node()
        context.try_shutdown()


def test_an_eva_whose_reports_timed_out_is_not_waited_for_and_its_evs_count_at_their_worst_case(day):
    pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")
    import rclpy
    from v2g_interfaces.msg import EvaSetpoint, EvaState

    from v2g_ros.graph import topics
    from v2g_ros.graph.dso_node import DsoGridNode
    from v2g_ros.graph.entry import lean_node_options
    from v2g_ros.graph.ev_logic import EvBatteries
    from v2g_ros.graph.messages import ev_state_array

    fleet = day.scenario.fleet
    fleet.arrival_slot[:] = 0
    context = rclpy.Context()
    rclpy.init(context=context)
    dso = DsoGridNode(day, slot_timeout_s=40.0, startup_timeout_s=120.0, context=context, **lean_node_options())
    for name in ("grid_pub", "indices_pub", "diag_pub"):
        setattr(dso, name, Captured())
    alive = range(day.n_eva - 1)  # the last EVA's allocator is gone
    reports = {g: EvBatteries(day, day.ev_index_of_eva(g)).report() for g in alive}
    try:
        for k in (0, 1):
            for g in alive:
                dso.on_ledger(ev_state_array(k, topics.allocator_name(g), g, reports[g]), g)
                if k:
                    dso.on_eva_state(EvaState(timeslot=k - 1, sender=topics.allocator_name(g), eva_id=g), g)
            if k == 0:
                assert dso.phase == "collect"  # slot 0 waits for the last EVA: its timeout closes it
                dso.on_timeout()
            assert dso.phase == "propose" and dso.timeslot == k  # slot 1 did not wait
            for g in alive:
                dso.on_setpoint(EvaSetpoint(timeslot=k, sender=topics.agent_name(g), eva_id=g), g)
            assert dso.timeslot == k + 1  # projected without the last EVA's setpoint
        assert dso.timed_out_slots == [0] and dso.lost_eva_slots == 2
        assert not dso.violations.any()  # the lost EVA's [0, 0] interval holds its 0 kW
        lost = day.ev_index_of_eva(day.n_eva - 1)
        assert dso.meter.unmetered_kw[0] == pytest.approx(float(fleet.p_charge_max_kw[lost].sum()))
        assert dso.meter.lost_ev_slots == 2 * lost.size
    finally:
        dso.destroy_node()
        context.try_shutdown()
