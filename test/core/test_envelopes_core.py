"""Per-EV energy envelopes against hand-computed cases."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from v2g_ros.core.envelopes import (energy_envelopes_kwh, ev_power_bounds_kw, ev_power_intervals_kw,
                                    grid_aware_lower_envelope_kwh, safety_envelopes_by_boundary_kwh,
                                    safety_envelopes_kwh, unreachable_targets)
from v2g_ros.core.scenario import Fleet
from v2g_ros.core.time_axis import TimeAxis


def make_fleet(arrival, departure, soc_arrival, target, capacity=24.0, p_ch=6.0, p_dis=6.0, soc_min=0.2, soc_max=0.9):
    n = len(arrival)
    full = np.ones(n)
    return Fleet(
        ev_id=np.arange(n), eva_index=np.zeros(n, dtype=np.int64),
        arrival_slot=np.asarray(arrival), departure_slot=np.asarray(departure),
        soc_arrival=np.asarray(soc_arrival, dtype=float), soc_departure_target=np.asarray(target, dtype=float),
        capacity_kwh=full * capacity, p_charge_max_kw=full * p_ch, p_discharge_max_kw=full * p_dis,
        soc_min=full * soc_min, soc_max=full * soc_max,
    )


def test_hand_computed_envelope():
    # 24 kWh, arrives at boundary 1 with 12 kWh, leaves at 5 needing 19.2 kWh; eta 0.9 both ways,
    # 6 kW: one slot charges 5.4 kWh and discharges 6/0.9 = 6.667 kWh.
    fleet = make_fleet([1], [5], [0.5], [0.8])
    e_min, e_max = energy_envelopes_kwh(fleet, TimeAxis(n_slots=6), 0.9, 0.9)
    assert np.isnan(e_min[0, 0]) and np.isnan(e_max[0, 6])
    # upper: min(21.6, 12 + 5.4 (k - 1)) at k = 1..5
    np.testing.assert_allclose(e_max[0, 1:6], [12.0, 17.4, 21.6, 21.6, 21.6])
    # lower: max(4.8, 19.2 - 5.4 (5 - k), 12 - 6.667 (k - 1))
    np.testing.assert_allclose(e_min[0, 1:6], [12.0, max(4.8, 19.2 - 16.2, 12 - 20 / 3), 8.4, 13.8, 19.2])


def test_unreachable_target_is_reported_and_lower_bound_clamped():
    # One slot at 6 kW * 0.9 = 5.4 kWh from 4.8 kWh cannot reach 19.2 kWh.
    fleet = make_fleet([0, 0], [1, 4], [0.2, 0.2], [0.8, 0.8])
    e_min, e_max = energy_envelopes_kwh(fleet, TimeAxis(n_slots=4), 0.9, 0.9)
    assert e_min[0, 1] == pytest.approx(e_max[0, 1]) == pytest.approx(4.8 + 5.4)
    (report,) = unreachable_targets(fleet, TimeAxis(n_slots=4), 0.9)
    assert report.ev_id == 0 and report.target_kwh == pytest.approx(19.2) and report.reachable_kwh == pytest.approx(10.2)


def test_envelope_is_invariant_under_its_power_bounds():
    rng = np.random.default_rng(3)
    n = 200
    arrival = rng.integers(0, 6, n)
    departure = arrival + rng.integers(1, 12, n)
    fleet = make_fleet(arrival, departure, rng.uniform(0.2, 0.8, n), rng.uniform(0.5, 0.9, n))
    time = TimeAxis(n_slots=int(departure.max()))
    e_min, e_max = energy_envelopes_kwh(fleet, time, 0.95, 0.9)
    energy = fleet.soc_arrival * fleet.capacity_kwh
    for k in range(time.n_slots):
        plugged = (k >= arrival) & (k < departure)
        low, high = ev_power_bounds_kw(energy, e_min[:, k + 1], e_max[:, k + 1], fleet.p_charge_max_kw,
                                       fleet.p_discharge_max_kw, plugged, 0.95, 0.9, 1.0)
        power = low + rng.uniform(0, 1, n) * (high - low)
        energy = energy + np.where(power > 0, 0.95 * power, power / 0.9)
        inside = plugged & np.isfinite(e_min[:, k + 1])
        assert np.all(energy[inside] >= e_min[inside, k + 1] - 1e-9)
        assert np.all(energy[inside] <= e_max[inside, k + 1] + 1e-9)
    reachable = ~np.isin(np.arange(n), [u.ev_id for u in unreachable_targets(fleet, time, 0.95)])
    assert np.all(energy[reachable] >= (fleet.soc_departure_target * fleet.capacity_kwh)[reachable] - 1e-9)


def test_grid_aware_lower_envelope_moves_forced_charging_earlier():
    # Two EVs, eta 1, 6 kW, both at 6 kWh needing 12 kWh at boundary 3: the plain lower envelope forces
    # 6 kW each in slot 2 (12 kW total). With 6 kW of headroom in slot 2, half of each EV's step moves to slot 1.
    fleet = make_fleet([0, 0], [3, 3], [0.25, 0.25], [0.5, 0.5])
    time = TimeAxis(n_slots=3)
    e_min, e_max = energy_envelopes_kwh(fleet, time, 1.0, 1.0)
    np.testing.assert_allclose(e_min[:, 2], [6.0, 6.0])
    from v2g_ros.core.envelopes import grid_aware_lower_envelope_kwh

    low = grid_aware_lower_envelope_kwh(e_min, e_max, fleet.p_charge_max_kw, np.array([100.0, 100.0, 6.0]), 1.0, 1.0)
    np.testing.assert_allclose(low[:, 2], [9.0, 9.0])  # forced in slot 2: 3 + 3 = 6 kW
    np.testing.assert_allclose(low[:, 3], [12.0, 12.0])
    np.testing.assert_allclose(low[:, 0], [6.0, 6.0])  # arrival energy unchanged
    # With 2 kW of headroom in slot 1 as well, the raise cascades to slot 0 only as far as 2 kW allow.
    tight = grid_aware_lower_envelope_kwh(e_min, e_max, fleet.p_charge_max_kw, np.array([100.0, 2.0, 6.0]), 1.0, 1.0)
    forced = np.maximum(np.diff(tight, axis=1), 0).sum(axis=0)
    assert forced[1] <= 2.0 + 1e-9 and forced[2] <= 6.0 + 1e-9


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_grid_aware_envelope_stays_invariant(seed):
    from v2g_ros.core.envelopes import grid_aware_lower_envelope_kwh

    rng = np.random.default_rng(seed)
    n, n_slots = 30, 10
    arrival = rng.integers(0, 5, n)
    departure = np.minimum(arrival + rng.integers(1, 10, n), n_slots)
    fleet = make_fleet(arrival, departure, rng.uniform(0.2, 0.8, n), rng.uniform(0.3, 0.9, n))
    time = TimeAxis(n_slots=n_slots)
    e_min, e_max = energy_envelopes_kwh(fleet, time, 0.9, 0.9)
    headroom = rng.uniform(0, 150, n_slots)
    low = grid_aware_lower_envelope_kwh(e_min, e_max, fleet.p_charge_max_kw, headroom, 0.9, 1.0)
    inside = np.isfinite(e_min)
    assert np.array_equal(np.isfinite(low), inside)
    assert np.all(low[inside] >= e_min[inside] - 1e-9) and np.all(low[inside] <= e_max[inside] + 1e-9)
    step = 0.9 * fleet.p_charge_max_kw[:, None]
    rise = np.diff(low, axis=1)
    assert np.all(rise[np.isfinite(rise)] <= np.broadcast_to(step, rise.shape)[np.isfinite(rise)] + 1e-9)
    np.testing.assert_allclose(low[np.arange(n), departure], e_min[np.arange(n), departure])


# The envelope functions before the speed-up (boundary-major layout, in-place updates), verbatim: the
# faster ones must give the same bits.
def reference_energy_envelopes_kwh(fleet, time, eta_charge, eta_discharge):
    k = np.arange(time.n_slots + 1)
    arrival = np.asarray(fleet.arrival_slot)[..., None]
    departure = np.asarray(fleet.departure_slot)[..., None]
    capacity = np.asarray(fleet.capacity_kwh, dtype=float)[..., None]
    e_arrival = np.asarray(fleet.soc_arrival)[..., None] * capacity
    e_target = np.asarray(fleet.soc_departure_target)[..., None] * capacity
    charge_step_kwh = eta_charge * np.asarray(fleet.p_charge_max_kw)[..., None] * time.slot_hours
    discharge_step_kwh = np.asarray(fleet.p_discharge_max_kw)[..., None] * time.slot_hours / eta_discharge
    since_arrival = k - arrival
    e_max = np.minimum(np.asarray(fleet.soc_max)[..., None] * capacity, e_arrival + charge_step_kwh * since_arrival)
    e_min = np.maximum.reduce([
        np.broadcast_to(np.asarray(fleet.soc_min)[..., None] * capacity, e_max.shape),
        e_target - charge_step_kwh * (departure - k),
        e_arrival - discharge_step_kwh * since_arrival,
    ])
    e_min = np.minimum(e_min, e_max)
    outside = (k < arrival) | (k > departure)
    return np.where(outside, np.nan, e_min), np.where(outside, np.nan, e_max)


def reference_grid_aware_lower_envelope_kwh(e_min_kwh, e_max_kwh, p_charge_max_kw, headroom_kw, eta_charge, dt_h):
    low = np.array(e_min_kwh, dtype=float, copy=True)
    step_kwh = eta_charge * np.asarray(p_charge_max_kw, dtype=float) * dt_h
    n_slots = low.shape[-1] - 1
    for k in range(n_slots - 1, -1, -1):
        both = np.isfinite(low[..., k]) & np.isfinite(low[..., k + 1])
        ramp = np.where(both, np.maximum(low[..., k], low[..., k + 1] - step_kwh), low[..., k])
        low[..., k] = np.where(both, np.minimum(ramp, e_max_kwh[..., k]), low[..., k])
        forced_kwh = np.where(both, np.maximum(low[..., k + 1] - low[..., k], 0.0), 0.0)
        forced_kw = forced_kwh.sum(axis=-1) / (eta_charge * dt_h)
        excess_kw = forced_kw - np.maximum(headroom_kw[..., k], 0.0)
        fraction = np.divide(excess_kw, forced_kw, out=np.zeros_like(forced_kw), where=(excess_kw > 0) & (forced_kw > 0))
        raised = low[..., k] + fraction[..., None] * forced_kwh
        low[..., k] = np.where(both, np.minimum(raised, e_max_kwh[..., k]), low[..., k])
    return low


def stacked_fleet(rng, lead_shape, n_ev, n_slots):
    from types import SimpleNamespace

    shape = lead_shape + (n_ev,)
    arrival = rng.integers(0, n_slots, shape)
    return SimpleNamespace(
        arrival_slot=arrival, departure_slot=np.minimum(arrival + rng.integers(1, n_slots + 1, shape), n_slots),
        capacity_kwh=rng.choice([24.0, 40.0, 60.0], shape), soc_arrival=rng.uniform(0.2, 0.8, shape),
        soc_departure_target=rng.uniform(0.5, 0.9, shape), p_charge_max_kw=rng.choice([3.7, 6.0, 11.0], shape),
        p_discharge_max_kw=rng.choice([0.0, 6.0], shape), soc_min=np.full(shape, 0.2), soc_max=np.full(shape, 0.9))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([(), (1,), (3,), (2, 2)]))
def test_envelopes_are_bit_identical_to_the_reference(seed, lead_shape):
    rng = np.random.default_rng(seed)
    n_slots = int(rng.integers(1, 14))
    fleet, time = stacked_fleet(rng, lead_shape, int(rng.integers(1, 50)), n_slots), TimeAxis(n_slots=n_slots)
    e_min, e_max = energy_envelopes_kwh(fleet, time, 0.95, 0.92)
    reference_min, reference_max = reference_energy_envelopes_kwh(fleet, time, 0.95, 0.92)
    assert np.array_equal(e_min, reference_min, equal_nan=True) and np.array_equal(e_max, reference_max, equal_nan=True)
    exogenous = rng.uniform(0.0, 150.0, lead_shape + (n_slots,))  # headroom 120 - exogenous, often < 0
    raised = grid_aware_lower_envelope_kwh(e_min, e_max, fleet.p_charge_max_kw, 120.0 - exogenous, 0.95, time.slot_hours)
    reference_raised = reference_grid_aware_lower_envelope_kwh(reference_min, reference_max, fleet.p_charge_max_kw,
                                                               120.0 - exogenous, 0.95, time.slot_hours)
    assert np.array_equal(raised, reference_raised, equal_nan=True)
    safety_min, safety_max = safety_envelopes_kwh(fleet, time, exogenous, 120.0, 0.95, 0.92)
    assert np.array_equal(safety_min, reference_raised, equal_nan=True)
    assert np.array_equal(safety_max, reference_max, equal_nan=True)
    by_boundary = safety_envelopes_by_boundary_kwh(fleet, time, exogenous, 120.0, 0.95, 0.92)
    assert np.array_equal(np.moveaxis(by_boundary[0], 0, -1), safety_min, equal_nan=True)
    assert np.array_equal(np.moveaxis(by_boundary[1], 0, -1), safety_max, equal_nan=True)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([(7,), (2, 7), (3, 7)]), st.booleans())
def test_power_intervals_equal_two_bound_calls_bit_for_bit(seed, shape, shared_envelope):
    rng = np.random.default_rng(seed)
    energy = rng.uniform(4.0, 22.0, shape)
    energy[rng.random(shape) < 0.1] = np.nan  # unplugged EVs may carry NaN
    envelope_shape = shape[-1:] if shared_envelope else shape  # (N,) envelopes broadcast over the days
    e_min = rng.uniform(4.0, 22.0, envelope_shape)
    e_max = np.maximum(e_min, e_min + rng.normal(2.0, 4.0, envelope_shape))
    p_charge, p_discharge = rng.uniform(0.0, 7.0, shape), rng.choice([0.0, 6.0], shape)
    plugged = rng.random(shape) < 0.8
    intervals = ev_power_intervals_kw(energy, np.stack((e_min, e_max)), p_charge, p_discharge, plugged, 0.95, 0.92, 0.5)
    low, high = ev_power_bounds_kw(energy, e_min, e_max, p_charge, p_discharge, plugged, 0.95, 0.92, 0.5)
    envelope_low, envelope_high = ev_power_bounds_kw(energy, e_min, e_max, np.inf, np.inf, plugged, 0.95, 0.92, 0.5)
    assert intervals.shape == (4,) + shape
    for row, expected in zip(intervals, (low, high, envelope_low, envelope_high)):
        assert row.tobytes() == np.ascontiguousarray(expected).tobytes()  # every bit, signed zeros and NaN included
