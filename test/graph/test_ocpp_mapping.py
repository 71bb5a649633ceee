"""OCPP fields <-> the EV contract (v2g_ros/graph/ocpp/mapping.py): meter readings, their sanity
rules, the slot's profile per version and the departure time."""

from __future__ import annotations

import math

import pytest

from v2g_ros.graph.ocpp import mapping
from v2g_ros.graph.ocpp.mapping import MeterSample


def sampled(value, measurand, unit=None, multiplier=None):
    entry = {"value": value, "measurand": measurand}
    if unit is not None:
        entry["unit_of_measure"] = {"unit": unit} | ({"multiplier": multiplier} if multiplier is not None else {})
    return entry


def test_negotiation_prefers_the_newest_version_the_charger_offers():
    assert mapping.negotiate(["ocpp1.6", "ocpp2.0.1"]) == "ocpp2.0.1"
    assert mapping.negotiate(["ocpp2.0.1", "ocpp2.1"]) == "ocpp2.1"
    assert mapping.negotiate(["ocpp1.6"]) == "ocpp1.6"
    assert mapping.negotiate(["ocpp1.5"]) is None


def test_a_meter_value_becomes_kwh_kw_and_percent():
    meter_value = [{"timestamp": "t", "sampled_value": [
        sampled(12345.0, mapping.IMPORT_REGISTER, "Wh"), sampled(2.5, mapping.EXPORT_REGISTER, "kWh"),
        sampled(7.0, mapping.POWER_IMPORT, "W", multiplier=3), sampled(0.0, mapping.POWER_EXPORT),
        sampled(55.5, mapping.SOC, "Percent"), sampled(230.0, "Voltage", "V")]}]
    sample = mapping.meter_sample(meter_value)
    assert sample == MeterSample(import_kwh=12.345, export_kwh=2.5, power_kw=7.0, soc_pct=55.5)


def test_one_point_six_string_values_and_default_measurand_are_read():
    sample = mapping.meter_sample([{"timestamp": "t", "sampled_value": [{"value": "1500"}]}])
    assert sample == MeterSample(import_kwh=1.5)
    assert mapping.meter_sample([{"timestamp": "t", "sampled_value": [sampled(1.0, "Voltage")]}]) is None


def test_a_value_that_is_no_number_becomes_nan_and_is_rejected():
    sample = mapping.meter_sample([{"timestamp": "t", "sampled_value": [sampled("lots", mapping.SOC)]}])
    assert math.isnan(sample.soc_pct)
    assert mapping.check_sample(sample, None, 11.0, 11.0, 0.1) == mapping.METER_NON_FINITE


PREVIOUS = MeterSample(import_kwh=10.0, export_kwh=1.0, power_kw=5.0, soc_pct=50.0)


@pytest.mark.parametrize("sample, reason", [
    (MeterSample(import_kwh=11.0, export_kwh=1.0, power_kw=5.0, soc_pct=55.0), None),
    (MeterSample(import_kwh=9.0, export_kwh=1.0, soc_pct=55.0), mapping.METER_REGISTER_BACKWARDS),
    (MeterSample(import_kwh=11.0, export_kwh=0.5), mapping.METER_REGISTER_BACKWARDS),
    (MeterSample(import_kwh=11.0, soc_pct=101.0), mapping.METER_SOC_OUT_OF_RANGE),
    (MeterSample(import_kwh=11.0, soc_pct=-1.0), mapping.METER_SOC_OUT_OF_RANGE),
    (MeterSample(import_kwh=float("nan")), mapping.METER_NON_FINITE),
    (MeterSample(power_kw=float("inf")), mapping.METER_NON_FINITE),
    (MeterSample(power_kw=12.2), mapping.METER_POWER_ABOVE_LIMIT),  # 11 kW charger, 10 % tolerance
    (MeterSample(power_kw=12.0), None),
    (MeterSample(power_kw=-8.0), mapping.METER_POWER_ABOVE_LIMIT),  # 7 kW discharge
], ids=["plausible", "import-backwards", "export-backwards", "soc-above-100", "soc-negative", "nan", "inf",
        "power-above-limit", "power-within-tolerance", "discharge-above-limit"])
def test_implausible_readings_are_named(sample, reason):
    assert mapping.check_sample(sample, PREVIOUS, 11.0, 7.0, 0.1) == reason


def test_a_reading_without_registers_keeps_the_previous_ones():
    merged = mapping.merged(PREVIOUS, MeterSample(power_kw=3.0))
    assert merged == MeterSample(import_kwh=10.0, export_kwh=1.0, power_kw=3.0, soc_pct=50.0)


def test_the_slot_power_is_the_register_step_import_minus_export():
    start = MeterSample(import_kwh=10.0, export_kwh=1.0)
    assert mapping.slot_power_kw(start, MeterSample(import_kwh=15.5, export_kwh=1.0), 0.5) == pytest.approx(11.0)
    assert mapping.slot_power_kw(start, MeterSample(import_kwh=10.0, export_kwh=4.0), 1.0) == pytest.approx(-3.0)
    assert mapping.slot_power_kw(start, MeterSample(power_kw=2.0), 1.0) is None


