"""The vectorised ageing (age_over_trajectory over all EVs at once) and SOP against the per-EV
reference implementation they replaced, kept here verbatim: results must be bit-identical."""

import numpy as np
import pytest
import rainflow
from hypothesis import given, settings
from hypothesis import strategies as st

from v2g_ros.core.battery import (
    AgingState,
    BatteryParams,
    ResidueRows,
    age_over_trajectory,
    initial_aging_state,
    rainflow_rows,
    sop_limits_kw,
)

PARAMS = BatteryParams()


# ---------------------------------------------------------------- reference (the per-EV loop it replaced)
def reference_count_full_cycles(reversal_points):
    stack, ranges, means = [], [], []
    for point in reversal_points:
        stack.append(float(point))
        while len(stack) >= 4:
            a, b, c, d = stack[-4:]
            inner = abs(b - c)
            if inner <= abs(a - b) and inner <= abs(c - d):
                ranges.append(inner)
                means.append(0.5 * (b + c))
                del stack[-3:-1]
            else:
                break
    return np.asarray(ranges), np.asarray(means), np.asarray(stack)


def reference_mean_c_rate(rates, reference):
    positive = np.where(rates > 0, rates, 0.0)
    count = np.count_nonzero(positive, axis=-1)
    return np.where(count > 0, positive.sum(axis=-1) / np.maximum(count, 1), reference)


def reference_age_over_trajectory(soc_trajectory, w, soc_average, soc_swing, residue, params, dt_h=1.0):
    """Returns (soh, w, soc_average, soc_swing, residue list) as the per-EV implementation did."""
    soc_trajectory = np.asarray(soc_trajectory, dtype=float)
    n_ev = soc_trajectory.shape[0]
    c_rate = np.nan_to_num(np.diff(soc_trajectory, axis=1) / dt_h, nan=0.0)
    charge_rate = reference_mean_c_rate(c_rate, params.reference_c_rate)
    discharge_rate = reference_mean_c_rate(-c_rate, params.reference_c_rate)
    current_factor = ((discharge_rate / params.reference_c_rate) ** params.discharge_rate_exponent_gamma1
                      * (charge_rate / params.reference_c_rate) ** params.charge_rate_exponent_gamma2)
    efc_per_depth = params.cycle_constant_m1 * current_factor / params.cycle_life_h
    closed_ev, closed_range, closed_mean = [], [], []
    open_ev, open_range, open_mean = [], [], []
    residues = []
    for n, row in enumerate(soc_trajectory.tolist()):
        series = residue[n].tolist() + [value for value in row if value == value]
        reversal_points = [value for _, value in rainflow.reversals(series)] if len(series) > 1 else series
        ranges, means, left = reference_count_full_cycles(reversal_points)
        closed_ev += [n] * ranges.size
        closed_range += ranges.tolist()
        closed_mean += means.tolist()
        open_ev += [n] * max(left.size - 1, 0)
        open_range += np.abs(np.diff(left)).tolist()
        open_mean += (0.5 * (left[1:] + left[:-1])).tolist()
        residues.append(left)

    def efc_sums(ev, depth, mean, weight):
        ev, depth, mean = np.asarray(ev, dtype=int), np.asarray(depth, dtype=float), np.asarray(mean, dtype=float)
        efc = weight * efc_per_depth[ev] * depth**params.dod_exponent_kappa
        return tuple(np.bincount(ev, weights=values, minlength=n_ev) for values in (efc, efc * mean, efc * depth))

    w_new, average_new, swing_new = efc_sums(closed_ev, closed_range, closed_mean, 1.0)
    w_open, open_average, open_swing = efc_sums(open_ev, open_range, open_mean, 0.5)
    w_closed = w + w_new
    weighted_average = w * soc_average + average_new
    weighted_swing = w * soc_swing + swing_new
    new_average = np.divide(weighted_average, w_closed, out=soc_average.copy(), where=w_closed > 0)
    new_swing = np.divide(weighted_swing, w_closed, out=soc_swing.copy(), where=w_closed > 0)
    w_total = w_closed + w_open
    safe_total = np.where(w_total > 0, w_total, 1.0)
    average = np.where(w_total > 0, (weighted_average + open_average) / safe_total, new_average)
    swing = np.where(w_total > 0, (weighted_swing + open_swing) / safe_total, new_swing)
    fade = 3.25 * average * (1.0 + 3.25 * swing - 2.25 * swing**2)
    soh = 100.0 - fade * (w_total / 100.0) ** 0.453
    return soh, w_closed, new_average, new_swing, residues


