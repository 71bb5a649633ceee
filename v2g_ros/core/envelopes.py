"""Per-EV energy envelopes and the per-slot power bounds they imply.

The envelope [e_min_n^k, e_max_n^k] (kWh, at slot boundaries k = 0..K, scenario.py conventions) is
the band of battery energies from which EV n can still leave with its target: the e_min/e_max of
eq. (5), built from the SOC bounds (eq. 21), the charger limits and the departure requirement:
    e_max^k = min(soc_max Q, e_arr + eta_ch p_ch dt (k - a))
    e_min^k = max(soc_min Q, e_target - eta_ch p_ch dt (d - k), e_arr - p_dis dt (k - a) / eta_dis)
for a <= k <= d (a = arrival_slot, d = departure_slot), NaN outside. At k = d, e_min = e_target.
The band is invariant: from any energy inside it at k some power within the charger limits lands
inside it at k + 1, so a controller that keeps every EV inside it delivers every target.
Where a target cannot be reached (e_min > e_max), e_min is lowered to e_max (charge flat out);
`unreachable_targets` reports those EVs. `grid_aware_lower_envelope_kwh` raises the lower envelopes
so the fleet's forced charging fits the transformer headroom of eq. (6) (the env's look-ahead).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def ev_power_bounds_kw(
    energy_kwh: np.ndarray,
    e_min_next_kwh: np.ndarray,
    e_max_next_kwh: np.ndarray,
    p_charge_max_kw: np.ndarray,
    p_discharge_max_kw: np.ndarray,
    plugged: np.ndarray,
    eta_charge: float,
    eta_discharge: float,
    dt_h: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Grid-side power interval [low, high] (kW) of each EV for one slot.

    The EV must end the slot with energy inside [e_min_next, e_max_next] and draw at most
    p_charge_max_kw / deliver at most p_discharge_max_kw (SOP and charger limits, both >= 0).
    Energy moves by eta_charge * p * dt when charging and p * dt / eta_discharge when discharging,
    so an energy change dE needs p = dE / (eta_charge dt) if dE > 0, else dE * eta_discharge / dt.
    EVs not plugged in get [0, 0]. Where the envelope cannot be met even at the power limits the
    interval collapses to the limit closest to it (low == high), so callers always get low <= high.
    """
    envelope_next_kwh = np.stack(np.broadcast_arrays(np.asarray(e_min_next_kwh, dtype=float),
                                                     np.asarray(e_max_next_kwh, dtype=float)))
    low, high, _, _ = ev_power_intervals_kw(energy_kwh, envelope_next_kwh, p_charge_max_kw, p_discharge_max_kw,
                                            plugged, eta_charge, eta_discharge, dt_h)
    return low, high


