"""Exogenous day profiles (paper Sec. IV-A, Fig. 4): base load, PV, wind and the TOU tariff, from real data.

The paper gives no numbers for these series (only that the uncontrolled total load exceeds the
transformer limit with and without renewables). We build them offline from data the field libraries
ship (docs/profiles.md holds every constant's source):
- household base load: demandlib's BDEW standard load profile (ElecSlp, dynamised H0, 15 min,
  holidays as Sundays), scaled so its annual hourly peak equals the configured feeder peak;
- weather: a DWD test reference year (TRY 2010) file shipped with demandlib; the columns WG (wind
  speed at 10 m, m/s), t (air temperature at 2 m, degC), B and D (direct and diffuse horizontal
  irradiance, W/m^2, hourly means of the hour ending at HH, MEZ = UTC+1) are parsed from the file;
- PV: pvlib solar position for the TRY station, DNI from B and D (pvlib.irradiance.dni), Hay-Davies
  transposition onto the configured plane, SAPM cell temperature, PVWatts DC model and losses,
  PVWatts inverter, scaled to the configured kWp;
- wind: the TRY 10 m wind speed lifted to hub height with the Hellmann power law (windpowerlib),
  through the power curve of a turbine in windpowerlib's shipped oedb turbine library (read from the
  package's CSV, no download), times the number of turbines;
- TOU tariff: a configured list of (start_hour, end_hour, price) periods.
Everything is computed on a 15 min grid and averaged over each slot. ``history_grid_load_kw`` holds
the 24 slots before slot 0 of base - pv - wind.
"""

from __future__ import annotations

import functools
import io
import math
import re
import warnings
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from v2g_ros.core.inputs import FEEDER_POWER_KW_RANGE, TARIFF_PER_KWH_RANGE, read_text_file
from v2g_ros.core.time_axis import HISTORY_SLOTS, Profiles, TimeAxis

QUARTERS_PER_HOUR = 4
TRY_WIND_MEASUREMENT_HEIGHT_M = 10.0  # TRY header: "WG Windgeschwindigkeit in 10 m Hoehe"


def demandlib_weather_dir() -> Path:
    import demandlib

    return Path(demandlib.__file__).parent / "vdi" / "resources_weather"


