"""The DSO's count of feeder load it has no report for: lost EVs at their worst case.

An EV its allocator marked unavailable (silent past ev_timeout_s), or every EV of an EVA whose
ledger did not reach the DSO (a lost allocator), may still draw power: the DSO cannot read its
battery, and a charger left on its last command (or a forged one) keeps going. While such an EV is
plugged in by the day's schedule, the DSO counts it charging at the most its own clip allows
(graph/ev_logic.py: its grid-side SOP and the energy headroom to soc_max, from its worst-case energy,
which rises as it "charges", so a battery that would be full stops counting): the worst case for the
transformer limit of eq. (6), which is the one the lost EVs threaten. That power is reserved out
of the safety projection's headroom for the slot and added to the slot's grid load; the day's
indices report it (unmetered_kw, unmetered_energy_kwh, lost_ev_slots). The last known power was the
other choice; it misses a lost EV a stray setpoint drives, which the worst case bounds.
"""

from __future__ import annotations

import numpy as np

from v2g_ros.core.days import DayModel
from v2g_ros.graph import slot_steps


class LostEvMeter:
    def __init__(self, day: DayModel):
        self.day = day
        fleet = day.scenario.fleet
        self.position = {int(e): n for n, e in enumerate(fleet.ev_id)}
        # Per EV: its last metered energy (plugged and reporting), or its worst case while lost.
        self.energy_kwh = day.arrival_energy_kwh.astype(float).copy()
        self.unmetered_kw = np.zeros(day.n_slots)
        self.lost_ev_slots = 0

    def observe(self, ledger: dict[str, np.ndarray]) -> None:
        """An EVA's ledger: the EVs plugged in and reporting are metered at their reported energy."""
        metered = ledger["available"].astype(bool) & ledger["plugged_in"].astype(bool)
        index = np.array([self.position[int(e)] for e in ledger["ev_id"][metered]], dtype=np.int64)
        self.energy_kwh[index] = ledger["energy_kwh"][metered]

    def reserve(self, k: int, lost_ev_ids) -> float:
        """The worst-case power of the lost EVs in slot k (kW): counted once per slot, in order."""
        fleet = self.day.scenario.fleet
        index = np.array(sorted(self.position[int(e)] for e in lost_ev_ids), dtype=np.int64)
        index = index[(fleet.arrival_slot[index] <= k) & (k < fleet.departure_slot[index])]
        if index.size == 0:
            return 0.0
        energy_kwh = self.energy_kwh[index]
        charge_kw, discharge_kw = slot_steps.slot_power_limits_kw(self.day, index, energy_kwh)
        # The most an EV's own clip lets it charge (graph/ev_logic.py apply): its SOP and the headroom to soc_max.
        capacity_kwh = fleet.capacity_kwh[index]
        _, high_kw = slot_steps.ev_power_bounds_kw(self.day, energy_kwh, fleet.soc_min[index] * capacity_kwh,
                                                   fleet.soc_max[index] * capacity_kwh, charge_kw, discharge_kw,
                                                   np.ones(index.size, dtype=bool))
        charge_kw = np.maximum(high_kw, 0.0)
        self.energy_kwh[index] = slot_steps.next_energy_kwh(self.day, energy_kwh, charge_kw)
        self.unmetered_kw[k] = float(charge_kw.sum())
        self.lost_ev_slots += int(index.size)
        return self.unmetered_kw[k]

    @property
    def unmetered_energy_kwh(self) -> float:
        return float(self.unmetered_kw.sum() * self.day.dt_h)
