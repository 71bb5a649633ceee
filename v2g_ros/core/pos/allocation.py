"""PoS-inspired split of an EVA's power setpoint over its EVs (paper Section III-B, eqs. 18-24).

The paper's rule (eqs. 18-19): every plugged-in EV moves the same fraction zeta of its energy
headroom, towards e_max_next when the EVA charges and towards e_min_next when it discharges; each
power is then clipped to the EV's SOP limits (eq. 24). The paper drops the clipped residual; we
hand it to the EVs that still have headroom, again as one common fraction, so the EVA delivers its
setpoint whenever it lies in [sum low_n, sum high_n] (per-EV intervals from
v2g_ros.core.envelopes.ev_power_bounds_kw, the single source of per-EV bounds).

Reading (documented in docs/pos.md):
- An EV may be forced this slot: low_n > 0 (it must charge to stay on its envelope) or high_n < 0
  (it must discharge). The rule therefore starts from the zero-power point
  p0_n = clip(0, low_n, high_n) and moves from p0 towards high_n when the setpoint is at or above
  sum p0 ("the EVA charges"), towards low_n otherwise. With no forced EV, p0 = 0 and this is the
  paper's rule with the sign of the setpoint.
- EV n's unclipped path is p0_n + zeta * r_n, where r_n is the power that would take it from p0_n
  to its envelope bound this slot ignoring the SOP (from ev_power_bounds_kw with infinite power
  limits). Along the path the power never changes sign, so the energy moves by the same fraction
  zeta of its headroom (eq. 18 with eq. 19's efficiency convention of scenario.py).
- Clipping at the SOP (eq. 24) and redistributing the residual over the unclipped EVs by raising
  their common fraction is the same as choosing one zeta for the monotone piecewise-linear total
  S(zeta) = sum_n min(p0_n + zeta r_n, high_n). We solve S(zeta) = setpoint exactly: sort the
  breakpoints zeta_n = (high_n - p0_n) / r_n, find the segment, solve the linear equation there and
  keep zeta inside that segment (rounding in the remaining rate must not move it out).
- Eq. 23's division by Q_n is a units slip: the EVA power is the sum of grid-side powers.
- An infeasible setpoint gets the nearest feasible total (all EVs at high_n, or all at low_n) and
  tracking_error_kw = setpoint_kw - delivered_kw.

All entry points run the same padded (B, G, n_max) computation with sequential (cumsum) sums, so
allocate_eva_power on one EVA's EVs equals that EVA's slice of allocate_grouped bit for bit, and
allocate_grouped_from_intervals (the env's entry: it passes the per-EV intervals of
envelopes.ev_power_intervals_kw it already computed for the safety layer) equals allocate_grouped.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from v2g_ros.core.envelopes import ev_power_intervals_kw

# Breakpoint given to padding slots: above every real breakpoint (all lie in [0, 1]), so padding
# sorts last and leaves every prefix sum of the real EVs unchanged.
_PADDING_BREAKPOINT = 2.0


@dataclass(frozen=True)
class Allocation:
    """One EVA's split for one slot; per-EV arrays have shape (N,)."""

    power_kw: np.ndarray  # grid-side power of each EV, positive = charging
    delivered_kw: float  # sum of power_kw
    tracking_error_kw: float  # setpoint_kw - delivered_kw (0 up to rounding when feasible)
    feasible_low_kw: float  # sum of the per-EV lower bounds
    feasible_high_kw: float  # sum of the per-EV upper bounds
    zeta: float  # common headroom fraction in [0, 1]; the direction is in `charging`
    charging: bool  # True: EVs moved from p0 towards high_n; False: towards low_n


@dataclass(frozen=True)
class GroupedAllocation:
    """Splits for B days x G EVAs at once; per-EV arrays (B, N), per-EVA arrays (B, G)."""

    power_kw: np.ndarray
    delivered_kw: np.ndarray
    tracking_error_kw: np.ndarray
    feasible_low_kw: np.ndarray | None  # None when allocate_grouped_from_intervals was asked to skip them
    feasible_high_kw: np.ndarray | None
    zeta: np.ndarray
    charging: np.ndarray  # bool


