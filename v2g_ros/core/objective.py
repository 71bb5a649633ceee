"""The DSO objective of the paper (eqs. 1-4 and 8-13) and the rewards derived from it.

All functions are vectorised over leading axes (days B, ...); the slot axis is last.
    P^k      = P_base^k - P_pv^k - P_wt^k + sum_EVA P_EVA^k              (eq. 11, grid load)
    sigma^2  = (1/K) sum_k (P^k - P_ave)^2,  P_ave = mean_k P^k          (eqs. 12-13)
    f1       = (1/K) sum_k P_load^k,  P_load^k = -P_pv^k - P_wt^k + P_EVA^k   (eqs. 9-10)
    F1       = alpha sigma^2 + psi f1                                      (eq. 2)
    F2       = sum_k c^k P_EVA^k dt      (TOU; discharging earns)          (eq. 3)
    F3       = sum_n (c_bat Q_n + c_l / (1 - SOH_min)) (SOH_n,before - SOH_n,after)   (eq. 4)
F3 prices the SOH lost during the day (the paper's (1 - SOH_n) is the loss since new; a daily cost
counts the day's share of it: docs/model.md). F2 and F3 are also reported per EVA.
paper_reward = 1 / (F1 + F2 + F3) (eq. 17) is kept for reporting; training uses the dense,
scaled per-step decomposition in `training_reward_steps` (docs/model.md, "Training reward").
renewable_absorbed_kwh reports the PV and wind energy the feeder consumes itself (no equation of the
paper's objective; evaluation and the DSO node report it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from v2g_ros.core.scenario import CostParams
from v2g_ros.core.time_axis import Profiles


def grid_load_kw(profiles: Profiles, total_eva_power_kw: np.ndarray) -> np.ndarray:
    """P^k (eq. 11): exogenous net load plus the EVAs' total power, shape (..., K)."""
    return profiles.net_exogenous_kw() + np.asarray(total_eva_power_kw, dtype=float)


def load_variance_kw2(grid_load: np.ndarray) -> np.ndarray:
    """sigma^2 (eqs. 12-13): population variance over the slot axis."""
    return np.var(np.asarray(grid_load, dtype=float), axis=-1)


def mean_net_load_kw(profiles: Profiles, total_eva_power_kw: np.ndarray) -> np.ndarray:
    """f1 (eqs. 9-10): mean over k of P_load^k = -P_pv^k - P_wt^k + P_EVA^k."""
    net_load = -profiles.pv_kw - profiles.wind_kw + np.asarray(total_eva_power_kw, dtype=float)
    return np.mean(net_load, axis=-1)


def renewable_absorbed_kwh(profiles: Profiles, total_eva_power_kw: np.ndarray, dt_h: float) -> float:
    """PV and wind energy consumed inside the feeder: sum_k min(RES^k, max(P_base^k + P_EVA^k, 0)) dt
    (one day, slot axis last); the rest flows back through the transformer."""
    local_demand_kw = np.maximum(profiles.base_load_kw + np.asarray(total_eva_power_kw, dtype=float), 0.0)
    return float(np.minimum(profiles.pv_kw + profiles.wind_kw, local_demand_kw).sum() * dt_h)


def charging_cost(tariff_per_kwh: np.ndarray, eva_power_kw: np.ndarray, dt_h: float) -> np.ndarray:
    """F2 (eq. 3) summed over the slot axis: sum_k c^k P^k dt (negative when discharging earns)."""
    return np.sum(np.asarray(tariff_per_kwh) * np.asarray(eva_power_kw, dtype=float) * dt_h, axis=-1)


def degradation_cost_per_ev(soh_before_pct, soh_after_pct, capacity_kwh, costs: CostParams) -> np.ndarray:
    """Eq. 4 term per EV for the SOH lost between the two states (SOH in percent)."""
    price = costs.battery_cost_per_kwh * np.asarray(capacity_kwh) + costs.replacement_labour / (1.0 - costs.soh_end_of_life)
    return price * (np.asarray(soh_before_pct) - np.asarray(soh_after_pct)) / 100.0


def degradation_cost(soh_before_pct, soh_after_pct, capacity_kwh, costs: CostParams) -> np.ndarray:
    """F3 (eq. 4): the day's SOH loss priced, summed over the EV axis (last)."""
    return np.sum(degradation_cost_per_ev(soh_before_pct, soh_after_pct, capacity_kwh, costs), axis=-1)


@dataclass
class ObjectiveTerms:
    """One day's objective (leading axes kept); per-EVA arrays have a trailing EVA axis."""

    F1: np.ndarray
    F2: np.ndarray
    F3: np.ndarray
    sigma2: np.ndarray  # load variance, kW^2
    f1: np.ndarray  # mean net load, kW
    load_fluctuation_cost: np.ndarray  # alpha sigma^2 (Table II's "load fluctuation cost")
    total: np.ndarray  # F1 + F2 + F3
    F2_per_eva: np.ndarray
    F3_per_eva: np.ndarray
    grid_load_kw: np.ndarray  # (..., K)


