"""What an EVA agent observes at the start of slot k: the paper's 28 numbers or a scale-free vector.

Two kinds, chosen by the training config (`observation`) and recorded in every checkpoint:

``paper`` (Sec. III-A): the 24 grid loads P^{k-23..k} (the 23 realised ones and, for slot k, the
exogenous load P_base - P_pv - P_wt the slot will see before the EVAs act), E^k, sigma^2_k of those
24 loads, c^k and |E^k - E^{k-1}|, all raw (kW, kWh, currency). A policy trained on one feeder reads
another feeder's kW and another tariff's currency as inputs it never saw.

``scale_free``: every number dimensionless, so one policy can act on feeders, seasons, tariffs and
fleets of other sizes. Powers are divided by the transformer limit P_lim = S cos(phi), energies by
P_lim * dt (one slot at the limit), prices are placed within the day's known tariff. Three blocks:

- common (every agent alike): the slot of the day k/K, the slots left (K - k) / FORECAST_SLOTS and
  the clock hour (sin, cos); the exogenous
  load now, the mean and standard deviation of the 24-load window; the day-ahead forecast of the
  exogenous load for the next FORECAST_SLOTS slots (0 past the day's end); the tariff now and its
  forecast, each as (c - c_min) / (c_max - c_min) over the day (0.5 for a flat tariff); the tariff's
  weight against the load-fluctuation cost, (c_max - c_min) / (alpha P_lim 1 h), and its level
  c_mean / (alpha P_lim 1 h) (both * PRICE_WEIGHT_SCALE, so the paper's day sits near 1).
- extensive (sums over the group's EVs, so a fleet's values are the sums of its EVAs'): eq. (7)'s
  limits [P_min, P_max] and the safety layer's feasible interval [low, high] over P_lim; the stored
  energy E^k, the plugged capacity, the energy its plugged EVs still need for their departure
  targets and |E^k - E^{k-1}| over P_lim * dt; the EVs plugged and enrolled over the fleet's size.
- derived (ratios of the extensive block): the plugged EVs' mean SOC and their need over their
  capacity, the feasible interval in action coordinates (where a in [-1, 1] lands, eq. 7's linear
  map; both 0 when P_min = P_max), the share of enrolled EVs plugged, the slots at P_max the need
  takes (clipped to [0, MAX_SLOTS_TO_NEED]) and the energy moved over the plugged capacity; and the
  valley fill of the day-ahead forecast: the level L at which the group's need, scaled to the whole
  fleet by its enrolled share, fills the remaining slots' exogenous load from below
  (sum_j max(L - x_j, 0) = need / enrolled share, in P_lim and P_lim * dt), the group's share of the
  fleet power that fill asks for now (enrolled share * max(L - x_k, 0)) and where that power lands in
  the action coordinates of eq. (7)'s range and of the feasible interval (clipped to +-VALLEY_ACTION_CLIP).
  The fill is a reference the policy may follow or not (tariff, degradation, arrivals still to come).

An action reference (`action_reference`, recorded in checkpoints) moves what a policy's action means:
with ``flat_load`` the environment and eva_agent apply clip(a_ref + a, -1, 1), where a_ref is where
`flat_load_power` lands in the action range, so a policy's action is a correction to that rule and an
untrained policy (a = 0) acts as the rule. `flat_load_power` reads the scale-free observation only:
the level L = (sum_{j < n} x_j + need / e) / n that the remaining n slots' exogenous forecast x (in
P_lim) plus the group's need, scaled to the fleet by its enrolled share e, would make flat, and the
group's share of the fleet power that level asks for now, e (L - x_k). Unlike the valley fill it asks
for discharge (V2G) where the forecast lies above L; the safety layer keeps it within the limits.
``deadline_flat`` (deadline_flat_power) reads, beside the observation, what it lacks
(DeadlineInputs, from the group's plugged EVs and the day's tariff): it levels only the slots until
the group's last plugged EV leaves, leans the forecast with the tariff (tariff_tilt), discharges only
where the leaned forecast lies above the level by more than a round trip loses (discharge_band), and
raises the level so the EVs leaving sooner get their need by their departure.

`scale_free_observation` is the one function computing it; the in-process environment
(core/env.py) and the graph's eva_agent both call it with their own inputs, so the graph equals
the in-process run. BL5 (one agent for the whole fleet) acts on `fleet_observation`, the same
function applied to the fleet's sums.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from v2g_ros.core.time_axis import HISTORY_SLOTS

OBSERVATION_KINDS = ("paper", "scale_free")
ACTION_REFERENCES = ("none", "flat_load", "deadline_flat")  # what an action of 0 means (module docstring)
PAPER_OBS_DIM = HISTORY_SLOTS + 4
FORECAST_SLOTS = 24
# (c_max - c_min) / (alpha P_lim 1 h) on the paper's day: 0.8 CNY/kWh / (0.01 * 3200) = 0.025.
PRICE_WEIGHT_SCALE = 40.0
MAX_SLOTS_TO_NEED = 24.0  # a need that takes longer at P_max than 24 slots reads as 24
VALLEY_ACTION_CLIP = 2.0  # the valley-fill power in action coordinates: beyond +-2 only "far outside"
# The share of the cost-optimal tariff lean (tariff_tilt) the deadline_flat rule takes. That lean
# ignores the fleet's power limits and battery ageing, so all of it overshoots: on the 30 validation
# days (train split, seeds 0-29) shares 0.3 / 0.5 / 0.7 / 1 gave median G 0.917 / 0.926 / 0.940 / 0.930
# and minimum 0.73 / 0.80 / 0.77 / 0.62; 0.5 keeps the best minimum.
TARIFF_LEAN_SHARE = 0.5

COMMON_FEATURES = ("slot_fraction", "slots_left", "hour_sin", "hour_cos", "exogenous_now", "window_mean",
                   "window_std") + tuple(
    f"exogenous_forecast_{i}" for i in range(FORECAST_SLOTS)) + ("tariff_now",) + tuple(
    f"tariff_forecast_{i}" for i in range(FORECAST_SLOTS)) + ("tariff_spread_weight", "tariff_level_weight")
EXTENSIVE_FEATURES = ("sop_low", "sop_high", "feasible_low", "feasible_high", "energy", "plugged_capacity",
                      "energy_needed", "energy_moved", "plugged_count", "enrolled_count")
DERIVED_FEATURES = ("mean_soc", "need_over_capacity", "feasible_low_action", "feasible_high_action",
                    "plugged_share", "slots_to_need", "moved_over_capacity", "valley_level", "valley_power",
                    "valley_sop_action", "valley_feasible_action")
FEATURES = COMMON_FEATURES + EXTENSIVE_FEATURES + DERIVED_FEATURES
SCALE_FREE_OBS_DIM = len(FEATURES)
_COMMON = len(COMMON_FEATURES)
_EXTENSIVE = slice(_COMMON, _COMMON + len(EXTENSIVE_FEATURES))
_FEATURE = {name: index for index, name in enumerate(FEATURES)}
_SLOTS_LEFT = COMMON_FEATURES.index("slots_left")
_FORECAST = slice(COMMON_FEATURES.index("exogenous_forecast_0"), COMMON_FEATURES.index("exogenous_forecast_0") + FORECAST_SLOTS)
_TARIFF_FORECAST = slice(COMMON_FEATURES.index("tariff_forecast_0"), COMMON_FEATURES.index("tariff_forecast_0") + FORECAST_SLOTS)


def observation_dim(kind: str) -> int:
    """Length of one agent's observation vector of `kind`."""
    check_kind(kind)
    return PAPER_OBS_DIM if kind == "paper" else SCALE_FREE_OBS_DIM


