"""Scenario configuration: typed, validated view of config/scenario_default.yaml.

`load_config(path=None) -> V2GConfig` reads a YAML file (default: the package's
config/scenario_default.yaml), checks every key and value and fails with a ConfigError naming the
file, the key, the value and the rule broken. The numbers and their sources are in the YAML's
comments and docs/model.md; this module holds no physical constants of its own, only the plausible
range of each number (PlausibleRange, docs/data_formats.md) that the config and CSV readers enforce.
`load_yaml_file` is the one YAML reader of the scenario and training configs (duplicate keys and
binary files refused).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from v2g_ros.core.scenario import CostParams, GridParams, TimeAxis

DEFAULT_CONFIG_NAME = "scenario_default.yaml"


class ConfigError(ValueError):
    """A config or data file broke a rule: the message names the file, the key, the value and the rule."""


@dataclass(frozen=True)
class PlausibleRange:
    """The documented range of a config or data number (docs/data_formats.md, "Plausible ranges"):
    wide enough for any real feeder and every day a distribution may draw, narrow enough that a
    typo (1e7 EVs, a 1e300 kW load, a price of -99 per kWh) fails on load instead of exhausting
    memory or poisoning the indices."""

    low: float
    high: float
    why: str

    def rule(self) -> str:
        return f"must lie in the plausible range [{self.low:g}, {self.high:g}] ({self.why})"

    def contains(self, value):
        """True where ``value`` (a number or an array) lies in [low, high]; NaN never does."""
        return (value >= self.low) & (value <= self.high)


N_EV_RANGE = PlausibleRange(1, 100_000, "EVs of one feeder's aggregators; states grow as n_ev x n_slots")
N_EVA_RANGE = PlausibleRange(1, 1_000, "aggregators, each a set of graph processes")
N_SLOTS_RANGE = PlausibleRange(1, 1_440, "one day at 1-minute slots; the paper has 20 hourly slots")
SLOT_HOURS_RANGE = PlausibleRange(1 / 60, 24.0, "one minute to one day")
SEED_RANGE = PlausibleRange(0, 2**32 - 1, "a 32-bit seed")
EV_CAPACITY_KWH_RANGE = PlausibleRange(1.0, 1_000.0, "scooter packs to electric buses and trucks; cars 24-100 kWh")
EV_POWER_KW_RANGE = PlausibleRange(0.0, 1_000.0, "AC 3.7-22 kW, DC 50-350 kW, megawatt charging of trucks")
EFFICIENCY_RANGE = PlausibleRange(0.5, 1.0, "one-way charger and battery efficiency, typically 0.85-0.98")
TRANSFORMER_KVA_RANGE = PlausibleRange(1.0, 1e6, "a pole transformer to a 1 GVA substation")
FEEDER_POWER_KW_RANGE = PlausibleRange(0.0, 1e6, "a household to a 1 GW substation")
TIE_LINE_KW_RANGE = PlausibleRange(-1e6, 1e6, "reverse or forward flow of at most 1 GW")
# Day-ahead prices span -500 to +4000 EUR/MWh (EPEX harmonised limits), i.e. -0.5 to +4 per kWh in
# EUR and -4 to +32 in CNY: [-10, 100] per kWh holds them in any currency whose unit is worth
# about 0.1 to 2 EUR (EUR, USD, GBP, CHF, CNY, ...); rescale prices of other currencies.
TARIFF_PER_KWH_RANGE = PlausibleRange(-10.0, 100.0, "currency units per kWh, negative day-ahead prices allowed")
COST_RATE_RANGE = PlausibleRange(0.0, 100.0, "currency units per kW^2 or per kW")
BATTERY_COST_PER_KWH_RANGE = PlausibleRange(0.0, 10_000.0, "pack price, about 100-1000 per kWh")
ONE_OFF_COST_RANGE = PlausibleRange(0.0, 1e6, "currency units per EV")
REWARD_SCALE_RANGE = PlausibleRange(1e-6, 1e9, "currency units per reward unit")


@dataclass(frozen=True)
class ClippedNormal:
    """N(mean, std^2) clipped to [low, high] (the paper's "bounded between")."""

    mean: float
    std: float
    low: float
    high: float


@dataclass(frozen=True)
class UniformRange:
    low: float
    high: float


@dataclass(frozen=True)
class FleetConfig:
    n_ev: int
    eva_sizes: tuple[int, ...]
    capacity_kwh: float
    p_charge_max_kw: float
    p_discharge_max_kw: float
    soc_min: float
    soc_max: float
    arrival_hour: ClippedNormal  # clock hour on day 1
    departure_hour: ClippedNormal  # clock hour on the next morning
    soc_arrival: ClippedNormal
    soc_departure_target: UniformRange
    sessions_csv: Path | None = None

    @property
    def n_eva(self) -> int:
        return len(self.eva_sizes)


@dataclass(frozen=True)
class RewardConfig:
    scale: float  # $ per reward unit


@dataclass(frozen=True)
class V2GConfig:
    path: Path | None
    seed: int
    time: TimeAxis
    fleet: FleetConfig
    eta_charge: float
    eta_discharge: float
    grid: GridParams
    costs: CostParams
    reward: RewardConfig
    profile_spec: Any  # profiles.ProfileSpec built from the `profiles:` mapping (incl. the TOU tariff)
    battery_params: Any  # battery.BatteryParams built from the `battery:` mapping
    profiles: dict = field(default_factory=dict)  # the raw `profiles:` mapping
    profiles_csv: Path | None = None
    battery: dict = field(default_factory=dict)  # the raw `battery:` mapping
    pos: dict = field(default_factory=dict)  # the raw `pos:` mapping (pos.params.PosParams.from_dict)

    @property
    def n_eva(self) -> int:
        return self.fleet.n_eva


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a mapping key given twice (PyYAML keeps the last one silently)."""


def _construct_unique_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False):
    first_line: dict = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        line = key_node.start_mark.line + 1
        try:
            if key in first_line:
                raise ConfigError(f"line {line}: key {key!r} given twice (first on line {first_line[key]}); "
                                  "each key may appear once")
            first_line[key] = line
        except TypeError:  # an unhashable key: SafeLoader's own error names it
            break
    return loader.construct_mapping(node, deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique_mapping)


def read_text_file(path: str | Path, what: str, error: type[ValueError] | None = None) -> str:
    """The UTF-8 text of a config or data file; ``error`` (default ConfigError) with one line
    naming the file for an unreadable file or one that is not text (a binary file)."""
    error = error or ConfigError
    try:
        raw = Path(path).read_bytes()
    except OSError as failure:
        raise error(f"{path}: cannot read the {what}: {failure.strerror or failure}") from None
    nul_at = raw.find(b"\x00")
    if nul_at >= 0:
        raise error(f"{path}: not a text file (NUL byte at offset {nul_at}); the {what} must be UTF-8 text")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as failure:
        raise error(f"{path}: not a text file (byte 0x{raw[failure.start]:02x} at offset {failure.start} is not "
                    f"UTF-8); the {what} must be UTF-8 text") from None


def load_yaml_file(path: str | Path, error: type[ValueError] | None = None) -> Any:
    """The parsed YAML of a config file; ``error`` (default ConfigError) with one line naming the
    file (and the line and key where it applies) for an unreadable or binary file, invalid YAML or a
    mapping key given twice. The scenario and training configs both load through it."""
    error = error or ConfigError
    text = read_text_file(path, "config file", error)
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except ConfigError as failure:
        raise error(f"{path}: {failure}") from None
    except yaml.YAMLError as failure:
        mark = getattr(failure, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(failure, "problem", None) or str(failure).splitlines()[0]
        raise error(f"{path}: not valid YAML: {where}{problem}") from None


def default_config_path(name: str = DEFAULT_CONFIG_NAME) -> Path:
    """config/<name> (default scenario_default.yaml) from the source tree, else from the installed package share dir."""
    repo_path = Path(__file__).resolve().parents[2] / "config" / name
    if repo_path.is_file():
        return repo_path
    try:
        from ament_index_python.packages import get_package_share_directory

        share_path = Path(get_package_share_directory("v2g_ros")) / "config" / name
        if share_path.is_file():
            return share_path
    except (ImportError, LookupError):
        pass
    raise ConfigError(f"default config {name} not found in {repo_path.parent} nor in the v2g_ros share dir")


class _Reader:
    """Walks one YAML mapping, checking keys and values, and remembers the dotted key for messages."""

    def __init__(self, source: str, mapping: Any, key: str = ""):
        self.source = source
        self.key = key
        if not isinstance(mapping, dict):
            self.fail(key or "<top level>", mapping, "must be a mapping")
        self.mapping = mapping
        self.used: set[str] = set()

    def fail(self, key: str, value: Any, rule: str):
        raise ConfigError(f"{self.source}: {key} = {value!r}: {rule}")

    def full(self, name: str) -> str:
        return f"{self.key}.{name}" if self.key else name

    def raw(self, name: str, default: Any = ...):
        self.used.add(name)
        if name not in self.mapping:
            if default is ...:
                self.fail(self.full(name), None, "is required")
            return default
        return self.mapping[name]

    def number(self, name: str, default: Any = ..., *, low=None, high=None, low_open=False, positive=False,
               plausible: PlausibleRange | None = None) -> float:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(self.full(name), value, "must be a number")
        value = float(value)
        if not math.isfinite(value):
            self.fail(self.full(name), value, "must be finite (no NaN or inf)")
        if positive and value <= 0:
            self.fail(self.full(name), value, "must be > 0")
        if low is not None and (value <= low if low_open else value < low):
            self.fail(self.full(name), value, f"must be {'>' if low_open else '>='} {low}")
        if high is not None and value > high:
            self.fail(self.full(name), value, f"must be <= {high}")
        if plausible is not None and not plausible.contains(value):
            self.fail(self.full(name), value, plausible.rule())
        return value

    def integer(self, name: str, default: Any = ..., *, low=None, plausible: PlausibleRange | None = None) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(self.full(name), value, "must be an integer")
        if low is not None and value < low:
            self.fail(self.full(name), value, f"must be >= {low}")
        if plausible is not None and not plausible.contains(value):
            self.fail(self.full(name), value, plausible.rule())
        return int(value)

    def text(self, name: str, default: Any = ...) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            self.fail(self.full(name), value, "must be a string")
        return value

    def optional_path(self, name: str, base_dir: Path | None) -> Path | None:
        value = self.raw(name, None)
        if value is None:
            return None
        if not isinstance(value, str) or not value:
            self.fail(self.full(name), value, "must be a file path or null")
        path = Path(value).expanduser()
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        if not path.is_file():
            self.fail(self.full(name), value, f"file {path} does not exist")
        return path

    def section(self, name: str, default: Any = ...) -> "_Reader":
        return _Reader(self.source, self.raw(name, default), self.full(name))

    def mapping_value(self, name: str) -> dict:
        value = self.raw(name, {})
        if value is None:
            return {}
        if not isinstance(value, dict):
            self.fail(self.full(name), value, "must be a mapping")
        return dict(value)

    def finish(self):
        unknown = sorted(set(self.mapping) - self.used)
        if unknown:
            self.fail(self.full(unknown[0]), self.mapping[unknown[0]], f"unknown key (known: {', '.join(sorted(self.used))})")


def _clipped_normal(reader: _Reader, name: str, *, low: float, high: float) -> ClippedNormal:
    sec = reader.section(name)
    dist = ClippedNormal(
        mean=sec.number("mean", low=low, high=high),
        std=sec.number("std", low=0.0, high=high - low),
        low=sec.number("low", low=low, high=high),
        high=sec.number("high", low=low, high=high),
    )
    sec.finish()
    if dist.low > dist.high:
        sec.fail(sec.full("low"), dist.low, f"must be <= {sec.full('high')} = {dist.high}")
    return dist


def _fleet(reader: _Reader, base_dir: Path | None, time: TimeAxis) -> FleetConfig:
    n_ev = reader.integer("n_ev", low=1, plausible=N_EV_RANGE)
    sizes = reader.raw("eva_sizes")
    if not isinstance(sizes, list) or not sizes or any(isinstance(s, bool) or not isinstance(s, int) or s < 1 for s in sizes):
        reader.fail(reader.full("eva_sizes"), sizes, "must be a non-empty list of positive integers (EVs per EVA)")
    if not N_EVA_RANGE.contains(len(sizes)):
        reader.fail(reader.full("eva_sizes"), f"{len(sizes)} EVAs", N_EVA_RANGE.rule())
    if sum(sizes) != n_ev:
        reader.fail(reader.full("eva_sizes"), sizes, f"must sum to fleet.n_ev = {n_ev} (every EV assigned to an existing EVA)")
    soc_min = reader.number("soc_min", low=0.0, high=1.0)
    soc_max = reader.number("soc_max", low=0.0, high=1.0)
    if soc_min >= soc_max:
        reader.fail(reader.full("soc_min"), soc_min, f"SOC bounds inverted: must be < fleet.soc_max = {soc_max}")
    arrival = _clipped_normal(reader, "arrival_hour", low=0.0, high=24.0)
    departure = _clipped_normal(reader, "departure_hour", low=0.0, high=24.0)
    soc_arrival = _clipped_normal(reader, "soc_arrival", low=0.0, high=1.0)
    if soc_arrival.high > soc_max:
        reader.fail(reader.full("soc_arrival.high"), soc_arrival.high,
                    f"must be <= fleet.soc_max = {soc_max} (an EV above the SOC window cannot be scheduled inside it)")
    target_sec = reader.section("soc_departure_target")
    target = UniformRange(target_sec.number("low", low=0.0, high=1.0), target_sec.number("high", low=0.0, high=1.0))
    target_sec.finish()
    if target.low > target.high:
        target_sec.fail(target_sec.full("low"), target.low, f"must be <= {target_sec.full('high')} = {target.high}")
    if target.high > soc_max:
        target_sec.fail(target_sec.full("high"), target.high, f"departure target above fleet.soc_max = {soc_max} is unreachable")
    horizon_end_h = time.start_hour + time.n_slots * time.slot_hours
    # Departure clock hours are on the next morning: as hours since the day's start they must come
    # after every possible arrival and inside the horizon.
    if departure.low + 24.0 <= arrival.high:
        reader.fail(reader.full("departure_hour.low"), departure.low, f"departure before arrival: next-morning {departure.low}:00 is not after the latest arrival {arrival.high}")
    if departure.high + 24.0 > horizon_end_h:
        reader.fail(reader.full("departure_hour.high"), departure.high, f"must be <= the horizon end {horizon_end_h - 24.0} (next morning clock hour)")
    if arrival.low < time.start_hour:
        reader.fail(reader.full("arrival_hour.low"), arrival.low, f"must be >= time.start_hour = {time.start_hour}")
    fleet = FleetConfig(
        n_ev=n_ev,
        eva_sizes=tuple(int(s) for s in sizes),
        capacity_kwh=reader.number("capacity_kwh", positive=True, plausible=EV_CAPACITY_KWH_RANGE),
        p_charge_max_kw=reader.number("p_charge_max_kw", low=0.0, plausible=EV_POWER_KW_RANGE),
        p_discharge_max_kw=reader.number("p_discharge_max_kw", low=0.0, plausible=EV_POWER_KW_RANGE),
        soc_min=soc_min,
        soc_max=soc_max,
        arrival_hour=arrival,
        departure_hour=departure,
        soc_arrival=soc_arrival,
        soc_departure_target=target,
        sessions_csv=reader.optional_path("sessions_csv", base_dir),
    )
    reader.finish()
    return fleet


def load_config(path: str | Path | None = None) -> V2GConfig:
    """Read and validate a scenario YAML (default: config/scenario_default.yaml)."""
    path = Path(path) if path is not None else default_config_path()
    source = str(path)
    data = load_yaml_file(path)
    base_dir = path.resolve().parent
    top = _Reader(source, data)

    time_sec = top.section("time")
    time = TimeAxis(
        start_hour=time_sec.integer("start_hour", low=0),
        n_slots=time_sec.integer("n_slots", low=1, plausible=N_SLOTS_RANGE),
        slot_hours=time_sec.number("slot_hours", positive=True, plausible=SLOT_HOURS_RANGE),
    )
    time_sec.finish()
    if time.start_hour > 23:
        time_sec.fail("time.start_hour", time.start_hour, "must be a clock hour in 0..23")

    fleet = _fleet(top.section("fleet"), base_dir, time)

    eff = top.section("efficiency")
    eta_charge = eff.number("eta_charge", plausible=EFFICIENCY_RANGE)
    eta_discharge = eff.number("eta_discharge", plausible=EFFICIENCY_RANGE)
    eff.finish()

    grid_sec = top.section("grid")
    grid = GridParams(
        transformer_kva=grid_sec.number("transformer_kva", positive=True, plausible=TRANSFORMER_KVA_RANGE),
        power_factor=grid_sec.number("power_factor", low=0.0, high=1.0, low_open=True),
        tie_line_min_kw=grid_sec.number("tie_line_min_kw", plausible=TIE_LINE_KW_RANGE),
    )
    grid_sec.finish()
    if grid.tie_line_min_kw >= grid.transformer_limit_kw:
        grid_sec.fail("grid.tie_line_min_kw", grid.tie_line_min_kw, f"must be < transformer_kva * power_factor = {grid.transformer_limit_kw}")

    cost_sec = top.section("costs")
    costs = CostParams(
        alpha_per_kw2=cost_sec.number("alpha_per_kw2", low=0.0, plausible=COST_RATE_RANGE),
        psi_per_kw=cost_sec.number("psi_per_kw", low=0.0, plausible=COST_RATE_RANGE),
        battery_cost_per_kwh=cost_sec.number("battery_cost_per_kwh", low=0.0, plausible=BATTERY_COST_PER_KWH_RANGE),
        replacement_labour=cost_sec.number("replacement_labour", low=0.0, plausible=ONE_OFF_COST_RANGE),
        soh_end_of_life=cost_sec.number("soh_end_of_life", low=0.0, high=1.0),
        enrollment_incentive=cost_sec.number("enrollment_incentive", low=0.0, plausible=ONE_OFF_COST_RANGE),
    )
    cost_sec.finish()
    if costs.soh_end_of_life >= 1.0:
        cost_sec.fail("costs.soh_end_of_life", costs.soh_end_of_life, "must be < 1 (it divides c_l in eq. 4)")

    reward_sec = top.section("reward")
    reward = RewardConfig(scale=reward_sec.number("scale", positive=True, plausible=REWARD_SCALE_RANGE))
    reward_sec.finish()

    profiles_raw = top.mapping_value("profiles")
    battery_raw = top.mapping_value("battery")
    from v2g_ros.core import battery as battery_model
    from v2g_ros.core import profiles as profile_sources

    try:
        profile_spec = profile_sources.ProfileSpec.from_dict(profiles_raw, source=f"{source}: profiles")
    except ValueError as error:
        raise ConfigError(str(error)) from error
    try:
        battery_params = battery_model.BatteryParams.from_dict(battery_raw, source=f"{source}: battery")
    except ValueError as error:
        raise ConfigError(str(error)) from error
    pos_raw = top.mapping_value("pos")
    from v2g_ros.core.pos.params import PosParams

    try:
        PosParams.from_dict(pos_raw)
    except ValueError as error:
        raise ConfigError(f"{source}: {error}") from error

    config = V2GConfig(
        path=path,
        seed=top.integer("seed", 0, low=0, plausible=SEED_RANGE),
        time=time,
        fleet=fleet,
        eta_charge=eta_charge,
        eta_discharge=eta_discharge,
        grid=grid,
        costs=costs,
        reward=reward,
        profile_spec=profile_spec,
        battery_params=battery_params,
        profiles=profiles_raw,
        profiles_csv=top.optional_path("profiles_csv", base_dir),
        battery=battery_raw,
        pos=pos_raw,
    )
    top.finish()
    return config
