"""The user's own days: a profiles CSV without history rows, a sessions CSV and profiles series
over many days cut at start_hour into days sharing one population, absent EVs, the date split."""

import datetime
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import yaml

from v2g_ros.core import battery
from v2g_ros.core.baselines.uncontrolled import simulate_full_power_charging
from v2g_ros.core.config import ConfigError, default_config_path, load_config
from v2g_ros.core.env import V2GVecEnv
from v2g_ros.core.profiles import derived_history_kw, load_profiles_csv
from v2g_ros.core.scenario import SESSION_COLUMNS, TimeAxis, sample_scenario
from v2g_ros.core.user_days import chronological_split_dates, load_user_days, session_fleet_sizes, split_by_date

TIME = TimeAxis(start_hour=15, n_slots=20, slot_hours=1.0)
SERIES_START = pd.Timestamp("2024-03-04 00:00")
N_SERIES_ROWS = 3 * 24 + 12  # 2024-03-04 00:00 ... 2024-03-07 11:00


def test_derived_history_repeats_the_day_at_the_same_clock_hours_and_interpolates_the_gap():
    net_kw = 1000.0 + 10.0 * np.arange(20)  # slot k at clock hour (15 + k) % 24
    history = derived_history_kw(TIME, net_kw)
    # history slot j is clock hour (15 + j) % 24: 15-23 h are day slots 0-8, 0-10 h day slots 9-19
    np.testing.assert_allclose(history[:9], net_kw[:9])
    np.testing.assert_allclose(history[9:20], net_kw[9:20])
    # 11-14 h are not in the day: linear between 10:00 (1190 kW) and 15:00 (1000 kW)
    np.testing.assert_allclose(history[20:], 1190.0 + (1000.0 - 1190.0) * np.array([1, 2, 3, 4]) / 5)


def test_profiles_csv_of_the_day_slots_alone_derives_its_history(tmp_path):
    k = np.arange(20)
    frame = pd.DataFrame({"time": (15 + k) % 24, "base_load_kw": 1000.0 + 10.0 * k, "pv_kw": np.where(k < 3, 100.0, 0.0),
                          "wind_kw": 50.0, "tariff_per_kwh": 0.2 + 0.01 * k})
    path = tmp_path / "day.csv"
    frame.to_csv(path, index=False)
    profiles = load_profiles_csv(path, TIME)
    np.testing.assert_allclose(profiles.base_load_kw, 1000.0 + 10.0 * k)
    np.testing.assert_allclose(profiles.history_grid_load_kw, derived_history_kw(TIME, profiles.net_exogenous_kw()))
    assert profiles.history_grid_load_kw[0] == pytest.approx(1000.0 - 100.0 - 50.0)
    assert profiles.source["history"] == "derived from the day"


def _config(tmp_path, n_ev, eva_sizes):
    data = yaml.safe_load(default_config_path().read_text())
    data["fleet"]["n_ev"], data["fleet"]["eva_sizes"] = n_ev, eva_sizes
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_config(path)


def _series(tmp_path, rows=N_SERIES_ROWS):
    k = np.arange(rows)
    stamps = pd.date_range(SERIES_START, periods=rows, freq="1h")
    frame = pd.DataFrame({"time": stamps.strftime("%Y-%m-%dT%H:%M"), "base_load_kw": 1500.0 + k,
                          "pv_kw": np.where((stamps.hour >= 9) & (stamps.hour < 17), 200.0, 0.0), "wind_kw": 100.0,
                          "tariff_per_kwh": 0.3 + 0.001 * k})
    path = tmp_path / "series.csv"
    frame.to_csv(path, index=False)
    return path, frame