def check_kind(kind: str) -> None:
    if kind not in OBSERVATION_KINDS:
        raise ValueError(f"observation = {kind!r}: must be one of {', '.join(OBSERVATION_KINDS)}")


# --------------------------------------------------------------------------------------------- paper
def paper_observation(window_kw: np.ndarray, tariff_per_kwh: np.ndarray, eva_energy_kwh: np.ndarray,
                      energy_moved_kwh: np.ndarray) -> np.ndarray:
    """(B, G, 28) float32 from the windows (B, 24), tariffs c^k (B,), E^k (B, G) and E^k - E^{k-1} (B, G)."""
    window = np.asarray(window_kw, dtype=float)
    eva_energy = np.asarray(eva_energy_kwh, dtype=float)
    b, g = eva_energy.shape
    obs = np.empty((b, g, PAPER_OBS_DIM), dtype=np.float32)
    obs[:, :, :HISTORY_SLOTS] = window[:, None, :]
    obs[:, :, HISTORY_SLOTS] = eva_energy
    obs[:, :, HISTORY_SLOTS + 1] = row_variance(window)[:, None]
    obs[:, :, HISTORY_SLOTS + 2] = np.asarray(tariff_per_kwh, dtype=float)[:, None]
    obs[:, :, HISTORY_SLOTS + 3] = np.abs(energy_moved_kwh)
    return obs


