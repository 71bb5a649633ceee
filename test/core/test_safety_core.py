"""Safety projection: hand-computed cases and hypothesis properties over random fleets."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from v2g_ros.core.battery import apply_power_kwh
from v2g_ros.core.envelopes import energy_envelopes_kwh, ev_power_bounds_kw, unreachable_targets
from v2g_ros.core.pos.allocation import allocate_grouped
from v2g_ros.core.safety import eva_power_interval_kw, project_eva_power
from v2g_ros.core.scenario import Fleet
from v2g_ros.core.time_axis import TimeAxis


def test_proposals_inside_everything_pass_unchanged():
    result = project_eva_power(np.array([[10.0, -5.0]]), np.array([[-20.0, -20.0]]), np.array([[20.0, 20.0]]),
                               np.array([100.0]), 0.0, 200.0)
    np.testing.assert_array_equal(result.power_kw, [[10.0, -5.0]])
    np.testing.assert_array_equal(result.cost, [[0.0, 0.0]])


def test_box_clip_and_nan_are_violations():
    result = project_eva_power(np.array([[30.0, np.nan, -np.inf]]), np.array([[-20.0, 5.0, -10.0]]),
                               np.array([[20.0, 15.0, 10.0]]), np.array([0.0]), -1e9, 1e9)
    np.testing.assert_array_equal(result.power_kw, [[20.0, 5.0, 0.0]])  # NaN -> clip(0, 5, 15) = 5, -inf -> 0
    np.testing.assert_array_equal(result.cost, [[1.0, 1.0, 1.0]])
    assert np.all(np.isfinite(result.power_kw))


def test_shared_grid_excess_split_by_room_and_order_independent():
    # exogenous 150 kW, limit 200 kW: proposals 40 + 60 = 100 -> excess 50; rooms 40 and 20 above low
    low, high = np.array([[0.0, 40.0]]), np.array([[100.0, 100.0]])
    result = project_eva_power(np.array([[40.0, 60.0]]), low, high, np.array([150.0]), 0.0, 200.0)
    np.testing.assert_allclose(result.power_kw, [[40 - 50 * 40 / 60, 60 - 50 * 20 / 60]])
    np.testing.assert_array_equal(result.cost, [[1.0, 1.0]])
    swapped = project_eva_power(np.array([[60.0, 40.0]]), low[:, ::-1], high[:, ::-1], np.array([150.0]), 0.0, 200.0)
    np.testing.assert_allclose(swapped.power_kw[:, ::-1], result.power_kw)


def test_must_charge_beats_the_transformer():
    result = project_eva_power(np.array([[0.0]]), np.array([[80.0]]), np.array([[100.0]]), np.array([150.0]), 0.0, 200.0)
    assert result.power_kw[0, 0] == 80.0 and result.grid_infeasible[0]
    assert result.cost[0, 0] == 1.0  # the proposal 0 was below the EVA's interval


def test_forced_overload_costs_the_eva_that_charges_even_at_its_bound():
    # EVA 0 proposes exactly its forced minimum 80 kW; EVA 1 idles at 0. Load 150 + 80 > 200.
    result = project_eva_power(np.array([[80.0, 0.0]]), np.array([[80.0, -10.0]]), np.array([[100.0, 10.0]]),
                               np.array([150.0]), 0.0, 200.0)
    assert result.grid_infeasible[0]
    np.testing.assert_allclose(result.power_kw, [[80.0, -10.0]])  # EVA 1 was cut to its lower bound
    np.testing.assert_array_equal(result.cost, [[1.0, 1.0]])


def test_tie_line_minimum_reduces_discharge():
    result = project_eva_power(np.array([[-50.0]]), np.array([[-60.0]]), np.array([[10.0]]), np.array([30.0]), 0.0, 1e9)
    assert result.power_kw[0, 0] == pytest.approx(-30.0) and result.cost[0, 0] == 1.0


@st.composite
def fleets(draw):
    n = draw(st.integers(1, 25))
    n_slots = draw(st.integers(2, 12))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    arrival = rng.integers(0, n_slots, n)
    departure = np.minimum(arrival + rng.integers(1, n_slots + 1, n), n_slots)
    full = np.ones(n)
    fleet = Fleet(
        ev_id=np.arange(n), eva_index=rng.integers(0, 3, n),
        arrival_slot=arrival, departure_slot=departure,
        soc_arrival=rng.uniform(0.2, 0.8, n), soc_departure_target=rng.uniform(0.3, 0.9, n),
        capacity_kwh=rng.uniform(10, 80, n), p_charge_max_kw=rng.uniform(1, 11, n),
        p_discharge_max_kw=rng.uniform(0, 11, n), soc_min=full * 0.2, soc_max=full * 0.9,
    )
    eta_c, eta_d = rng.uniform(0.85, 1.0, 2)
    return fleet, TimeAxis(n_slots=n_slots), float(eta_c), float(eta_d), rng


@settings(max_examples=60, deadline=None)
@given(fleets(), st.sampled_from(["uniform", "wild", "nan"]))
def test_any_projected_sequence_keeps_every_ev_feasible(case, proposal_kind):
    fleet, time, eta_c, eta_d, rng = case
    n_eva = 3
    e_min, e_max = energy_envelopes_kwh(fleet, time, eta_c, eta_d)
    one_hot = (fleet.eva_index[:, None] == np.arange(n_eva)).astype(float)
    energy = fleet.soc_arrival * fleet.capacity_kwh
    exogenous = rng.uniform(0, 200, time.n_slots)
    for k in range(time.n_slots):
        plugged = (k >= fleet.arrival_slot) & (k < fleet.departure_slot)
        args = (energy[None], e_min[None, :, k + 1], e_max[None, :, k + 1], fleet.p_charge_max_kw[None],
                fleet.p_discharge_max_kw[None], plugged[None])
        low, high = ev_power_bounds_kw(*args, eta_c, eta_d, time.slot_hours)
        eva_low, eva_high = eva_power_interval_kw(low, high, one_hot)
        proposal = {"uniform": rng.uniform(-100, 100, (1, n_eva)),
                    "wild": rng.choice([-1e6, 1e6, 0.0], (1, n_eva)),
                    "nan": np.where(rng.uniform(size=(1, n_eva)) < 0.5, np.nan, 20.0)}[proposal_kind]
        projection = project_eva_power(proposal, eva_low, eva_high, exogenous[k:k + 1], 0.0, 150.0)
        assert np.all(np.isfinite(projection.power_kw))
        assert np.all(projection.power_kw >= eva_low - 1e-9) and np.all(projection.power_kw <= eva_high + 1e-9)
        allocation = allocate_grouped(projection.power_kw, fleet.eva_index, *args, eta_c, eta_d, time.slot_hours)
        np.testing.assert_allclose(allocation.delivered_kw, projection.power_kw, atol=1e-6)
        power = allocation.power_kw[0]
        assert np.all(power <= fleet.p_charge_max_kw + 1e-9) and np.all(power >= -fleet.p_discharge_max_kw - 1e-9)
        assert np.all(power[~plugged] == 0.0)
        energy = apply_power_kwh(energy, power, time.slot_hours, eta_c, eta_d)
        inside = plugged
        assert np.all(energy[inside] >= e_min[inside, k + 1] - 1e-6)
        assert np.all(energy[inside] <= e_max[inside, k + 1] + 1e-6)
        assert np.all(energy[inside] >= fleet.soc_min[inside] * fleet.capacity_kwh[inside] - 1e-6)
        assert np.all(energy[inside] <= fleet.soc_max[inside] * fleet.capacity_kwh[inside] + 1e-6)
    unreachable = {u.ev_id for u in unreachable_targets(fleet, time, eta_c)}
    reachable = ~np.isin(fleet.ev_id, list(unreachable))
    target = fleet.soc_departure_target * fleet.capacity_kwh
    assert np.all(energy[reachable] >= target[reachable] - 1e-6)