def allocate_eva_power(
    setpoint_kw: float,
    energy_kwh: np.ndarray,
    e_min_next_kwh: np.ndarray,
    e_max_next_kwh: np.ndarray,
    p_charge_max_kw: np.ndarray,
    p_discharge_max_kw: np.ndarray,
    plugged: np.ndarray,
    eta_charge: float,
    eta_discharge: float,
    dt_h: float,
) -> Allocation:
    """Split one EVA's setpoint (kW) over its N EVs (1-D arrays of shape (N,)) for one slot."""
    n_ev = np.shape(energy_kwh)[0]
    grouped = allocate_grouped(
        np.array([[setpoint_kw]], dtype=float),
        np.zeros(n_ev, dtype=np.int64),
        *(np.asarray(a)[None, :] for a in (energy_kwh, e_min_next_kwh, e_max_next_kwh,
                                           p_charge_max_kw, p_discharge_max_kw, plugged)),
        eta_charge=eta_charge,
        eta_discharge=eta_discharge,
        dt_h=dt_h,
    )
    return Allocation(
        power_kw=grouped.power_kw[0],
        delivered_kw=float(grouped.delivered_kw[0, 0]),
        tracking_error_kw=float(grouped.tracking_error_kw[0, 0]),
        feasible_low_kw=float(grouped.feasible_low_kw[0, 0]),
        feasible_high_kw=float(grouped.feasible_high_kw[0, 0]),
        zeta=float(grouped.zeta[0, 0]),
        charging=bool(grouped.charging[0, 0]),
    )


@dataclass(frozen=True)
class _PaddedLayout:
    """Where each EV sits in the padded (G, n_max) layout of one group_index (EVs of a group keep
    their original order; padding slots come last in each row), and the sort keys of its rows."""

    n_max: int
    position: np.ndarray | None  # (N,) flat slot of EV n; None for one group (the layout is the identity)
    gather: np.ndarray | None  # (G * n_max,) the EV in each slot (0 for padding, zeroed after the gather)
    padding: np.ndarray | None  # (G * n_max,) bool, True at padding slots
    breakpoint_start: np.ndarray  # (G, n_max): 0 for EVs, _PADDING_BREAKPOINT for padding
    # Sort keys for breakpoints 0 and 1 (the common ties), increasing with the slot and inside the
    # value's gap, so the fast unstable sort keeps those ties in slot order (_sorted_by_breakpoint).
    zero_key: np.ndarray  # (n_max,) slot - n_max: below every breakpoint > 0
    one_key: np.ndarray  # (n_max,) in (1, 2): above every breakpoint < 1, below padding


@functools.lru_cache(maxsize=32)
def _padded_layout(group_bytes: bytes, n_groups: int) -> _PaddedLayout:
    """The padded layout of group_index (cached per group_index and G); raises on a bad group_index."""
    group_index = np.frombuffer(group_bytes, dtype=np.int64)
    if group_index.min() < 0 or group_index.max() >= n_groups:
        raise ValueError(f"group_index must lie in [0, {n_groups}) for setpoint_kw with {n_groups} columns;"
                         f" got values in [{group_index.min()}, {group_index.max()}]")
    n_ev = group_index.size
    counts = np.bincount(group_index, minlength=n_groups)
    n_max = n_ev if n_groups == 1 else int(counts.max())
    slot = np.arange(n_max, dtype=float)
    zero_key, one_key = _read_only(slot - n_max), _read_only(1.0 + (slot + 1.0) / (n_max + 1.0))
    if n_groups == 1:
        return _PaddedLayout(n_ev, None, None, None, _read_only(np.zeros((1, n_ev))), zero_key, one_key)
    order = np.argsort(group_index, kind="stable")
    slot_in_group = np.empty_like(group_index)
    slot_in_group[order] = np.arange(n_ev) - np.repeat(np.cumsum(counts) - counts, counts)
    position = group_index * n_max + slot_in_group
    source = np.full(n_groups * n_max, n_ev, dtype=np.int64)
    source[position] = np.arange(n_ev)
    padding = source == n_ev
    return _PaddedLayout(n_max, _read_only(position), _read_only(np.where(padding, 0, source)), _read_only(padding),
                         _read_only(np.where(padding, _PADDING_BREAKPOINT, 0.0).reshape(n_groups, n_max)),
                         zero_key, one_key)


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