# ev_id, eva, arrival, departure, soc_arrival, soc_departure, capacity_kwh, p_charge_max_kw, p_discharge_max_kw
SESSIONS = [
    (7, 0, "2024-03-04T18:30", "2024-03-05T07:45", 0.4, 0.8, 40, 11, 11),   # day 1
    (7, 0, "2024-03-06T17:00", "2024-03-07T09:00", 0.5, 0.85, 40, 11, 11),  # day 3 (absent on day 2)
    (3, 1, "2024-03-05T13:00", "2024-03-06T12:00", 0.3, 0.7, 60, 7.4, 0),   # day 2: arrives in the gap, leaves after the horizon
    (5, 2, "2024-03-04T16:00", "2024-03-04T16:40", 0.5, 0.6, 24, 6, 6),     # day 1: no whole slot, left out
    (5, 2, "2024-03-05T19:00", "2024-03-06T06:00", 0.1, 0.8, 24, 6, 6),     # day 2
    (9, 3, "2024-03-06T20:00", "2024-03-07T08:00", 0.6, 0.9, 80, 22, 22),   # day 3
]


def _sessions(tmp_path, rows=SESSIONS):
    path = tmp_path / "sessions.csv"
    pd.DataFrame(rows, columns=list(SESSION_COLUMNS)).to_csv(path, index=False)
    return path


@pytest.fixture
def user_days(tmp_path):
    config = _config(tmp_path, 4, [1, 1, 1, 1])
    series, frame = _series(tmp_path)
    return config, frame, load_user_days(_sessions(tmp_path), series, config)


def test_series_is_cut_into_days_at_start_hour_with_series_or_derived_history(user_days):
    config, frame, days = user_days
    assert [date for date, _ in days] == [datetime.date(2024, 3, 4), datetime.date(2024, 3, 5), datetime.date(2024, 3, 6)]
    for index, (date, day) in enumerate(days):
        first = 15 + 24 * index  # row of date + 15:00
        np.testing.assert_allclose(day.profiles.base_load_kw, frame["base_load_kw"].to_numpy()[first:first + 20])
        np.testing.assert_allclose(day.profiles.tariff_per_kwh, frame["tariff_per_kwh"].to_numpy()[first:first + 20])
        assert day.profiles.source["slot0_start"] == str(pd.Timestamp(date) + pd.Timedelta(hours=15))
    net = (frame["base_load_kw"] - frame["pv_kw"] - frame["wind_kw"]).to_numpy()
    # the first day has 15 rows before slot 0: history derived from the day; later days read it
    assert days[0][1].profiles.source["history"] == "derived from the day"
    np.testing.assert_allclose(days[0][1].profiles.history_grid_load_kw, derived_history_kw(TIME, net[15:35]))
    assert days[1][1].profiles.source["history"] == "series"
    np.testing.assert_allclose(days[1][1].profiles.history_grid_load_kw, net[15:39])


def test_days_share_one_population_ordered_by_eva_then_id(user_days):
    config, _, days = user_days
    for _, day in days:
        np.testing.assert_array_equal(day.fleet.ev_id, [7, 3, 5, 9])
        np.testing.assert_array_equal(day.fleet.eva_index, [0, 1, 2, 3])
        np.testing.assert_array_equal(day.fleet.capacity_kwh, [40, 60, 24, 80])
        np.testing.assert_array_equal(day.fleet.p_charge_max_kw, [11, 7.4, 6, 22])
        np.testing.assert_array_equal(day.fleet.p_discharge_max_kw, [11, 0, 6, 22])
    env = V2GVecEnv(config, scenarios=[day for _, day in days])  # the env stacks the days
    assert env.reset().shape[0] == 3


