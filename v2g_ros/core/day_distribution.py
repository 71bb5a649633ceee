"""A distribution of days for training and evaluation (docs/days.md, config/days_default.yaml).

`load_day_distribution(path)` reads and validates the ranges. `sample_days(config, distribution,
seed, n_days, split)` draws n_days Scenario objects that share one EV population (N, ids, EVA
assignment, capacities, chargers, SOC bounds), so core.env.V2GVecEnv can stack them; each day has its
own base load (BDEW profile type or mix, date, peak level), PV and wind (weather day and installed
size), tariff (a TOU family or a day-ahead-like curve, currency scale) and sessions (arrival and
departure statistics, arrival SOC, departure targets). Everything comes from one numpy Generator
seeded by (seed, split): the splits use separate seed streams. Split "heldout" draws every dimension
that has held-out parts (months, BDEW types, TOU families, a day-ahead shape band, fleet mixes) from
those parts only; split "train" never draws them.

The profiles are slices of year-long unit arrays (profiles.year_profiles: BDEW per type, PV per kWp,
wind per turbine over the TRY weather year, built once per process) times the day's scale factors;
the session draw is scenario.sample_fleet with the day's statistics.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from v2g_ros.core import profiles as profile_sources
from v2g_ros.core.config import ClippedNormal, ConfigError, UniformRange, _Reader, default_config_path
from v2g_ros.core.scenario import Profiles, Scenario, TimeAxis, sample_fleet, sample_scenario
from v2g_ros.core.time_axis import HISTORY_SLOTS

SPLITS = ("train", "heldout")
DEFAULT_DAYS_NAME = "days_default.yaml"
_PROBABILITY_SUM_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Range:
    """A scalar drawn uniformly from [low, high] (in log space when log_uniform), except the
    half-open band heldout = [a, b), which only split "heldout" draws from."""

    low: float
    high: float
    heldout: tuple[float, float] | None = None
    log_uniform: bool = False

    def draw(self, rng: np.random.Generator, split: str) -> float:
        forward, back = (math.log, math.exp) if self.log_uniform else (float, float)
        low, high = forward(self.low), forward(self.high)
        if self.heldout is None:
            return back(rng.uniform(low, high))
        band_low, band_high = forward(self.heldout[0]), forward(self.heldout[1])
        if split == "heldout":
            return back(rng.uniform(band_low, band_high))
        # Uniform over [low, high] without the band: draw on the shortened line and skip the band.
        value = rng.uniform(low, high - (band_high - band_low))
        return back(value if value < band_low else value + (band_high - band_low))

    def in_heldout_band(self, value: float) -> bool:
        return self.heldout is not None and self.heldout[0] <= value < self.heldout[1]


def split_options(options: tuple[str, ...], heldout: tuple[str, ...], split: str) -> tuple[str, ...]:
    """The options a split draws from: the held-out ones for "heldout" (all when none is held out),
    the others for "train"."""
    if split == "heldout":
        return heldout or options
    return tuple(option for option in options if option not in heldout)


@dataclass(frozen=True)
class VehicleClass:
    weight: float  # share of a mix's EVs
    capacity_kwh: tuple[float, float]  # uniform range of usable capacity
    charger_kw: tuple[float, ...]  # charger ratings
    charger_probability: tuple[float, ...]  # probability of each rating


@dataclass(frozen=True)
class BaseLoadRanges:
    profile_types: tuple[str, ...]
    household_types: tuple[str, ...]
    heldout_types: tuple[str, ...]
    single_type_share: float
    household_share: Range
    peak_fraction: Range


@dataclass(frozen=True)
class RenewableRanges:
    pv_kwp: Range
    wind_turbines: Range
    min_net_load_fraction: float


@dataclass(frozen=True)
class DayAheadRanges:
    reference_level_per_kwh: float
    spread: Range
    midpoint: Range
    width: Range
    noise: Range


@dataclass(frozen=True)
class TariffRanges:
    day_ahead_share: float
    currency_scale: Range
    tou_families: tuple[tuple[str, tuple[tuple[float, float, float], ...]], ...]
    heldout_tou_families: tuple[str, ...]
    day_ahead: DayAheadRanges

    def tou_periods(self, family: str) -> tuple[tuple[float, float, float], ...]:
        return dict(self.tou_families)[family]


@dataclass(frozen=True)
class FleetRanges:
    size_factor: Range
    eva_share_concentration: float
    arrival_hour_mean: Range
    arrival_hour_std: Range
    departure_hour_mean: Range
    departure_hour_std: Range
    soc_arrival_mean: Range
    soc_arrival_std: Range
    target_low: Range
    target_width: Range
    no_v2g_share: Range
    mixes: tuple[tuple[str, tuple[VehicleClass, ...]], ...]
    heldout_mixes: tuple[str, ...]
    headroom_margin: float  # fraction of the transformer limit kept free in day_fits_feeder
    max_redraws: int  # days drawn in vain before sample_days gives up on a population

    def mix(self, name: str) -> tuple[VehicleClass, ...]:
        return dict(self.mixes)[name]


@dataclass(frozen=True)
class DayDistribution:
    """Every range of the distribution, validated (config/days_default.yaml documents each)."""

    path: Path | None
    year: int
    heldout_months: tuple[int, ...]
    base_load: BaseLoadRanges
    renewables: RenewableRanges
    tariff: TariffRanges
    fleet: FleetRanges

    def months(self, split: str) -> tuple[int, ...]:
        return tuple(int(m) for m in split_options(tuple(str(m) for m in range(1, 13)),
                                                     tuple(str(m) for m in self.heldout_months), split))


# ------------------------------------------------------------------------------------------- loading

def _range(reader: _Reader, name: str, *, low=None, high=None, positive=False) -> Range:
    sec = reader.section(name)
    lower = sec.number("low", low=low, high=high, positive=positive)
    upper = sec.number("high", low=low, high=high, positive=positive)
    log_uniform = sec.raw("log_uniform", False)
    band = sec.raw("heldout", None)
    sec.finish()
    if lower > upper:
        sec.fail(sec.full("low"), lower, f"must be <= {sec.full('high')} = {upper}")
    if not isinstance(log_uniform, bool):
        sec.fail(sec.full("log_uniform"), log_uniform, "must be true or false")
    if log_uniform and lower <= 0:
        sec.fail(sec.full("low"), lower, "must be > 0 for a log-uniform range")
    if band is not None:
        if (not isinstance(band, list) or len(band) != 2
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in band)):
            sec.fail(sec.full("heldout"), band, "must be [a, b], a held-out band of the range")
        if not lower <= band[0] < band[1] <= upper or (band[0] == lower and band[1] == upper):
            sec.fail(sec.full("heldout"), band, f"must satisfy low = {lower} <= a < b <= high = {upper} "
                     "and leave part of the range to training")
        band = (float(band[0]), float(band[1]))
    return Range(lower, upper, band, log_uniform)


def _names(reader: _Reader, name: str, allowed, *, non_empty: bool = True) -> tuple[str, ...]:
    values = reader.raw(name)
    if not isinstance(values, list) or (non_empty and not values) or any(not isinstance(v, str) for v in values):
        reader.fail(reader.full(name), values, "must be a " + ("non-empty " if non_empty else "") + "list of names")
    for value in values:
        if value not in allowed:
            reader.fail(reader.full(name), value, f"unknown name (known: {', '.join(allowed)})")
    if len(set(values)) != len(values):
        reader.fail(reader.full(name), values, "names must not repeat")
    return tuple(values)


def _probability(reader: _Reader, name: str) -> float:
    return reader.number(name, low=0.0, high=1.0)


def _keep_training_part(reader: _Reader, name: str, options, heldout) -> None:
    if not split_options(tuple(options), tuple(heldout), "train"):
        reader.fail(reader.full(name), list(heldout), "holds out every option: training needs at least one")


def _base_load(reader: _Reader) -> BaseLoadRanges:
    types = _names(reader, "profile_types", profile_sources.BDEW_PROFILE_TYPES)
    household = _names(reader, "household_types", types)
    heldout = _names(reader, "heldout_types", types, non_empty=False)
    _keep_training_part(reader, "heldout_types", types, heldout)
    others = tuple(t for t in types if t not in household)
    if not others:
        reader.fail(reader.full("household_types"), list(household), "must leave a non-household type for mixed days")
    for group, members in (("household", household), ("non-household", others)):
        if not split_options(members, heldout, "train"):
            reader.fail(reader.full("heldout_types"), list(heldout),
                        f"holds out every {group} type: mixed training days need one")
    ranges = BaseLoadRanges(
        profile_types=types, household_types=household, heldout_types=heldout,
        single_type_share=_probability(reader, "single_type_share"),
        household_share=_range(reader, "household_share", low=0.0, high=1.0),
        peak_fraction=_range(reader, "peak_fraction", low=0.0, high=1.0, positive=True))
    reader.finish()
    return ranges


def _named_entries(reader: _Reader, name: str, what: str) -> list[tuple[str, object, str]]:
    """(entry name, value, dotted key) of a non-empty mapping of named entries."""
    raw = reader.mapping_value(name)
    if not raw:
        reader.fail(reader.full(name), raw, f"must name at least one {what}")
    return [(str(entry), value, reader.full(f"{name}.{entry}")) for entry, value in raw.items()]


def _tou_families(reader: _Reader) -> tuple:
    families = []
    for name, periods, key in _named_entries(reader, "tou_families", "TOU family"):
        try:
            converted = tuple(tuple(float(x) for x in period) for period in periods)
            if any(len(period) != 3 for period in converted):
                raise ValueError
        except (TypeError, ValueError):
            reader.fail(key, periods, "must be a list of [start_hour, end_hour, price]")
        try:
            profile_sources._validate_tariff(converted, f"{reader.source}: {key}")
        except ValueError as error:
            raise ConfigError(str(error)) from None
        families.append((name, converted))
    return tuple(families)


def _tariff(reader: _Reader) -> TariffRanges:
    families = _tou_families(reader)
    names = tuple(name for name, _ in families)
    heldout = _names(reader, "heldout_tou_families", names, non_empty=False)
    _keep_training_part(reader, "heldout_tou_families", names, heldout)
    da = reader.section("day_ahead")
    day_ahead = DayAheadRanges(
        reference_level_per_kwh=da.number("reference_level_per_kwh", positive=True),
        spread=_range(da, "spread", low=0.0),
        midpoint=_range(da, "midpoint"),
        width=_range(da, "width", positive=True),
        noise=_range(da, "noise", low=0.0))
    da.finish()
    ranges = TariffRanges(day_ahead_share=_probability(reader, "day_ahead_share"),
                          currency_scale=_range(reader, "currency_scale", positive=True),
                          tou_families=families, heldout_tou_families=heldout, day_ahead=day_ahead)
    reader.finish()
    return ranges


def _vehicle_class(reader: _Reader, key: str, raw) -> VehicleClass:
    sec = _Reader(reader.source, raw, key)
    weight = sec.number("weight", positive=True)
    capacity = sec.raw("capacity_kwh")
    if (not isinstance(capacity, list) or len(capacity) != 2
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in capacity)
            or not 0 < capacity[0] <= capacity[1]):
        sec.fail(sec.full("capacity_kwh"), capacity, "must be [low, high] with 0 < low <= high (kWh)")
    chargers = sec.raw("chargers_kw")
    if (not isinstance(chargers, list) or not chargers
            or any(not isinstance(c, list) or len(c) != 2
                   or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in c)
                   or c[0] <= 0 or c[1] <= 0 for c in chargers)):
        sec.fail(sec.full("chargers_kw"), chargers, "must be a non-empty list of [kW > 0, probability > 0]")
    if abs(sum(c[1] for c in chargers) - 1.0) > _PROBABILITY_SUM_TOLERANCE:
        sec.fail(sec.full("chargers_kw"), chargers, "charger probabilities must sum to 1")
    sec.finish()
    return VehicleClass(weight=weight, capacity_kwh=(float(capacity[0]), float(capacity[1])),
                        charger_kw=tuple(float(c[0]) for c in chargers),
                        charger_probability=tuple(float(c[1]) for c in chargers))


def _fleet(reader: _Reader) -> FleetRanges:
    mixes = []
    for name, classes, key in _named_entries(reader, "mixes", "fleet mix"):
        if not isinstance(classes, list) or not classes:
            reader.fail(key, classes, "must be a non-empty list of vehicle classes")
        parsed = tuple(_vehicle_class(reader, f"{key}[{i}]", c) for i, c in enumerate(classes))
        if abs(sum(c.weight for c in parsed) - 1.0) > _PROBABILITY_SUM_TOLERANCE:
            reader.fail(key, [c.weight for c in parsed], "class weights must sum to 1")
        mixes.append((name, parsed))
    names = tuple(name for name, _ in mixes)
    heldout = _names(reader, "heldout_mixes", names, non_empty=False)
    _keep_training_part(reader, "heldout_mixes", names, heldout)
    ranges = FleetRanges(
        size_factor=_range(reader, "size_factor", positive=True),
        eva_share_concentration=reader.number("eva_share_concentration", positive=True),
        arrival_hour_mean=_range(reader, "arrival_hour_mean", low=0.0, high=24.0),
        arrival_hour_std=_range(reader, "arrival_hour_std", low=0.0),
        departure_hour_mean=_range(reader, "departure_hour_mean", low=0.0, high=24.0),
        departure_hour_std=_range(reader, "departure_hour_std", low=0.0),
        soc_arrival_mean=_range(reader, "soc_arrival_mean", low=0.0, high=1.0),
        soc_arrival_std=_range(reader, "soc_arrival_std", low=0.0),
        target_low=_range(reader, "target_low", low=0.0, high=1.0),
        target_width=_range(reader, "target_width", low=0.0, high=1.0),
        no_v2g_share=_range(reader, "no_v2g_share", low=0.0, high=1.0),
        mixes=tuple(mixes), heldout_mixes=heldout,
        headroom_margin=reader.number("headroom_margin", low=0.0, high=1.0),
        max_redraws=reader.integer("max_redraws", low=0))
    reader.finish()
    return ranges


def load_day_distribution(path: str | Path | None = None) -> DayDistribution:
    """Read and validate a day-distribution YAML (default: config/days_default.yaml); a bad value
    raises ConfigError naming the file, the key, the value and the rule."""
    path = Path(path) if path is not None else default_config_path(DEFAULT_DAYS_NAME)
    source = str(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as error:
        raise ConfigError(f"{source}: cannot read the day distribution: {error}") from None
    except yaml.YAMLError as error:
        raise ConfigError(f"{source}: not valid YAML: {error}") from None
    top = _Reader(source, data)
    year = top.integer("year", low=1900)
    months = top.raw("heldout_months")
    if (not isinstance(months, list) or any(isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= 12 for m in months)
            or len(set(months)) != len(months) or len(months) >= 12):
        top.fail("heldout_months", months, "must be a list of distinct months 1-12 leaving at least one to training")
    distribution = DayDistribution(
        path=path, year=year, heldout_months=tuple(months),
        base_load=_base_load(top.section("base_load")), renewables=_renewables(top.section("renewables")),
        tariff=_tariff(top.section("tariff")), fleet=_fleet(top.section("fleet")))
    top.finish()
    return distribution


def _renewables(reader: _Reader) -> RenewableRanges:
    ranges = RenewableRanges(pv_kwp=_range(reader, "pv_kwp", low=0.0), wind_turbines=_range(reader, "wind_turbines", low=0.0),
                             min_net_load_fraction=reader.number("min_net_load_fraction", low=0.0, high=1.0))
    reader.finish()
    return ranges


# ------------------------------------------------------------------------------------------ sampling

@dataclass(frozen=True)
class _Population:
    """The EV population one sample_days call shares over its days."""

    config: object  # the scenario config with this population's n_ev and eva_sizes
    source: dict
    capacity_kwh: np.ndarray
    p_charge_max_kw: np.ndarray
    p_discharge_max_kw: np.ndarray


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"split = {split!r}: must be one of {', '.join(SPLITS)}")


def _check_against_config(config, distribution: DayDistribution) -> None:
    """The distribution's session statistics must fit the scenario's clip bounds and SOC limits."""
    fleet_cfg, ranges = config.fleet, distribution.fleet
    checks = (
        ("fleet.arrival_hour_mean", ranges.arrival_hour_mean, fleet_cfg.arrival_hour.low, fleet_cfg.arrival_hour.high,
         "fleet.arrival_hour clip bounds"),
        ("fleet.departure_hour_mean", ranges.departure_hour_mean, fleet_cfg.departure_hour.low, fleet_cfg.departure_hour.high,
         "fleet.departure_hour clip bounds"),
        ("fleet.soc_arrival_mean", ranges.soc_arrival_mean, fleet_cfg.soc_arrival.low, fleet_cfg.soc_arrival.high,
         "fleet.soc_arrival clip bounds"),
        ("fleet.target_low", ranges.target_low, fleet_cfg.soc_min, fleet_cfg.soc_max, "fleet.soc_min and fleet.soc_max"),
    )
    for key, value_range, low, high, bound in checks:
        if not low <= value_range.low <= value_range.high <= high:
            raise ConfigError(f"{distribution.path}: {key} = [{value_range.low}, {value_range.high}]: must lie inside the "
                              f"scenario's {bound} [{low}, {high}] ({config.path})")


@functools.lru_cache(maxsize=8)
def _dates(year: int, months: tuple[int, ...]) -> pd.DatetimeIndex:
    days = pd.date_range(f"{year}-01-01", f"{year}-12-31", freq="D")
    return days[np.isin(days.month, months)]


def _eva_sizes(n_ev: int, shares: np.ndarray) -> tuple[int, ...]:
    """Largest-remainder rounding of n_ev * shares, at least one EV per EVA."""
    exact = n_ev * shares
    sizes = np.floor(exact).astype(np.int64)
    for index in np.argsort(-(exact - sizes), kind="stable")[: n_ev - int(sizes.sum())]:
        sizes[index] += 1
    while np.any(sizes == 0):
        sizes[np.argmax(sizes)] -= 1
        sizes[np.argmin(sizes)] += 1
    return tuple(int(s) for s in sizes)


def _draw_population(rng: np.random.Generator, config, distribution: DayDistribution, split: str) -> _Population:
    ranges = distribution.fleet
    size_factor = ranges.size_factor.draw(rng, split)
    n_ev = max(config.n_eva, int(round(size_factor * config.fleet.n_ev)))
    shares = rng.dirichlet(np.full(config.n_eva, ranges.eva_share_concentration))
    eva_sizes = _eva_sizes(n_ev, shares)
    mix_names = split_options(tuple(name for name, _ in ranges.mixes), ranges.heldout_mixes, split)
    mix_name = _pick(rng, mix_names)
    classes = ranges.mix(mix_name)
    vehicle_class = rng.choice(len(classes), size=n_ev, p=[c.weight for c in classes])
    capacity = np.empty(n_ev)
    charger = np.empty(n_ev)
    for index, cls in enumerate(classes):
        members = vehicle_class == index
        count = int(members.sum())
        capacity[members] = rng.uniform(cls.capacity_kwh[0], cls.capacity_kwh[1], count)
        charger[members] = rng.choice(cls.charger_kw, size=count, p=cls.charger_probability)
    no_v2g_share = ranges.no_v2g_share.draw(rng, split)
    no_v2g = rng.random(n_ev) < no_v2g_share
    population_config = replace(config, fleet=replace(config.fleet, n_ev=n_ev, eva_sizes=eva_sizes, sessions_csv=None))
    source = {"mix": mix_name, "size_factor": size_factor, "n_ev": n_ev, "eva_sizes": list(eva_sizes),
              "no_v2g_share": no_v2g_share, "n_no_v2g": int(no_v2g.sum()),
              "capacity_kwh_mean": float(capacity.mean()), "charger_kw_mean": float(charger.mean())}
    return _Population(config=population_config, source=source, capacity_kwh=capacity, p_charge_max_kw=charger,
                       p_discharge_max_kw=np.where(no_v2g, 0.0, charger))


def _pick(rng: np.random.Generator, options: tuple[str, ...]) -> str:
    return options[rng.integers(len(options))]


def _draw_base_types(rng: np.random.Generator, ranges: BaseLoadRanges, split: str) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """The day's BDEW types and their shares of annual energy: one type, or a household type plus
    a non-household one (a held-out day always holds a held-out type)."""
    if rng.random() < ranges.single_type_share:
        return (_pick(rng, split_options(ranges.profile_types, ranges.heldout_types, split)),), (1.0,)
    household = ranges.household_types
    others = tuple(t for t in ranges.profile_types if t not in household)
    if split == "train" or not ranges.heldout_types:
        household_options, other_options = (split_options(household, ranges.heldout_types, split),
                                            split_options(others, ranges.heldout_types, split))
    else:
        heldout_others = tuple(t for t in others if t in ranges.heldout_types)
        heldout_household = tuple(t for t in household if t in ranges.heldout_types)
        household_options = heldout_household if heldout_household and not heldout_others else household
        other_options = heldout_others or others
    share = ranges.household_share.draw(rng, split)
    return (_pick(rng, household_options), _pick(rng, other_options)), (share, 1.0 - share)


def _day_ahead_prices(rng: np.random.Generator, net_quarter_kw: np.ndarray, time: TimeAxis, limit_kw: float,
                      ranges: TariffRanges, currency_scale: float, split: str) -> tuple[np.ndarray, dict]:
    """Hourly merit-order-like prices of the day's residual load (config/days_default.yaml), per slot."""
    shape = ranges.day_ahead
    spread, midpoint = shape.spread.draw(rng, split), shape.midpoint.draw(rng, split)
    width, noise = shape.width.draw(rng, split), shape.noise.draw(rng, split)
    level = shape.reference_level_per_kwh * currency_scale
    hour_of_step = np.arange(net_quarter_kw.size) // profile_sources.QUARTERS_PER_HOUR  # slot 0 starts on the hour
    n_hours = int(hour_of_step[-1]) + 1
    hourly_net_kw = (np.bincount(hour_of_step, weights=net_quarter_kw, minlength=n_hours)
                     / np.bincount(hour_of_step, minlength=n_hours))
    hourly = (level * (1.0 + spread * np.tanh((hourly_net_kw / limit_kw - midpoint) / width))
              + level * noise * rng.standard_normal(n_hours))
    prices = profile_sources._slot_means(hourly[hour_of_step], time)
    return prices, {"kind": "day_ahead", "level_per_kwh": level, "spread": spread, "midpoint": midpoint,
                    "width": width, "noise": noise}


