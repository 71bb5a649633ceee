"""OCPP fields <-> the EV contract, pure functions without ROS or sockets (docs/chargers.md).

- subprotocols: the versions the gateway speaks, preferred first (websocket subprotocol names);
- meter_sample: a MeterValue list (TransactionEvent, MeterValues, Start/StopTransaction) as one
  MeterSample in kWh, kW and percent;
- check_sample: the sanity rules a sample must pass before it can reach the ledger;
- slot_from_meters: the power applied in a slot from two energy-register readings;
- charging_profile: a committed setpoint as the version's SetChargingProfile payload (TxProfile in W,
  one schedule period for the slot; discharge only on 2.1: a V2X CentralSetpoint with a negative
  setpoint and discharge limit; 2.0.1 and 1.6 get the setpoint clipped to charging);
- contract_for_version: the day's contract as the charger's version can serve it (charge-only: no discharge);
- needs_contract: NotifyEVChargingNeeds' energy and V2X limits as the EV's contract, within the day's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

OCPP21, OCPP201, OCPP16 = "ocpp2.1", "ocpp2.0.1", "ocpp1.6"
SUBPROTOCOLS = (OCPP21, OCPP201, OCPP16)  # the gateway's preference when a charger offers several
DISCHARGE_VERSIONS = (OCPP21,)
VENDOR_ID = "v2g_ros"  # DataTransfer vendor of the gateway's slot clock (the simulator's clock; chargers may ignore it)
SLOT_END_MESSAGE = "SlotEnd"

IMPORT_REGISTER = "Energy.Active.Import.Register"
EXPORT_REGISTER = "Energy.Active.Export.Register"
POWER_IMPORT = "Power.Active.Import"
POWER_EXPORT = "Power.Active.Export"
SOC = "SoC"
# A unit's factor to kWh / kW (OCPP's default units are Wh and W).
_UNIT_FACTOR = {"wh": 1e-3, "kwh": 1.0, "w": 1e-3, "kw": 1.0, "percent": 1.0}
_DEFAULT_UNIT = {IMPORT_REGISTER: "wh", EXPORT_REGISTER: "wh", POWER_IMPORT: "w", POWER_EXPORT: "w", SOC: "percent"}


@dataclass(frozen=True)
class MeterSample:
    """One meter reading of an EVSE: registers (kWh, grid side), power (kW, + = import), SoC (%).
    None: the charger did not report it."""

    import_kwh: float | None = None
    export_kwh: float | None = None
    power_kw: float | None = None
    soc_pct: float | None = None

    def values(self) -> list[float]:
        return [v for v in (self.import_kwh, self.export_kwh, self.power_kw, self.soc_pct) if v is not None]


def negotiate(offered: list[str] | tuple[str, ...]) -> str | None:
    """The subprotocol the gateway answers with: its most preferred one the charger offered."""
    return next((p for p in SUBPROTOCOLS if p in offered), None)


def _sampled_value(entry: dict) -> tuple[str, float] | None:
    """(measurand, value in kWh/kW/%) of one sampledValue (snake_case keys, as the ocpp library
    hands them over); None for a measurand the EV contract does not use."""
    measurand = entry.get("measurand", IMPORT_REGISTER)  # OCPP's default measurand
    if measurand not in _DEFAULT_UNIT:
        return None
    unit_of_measure = entry.get("unit_of_measure") or {}
    unit = str(unit_of_measure.get("unit") or entry.get("unit") or _DEFAULT_UNIT[measurand]).lower()
    multiplier = 10.0 ** int(unit_of_measure.get("multiplier", 0))
    value = float(entry["value"]) * multiplier * _UNIT_FACTOR.get(unit, math.nan)
    return measurand, value


def meter_sample(meter_values: list[dict] | None) -> MeterSample | None:
    """The last reading of each measurand in a meterValue list; None without a used measurand.
    A value that is not a number becomes NaN (check_sample rejects it)."""
    found: dict[str, float] = {}
    for meter_value in meter_values or []:
        for entry in meter_value.get("sampled_value", []):
            try:
                parsed = _sampled_value(entry)
            except (TypeError, ValueError, KeyError):
                parsed = (entry.get("measurand", IMPORT_REGISTER), math.nan)
            if parsed is not None:
                found[parsed[0]] = parsed[1]
    if not found:
        return None
    power = None
    if POWER_IMPORT in found or POWER_EXPORT in found:
        power = found.get(POWER_IMPORT, 0.0) - found.get(POWER_EXPORT, 0.0)
    return MeterSample(found.get(IMPORT_REGISTER), found.get(EXPORT_REGISTER), power, found.get(SOC))


def merged(previous: MeterSample | None, sample: MeterSample) -> MeterSample:
    """sample with what it leaves out taken from the previous reading (registers carry over)."""
    if previous is None:
        return sample
    return replace(sample, **{name: getattr(previous, name) for name in ("import_kwh", "export_kwh", "soc_pct")
                              if getattr(sample, name) is None})


# What a reading may not do (counted by these names in the gateway's diagnostics, never in the ledger).
METER_NON_FINITE = "meter_non_finite"
METER_SOC_OUT_OF_RANGE = "meter_soc_out_of_range"
METER_REGISTER_BACKWARDS = "meter_register_backwards"
METER_POWER_ABOVE_LIMIT = "meter_power_above_limit"
METER_REJECTIONS = (METER_NON_FINITE, METER_SOC_OUT_OF_RANGE, METER_REGISTER_BACKWARDS, METER_POWER_ABOVE_LIMIT)


def check_sample(sample: MeterSample, previous: MeterSample | None, p_charge_hw_kw: float, p_discharge_hw_kw: float,
                 power_tolerance: float) -> str | None:
    """None for a plausible reading, else the rule it breaks: a non-finite value, SoC outside [0, 100] %,
    an energy register lower than the previous reading, a power beyond the charger's limit by more
    than power_tolerance (a fraction)."""
    if not all(math.isfinite(v) for v in sample.values()):
        return METER_NON_FINITE
    if sample.soc_pct is not None and not 0.0 <= sample.soc_pct <= 100.0:
        return METER_SOC_OUT_OF_RANGE
    if previous is not None:
        for name in ("import_kwh", "export_kwh"):
            now, before = getattr(sample, name), getattr(previous, name)
            if now is not None and before is not None and now < before:
                return METER_REGISTER_BACKWARDS
    if sample.power_kw is not None and not (-p_discharge_hw_kw * (1 + power_tolerance) <= sample.power_kw
                                            <= p_charge_hw_kw * (1 + power_tolerance)):
        return METER_POWER_ABOVE_LIMIT
    return None


def slot_power_kw(start: MeterSample, end: MeterSample, dt_h: float) -> float | None:
    """The mean grid-side power of a slot from its first and last register readings (import minus
    export); None when either reading lacks the import register."""
    if start.import_kwh is None or end.import_kwh is None:
        return None
    exported = (end.export_kwh or 0.0) - (start.export_kwh or 0.0)
    return ((end.import_kwh - start.import_kwh) - exported) / dt_h


def applied_for_version(power_kw: float, version: str) -> float:
    """The setpoint a charger of this version can follow: 2.1 both ways, the others charge only."""
    return power_kw if version in DISCHARGE_VERSIONS else max(power_kw, 0.0)


def charging_profile(version: str, power_kw: float, profile_id: int, transaction_id: str, duration_s: int,
                     start_iso: str) -> dict:
    """The SetChargingProfile payload fields (snake_case, the ocpp library's) for one slot: a
    TxProfile of one period in W from start_iso for duration_s; `power_kw` > 0 charges."""
    watts = applied_for_version(power_kw, version) * 1000.0
    if version == OCPP16:
        schedule = {"charging_rate_unit": "W", "duration": duration_s, "start_schedule": start_iso,
                    "charging_schedule_period": [{"start_period": 0, "limit": watts}]}
        return {"charging_profile_id": profile_id, "stack_level": 0, "charging_profile_purpose": "TxProfile",
                "charging_profile_kind": "Absolute", "transaction_id": int(transaction_id),
                "charging_schedule": schedule}
    period = {"start_period": 0, "limit": max(watts, 0.0)}
    if version == OCPP21:
        # V2X: the charger holds the setpoint (negative: discharge) within [discharge_limit, limit].
        period |= {"operation_mode": "CentralSetpoint", "setpoint": watts, "discharge_limit": min(watts, 0.0)}
    schedule = {"id": profile_id, "charging_rate_unit": "W", "duration": duration_s, "start_schedule": start_iso,
                "charging_schedule_period": [period]}
    return {"id": profile_id, "stack_level": 0, "charging_profile_purpose": "TxProfile",
            "charging_profile_kind": "Absolute", "transaction_id": transaction_id, "charging_schedule": [schedule]}


def profile_power_kw(version: str, profile: dict) -> float:
    """The power a station applies for a SetChargingProfile's first period (the simulator's side):
    2.1's CentralSetpoint setpoint, else the limit; kW, + = charging."""
    schedule = profile["charging_schedule"]
    period = (schedule if version == OCPP16 else schedule[0])["charging_schedule_period"][0]
    watts = period.get("setpoint") if period.get("operation_mode") == "CentralSetpoint" else period["limit"]
    return float(watts) / 1000.0


