"""Fast paths of envelopes.py against the plain numpy formulas they replace, bit for bit: the in-place
energy-to-power conversion, the env's stacked envelope buffer and the in-place plugged mask."""

import numpy as np
import pytest

from v2g_ros.core.envelopes import ev_power_bounds_kw, ev_power_intervals_kw, safety_envelopes_by_boundary_kwh
from v2g_ros.core.time_axis import TimeAxis


def plain_power_for_energy_change(delta_kwh, eta_charge, eta_discharge, dt_h):
    """The formula as first written: np.where over both branches."""
    return np.where(delta_kwh > 0, delta_kwh / (eta_charge * dt_h), delta_kwh * eta_discharge / dt_h)


@pytest.mark.parametrize("dt_h", [1.0, 0.5])
def test_power_bounds_equal_the_plain_formula_bit_for_bit(dt_h):
    rng = np.random.default_rng(3)
    energy = rng.uniform(4.0, 22.0, (3, 40))
    energy[0, :3] = np.nan  # unplugged EVs may carry NaN
    e_min = energy + rng.choice([-3.0, 0.0, 2.0], energy.shape) * rng.random(energy.shape)
    e_max = np.maximum(e_min, energy + rng.normal(1.0, 3.0, energy.shape))
    e_min[1, :4] = energy[1, :4]  # a zero energy change: +0 either way
    p_charge, p_discharge = rng.uniform(0.0, 7.0, energy.shape), rng.choice([0.0, 6.0], energy.shape)
    plugged = rng.random(energy.shape) < 0.8
    low, high = ev_power_bounds_kw(energy, e_min, e_max, p_charge, p_discharge, plugged, 0.95, 0.92, dt_h)
    plain_low = np.maximum(plain_power_for_energy_change(e_min - energy, 0.95, 0.92, dt_h), -p_discharge)
    plain_high = np.minimum(plain_power_for_energy_change(e_max - energy, 0.95, 0.92, dt_h), p_charge)
    plain_low = np.minimum(plain_low, p_charge)
    plain_high = np.maximum(plain_high, plain_low)
    assert low.tobytes() == np.where(plugged, plain_low, 0.0).tobytes()
    assert high.tobytes() == np.where(plugged, plain_high, 0.0).tobytes()


def test_scalar_power_bounds_still_work():
    low, high = ev_power_bounds_kw(10.0, 9.0, 14.0, 6.0, 6.0, True, 0.95, 0.95, 1.0)
    assert float(low) == pytest.approx(-0.95) and float(high) == pytest.approx(4.0 / 0.95)


def test_a_broadcast_plugged_mask_gives_the_full_mask_result():
    energy = np.array([[10.0, 12.0, 9.0], [11.0, 13.0, 20.0]])
    envelope = np.stack([energy - 1.0, energy + 3.0])
    plugged = np.array([True, False, True])  # (N,) over (B, N) days
    intervals = ev_power_intervals_kw(energy, envelope, 6.0, 6.0, plugged, 0.95, 0.95, 1.0)
    full = ev_power_intervals_kw(energy, envelope, 6.0, 6.0, np.broadcast_to(plugged, energy.shape), 0.95, 0.95, 1.0)
    assert intervals.shape == (4, 2, 3) and intervals.tobytes() == full.tobytes()
    assert np.all(intervals[:, :, 1] == 0.0) and np.all(intervals[1, :, 0] > 0.0)


def test_envelopes_written_into_a_stacked_buffer_equal_the_returned_ones():
    from types import SimpleNamespace

    rng = np.random.default_rng(5)
    shape, n_slots = (3, 30), 12
    arrival = rng.integers(0, n_slots, shape)
    fleet = SimpleNamespace(
        arrival_slot=arrival, departure_slot=np.minimum(arrival + rng.integers(1, n_slots + 1, shape), n_slots),
        capacity_kwh=np.full(shape, 24.0), soc_arrival=rng.uniform(0.2, 0.8, shape),
        soc_departure_target=rng.uniform(0.5, 0.9, shape), p_charge_max_kw=np.full(shape, 6.0),
        p_discharge_max_kw=np.full(shape, 6.0), soc_min=np.full(shape, 0.2), soc_max=np.full(shape, 0.9))
    time, exogenous = TimeAxis(n_slots=n_slots), rng.uniform(0.0, 200.0, (3, n_slots))
    e_min, e_max = safety_envelopes_by_boundary_kwh(fleet, time, exogenous, 120.0, 0.95, 0.92)
    block = np.empty((n_slots + 1, 2) + shape)
    in_block = safety_envelopes_by_boundary_kwh(fleet, time, exogenous, 120.0, 0.95, 0.92, out=block)
    assert np.shares_memory(in_block[0], block) and np.shares_memory(in_block[1], block)
    assert block[:, 0].tobytes() == e_min.tobytes() and block[:, 1].tobytes() == e_max.tobytes()