@dataclass(frozen=True)
class ProfileSpec:
    """Every knob of the profile builder; docs/profiles.md gives the source of each default."""

    try_file: str = "TRY2010_04_Jahr.dat"  # DWD TRY 2010 region 4, station Potsdam (demandlib)
    date: str = "2010-04-20"  # calendar date of slot 0 (a Tuesday; weekday and holidays for BDEW)
    timezone: str = "Etc/GMT-1"  # MEZ without DST, the TRY's time base
    holidays: tuple[str, ...] = (  # German nationwide public holidays 2010, treated as Sundays by BDEW
        "2010-01-01", "2010-04-02", "2010-04-05", "2010-05-01", "2010-05-13", "2010-05-24",
        "2010-10-03", "2010-12-25", "2010-12-26")
    household_profile: str = "h0_dyn"  # BDEW H0 with the BDEW dynamisation polynomial
    feeder_peak_kw: float = 3500.0  # annual hourly peak of the feeder's household load
    pv_kwp: float = 1000.0
    pv_tilt_deg: float = 30.0
    pv_azimuth_deg: float = 180.0  # pvlib convention: 180 = south
    pv_albedo: float = 0.2
    pv_gamma_pdc_per_c: float = -0.004  # PVWatts v5 standard module
    pv_losses_pct: float = 14.08  # PVWatts v5 default losses (pvlib.pvsystem.pvwatts_losses())
    pv_dc_ac_ratio: float = 1.2  # PVWatts v5 default DC/AC ratio
    pv_inverter_efficiency: float = 0.96  # PVWatts v5 nominal inverter efficiency
    pv_temperature_model: str = "open_rack_glass_polymer"  # pvlib SAPM parameter set
    wind_turbine_type: str = "E-53/800"  # Enercon E-53, 800 kW, windpowerlib oedb library
    wind_hub_height_m: float = 73.0
    wind_n_turbines: float = 1.0
    wind_hellman_exponent: float = 1.0 / 7.0  # windpowerlib default (neutral, open land)
    # Beijing general industrial & commercial TOU tariff (CNY/kWh), as tabulated in "Optimal Day-Time
    # Charging Strategies for Electric Vehicles considering Photovoltaic Power System and Distribution
    # Grid Constraints", Mathematical Problems in Engineering 2015, article 765362, Table 2:
    # peak 10-15 h and 18-21 h 1.0853, flat 7-10, 15-18 and 21-23 h 0.6725, valley 23-7 h 0.2833.
    tariff_periods: tuple[tuple[float, float, float], ...] = (
        (23.0, 7.0, 0.2833), (7.0, 10.0, 0.6725), (10.0, 15.0, 1.0853), (15.0, 18.0, 0.6725),
        (18.0, 21.0, 1.0853), (21.0, 23.0, 0.6725))

    @classmethod
    def from_dict(cls, values: dict[str, Any], source: str = "profiles config") -> "ProfileSpec":
        """Build from a mapping (e.g. a YAML block); unknown keys and bad values raise ValueError."""
        if not isinstance(values, dict):
            raise ValueError(f"{source}: expected a mapping of profile settings, got {type(values).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{source}: unknown profile key(s) {unknown}; allowed keys: {sorted(known)}")
        converted: dict[str, Any] = {}
        for key, value in values.items():
            default = getattr(cls, key)
            try:
                if key == "tariff_periods":
                    converted[key] = tuple(tuple(float(x) for x in period) for period in value)
                    if any(len(period) != 3 for period in converted[key]):
                        raise ValueError
                elif key == "holidays":
                    converted[key] = tuple(str(pd.Timestamp(str(day)).date()) for day in value)
                elif isinstance(default, str):
                    converted[key] = str(value)
                else:
                    converted[key] = float(value)
            except (TypeError, ValueError):
                shape = {"tariff_periods": "a list of [start_hour, end_hour, price]",
                         "holidays": "a list of ISO dates"}.get(key, "a string" if isinstance(default, str) else "a number")
                raise ValueError(f"{source}: key '{key}' = {value!r} must be {shape}") from None
        spec = cls(**converted)
        spec.validate(source)
        return spec

    def validate(self, source: str = "profiles config") -> None:
        """Raise ValueError naming the key, the value and the rule it breaks."""
        def fail(key: str, rule: str) -> None:
            raise ValueError(f"{source}: key '{key}' = {getattr(self, key)!r} {rule}")

        try:
            pd.Timestamp(self.date)
        except ValueError:
            fail("date", "must be an ISO date such as 2010-06-15")
        try:
            pd.Timestamp("2010-01-01", tz=self.timezone)
        except Exception:
            fail("timezone", "must be an IANA time zone name such as Etc/GMT-1")
        for key in (f.name for f in fields(self)):
            if isinstance(getattr(self, key), float) and not math.isfinite(getattr(self, key)):
                fail(key, "must be finite (no NaN or inf)")
        for key in ("feeder_peak_kw", "wind_hub_height_m", "pv_dc_ac_ratio", "pv_inverter_efficiency"):
            if not getattr(self, key) > 0:
                fail(key, "must be > 0")
        for key in ("pv_kwp", "wind_n_turbines", "pv_losses_pct", "wind_hellman_exponent"):
            if not getattr(self, key) >= 0:
                fail(key, "must be >= 0")
        for key in ("feeder_peak_kw", "pv_kwp"):  # kW and kWp of one feeder
            if not FEEDER_POWER_KW_RANGE.contains(getattr(self, key)):
                fail(key, FEEDER_POWER_KW_RANGE.rule())
        if not 0 <= self.pv_tilt_deg <= 90:
            fail("pv_tilt_deg", "must lie in [0, 90]")
        if not 0 <= self.pv_azimuth_deg < 360:
            fail("pv_azimuth_deg", "must lie in [0, 360)")
        if not 0 <= self.pv_albedo <= 1:
            fail("pv_albedo", "must lie in [0, 1]")
        if self.pv_losses_pct >= 100:
            fail("pv_losses_pct", "must be below 100")
        if self.pv_inverter_efficiency > 1:
            fail("pv_inverter_efficiency", "must be <= 1")
        from pvlib.temperature import TEMPERATURE_MODEL_PARAMETERS

        if self.pv_temperature_model not in TEMPERATURE_MODEL_PARAMETERS["sapm"]:
            fail("pv_temperature_model", f"must be one of {sorted(TEMPERATURE_MODEL_PARAMETERS['sapm'])}")
        if self.household_profile not in ("h0", "h0_dyn"):
            fail("household_profile", "must be 'h0' or 'h0_dyn' (BDEW household profiles)")
        if self.wind_turbine_type not in _turbine_types():
            fail("wind_turbine_type", "must name a turbine with a power curve in windpowerlib's oedb "
                 "library (windpowerlib/oedb/power_curves.csv), e.g. 'E-53/800'")
        if not _resolve_try_path(self.try_file).is_file():
            fail("try_file", f"must be a TRY file in {demandlib_weather_dir()} or an existing path")
        _validate_tariff(self.tariff_periods, source)