def row_variance(values: np.ndarray) -> np.ndarray:
    """np.var(values, axis=1) bit for bit (numpy's two-pass mean / squared deviations) without its
    Python-level overhead: the observation needs it every step."""
    n = values.shape[1]
    mean = np.add.reduce(values, axis=1, keepdims=True)
    np.true_divide(mean, n, out=mean)
    deviation = np.subtract(values, mean)
    np.square(deviation, out=deviation)
    return np.add.reduce(deviation, axis=1) / n


# ---------------------------------------------------------------------------------------- scale-free
@dataclass(frozen=True)
class DayContext:
    """What every agent knows of the day before it starts (B parallel days): the day-ahead profiles."""

    exogenous_kw: np.ndarray  # (B, K) P_base - P_pv - P_wt
    tariff_per_kwh: np.ndarray  # (B, K)
    transformer_limit_kw: float
    alpha_per_kw2: float
    start_hour: float
    slot_hours: float
    fleet_size: np.ndarray  # (B,) EVs enrolled in the whole fleet
    round_trip_efficiency: np.ndarray  # (B,) eta_charge * eta_discharge: the share of a kWh stored that comes back

    @property
    def n_slots(self) -> int:
        return int(self.exogenous_kw.shape[1])

    # The common block's day-ahead parts, computed at the first slot that reads them.
    @cached_property
    def tariff_position(self) -> np.ndarray:
        """(B, K) each slot's tariff within the day's, (c - c_min) / (c_max - c_min); 0.5 for a flat tariff."""
        low, high = self.tariff_per_kwh.min(axis=1), self.tariff_per_kwh.max(axis=1)
        return _tariff_position(self.tariff_per_kwh, low, high - low)

    @cached_property
    def price_weights(self) -> np.ndarray:
        """(B, 2) the tariff's spread and its level against the load-fluctuation cost, (c_max - c_min) and c_mean
        over alpha P_lim 1 h, times PRICE_WEIGHT_SCALE."""
        tariff = self.tariff_per_kwh
        price_unit = self.alpha_per_kw2 * self.transformer_limit_kw * 1.0  # currency per kWh of alpha * P_lim over 1 h
        return np.stack([PRICE_WEIGHT_SCALE * (tariff.max(axis=1) - tariff.min(axis=1)) / price_unit,
                         PRICE_WEIGHT_SCALE * tariff.mean(axis=1) / price_unit], axis=1)


@dataclass(frozen=True)
class GroupState:
    """A group's (an EVA's, or the fleet's) state at slot k, (B, G) arrays in kW and kWh."""

    sop_low_kw: np.ndarray  # eq. (7): -sum of the plugged EVs' discharge limits
    sop_high_kw: np.ndarray  # eq. (7): sum of their charge limits
    feasible_low_kw: np.ndarray  # the safety layer's interval (SOP and envelopes)
    feasible_high_kw: np.ndarray
    energy_kwh: np.ndarray  # E^k of the plugged EVs
    plugged_capacity_kwh: np.ndarray
    energy_needed_kwh: np.ndarray  # sum of max(target - e, 0) over the plugged EVs
    energy_moved_kwh: np.ndarray  # E^k - E^{k-1} (battery side)
    plugged_count: np.ndarray
    enrolled_count: np.ndarray


