"""load_config: the default reproduces the paper's test system; bad values fail with file, key, value, rule."""

from pathlib import Path

import pytest
import yaml

from v2g_ros.core.config import ConfigError, default_config_path, load_config


def test_default_config_is_the_papers_test_system():
    config = load_config()
    assert config.fleet.n_ev == 509 and config.n_eva == 4
    assert sum(config.fleet.eva_sizes) == 509
    assert (config.time.start_hour, config.time.n_slots, config.time.slot_hours) == (15, 20, 1.0)
    assert config.grid.transformer_limit_kw == pytest.approx(3200.0)
    assert (config.fleet.arrival_hour.mean, config.fleet.arrival_hour.low, config.fleet.arrival_hour.high) == (18, 15, 21)
    assert (config.fleet.departure_hour.mean, config.fleet.departure_hour.low, config.fleet.departure_hour.high) == (8, 6, 10)
    assert (config.fleet.soc_min, config.fleet.soc_max) == (0.2, 0.9)
    assert config.costs.alpha_per_kw2 == 0.01 and config.costs.battery_cost_per_kwh == 300
    assert config.costs.replacement_labour == 240 and config.costs.soh_end_of_life == 0.8
    assert config.fleet.capacity_kwh == 24 and config.fleet.p_charge_max_kw == 6


def test_profile_and_battery_sections_are_validated_on_load(tmp_path):
    config = load_config()
    assert config.profile_spec.tariff_periods[4] == (18.0, 21.0, 1.0853)
    for edit, key in [(lambda d: d["profiles"].update(pv_kwp=-5.0), "pv_kwp"),
                      (lambda d: d["battery"].update(no_such_constant=1.0), "no_such_constant")]:
        path = write_variant(tmp_path, edit)
        with pytest.raises(ConfigError, match=key) as error:
            load_config(path)
        assert str(path) in str(error.value)


def write_variant(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load(default_config_path().read_text())
    edit(data)
    path = tmp_path / "variant.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    "edit, key, rule",
    [
        (lambda d: d["fleet"].update(soc_min=0.95), "fleet.soc_min", "inverted"),
        (lambda d: d["fleet"].update(capacity_kwh=-24.0), "fleet.capacity_kwh", "> 0"),
        (lambda d: d["fleet"].update(capacity_kwh=float("nan")), "fleet.capacity_kwh", "finite"),
        (lambda d: d["fleet"].update(eva_sizes=[128, 127, 127]), "fleet.eva_sizes", "missing|sum"),
        (lambda d: d["fleet"].update(colour="red"), "fleet.colour", "unknown key"),
        (lambda d: d.update(extra=1), "extra", "unknown key"),
        (lambda d: d["fleet"]["departure_hour"].update(low=-4.0), "fleet.departure_hour.low", ">= 0"),
        (lambda d: d["fleet"]["arrival_hour"].update(high=31.0), "fleet.arrival_hour.high", "<= 24"),
        (lambda d: d["grid"].update(power_factor="high"), "grid.power_factor", "number"),
        (lambda d: d["fleet"].update(sessions_csv="nowhere.csv"), "fleet.sessions_csv", "does not exist"),
        (lambda d: d["pos"].update(bogus=1), "pos", "unknown key"),
    ],
)
def test_bad_values_name_file_key_value_and_rule(tmp_path, edit, key, rule):
    path = write_variant(tmp_path, edit)
    with pytest.raises(ConfigError, match=rule) as error:
        load_config(path)
    message = str(error.value)
    assert str(path) in message and key in message


def test_departure_before_arrival_is_rejected(tmp_path):
    def edit(d):
        d["fleet"]["arrival_hour"].update(high=24.0)
        d["fleet"]["departure_hour"].update(low=0.0, mean=0.5, high=0.9)

    with pytest.raises(ConfigError, match="departure before arrival"):
        load_config(write_variant(tmp_path, edit))


