"""The user's own days: a sessions CSV and a profiles time series spanning many days (docs/days.md).

`load_user_days(sessions_csv, profiles_csv, config)` cuts both at time.start_hour into days and
returns [(date, Scenario), ...] in date order, every day sharing one EV population: the union of
the sessions' ev_ids, ordered by (eva, ev_id), with each EV's eva, capacity and chargers (equal in
all its rows). An EV without a session on a day is never plugged in that day (arrival_slot =
departure_slot = K, its SOC at rest, no energy to move). config.fleet.n_ev and eva_sizes must equal
the sessions' counts (session_fleet_sizes gives them). `split_by_date` and
`chronological_split_dates` divide the days into train, validation and test by date.

Day d covers the K slots from d + start_hour. A session belongs to the day whose 24 h window
[d + start_hour + H - 24 h, d + start_hour + H) holds its arrival (H = K slot_hours): arrivals in
the hours between one day's horizon and the next day's start are plugged in from slot 0. Arrival
rounds up and departure down to slots (scenario.arrival_slot_from_hours /
departure_slot_from_hours); a departure after the horizon leaves at its end. A session with no
whole slot inside its day is left out and counted in the day's profiles.source. The history of a
day is the series' 24 slots before slot 0, or, for a day the series does not reach back 24 slots
for, profiles.derived_history_kw of the day's own net load.
"""

from __future__ import annotations

import datetime
from pathlib import Path

import numpy as np
import pandas as pd

from v2g_ros.core import profiles as profile_sources
from v2g_ros.core.config import ConfigError
from v2g_ros.core.scenario import (
    Fleet,
    Profiles,
    Scenario,
    arrival_slot_from_hours,
    departure_slot_from_hours,
    read_sessions_table,
)
from v2g_ros.core.time_axis import HISTORY_SLOTS

POPULATION_COLUMNS = ("eva", "capacity_kwh", "p_charge_max_kw", "p_discharge_max_kw")
USER_SPLITS = ("train", "validation", "test")


def _wall_clock(times: pd.Series) -> pd.Series:
    """Times as the local wall clock they state (a UTC offset, if given, is dropped)."""
    return times.dt.tz_localize(None) if times.dt.tz is not None else times


def _iso_times(path, table: pd.DataFrame, column: str) -> pd.Series:
    stamps = pd.to_datetime(table[column].str.strip(), errors="coerce", format="ISO8601")
    bad = np.flatnonzero(stamps.isna().to_numpy())
    if bad.size:
        row = int(bad[0])
        raise ConfigError(f"{path}: row {row + 2}, column {column} = {table[column].iloc[row]!r}: "
                          "must be an ISO time such as 2024-03-04T18:30 (a series of days needs dates)")
    return _wall_clock(stamps)


def _profile_series(path, time) -> tuple[pd.Series, dict[str, np.ndarray]]:
    try:
        stamps, numbers = profile_sources.read_profiles_table(path, tariff_optional_rows=None)
        if pd.to_numeric(stamps, errors="coerce").notna().any():
            row = int(np.flatnonzero(pd.to_numeric(stamps, errors="coerce").notna().to_numpy())[0])
            raise ValueError(f"{path}: row {row + 1} (line {row + 2}), column 'time': value {stamps.iloc[row]!r} "
                             "must be an ISO datetime (a series of days needs dates)")
        times = _wall_clock(profile_sources.parse_iso_times(path, stamps, time.slot_hours))
    except ValueError as error:
        raise ConfigError(str(error)) from None
    return times, numbers


def session_fleet_sizes(sessions_csv: str | Path, config) -> tuple[int, tuple[int, ...]]:
    """(n_ev, eva_sizes) of the sessions: distinct ev_ids and their count per EVA (config.n_eva EVAs)."""
    _, values = read_sessions_table(sessions_csv, config, unique_ids=False)
    ev_id, first_row = np.unique(values["ev_id"], return_index=True)
    sizes = np.bincount(values["eva"][first_row].astype(np.int64), minlength=config.n_eva)
    return int(ev_id.size), tuple(int(s) for s in sizes)