def _draw_day(rng: np.random.Generator, config, distribution: DayDistribution, population: _Population,
              split: str, seed: int, day_index: int) -> Scenario:
    time, grid = config.time, config.grid
    limit_kw = grid.transformer_limit_kw
    spec = config.profile_spec
    year = profile_sources.year_profiles(spec, distribution.year)
    base_ranges, renewables, tariff_ranges, fleet_ranges = (distribution.base_load, distribution.renewables,
                                                            distribution.tariff, distribution.fleet)

    dates = _dates(distribution.year, distribution.months(split))
    date = dates[rng.integers(len(dates))]
    slot0 = pd.Timestamp(date.date(), tz=spec.timezone) + pd.Timedelta(hours=time.start_hour)
    steps_per_slot = int(round(time.slot_hours * profile_sources.QUARTERS_PER_HOUR))
    n_steps = (HISTORY_SLOTS + time.n_slots) * steps_per_slot
    try:
        first = year.step_index(slot0 - pd.Timedelta(hours=HISTORY_SLOTS * time.slot_hours))
        year.step_index(slot0 + pd.Timedelta(hours=time.n_slots * time.slot_hours) - pd.Timedelta(minutes=15))
    except ValueError as error:
        raise ConfigError(f"{config.path}: time: {error}") from None
    window = slice(first, first + n_steps)
    day_steps = slice(HISTORY_SLOTS * steps_per_slot, None)

    types, shares = _draw_base_types(rng, base_ranges, split)
    unit_quarter = sum(share * year.bdew[name][window] for name, share in zip(types, shares))
    unit_slots = profile_sources._slot_means(unit_quarter, time)
    peak_fraction = base_ranges.peak_fraction.draw(rng, split)
    kw_per_unit = peak_fraction * limit_kw / unit_slots[HISTORY_SLOTS:].max()
    base_quarter = unit_quarter * kw_per_unit

    pv_kwp = renewables.pv_kwp.draw(rng, split)
    n_turbines = renewables.wind_turbines.draw(rng, split)
    pv_quarter = pv_kwp * year.pv_kw_per_kwp[window]
    wind_quarter = n_turbines * year.wind_kw_per_turbine[window]
    base, pv, wind = (profile_sources._slot_means(x, time) for x in (base_quarter, pv_quarter, wind_quarter))
    # Scale PV and wind down where they would push the day's net load below the tie-line floor.
    floor_kw = grid.tie_line_min_kw + renewables.min_net_load_fraction * limit_kw
    generation = pv[HISTORY_SLOTS:] + wind[HISTORY_SLOTS:]
    producing = generation > 0
    renewable_scale = float(np.clip(np.min((base[HISTORY_SLOTS:][producing] - floor_kw) / generation[producing], initial=1.0),
                                    0.0, 1.0))
    pv, wind, pv_quarter, wind_quarter = (renewable_scale * x for x in (pv, wind, pv_quarter, wind_quarter))

    currency_scale = tariff_ranges.currency_scale.draw(rng, split)
    if rng.random() < tariff_ranges.day_ahead_share:
        net_quarter = (base_quarter - pv_quarter - wind_quarter)[day_steps]
        tariff, tariff_source = _day_ahead_prices(rng, net_quarter, time, limit_kw, tariff_ranges, currency_scale, split)
    else:
        family = _pick(rng, split_options(tuple(name for name, _ in tariff_ranges.tou_families),
                                          tariff_ranges.heldout_tou_families, split))
        periods = tuple((start, end, price * currency_scale) for start, end, price in tariff_ranges.tou_periods(family))
        tariff = profile_sources.tariff_per_kwh(time, periods)
        tariff_source = {"kind": "tou", "family": family, "periods": [list(p) for p in periods]}
    tariff_source["currency_scale"] = currency_scale

    fleet_cfg = population.config.fleet
    arrival = ClippedNormal(fleet_ranges.arrival_hour_mean.draw(rng, split), fleet_ranges.arrival_hour_std.draw(rng, split),
                            fleet_cfg.arrival_hour.low, fleet_cfg.arrival_hour.high)
    departure = ClippedNormal(fleet_ranges.departure_hour_mean.draw(rng, split), fleet_ranges.departure_hour_std.draw(rng, split),
                              fleet_cfg.departure_hour.low, fleet_cfg.departure_hour.high)
    soc_arrival = ClippedNormal(fleet_ranges.soc_arrival_mean.draw(rng, split), fleet_ranges.soc_arrival_std.draw(rng, split),
                                fleet_cfg.soc_arrival.low, fleet_cfg.soc_arrival.high)
    target_low = fleet_ranges.target_low.draw(rng, split)
    target = UniformRange(target_low, min(target_low + fleet_ranges.target_width.draw(rng, split), fleet_cfg.soc_max))
    session_seed = int(rng.integers(0, 2**63 - 1))
    day_config = replace(population.config, fleet=replace(fleet_cfg, arrival_hour=arrival, departure_hour=departure,
                                                          soc_arrival=soc_arrival, soc_departure_target=target))
    fleet = replace(sample_fleet(day_config, session_seed), capacity_kwh=population.capacity_kwh,
                    p_charge_max_kw=population.p_charge_max_kw, p_discharge_max_kw=population.p_discharge_max_kw)

    date_text = str(date.date())
    source = {
        "kind": "day_distribution", "distribution": str(distribution.path), "split": split, "seed": seed,
        "day": day_index, "date": date_text, "weekday": date.day_name(), "holiday": date_text in spec.holidays,
        "try_file": str(year.weather.path), "timezone": spec.timezone, "slot0_start": str(slot0),
        "base_load": {"profile_types": list(types), "energy_shares": list(shares), "peak_fraction": peak_fraction,
                      "peak_kw": peak_fraction * limit_kw, "kw_per_unit_profile": kw_per_unit},
        "pv": {"kwp": pv_kwp, "tilt_deg": spec.pv_tilt_deg, "azimuth_deg": spec.pv_azimuth_deg},
        "wind": {"turbine_type": spec.wind_turbine_type, "n_turbines": n_turbines},
        "renewable_scale": renewable_scale,
        "tariff": tariff_source,
        "fleet": {**population.source,
                  "arrival_hour": {"mean": arrival.mean, "std": arrival.std, "low": arrival.low, "high": arrival.high},
                  "departure_hour": {"mean": departure.mean, "std": departure.std, "low": departure.low, "high": departure.high},
                  "soc_arrival": {"mean": soc_arrival.mean, "std": soc_arrival.std,
                                  "low": soc_arrival.low, "high": soc_arrival.high},
                  "soc_departure_target": {"low": target.low, "high": target.high}, "session_seed": session_seed},
    }
    history = base[:HISTORY_SLOTS] - pv[:HISTORY_SLOTS] - wind[:HISTORY_SLOTS]
    day_profiles = Profiles(base_load_kw=base[HISTORY_SLOTS:], pv_kw=pv[HISTORY_SLOTS:], wind_kw=wind[HISTORY_SLOTS:],
                            tariff_per_kwh=tariff, history_grid_load_kw=history, source=source)
    return Scenario(time=time, fleet=fleet, profiles=day_profiles, grid=grid, costs=config.costs, n_eva=config.n_eva,
                    eta_charge=config.eta_charge, eta_discharge=config.eta_discharge, seed=session_seed)