def reference_sop_limits_kw(soc, capacity_kwh, params, horizon_h, soc_min, soc_max):
    q_ah = params.cell_capacity_ah
    soc_limit = (np.maximum(q_ah * (soc - soc_min) / horizon_h, 0.0), np.maximum(q_ah * (soc_max - soc) / horizon_h, 0.0))
    uoc_v = np.interp(soc, params.ocv_soc, params.ocv_voltage_v)
    table_soc = np.asarray(params.ocv_soc)
    slopes = np.diff(params.ocv_voltage_v) / np.diff(table_soc)
    slope = slopes[np.clip(np.searchsorted(table_soc, soc, side="right") - 1, 0, slopes.size - 1)]
    resistance_ohm = params.cell_r0_ohm + horizon_h / q_ah * slope
    voltage_limit = (np.maximum((uoc_v - params.cell_voltage_min_v) / resistance_ohm, 0.0),
                     np.maximum((params.cell_voltage_max_v - uoc_v) / resistance_ohm, 0.0))
    design_limit = (np.full_like(soc, params.cell_discharge_current_max_a), np.full_like(soc, params.cell_charge_current_max_a))
    limits = (soc_limit, voltage_limit, design_limit)
    discharge_a = np.minimum.reduce([limit[0] for limit in limits])
    charge_a = np.minimum.reduce([limit[1] for limit in limits])
    cell_kwh = params.cell_nominal_voltage_v * params.cell_capacity_ah / 1000.0
    cells = params.cells_in_series * (np.asarray(capacity_kwh, dtype=float) / (params.cells_in_series * cell_kwh))
    charge_kw = cells * (uoc_v + charge_a * params.cell_r0_ohm) * charge_a / 1000.0
    discharge_kw = cells * np.maximum(uoc_v - discharge_a * params.cell_r0_ohm, 0.0) * discharge_a / 1000.0
    return charge_kw, discharge_kw


# ---------------------------------------------------------------- helpers
def random_days(rng, n_ev, n_points):
    """SOC rows with plateaus (repeated values), NaN gaps, flat rows and rows of 0-3 finite points."""
    steps = rng.choice([-0.15, -0.05, 0.0, 0.0, 0.05, 0.1, 0.2], (n_ev, n_points))
    soc = np.round(np.clip(0.5 + np.cumsum(steps, axis=1), 0.0, 1.0), 2)
    soc[rng.random(soc.shape) < 0.25] = np.nan
    if n_ev >= 6 and n_points >= 3:
        soc[0] = np.nan  # nothing today
        soc[1, 1:] = np.nan  # one point
        soc[2, 2:] = np.nan  # two points: rainflow.reversals keeps only the first
        soc[3, :] = 0.6  # flat
        soc[4, 3:] = np.nan  # three points
        soc[5] = rng.uniform(0.0, 1.0, n_points)  # no repeats
    return soc


def assert_same(state, soh, reference):
    ref_soh, ref_w, ref_average, ref_swing, ref_residue = reference
    assert np.array_equal(soh, ref_soh)
    assert np.array_equal(state.equivalent_full_cycles, ref_w)
    assert np.array_equal(state.soc_average, ref_average)
    assert np.array_equal(state.soc_swing, ref_swing)
    assert len(state.residue) == len(ref_residue)
    for mine, theirs in zip(state.residue, ref_residue):
        assert np.array_equal(mine, theirs)