@functools.lru_cache(maxsize=32)
def _row_offset(n_rows: int, n_max: int) -> np.ndarray:
    """(n_rows, 1) start of each padded row in the flattened array: gathers along the last axis go
    through flat indices and np.take (np.take_along_axis and fancy indexing cost more per call)."""
    return _read_only((np.arange(n_rows) * n_max)[:, None])


@functools.lru_cache(maxsize=32)
def _far_row_base(n_rows: int) -> np.ndarray:
    """(2, n_rows) rows of low and envelope_low in the (4 * n_rows, n_max) view of the padded block;
    adding n_rows (charging) gives high and envelope_high."""
    return _read_only(np.arange(n_rows) + np.array([[0], [2 * n_rows]]))


def allocate_grouped(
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
) -> GroupedAllocation:
    """Split setpoint_kw (B, G) over EVs whose EVA is group_index (N,), per-EV arrays (B, N).

    Per-EV arrays may also be (N,) and are then broadcast over B. EVs not plugged in get 0 kW.
    """
    setpoint_kw, group_index = _checked_setpoint(setpoint_kw), np.asarray(group_index, dtype=np.int64)
    if group_index.shape[0] == 0:
        return _no_evs(setpoint_kw)
    layout = _padded_layout(group_index.tobytes(), setpoint_kw.shape[1])  # raises on a bad group_index
    # The same envelope without SOP limits (rows 2-3) gives the power of the full energy headroom (eq. 18).
    energy_kwh, e_min_next_kwh, e_max_next_kwh = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (
        energy_kwh, e_min_next_kwh, e_max_next_kwh)))
    intervals = ev_power_intervals_kw(energy_kwh, np.stack((e_min_next_kwh, e_max_next_kwh)), p_charge_max_kw,
                                      p_discharge_max_kw, np.asarray(plugged) != 0, eta_charge, eta_discharge, dt_h)
    return _allocate_padded(setpoint_kw, layout, intervals)


def allocate_grouped_from_intervals(setpoint_kw: np.ndarray, group_index: np.ndarray, intervals_kw: np.ndarray,
                                    feasible_sums: bool = True) -> GroupedAllocation:
    """allocate_grouped when the caller already holds the slot's per-EV intervals:
    intervals_kw (4, B, N) = envelopes.ev_power_intervals_kw(...) of the same arguments (the env
    computes them for the safety layer anyway) with envelope_next_kwh = (e_min_next, e_max_next)
    stacked. The result is allocate_grouped's bit for bit; with feasible_sums=False its
    feasible_low_kw and feasible_high_kw are None (two sums a caller with its own EVA intervals skips)."""
    setpoint_kw, group_index = _checked_setpoint(setpoint_kw), np.asarray(group_index, dtype=np.int64)
    if group_index.shape[0] == 0:
        return _no_evs(setpoint_kw)
    return _allocate_padded(setpoint_kw, _padded_layout(group_index.tobytes(), setpoint_kw.shape[1]), intervals_kw,
                            feasible_sums)


def _checked_setpoint(setpoint_kw) -> np.ndarray:
    setpoint_kw = np.asarray(setpoint_kw, dtype=float)
    if setpoint_kw.ndim != 2:
        raise ValueError(f"setpoint_kw must have shape (B, G); got shape {setpoint_kw.shape}")
    return setpoint_kw


def _no_evs(setpoint_kw: np.ndarray) -> GroupedAllocation:
    """As for an EVA without EVs in _allocate_padded: nothing delivered, zeta 1 unless the setpoint is 0."""
    n_days, n_groups = setpoint_kw.shape
    zeros = np.zeros((n_days, n_groups))
    return GroupedAllocation(np.zeros((n_days, 0)), zeros, setpoint_kw.copy(), zeros, zeros.copy(),
                             np.where(setpoint_kw == 0, 0.0, 1.0), setpoint_kw >= 0)