def departure_slot(departure_iso: str, now_iso: str, current_slot: int, wall_slot_s: float) -> int:
    """The slot an EV leaves at from its charger's departure time: the current slot plus the
    wall-clock slots until then (wall_slot_s: one slot's wall-clock length, dt / time_scale)."""
    import datetime

    seconds = (datetime.datetime.fromisoformat(departure_iso) - datetime.datetime.fromisoformat(now_iso)).total_seconds()
    return current_slot + max(int(round(seconds / wall_slot_s)), 1)


def departure_iso(slot: int, now_iso: str, current_slot: int, wall_slot_s: float) -> str:
    """The inverse of departure_slot (what a simulated EV tells its charger)."""
    import datetime

    now = datetime.datetime.fromisoformat(now_iso)
    return (now + datetime.timedelta(seconds=(slot - current_slot) * wall_slot_s)).isoformat()


@dataclass(frozen=True)
class EvContract:
    """What an EV's envelope and SOP limits are built from: its departure target (kWh due at
    departure_slot), its charger's power limits (kW, >= 0) and the energy range it may move in (kWh)."""

    departure_slot: int
    target_kwh: float
    p_charge_kw: float
    p_discharge_kw: float
    floor_kwh: float
    ceiling_kwh: float


def contract_for_version(contract: EvContract, version: str) -> EvContract:
    """The contract a charger of this version can serve: a charge-only one's EV has no discharge limit
    (the allocator must not plan discharge that applied_for_version would clip away)."""
    return contract if version in DISCHARGE_VERSIONS else replace(contract, p_discharge_kw=0.0)


