"""The agents' observations (core/observation.py): worked values, the fleet as one group, scale invariance."""

from __future__ import annotations

import numpy as np
import pytest

from v2g_ros.core import observation as obs_module
from v2g_ros.core.observation import (COMMON_FEATURES, FEATURES, FORECAST_SLOTS, DayContext, GroupState,
                                      fleet_observation, paper_observation, scale_free_observation)

K = 4


def day(limit_kw=1000.0, alpha=0.01, tariff=(0.1, 0.3, 0.5, 0.1), exogenous=(200.0, 400.0, 600.0, 800.0), fleet=20):
    return DayContext(exogenous_kw=np.array([exogenous]), tariff_per_kwh=np.array([tariff]), transformer_limit_kw=limit_kw,
                      alpha_per_kw2=alpha, start_hour=15.0, slot_hours=1.0, fleet_size=np.array([fleet]),
                      round_trip_efficiency=np.array([0.9]))


def group(scale=1.0, **overrides):
    values = dict(sop_low_kw=-100.0, sop_high_kw=300.0, feasible_low_kw=0.0, feasible_high_kw=100.0, energy_kwh=50.0,
                  plugged_capacity_kwh=100.0, energy_needed_kwh=30.0, energy_moved_kwh=-8.0, plugged_count=5.0,
                  enrolled_count=10.0)
    values.update(overrides)
    extensive = {"plugged_count", "enrolled_count"}
    return GroupState(**{k: np.array([[v * (1.0 if k in extensive else scale)]]) for k, v in values.items()})


def named(vector):
    return dict(zip(FEATURES, vector))


def test_scale_free_worked_values():
    window = np.full((1, 24), 500.0)
    o = named(scale_free_observation(day(), 1, window, group())[0, 0])
    assert o["slot_fraction"] == pytest.approx(0.25)
    assert o["hour_sin"] == pytest.approx(np.sin(2 * np.pi * 16 / 24)) and o["hour_cos"] == pytest.approx(-0.5)
    assert o["exogenous_now"] == pytest.approx(0.4)
    assert o["window_mean"] == pytest.approx(0.5) and o["window_std"] == pytest.approx(0.0)
    # forecast from slot 1 on, zero past the day's end
    assert [o[f"exogenous_forecast_{i}"] for i in range(4)] == pytest.approx([0.4, 0.6, 0.8, 0.0])
    # tariff within [0.1, 0.5]: (0.3 - 0.1) / 0.4 = 0.5, then 1.0, 0.0, then past the end 0
    assert o["tariff_now"] == pytest.approx(0.5)
    assert [o[f"tariff_forecast_{i}"] for i in range(3)] == pytest.approx([0.5, 1.0, 0.0])
    # alpha P_lim 1 h = 10 per kWh: spread 0.4 and mean 0.25, times PRICE_WEIGHT_SCALE 40
    assert o["tariff_spread_weight"] == pytest.approx(1.6) and o["tariff_level_weight"] == pytest.approx(1.0)
    assert (o["sop_low"], o["sop_high"], o["feasible_low"], o["feasible_high"]) == pytest.approx((-0.1, 0.3, 0.0, 0.1))
    assert (o["energy"], o["plugged_capacity"], o["energy_needed"], o["energy_moved"]) == pytest.approx((0.05, 0.1, 0.03, 0.008))
    assert (o["plugged_count"], o["enrolled_count"]) == pytest.approx((0.25, 0.5))
    assert (o["mean_soc"], o["need_over_capacity"], o["plugged_share"]) == pytest.approx((0.5, 0.3, 0.5))
    # eq. (7): a = 2 (P - P_min) / (P_max - P_min) - 1 over [-100, 300]: 0 kW -> -0.5, 100 kW -> 0
    assert (o["feasible_low_action"], o["feasible_high_action"]) == pytest.approx((-0.5, 0.0))
    assert o["slots_to_need"] == pytest.approx(0.1) and o["moved_over_capacity"] == pytest.approx(0.08)
    # valley fill of the 3 slots left (0.4, 0.6, 0.8 of P_lim): the need 0.03 scaled by the enrolled
    # share 0.5 to the fleet's 0.06 fills the lowest slot to 0.46; this EVA's share now 0.5 * 0.06 = 0.03,
    # in eq. (7)'s [-0.1, 0.3] at a = -0.35 and in the feasible [0, 0.1] at a = -0.4
    assert o["slots_left"] == pytest.approx(3 / 24) and o["valley_level"] == pytest.approx(0.46)
    assert o["valley_power"] == pytest.approx(0.03)
    assert (o["valley_sop_action"], o["valley_feasible_action"]) == pytest.approx((-0.35, -0.4))