def load_user_days(sessions_csv: str | Path, profiles_csv: str | Path, config) -> list[tuple[datetime.date, Scenario]]:
    """Every day the profiles series covers (K slots from start_hour), with its sessions, in date order."""
    time = config.time
    horizon_h = time.n_slots * time.slot_hours
    times, numbers = _profile_series(profiles_csv, time)
    first_time = times.iloc[0]
    row_of = {stamp: row for row, stamp in enumerate(times)}
    day_starts = pd.date_range(first_time.normalize(), times.iloc[-1].normalize(), freq="D") + pd.Timedelta(hours=time.start_hour)
    days = [start for start in day_starts if start in row_of and row_of[start] + time.n_slots <= len(times)]
    if not days:
        raise ConfigError(f"{profiles_csv}: no day of {time.n_slots} slots from {time.start_hour}:00 in the series "
                          f"({first_time} ... {times.iloc[-1]}, rows on the slot grid of time.start_hour)")
    date_index = {start.date(): index for index, start in enumerate(days)}

    table, values = read_sessions_table(sessions_csv, config, unique_ids=False)
    arrival, departure = _iso_times(sessions_csv, table, "arrival"), _iso_times(sessions_csv, table, "departure")
    bad = np.flatnonzero((departure <= arrival).to_numpy())
    if bad.size:
        row = int(bad[0])
        raise ConfigError(f"{sessions_csv}: row {row + 2}, column departure = {table['departure'].iloc[row]!r}: "
                          "departure before arrival")
    # The day a session belongs to: the 24 h window ending at that day's horizon end holds its arrival.
    session_date = (arrival - pd.Timedelta(hours=time.start_hour + horizon_h - 24.0)).dt.date
    day_of_session = np.array([date_index.get(date, -1) for date in session_date])
    outside = np.flatnonzero(day_of_session < 0)
    if outside.size:
        row = int(outside[0])
        raise ConfigError(f"{sessions_csv}: row {row + 2}, column arrival = {table['arrival'].iloc[row]!r}: the session's day "
                          f"{session_date.iloc[row]} is not covered by the profiles series {profiles_csv}")

    ev_ids, first_row, ev_of_session = np.unique(values["ev_id"], return_index=True, return_inverse=True)
    for column in POPULATION_COLUMNS:
        differs = np.flatnonzero(values[column] != values[column][first_row][ev_of_session])
        if differs.size:
            row = int(differs[0])
            raise ConfigError(f"{sessions_csv}: row {row + 2}, column {column} = {table[column].iloc[row]!r}: EV "
                              f"{int(values['ev_id'][row])} has {table[column].iloc[first_row[ev_of_session[row]]]!r} in row "
                              f"{first_row[ev_of_session[row]] + 2}; an EV's {column} must be the same in all its sessions")
    pair = pd.Series(ev_of_session * len(days) + day_of_session)
    repeated = np.flatnonzero(pair.duplicated().to_numpy())
    if repeated.size:
        row = int(repeated[0])
        earlier = int(np.flatnonzero((pair == pair.iloc[row]).to_numpy())[0])
        raise ConfigError(f"{sessions_csv}: row {row + 2}, column ev_id = {table['ev_id'].iloc[row]!r}: a second session of this "
                          f"EV on day {days[day_of_session[row]].date()} (the first is row {earlier + 2}); "
                          "one session per EV per day")

    eva = values["eva"][first_row].astype(np.int64)
    sizes = np.bincount(eva, minlength=config.n_eva)
    if ev_ids.size != config.fleet.n_ev or tuple(sizes) != tuple(config.fleet.eva_sizes):
        raise ConfigError(f"{sessions_csv}: {ev_ids.size} EVs in EVAs of sizes {list(map(int, sizes))}, but {config.path} has "
                          f"fleet.n_ev = {config.fleet.n_ev}, fleet.eva_sizes = {list(config.fleet.eva_sizes)}: "
                          "set them to the sessions' counts")
    order = np.lexsort((ev_ids, eva))  # population index -> EV: contiguous EVA blocks, ids ascending
    position = np.empty_like(order)
    position[order] = np.arange(order.size)
    population = {column: values[column][first_row][order]
                  for column in ("capacity_kwh", "p_charge_max_kw", "p_discharge_max_kw")}
    session_index = position[ev_of_session]  # population index of each session's EV

    slot0_of_session = np.array([days[d] for d in day_of_session], dtype="datetime64[ns]")
    arrival_h = (arrival.to_numpy() - slot0_of_session) / np.timedelta64(1, "h")
    departure_h = (departure.to_numpy() - slot0_of_session) / np.timedelta64(1, "h")
    arrival_slot = arrival_slot_from_hours(arrival_h, time)
    departure_slot = departure_slot_from_hours(np.minimum(departure_h, horizon_h), time)
    kept = departure_slot > arrival_slot

    soc_min, soc_max = config.fleet.soc_min, config.fleet.soc_max
    # An absent EV rests at the target of its previous session (the SOC it left with when met
    # exactly), before its first session at that session's arrival SOC; inside [soc_min, soc_max].
    first_session_soc = np.full(ev_ids.size, np.nan)
    by_time = np.argsort(arrival.to_numpy(), kind="stable")
    for row in by_time[::-1]:
        first_session_soc[session_index[row]] = values["soc_arrival"][row]
    resting_soc = np.clip(first_session_soc, soc_min, soc_max)

    result = []
    for index, start in enumerate(days):
        sessions = np.flatnonzero((day_of_session == index) & kept)
        evs = session_index[sessions]
        n = ev_ids.size
        fleet_arrival = np.full(n, time.n_slots, dtype=np.int64)
        fleet_departure = np.full(n, time.n_slots, dtype=np.int64)
        soc_arrival, soc_target = resting_soc.copy(), resting_soc.copy()
        fleet_arrival[evs], fleet_departure[evs] = arrival_slot[sessions], departure_slot[sessions]
        soc_arrival[evs], soc_target[evs] = values["soc_arrival"][sessions], values["soc_departure"][sessions]
        resting_soc[evs] = np.clip(values["soc_departure"][sessions], soc_min, soc_max)
        fleet = Fleet(ev_id=ev_ids[order].astype(np.int64), eva_index=eva[order], arrival_slot=fleet_arrival,
                      departure_slot=fleet_departure, soc_arrival=soc_arrival, soc_departure_target=soc_target,
                      capacity_kwh=population["capacity_kwh"], p_charge_max_kw=population["p_charge_max_kw"],
                      p_discharge_max_kw=population["p_discharge_max_kw"], soc_min=np.full(n, soc_min),
                      soc_max=np.full(n, soc_max))
        result.append((start.date(), Scenario(
            time=time, fleet=fleet, profiles=_day_profiles(profiles_csv, sessions_csv, times, numbers, row_of[start], time,
                                                           n_sessions=sessions.size,
                                                           n_short=int(np.sum((day_of_session == index) & ~kept))),
            grid=config.grid, costs=config.costs, n_eva=config.n_eva, eta_charge=config.eta_charge,
            eta_discharge=config.eta_discharge, seed=start.date().toordinal())))
    return result


