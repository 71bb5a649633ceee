"""Conversions between the graph's numpy views and v2g_interfaces messages (ROS import only here
and in the node modules)."""

from __future__ import annotations

import time

import numpy as np
from v2g_interfaces.msg import EvState, EvStateArray, NodeDiagnostics

from v2g_ros.graph.ev_logic import EvReport


def now_ns() -> int:
    return time.time_ns()


def ev_state_messages(report: EvReport, sender: str | list[str]) -> list[EvState]:
    senders = [sender] * report.ev_id.size if isinstance(sender, str) else sender
    messages = []
    for n in range(report.ev_id.size):
        msg = EvState()
        msg.timeslot = int(report.timeslot)
        msg.stamp_ns = now_ns()
        msg.sender = senders[n]
        msg.ev_id = int(report.ev_id[n])
        msg.eva_id = int(report.eva_id[n])
        msg.soc = float(report.soc[n])
        msg.energy_kwh = float(report.energy_kwh[n])
        msg.capacity_kwh = float(report.capacity_kwh[n])
        msg.e_min_kwh = float(report.e_min_kwh[n])
        msg.e_max_kwh = float(report.e_max_kwh[n])
        msg.p_charge_max_kw = float(report.p_charge_max_kw[n])
        msg.p_discharge_max_kw = float(report.p_discharge_max_kw[n])
        msg.applied_power_kw = float(report.applied_power_kw[n])
        msg.soh_pct = float(report.soh_pct[n])
        msg.equivalent_full_cycles = float(report.equivalent_full_cycles[n])
        msg.plugged_in = bool(report.plugged_in[n])
        msg.available = bool(report.available[n])
        msg.departure_slot = int(report.departure_slot[n])
        msg.stake_kwh = float(report.stake_kwh[n])
        messages.append(msg)
    return messages


LEDGER_FIELDS = ("ev_id", "soc", "energy_kwh", "capacity_kwh", "e_min_kwh", "e_max_kwh", "p_charge_max_kw",
                 "p_discharge_max_kw", "applied_power_kw", "soh_pct", "equivalent_full_cycles", "plugged_in",
                 "available", "departure_slot", "stake_kwh")


def ledger_arrays(states) -> dict[str, np.ndarray]:
    """Column arrays of a sequence of EvState messages (in the given order)."""
    return {name: np.array([getattr(s, name) for s in states]) for name in LEDGER_FIELDS}


def ev_state_array(timeslot: int, sender: str, eva_id: int, states: list[EvState]) -> EvStateArray:
    msg = EvStateArray()
    msg.timeslot = int(timeslot)
    msg.stamp_ns = now_ns()
    msg.sender = sender
    msg.eva_id = int(eva_id)
    msg.states = states
    return msg


def diagnostics_message(timeslot: int, sender: str, warn: bool, text: str, counters) -> NodeDiagnostics:
    """A node's per-slot NodeDiagnostics: WARN when `warn`, the counters as name/value lists."""
    msg = NodeDiagnostics()
    msg.timeslot, msg.stamp_ns, msg.sender = int(timeslot), now_ns(), sender
    msg.level = NodeDiagnostics.LEVEL_WARN if warn else NodeDiagnostics.LEVEL_OK
    msg.message = text
    msg.counter_names, msg.counter_values = counters.as_lists()
    return msg
