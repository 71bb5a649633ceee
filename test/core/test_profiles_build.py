"""Profiles from the shipped data (demandlib BDEW + TRY, pvlib, windpowerlib), checked against the libraries."""

import numpy as np
import pandas as pd
import pytest

from v2g_ros.core.profiles import (
    ProfileSpec,
    build_profiles,
    read_try_weather,
    tariff_per_kwh,
)
from v2g_ros.core.time_axis import TimeAxis

TIME = TimeAxis(start_hour=15, n_slots=20, slot_hours=1.0)


@pytest.fixture(scope="module")
def default_day():
    return build_profiles(TIME, ProfileSpec())


def test_try_file_is_parsed_with_station_units_and_plausible_values():
    weather = read_try_weather("TRY2010_04_Jahr.dat")
    assert weather.station == "Potsdam"
    assert weather.latitude_deg == pytest.approx(52 + 23 / 60) and weather.longitude_deg == pytest.approx(13 + 4 / 60)
    table = weather.hourly
    assert len(table) == 8760
    assert (table[["B", "D"]] >= 0).all().all() and table["B"].max() < 1100 and table["D"].max() < 600
    assert table["WG"].between(0, 40).all() and table["t"].between(-30, 40).all()
    night = table.loc[(6, 21, slice(1, 3)), ["B", "D"]]  # midsummer, 00:00-03:00 MEZ
    assert (night == 0).all().all()
    assert table.loc[(6, 21, 13), "B"] + table.loc[(6, 21, 13), "D"] > 100


def test_day_profiles_have_the_slot_shapes_and_provenance(default_day):
    for series in (default_day.base_load_kw, default_day.pv_kw, default_day.wind_kw, default_day.tariff_per_kwh):
        assert series.shape == (20,) and np.all(np.isfinite(series))
    assert default_day.history_grid_load_kw.shape == (24,)
    source = default_day.source
    assert source["site"]["station"] == "Potsdam" and source["date"] == "2010-04-20"
    assert set(source["versions"]) == {"demandlib", "pvlib", "windpowerlib"}
    assert source["slot0_start"].startswith("2010-04-20 15:00")


def test_base_load_is_bdew_h0_dyn_scaled_to_the_feeder_peak(default_day):
    from demandlib import bdew

    spec = ProfileSpec()
    holidays = [pd.Timestamp(day).date() for day in spec.holidays]
    hourly = bdew.ElecSlp(2010, holidays=holidays).get_profiles("h0_dyn")["h0_dyn"].resample("1h").mean()
    expected = hourly.loc["2010-04-20 15:00":"2010-04-21 10:00"].to_numpy() / hourly.max() * spec.feeder_peak_kw
    np.testing.assert_allclose(default_day.base_load_kw, expected, rtol=1e-9)


def test_pv_is_zero_at_night_and_below_the_inverter_rating(default_day):
    spec = ProfileSpec()
    night = slice(6, 13)  # slots 21:00 ... 03:00
    np.testing.assert_array_equal(default_day.pv_kw[night], 0.0)
    assert default_day.pv_kw[0] > 0.1 * spec.pv_kwp  # 15:00 in April
    assert np.all(default_day.pv_kw >= 0)
    assert default_day.pv_kw.max() <= spec.pv_kwp / spec.pv_dc_ac_ratio + 1e-9


def test_wind_follows_the_shipped_power_curve_at_hellmann_hub_speed(default_day):
    from windpowerlib import WindTurbine

    spec = ProfileSpec()
    curve = WindTurbine(turbine_type=spec.wind_turbine_type, hub_height=spec.wind_hub_height_m).power_curve
    table = read_try_weather(spec.try_file).hourly
    speed_10m = table.loc[(4, 20, 16), "WG"]  # slot 0 = 15:00-16:00 MEZ = TRY row HH 16
    hub = speed_10m * (spec.wind_hub_height_m / 10.0) ** (1.0 / 7.0)
    expected_kw = np.interp(hub, curve["wind_speed"], curve["value"], left=0, right=0) / 1000.0
    assert default_day.wind_kw[0] == pytest.approx(expected_kw)
    assert np.all(default_day.wind_kw >= 0) and default_day.wind_kw.max() <= curve["value"].max() / 1000.0