def test_discharge_is_a_v2x_central_setpoint_on_2_1_and_clipped_to_charging_before():
    profile = mapping.charging_profile("ocpp2.1", -6.0, 7, "tx-1", 3600, "2026-01-01T00:00:00+00:00")
    period = profile["charging_schedule"][0]["charging_schedule_period"][0]
    assert profile["charging_profile_purpose"] == "TxProfile" and profile["transaction_id"] == "tx-1"
    assert profile["charging_schedule"][0]["charging_rate_unit"] == "W"
    assert period == {"start_period": 0, "limit": 0.0, "operation_mode": "CentralSetpoint", "setpoint": -6000.0,
                      "discharge_limit": -6000.0}
    assert mapping.profile_power_kw("ocpp2.1", profile) == -6.0
    for version in ("ocpp2.0.1", "ocpp1.6"):
        clipped = mapping.charging_profile(version, -6.0, 7, "3", 3600, "2026-01-01T00:00:00+00:00")
        assert mapping.profile_power_kw(version, clipped) == 0.0
        charging = mapping.charging_profile(version, 4.2, 7, "3", 3600, "2026-01-01T00:00:00+00:00")
        assert mapping.profile_power_kw(version, charging) == pytest.approx(4.2)
    assert mapping.charging_profile("ocpp1.6", 1.0, 7, "3", 60, "t")["transaction_id"] == 3  # 1.6 ids are integers


def test_departure_time_and_slot_are_inverse_on_the_scaled_clock():
    now = "2026-01-01T12:00:00+00:00"
    iso = mapping.departure_iso(17, now, 3, 2.0)
    assert iso == "2026-01-01T12:00:28+00:00"
    assert mapping.departure_slot(iso, now, 3, 2.0) == 17
    assert mapping.departure_slot(now, now, 3, 2.0) == 4  # a departure now still takes the current slot


DAY_CONTRACT = mapping.EvContract(departure_slot=18, target_kwh=48.0, p_charge_kw=11.0, p_discharge_kw=11.0,
                                  floor_kwh=12.0, ceiling_kwh=54.0)


def test_the_chargers_needs_narrow_the_days_contract_and_its_energy_amount_sets_the_target():
    needs = {"departure_slot": 15, "energy_kwh": 12.0, "max_charge_kw": 7.0, "max_discharge_kw": 5.0,
             "min_energy_kwh": -10.0, "max_energy_kwh": 20.0}
    contract = mapping.needs_contract(DAY_CONTRACT, needs, energy_kwh=30.0, resolution_kwh=1e-6, dt_h=1.0)
    # target 30 + 12; floor max(12, 30 - 10); ceiling min(54, 30 + 20)
    assert contract == mapping.EvContract(15, 42.0, 7.0, 5.0, 20.0, 50.0)


def test_limits_above_the_days_and_what_the_charger_left_out_are_the_days():
    needs = {"max_charge_kw": 22.0, "max_energy_kwh": 40.0}  # 22 kW > the day's 11 kW; ceiling 30 + 40 > 54
    assert mapping.needs_contract(DAY_CONTRACT, needs, 30.0, 1e-6, 1.0) == DAY_CONTRACT
    assert mapping.needs_contract(DAY_CONTRACT, {}, 30.0, 1e-6, 1.0) == DAY_CONTRACT


def test_a_need_within_the_meters_resolution_of_the_days_is_the_days_and_the_target_stays_in_range():
    near_day = {"energy_kwh": 18.0 + 4e-7, "max_charge_kw": 11.0 - 5e-7}  # Wh and W round trips
    assert mapping.needs_contract(DAY_CONTRACT, near_day, 30.0, 1e-6, 1.0) == DAY_CONTRACT
    too_much = mapping.needs_contract(DAY_CONTRACT, {"energy_kwh": 40.0}, 30.0, 1e-6, 1.0)
    assert too_much.target_kwh == DAY_CONTRACT.ceiling_kwh  # 70 kWh asked, 54 kWh the most it may hold


def test_a_charge_only_version_serves_the_days_contract_without_discharge():
    assert mapping.contract_for_version(DAY_CONTRACT, mapping.OCPP21) == DAY_CONTRACT
    for version in (mapping.OCPP201, mapping.OCPP16):
        served = mapping.contract_for_version(DAY_CONTRACT, version)
        assert served == mapping.EvContract(18, 48.0, 11.0, 0.0, 12.0, 54.0)
        # a 2.0.1 charger's needs cannot give the discharge back (they only narrow)
        assert mapping.needs_contract(served, {"max_discharge_kw": 5.0}, 30.0, 1e-6, 1.0).p_discharge_kw == 0.0
