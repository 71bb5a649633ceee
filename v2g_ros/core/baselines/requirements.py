"""Per-EV energy requirements shared by the baselines: power caps, SOC bounds, departure energy.

Conventions of v2g_ros.core.scenario: energy boundaries e[n, k] at the start of slot k (K + 1 of
them), EV n plugged in for arrival_slot <= k < departure_slot, grid-side power positive = charging.

The departure requirement of a strategy is either
- "target": e[departure] >= soc_departure_target * Q (the paper's departure window, eq. 5), or
- "full": e[departure] >= soc_max * Q ("charge until the battery is full", BL1-BL3 in Sec. IV-C).
Either is capped by what the EV can reach at all: charging at full power from arrival (the BL1
trajectory, which is the energy-maximising one). An EV whose *target* exceeds that is reported as
UnreachableTarget and solved with its requirement relaxed to the reachable energy (documented in
docs/results.md); "full" is by definition capped at the reachable energy and never reported.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from v2g_ros.core.scenario import Scenario

DEPARTURE_RULES = ("target", "full")
FULL_SLACK_KWH = 5e-4  # half the evaluation's ENERGY_TOLERANCE_KWH


class StrategyError(RuntimeError):
    """A strategy could not produce a valid schedule for a day (solver failure, infeasible day)."""

    def __init__(self, strategy: str, seed: int | None, message: str):
        super().__init__(f"strategy {strategy!r}, day seed {seed}: {message}")
        self.strategy = strategy
        self.seed = seed
        self.message = message

    def __reduce__(self):
        # Raised in an evaluation worker process, it is pickled back to the parent with its fields.
        return (StrategyError, (self.strategy, self.seed, self.message))


@dataclass(frozen=True)
class UnreachableTarget:
    """An EV whose departure target cannot be met even charging at full power from arrival."""

    ev_id: int
    target_soc: float
    reachable_soc: float

    def __str__(self) -> str:
        return f"EV {self.ev_id}: target SOC {self.target_soc:.3f} unreachable, at most {self.reachable_soc:.3f}"


@dataclass
class EnergyLimits:
    """Bounds of the optimisation baselines, expressed relative to each EV's arrival energy.

    delta_low_kwh / delta_high_kwh (N, K): bounds on e[n, k + 1] - e_arrival[n] (boundaries 1..K).
    charge_cap_kw / discharge_cap_kw (N, K): grid-side power caps, zero where not plugged in.
    """

    arrival_energy_kwh: np.ndarray
    delta_low_kwh: np.ndarray
    delta_high_kwh: np.ndarray
    charge_cap_kw: np.ndarray
    discharge_cap_kw: np.ndarray
    departure_energy_kwh: np.ndarray  # the required departure energy after capping / relaxing
    unreachable: list[UnreachableTarget]


def power_caps_kw(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """(N, K) charger caps (charge, discharge as positive numbers), zero outside the plugged window."""
    fleet = scenario.fleet
    plugged = fleet.plugged_mask(scenario.time.n_slots)
    return (
        np.where(plugged, fleet.p_charge_max_kw[:, None], 0.0),
        np.where(plugged, fleet.p_discharge_max_kw[:, None], 0.0),
    )


def energy_limits(
    scenario: Scenario,
    reachable_energy_kwh: np.ndarray,
    departure_rule: str,
    strategy: str,
    charge_cap_kw: np.ndarray | None = None,
    discharge_cap_kw: np.ndarray | None = None,
) -> EnergyLimits:
    """Energy bounds of every EV for one day under `departure_rule` ("target" or "full").

    reachable_energy_kwh (N,): the most energy each EV can hold at departure (BL1's departure energy).
    An EV arriving outside [soc_min, soc_max] (possible with user CSV data) keeps its arrival energy
    as the bound on that side, so the day stays feasible without letting it move further out.
    """
    if departure_rule not in DEPARTURE_RULES:
        raise ValueError(f"departure_rule {departure_rule!r} is not one of {DEPARTURE_RULES}")
    fleet = scenario.fleet
    n_slots = scenario.time.n_slots
    capacity = fleet.capacity_kwh
    arrival = fleet.soc_arrival * capacity
    low_soc_kwh = np.minimum(fleet.soc_min * capacity, arrival)
    high_soc_kwh = np.maximum(fleet.soc_max * capacity, arrival)

    wanted_soc = fleet.soc_departure_target if departure_rule == "target" else fleet.soc_max
    wanted = wanted_soc * capacity
    departure = np.minimum(wanted, reachable_energy_kwh)
    # A tolerance of 1e-6 of capacity keeps round-off in the BL1 simulation from being reported.
    short = (wanted - reachable_energy_kwh) > 1e-6 * capacity
    unreachable = []
    if departure_rule == "target":
        unreachable = [
            UnreachableTarget(int(fleet.ev_id[n]), float(wanted_soc[n]), float(reachable_energy_kwh[n] / capacity[n]))
            for n in np.flatnonzero(short)
        ]
        if unreachable:
            warnings.warn(
                f"strategy {strategy!r}, day seed {scenario.seed}: {len(unreachable)} EV(s) cannot reach their "
                f"departure target, solved with the target relaxed to the reachable SOC: "
                + "; ".join(str(u) for u in unreachable[:5])
                + (" ..." if len(unreachable) > 5 else ""),
                stacklevel=3,
            )

    # The requirement sits FULL_SLACK_KWH below soc_max and below the reachable energy: an interior
    # point solver needs a non-empty interior (at 5,000 EVs Clarabel otherwise reports false
    # infeasibility). Half the evaluation's energy tolerance, so it is never counted as a violation.
    departure = np.minimum(departure, np.maximum(np.minimum(high_soc_kwh, reachable_energy_kwh) - FULL_SLACK_KWH, low_soc_kwh))
    boundary = np.arange(1, n_slots + 1)[None, :]  # boundary index of column j is j + 1
    after_departure = boundary >= fleet.departure_slot[:, None]
    low = np.where(after_departure, np.maximum(departure, low_soc_kwh)[:, None], low_soc_kwh[:, None])
    high = np.broadcast_to(high_soc_kwh[:, None], low.shape)
    if charge_cap_kw is None or discharge_cap_kw is None:
        charge_cap_kw, discharge_cap_kw = power_caps_kw(scenario)
    return EnergyLimits(
        arrival_energy_kwh=arrival,
        delta_low_kwh=low - arrival[:, None],
        delta_high_kwh=high - arrival[:, None],
        charge_cap_kw=charge_cap_kw,
        discharge_cap_kw=discharge_cap_kw,
        departure_energy_kwh=departure,
        unreachable=unreachable,
    )


def grid_side_power_limits_kw(scenario: Scenario, soc: np.ndarray, battery_params) -> tuple[np.ndarray, np.ndarray]:
    """Grid-side (charge, discharge) power limits at SOC `soc` (N,) or (N, K): charger and SOP.

    battery.sop_limits_kw gives the battery-side SOP over one slot (Appendix B). Grid-side power p
    puts eta_c p into the battery when charging and takes |p| / eta_d out when discharging, so the
    grid-side limits are min(charger, SOP_ch / eta_c) and min(charger, SOP_dis * eta_d): the
    SOC-based part of the SOP then matches the energy headroom exactly.
    """
    from v2g_ros.core import battery

    fleet = scenario.fleet
    expand = (slice(None),) + (None,) * (np.ndim(soc) - 1)
    capacity = fleet.capacity_kwh[expand]
    sop_charge, sop_discharge = battery.sop_limits_kw(
        soc, capacity, battery_params, scenario.time.slot_hours, fleet.soc_min[expand], fleet.soc_max[expand]
    )
    return (
        np.minimum(fleet.p_charge_max_kw[expand], sop_charge / scenario.eta_charge),
        np.minimum(fleet.p_discharge_max_kw[expand], sop_discharge * scenario.eta_discharge),
    )
