"""Validation of incoming graph messages: pure functions, no ROS import (tested without a graph).

Every node runs each message through one of the validators below and then through its
SlotCollector (v2g_ros.graph.lockstep). A rejected message changes no state; its Rejection is
counted under its name in the node's NodeDiagnostics. Validators read message attributes only, so
they accept the generated v2g_interfaces messages and any object with the same fields.

Range rules (tolerance ABS_TOL_KW absorbs rounding, not physics):
- powers within the hardware (charger) limits of the EV, or within [-sum discharge, +sum charge]
  of the EVA's fleet; SOC in [0, 1]; energy in [0, capacity]; SOP limits >= 0 and at most the charger
  limits; a policy action in [-1, 1].
Anything above is an out-of-range message, never clipped silently: clipping to the SOP is the EV's
own physics (ev_battery), applied only to in-range setpoints.

The batched messages (EvStateArray, EvSetpointArray: one entry per EV) are checked entry by entry
with the same rules, vectorised (*_columns below): each entry gets the Rejection the scalar
validator would give the equivalent single message.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

ABS_TOL_KW = 1e-6
ABS_TOL_KWH = 1e-6


class Rejection(str, enum.Enum):
    """Why a message was rejected; the value is the NodeDiagnostics counter name."""

    NON_FINITE = "rejected_non_finite"
    OUT_OF_RANGE = "rejected_out_of_range"
    UNKNOWN_SENDER = "rejected_unknown_sender"
    WRONG_EVA = "rejected_wrong_eva"
    STALE = "rejected_stale_timeslot"
    DUPLICATE = "rejected_duplicate_timeslot"
    FUTURE = "rejected_future_timeslot"
    BAD_DIGEST = "rejected_bad_digest"
    UNSIGNED = "rejected_unsigned"  # no signature (graph/signing.py)
    BAD_SIGNATURE = "rejected_bad_signature"  # a signature that is not the owner's


@dataclass(frozen=True)
class EvLimits:
    """Hardware facts of one EV, known to its allocator from the scenario (Fleet)."""

    eva_id: int
    capacity_kwh: float
    p_charge_max_kw: float
    p_discharge_max_kw: float


def _all_finite(msg, names: Iterable[str]) -> bool:
    for name in names:
        value = getattr(msg, name)
        if isinstance(value, (float, int)):
            if not math.isfinite(value):
                return False
        elif not all(map(math.isfinite, value)):
            return False
    return True


def _within(value: float, low: float, high: float, tol: float) -> bool:
    return low - tol <= value <= high + tol


EV_STATE_FLOATS = ("soc", "energy_kwh", "capacity_kwh", "e_min_kwh", "e_max_kwh", "p_charge_max_kw",
                   "p_discharge_max_kw", "applied_power_kw", "soh_pct", "equivalent_full_cycles",
                   "stake_kwh")


def validate_ev_state(msg, eva_id: int, fleet: Mapping[int, EvLimits]) -> Rejection | None:
    """An EvState reaching the allocator of EVA `eva_id`, whose EVs are the keys of `fleet`."""
    if msg.eva_id != eva_id:
        return Rejection.WRONG_EVA
    limits = fleet.get(msg.ev_id)
    if limits is None:
        return Rejection.UNKNOWN_SENDER
    if not _all_finite(msg, EV_STATE_FLOATS):
        return Rejection.NON_FINITE
    in_range = (
        _within(msg.soc, 0.0, 1.0, 1e-9)
        and _within(msg.capacity_kwh, ABS_TOL_KWH, limits.capacity_kwh, ABS_TOL_KWH)
        and _within(msg.energy_kwh, 0.0, msg.capacity_kwh, ABS_TOL_KWH)
        and _within(msg.p_charge_max_kw, 0.0, limits.p_charge_max_kw, ABS_TOL_KW)
        and _within(msg.p_discharge_max_kw, 0.0, limits.p_discharge_max_kw, ABS_TOL_KW)
        and _within(msg.applied_power_kw, -limits.p_discharge_max_kw, limits.p_charge_max_kw, ABS_TOL_KW)
        and (not msg.plugged_in or msg.e_min_kwh <= msg.e_max_kwh + ABS_TOL_KWH)
        and _within(msg.soh_pct, 0.0, 100.0, 1e-9)
        and msg.stake_kwh >= 0.0
    )
    return None if in_range else Rejection.OUT_OF_RANGE


def validate_ev_setpoint(msg, ev_id: int, eva_id: int, limits: EvLimits) -> Rejection | None:
    """A setpoint (one EV's entry of an EvSetpointArray) reaching EV `ev_id`:
    out-of-range means beyond the charger, not the SOP."""
    if msg.eva_id != eva_id:
        return Rejection.WRONG_EVA
    if msg.ev_id != ev_id:
        return Rejection.UNKNOWN_SENDER
    if not _all_finite(msg, ("power_kw",)):
        return Rejection.NON_FINITE
    if not _within(msg.power_kw, -limits.p_discharge_max_kw, limits.p_charge_max_kw, ABS_TOL_KW):
        return Rejection.OUT_OF_RANGE
    return None


def validate_eva_setpoint(msg, eva_id: int, fleet_power_low_kw: float, fleet_power_high_kw: float
                          ) -> Rejection | None:
    """An EvaSetpoint reaching the allocator; the bounds are the EVA's charger totals (hardware)."""
    if msg.eva_id != eva_id:
        return Rejection.WRONG_EVA
    if not _all_finite(msg, ("power_kw", "action")):
        return Rejection.NON_FINITE
    if not (_within(msg.action, -1.0, 1.0, 1e-9)
            and _within(msg.power_kw, fleet_power_low_kw, fleet_power_high_kw, ABS_TOL_KW)):
        return Rejection.OUT_OF_RANGE
    return None


EVA_STATE_FLOATS = ("energy_kwh", "power_kw", "power_min_kw", "power_max_kw", "feasible_low_kw",
                    "feasible_high_kw", "setpoint_kw", "tracking_error_kw")


def validate_eva_state(msg, n_eva: int, fleet_power_low_kw: Mapping[int, float],
                       fleet_power_high_kw: Mapping[int, float]) -> Rejection | None:
    """An EvaState reaching the DSO or an agent; bounds per EVA are its charger totals."""
    if not 0 <= msg.eva_id < n_eva:
        return Rejection.WRONG_EVA
    if not _all_finite(msg, EVA_STATE_FLOATS):
        return Rejection.NON_FINITE
    low, high = fleet_power_low_kw[msg.eva_id], fleet_power_high_kw[msg.eva_id]
    if not (_within(msg.power_kw, low, high, ABS_TOL_KW) and msg.energy_kwh >= -ABS_TOL_KWH):
        return Rejection.OUT_OF_RANGE
    return None


def validate_grid_state(msg) -> Rejection | None:
    """A GridState reaching an agent."""
    if not _all_finite(msg, ("grid_load_history_kw", "base_load_kw", "pv_kw", "wind_kw",
                             "tariff_per_kwh", "load_variance_kw2")):
        return Rejection.NON_FINITE
    if msg.load_variance_kw2 < 0.0 or len(msg.grid_load_history_kw) != 24:
        return Rejection.OUT_OF_RANGE
    return None


GRID_BUDGET_ARRAYS = ("eva_power_budget_kw", "eva_setpoint_kw", "eva_setpoint_sender", "eva_violation")


def validate_grid_budget(msg, n_eva: int, eva_id: int, setpoint_senders: Iterable[str],
                         fleet_power_low_kw: float, fleet_power_high_kw: float) -> Rejection | None:
    """The per-EVA arrays of a GridState OPEN reaching EVA `eva_id`'s allocator: all empty (the
    opening) or all n_eva long (the budget), with finite powers; its own entries' powers within its
    fleet's charger totals and the setpoint's sender one of `setpoint_senders` ("" when none came)."""
    lengths = {len(getattr(msg, name)) for name in GRID_BUDGET_ARRAYS}
    if lengths == {0}:
        return None
    if lengths != {n_eva}:
        return Rejection.OUT_OF_RANGE
    if not _all_finite(msg, ("eva_power_budget_kw", "eva_setpoint_kw")):
        return Rejection.NON_FINITE
    if msg.eva_setpoint_sender[eva_id] not in setpoint_senders:
        return Rejection.UNKNOWN_SENDER
    if not all(_within(value, fleet_power_low_kw, fleet_power_high_kw, ABS_TOL_KW)
               for value in (msg.eva_power_budget_kw[eva_id], msg.eva_setpoint_kw[eva_id])):
        return Rejection.OUT_OF_RANGE
    return None


def _first_rejection(checks: list[tuple[Rejection, np.ndarray]], n: int) -> np.ndarray:
    """Per entry the first Rejection whose mask is set (checks in precedence order), else None."""
    out = np.full(n, None, dtype=object)
    for rejection, mask in reversed(checks):
        out[mask] = rejection
    return out


def validate_ev_state_columns(columns: Mapping[str, np.ndarray], known: np.ndarray, capacity_kwh: np.ndarray,
                              p_charge_hw_kw: np.ndarray, p_discharge_hw_kw: np.ndarray) -> np.ndarray:
    """validate_ev_state for every entry of an EvStateArray's columns (the message's eva_id checked
    by the caller): `known` marks the entries whose ev_id is one of the EVA's EVs, the limit arrays
    are those EVs' hardware facts per entry (any value where not known)."""
    n = known.size
    with np.errstate(invalid="ignore"):
        finite = np.logical_and.reduce([np.isfinite(np.asarray(columns[name], dtype=float))
                                        for name in EV_STATE_FLOATS])
        c = {name: np.asarray(columns[name], dtype=float) for name in EV_STATE_FLOATS}
        plugged = np.asarray(columns["plugged_in"], dtype=bool)
        in_range = ((c["soc"] >= -1e-9) & (c["soc"] <= 1.0 + 1e-9)
                    & (c["capacity_kwh"] >= 0.0) & (c["capacity_kwh"] <= capacity_kwh + ABS_TOL_KWH)
                    & (c["energy_kwh"] >= -ABS_TOL_KWH) & (c["energy_kwh"] <= c["capacity_kwh"] + ABS_TOL_KWH)
                    & (c["p_charge_max_kw"] >= -ABS_TOL_KW) & (c["p_charge_max_kw"] <= p_charge_hw_kw + ABS_TOL_KW)
                    & (c["p_discharge_max_kw"] >= -ABS_TOL_KW)
                    & (c["p_discharge_max_kw"] <= p_discharge_hw_kw + ABS_TOL_KW)
                    & (c["applied_power_kw"] >= -p_discharge_hw_kw - ABS_TOL_KW)
                    & (c["applied_power_kw"] <= p_charge_hw_kw + ABS_TOL_KW)
                    & (~plugged | (c["e_min_kwh"] <= c["e_max_kwh"] + ABS_TOL_KWH))
                    & (c["soh_pct"] >= -1e-9) & (c["soh_pct"] <= 100.0 + 1e-9)
                    & (c["stake_kwh"] >= 0.0))
    return _first_rejection([(Rejection.UNKNOWN_SENDER, ~known), (Rejection.NON_FINITE, ~finite),
                             (Rejection.OUT_OF_RANGE, ~in_range)], n)


def validate_ev_setpoint_columns(power_kw: np.ndarray, known: np.ndarray, p_charge_hw_kw: np.ndarray,
                                 p_discharge_hw_kw: np.ndarray) -> np.ndarray:
    """validate_ev_setpoint for every entry of an EvSetpointArray (its eva_id checked by the caller):
    `known` marks entries addressed to one of the receiver's EVs, the limits are per entry."""
    power = np.asarray(power_kw, dtype=float)
    with np.errstate(invalid="ignore"):
        in_range = (power >= -p_discharge_hw_kw - ABS_TOL_KW) & (power <= p_charge_hw_kw + ABS_TOL_KW)
    return _first_rejection([(Rejection.UNKNOWN_SENDER, ~known), (Rejection.NON_FINITE, ~np.isfinite(power)),
                             (Rejection.OUT_OF_RANGE, ~in_range)], power.size)