# ---------------------------------------------------------------- tests
@pytest.mark.parametrize("seed", range(4))
def test_ten_days_with_carried_residue_equal_the_per_ev_reference_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    params = BatteryParams() if seed % 2 else BatteryParams.from_dict({"dod_exponent_kappa": 1.3})
    n_ev = 300
    state = initial_aging_state(n_ev, params)
    w, average, swing = (state.equivalent_full_cycles.copy(), state.soc_average.copy(), state.soc_swing.copy())
    residue = [np.empty(0)] * n_ev
    for _ in range(10):
        day = random_days(rng, n_ev, int(rng.integers(3, 25)))
        soh, state = age_over_trajectory(day, state, params, dt_h=0.5)
        reference = reference_age_over_trajectory(day, w, average, swing, residue, params, dt_h=0.5)
        assert_same(state, soh, reference)
        _, w, average, swing, residue = reference
    assert max(len(r) for r in state.residue) > 4  # the carry-over was exercised


def test_env_sized_day_equals_reference():
    rng = np.random.default_rng(11)
    day = np.clip(0.5 + np.cumsum(rng.uniform(-0.1, 0.15, (2545, 21)), axis=1), 0.2, 0.9)
    day[rng.random(day.shape) < 0.1] = np.nan
    state = initial_aging_state(2545, PARAMS)
    soh, new_state = age_over_trajectory(day, state, PARAMS)
    assert_same(new_state, soh, reference_age_over_trajectory(
        day, state.equivalent_full_cycles, state.soc_average, state.soc_swing, [np.empty(0)] * 2545, PARAMS))


def test_a_state_with_a_tuple_residue_gives_the_same_result():
    rng = np.random.default_rng(5)
    _, state = age_over_trajectory(random_days(rng, 40, 12), initial_aging_state(40, PARAMS), PARAMS)
    as_tuple = AgingState(state.equivalent_full_cycles, state.soc_average, state.soc_swing,
                          tuple(np.array(r) for r in state.residue))
    day = random_days(rng, 40, 9)
    soh_rows, rows = age_over_trajectory(day, state, PARAMS)
    soh_tuple, from_tuple = age_over_trajectory(day, as_tuple, PARAMS)
    assert np.array_equal(soh_rows, soh_tuple)
    for a, b in zip(rows.residue, from_tuple.residue):
        assert np.array_equal(a, b)


def test_residue_rows_reads_like_a_tuple_of_arrays():
    rows = ResidueRows.from_rows([np.array([0.2, 0.8]), np.empty(0), np.array([0.5])])
    assert len(rows) == 3
    assert [r.tolist() for r in rows] == [[0.2, 0.8], [], [0.5]]
    assert rows[-1].tolist() == [0.5] and [r.tolist() for r in rows[:2]] == [[0.2, 0.8], []]
    with pytest.raises(ValueError, match="ResidueRows"):
        ResidueRows(np.zeros((2, 3)), np.zeros(3))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(st.one_of(st.sampled_from([0.0, 0.3, 0.5, 0.7, 1.0, float("nan")]),
                                   st.floats(0.0, 1.0)), min_size=0, max_size=14), min_size=1, max_size=6))
def test_property_rainflow_rows_equals_rainflow_reversals_then_count_full_cycles(rows):
    width = max(len(r) for r in rows)
    series = np.full((len(rows), width), np.nan)
    for n, row in enumerate(rows):
        series[n, :len(row)] = row
    cycle_row, ranges, means, residue = rainflow_rows(series)
    for n, row in enumerate(rows):
        finite = [v for v in row if v == v]
        points = [v for _, v in rainflow.reversals(finite)] if len(finite) > 1 else finite
        ref_ranges, ref_means, ref_residue = reference_count_full_cycles(points)
        assert np.array_equal(ranges[cycle_row == n], ref_ranges)
        assert np.array_equal(means[cycle_row == n], ref_means)
        assert np.array_equal(residue[n], ref_residue)


def test_sop_limits_equal_the_reference_bit_for_bit():
    rng = np.random.default_rng(3)
    soc = rng.uniform(0.0, 1.0, (5, 509))
    soc[0, :8] = [0.0, 1.0, 0.0033, 0.2972, 0.9833, 0.995, 1e-12, 1.0 - 1e-12]  # table breakpoints and ends
    capacity, soc_min, soc_max = rng.uniform(20, 80, soc.shape), rng.uniform(0, 0.3, soc.shape), rng.uniform(0.7, 1, soc.shape)
    for horizon_h in (1.0, 0.25):
        mine = sop_limits_kw(soc, capacity, PARAMS, horizon_h, soc_min, soc_max)
        reference = reference_sop_limits_kw(soc, capacity, PARAMS, horizon_h, soc_min, soc_max)
        assert all(np.array_equal(a, b) for a, b in zip(mine, reference))


