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

from v2g_ros.core.battery import BatteryParams
from v2g_ros.core.errors import ConfigError
from v2g_ros.core.inputs import (  # noqa: F401 (re-exported: the config's ranges and readers)
    PlausibleRange,
    N_EV_RANGE, N_EVA_RANGE, N_SLOTS_RANGE, SLOT_HOURS_RANGE, SEED_RANGE,
    EV_CAPACITY_KWH_RANGE, EV_POWER_KW_RANGE, EFFICIENCY_RANGE,
    TRANSFORMER_KVA_RANGE, FEEDER_POWER_KW_RANGE, TIE_LINE_KW_RANGE,
    TARIFF_PER_KWH_RANGE, COST_RATE_RANGE, BATTERY_COST_PER_KWH_RANGE, ONE_OFF_COST_RANGE, REWARD_SCALE_RANGE,
    load_yaml_file, read_text_file,
)
from v2g_ros.core.pos.params import PosParams
from v2g_ros.core.profiles import ProfileSpec
from v2g_ros.core.scenario import CostParams, GridParams
from v2g_ros.core.time_axis import TimeAxis

DEFAULT_CONFIG_NAME = "scenario_default.yaml"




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
    profile_spec: ProfileSpec  # built from the `profiles:` mapping (incl. the TOU tariff)
    battery_params: BatteryParams  # built from the `battery:` mapping
    pos_params: PosParams  # built from the `pos:` mapping
    profiles: dict = field(default_factory=dict)  # the raw `profiles:` mapping
    profiles_csv: Path | None = None
    battery: dict = field(default_factory=dict)  # the raw `battery:` mapping
    pos: dict = field(default_factory=dict)  # the raw `pos:` mapping (pos.params.PosParams.from_dict)

    @property
    def n_eva(self) -> int:
        return self.fleet.n_eva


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
        reader.fail(reader.full("departure_hour.low"), departure.low,
                    f"departure before arrival: next-morning {departure.low}:00 is not after the latest arrival {arrival.high}")
    if departure.high + 24.0 > horizon_end_h:
        reader.fail(reader.full("departure_hour.high"), departure.high,
                    f"must be <= the horizon end {horizon_end_h - 24.0} (next morning clock hour)")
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
        grid_sec.fail("grid.tie_line_min_kw", grid.tie_line_min_kw,
                      f"must be < transformer_kva * power_factor = {grid.transformer_limit_kw}")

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
    try:
        profile_spec = ProfileSpec.from_dict(profiles_raw, source=f"{source}: profiles")
    except ValueError as error:
        raise ConfigError(str(error)) from error
    try:
        battery_params = BatteryParams.from_dict(battery_raw, source=f"{source}: battery")
    except ValueError as error:
        raise ConfigError(str(error)) from error
    pos_raw = top.mapping_value("pos")
    try:
        pos_params = PosParams.from_dict(pos_raw)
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
        pos_params=pos_params,
        profiles=profiles_raw,
        profiles_csv=top.optional_path("profiles_csv", base_dir),
        battery=battery_raw,
        pos=pos_raw,
    )
    top.finish()
    return config