def ev_power_intervals_kw(
    energy_kwh: np.ndarray,
    envelope_next_kwh: np.ndarray,
    p_charge_max_kw: np.ndarray,
    p_discharge_max_kw: np.ndarray,
    plugged: np.ndarray,
    eta_charge: float,
    eta_discharge: float,
    dt_h: float,
) -> np.ndarray:
    """(4, ..., N): ev_power_bounds_kw's [low, high] with the given power limits and, rows 2-3, with
    infinite ones (the power of the full envelope headroom), bit for bit as two calls would give (the
    single implementation of the per-EV bounds: ev_power_bounds_kw returns rows 0-1);
    envelope_next_kwh is (2, ..., N) = (e_min_next, e_max_next). One pass shares the energy-to-power
    conversion: the PoS allocator and the env need both intervals every slot."""
    envelope_next_kwh, energy_kwh = np.asarray(envelope_next_kwh, dtype=float), np.asarray(energy_kwh, dtype=float)
    if envelope_next_kwh.shape[1:] != energy_kwh.shape:  # axis 0 is the (e_min, e_max) pair: broadcast the rest
        shape = np.broadcast_shapes(envelope_next_kwh.shape[1:], energy_kwh.shape)
        aligned = envelope_next_kwh.reshape((2,) + (1,) * (len(shape) + 1 - envelope_next_kwh.ndim) + envelope_next_kwh.shape[1:])
        envelope_next_kwh, energy_kwh = np.broadcast_to(aligned, (2,) + shape), np.broadcast_to(energy_kwh, shape)
    to_min, to_max = _power_for_energy_change(envelope_next_kwh - energy_kwh, eta_charge, eta_discharge, dt_h)
    shape = to_min.shape
    if np.shape(p_charge_max_kw) != shape or np.shape(p_discharge_max_kw) != shape:  # limits may carry more axes
        shape = np.broadcast_shapes(shape, np.shape(p_charge_max_kw), np.shape(p_discharge_max_kw))
        to_min, to_max = np.broadcast_to(to_min, shape), np.broadcast_to(to_max, shape)
    intervals = np.empty((4,) + shape)
    low, high, envelope_low, envelope_high = (intervals[row, ...] for row in range(4))  # views, also when 0-d
    np.maximum(to_min, np.negative(p_discharge_max_kw), out=low)
    np.minimum(low, p_charge_max_kw, out=low)
    np.minimum(to_max, p_charge_max_kw, out=high)
    np.maximum(high, low, out=high)
    envelope_low[...] = to_min  # with infinite limits the clips are identities
    np.maximum(to_max, to_min, out=envelope_high)
    if np.shape(plugged) != shape:  # a mask of another shape broadcasts as np.where does
        return np.where(plugged, intervals, 0.0)
    np.copyto(intervals, 0.0, where=np.logical_not(plugged))  # in place: np.where(plugged, intervals, 0.0)
    return intervals


def _power_for_energy_change(delta_kwh: np.ndarray, eta_charge: float, eta_discharge: float, dt_h: float) -> np.ndarray:
    """Grid-side power that changes the battery energy by delta_kwh in one slot (scenario.py convention)."""
    power_kw = delta_kwh * eta_discharge / dt_h
    if not isinstance(power_kw, np.ndarray):  # scalars
        return np.where(delta_kwh > 0, delta_kwh / (eta_charge * dt_h), power_kw)
    # charging where delta > 0, in place: np.where(delta > 0, delta / (eta_ch dt), discharge) element for element
    np.divide(delta_kwh, eta_charge * dt_h, out=power_kw, where=delta_kwh > 0)
    return power_kw


def energy_envelopes_kwh(fleet, time, eta_charge: float, eta_discharge: float) -> tuple[np.ndarray, np.ndarray]:
    """(e_min, e_max), each (N, K+1) kWh, NaN where boundary k is outside [arrival_slot, departure_slot].

    The fleet's arrays may carry leading axes (e.g. (B, N) for B stacked days): the result is (..., K+1).
    """
    e_min, e_max = _energy_envelopes_by_boundary_kwh(fleet, time, eta_charge, eta_discharge)
    return np.moveaxis(e_min, 0, -1).copy(), np.moveaxis(e_max, 0, -1).copy()