def _validate_tariff(periods: tuple[tuple[float, float, float], ...], source: str) -> None:
    """Periods [start, end) in clock hours (end < start wraps midnight) must cover the day once."""
    if not periods:
        raise ValueError(f"{source}: key 'tariff_periods' is empty; give [start_hour, end_hour, price] periods covering 0-24 h")
    quarter_hours = np.arange(0, 24, 1 / QUARTERS_PER_HOUR)
    cover = np.zeros_like(quarter_hours)
    for start, end, price in periods:
        if not (0 <= start < 24 and 0 < end <= 24 and start != end and TARIFF_PER_KWH_RANGE.contains(price)):
            raise ValueError(f"{source}: tariff period {[start, end, price]} must have 0 <= start_hour < 24, "
                             f"0 < end_hour <= 24, start != end and a price that "
                             f"{TARIFF_PER_KWH_RANGE.rule().removeprefix('must ')}")
        cover += _in_period(quarter_hours, start, end)
    if np.any(cover != 1):
        hour = float(quarter_hours[np.argmax(cover != 1)])
        raise ValueError(f"{source}: key 'tariff_periods' covers clock hour {hour:g} {int(cover[cover != 1][0])} times; "
                         f"periods must cover every hour of the day exactly once")


def _in_period(hours: np.ndarray, start: float, end: float) -> np.ndarray:
    return (hours >= start) & (hours < end) if start < end else (hours >= start) | (hours < end)


def tariff_per_kwh(time: TimeAxis, periods: tuple[tuple[float, float, float], ...]) -> np.ndarray:
    """TOU price c^k of each slot: the period holding the slot's start clock hour."""
    _validate_tariff(periods, "tariff_periods")
    hours = (time.start_hour + np.arange(time.n_slots) * time.slot_hours) % 24
    prices = np.full(time.n_slots, np.nan)
    for start, end, price in periods:
        prices[_in_period(hours, start, end)] = price
    return prices


def _resolve_try_path(try_file: str) -> Path:
    path = Path(try_file)
    return path if path.is_absolute() or path.exists() else demandlib_weather_dir() / try_file


@functools.lru_cache(maxsize=1)
def _turbine_types() -> frozenset[str]:
    import windpowerlib

    curves = Path(windpowerlib.__file__).parent / "oedb" / "power_curves.csv"
    return frozenset(pd.read_csv(curves, usecols=["turbine_type"])["turbine_type"])


@dataclass(frozen=True)
class TryWeather:
    """One DWD TRY file: station metadata and the hourly table indexed by (MM, DD, HH)."""

    path: Path
    station: str
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    hourly: pd.DataFrame = field(repr=False)  # columns WG (m/s), t (degC), B, D (W/m^2)


def _parse_degrees(text: str) -> float:
    degrees, minutes = re.match(r"(\d+)°(\d+)'", text).groups()
    return int(degrees) + int(minutes) / 60.0


