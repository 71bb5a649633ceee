"""A gateway EV's contract from its charger's NotifyEVChargingNeeds (graph/ocpp/gateway_node.py
OcppEvNode, mapping.needs_contract): the state it reports, i.e. its ledger entry, without a graph."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")

from test_graph_setpoint_order import Captured  # noqa: E402

NEED_KWH, MAX_CHARGE_KW, MAX_DISCHARGE_KW = 12.0, 7.0, 5.0


@pytest.fixture(scope="module")
def day(tmp_path_factory):
    """The small day with 60 kWh batteries on 11 kW chargers: room for the worked example's need and limits."""
    import yaml
    from graph_harness import small_config

    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day

    path = small_config(tmp_path_factory.mktemp("cfg"))
    raw = yaml.safe_load(path.read_text())
    raw["fleet"] |= {"capacity_kwh": 60.0, "p_charge_max_kw": 11.0, "p_discharge_max_kw": 11.0}
    path.write_text(yaml.safe_dump(raw))
    return build_day(load_config(path), 3)


@pytest.fixture
def context():
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    context.try_shutdown()


def roomy_ev(day) -> int:
    """An EV whose charger and battery SOP at arrival allow more than the V2X limits, with room for the need."""
    from v2g_ros.graph import slot_steps

    fleet = day.scenario.fleet
    for i in range(fleet.n_ev):
        charge, discharge = slot_steps.slot_power_limits_kw(day, np.array([i]), day.arrival_energy_kwh[[i]])
        room_kwh = fleet.soc_max[i] * fleet.capacity_kwh[i] - day.arrival_energy_kwh[i]
        if charge[0] > MAX_CHARGE_KW and discharge[0] > MAX_DISCHARGE_KW and room_kwh > NEED_KWH:
            return i
    raise AssertionError("no EV of the small day has room for the worked example")


def plugged_in_ev(day, context, fleet_index: int, soc_reported: bool, version: str = "ocpp2.1"):
    """An OcppEvNode whose station connected (on `version`) and started a transaction at the EV's arrival slot."""
    from v2g_ros.graph.entry import lean_node_options
    from v2g_ros.graph.ev_nodes import SharedSlotData
    from v2g_ros.graph.lockstep import Diagnostics
    from v2g_ros.graph.ocpp import mapping
    from v2g_ros.graph.ocpp.central import StationEvent
    from v2g_ros.graph.ocpp.gateway_node import GATEWAY_COUNTERS, OcppEvNode

    gateway = SimpleNamespace(wall_slot_s=1.0, energy_resolution_kwh=1e-6, power_tolerance=0.1)
    diagnostics = Diagnostics(GATEWAY_COUNTERS)
    eva_id = int(day.scenario.fleet.eva_index[fleet_index])
    node = OcppEvNode(day, fleet_index, diagnostics, SharedSlotData(day, eva_id), gateway, "cs_x",
                      context=context, **lean_node_options())
    node.state_pub = Captured()
    battery = node.battery
    while battery.timeslot < battery.arrival_slot[0]:  # the idle slots before it plugs in
        battery.advance(np.zeros(1), battery.energy_kwh)
    node.on_station_event(StationEvent("cs_x", "connected", values={"version": version}))
    soc_pct = float(battery.energy_kwh[0] / battery.capacity_kwh[0]) * 100.0 if soc_reported else None
    node.on_station_event(StationEvent("cs_x", "started", "tx", mapping.MeterSample(0.0, 0.0, 0.0, soc_pct)))
    return node


