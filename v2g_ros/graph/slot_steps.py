"""The per-slot steps of the in-process environment (core env.py) as the graph's nodes call them,
on the subset of EVs or EVAs a node owns: calls into the core, no equation of their own. The parity
test checks that the graph's day equals core env.run_policy_day to 1e-9. The day they run on is
core days.DayModel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from v2g_ros.core import battery, envelopes, observation, safety
from v2g_ros.core.days import DayModel


def slot_power_limits_kw(day: DayModel, index: np.ndarray, energy_kwh: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
    """(charge, discharge) grid-side limits >= 0 of EVs `index` for one slot, as core env.py's
    _prepare_slot computes them: battery SOP over one slot (Appendix B, core battery.sop_limits_kw)
    taken to the grid side (/ eta_charge, * eta_discharge) and capped by the charger."""
    fleet = day.scenario.fleet
    capacity = fleet.capacity_kwh[index]
    soc = np.clip(energy_kwh / capacity, 0.0, 1.0)
    charge_sop, discharge_sop = battery.sop_limits_kw(soc, capacity, day.battery_params, day.dt_h,
                                                      fleet.soc_min[index], fleet.soc_max[index])
    return (np.minimum(fleet.p_charge_max_kw[index], charge_sop / day.scenario.eta_charge),
            np.minimum(fleet.p_discharge_max_kw[index], discharge_sop * day.scenario.eta_discharge))


def next_energy_kwh(day: DayModel, energy_kwh: np.ndarray, power_kw: np.ndarray) -> np.ndarray:
    return battery.apply_power_kwh(energy_kwh, power_kw, day.dt_h, day.scenario.eta_charge,
                                   day.scenario.eta_discharge)


def soh_after_day(day: DayModel, index: np.ndarray, energy_trajectory_kwh: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(SOH %, equivalent full cycles) of EVs `index` after the day's energy trajectory (N, K+1)."""
    capacity = day.scenario.fleet.capacity_kwh[index]
    state = battery.initial_aging_state(index.size, day.battery_params)
    soh, new_state = battery.age_over_trajectory(energy_trajectory_kwh / capacity[:, None], state,
                                                 day.battery_params, day.dt_h)
    return soh, new_state.equivalent_full_cycles


def stake_kwh(day: DayModel, index: np.ndarray) -> np.ndarray:
    """PoS stake: the fraction pos.stake_fraction of the arrival energy (core pos params)."""
    return day.pos_params.stake_fraction * day.arrival_energy_kwh[index]


def ev_power_bounds_kw(day: DayModel, energy_kwh, e_min_next_kwh, e_max_next_kwh, p_charge_max_kw,
                       p_discharge_max_kw, plugged) -> tuple[np.ndarray, np.ndarray]:
    return envelopes.ev_power_bounds_kw(energy_kwh, e_min_next_kwh, e_max_next_kwh, p_charge_max_kw,
                                        p_discharge_max_kw, plugged, day.scenario.eta_charge,
                                        day.scenario.eta_discharge, day.dt_h)


def project_eva_power(day: DayModel, k: int, proposed_kw: np.ndarray, eva_low_kw: np.ndarray,
                      eva_high_kw: np.ndarray, reserved_kw: float = 0.0) -> safety.Projection:
    """Joint safety projection of the EVAs' proposals (G,) for slot k (core safety.py, eqs. 5-7).
    reserved_kw: feeder load no EVA can steer (lost EVs at their worst case), kept out of eq. (6)'s headroom."""
    grid = day.scenario.grid
    exogenous = day.scenario.profiles.net_exogenous_kw()[k] + reserved_kw
    return safety.project_eva_power(np.asarray(proposed_kw, dtype=float)[None, :], eva_low_kw[None, :],
                                    eva_high_kw[None, :], np.array([exogenous]), grid.tie_line_min_kw,
                                    grid.transformer_limit_kw)


@dataclass(frozen=True)
class EvaAggregate:
    """One EVA's numbers for one slot from its ledger (the EV states of the slot)."""

    energy_kwh: float  # E^k: energy of the plugged-in, available EVs
    power_min_kw: float  # eq. 7: -sum of discharge SOP limits
    power_max_kw: float  # eq. 7: sum of charge SOP limits
    feasible_low_kw: float  # sum of the per-EV bounds (SOP and envelope)
    feasible_high_kw: float
    n_plugged: int
    n_unavailable: int


def participating(ledger: dict[str, np.ndarray]) -> np.ndarray:
    return ledger["plugged_in"].astype(bool) & ledger["available"].astype(bool)


def eva_aggregate(day: DayModel, ledger: dict[str, np.ndarray]) -> EvaAggregate:
    active = participating(ledger)
    low, high = ev_power_bounds_kw(day, ledger["energy_kwh"], ledger["e_min_kwh"], ledger["e_max_kwh"],
                                   ledger["p_charge_max_kw"], ledger["p_discharge_max_kw"], active)
    plugged = ledger["plugged_in"].astype(bool)
    return EvaAggregate(
        energy_kwh=float(np.sum(np.where(active, ledger["energy_kwh"], 0.0))),
        power_min_kw=-float(np.sum(np.where(active, ledger["p_discharge_max_kw"], 0.0))),
        power_max_kw=float(np.sum(np.where(active, ledger["p_charge_max_kw"], 0.0))),
        feasible_low_kw=float(np.sum(low)), feasible_high_kw=float(np.sum(high)),
        n_plugged=int(plugged.sum()), n_unavailable=int((plugged & ~active).sum()),
    )