def test_sessions_are_rounded_to_slots_and_absent_evs_rest(user_days):
    _, _, days = user_days
    first, second, third = (day.fleet for _, day in days)
    # day 1: EV 7 arrives 18:30 -> slot 4 (19:00), leaves 07:45 -> slot 16 (07:00); EV 5's 40 min session is left out
    assert (first.arrival_slot[0], first.departure_slot[0]) == (4, 16)
    assert (first.arrival_slot[2], first.departure_slot[2]) == (20, 20)
    assert days[0][1].profiles.source["n_sessions"] == 1 and days[0][1].profiles.source["n_sessions_without_a_whole_slot"] == 1
    # day 2: EV 3 arrives 13:00 in the gap -> slot 0, leaves 12:00 after the 11:00 horizon end -> slot 20
    assert (second.arrival_slot[1], second.departure_slot[1]) == (0, 20)
    assert (second.arrival_slot[2], second.departure_slot[2], second.soc_arrival[2]) == (4, 15, 0.1)
    # EV 7 is absent on day 2: never plugged, resting at its day-1 target 0.8
    assert (second.arrival_slot[0], second.departure_slot[0]) == (20, 20)
    assert second.soc_arrival[0] == second.soc_departure_target[0] == 0.8
    # EV 9 has not appeared yet on day 1: it rests at its first arrival SOC 0.6
    assert first.soc_arrival[3] == first.soc_departure_target[3] == 0.6
    # EV 5's first session (by arrival) is the left-out one: on day 1 it rests at that session's arrival SOC
    assert first.soc_arrival[2] == first.soc_departure_target[2] == 0.5
    assert (third.arrival_slot[3], third.departure_slot[3]) == (5, 17)
    assert not first.plugged_mask(20)[[1, 2, 3]].any()


def test_fleet_size_mismatch_is_refused_with_the_sessions_counts(tmp_path):
    config = _config(tmp_path, 5, [2, 1, 1, 1])
    series, _ = _series(tmp_path)
    sessions = _sessions(tmp_path)
    with pytest.raises(ConfigError, match=r"sessions\.csv: 4 EVs in EVAs of sizes \[1, 1, 1, 1\], but .*scenario\.yaml has "
                                          r"fleet\.n_ev = 5, fleet\.eva_sizes = \[2, 1, 1, 1\]: "
                                          r"set them to the sessions' counts"):
        load_user_days(sessions, series, config)
    assert session_fleet_sizes(sessions, config) == (4, (1, 1, 1, 1))


@pytest.mark.parametrize("row, message", [
    ((7, 0, "2024-03-05T18:00", "2024-03-05T22:00", 0.4, 0.8, 50, 11, 11),
     r"row 8, column capacity_kwh = '50': EV 7 has '40' in row 2; an EV's capacity_kwh must be the same in all its sessions"),
    ((9, 3, "2024-03-06T22:00", "2024-03-07T07:00", 0.6, 0.9, 80, 22, 22),
     r"row 8, column ev_id = '9': a second session of this EV on day 2024-03-06 \(the first is row 7\)"),
    ((9, 3, "2024-03-09T18:00", "2024-03-10T07:00", 0.6, 0.9, 80, 22, 22),
     r"row 8, column arrival = '2024-03-09T18:00': the session's day 2024-03-09 is not covered by the profiles series"),
    ((9, 3, "2024-03-06T18:00", "2024-03-06T17:00", 0.6, 0.9, 80, 22, 22),
     r"row 8, column departure = .*departure before arrival"),
    ((9, 3, "18", "7", 0.6, 0.9, 80, 22, 22), r"row 8, column arrival = '18': must be an ISO time"),
])
def test_bad_sessions_are_refused_naming_the_row(tmp_path, row, message):
    config = _config(tmp_path, 4, [1, 1, 1, 1])
    series, _ = _series(tmp_path)
    with pytest.raises(ConfigError, match=message):
        load_user_days(_sessions(tmp_path, SESSIONS + [row]), series, config)


def test_series_needs_iso_times_and_tariffs_in_the_days(tmp_path):
    config = _config(tmp_path, 4, [1, 1, 1, 1])
    series, frame = _series(tmp_path)
    frame.loc[40, "tariff_per_kwh"] = np.nan
    frame.to_csv(series, index=False)
    with pytest.raises(ConfigError,
                       match=r"series\.csv: row 41 \(line 42\), column 'tariff_per_kwh': value '' must be a finite number"):
        load_user_days(_sessions(tmp_path), series, config)
    frame["time"] = np.arange(len(frame)) % 24
    frame.to_csv(series, index=False)
    with pytest.raises(ConfigError, match=r"column 'time': value '0' must be an ISO datetime"):
        load_user_days(_sessions(tmp_path), series, config)


