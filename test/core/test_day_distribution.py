"""The distribution of days: ranges, worked values against the libraries, population sharing,
determinism, the held-out split and the paper's day as a point of the training part."""

import math
import warnings
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from v2g_ros.core import profiles as profile_sources
from v2g_ros.core.config import load_config
from v2g_ros.core.day_distribution import (
    SPLITS,
    Range,
    day_fits_feeder,
    load_day_distribution,
    paper_day,
    sample_day,
    sample_days,
    split_options,
)
from v2g_ros.core.env import V2GVecEnv
from v2g_ros.core.scenario import Fleet, Profiles, Scenario, TimeAxis, sample_scenario

POPULATION_FIELDS = ("ev_id", "eva_index", "capacity_kwh", "p_charge_max_kw", "p_discharge_max_kw", "soc_min", "soc_max")
SESSION_FIELDS = ("arrival_slot", "departure_slot", "soc_arrival", "soc_departure_target")


@pytest.fixture(scope="module")
def config():
    return load_config()


@pytest.fixture(scope="module")
def distribution():
    return load_day_distribution()


@pytest.fixture(scope="module")
def many_days(config, distribution):
    """40 calls of 5 days per split: 200 days each."""
    return {split: [day for seed in range(40) for day in sample_days(config, distribution, seed, 5, split)] for split in SPLITS}


def _only(distribution, **tariff):
    return replace(distribution, tariff=replace(distribution.tariff, **tariff))


def test_base_load_peak_is_the_drawn_fraction_of_the_transformer_limit(many_days, config):
    limit_kw = config.grid.transformer_limit_kw
    assert limit_kw == 3200.0
    fractions = []
    for day in many_days["train"]:
        drawn = day.profiles.source["base_load"]["peak_fraction"]
        assert abs(day.profiles.base_load_kw.max() - drawn * limit_kw) < 1e-9
        fractions.append(drawn)
    assert 0.40 <= min(fractions) < 0.45 and 0.90 < max(fractions) <= 0.95


def _renewables_kw(config, source, date, time):
    """PV + wind of build_profiles for `date` and `time` at the day's drawn (and capped) sizes."""
    scale = source["renewable_scale"]
    spec = replace(config.profile_spec, date=str(date.date()), pv_kwp=source["pv"]["kwp"] * scale,
                   wind_n_turbines=source["wind"]["n_turbines"] * scale)
    built = profile_sources.build_profiles(time, spec)
    return built.pv_kw, built.wind_kw


def test_base_load_and_history_are_demandlibs_bdew_profile_at_the_days_clock_hours(config, distribution):
    from demandlib import bdew

    spec = config.profile_spec
    with warnings.catch_warnings():
        table = bdew.ElecSlp(2010, holidays=[pd.Timestamp(d).date() for d in spec.holidays]).get_profiles()
    checked = 0
    for seed in range(6):
        day = sample_day(config, distribution, seed)
        source = day.profiles.source
        date = pd.Timestamp(source["date"])
        # Slot k covers wall-clock hour 15 + k; the 24 history slots start at 15:00 the day before.
        start = date - pd.Timedelta(days=1) + pd.Timedelta(hours=15)
        if start.year != 2010 or (date + pd.Timedelta(days=1)).year != 2010:
            continue
        steps = pd.date_range(start, periods=44 * 4, freq="15min")
        unit = sum(share * table[name].reindex(steps).to_numpy() for name, share in
                   zip(source["base_load"]["profile_types"], source["base_load"]["energy_shares"]))
        base_kw = unit.reshape(44, 4).mean(axis=1) * source["base_load"]["kw_per_unit_profile"]
        np.testing.assert_allclose(day.profiles.base_load_kw, base_kw[24:], rtol=1e-12)
        # history = base - PV - wind of 15:00 the day before (build_profiles' slots 0-8 of that date)
        # to 14:00 (slots 0-14 of a day starting at 00:00)
        pv_before, wind_before = _renewables_kw(config, source, date - pd.Timedelta(days=1), config.time)
        pv_morning, wind_morning = _renewables_kw(config, source, date, TimeAxis(start_hour=0, n_slots=15, slot_hours=1.0))
        renewables_kw = np.concatenate([pv_before[:9] + wind_before[:9], pv_morning + wind_morning])
        np.testing.assert_allclose(day.profiles.history_grid_load_kw, base_kw[:24] - renewables_kw, rtol=1e-9, atol=1e-9)
        checked += 1
    assert checked >= 4