@functools.lru_cache(maxsize=4)
def read_try_weather(try_file: str) -> TryWeather:
    """Parse a DWD TRY 2010 file: header for the station, whitespace table after the '***' line."""
    path = _resolve_try_path(try_file)
    lines = path.read_text(encoding="utf-8").splitlines()
    station = re.search(r"Station:\s*(.+?)\s{2,}", lines[1] + "  ").group(1)
    location = re.search(r"Lage:\s*(\S+)N.*?(\S+)O.*?(\d+)\s*Meter", lines[2])
    if location is None or "***" not in "".join(lines):
        raise ValueError(f"{path}: not a DWD TRY 2010 file (no 'Lage:' line or no '***' table marker)")
    marker = next(i for i, line in enumerate(lines) if line.startswith("***"))
    units = "\n".join(lines[:marker])
    for column, unit in (("WG", "[m/s]"), ("t ", "[°C]"), ("B ", "[W/m²]"), ("D ", "[W/m²]")):
        if not re.search(rf"^{re.escape(column)}.*{re.escape(unit)}", units, flags=re.MULTILINE):
            raise ValueError(f"{path}: header does not declare column {column.strip()} in {unit}")
    table = pd.read_csv(path, sep=r"\s+", skiprows=marker - 1, header=0, encoding="utf-8",
                        usecols=["MM", "DD", "HH", "WG", "t", "B", "D"], comment="*")
    table = table.set_index(["MM", "DD", "HH"]).sort_index()
    if len(table) != 8760 or table.isna().any().any():
        raise ValueError(f"{path}: expected 8760 complete hourly rows, got {len(table)}")
    return TryWeather(path=path, station=station, latitude_deg=_parse_degrees(location.group(1)),
                      longitude_deg=_parse_degrees(location.group(2)), altitude_m=float(location.group(3)),
                      hourly=table)


def quarter_hour_grid(time: TimeAxis, spec: ProfileSpec) -> pd.DatetimeIndex:
    """Start times of the 15 min steps from 24 slots before slot 0 to the end of the horizon."""
    steps_per_slot = time.slot_hours * QUARTERS_PER_HOUR
    if abs(steps_per_slot - round(steps_per_slot)) > 1e-9 or steps_per_slot < 1:
        raise ValueError(f"profiles: slot_hours = {time.slot_hours} must be a multiple of 0.25 h")
    slot0 = pd.Timestamp(spec.date, tz=spec.timezone) + pd.Timedelta(hours=time.start_hour)
    start = slot0 - pd.Timedelta(hours=HISTORY_SLOTS * time.slot_hours)
    n_steps = int(round((HISTORY_SLOTS + time.n_slots) * steps_per_slot))
    return pd.date_range(start, periods=n_steps, freq="15min")


def weather_on_grid(weather: TryWeather, grid: pd.DatetimeIndex) -> pd.DataFrame:
    """TRY hourly values for each step: the row of the MEZ hour holding the step (HH = hour + 1)."""
    mez = grid.tz_convert("Etc/GMT-1")
    day = np.where((mez.month == 2) & (mez.day == 29), 28, mez.day)  # TRY years have no 29 February
    keys = pd.MultiIndex.from_arrays([mez.month, day, mez.hour + 1], names=["MM", "DD", "HH"])
    values = weather.hourly.reindex(keys)
    values.index = grid
    return values


# Every standard load profile demandlib's ElecSlp offers: households (h0, h0 dynamised), commerce
# (g0 general, g1 weekdays 8-18 h, g2 evening-dominated, g3 continuous, g4 shops and hairdressers,
# g5 bakeries, g6 weekend operation) and agriculture (l0 general, l1 dairy and livestock, l2 other).
BDEW_PROFILE_TYPES = ("h0", "h0_dyn", "g0", "g1", "g2", "g3", "g4", "g5", "g6", "l0", "l1", "l2")


@functools.lru_cache(maxsize=4)
def _bdew_year_profiles(year: int, holidays: tuple[str, ...]) -> pd.DataFrame:
    """All BDEW profiles of one year (15 min, local wall-clock); each column sums to 1 over the year."""
    from demandlib import bdew

    holiday_dates = [pd.Timestamp(day).date() for day in holidays if pd.Timestamp(day).year == year]
    # ElecSlp calls warnings.simplefilter("error") process-wide; keep that inside this call.
    with warnings.catch_warnings():
        return bdew.ElecSlp(year, holidays=holiday_dates).get_profiles()


def _bdew_year_kw(year: int, holidays: tuple[str, ...], household_profile: str) -> pd.Series:
    """BDEW household profile of one year (15 min, local wall-clock), demandlib's unit annual energy."""
    return _bdew_year_profiles(year, holidays)[household_profile]


