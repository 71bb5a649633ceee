"""Scenario data: the time axis, the EV fleet, the exogenous profiles and the parameters of one day.

Conventions shared by every module (core, baselines, RL, nodes):
- Slot k (0-based, k = 0..K-1) covers the hours [start_hour + k, start_hour + k + 1) * slot_hours.
  The paper's day is K = 20 hourly slots labelled 15:00 ... 10:00.
- Energy boundaries: e[n, k] is EV n's battery energy (kWh) at the *start* of slot k, k = 0..K,
  so per-EV energy arrays have K + 1 columns; e[n, k + 1] is the energy after slot k.
- An EV is plugged in during slots arrival_slot <= k < departure_slot. Its energy at boundary
  arrival_slot is soc_arrival * capacity_kwh; at boundary departure_slot it must be at least
  soc_departure_target * capacity_kwh.
- Power is grid-side kW, positive when charging, negative when discharging. Battery energy changes
  by eta_charge * p * dt when p > 0 and by p * dt / eta_discharge when p < 0.
- Powers per EV have shape (N, K); per EVA (n_eva, K); batched over parallel days a leading B axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from v2g_ros.core.errors import ConfigError
from v2g_ros.core.time_axis import Profiles, TimeAxis


@dataclass
class Fleet:
    """One day's EV sessions; every array has shape (N,)."""

    ev_id: np.ndarray  # int64, unique
    eva_index: np.ndarray  # int64 in [0, n_eva)
    arrival_slot: np.ndarray  # int64, first slot plugged in
    departure_slot: np.ndarray  # int64, first slot no longer plugged in (> arrival_slot, <= K)
    soc_arrival: np.ndarray  # fraction of capacity at arrival
    soc_departure_target: np.ndarray  # fraction of capacity required at departure
    capacity_kwh: np.ndarray  # usable capacity Q_n^w = Q_n * SOH (kWh)
    p_charge_max_kw: np.ndarray  # charger limit, >= 0
    p_discharge_max_kw: np.ndarray  # charger limit as a positive number, >= 0
    soc_min: np.ndarray  # lower SOC bound while plugged in
    soc_max: np.ndarray  # upper SOC bound while plugged in

    @property
    def n_ev(self) -> int:
        return int(self.ev_id.shape[0])

    def plugged_mask(self, n_slots: int) -> np.ndarray:
        """(N, K) bool: True where EV n is plugged in during slot k."""
        k = np.arange(n_slots)[None, :]
        return (k >= self.arrival_slot[:, None]) & (k < self.departure_slot[:, None])


@dataclass(frozen=True)
class GridParams:
    transformer_kva: float = 4000.0
    power_factor: float = 0.8
    tie_line_min_kw: float = 0.0  # lower bound of P^k (eq. 6); 0 means no reverse flow

    @property
    def transformer_limit_kw(self) -> float:
        return self.transformer_kva * self.power_factor


@dataclass(frozen=True)
class CostParams:
    alpha_per_kw2: float = 0.01  # load-fluctuation cost coefficient on sigma^2
    psi_per_kw: float = 0.0  # weight of the mean net load f1 (paper: positive, value not given)
    battery_cost_per_kwh: float = 300.0  # c_bat
    replacement_labour: float = 240.0  # c_l
    soh_end_of_life: float = 0.8  # SOH_min
    enrollment_incentive: float = 560.0  # reported only; in no equation of the paper


@dataclass
class Scenario:
    """Everything one simulated day needs. Built by v2g_ros.core.config / sampling, never by hand in nodes."""

    time: TimeAxis
    fleet: Fleet
    profiles: Profiles
    grid: GridParams
    costs: CostParams
    n_eva: int
    eta_charge: float
    eta_discharge: float
    seed: int | None = None


# --------------------------------------------------------------------------------------------------
# Building scenarios: sampling the paper's fleet (Section IV-A) or reading user sessions and profiles.
# --------------------------------------------------------------------------------------------------

# Hours within this of a slot boundary count as on it (floating-point noise of CSV times).
_BOUNDARY_TOLERANCE_H = 1e-9


def arrival_slot_from_hours(hours_since_start: np.ndarray, time: TimeAxis) -> np.ndarray:
    """First slot an EV is plugged in for entirely: arrival rounded UP to a slot boundary.

    An EV arriving at 18:20 is counted from the 19:00 slot: it is never scheduled in a slot it was
    absent for part of (docs/model.md, "Arrival and departure times").
    """
    slots = np.ceil(np.asarray(hours_since_start, dtype=float) / time.slot_hours - _BOUNDARY_TOLERANCE_H)
    return np.clip(slots, 0, time.n_slots).astype(np.int64)