def test_empty_group_and_flat_tariff_are_defined():
    empty = group(sop_low_kw=0.0, sop_high_kw=0.0, feasible_low_kw=0.0, feasible_high_kw=0.0, energy_kwh=0.0,
                  plugged_capacity_kwh=0.0, energy_needed_kwh=0.0, energy_moved_kwh=0.0, plugged_count=0.0)
    o = named(scale_free_observation(day(tariff=(0.2,) * K), 0, np.zeros((1, 24)), empty)[0, 0])
    assert o["tariff_now"] == 0.5 and o["tariff_spread_weight"] == 0.0
    assert all(o[name] == 0.0 for name in ("mean_soc", "feasible_low_action", "feasible_high_action", "slots_to_need",
                                                  "valley_power", "valley_sop_action"))
    assert np.all(np.isfinite(list(o.values())))


def test_one_feeder_scaled_reads_the_same():
    """Three times the transformer, loads, fleet powers and energies, prices in a currency worth 7x less
    (alpha scaled with it): the observation does not change."""
    window = np.linspace(300.0, 700.0, 24)[None, :]
    base = scale_free_observation(day(), 2, window, group())
    scaled_day = day(limit_kw=3000.0, alpha=0.01 * 7 / 3, tariff=tuple(7 * c for c in (0.1, 0.3, 0.5, 0.1)),
                     exogenous=(600.0, 1200.0, 1800.0, 2400.0))
    scaled = scale_free_observation(scaled_day, 2, 3 * window, group(scale=3.0))
    np.testing.assert_allclose(scaled, base, rtol=1e-6, atol=1e-7)


def test_fleet_observation_is_the_fleet_as_one_group():
    two = GroupState(**{f: np.concatenate([getattr(group(), f), getattr(group(scale=2.0, energy_moved_kwh=3.0), f)], axis=1)
                        for f in GroupState.__dataclass_fields__})
    summed = GroupState(**{f: getattr(two, f).sum(axis=1, keepdims=True) for f in GroupState.__dataclass_fields__})
    window = np.full((1, 24), 400.0)
    per_eva = scale_free_observation(day(), 1, window, two)
    # |dE| is summed as a magnitude per EVA in both: the fleet's energy_moved is the sum of |dE_g|
    summed = GroupState(**{**summed.__dict__, "energy_moved_kwh": np.abs(two.energy_moved_kwh).sum(axis=1, keepdims=True)})
    np.testing.assert_allclose(fleet_observation(per_eva), scale_free_observation(day(), 1, window, summed), rtol=1e-6,
                               atol=1e-7)


def test_valley_level_fills_the_lowest_slots_left():
    forecast = np.array([[0.5, 0.1, 0.3, 0.9] + [0.0] * 20])
    # 3 slots left: 0.1 and 0.3 are filled to 0.4 (0.3 + 0.1 = 0.4 of energy); 0.5 stays above
    assert obs_module.valley_level(forecast, np.array([3.0]), np.array([0.4]))[0] == pytest.approx(0.4)
    assert obs_module.valley_level(forecast, np.array([3.0]), np.array([0.0]))[0] == pytest.approx(0.1)
    # every slot left covered: (0.1 + 0.3 + 0.5 + 2.0) / 3
    assert obs_module.valley_level(forecast, np.array([3.0]), np.array([2.0]))[0] == pytest.approx(2.9 / 3)