def bdew_profiles_on_grid(grid: pd.DatetimeIndex, holidays: tuple[str, ...],
                          profile_types: tuple[str, ...] = BDEW_PROFILE_TYPES) -> dict[str, np.ndarray]:
    """Each BDEW profile type at each 15 min step of `grid` (wall clock), in demandlib's normalisation
    (the 15 min values of a calendar year sum to 1), across calendar years."""
    wall_clock = grid.tz_localize(None).floor("15min")
    values = {name: np.empty(len(grid)) for name in profile_types}
    for year in np.unique(wall_clock.year):
        in_year = wall_clock.year == year
        year_table = _bdew_year_profiles(int(year), holidays).reindex(wall_clock[in_year])
        for name in profile_types:
            values[name][in_year] = year_table[name].to_numpy()
    return values


def household_load_kw(grid: pd.DatetimeIndex, spec: ProfileSpec) -> tuple[np.ndarray, dict]:
    """BDEW household load at each 15 min step, scaled so the annual hourly peak is feeder_peak_kw."""
    wall_clock = grid.tz_localize(None)
    values = np.empty(len(grid))
    scaling = {}
    for year in np.unique(wall_clock.year):
        profile = _bdew_year_kw(int(year), spec.holidays, spec.household_profile)
        hourly_peak = profile.resample("1h").mean().max()
        in_year = wall_clock.year == year
        values[in_year] = profile.reindex(wall_clock[in_year].floor("15min")).to_numpy() / hourly_peak * spec.feeder_peak_kw
        scaling[int(year)] = float(spec.feeder_peak_kw / hourly_peak)
    return values, scaling


def pv_power_kw(grid: pd.DatetimeIndex, weather_steps: pd.DataFrame, weather: TryWeather, spec: ProfileSpec) -> np.ndarray:
    """PVWatts AC power (kW) of the configured plant for each 15 min step."""
    from pvlib import inverter, irradiance, location, pvsystem, temperature

    if spec.pv_kwp == 0:
        return np.zeros(len(grid))
    site = location.Location(weather.latitude_deg, weather.longitude_deg, tz=spec.timezone, altitude=weather.altitude_m)
    mid_step = grid + pd.Timedelta(minutes=7.5)
    solar = site.get_solarposition(mid_step)
    ghi = (weather_steps["B"] + weather_steps["D"]).to_numpy(dtype=float)
    dhi = weather_steps["D"].to_numpy(dtype=float)
    zenith = solar["zenith"].to_numpy()
    dni = np.nan_to_num(np.asarray(irradiance.dni(ghi, dhi, zenith)), nan=0.0)
    poa = irradiance.get_total_irradiance(
        spec.pv_tilt_deg, spec.pv_azimuth_deg, zenith, solar["azimuth"].to_numpy(), dni, ghi, dhi,
        dni_extra=irradiance.get_extra_radiation(mid_step).to_numpy(), albedo=spec.pv_albedo, model="haydavies")
    poa_global = np.nan_to_num(np.asarray(poa["poa_global"], dtype=float), nan=0.0)
    cell_c = temperature.sapm_cell(poa_global, weather_steps["t"].to_numpy(dtype=float),
                                   weather_steps["WG"].to_numpy(dtype=float),
                                   **temperature.TEMPERATURE_MODEL_PARAMETERS["sapm"][spec.pv_temperature_model])
    dc_w = pvsystem.pvwatts_dc(poa_global, cell_c, spec.pv_kwp * 1000.0, spec.pv_gamma_pdc_per_c)
    dc_w = np.asarray(dc_w) * (1.0 - spec.pv_losses_pct / 100.0)
    inverter_dc_limit_w = spec.pv_kwp * 1000.0 / spec.pv_dc_ac_ratio / spec.pv_inverter_efficiency
    ac_w = inverter.pvwatts(dc_w, inverter_dc_limit_w, eta_inv_nom=spec.pv_inverter_efficiency)
    return np.maximum(np.asarray(ac_w, dtype=float), 0.0) / 1000.0


def wind_power_kw(weather_steps: pd.DataFrame, spec: ProfileSpec) -> np.ndarray:
    """Wind farm power (kW): Hellmann hub-height wind through the turbine's shipped power curve."""
    from windpowerlib import WindTurbine, power_output, wind_speed

    turbine = WindTurbine(turbine_type=spec.wind_turbine_type, hub_height=spec.wind_hub_height_m)  # local oedb CSV
    hub_speed = wind_speed.hellman(weather_steps["WG"].astype(float), TRY_WIND_MEASUREMENT_HEIGHT_M,
                                   spec.wind_hub_height_m, hellman_exponent=spec.wind_hellman_exponent)
    power_w = power_output.power_curve(hub_speed, turbine.power_curve["wind_speed"], turbine.power_curve["value"])
    return np.asarray(power_w, dtype=float) * spec.wind_n_turbines / 1000.0


