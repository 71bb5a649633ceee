"""Allocation (eqs. 18-24 with residual redistribution): hand-computed cases and properties."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from v2g_ros.core.envelopes import ev_power_bounds_kw
from v2g_ros.core.pos.allocation import allocate_eva_power, allocate_grouped


def allocate(setpoint_kw, energy, e_min, e_max, p_ch=6.0, p_dis=6.0, plugged=True, eta_c=1.0, eta_d=1.0):
    energy = np.asarray(energy, float)
    shape = energy.shape
    return allocate_eva_power(
        setpoint_kw, energy, np.asarray(e_min, float), np.asarray(e_max, float),
        np.broadcast_to(np.asarray(p_ch, float), shape), np.broadcast_to(np.asarray(p_dis, float), shape),
        np.broadcast_to(np.asarray(plugged, bool), shape), eta_c, eta_d, 1.0,
    )


def test_charging_moves_every_ev_the_same_fraction_of_its_energy_headroom():
    # Headroom 5.4 and 2.7 kWh at eta_charge 0.9 -> 6 and 3 kW; 4.5 kW is half of the 9 kW total.
    result = allocate(4.5, [10.0, 20.0], [5.0, 15.0], [15.4, 22.7], eta_c=0.9)
    np.testing.assert_allclose(result.power_kw, [3.0, 1.5], atol=1e-12)
    assert result.zeta == pytest.approx(0.5) and result.charging
    energy_gain = 0.9 * result.power_kw
    np.testing.assert_allclose(energy_gain / np.array([5.4, 2.7]), [0.5, 0.5])
    assert result.tracking_error_kw == pytest.approx(0.0, abs=1e-12)


def test_discharging_moves_towards_e_min_with_the_discharge_efficiency():
    # Headroom 5 and 2 kWh down at eta_discharge 0.9 -> -4.5 and -1.8 kW grid side; half of it.
    result = allocate(-3.15, [10.0, 20.0], [5.0, 18.0], [16.0, 23.0], eta_d=0.9)
    np.testing.assert_allclose(result.power_kw, [-2.25, -0.9], atol=1e-12)
    assert result.zeta == pytest.approx(0.5) and not result.charging
    assert result.feasible_low_kw == pytest.approx(-6.3)


def test_sop_clipping_residual_is_redistributed_over_evs_with_headroom_left():
    # Headroom powers 12, 4, 8 kW, SOP 6 kW. The paper: zeta = 14/24, A clipped 7 -> 6, 1 kW lost.
    # Ours: A stops at zeta 0.5, the others share the rest: 6 + 12 zeta = 14 -> zeta = 2/3.
    result = allocate(14.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [12.0, 4.0, 8.0])
    np.testing.assert_allclose(result.power_kw, [6.0, 8.0 / 3.0, 16.0 / 3.0], atol=1e-12)
    assert result.zeta == pytest.approx(2.0 / 3.0)
    assert result.delivered_kw == pytest.approx(14.0, abs=1e-12)


@pytest.mark.parametrize("setpoint, expected_power, expected_error", [
    (20.0, [6.0, 3.0], 11.0),     # above sum high = 9: everyone at high
    (-20.0, [-5.0, -5.0], -10.0),  # below sum low = -10: everyone at low
])
def test_infeasible_setpoint_delivers_nearest_total_and_reports_tracking_error(setpoint, expected_power, expected_error):
    result = allocate(setpoint, [10.0, 20.0], [5.0, 15.0], [16.0, 23.0])
    np.testing.assert_allclose(result.power_kw, expected_power)
    assert result.tracking_error_kw == pytest.approx(expected_error)
    assert (result.feasible_low_kw, result.feasible_high_kw) == pytest.approx((-10.0, 9.0))


def test_unplugged_ev_gets_zero_even_with_nan_envelope():
    result = allocate(4.0, [10.0, np.nan], [5.0, np.nan], [16.0, np.nan], plugged=[True, False])
    np.testing.assert_allclose(result.power_kw, [4.0, 0.0])
    assert np.isfinite(result.power_kw).all()


@pytest.mark.parametrize("setpoint, expected_power", [
    (-3.0, [2.0, -5.0]),                        # EVA discharges: A stays at its must-charge 2 kW
    (1.0, [2.0, -1.0]),                         # positive but below sum p0 = 2: B discharges
    (6.0, [2.0 + 16.0 / 7.0, 12.0 / 7.0]),      # charging from p0: rates 4 and 3, zeta = 4/7
])
def test_must_charge_ev_starts_from_its_zero_power_point(setpoint, expected_power):
    # A must gain 2 kWh this slot (low = 2 kW); B is free in [-5, 3].
    result = allocate(setpoint, [10.0, 20.0], [12.0, 15.0], [16.0, 23.0])
    np.testing.assert_allclose(result.power_kw, expected_power, atol=1e-12)
    assert result.delivered_kw == pytest.approx(setpoint, abs=1e-12)


def test_must_discharge_ev_keeps_discharging_while_the_eva_charges():
    # A is above its upper envelope: it must deliver 3 kW (high = -3); B absorbs the rest.
    result = allocate(2.0, [20.0, 10.0], [10.0, 5.0], [17.0, 16.0])
    np.testing.assert_allclose(result.power_kw, [-3.0, 5.0], atol=1e-12)


def test_rejects_group_index_outside_the_setpoint_columns():
    with pytest.raises(ValueError, match="group_index"):
        allocate_grouped(np.zeros((1, 2)), np.array([0, 2]), *(np.ones((1, 2)),) * 5,
                         np.ones((1, 2), bool), 1.0, 1.0, 1.0)


def random_fleet(draw, n_days, n_ev):
    def floats(lo, hi):
        return st.floats(lo, hi, allow_nan=False, allow_infinity=False)

    def arr(lo, hi):
        values = draw(st.lists(floats(lo, hi), min_size=n_days * n_ev, max_size=n_days * n_ev))
        return np.array(values).reshape(n_days, n_ev)

    capacity = 24.0
    energy = arr(0.1, 0.95) * capacity
    e_min = np.minimum(arr(0.0, 1.0), arr(0.0, 1.0)) * capacity
    e_max = np.maximum(e_min, arr(0.0, 1.0) * capacity)
    p_ch, p_dis = arr(0.0, 11.0), arr(0.0, 11.0)
    plugged = np.array(draw(st.lists(st.booleans(), min_size=n_days * n_ev, max_size=n_days * n_ev))).reshape(n_days, n_ev)
    return energy, e_min, e_max, p_ch, p_dis, plugged


@st.composite
def single_eva_case(draw):
    n_ev = draw(st.integers(1, 12))
    fleet = [a[0] for a in random_fleet(draw, 1, n_ev)]
    eta_c, eta_d = draw(st.floats(0.8, 1.0)), draw(st.floats(0.8, 1.0))
    low, high = ev_power_bounds_kw(*fleet, eta_c, eta_d, 1.0)
    where = draw(st.floats(-0.2, 1.2))
    setpoint = low.sum() + where * (high.sum() - low.sum()) + draw(st.sampled_from([0.0, 0.0, 1.0, -1.0]))
    return setpoint, fleet, eta_c, eta_d, low, high


@settings(max_examples=300, deadline=None)
@given(single_eva_case())
def test_property_powers_within_bounds_and_sum_tracks_feasible_setpoint(case):
    setpoint, fleet, eta_c, eta_d, low, high = case
    result = allocate_eva_power(setpoint, *fleet, eta_c, eta_d, 1.0)
    assert np.all(result.power_kw >= low) and np.all(result.power_kw <= high)
    assert result.delivered_kw == pytest.approx(result.power_kw.sum(), abs=1e-9)
    if low.sum() <= setpoint <= high.sum():
        assert abs(result.power_kw.sum() - setpoint) <= 1e-9
    else:
        nearest = np.clip(setpoint, low.sum(), high.sum())
        assert abs(result.power_kw.sum() - nearest) <= 1e-9
        assert result.tracking_error_kw == pytest.approx(setpoint - nearest, abs=1e-9)


@st.composite
def grouped_case(draw):
    n_days, n_groups, n_ev = draw(st.integers(1, 3)), draw(st.integers(1, 4)), draw(st.integers(0, 14))
    group_index = np.array(draw(st.lists(st.integers(0, n_groups - 1), min_size=n_ev, max_size=n_ev)), dtype=np.int64)
    fleet = random_fleet(draw, n_days, n_ev)
    setpoint = np.array(draw(st.lists(st.floats(-60, 60), min_size=n_days * n_groups,
                                      max_size=n_days * n_groups))).reshape(n_days, n_groups)
    return setpoint, group_index, fleet, draw(st.floats(0.8, 1.0)), draw(st.floats(0.8, 1.0))


@settings(max_examples=150, deadline=None)
@given(grouped_case())
def test_property_grouped_equals_per_eva_loop_exactly(case):
    setpoint, group_index, fleet, eta_c, eta_d = case
    grouped = allocate_grouped(setpoint, group_index, *fleet, eta_c, eta_d, 1.0)
    for b in range(setpoint.shape[0]):
        for g in range(setpoint.shape[1]):
            members = group_index == g
            single = allocate_eva_power(setpoint[b, g], *(a[b, members] for a in fleet), eta_c, eta_d, 1.0)
            assert np.array_equal(grouped.power_kw[b, members], single.power_kw)
            assert grouped.delivered_kw[b, g] == single.delivered_kw
            assert grouped.tracking_error_kw[b, g] == single.tracking_error_kw
            assert grouped.zeta[b, g] == single.zeta


def test_default_sized_fleet_tracks_feasible_setpoints_and_grouped_matches_loop():
    rng = np.random.default_rng(7)
    n_days, n_groups, n_ev = 3, 4, 509
    group_index = rng.integers(0, n_groups, n_ev)
    energy = rng.uniform(0.2, 0.9, (n_days, n_ev)) * 24.0
    e_min = np.maximum(energy - rng.uniform(-2.0, 8.0, (n_days, n_ev)), 0.2 * 24.0)
    e_max = np.maximum(np.minimum(energy + rng.uniform(0.0, 8.0, (n_days, n_ev)), 0.9 * 24.0), e_min)
    p_lim = np.full((n_days, n_ev), 6.0)
    plugged = rng.random((n_days, n_ev)) < 0.8
    fleet = (energy, e_min, e_max, p_lim, p_lim, plugged)
    low, high = ev_power_bounds_kw(*fleet, 0.95, 0.95, 1.0)
    groups = np.arange(n_groups)[:, None] == group_index[None, :]
    sum_low, sum_high = low @ groups.T, high @ groups.T
    setpoint = sum_low + rng.uniform(0.0, 1.0, (n_days, n_groups)) * (sum_high - sum_low)
    grouped = allocate_grouped(setpoint, group_index, *fleet, 0.95, 0.95, 1.0)
    assert np.all(grouped.power_kw >= low) and np.all(grouped.power_kw <= high)
    assert np.max(np.abs(grouped.power_kw @ groups.T - setpoint)) <= 1e-9
    for b in range(n_days):
        for g in range(n_groups):
            members = group_index == g
            single = allocate_eva_power(setpoint[b, g], *(a[b, members] for a in fleet), 0.95, 0.95, 1.0)
            assert np.array_equal(grouped.power_kw[b, members], single.power_kw)
