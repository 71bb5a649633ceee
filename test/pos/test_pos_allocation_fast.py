"""allocate_grouped after the speed-up against the implementation it replaced (kept verbatim below
as the reference): every field bit-identical on random fleets, groupings, broadcasts and setpoints."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from v2g_ros.core.envelopes import ev_power_bounds_kw
from v2g_ros.core.pos.allocation import allocate_grouped

_PADDING_BREAKPOINT = 2.0
FIELDS = ("power_kw", "delivered_kw", "tracking_error_kw", "feasible_low_kw", "feasible_high_kw", "zeta", "charging")


def reference_allocate_grouped(
    setpoint_kw: np.ndarray,
    group_index: np.ndarray,
    energy_kwh: np.ndarray,
    e_min_next_kwh: np.ndarray,
    e_max_next_kwh: np.ndarray,
    p_charge_max_kw: np.ndarray,
    p_discharge_max_kw: np.ndarray,
    plugged: np.ndarray,
    eta_charge: float,
    eta_discharge: float,
    dt_h: float,
    segment_clamp: bool = True,
) -> dict:
    """The implementation before the speed-up, verbatim (fields of GroupedAllocation as a dict), plus
    the later segment clamp of zeta (segment_clamp=False: without it, as first written): without the
    clamp the property test fails on the rare draws where the remaining rate cancels."""
    setpoint_kw = np.asarray(setpoint_kw, dtype=float)
    group_index = np.asarray(group_index, dtype=np.int64)
    if setpoint_kw.ndim != 2:
        raise ValueError(f"setpoint_kw must have shape (B, G); got shape {setpoint_kw.shape}")
    n_days, n_groups = setpoint_kw.shape
    n_ev = group_index.shape[0]
    if n_ev and (group_index.min() < 0 or group_index.max() >= n_groups):
        raise ValueError(
            f"group_index must lie in [0, {n_groups}) for setpoint_kw of shape {setpoint_kw.shape};"
            f" got values in [{group_index.min()}, {group_index.max()}]"
        )
    def per_ev(values, dtype) -> np.ndarray:
        values = np.asarray(values, dtype=dtype)
        return values if values.shape == (n_days, n_ev) else np.broadcast_to(values, (n_days, n_ev))

    energy, e_min_next, e_max_next, p_charge_max, p_discharge_max = (
        per_ev(a, float) for a in (energy_kwh, e_min_next_kwh, e_max_next_kwh, p_charge_max_kw, p_discharge_max_kw))
    plugged = per_ev(plugged, bool)
    if n_ev == 0:  # as for an EVA without EVs below: nothing delivered, zeta 1 unless the setpoint is 0
        zeros = np.zeros((n_days, n_groups))
        return dict(power_kw=np.zeros((n_days, 0)), delivered_kw=zeros, tracking_error_kw=setpoint_kw.copy(),
                    feasible_low_kw=zeros, feasible_high_kw=zeros.copy(), zeta=np.where(setpoint_kw == 0, 0.0, 1.0),
                    charging=setpoint_kw >= 0)

    low, high = ev_power_bounds_kw(energy, e_min_next, e_max_next, p_charge_max, p_discharge_max,
                                   plugged, eta_charge, eta_discharge, dt_h)
    # The same envelope without SOP limits gives the power of the full energy headroom (eq. 18).
    infinite = np.full_like(energy, np.inf)
    envelope_low, envelope_high = ev_power_bounds_kw(energy, e_min_next, e_max_next, infinite, infinite,
                                                     plugged, eta_charge, eta_discharge, dt_h)
    zero_power = np.minimum(np.maximum(low, 0.0), high)  # clip(0, low, high)

    # Padded layout (B, G, n_max): EV j of group g sits at [:, g, j] in its original order.
    single_group = n_groups == 1  # the layout is then the per-EV array itself: a view, no copy
    if single_group:
        n_max = n_ev
    else:
        order = np.argsort(group_index, kind="stable")
        counts = np.bincount(group_index, minlength=n_groups)
        n_max = int(counts.max())
        slot_in_group = np.arange(n_ev) - np.repeat(np.cumsum(counts) - counts, counts)
        rows, cols = group_index[order], slot_in_group

    def padded(values: np.ndarray) -> np.ndarray:
        if single_group:
            return values[:, None, :]
        out = np.zeros((n_days, n_groups, n_max))
        out[:, rows, cols] = values[:, order]
        return out

    def group_sum(values: np.ndarray) -> np.ndarray:
        # Sequential sum: trailing zero padding leaves it bit-identical to the unpadded sum.
        return np.cumsum(values, axis=-1)[..., -1]

    p0, low_p, high_p = padded(zero_power), padded(low), padded(high)
    sum_p0, feasible_low, feasible_high = group_sum(p0), group_sum(low_p), group_sum(high_p)
    charging = setpoint_kw >= sum_p0

    # Work in the direction of motion: q = +p when charging, -p when discharging, so every EV
    # moves up from q0 along q0 + zeta * rate until it stops at its far bound.
    sign = np.where(charging, 1.0, -1.0)[..., None]
    q0 = sign * p0
    far = np.where(charging[..., None], high_p, -low_p)
    span = far - q0  # >= 0
    rate = np.maximum(np.where(charging[..., None], padded(envelope_high), -padded(envelope_low)) - q0, 0.0)
    # rate >= span always (the envelope bound lies beyond the SOP-capped one); span == 0 where rate == 0.
    breakpoint = np.divide(span, rate, out=np.zeros_like(span), where=rate > 0)
    if not single_group:
        real = np.arange(n_max)[None, :] < counts[:, None]
        breakpoint = np.where(real, breakpoint, _PADDING_BREAKPOINT)

    # Gathers along the last axis through flat indices (np.take_along_axis costs more per call).
    row_offset = (np.arange(n_days * n_groups) * n_max).reshape(n_days, n_groups, 1)
    flat_rows = n_days * n_groups > 1

    def gather(values: np.ndarray, index: np.ndarray) -> np.ndarray:
        return values.reshape(-1)[index + row_offset if flat_rows else index]

    by_breakpoint = np.argsort(breakpoint, axis=-1, kind="stable")
    t_sorted = gather(breakpoint, by_breakpoint)
    span_cum = np.cumsum(gather(span, by_breakpoint), axis=-1)
    rate_cum = np.cumsum(gather(rate, by_breakpoint), axis=-1)
    rate_total = rate_cum[..., -1:]
    # Total motion once the first i+1 EVs (in breakpoint order) have stopped, at zeta = t_sorted[i].
    motion_at_breakpoint = span_cum + t_sorted * (rate_total - rate_cum)

    target = sign[..., 0] * (setpoint_kw - sum_p0)  # >= 0
    reached = motion_at_breakpoint >= target[..., None]
    reachable = reached.any(axis=-1)
    first = np.argmax(reached, axis=-1)[..., None]
    previous = np.maximum(first - 1, 0)
    stopped_span = np.where(first > 0, gather(span_cum, previous), 0.0)[..., 0]
    moving_rate = np.where(first > 0, rate_total - gather(rate_cum, previous), rate_total)[..., 0]
    zeta = np.divide(target - stopped_span, moving_rate, out=np.zeros_like(target), where=moving_rate > 0)
    if segment_clamp:  # the later fix (commit 1ab5c2a): zeta held inside its segment of breakpoints
        segment_low = np.where(first > 0, gather(t_sorted, previous), 0.0)[..., 0]
        zeta = np.minimum(np.maximum(zeta, segment_low), gather(t_sorted, first)[..., 0])
    zeta = np.where(reachable, np.minimum(np.maximum(zeta, 0.0), 1.0), 1.0)

    q = np.minimum(q0 + zeta[..., None] * rate, far)
    q = np.where(reachable[..., None], q, far)  # infeasible: every EV at its far bound
    power_padded = sign * q
    delivered = group_sum(power_padded)

    if single_group:
        power = power_padded[:, 0, :]
    else:
        power = np.zeros((n_days, n_ev))
        power[:, order] = power_padded[:, rows, cols]
    return dict(
        power_kw=power,
        delivered_kw=delivered,
        tracking_error_kw=setpoint_kw - delivered,
        feasible_low_kw=feasible_low,
        feasible_high_kw=feasible_high,
        zeta=zeta,
        charging=charging,
    )


def assert_bit_identical(setpoint, group_index, per_ev, eta_c, eta_d, dt_h=1.0):
    mine = allocate_grouped(setpoint, group_index, *per_ev, eta_c, eta_d, dt_h)
    reference = reference_allocate_grouped(setpoint, group_index, *per_ev, eta_c, eta_d, dt_h)
    for field in FIELDS:
        assert np.array_equal(getattr(mine, field), reference[field]), field


def default_like_fleet(rng, n_days, n_ev, plugged_share=0.85):
    energy = rng.uniform(0.2, 0.9, (n_days, n_ev)) * 24.0
    e_min = np.maximum(energy - rng.uniform(-2.0, 8.0, (n_days, n_ev)), 0.2 * 24.0)  # some must charge
    e_max = np.maximum(np.minimum(energy + rng.uniform(-1.0, 8.0, (n_days, n_ev)), 0.9 * 24.0), e_min)  # some must discharge
    p_ch = rng.choice([3.7, 6.0, 11.0], (n_days, n_ev))
    p_dis = np.where(rng.random((n_days, n_ev)) < 0.1, 0.0, p_ch)
    plugged = rng.random((n_days, n_ev)) < plugged_share
    energy[~plugged] = np.nan  # unplugged EVs may carry NaN
    return energy, e_min, e_max, p_ch, p_dis, plugged


@pytest.mark.parametrize("seed", range(6))
def test_env_sized_steps_are_bit_identical_for_sorted_and_shuffled_groups(seed):
    rng = np.random.default_rng(seed)
    n_days, sizes = 5, [128, 127, 127, 127]
    group_index = np.repeat(np.arange(4), sizes)
    if seed % 2:
        group_index = rng.permutation(group_index)
    per_ev = default_like_fleet(rng, n_days, group_index.size)
    low, high = ev_power_bounds_kw(*per_ev, 0.95, 0.93, 1.0)
    groups = np.arange(4)[:, None] == group_index[None, :]
    sum_low, sum_high = low @ groups.T, high @ groups.T
    # feasible interior, exact bounds, zero, and infeasible on both sides
    for where in (rng.uniform(0, 1, (n_days, 4)), np.zeros((n_days, 4)), np.ones((n_days, 4)),
                  rng.uniform(-0.5, 1.5, (n_days, 4))):
        assert_bit_identical(sum_low + where * (sum_high - sum_low), group_index, per_ev, 0.95, 0.93)
    assert_bit_identical(np.zeros((n_days, 4)), group_index, per_ev, 0.95, 0.93)


def test_single_group_broadcast_inputs_and_an_empty_group_are_bit_identical():
    rng = np.random.default_rng(9)
    per_ev = [a[0] for a in default_like_fleet(rng, 1, 60)]
    assert_bit_identical(rng.uniform(-100, 100, (3, 1)), np.zeros(60, dtype=np.int64), per_ev, 0.9, 1.0, 0.5)
    group_index = rng.choice([0, 2], 60)  # group 1 has no EV
    assert_bit_identical(rng.uniform(-100, 100, (3, 3)), group_index, per_ev, 0.9, 1.0, 0.5)
    assert_bit_identical(np.zeros((2, 2)), np.zeros(0, dtype=np.int64), [np.zeros((2, 0))] * 5 + [np.zeros((2, 0), bool)],
                         0.9, 0.9)


def test_a_bad_group_index_is_still_rejected():
    with pytest.raises(ValueError, match="group_index"):
        allocate_grouped(np.zeros((1, 2)), np.array([0, 2]), *(np.ones((1, 2)),) * 5, np.ones((1, 2), bool), 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="group_index"):
        allocate_grouped(np.zeros((1, 1)), np.array([0, -1]), *(np.ones((1, 2)),) * 5, np.ones((1, 2), bool), 1.0, 1.0, 1.0)


@st.composite
def tied_case(draw):
    """Small fleets drawn from few values, so breakpoints tie often (the stable order matters)."""
    n_days, n_groups, n_ev = draw(st.integers(1, 3)), draw(st.integers(1, 4)), draw(st.integers(1, 16))

    def pick(values):
        drawn = draw(st.lists(st.sampled_from(values), min_size=n_days * n_ev, max_size=n_days * n_ev))
        return np.array(drawn).reshape(n_days, n_ev)

    energy = pick([6.0, 10.0, 12.0, 18.0])
    e_min = np.minimum(energy + pick([-6.0, -3.0, 0.0, 2.0]), 20.0)
    e_max = np.maximum(energy + pick([-1.0, 0.0, 3.0, 6.0, 12.0]), e_min)
    p_ch, p_dis = pick([0.0, 3.0, 6.0, 11.0]), pick([0.0, 3.0, 6.0])
    plugged = pick([True, True, False])
    group_index = np.array(draw(st.lists(st.integers(0, n_groups - 1), min_size=n_ev, max_size=n_ev)), dtype=np.int64)
    setpoint = np.array(draw(st.lists(st.sampled_from([-30.0, -6.0, 0.0, 3.0, 7.5, 40.0]) | st.floats(-60, 60),
                                      min_size=n_days * n_groups, max_size=n_days * n_groups))).reshape(n_days, n_groups)
    return setpoint, group_index, (energy, e_min, e_max, p_ch, p_dis, plugged), draw(st.sampled_from([1.0, 0.95, 0.9]))


@settings(max_examples=300, deadline=None)
@given(tied_case())
def test_property_bit_identical_to_the_reference_with_ties(case):
    setpoint, group_index, per_ev, eta = case
    assert_bit_identical(setpoint, group_index, per_ev, eta, eta)


def same_bits(mine, reference) -> bool:
    """Equal values and equal signs of zero (np.array_equal alone treats -0.0 == 0.0)."""
    mine, reference = np.asarray(mine), np.asarray(reference)
    return np.array_equal(mine, reference) and np.array_equal(np.signbit(mine), np.signbit(reference))


@pytest.mark.parametrize("seed", range(4))
def test_from_intervals_equals_allocate_grouped_and_may_skip_the_feasible_sums(seed):
    from v2g_ros.core.envelopes import ev_power_intervals_kw
    from v2g_ros.core.pos.allocation import allocate_grouped_from_intervals

    rng = np.random.default_rng(100 + seed)
    energy, e_min, e_max, p_ch, p_dis, plugged = default_like_fleet(rng, 5, 509)
    group_index = np.repeat(np.arange(4), [128, 127, 127, 127]) if seed % 2 else rng.integers(0, 4, 509)
    setpoint = rng.uniform(-600, 600, (5, 4))
    grouped = allocate_grouped(setpoint, group_index, energy, e_min, e_max, p_ch, p_dis, plugged, 0.95, 0.92, 1.0)
    intervals = ev_power_intervals_kw(energy, np.stack((e_min, e_max)), p_ch, p_dis, plugged, 0.95, 0.92, 1.0)
    full = allocate_grouped_from_intervals(setpoint, group_index, intervals)
    lean = allocate_grouped_from_intervals(setpoint, group_index, intervals, feasible_sums=False)
    for field in FIELDS:
        assert same_bits(getattr(full, field), getattr(grouped, field)), field
        if field.startswith("feasible"):
            assert getattr(lean, field) is None
        else:
            assert same_bits(getattr(lean, field), getattr(grouped, field)), field


@pytest.mark.parametrize("setpoint_kw", [0.0, -0.0])
def test_nothing_plugged_in_and_nothing_asked_gives_the_reference_zeros(setpoint_kw):
    rng = np.random.default_rng(5)
    energy, e_min, e_max, p_ch, p_dis, _ = default_like_fleet(rng, 3, 40)
    per_ev = (energy, e_min, e_max, p_ch, p_dis, np.zeros((3, 40), dtype=bool))
    group_index = rng.integers(0, 2, 40)
    setpoint = np.full((3, 2), setpoint_kw)
    mine = allocate_grouped(setpoint, group_index, *per_ev, 0.95, 0.95, 1.0)
    reference = reference_allocate_grouped(setpoint, group_index, *per_ev, 0.95, 0.95, 1.0)
    for field in FIELDS:
        assert same_bits(getattr(mine, field), reference[field]), field


def test_a_remaining_rate_that_cancels_still_delivers_the_feasible_setpoint():
    """A discharging EVA asked for exactly its feasible low (the safety layer's clip): the last EV to
    stop has a rate ~1e-15 kW beside a ~20 kW total, so total - prefix cancels to 0. The reference
    then took zeta = 0 and left every EV at p0 (3.69 kW delivered for -5.34 kW asked); zeta is now
    held in its segment of breakpoints. Inputs from a failing hypothesis case of test_safety_core."""
    def values(*hex_floats):
        return np.array([float.fromhex(h) for h in hex_floats])

    energy = values("0x1.afc4f3e9192c1p+4", "0x1.935c8333ae1c0p+2", "0x1.7fc291d4802e7p+4", "0x1.37686636727adp+5",
                    "0x1.2fd1c35640003p+3", "0x1.2f8ade72ab586p+3", "0x1.8c092331b8881p+4", "0x1.d03f9a95f0284p+3")
    e_min_next = values("0x1.0fe27ed1d9dc6p+4", "0x1.2d49d41798c47p+3", "nan", "0x1.9e26931d6e9afp+4", "nan",
                        "0x1.2f8ade72ab585p+3", "nan", "0x1.d4190aba76b8ep+3")
    e_max_next = values("0x1.097f302000ea0p+5", "0x1.cab899de2c03ep+3", "nan", "0x1.3d18132abaa87p+5", "nan",
                        "0x1.29adf8d7eb716p+5", "nan", "0x1.96767572b278ap+5")
    p_charge = values("0x1.c50b83d77e3cep+2", "0x1.c6cba68105b8cp+1", "0x1.6ba3e57ea7c95p+2", "0x1.b030d3f984cccp+2",
                      "0x1.11fe7d587ef8ep+2", "0x1.a4861004c47a8p+1", "0x1.4311ca2f49c16p+3", "0x1.164d0da850f82p+2")
    p_discharge = values("0x1.172a968f1fcc0p+3", "0x1.452737e2cbee7p+3", "0x1.0e102c866d127p+3", "0x1.3db5cb53020c8p-2",
                         "0x1.dae2a99cbf910p+2", "0x1.42ddfeca8a95cp+3", "0x1.75cfc5cdf34c8p+2", "0x1.44a20d4127605p+3")
    plugged = np.array([True, True, False, True, False, True, False, True])
    eta_charge, eta_discharge = float.fromhex("0x1.c08bb41bf4e76p-1"), float.fromhex("0x1.befd12d4ec93cp-1")
    per_ev = (energy, e_min_next, e_max_next, p_charge, p_discharge, plugged)
    low, _ = ev_power_bounds_kw(*per_ev, eta_charge, eta_discharge, 1.0)
    setpoint = float.fromhex("-0x1.56010612a463fp+2")  # = the sum of low, as the safety layer clips to it
    assert setpoint == pytest.approx(low.sum(), abs=1e-12)
    result = allocate_grouped(np.array([[setpoint]]), np.zeros(8, dtype=np.int64), *(a[None] for a in per_ev),
                              eta_charge, eta_discharge, 1.0)
    assert result.delivered_kw[0, 0] == pytest.approx(setpoint, abs=1e-9)
    np.testing.assert_allclose(result.power_kw[0], low, atol=1e-9)  # every EV at its lower bound
    reference = reference_allocate_grouped(np.array([[setpoint]]), np.zeros(8, dtype=np.int64), *(a[None] for a in per_ev),
                                           eta_charge, eta_discharge, 1.0, segment_clamp=False)
    assert reference["delivered_kw"][0, 0] > 3.0  # what the clamp fixes