def test_pv_and_wind_equal_build_profiles_for_the_days_date_and_sizes(config, distribution):
    for seed in (1, 2, 3):
        day = sample_day(config, distribution, seed)
        source = day.profiles.source
        pv_kw, wind_kw = _renewables_kw(config, source, pd.Timestamp(source["date"]), config.time)
        np.testing.assert_allclose(day.profiles.pv_kw, pv_kw, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(day.profiles.wind_kw, wind_kw, rtol=1e-9, atol=1e-9)
        assert source["pv"]["kwp"] <= 3000.0 and source["wind"]["n_turbines"] <= 3.0


def test_renewables_never_push_the_net_load_below_the_tie_line_floor(many_days, config, distribution):
    floor_kw = config.grid.tie_line_min_kw + distribution.renewables.min_net_load_fraction * config.grid.transformer_limit_kw
    assert floor_kw == pytest.approx(64.0)
    scales = []
    for day in many_days["train"] + many_days["heldout"]:
        assert day.profiles.net_exogenous_kw().min() >= floor_kw - 1e-9
        scales.append(day.profiles.source["renewable_scale"])
    assert min(scales) < 1.0 and np.mean(np.array(scales) == 1.0) > 0.5  # capped on some days only


@pytest.mark.parametrize("family, prices", [
    ("beijing", {0: 0.6725, 3: 1.0853, 5: 1.0853, 6: 0.6725, 8: 0.2833, 15: 0.2833, 16: 0.6725}),
    ("day_night", {0: 0.85, 8: 0.85, 9: 0.35, 15: 0.35, 16: 0.85}),
    ("evening_peak", {0: 0.55, 1: 1.2, 5: 1.2, 6: 0.55, 9: 0.35, 15: 0.55}),
])
def test_tou_family_prices_at_clock_hours_times_the_currency_scale(config, distribution, family, prices):
    only = _only(distribution, day_ahead_share=0.0,
                 tou_families=tuple(f for f in distribution.tariff.tou_families if f[0] == family), heldout_tou_families=())
    for seed in range(3):
        day = sample_day(config, only, seed)
        tariff = day.profiles.source["tariff"]
        assert tariff["kind"] == "tou" and tariff["family"] == family
        for slot, price in prices.items():  # slot k starts at clock hour (15 + k) % 24
            assert day.profiles.tariff_per_kwh[slot] == pytest.approx(price * tariff["currency_scale"], rel=1e-12)


def test_currency_scale_is_log_uniform_within_its_documented_range(many_days):
    scales = np.array([day.profiles.source["tariff"]["currency_scale"] for day in many_days["train"]])
    assert scales.min() >= 0.2 and scales.max() <= 5.0
    assert abs(np.median(np.log(scales))) < 0.4  # log-uniform on [0.2, 5]: median 1


def test_day_ahead_curve_is_the_documented_merit_order_map_of_the_residual_load(config, distribution):
    shape = replace(distribution.tariff.day_ahead, spread=Range(1.5, 1.5), midpoint=Range(0.45, 0.45),
                    width=Range(0.2, 0.2), noise=Range(0.0, 0.0))
    only = _only(distribution, day_ahead_share=1.0, day_ahead=shape)
    negative_days = 0
    for seed in range(8):
        day = sample_day(config, only, seed)
        tariff = day.profiles.source["tariff"]
        level = 0.6804 * tariff["currency_scale"]
        assert tariff["kind"] == "day_ahead" and tariff["level_per_kwh"] == pytest.approx(level, rel=1e-12)
        x = day.profiles.net_exogenous_kw() / 3200.0  # hourly slots: the slot mean is the hour's mean
        expected = level * (1 + 1.5 * np.tanh((x - 0.45) / 0.2))
        np.testing.assert_allclose(day.profiles.tariff_per_kwh, expected, rtol=1e-12, atol=1e-12)
        assert np.argmin(day.profiles.tariff_per_kwh) == np.argmin(x) and np.argmax(day.profiles.tariff_per_kwh) == np.argmax(x)
        negative_days += bool(np.any(day.profiles.tariff_per_kwh < 0))
    assert negative_days > 0  # spread 1.5 > 1: the low residual hours price below zero


def test_day_ahead_noise_has_its_drawn_relative_std(config, distribution):
    shape = replace(distribution.tariff.day_ahead, spread=Range(0.0, 0.0), noise=Range(0.1, 0.1))
    only = _only(distribution, day_ahead_share=1.0, day_ahead=shape)
    deviations = []
    for seed in range(30):
        day = sample_day(config, only, seed)
        level = day.profiles.source["tariff"]["level_per_kwh"]
        deviations.append(day.profiles.tariff_per_kwh / level - 1.0)  # spread 0: price = level * (1 + 0.1 N(0, 1))
    assert np.std(np.concatenate(deviations)) == pytest.approx(0.1, rel=0.1)


def test_days_of_one_call_share_one_population_and_differ_in_sessions_and_profiles(config, distribution):
    days = sample_days(config, distribution, 11, 5)
    first = days[0].fleet
    assert 0.5 * 509 <= first.n_ev <= 1.5 * 509
    for day in days[1:]:
        for name in POPULATION_FIELDS:
            np.testing.assert_array_equal(getattr(day.fleet, name), getattr(first, name))
        assert any(not np.array_equal(getattr(day.fleet, name), getattr(first, name)) for name in SESSION_FIELDS)
        assert not np.array_equal(day.profiles.base_load_kw, days[0].profiles.base_load_kw)
    sizes = days[0].profiles.source["fleet"]["eva_sizes"]
    assert sum(sizes) == first.n_ev and np.array_equal(np.bincount(first.eva_index), sizes)
    env = V2GVecEnv(config, scenarios=days)  # the env stacks them: equal N and EVA assignment
    assert env.reset().shape == (5, config.n_eva, env.obs_dim)


def test_population_draws_stay_inside_the_fleet_ranges(many_days, config):
    chargers = {3.7, 6.0, 7.4, 11.0, 22.0}
    sizes = set()
    for day in many_days["train"] + many_days["heldout"]:
        fleet = day.fleet
        sizes.add(fleet.n_ev)
        assert 254 <= fleet.n_ev <= 764
        assert np.all((fleet.capacity_kwh >= 24.0) & (fleet.capacity_kwh <= 100.0))
        assert set(np.unique(fleet.p_charge_max_kw)) <= chargers
        assert np.all((fleet.p_discharge_max_kw == 0) | (fleet.p_discharge_max_kw == fleet.p_charge_max_kw))
        assert np.all((fleet.soc_departure_target >= config.fleet.soc_min) & (fleet.soc_departure_target <= config.fleet.soc_max))
        assert np.all((fleet.soc_arrival >= 0.2) & (fleet.soc_arrival <= 0.8))
        assert np.all(fleet.arrival_slot < fleet.departure_slot) and np.all(fleet.departure_slot <= config.time.n_slots)
        source = day.profiles.source["fleet"]
        assert source["n_no_v2g"] == int(np.sum(fleet.p_discharge_max_kw == 0))
        assert 16.5 <= source["arrival_hour"]["mean"] <= 19.5 and 0.5 <= source["arrival_hour"]["std"] <= 2.0
    assert len(sizes) > 20


def test_each_split_is_deterministic_in_its_seed_and_streams_differ(config, distribution):
    for split in SPLITS:
        first, again = sample_days(config, distribution, 4, 3, split), sample_days(config, distribution, 4, 3, split)
        for a, b in zip(first, again):
            assert a.profiles.source == b.profiles.source
            for name in POPULATION_FIELDS + SESSION_FIELDS:
                np.testing.assert_array_equal(getattr(a.fleet, name), getattr(b.fleet, name))
            for name in ("base_load_kw", "pv_kw", "wind_kw", "tariff_per_kwh", "history_grid_load_kw"):
                np.testing.assert_array_equal(getattr(a.profiles, name), getattr(b.profiles, name))
    train, heldout, other = (sample_day(config, distribution, 4, "train"), sample_day(config, distribution, 4, "heldout"),
                             sample_day(config, distribution, 5, "train"))
    assert train.profiles.source["date"] != other.profiles.source["date"] or train.fleet.n_ev != other.fleet.n_ev
    assert train.profiles.source["fleet"]["session_seed"] != heldout.profiles.source["fleet"]["session_seed"]


def test_sample_day_is_the_first_of_sample_days(config, distribution):
    one, first = sample_day(config, distribution, 9, "heldout"), sample_days(config, distribution, 9, 1, "heldout")[0]
    assert one.profiles.source == first.profiles.source
    np.testing.assert_array_equal(one.profiles.tariff_per_kwh, first.profiles.tariff_per_kwh)


def _heldout_parts(day, distribution):
    """Which held-out parts a day holds."""
    source = day.profiles.source
    tariff = source["tariff"]
    return {
        "month": pd.Timestamp(source["date"]).month in distribution.heldout_months,
        "profile_type": any(t in distribution.base_load.heldout_types for t in source["base_load"]["profile_types"]),
        "tariff": (tariff["family"] in distribution.tariff.heldout_tou_families if tariff["kind"] == "tou"
                   else distribution.tariff.day_ahead.spread.in_heldout_band(tariff["spread"])),
        "fleet_mix": source["fleet"]["mix"] in distribution.fleet.heldout_mixes,
    }


def test_train_never_draws_a_heldout_part_and_heldout_always_does(many_days, distribution):
    for day in many_days["train"]:
        assert not any(_heldout_parts(day, distribution).values()), day.profiles.source
    for day in many_days["heldout"]:
        assert all(_heldout_parts(day, distribution).values()), day.profiles.source
    train_sources = [day.profiles.source for day in many_days["train"]]
    months = {pd.Timestamp(s["date"]).month for s in train_sources}
    assert months == set(range(1, 13)) - {3, 7, 11}
    types = {t for s in train_sources for t in s["base_load"]["profile_types"]}
    assert types == set(profile_sources.BDEW_PROFILE_TYPES) - {"g4", "l1"}
    assert {s["tariff"].get("family") for s in train_sources} == {"beijing", "day_night", "evening_peak", None}
    assert {s["fleet"]["mix"] for s in train_sources} == {"paper", "compact", "long_range"}
    weekdays = {s["weekday"] for s in train_sources}
    assert {"Saturday", "Sunday"} <= weekdays and len(weekdays) == 7


def test_range_with_a_heldout_band_keeps_the_band_to_the_heldout_split():
    spread = Range(0.2, 1.6, heldout=(0.9, 1.1))
    rng = np.random.default_rng(0)
    train = np.array([spread.draw(rng, "train") for _ in range(4000)])
    heldout = np.array([spread.draw(rng, "heldout") for _ in range(1000)])
    assert np.all((train >= 0.2) & (train <= 1.6)) and not np.any((train >= 0.9) & (train < 1.1))
    assert np.all((heldout >= 0.9) & (heldout < 1.1))
    # uniform on the 1.2 long remainder: 0.7 / 1.2 of the draws below the band
    assert np.mean(train < 0.9) == pytest.approx(0.7 / 1.2, abs=0.03)
    scale = Range(0.2, 5.0, log_uniform=True)
    draws = np.array([scale.draw(rng, "train") for _ in range(4000)])
    assert draws.min() >= 0.2 and draws.max() <= 5.0 and np.mean(draws < 1.0) == pytest.approx(0.5, abs=0.03)
    assert split_options(("a", "b", "c"), ("b",), "train") == ("a", "c")
    assert split_options(("a", "b", "c"), ("b",), "heldout") == ("b",)
    assert split_options(("a", "b"), (), "heldout") == ("a", "b")


def test_uncontrolled_charging_overloads_the_transformer_on_some_days_only(config, distribution):
    from v2g_ros.core.baselines.uncontrolled import simulate_full_power_charging

    overloaded = []
    for seed in range(8):
        for day in sample_days(config, distribution, seed, 2):
            power, _ = simulate_full_power_charging(day, config.battery_params)
            overloaded.append((day.profiles.net_exogenous_kw() + power.sum(axis=0)).max() > 3200.0)
    assert any(overloaded) and not all(overloaded)


def _two_slot_day(config, base_kw, need_kwh, charger_kw):
    """Two hourly slots at a flat base load; EVs of 100 kWh plugged in both slots needing need_kwh (grid side)."""
    n = len(need_kwh)
    soc_arrival = np.full(n, 0.5)
    fleet = Fleet(ev_id=np.arange(n), eva_index=np.zeros(n, np.int64), arrival_slot=np.zeros(n, np.int64),
                  departure_slot=np.full(n, 2, np.int64), soc_arrival=soc_arrival,
                  soc_departure_target=soc_arrival + np.asarray(need_kwh) * config.eta_charge / 100.0,
                  capacity_kwh=np.full(n, 100.0), p_charge_max_kw=np.full(n, charger_kw),
                  p_discharge_max_kw=np.full(n, charger_kw),
                  soc_min=np.full(n, 0.2), soc_max=np.full(n, 0.9))
    profiles = Profiles(base_load_kw=np.full(2, base_kw), pv_kw=np.zeros(2), wind_kw=np.zeros(2), tariff_per_kwh=np.ones(2),
                        history_grid_load_kw=np.zeros(24))
    return Scenario(time=TimeAxis(start_hour=15, n_slots=2, slot_hours=1.0), fleet=fleet, profiles=profiles, grid=config.grid,
                    costs=config.costs, n_eva=1, eta_charge=config.eta_charge, eta_discharge=config.eta_discharge)


def test_day_fits_feeder_is_the_transport_problem_of_needs_rates_and_headroom(config):
    params = config.battery_params
    # 3190 kW base: 10 kW headroom per slot, 20 kWh over the day for two EVs of 10 kW chargers
    assert day_fits_feeder(_two_slot_day(config, 3190.0, [9.9, 9.9], 10.0), params, 0.0)
    assert not day_fits_feeder(_two_slot_day(config, 3190.0, [10.1, 10.1], 10.0), params, 0.0)
    # ample headroom (200 kW per slot) but one EV's 10 kW charger moves at most 20 kWh in two slots
    assert day_fits_feeder(_two_slot_day(config, 3000.0, [19.9], 10.0), params, 0.0)
    assert not day_fits_feeder(_two_slot_day(config, 3000.0, [20.1], 10.0), params, 0.0)
    # a 5 % margin keeps 160 kW of the 3200 kW free: 40 kW per slot left, 80 kWh over the day
    assert day_fits_feeder(_two_slot_day(config, 3000.0, [19.9] * 4, 10.0), params, 0.05)
    assert not day_fits_feeder(_two_slot_day(config, 3000.0, [19.9] * 5, 10.0), params, 0.05)


def test_sampled_days_fit_the_feeder_and_record_their_redraws(many_days, config, distribution):
    redraws = [day.profiles.source["redraws"] for day in many_days["train"] + many_days["heldout"]]
    assert min(redraws) == 0 and max(redraws) <= distribution.fleet.max_redraws
    for day in many_days["train"][:20]:
        assert day_fits_feeder(day, config.battery_params, distribution.fleet.headroom_margin)


def test_paper_day_is_the_scenario_default_day(config):
    paper, default = paper_day(config), sample_scenario(config, config.seed)
    assert paper.seed == config.seed
    np.testing.assert_array_equal(paper.fleet.arrival_slot, default.fleet.arrival_slot)
    np.testing.assert_array_equal(paper.profiles.base_load_kw, default.profiles.base_load_kw)
    np.testing.assert_array_equal(paper.profiles.tariff_per_kwh, default.profiles.tariff_per_kwh)


def test_paper_settings_lie_in_the_training_part_of_the_ranges(config, distribution):
    spec, fleet, limit_kw = config.profile_spec, config.fleet, config.grid.transformer_limit_kw
    paper = paper_day(config)

    def inside(value_range, value):
        return value_range.low <= value <= value_range.high and not value_range.in_heldout_band(value)

    base = distribution.base_load
    assert spec.household_profile in base.profile_types and spec.household_profile not in base.heldout_types
    assert inside(base.peak_fraction, paper.profiles.base_load_kw.max() / limit_kw)  # 2257 kW = 0.705
    assert pd.Timestamp(spec.date).year == distribution.year
    assert pd.Timestamp(spec.date).month not in distribution.heldout_months
    assert inside(distribution.renewables.pv_kwp, spec.pv_kwp)
    assert inside(distribution.renewables.wind_turbines, spec.wind_n_turbines)
    assert paper.profiles.net_exogenous_kw().min() >= distribution.renewables.min_net_load_fraction * limit_kw
    tariff = distribution.tariff
    assert tariff.tou_periods("beijing") == spec.tariff_periods == profile_sources.ProfileSpec().tariff_periods
    assert "beijing" not in tariff.heldout_tou_families and inside(tariff.currency_scale, 1.0)
    ranges = distribution.fleet
    assert inside(ranges.size_factor, 1.0)
    assert fleet.eva_sizes == (128, 127, 127, 127)
    (paper_class,) = ranges.mix("paper")
    assert paper_class.capacity_kwh == (fleet.capacity_kwh, fleet.capacity_kwh)
    assert paper_class.charger_kw == (fleet.p_charge_max_kw,)
    assert fleet.p_discharge_max_kw == fleet.p_charge_max_kw and inside(ranges.no_v2g_share, 0.0)
    assert "paper" not in ranges.heldout_mixes
    for value_range, value in ((ranges.arrival_hour_mean, fleet.arrival_hour.mean),
                               (ranges.arrival_hour_std, fleet.arrival_hour.std),
                               (ranges.departure_hour_mean, fleet.departure_hour.mean),
                               (ranges.departure_hour_std, fleet.departure_hour.std),
                               (ranges.soc_arrival_mean, fleet.soc_arrival.mean), (ranges.soc_arrival_std, fleet.soc_arrival.std),
                               (ranges.target_low, fleet.soc_departure_target.low),
                               (ranges.target_width, fleet.soc_departure_target.high - fleet.soc_departure_target.low)):
        assert inside(value_range, value)


def test_bdew_profiles_on_grid_cross_the_new_year_with_each_years_profile(config):
    grid = pd.date_range("2010-12-31 22:00", periods=16, freq="15min", tz=config.profile_spec.timezone)
    values = profile_sources.bdew_profiles_on_grid(grid, config.profile_spec.holidays, ("g0",))["g0"]
    with warnings.catch_warnings():
        from demandlib import bdew

        old = bdew.ElecSlp(2010, holidays=[pd.Timestamp(d).date() for d in config.profile_spec.holidays]).get_profiles()["g0"]
        new = bdew.ElecSlp(2011, holidays=[]).get_profiles()["g0"]
    np.testing.assert_array_equal(values[:8], old.reindex(grid[:8].tz_localize(None)).to_numpy())
    np.testing.assert_array_equal(values[8:], new.reindex(grid[8:].tz_localize(None)).to_numpy())
    assert not math.isnan(values.sum())


def test_year_profiles_are_unit_sized_and_cached(config):
    year = profile_sources.year_profiles(config.profile_spec, 2010)
    assert profile_sources.year_profiles(replace(config.profile_spec, pv_kwp=5.0, date="2010-07-01"), 2010) is year
    assert len(year.grid) == (365 + 6) * 96 and set(year.bdew) == set(profile_sources.BDEW_PROFILE_TYPES)
    assert year.pv_kw_per_kwp.max() < 1.0 and year.pv_kw_per_kwp.min() == 0.0
    assert year.wind_kw_per_turbine.max() <= 810.0  # the E-53/800 power curve's maximum
    assert year.step_index(pd.Timestamp("2010-01-01 00:00", tz=config.profile_spec.timezone)) == 3 * 96