def test_flat_load_reference_levels_the_slots_left():
    window = np.full((1, 24), 500.0)
    # slot 1, 3 slots left (0.4, 0.6, 0.8 of P_lim): the fleet's need 0.06 makes them flat at
    # (1.8 + 0.06) / 3 = 0.62; this EVA's share now 0.5 * (0.62 - 0.4) = 0.11 of P_lim (110 kW),
    # in eq. (7)'s [-100, 300] kW at a = 2 * 210 / 400 - 1 = 0.05, above the feasible [0, 100] kW (a = 1.2 -> 1)
    o = scale_free_observation(day(), 1, window, group())
    assert obs_module.flat_load_power(o)[0, 0] == pytest.approx(0.11)
    assert obs_module.reference_action(o, "flat_load", "sop")[0, 0] == pytest.approx(0.05)
    assert obs_module.reference_action(o, "flat_load", "feasible")[0, 0] == pytest.approx(1.0)
    assert obs_module.reference_action(o, "none", "feasible")[0, 0] == 0.0
    # a falling forecast asks for discharge: slot 0 of (0.8, 0.6, 0.4, 0.2) is flat at (2.0 + 0.06) / 4 = 0.515,
    # 0.5 * (0.515 - 0.8) = -0.1425 of P_lim, in [-200, 300] kW at a = 2 * 57.5 / 500 - 1 = -0.77
    falling = scale_free_observation(day(exogenous=(800.0, 600.0, 400.0, 200.0)), 0, window, group(sop_low_kw=-200.0))
    assert obs_module.flat_load_power(falling)[0, 0] == pytest.approx(-0.1425)
    assert obs_module.reference_action(falling, "flat_load", "sop")[0, 0] == pytest.approx(-0.77)
    # an EVA with no EV enrolled asks for nothing
    empty = scale_free_observation(day(), 1, window, group(enrolled_count=0.0, energy_needed_kwh=0.0))
    assert obs_module.flat_load_power(empty)[0, 0] == 0.0
    with pytest.raises(ValueError, match="action_reference"):
        obs_module.reference_action(o, "valley", "sop")


def test_deadline_inputs_sum_each_boundary_ahead():
    # slot 1: EV 0 leaves at boundary 2 (entry 0), EV 1 at 5 (entry 3), EV 2 past the forecast (last
    # entry); EV 3 (group 1) is not plugged in
    need = np.array([[10.0, 20.0, 5.0, 0.0]])
    groups = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    inputs = obs_module.deadline_inputs(need, np.array([[True, True, True, False]]), np.array([[2, 5, 30, 40]]), 1,
                                        groups, 100.0, np.array([0.08]), np.array([0.01]))
    assert inputs.needs_by.shape == (1, 2, FORECAST_SLOTS)
    np.testing.assert_allclose(inputs.needs_by[0, 0, :5], [0.1, 0.1, 0.1, 0.3, 0.3])
    np.testing.assert_allclose(inputs.needs_by[0, 1, :-1], 0.0)
    assert inputs.needs_by[0, 1, -1] == pytest.approx(0.05)
    # the last plugged EV of group 0 leaves in 4 slots, of group 1 in 29 (EV 3 does not count)
    np.testing.assert_array_equal(inputs.horizon_slots, [[4, 29]])
    np.testing.assert_allclose(inputs.tariff_tilt, [[0.08, 0.08]])
    np.testing.assert_allclose(inputs.discharge_band, [[0.01, 0.01]])


def test_deadline_flat_rule_leans_with_the_tariff_and_meets_early_departures():
    # tilt = K dt spread / (2 alpha P_lim) = 4 * 0.4 / (2 * 0.01 * 1000) = 0.08
    assert obs_module.tariff_tilt(day())[0] == pytest.approx(0.08)
    # slot 0 of the falling forecast (0.8, 0.6, 0.4, 0.2); tariff positions (0, 0.5, 1, 0), mean 0.375; half
    # the lean, 0.04 (position - 0.375): x~ = (0.785, 0.605, 0.425, 0.185), flat at (2.0 + 0.06) / 4 = 0.515
    falling = scale_free_observation(day(exogenous=(800.0, 600.0, 400.0, 200.0)), 0, np.full((1, 24), 500.0),
                                     group(sop_low_kw=-200.0))

    def inputs(needs_by, horizon=4, band=0.0):
        return obs_module.DeadlineInputs(needs_by=needs_by, horizon_slots=np.array([[horizon]]),
                                         tariff_tilt=np.array([[0.08]]), discharge_band=np.array([[band]]))

    at_day_end = np.full((1, 1, FORECAST_SLOTS), 0.03)  # the 30 kWh need only by the day's end
    at_day_end[..., :3] = 0.0
    assert obs_module.deadline_flat_power(falling, inputs(at_day_end))[0, 0] == pytest.approx(0.5 * (0.515 - 0.785))
    # all of it by the next boundary: the level must fill slot 0 with 0.06 (0.845): 0.5 * 0.06, the need itself
    by_next = np.full((1, 1, FORECAST_SLOTS), 0.03)
    assert obs_module.deadline_flat_power(falling, inputs(by_next))[0, 0] == pytest.approx(0.03)
    # by boundary 2: (0.785, 0.605) filled from below with 0.06 stands at 0.665, above 0.515
    by_second = by_next.copy()
    by_second[..., 0] = 0.0
    assert obs_module.deadline_flat_power(falling, inputs(by_second))[0, 0] == pytest.approx(0.5 * (0.665 - 0.785))
    # every plugged EV gone after 2 slots: positions (0, 0.5), mean 0.25, x~ = (0.79, 0.61), flat at
    # (1.4 + 0.06) / 2 = 0.73
    assert obs_module.deadline_flat_power(falling, inputs(at_day_end, horizon=2))[0, 0] == pytest.approx(
        0.5 * (0.73 - 0.79))
    # a discharge band of 0.2: slot 3 charges, slots 1 and 2 idle, slot 0 discharges down to L + 0.2:
    # (L - 0.185) + (L + 0.2 - 0.785) = 0.06 gives L = 0.415 and 0.5 (0.615 - 0.785) now
    assert obs_module.deadline_flat_power(falling, inputs(at_day_end, band=0.2))[0, 0] == pytest.approx(-0.085)
    # a band of 0.4: slot 0 still lies above L + 0.4 at L = (0.06 + 0.57) / 2 = 0.315: 0.5 (0.715 - 0.785)
    assert obs_module.deadline_flat_power(falling, inputs(at_day_end, band=0.4))[0, 0] == pytest.approx(-0.035)
    # a band of 1: no slot discharges; slot 3 alone takes the need (L = 0.245) and slot 0 idles
    assert obs_module.deadline_flat_power(falling, inputs(at_day_end, band=1.0))[0, 0] == pytest.approx(0.0)
    # in eq. (7)'s [-200, 300] kW: 30 kW lands at a = 2 * 230 / 500 - 1 = -0.08
    assert obs_module.reference_action(falling, "deadline_flat", "sop", inputs(by_next))[0, 0] == pytest.approx(-0.08)
    with pytest.raises(ValueError, match="needs its DeadlineInputs"):
        obs_module.reference_action(falling, "deadline_flat", "sop")