def _forecast(rows: np.ndarray, k: int) -> np.ndarray:
    """(B, FORECAST_SLOTS): rows[:, k:k + FORECAST_SLOTS], zero past the day's end."""
    out = np.zeros((rows.shape[0], FORECAST_SLOTS))
    ahead = rows[:, k:k + FORECAST_SLOTS]
    out[:, :ahead.shape[1]] = ahead
    return out


def _tariff_position(tariff: np.ndarray, low: np.ndarray, spread: np.ndarray) -> np.ndarray:
    flat = spread <= 0.0
    return np.where(flat[:, None], 0.5, (tariff - low[:, None]) / np.where(flat, 1.0, spread)[:, None])


def _ratio(numerator: np.ndarray, denominator: np.ndarray) -> np.ndarray:
    """numerator / denominator, 0 where the denominator is 0 (an EVA with no EV plugged in)."""
    positive = denominator > 0.0
    return np.where(positive, numerator / np.where(positive, denominator, 1.0), 0.0)


def common_features(day: DayContext, k: int, window_kw: np.ndarray) -> np.ndarray:
    """(B, len(COMMON_FEATURES)) for slot k; past the day's end (k = K) the last slot's clock and prices."""
    limit = day.transformer_limit_kw
    n_slots = day.n_slots
    slot = min(k, n_slots - 1)
    b = day.exogenous_kw.shape[0]
    hour = 2.0 * np.pi * ((day.start_hour + k * day.slot_hours) % 24.0) / 24.0
    window = np.asarray(window_kw, dtype=float)
    exogenous_now = day.exogenous_kw[:, slot] if k < n_slots else window[:, -1]
    common = np.empty((b, _COMMON))
    # column by column, not np.stack: this runs for every agent and slot
    common[:, 0], common[:, 1] = k / n_slots, (n_slots - k) / FORECAST_SLOTS
    common[:, 2], common[:, 3] = np.sin(hour), np.cos(hour)
    common[:, 4] = exogenous_now / limit
    common[:, 5] = np.add.reduce(window, axis=1) / window.shape[1] / limit  # window.mean(axis=1), as numpy computes it
    common[:, 6] = np.sqrt(row_variance(window)) / limit  # window.std(axis=1)
    common[:, _FORECAST] = _forecast(day.exogenous_kw, k) / limit
    position = day.tariff_position
    tariff_now = _FORECAST.stop
    common[:, tariff_now] = position[:, slot]
    common[:, tariff_now + 1:tariff_now + 1 + FORECAST_SLOTS] = _forecast(position, k)
    common[:, tariff_now + 1 + FORECAST_SLOTS:] = day.price_weights
    return common


def extensive_features(day: DayContext, group: GroupState) -> np.ndarray:
    """(B, G, len(EXTENSIVE_FEATURES)): the group's sums over P_lim (kW), P_lim * dt (kWh) or the fleet size."""
    limit = day.transformer_limit_kw
    slot_energy = limit * day.slot_hours  # kWh of one slot at the limit
    fleet = np.asarray(day.fleet_size, dtype=float)[:, None]
    return np.stack([
        group.sop_low_kw / limit, group.sop_high_kw / limit, group.feasible_low_kw / limit,
        group.feasible_high_kw / limit, group.energy_kwh / slot_energy, group.plugged_capacity_kwh / slot_energy,
        group.energy_needed_kwh / slot_energy, np.abs(group.energy_moved_kwh) / slot_energy,
        group.plugged_count / fleet, group.enrolled_count / fleet,
    ], axis=-1)


