"""Conversions between the graph's numpy views and v2g_interfaces messages (ROS import only here
and in the node modules)."""

from __future__ import annotations

import array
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
# array.array type codes of EvStateArray's numeric columns (uint32[] ev_id, int32[] departure_slot,
# float64[] the rest); the bool[] columns are Python lists in rclpy.
_INTEGER_CODES = {"ev_id": "I", "departure_slot": "i"}
_BOOL_FIELDS = ("plugged_in", "available")
_NUMPY_TYPES = {"ev_id": np.int64, "departure_slot": np.int64, "plugged_in": bool, "available": bool}
LEDGER_DTYPES = {name: _NUMPY_TYPES.get(name, np.float64) for name in LEDGER_FIELDS}


def typed_array(code: str, values) -> array.array:
    """values as the array.array an rclpy primitive-sequence field stores: assigned in one copy,
    where a list or ndarray would be checked and converted element by element."""
    dtype = {"d": np.float64, "I": np.uint32, "i": np.int32}[code]
    out = array.array(code)
    out.frombytes(np.ascontiguousarray(values, dtype=dtype).tobytes())
    return out


def find_sorted_ids(sorted_ids: np.ndarray, ev_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position, known): where each of ev_ids sits in the ascending sorted_ids (a valid index even
    for an unknown id) and whether it is there."""
    position = np.minimum(np.searchsorted(sorted_ids, ev_ids), sorted_ids.size - 1)
    return position, sorted_ids[position] == ev_ids


def ledger_of_rows(rows) -> dict[str, np.ndarray]:
    """Column arrays of per-EV rows of LEDGER_FIELDS values (in the given order)."""
    columns = list(zip(*rows)) or [()] * len(LEDGER_FIELDS)
    return {name: np.array(column, dtype=LEDGER_DTYPES[name]) for name, column in zip(LEDGER_FIELDS, columns)}


def ledger_arrays(msg) -> dict[str, np.ndarray]:
    """Column arrays of an EvStateArray (one entry per EV, in the message's order)."""
    return {name: np.asarray(getattr(msg, name), dtype=LEDGER_DTYPES[name]) for name in LEDGER_FIELDS}


def ev_state_array(timeslot: int, sender: str, eva_id: int, columns) -> EvStateArray:
    """An EvStateArray of `columns` (LEDGER_FIELDS -> per-EV values: a ledger, or an EvReport)."""
    msg = EvStateArray()
    msg.timeslot = int(timeslot)
    msg.stamp_ns = now_ns()
    msg.sender = sender
    msg.eva_id = int(eva_id)
    get = columns.__getitem__ if isinstance(columns, dict) else lambda name: getattr(columns, name)
    for name in LEDGER_FIELDS:
        values = get(name)
        if name in _BOOL_FIELDS:
            setattr(msg, name, np.asarray(values, dtype=bool).tolist())
        else:
            setattr(msg, name, typed_array(_INTEGER_CODES.get(name, "d"), values))
    return msg


def diagnostics_message(timeslot: int, sender: str, warn: bool, text: str, counters) -> NodeDiagnostics:
    """A node's per-slot NodeDiagnostics: WARN when `warn`, the counters as name/value lists."""
    msg = NodeDiagnostics()
    msg.timeslot, msg.stamp_ns, msg.sender = int(timeslot), now_ns(), sender
    msg.level = NodeDiagnostics.LEVEL_WARN if warn else NodeDiagnostics.LEVEL_OK
    msg.message = text
    msg.counter_names, msg.counter_values = counters.as_lists()
    return msg