def objective_terms(
    profiles: Profiles,
    eva_power_kw: np.ndarray,
    soh_before_pct: np.ndarray,
    soh_after_pct: np.ndarray,
    capacity_kwh: np.ndarray,
    eva_index: np.ndarray,
    costs: CostParams,
    dt_h: float,
    unmetered_kw: np.ndarray | float = 0.0,
) -> ObjectiveTerms:
    """F1, F2, F3 of a day from the EVA powers (..., G, K) and the EVs' SOH before/after (..., N).
    unmetered_kw (..., K): feeder power no EVA reported (the graph's lost EVs at their worst case,
    docs/graph.md "Faults"); it enters the grid-load terms (F1, sigma^2, f1), not the EVAs' F2."""
    eva_power_kw = np.asarray(eva_power_kw, dtype=float)
    n_eva = eva_power_kw.shape[-2]
    total_power = eva_power_kw.sum(axis=-2) + unmetered_kw
    load = grid_load_kw(profiles, total_power)
    sigma2 = load_variance_kw2(load)
    f1 = mean_net_load_kw(profiles, total_power)
    fluctuation = costs.alpha_per_kw2 * sigma2
    F1 = fluctuation + costs.psi_per_kw * f1
    F2_per_eva = charging_cost(profiles.tariff_per_kwh, eva_power_kw, dt_h)
    per_ev = degradation_cost_per_ev(soh_before_pct, soh_after_pct, capacity_kwh, costs)
    one_hot = np.asarray(eva_index)[:, None] == np.arange(n_eva)[None, :]  # (N, G)
    F3_per_eva = per_ev @ one_hot
    F2, F3 = F2_per_eva.sum(axis=-1), F3_per_eva.sum(axis=-1)
    return ObjectiveTerms(F1=F1, F2=F2, F3=F3, sigma2=sigma2, f1=f1, load_fluctuation_cost=fluctuation,
                          total=F1 + F2 + F3, F2_per_eva=F2_per_eva, F3_per_eva=F3_per_eva, grid_load_kw=load)


def paper_reward(terms: ObjectiveTerms) -> np.ndarray:
    """Eq. 17: r = 1 / (F1 + F2 + F3); +-inf where the sum is 0 (ill-posed when F2 < 0: docs/model.md)."""
    with np.errstate(divide="ignore"):
        return 1.0 / np.asarray(terms.total, dtype=float)


def reference_load_kw(profiles: Profiles, required_energy_kwh: float, n_slots: int, dt_h: float) -> float:
    """Flat level R the per-step variance term measures against: the mean exogenous load plus the
    grid energy the EVs need (sum of their target deficits / eta_charge) spread over the day."""
    return float(np.mean(profiles.net_exogenous_kw()) + required_energy_kwh / (n_slots * dt_h))


def training_reward_step(
    grid_load_k_kw: np.ndarray,
    reference_kw: float | np.ndarray,
    renewable_k_kw: float | np.ndarray,
    total_eva_power_k_kw: np.ndarray,
    tariff_k_per_kwh: float,
    costs: CostParams,
    n_slots: int,
    dt_h: float,
    scale: float,
) -> np.ndarray:
    """Dense reward of slot k: -(alpha (P^k - R)^2 / K + psi P_load^k / K + c^k P_EVA^k dt) / scale."""
    fluctuation = costs.alpha_per_kw2 * (grid_load_k_kw - reference_kw) ** 2 / n_slots
    net_load = costs.psi_per_kw * (total_eva_power_k_kw - renewable_k_kw) / n_slots
    charging = tariff_k_per_kwh * total_eva_power_k_kw * dt_h
    return -(fluctuation + net_load + charging) / scale


def training_reward_terminal(grid_load_kw_day: np.ndarray, reference_kw, F3: np.ndarray, costs: CostParams,
                             scale: float) -> np.ndarray:
    """Added at the last slot so the day's rewards sum exactly to -(F1 + F2 + F3) / scale.

    sum_k (P^k - R)^2 / K = sigma^2 + (P_ave - R)^2, so the correction returns alpha (P_ave - R)^2
    and charges the day's degradation F3 (known only once the SOC trajectory is complete).
    """
    offset = np.mean(grid_load_kw_day, axis=-1) - reference_kw
    return -(F3 - costs.alpha_per_kw2 * offset**2) / scale


def training_reward_steps(
    profiles: Profiles,
    eva_power_kw: np.ndarray,
    F3: np.ndarray,
    reference_kw,
    costs: CostParams,
    dt_h: float,
    scale: float,
) -> np.ndarray:
    """The whole day's training rewards (..., K) from EVA powers (..., G, K): what the env hands out.

    reference_kw and F3 have the leading shape (...) (or are scalars)."""
    reference_kw = np.asarray(reference_kw, dtype=float)
    total_power = np.asarray(eva_power_kw, dtype=float).sum(axis=-2)
    load = grid_load_kw(profiles, total_power)
    n_slots = load.shape[-1]
    rewards = training_reward_step(load, reference_kw[..., None], profiles.pv_kw + profiles.wind_kw, total_power,
                                   profiles.tariff_per_kwh, costs, n_slots, dt_h, scale)
    rewards[..., -1] += training_reward_terminal(load, reference_kw, F3, costs, scale)
    return rewards