def departure_slot_from_hours(hours_since_start: np.ndarray, time: TimeAxis) -> np.ndarray:
    """First slot the EV is gone: departure rounded DOWN to a slot boundary (07:40 leaves at 07:00)."""
    slots = np.floor(np.asarray(hours_since_start, dtype=float) / time.slot_hours + _BOUNDARY_TOLERANCE_H)
    return np.clip(slots, 0, time.n_slots).astype(np.int64)


def eva_assignment(config) -> np.ndarray:
    """(N,) EVA index of each EV: contiguous id blocks of config.fleet.eva_sizes (fixed per config)."""
    sizes = np.asarray(config.fleet.eva_sizes, dtype=np.int64)
    return np.repeat(np.arange(sizes.size, dtype=np.int64), sizes)


def _clipped_normal_sample(rng: np.random.Generator, dist, size: int) -> np.ndarray:
    return rng.normal(dist.mean, dist.std, size).clip(dist.low, dist.high)  # np.clip's method, without its wrapper


def sample_fleet(config, seed: int) -> Fleet:
    """One day's sessions for the config's fixed population (ids 0..N-1, fixed EVA blocks).

    Arrival hour, next-morning departure hour and arrival SOC are drawn from the clipped normals of
    config.fleet, the departure target uniformly from its range, all from one Generator seeded by `seed`.
    """
    fleet_cfg, time = config.fleet, config.time
    rng = np.random.default_rng(seed)
    n = fleet_cfg.n_ev
    arrival_h = _clipped_normal_sample(rng, fleet_cfg.arrival_hour, n)
    departure_h = _clipped_normal_sample(rng, fleet_cfg.departure_hour, n) + 24.0
    soc_arrival = _clipped_normal_sample(rng, fleet_cfg.soc_arrival, n)
    target = rng.uniform(fleet_cfg.soc_departure_target.low, fleet_cfg.soc_departure_target.high, n)
    return Fleet(
        ev_id=np.arange(n, dtype=np.int64),
        eva_index=eva_assignment(config),
        arrival_slot=arrival_slot_from_hours(arrival_h - time.start_hour, time),
        departure_slot=departure_slot_from_hours(departure_h - time.start_hour, time),
        soc_arrival=soc_arrival,
        soc_departure_target=target,
        capacity_kwh=np.full(n, float(fleet_cfg.capacity_kwh)),
        p_charge_max_kw=np.full(n, float(fleet_cfg.p_charge_max_kw)),
        p_discharge_max_kw=np.full(n, float(fleet_cfg.p_discharge_max_kw)),
        soc_min=np.full(n, float(fleet_cfg.soc_min)),
        soc_max=np.full(n, float(fleet_cfg.soc_max)),
    )


SESSION_COLUMNS = (
    "ev_id", "eva", "arrival", "departure", "soc_arrival", "soc_departure",
    "capacity_kwh", "p_charge_max_kw", "p_discharge_max_kw",
)


def _hours_since_start(values, column: str, path, time: TimeAxis, day_start):
    """Clock hours (0-24, wrapping past midnight) or ISO timestamps -> hours since the day's start."""
    import pandas as pd

    numeric = pd.to_numeric(values, errors="coerce")
    if not numeric.isna().any():
        hours = numeric.to_numpy(dtype=float)
        bad = np.flatnonzero(~np.isfinite(hours) | (hours < 0) | (hours > 24))
        if bad.size:
            row = int(bad[0])
            raise ConfigError(f"{path}: row {row + 2}, column {column} = {values.iloc[row]!r}: a clock hour must be in [0, 24]")
        return (hours - time.start_hour) % 24.0
    stamps = pd.to_datetime(values, errors="coerce", format="ISO8601")
    if day_start is None or stamps.isna().any():
        row = int(np.flatnonzero(stamps.isna().to_numpy())[0])
        raise ConfigError(f"{path}: row {row + 2}, column {column} = {values.iloc[row]!r}: "
                          "must be a clock hour or an ISO time (all rows alike)")
    return ((stamps - day_start) / pd.Timedelta(hours=1)).to_numpy(dtype=float)


UINT32_MAX = 2**32 - 1


def _fail_at_first(path, mask: np.ndarray, column: str, values: np.ndarray, rule: str):
    """ConfigError naming the file line of the first row where mask holds."""
    from v2g_ros.core.errors import ConfigError

    bad = np.flatnonzero(mask)
    if bad.size:
        row = int(bad[0])
        raise ConfigError(f"{path}: row {row + 2}, column {column} = {values[row]!r}: {rule}")