def day_fits_feeder(scenario: Scenario, battery_params, headroom_margin: float) -> bool:
    """True when every EV's departure need fits under the transformer limit less headroom_margin of
    it, each EV charging at most at its grid-side limit at its mid-session SOC and none discharging.

    A transport problem solved as a maximum flow (Wh, integers rounded against feasibility):
    source -> EV (its need) -> each slot it is plugged in (its limit times the slot) -> sink (the
    slot's headroom under the limit). Needs that do not fit mean no schedule (OPT included) can
    meet every departure target without overloading the transformer.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import maximum_flow

    from v2g_ros.core.baselines.requirements import grid_side_power_limits_kw

    fleet, time = scenario.fleet, scenario.time
    target_soc = np.maximum(fleet.soc_departure_target, fleet.soc_arrival)
    need_wh = np.ceil((target_soc - fleet.soc_arrival) * fleet.capacity_kwh / scenario.eta_charge * 1000.0)
    rate_kw, _ = grid_side_power_limits_kw(scenario, (fleet.soc_arrival + target_soc) / 2.0, battery_params)
    headroom_wh = np.floor(np.maximum(scenario.grid.transformer_limit_kw * (1.0 - headroom_margin)
                                      - scenario.profiles.net_exogenous_kw(), 0.0) * time.slot_hours * 1000.0)
    needing = np.flatnonzero(need_wh > 0)
    n_needing, n_slots = needing.size, time.n_slots
    ev, slot = np.nonzero(fleet.plugged_mask(n_slots)[needing])
    sink = n_needing + n_slots + 1
    rows = np.concatenate([np.zeros(n_needing, np.int64), 1 + ev, 1 + n_needing + np.arange(n_slots)])
    cols = np.concatenate([1 + np.arange(n_needing), 1 + n_needing + slot, np.full(n_slots, sink)])
    capacities = np.concatenate([need_wh[needing], np.floor(rate_kw[needing][ev] * time.slot_hours * 1000.0), headroom_wh])
    graph = csr_matrix((capacities.astype(np.int32), (rows, cols)), shape=(sink + 1, sink + 1))
    return maximum_flow(graph, 0, sink).flow_value >= need_wh[needing].sum()


def day_rng(seed: int, split: str) -> np.random.Generator:
    """The Generator of one sample_days call: its own seed stream per split."""
    _check_split(split)
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(SPLITS.index(split),)))


def sample_days(config, distribution: DayDistribution, seed: int, n_days: int, split: str = "train") -> list[Scenario]:
    """n_days days of one EV population (shared N, ids, EVA split, capacities, chargers, SOC bounds),
    each with its own profiles and sessions; deterministic in (seed, split)."""
    rng = day_rng(seed, split)
    if isinstance(n_days, bool) or not isinstance(n_days, (int, np.integer)) or n_days < 1:
        raise ValueError(f"n_days = {n_days!r}: must be an integer >= 1")
    _check_against_config(config, distribution)
    population = _draw_population(rng, config, distribution, split)
    return [_draw_fitting_day(rng, config, distribution, population, split, int(seed), index) for index in range(int(n_days))]


def _draw_fitting_day(rng: np.random.Generator, config, distribution: DayDistribution, population: _Population,
                      split: str, seed: int, day_index: int) -> Scenario:
    """A day whose EV needs fit under the transformer (day_fits_feeder); others are redrawn."""
    margin, max_redraws = distribution.fleet.headroom_margin, distribution.fleet.max_redraws
    for redraws in range(max_redraws + 1):
        day = _draw_day(rng, config, distribution, population, split, seed, day_index)
        if day_fits_feeder(day, config.battery_params, margin):
            day.profiles.source["redraws"] = redraws
            return day
    raise ConfigError(f"{distribution.path}: no day of {max_redraws + 1} drawn for a population of "
                      f"{population.source['n_ev']} EVs "
                      f"(mix {population.source['mix']}, seed {seed}, split {split}) fits the transformer with "
                      f"fleet.headroom_margin = {margin}: lower fleet.size_factor or base_load.peak_fraction")


def sample_day(config, distribution: DayDistribution, seed: int, split: str = "train") -> Scenario:
    """One day: sample_days(config, distribution, seed, 1, split)[0]."""
    return sample_days(config, distribution, seed, 1, split)[0]


def paper_day(config) -> Scenario:
    """The paper's default day (the configured profiles, sessions drawn with config.seed): the point
    of the training part that days_default.yaml's "paper:" comments locate."""
    return sample_scenario(config, config.seed)