def _at(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """(...,) values[..., index] of each row of values (..., n) (np.take_along_axis without building its index arrays)."""
    return values.reshape(-1, values.shape[-1])[np.arange(index.size), index.ravel()].reshape(index.shape)


def valley_level(forecast: np.ndarray, slots_left: np.ndarray, energy: np.ndarray) -> np.ndarray:
    """(...,) the level L with sum_{j < slots_left} max(L - x_j, 0) = energy (water filling of the
    forecast x (..., FORECAST_SLOTS) from below; energy in units of x times one slot)."""
    n = np.arange(1, forecast.shape[-1] + 1)
    inside = n <= slots_left[..., None]
    ordered = np.sort(np.where(inside, forecast, np.inf), axis=-1)
    levels = (energy[..., None] + np.cumsum(np.where(inside, ordered, 0.0), axis=-1)) / n
    # the fill covers the n lowest slots while the level stays at or above the n-th lowest
    covered = inside & (ordered <= levels)
    last = np.maximum(covered.sum(axis=-1) - 1, 0)
    return _at(levels, last)


def power_to_action(power: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Where power lands in the action coordinates of [low, high] (eq. 7: a = 2 (P - low) / (high - low) - 1); 0 when empty."""
    span = high - low
    return np.where(span > 0.0, 2.0 * _ratio(power - low, span) - 1.0, 0.0)


def derived_features(extensive: np.ndarray, common: np.ndarray) -> np.ndarray:
    """(..., len(DERIVED_FEATURES)) from the extensive block and the common block (broadcast over the groups)."""
    (sop_low, sop_high, feasible_low, feasible_high, energy, capacity, needed, moved, plugged,
     enrolled) = np.moveaxis(extensive, -1, 0)
    slots_to_need = np.clip(_ratio(needed, sop_high), 0.0, MAX_SLOTS_TO_NEED)
    forecast = common[..., None, _FORECAST]  # the groups' rows alike: broadcast, one sort for them all
    slots_left = np.rint(common[..., None, _SLOTS_LEFT] * FORECAST_SLOTS)
    level = valley_level(forecast, slots_left, _ratio(needed, enrolled))
    valley_power = enrolled * np.maximum(level - forecast[..., 0], 0.0)
    columns = (_ratio(energy, capacity), _ratio(needed, capacity),
               power_to_action(feasible_low, sop_low, sop_high), power_to_action(feasible_high, sop_low, sop_high),
               _ratio(plugged, enrolled), slots_to_need, _ratio(moved, capacity), level, valley_power,
               np.clip(power_to_action(valley_power, sop_low, sop_high), -VALLEY_ACTION_CLIP, VALLEY_ACTION_CLIP),
               np.clip(power_to_action(valley_power, feasible_low, feasible_high), -VALLEY_ACTION_CLIP, VALLEY_ACTION_CLIP))
    derived = np.empty(needed.shape + (len(DERIVED_FEATURES),))
    for i, column in enumerate(columns):  # column by column, not np.stack: this runs for every agent and slot
        derived[..., i] = column
    return derived


def flat_load_power(obs: np.ndarray) -> np.ndarray:
    """(...,) the flat-load rule's power for each group (in P_lim) from scale-free observations (..., SCALE_FREE_OBS_DIM)."""
    obs = np.asarray(obs, dtype=np.float64)
    forecast = obs[..., _FORECAST]
    slots_left = np.clip(np.rint(obs[..., _SLOTS_LEFT] * FORECAST_SLOTS), 1, FORECAST_SLOTS)
    inside = np.arange(FORECAST_SLOTS) < slots_left[..., None]
    enrolled = obs[..., _FEATURE["enrolled_count"]]
    need = _ratio(obs[..., _FEATURE["energy_needed"]], enrolled)
    level = (np.where(inside, forecast, 0.0).sum(axis=-1) + need) / slots_left
    return enrolled * (level - forecast[..., 0])


@dataclass(frozen=True)
class DeadlineInputs:
    """What the deadline_flat rule reads beside the observation (deadline_inputs)."""

    needs_by: np.ndarray  # (..., FORECAST_SLOTS) energy the group's EVs need by each boundary ahead, P_lim * dt
    horizon_slots: np.ndarray  # (...,) slots until the group's last plugged EV leaves (0: none plugged)
    tariff_tilt: np.ndarray  # (...,) tariff_tilt of the day
    discharge_band: np.ndarray  # (...,) discharge_band of the day


def deadline_inputs(need_kwh: np.ndarray, plugged: np.ndarray, departure_slot: np.ndarray, k: int,
                    group_one_hot: np.ndarray, slot_energy_kwh: float, tariff_tilt: np.ndarray,
                    discharge_band: np.ndarray) -> DeadlineInputs:
    """(B, G) DeadlineInputs from the EVs' need_kwh (B, N; 0 for an EV not plugged in), plugged mask
    and departure slots (B, N) at slot k, their groups (N, G), P_lim * dt and the day's (B,) tariff_tilt
    and discharge_band. Entry j of needs_by sums
    the need of the EVs that leave at boundary k + 1 + j or earlier (the last entry: every EV, also
    one leaving past the forecast)."""
    departure = np.asarray(departure_slot)
    offset = np.clip(departure - k - 1, 0, FORECAST_SLOTS - 1)
    by_offset = np.asarray(need_kwh, dtype=float)[..., None] * (offset[..., None] == np.arange(FORECAST_SLOTS))
    needs_by = np.cumsum(np.einsum("bnj,ng->bgj", by_offset, group_one_hot), axis=-1) / slot_energy_kwh
    slots_to_departure = np.where(plugged, departure - k, 0)
    horizon = np.max(np.where(np.asarray(group_one_hot).T[None, :, :] > 0, slots_to_departure[:, None, :], 0), axis=-1)

    def per_group(per_day: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.asarray(per_day, dtype=float)[:, None], horizon.shape)

    return DeadlineInputs(needs_by=needs_by, horizon_slots=horizon, tariff_tilt=per_group(tariff_tilt),
                          discharge_band=per_group(discharge_band))


def tariff_tilt(day: DayContext) -> np.ndarray:
    """(B,) how far the cost-optimal load leans away from flat per unit of tariff position, in P_lim.

    Minimising alpha sigma^2 + sum_k c_k p_k dt over the day's loads y_k = x_k + p_k, with the
    energy fixed (so the mean load is), gives y_k = L - K dt (c_k - c_mean) / (2 alpha): the load is
    flat where the tariff is, lower where it is dear. With c = c_min + spread * position the lean is
    tilt * (position_k - its mean), tilt = K dt spread / (2 alpha P_lim)."""
    spread = day.tariff_per_kwh.max(axis=1) - day.tariff_per_kwh.min(axis=1)
    return day.n_slots * day.slot_hours * spread / (2.0 * day.alpha_per_kw2 * day.transformer_limit_kw)


def discharge_band(day: DayContext) -> np.ndarray:
    """(B,) how far above the charging level the leaned load must lie before discharging pays, in P_lim.

    The marginal cost of grid power in slot k is (2 alpha / K)(y_k - y_mean) + c_k dt, which is
    (2 alpha P_lim / K) (y~_k - R) on the leaned load y~ (tariff_tilt) for a constant R. A kWh stored
    is worth mu: charging slots stand at mu eta_c, discharging ones at mu / eta_d, so the discharge
    level lies above the charging level L by (L - R)(1 / (eta_c eta_d) - 1). With y_mean at L,
    L - R = K dt c_mean / (2 alpha P_lim): a round trip's loss at the day's mean price (0 for a mean
    price at or below 0, where storing costs nothing)."""
    loss_per_kwh = np.maximum(day.tariff_per_kwh.mean(axis=1), 0.0) * (1.0 / day.round_trip_efficiency - 1.0)
    return day.n_slots * day.slot_hours * loss_per_kwh / (2.0 * day.alpha_per_kw2 * day.transformer_limit_kw)


def banded_power(level: np.ndarray, forecast: np.ndarray, band: np.ndarray) -> np.ndarray:
    """A slot's power on the leaned forecast x: charge up to the level L, idle while x lies within
    the band above it, discharge down to L + band above that."""
    return np.maximum(level - forecast, 0.0) + np.minimum(level + band - forecast, 0.0)


def banded_level(forecast: np.ndarray, slots_left: np.ndarray, energy: np.ndarray, band: np.ndarray) -> np.ndarray:
    """(...,) the level L with sum_{j < slots_left} banded_power(L, x_j, band) = energy (a flat fill of the
    forecast x (..., FORECAST_SLOTS) with a dead band; band 0: the flat level (sum x + energy) / n).

    The sum is piecewise linear and increasing in L, its kinks at x_j - band and x_j: it is evaluated at
    every kink and L interpolated between the two around the energy (beyond them its slope is n)."""
    n = np.asarray(slots_left).astype(np.int64)
    inside = np.arange(forecast.shape[-1]) < n[..., None]
    band = np.asarray(band, dtype=np.float64)[..., None]
    # the kinks of the inside slots, in order; the outside slots' (inf) sort last, from index 2 n on
    kinks = np.sort(np.where(np.concatenate([inside, inside], axis=-1),
                             np.concatenate([forecast - band, forecast], axis=-1), np.inf), axis=-1)
    levels = np.where(np.isfinite(kinks), kinks, 0.0)[..., None]
    at_kinks = np.where(inside[..., None, :], banded_power(levels, forecast[..., None, :], band[..., None]),
                        0.0).sum(axis=-1)
    energy = np.asarray(energy, dtype=np.float64)
    last = 2 * n - 1
    reached = (at_kinks >= energy[..., None]) & (np.arange(kinks.shape[-1]) <= last[..., None])
    first = np.where(reached.any(axis=-1), reached.argmax(axis=-1), last + 1)

    def kink(index):
        return _at(kinks, index), _at(at_kinks, index)

    low_kink, low_energy = kink(np.maximum(first - 1, 0))
    high_kink, high_energy = kink(np.minimum(first, last))
    below_every_kink = high_kink - (high_energy - energy) / n
    above_every_kink = high_kink + (energy - high_energy) / n
    span = np.where(high_energy > low_energy, high_energy - low_energy, 1.0)
    between = low_kink + (energy - low_energy) * (high_kink - low_kink) / span
    return np.where(first == 0, below_every_kink, np.where(first > last, above_every_kink, between))


def deadline_flat_power(obs: np.ndarray, deadline: DeadlineInputs) -> np.ndarray:
    """(...,) the deadline-aware, tariff-leaning flat-load rule's power (in P_lim).

    The horizon is the slots left until the group's last plugged EV leaves (the day's end when none
    is plugged): what its EVs move must be moved by then. Over it, the target is the forecast x leaned
    by the tariff, x~_j = x_j + s tilt (position_j - mean over the horizon), s = TARIFF_LEAN_SHARE of
    the lean tariff_tilt finds cost-optimal. The level L fills the horizon's x~ with the group's need
    scaled to the fleet by the enrolled share e, discharging only where x~ lies above L by more than
    the day's discharge_band (banded_level; with no band, flat_load_power's level), raised where EVs
    leave sooner: for every boundary j + 1 ahead by which the group's EVs need D_j, L must fill the
    first j + 1 slots of x~ from below with D_j / e: L = max(L, max_j valley_level(x~[:j + 1], D_j / e)).
    The power is e banded_power(L, x~_k); discharge comes from the EVs that stay."""
    obs = np.asarray(obs, dtype=np.float64)
    slots_left = np.clip(np.rint(obs[..., _SLOTS_LEFT] * FORECAST_SLOTS), 1, FORECAST_SLOTS)
    horizon = np.asarray(deadline.horizon_slots)
    slots_left = np.where(horizon > 0, np.minimum(slots_left, horizon), slots_left)
    inside = np.arange(FORECAST_SLOTS) < slots_left[..., None]
    tariff_position = obs[..., _TARIFF_FORECAST]
    position_mean = np.where(inside, tariff_position, 0.0).sum(axis=-1) / slots_left
    lean = (TARIFF_LEAN_SHARE * np.asarray(deadline.tariff_tilt, dtype=np.float64)[..., None]
            * (tariff_position - position_mean[..., None]))
    forecast = np.where(inside, obs[..., _FORECAST] + lean, 0.0)
    enrolled = obs[..., _FEATURE["enrolled_count"]]
    need = _ratio(obs[..., _FEATURE["energy_needed"]], enrolled)
    band = np.asarray(deadline.discharge_band, dtype=np.float64)
    flat_level = banded_level(forecast, slots_left, need, band)
    prefix = np.arange(1, FORECAST_SLOTS + 1)
    prefix_left = np.minimum(prefix, slots_left[..., None])
    needs = np.asarray(deadline.needs_by, dtype=np.float64)
    prefix_levels = valley_level(forecast[..., None, :], prefix_left, _ratio(needs, enrolled[..., None]))
    binding = (needs > 0.0) & (prefix <= slots_left[..., None])
    level = np.maximum(flat_level, np.where(binding, prefix_levels, -np.inf).max(axis=-1))
    return enrolled * banded_power(level, forecast[..., 0], band)


def reference_action(obs: np.ndarray, action_reference: str, action_range: str,
                     deadline: DeadlineInputs | None = None) -> np.ndarray:
    """(...,) a_ref: where the reference's power lands in the action coordinates of `action_range`
    (eq. 7's SOP limits or the feasible interval), clipped to [-1, 1]; 0 for the reference ``none``.
    ``deadline_flat`` reads its DeadlineInputs beside the observation."""
    if action_reference not in ACTION_REFERENCES:
        raise ValueError(f"action_reference = {action_reference!r}: must be one of {', '.join(ACTION_REFERENCES)}")
    obs = np.asarray(obs, dtype=np.float64)
    if action_reference == "none":
        return np.zeros(obs.shape[:-1])
    if action_reference == "deadline_flat" and deadline is None:
        raise ValueError("action_reference = 'deadline_flat' needs its DeadlineInputs (observation.deadline_inputs)")
    power = flat_load_power(obs) if action_reference == "flat_load" else deadline_flat_power(obs, deadline)
    low, high = ("sop_low", "sop_high") if action_range == "sop" else ("feasible_low", "feasible_high")
    return np.clip(power_to_action(power, obs[..., _FEATURE[low]], obs[..., _FEATURE[high]]), -1.0, 1.0)


def scale_free_observation(day: DayContext, k: int, window_kw: np.ndarray, group: GroupState) -> np.ndarray:
    """(B, G, SCALE_FREE_OBS_DIM) float32: the common block, the group's extensive and derived blocks."""
    common = common_features(day, k, window_kw)
    extensive = extensive_features(day, group)
    b, g = extensive.shape[:2]
    obs = np.empty((b, g, SCALE_FREE_OBS_DIM), dtype=np.float32)
    obs[:, :, :_COMMON] = common[:, None, :]
    obs[:, :, _EXTENSIVE] = extensive
    obs[:, :, _EXTENSIVE.stop:] = derived_features(extensive, common)
    return obs


def fleet_observation(agent_obs: np.ndarray) -> np.ndarray:
    """(..., G, SCALE_FREE_OBS_DIM) -> (..., 1, SCALE_FREE_OBS_DIM): the whole fleet as one group.

    The common block of agent 0, the extensive block summed over the EVAs and the derived block
    recomputed from those sums: exactly scale_free_observation of the fleet's GroupState.
    """
    obs = np.asarray(agent_obs, dtype=np.float64)
    fleet = obs[..., :1, :].copy()
    summed = obs[..., _EXTENSIVE].sum(axis=-2)
    fleet[..., 0, _EXTENSIVE] = summed
    fleet[..., 0, _EXTENSIVE.stop:] = derived_features(summed[..., None, :], fleet[..., 0, :_COMMON])[..., 0, :]
    return fleet