def reference_mean_c_rates(soc_trajectory, dt_h, reference):
    c_rate = np.diff(soc_trajectory, axis=1) / dt_h
    c_rate[np.isnan(c_rate)] = 0.0
    return reference_mean_c_rate(c_rate, reference), reference_mean_c_rate(-c_rate, reference)


@pytest.mark.parametrize("n_points", [0, 1, 2, 3, 8, 9, 17, 21, 40, 130])
def test_mean_c_rates_equal_the_diff_formula_bit_for_bit(n_points):
    from v2g_ros.core.battery import _mean_c_rates

    rng = np.random.default_rng(n_points)
    soc = random_days(rng, 50, n_points) if n_points else np.empty((50, 0))
    for dt_h in (1.0, 0.25, 1.0 / 3.0):
        mine = _mean_c_rates(soc, dt_h, 0.5)
        expected = reference_mean_c_rates(soc, dt_h, 0.5) if n_points else (np.full(50, 0.5), np.full(50, 0.5))
        assert all(np.array_equal(a, b) for a, b in zip(mine, expected))
    # a non-contiguous trajectory (a column slice) gives the same
    if n_points > 2:
        assert all(np.array_equal(a, b) for a, b in zip(_mean_c_rates(soc[:, 1:], 1.0, 0.5),
                                                        reference_mean_c_rates(soc[:, 1:], 1.0, 0.5)))


def test_ocv_lookup_equals_np_interp_and_the_segment_slope_everywhere():
    from v2g_ros.core.battery import _ocv_and_resistance, ocv_slope_v

    rng = np.random.default_rng(8)
    table = np.asarray(PARAMS.ocv_soc)
    soc = np.concatenate([rng.uniform(-0.2, 1.2, 20000), table, np.nextafter(table, 2.0), np.nextafter(table, -1.0),
                          [np.nan, np.inf, -np.inf, -0.0]])
    flat_top = BatteryParams.from_dict({"ocv_soc": [0.0, 0.5, 1.0], "ocv_voltage_v": [3.0, 3.3, 3.3]})
    for params in (PARAMS, flat_top):
        for horizon_h in (1.0, 0.25):
            uoc_v, resistance_ohm = _ocv_and_resistance(soc, params, horizon_h)
            assert np.array_equal(uoc_v, np.interp(soc, params.ocv_soc, params.ocv_voltage_v), equal_nan=True)
            expected = params.cell_r0_ohm + horizon_h / params.cell_capacity_ah * ocv_slope_v(soc, params)
            assert np.array_equal(resistance_ohm, expected)
    scalar_uoc, _ = _ocv_and_resistance(np.asarray(0.5), PARAMS, 1.0)
    assert scalar_uoc == np.interp(0.5, PARAMS.ocv_soc, PARAMS.ocv_voltage_v)


def test_sop_outside_the_table_and_nan_equal_the_reference():
    soc = np.array([-0.3, -0.0, 1.0, 1.4, np.nan, np.inf, -np.inf, 0.5])
    with np.errstate(invalid="ignore"):
        mine = sop_limits_kw(soc, 24.0, PARAMS, 1.0, 0.2, 0.9)
        reference = reference_sop_limits_kw(soc, 24.0, PARAMS, 1.0, 0.2, 0.9)
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(mine, reference))


def test_trajectory_check_skips_nan_and_infinite_values_but_rejects_finite_ones_outside_0_1():
    state = initial_aging_state(2, PARAMS)
    ok = np.array([[np.nan, 0.5, np.inf], [0.2, np.nan, 0.9]])
    with np.errstate(invalid="ignore"):
        age_over_trajectory(ok, state, PARAMS)  # as before: only finite values are checked
    for bad_value in (-0.1, 1.0 + 1e-12):
        bad = ok.copy()
        bad[1, 1] = bad_value
        with pytest.raises(ValueError, match=r"must lie in \[0, 1\]"):
            age_over_trajectory(bad, state, PARAMS)