def test_discharge_band_is_a_round_trip_loss_at_the_mean_price():
    # K dt c_mean (1 / eta - 1) / (2 alpha P_lim) = 4 * 0.25 * (1 / 0.9 - 1) / (2 * 0.01 * 1000)
    assert obs_module.discharge_band(day())[0] == pytest.approx(4 * 0.25 * (1 / 0.9 - 1) / 20)
    assert obs_module.discharge_band(day(tariff=(-0.2, -0.1, 0.0, 0.1)))[0] == 0.0  # storing costs nothing


def test_banded_level_fills_the_energy_exactly():
    rng = np.random.default_rng(3)
    forecast = rng.uniform(0.0, 1.0, (50, FORECAST_SLOTS))
    slots_left = rng.integers(1, FORECAST_SLOTS + 1, 50)
    energy = rng.uniform(-2.0, 6.0, 50)  # below every kink (all discharge) to above every kink (all charge)
    band = rng.choice([0.0, 0.1, 0.5], 50)
    level = obs_module.banded_level(forecast, slots_left, energy, band)
    inside = np.arange(FORECAST_SLOTS) < slots_left[:, None]
    moved = np.where(inside, obs_module.banded_power(level[:, None], forecast, band[:, None]), 0.0).sum(axis=1)
    np.testing.assert_allclose(moved, energy, atol=1e-12)
    flat = band == 0.0  # no band: the flat level (sum x + energy) / n
    np.testing.assert_allclose(level[flat], (np.where(inside, forecast, 0.0).sum(axis=1)[flat] + energy[flat])
                               / slots_left[flat])


def test_paper_observation_layout():
    window = np.arange(24.0)[None, :]
    o = paper_observation(window, np.array([0.7]), np.array([[10.0, 20.0]]), np.array([[-3.0, 4.0]]))
    assert o.shape == (1, 2, 28) and o.dtype == np.float32
    np.testing.assert_array_equal(o[0, 1, :24], np.arange(24.0))
    assert (o[0, 1, 24], o[0, 1, 25], o[0, 1, 26], o[0, 1, 27]) == pytest.approx((20.0, np.var(np.arange(24.0)), 0.7, 4.0))
    assert o[0, 0, 27] == 3.0


def test_feature_names_cover_the_vector():
    assert len(FEATURES) == obs_module.SCALE_FREE_OBS_DIM == len(set(FEATURES))
    assert len(COMMON_FEATURES) == 10 + 2 * FORECAST_SLOTS
    with pytest.raises(ValueError, match="observation = 'raw'"):
        obs_module.observation_dim("raw")