def _allocate_padded(setpoint_kw: np.ndarray, layout: _PaddedLayout, intervals_kw: np.ndarray,
                     feasible_sums: bool = True) -> GroupedAllocation:
    """The split on the padded (B, G, n_max) layout from the per-EV intervals (4, B, N) (or (4, N))."""
    n_days, n_groups = setpoint_kw.shape
    n_ev, n_max = intervals_kw.shape[-1], layout.n_max
    if not setpoint_kw.any() and not intervals_kw.any() and not np.signbit(intervals_kw).any():
        # No EV can move (all bounds +0, e.g. none plugged in) and none is asked to: the split below
        # would give exactly these zeros.
        zeros = np.zeros((n_days, n_groups))
        return GroupedAllocation(np.zeros((n_days, n_ev)), zeros, setpoint_kw - zeros, zeros.copy(), zeros.copy(),
                                 zeros.copy(), setpoint_kw >= 0)
    if intervals_kw.ndim == 2:  # (4, N) broadcasts over the days
        intervals_kw = np.broadcast_to(intervals_kw[:, None, :], (4, n_days, n_ev))
    # Rows low, high, envelope_low, envelope_high in the padded layout; padding slots are unplugged
    # EVs: all four 0 (take: several times faster than fancy indexing).
    if layout.gather is None:
        padded = intervals_kw.reshape(4, n_days, 1, n_max)
    else:
        padded = intervals_kw.take(layout.gather, axis=2)
        np.copyto(padded, 0.0, where=layout.padding)
        padded = padded.reshape(4, n_days, n_groups, n_max)
    p0 = np.maximum(padded[0], 0.0)  # the zero-power point clip(0, low, high)
    np.minimum(p0, padded[1], out=p0)

    # Sequential (cumsum) sums: trailing zero padding leaves them bit-identical to the unpadded sums.
    sum_p0 = p0.cumsum(axis=-1)[..., -1]
    feasible_low, feasible_high = padded[:2].cumsum(axis=-1)[..., -1] if feasible_sums else (None, None)
    charging = setpoint_kw >= sum_p0
    sign = np.where(charging, 1.0, -1.0)
    sign_per_ev = sign[..., None]

    # Work in the direction of motion: q = +p when charging, -p when discharging, so every EV moves up
    # from q0 along q0 + zeta * rate until it stops at its far bound (row 0; row 1: the envelope's).
    q0 = sign_per_ev * p0
    # far bounds (high, envelope_high) of the charging groups, (low, envelope_low) of the others: whole
    # padded rows picked by one take (np.where would read both)
    picked_rows = _far_row_base(n_days * n_groups) + (n_days * n_groups) * charging.reshape(-1)
    far_bounds = padded.reshape(-1, n_max).take(picked_rows, axis=0).reshape(2, n_days, n_groups, n_max)
    far_bounds *= sign_per_ev
    far = far_bounds[0]
    # work rows: span = far - q0 >= 0, rate >= span (the envelope bound lies beyond the SOP-capped one;
    # span == 0 where rate == 0) and the breakpoint zeta_n = span / rate. Padding slots keep a
    # breakpoint above every real one (all lie in [0, 1]): they sort last and leave every prefix sum
    # of the real EVs unchanged.
    work = np.empty((3, n_days, n_groups, n_max))
    np.subtract(far_bounds, q0, out=work[:2])
    span, rate, breakpoint = work
    np.maximum(rate, 0.0, out=rate)
    breakpoint[...] = layout.breakpoint_start
    np.divide(span, rate, out=breakpoint, where=rate > 0)

    row_offset = _row_offset(n_days * n_groups, n_max).reshape(n_days, n_groups, 1)
    work_sorted = _sorted_by_breakpoint(work, layout, row_offset)
    t_sorted = work_sorted[2]
    # Prefix sums in breakpoint order with a leading 0: cumulative[..., i] sums the first i EVs.
    cumulative = np.empty((2, n_days, n_groups, n_max + 1))
    cumulative[..., 0] = 0.0
    work_sorted[:2].cumsum(axis=-1, out=cumulative[..., 1:])
    span_cum, rate_cum = cumulative[..., 1:]
    rate_total = rate_cum[..., -1:]
    # Total motion once the first i+1 EVs (in breakpoint order) have stopped, at zeta = t_sorted[i].
    motion_at_breakpoint = rate_total - rate_cum
    motion_at_breakpoint *= t_sorted
    motion_at_breakpoint += span_cum

    target = sign * (setpoint_kw - sum_p0)  # >= 0
    reached = motion_at_breakpoint >= target[..., None]
    reachable = reached.any(axis=-1)
    # The first EVs (in breakpoint order) before the segment where the total reaches the target have stopped.
    first = reached.argmax(axis=-1)
    stopped_span, stopped_rate = cumulative.reshape(2, -1).take(
        first + _row_offset(n_days * n_groups, n_max + 1).reshape(n_days, n_groups), axis=1)
    moving_rate = rate_total[..., 0] - stopped_rate
    zeta = np.divide(target - stopped_span, moving_rate, out=np.zeros_like(target), where=moving_rate > 0)
    # zeta lies in its segment [t_(first-1), t_first] of breakpoints (0 below the first). The clamp holds
    # it there where moving_rate cancels (a remaining rate ulps small beside a large total comes out 0,
    # which gave zeta 0 and left the stopped EVs at p0).
    flat_first = first + row_offset[..., 0]
    segment_low = np.where(first > 0, t_sorted.reshape(-1).take(np.maximum(flat_first - 1, 0)), 0.0)
    zeta = np.minimum(np.maximum(zeta, segment_low), t_sorted.reshape(-1).take(flat_first))
    zeta = np.where(reachable, np.minimum(np.maximum(zeta, 0.0), 1.0), 1.0)

    q = zeta[..., None] * rate
    q += q0
    np.minimum(q, far, out=q)
    if not reachable.all():
        q = np.where(reachable[..., None], q, far)  # infeasible: every EV at its far bound
    power_padded = np.multiply(sign_per_ev, q, out=q)
    delivered = power_padded.cumsum(axis=-1)[..., -1]

    power = power_padded[:, 0, :] if layout.position is None else power_padded.reshape(n_days, -1).take(layout.position, axis=1)
    return GroupedAllocation(
        power_kw=power,
        delivered_kw=delivered,
        tracking_error_kw=setpoint_kw - delivered,
        feasible_low_kw=feasible_low,
        feasible_high_kw=feasible_high,
        zeta=zeta,
        charging=charging,
    )