@dataclass(frozen=True)
class YearProfiles:
    """Unit-size profiles on a 15 min grid spanning one calendar year and a few days either side,
    built once per process: a day is then a slice of these arrays times its scale factors."""

    spec: ProfileSpec  # weather file, time zone, holidays, PV plane and turbine the arrays were built with
    year: int
    grid: pd.DatetimeIndex = field(repr=False)  # 15 min step starts in spec.timezone
    bdew: dict = field(repr=False)  # profile type -> (steps,) demandlib's unit annual energy per calendar year
    pv_kw_per_kwp: np.ndarray = field(repr=False)  # pv_power_kw of a 1 kWp plant
    wind_kw_per_turbine: np.ndarray = field(repr=False)  # wind_power_kw of one turbine
    weather: TryWeather = field(repr=False)

    def step_index(self, start: pd.Timestamp) -> int:
        """Index of the 15 min step starting at `start` (on the grid)."""
        steps = (start - self.grid[0]) / pd.Timedelta(minutes=15)
        if abs(steps - round(steps)) > 1e-9 or not 0 <= round(steps) < len(self.grid):
            raise ValueError(f"profiles: {start} is not a 15 min step of the {self.year} year grid "
                             f"({self.grid[0]} ... {self.grid[-1]})")
        return int(round(steps))


YEAR_MARGIN_DAYS = 3  # grid days before 1 January and after 31 December: history and horizon of edge days


def year_profiles(spec: ProfileSpec, year: int) -> YearProfiles:
    """Base load of every BDEW type, PV per kWp and wind per turbine over `year` (cached per process).

    Only the fields that shape a unit profile key the cache (not date, sizes or tariff)."""
    shape_spec = replace(spec, date=f"{year}-01-01", feeder_peak_kw=ProfileSpec.feeder_peak_kw, pv_kwp=1.0,
                         wind_n_turbines=1.0, tariff_periods=ProfileSpec.tariff_periods)
    return _year_profiles(shape_spec, int(year))


@functools.lru_cache(maxsize=2)
def _year_profiles(spec: ProfileSpec, year: int) -> YearProfiles:
    first = pd.Timestamp(f"{year}-01-01", tz=spec.timezone) - pd.Timedelta(days=YEAR_MARGIN_DAYS)
    last = pd.Timestamp(f"{year + 1}-01-01", tz=spec.timezone) + pd.Timedelta(days=YEAR_MARGIN_DAYS)
    grid = pd.date_range(first, last, freq="15min", inclusive="left")
    weather = read_try_weather(spec.try_file)
    weather_steps = weather_on_grid(weather, grid)
    return YearProfiles(spec=spec, year=year, grid=grid, bdew=bdew_profiles_on_grid(grid, spec.holidays),
                        pv_kw_per_kwp=pv_power_kw(grid, weather_steps, weather, spec),
                        wind_kw_per_turbine=wind_power_kw(weather_steps, spec), weather=weather)


def _slot_means(values: np.ndarray, time: TimeAxis) -> np.ndarray:
    steps_per_slot = int(round(time.slot_hours * QUARTERS_PER_HOUR))
    return values.reshape(-1, steps_per_slot).mean(axis=1)


