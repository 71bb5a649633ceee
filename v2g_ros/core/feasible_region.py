"""Aggregate feasible region of an EVA (paper eq. 5, after Wen et al. 2022) and a trajectory checker
for eqs. (5)-(7).

Eq. (5): for all k1 > k2,
    sum_n max(e_min_n^k1 - e_max_n^k2, sum_{k2 < j <= k1} p_min_n^j dt)
        <= E^k1 - E^k2 <=
    sum_n min(e_max_n^k1 - e_min_n^k2, sum_{k2 < j <= k1} p_max_n^j dt).
Reading (docs/model.md): E^k is the EVA's battery energy counted as the change since the start of
the day, E^k = sum_n (e_n^k - e_n^a_n), so E^k = E^(k-1) + (battery-side EVA power) dt as in the
paper, and arrivals and departures do not make E jump. Each EV enters the sums over the whole day
with its envelope extended outside its session: before arrival e_min = e_max = its arrival energy,
after departure the envelope is frozen at its departure boundary, and its power bounds are 0 while
it is not plugged in. Every EV's own energy change then lies inside its term, so the sums bound
E^k1 - E^k2 from outside (the region is a necessary condition; the per-EV envelopes used by the
safety layer are the exact, tighter set). Powers here are battery-side: p_max = eta_ch p_ch,
p_min = -p_dis / eta_dis. Slot j's power acts between boundaries j and j + 1 (scenario.py), so the
paper's sum over k2+1..k1 is our sum over slots k2..k1-1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from v2g_ros.core.envelopes import energy_envelopes_kwh


@dataclass(frozen=True)
class EvaRegion:
    """Bounds of E^k1 - E^k2 per EVA: arrays (G, K+1, K+1) indexed [g, k1, k2] (valid for k1 > k2)."""

    delta_low_kwh: np.ndarray
    delta_high_kwh: np.ndarray
    power_low_kw: np.ndarray  # (G, K) eq. (7) battery-side bounds of the EVA power
    power_high_kw: np.ndarray


def _extended_envelopes(fleet, time, eta_charge, eta_discharge):
    e_min, e_max = energy_envelopes_kwh(fleet, time, eta_charge, eta_discharge)
    boundary = np.arange(time.n_slots + 1)[None, :]
    e_arrival = (fleet.soc_arrival * fleet.capacity_kwh)[:, None]
    before = boundary < fleet.arrival_slot[:, None]
    departure = np.clip(fleet.departure_slot, 0, time.n_slots)
    rows = np.arange(fleet.n_ev)
    after = boundary > fleet.departure_slot[:, None]
    e_min = np.where(before, e_arrival, np.where(after, e_min[rows, departure][:, None], e_min))
    e_max = np.where(before, e_arrival, np.where(after, e_max[rows, departure][:, None], e_max))
    return e_min, e_max


def eva_feasible_region(fleet, time, n_eva: int, eta_charge: float, eta_discharge: float) -> EvaRegion:
    """Eq. (5) bounds for every pair k1 > k2 and the eq. (7) power bounds, per EVA (vectorised)."""
    e_min, e_max = _extended_envelopes(fleet, time, eta_charge, eta_discharge)
    plugged = fleet.plugged_mask(time.n_slots)
    dt = time.slot_hours
    p_max = np.where(plugged, eta_charge * fleet.p_charge_max_kw[:, None], 0.0)
    p_min = np.where(plugged, -fleet.p_discharge_max_kw[:, None] / eta_discharge, 0.0)
    zeros = np.zeros((fleet.n_ev, 1))
    cum_max = np.concatenate([zeros, np.cumsum(p_max * dt, axis=1)], axis=1)  # (N, K+1): energy by boundary
    cum_min = np.concatenate([zeros, np.cumsum(p_min * dt, axis=1)], axis=1)
    # [n, k1, k2]
    low_terms = np.maximum(e_min[:, :, None] - e_max[:, None, :], cum_min[:, :, None] - cum_min[:, None, :])
    high_terms = np.minimum(e_max[:, :, None] - e_min[:, None, :], cum_max[:, :, None] - cum_max[:, None, :])
    one_hot = (fleet.eva_index[:, None] == np.arange(n_eva)[None, :]).astype(float)  # (N, G)
    delta_low = np.einsum("nab,ng->gab", low_terms, one_hot)
    delta_high = np.einsum("nab,ng->gab", high_terms, one_hot)
    return EvaRegion(delta_low, delta_high, (p_min.T @ one_hot).T, (p_max.T @ one_hot).T)


@dataclass(frozen=True)
class Violation:
    eva: int
    constraint: str  # "eq5", "eq6" or "eq7"
    k1: int  # boundary (eq5) or slot (eq6, eq7)
    k2: int  # boundary (eq5); -1 otherwise
    value: float
    low: float
    high: float


def check_eva_trajectory(
    eva_battery_power_kw: np.ndarray,
    region: EvaRegion,
    dt_h: float,
    grid_load_kw: np.ndarray | None = None,
    grid_min_kw: float = -np.inf,
    grid_max_kw: float = np.inf,
    tolerance: float = 1e-6,
) -> list[Violation]:
    """Violations of eq. (5) (every k1 > k2) and eq. (7) by battery-side EVA powers (G, K), and of
    eq. (6) by the grid load (K,) when given (reported with eva = -1)."""
    power = np.asarray(eva_battery_power_kw, dtype=float)
    n_eva, n_slots = power.shape
    energy = np.concatenate([np.zeros((n_eva, 1)), np.cumsum(power * dt_h, axis=1)], axis=1)  # E^k
    delta = energy[:, :, None] - energy[:, None, :]
    k1, k2 = np.tril_indices(n_slots + 1, k=-1)
    violations = []
    bad = ((delta[:, k1, k2] < region.delta_low_kwh[:, k1, k2] - tolerance)
           | (delta[:, k1, k2] > region.delta_high_kwh[:, k1, k2] + tolerance))
    for g, i in zip(*np.nonzero(bad)):
        a, b = int(k1[i]), int(k2[i])
        violations.append(Violation(int(g), "eq5", a, b, float(delta[g, a, b]), float(region.delta_low_kwh[g, a, b]),
                                    float(region.delta_high_kwh[g, a, b])))
    bad7 = (power < region.power_low_kw - tolerance) | (power > region.power_high_kw + tolerance)
    for g, k in zip(*np.nonzero(bad7)):
        violations.append(Violation(int(g), "eq7", int(k), -1, float(power[g, k]), float(region.power_low_kw[g, k]),
                                    float(region.power_high_kw[g, k])))
    if grid_load_kw is not None:
        load = np.asarray(grid_load_kw, dtype=float)
        for k in np.flatnonzero((load < grid_min_kw - tolerance) | (load > grid_max_kw + tolerance)):
            violations.append(Violation(-1, "eq6", int(k), -1, float(load[k]), grid_min_kw, grid_max_kw))
    return violations