def test_history_is_the_net_load_of_the_previous_24_hours(default_day):
    previous = build_profiles(TIME, ProfileSpec.from_dict({"date": "2010-04-19"}))
    np.testing.assert_allclose(default_day.history_grid_load_kw[:20], previous.net_exogenous_kw())


def test_build_is_deterministic(default_day):
    again = build_profiles(TIME, ProfileSpec())
    for name in ("base_load_kw", "pv_kw", "wind_kw", "tariff_per_kwh", "history_grid_load_kw"):
        np.testing.assert_array_equal(getattr(again, name), getattr(default_day, name))


def test_holidays_are_treated_as_sundays_by_bdew():
    easter_monday = {"date": "2010-04-05", "pv_kwp": 0, "wind_n_turbines": 0}
    with_holiday = build_profiles(TIME, ProfileSpec.from_dict(easter_monday))
    without = build_profiles(TIME, ProfileSpec.from_dict({**easter_monday, "holidays": []}))
    assert not np.allclose(with_holiday.base_load_kw[:9], without.base_load_kw[:9])


def test_horizon_crosses_midnight_and_the_new_year():
    profiles = build_profiles(TIME, ProfileSpec.from_dict({"date": "2010-12-31"}))
    assert profiles.base_load_kw.shape == (20,) and np.all(profiles.base_load_kw > 0)
    assert profiles.source["base_load"]["kw_per_unit_profile"].keys() == {2010, 2011}


def test_tariff_periods_map_to_slot_start_hours():
    prices = tariff_per_kwh(TIME, ProfileSpec().tariff_periods)
    labels = TIME.slot_labels()
    by_hour = dict(zip(labels, prices))
    assert by_hour["15:00"] == 0.6725 and by_hour["19:00"] == 1.0853 and by_hour["22:00"] == 0.6725
    assert by_hour["23:00"] == 0.2833 and by_hour["06:00"] == 0.2833 and by_hour["07:00"] == 0.6725
    assert by_hour["09:00"] == 0.6725 and by_hour["10:00"] == 1.0853
    wrapped = tariff_per_kwh(TIME, ((21.0, 7.0, 0.1), (7.0, 21.0, 0.3)))
    assert dict(zip(labels, wrapped))["23:00"] == 0.1 and dict(zip(labels, wrapped))["20:00"] == 0.3


@pytest.mark.parametrize(
    "values, message",
    [
        ({"wind_turbine_type": "X-1/1"}, "wind_turbine_type.*oedb"),
        ({"date": "2010-13-01"}, "date.*ISO date"),
        ({"pv_kwp": -5}, "pv_kwp.*>= 0"),
        ({"feeder_peak_kw": 0}, "feeder_peak_kw.*> 0"),
        ({"try_file": "TRY2010_99_Jahr.dat"}, "try_file.*TRY file"),
        ({"tariff_periods": [[0, 12, 0.2]]}, "covers clock hour 12 0 times"),
        ({"tariff_periods": [[0, 13, 0.2], [12, 24, 0.3]]}, "covers clock hour 12 2 times"),
        ({"tariff_periods": [[0, 24]]}, "tariff_periods.*start_hour, end_hour, price"),
        ({"pv_tilt": 30}, "unknown profile key.*pv_tilt"),
        ({"timezone": "Mars/Olympus"}, "timezone.*IANA"),
    ],
)
def test_bad_profile_spec_is_rejected_with_key_and_rule(values, message):
    with pytest.raises(ValueError, match=message):
        ProfileSpec.from_dict(values, source="scenario.yaml profiles")


def test_bdew_build_leaves_the_process_warning_filters_as_they_were():
    import warnings

    from v2g_ros.core.profiles import _bdew_year_profiles

    before = list(warnings.filters)
    _bdew_year_profiles.__wrapped__(2010, ())  # uncached: demandlib's ElecSlp really runs
    assert warnings.filters == before