def build_profiles(time: TimeAxis, spec: ProfileSpec) -> Profiles:
    """The day's profiles (K slots from start_hour on spec.date) plus the 24 slots before slot 0."""
    import demandlib
    import pvlib
    import windpowerlib

    grid = quarter_hour_grid(time, spec)
    weather = read_try_weather(spec.try_file)
    weather_steps = weather_on_grid(weather, grid)
    base_steps, base_scaling = household_load_kw(grid, spec)
    base = _slot_means(base_steps, time)
    pv = _slot_means(pv_power_kw(grid, weather_steps, weather, spec), time)
    wind = _slot_means(wind_power_kw(weather_steps, spec), time)
    day = slice(HISTORY_SLOTS, None)
    history = base[:HISTORY_SLOTS] - pv[:HISTORY_SLOTS] - wind[:HISTORY_SLOTS]
    source = {
        "kind": "libraries",
        "versions": {"demandlib": demandlib.__version__, "pvlib": pvlib.__version__,
                     "windpowerlib": windpowerlib.__version__},
        "try_file": str(weather.path),
        "site": {"station": weather.station, "latitude_deg": weather.latitude_deg,
                 "longitude_deg": weather.longitude_deg, "altitude_m": weather.altitude_m},
        "date": spec.date,
        "timezone": spec.timezone,
        "slot0_start": str(grid[HISTORY_SLOTS * int(round(time.slot_hours * QUARTERS_PER_HOUR))]),
        "base_load": {"profile": f"BDEW {spec.household_profile} (demandlib ElecSlp)",
                      "feeder_peak_kw": spec.feeder_peak_kw, "kw_per_unit_profile": base_scaling,
                      "holidays": list(spec.holidays)},
        "pv": {"kwp": spec.pv_kwp, "tilt_deg": spec.pv_tilt_deg, "azimuth_deg": spec.pv_azimuth_deg,
               "model": "pvlib dni + haydavies + sapm_cell + pvwatts_dc/losses + pvwatts inverter"},
        "wind": {"turbine_type": spec.wind_turbine_type, "hub_height_m": spec.wind_hub_height_m,
                 "n_turbines": spec.wind_n_turbines, "hellman_exponent": spec.wind_hellman_exponent,
                 "measurement_height_m": TRY_WIND_MEASUREMENT_HEIGHT_M},
        "tariff_periods": [list(period) for period in spec.tariff_periods],
    }
    return Profiles(base_load_kw=base[day], pv_kw=pv[day], wind_kw=wind[day],
                    tariff_per_kwh=tariff_per_kwh(time, spec.tariff_periods),
                    history_grid_load_kw=history, source=source)


CSV_COLUMNS = ("time", "base_load_kw", "pv_kw", "wind_kw", "tariff_per_kwh")


def derived_history_kw(time: TimeAxis, day_net_kw: np.ndarray) -> np.ndarray:
    """(24,) history of grid loads for a day given without one: the day's own net load at the same
    clock time (the day taken as repeating), clock times the day does not cover (with the default
    axis 11:00-14:00) interpolated linearly between the day's last and first slots."""
    slot_clock_h = (time.start_hour + np.arange(time.n_slots) * time.slot_hours) % 24
    history_clock_h = (time.start_hour + (np.arange(HISTORY_SLOTS) - HISTORY_SLOTS) * time.slot_hours) % 24
    return np.interp(history_clock_h, slot_clock_h, np.asarray(day_net_kw, dtype=float), period=24.0)