def needs_contract(configured: EvContract, needs: dict, energy_kwh: float, resolution_kwh: float,
                   dt_h: float) -> EvContract:
    """The contract of an EV whose charger told its needs (central._needs_values' keys, departure as
    departure_slot) while it holds energy_kwh. What the charger gave narrows the day's contract,
    never widens it: power limits min(charger, day), the floor max(day, now + min energy), the ceiling
    min(day, now + max energy); the target is now + the energy amount, within [floor, ceiling] (the
    EV's own wish, which the day cannot know). What it left out is the day's. A value within the
    meter's resolution of the day's (resolution_kwh; over a slot of dt_h for powers) is the day's."""
    def near(value: float, day_value: float, resolution: float) -> float:
        return day_value if abs(value - day_value) <= resolution else value

    power_resolution_kw = resolution_kwh / dt_h
    p_charge = near(min(needs.get("max_charge_kw", math.inf), configured.p_charge_kw), configured.p_charge_kw,
                    power_resolution_kw)
    p_discharge = near(min(needs.get("max_discharge_kw", math.inf), configured.p_discharge_kw),
                       configured.p_discharge_kw, power_resolution_kw)
    floor = near(max(configured.floor_kwh, energy_kwh + needs.get("min_energy_kwh", -math.inf)), configured.floor_kwh,
                 resolution_kwh)
    ceiling = near(min(configured.ceiling_kwh, energy_kwh + needs.get("max_energy_kwh", math.inf)),
                   configured.ceiling_kwh, resolution_kwh)
    ceiling = max(ceiling, floor)
    target = configured.target_kwh
    if "energy_kwh" in needs:
        target = near(energy_kwh + needs["energy_kwh"], configured.target_kwh, resolution_kwh)
    return EvContract(int(needs.get("departure_slot", configured.departure_slot)), min(max(target, floor), ceiling),
                      p_charge, p_discharge, floor, ceiling)
