"""Reading config and data files, and the plausible range of every number in them.

Below core/config.py and every reader of a file (profiles, scenario sessions, PoS and battery
parameters, the training config), so each can refuse an implausible number or a file that is not
text with one line naming the file, the key or row, the value and the rule (docs/data_formats.md,
"Plausible ranges").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from v2g_ros.core.errors import ConfigError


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