def _energy_envelopes_by_boundary_kwh(fleet, time, eta_charge: float, eta_discharge: float,
                                      out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """energy_envelopes_kwh boundary-major, (K+1, ..., N): the broadcasts then run over long contiguous
    rows (the (..., N, K+1) layout's rows are K+1 short). With out (K+1, 2, ..., N) the two are
    written into out[:, 0] and out[:, 1] (views returned)."""
    # Slot counts as floats (exact for these small integers): the products below then need no casts.
    arrival = np.asarray(fleet.arrival_slot, dtype=float)
    k = np.arange(time.n_slots + 1, dtype=float).reshape((-1,) + (1,) * arrival.ndim)
    since_arrival = k - arrival
    until_departure = np.asarray(fleet.departure_slot, dtype=float) - k
    capacity = np.asarray(fleet.capacity_kwh, dtype=float)
    e_arrival = np.asarray(fleet.soc_arrival) * capacity
    e_target = np.asarray(fleet.soc_departure_target) * capacity
    charge_step_kwh = eta_charge * np.asarray(fleet.p_charge_max_kw) * time.slot_hours
    discharge_step_kwh = np.asarray(fleet.p_discharge_max_kw) * time.slot_hours / eta_discharge
    # e_max = min(soc_max Q, e_arr + charge_step (k - a)), in place
    e_max = np.multiply(charge_step_kwh, since_arrival, out=None if out is None else out[:, 1])
    np.add(e_arrival, e_max, out=e_max)
    np.minimum(np.asarray(fleet.soc_max) * capacity, e_max, out=e_max)
    # e_min = max(soc_min Q, e_target - charge_step (d - k), e_arr - discharge_step (k - a)), capped at e_max
    e_min = np.multiply(charge_step_kwh, until_departure, out=None if out is None else out[:, 0])
    np.subtract(e_target, e_min, out=e_min)
    np.maximum(np.asarray(fleet.soc_min) * capacity, e_min, out=e_min)
    drained = np.multiply(discharge_step_kwh, since_arrival)
    np.subtract(e_arrival, drained, out=drained)
    np.maximum(e_min, drained, out=e_min)
    np.minimum(e_min, e_max, out=e_min)
    outside = since_arrival < 0
    outside |= until_departure < 0
    np.copyto(e_min, np.nan, where=outside)
    np.copyto(e_max, np.nan, where=outside)
    return e_min, e_max


@dataclass(frozen=True)
class UnreachableTarget:
    ev_id: int
    target_kwh: float
    reachable_kwh: float  # the most energy the EV can hold at departure


def unreachable_targets(fleet, time, eta_charge: float, tolerance_kwh: float = 1e-9) -> list[UnreachableTarget]:
    """EVs whose departure target exceeds what full charging from arrival (capped at soc_max) reaches."""
    plugged_slots = fleet.departure_slot - fleet.arrival_slot
    reachable = np.minimum(
        fleet.soc_max * fleet.capacity_kwh,
        fleet.soc_arrival * fleet.capacity_kwh + eta_charge * fleet.p_charge_max_kw * time.slot_hours * plugged_slots,
    )
    target = fleet.soc_departure_target * fleet.capacity_kwh
    return [
        UnreachableTarget(int(fleet.ev_id[n]), float(target[n]), float(reachable[n]))
        for n in np.flatnonzero(target > reachable + tolerance_kwh)
    ]


def grid_aware_lower_envelope_kwh(
    e_min_kwh: np.ndarray,
    e_max_kwh: np.ndarray,
    p_charge_max_kw: np.ndarray,
    headroom_kw: np.ndarray,
    eta_charge: float,
    dt_h: float,
) -> np.ndarray:
    """Raise the lower envelopes so the fleet's forced charging never exceeds the grid headroom.

    e_min_kwh, e_max_kwh: (..., N, K+1) from energy_envelopes_kwh (NaN outside the sessions);
    p_charge_max_kw: (..., N); headroom_kw: (..., K), the transformer limit minus the exogenous load
    (eq. 6). An EV at or above its lower envelope is forced to charge at most
    (e_min^{k+1} - e_min^k)^+ / (eta_ch dt) in slot k; where the fleet's forced total exceeds the
    headroom, a backward pass (k = K-1 .. 0) moves that excess one slot earlier: the contributing EVs'
    e_min^k rises by the same fraction of their forced step (capped at e_max^k), and e_min keeps the
    ramp e_min^k >= e_min^{k+1} - eta_ch p_ch dt, so the envelope stays invariant (module docstring).
    Where e_max caps the raise (the EVs cannot charge earlier) the residual overload stays.
    """
    low = np.moveaxis(np.array(e_min_kwh, dtype=float), -1, 0).copy()
    _raise_lower_by_boundary(low, np.moveaxis(np.asarray(e_max_kwh, dtype=float), -1, 0), p_charge_max_kw,
                             np.moveaxis(np.asarray(headroom_kw, dtype=float), -1, 0), eta_charge, dt_h)
    return np.moveaxis(low, 0, -1).copy()


def _raise_lower_by_boundary(low: np.ndarray, e_max: np.ndarray, p_charge_max_kw, headroom_kw: np.ndarray,
                             eta_charge: float, dt_h: float) -> None:
    """grid_aware_lower_envelope_kwh in place on boundary-major arrays: low and e_max (K+1, ..., N),
    headroom_kw (K, ...); each slot's (..., N) block is then contiguous. Outside a session e_min stays
    NaN (every update is masked to `both`), so the masks are known up front."""
    step_kwh = eta_charge * np.asarray(p_charge_max_kw, dtype=float) * dt_h
    headroom_kw = np.maximum(headroom_kw, 0.0)
    finite = np.isfinite(low)
    both_by_slot = finite[:-1] & finite[1:]  # slot k lies inside the session: boundaries k and k + 1
    scratch = np.empty(low.shape[1:])
    for k in range(low.shape[0] - 2, -1, -1):
        both, low_k, low_next, e_max_k = both_by_slot[k], low[k], low[k + 1], e_max[k]
        np.subtract(low_next, step_kwh, out=scratch)
        np.maximum(low_k, scratch, out=scratch)
        np.minimum(scratch, e_max_k, out=low_k, where=both)  # the ramp, capped at e_max
        # fmax: outside `both` one side is NaN and the forced step is 0.
        forced_kwh = np.fmax(low_next - low_k, 0.0)
        forced_kw = forced_kwh.sum(axis=-1) / (eta_charge * dt_h)
        over = forced_kw > headroom_kw[k]  # the excess forced_kw - headroom is > 0 (exactly when this holds)
        if over.any():  # otherwise the raise adds 0 to energies already capped at e_max
            excess_kw = forced_kw - headroom_kw[k]
            fraction = np.divide(excess_kw, forced_kw, out=np.zeros_like(forced_kw), where=over & (forced_kw > 0))
            np.multiply(fraction[..., None], forced_kwh, out=scratch)
            np.add(low_k, scratch, out=scratch)
            np.minimum(scratch, e_max_k, out=low_k, where=both)


def safety_envelopes_by_boundary_kwh(fleet, time, exogenous_load_kw, transformer_limit_kw: float,
                                     eta_charge: float, eta_discharge: float, out: np.ndarray | None = None
                                     ) -> tuple[np.ndarray, np.ndarray]:
    """safety_envelopes_kwh boundary-major: (e_min, e_max) each (K+1, ..., N), the layout the env
    reads slot by slot; with out (K+1, 2, ..., N) written into it (the env's stacked block, no copy)."""
    e_min, e_max = _energy_envelopes_by_boundary_kwh(fleet, time, eta_charge, eta_discharge, out)
    headroom_kw = transformer_limit_kw - np.moveaxis(np.asarray(exogenous_load_kw, dtype=float), -1, 0)
    _raise_lower_by_boundary(e_min, e_max, fleet.p_charge_max_kw, headroom_kw, eta_charge, time.slot_hours)
    return e_min, e_max


def safety_envelopes_kwh(fleet, time, exogenous_load_kw, transformer_limit_kw: float,
                         eta_charge: float, eta_discharge: float) -> tuple[np.ndarray, np.ndarray]:
    """The envelopes the online safety layer enforces (env.py, the graph's allocators): the energy
    envelopes with the lower bound raised by grid_aware_lower_envelope_kwh against the headroom
    transformer_limit_kw - exogenous_load_kw. Fleet arrays (..., N), exogenous_load_kw (..., K)."""
    e_min, e_max = safety_envelopes_by_boundary_kwh(fleet, time, exogenous_load_kw, transformer_limit_kw,
                                                    eta_charge, eta_discharge)
    return np.moveaxis(e_min, 0, -1).copy(), np.moveaxis(e_max, 0, -1).copy()