def action_to_power_kw(action: float, power_min_kw: float, power_max_kw: float) -> float:
    """a in [-1, 1] linearly onto [P_min, P_max] (eq. 7)."""
    return power_min_kw + 0.5 * (float(action) + 1.0) * (power_max_kw - power_min_kw)


def power_to_action(power_kw: float, power_min_kw: float, power_max_kw: float) -> float:
    """Inverse of action_to_power_kw, clipped to [-1, 1]; 0 when the interval is empty."""
    span = power_max_kw - power_min_kw
    if span <= 0:
        return 0.0
    return float(np.clip(2.0 * (power_kw - power_min_kw) / span - 1.0, -1.0, 1.0))


def agent_observation(window_kw: np.ndarray, tariff_per_kwh: float, eva_energy_kwh: float,
                      energy_moved_kwh: float) -> np.ndarray:
    """The paper's 28 raw numbers of one agent (core observation.paper_observation): the 24 grid
    loads P^{k-23..k}, E^k, sigma^2_k of those 24 loads, c^k, |E^k - E^{k-1}|; float32."""
    return observation.paper_observation(np.asarray(window_kw, dtype=float)[None, :], np.array([tariff_per_kwh]),
                                         np.array([[eva_energy_kwh]]), np.array([[energy_moved_kwh]]))[0, 0]


def day_context(day: DayModel) -> observation.DayContext:
    """The day-ahead knowledge every agent holds (one day, B = 1), as core env.py builds it."""
    scenario = day.scenario
    return observation.DayContext(
        exogenous_kw=scenario.profiles.net_exogenous_kw()[None, :], tariff_per_kwh=scenario.profiles.tariff_per_kwh[None, :],
        transformer_limit_kw=scenario.grid.transformer_limit_kw, alpha_per_kw2=scenario.costs.alpha_per_kw2,
        start_hour=scenario.time.start_hour, slot_hours=scenario.time.slot_hours,
        fleet_size=np.array([scenario.fleet.n_ev]),
        round_trip_efficiency=np.array([scenario.eta_charge * scenario.eta_discharge]))


def ledger_needs_kwh(day: DayModel, ledger: dict[str, np.ndarray]) -> np.ndarray:
    """The energy each ledger EV still needs for its departure target (0 when not participating):
    computed once per slot, read by the observation and the deadline inputs."""
    fleet = day.scenario.fleet
    order = day.ev_id_order
    position = order[np.searchsorted(fleet.ev_id, ledger["ev_id"], sorter=order)]
    target_kwh = fleet.soc_departure_target[position] * fleet.capacity_kwh[position]
    return np.where(participating(ledger), np.maximum(target_kwh - ledger["energy_kwh"], 0.0), 0.0)


def agent_deadline_inputs(day: DayModel, tariff_tilt: float, discharge_band: float, k: int,
                          ledger: dict[str, np.ndarray], needed: np.ndarray) -> observation.DeadlineInputs:
    """What the deadline_flat rule reads for one EVA (core observation.deadline_inputs) beside its 1-D
    observation, from each ledger EV's need (ledger_needs_kwh) and the departure slot it reports."""
    scenario = day.scenario
    inputs = observation.deadline_inputs(needed[None, :], participating(ledger)[None, :],
                                         np.asarray(ledger["departure_slot"])[None, :], k, np.ones((needed.size, 1)),
                                         scenario.grid.transformer_limit_kw * scenario.time.slot_hours,
                                         np.array([tariff_tilt]), np.array([discharge_band]))
    return observation.DeadlineInputs(needs_by=inputs.needs_by[0, 0], horizon_slots=inputs.horizon_slots[0, 0],
                                      tariff_tilt=inputs.tariff_tilt[0, 0], discharge_band=inputs.discharge_band[0, 0])


def scale_free_agent_observation(day: DayModel, context: observation.DayContext, eva_id: int, k: int,
                                 window_kw: np.ndarray, ledger: dict[str, np.ndarray], aggregate: "EvaAggregate",
                                 energy_moved_kwh: float, needed: np.ndarray) -> np.ndarray:
    """One agent's scale-free observation (core observation.scale_free_observation) from its
    EVA's ledger of slot k with each EV's need (ledger_needs_kwh), the DSO's 24-load window and the
    day; float32 (SCALE_FREE_OBS_DIM,)."""
    active = participating(ledger)
    group = observation.GroupState(
        sop_low_kw=np.array([[aggregate.power_min_kw]]), sop_high_kw=np.array([[aggregate.power_max_kw]]),
        feasible_low_kw=np.array([[aggregate.feasible_low_kw]]), feasible_high_kw=np.array([[aggregate.feasible_high_kw]]),
        energy_kwh=np.array([[aggregate.energy_kwh]]),
        plugged_capacity_kwh=np.array([[float(np.sum(np.where(active, ledger["capacity_kwh"], 0.0)))]]),
        energy_needed_kwh=np.array([[float(np.sum(needed))]]), energy_moved_kwh=np.array([[energy_moved_kwh]]),
        plugged_count=np.array([[float(np.sum(active))]]),
        enrolled_count=np.array([[float(day.enrolled_per_eva[eva_id])]]))
    return observation.scale_free_observation(context, k, np.asarray(window_kw, dtype=float)[None, :], group)[0, 0]