def _sorted_by_breakpoint(work: np.ndarray, layout: _PaddedLayout, row_offset: np.ndarray) -> np.ndarray:
    """The work rows (3, B, G, n_max) gathered in each row's breakpoint order, exactly as the stable
    sort (ties kept in slot order) gathers them.

    The stable sort costs several times numpy's SIMD quicksort, so the quicksort runs first, on keys
    that are distinct where most ties are (breakpoints 0 and 1: the slot's own key inside the value's
    gap). Its gathered rows equal the stable sort's when the breakpoints come out in order and every
    run of equal keys holds identical (span, rate) bits (padding, EVs in the same state): any order of
    such a run gathers the same values. Otherwise (ties between different EVs, NaN) the stable sort runs."""
    breakpoint = work[2]
    key = np.where(breakpoint == 0.0, layout.zero_key, breakpoint)
    np.copyto(key, layout.one_key, where=breakpoint == 1.0)
    by_breakpoint = key.argsort(axis=-1)
    by_breakpoint += row_offset
    work_sorted = work.reshape(3, -1).take(by_breakpoint, axis=1)
    t_sorted = work_sorted[2]
    exact = (t_sorted[..., 1:] >= t_sorted[..., :-1]).all()  # False on NaN too
    if exact:
        key_sorted = key.reshape(-1).take(by_breakpoint)
        ties = key_sorted[..., 1:] == key_sorted[..., :-1]
        if ties.any():
            bits = work_sorted[:2].view(np.int64)  # bit patterns: -0.0 and 0.0 differ
            differ = (bits[..., 1:] != bits[..., :-1]).any(axis=0)
            exact = not (ties & differ).any()
    if not exact:
        by_breakpoint = breakpoint.argsort(axis=-1, kind="stable")
        by_breakpoint += row_offset
        work_sorted = work.reshape(3, -1).take(by_breakpoint, axis=1)
    return work_sorted