def test_chronological_split_and_split_by_date(user_days):
    _, _, days = user_days
    dates = [datetime.date(2024, 1, 1) + datetime.timedelta(days=i) for i in range(20)]
    assert chronological_split_dates(dates, 0.15, 0.15) == (datetime.date(2024, 1, 15), datetime.date(2024, 1, 18))
    assert chronological_split_dates(dates, 0.0, 0.1) == (datetime.date(2024, 1, 19), datetime.date(2024, 1, 19))
    with pytest.raises(ValueError, match="their sum below 1"):
        chronological_split_dates(dates, 0.5, 0.5)
    split = split_by_date(days, datetime.date(2024, 3, 5), datetime.date(2024, 3, 6))
    assert [[date.day for date, _ in split[name]] for name in ("train", "validation", "test")] == [[4], [5], [6]]


def _with_absent(day, absent):
    """The day with the EVs of `absent` never plugged in, resting at their arrival SOC."""
    fleet, n_slots = day.fleet, day.time.n_slots
    return replace(day, fleet=replace(fleet, arrival_slot=np.where(absent, n_slots, fleet.arrival_slot),
                                      departure_slot=np.where(absent, n_slots, fleet.departure_slot),
                                      soc_departure_target=np.where(absent, fleet.soc_arrival, fleet.soc_departure_target)))


def _without(day, absent):
    fleet = day.fleet
    names = ("ev_id", "eva_index", "arrival_slot", "departure_slot", "soc_arrival", "soc_departure_target", "capacity_kwh",
             "p_charge_max_kw", "p_discharge_max_kw", "soc_min", "soc_max")
    return replace(day, fleet=replace(fleet, **{name: getattr(fleet, name)[~absent] for name in names}))


