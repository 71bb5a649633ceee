"""Bad values in a day-distribution YAML are refused with one line naming the file, the key, the
value and the rule; a distribution that does not fit the scenario config is refused when sampling."""

import copy

import pytest
import yaml

from v2g_ros.core.config import ConfigError, default_config_path, load_config
from v2g_ros.core.day_distribution import load_day_distribution, sample_days


@pytest.fixture(scope="module")
def default_data():
    return yaml.safe_load(default_config_path("days_default.yaml").read_text())


def _write(tmp_path, data):
    path = tmp_path / "days.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _set(data, dotted, value):
    node = data
    keys = dotted.split(".")
    for key in keys[:-1]:
        node = node[int(key)] if isinstance(node, list) else node[key]
    if value is _DELETE:
        del node[keys[-1]]
    else:
        node[int(keys[-1]) if isinstance(node, list) else keys[-1]] = value


_DELETE = object()


@pytest.mark.parametrize("key, value, message", [
    ("base_load.peak_fraction.low", 1.5, r"base_load\.peak_fraction\.low = 1\.5: must be <= 1\.0"),
    ("base_load.peak_fraction.low", 0.99,
     r"base_load\.peak_fraction\.low = 0\.99: must be <= base_load\.peak_fraction\.high = 0\.95"),
    ("base_load.profile_types", ["h0", "x9"], r"base_load\.profile_types = 'x9': unknown name"),
    ("base_load.heldout_types", ["g0", "g1", "g2", "g3", "g4", "g5", "g6", "l0", "l1", "l2"],
     r"base_load\.heldout_types = .*holds out every non-household type"),
    ("base_load.single_type_share", 1.2, r"base_load\.single_type_share = 1\.2: must be <= 1\.0"),
    ("heldout_months", [3, 13], r"heldout_months = \[3, 13\]: must be a list of distinct months 1-12"),
    ("year", "2010", r"year = '2010': must be an integer"),
    ("renewables.pv_kwp.low", -5.0, r"renewables\.pv_kwp\.low = -5\.0: must be >= 0\.0"),
    ("renewables.pv_kwp.colour", "red", r"renewables\.pv_kwp\.colour = 'red': unknown key"),
    ("tariff.currency_scale.low", 0.0, r"tariff\.currency_scale\.low = 0\.0: must be > 0"),
    ("tariff.day_ahead.spread.heldout", [1.5, 1.9],
     r"tariff\.day_ahead\.spread\.heldout = \[1\.5, 1\.9\]: must satisfy low = 0\.2 <= a < b <= high = 1\.6"),
    ("tariff.day_ahead.width.low", 0.0, r"tariff\.day_ahead\.width\.low = 0\.0: must be > 0"),
    ("tariff.tou_families.day_night", [[0.0, 7.0, 0.35], [6.0, 24.0, 0.85]],
     r"tariff\.tou_families\.day_night: key 'tariff_periods' covers clock hour 6 2 times"),
    ("tariff.tou_families.day_night", [[0.0, 7.0]],
     r"tariff\.tou_families\.day_night = \[\[0\.0, 7\.0\]\]: must be a list of \[start_hour, end_hour, price\]"),
    ("tariff.heldout_tou_families", ["beijing", "day_night", "morning_evening_peaks", "evening_peak"],
     r"tariff\.heldout_tou_families = .*holds out every option"),
    ("fleet.mixes.compact.0.chargers_kw", [[3.7, 0.5], [7.4, 0.4]],
     r"fleet\.mixes\.compact\[0\]\.chargers_kw = .*probabilities must sum to 1"),
    ("fleet.mixes.compact.0.capacity_kwh", [40.0, 24.0],
     r"fleet\.mixes\.compact\[0\]\.capacity_kwh = \[40\.0, 24\.0\]: must be \[low, high\] with 0 < low <= high"),
    ("fleet.mixes.compact.0.weight", 0.7, r"fleet\.mixes\.compact = \[0\.7, 0\.3, 0\.1\]: class weights must sum to 1"),
    ("fleet.heldout_mixes", ["hybrid"], r"fleet\.heldout_mixes = 'hybrid': unknown name"),
    ("fleet.size_factor.log_uniform", "yes", r"fleet\.size_factor\.log_uniform = 'yes': must be true or false"),
    ("fleet.soc_arrival_mean", _DELETE, r"fleet\.soc_arrival_mean = None: is required"),
    ("fleet.headroom_margin", 1.5, r"fleet\.headroom_margin = 1\.5: must be <= 1\.0"),
    ("fleet.max_redraws", 2.5, r"fleet\.max_redraws = 2\.5: must be an integer"),
])
def test_bad_value_is_refused_with_file_key_value_and_rule(tmp_path, default_data, key, value, message):
    data = copy.deepcopy(default_data)
    _set(data, key, value)
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError, match=message) as caught:
        load_day_distribution(path)
    text = str(caught.value)
    assert text.startswith(str(path)) and "\n" not in text


def test_default_distribution_loads_and_names_its_file():
    distribution = load_day_distribution()
    assert distribution.path == default_config_path("days_default.yaml")
    assert distribution.year == 2010 and distribution.heldout_months == (3, 7, 11)


def test_unreadable_and_invalid_yaml_are_refused_in_one_line(tmp_path):
    with pytest.raises(ConfigError, match="cannot read the day distribution"):
        load_day_distribution(tmp_path / "missing.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("year: [2010\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_day_distribution(broken)


def test_session_statistics_outside_the_scenarios_clip_bounds_are_refused_when_sampling(tmp_path, default_data):
    data = copy.deepcopy(default_data)
    data["fleet"]["arrival_hour_mean"] = {"low": 16.5, "high": 22.0}
    distribution = load_day_distribution(_write(tmp_path, data))
    with pytest.raises(ConfigError, match=r"fleet\.arrival_hour_mean = \[16\.5, 22\.0\]: must lie inside the scenario's "
                                          r"fleet\.arrival_hour clip bounds \[15\.0, 21\.0\]"):
        sample_days(load_config(), distribution, 0, 1)


def test_a_population_that_never_fits_the_feeder_is_refused_naming_the_ranges(tmp_path, default_data):
    data = copy.deepcopy(default_data)
    data["fleet"]["headroom_margin"] = 0.99  # 32 kW of headroom: no fleet's needs fit
    data["fleet"]["max_redraws"] = 2
    distribution = load_day_distribution(_write(tmp_path, data))
    with pytest.raises(ConfigError, match=r"no day of 3 drawn for a population of \d+ EVs .* fits the transformer with "
                                          r"fleet\.headroom_margin = 0\.99: lower fleet\.size_factor or "
                                          r"base_load\.peak_fraction"):
        sample_days(load_config(), distribution, 0, 1)


def test_bad_split_and_day_count_are_refused():
    config, distribution = load_config(), load_day_distribution()
    with pytest.raises(ValueError, match="split = 'test': must be one of train, heldout"):
        sample_days(config, distribution, 0, 1, "test")
    with pytest.raises(ValueError, match="n_days = 0: must be an integer >= 1"):
        sample_days(config, distribution, 0, 0)