def _day_profiles(profiles_csv, sessions_csv, times: pd.Series, numbers: dict, first: int, time, n_sessions: int,
                  n_short: int) -> Profiles:
    day = slice(first, first + time.n_slots)
    tariff = numbers["tariff_per_kwh"][day]
    missing = np.flatnonzero(np.isnan(tariff))
    if missing.size:
        row = first + int(missing[0])
        raise ConfigError(f"{profiles_csv}: row {row + 1} (line {row + 2}), column 'tariff_per_kwh': value '' must be a finite "
                          f"number (slot of the day from {times.iloc[first]})")
    net_kw = numbers["base_load_kw"] - numbers["pv_kw"] - numbers["wind_kw"]
    if first >= HISTORY_SLOTS:
        history, history_source = net_kw[first - HISTORY_SLOTS:first], "series"
    else:
        history, history_source = profile_sources.derived_history_kw(time, net_kw[day]), "derived from the day"
    return Profiles(base_load_kw=numbers["base_load_kw"][day], pv_kw=numbers["pv_kw"][day], wind_kw=numbers["wind_kw"][day],
                    tariff_per_kwh=tariff, history_grid_load_kw=history,
                    source={"kind": "user_series", "profiles_file": str(profiles_csv), "sessions_file": str(sessions_csv),
                            "date": str(times.iloc[first].date()), "slot0_start": str(times.iloc[first]),
                            "history": history_source,
                            "n_sessions": n_sessions, "n_sessions_without_a_whole_slot": n_short})


