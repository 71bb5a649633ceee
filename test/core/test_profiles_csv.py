"""User profile CSV: the happy paths and every bad-input rule."""

import numpy as np
import pandas as pd
import pytest

from v2g_ros.core.profiles import load_profiles_csv
from v2g_ros.core.time_axis import TimeAxis

TIME = TimeAxis(start_hour=15, n_slots=20, slot_hours=1.0)
N_ROWS = 44  # 24 history slots + 20 day slots


def _frame(time_column) -> pd.DataFrame:
    k = np.arange(N_ROWS)
    return pd.DataFrame({
        "time": time_column,
        "base_load_kw": 1000.0 + 10.0 * k,
        "pv_kw": np.where(k % 24 < 4, 100.0, 0.0),
        "wind_kw": 50.0,
        "tariff_per_kwh": np.where(k >= 24, 0.2 + 0.01 * (k - 24), np.nan),
    })


def _write(tmp_path, frame, name="profiles.csv"):
    path = tmp_path / name
    frame.to_csv(path, index=False)
    return path


def test_clock_hour_csv_loads_history_and_day(tmp_path):
    hours = (15 + np.arange(N_ROWS) - 24) % 24
    profiles = load_profiles_csv(_write(tmp_path, _frame(hours)), TIME)
    k = np.arange(N_ROWS)
    np.testing.assert_allclose(profiles.base_load_kw, 1000.0 + 10.0 * k[24:])
    np.testing.assert_allclose(profiles.tariff_per_kwh, 0.2 + 0.01 * np.arange(20))
    expected_history = (1000.0 + 10.0 * k - np.where(k % 24 < 4, 100.0, 0.0) - 50.0)[:24]
    np.testing.assert_allclose(profiles.history_grid_load_kw, expected_history)
    assert profiles.source["kind"] == "csv"


def test_iso_datetime_csv_loads(tmp_path):
    stamps = pd.date_range("2024-03-04 15:00", periods=N_ROWS, freq="1h").strftime("%Y-%m-%dT%H:%M:%S")
    profiles = load_profiles_csv(_write(tmp_path, _frame(stamps)), TIME)
    assert profiles.pv_kw.shape == (20,) and profiles.history_grid_load_kw.shape == (24,)


def _hours():
    return (15 + np.arange(N_ROWS) - 24) % 24


def test_missing_column_is_named(tmp_path):
    path = _write(tmp_path, _frame(_hours()).drop(columns="wind_kw"))
    with pytest.raises(ValueError, match=r"profiles.csv: missing column\(s\) \['wind_kw'\]"):
        load_profiles_csv(path, TIME)


def test_nan_is_reported_with_row_column_and_value(tmp_path):
    frame = _frame(_hours())
    frame.loc[30, "base_load_kw"] = np.nan
    with pytest.raises(ValueError, match=r"row 31 \(line 32\), column 'base_load_kw': value '' must be a finite number"):
        load_profiles_csv(_write(tmp_path, frame), TIME)


def test_negative_generation_is_rejected(tmp_path):
    frame = _frame(_hours())
    frame.loc[5, "pv_kw"] = -3.0
    with pytest.raises(ValueError, match=r"row 6 .*column 'pv_kw': value '-3.0' must lie in the plausible range \[0, 1e\+06\]"):
        load_profiles_csv(_write(tmp_path, frame), TIME)


@pytest.mark.parametrize("column, row, value, rule", [
    ("base_load_kw", 30, -5000.0, r"\[0, 1e\+06\] \(a household to a 1 GW substation\)"),
    ("base_load_kw", 30, 1e300, r"\[0, 1e\+06\]"),
    ("wind_kw", 2, 2e6, r"\[0, 1e\+06\]"),
    ("tariff_per_kwh", 26, -99.0, r"\[-10, 100\] \(currency units per kWh, negative day-ahead prices allowed\)"),
    ("tariff_per_kwh", 26, 250.0, r"\[-10, 100\]"),
])
def test_implausible_loads_and_prices_are_rejected(tmp_path, column, row, value, rule):
    frame = _frame(_hours())
    frame.loc[row, column] = value
    with pytest.raises(ValueError, match=rf"row {row + 1} .*column '{column}': value .* must lie in the plausible range {rule}"):
        load_profiles_csv(_write(tmp_path, frame), TIME)


def test_negative_day_ahead_prices_and_a_full_feeder_load_are_accepted(tmp_path):
    frame = _frame(_hours())
    frame.loc[26, "tariff_per_kwh"] = -0.5  # the EPEX floor, -500 EUR/MWh
    frame.loc[27, "tariff_per_kwh"] = 4.0  # the EPEX cap, +4000 EUR/MWh
    frame.loc[28, "base_load_kw"] = 0.95 * 3200.0
    profiles = load_profiles_csv(_write(tmp_path, frame), TIME)
    assert profiles.tariff_per_kwh[2:4].tolist() == [-0.5, 4.0] and profiles.base_load_kw[4] == 3040.0


def test_binary_file_is_refused_in_one_line(tmp_path):
    path = tmp_path / "profiles.csv"
    path.write_bytes(b"time,base_load_kw\n\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    with pytest.raises(ValueError,
                       match=r"profiles.csv: not a text file \(NUL byte at offset 26\); the profile CSV must be UTF-8 text"):
        load_profiles_csv(path, TIME)
    path.write_bytes(b"time,base_load_kw\n\xff\xfe")
    with pytest.raises(ValueError, match=r"not a text file \(byte 0xff at offset 18 is not UTF-8\)"):
        load_profiles_csv(path, TIME)


def test_missing_tariff_in_a_day_row_is_rejected(tmp_path):
    frame = _frame(_hours())
    frame.loc[24, "tariff_per_kwh"] = np.nan
    with pytest.raises(ValueError, match=r"row 25 .*column 'tariff_per_kwh'"):
        load_profiles_csv(_write(tmp_path, frame), TIME)


def test_wrong_number_of_rows_is_rejected(tmp_path):
    path = _write(tmp_path, _frame(_hours()).iloc[:21])
    with pytest.raises(ValueError,
                       match=r"has 21 data rows; expected 44 \(24 history slots before slot 0 \+ 20 day slots\) or 20"):
        load_profiles_csv(path, TIME)


def test_rows_off_the_slot_clock_are_rejected(tmp_path):
    hours = _hours().astype(float)
    hours[24] = 16.0
    with pytest.raises(ValueError, match=r"row 25 .*column 'time': value '16.0' must be clock hour 15"):
        load_profiles_csv(_write(tmp_path, _frame(hours)), TIME)


def test_iso_rows_must_step_by_the_slot_length(tmp_path):
    stamps = list(pd.date_range("2024-03-04 15:00", periods=N_ROWS, freq="1h").strftime("%Y-%m-%d %H:%M"))
    stamps[10] = "2024-03-05 02:00"
    with pytest.raises(ValueError, match=r"column 'time'.*must follow the previous row by slot_hours"):
        load_profiles_csv(_write(tmp_path, _frame(stamps)), TIME)


def test_unparseable_time_is_rejected(tmp_path):
    stamps = list(pd.date_range("2024-03-04 15:00", periods=N_ROWS, freq="1h").strftime("%Y-%m-%d %H:%M"))
    stamps[3] = "teatime"
    with pytest.raises(ValueError, match=r"row 4 .*column 'time': value 'teatime' must be an ISO datetime"):
        load_profiles_csv(_write(tmp_path, _frame(stamps)), TIME)