def read_profiles_table(path: str | Path, tariff_optional_rows: int | None = 0) -> tuple[pd.Series, dict[str, np.ndarray]]:
    """The profile CSV's time column (stripped strings) and its numeric columns, each row checked:
    finite numbers, generation >= 0; tariff_per_kwh may be empty (NaN) in the first
    tariff_optional_rows rows (None: in every row). Errors name the file, row, column, value and rule."""
    path = Path(path)
    text = read_text_file(path, "profile CSV", ValueError)
    try:
        table = pd.read_csv(io.StringIO(text), dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as error:
        raise ValueError(f"{path}: cannot read profile CSV: {error}") from None
    table.columns = [column.strip() for column in table.columns]
    missing = [column for column in CSV_COLUMNS if column not in table.columns]
    if missing:
        raise ValueError(f"{path}: missing column(s) {missing}; required columns: {list(CSV_COLUMNS)}")
    optional_rows = len(table) if tariff_optional_rows is None else tariff_optional_rows
    numbers = {}
    for column in CSV_COLUMNS[1:]:
        cells = table[column].str.strip()
        parsed = pd.to_numeric(cells, errors="coerce").to_numpy(dtype=float)
        for row in range(len(table)):
            if column == "tariff_per_kwh" and row < optional_rows and cells.iloc[row] == "":
                continue
            if not np.isfinite(parsed[row]):
                _fail_row(path, row, column, cells.iloc[row], "must be a finite number")
            plausible = TARIFF_PER_KWH_RANGE if column == "tariff_per_kwh" else FEEDER_POWER_KW_RANGE
            if not plausible.contains(parsed[row]):  # loads and generation >= 0: each has its own column
                _fail_row(path, row, column, cells.iloc[row], plausible.rule())
        numbers[column] = parsed
    return table["time"].str.strip(), numbers


def _fail_row(path, row: int, column: str, value: Any, rule: str) -> None:
    raise ValueError(f"{path}: row {row + 1} (line {row + 2}), column '{column}': value {value!r} {rule}")


def parse_iso_times(path, stamps: pd.Series, slot_hours: float) -> pd.Series:
    """ISO datetimes of consecutive rows that must step by slot_hours."""
    try:
        parsed_times = pd.to_datetime(stamps, format="ISO8601")
    except (ValueError, TypeError):
        bad = next(i for i, s in enumerate(stamps) if _not_iso(s))
        _fail_row(path, bad, "time", stamps.iloc[bad], "must be an ISO datetime or a clock hour")
    steps_h = np.diff(parsed_times.to_numpy()).astype("timedelta64[s]").astype(float) / 3600.0
    for row in np.flatnonzero(np.abs(steps_h - slot_hours) > 1e-9):
        _fail_row(path, row + 1, "time", stamps.iloc[row + 1], f"must follow the previous row by slot_hours = {slot_hours} h")
    return parsed_times


def load_profiles_csv(path: str | Path, time: TimeAxis) -> Profiles:
    """User profiles from CSV (format in docs/profiles.md): 24 history slots then the K day slots, or
    the K day slots alone (history then derived_history_kw of the day's net load).

    Columns: time (ISO datetime or clock hour of the slot start), base_load_kw, pv_kw, wind_kw,
    tariff_per_kwh (may be empty in the 24 history rows). Errors name the file, row, column, value
    and rule; row numbers count data rows from 1 (file line = row + 1).
    """
    path = Path(path)
    stamps, numbers = read_profiles_table(path, tariff_optional_rows=None)
    n_rows = len(stamps)
    if n_rows not in (HISTORY_SLOTS + time.n_slots, time.n_slots):
        raise ValueError(f"{path}: has {n_rows} data rows; expected {HISTORY_SLOTS + time.n_slots} "
                         f"({HISTORY_SLOTS} history slots before slot 0 + {time.n_slots} day slots) or {time.n_slots} "
                         f"(the day slots alone, history derived)")
    n_history = HISTORY_SLOTS if n_rows == HISTORY_SLOTS + time.n_slots else 0
    for row in np.flatnonzero(np.isnan(numbers["tariff_per_kwh"][n_history:]))[:1] + n_history:
        _fail_row(path, row, "tariff_per_kwh", "", "must be a finite number")

    expected_hours = (time.start_hour + (np.arange(len(stamps)) - n_history) * time.slot_hours) % 24
    as_hours = pd.to_numeric(stamps, errors="coerce")
    if as_hours.notna().all():
        clock_hours = as_hours.to_numpy(dtype=float) % 24
    else:
        parsed_times = parse_iso_times(path, stamps, time.slot_hours)
        clock_hours = (parsed_times.dt.hour + parsed_times.dt.minute / 60.0).to_numpy(dtype=float)
    mismatch = np.flatnonzero(np.abs((clock_hours - expected_hours + 12) % 24 - 12) > 1e-9)
    if mismatch.size:
        row = int(mismatch[0])
        _fail_row(path, row, "time", stamps.iloc[row],
                  f"must be clock hour {expected_hours[row]:g} (row {n_history + 1} is slot 0 at "
                  f"start_hour {time.start_hour}, rows step by {time.slot_hours} h)")

    day = slice(n_history, None)
    net_kw = numbers["base_load_kw"] - numbers["pv_kw"] - numbers["wind_kw"]
    history = net_kw[:HISTORY_SLOTS] if n_history else derived_history_kw(time, net_kw)
    return Profiles(base_load_kw=numbers["base_load_kw"][day], pv_kw=numbers["pv_kw"][day],
                    wind_kw=numbers["wind_kw"][day], tariff_per_kwh=numbers["tariff_per_kwh"][day],
                    history_grid_load_kw=history,
                    source={"kind": "csv", "file": str(path), "history": "rows" if n_history else "derived from the day"})


def _not_iso(stamp: str) -> bool:
    try:
        pd.Timestamp(stamp)
        return False
    except ValueError:
        return True