def chronological_split_dates(dates, validation_fraction: float = 0.15,
                              test_fraction: float = 0.15) -> tuple[datetime.date, datetime.date]:
    """(validation_start, test_start): the last test_fraction of the sorted dates are test, the
    validation_fraction before them validation (each rounded to whole days), the rest train."""
    ordered = sorted(dates)
    if not (0 <= validation_fraction < 1 and 0 <= test_fraction < 1 and validation_fraction + test_fraction < 1):
        raise ValueError(f"validation_fraction = {validation_fraction}, test_fraction = {test_fraction}: each must be in "
                         "[0, 1) and their sum below 1")
    n_test, n_validation = round(len(ordered) * test_fraction), round(len(ordered) * validation_fraction)
    if len(ordered) - n_test - n_validation < 1:
        raise ValueError(f"{len(ordered)} days leave no training day with validation_fraction = {validation_fraction} "
                         f"and test_fraction = {test_fraction}")
    after_last = ordered[-1] + datetime.timedelta(days=1)
    test_start = ordered[len(ordered) - n_test] if n_test else after_last
    validation_start = ordered[len(ordered) - n_test - n_validation] if n_validation else test_start
    return validation_start, test_start


def split_by_date(days, validation_start: datetime.date, test_start: datetime.date) -> dict[str, list]:
    """{"train": dates before validation_start, "validation": up to test_start, "test": from it}."""
    if validation_start > test_start:
        raise ValueError(f"validation_start = {validation_start} must not be after test_start = {test_start}")
    split = {name: [] for name in USER_SPLITS}
    for date, scenario in sorted(days, key=lambda day: day[0]):
        name = "train" if date < validation_start else "validation" if date < test_start else "test"
        split[name].append((date, scenario))
    return split


def user_split(sessions_csv: str | Path, profiles_csv: str | Path, config, split: str) -> list[tuple[datetime.date, Scenario]]:
    """The days of one split ("train", "validation", "test") of the user's data, split chronologically
    (chronological_split_dates' default fractions)."""
    if split not in USER_SPLITS:
        raise ValueError(f"split = {split!r}: must be one of {', '.join(USER_SPLITS)}")
    days = load_user_days(sessions_csv, profiles_csv, config)
    return split_by_date(days, *chronological_split_dates([date for date, _ in days]))[split]


def day_sampler(days: list[tuple[datetime.date, Scenario]]):
    """(seed, n_days) -> n_days of `days` drawn uniformly with replacement (the env's day sampler)."""
    scenarios = [scenario for _, scenario in days]
    if not scenarios:
        raise ValueError("no days to train on (the train split is empty)")

    def sample(seed: int, n_days: int) -> list[Scenario]:
        picks = np.random.default_rng(seed).integers(0, len(scenarios), size=n_days)
        return [scenarios[i] for i in picks]

    return sample
