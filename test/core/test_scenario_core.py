"""Scenario sampling (the paper's fleet), slot rounding, sessions CSV loading and validation."""

import numpy as np
import pytest

from v2g_ros.core.config import ConfigError, load_config
from v2g_ros.core.envelopes import unreachable_targets
from v2g_ros.core.scenario import (
    arrival_slot_from_hours, departure_slot_from_hours, load_sessions_csv, sample_fleet, sample_scenario,
)
from v2g_ros.core.time_axis import TimeAxis


@pytest.fixture(scope="module")
def config():
    return load_config()


def test_rounding_rule():
    time = TimeAxis()
    # 15:00 -> slot 0; 18:20 -> counted from 19:00 (slot 4); 21:00 exactly -> slot 6
    np.testing.assert_array_equal(arrival_slot_from_hours(np.array([0.0, 3.33, 6.0]), time), [0, 4, 6])
    # next-morning 06:00 -> 15 h after 15:00 -> gone from slot 15; 07:40 -> gone from slot 16
    np.testing.assert_array_equal(departure_slot_from_hours(np.array([15.0, 16.67, 19.0]), time), [15, 16, 19])


def test_sampled_fleet_matches_the_paper(config):
    fleet = sample_fleet(config, seed=3)
    assert fleet.n_ev == 509
    np.testing.assert_array_equal(np.bincount(fleet.eva_index), [128, 127, 127, 127])
    assert fleet.arrival_slot.min() >= 0 and fleet.arrival_slot.max() <= 6  # 15:00..21:00
    assert fleet.departure_slot.min() >= 15 and fleet.departure_slot.max() <= 19  # 06:00..10:00
    assert np.all(fleet.departure_slot > fleet.arrival_slot)
    assert fleet.soc_arrival.min() >= 0.2 and fleet.soc_arrival.max() <= 0.8
    assert abs(fleet.soc_arrival.mean() - 0.5) < 0.02
    assert np.all(fleet.soc_departure_target == 0.8)
    assert np.all(fleet.capacity_kwh == 24.0) and np.all(fleet.p_charge_max_kw == 6.0)
    assert not unreachable_targets(fleet, config.time, config.eta_charge)


def test_same_population_every_day_sessions_by_seed(config):
    a, b, a_again = sample_fleet(config, 1), sample_fleet(config, 2), sample_fleet(config, 1)
    np.testing.assert_array_equal(a.ev_id, b.ev_id)
    np.testing.assert_array_equal(a.eva_index, b.eva_index)
    assert not np.array_equal(a.soc_arrival, b.soc_arrival)
    np.testing.assert_array_equal(a.soc_arrival, a_again.soc_arrival)


def test_default_day_shows_the_uncontrolled_overload(config):
    """Fig. 4: uncontrolled charging (full power from arrival until full) exceeds 3200 kW with and without RES."""
    scenario = sample_scenario(config, 0)
    fleet = scenario.fleet
    k = np.arange(config.time.n_slots)
    plugged = (k[None] >= fleet.arrival_slot[:, None]) & (k[None] < fleet.departure_slot[:, None])
    need_kwh = (fleet.soc_max - fleet.soc_arrival) * fleet.capacity_kwh
    slots_needed = np.ceil(need_kwh / (config.eta_charge * fleet.p_charge_max_kw) - 1e-9)
    charging = plugged & (k[None] < (fleet.arrival_slot + slots_needed)[:, None])
    ev_load = (charging * fleet.p_charge_max_kw[:, None]).sum(axis=0)  # upper estimate of the peak slots
    with_res = scenario.profiles.net_exogenous_kw() + ev_load
    without_res = scenario.profiles.base_load_kw + ev_load
    assert with_res.max() > config.grid.transformer_limit_kw
    assert without_res.max() > config.grid.transformer_limit_kw
    assert scenario.profiles.base_load_kw.max() < config.grid.transformer_limit_kw


SESSIONS_HEADER = "ev_id,eva,arrival,departure,soc_arrival,soc_departure,capacity_kwh,p_charge_max_kw,p_discharge_max_kw"


def write_csv(tmp_path, rows, header=SESSIONS_HEADER):
    path = tmp_path / "sessions.csv"
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def test_sessions_csv_clock_hours_and_iso(tmp_path, config):
    fleet = load_sessions_csv(write_csv(tmp_path, ["7,0,18.5,7.75,0.4,0.8,40,11,7", "8,3,15,10,0.5,0.85,24,6,6"]), config)
    np.testing.assert_array_equal(fleet.arrival_slot, [4, 0])
    np.testing.assert_array_equal(fleet.departure_slot, [16, 19])
    np.testing.assert_array_equal(fleet.eva_index, [0, 3])
    np.testing.assert_allclose(fleet.capacity_kwh, [40, 24])
    iso = load_sessions_csv(write_csv(tmp_path, ["7,0,2024-03-01T18:30,2024-03-02T07:45,0.4,0.8,40,11,7"]), config)
    assert iso.arrival_slot[0] == 4 and iso.departure_slot[0] == 16


@pytest.mark.parametrize("row, column, rule", [
    ("1,4,18,8,0.5,0.8,24,6,6", "eva", "missing EVA"),
    ("1,0,18,8,0.5,0.8,-24,6,6", "capacity_kwh", "> 0"),
    ("1,0,18,8,nan,0.8,24,6,6", "soc_arrival", "finite"),
    ("1,0,18,8,0.5,0.95,24,6,6", "soc_departure", "soc_max"),
    ("1,0,18,18.5,0.5,0.8,24,6,6", "departure", "slot"),
    ("1,0,12,8,0.5,0.8,24,6,6", "arrival", "inside the day"),
    ("1,0,18,8,0.5,0.8,24,-6,6", "p_charge_max_kw", ">= 0"),
])
def test_bad_session_rows_name_file_row_column_and_rule(tmp_path, config, row, column, rule):
    path = write_csv(tmp_path, ["0,0,18,8,0.5,0.8,24,6,6", row])
    with pytest.raises(ConfigError, match=rule) as error:
        load_sessions_csv(path, config)
    assert str(path) in str(error.value) and "row 3" in str(error.value) and column in str(error.value)


def test_iso_departure_before_arrival(tmp_path, config):
    path = write_csv(tmp_path, ["0,0,2024-03-01T19:00,2024-03-01T18:00,0.5,0.8,24,6,6"])
    with pytest.raises(ConfigError, match="departure before arrival"):
        load_sessions_csv(path, config)


def test_sessions_csv_from_config_key(tmp_path):
    from v2g_ros.core.config import default_config_path
    import yaml

    write_csv(tmp_path, ["0,0,18,8,0.5,0.8,24,6,6", "1,1,19,7,0.3,0.8,24,6,6"])
    data = yaml.safe_load(default_config_path().read_text())
    data["fleet"]["sessions_csv"] = "sessions.csv"
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(data))
    config = load_config(tmp_path / "c.yaml")
    scenario = sample_scenario(config, 0)
    assert scenario.fleet.n_ev == 2