def test_an_absent_ev_costs_nothing_and_breaks_nothing():
    config = load_config()
    day = sample_scenario(config, 0)
    absent = np.zeros(day.fleet.n_ev, bool)
    absent[::10] = True
    with_absent, without = _with_absent(day, absent), _without(day, absent)
    actions = np.random.default_rng(0).uniform(-1, 1, (config.time.n_slots, 1, config.n_eva))
    results = []
    for scenario in (with_absent, without):
        env = V2GVecEnv(config, scenarios=[scenario])
        env.reset()
        rewards = [env.step(action)[1] for action in actions]
        results.append((np.array(rewards), env.eva_power_kw.copy(), env.ev_power_kw.copy(), env.soh_after_pct.copy(),
                        env.soh_before_pct.copy(), env.load_history.copy()))
    (rewards_a, eva_a, ev_a, soh_a, before_a, load_a), (rewards_b, eva_b, ev_b, soh_b, before_b, load_b) = results
    np.testing.assert_allclose(rewards_a, rewards_b, rtol=1e-9, atol=1e-12)  # F1 + F2 + F3 per step equal
    np.testing.assert_allclose(eva_a, eva_b, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(load_a, load_b, rtol=1e-12)
    assert np.all(ev_a[0][absent] == 0.0)
    np.testing.assert_array_equal(soh_a[0][absent], before_a[0][absent])  # no ageing, no degradation cost
    # BL1 (full power from arrival) leaves absent EVs at rest too
    power, energy = simulate_full_power_charging(with_absent, config.battery_params)
    assert np.all(power[absent] == 0.0) and np.all(energy[absent] == energy[absent][:, :1])


def test_an_absent_days_single_point_at_the_previous_departure_soc_ages_like_no_point():
    params = battery.BatteryParams()
    nan = np.nan
    present = np.array([[nan, 0.4, 0.6, 0.8, 0.7, nan]])
    next_day = np.array([[0.5, 0.7, 0.9, 0.6, nan, nan]])
    skipped, at_rest = np.full((1, 6), nan), np.full((1, 6), nan)
    at_rest[0, -1] = 0.7  # the boundary K point of a never-plugged EV, at the SOC it left with
    sohs = []
    for absent_day in (skipped, at_rest):
        state = battery.initial_aging_state(1, params)
        _, state = battery.age_over_trajectory(present, state, params)
        soh_absent, state = battery.age_over_trajectory(absent_day, state, params)
        soh_next, _ = battery.age_over_trajectory(next_day, state, params)
        sohs.append((soh_absent[0], soh_next[0]))
    assert sohs[0] == pytest.approx(sohs[1], rel=0, abs=1e-12)


def test_user_split_and_day_sampler_draw_the_training_days(user_days, tmp_path):
    from v2g_ros.core.user_days import day_sampler, user_split

    config, _, days = user_days
    train = user_split(tmp_path / "sessions.csv", tmp_path / "series.csv", config, "train")
    expected = split_by_date(days, *chronological_split_dates([d for d, _ in days]))["train"]
    assert [d for d, _ in train] == [d for d, _ in expected]
    sample = day_sampler(train)
    drawn = sample(11, 5)
    picks = np.random.default_rng(11).integers(0, len(train), size=5)
    assert [s.profiles.source for s in drawn] == [train[i][1].profiles.source for i in picks]
    with pytest.raises(ValueError, match="split = 'holdout'"):
        user_split(tmp_path / "sessions.csv", tmp_path / "series.csv", config, "holdout")


def test_v2g_train_on_the_users_days(user_days, tmp_path):
    from v2g_ros.rl.config import TrainConfig
    from v2g_ros.rl.train import train

    _, _, days = user_days
    cfg = TrainConfig(episodes=2, n_parallel_days=2, hidden_sizes=(8,), days="user", observation="scale_free",
                      scenario_config=str(tmp_path / "scenario.yaml"), user_sessions_csv=str(tmp_path / "sessions.csv"),
                      user_profiles_csv=str(tmp_path / "series.csv"))
    result = train(cfg, tmp_path / "run", progress=False, make_figures=False)
    assert result.episodes == 2 and result.policy_path.is_file()


def test_evaluate_runs_the_strategies_on_the_users_days(tmp_path):
    """`v2g evaluate --sessions --profiles`: per day and strategy J and G, a summary, no paper columns."""
    import argparse

    from v2g_ros.commands import evaluate

    config = _config(tmp_path, 4, [1, 1, 1, 1])
    series, _ = _series(tmp_path)
    parser = argparse.ArgumentParser()
    evaluate.add_arguments(parser)
    out = tmp_path / "out"
    args = parser.parse_args(["--config", str(config.path), "--sessions", str(_sessions(tmp_path)), "--profiles",
                              str(series), "--strategies", "zero,uncontrolled,OPT", "--workers", "1", "--out", str(out)])
    assert evaluate.run(args) == 0
    rows = pd.read_csv(out / "user_days.csv")
    assert sorted(set(rows["date"])) == ["2024-03-04", "2024-03-05", "2024-03-06"]
    assert sorted(set(rows["strategy"])) == ["BL1", "OPT", "zero"]
    by = rows.set_index(["strategy", "date"])
    for date in ("2024-03-04", "2024-03-05", "2024-03-06"):
        zero, optimum, uncontrolled = (by.loc[(name, date), "dso_cost"] for name in ("zero", "OPT", "BL1"))
        assert by.loc[("OPT", date), "gap_closed"] == 1.0 and by.loc[("zero", date), "gap_closed"] == 0.0
        assert by.loc[("BL1", date), "gap_closed"] == pytest.approx((zero - uncontrolled) / (zero - optimum))
    summary = pd.read_csv(out / "user_days_summary.csv", index_col=0)
    assert summary.loc["days"].tolist() == [3, 3, 3]
    assert summary.loc["median G", "OPT"] == 1.0
    assert not any(name.startswith(("table_", "fig")) for name in (p.name for p in out.iterdir()))
    # three days split by date: 15 % of 3 rounds to no test day, so all three are train days
    args.split, args.out = "train", str(tmp_path / "train_split")
    assert evaluate.run(args) == 0
    assert len(pd.read_csv(tmp_path / "train_split" / "user_days.csv")) == 9
    args.split = "test"
    assert evaluate.run(args) == 2
    args.split, args.profiles = "all", None
    assert evaluate.run(args) == 2
