"""The battery side of ev_battery nodes: one EV or a batch of EVs, pure numpy, no ROS.

An EvBatteries object holds the state of the EVs one process simulates (one per per-EV node, or
all EVs of an EVA in batched mode) and steps them slot by slot with the core models only:
- energy by energy counting with efficiency (core battery.apply_power_kwh; DEVELOPERS.md convention),
- SOP limits for the slot (core slot_steps.slot_power_limits_kw: battery SOP of Appendix B capped by
  the charger), which the EV applies to its setpoint itself (eq. 24's clip, done by the EV),
- energy envelope e_min/e_max at the next boundary (core envelopes.energy_envelopes_kwh),
- SOH after the day (core battery.age_over_trajectory on the day's SOC trajectory),
- PoS stake locked at arrival (core PosParams.stake_fraction),
- the energy headroom to [soc_min Q, soc_max Q] (core envelopes.ev_power_bounds_kw), which the
  setpoint's clip also applies: the SOP's SOC limit counts cell ampere-hours while the energy counts
  kWh through the efficiency, so at its SOP limit alone an EV at SOC 0.80 would end above soc_max 0.90.
Slot convention (core scenario.py): the state reported for timeslot k is the energy at boundary k;
plugged_in means arrival_slot <= k < departure_slot. Before arrival an EV reports its arrival
values with plugged_in False; after departure its last energy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from v2g_ros.core.days import DayModel
from v2g_ros.core.envelopes import ev_power_bounds_kw
from v2g_ros.graph import slot_steps


@dataclass(frozen=True)
class EvReport:
    """Per-EV arrays (N,) of one EvState per EV, in the order of EvBatteries.ev_ids."""

    timeslot: int
    ev_id: np.ndarray
    eva_id: np.ndarray
    soc: np.ndarray
    energy_kwh: np.ndarray
    capacity_kwh: np.ndarray
    e_min_kwh: np.ndarray
    e_max_kwh: np.ndarray
    p_charge_max_kw: np.ndarray
    p_discharge_max_kw: np.ndarray
    applied_power_kw: np.ndarray
    soh_pct: np.ndarray
    equivalent_full_cycles: np.ndarray
    plugged_in: np.ndarray
    available: np.ndarray
    departure_slot: np.ndarray
    stake_kwh: np.ndarray


class EvBatteries:
    """State of the EVs at `ev_index` (positions in the scenario's fleet) through one day."""

    def __init__(self, day: DayModel, ev_index: np.ndarray):
        self.day = day
        self.index = np.asarray(ev_index, dtype=np.int64)
        fleet = day.scenario.fleet
        self.ev_ids = fleet.ev_id[self.index]
        self.eva_ids = fleet.eva_index[self.index]
        self.capacity_kwh = fleet.capacity_kwh[self.index]
        self.p_charge_hw_kw = fleet.p_charge_max_kw[self.index]
        self.p_discharge_hw_kw = fleet.p_discharge_max_kw[self.index]
        self.arrival_slot = fleet.arrival_slot[self.index]
        self.departure_slot = fleet.departure_slot[self.index]
        self.e_min_kwh = day.e_min_kwh[self.index]
        self.e_max_kwh = day.e_max_kwh[self.index]
        self.soc_min_kwh = fleet.soc_min[self.index] * self.capacity_kwh
        self.soc_max_kwh = fleet.soc_max[self.index] * self.capacity_kwh
        n_slots = day.n_slots
        self.timeslot = 0
        self._limits_slot = -1  # the slot whose SOP limits _limits holds (the energy changes only between slots)
        self._limits: tuple[np.ndarray, np.ndarray] | None = None
        self.energy_kwh = day.arrival_energy_kwh[self.index].copy()
        self.applied_power_kw = np.zeros(self.index.size)
        # Energy at every boundary 0..K, NaN while not plugged (the SOH counts plugged time only).
        self.energy_trajectory_kwh = np.full((self.index.size, n_slots + 1), np.nan)
        self.power_trajectory_kw = np.zeros((self.index.size, n_slots))
        self._record_boundary()
        self.soh_before_pct = day.initial_soh_pct[self.index]
        self.soh_pct = self.soh_before_pct.copy()
        self.equivalent_full_cycles = day.initial_equivalent_full_cycles[self.index]
        self.stake_kwh = slot_steps.stake_kwh(day, self.index)  # locked at arrival: fixed for the day

    @property
    def n_ev(self) -> int:
        return int(self.index.size)

    @property
    def day_over(self) -> bool:
        return self.timeslot >= self.day.n_slots

    def plugged(self) -> np.ndarray:
        k = self.timeslot
        return (self.arrival_slot <= k) & (k < self.departure_slot) & (k < self.day.n_slots)

    def _record_boundary(self) -> None:
        k = self.timeslot
        at_boundary = (self.arrival_slot <= k) & (k <= self.departure_slot)
        self.energy_trajectory_kwh[:, k] = np.where(at_boundary, self.energy_kwh, np.nan)

    def power_limits_kw(self) -> tuple[np.ndarray, np.ndarray]:
        """(charge, discharge) SOP limits for the current slot, grid side, >= 0; 0 when unplugged.
        Computed once per slot: the state reported for the slot and the clip of its setpoint share them."""
        if self._limits_slot != self.timeslot:
            plugged = self.plugged()
            if plugged.any():
                charge, discharge = slot_steps.slot_power_limits_kw(self.day, self.index, self.energy_kwh)
                # capped by p_charge_hw_kw / p_discharge_hw_kw too: the day's charger limits, or lower ones
                # a charger announced for its EV (the OCPP gateway's); for the day's the cap changes nothing
                charge, discharge = np.minimum(charge, self.p_charge_hw_kw), np.minimum(discharge, self.p_discharge_hw_kw)
                self._limits = np.where(plugged, charge, 0.0), np.where(plugged, discharge, 0.0)
            else:  # nobody plugged in (most single-EV nodes most of the day): no SOP to evaluate
                self._limits = np.zeros(self.n_ev), np.zeros(self.n_ev)
            self._limits_slot = self.timeslot
        return self._limits

    def report(self) -> EvReport:
        k = self.timeslot
        plugged = self.plugged()
        charge, discharge = self.power_limits_kw()
        boundary = min(k + 1, self.day.n_slots)
        # Outside the plugged time the envelope is NaN by definition; report the energy itself.
        e_min = np.where(plugged, self.e_min_kwh[:, boundary], self.energy_kwh)
        e_max = np.where(plugged, self.e_max_kwh[:, boundary], self.energy_kwh)
        return EvReport(
            timeslot=k, ev_id=self.ev_ids, eva_id=self.eva_ids,
            soc=self.energy_kwh / self.capacity_kwh, energy_kwh=self.energy_kwh.copy(),
            capacity_kwh=self.capacity_kwh, e_min_kwh=e_min, e_max_kwh=e_max,
            p_charge_max_kw=charge, p_discharge_max_kw=discharge,
            applied_power_kw=self.applied_power_kw.copy(), soh_pct=self.soh_pct.copy(),
            equivalent_full_cycles=self.equivalent_full_cycles.copy(), plugged_in=plugged,
            available=np.ones(self.n_ev, dtype=bool), departure_slot=self.departure_slot,
            stake_kwh=self.stake_kwh,
        )

    def clip(self, power_kw: np.ndarray) -> np.ndarray:
        """The current slot's setpoints (N,) clipped to the EV's own SOP and to the energy headroom
        that keeps its SOC within [soc_min, soc_max]; 0 kW for an EV that is not plugged in."""
        charge, discharge = self.power_limits_kw()
        scenario = self.day.scenario
        low, high = ev_power_bounds_kw(self.energy_kwh, self.soc_min_kwh, self.soc_max_kwh, charge, discharge,
                                       self.plugged(), scenario.eta_charge, scenario.eta_discharge, self.day.dt_h)
        # 0 stays allowed: an EV outside [soc_min, soc_max] (arrived above soc_max) may idle or move
        # towards the range, never away from it; the bounds would otherwise force it to move
        return np.clip(np.asarray(power_kw, dtype=float), np.minimum(low, 0.0), np.maximum(high, 0.0))

    def apply(self, power_kw: np.ndarray) -> np.ndarray:
        """Apply the current slot's setpoints (N,), clipped (clip), to the battery model; advance one
        slot. Returns the power actually applied."""
        applied = self.clip(power_kw)
        self.advance(applied, slot_steps.next_energy_kwh(self.day, self.energy_kwh, applied))
        return applied

    def observe(self, energy_kwh: np.ndarray) -> None:
        """The energy at the current boundary as a charger measured it (before the slot starts)."""
        self.energy_kwh = np.asarray(energy_kwh, dtype=float).copy()
        self._limits_slot = -1
        self._record_boundary()

    def advance(self, applied_power_kw: np.ndarray, energy_kwh: np.ndarray) -> None:
        """Close the current slot with the power applied in it and the energy at its end (the battery
        model's, or a charger's measurement); at the day's end the SOH after the day."""
        if self.day_over:
            raise RuntimeError(f"apply: the day of {self.day.n_slots} slots is over")
        k = self.timeslot
        self.energy_kwh = np.asarray(energy_kwh, dtype=float).copy()
        self.applied_power_kw = np.asarray(applied_power_kw, dtype=float).copy()
        self.power_trajectory_kw[:, k] = self.applied_power_kw
        self.timeslot = k + 1
        self._record_boundary()
        if self.day_over:
            self.soh_pct, self.equivalent_full_cycles = slot_steps.soh_after_day(
                self.day, self.index, self.energy_trajectory_kwh)