def read_sessions_table(path, config, unique_ids: bool = True):
    """The sessions CSV's rows, validated except for the times: (table of strings, numbers by column).

    numbers holds ev_id, eva, soc_arrival, soc_departure, capacity_kwh, p_charge_max_kw and
    p_discharge_max_kw as float arrays. With unique_ids False an ev_id may repeat (one EV's sessions
    on several days).
    """
    import io

    import pandas as pd

    from v2g_ros.core.inputs import EV_CAPACITY_KWH_RANGE, EV_POWER_KW_RANGE, N_EV_RANGE, ConfigError, read_text_file

    text = read_text_file(path, "sessions CSV")
    try:
        table = pd.read_csv(io.StringIO(text), dtype=str, skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as error:
        raise ConfigError(f"{path}: cannot read the sessions CSV: {error}") from None
    missing = [c for c in SESSION_COLUMNS if c not in table.columns]
    if missing:
        raise ConfigError(f"{path}: columns {missing} missing (required: {', '.join(SESSION_COLUMNS)})")
    unknown = [c for c in table.columns if c not in SESSION_COLUMNS]
    if unknown:
        raise ConfigError(f"{path}: unknown columns {unknown} (allowed: {', '.join(SESSION_COLUMNS)})")
    if table.empty:
        raise ConfigError(f"{path}: no sessions (the CSV has a header but no rows)")
    if unique_ids and len(table) > N_EV_RANGE.high:
        raise ConfigError(f"{path}: {len(table)} sessions: the fleet {N_EV_RANGE.rule()}")

    def numbers(column: str) -> np.ndarray:
        values = pd.to_numeric(table[column], errors="coerce").to_numpy(dtype=float)
        _fail_at_first(path, ~np.isfinite(values), column, table[column].to_numpy(), "must be a finite number")
        return values

    def check(mask: np.ndarray, column: str, values: np.ndarray, rule: str):
        _fail_at_first(path, mask, column, values, rule)

    ev_id, eva = numbers("ev_id"), numbers("eva")
    check(ev_id != np.round(ev_id), "ev_id", ev_id, "must be an integer")
    # The graph carries EV ids as uint32 (EvState.ev_id, EvStateArray.ev_id).
    check((ev_id < 0) | (ev_id > UINT32_MAX), "ev_id", ev_id, f"must lie in [0, {UINT32_MAX}] (a uint32 in the graph)")
    if unique_ids:
        duplicated = pd.Series(ev_id).duplicated().to_numpy()
        check(duplicated, "ev_id", ev_id, "duplicate EV id")
    check((eva != np.round(eva)) | (eva < 0) | (eva >= config.n_eva), "eva", eva,
          f"EV assigned to a missing EVA: must be an integer in [0, {config.n_eva})")
    soc_arrival, soc_departure = numbers("soc_arrival"), numbers("soc_departure")
    soc_max = config.fleet.soc_max
    # Refused rather than clamped: clamping would silently discard the energy above soc_max.
    check((soc_arrival < 0) | (soc_arrival > soc_max), "soc_arrival", soc_arrival,
          f"must be in [0, fleet.soc_max = {soc_max}] (an EV above the SOC window cannot be scheduled inside it)")
    check((soc_departure < 0) | (soc_departure > soc_max), "soc_departure", soc_departure,
          f"must be in [0, fleet.soc_max = {soc_max}]")
    capacity = numbers("capacity_kwh")
    check(capacity <= 0, "capacity_kwh", capacity, "must be > 0")
    check(~EV_CAPACITY_KWH_RANGE.contains(capacity), "capacity_kwh", capacity, EV_CAPACITY_KWH_RANGE.rule())
    p_charge, p_discharge = numbers("p_charge_max_kw"), numbers("p_discharge_max_kw")
    check(p_charge < 0, "p_charge_max_kw", p_charge, "must be >= 0")
    check(p_discharge < 0, "p_discharge_max_kw", p_discharge, "must be >= 0 (a discharge limit is given as a positive number)")
    check(~EV_POWER_KW_RANGE.contains(p_charge), "p_charge_max_kw", p_charge, EV_POWER_KW_RANGE.rule())
    check(~EV_POWER_KW_RANGE.contains(p_discharge), "p_discharge_max_kw", p_discharge, EV_POWER_KW_RANGE.rule())
    return table, {"ev_id": ev_id, "eva": eva, "soc_arrival": soc_arrival, "soc_departure": soc_departure,
                   "capacity_kwh": capacity, "p_charge_max_kw": p_charge, "p_discharge_max_kw": p_discharge}


def load_sessions_csv(path, config) -> Fleet:
    """Read EV sessions from a CSV (docs/data_formats.md), validating every row against config.

    Columns: ev_id, eva, arrival, departure, soc_arrival, soc_departure, capacity_kwh,
    p_charge_max_kw, p_discharge_max_kw. Times are clock hours (a departure hour earlier than the
    arrival's is on the next morning) or ISO timestamps (the day starts at time.start_hour on the date
    of the earliest arrival). SOC bounds come from config.fleet.
    """
    import pandas as pd

    time = config.time
    table, values = read_sessions_table(path, config)
    ev_id, eva = values["ev_id"], values["eva"]
    soc_arrival, soc_departure = values["soc_arrival"], values["soc_departure"]
    capacity, p_charge, p_discharge = values["capacity_kwh"], values["p_charge_max_kw"], values["p_discharge_max_kw"]
    soc_min, soc_max = config.fleet.soc_min, config.fleet.soc_max

    def check(mask: np.ndarray, column: str, values: np.ndarray, rule: str):
        _fail_at_first(path, mask, column, values, rule)

    day_start = None
    if pd.to_numeric(table["arrival"], errors="coerce").isna().any():
        stamps = pd.to_datetime(table["arrival"], errors="coerce", format="ISO8601")
        if not stamps.isna().all():
            day_start = stamps.min().normalize() + pd.Timedelta(hours=time.start_hour)
    arrival_h = _hours_since_start(table["arrival"], "arrival", path, time, day_start)
    departure_h = _hours_since_start(table["departure"], "departure", path, time, day_start)
    horizon_h = time.n_slots * time.slot_hours
    check((arrival_h < 0) | (arrival_h >= horizon_h), "arrival", table["arrival"].to_numpy(),
          f"must fall inside the day [{time.start_hour}:00, +{horizon_h} h)")
    check(departure_h <= arrival_h, "departure", table["departure"].to_numpy(), "departure before arrival")
    arrival_slot = arrival_slot_from_hours(arrival_h, time)
    departure_slot = departure_slot_from_hours(np.minimum(departure_h, horizon_h), time)
    check(departure_slot <= arrival_slot, "departure", table["departure"].to_numpy(),
          f"the EV is not plugged in for one whole {time.slot_hours} h slot (arrival rounds up, departure down)")
    n = ev_id.size
    return Fleet(
        ev_id=ev_id.astype(np.int64),
        eva_index=eva.astype(np.int64),
        arrival_slot=arrival_slot,
        departure_slot=departure_slot,
        soc_arrival=soc_arrival,
        soc_departure_target=soc_departure,
        capacity_kwh=capacity,
        p_charge_max_kw=p_charge,
        p_discharge_max_kw=p_discharge,
        soc_min=np.full(n, soc_min),
        soc_max=np.full(n, soc_max),
    )


_PROFILE_CACHE: dict[str, Profiles] = {}


def scenario_profiles(config) -> Profiles:
    """The configured day's base load, PV, wind and TOU tariff (profiles.py), built once per config.

    From config.profiles_csv when given, else from the field libraries with config.profile_spec.
    """
    key = repr((config.path, config.time, config.profile_spec, config.profiles_csv))
    if key not in _PROFILE_CACHE:
        from v2g_ros.core import profiles as profile_sources  # the field libraries: only when building

        try:
            if config.profiles_csv is not None:
                built = profile_sources.load_profiles_csv(config.profiles_csv, config.time)
            else:
                built = profile_sources.build_profiles(config.time, config.profile_spec)
        except ValueError as error:
            raise ConfigError(f"{config.path}: profiles: {error}") from error
        _PROFILE_CACHE[key] = built
    return _PROFILE_CACHE[key]


def sample_scenario(config, seed: int, profiles: Profiles | None = None) -> Scenario:
    """One day: the config's fixed EV population with sessions drawn by `seed` (or the sessions CSV
    of config.fleet.sessions_csv), and the configured day's profiles unless `profiles` is given."""
    sessions_csv = config.fleet.sessions_csv
    fleet = load_sessions_csv(sessions_csv, config) if sessions_csv is not None else sample_fleet(config, seed)
    return Scenario(
        time=config.time,
        fleet=fleet,
        profiles=profiles if profiles is not None else scenario_profiles(config),
        grid=config.grid,
        costs=config.costs,
        n_eva=config.n_eva,
        eta_charge=config.eta_charge,
        eta_discharge=config.eta_discharge,
        seed=seed,
    )