def test_a_chargers_need_and_v2x_limits_are_the_evs_ledger_entry_within_its_battery_sop(day, context):
    from v2g_interfaces.msg import EvState

    from v2g_ros.graph import slot_steps
    from v2g_ros.graph.ocpp.central import StationEvent, _needs_values

    i = roomy_ev(day)
    node = plugged_in_ev(day, context, i, soc_reported=True)
    energy_kwh = float(node.battery.energy_kwh[0])
    needs = {"requested_energy_transfer": "AC_BPT",
             "ac_charging_parameters": {"energy_amount": NEED_KWH * 1000.0, "ev_min_current": 0, "ev_max_current": 32,
                                        "ev_max_voltage": 400},
             "v2x_charging_parameters": {"max_charge_power": MAX_CHARGE_KW * 1000.0,
                                         "max_discharge_power": MAX_DISCHARGE_KW * 1000.0}}
    node.on_station_event(StationEvent("cs_x", "needs", values=_needs_values(needs) | {"sent_iso": "2026-01-01T00:00:00"}))
    state = node.state_message()
    sop_charge, sop_discharge = slot_steps.slot_power_limits_kw(day, np.array([i]), node.battery.energy_kwh)
    assert state.p_charge_max_kw == min(MAX_CHARGE_KW, sop_charge[0]) == MAX_CHARGE_KW
    assert state.p_discharge_max_kw == min(MAX_DISCHARGE_KW, sop_discharge[0]) == MAX_DISCHARGE_KW
    departure = int(day.scenario.fleet.departure_slot[i])  # none given: the day's
    assert state.departure_slot == departure
    e_min, e_max = node.battery.e_min_kwh[0], node.battery.e_max_kwh[0]
    assert e_min[departure] == pytest.approx(energy_kwh + NEED_KWH, abs=1e-9)  # the need is due at departure
    assert np.all(e_max[node.battery.timeslot + 1:departure + 1] - e_max[node.battery.timeslot:departure]
                  <= day.scenario.eta_charge * MAX_CHARGE_KW * day.dt_h + 1e-9)  # charged at 7 kW at most
    assert (state.e_min_kwh, state.e_max_kwh) == (e_min[node.battery.timeslot + 1], e_max[node.battery.timeslot + 1])
    assert state.defaults_used == EvState.DEFAULT_DEPARTURE
    # the setpoint of the slot is clipped to the charger's limits too
    assert node.battery.clip(np.array([50.0]))[0] == MAX_CHARGE_KW
    assert node.battery.clip(np.array([-50.0]))[0] == -MAX_DISCHARGE_KW


def test_a_charger_that_tells_nothing_gets_the_days_contract_and_says_so(day, context):
    from v2g_interfaces.msg import EvState

    from v2g_ros.graph.ev_logic import EvBatteries
    from v2g_ros.graph.ocpp.central import StationEvent

    i = roomy_ev(day)
    node = plugged_in_ev(day, context, i, soc_reported=False)
    node.on_station_event(StationEvent("cs_x", "needs", values={"sent_iso": "2026-01-01T00:00:00"}))
    state = node.state_message()
    model = EvBatteries(day, np.array([i]))  # the day's EV on ev_battery's model, at the same boundary
    while model.timeslot < node.battery.timeslot:
        model.advance(np.zeros(1), model.energy_kwh)
    report = model.report()
    for name in ("energy_kwh", "e_min_kwh", "e_max_kwh", "p_charge_max_kw", "p_discharge_max_kw", "departure_slot"):
        assert getattr(state, name) == getattr(report, name)[0], name
    assert state.defaults_used == (EvState.DEFAULT_DEPARTURE | EvState.DEFAULT_SOC | EvState.DEFAULT_TARGET
                                   | EvState.DEFAULT_POWER_LIMITS)
    assert node.state_pub.messages[-1].defaults_used == state.defaults_used  # as published at the plug-in


def test_a_one_point_six_chargers_ev_cannot_discharge_from_its_plug_in_and_says_it_holds_the_days_contract(day, context):
    """1.6J charges only and tells no needs: from the StartTransaction on, the EV's discharge limit is 0
    (state, setpoint clip, and an envelope that never drains below the plug-in energy); the rest is
    the day's, all four defaults bits set."""
    from v2g_interfaces.msg import EvState

    from v2g_ros.graph import slot_steps

    i = roomy_ev(day)
    node = plugged_in_ev(day, context, i, soc_reported=False, version="ocpp1.6")
    battery = node.battery
    arrival, departure = int(battery.arrival_slot[0]), int(battery.departure_slot[0])
    energy_kwh = float(battery.energy_kwh[0])
    assert node.day_envelope_kwh[0][arrival + 1] < energy_kwh  # the day's envelope lets the EV discharge
    state = node.state_message()
    sop_charge, _ = slot_steps.slot_power_limits_kw(day, np.array([i]), battery.energy_kwh)
    assert state.p_discharge_max_kw == 0.0 and state.p_charge_max_kw == sop_charge[0] > 0.0
    assert battery.clip(np.array([-5.0]))[0] == 0.0
    assert np.all(battery.e_min_kwh[0][arrival:departure + 1] >= energy_kwh - 1e-9)
    assert state.departure_slot == int(day.scenario.fleet.departure_slot[i])
    assert state.defaults_used == (EvState.DEFAULT_DEPARTURE | EvState.DEFAULT_SOC | EvState.DEFAULT_TARGET
                                   | EvState.DEFAULT_POWER_LIMITS)
    assert node.state_pub.messages[-1].p_discharge_max_kw == 0.0  # as published at the plug-in
