"""Safety layer of the CMDP (paper Section III-A, "Cost"; constraints 5-7): project the EVAs' proposed
powers for one slot onto the feasible set and flag the proposals that were not in it.

Feasible set for slot k of one day, EVA g with EVs n in g:
- every EV ends the slot inside its energy envelope [e_min_n^{k+1}, e_max_n^{k+1}] with a power
  inside its SOP/charger limits. v2g_ros.core.envelopes.ev_power_bounds_kw turns that into a power
  interval [low_n, high_n]; the EVA's interval is [sum low_n, sum high_n]. Because the envelopes are
  invariant (envelopes.py), staying inside it every slot keeps the rest of the day feasible: every
  EV can still reach its departure target. It also implies eq. (5) for every k1 > k2 (the sum of
  per-EV feasible energy changes lies inside Wen et al.'s aggregate bounds) and eq. (7).
- the grid load P^k = P_exo^k + sum_g P_g stays inside [P_grid_min, S cos(phi)] (eq. 6), a limit
  the EVAs share.
Projection: each EVA's proposal is first clipped into its own interval (the nearest feasible power
of that EVA). If the clipped total still breaks eq. (6), the excess is taken from the EVAs in
proportion to the room each has left in the needed direction (p_g - low_g when the load is too
high, high_g - p_g when too low): a rule that does not depend on the EVAs' order. When even every
EVA at its bound breaks eq. (6) (EVs that must charge now), the EVs' departure requirements win:
the EVAs stay at that bound and the day is flagged grid_infeasible.
NaN or infinite proposals are violations; they are replaced by the EVA's zero-power point
clip(0, low_g, high_g) and never propagated.
Cost (CMDP, {0, 1} per EVA): 1 when the EVA's proposal was not finite, was outside its interval,
or was cut to satisfy the shared grid limit, or, on a grid_infeasible slot, when its power pushes
the load past the broken bound (the EVs' needs were left too late for the transformer).
Later slots' transformer headroom enters through the envelopes: the env passes the grid-aware lower
envelopes of envelopes.grid_aware_lower_envelope_kwh, which keep enough energy in the EVs that their
forced charging later fits under eq. (6) (docs/model.md, "Look-ahead of eq. (6)").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Powers within this of a bound count as on it (floating-point noise of sums over hundreds of EVs).
DEFAULT_TOLERANCE_KW = 1e-6


@dataclass
class Projection:
    """Result for B days x G EVAs of one slot."""

    power_kw: np.ndarray  # (B, G) projected EVA powers
    judged_kw: np.ndarray  # (B, G) the proposals as judged: a non-finite one stands as the zero-power point
    cost: np.ndarray  # (B, G) float, 1.0 where the proposal violated a constraint
    raw_violation: np.ndarray  # (B, G) bool, the same as cost
    outside_eva_interval: np.ndarray  # (B, G) bool: non-finite or outside [low_g, high_g] (eqs. 5, 7, envelopes)
    cut_by_grid_limit: np.ndarray  # (B, G) bool: reduced for eq. (6), or pushing past it when infeasible
    grid_infeasible: np.ndarray  # (B,) bool: eq. (6) cannot hold even at the EVAs' bounds


def eva_power_interval_kw(low_ev_kw: np.ndarray, high_ev_kw: np.ndarray, eva_one_hot: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Per-EVA interval (B, G): sums of the per-EV intervals (B, N) with eva_one_hot (N, G)."""
    return low_ev_kw @ eva_one_hot, high_ev_kw @ eva_one_hot


def project_eva_power(
    proposed_kw: np.ndarray,
    eva_low_kw: np.ndarray,
    eva_high_kw: np.ndarray,
    exogenous_load_kw: np.ndarray,
    grid_min_kw: float,
    grid_max_kw: float,
    tolerance_kw: float = DEFAULT_TOLERANCE_KW,
) -> Projection:
    """Nearest feasible EVA powers (B, G) for one slot; exogenous_load_kw (B,) is P_base - P_pv - P_wt."""
    proposed_kw = np.asarray(proposed_kw, dtype=float)
    finite = np.isfinite(proposed_kw)
    outside = (proposed_kw < eva_low_kw - tolerance_kw) | (proposed_kw > eva_high_kw + tolerance_kw)
    if finite.all():
        candidate = proposed_kw
    else:
        candidate = np.where(finite, proposed_kw, np.clip(0.0, eva_low_kw, eva_high_kw))
        outside = ~finite | (candidate < eva_low_kw - tolerance_kw) | (candidate > eva_high_kw + tolerance_kw)
    power = candidate.clip(eva_low_kw, eva_high_kw)

    load = exogenous_load_kw + power.sum(axis=-1)
    cut_down = load - grid_max_kw > tolerance_kw  # reduce charging
    cut_up = grid_min_kw - load > tolerance_kw  # reduce discharging
    if cut_down.any() or cut_up.any():
        power, cut = _share_grid_cut(power, load, cut_down, cut_up, eva_low_kw, eva_high_kw, grid_min_kw, grid_max_kw,
                                     tolerance_kw)
        final_load = exogenous_load_kw + power.sum(axis=-1)
    else:  # eq. (6) holds after the clip: nothing to cut (the cut step would leave power as it is)
        cut = np.zeros(power.shape, dtype=bool)
        final_load = load
    over = final_load > grid_max_kw + tolerance_kw
    under = final_load < grid_min_kw - tolerance_kw
    grid_infeasible = over | under
    if grid_infeasible.any():
        # Eq. (6) still broken: every EVA pushing the load past the bound shares the violation.
        cut = cut | (over[:, None] & (power > tolerance_kw)) | (under[:, None] & (power < -tolerance_kw))
    violation = outside | cut
    return Projection(
        power_kw=power,
        judged_kw=candidate,
        cost=violation.astype(float),
        raw_violation=violation,
        outside_eva_interval=outside,
        cut_by_grid_limit=cut,
        grid_infeasible=grid_infeasible,
    )


def _share_grid_cut(power, load, cut_down, cut_up, eva_low_kw, eva_high_kw, grid_min_kw, grid_max_kw, tolerance_kw):
    """Take the eq. (6) excess from the EVAs in proportion to their room in the needed direction;
    returns the new powers (B, G) and which EVAs were cut."""
    excess_high = load - grid_max_kw
    excess_low = grid_min_kw - load
    room_down = power - eva_low_kw
    room_up = eva_high_kw - power
    total_down = room_down.sum(axis=-1)
    total_up = room_up.sum(axis=-1)
    share_down = np.divide(room_down, total_down[:, None], out=np.zeros_like(power), where=total_down[:, None] > 0)
    share_up = np.divide(room_up, total_up[:, None], out=np.zeros_like(power), where=total_up[:, None] > 0)
    down = np.minimum(excess_high, total_down)[:, None] * share_down
    up = np.minimum(excess_low, total_up)[:, None] * share_up
    power = np.where(cut_down[:, None], power - down, power)
    power = np.where(cut_up[:, None], power + up, power)
    power = np.clip(power, eva_low_kw, eva_high_kw)
    cut = (cut_down[:, None] & (room_down > tolerance_kw)) | (cut_up[:, None] & (room_up > tolerance_kw))
    return power, cut