def test_missing_file_is_reported(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.yaml")


@pytest.mark.parametrize(
    "edit, key, rule",
    [
        (lambda d: d["fleet"].update(n_ev=10_000_000, eva_sizes=[10_000_000]), "fleet.n_ev",
         r"plausible range \[1, 100000\]"),
        (lambda d: d["time"].update(n_slots=1_000_000), "time.n_slots", r"plausible range \[1, 1440\]"),
        (lambda d: d["time"].update(slot_hours=0.001), "time.slot_hours", "plausible range"),
        (lambda d: d["fleet"].update(capacity_kwh=5000.0), "fleet.capacity_kwh", r"\[1, 1000\]"),
        (lambda d: d["fleet"].update(p_charge_max_kw=1e9), "fleet.p_charge_max_kw", r"\[0, 1000\]"),
        (lambda d: d["fleet"]["soc_arrival"].update(high=0.95), "fleet.soc_arrival.high", "soc_max = 0.9"),
        (lambda d: d["fleet"]["arrival_hour"].update(std=1e6), "fleet.arrival_hour.std", "<= 24"),
        (lambda d: d["efficiency"].update(eta_charge=0.1), "efficiency.eta_charge", "plausible range"),
        (lambda d: d["grid"].update(transformer_kva=1e300), "grid.transformer_kva", "plausible range"),
        (lambda d: d["costs"].update(battery_cost_per_kwh=1e12), "costs.battery_cost_per_kwh", "plausible range"),
        (lambda d: d.update(seed=2**40), "seed", "plausible range"),
        (lambda d: d["profiles"].update(pv_kwp=float("inf")), "pv_kwp", "finite"),
        (lambda d: d["profiles"].update(feeder_peak_kw=1e300), "feeder_peak_kw", "plausible range"),
        (lambda d: d["profiles"].update(tariff_periods=[[0.0, 24.0, -99.0]]), "tariff period", r"\[-10, 100\]"),
        (lambda d: d["pos"].update(max_rounds=float("inf")), "pos.max_rounds", "finite"),
        (lambda d: d["pos"].update(max_rounds=10_000), "pos.max_rounds", r"\[1, 100\]"),
        (lambda d: d["pos"].update(sum_tolerance_kw=float("nan")), "pos.sum_tolerance_kw", "finite"),
        (lambda d: d["pos"].update(rule_tolerance_kw=float("inf")), "pos.rule_tolerance_kw", "finite"),
        (lambda d: d["pos"].update(deviation_tolerance_kw=1e6), "pos.deviation_tolerance_kw", r"\[0, 100\] kW"),
        (lambda d: d["battery"].update(cell_r0_ohm=float("inf")), "cell_r0_ohm", "finite"),
    ],
)
def test_implausible_numbers_are_refused(tmp_path, edit, key, rule):
    path = write_variant(tmp_path, edit)
    with pytest.raises(ConfigError, match=rule) as error:
        load_config(path)
    message = str(error.value)
    assert str(path) in message and key in message and "\n" not in message


def test_a_day_of_another_distribution_is_accepted(tmp_path):
    """What the day distributions draw: 1.5x the fleet, 100 kWh packs, 22 kW chargers, tariffs of
    another currency scale with negative day-ahead prices."""
    def edit(d):
        d["fleet"].update(n_ev=800, eva_sizes=[200, 200, 200, 200], capacity_kwh=100.0, p_charge_max_kw=22.0,
                          p_discharge_max_kw=22.0)
        d["profiles"].update(tariff_periods=[[0.0, 12.0, -0.5], [12.0, 24.0, 32.0]])

    config = load_config(write_variant(tmp_path, edit))
    assert config.fleet.n_ev == 800 and config.profile_spec.tariff_periods[0][2] == -0.5


def test_duplicate_yaml_key_is_refused_with_its_line(tmp_path):
    text = default_config_path().read_text()
    path = tmp_path / "dup.yaml"
    path.write_text(text.replace("  n_ev: 509 ", "  n_ev: 509\n  n_ev: 5090 ", 1))
    line = next(i for i, text_line in enumerate(path.read_text().splitlines(), 1) if text_line.startswith("  n_ev: 5090"))
    with pytest.raises(ConfigError) as error:
        load_config(path)
    assert str(error.value) == f"{path}: line {line}: key 'n_ev' given twice (first on line {line - 1}); each key may appear once"


def test_binary_config_is_refused_in_one_line(tmp_path):
    path = tmp_path / "scenario.yaml"
    path.write_bytes(b"\x7fELF\x02\x01\x01\x00\x00\x00")
    with pytest.raises(ConfigError) as error:
        load_config(path)
    assert str(error.value) == f"{path}: not a text file (NUL byte at offset 7); the config file must be UTF-8 text"


def test_train_config_shares_the_yaml_rules(tmp_path):
    from v2g_ros.rl.config import TrainConfigError, load_train_config

    path = tmp_path / "train.yaml"
    path.write_text("episodes: 10\ngamma: 0.9\nepisodes: 20\n")
    with pytest.raises(TrainConfigError, match=r"train.yaml: line 3: key 'episodes' given twice \(first on line 1\)"):
        load_train_config(path)
    for text, key in [("max_kl: .inf\n", "max_kl"), ("gamma: .nan\n", "gamma"), ("episodes: 1000000000\n", "episodes"),
                      ("hidden_sizes: [64, 100000]\n", "hidden_sizes")]:
        path.write_text(text)
        with pytest.raises(TrainConfigError, match=f"key '{key}'"):
            load_train_config(path)
    path.write_bytes(b"\xff\xfe\x00e\x00p")
    with pytest.raises(TrainConfigError, match="not a text file"):
        load_train_config(path)


def sessions_config():
    return load_config()


@pytest.mark.parametrize("row, column, rule", [
    ("-1,0,18,8,0.5,0.8,24,6,6", "ev_id", r"\[0, 4294967295\] \(a uint32 in the graph\)"),
    ("4294967296,0,18,8,0.5,0.8,24,6,6", "ev_id", r"\[0, 4294967295\]"),
    ("1,0,18,8,0.95,0.8,24,6,6", "soc_arrival", r"\[0, fleet.soc_max = 0.9\]"),
    ("1,0,18,8,0.5,0.8,24000,6,6", "capacity_kwh", "plausible range"),
    ("1,0,18,8,0.5,0.8,24,6,1e300", "p_discharge_max_kw", "plausible range"),
])
def test_session_ids_socs_and_sizes_outside_their_ranges_are_refused(tmp_path, row, column, rule):
    from v2g_ros.core.scenario import load_sessions_csv

    path = tmp_path / "sessions.csv"
    path.write_text("ev_id,eva,arrival,departure,soc_arrival,soc_departure,capacity_kwh,p_charge_max_kw,"
                    f"p_discharge_max_kw\n0,0,18,8,0.5,0.8,24,6,6\n{row}\n")
    with pytest.raises(ConfigError, match=rule) as error:
        load_sessions_csv(path, sessions_config())
    assert f"{path}: row 3, column {column}" in str(error.value)


def test_binary_sessions_csv_is_refused_in_one_line(tmp_path):
    from v2g_ros.core.scenario import load_sessions_csv

    path = tmp_path / "sessions.csv"
    path.write_bytes(b"PK\x03\x04\x14\x00\x06\x00")  # a zip (an .xlsx saved as .csv)
    with pytest.raises(ConfigError) as error:
        load_sessions_csv(path, sessions_config())
    assert str(error.value) == f"{path}: not a text file (NUL byte at offset 5); the sessions CSV must be UTF-8 text"
